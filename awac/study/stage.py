"""The study stage: the paper's team experiment (Tasks A-H) replayed in
simulation, with a power analysis, to ROOT/reports/study-<fingerprint>/ (or
--out DIR): the simulated Tables S1 and S3 (table_s1.csv, table_s3.csv),
numbers.json with `awac reproduce`'s keys, per-set records (sets.csv), the
power analysis (power.csv, power.json), figures and report.md. Its settings
are `StudySettings`, `awac.study.operators.StudySessions` and `StudyPower`;
``awac study`` and ``awac.stages.study`` are derived from them
(`mocas_tools.stage`)."""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, fields
from pathlib import Path

from awac.study.operators import StudySessions
from mocas_tools.settings import SettingError, check_settings, setting
from mocas_tools.stage import Output, Seed, Stage

NAME = "study"
# Bump when the simulation or numbers.json's meaning changes.
STAGE_VERSION = 1

DESCRIPTION = """\
Simulate the paper's team study: teams of two operators drawn from the
synthetic cohort's generative model run Tasks A-H (Table I: fixed, consensus,
IS, PS, IS+PS, each with and without the approval session) in a random order,
three 100 s sets each, with the AWAC deciding between sets from what the
task's sessions report. Without --allocator the AWAC is the allocator
package's exact oracle on the HPM (--planner one-step: its greedy one-camera
move); without --hpm the HPM is the synthetic model's truth. Writes the
simulated Tables S1-S4 beside the paper's, numbers.json with awac reproduce's
keys, a power analysis (teams needed for p < .05) and report.md."""


def _counts(text: str) -> tuple[int, ...]:
    """--power-teams as typed: comma-separated team counts."""
    try:
        return tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated team counts, "
                                         "e.g. 8,16,32") from err


@dataclass(kw_only=True)
class StudySettings:
    """The study's size, its inputs and how the AWAC decides."""

    teams: int = setting(16, "teams in the study (the paper had 16)")
    out: Path | None = setting(None, "output folder (default: ROOT/reports/study-<fingerprint>)",
                               nullable=True)
    allocator: str | None = setting(None, "a train-allocator artifact folder or zoo policy name: "
                                    "the trained policy decides (default: the exact oracle on "
                                    "the HPM)", nullable=True)
    hpm: Path | None = setting(None, "an hpm.json or fit-hpm artifact folder (default: the "
                               "synthetic model's truth)", nullable=True)
    allow_degenerate: bool = setting(False, "plan with an --hpm whose fit is flagged degenerate "
                                     "(refused otherwise)")
    # Its choices are the registered allocation methods (plugins' too), known at run time.
    planner: str = setting("oracle", "without --allocator: the exact oracle, the greedy best "
                           "one-camera move (one-step), or another registered allocation method")
    confusion: Path | None = setting(None, "fit-apm's metrics.json (or its artifact folder): the "
                                     "APM's out-of-fold confusion_matrix (default: a documented "
                                     "plausible one)", nullable=True)
    alpha: float | None = setting(None, "HPM weight of the objective CWL (default: the HPM's)",
                                  nullable=True, minimum=0)
    beta: float | None = setting(None, "HPM weight of the subjective CWL (default: the HPM's)",
                                 nullable=True, minimum=0)

    def __post_init__(self) -> None:
        from awac.study.controllers import planner_names
        from awac.study.run import MIN_TEAMS

        check_settings(self, NAME)
        if self.teams < MIN_TEAMS:
            raise SettingError("teams", self.teams, f"need at least {MIN_TEAMS} (the friendship "
                               "test compares Teams 1, 7, 8, 9, 10 with the rest)", NAME)
        if self.planner not in planner_names():
            raise SettingError("planner", self.planner,
                               f"expected one of {', '.join(planner_names())}", NAME)


@dataclass(kw_only=True)
class StudyPower:
    """The power analysis and the large-sample sensitivity runs."""

    power_teams: tuple[int, ...] = setting((8, 16, 24, 32, 48, 64, 96, 128),
                                           "team counts to simulate (comma-separated)",
                                           parse=_counts)
    power_replicates: int = setting(200, "studies per team count", minimum=10)
    power: bool = setting(True, "run the power analysis")
    sensitivity: bool = setting(True, "run the large-sample sensitivity runs")

    def __post_init__(self) -> None:
        from awac.study.run import MIN_TEAMS

        check_settings(self, NAME)
        if self.power and (not self.power_teams or min(self.power_teams) < MIN_TEAMS):
            raise SettingError("power_teams", ",".join(map(str, self.power_teams)),
                               f"each count must be >= {MIN_TEAMS}", NAME)


