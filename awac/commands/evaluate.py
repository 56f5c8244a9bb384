"""`awac evaluate`: a trained allocator against every baseline on random states."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from awac.cli import add_command

DESCRIPTION = """\
Evaluate a trained allocator (a train-allocator artifact folder): for --states
random initial states, the trained policy (named by its algorithm, e.g. ppo)
and every registered baseline (random feasible, fixed equal split, greedy
one-camera moves, the exact oracle) each pick the next allocation, and the
predicted P_team is recorded. Writes ROOT/reports/evaluate-<fingerprint>/eval.json:
mean and sd per method, ratios to the oracle, the repeated-measures ANOVA
across methods and Bonferroni-corrected paired t-tests (pingouin)."""

STAGE = "evaluate"
# 2: eval.json names the learned method by its algorithm and lists learned_methods.
STAGE_VERSION = 2


def register(subparsers, common: argparse.ArgumentParser) -> None:
    parser = add_command(subparsers, common, "evaluate", help="evaluate a trained allocator against the baselines",
                         run=run, description=DESCRIPTION, summarize=summarize)
    parser.add_argument("--allocator", required=True, default=argparse.SUPPRESS,
                        help="a train-allocator artifact folder, or a zoo policy name (with --hpm)")
    parser.add_argument("--states", type=int, default=10_000, help="random initial states")
    parser.add_argument("--hpm", type=Path, default=argparse.SUPPRESS,
                        help="score against this HPM instead of the one the allocator was trained on")


def run(args: argparse.Namespace) -> Path:
    from allocator.evaluate import check_states, evaluate_methods
    from allocator.policy import load_policy
    from allocator.team import load_team_model
    from allocator.train import EVAL_FILE, HPM_COPY
    from mocas_tools.artifacts import build, plan
    from mocas_tools.errors import InputError
    from mocas_tools.progress import status

    check_states(args.states)
    folder = Path(args.allocator)
    hpm = getattr(args, "hpm", None)  # absent: the HPM the allocator was trained on
    if not folder.is_dir() and hpm is None:
        raise InputError(f"--allocator {args.allocator}: not a train-allocator folder; a zoo policy "
                         "carries no HPM, so give the one to score against with --hpm")
    policy = load_policy(args.allocator)
    manifest_path = folder / "manifest.json"
    # A train-allocator artifact is named by its own fingerprint; anything else by its weights.
    allocator_fingerprint = (json.loads(manifest_path.read_text())["fingerprint"]
                             if manifest_path.is_file() else policy.fingerprint())
    hpm_path = hpm if hpm is not None else folder / HPM_COPY
    team = load_team_model(hpm_path)
    trained_on = policy.config.get("hpm_fingerprint")
    if hpm is not None and trained_on not in (None, team.hpm_fingerprint):
        # --hpm is an explicit override (scoring a policy in another world), so
        # it is allowed; it is said, and recorded in the manifest's info.
        status(f"evaluate: scoring against --hpm {hpm} (fingerprint {team.hpm_fingerprint}), "
               f"not the HPM the allocator was trained on ({trained_on})")
    artifact = plan(Path(args.root) / "reports", "evaluate", STAGE, STAGE_VERSION,
                    {"states": args.states, "seed": args.seed},
                    {"allocator": allocator_fingerprint, "hpm": team.hpm_fingerprint})

    def fill(writer) -> None:
        name = policy.algorithm
        document = evaluate_methods(team, policy.bounds, {name: policy.allocate}, args.states,
                                    seed=args.seed)
        (writer.folder / EVAL_FILE).write_text(json.dumps(document, indent=2, allow_nan=False) + "\n")
        writer.info.update({f"{name}_ratio_to_oracle": document[f"{name}_ratio_to_oracle"],
                            f"{name}_beats_random": document[f"{name}_beats_random"],
                            "allocator_trained_on_hpm": trained_on})

    return build(artifact, fill, force=args.force)


def summarize(artifact: Path) -> list[str]:
    """What evaluate shows before its path, read from the report's eval.json."""
    from allocator.evaluate import summary_lines
    from allocator.train import EVAL_FILE

    return summary_lines(json.loads((artifact / EVAL_FILE).read_text()))
