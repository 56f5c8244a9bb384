"""Every parameter of the synthetic cohort's generative model, in one object.

The values are orientation values from the mental-workload literature (see
docs/synthetic-cohort.md for each one and where it comes from). A preset is a
`CohortParams`; `truth.json` records the one that made a cohort.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from mocas_tools.errors import InputError
from mocas_tools.settings import SettingError

CAMERA_COUNTS = (1, 2, 3, 4, 5)
ROBOT_SPEEDS = (100, 200, 300)
WORKLOAD_CLASSES = ("low", "medium", "high")
BAG_FORMATS = ("mcap", "db3")

# MOCAS has 9 conditions per participant; cameras {1, 3, 5} x speeds {100, 200, 300}
# spans the task GUI's range and, with the latent weights below, gives three
# conditions per workload class.
MOCAS_CONDITIONS = tuple((cameras, speed) for cameras in (1, 3, 5) for speed in ROBOT_SPEEDS)
TINY_CONDITIONS = ((1, 100), (3, 200), (5, 300))


@dataclass(frozen=True)
class CohortParams:
    # --- cohort size and timing -------------------------------------------------
    participants: int = 11
    conditions: tuple[tuple[int, int], ...] = MOCAS_CONDITIONS  # (cameras, robot speed mm/s)
    trial_s: float = 100.0            # task GUI default trial length
    prep_s: float = 10.0              # recording before the trial: 5 s cross + 5 s countdown (paper)
    post_s: float = 1.0               # recording after the trial ends
    trial_gap_s: float = 120.0        # between one bag's start and the next in log time
    start_epoch_ns: int = 1_677_664_800_000_000_000  # 2023-03-01T10:00:00Z, fixed: no wall clock

    # --- latent CWL  L = a_c * cameras + a_v * speed / 100 + u_p + drift(t) --------
    latent_per_camera: float = 0.5    # a_c
    latent_per_100mm_s: float = 0.75  # a_v
    participant_offset_sd: float = 0.35   # sd of u_p
    drift_sd: float = 0.15            # stationary sd of the within-trial drift (OU process)
    drift_tau_s: float = 30.0         # its time constant
    rest_latent_below_min: float = 0.3    # preparation period sits this far below the easiest condition
    response_tau_s: float = 4.0       # physiology follows L through a first-order lag
    # workload class from the condition's load s = 2 (L_cond - L_min) / (L_max - L_min), 0..2
    class_low_below: float = 0.7
    class_high_from: float = 1.3

    # --- performance (Yerkes-Dodson) -----------------------------------------------
    optimum_latent_mean: float = 3.0  # population mean optimum mu_p (latent units)
    optimum_latent_sd: float = 0.3
    width_latent_mean: float = 1.0    # population mean width sigma_p
    width_latent_sd: float = 0.12
    width_latent_min: float = 0.5
    objects_per_camera_per_min: float = 1.5   # abnormal objects at 100 mm/s
    objects_speed_exponent: float = 0.7       # rate scales as (speed / 100) ** exponent
    detect_probability_max: float = 0.95
    false_clicks_per_min_past_optimum: float = 0.6  # per latent sigma past the optimum
    false_clicks_per_min_base: float = 0.05

    # --- answers ---------------------------------------------------------------------
    isa_slope: float = 1.0            # ISA units per latent unit
    isa_center: float = 3.0           # latent value answered as 0 by an unbiased honest participant
    isa_bias_sd: float = 0.3          # sd of b_p
    isa_noise_sd: float = 0.5
    false_isa_share: float = 0.1      # share of participants answering ISA falsely
    false_isa_modes: tuple[str, ...] = ("zero", "inverted")
    # NASA-TLX subscale means at load_z = 0 and their change per unit load_z, where
    # load_z = (L - isa_center) / ((L_max - L_min) / 2) is -1 at the easiest and +1
    # at the hardest condition. Order: mental, physical, temporal, performance
    # ("how successful", 7 = perfect, so it falls), effort, frustration.
    tlx_intercepts: tuple[float, ...] = (4.0, 2.0, 4.0, 5.0, 4.0, 3.0)
    tlx_load_slopes: tuple[float, ...] = (2.0, 0.5, 0.8, -1.5, 1.8, 1.5)
    tlx_temporal_per_100mm_s: float = 1.0   # temporal demand follows the robots' speed too
    tlx_bias_sd: float = 0.6
    tlx_noise_sd: float = 0.7
    sam_valence_line: tuple[float, float] = (1.0, -1.5)   # intercept, slope in load_z
    sam_arousal_line: tuple[float, float] = (0.0, 2.5)
    sam_bias_sd: float = 0.8
    sam_noise_sd: float = 0.8

    # --- heart (E4 bvp / hr / ibi) ------------------------------------------------
    hr_base_mean: float = 72.0        # bpm, across people
    hr_base_sd: float = 8.0
    hr_gain_range: tuple[float, float] = (2.0, 8.0)     # bpm from low to high workload
    hr_noise_bpm: float = 0.5
    bvp_scale: float = 60.0                  # E4 BVP units per unit of neurokit2's PPG
    bvp_noise: float = 2.0
    rmssd_base_range: tuple[float, float] = (20.0, 60.0)  # ms
    rmssd_drop_range: tuple[float, float] = (0.10, 0.30)  # fraction from low to high workload

    # --- skin (E4 gsr / st) ---------------------------------------------------------
    eda_tonic_range: tuple[float, float] = (1.0, 10.0)    # microsiemens, log-uniform
    eda_tonic_load_gain: float = 0.15      # tonic level higher by this fraction at high workload
    eda_tonic_trial_sd: float = 0.08       # log-sd of the tonic level from one trial to the next
    eda_tonic_rise_per_min: float = 0.03   # fraction of tonic level per minute at high workload
    scr_per_min_low_range: tuple[float, float] = (1.0, 3.0)
    scr_per_min_high_range: tuple[float, float] = (4.0, 8.0)
    scr_amplitude_fraction: float = 0.08   # SCR peak as a fraction of the tonic level
    gsr_noise_us: float = 0.01
    skin_temp_range: tuple[float, float] = (31.0, 34.0)
    skin_temp_drop_range: tuple[float, float] = (0.1, 0.5)  # deg C over a trial at high workload
    skin_temp_trial_sd: float = 0.15
    skin_temp_fluctuation: float = 0.03     # slow (10 s) wander, deg C
    skin_temp_noise: float = 0.01

    # --- EEG (Emotiv eeg / pow / met) ---------------------------------------------
    eeg_offset_range: tuple[float, float] = (4000.0, 4300.0)  # microvolts, the Emotiv's DC offset
    eeg_background_uv: float = 8.0          # rms of the 1/f background
    eeg_background_exponent: float = 1.0    # 1/f^beta power spectrum
    eeg_theta_uv: float = 3.0               # rms of the theta (4-8 Hz) rhythm at low workload
    eeg_alpha_uv: float = 5.0               # rms of the alpha (8-12 Hz) rhythm at low workload
    eeg_beta_uv: float = 1.5                # rms of the beta (13-25 Hz) rhythm
    eeg_sensor_noise_uv: float = 1.0
    eeg_person_scale_sd: float = 0.25       # log-sd of per-person rhythm amplitude
    # How strongly each channel (AF3, T7, Pz, T8, AF4) carries the frontal-theta and
    # parietal-alpha effects.
    theta_channel_weight: tuple[float, ...] = (1.0, 0.3, 0.3, 0.3, 1.0)
    alpha_channel_weight: tuple[float, ...] = (0.2, 0.4, 1.0, 0.4, 0.2)
    theta_gain_range: tuple[float, float] = (0.10, 0.30)   # frontal theta power, low to high
    alpha_drop_range: tuple[float, float] = (0.10, 0.30)   # parietal alpha power, low to high
    pow_window_s: float = 2.0               # Emotiv band powers: 2 s window every 1/8 s
    # Emotiv metrics as logistic functions of the load, in the order Engagement,
    # Excitement, Long_term_excitement, Stress_Frustration, Relaxation,
    # Interest_Affinity, Focus: logit at rest and change from low to high workload.
    met_base_logit: tuple[float, ...] = (0.3, -0.5, -0.5, -0.6, 0.5, 0.0, -0.2)
    met_load_logit: tuple[float, ...] = (0.8, 0.5, 0.3, 1.6, -1.2, 0.3, 0.9)
    met_bias_sd: float = 0.5                # per-person logit offsets
    met_fluctuation_sd: float = 0.3         # slow (20 s) logit fluctuations
    met_noise_sd: float = 0.05

    # --- eyes and face (webcam ear / expression) --------------------------------------
    ear_open_range: tuple[float, float] = (0.25, 0.30)
    ear_blink_depth: float = 0.1            # EAR at the bottom of a blink
    blink_duration_s: tuple[float, float] = (0.10, 0.15)
    blink_per_min_low_range: tuple[float, float] = (15.0, 20.0)
    blink_per_min_high_range: tuple[float, float] = (8.0, 12.0)
    ear_noise_sd: float = 0.008
    ear_open_load_drop: float = 0.03        # eyes open slightly less at high workload
    # Expression logits (neutral, happy, surprise, sad, anger, disgust, fear,
    # contempt) at rest and their change from low to high workload.
    expression_base_logit: tuple[float, ...] = (2.5, 0.5, 0.0, -0.5, -0.5, -1.0, -1.0, -1.0)
    expression_load_logit: tuple[float, ...] = (-0.4, -0.2, 0.4, 0.0, 0.24, 0.08, 0.32, 0.0)
    expression_bias_sd: float = 0.4
    expression_fluctuation_sd: float = 0.5

    # --- wrist motion (E4 acc) --------------------------------------------------------
    mouse_moves_per_min_per_camera: float = 3.0
    mouse_move_amplitude: float = 6.0       # E4 units
    acc_noise: float = 0.6                  # E4 units (1/64 g)

    # --- recording imperfections (switchable) ----------------------------------------
    noise_scale: float = 1.0                # multiplies every sensor's noise
    dropout_probability: float = 0.15       # per device and trial: a gap of missing messages
    dropout_s_range: tuple[float, float] = (1.0, 4.0)
    motion_artifacts_per_min: float = 0.4   # bursts in acc, bvp and EEG
    artifact_bvp: float = 150.0             # amplitudes of a motion artefact on each sensor
    artifact_acc: float = 25.0
    artifact_eeg_uv: float = 80.0
    timestamp_jitter_ms: float = 1.0        # log-time jitter of every message (< half a period)

    def __post_init__(self) -> None:
        if self.participants < 1 or self.participants > 99:
            raise InputError(f"participants={self.participants}: must be between 1 and 99")
        if not 0.0 <= self.false_isa_share <= 1.0:
            raise InputError(f"false_isa_share={self.false_isa_share}: must be between 0 and 1")
        if not self.conditions:
            raise InputError("conditions: at least one (cameras, speed) condition is needed")
        for cameras, speed in self.conditions:
            if cameras not in CAMERA_COUNTS or speed not in ROBOT_SPEEDS:
                raise InputError(f"condition ({cameras}, {speed}): cameras must be in "
                                 f"{CAMERA_COUNTS} and speed in {ROBOT_SPEEDS}")
        if self.trial_s < 4.0:
            raise InputError(f"trial_s={self.trial_s}: a trial must last at least 4 s")
        for mode in self.false_isa_modes:
            if mode not in ("zero", "inverted"):
                raise InputError(f"false_isa_modes: unknown mode {mode!r} (zero or inverted)")

    def to_json(self) -> dict[str, Any]:
        """Plain JSON values (tuples as lists), for truth.json and fingerprints."""
        return json_plain(dataclasses.asdict(self))

    def replace(self, **changes: Any) -> CohortParams:
        return dataclasses.replace(self, **changes)

    # Latent load of a condition without the participant's offset and drift.
    def condition_latent(self, cameras: int, speed: int) -> float:
        return self.latent_per_camera * cameras + self.latent_per_100mm_s * speed / 100.0

    @property
    def latent_min(self) -> float:
        return self.condition_latent(min(CAMERA_COUNTS), min(ROBOT_SPEEDS))

    @property
    def latent_max(self) -> float:
        return self.condition_latent(max(CAMERA_COUNTS), max(ROBOT_SPEEDS))

    def condition_load(self, cameras: int, speed: int) -> float:
        """The condition's load on the 0..2 scale (0 easiest, 2 hardest the GUI offers)."""
        span = self.latent_max - self.latent_min
        return 2.0 * (self.condition_latent(cameras, speed) - self.latent_min) / span

    def workload_class(self, cameras: int, speed: int) -> str:
        load = self.condition_load(cameras, speed)
        if load < self.class_low_below:
            return "low"
        if load < self.class_high_from:
            return "medium"
        return "high"


