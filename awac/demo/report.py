"""The demo's closing page: `summary.json` (flat, stable keys) and `report.md`
(what was run, on what data, the headline numbers and every figure inline)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from allocator.evaluate import p_against
from husformer.cv import model_metrics, model_name

from awac.demo.pipeline import LFLSTM_STAGE, DemoRun

# How the page names the --root it was run with: the page is the same bytes
# wherever the root is.
RUN_ROOT = "ROOT"


def _read_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())


def _fit_apm_numbers(block: dict[str, Any], prefix: str) -> dict[str, Any]:
    """Mean and sd over folds of one model's macro-F1 and accuracy."""
    return {f"{prefix}.macro_f1_mean": block["macro_f1"]["mean"],
            f"{prefix}.macro_f1_sd": block["macro_f1"]["sd"],
            f"{prefix}.accuracy_mean": block["accuracy"]["mean"],
            f"{prefix}.accuracy_sd": block["accuracy"]["sd"]}


def summarise(run: DemoRun) -> dict[str, Any]:
    """The numbers a reader checks first, keyed by stable dotted names."""
    participant = _read_json(run.path("fit-apm (participant)") / "metrics.json")
    window = _read_json(run.path("fit-apm (window)") / "metrics.json")
    hpm = _read_json(run.path("fit-hpm") / "hpm.json")
    truth = _read_json(run.path("simulate") / "truth.json")
    evaluation = _read_json(run.path("evaluate") / "eval.json")
    summary: dict[str, Any] = {"preset": run.preset}
    # apm.participant / apm.window: the demo's main APM (Husformer), whatever
    # architecture fit-apm names in its metrics.
    summary["apm.model"] = model_name(participant)
    summary.update(_fit_apm_numbers(model_metrics(participant), "apm.participant"))
    summary.update(_fit_apm_numbers(model_metrics(window), "apm.window"))
    summary["apm.folds"] = participant["folds"]
    # summary key -> fit-apm's name for the baseline
    for key, baseline in (("majority", "majority"), ("logreg", "logistic_regression")):
        summary.update(_fit_apm_numbers(participant[baseline], f"apm.baselines.{key}"))
    if LFLSTM_STAGE in run.stages:  # the second APM, on the same participant folds
        second = _read_json(run.path(LFLSTM_STAGE) / "metrics.json")
        summary.update(_fit_apm_numbers(model_metrics(second), "apm.lflstm.participant"))
        summary["apm.lflstm.same_folds"] = second["fold_participants"] == \
            participant["fold_participants"]
    for source in ("subjective", "objective"):
        fitted = hpm["sources"][source]
        for parameter in ("mu", "sigma", "cwl_per_camera"):
            summary[f"hpm.{source}.{parameter}"] = fitted[parameter]
            summary[f"hpm.{source}.{parameter}_ci"] = fitted.get(f"{parameter}_ci")
            summary[f"truth.{source}.{parameter}"] = truth[source][parameter]
        summary[f"hpm.{source}.degenerate_reasons"] = fitted.get("degenerate_reasons", [])
    intercept, slope = apm_scale(run.path("fit-apm (participant)") / "oof.parquet", truth)
    summary["hpm.objective.apm_scale"] = {"intercept": intercept, "slope": slope}
    # The truth's objective curve on this APM's scale (docs/hpm.md).
    summary["truth_on_apm_scale.objective.mu"] = intercept + slope * truth["objective"]["mu"]
    summary["truth_on_apm_scale.objective.sigma"] = slope * truth["objective"]["sigma"]
    summary["truth_on_apm_scale.objective.cwl_per_camera"] = slope * truth["objective"]["cwl_per_camera"]
    for method, numbers in evaluation["methods"].items():
        summary[f"allocator.{method}.p_team_mean"] = numbers["mean"]
        summary[f"allocator.{method}.ratio_to_oracle"] = numbers["ratio_to_oracle"]
    summary["allocator.ppo_ratio_to_oracle"] = evaluation["ppo_ratio_to_oracle"]
    summary["allocator.p_ppo_vs_random"] = p_against(evaluation, "ppo")
    summary["allocator.states"] = evaluation["states"]
    # Where each artifact is, relative to the root: the same on every run,
    # wherever the root is. The seconds are the run record's (run_facts).
    summary["artifacts"] = {label: run.relative(stage.path) for label, stage in run.stages.items()}
    return summary


def run_facts(run: DemoRun) -> dict[str, Any]:
    """What only this run knows (each stage's seconds, which it reused): the
    demo artifact's run record, not its files."""
    seconds = {label: round(stage.seconds, 2) for label, stage in run.stages.items()}
    return {"timings_s": {**seconds, "total": round(sum(seconds.values()), 2)},
            "reused": [label for label, stage in run.stages.items() if stage.reused]}


