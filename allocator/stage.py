"""The allocator's two stages. train-allocator: an HPM to a trained
allocator, ROOT/checkpoints/allocator/allocator-<fingerprint>/ (its settings:
`TrainInputs` and `allocator.train.TrainSettings`). evaluate: a trained
allocator against every baseline, ROOT/reports/evaluate-<fingerprint>/
(`EvaluateSettings`). ``awac train-allocator``, ``awac evaluate`` and
``awac.stages.train_allocator``/``evaluate`` are derived from them
(`mocas_tools.stage`)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from allocator.evaluate import STATES, check_states
from allocator.train import EVAL_FILE, TrainSettings
from mocas_tools.settings import SettingError, check_settings, setting
from mocas_tools.stage import Output, Seed, Stage

# --- train-allocator -----------------------------------------------------------------

TRAIN_DESCRIPTION = """\
Train the affective workload allocator: stable-baselines3 PPO (or --algo a2c) on
the paper's environment (n operators share W cameras; the state is each
operator's objective and subjective CWL and cameras; an action picks the next
feasible allocation, through an action codec), built from an HPM (an hpm.json
or a fit-hpm artifact folder). Writes
ROOT/checkpoints/allocator/allocator-<fingerprint>/ with policy.pt + policy.json
(pickle-free inference), <algo>.zip, training_curve.csv (ratio to the exact
oracle over training), hpm.json (the HPM it was trained on) and eval.json
(every method on --eval-states random states, rmANOVA and paired t-tests).

