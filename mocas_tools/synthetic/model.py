"""The latent model: who the participants are, which trials they do, their
latent cognitive workload (CWL) over time, their answers and their score.

Nothing here makes a signal; `signals.py` turns a `LatentTrace` into sensor
streams. Random streams are keyed by (seed, participant, trial, purpose), so a
participant's data does not change when the cohort gets more participants.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy import signal as sps
from scipy import stats

from mocas_tools.synthetic.params import CohortParams

NS_PER_S = 1_000_000_000
LATENT_RATE_HZ = 10.0  # the latent trace's grid; drift and lags are far slower
TLX_FIELDS = ("tlx_mental", "tlx_physical", "tlx_temporal", "tlx_performance",
              "tlx_effort", "tlx_frustration")
N_EXPRESSIONS = 8


def rng_for(seed: int, *keys: int) -> np.random.Generator:
    """An independent generator for one purpose (keys: participant, trial, stream)."""
    return np.random.default_rng(np.random.SeedSequence([seed, *keys]))


# Stream numbers for rng_for: one per purpose so that adding a use never shifts another.
STREAM_PARTICIPANT, STREAM_ORDER, STREAM_LATENT, STREAM_ANSWERS, STREAM_SCORE = 1, 2, 3, 4, 5


@dataclass(frozen=True)
class Participant:
    """One synthetic person: offsets on the latent scale and physiological baselines."""

    participant: str
    index: int
    cwl_offset: float            # u_p
    optimum_latent: float        # mu_p
    width_latent: float          # sigma_p
    isa_bias: float              # b_p
    isa_mode: str                # honest | zero | inverted
    tlx_bias: tuple[float, ...]  # per subscale
    sam_bias: tuple[float, float]
    hr_base: float
    hr_gain: float
    rmssd_base_ms: float
    rmssd_drop: float
    eda_tonic: float
    scr_per_min_low: float
    scr_per_min_high: float
    skin_temp: float
    skin_temp_drop: float
    eeg_offset: tuple[float, ...]    # AF3, T7, Pz, T8, AF4
    eeg_background_scale: float
    theta_scale: float
    alpha_scale: float
    theta_gain: float
    alpha_drop: float
    met_bias: tuple[float, ...]      # logit offsets of the 7 Emotiv metrics
    ear_open: float
    blink_per_min_low: float
    blink_per_min_high: float
    expression_bias: tuple[float, ...]
    acc_gravity: tuple[float, float, float]

    def to_json(self) -> dict:
        return {key: (list(value) if isinstance(value, tuple) else value)
                for key, value in asdict(self).items()}


def make_participants(params: CohortParams, seed: int) -> list[Participant]:
    """Draw every participant; the false-ISA ones are chosen by the cohort seed."""
    false_count = int(round(params.false_isa_share * params.participants))
    chooser = rng_for(seed, 0, 0, STREAM_PARTICIPANT)
    false_indices = set(chooser.choice(params.participants, size=false_count, replace=False).tolist())
    people = []
    for index in range(params.participants):
        rng = rng_for(seed, index + 1, 0, STREAM_PARTICIPANT)
        mode = "honest"
        if index in false_indices:
            mode = params.false_isa_modes[int(rng.integers(len(params.false_isa_modes)))]
        uniform = lambda bounds: float(rng.uniform(*bounds))  # noqa: E731
        gravity = rng.normal([0.0, 0.0, 64.0], [20.0, 20.0, 5.0])  # wrist orientation, 1/64 g
        gravity *= 64.0 / np.linalg.norm(gravity)
        people.append(Participant(
            participant=f"P{index + 1:02d}",
            index=index,
            cwl_offset=float(rng.normal(0.0, params.participant_offset_sd)),
            optimum_latent=float(rng.normal(params.optimum_latent_mean, params.optimum_latent_sd)),
            width_latent=float(max(params.width_latent_min,
                                   rng.normal(params.width_latent_mean, params.width_latent_sd))),
            isa_bias=float(rng.normal(0.0, params.isa_bias_sd)),
            isa_mode=mode,
            tlx_bias=tuple(float(v) for v in rng.normal(0.0, params.tlx_bias_sd, len(TLX_FIELDS))),
            sam_bias=tuple(float(v) for v in rng.normal(0.0, params.sam_bias_sd, 2)),
            hr_base=float(np.clip(rng.normal(params.hr_base_mean, params.hr_base_sd), 52.0, 100.0)),
            hr_gain=uniform(params.hr_gain_range),
            rmssd_base_ms=uniform(params.rmssd_base_range),
            rmssd_drop=uniform(params.rmssd_drop_range),
            eda_tonic=float(math.exp(rng.uniform(*np.log(params.eda_tonic_range)))),
            scr_per_min_low=uniform(params.scr_per_min_low_range),
            scr_per_min_high=uniform(params.scr_per_min_high_range),
            skin_temp=uniform(params.skin_temp_range),
            skin_temp_drop=uniform(params.skin_temp_drop_range),
            eeg_offset=tuple(float(v) for v in rng.uniform(*params.eeg_offset_range, size=5)),
            eeg_background_scale=float(math.exp(rng.normal(0.0, params.eeg_person_scale_sd))),
            theta_scale=float(math.exp(rng.normal(0.0, params.eeg_person_scale_sd))),
            alpha_scale=float(math.exp(rng.normal(0.0, params.eeg_person_scale_sd))),
            theta_gain=uniform(params.theta_gain_range),
            alpha_drop=uniform(params.alpha_drop_range),
            met_bias=tuple(float(v) for v in rng.normal(0.0, params.met_bias_sd, 7)),
            ear_open=uniform(params.ear_open_range),
            blink_per_min_low=uniform(params.blink_per_min_low_range),
            blink_per_min_high=uniform(params.blink_per_min_high_range),
            expression_bias=tuple(float(v) for v in rng.normal(0.0, params.expression_bias_sd, N_EXPRESSIONS)),
            acc_gravity=tuple(float(v) for v in gravity),
        ))
    return people


@dataclass(frozen=True)
class TrialPlan:
    """One trial: its condition, and where it sits in log time."""

    participant: Participant
    trial: int                 # 1-based, in presentation order
    condition_index: int       # index into params.conditions
    cameras: int
    robot_speed: int
    workload: str
    recording_name: str        # P01_T1
    bag_start_ns: int
    start_ns: int              # trial start (after preparation)
    end_ns: int
    bag_end_ns: int

    @property
    def bag_duration_s(self) -> float:
        return (self.bag_end_ns - self.bag_start_ns) / NS_PER_S


def plan_trials(params: CohortParams, seed: int, people: list[Participant]) -> list[TrialPlan]:
    """Every participant does every condition once, in their own random order."""
    plans = []
    for person in people:
        order = rng_for(seed, person.index + 1, 0, STREAM_ORDER).permutation(len(params.conditions))
        # A day per participant, one bag every trial_gap_s: fixed, so runs are byte-identical.
        day_start = params.start_epoch_ns + person.index * 86_400 * NS_PER_S
        for position, condition_index in enumerate(order.tolist()):
            cameras, speed = params.conditions[condition_index]
            bag_start = day_start + int(round(position * params.trial_gap_s * NS_PER_S))
            start = bag_start + int(round(params.prep_s * NS_PER_S))
            end = start + int(round(params.trial_s * NS_PER_S))
            plans.append(TrialPlan(
                participant=person, trial=position + 1, condition_index=condition_index,
                cameras=cameras, robot_speed=speed,
                workload=params.workload_class(cameras, speed),
                recording_name=f"{person.participant}_T{position + 1}",
                bag_start_ns=bag_start, start_ns=start, end_ns=end,
                bag_end_ns=end + int(round(params.post_s * NS_PER_S)),
            ))
    return plans


@dataclass
class LatentTrace:
    """The latent CWL over one bag, on a LATENT_RATE_HZ grid from the bag's start."""

    time_s: np.ndarray         # seconds since bag start
    latent: np.ndarray         # L(t): the condition's load, offset and drift (rest outside the trial)
    response: np.ndarray       # L through the physiological lag
    trial_mean_latent: float   # mean of L over the trial: what answers and score follow

    def load_at(self, params: CohortParams, time_s: np.ndarray) -> np.ndarray:
        """The normalised load driving physiology: 0 at the easiest, 1 at the hardest
        condition for an average person (kept within -0.5..1.5)."""
        span = params.latent_max - params.latent_min
        load = (np.interp(time_s, self.time_s, self.response) - params.latent_min) / span
        return np.clip(load, -0.5, 1.5)


