"""Sensor streams for one trial's bag, driven by its latent trace.

Each `*_generate` function returns topic -> `Stream` (log times in ns, values
as float32) for one device: the Empatica E4, the Emotiv Insight and the webcam
features. neurokit2 simulates the PPG waveform and the shape of skin
conductance responses; EEG is 1/f background plus band-limited rhythms whose
power follows the load, and the `pow` topic is a Welch estimate over that
same EEG, as the headset computes it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import neurokit2 as nk
import numpy as np
from scipy import signal as sps

from mocas_tools import ros2_cdr
from mocas_tools.synthetic.model import NS_PER_S, LatentTrace, Participant, TrialPlan, rng_for
from mocas_tools.synthetic.params import CohortParams

E4 = "biosensors/empatica_e4"
EMOTIV = "biosensors/emotiv_insight"
WEBCAM = "biosensors/webcam"

# topic -> (message type, values per message; 1 for Float32, 0 for Empty), as docs/interfaces.md.
TOPICS: dict[str, tuple[str, int]] = {
    f"{E4}/bvp": (ros2_cdr.FLOAT32, 1),
    f"{E4}/gsr": (ros2_cdr.FLOAT32, 1),
    f"{E4}/st": (ros2_cdr.FLOAT32, 1),
    f"{E4}/acc": (ros2_cdr.FLOAT32_MULTI_ARRAY, 3),
    f"{E4}/hr": (ros2_cdr.FLOAT32, 1),
    f"{E4}/ibi": (ros2_cdr.FLOAT32, 1),
    f"{E4}/tag": (ros2_cdr.EMPTY, 0),
    f"{EMOTIV}/eeg": (ros2_cdr.FLOAT32_MULTI_ARRAY, 8),
    f"{EMOTIV}/pow": (ros2_cdr.FLOAT32_MULTI_ARRAY, 25),
    f"{EMOTIV}/met": (ros2_cdr.FLOAT32_MULTI_ARRAY, 7),
    f"{WEBCAM}/ear": (ros2_cdr.FLOAT32_MULTI_ARRAY, 3),
    f"{WEBCAM}/expression": (ros2_cdr.FLOAT32_MULTI_ARRAY, 8),
}
# Native rates (Hz) of the periodic topics; ibi is per beat and tag marks trial start and end.
RATES_HZ: dict[str, float] = {
    f"{E4}/bvp": 64.0, f"{E4}/gsr": 4.0, f"{E4}/st": 4.0, f"{E4}/acc": 32.0, f"{E4}/hr": 1.0,
    f"{EMOTIV}/eeg": 128.0, f"{EMOTIV}/pow": 8.0, f"{EMOTIV}/met": 2.0,
    f"{WEBCAM}/ear": 30.0, f"{WEBCAM}/expression": 30.0,
}
DEVICES = {"e4": E4, "emotiv": EMOTIV, "webcam": WEBCAM}

EEG_CHANNELS = ("AF3", "T7", "Pz", "T8", "AF4")
POW_BANDS = {"theta": (4.0, 8.0), "alpha": (8.0, 12.0), "betaL": (12.0, 16.0),
             "betaH": (16.0, 25.0), "gamma": (25.0, 45.0)}
EXPRESSIONS = ("neutral", "happy", "surprise", "sad", "anger", "disgust", "fear", "contempt")
MET_NAMES = ("Engagement", "Excitement", "Long_term_excitement", "Stress_Frustration",
             "Relaxation", "Interest_Affinity", "Focus")

# rng stream numbers (see model.rng_for), one per device and purpose.
STREAM_E4, STREAM_EMOTIV, STREAM_WEBCAM, STREAM_GLITCH = 11, 12, 13, 14


@dataclass
class Stream:
    """One topic's messages: log times (int64 ns) and values (float32, or None for Empty)."""

    times_ns: np.ndarray
    values: np.ndarray | None


@dataclass
class Glitches:
    """Motion artefacts (start, duration in s since bag start) shared by every wrist and head sensor."""

    motion: list[tuple[float, float]]


def sample_times(duration_s: float, rate_hz: float, rng: np.random.Generator) -> np.ndarray:
    """floor(duration x rate) sample times (s since bag start) on the device clock,
    with a random phase: devices are not synchronised with the recorder."""
    count = int(math.floor(duration_s * rate_hz))
    return rng.uniform(0.0, 1.0 / rate_hz) + np.arange(count) / rate_hz


