"""The streaming predictor (husformer.streaming) against prepare: fed a
recording's samples at their native rates (EEG 128 Hz, BVP 64 Hz, ...), its
windows are prepare's windows of the same times, and so are its
predictions; a long push is predicted whole; gaps, stopped sensors and a
backlog are skipped and counted."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch
from fixtures import one_torch_thread

from husformer import Husformer, HusformerConfig
from husformer.inference import Predictor
from husformer.streaming import recording_samples, replay
from mocas_tools.errors import InputError
from mocas_tools.windows import read_windows


one_thread = pytest.fixture(autouse=True)(one_torch_thread)


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    """A one-participant tiny cohort (3 recordings of 24 s), prepared with the mocas spec."""
    from fixtures import make_tiny_cohort
    from mocas_tools.prepare import PrepareOptions, prepare
    from mocas_tools.spec import load_spec

    root = tmp_path_factory.mktemp("stream")
    cohort = make_tiny_cohort(root / "cohort", seed=4, participants=1)
    spec = load_spec("mocas")
    dataset = prepare(cohort, spec, PrepareOptions(), root)
    return cohort, spec, read_windows(dataset)


class SpyPredictor(Predictor):
    """A predictor that keeps every batch the stream asks it about."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.batches = []

    def predict_proba(self, window, calibration=None):
        self.batches.append({name: np.array(array) for name, array in window.items()})
        return super().predict_proba(window, calibration)


def _model(windows) -> Husformer:
    shapes = {name: shape.to_json() for name, shape in windows.modalities.items()}
    torch.manual_seed(0)
    model = Husformer(HusformerConfig.from_manifest(shapes, width=10, heads=2, layers=1,
                                                    token_mode="time"))
    model.set_normalisation({name: (array.mean(axis=(0, 2)), array.std(axis=(0, 2)))
                             for name, array in windows.arrays.items()})
    return model.eval()


def _feed(stream, samples, chunk_s):
    """{tick index at 100 Hz: probabilities} of a replay in chunks of ``chunk_s``."""
    return {round(t * 100): proba for t, proba in replay(stream, samples, chunk_s)}


@pytest.mark.slow
def test_stream_windows_are_prepares_windows_at_native_rates(prepared):
    cohort, spec, windows = prepared
    trials = pd.read_csv(cohort / "trials.csv")
    model = _model(windows)
    native = {modality.name: modality.native_rate_hz for modality in spec.modalities}
    assert native["eeg"] == 128 and native["bvp"] == 64 and windows.modalities["eeg"].rate_hz == 100
    agree, total, worst = 0, 0, 0.0
    for row in trials.itertuples():
        spy = SpyPredictor(model, backend="torch")
        stream = spy.stream(native_rates=native)
        emitted = _feed(stream, recording_samples(cohort / row.recording, spec), chunk_s=0.05)
        assert stream.skipped_ticks == 0
        streamed = {name: np.concatenate([batch[name] for batch in spy.batches])
                    for name in windows.modalities}
        ticks = sorted(emitted)
        assert np.all(np.diff(ticks) == 1)  # every 10 ms, none missing
        mine = windows.meta.index[windows.meta["trial"] == row.trial].to_numpy()
        expected = spy.predict_proba({name: array[mine] for name, array in windows.arrays.items()})
        for position, start_ns in zip(mine, windows.meta["t_start_ns"].to_numpy()[mine]):
            # Prepare's 1 s window from t: its last 100 Hz sample, and the tick, at t + 0.99 s.
            tick = round(start_ns / 1e7) + 99
            row_index = ticks.index(tick)
            for name, array in windows.arrays.items():
                scale = float(np.abs(array).max()) + 1.0
                np.testing.assert_allclose(streamed[name][row_index], array[position],
                                           atol=1e-5 * scale, rtol=0, err_msg=name)
            k = int(np.flatnonzero(mine == position)[0])
            agree += int(emitted[tick].argmax() == expected[k].argmax())
            worst = max(worst, float(np.abs(emitted[tick] - expected[k]).max()))
            total += 1
    # Far inside the bars of issue 14 (99 % of decisions, probabilities within
    # 0.02): the windows above agree to float32 rounding.
    assert total == len(windows) and agree == total and worst < 1e-3
    # The predictions are spread out: agreeing is not trivial.
    assert np.ptp(expected, axis=0).max() > 0.05