def latent_trace(params: CohortParams, seed: int, plan: TrialPlan) -> LatentTrace:
    person = plan.participant
    rng = rng_for(seed, person.index + 1, plan.trial, STREAM_LATENT)
    step_s = 1.0 / LATENT_RATE_HZ
    count = int(math.ceil(plan.bag_duration_s * LATENT_RATE_HZ)) + 1
    time_s = np.arange(count) * step_s
    # Drift: an Ornstein-Uhlenbeck process (fatigue, engagement) with a
    # stationary start, written as a first-order recursive filter.
    decay = math.exp(-step_s / params.drift_tau_s)
    innovations = rng.normal(0.0, params.drift_sd * math.sqrt(1.0 - decay * decay), count)
    start = rng.normal(0.0, params.drift_sd)
    drift, _ = sps.lfilter([1.0], [1.0, -decay], innovations, zi=[decay * start])
    trial_start_s = (plan.start_ns - plan.bag_start_ns) / NS_PER_S
    trial_end_s = (plan.end_ns - plan.bag_start_ns) / NS_PER_S
    in_trial = (time_s >= trial_start_s) & (time_s < trial_end_s)
    rest = params.latent_min - params.rest_latent_below_min + person.cwl_offset
    task = params.condition_latent(plan.cameras, plan.robot_speed) + person.cwl_offset
    latent = np.where(in_trial, task + drift, rest + 0.3 * drift)
    lag = math.exp(-step_s / params.response_tau_s)
    response, _ = sps.lfilter([1.0 - lag], [1.0, -lag], latent, zi=[lag * rest])
    return LatentTrace(time_s, latent, response, float(latent[in_trial].mean()))


