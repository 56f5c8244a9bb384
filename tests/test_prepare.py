"""`prepare` end to end on tiny bags: the known-signal trip, MCAP == db3,
determinism, readers, label rules, and a clear error for every bad input."""

from __future__ import annotations

import json
import sqlite3

import numpy as np
import pandas as pd
import pyarrow.dataset as pads
import pytest
from bag_fixtures import NS, T0, TEST_RATE, TEST_SPEC, write_folder, write_mcap, write_spec
from fixtures import assert_no_artifact

from mocas_tools.errors import InputError
from mocas_tools.prepare import PrepareOptions, prepare
from mocas_tools.spec import load_spec
from mocas_tools.windows import read_windows


def run(folder, root, spec_text=TEST_SPEC, workers=1, force=False, **options):
    spec = load_spec(write_spec(folder, spec_text))
    return prepare(folder, spec, PrepareOptions(rate_hz=TEST_RATE, **options), root,
                   workers=workers, force=force)


def fails(folder, root, pattern, **kwargs):
    with pytest.raises(InputError, match=pattern) as caught:
        run(folder, root, **kwargs)
    assert_no_artifact(root)
    assert "\n" not in str(caught.value)
    return str(caught.value)


def edit_topic(participant, trial, topic, change):
    """A topics_hook changing one topic of one bag."""
    def hook(p, t, topics):
        if (p, t) == (participant, trial):
            topics[topic] = change(*topics[topic])
        return topics
    return hook


# ------------------------------------------------------------ the known signal

SINE_SPEC = """
name = "sine"
[modalities.fast]
topic = "s/fast"
type = "std_msgs/msg/Float32MultiArray"
array_length = 3
elements = [2]
native_rate_hz = 64
target_rate_hz = 100
[modalities.slow]
topic = "s/slow"
type = "std_msgs/msg/Float32"
native_rate_hz = 4
target_rate_hz = 4
"""


def fit_sine(times_s, values, frequency):
    design = np.column_stack([np.sin(2 * np.pi * frequency * times_s),
                              np.cos(2 * np.pi * frequency * times_s), np.ones_like(times_s)])
    (a, b, _), *_ = np.linalg.lstsq(design, values, rcond=None)
    return np.hypot(a, b), np.arctan2(b, a)


def test_a_sine_comes_back_at_its_amplitude_and_phase(tmp_path):
    start = T0 + 50 * NS
    amplitude, phase, frequency = 2.5, 0.7, 3.0
    slow_amplitude, slow_phase, slow_frequency = 4.0, -1.1, 0.25
    # messages 3.1 ms off the grid the resampler uses, as a real clock would be
    fast_t = start - 2 * NS + 3_100_000 + np.arange(14 * 64) * NS // 64
    slow_t = start - 2 * NS + 41_000_000 + np.arange(14 * 4) * NS // 4
    rel = lambda t: (t - start) / NS  # noqa: E731
    fast = np.column_stack([np.full(len(fast_t), 9.0), np.full(len(fast_t), -9.0),
                            amplitude * np.sin(2 * np.pi * frequency * rel(fast_t) + phase)])
    slow = slow_amplitude * np.sin(2 * np.pi * slow_frequency * rel(slow_t) + slow_phase) + 30
    write_mcap(tmp_path / "rec" / "a.mcap",
               {"s/fast": ("std_msgs/msg/Float32MultiArray", fast_t, fast.astype(np.float32)),
                "s/slow": ("std_msgs/msg/Float32", slow_t, slow.astype(np.float32))})
    pd.DataFrame([{"participant": "P01", "trial": 1, "cameras": 1, "robot_speed": 100,
                   "isa": 0, "tlx_mental": 1, "tlx_physical": 1, "tlx_temporal": 1,
                   "tlx_performance": 1, "tlx_effort": 1, "tlx_frustration": 1,
                   "sam_valence": 0, "sam_arousal": 0, "score": 0, "workload": "low",
                   "recording": "a.mcap", "start_ns": start, "end_ns": start + 10 * NS}]
                 ).to_csv(tmp_path / "rec" / "trials.csv", index=False)
    dataset = read_windows(run(tmp_path / "rec", tmp_path / "out", SINE_SPEC))
    assert len(dataset) == 10 and dataset.arrays["fast"].shape == (10, 1, 100)
    window_start = (dataset.meta["t_start_ns"].to_numpy() - start) / NS
    times = (window_start[:, None] + np.arange(100) / 100).ravel()
    got_amplitude, got_phase = fit_sine(times, dataset.arrays["fast"][:, 0].ravel(), frequency)
    assert got_amplitude == pytest.approx(amplitude, rel=0.01)
    assert got_phase == pytest.approx(phase, abs=0.01)
    slow_times = (window_start[:, None] + np.arange(4) / 4).ravel()
    got_amplitude, got_phase = fit_sine(slow_times, dataset.arrays["slow"][:, 0].ravel(),
                                        slow_frequency)
    assert got_amplitude == pytest.approx(slow_amplitude, rel=0.01)
    assert got_phase == pytest.approx(slow_phase, abs=0.01)