def to_log_ns(plan: TrialPlan, times_s: np.ndarray, params: CohortParams,
              rate_hz: float, rng: np.random.Generator) -> np.ndarray:
    """Log times: device time plus transport jitter below half a period, so order is kept."""
    jitter_s = min(params.timestamp_jitter_ms / 1000.0, 0.45 / rate_hz)
    if jitter_s > 0:
        times_s = times_s + rng.uniform(0.0, jitter_s, times_s.shape)
    return plan.bag_start_ns + np.round(times_s * NS_PER_S).astype(np.int64)


def ou_noise(rng: np.random.Generator, shape: tuple[int, ...], sd: float, tau_samples: float) -> np.ndarray:
    """Ornstein-Uhlenbeck noise along the last axis, stationary from the first sample."""
    decay = math.exp(-1.0 / tau_samples)
    innovations = rng.normal(0.0, sd * math.sqrt(1.0 - decay * decay), shape)
    start = rng.normal(0.0, sd, shape[:-1] + (1,))
    out, _ = sps.lfilter([1.0], [1.0, -decay], innovations, axis=-1, zi=decay * start)
    return out


def poisson_events(rng: np.random.Generator, grid_s: np.ndarray, rate_per_min: np.ndarray) -> np.ndarray:
    """Event times of an inhomogeneous Poisson process given its rate on a regular grid."""
    step = grid_s[1] - grid_s[0]
    hits = rng.random(grid_s.shape) < np.clip(rate_per_min, 0.0, None) * step / 60.0
    return grid_s[hits] + rng.uniform(0.0, step, int(hits.sum()))


def motion_envelope(times_s: np.ndarray, glitches: Glitches) -> np.ndarray:
    """1 inside a motion artefact (with 0.2 s ramps), 0 elsewhere."""
    envelope = np.zeros_like(times_s)
    for start, duration in glitches.motion:
        rise = np.clip((times_s - start) / 0.2, 0.0, 1.0)
        fall = np.clip((start + duration - times_s) / 0.2, 0.0, 1.0)
        envelope = np.maximum(envelope, np.minimum(rise, fall))
    return envelope


def glitches_draw(params: CohortParams, seed: int, plan: TrialPlan) -> Glitches:
    rng = rng_for(seed, plan.participant.index + 1, plan.trial, STREAM_GLITCH)
    count = int(rng.poisson(params.motion_artifacts_per_min * plan.bag_duration_s / 60.0))
    starts = rng.uniform(0.0, plan.bag_duration_s, count)
    durations = rng.uniform(1.0, 3.0, count)
    return Glitches(motion=list(zip(starts.tolist(), durations.tolist(), strict=True)))


def _trial_window_s(plan: TrialPlan) -> tuple[float, float]:
    return ((plan.start_ns - plan.bag_start_ns) / NS_PER_S, (plan.end_ns - plan.bag_start_ns) / NS_PER_S)


# --------------------------------------------------------------------------- E4

@dataclass
class _Heart:
    """The trial's PPG waveform at neurokit2's reference rate, the warp from bag time
    to reference time, and the beats (s since bag start) mapped back through it."""

    reference: np.ndarray
    reference_time: np.ndarray
    warped: np.ndarray
    beat_times: np.ndarray


