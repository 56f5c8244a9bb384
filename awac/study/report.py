"""Everything `awac study` writes: tables, numbers.json, figures, report.md.

The report sets the simulated Tables S1-S4 beside the paper's, checks each of
the paper's findings on the simulation (`paper_findings`: every verdict is
computed here, none is written by hand), and gives the power analysis's
answer. Figures reuse awac.reproduce.figures; only the per-set means and the
power curves, which `awac reproduce` has no counterpart for, are drawn here.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from awac.reproduce import figures, report
from awac.reproduce.compare import PAPER_ALPHA, Entry
from awac.reproduce.paper_data import load_table
from awac.study.power import POWER_TESTS, PowerResult
from awac.study.run import ANOVA_TABLES, TABLE_TASKS, StudyResult, study_results
from awac.study.tasks import TASKS

NUMBERS_FILE = "numbers.json"
REPORT_FILE = "report.md"
DPI = 120


@dataclass
class Finding:
    claim: str          # what the paper found
    simulated: str      # what the simulation gives
    reproduced: bool


def _fmt(value: float | None, decimals: int = 4) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{value:.{decimals}f}"


def _value(entries: Mapping[str, Entry], key: str) -> float | None:
    entry = entries.get(key)
    return None if entry is None else entry.ours


def paper_findings(result: StudyResult, entries: Mapping[str, Entry],
                   power: PowerResult | None) -> list[Finding]:
    """The paper's Sec. V findings, each checked on the simulated study."""
    means = result.normalised.mean()
    get = lambda key: _value(entries, key)  # noqa: E731
    found: list[Finding] = []

    def add(claim: str, simulated: str, reproduced: bool) -> None:
        found.append(Finding(claim, simulated, bool(reproduced)))

    s2_p = get("table_s2.p")
    add("Tasks A, D, F, H differ (rm-ANOVA, p = .0995 < .10)",
        f"F({get('table_s2.df_effect')}, {get('table_s2.df_error')}) = {_fmt(get('table_s2.F'))}, "
        f"p = {_fmt(s2_p)}", s2_p is not None and s2_p < PAPER_ALPHA)
    add("AWAC without AS beats the fixed split: mean F (1.0483) and H (1.0303) above A (0.9564)",
        f"A {_fmt(means['A'])}, D {_fmt(means['D'])}, F {_fmt(means['F'])}, H {_fmt(means['H'])}",
        means["F"] > means["A"] and means["H"] > means["A"])
    for pair, paper_t, paper_p, claim in (
            ("A_F", -1.8182, 0.0891, "F above A (T(15) = -1.8182, p = .0891)"),
            ("D_H", -2.1536, 0.0479, "H above D (T(15) = -2.1536, p = .0479)")):
        t, p = get(f"posthoc.{pair}.t"), get(f"posthoc.{pair}.p")
        add(claim, f"t = {_fmt(t)}, p = {_fmt(p)} (uncorrected)",
            t is not None and p is not None and np.sign(t) == np.sign(paper_t) and p < PAPER_ALPHA)
    p_ad = get("posthoc.A_D.p")
    add("IS alone does not help: A and D do not differ (p = .8663)", f"p = {_fmt(p_ad)}",
        p_ad is not None and p_ad >= PAPER_ALPHA)
    s4_p = get("table_s4.p")
    add("Tasks B, C, E, G differ (rm-ANOVA, p = .0842 < .10)",
        f"F = {_fmt(get('table_s4.F'))}, p = {_fmt(s4_p)}", s4_p is not None and s4_p < PAPER_ALPHA)
    bceg = means[list(TABLE_TASKS["table_s3"])]
    add("With AS, IS and PS together (G) is best of B, C, E, G",
        "best: " + str(bceg.idxmax()) + " (" + ", ".join(f"{task} {_fmt(value)}" for task, value in bceg.items()) + ")",
        bceg.idxmax() == "G")
    add("Consensus (B) beats IS only (C) and PS only (E) with AS",
        f"B {_fmt(means['B'])}, C {_fmt(means['C'])}, E {_fmt(means['E'])}",
        means["B"] > means["C"] and means["B"] > means["E"])
    add("PS with AS (E) beats IS with AS (C)", f"C {_fmt(means['C'])}, E {_fmt(means['E'])}",
        means["E"] > means["C"])
    p_ab = get("a_vs_b.p")
    add("Consensus (B) and the fixed split (A) do not differ (p = .2258)", f"p = {_fmt(p_ab)}",
        p_ab is not None and p_ab >= PAPER_ALPHA)
    set_means = result.set_means()
    if 2 in set_means.columns:
        second = set_means[2]
        add("In the 2nd set, D, F and H score above A (F(3, 45) = 2.5976, p = .0639)",
            "2nd-set means " + ", ".join(f"{task} {_fmt(second[task])}" for task in "ADFH")
            + f"; p = {_fmt(get('set2.p'))}",
            all(second[task] > second["A"] for task in "DFH") and (get("set2.p") or 1.0) < PAPER_ALPHA)
    trend = [get(f"ptrend.ADFH.teams_1_{count}.p") for count in (4, 8, 12, 16)]
    if all(value is not None for value in trend):
        add("The p-value falls as teams are added (Fig. S4, Tasks A, D, F, H)",
            ", ".join(f"1-{count}: {_fmt(value)}" for count, value in zip((4, 8, 12, 16), trend)),
            bool(np.all(np.diff(trend) < 0)))
    return found