@pytest.mark.slow
def test_a_push_longer_than_any_backlog_is_predicted_whole_and_the_same(prepared):
    cohort, spec, windows = prepared
    model = _model(windows)
    native = {modality.name: modality.native_rate_hz for modality in spec.modalities}
    samples = recording_samples(cohort / "recordings" / "P01_T1.mcap", spec)
    chunked_spy, whole_spy = SpyPredictor(model, backend="torch"), SpyPredictor(model, backend="torch")
    chunked = _feed(chunked_spy.stream(native_rates=native), samples, 0.05)
    whole = whole_spy.stream(native_rates=native)
    for name, (times, values) in samples.items():  # 24 s at once
        whole.push(name, values, times)
    emitted = {round(t * 100): p for t, p in whole.poll()}
    assert whole.skipped_ticks == 0 and len(emitted) > 2000 and len(whole_spy.batches) == 1
    assert sorted(emitted) == sorted(chunked)
    # The same windows (to float rounding: the grids' time offsets are computed
    # from other reference points), so the same predictions.
    for name, array in windows.arrays.items():
        streamed = np.concatenate([batch[name] for batch in chunked_spy.batches])
        np.testing.assert_allclose(whole_spy.batches[0][name], streamed, rtol=0,
                                   atol=1e-5 * (float(np.abs(array).max()) + 1.0), err_msg=name)
    for tick, proba in emitted.items():
        np.testing.assert_allclose(proba, chunked[tick], atol=1e-3)
    # Beyond backlog_s, ticks are skipped with a warning that counts them.
    short = Predictor(model, backend="torch").stream(native_rates=native, backlog_s=5.0)
    for name, (times, values) in samples.items():
        short.push(name, values, times)
    with pytest.warns(RuntimeWarning, match=r"stream: \d+ ticks lay more than backlog_s=5 s"):
        kept = short.poll()
    assert short.skipped["backlog"] > 1500 and len(kept) + short.skipped_ticks == len(emitted)
    assert short.latency_s == pytest.approx(2.0)  # hr: 1 Hz, two samples after a grid point


def _clocked(rates, seconds, stop=None, gap=None):
    """Samples of every modality at its rate from 0 (a ramp per channel);
    ``stop``: a modality that stops at 40 % of the time; ``gap``: (modality,
    start s, end s) with no samples."""
    samples = {}
    for name, (channels, rate) in rates.items():
        times = np.arange(int(seconds * rate)) / rate
        if name == stop:
            times = times[times < 0.4 * seconds]
        if gap and name == gap[0]:
            times = times[(times < gap[1]) | (times >= gap[2])]
        samples[name] = (times, 1.0 + times[:, None] * np.arange(1, channels + 1))
    return samples


TINY = [{"name": "eeg", "channels": 2, "samples": 16, "rate_hz": 16.0},
        {"name": "gsr", "channels": 1, "samples": 4, "rate_hz": 4.0}]


def _tiny_predictor(kind=Predictor):
    torch.manual_seed(0)
    model = Husformer(HusformerConfig(modalities=TINY, width=8, heads=2, layers=1)).eval()
    return kind(model, backend="torch")