# ------------------------------------------------------------ the happy path

def test_mcap_and_db3_give_identical_windows(tmp_path):
    from_mcap = read_windows(run(write_folder(tmp_path / "m"), tmp_path / "out_m"))
    from_db3 = read_windows(run(write_folder(tmp_path / "d", fmt="db3"), tmp_path / "out_d"))
    pd.testing.assert_frame_equal(from_mcap.meta, from_db3.meta)
    for name in from_mcap.arrays:
        np.testing.assert_array_equal(from_mcap.arrays[name], from_db3.arrays[name])
    assert len(from_mcap) == 2 * 2 * 4


def test_layout_shapes_and_manifest(tmp_path):
    folder = write_folder(tmp_path / "rec")
    path = run(folder, tmp_path / "out")
    assert path.parent == tmp_path / "out" / "datasets" and path.name.startswith("rec-windows-")
    info = json.loads((path / "manifest.json").read_text())["info"]
    assert list(info["modalities"]) == ["eeg", "bvp", "gsr"]
    assert info["modalities"]["eeg"] == {"channels": 2, "samples": 40, "rate_hz": 40.0,
                                         "channel_names": ["a", "b"]}
    assert info["modalities"]["bvp"]["samples"] == 20 and info["modalities"]["gsr"]["samples"] == 4
    assert info["windows_kept"] == 16
    assert info["windows_dropped"] == {"gap": 0, "non_finite": 0, "outside_recording": 0}
    assert info["bad_recordings"] == [] and info["dropped_modalities"] == []
    assert info["spec"]["modalities"]["eeg"]["elements"] == [1, 2]
    assert sorted(p.name for p in (path / "windows").iterdir()) == ["participant=P01",
                                                                    "participant=P02"]
    # pandas and pyarrow.dataset read it as it is
    frame = pd.read_parquet(path / "windows")
    assert len(frame) == 16 and set(frame["participant"].astype(str)) == {"P01", "P02"}
    assert len(frame["eeg"].iloc[0]) == 2 * 40
    table = pads.dataset(path / "windows", format="parquet", partitioning="hive").to_table()
    assert table.num_rows == 16 and "participant" in table.schema.names
    trials = pd.read_parquet(path / "trials.parquet")
    pd.testing.assert_frame_equal(trials, pd.read_csv(folder / "trials.csv"), check_dtype=False)


def test_duckdb_reads_the_dataset_as_it_is(tmp_path):
    duckdb = pytest.importorskip("duckdb")
    path = run(write_folder(tmp_path / "rec"), tmp_path / "out")
    rows = duckdb.sql(
        f"SELECT participant, count(*) AS n, min(len(eeg)) AS width FROM read_parquet("
        f"'{path}/windows/*/*.parquet', hive_partitioning = true) GROUP BY participant "
        "ORDER BY participant").fetchall()
    assert rows == [("P01", 8, 80), ("P02", 8, 80)]