def _team_table(wide: pd.DataFrame, paper: pd.DataFrame) -> list[str]:
    columns = [str(column) for column in wide.columns]
    lines = ["| team | " + " | ".join(f"Task {c}" for c in columns) + " |",
             "|---" * (len(columns) + 1) + "|"]
    for team, row in wide.iterrows():
        lines.append(f"| T{team} | " + " | ".join(_fmt(row[c]) for c in wide.columns) + " |")
    for label, ours, theirs in (("Mean", wide.mean(), paper.mean()),
                                ("S.D.", wide.std(ddof=1), paper.std(ddof=1))):
        lines.append(f"| **{label}** | " + " | ".join(_fmt(ours[c]) for c in wide.columns) + " |")
        lines.append(f"| *paper {label}* | " + " | ".join(_fmt(theirs[c]) for c in paper.columns) + " |")
    return lines


def _anova_table(entries: Mapping[str, Entry], prefix: str) -> list[str]:
    lines = ["| source | DF | Sum of Square | Mean Square | F | p |", "|---|---|---|---|---|---|"]
    rows = (("Between groups", "df_effect", "ss_effect", "ms_effect", "F", "p"),
            ("Within groups", "df_within_groups", "ss_within_groups", "ms_within_groups", None, None),
            ("Error", "df_error", "ss_error", "ms_error", None, None))
    for label, *keys in rows:
        for who in ("simulated", "paper"):
            cells = []
            for key in keys:
                if key is None:
                    cells.append("")
                    continue
                entry = entries.get(f"{prefix}.{key}")
                if who == "paper":  # as printed, with the paper's own decimals
                    cells.append("-" if entry is None or entry.printed is None else entry.printed)
                    continue
                value = None if entry is None else entry.ours
                cells.append("-" if value is None else (str(int(value)) if key.startswith("df") else _fmt(value)))
            lines.append(f"| {label} ({who}) | " + " | ".join(cells) + " |")
    return lines


def _posthoc_table(entries: Mapping[str, Entry], tasks: Sequence[str]) -> list[str]:
    lines = ["| pair | t | p | p (Bonferroni) | paper t | paper p |", "|---|---|---|---|---|---|"]
    for first_index, first in enumerate(tasks):
        for second in tasks[first_index + 1:]:
            key = f"posthoc.{first}_{second}"
            paper_t = entries.get(f"{key}.t")
            paper_p = entries.get(f"{key}.p")
            lines.append(f"| {first}-{second} | {_fmt(_value(entries, key + '.t'))} | "
                         f"{_fmt(_value(entries, key + '.p'))} | {_fmt(_value(entries, key + '.p_bonferroni'))} | "
                         f"{_fmt(paper_t.paper if paper_t else None)} | {_fmt(paper_p.paper if paper_p else None)} |")
    return lines


def _new_figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def plot_set_means(set_means: pd.DataFrame, path: Path) -> Path:
    """The paper's Fig. 7b: mean team performance per set, one line per task."""
    figure = _new_figure(6.0, 3.8)
    axes = figure.add_subplot()
    for task, row in set_means.iterrows():
        axes.plot(row.index, row.to_numpy(), marker="o", label=f"Task {task} ({TASKS[task].sessions})",
                  linestyle="-" if task in "ADFH" else "--")
    axes.set_xticks(list(set_means.columns), [f"set {s}" for s in set_means.columns])
    axes.set_ylabel("normalised team performance")
    axes.set_title("Mean team performance per set (simulated, cf. Fig. 7b)")
    axes.legend(fontsize=7, ncol=2)
    axes.grid(alpha=0.3)
    figure.savefig(path, format="png", dpi=DPI, metadata={"Software": None})
    return path