def _heart(person: Participant, grid: np.ndarray, load_grid: np.ndarray, trial_load: float,
           duration: float, rng: np.random.Generator) -> _Heart:
    """The PPG waveform comes from neurokit2 at a constant reference rate, then its
    time axis is warped so the instantaneous heart rate follows the load; beats are
    the waveform's peaks mapped through the same warp. ``trial_load`` sets the HRV."""
    heart_rate = person.hr_base + person.hr_gain * load_grid
    hr_ref = float(heart_rate.mean())
    warped = np.concatenate([[0.0], np.cumsum((heart_rate[1:] + heart_rate[:-1]) / 2.0
                                              * np.diff(grid))]) / hr_ref
    sim_rate = 128
    rmssd_s = person.rmssd_base_ms * (1.0 - person.rmssd_drop * trial_load) / 1000.0
    period_s = 60.0 / hr_ref
    # neurokit2 moves each wave onset earlier by o_i ~ U(0, w * period), so
    # IBI_i = period - o_i + o_(i-1) and its successive differences
    # o_(i+1) - 2 o_i + o_(i-1) have sd sqrt(6) * w * period / sqrt(12): that sets w
    # for the wanted RMSSD.
    ibi_randomness = float(np.clip(rmssd_s / (period_s * math.sqrt(0.5)), 0.0, 0.5))
    ppg_reference = nk.ppg_simulate(
        duration=int(math.ceil(warped[-1])) + 3, sampling_rate=sim_rate, heart_rate=hr_ref,
        frequency_modulation=0.1, ibi_randomness=ibi_randomness, drift=0.0,
        motion_amplitude=0.0, powerline_amplitude=0.0, burst_number=0,
        random_state=int(rng.integers(2**31)))
    reference_time = np.arange(ppg_reference.size) / sim_rate
    peaks = nk.ppg_findpeaks(ppg_reference, sampling_rate=sim_rate)["PPG_Peaks"]
    beat_times = np.interp(reference_time[peaks], warped, grid, right=np.nan)
    beat_times = beat_times[np.isfinite(beat_times) & (beat_times < duration)]
    return _Heart(ppg_reference, reference_time, warped, beat_times)


def _e4_bvp(params: CohortParams, plan: TrialPlan, grid: np.ndarray, heart: _Heart,
            glitches: Glitches, rng: np.random.Generator) -> Stream:
    """Blood volume pulse: the warped PPG waveform, sensor noise, motion artefacts."""
    bvp_t = sample_times(plan.bag_duration_s, RATES_HZ[f"{E4}/bvp"], rng)
    bvp_clean = np.interp(np.interp(bvp_t, grid, heart.warped), heart.reference_time,
                          heart.reference)
    motion_bvp = motion_envelope(bvp_t, glitches)
    bvp = (params.bvp_scale * (bvp_clean - heart.reference.mean())
           + rng.normal(0.0, params.bvp_noise * params.noise_scale, bvp_t.size)
           + params.artifact_bvp * motion_bvp * ou_noise(rng, (bvp_t.size,), 1.0, 3.0))
    return Stream(to_log_ns(plan, bvp_t, params, 64.0, rng), bvp.astype(np.float32))


def _e4_ibi(params: CohortParams, plan: TrialPlan, beat_times: np.ndarray, glitches: Glitches,
            rng: np.random.Generator) -> Stream:
    """One inter-beat interval per beat, logged at the beat."""
    ibi = np.diff(beat_times)
    ibi_t = beat_times[1:]
    # The E4 reports no IBI while the wrist moves: the beat is not detectable.
    # (Beats are at least 0.4 s apart; the jitter bound of a 4 Hz topic keeps their order.)
    keep = motion_envelope(ibi_t, glitches) == 0.0
    return Stream(to_log_ns(plan, ibi_t[keep], params, 4.0, rng), ibi[keep].astype(np.float32))


def _e4_hr(params: CohortParams, plan: TrialPlan, grid: np.ndarray, beat_times: np.ndarray,
           rng: np.random.Generator) -> Stream:
    """Heart rate: the beats' instantaneous rate, smoothed as the device does."""
    ibi = np.diff(beat_times)
    ibi_t = beat_times[1:]
    hr_t = sample_times(plan.bag_duration_s, RATES_HZ[f"{E4}/hr"], rng)
    instantaneous = np.interp(grid, ibi_t, 60.0 / ibi)
    lag = math.exp(-(grid[1] - grid[0]) / 3.0)  # the E4 averages over seconds of beats
    smoothed, _ = sps.lfilter([1.0 - lag], [1.0, -lag], instantaneous, zi=[lag * instantaneous[0]])
    hr = (np.interp(hr_t, grid, smoothed)
          + rng.normal(0.0, params.hr_noise_bpm * params.noise_scale, hr_t.size))
    return Stream(to_log_ns(plan, hr_t, params, 1.0, rng), hr.astype(np.float32))


