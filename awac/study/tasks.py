"""Tasks A-H of the paper's team study (Table I), as protocols a whole batch of
teams runs through at once.

Each task is `sets_per_task` sets of 100 s. Between two sets the task's
sessions run: IS collects every operator's ISA answer about the set just done,
PS the APM's prediction of it; the controller proposes the next cameras per
operator from exactly those (an IS-only task never passes the APM's output,
a PS-only task never the ISA answers); with AS, each operator who would
receive cameras accepts or rejects, and the change happens only when every
receiver accepts. Task A keeps the equal split; Task B keeps the split the two
operators agree on before the task (the consensus step: each states the load
they feel able to carry, and the split closest to both statements is taken).
Table I marks B with AS: its approval is that agreement, since nothing is
proposed between its sets.

Every random quantity is drawn for every set of every task, used or not, from
streams keyed by (seed, purpose, task): what one task's sessions report never
shifts another's draws, and a change of the confusion matrix cannot reach a
task without PS.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from allocator.allocations import AllocationBounds
from awac.study.operators import Operators, StudyParams, drift_sd_over_set


@dataclass(frozen=True)
class TaskProtocol:
    name: str
    fixed: bool               # no change between sets
    consensus: bool           # the split is agreed before the task
    isa_session: bool         # IS
    prediction_session: bool  # PS
    approval_session: bool    # AS

    @property
    def sessions(self) -> str:
        parts = [label for label, on in (("IS", self.isa_session), ("PS", self.prediction_session),
                                         ("AS", self.approval_session)) if on]
        if self.consensus:
            parts.insert(0, "consensus")
        if self.fixed and not self.consensus:
            parts.insert(0, "fixed")
        return "+".join(parts)


# Table I of the paper.
TASKS: dict[str, TaskProtocol] = {
    "A": TaskProtocol("A", fixed=True, consensus=False, isa_session=False, prediction_session=False, approval_session=False),
    "B": TaskProtocol("B", fixed=True, consensus=True, isa_session=False, prediction_session=False, approval_session=True),
    "C": TaskProtocol("C", fixed=False, consensus=False, isa_session=True, prediction_session=False, approval_session=True),
    "D": TaskProtocol("D", fixed=False, consensus=False, isa_session=True, prediction_session=False, approval_session=False),
    "E": TaskProtocol("E", fixed=False, consensus=False, isa_session=False, prediction_session=True, approval_session=True),
    "F": TaskProtocol("F", fixed=False, consensus=False, isa_session=False, prediction_session=True, approval_session=False),
    "G": TaskProtocol("G", fixed=False, consensus=False, isa_session=True, prediction_session=True, approval_session=True),
    "H": TaskProtocol("H", fixed=False, consensus=False, isa_session=True, prediction_session=True, approval_session=False),
}
TASK_NAMES = tuple(TASKS)

# Stream numbers, one per purpose, so that adding a use never shifts another.
STREAM_OPERATORS, STREAM_ORDER, STREAM_DRIFT, STREAM_SCORE = 1, 2, 3, 4
STREAM_ISA, STREAM_APM, STREAM_APPROVAL, STREAM_CONSENSUS = 5, 6, 7, 8


def stream(seed: int, purpose: int, *keys: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, purpose, *keys]))


def bounds_of(params: StudyParams) -> AllocationBounds:
    return AllocationBounds(params.operators_per_team, params.cameras, params.min_cameras,
                            params.max_cameras)


@dataclass
class TaskRun:
    """What happened in one task, for every team. Arrays are (teams, sets,
    operators) unless noted; NaN where the task's sessions did not collect it."""

    task: str
    cameras: np.ndarray        # held during each set
    latent: np.ndarray         # true CWL in each set
    scores: np.ndarray         # each operator's set score
    isa: np.ndarray            # IS answers (NaN without IS)
    objective: np.ndarray      # PS objective CWL (NaN without PS)
    sensor_failed: np.ndarray  # (teams, sets, operators) bool, whether PS ran or not
    proposed: np.ndarray       # (teams, sets - 1, operators): the proposal after each set (fixed tasks: the same cameras)
    approved: np.ndarray       # (teams, sets - 1) bool: the proposal was applied

    @property
    def team_score(self) -> np.ndarray:
        """(teams,) the team's mission score over the whole task."""
        return self.scores.sum(axis=(1, 2))