def test_eeg_channels_are_the_spec_elements(tmp_path):
    """Element 1 and 2 of the 4-value array, and nothing else, end up as channels."""
    def hook(p, t, topics):
        type_name, times, values = topics["sensors/eeg"]
        values = np.zeros_like(values)
        values[:, 0], values[:, 1], values[:, 2], values[:, 3] = -5, 1.5, -2.5, 7
        topics["sensors/eeg"] = (type_name, times, values)
        return topics
    data = read_windows(run(write_folder(tmp_path / "rec", topics_hook=hook), tmp_path / "out"))
    # resample_poly's polyphase FIR passes DC with a ripple of about 1e-3
    np.testing.assert_allclose(data.arrays["eeg"][:, 0], 1.5, rtol=2e-3)
    np.testing.assert_allclose(data.arrays["eeg"][:, 1], -2.5, rtol=2e-3)


def test_same_input_same_windows_and_workers_do_not_matter(tmp_path):
    folder = write_folder(tmp_path / "rec", participants=("P01", "P02", "P03"))
    one = run(folder, tmp_path / "a")
    two = run(folder, tmp_path / "b", workers=2)
    assert one.name == two.name
    first, second = read_windows(one), read_windows(two)
    pd.testing.assert_frame_equal(first.meta, second.meta)
    for name in first.arrays:
        np.testing.assert_array_equal(first.arrays[name], second.arrays[name])
    assert run(folder, tmp_path / "a") == one  # reused, not redone


def test_hop_gives_overlapping_windows(tmp_path):
    data = read_windows(run(write_folder(tmp_path / "rec", participants=("P01",), trials=(1,)),
                            tmp_path / "out", hop_s=0.5))
    assert list(data.meta["window"]) == list(range(7))
    np.testing.assert_array_equal(data.arrays["eeg"][1, :, :20], data.arrays["eeg"][0, :, 20:])


def test_label_rules(tmp_path):
    folder = write_folder(tmp_path / "rec", participants=("P01", "P02", "P03"))
    trials = pd.read_csv(folder / "trials.csv")
    by_workload = read_windows(run(folder, tmp_path / "w"))
    expected = trials.set_index(["participant", "trial"])["workload"].map(
        {"low": 0, "medium": 1, "high": 2})
    keys = list(zip(by_workload.meta["participant"], by_workload.meta["trial"]))
    assert list(by_workload.meta["label"]) == [expected[k] for k in keys]
    trials["isa"] = [-2, -1, 0, 1, 2, 2]
    trials.to_csv(folder / "trials.csv", index=False)
    by_isa = read_windows(run(folder, tmp_path / "i", label_rule="isa-tertiles"))
    # tertiles of (-2, -1, 0, 1, 2, 2): <= -0.33 low, <= 1.33 medium, else high
    isa_label = {-2: 0, -1: 0, 0: 1, 1: 1, 2: 2}
    assert list(by_isa.meta["label"]) == [isa_label[int(v)] for v in by_isa.meta["isa"]]
    assert json.loads((run(folder, tmp_path / "t", label_rule="tlx-tertiles") /
                       "manifest.json").read_text())["info"]["label_rule"] == "tlx-tertiles"


# ------------------------------------------------------------ dropping, counted