def plot_power(power: PowerResult, path: Path) -> Path:
    figure = _new_figure(6.5, 4.0)
    axes = figure.add_subplot()
    for test, frame in power.curves.groupby("test", sort=False):
        axes.plot(frame.teams, frame["power_0.05"], marker="o", label=f"{test} ({frame.tasks.iloc[0]})")
    axes.axhline(power.target, color="tab:red", linestyle="--", linewidth=1, label=f"power {power.target:g}")
    axes.axvline(16, color="grey", linestyle=":", linewidth=1, label="the paper's 16 teams")
    axes.set_xlabel("teams")
    axes.set_ylabel("power at alpha = .05")
    axes.set_ylim(0, 1.02)
    axes.set_title(f"Power by simulation ({power.replicates} studies per team count)")
    axes.legend(fontsize=7)
    axes.grid(alpha=0.3)
    figure.savefig(path, format="png", dpi=DPI, metadata={"Software": None})
    return path


def transitions_of(result: StudyResult, team: int = 1, task: str = "H") -> pd.DataFrame:
    """One team's allocation transitions in one task, in the layout of
    reproduce's Fig. 8 plot (operator, step, isa, team_performance, cameras,
    predicted_cwl); the ISA and predicted CWL are what the sessions reported."""
    run = result.runs[task]
    index = team - 1
    team_mean = result.raw.loc[team].mean() / result.params.sets_per_task
    rows = []
    for set_index in range(run.cameras.shape[1]):
        performance = float(run.scores[index, set_index].sum() / team_mean)
        for op in range(run.cameras.shape[2]):
            rows.append({"operator": chr(ord("A") + op), "step": set_index + 1,
                         "isa": float(run.isa[index, set_index, op]),
                         "team_performance": performance,
                         "cameras": int(run.cameras[index, set_index, op]),
                         "predicted_cwl": float(run.objective[index, set_index, op])})
    return pd.DataFrame(rows)


def _power_lines(power: PowerResult) -> list[str]:
    lines = ["| test | tasks | " + " | ".join(f"n={n}" for n in sorted(power.curves.teams.unique())) + " |",
             "|---|---|" + "---|" * power.curves.teams.nunique()]
    for test, frame in power.curves.groupby("test", sort=False):
        lines.append(f"| {test} | {frame.tasks.iloc[0]} | "
                     + " | ".join(f"{value:.2f}" for value in frame["power_0.05"]) + " |")
    return lines


PAPER_MEANS_TEXT = {"posthoc.A_F": "paper: F above A", "posthoc.D_H": "paper: H above D",
                    "posthoc.A_G": "paper: G above A", "a_vs_b": "paper: B above A"}


def power_answer(power: PowerResult) -> list[str]:
    largest = int(power.curves.teams.max())
    lines = []
    for test, needed in power.teams_needed.items():
        tasks = POWER_TESTS[test]
        frame = power.curves[power.curves.test == test]
        means = ", ".join(f"{task} {power.task_means[task]:.3f}" for task in tasks)
        at_16 = frame[frame.teams == 16]["power_0.05"]
        power_16 = f"; power with the paper's 16 teams {float(at_16.iloc[0]):.2f}" if len(at_16) else ""
        answer = (f"power stays below {power.target:g} up to {largest} teams" if needed is None
                  else f"{needed} teams reach power {power.target:g} at p < .05")
        line = f"{test} (Tasks {', '.join(tasks)}; simulated means {means}): {answer}{power_16}"
        if test in power.teams_needed_paper_direction:
            in_direction = power.teams_needed_paper_direction[test]
            line += (f"; in the paper's direction ({PAPER_MEANS_TEXT[test]}) "
                     + (f"never within {largest} teams" if in_direction is None else f"{in_direction} teams"))
        lines.append(line + ".")
    return lines


def write_tables(folder: Path, result: StudyResult, entries: Mapping[str, Entry],
                 power: PowerResult | None, sensitivity: pd.DataFrame | None) -> None:
    """The data files: the simulated tables, team scores, task orders, sets,
    numbers.json, and the power and sensitivity results when run."""
    for name in TABLE_TASKS:
        result.table(name).to_csv(folder / f"{name}.csv", float_format="%.6f")
    result.raw.to_csv(folder / "team_scores.csv", float_format="%.1f")
    result.order.to_csv(folder / "task_order.csv")
    result.sets_frame().to_csv(folder / "sets.csv", index=False, float_format="%.6f")
    report.write_numbers(entries, folder / NUMBERS_FILE)
    if power is not None:
        power.curves.to_csv(folder / "power.csv", index=False, float_format="%.6f")
        (folder / "power.json").write_text(json.dumps(power.to_json(), indent=2, allow_nan=False) + "\n")
    if sensitivity is not None:
        sensitivity.to_csv(folder / "sensitivity.csv", float_format="%.6f")


