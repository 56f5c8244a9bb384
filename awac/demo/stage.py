"""The demo stage: every other stage on the embedded synthetic cohort
(`awac.demo.pipeline`), then the page a person reads first
(ROOT/reports/demo/{summary.json,report.md}, `awac.demo.report`). Its settings
are `DemoSettings`; ``awac demo`` and ``awac.stages.demo`` are derived from
them (`mocas_tools.stage`)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from awac.demo.pipeline import PRESET_OPTIONS
from mocas_tools.settings import check_settings, setting
from mocas_tools.stage import Output, Seed, Stage

NAME = "demo"
STAGE_VERSION = 1

DESCRIPTION = ("Run every stage (simulate, prepare, fit-apm: Husformer with both splits "
               "and LF-LSTM on the participant split, fit-hpm, train-allocator, evaluate, "
               "reproduce) and write ROOT/reports/demo/{summary.json,report.md}. Stages "
               "whose artifacts exist are reused.")


@dataclass(kw_only=True)
class DemoSettings:
    """How large a demo to run."""

    preset: str = setting("default", "tiny (about a minute, for tests) or default (the demo, "
                          "about 10 min)", choices=tuple(PRESET_OPTIONS))

    def __post_init__(self) -> None:
        check_settings(self, NAME)


def build_demo(settings: DemoSettings, seed: Seed, output: Output) -> Path:
    """Run (or reuse) every stage and write the demo's report; its folder."""
    from awac.demo.pipeline import run_pipeline
    from awac.demo.report import run_facts, write_report
    from mocas_tools import artifacts

    root = Path(output.root)
    demo_run = run_pipeline(settings.preset, root, seed.seed, output.force)
    folder = root / "reports" / "demo"
    inputs = {label: stage.path.name for label, stage in demo_run.stages.items()}
    # The page is cheap and its run record carries this run's timings, so it is always rewritten.
    report = artifacts.Artifact(folder, NAME, STAGE_VERSION,
                                {"preset": settings.preset, "seed": seed.seed}, inputs)
    facts = run_facts(demo_run)
    with report.write() as writer:
        summary = write_report(demo_run, writer.folder)
        writer.run_info.update(facts)
    print_summary_table(summary, facts["timings_s"]["total"])
    return folder


SUMMARY_ROWS = (
    ("Husformer macro-F1, participant split", "apm.participant.macro_f1_mean", "apm.participant.macro_f1_sd"),
    ("Husformer macro-F1, window split", "apm.window.macro_f1_mean", "apm.window.macro_f1_sd"),
    ("LF-LSTM macro-F1, participant split", "apm.lflstm.participant.macro_f1_mean",
     "apm.lflstm.participant.macro_f1_sd"),
    ("logistic regression macro-F1", "apm.baselines.logreg.macro_f1_mean",
     "apm.baselines.logreg.macro_f1_sd"),
    ("majority class macro-F1", "apm.baselines.majority.macro_f1_mean", None),
    ("HPM subjective mu (truth)", "hpm.subjective.mu", "truth.subjective.mu"),
    ("PPO / oracle P_team", "allocator.ppo_ratio_to_oracle", None),
    ("p, PPO vs random", "allocator.p_ppo_vs_random", None),
    ("total seconds", None, None),
)


def print_summary_table(summary: dict, total_seconds: float) -> None:
    """The closing table, on stdout before the report's path."""
    print()
    rows = [row for row in SUMMARY_ROWS if row[1] is None or row[1] in summary]
    width = max(len(label) for label, _, _ in rows)
    for label, key, extra in rows:
        value = total_seconds if key is None else summary[key]
        # A p-value of exactly 0 is one below the smallest double, not zero.
        if key is not None and key.startswith("allocator.p_") and value == 0:
            text = "< 1e-300"
        else:  # scores on one scale read alike: 0.585 beside 0.805, not 0.8054
            text = f"{value:.3f}" if key is not None and "macro_f1" in key else f"{value:.4g}"
        if extra is not None:
            other = summary[extra]
            text += f" ({other:.3g})" if key.startswith("hpm") else f" ± {other:.3f}"
        print(f"  {label:<{width}} {text}")


def summary_lines(path: Path) -> list[str]:
    """The run's time (its run record's) and headline numbers (summary.json's)."""
    from mocas_tools.artifacts import run_record

    summary = json.loads((path / "summary.json").read_text())
    total = run_record(path).get("info", {}).get("timings_s", {}).get("total", float("nan"))
    return [f"[bold]demo finished in {total:.0f} s[/bold]: "
            f"APM macro-F1 {summary['apm.participant.macro_f1_mean']:.3f} (participant split), "
            f"PPO/oracle {summary['allocator.ppo_ratio_to_oracle']:.4f}"]


STAGE = Stage(NAME, (DemoSettings, Seed, Output), build=build_demo,
              help="run the whole pipeline on the embedded default synthetic cohort",
              description=DESCRIPTION, summarize=summary_lines)