def test_nan_burst_and_gap_drop_windows_by_reason(tmp_path):
    def nan_burst(type_name, times, values):
        values = values.copy()
        inside = (times >= T0 + 1100 * NS + NS) & (times < T0 + 1100 * NS + NS + NS // 4)
        values[inside] = np.nan  # 0.25 s of NaN inside window 1 of P02 trial 1
        return type_name, times, values

    def gap(type_name, times, values):
        keep = ~((times > T0 + 1200 * NS + 2 * NS + NS // 10) &
                 (times < T0 + 1200 * NS + 2 * NS + NS // 2))
        return type_name, times[keep], values[keep]

    def hook(p, t, topics):
        if (p, t) == ("P02", 1):   # starts at T0 + 1100 s
            topics["sensors/bvp"] = nan_burst(*topics["sensors/bvp"])
        if (p, t) == ("P02", 2):   # starts at T0 + 1200 s
            topics["sensors/gsr"] = gap(*topics["sensors/gsr"])
        return topics
    path = run(write_folder(tmp_path / "rec", topics_hook=hook), tmp_path / "out")
    data = read_windows(path)
    info = data.manifest["info"]
    assert info["windows_dropped"]["non_finite"] >= 1 and info["windows_dropped"]["gap"] >= 1
    assert info["windows_kept"] + sum(info["windows_dropped"].values()) == 16
    assert len(data) == info["windows_kept"]
    kept = set(zip(data.meta["participant"], data.meta["trial"], data.meta["window"]))
    assert ("P02", 1, 1) not in kept and ("P02", 2, 2) not in kept
    assert ("P02", 1, 3) in kept and ("P01", 1, 1) in kept
    for array in data.arrays.values():
        assert np.isfinite(array).all()


def test_small_gap_within_tolerance_is_bridged(tmp_path):
    def hook(p, t, topics):
        type_name, times, values = topics["sensors/bvp"]
        drop = np.zeros(len(times), bool)
        drop[40] = True  # one missing 16 Hz sample: a 125 ms step, within 62.5 ms + 0.1 s
        topics["sensors/bvp"] = (type_name, times[~drop], values[~drop])
        return topics
    folder = write_folder(tmp_path / "rec", participants=("P01",), trials=(1,), topics_hook=hook)
    path = run(folder, tmp_path / "out")
    assert json.loads((path / "manifest.json").read_text())["info"]["windows_kept"] == 4
    strict = json.loads((run(folder, tmp_path / "strict", gap_tolerance_s=0.0) /
                         "manifest.json").read_text())["info"]
    assert strict["windows_kept"] < 4 and strict["windows_dropped"]["gap"] >= 1


def test_duplicate_messages_are_dropped_and_counted(tmp_path):
    def hook(p, t, topics):
        type_name, times, values = topics["sensors/gsr"]
        topics["sensors/gsr"] = (type_name, np.repeat(times, 2), np.repeat(values, 2))
        return topics
    folder = write_folder(tmp_path / "rec", participants=("P01",), trials=(1,), topics_hook=hook)
    clean = write_folder(tmp_path / "clean", participants=("P01",), trials=(1,))
    data, reference = read_windows(run(folder, tmp_path / "a")), read_windows(run(clean, tmp_path / "b"))
    np.testing.assert_array_equal(data.arrays["gsr"], reference.arrays["gsr"])
    assert data.manifest["info"]["messages_dropped"]["duplicate"] == 4 * 6


# ------------------------------------------------------------ bad input, one test each

def test_truncated_mcap(tmp_path):
    folder = write_folder(tmp_path / "rec")
    bag = folder / "recordings" / "P01_T2.mcap"
    bag.write_bytes(bag.read_bytes()[:-300])
    fails(folder, tmp_path / "out", r"P01_T2\.mcap: corrupt or truncated at byte \d+ .*"
                                    r"--recover reads them")


def test_corrupt_chunk(tmp_path):
    folder = write_folder(tmp_path / "rec")
    bag = folder / "recordings" / "P02_T1.mcap"
    data = bytearray(bag.read_bytes())
    data[200:260] = bytes(60)
    bag.write_bytes(bytes(data))
    fails(folder, tmp_path / "out", r"P02_T1\.mcap: corrupt")


def test_db3_that_is_not_a_bag(tmp_path):
    folder = write_folder(tmp_path / "rec", fmt="db3")
    db3 = folder / "recordings" / "P01_T1" / "P01_T1_0.db3"
    db3.unlink()
    connection = sqlite3.connect(db3)
    connection.execute("CREATE TABLE notes(text TEXT)")
    connection.commit()
    connection.close()
    fails(folder, tmp_path / "out", r"P01_T1_0\.db3: not a ROS2 \.db3 bag")


def test_missing_topic_fails_or_drops_the_modality(tmp_path):
    def hook(p, t, topics):
        if (p, t) == ("P01", 2):
            del topics["sensors/gsr"]
        return topics
    folder = write_folder(tmp_path / "rec", topics_hook=hook)
    fails(folder, tmp_path / "out", r"P01_T2\.mcap: missing topic sensors/gsr")
    spec = TEST_SPEC.replace('target_rate_hz = 4\n', 'target_rate_hz = 4\non_missing = "drop"\n')
    data = read_windows(run(folder, tmp_path / "out", spec))
    assert list(data.modalities) == ["eeg", "bvp"] and len(data) == 16
    assert data.manifest["info"]["dropped_modalities"][0]["modality"] == "gsr"
    assert "P01_T2.mcap" in data.manifest["info"]["dropped_modalities"][0]["reason"]


def test_unknown_message_type(tmp_path):
    folder = write_folder(tmp_path / "rec", participants=("P01",), trials=(1,), fmt="db3")
    bag = folder / "recordings" / "P01_T1" / "P01_T1_0.db3"
    connection = sqlite3.connect(bag)
    connection.execute("UPDATE topics SET type = 'acme_msgs/msg/Gsr' WHERE name = 'sensors/gsr'")
    connection.commit()
    connection.close()
    spec = TEST_SPEC.replace('topic = "sensors/gsr"\ntype = "std_msgs/msg/Float32"',
                             'topic = "sensors/gsr"\ntype = "acme_msgs/msg/Gsr"\nelements = [0]')
    fails(folder, tmp_path / "out", r"P01_T1: topic sensors/gsr: unknown message type "
                                    r"acme_msgs/msg/Gsr", spec_text=spec)
    fails(folder, tmp_path / "out2", r"P01_T1: topic sensors/gsr: message type "
                                     r"acme_msgs/msg/Gsr, the spec's modality 'gsr' expects "
                                     r"std_msgs/msg/Float32")


def test_wrong_array_length(tmp_path):
    hook = edit_topic("P02", 2, "sensors/eeg", lambda ty, t, v: (ty, t, v[:, :3]))
    fails(write_folder(tmp_path / "rec", topics_hook=hook), tmp_path / "out",
          r"P02_T2\.mcap: topic sensors/eeg: wrong array length: messages hold 3 values, "
          r"the spec's modality 'eeg' expects 4")


def test_empty_trial(tmp_path):
    folder = write_folder(tmp_path / "rec")
    trials = pd.read_csv(folder / "trials.csv")
    trials.loc[1, ["start_ns", "end_ns"]] = [T0, T0 + 4 * NS]  # long before its bag's data
    trials.to_csv(folder / "trials.csv", index=False)
    fails(folder, tmp_path / "out", r"P01_T2\.mcap: trial P01/2 \(trials\.csv row 3\): "
                                    r"[0-9.]+ s before the recording starts")
    trials.loc[1, "end_ns"] = trials.loc[1, "start_ns"]
    trials.to_csv(folder / "trials.csv", index=False)
    fails(folder, tmp_path / "out", r"trials\.csv: row 3: empty trial")


def test_time_going_backwards(tmp_path):
    def backwards(type_name, times, values):
        times = times.copy()
        times[10], times[11] = times[11], times[10]
        return type_name, times, values
    hook = edit_topic("P01", 1, "sensors/bvp", backwards)
    folder = write_folder(tmp_path / "rec", topics_hook=hook)
    fails(folder, tmp_path / "out", r"P01_T1\.mcap: topic sensors/bvp: time goes backwards at "
                                    r"message 11")


def test_write_mcap_keeps_file_order_for_backwards_times(tmp_path):
    """The backwards-time test above relies on the bag holding messages in file order."""
    times = np.array([T0, T0 + 2, T0 + 1])
    path = write_mcap(tmp_path / "b.mcap", {"x": ("std_msgs/msg/Float32", times, [1, 2, 3])})
    from mocas_tools.sources.mcap_source import read_mcap
    np.testing.assert_array_equal(read_mcap(path)["x"].log_time_ns, times)


def test_all_nan_recording_drops_everything_and_says_so(tmp_path):
    hook = edit_topic("P01", 1, "sensors/bvp", lambda ty, t, v: (ty, t, np.full_like(v, np.nan)))
    fails(write_folder(tmp_path / "rec", participants=("P01",), trials=(1,), topics_hook=hook),
          tmp_path / "out", r"every window was dropped \(.*'non_finite': 4")


def test_trials_table_with_a_missing_column(tmp_path):
    folder = write_folder(tmp_path / "rec")
    pd.read_csv(folder / "trials.csv").drop(columns=["end_ns", "workload"]).to_csv(
        folder / "trials.csv", index=False)
    fails(folder, tmp_path / "out", r"trials\.csv: missing required column\(s\) end_ns, workload")


def test_recording_that_does_not_exist(tmp_path):
    folder = write_folder(tmp_path / "rec")
    (folder / "recordings" / "P02_T2.mcap").unlink()
    fails(folder, tmp_path / "out", r"P02_T2\.mcap: recording does not exist")


def test_skip_bad_lists_the_bad_and_prepares_the_rest(tmp_path):
    folder = write_folder(tmp_path / "rec", participants=("P01", "P02", "P03"))
    (folder / "recordings" / "P02_T2.mcap").unlink()
    bag = folder / "recordings" / "P03_T1.mcap"
    bag.write_bytes(bag.read_bytes()[:1000])
    fails(folder, tmp_path / "out", r"and 1 more bad recording")
    data = read_windows(run(folder, tmp_path / "out", skip_bad=True))
    bad = data.manifest["info"]["bad_recordings"]
    assert [entry["recording"] for entry in bad] == ["recordings/P02_T2.mcap",
                                                    "recordings/P03_T1.mcap"]
    assert "does not exist" in bad[0]["reason"] and "corrupt or truncated" in bad[1]["reason"]
    assert len(data) == 4 * 4
    assert ("P02", 2) not in set(zip(data.meta["participant"], data.meta["trial"]))
    table = pd.read_csv(folder / "trials.csv")
    lost = table[table["recording"].isin(["recordings/P02_T2.mcap", "recordings/P03_T1.mcap"])]
    assert data.manifest["info"]["skipped_trials"] == [
        {"participant": r.participant, "trial": r.trial, "row": row + 2, "recording": r.recording}
        for row, r in zip(lost.index, lost.itertuples())]


def test_skip_bad_summary_names_the_participants_and_trials_left_out(tmp_path, capsys):
    from awac.cli import main

    folder = write_folder(tmp_path / "rec", participants=("P01", "P02", "P03"))
    for name in ("P02_T2", "P03_T1", "P03_T2"):
        (folder / "recordings" / f"{name}.mcap").unlink()
    capsys.readouterr()
    assert main(["prepare", str(folder), "--spec", str(write_spec(folder)), "--rate",
                 str(TEST_RATE), "--root", str(tmp_path / "out"), "--skip-bad"]) == 0
    err = " ".join(capsys.readouterr().err.split())
    assert "prepare: 3 recordings (3 bad, skipped)" in err
    assert ("prepare: left out with bad recordings (3 trial(s) of 2 participant(s)): "
            "P02 trial 2; P03 trials 1, 2") in err


def test_cli_reports_bad_input_in_one_line_and_prints_the_artifact(tmp_path, capsys):
    from awac.cli import main

    folder = write_folder(tmp_path / "rec", participants=("P01",), trials=(1,))
    spec = write_spec(tmp_path, TEST_SPEC)
    args = ["prepare", str(folder), "--spec", str(spec), "--rate", "40", "--root",
            str(tmp_path / "out"), "--quiet"]
    assert main(args) == 0
    printed = capsys.readouterr().out.strip().splitlines()[-1]
    assert read_windows(printed).manifest["info"]["windows_kept"] == 4
    pd.read_csv(folder / "trials.csv").drop(columns=["workload"]).to_csv(folder / "trials.csv",
                                                                         index=False)
    assert main(args + ["--force"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "trials.csv: missing required column(s) workload" in err[0]
    assert main(args[:4] + ["--window-s", "0.33", "--root", str(tmp_path / "o2")]) == 2
    assert "not a whole number of samples" in capsys.readouterr().err


# ------------------------------------------------------------ the simulated cohort

@pytest.fixture(scope="module")
def small_cohort(tmp_path_factory):
    from fixtures import make_tiny_cohort

    return make_tiny_cohort(tmp_path_factory.mktemp("cohort") / "tiny", participants=2)


@pytest.mark.slow
def test_cli_smoke_on_the_simulated_cohort_with_the_mocas_spec(small_cohort, tmp_path, capsys):
    from awac.cli import main

    assert main(["prepare", str(small_cohort), "--spec", "mocas", "--root", str(tmp_path),
                 "--workers", "2", "--quiet"]) == 0
    data = read_windows(capsys.readouterr().out.strip().splitlines()[-1])
    shapes = {name: (m.channels, m.samples) for name, m in data.modalities.items()}
    assert shapes == {"eeg": (5, 100), "pow": (25, 8), "met": (7, 2), "bvp": (1, 100),
                      "gsr": (1, 4), "st": (1, 4), "acc": (3, 100), "hr": (1, 1),
                      "ear": (3, 100), "expression": (8, 100)}
    assert len(data) == 2 * 3 * 20 and data.manifest["inputs"]["recordings"] == json.loads(
        (small_cohort / "manifest.json").read_text())["fingerprint"]
    assert sorted(set(data.meta["participant"])) == ["P01", "P02"]


@pytest.mark.slow
def test_simulated_tiny_cohort_mcap_and_db3_give_identical_windows(tmp_path):
    from fixtures import make_tiny_cohort

    cohorts = {}
    for fmt in ("mcap", "db3"):
        folder = make_tiny_cohort(tmp_path / f"cohort_{fmt}", bag_format=fmt)
        assert any((folder / "recordings").glob("*/*.db3" if fmt == "db3" else "*.mcap"))
        cohorts[fmt] = read_windows(prepare(folder, load_spec("mocas"), PrepareOptions(),
                                            tmp_path / f"root_{fmt}", workers=2))
    mcap, db3 = cohorts["mcap"], cohorts["db3"]
    pd.testing.assert_frame_equal(mcap.meta, db3.meta)
    for name in mcap.arrays:
        np.testing.assert_array_equal(mcap.arrays[name], db3.arrays[name])
    assert len(mcap) == 5 * 3 * 20 and mcap.manifest["info"]["bad_recordings"] == []


def test_bag_that_starts_and_ends_with_the_trial_keeps_every_window(tmp_path):
    """No lead-in data: the edges are held for the filter, not counted as gaps."""
    def hook(p, t, topics):
        start = T0 + (0 * 10 + t) * 100 * NS
        for topic, (type_name, times, values) in topics.items():
            inside = (times >= start) & (times < start + 4 * NS)
            topics[topic] = (type_name, times[inside], values[inside])
        return topics
    folder = write_folder(tmp_path / "rec", participants=("P01",), trials=(1,), topics_hook=hook)
    info = read_windows(run(folder, tmp_path / "out")).manifest["info"]
    assert info["windows_kept"] == 4, info["windows_dropped"]


def test_device_starting_late_drops_the_windows_before_it(tmp_path):
    def hook(p, t, topics):
        start = T0 + (0 * 10 + t) * 100 * NS
        type_name, times, values = topics["sensors/eeg"]
        late = times >= start + 2 * NS + NS // 2
        topics["sensors/eeg"] = (type_name, times[late], values[late])
        return topics
    folder = write_folder(tmp_path / "rec", participants=("P01",), trials=(1,), topics_hook=hook)
    data = read_windows(run(folder, tmp_path / "out"))
    assert list(data.meta["window"]) == [3]
    assert data.manifest["info"]["windows_dropped"]["outside_recording"] == 3


def test_resampling_removes_what_the_target_rate_cannot_hold():
    """128 Hz -> 40 Hz: a 5 Hz sine passes, a 30 Hz one (above the 20 Hz
    Nyquist limit) is filtered out instead of aliasing to 10 Hz."""
    from mocas_tools.align import align_trial

    times = T0 - 2 * NS + np.arange(14 * 128) * NS // 128
    seconds = (times - T0) / NS
    for frequency, expected in ((5.0, 1.0), (30.0, 0.0)):
        values = np.sin(2 * np.pi * frequency * seconds).astype(np.float32)[:, None]
        aligned = align_trial(times, values, T0, T0 + 10 * NS, 128, 40, 1, 1, 0.05, "test")
        assert (aligned.marks == 0).all()
        rms = np.sqrt(np.mean(aligned.windows ** 2)) * np.sqrt(2)
        assert rms == pytest.approx(expected, abs=0.02)
