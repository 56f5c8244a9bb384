"""Simulated operators for the team study, drawn from the synthetic cohort's
generative model (mocas_tools.synthetic.CohortParams).

Every array here has shape (teams, operators): a whole study's teams go through
a task at once, so there is no Python loop over teams on the simulation path.

What an operator does in one 100 s set holding c cameras (docs/study.md):

- true CWL: L = a_c c + a_v v / 100 + u_p + s + d, with u_p the operator's own
  offset, s their state in this task (a shift of load from one task to the
  next, which IS and PS can see and a consensus before the task cannot) and
  d the mean of the cohort's within-trial drift over the set;
- score: abnormal objects appear at a rate per camera (the cohort's speed law,
  scaled to the paper's mission scores, `StudyParams.object_rate`); each is hit
  with a probability that follows a Yerkes-Dodson Gaussian of L around the
  operator's own optimum; false clicks (-3 each) grow past the optimum;
- ISA answer (IS): round(clip(isa_slope (L - isa_center) + b_p + noise)), or
  always 0, or inverted, for the cohort's share of false answerers;
- APM prediction (PS): the operator's true workload class (the cohort's class
  rule applied to their own L), each window's prediction drawn from a row of a
  confusion matrix, the set's objective CWL the mean predicted level (0..2);
  when the sensors fail in a set, every window's class is drawn uniformly;
- approval (AS): the probability to accept a proposed change rises with how
  much closer it brings their load to their optimum (a logistic model).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mocas_tools.errors import InputError
from mocas_tools.settings import check_settings, setting
from mocas_tools.synthetic.params import DEFAULT as DEFAULT_COHORT
from mocas_tools.synthetic.params import CohortParams

ISA_MODES = ("honest", "zero", "inverted")

# A plausible three-class APM (rows: true low/medium/high, columns: predicted),
# in counts as fit-apm's metrics.json writes them: about 70 % on the diagonal,
# confusions mostly with the neighbouring class, as Husformer reports on MOCAS
# with participant-grouped folds. `awac demo` passes the APM's measured one.
DEFAULT_CONFUSION = ((70, 22, 8), (18, 64, 18), (8, 22, 70))


def confusion_rows(confusion: Any, where: str = "confusion matrix") -> np.ndarray:
    """Row-normalised 3x3 confusion matrix (rows true, columns predicted)."""
    try:
        matrix = np.asarray(confusion, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(f"{where}: not a 3x3 matrix of numbers ({err})") from err
    if matrix.shape != (3, 3):
        raise InputError(f"{where}: expected a 3x3 matrix (rows true, columns predicted), "
                         f"got shape {matrix.shape}")
    if not np.all(np.isfinite(matrix)) or np.any(matrix < 0):
        raise InputError(f"{where}: entries must be finite and >= 0")
    with np.errstate(over="ignore"):  # an overflowing sum is refused just below
        totals = matrix.sum(axis=1, keepdims=True)
    if not np.all(np.isfinite(totals)):
        raise InputError(f"{where}: a row's counts overflow when summed (entries up to "
                         f"{matrix.max():.3g})")
    if np.any(totals <= 0):
        raise InputError(f"{where}: every true class (row) needs at least one count")
    return matrix / totals


# The robot speeds of the MOCAS sessions, mm/s.
ROBOT_SPEEDS = (100, 200, 300)


@dataclass(frozen=True, kw_only=True)
class StudySessions:
    """What shapes the simulated people and sessions that `awac study` takes
    as options (each one its --option, `awac.study.stage`)."""

    false_isa: float | None = setting(None, "share of operators answering ISA falsely "
                                      "(default: the cohort's)", nullable=True,
                                      minimum=0, maximum=1)
    sensor_failure: float = setting(0.05, "per operator and set: the APM sees only noise",
                                    minimum=0, maximum=1)
    approval: float = setting(0.8, "AS: chance to accept a change that leaves the load as it is",
                              above=0, below=1)
    approval_sensitivity: float = setting(3.0, "AS: logit gained per optimum width the change "
                                          "brings the load closer")
    consensus_sd: float = setting(0.75, "Task B: error (cameras) of an operator's self-assessed "
                                  "capacity", minimum=0)
    # Gives Task A the paper's spread (docs/study.md).
    state_sd: float = setting(0.15, "sd (latent units) of an operator's change of load from one "
                              "task to the next", minimum=0)
    # Why the task order is randomised.
    practice_per_task: float = setting(0.01, "hit-probability gain per task already done",
                                       minimum=0, below=0.1, flag="practice",
                                       metavar="PRACTICE")
    robot_speed: int = setting(300, "robot speed, mm/s (the paper: about 300)",
                               choices=ROBOT_SPEEDS)

    def __post_init__(self) -> None:
        check_settings(self, "study")


@dataclass(frozen=True)
class StudyParams(StudySessions):
    """Everything that shapes the simulated study besides the allocator and HPM:
    the sessions' options (`StudySessions`) and the study's design."""

    cohort: CohortParams = DEFAULT_COHORT
    operators_per_team: int = 2
    cameras: int = 6                 # six robots, as in the paper
    min_cameras: int = 1
    max_cameras: int = 5             # "one operator can monitor up to five cameras"
    sets_per_task: int = 3
    set_s: float = 100.0
    window_s: float = 10.0           # APM windows per set = set_s / window_s
    objects_per_camera_per_min: float | None = None  # at 100 mm/s; None: calibrated to the paper's Task A
    paper_task_a_score: float = 372.25  # the paper's mean Task A mission score (Sec. V-A)
    confusion: tuple[tuple[float, ...], ...] = DEFAULT_CONFUSION

    def __post_init__(self) -> None:
        super().__post_init__()
        checks = [
            ("operators_per_team", self.operators_per_team >= 2, "needs at least 2 operators"),
            ("sets_per_task", self.sets_per_task >= 2, "must be >= 2 (the AWAC decides between sets)"),
            ("set_s", self.set_s > 0, "must be > 0"),
            ("window_s", 0 < self.window_s <= self.set_s, "must be in (0, set_s]"),
            ("paper_task_a_score", self.paper_task_a_score > 0, "must be > 0"),
        ]
        if self.objects_per_camera_per_min is not None:
            checks.append(("objects_per_camera_per_min", self.objects_per_camera_per_min > 0, "must be > 0"))
        for name in ("set_s", "window_s", "paper_task_a_score"):
            if not math.isfinite(getattr(self, name)):
                raise InputError(f"study parameter {name}={getattr(self, name)!r}: must be a finite number")
        for name, ok, problem in checks:
            if not ok:
                raise InputError(f"study parameter {name}={getattr(self, name)!r}: {problem}")
        lowest = self.operators_per_team * self.min_cameras
        highest = self.operators_per_team * self.max_cameras
        if not (0 <= self.min_cameras <= self.max_cameras and lowest <= self.cameras <= highest):
            raise InputError(f"cameras={self.cameras} cannot be split among {self.operators_per_team} "
                             f"operators with {self.min_cameras}..{self.max_cameras} each")
        confusion_rows(self.confusion)

    @property
    def false_isa_share(self) -> float:
        return self.cohort.false_isa_share if self.false_isa is None else self.false_isa

    @property
    def object_rate(self) -> float:
        """Abnormal objects per camera and minute at 100 mm/s.

        The cohort's MOCAS rate gives a team ~50 points a task, where the
        paper's teams scored 372.25 in Task A; with few objects the -3 false
        clicks dominate the score's noise. Unless set, the rate is chosen so an
        average team (offset 0, optimum and width at the population means,
        no drift) scores the paper's Task A mean at the equal split."""
        if self.objects_per_camera_per_min is not None:
            return self.objects_per_camera_per_min
        cohort = self.cohort
        minutes = self.set_s / 60.0
        share = self.cameras / self.operators_per_team
        latent = (cohort.latent_per_camera * share
                  + cohort.latent_per_100mm_s * self.robot_speed / 100.0)
        deviation = (latent - cohort.optimum_latent_mean) / cohort.width_latent_mean
        hit = cohort.detect_probability_max * math.exp(-0.5 * deviation ** 2)
        false_clicks = (cohort.false_clicks_per_min_base
                        + cohort.false_clicks_per_min_past_optimum * max(deviation, 0.0)) * minutes
        operator_sets = self.operators_per_team * self.sets_per_task
        hits_needed = self.paper_task_a_score / operator_sets + 3.0 * false_clicks
        speed_factor = (self.robot_speed / 100.0) ** cohort.objects_speed_exponent
        return hits_needed / (hit * share * minutes * speed_factor)

    @property
    def windows_per_set(self) -> int:
        return max(1, int(round(self.set_s / self.window_s)))

    @property
    def confusion_probabilities(self) -> np.ndarray:
        return confusion_rows(self.confusion)

    def replace(self, **changes: Any) -> StudyParams:
        return dataclasses.replace(self, **changes)

    def to_json(self) -> dict[str, Any]:
        document = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "cohort"}
        document["confusion"] = [list(map(float, row)) for row in self.confusion]
        document["cohort"] = self.cohort.to_json()
        return document