def _e4_gsr(params: CohortParams, plan: TrialPlan, trace: LatentTrace,
            rng: np.random.Generator) -> Stream:
    """Skin conductance: a tonic level that is higher and slowly rising under load,
    plus skin conductance responses whose shape is neurokit2's SCR model and whose
    rate rises with load."""
    person = plan.participant
    duration = plan.bag_duration_s
    eda_rate = 16
    eda_grid = np.arange(int(math.ceil(duration * eda_rate)) + 1) / eda_rate
    eda_load = trace.load_at(params, eda_grid)
    tonic = (person.eda_tonic * math.exp(rng.normal(0.0, params.eda_tonic_trial_sd))
             * (1.0 + params.eda_tonic_load_gain * np.clip(eda_load, 0.0, None))
             * (1.0 + params.eda_tonic_rise_per_min
                * np.cumsum(np.clip(eda_load, 0.0, None)) / eda_rate / 60.0))
    scr_rate = person.scr_per_min_low + (person.scr_per_min_high - person.scr_per_min_low) * np.clip(
        eda_load, 0.0, None)
    onsets = poisson_events(rng, eda_grid, scr_rate)
    templates = [nk.eda_simulate(duration=12, sampling_rate=eda_rate, scr_number=1, noise=0.0,
                                 drift=0.0, random_state=int(rng.integers(2**31))) - 1.0
                 for _ in range(3)]
    impulses = np.zeros((3, eda_grid.size))
    if onsets.size:
        which = rng.integers(0, 3, onsets.size)
        amplitudes = params.scr_amplitude_fraction * np.exp(rng.normal(0.0, 0.4, onsets.size))
        np.add.at(impulses, (which, np.minimum((onsets * eda_rate).astype(int), eda_grid.size - 1)),
                  amplitudes)
    phasic = sum(np.convolve(impulses[k], templates[k])[: eda_grid.size] for k in range(3))
    gsr_t = sample_times(duration, RATES_HZ[f"{E4}/gsr"], rng)
    gsr = (np.interp(gsr_t, eda_grid, tonic * (1.0 + phasic))
           + rng.normal(0.0, params.gsr_noise_us * params.noise_scale, gsr_t.size))
    return Stream(to_log_ns(plan, gsr_t, params, 4.0, rng),
                  np.clip(gsr, 0.01, None).astype(np.float32))


def _e4_st(params: CohortParams, plan: TrialPlan, trial_load: float,
           rng: np.random.Generator) -> Stream:
    """Skin temperature falls slowly during a demanding trial."""
    person = plan.participant
    noise = params.noise_scale
    trial_start, trial_end = _trial_window_s(plan)
    st_t = sample_times(plan.bag_duration_s, RATES_HZ[f"{E4}/st"], rng)
    progress = np.clip((st_t - trial_start) / (trial_end - trial_start), 0.0, 1.0)
    st = (person.skin_temp + rng.normal(0.0, params.skin_temp_trial_sd)
          - person.skin_temp_drop * trial_load * progress
          + ou_noise(rng, (st_t.size,), params.skin_temp_fluctuation * noise, 40.0)
          + rng.normal(0.0, params.skin_temp_noise * noise, st_t.size))
    return Stream(to_log_ns(plan, st_t, params, 4.0, rng), st.astype(np.float32))


def _e4_acc(params: CohortParams, plan: TrialPlan, grid: np.ndarray, in_trial: np.ndarray,
            glitches: Glitches, rng: np.random.Generator) -> Stream:
    """Wrist acceleration (E4 units, 1/64 g): gravity, sensor noise, mouse movements
    whose rate grows with the camera views to attend, artefacts."""
    person = plan.participant
    noise = params.noise_scale
    acc_t = sample_times(plan.bag_duration_s, RATES_HZ[f"{E4}/acc"], rng)
    move_rate = np.where(in_trial, params.mouse_moves_per_min_per_camera * plan.cameras, 1.0)
    moves = poisson_events(rng, grid, move_rate)
    movement = np.zeros((3, acc_t.size))
    for start in moves:
        length = rng.uniform(0.4, 1.2)
        inside = (acc_t >= start) & (acc_t < start + length)
        phase = (acc_t[inside] - start) / length
        movement[:, inside] += rng.normal(0.0, params.mouse_move_amplitude, (3, 1)) * np.sin(2.0 * np.pi * phase)
    acc = (np.asarray(person.acc_gravity)[:, None] + movement
           + rng.normal(0.0, params.acc_noise * noise, (3, acc_t.size))
           + params.artifact_acc * motion_envelope(acc_t, glitches) * ou_noise(rng, (3, acc_t.size), 1.0, 4.0))
    return Stream(to_log_ns(plan, acc_t, params, 32.0, rng), np.round(acc.T).astype(np.float32))