def json_plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {key: json_plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_plain(item) for item in value]
    return value


# Tests need every topic and a learnable signal, but clean data and seconds of
# generation: few short trials, no dropouts, artefacts or jitter.
TINY = CohortParams(
    participants=5, conditions=TINY_CONDITIONS, trial_s=20.0, prep_s=2.0, post_s=1.0,
    trial_gap_s=30.0, false_isa_share=0.0, noise_scale=0.5, dropout_probability=0.0,
    motion_artifacts_per_min=0.0, timestamp_jitter_ms=0.0,
)
DEFAULT = CohortParams()
MOCAS = CohortParams(participants=21)

PRESETS: dict[str, CohortParams] = {"tiny": TINY, "default": DEFAULT, "mocas": MOCAS}


def preset_params(name: str, **overrides: Any) -> CohortParams:
    """A preset, with some fields replaced (None values are ignored)."""
    if name not in PRESETS:
        raise InputError(f"preset {name!r}: unknown (choose from {', '.join(PRESETS)})")
    changes = {key: value for key, value in overrides.items() if value is not None}
    unknown = set(changes) - {f.name for f in dataclasses.fields(CohortParams)}
    if unknown:
        raise InputError(f"unknown cohort parameter(s): {', '.join(sorted(unknown))}")
    return dataclasses.replace(PRESETS[name], **changes)


def check_bag_format(bag_format: str) -> None:
    """SettingError unless ``bag_format`` is one of BAG_FORMATS."""
    if bag_format not in BAG_FORMATS:
        raise SettingError("bag_format", bag_format,
                           f"unknown (choose from {', '.join(BAG_FORMATS)})", "simulate")