def _likert(value: float, low: int, high: int) -> int:
    return int(np.clip(np.round(value), low, high))


def answers(params: CohortParams, seed: int, plan: TrialPlan, trace: LatentTrace) -> dict[str, int]:
    """ISA, NASA-TLX and SAM after the trial, noisy functions of its mean latent CWL."""
    person = plan.participant
    rng = rng_for(seed, person.index + 1, plan.trial, STREAM_ANSWERS)
    latent = trace.trial_mean_latent
    honest_isa = _likert(params.isa_slope * (latent - params.isa_center) + person.isa_bias
                         + rng.normal(0.0, params.isa_noise_sd), -2, 2)
    isa = {"honest": honest_isa, "zero": 0, "inverted": -honest_isa}[person.isa_mode]
    # load_z: -1 at the easiest and +1 at the hardest condition for an average person.
    load_z = (latent - params.isa_center) / ((params.latent_max - params.latent_min) / 2.0)
    speed_z = (plan.robot_speed - 200) / 100.0
    tlx_means = np.asarray(params.tlx_intercepts) + np.asarray(params.tlx_load_slopes) * load_z
    tlx_means[TLX_FIELDS.index("tlx_temporal")] += params.tlx_temporal_per_100mm_s * speed_z
    result = {"isa": isa}
    for name, mean, bias in zip(TLX_FIELDS, tlx_means.tolist(), person.tlx_bias, strict=True):
        result[name] = _likert(mean + bias + rng.normal(0.0, params.tlx_noise_sd), 1, 7)
    for index, (name, (intercept, slope)) in enumerate(
            (("sam_valence", params.sam_valence_line), ("sam_arousal", params.sam_arousal_line))):
        result[name] = _likert(intercept + slope * load_z + person.sam_bias[index]
                               + rng.normal(0.0, params.sam_noise_sd), -4, 4)
    return result