def draw_figures(folder: Path, result: StudyResult, results, power: PowerResult | None
                 ) -> list[tuple[str, str]]:
    """Every figure into folder/figures; (its path in the folder, its caption) each."""
    figure_dir = folder / "figures"
    figure_dir.mkdir(parents=True, exist_ok=True)
    written: list[tuple[str, str]] = []

    def add(file_name: str, caption: str, draw) -> None:
        draw(figure_dir / file_name)
        written.append((f"figures/{file_name}", caption))

    add("tasks_adfh.png", "Simulated Table S1: Tasks A, D, F, H (cf. Fig. 7a)",
        lambda path: figures.plot_task_boxplots(results.tables["table_s1"], path, "Simulated Tasks A, D, F, H"))
    add("tasks_bceg.png", "Simulated Table S3: Tasks B, C, E, G (cf. Fig. S6)",
        lambda path: figures.plot_task_boxplots(results.tables["table_s3"], path, "Simulated Tasks B, C, E, G"))
    add("tasks_ab.png", "Simulated Tasks A and B (cf. Fig. S5)",
        lambda path: figures.plot_task_boxplots(result.normalised[["A", "B"]], path, "Simulated Tasks A and B"))
    add("set_means.png", "Mean team performance per set (cf. Fig. 7b)",
        lambda path: plot_set_means(result.set_means(), path))
    add("p_value_trend.png", "rm-ANOVA p as teams are added (cf. Fig. S4)",
        lambda path: figures.plot_p_value_trend(
            {", ".join(tasks): trend for tasks, trend in results.trends.items()}, path, alpha=PAPER_ALPHA))
    add("transitions_team1_task_h.png", "Team 1's allocations in Task H (IS + PS, cf. Fig. 8)",
        lambda path: figures.plot_allocation_transitions(transitions_of(result, 1, "H"), path))
    if power is not None:
        add("power.png", "Power at alpha = .05 against the number of teams",
            lambda path: plot_power(power, path))
    return written


def _opening_lines(result: StudyResult, description: Mapping[str, str]) -> list[str]:
    """The title, what was run and how team performance is computed."""
    lines = ["# The team study (Tasks A-H), simulated", ""]
    lines += [f"- **{key}**: {value}" for key, value in description.items()] + [""]
    lines += ["Each team of two simulated operators ran all eight tasks of Table I in its own random order, "
              "three 100 s sets each; team performance is the team's task score divided by its mean over the "
              "eight tasks (the paper's normalisation). Statistics are `awac reproduce`'s "
              "(`awac.reproduce.stats`, pingouin); `numbers.json` uses its keys, with `ours` the simulation's "
              "value and `paper` the paper's. The model and every assumption: `docs/study.md`.", ""]
    if result.dropped_teams:
        lines += [f"Teams left out (mean score <= 0, cannot be normalised): {result.dropped_teams}", ""]
    return lines


def _findings_lines(found: Sequence[Finding], power: PowerResult | None) -> list[str]:
    """The closing note: each of the paper's findings, reproduced or not, and the power answer."""
    lines = ["## Closing note: the paper's findings in the simulation", "",
             "| the paper found | simulated | reproduced |", "|---|---|---|"]
    lines += [f"| {f.claim} | {f.simulated} | {'yes' if f.reproduced else '**no**'} |" for f in found]
    reproduced = [f for f in found if f.reproduced]
    lines += ["", f"{len(reproduced)} of {len(found)} findings reproduced."]
    if power is not None:
        lines += ["", "**Power analysis** (the paper's open question: how many teams would give p < .05?):", ""]
        lines += [f"- {line}" for line in power_answer(power)]
    return lines + [""]


def _table_lines(result: StudyResult, entries: Mapping[str, Entry]) -> list[str]:
    """Tables S1 and S3 beside the paper's, and the rm-ANOVAs and post-hoc tests of S2 and S4."""
    lines: list[str] = []
    for name, label in (("table_s1", "Table S1: Tasks A, D, F, H"), ("table_s3", "Table S3: Tasks B, C, E, G")):
        lines += [f"## {label} (normalised team performance)", ""]
        lines += _team_table(result.table(name), load_table(name)) + [""]
    for anova_name, table_name in ANOVA_TABLES.items():
        tasks = TABLE_TASKS[table_name]
        label = "Table S2" if anova_name == "table_s2" else "Table S4"
        lines += [f"## {label}: rm-ANOVA, Tasks {', '.join(tasks)}", ""]
        lines += _anova_table(entries, anova_name)
        lines += ["", f"Generalised eta squared {_fmt(_value(entries, anova_name + '.ng2'))} "
                  f"(paper prints {_fmt(entries[anova_name + '.ng2'].paper)} as eta_p^2); "
                  f"Greenhouse-Geisser p {_fmt(_value(entries, anova_name + '.p_gg'))}.", ""]
        lines += ["Post-hoc paired t-tests:", ""] + _posthoc_table(entries, tasks) + [""]
    return lines