def e4_generate(params: CohortParams, seed: int, plan: TrialPlan, trace: LatentTrace,
                glitches: Glitches) -> dict[str, Stream]:
    """The E4's topics, each drawn in turn from the device's one rng stream (so the
    order of the calls below is part of the cohort's bytes)."""
    rng = rng_for(seed, plan.participant.index + 1, plan.trial, STREAM_E4)
    grid = trace.time_s
    load_grid = trace.load_at(params, grid)
    trial_start, trial_end = _trial_window_s(plan)
    in_trial = (grid >= trial_start) & (grid < trial_end)
    trial_load = float(np.clip(load_grid[in_trial].mean(), 0.0, 1.5))
    heart = _heart(plan.participant, grid, load_grid, trial_load, plan.bag_duration_s, rng)
    streams: dict[str, Stream] = {}
    streams[f"{E4}/bvp"] = _e4_bvp(params, plan, grid, heart, glitches, rng)
    streams[f"{E4}/ibi"] = _e4_ibi(params, plan, heart.beat_times, glitches, rng)
    streams[f"{E4}/hr"] = _e4_hr(params, plan, grid, heart.beat_times, rng)
    streams[f"{E4}/gsr"] = _e4_gsr(params, plan, trace, rng)
    streams[f"{E4}/st"] = _e4_st(params, plan, trial_load, rng)
    streams[f"{E4}/acc"] = _e4_acc(params, plan, grid, in_trial, glitches, rng)
    # The E4's button: pressed at the trial's start and end (marks the span).
    streams[f"{E4}/tag"] = Stream(np.array([plan.start_ns, plan.end_ns], dtype=np.int64), None)
    return streams


# ----------------------------------------------------------------------- Emotiv

