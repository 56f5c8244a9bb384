"""Per-window physiological features (husformer.features) and the feature
baseline (husformer.feature_baseline), on tiny generated windows whose
features have known values."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from husformer import feature_baseline, features
from husformer.folds import make_folds
from mocas_tools.errors import InputError
from mocas_tools.windows import ModalityShape, WindowSet

PPG_HZ, EDA_HZ = 64.0, 4.0


def _ppg(heart_rate_bpm: float, seconds: float = 10.0, seed: int = 0) -> np.ndarray:
    """A PPG written by NeuroKit's simulator, not by our reader's inverse."""
    import neurokit2 as nk

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.asarray(nk.ppg_simulate(duration=seconds, sampling_rate=int(PPG_HZ),
                                          heart_rate=heart_rate_bpm, random_state=seed))


def test_a_sine_of_known_rate_gives_that_heart_rate():
    times = np.arange(int(10 * PPG_HZ)) / PPG_HZ
    sine = np.sin(2 * np.pi * 1.2 * times)          # 1.2 Hz: 72 beats a minute
    result = features.ppg_describe(sine[None], PPG_HZ)
    assert result["ppg_heart_rate"][0] == pytest.approx(72.0, abs=1.5)
    assert result["ppg_mean_nn"][0] == pytest.approx(1000 / 1.2, rel=0.02)
    assert result["ppg_rmssd"][0] < 20  # a perfectly regular pulse: next to no variability


def test_pulses_at_known_beat_times_give_their_hrv():
    rate = 100.0
    intervals_s = np.tile([0.8, 0.9], 7)             # RMSSD 100 ms, mean NN 850 ms
    beats_s = 0.5 + np.concatenate([[0.0], np.cumsum(intervals_s)])
    times = np.arange(int(13 * rate)) / rate
    pulses = np.exp(-0.5 * ((times[:, None] - beats_s[None]) / 0.08) ** 2).sum(axis=1)
    result = features.ppg_describe(pulses[None], rate)
    assert result["ppg_mean_nn"][0] == pytest.approx(850.0, abs=5.0)
    assert result["ppg_rmssd"][0] == pytest.approx(100.0, abs=10.0)
    assert result["ppg_sdnn"][0] == pytest.approx(np.std(intervals_s * 1000, ddof=1), abs=5.0)
    assert result["ppg_heart_rate"][0] == pytest.approx(60000 / 850, abs=0.5)


def test_hrv_equals_neurokit_hrv_time_on_the_same_beats():
    import neurokit2 as nk

    ppg = _ppg(70.0, seconds=30.0, seed=3)
    beats = features._beats(ppg, PPG_HZ)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reference = nk.hrv_time(beats, sampling_rate=int(PPG_HZ))
    ours = features.ppg_describe(ppg[None], PPG_HZ)
    assert ours["ppg_rmssd"][0] == pytest.approx(reference["HRV_RMSSD"].iloc[0], rel=1e-6)
    assert ours["ppg_sdnn"][0] == pytest.approx(reference["HRV_SDNN"].iloc[0], rel=1e-6)
    assert ours["ppg_mean_nn"][0] == pytest.approx(reference["HRV_MeanNN"].iloc[0], rel=1e-6)


def test_flat_short_and_nan_ppg_windows_give_nan_not_an_error():
    flat = np.zeros(int(10 * PPG_HZ))
    broken = _ppg(70.0)
    broken[100] = np.nan
    short = _ppg(70.0)[:20]
    for window in (flat, broken):
        assert np.isnan(features.ppg_describe(window[None], PPG_HZ)["ppg_heart_rate"]).all()
    assert np.isnan(features.ppg_describe(short[None], PPG_HZ)["ppg_heart_rate"]).all()


def test_a_skin_conductance_response_is_one_scr_and_a_flat_window_none():
    samples = int(10 * EDA_HZ)
    times = np.arange(samples) / EDA_HZ
    flat = np.full(samples, 2.0)
    # An SCR at 4 s: a 0.3 uS rise over 1 s, then recovery with a 1.5 s time constant.
    rise = np.clip((times - 4.0) / 1.0, 0, 1)
    response = 0.3 * rise * np.exp(-np.clip(times - 5.0, 0, None) / 1.5)
    # A step: conductance that rises and stays is a tonic change, not an SCR.
    step = flat + 0.3 * (times >= 5.0)
    result = features.eda_describe(np.stack([flat, flat + response, step]), EDA_HZ)
    assert result["eda_scr_per_min"].tolist() == [0.0, 6.0, 0.0]   # one SCR in 10 s
    assert 0.1 < result["eda_scr_amplitude"][1] <= 0.3
    assert np.isnan(result["eda_scr_amplitude"][[0, 2]]).all()
    assert result["eda_tonic_mean"][0] == pytest.approx(2.0)
    assert result["eda_tonic_slope"][2] > 0.02        # uS per second
    assert result["eda_phasic_sd"][1] > result["eda_phasic_sd"][0] == 0.0


def test_eda_tonic_is_neurokit_smoothmedian_away_from_the_edges():
    import neurokit2 as nk

    rng = np.random.default_rng(0)
    eda = 3 + np.cumsum(rng.normal(0, 0.02, 120))
    tonic = features.median_filter(eda[None], size=(1, 17), mode="nearest")[0]
    reference = nk.eda_phasic(eda, sampling_rate=int(EDA_HZ), method="smoothmedian")
    half = 8  # half the 4 s median at 4 Hz: NeuroKit pads zeros there, we repeat the edge
    np.testing.assert_allclose(tonic[half:-half], reference["EDA_Tonic"].to_numpy()[half:-half])
    mean = features.eda_describe(eda[None], EDA_HZ)["eda_tonic_mean"][0]
    assert mean == pytest.approx(tonic.mean())


def test_too_short_eda_window_is_nan():
    result = features.eda_describe(np.full((1, 6), 2.0), EDA_HZ)
    assert all(np.isnan(values).all() for values in result.values())


def test_temperature_slope_and_acc_magnitude():
    times = np.arange(40) / EDA_HZ
    result = features.temp_describe((33.0 + 0.01 * times)[None], EDA_HZ)
    assert result["temp_slope"][0] == pytest.approx(0.01)
    assert result["temp_mean"][0] == pytest.approx(33.0 + 0.01 * times.mean())
    acc = np.zeros((2, 3, 32))
    acc[0, 2] = 64.0                       # at rest: 1 g along z, in 1/64 g
    acc[1, 0] = 3.0
    acc[1, 1] = 4.0 * np.sign(np.sin(np.arange(32)))  # |(3, +-4, 0)| = 5 except at 0
    acc[1, 1, 0] = 4.0
    result = features.acc_describe(acc, 32.0)
    assert result["acc_magnitude_mean"] == pytest.approx([64.0, 5.0])
    assert result["acc_magnitude_sd"] == pytest.approx([0.0, 0.0], abs=1e-12)
    with pytest.raises(InputError, match=r"\(N, 3, T\)"):
        features.acc_describe(np.zeros((1, 2, 8)), 32.0)


def _modalities() -> dict[str, ModalityShape]:
    return {"bvp": ModalityShape(1, int(10 * PPG_HZ), PPG_HZ, ["bvp"]),
            "gsr": ModalityShape(1, int(10 * EDA_HZ), EDA_HZ, ["gsr"]),
            "st": ModalityShape(1, int(10 * EDA_HZ), EDA_HZ, ["st"]),
            "eeg": ModalityShape(2, 16, 8.0, ["AF3", "T7"])}


def test_extract_names_kinds_and_keeps_nan():
    modalities = _modalities()
    arrays = {"bvp": np.stack([_ppg(60.0), np.zeros(640)])[:, None],
              "gsr": np.full((2, 1, 40), 1.0), "st": np.full((2, 1, 40), 33.0),
              "eeg": np.ones((2, 2, 16))}
    table = features.extract(arrays, modalities)
    assert len(table) == 2
    assert {"bvp.ppg_heart_rate", "gsr.eda_scr_per_min", "st.temp_slope",
            "eeg.AF3_mean", "eeg.T7_slope"} <= set(table.columns)
    assert np.isnan(table["bvp.ppg_heart_rate"].iloc[1])
    assert table["bvp.ppg_heart_rate"].iloc[0] == pytest.approx(60.0, abs=4.0)
    # Told: the temperature modality described only by generic statistics.
    generic = features.extract(arrays, modalities, kinds={"st": None})
    assert "st.st_mean" in generic.columns and "st.temp_mean" not in generic.columns
    with pytest.raises(InputError, match="unknown signal kind"):
        features.extract(arrays, modalities, kinds={"st": "thermometer"})
    with pytest.raises(InputError, match="no modality"):
        features.extract(arrays, modalities, kinds={"emg": "eda"})


# --- the feature baseline ---------------------------------------------------------------


def _window_set(participants: int = 8, per_class: int = 12, seed: int = 0) -> WindowSet:
    """Skin conductance whose level rises with the label by 0.5 uS, on top of
    a per-participant offset of several uS (people differ far more from each
    other than from themselves): only a per-participant step sees the label."""
    rng = np.random.default_rng(seed)
    rows, gsr = [], []
    for p in range(participants):
        offset = rng.uniform(1.0, 12.0)
        for label in (0, 2):
            for k in range(per_class):
                rows.append({"participant": f"P{p:02d}", "trial": 1 + label, "window": k,
                             "label": label})
                level = offset + 0.5 * (label == 2) + rng.normal(0, 0.1)
                gsr.append(level + rng.normal(0, 0.005, 40))
    meta = pd.DataFrame(rows)
    modalities = {"gsr": ModalityShape(1, 40, EDA_HZ, ["gsr"])}
    return WindowSet(meta, {"gsr": np.asarray(gsr, dtype=np.float32)[:, None]}, modalities, {})


def test_participant_zscore_statistics():
    table = pd.DataFrame({"a": [1.0, 3.0, 10.0, 20.0, 30.0], "b": [5.0, 5.0, 1.0, np.nan, 3.0]})
    who = np.array(["x", "x", "y", "y", "y"])
    scored = feature_baseline.participant_zscore(table, who)
    for person in ("x", "y"):
        column = scored["a"][who == person]
        assert column.mean() == pytest.approx(0.0)
        assert column.std(ddof=0) == pytest.approx(1.0)
    assert scored["b"][who == "x"].tolist() == [0.0, 0.0]  # constant: centred only
    assert np.isnan(scored["b"].iloc[3])
    assert scored["b"].iloc[2] == pytest.approx(-1.0)
    with pytest.raises(InputError, match="participants for"):
        feature_baseline.participant_zscore(table, who[:3])


def test_baseline_uses_fit_apms_folds():
    windows = _window_set()
    settings = feature_baseline.FeatureBaselineSettings(folds=3, seed=4)
    result = feature_baseline.cross_validate(windows, settings)
    folds = make_folds(windows.meta, 3, "participant", 4)
    assert [f["participants"] for f in result["per_fold"]] == \
        [fold.participants(windows.meta)["test"] for fold in folds]
    oof = result["oof"]
    assert len(oof) == len(windows) and not oof.duplicated(["participant", "trial", "window"]).any()
    columns = [f"prob_{name}" for name in windows.labels]
    assert [c for c in oof.columns if c.startswith("prob_")] == columns
    np.testing.assert_allclose(oof[columns].sum(axis=1), 1.0)
    for fold in folds:
        assert set(oof.index[oof["fold"] == fold.index]) == set(fold.test.tolist())


@pytest.mark.parametrize("classifier", [  # the tree ensembles take seconds: make test runs them
    name if name == "logistic_regression" else pytest.param(name, marks=pytest.mark.slow)
    for name in feature_baseline.CLASSIFIERS])
def test_participant_normalisation_recovers_what_people_differences_hide(classifier):
    windows = _window_set()
    table = features.window_set_features(windows)
    result = {norm: feature_baseline.cross_validate(
        windows, feature_baseline.FeatureBaselineSettings(classifier=classifier, folds=4,
                                                          normalisation=norm),
        features=table)["summary"] for norm in ("dataset", "participant")}
    assert result["participant"]["auroc"]["mean"] > 0.95
    assert result["participant"]["macro_f1"]["mean"] > 0.9
    assert result["dataset"]["auroc"]["mean"] < result["participant"]["auroc"]["mean"] - 0.2


def test_scores_of_known_probabilities():
    labels = np.array([0, 0, 2, 2])
    probabilities = np.array([[0.9, 0.1], [0.4, 0.6], [0.3, 0.7], [0.2, 0.8]])
    result = feature_baseline.scores(labels, probabilities, np.array([0, 2]))
    assert result["auroc"] == pytest.approx(1.0)        # every high above every low
    assert result["balanced_accuracy"] == pytest.approx(0.75)
    one_class = feature_baseline.scores(labels[:2], probabilities[:2], np.array([0, 2]))
    assert np.isnan(one_class["auroc"])
    with pytest.raises(InputError, match="classifier"):
        feature_baseline.FeatureBaselineSettings(classifier="xgboost")


def test_scores_auroc_with_two_of_three_classes_is_fit_apms():
    from husformer.cv import classification_metrics

    # Ranked by p(high) alone the low window of p(high) 0.3 beats the high one
    # of 0.25; relative to p(low) + p(high), as fit-apm scores, it does not.
    labels = np.array([0, 0, 2, 2])
    probabilities = np.array([[0.7, 0.0, 0.3], [0.8, 0.1, 0.1],
                              [0.05, 0.7, 0.25], [0.1, 0.1, 0.8]])
    result = feature_baseline.scores(labels, probabilities, np.array([0, 1, 2]))
    fit_apm = classification_metrics(labels, probabilities.argmax(axis=1),
                                     ["low", "medium", "high"], probabilities)["auroc"]
    assert result["auroc"] == pytest.approx(fit_apm) == pytest.approx(1.0)