def consensus_split(operators: Operators, bounds: AllocationBounds, rng: np.random.Generator) -> np.ndarray:
    """Task B's agreed split: the feasible allocation closest (least squares) to
    what each operator says they can carry (their true capacity plus an error
    of self-assessment)."""
    stated = operators.capacity_cameras() + rng.normal(0.0, operators.params.consensus_sd,
                                                       size=operators.shape)
    candidates = bounds.enumerate()  # (K, operators)
    distance = ((candidates[None, :, :] - stated[:, None, :]) ** 2).sum(axis=-1)
    return candidates[distance.argmin(axis=1)]


def run_task(protocol: TaskProtocol, operators: Operators, controller, tasks_done: np.ndarray,
             seed: int, task_key: int) -> TaskRun:
    """All teams through one task. `tasks_done` (teams,) counts the tasks each
    team did before this one (its practice)."""
    params: StudyParams = operators.params
    bounds = bounds_of(params)
    teams, operators_per_team = operators.shape
    sets = params.sets_per_task
    rng_drift = stream(seed, STREAM_DRIFT, task_key)
    rng_score = stream(seed, STREAM_SCORE, task_key)
    rng_isa = stream(seed, STREAM_ISA, task_key)
    rng_apm = stream(seed, STREAM_APM, task_key)
    rng_approval = stream(seed, STREAM_APPROVAL, task_key)
    rng_consensus = stream(seed, STREAM_CONSENSUS, task_key)
    drift_sd = drift_sd_over_set(params.cohort, params.set_s)

    shape = (teams, sets, operators_per_team)
    record = {name: np.full(shape, np.nan) for name in ("latent", "scores", "isa", "objective")}
    cameras_held = np.zeros(shape, dtype=np.int64)
    sensor_failed = np.zeros(shape, dtype=bool)
    proposed = np.full((teams, max(sets - 1, 0), operators_per_team), -1, dtype=np.int64)
    approved = np.zeros((teams, max(sets - 1, 0)), dtype=bool)

    equal = np.broadcast_to(bounds.equal_split(), (teams, operators_per_team)).copy()
    agreed = consensus_split(operators, bounds, rng_consensus)  # drawn for every task alike
    cameras = agreed if protocol.consensus else equal
    practice = np.asarray(tasks_done, dtype=np.float64)[:, None]

    state = rng_drift.normal(0.0, params.state_sd, size=(teams, operators_per_team))
    for set_index in range(sets):
        drift = rng_drift.normal(0.0, drift_sd, size=(teams, operators_per_team))
        latent = operators.latent(cameras, state + drift)
        scores = operators.set_score(cameras, latent, practice, rng_score)
        isa = operators.isa_answer(latent, rng_isa)
        objective, failed = operators.apm_prediction(latent, rng_apm)
        cameras_held[:, set_index] = cameras
        record["latent"][:, set_index] = latent
        record["scores"][:, set_index] = scores
        sensor_failed[:, set_index] = failed
        if protocol.isa_session:
            record["isa"][:, set_index] = isa
        if protocol.prediction_session:
            record["objective"][:, set_index] = objective
        if set_index == sets - 1:
            break
        if protocol.fixed:
            proposal = cameras.copy()
        else:
            proposal = np.asarray(controller.propose(
                objective if protocol.prediction_session else None,
                isa if protocol.isa_session else None,
                cameras.copy()), dtype=np.int64)
        delta = proposal - cameras
        accepts = operators.approves(latent, delta, rng_approval)  # drawn in every task alike
        if protocol.approval_session and not protocol.fixed:
            receivers = delta > 0
            applied = np.all(accepts | ~receivers, axis=1)
        else:
            applied = np.ones(teams, dtype=bool)
        proposed[:, set_index] = proposal
        approved[:, set_index] = applied
        cameras = np.where(applied[:, None], proposal, cameras)

    return TaskRun(task=protocol.name, cameras=cameras_held, latent=record["latent"],
                   scores=record["scores"], isa=record["isa"], objective=record["objective"],
                   sensor_failed=sensor_failed, proposed=proposed, approved=approved)