@pytest.mark.slow
def test_stale_modalities_and_gaps_are_skipped_and_counted():
    rates = {"eeg": (2, 32.0), "gsr": (1, 4.0)}
    native = {name: rate for name, (_, rate) in rates.items()}
    # A ramp at 32 Hz resampled to 16 Hz is the ramp (the filter keeps a line).
    spy = _tiny_predictor(SpyPredictor)
    stream = spy.stream(native_rates=native)
    emitted = _feed(stream, _clocked(rates, 10.0), chunk_s=0.1)
    assert stream.skipped_ticks == 0 and len(emitted) > 700
    last = np.concatenate([batch["eeg"] for batch in spy.batches])[-1]
    # The last tick's window ends at the last 16 Hz sample at or before it.
    end = np.floor(max(emitted) / 100 * 16 + 1e-9) / 16
    grid = end - np.arange(16)[::-1] / 16
    np.testing.assert_allclose(last, 1.0 + np.outer([1, 2], grid), atol=1e-4)
    # gsr stops at 4 s: after latency_s + stale_after_s the waiting ticks are skipped.
    stream = _tiny_predictor().stream(native_rates=native, stale_after_s=1.0)
    emitted = _feed(stream, _clocked(rates, 10.0, stop="gsr"), chunk_s=0.1)
    assert max(emitted) < 400 and stream.skipped["stale"] > 300
    # A 1 s hole in eeg: the ticks whose windows hold it are skipped, as prepare drops them.
    stream = _tiny_predictor().stream(native_rates=native)
    emitted = _feed(stream, _clocked(rates, 10.0, gap=("eeg", 5.0, 6.0)), chunk_s=0.1)
    assert stream.skipped["gap"] >= 100 and not any(510 <= tick < 600 for tick in emitted)
    assert max(emitted) > 900


def test_a_per_participant_model_streams_with_the_persons_calibration():
    rates = {"eeg": (2, 16.0), "gsr": (1, 4.0)}
    native = {name: rate for name, (_, rate) in rates.items()}
    spy = _tiny_predictor(SpyPredictor)
    spy.normalisation = "participant"
    with pytest.raises(InputError, match="give calibration=predictor.calibrate"):
        spy.stream(native_rates=native)
    rng = np.random.default_rng(3)
    person = spy.calibrate({"eeg": 5.0 + 2.0 * rng.standard_normal((6, 2, 16)),
                            "gsr": 3.0 + rng.standard_normal((6, 1, 4))})
    emitted = _feed(spy.stream(native_rates=native, calibration=person),
                    _clocked(rates, 3.0), chunk_s=0.5)
    assert emitted
    raw = {name: np.concatenate([batch[name] for batch in spy.batches]) for name in native}
    ticks = np.stack([emitted[tick] for tick in sorted(emitted)])
    np.testing.assert_allclose(ticks, spy.predict_proba(raw, person), atol=1e-6)
    uncalibrated = _tiny_predictor().predict_proba(raw)
    assert np.abs(ticks - uncalibrated).max() > 1e-3   # the calibration was applied
    with pytest.raises(InputError, match="takes no calibration"):
        _tiny_predictor().stream(native_rates=native, calibration=person)


def test_stream_bad_pushes_and_settings():
    stream = _tiny_predictor().stream()
    with pytest.raises(InputError, match="unknown modality 'ecg'"):
        stream.push("ecg", np.zeros(3))
    with pytest.raises(InputError, match=r"takes \(n, 2\)"):
        stream.push("eeg", np.zeros((3, 5)))
    stream.push("eeg", np.zeros((3, 2)), [0.0, 0.1, 0.2])
    with pytest.raises(InputError, match="timestamps must increase"):
        stream.push("eeg", np.zeros((1, 2)), [0.2])
    with pytest.raises(InputError, match="NaN"):
        stream.push("gsr", np.array([np.nan]))
    with pytest.raises(InputError, match="unknown modalities"):
        _tiny_predictor().stream(native_rates={"ecg": 100.0})
    with pytest.raises(InputError, match="backlog_s must be > 0"):
        _tiny_predictor().stream(backlog_s=0)
    config = HusformerConfig(modalities=[{k: v for k, v in m.items() if k != "rate_hz"}
                                         for m in TINY], width=8, heads=2, layers=1)
    with pytest.raises(InputError, match="no rate_hz"):
        Predictor(Husformer(config), backend="torch").stream()