def apm_scale(oof_path: Path, truth: dict[str, Any]) -> tuple[float, float]:
    """(a, s) of the least-squares line objective_cwl = a + s * ideal level, over
    the trials: the APM's per-trial objective CWL (mean out-of-fold expected
    level) against an ideal APM's level of the trial's true latent CWL.

    truth.json's objective parameters are the ideal APM's; an imperfect
    classifier's expected level p_medium + 2 p_high is pulled towards the
    middle, so s < 1, and the fitted objective curve estimates the truth on
    this shrunk scale: mu -> a + s mu, sigma -> s sigma, slope -> s slope."""
    import numpy as np
    import pandas as pd

    from hpm_fit.points import objective_cwl_per_trial
    from mocas_tools.synthetic.model import objective_level
    from mocas_tools.synthetic.params import preset_params

    params = preset_params(truth["preset"])
    ideal = pd.DataFrame([{"participant": str(trial["participant"]), "trial": int(trial["trial"]),
                           "ideal": objective_level(params, trial["trial_mean_latent"])}
                          for trial in truth["trials"]])
    fitted = objective_cwl_per_trial(pd.read_parquet(oof_path), where=str(oof_path)).merge(ideal)
    slope, intercept = np.polyfit(fitted["ideal"], fitted["objective_cwl"], 1)
    return float(intercept), float(slope)


# Captions that say whose data a figure shows; the reproduce stage marks each
# of its figures "paper" (the paper's own tables), "illustration" or "run".
CAPTION_PREFIX = {"paper": "The paper's data, not this run: ",
                  "illustration": "An illustration, not data: "}
PAPER_SECTION = ("These figures are `awac reproduce`'s, drawn from the paper's own Tables S1 and S3 "
                 "(Fig. S1 illustrates the law the HPM assumes); nothing in them comes from this run.")


def _figures(run: DemoRun) -> list[tuple[str, Path, str]]:
    """(caption, source PNG, "run" | "paper" | "illustration") for every figure
    the stages drew; a figure not of this run says so in its caption."""
    figures = [("APM training curves, participant split (loss and macro-F1 per epoch, every fold)",
                run.path("fit-apm (participant)") / "curves.png", "run"),
               ("APM training curves, window split", run.path("fit-apm (window)") / "curves.png", "run"),
               ("The fitted human performance model: per-trial points and Yerkes-Dodson curves",
                run.path("fit-hpm") / "hpm.png", "run")]
    reproduce = run.path("reproduce")
    for figure in _read_json(reproduce / "manifest.json")["info"]["figures"]:
        data = figure.get("data", "paper")
        figures.append((CAPTION_PREFIX.get(data, "") + figure["caption"], reproduce / figure["file"], data))
    return [(caption, path, data) for caption, path, data in figures if path.is_file()]


def _number(value: Any, digits: int = 3) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, list):
        return "[" + ", ".join(_number(v, digits) for v in value) + "]"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def _apm_row(model: str, split: str, s: dict[str, Any], prefix: str) -> str:
    def pair(name: str) -> str:
        return f"{_number(s[f'{prefix}.{name}_mean'])} ± {_number(s[f'{prefix}.{name}_sd'])}"

    return f"| {model} | {split} | {pair('macro_f1')} | {pair('accuracy')} |"


def _apm_section(run: DemoRun, s: dict[str, Any]) -> list[str]:
    """The APM table: both APMs and both baselines on the same participant folds,
    and the main APM on the window split."""
    main = {"husformer": "Husformer", "lflstm": "LF-LSTM"}.get(s["apm.model"], s["apm.model"])
    lines = [f"## Cognitive workload from physiology (APM, {s['apm.folds']}-fold cross-validation)",
             "",
             "Every row of the participant split was scored on the same folds (no participant "
             "on both sides); the window split is the published protocol, which puts windows "
             "of a participant, even of one trial, on both sides.",
             "",
             "| model | split | macro-F1 (mean ± sd over folds) | accuracy (mean ± sd) |",
             "| --- | --- | --- | --- |",
             _apm_row(main, "participant", s, "apm.participant")]
    if "apm.lflstm.participant.macro_f1_mean" in s:
        lines.append(_apm_row("LF-LSTM (MOCAS's baseline)", "participant", s,
                              "apm.lflstm.participant"))
    lines += [_apm_row("logistic regression on window features", "participant", s,
                       "apm.baselines.logreg"),
              _apm_row("majority class", "participant", s, "apm.baselines.majority"),
              _apm_row(main, "window (leaks participants)", s, "apm.window")]
    if "apm.lflstm.participant.macro_f1_mean" not in s:
        dataset = run.path("prepare")
        lines += ["", f"LF-LSTM was not run in this demo (preset {run.preset}); this trains it on "
                  "the same participant folds and prints its row against the same baselines: "
                  f"`awac fit-apm {dataset} --model lflstm --root {run.root}`."]
    return lines