def _sets_lines(result: StudyResult, entries: Mapping[str, Entry]) -> list[str]:
    """Task A against B, the 2nd sets' ANOVA and the mean performance per set."""
    lines = ["## Tasks A and B; 2nd sets", "",
             f"- A vs B: F({_value(entries, 'a_vs_b.df_effect')}, {_value(entries, 'a_vs_b.df_error')}) = "
             f"{_fmt(_value(entries, 'a_vs_b.F'))}, p = {_fmt(_value(entries, 'a_vs_b.p'))} "
             f"(paper: F = 1.5959, p = .2258).",
             f"- 2nd set of A, D, F, H: F = {_fmt(_value(entries, 'set2.F'))}, "
             f"p = {_fmt(_value(entries, 'set2.p'))} (paper: F(3, 45) = 2.5976, p = .0639).", "",
             "Mean normalised team performance per set:", ""]
    set_means = result.set_means()
    lines += ["| task | sessions | " + " | ".join(f"set {s}" for s in set_means.columns) + " |",
              "|---|---|" + "---|" * len(set_means.columns)]
    lines += [f"| {task} | {TASKS[task].sessions} | " + " | ".join(_fmt(v) for v in row) + " |"
              for task, row in set_means.iterrows()]
    return lines + [""]


def _sensitivity_lines(sensitivity: pd.DataFrame) -> list[str]:
    """The task means of each large-sample variant."""
    lines = ["## Sensitivity: expected task means under other assumptions", "",
             "Each row is one large simulation (the number of teams in its `teams` column), so its "
             "means are close to the model's expectations rather than one study's draw.", "",
             "| variant | teams | " + " | ".join(f"Task {t}" for t in TASKS) + " |",
             "|---|---|" + "---|" * len(TASKS)]
    for variant, row in sensitivity.iterrows():
        lines.append(f"| {variant} | {int(row['teams'])} | "
                     + " | ".join(_fmt(row[t]) for t in TASKS) + " |")
    return lines + [""]


def render_report(result: StudyResult, entries: Mapping[str, Entry], power: PowerResult | None,
                  sensitivity: pd.DataFrame | None, description: Mapping[str, str],
                  found: Sequence[Finding], written: Sequence[tuple[str, str]]) -> str:
    """report.md: what was run, the findings, the tables and statistics, the figures."""
    lines = _opening_lines(result, description) + _findings_lines(found, power)
    lines += _table_lines(result, entries) + _sets_lines(result, entries)
    if sensitivity is not None:
        lines += _sensitivity_lines(sensitivity)
    if power is not None:
        lines += ["## Power analysis", "",
                  f"Share of {power.replicates} simulated studies per team count with p < .05:", ""]
        lines += _power_lines(power) + [""]
    lines += ["## Figures", ""]
    lines += [f"![{caption}]({file_name})\n\n*{caption}*\n" for file_name, caption in written]
    return "\n".join(lines) + "\n"


def study_facts(result: StudyResult, found: Sequence[Finding], written: Sequence[tuple[str, str]],
                power: PowerResult | None) -> dict:
    """What the manifest's info records: the findings, the figures, the teams needed."""
    return {"findings_reproduced": [f.claim for f in found if f.reproduced],
            "findings_not_reproduced": [f.claim for f in found if not f.reproduced],
            "figures": [file_name for file_name, _ in written],
            "teams_needed_at_05": None if power is None else power.teams_needed,
            "dropped_teams": result.dropped_teams}


def write_study(folder: Path, result: StudyResult, entries: Mapping[str, Entry],
                power: PowerResult | None, sensitivity: pd.DataFrame | None,
                description: Mapping[str, str], results=None) -> dict:
    """Write every output file of `awac study` into `folder`; return manifest facts."""
    folder = Path(folder)
    write_tables(folder, result, entries, power, sensitivity)
    results = results if results is not None else study_results(result)  # reproduce's Results
    written = draw_figures(folder, result, results, power)
    found = paper_findings(result, entries, power)
    (folder / REPORT_FILE).write_text(render_report(result, entries, power, sensitivity,
                                                    description, found, written))
    return study_facts(result, found, written, power)
