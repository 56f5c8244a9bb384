"""awac demo: simulate, prepare, fit-apm (Husformer on both splits, LF-LSTM on the
participant split), fit-hpm, train-allocator, evaluate and reproduce, then a
report a person reads first."""

from __future__ import annotations

import argparse
from pathlib import Path

from awac.cli import add_command

DEMO_STAGE = "demo"
DEMO_STAGE_VERSION = 1


def register(subparsers, common) -> None:
    parser = add_command(
        subparsers, common, "demo", run=run,
        help="run the whole pipeline on the embedded default synthetic cohort",
        description="Run every stage (simulate, prepare, fit-apm: Husformer with both splits "
                    "and LF-LSTM on the participant split, fit-hpm, train-allocator, evaluate, "
                    "reproduce) and write ROOT/reports/demo/{summary.json,report.md}. Stages "
                    "whose artifacts exist are reused.")
    parser.add_argument("--preset", choices=("tiny", "default"), default="default",
                        help="tiny: about a minute, for tests; default: the demo (about 10 min)")


def run(args: argparse.Namespace) -> Path:
    from awac.demo.pipeline import run_pipeline
    from awac.demo.report import write_report
    from mocas_tools import artifacts
    from mocas_tools.progress import status

    root = Path(args.root)
    demo_run = run_pipeline(args.preset, root, args.seed, args.force, args.quiet, args.debug)
    folder = root / "reports" / "demo"
    inputs = {label: stage.path.name for label, stage in demo_run.stages.items()}
    # The page is cheap and carries this run's timings, so it is always rewritten.
    report = artifacts.Artifact(folder, DEMO_STAGE, DEMO_STAGE_VERSION,
                                {"preset": args.preset, "seed": args.seed}, inputs)
    with report.write() as writer:
        summary = write_report(demo_run, writer.folder)
    print_summary_table(summary)
    status(f"[bold]demo finished in {summary['timings_s']['total']:.0f} s[/bold]: "
           f"APM macro-F1 {summary['apm.participant.macro_f1_mean']:.3f} (participant split), "
           f"PPO/oracle {summary['allocator.ppo_ratio_to_oracle']:.4f}")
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


def print_summary_table(summary: dict) -> None:
    """The closing table, on stdout before the report's path."""
    print()
    rows = [row for row in SUMMARY_ROWS if row[1] is None or row[1] in summary]
    width = max(len(label) for label, _, _ in rows)
    for label, key, extra in rows:
        value = summary["timings_s"]["total"] if key is None else summary[key]
        # A p-value of exactly 0 is one below the smallest double, not zero.
        if key is not None and key.startswith("allocator.p_") and value == 0:
            text = "< 1e-300"
        else:  # scores on one scale read alike: 0.585 beside 0.805, not 0.8054
            text = f"{value:.3f}" if key is not None and "macro_f1" in key else f"{value:.4g}"
        if extra is not None:
            other = summary[extra]
            text += f" ({other:.3g})" if key.startswith("hpm") else f" ± {other:.3f}"
        print(f"  {label:<{width}} {text}")