def render_markdown(run: DemoRun, summary: dict[str, Any],
                    figure_names: list[tuple[str, str, str]]) -> str:
    s = summary
    lines = [
        f"# awac demo ({run.preset} preset)",
        "",
        "**Data: a synthetic MOCAS-style cohort** made by `awac simulate` from a documented "
        "generative model (docs/synthetic-cohort.md), not recordings of real people. The numbers "
        "below say that the pipeline works end to end and recovers what was put in; they say "
        "nothing about how real operators behave.",
        "",
        "## What was run",
        "",
        f"Artifacts under the root (`{RUN_ROOT}`); each stage's seconds are printed as it runs.",
        "",
        "| stage | artifact |",
        "| --- | --- |",
    ]
    for label, stage in run.stages.items():
        lines.append(f"| {label} | `{RUN_ROOT}/{run.relative(stage.path)}` |")
    lines += ["", *_apm_section(run, s), ""]
    lines += [
        "## Human performance model (fit-hpm) against the cohort's truth",
        "",
        "| source | parameter | fitted | 95 % interval | truth (ideal APM) | truth on this APM's scale |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    outside = []
    for source in ("subjective", "objective"):
        for parameter in ("mu", "sigma", "cwl_per_camera"):
            interval, truth = s[f"hpm.{source}.{parameter}_ci"], s[f"truth.{source}.{parameter}"]
            mark = ""
            if interval is not None and not interval[0] <= truth <= interval[1]:
                outside.append(f"{source} {parameter}")
                mark = " (outside the interval, see below)"
            on_scale = s.get(f"truth_on_apm_scale.{source}.{parameter}")
            lines.append(f"| {source} | {parameter} | {_number(s[f'hpm.{source}.{parameter}'])} | "
                         f"{_number(interval)} | {_number(truth)}{mark} | "
                         f"{'(the same)' if on_scale is None else _number(on_scale)} |")
    lines += ["", _hpm_table_note(s, outside)]
    for source in ("subjective", "objective"):
        reasons = s.get(f"hpm.{source}.degenerate_reasons") or []
        if reasons:
            lines += ["", f"**The {source} fit is flagged degenerate** (train-allocator was run with "
                      f"--allow-degenerate): {'; '.join(reasons)}."]
    lines += [
        "",
        f"## Allocation (evaluate: {s['allocator.states']} random initial states)",
        "",
        "| method | mean P_team' | ratio to the oracle |",
        "| --- | --- | --- |",
    ]
    for method in ("ppo", "oracle", "greedy", "fixed", "random"):
        if f"allocator.{method}.p_team_mean" in s:
            lines.append(f"| {method} | {_number(s[f'allocator.{method}.p_team_mean'], 4)} | "
                         f"{_number(s[f'allocator.{method}.ratio_to_oracle'], 4)} |")
    p_value = s["allocator.p_ppo_vs_random"]
    # scipy reports 0.0 once p underflows a double; say so rather than print "p = 0".
    p_text = "< 1e-300 (below what a double holds)" if p_value == 0 else f"= {p_value:.3g}"
    lines += ["", f"PPO against random: Bonferroni-corrected paired t-test p {p_text}.", "",
              "The paper's own tables, reproduced from its data, with every mismatch explained: "
              f"`{RUN_ROOT}/{run.relative(run.path('reproduce') / 'report.md')}`.", "",
              "## Figures of this run", ""]
    for caption, name, data in figure_names:
        if data == "run":
            lines += [f"### {caption}", "", f"![{caption}]({name})", ""]
    lines += ["## The paper's own data (not results of this run)", "", PAPER_SECTION, ""]
    for caption, name, data in figure_names:
        if data != "run":
            lines += [f"### {caption}", "", f"![{caption}]({name})", ""]
    return "\n".join(lines)


def _hpm_table_note(s: dict[str, Any], outside: list[str]) -> str:
    """Why the objective rows can sit off the truth: the truth is an ideal APM's."""
    scale = s["hpm.objective.apm_scale"]
    note = ("The truth is truth.json's, defined for an *ideal* APM (the objective level of each "
            "trial's true latent CWL). The objective source is fitted on this run's APM instead, whose "
            "expected level p_medium + 2 p_high is pulled towards the middle level whenever a window "
            "is misclassified: over the trials, the APM's level is "
            f"{scale['intercept']:.2f} + {scale['slope']:.2f} x the ideal level (least squares). On "
            "that scale the truth's mu, sigma and cwl_per_camera become a + s mu, s sigma and s k "
            "(last column), which is what the objective fit estimates; its interval covers sampling "
            "error only, so with s < 1 it can exclude the ideal truth. The subjective source reads "
            "the ISA directly, so its truth is the same on both scales.")
    if outside:
        note += f" Outside their interval here: {', '.join(outside)}."
    return note


def write_report(run: DemoRun, folder: Path) -> dict[str, Any]:
    """Fill ``folder`` (an artifact staging folder) with summary.json, report.md
    and copies of the figures, so the page is whole on its own."""
    summary = summarise(run)
    (folder / "figures").mkdir(parents=True, exist_ok=True)
    figure_names = []
    for index, (caption, source, data) in enumerate(_figures(run)):
        name = f"figures/{index:02d}_{source.name}"
        shutil.copyfile(source, folder / name)
        figure_names.append((caption, name, data))
    (folder / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    (folder / "report.md").write_text(render_markdown(run, summary, figure_names) + "\n")
    return summary