--timesteps defaults by team size to the steps measured to reach 0.99 of the
oracle for that team size (docs/allocator.md). The default reward is dense
(the change in P_team): the paper's sparse reward (0.33 when P_team rises) pays
the same for any improvement, so it does not lead to the best allocation."""


@dataclass(kw_only=True)
class TrainInputs:
    """What a train-allocator run reads, and how it is evaluated."""

    hpm: Path = setting(help="hpm.json or a fit-hpm artifact folder")
    eval_states: int = setting(STATES, "random states in the final evaluation")
    allow_degenerate: bool = setting(False, "train on an HPM whose fit is flagged degenerate "
                                     "(refused otherwise)")

    def __post_init__(self) -> None:
        check_settings(self, "train-allocator")
        check_states(self.eval_states, "eval_states")


def train_allocator(inputs: TrainInputs, settings: TrainSettings, output: Output) -> Path:
    """Build (or reuse) the train-allocator artifact: the settings with their
    team-size defaults (`TrainConfig.from_settings`), trained on the HPM
    unless it is degenerate and not allowed; its path."""
    from allocator.team import load_team_model
    from allocator.train import TrainConfig, train_allocator_artifact
    from hpm_fit.degenerate import refuse_degenerate
    from mocas_tools.progress import is_quiet

    team = load_team_model(inputs.hpm)   # loaded once: checked here, trained on below
    refuse_degenerate(team.hpm, f"--hpm {inputs.hpm}", allow=inputs.allow_degenerate)
    return train_allocator_artifact(team, TrainConfig.from_settings(settings), output.root,
                                    eval_states=inputs.eval_states, force=output.force,
                                    show_progress=not is_quiet())


def train_summary_lines(artifact: Path) -> list[str]:
    """What train-allocator shows before its path, read from the artifact."""
    from allocator.evaluate import summary_lines
    from mocas_tools.artifacts import MANIFEST, run_record

    info = json.loads((artifact / MANIFEST).read_text()).get("info", {})
    run = run_record(artifact).get("info", {})   # the seconds: this run's, not the artifact's
    reached = info.get("steps_to_99_percent_of_oracle")
    lines = [f"{info.get('algorithm', 'ppo')}, {info.get('codec', 'index')} codec: trained in "
             f"{run.get('train_seconds', float('nan')):.0f} s "
             f"({run.get('train_cpu_seconds', float('nan')):.0f} s CPU)",
             "training curve at >= 0.99 of the oracle "
             + (f"from step {reached:,}" if reached is not None else "never")]
    return lines + summary_lines(json.loads((artifact / EVAL_FILE).read_text()))


TRAIN_ALLOCATOR = Stage("train-allocator", (TrainInputs, TrainSettings, Output),
                        build=train_allocator, help="train the workload allocator",
                        description=TRAIN_DESCRIPTION, summarize=train_summary_lines)

# --- evaluate ------------------------------------------------------------------------

EVALUATE_NAME = "evaluate"
# 2: eval.json names the learned method by its algorithm and lists learned_methods.
EVALUATE_VERSION = 2

EVALUATE_DESCRIPTION = """\
Evaluate a trained allocator (a train-allocator artifact folder): for --states
random initial states, the trained policy (named by its algorithm, e.g. ppo)
and every registered baseline (random feasible, fixed equal split, greedy
one-camera moves, the exact oracle) each pick the next allocation, and the
predicted P_team is recorded. Writes ROOT/reports/evaluate-<fingerprint>/eval.json:
mean and sd per method, ratios to the oracle, the repeated-measures ANOVA
across methods and Bonferroni-corrected paired t-tests (pingouin)."""


@dataclass(kw_only=True)
class EvaluateSettings:
    """What an evaluate run scores, against which HPM, on how many states."""

    allocator: str | Path = setting(help="a train-allocator artifact folder, or a zoo policy "
                                    "name (with --hpm)", parse=str, metavar="ALLOCATOR")
    states: int = setting(STATES, "random initial states")
    hpm: Path | None = setting(None, "score against this HPM instead of the one the allocator "
                               "was trained on", nullable=True)

    def __post_init__(self) -> None:
        check_settings(self, EVALUATE_NAME)
        check_states(self.states)


def evaluate(settings: EvaluateSettings, seed: Seed, output: Output) -> Path:
    """Build (or reuse) the evaluate report of the allocator; its path."""
    from allocator.evaluate import evaluate_methods
    from allocator.policy import load_policy
    from allocator.team import load_team_model
    from allocator.train import HPM_COPY
    from mocas_tools.artifacts import MANIFEST, build, plan
    from mocas_tools.progress import status

    folder, hpm = Path(settings.allocator), settings.hpm  # hpm None: the one it was trained on
    if not folder.is_dir() and hpm is None:
        raise SettingError("allocator", str(settings.allocator), "not a train-allocator "
                           "folder; a zoo policy carries no HPM, so give the one to score "
                           "against as hpm")
    policy = load_policy(settings.allocator)
    manifest_path = folder / MANIFEST
    # A train-allocator artifact is named by its own fingerprint; anything else by its weights.
    allocator_fingerprint = (json.loads(manifest_path.read_text())["fingerprint"]
                             if manifest_path.is_file() else policy.fingerprint())
    team = load_team_model(hpm if hpm is not None else folder / HPM_COPY)
    trained_on = policy.config.get("hpm_fingerprint")
    if hpm is not None and trained_on not in (None, team.hpm_fingerprint):
        # --hpm is an explicit override (scoring a policy in another world), so
        # it is allowed; it is said, and recorded in the manifest's info.
        status(f"evaluate: scoring against --hpm {hpm} (fingerprint {team.hpm_fingerprint}), "
               f"not the HPM the allocator was trained on ({trained_on})")
    artifact = plan(Path(output.root) / "reports", "evaluate", EVALUATE_NAME, EVALUATE_VERSION,
                    {"states": settings.states, "seed": seed.seed},
                    {"allocator": allocator_fingerprint, "hpm": team.hpm_fingerprint})

    def fill(writer) -> None:
        name = policy.algorithm
        document = evaluate_methods(team, policy.bounds, {name: policy.allocate},
                                    settings.states, seed=seed.seed)
        (writer.folder / EVAL_FILE).write_text(json.dumps(document, indent=2, allow_nan=False)
                                               + "\n")
        writer.info.update({f"{name}_ratio_to_oracle": document[f"{name}_ratio_to_oracle"],
                            f"{name}_beats_random": document[f"{name}_beats_random"],
                            "allocator_trained_on_hpm": trained_on})

    return build(artifact, fill, force=output.force)


def evaluate_summary_lines(artifact: Path) -> list[str]:
    """What evaluate shows before its path, read from the report's eval.json."""
    from allocator.evaluate import summary_lines

    return summary_lines(json.loads((artifact / EVAL_FILE).read_text()))


EVALUATE = Stage(EVALUATE_NAME, (EvaluateSettings, Seed, Output), build=evaluate,
                 help="evaluate a trained allocator against the baselines",
                 description=EVALUATE_DESCRIPTION, summarize=evaluate_summary_lines)
