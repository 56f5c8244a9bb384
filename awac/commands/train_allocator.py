"""`awac train-allocator`: a stable-baselines3 allocator on the HPM-driven environment.

Its options are TrainConfig's settings (allocator.train); each defaults to
TrainConfig.for_team's value for the team size given."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from awac.cli import add_command, add_settings_options, option_errors, settings_values

DESCRIPTION = """\
Train the affective workload allocator: stable-baselines3 PPO (or --algo a2c) on
the paper's environment (n operators share W cameras; the state is each
operator's objective and subjective CWL and cameras; an action picks the next
feasible allocation, through an action codec), built from an HPM (an hpm.json
or a fit-hpm artifact folder). Writes
ROOT/checkpoints/allocator/allocator-<fingerprint>/ with policy.pt + policy.json
(pickle-free inference), <algo>.zip, training_curve.csv (ratio to the exact
oracle over training), hpm.json (the HPM it was trained on) and eval.json
(every method on --eval-states random states, rmANOVA and paired t-tests).

Options marked "by team size" default to the settings measured to reach 0.99 of
the oracle for that team size (docs/allocator.md). The default reward is dense
(the change in P_team): the paper's sparse reward (0.33 when P_team rises) pays
the same for any improvement, so it does not lead to the best allocation."""

# Defaults that TrainConfig.for_team changes with the team size.
BY_TEAM_SIZE = "by team size"


def register(subparsers, common: argparse.ArgumentParser) -> None:
    from allocator.train import TrainConfig, team_defaults

    sized = team_defaults(TrainConfig().bounds())
    parser = add_command(subparsers, common, "train-allocator", help="train the workload allocator",
                         run=run, description=DESCRIPTION, summarize=summarize)
    parser.add_argument("--hpm", type=Path, required=True, default=argparse.SUPPRESS,
                        help="hpm.json or a fit-hpm artifact folder")
    # Options are absent unless given, so that for_team fills in the team-size defaults.
    add_settings_options(parser, TrainConfig, defaults={name: BY_TEAM_SIZE for name in sized})
    parser.add_argument("--eval-states", type=int, default=10_000, help="random states in the final evaluation")
    parser.add_argument("--allow-degenerate", action="store_true",
                        help="train on an HPM whose fit is flagged degenerate (refused otherwise)")


def config_from_args(args: argparse.Namespace):
    """TrainConfig.for_team with the team size and every option given; the
    common --seed is the training seed."""
    from allocator.train import TrainConfig

    with option_errors(TrainConfig):
        return TrainConfig.for_team(**settings_values(TrainConfig, args), seed=args.seed)


def run(args: argparse.Namespace) -> Path:
    from allocator.team import load_team_model
    from allocator.train import train_allocator_artifact
    from hpm_fit.degenerate import refuse_degenerate
    from mocas_tools.progress import is_quiet

    refuse_degenerate(load_team_model(args.hpm).hpm, f"--hpm {args.hpm}", allow=args.allow_degenerate)
    return train_allocator_artifact(args.hpm, config_from_args(args), args.root,
                                    eval_states=args.eval_states, force=args.force,
                                    show_progress=not is_quiet())


def summarize(artifact: Path) -> list[str]:
    """What train-allocator shows before its path, read from the artifact."""
    from allocator.evaluate import summary_lines
    from allocator.train import EVAL_FILE

    from mocas_tools.artifacts import run_record

    info = json.loads((artifact / "manifest.json").read_text()).get("info", {})
    run = run_record(artifact).get("info", {})
    reached = info.get("steps_to_99_percent_of_oracle")
    lines = [f"{info.get('algorithm', 'ppo')}, {info.get('codec', 'index')} codec: trained in "
             f"{run.get('train_seconds', float('nan')):.0f} s ({run.get('train_cpu_seconds', float('nan')):.0f} "
             "s CPU)",
             "training curve at >= 0.99 of the oracle " + (f"from step {reached:,}" if reached is not None
                                                          else "never")]
    return lines + summary_lines(json.loads((artifact / EVAL_FILE).read_text()))