def pink_noise(rng: np.random.Generator, shape: tuple[int, int], exponent: float) -> np.ndarray:
    """Unit-rms noise with a 1/f^exponent power spectrum along the last axis."""
    length = shape[-1]
    spectrum = rng.normal(size=(shape[0], length // 2 + 1)) + 1j * rng.normal(size=(shape[0], length // 2 + 1))
    freqs = np.fft.rfftfreq(length)
    freqs[0] = freqs[1]
    shaped = np.fft.irfft(spectrum * freqs ** (-exponent / 2.0), n=length, axis=-1)
    return shaped / shaped.std(axis=-1, keepdims=True)


def band_noise(rng: np.random.Generator, shape: tuple[int, int], band: tuple[float, float],
               rate_hz: float) -> np.ndarray:
    """Unit-rms band-limited noise: white noise through a Butterworth band-pass."""
    sos = sps.butter(4, band, btype="bandpass", fs=rate_hz, output="sos")
    filtered = sps.sosfiltfilt(sos, rng.normal(size=shape), axis=-1)
    return filtered / filtered.std(axis=-1, keepdims=True)


def pow_from_eeg(eeg_uv: np.ndarray, end_indices: np.ndarray, rate_hz: float, window_s: float) -> np.ndarray:
    """Band powers (uV^2/Hz, mean PSD in each band) of the window_s of EEG
    ending at each index: shape (len(end_indices), 25), channel-major."""
    window = int(round(window_s * rate_hz))
    segments = np.lib.stride_tricks.sliding_window_view(eeg_uv, window, axis=-1)  # (C, N-w+1, w)
    segments = segments[:, end_indices - window, :]
    freqs, psd = sps.welch(segments, fs=rate_hz, nperseg=window // 2, axis=-1)
    bands = [psd[..., (freqs >= low) & (freqs < high)].mean(axis=-1) for low, high in POW_BANDS.values()]
    return np.stack(bands, axis=-1).transpose(1, 0, 2).reshape(len(end_indices), -1)


def emotiv_generate(params: CohortParams, seed: int, plan: TrialPlan, trace: LatentTrace,
                    glitches: Glitches) -> dict[str, Stream]:
    person = plan.participant
    rng = rng_for(seed, person.index + 1, plan.trial, STREAM_EMOTIV)
    duration = plan.bag_duration_s
    noise = params.noise_scale
    rate = RATES_HZ[f"{EMOTIV}/eeg"]
    streams: dict[str, Stream] = {}

    # The headset streams before the recorder starts: the pre-roll lets the
    # first band-power message have its full window.
    eeg_t = sample_times(duration, rate, rng)
    preroll = int(round(params.pow_window_s * rate))
    step = 1.0 / rate
    full_t = np.concatenate([eeg_t[0] - step * np.arange(preroll, 0, -1), eeg_t])
    load = trace.load_at(params, full_t)
    shape = (len(EEG_CHANNELS), full_t.size)
    background = person.eeg_background_scale * params.eeg_background_uv * pink_noise(
        rng, shape, params.eeg_background_exponent)
    # Band power follows the load, so amplitudes follow its square root.
    theta_weight = np.asarray(params.theta_channel_weight)[:, None]
    alpha_weight = np.asarray(params.alpha_channel_weight)[:, None]
    theta_amp = params.eeg_theta_uv * person.theta_scale * np.sqrt(
        1.0 + person.theta_gain * theta_weight * load[None, :])
    alpha_amp = params.eeg_alpha_uv * person.alpha_scale * np.sqrt(np.clip(
        1.0 - person.alpha_drop * alpha_weight * load[None, :], 0.05, None))
    eeg_uv = (background
              + theta_amp * band_noise(rng, shape, POW_BANDS["theta"], rate)
              + alpha_amp * band_noise(rng, shape, POW_BANDS["alpha"], rate)
              + params.eeg_beta_uv * band_noise(rng, shape, (13.0, 25.0), rate)
              + rng.normal(0.0, params.eeg_sensor_noise_uv * noise, shape))
    # Head movement: large slow swings on every electrode.
    eeg_uv += params.artifact_eeg_uv * motion_envelope(full_t, glitches)[None, :] * ou_noise(rng, shape, 1.0, 20.0)

    pow_t = sample_times(duration, RATES_HZ[f"{EMOTIV}/pow"], rng)
    end_indices = np.searchsorted(full_t, pow_t, side="right")
    band_powers = pow_from_eeg(eeg_uv, end_indices, rate, params.pow_window_s)
    streams[f"{EMOTIV}/pow"] = Stream(to_log_ns(plan, pow_t, params, 8.0, rng),
                                      band_powers.astype(np.float32))

    visible = eeg_uv[:, preroll:] + np.asarray(person.eeg_offset)[:, None]
    counter = np.arange(eeg_t.size) % 128
    contact = np.full(eeg_t.size, 1023.0)
    eeg_rows = np.column_stack([counter, np.zeros(eeg_t.size), visible[0], visible[1], visible[2],
                                visible[3], visible[4], contact])
    streams[f"{EMOTIV}/eeg"] = Stream(to_log_ns(plan, eeg_t, params, rate, rng),
                                      eeg_rows.astype(np.float32))

    # Performance metrics (0..1): logistic functions of the load with slow
    # fluctuations; long-term excitement is a slow average of excitement.
    met_t = sample_times(duration, RATES_HZ[f"{EMOTIV}/met"], rng)
    met_load = trace.load_at(params, met_t)
    logits = (np.asarray(params.met_base_logit)[:, None] + np.asarray(person.met_bias)[:, None]
              + np.asarray(params.met_load_logit)[:, None] * met_load[None, :]
              + ou_noise(rng, (7, met_t.size), params.met_fluctuation_sd, 20.0 * RATES_HZ[f"{EMOTIV}/met"]))
    metrics = 1.0 / (1.0 + np.exp(-logits))
    slow = math.exp(-1.0 / 60.0)
    metrics[2], _ = sps.lfilter([1.0 - slow], [1.0, -slow], metrics[1], zi=[slow * metrics[1, 0]])
    metrics = np.clip(metrics + rng.normal(0.0, params.met_noise_sd * noise, metrics.shape), 0.0, 1.0)
    streams[f"{EMOTIV}/met"] = Stream(to_log_ns(plan, met_t, params, 2.0, rng),
                                      metrics.T.astype(np.float32))
    return streams


# ----------------------------------------------------------------------- webcam

def webcam_generate(params: CohortParams, seed: int, plan: TrialPlan, trace: LatentTrace,
                    glitches: Glitches) -> dict[str, Stream]:
    person = plan.participant
    rng = rng_for(seed, person.index + 1, plan.trial, STREAM_WEBCAM)
    duration = plan.bag_duration_s
    noise = params.noise_scale
    rate = RATES_HZ[f"{WEBCAM}/ear"]
    frame_t = sample_times(duration, rate, rng)
    load = trace.load_at(params, frame_t)

    # Blinks: rate falls under visual load; each dips the EAR to about 0.1 for 100-150 ms.
    blink_rate = person.blink_per_min_low + (person.blink_per_min_high - person.blink_per_min_low) * np.clip(
        load, 0.0, 1.5)
    grid = np.arange(0.0, duration, 0.05)
    blinks = poisson_events(rng, grid, np.interp(grid, frame_t, blink_rate))
    closure = np.zeros(frame_t.size)
    for start in blinks:
        length = rng.uniform(*params.blink_duration_s)
        phase = (frame_t - start) / length
        inside = (phase >= 0.0) & (phase <= 1.0)
        closure[inside] = np.maximum(closure[inside], np.sin(np.pi * phase[inside]))
    open_level = person.ear_open * (1.0 - params.ear_open_load_drop * np.clip(load, 0.0, None)) + ou_noise(
        rng, (frame_t.size,), 0.008 * noise, 60.0)
    eyes = open_level - (open_level - params.ear_blink_depth) * closure
    asymmetry = rng.normal(1.0, 0.03)
    left = eyes + rng.normal(0.0, params.ear_noise_sd * noise, frame_t.size)
    right = eyes * asymmetry + rng.normal(0.0, params.ear_noise_sd * noise, frame_t.size)
    ear = np.column_stack([left, right, (left + right) / 2.0])
    ear_times = to_log_ns(plan, frame_t, params, rate, rng)

    logits = (np.asarray(params.expression_base_logit)[:, None]
              + np.asarray(person.expression_bias)[:, None]
              + np.asarray(params.expression_load_logit)[:, None] * load[None, :]
              + ou_noise(rng, (len(EXPRESSIONS), frame_t.size),
                         params.expression_fluctuation_sd * max(noise, 0.2), 30.0))
    probabilities = np.exp(logits - logits.max(axis=0))
    probabilities /= probabilities.sum(axis=0)
    # Both feature topics come from the same frame, so they share its log time.
    return {f"{WEBCAM}/ear": Stream(ear_times, ear.astype(np.float32)),
            f"{WEBCAM}/expression": Stream(ear_times.copy(), probabilities.T.astype(np.float32))}


# ------------------------------------------------------------------------- bag

def dropouts_apply(params: CohortParams, seed: int, plan: TrialPlan,
                   streams: dict[str, Stream]) -> list[dict]:
    """Remove a few seconds of every topic of a device (a lost Bluetooth link,
    a face out of view), with dropout_probability per device and trial."""
    rng = rng_for(seed, plan.participant.index + 1, plan.trial, STREAM_GLITCH + 1)
    gaps = []
    for device, prefix in DEVICES.items():
        if rng.random() >= params.dropout_probability:
            continue
        length = rng.uniform(*params.dropout_s_range)
        start = plan.bag_start_ns + int(rng.uniform(0.0, plan.bag_duration_s - length) * NS_PER_S)
        end = start + int(length * NS_PER_S)
        for topic, stream in streams.items():
            if topic.startswith(prefix + "/") and not topic.endswith("/tag"):
                keep = (stream.times_ns < start) | (stream.times_ns >= end)
                stream.times_ns = stream.times_ns[keep]
                if stream.values is not None:
                    stream.values = stream.values[keep]
        gaps.append({"device": device, "start_ns": start, "end_ns": end})
    return gaps


def trial_streams(params: CohortParams, seed: int, plan: TrialPlan,
                  trace: LatentTrace) -> tuple[dict[str, Stream], dict]:
    """Every topic of one bag, and what went wrong in it (for truth.json)."""
    glitches = glitches_draw(params, seed, plan)
    streams: dict[str, Stream] = {}
    streams.update(e4_generate(params, seed, plan, trace, glitches))
    streams.update(emotiv_generate(params, seed, plan, trace, glitches))
    streams.update(webcam_generate(params, seed, plan, trace, glitches))
    gaps = dropouts_apply(params, seed, plan, streams)
    events = {"dropouts": gaps,
              "motion_artifacts": [{"start_ns": plan.bag_start_ns + int(start * NS_PER_S),
                                    "duration_s": round(length, 3)} for start, length in glitches.motion]}
    return {topic: streams[topic] for topic in TOPICS}, events