def drift_sd_over_set(cohort: CohortParams, set_s: float) -> float:
    """Sd of the mean of the cohort's OU drift over a set of set_s seconds.

    The drift is an Ornstein-Uhlenbeck process with stationary sd s and time
    constant tau; its mean over T seconds has variance
    s^2 (2 tau / T) (1 - (tau / T)(1 - exp(-T / tau))), so a 100 s set averages
    most of a 30 s drift away."""
    sd, tau = cohort.drift_sd, cohort.drift_tau_s
    if tau <= 0 or sd <= 0:
        return 0.0
    ratio = tau / set_s
    return sd * math.sqrt(2.0 * ratio * (1.0 - ratio * (1.0 - math.exp(-1.0 / ratio))))


@dataclass
class Operators:
    """The (teams, operators) traits of every simulated operator in a study."""

    offset: np.ndarray         # u_p, latent units
    optimum: np.ndarray        # mu_p, latent units
    width: np.ndarray          # sigma_p, latent units
    isa_bias: np.ndarray       # b_p, ISA units
    isa_mode: np.ndarray       # index into ISA_MODES
    params: StudyParams = field(repr=False)

    @property
    def shape(self) -> tuple[int, int]:
        return self.offset.shape  # type: ignore[return-value]

    # --- the true state ----------------------------------------------------------
    def latent(self, cameras: np.ndarray, drift: np.ndarray) -> np.ndarray:
        """True CWL L of each operator holding `cameras` in a set."""
        cohort = self.params.cohort
        return (cohort.latent_per_camera * cameras
                + cohort.latent_per_100mm_s * self.params.robot_speed / 100.0
                + self.offset + drift)

    def capacity_cameras(self) -> np.ndarray:
        """The (fractional) number of cameras that puts each operator at their optimum."""
        cohort = self.params.cohort
        return (self.optimum - self.offset
                - cohort.latent_per_100mm_s * self.params.robot_speed / 100.0) / cohort.latent_per_camera

    def hit_probability(self, latent: np.ndarray, tasks_done: np.ndarray) -> np.ndarray:
        cohort = self.params.cohort
        yerkes_dodson = np.exp(-((latent - self.optimum) ** 2) / (2.0 * self.width ** 2))
        practice = 1.0 + self.params.practice_per_task * tasks_done
        return np.clip(cohort.detect_probability_max * yerkes_dodson * practice, 0.0, 1.0)

    def set_score(self, cameras: np.ndarray, latent: np.ndarray, tasks_done: np.ndarray,
                  rng: np.random.Generator) -> np.ndarray:
        """Mission score of one set: hits (+1) minus 3 x false clicks."""
        cohort = self.params.cohort
        minutes = self.params.set_s / 60.0
        objects_per_camera = (self.params.object_rate * minutes
                              * (self.params.robot_speed / 100.0) ** cohort.objects_speed_exponent)
        objects = rng.poisson(objects_per_camera * cameras)
        hits = rng.binomial(objects, self.hit_probability(latent, tasks_done))
        past_optimum = np.clip((latent - self.optimum) / self.width, 0.0, None)
        false_click_rate = (cohort.false_clicks_per_min_base
                            + cohort.false_clicks_per_min_past_optimum * past_optimum) * minutes
        false_clicks = rng.poisson(false_click_rate)
        return (hits - 3 * false_clicks).astype(np.float64)

    # --- what the sessions report ---------------------------------------------------
    def isa_answer(self, latent: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The IS answer after a set (-2..2, integers)."""
        cohort = self.params.cohort
        felt = (cohort.isa_slope * (latent - cohort.isa_center) + self.isa_bias
                + rng.normal(0.0, cohort.isa_noise_sd, size=latent.shape))
        honest = np.clip(np.round(felt), -2, 2)
        return np.select([self.isa_mode == ISA_MODES.index("zero"),
                          self.isa_mode == ISA_MODES.index("inverted")],
                         [np.zeros_like(honest), -honest], honest)

    def true_class(self, latent: np.ndarray) -> np.ndarray:
        """The cohort's workload class rule applied to the operator's own load."""
        cohort = self.params.cohort
        load = 2.0 * (latent - cohort.latent_min) / (cohort.latent_max - cohort.latent_min)
        return np.where(load < cohort.class_low_below, 0, np.where(load < cohort.class_high_from, 1, 2))

    def apm_prediction(self, latent: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(objective CWL 0..2, sensor failed) for one set.

        The draws' count does not depend on the confusion matrix or the failures
        (inverse-CDF on a fixed block of uniforms), so changing either leaves
        every other random stream of the study as it was."""
        windows = self.params.windows_per_set
        uniforms = rng.random(latent.shape + (windows,))
        failed = rng.random(latent.shape) < self.params.sensor_failure
        rows = self.params.confusion_probabilities[self.true_class(latent)]  # (..., 3)
        rows = np.where(failed[..., None], 1.0 / 3.0, rows)
        cumulative = np.cumsum(rows, axis=-1)
        predicted = (uniforms[..., None] >= cumulative[..., None, :-1]).sum(axis=-1)
        return predicted.mean(axis=-1), failed

    def approves(self, latent_now: np.ndarray, delta_cameras: np.ndarray,
                 rng: np.random.Generator) -> np.ndarray:
        """Whether each operator accepts a change of delta_cameras (AS).

        They judge it by their load in the set just done: the gain is how many
        optimum widths closer to their optimum the change brings them (negative
        when it pushes them away); p = sigmoid(logit(approval) + sensitivity * gain)."""
        latent_next = latent_now + self.params.cohort.latent_per_camera * delta_cameras
        gain = (np.abs(latent_now - self.optimum) - np.abs(latent_next - self.optimum)) / self.width
        logit = math.log(self.params.approval / (1.0 - self.params.approval))
        probability = 1.0 / (1.0 + np.exp(-(logit + self.params.approval_sensitivity * gain)))
        return rng.random(latent_now.shape) < probability


def draw_operators(params: StudyParams, teams: int, rng: np.random.Generator) -> Operators:
    """Draw teams x operators people from the cohort's population distributions."""
    if teams < 2:
        raise InputError(f"teams={teams}: the rm-ANOVA needs at least 2 teams")
    cohort = params.cohort
    shape = (teams, params.operators_per_team)
    offset = rng.normal(0.0, cohort.participant_offset_sd, size=shape)
    optimum = rng.normal(cohort.optimum_latent_mean, cohort.optimum_latent_sd, size=shape)
    width = np.maximum(rng.normal(cohort.width_latent_mean, cohort.width_latent_sd, size=shape),
                       cohort.width_latent_min)
    isa_bias = rng.normal(0.0, cohort.isa_bias_sd, size=shape)
    false_answerer = rng.random(shape) < params.false_isa_share
    modes = [ISA_MODES.index(mode) for mode in cohort.false_isa_modes] or [ISA_MODES.index("zero")]
    false_mode = np.asarray(modes)[rng.integers(0, len(modes), size=shape)]
    isa_mode = np.where(false_answerer, false_mode, ISA_MODES.index("honest"))
    return Operators(offset=offset, optimum=optimum, width=width, isa_bias=isa_bias,
                     isa_mode=isa_mode, params=params)