def detection_probability(params: CohortParams, person: Participant, latent: float) -> float:
    """Yerkes-Dodson: the chance of catching an abnormal object peaks at mu_p."""
    return params.detect_probability_max * math.exp(
        -0.5 * ((latent - person.optimum_latent) / person.width_latent) ** 2)


def mission_score(params: CohortParams, seed: int, plan: TrialPlan, trace: LatentTrace) -> dict[str, int]:
    """+1 per abnormal object caught, -3 per click on a normal one."""
    person = plan.participant
    rng = rng_for(seed, person.index + 1, plan.trial, STREAM_SCORE)
    minutes = params.trial_s / 60.0
    object_rate = (params.objects_per_camera_per_min * plan.cameras
                   * (plan.robot_speed / 100.0) ** params.objects_speed_exponent)
    objects = int(rng.poisson(object_rate * minutes))
    hits = int(rng.binomial(objects, detection_probability(params, person, trace.trial_mean_latent)))
    past_optimum = max(0.0, (trace.trial_mean_latent - person.optimum_latent) / person.width_latent)
    false_rate = params.false_clicks_per_min_base + params.false_clicks_per_min_past_optimum * past_optimum
    false_clicks = int(rng.poisson(false_rate * minutes))
    return {"objects": objects, "hits": hits, "false_clicks": false_clicks,
            "score": hits - 3 * false_clicks}


def expected_isa(params: CohortParams, latent: float) -> float:
    """E[ISA] of an honest participant at a latent CWL, over b_p and the answer
    noise, with the rounding and clipping to -2..2 the answers get."""
    sd = math.hypot(params.isa_bias_sd, params.isa_noise_sd)
    mean = params.isa_slope * (latent - params.isa_center)
    # P(round(x) >= k) = P(x >= k - 0.5); E[clip(round x)] = sum over thresholds.
    thresholds = np.array([-1.5, -0.5, 0.5, 1.5])
    return float(-2.0 + stats.norm.sf(thresholds, loc=mean, scale=sd).sum())


def objective_level(params: CohortParams, latent: float) -> float:
    """The APM's expected level (0..2) of an ideal APM: linear in latent CWL,
    0 at the easiest and 2 at the hardest condition the GUI offers."""
    return 2.0 * (latent - params.latent_min) / (params.latent_max - params.latent_min)


def truth_summary(params: CohortParams, people: list[Participant]) -> dict[str, dict[str, float]]:
    """The quantities later stages estimate, on the latent, ISA and APM scales."""
    mu = float(np.mean([p.optimum_latent for p in people]))
    sigma = float(np.mean([p.width_latent for p in people]))
    per_camera = params.latent_per_camera
    # ISA: the expectation is nearly linear around the optimum, so the width
    # and per-camera change are the local slope (a central difference) times
    # the latent ones.
    isa_slope_at_mu = (expected_isa(params, mu + 0.05) - expected_isa(params, mu - 0.05)) / 0.1
    objective_scale = 2.0 / (params.latent_max - params.latent_min)
    return {
        "latent": {"mu": mu, "sigma": sigma, "cwl_per_camera": per_camera},
        "subjective": {"mu": expected_isa(params, mu), "sigma": sigma * isa_slope_at_mu,
                       "cwl_per_camera": per_camera * isa_slope_at_mu},
        "objective": {"mu": objective_level(params, mu), "sigma": sigma * objective_scale,
                      "cwl_per_camera": per_camera * objective_scale},
    }