def build_study(settings: StudySettings, sessions: StudySessions, power: StudyPower,
                seed: Seed, output: Output) -> Path:
    """Build (or reuse) the study artifact of these settings; its path."""
    from awac.study.controllers import load_team, planner_controller, policy_controller
    from awac.study.inputs import load_confusion, require_policy_hpm
    from awac.study.operators import StudyParams
    from awac.study.sensitivity import SENSITIVITY_TEAMS
    from awac.study.tasks import bounds_of
    from hpm_fit.degenerate import refuse_degenerate
    from mocas_tools.artifacts import Artifact, build, plan, refuse_foreign_folder

    changes = {field.name: getattr(sessions, field.name) for field in fields(sessions)}
    if settings.confusion is not None:
        changes["confusion"] = load_confusion(settings.confusion)
    params = StudyParams(**changes)
    team = load_team(settings.hpm, params.cohort, settings.alpha, settings.beta)
    degenerate = refuse_degenerate(team.hpm, f"--hpm {settings.hpm}",
                                   allow=settings.allow_degenerate)
    bounds = bounds_of(params)
    inputs = {"hpm": team.hpm_fingerprint}
    if settings.allocator is not None:
        controller, inputs["allocator"] = policy_controller(settings.allocator, team, bounds)
        if settings.hpm is not None:
            require_policy_hpm(settings.allocator, settings.hpm, team)
    else:
        controller = planner_controller(settings.planner, team, bounds, seed.seed)
    stage_params = {
        "teams": settings.teams, "seed": seed.seed, "controller": controller.name,
        "hpm_weights": [team.hpm.alpha, team.hpm.beta], "study": params.to_json(),
        "power": None if not power.power else {"teams": sorted(set(power.power_teams)),
                                               "replicates": power.power_replicates},
        "sensitivity": None if not power.sensitivity else SENSITIVITY_TEAMS,
    }
    if settings.out is not None:
        refuse_foreign_folder(Path(settings.out), NAME)
        artifact = Artifact(path=Path(settings.out), stage=NAME, stage_version=STAGE_VERSION,
                            params=stage_params, inputs=inputs)
    else:
        artifact = plan(Path(output.root) / "reports", "study", NAME, STAGE_VERSION,
                        stage_params, inputs)
    what = describe_study(settings, seed.seed, params, team, controller.name, degenerate)
    fill = _filler(settings, power, seed.seed, params, controller, team, bounds, what)
    return build(artifact, fill, force=output.force)


def describe_study(settings: StudySettings, seed: int, params, team, controller: str,
                   degenerate: dict) -> dict[str, str]:
    """What report.md says was run: the AWAC, the HPM, the APM, the sessions."""
    from hpm_fit.degenerate import reason_codes

    hpm = team.hpm
    return {
        "teams": str(settings.teams), "seed": str(seed),
        "AWAC": (f"trained policy {settings.allocator}" if settings.allocator is not None else
                 ("the allocator's exact oracle on the HPM" if controller == "oracle" else
                  "the allocator's greedy best one-camera move on the HPM"
                  if controller == "greedy-1" else
                  f"the allocation method {controller} on the HPM")),
        "HPM": (str(settings.hpm) if settings.hpm is not None else "the synthetic model's truth "
                "(truth.json's mu, sigma, cwl_per_camera; peaks scaled to 1)")
               + f", alpha = {hpm.alpha:g}, beta = {hpm.beta:g}"
               + (f", fitted from the {' and '.join(hpm.sources)} source only"
                  if len(hpm.sources) == 1 else "")
               + ("".join(f"; its {name} fit is flagged degenerate "
                          f"({reason_codes(reasons)}), used under "
                          "--allow-degenerate" for name, reasons in degenerate.items())),
        "APM confusion matrix": (str(settings.confusion) if settings.confusion is not None
                                 else "the documented default")
                                + f" {[list(row) for row in params.confusion]}",
        "sessions": (f"false ISA share {params.false_isa_share:g}, sensor failure "
                     f"{params.sensor_failure:g}, approval {params.approval:g} (sensitivity "
                     f"{params.approval_sensitivity:g}), consensus sd {params.consensus_sd:g}, "
                     f"task-to-task state sd {params.state_sd:g}, practice "
                     f"{params.practice_per_task:g}, robot speed {params.robot_speed} mm/s, "
                     f"objects {params.object_rate:.2f} per camera-minute at 100 mm/s"),
    }


def _filler(settings: StudySettings, power: StudyPower, seed: int, params, controller, team,
            bounds, what: dict[str, str]):
    """What writes the artifact's files: simulate, analyse power, report."""
    from awac.study.power import power_analysis
    from awac.study.report import write_study
    from awac.study.run import simulate_study, study_entries, study_results
    from awac.study.sensitivity import sensitivity_runs
    from awac.study.tasks import TASK_NAMES
    from mocas_tools.progress import status

    def fill(writer) -> None:
        status(f"study: {settings.teams} teams x {len(TASK_NAMES)} tasks, "
               f"AWAC = {controller.name}")
        result = simulate_study(params, controller, settings.teams, seed)
        results = study_results(result)
        entries = study_entries(result, results)
        power_result = (power_analysis(params, controller, seed, power.power_teams,
                                       power.power_replicates) if power.power else None)
        sensitivity = None if not power.sensitivity else sensitivity_runs(
            params, controller, team, bounds, seed,
            trained_policy=settings.allocator is not None)
        writer.info.update(write_study(writer.folder, result, entries, power_result,
                                       sensitivity, what, results))
        writer.info["controller"] = controller.name

    return fill


def summary_lines(path: Path) -> list[str]:
    """How many of the paper's findings the simulation reproduces, from the manifest."""
    from mocas_tools.artifacts import MANIFEST

    info = json.loads((path / MANIFEST).read_text()).get("info", {})
    reproduced = len(info["findings_reproduced"])
    total = reproduced + len(info["findings_not_reproduced"])
    return [f"study: {reproduced} of {total} of the paper's findings reproduced (see report.md)"]


STAGE = Stage(NAME, (StudySettings, StudySessions, StudyPower, Seed, Output), build=build_study,
              help="the paper's team study (Tasks A-H) simulated, with a power analysis",
              description=DESCRIPTION, summarize=summary_lines)
