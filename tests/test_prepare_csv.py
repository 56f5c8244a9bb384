"""`awac prepare` on the Husformer windowed CSV release: rows come back as the
same window dataset (arrays, labels, participants, trials), and every bad
row is a one-line InputError naming the file, row and column, with no artifact."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow.dataset as pads
import pytest

from awac.cli import main
from mocas_tools.errors import InputError
from mocas_tools.prepare import prepare_windowed_csv
from mocas_tools.sources.csv_source import write_husformer_csv
from mocas_tools.spec import load_spec
from mocas_tools.windows import read_trials, read_windows

SHIPPED = load_spec("husformer_csv")


def husformer_arrays(rows: int, seed: int) -> dict[str, np.ndarray]:
    """Random windows in the shipped spec's shapes (1x6, 1x128, 5x128, 25x8, 1x1)."""
    rng = np.random.default_rng(seed)
    return {m.column: rng.normal(size=(rows, m.channels, m.samples)).astype(np.float32)
            for m in SHIPPED.modalities}


def write_participant(path, labels, seed, columns=None):
    arrays = husformer_arrays(len(labels), seed)
    write_husformer_csv(path, arrays, labels, columns)
    return arrays


def assert_no_artifact(root):
    datasets = root / "datasets"
    assert not datasets.exists() or list(datasets.iterdir()) == []


def fails(source, root, pattern, **kwargs):
    with pytest.raises(InputError, match=pattern) as caught:
        prepare_windowed_csv(source, SHIPPED, root, **kwargs)
    assert_no_artifact(root)
    assert "\n" not in str(caught.value)
    return str(caught.value)


# ------------------------------------------------------------ end to end

def test_cli_folder_of_per_participant_files_round_trips(tmp_path, capsys):
    folder = tmp_path / "husformer"
    folder.mkdir()
    labels_p1 = [0, 0, 0, 2, 2, 1]   # three trials by label runs: 3 + 2 + 1 windows
    labels_p2 = [1, 1, 0, 0]
    written = {"P01": write_participant(folder / "P1.csv", labels_p1, seed=1),
               "P02": write_participant(folder / "P02_windows.csv", labels_p2, seed=2)}
    root = tmp_path / "root"
    assert main(["prepare", str(folder), "--spec", "husformer_csv", "--root", str(root),
                 "--quiet"]) == 0
    dataset = capsys.readouterr().out.strip().splitlines()[-1]
    windows = read_windows(dataset)
    assert list(windows.modalities) == [m.name for m in SHIPPED.modalities]
    assert len(windows) == 10
    assert windows.meta["label"].tolist() == labels_p1 + labels_p2
    assert windows.meta["participant"].tolist() == ["P01"] * 6 + ["P02"] * 4
    assert windows.meta["trial"].tolist() == [0, 0, 0, 1, 1, 2, 0, 0, 1, 1]
    assert windows.meta["window"].tolist() == [0, 1, 2, 0, 1, 0, 0, 1, 0, 1]
    assert windows.meta["t_start_ns"].tolist() == [0, 10**9, 2 * 10**9, 0, 10**9, 0, 0,
                                                   10**9, 0, 10**9]
    for modality in SHIPPED.modalities:
        expected = np.concatenate([written[p][modality.column] for p in ("P01", "P02")])
        np.testing.assert_array_equal(windows.arrays[modality.name], expected)
    assert windows.meta["isa"].isna().all()         # answers unknown in this CSV: NaN
    assert (windows.meta["cameras"] == -1).all()
    info = json.loads((root / "datasets" / dataset.split("/")[-1] / "manifest.json").read_text()
                      )["info"]
    assert info["modalities"]["eeg"] == {"channels": 5, "samples": 128, "rate_hz": 128.0,
                                         "channel_names": ["AF3", "T7", "Pz", "T8", "AF4"]}
    assert info["modalities"]["pow"]["channels"] == 25 and info["modalities"]["pow"]["samples"] == 8
    assert info["windows_kept"] == 10 and info["labels"] == ["low", "medium", "high"]
    assert info["participant_grouping"] == {"P02_windows.csv": "file name", "P1.csv": "file name"}
    assert info["honest_splits"] == ["participant", "window"]
    trials = read_trials(dataset)
    assert len(trials) == 5
    assert trials["workload"].tolist() == ["low", "high", "medium", "medium", "low"]
    assert trials["windows"].tolist() == [3, 2, 1, 2, 2]
    assert trials["tlx_mental"].isna().all()
    # pandas and pyarrow.dataset read it as it is, partitioned by participant
    assert len(pd.read_parquet(f"{dataset}/windows")) == 10
    table = pads.dataset(f"{dataset}/windows", format="parquet", partitioning="hive").to_table()
    assert sorted(set(table.column("participant").to_pylist())) == ["P01", "P02"]


def test_participant_trial_and_answer_columns_are_used(tmp_path):
    rows = 6
    columns = {"subject": ["A", "A", "A", "B", "B", "B"], "trial": [3, 3, 4, 3, 3, 3],
               "cameras": [2, 2, 4, 3, 3, 3], "isa": [0.0, 0.0, 1.0, -1.0, -1.0, -1.0]}
    arrays = write_participant(tmp_path / "all.csv", [0, 0, 2, 1, 1, 1], seed=3, columns=columns)
    path = prepare_windowed_csv(tmp_path / "all.csv", SHIPPED, tmp_path / "root",
                                participant_column="subject")
    windows = read_windows(path)
    assert windows.meta["participant"].tolist() == columns["subject"]
    assert windows.meta["trial"].tolist() == columns["trial"]
    assert windows.meta["window"].tolist() == [0, 1, 0, 0, 1, 2]
    assert windows.meta["cameras"].tolist() == columns["cameras"]
    np.testing.assert_array_equal(windows.meta["isa"], np.float32(columns["isa"]))
    np.testing.assert_array_equal(windows.arrays["pow"], arrays["pow"])
    trials = read_trials(path)
    assert trials[["participant", "trial", "cameras"]].values.tolist() == [
        ["A", 3, 2], ["A", 4, 4], ["B", 3, 3]]
    assert windows.manifest["info"]["participant_grouping"] == {"all.csv": "column subject"}
    assert len(windows) == rows


def test_numeric_participant_column(tmp_path):
    write_participant(tmp_path / "all.csv", [0, 1, 1], seed=12, columns={"participant": [3, 3, 12]})
    windows = read_windows(prepare_windowed_csv(tmp_path / "all.csv", SHIPPED, tmp_path / "r"))
    assert windows.meta["participant"].tolist() == ["12", "3", "3"]   # sorted as text


def test_one_participant_says_only_the_window_split_is_honest(tmp_path):
    write_participant(tmp_path / "P07.csv", [0, 1, 2], seed=4)
    windows = read_windows(prepare_windowed_csv(tmp_path / "P07.csv", SHIPPED, tmp_path / "r"))
    assert windows.manifest["info"]["honest_splits"] == ["window"]
    assert set(windows.meta["participant"]) == {"P07"}


def test_same_csv_same_artifact_and_bytes(tmp_path):
    write_participant(tmp_path / "P01.csv", [0, 1, 2, 2], seed=5)
    first = prepare_windowed_csv(tmp_path / "P01.csv", SHIPPED, tmp_path / "a")
    second = prepare_windowed_csv(tmp_path / "P01.csv", SHIPPED, tmp_path / "b")
    assert first.name == second.name
    part = "windows/participant=P01/part-0.parquet"
    assert (first / part).read_bytes() == (second / part).read_bytes()
    write_participant(tmp_path / "P01.csv", [0, 1, 2, 2], seed=6)   # other values: other artifact
    assert prepare_windowed_csv(tmp_path / "P01.csv", SHIPPED, tmp_path / "a").name != first.name


def test_custom_spec_file(tmp_path):
    spec = tmp_path / "two.toml"
    spec.write_text('layout = "husformer-csv"\nwindow_s = 2.0\n'
                    '[modalities.eeg]\ncolumn = "EEG"\nchannels = 2\nsamples = 4\n')
    rng = np.random.default_rng(7)
    eeg = rng.normal(size=(3, 2, 4)).astype(np.float32)
    write_husformer_csv(tmp_path / "P03.csv", {"EEG": eeg, "ignored": eeg[:, :1, :2]}, [2, 2, 0])
    windows = read_windows(prepare_windowed_csv(tmp_path / "P03.csv", load_spec(spec),
                                                tmp_path / "root"))
    np.testing.assert_array_equal(windows.arrays["eeg"], eeg)
    assert windows.modalities["eeg"].rate_hz == 2.0        # 4 samples over a 2 s window
    assert windows.meta["t_start_ns"].tolist() == [0, 2 * 10**9, 0]


# ------------------------------------------------------------ bad input

def edited(tmp_path, edit, labels=(0, 1, 2)):
    """A valid P01.csv with one edit applied to its text frame."""
    path = tmp_path / "P01.csv"
    write_participant(path, list(labels), seed=8)
    frame = pd.read_csv(path, dtype=str, keep_default_na=False)
    edit(frame)
    frame.to_csv(path, index=False)
    return path


def set_cell(column, row, value):
    def edit(frame):
        frame.loc[row, column] = value
    return edit


def test_malformed_list_cell(tmp_path):
    cell = "[" + ", ".join(["1.0"] * 127) + ", x]"
    message = fails(edited(tmp_path, set_cell("m1x128", 1, cell)), tmp_path / "r",
                    r"P01\.csv: column m1x128: row 3: .*non-number")
    assert "P01.csv" in message


def test_cell_that_is_not_a_list(tmp_path):
    fails(edited(tmp_path, set_cell("eeg", 2, "0.5")), tmp_path / "r",
          r"P01\.csv: column eeg: row 4: cell '0\.5' is not a list")


def test_wrong_length_in_one_row(tmp_path):
    short = "[" + ", ".join(["1.0"] * 7) + "]"
    fails(edited(tmp_path, set_cell("pow", 1, short)), tmp_path / "r",
          r"P01\.csv: column pow: row 3 holds 7 values, row 2 holds 200")


def test_wrong_length_for_the_spec(tmp_path):
    def every_row_short(frame):
        frame["pow"] = "[" + ", ".join(["1.0"] * 199) + "]"
    fails(edited(tmp_path, every_row_short), tmp_path / "r",
          r"P01\.csv: column pow: 199 values per row, expected 25 x 8")


def test_unknown_label(tmp_path):
    fails(edited(tmp_path, set_cell("label", 2, "extreme")), tmp_path / "r",
          r"P01\.csv: row 4: label 'extreme' is not one of low, medium, high")


def test_missing_modality_column(tmp_path):
    fails(edited(tmp_path, lambda frame: frame.pop("m1x1")),
          tmp_path / "r", r"P01\.csv: no list column\(s\) m1x1")


def test_missing_label_column(tmp_path):
    fails(edited(tmp_path, lambda frame: frame.pop("label")),
          tmp_path / "r", r"P01\.csv: no 'label' column")


def test_non_finite_value(tmp_path):
    cell = "[" + ", ".join(["1.0"] * 5 + ["nan"]) + "]"
    fails(edited(tmp_path, set_cell("m1x6", 0, cell)), tmp_path / "r",
          r"P01\.csv: row 2: column m1x6: non-finite value")


def test_no_participant_anywhere(tmp_path):
    write_participant(tmp_path / "windows.csv", [0, 1], seed=9)
    fails(tmp_path / "windows.csv", tmp_path / "r", r"windows\.csv: no 'participant' column "
          r"and no P<number> in the file name")


def test_trial_with_several_labels(tmp_path):
    write_participant(tmp_path / "P01.csv", [0, 2], seed=10, columns={"trial": [1, 1]})
    fails(tmp_path / "P01.csv", tmp_path / "r", r"P01\.csv: participant P01 trial 1 has "
          "windows of several labels")


def test_trial_split_over_two_files(tmp_path):
    write_participant(tmp_path / "P01_a.csv", [0], seed=13, columns={"trial": [1]})
    write_participant(tmp_path / "P01_b.csv", [0], seed=14, columns={"trial": [1]})
    fails(tmp_path, tmp_path / "r", r"participant P01 trial 1 appears in several files "
          r"\(P01_a\.csv, P01_b\.csv\)")


def test_participant_column_needs_a_windowed_spec(tmp_path, capsys):
    assert main(["prepare", str(tmp_path), "--participant-column", "x", "--root",
                 str(tmp_path / "r"), "--quiet"]) != 0
    assert "--participant-column x: only for a windowed CSV spec" in capsys.readouterr().err


def test_bad_trial_value(tmp_path):
    write_participant(tmp_path / "P01.csv", [0, 0], seed=11, columns={"trial": ["1", "1.5"]})
    fails(tmp_path / "P01.csv", tmp_path / "r", r"P01\.csv: row 3: column trial must be an integer")


def test_empty_folder_and_bags_folder_spec_mismatch(tmp_path):
    fails(tmp_path, tmp_path / "r", r"folder holds no \.csv file")
    with pytest.raises(InputError, match="husformer-csv spec reads windowed CSVs"):
        from mocas_tools.prepare import PrepareOptions, prepare
        prepare(tmp_path, SHIPPED, PrepareOptions(), tmp_path / "r")


def test_cli_bad_input_is_one_line_and_exit_code(tmp_path, capsys):
    path = edited(tmp_path, set_cell("label", 1, "??"))
    code = main(["prepare", str(path), "--spec", "husformer_csv", "--root", str(tmp_path / "r"),
                 "--quiet"])
    assert code != 0
    error = capsys.readouterr().err.strip()
    assert error.startswith("awac prepare: error: ") and "P01.csv: row 3: label '??'" in error
    assert len(error.splitlines()) == 1
    assert_no_artifact(tmp_path / "r")


def test_spec_errors(tmp_path):
    from mocas_tools.spec import parse_spec
    with pytest.raises(InputError, match="unknown key"):
        parse_spec({"layout": "husformer-csv", "modalities": {"a": {"channels": 1, "samples": 1,
                                                                    "rate": 3}}}, "s")
    with pytest.raises(InputError, match="'channels' must be a positive integer"):
        parse_spec({"layout": "husformer-csv", "modalities": {"a": {"channels": 0,
                                                                    "samples": 1}}}, "s")
    with pytest.raises(InputError, match="layout 'csv'"):
        parse_spec({"layout": "csv", "modalities": {}}, "s")


# ============================================================ down-sampled per-session CSVs
#
# Each P{p}_cam_{c}_speed_{s}.csv is a recording: a time column plus signal
# columns, read through the same align/window code as bags. The strongest
# check: the same samples written as a CSV and as an MCAP bag give identical
# windows.

from bag_fixtures import NS, T0, TRIAL_ROW, write_mcap  # noqa: E402

from mocas_tools.prepare import PrepareOptions, prepare  # noqa: E402

ROW_RATE = 32
CSV_TRIAL_S = 3
CSV_SPEC = """
name = "sessions"
time_column = "time_s"
time_unit = "s"
[modalities.eeg]
columns = ["eeg"]
array_length = 4
elements = [1, 2]
native_rate_hz = 32
[modalities.bvp]
columns = ["bvp"]
native_rate_hz = 32
target_rate_hz = 16
"""
BAG_SPEC = """
name = "sessions"
[modalities.eeg]
topic = "s/eeg"
type = "std_msgs/msg/Float32MultiArray"
array_length = 4
elements = [1, 2]
native_rate_hz = 32
[modalities.bvp]
topic = "s/bvp"
type = "std_msgs/msg/Float32"
native_rate_hz = 32
target_rate_hz = 16
"""


def seconds_text(times_ns):
    """Exact decimal seconds (what a careful exporter writes)."""
    return [f"{t // NS}.{t % NS:09d}" for t in times_ns]


def session_signals(start_ns, seed):
    rng = np.random.default_rng(seed)
    count = (CSV_TRIAL_S + 2) * ROW_RATE
    offset = int(rng.integers(0, NS // ROW_RATE))
    times = start_ns - NS + offset + np.arange(count) * (NS // ROW_RATE)
    return times, rng.normal(size=(count, 4)).astype(np.float32), rng.normal(
        size=count).astype(np.float32)


def write_sessions(folder, with_bags=False, edit=None):
    """Two participants x two conditions, as CSVs (and MCAP twins) plus trials.csv."""
    rows = []
    folder.mkdir(parents=True, exist_ok=True)
    for p_index, participant in enumerate(("P01", "P02")):
        for trial, (cameras, speed) in enumerate(((2, 100), (4, 300)), start=1):
            start = T0 + (p_index * 10 + trial) * 100 * NS
            times, eeg, bvp = session_signals(start, seed=p_index * 10 + trial)
            name = f"P{p_index + 1}_cam_{cameras}_speed_{speed}"
            frame = pd.DataFrame({"time_s": seconds_text(times),
                                  "eeg": ["[" + ", ".join(repr(float(v)) for v in row) + "]"
                                          for row in eeg],
                                  "bvp": [repr(float(v)) for v in bvp],
                                  "note": ["x"] * len(times)})
            if edit is not None:
                frame = edit(participant, trial, frame)
            frame.to_csv(folder / f"{name}.csv", index=False)
            if with_bags:
                write_mcap(folder / f"{name}.mcap", {
                    "s/eeg": ("std_msgs/msg/Float32MultiArray", times, eeg),
                    "s/bvp": ("std_msgs/msg/Float32", times, bvp)})
            rows.append({"participant": participant, "trial": trial, **TRIAL_ROW,
                         "cameras": cameras, "robot_speed": speed,
                         "workload": ("low", "high")[trial - 1], "recording": f"{name}.csv",
                         "start_ns": start, "end_ns": start + CSV_TRIAL_S * NS})
    pd.DataFrame(rows).to_csv(folder / "trials.csv", index=False)
    return folder


def prepare_sessions(folder, root, spec_text=CSV_SPEC, **options):
    spec_path = folder.parent / "sessions.toml"
    spec_path.write_text(spec_text)
    return prepare(folder, load_spec(spec_path), PrepareOptions(rate_hz=32.0, **options), root)


@pytest.mark.slow
def test_session_csvs_give_the_same_windows_as_the_same_samples_in_bags(tmp_path):
    folder = write_sessions(tmp_path / "csv", with_bags=True)
    from_csv = read_windows(prepare_sessions(folder, tmp_path / "r1"))
    trials = pd.read_csv(folder / "trials.csv")
    trials["recording"] = trials["recording"].str.replace(".csv", ".mcap")
    bag_folder = tmp_path / "bags"
    bag_folder.mkdir()
    for path in folder.glob("*.mcap"):
        path.rename(bag_folder / path.name)
    trials.to_csv(bag_folder / "trials.csv", index=False)
    from_bags = read_windows(prepare_sessions(bag_folder, tmp_path / "r2", spec_text=BAG_SPEC))
    assert len(from_csv) == 2 * 2 * CSV_TRIAL_S
    assert from_csv.modalities["eeg"].samples == 32 and from_csv.modalities["bvp"].samples == 16
    pd.testing.assert_frame_equal(from_csv.meta, from_bags.meta)
    for name in ("eeg", "bvp"):
        np.testing.assert_array_equal(from_csv.arrays[name], from_bags.arrays[name])
    assert from_csv.meta["label"].tolist() == ([0] * 3 + [2] * 3) * 2
    assert from_csv.manifest["info"]["messages_read"] == 4 * (CSV_TRIAL_S + 2) * ROW_RATE


def test_session_csv_signal_survives_on_the_native_grid(tmp_path):
    # Rows exactly on the 32 Hz grid from the trial start: eeg at the common 32 Hz
    # comes back sample for sample.
    def on_grid(participant, trial, frame):
        start = T0 + ({"P01": 0, "P02": 10}[participant] + trial) * 100 * NS
        times = start - NS + np.arange(len(frame)) * (NS // ROW_RATE)
        frame["time_s"] = seconds_text(times)
        return frame
    folder = write_sessions(tmp_path / "csv", edit=on_grid)
    windows = read_windows(prepare_sessions(folder, tmp_path / "r"))
    frame = pd.read_csv(folder / "P1_cam_2_speed_100.csv")
    eeg = np.array([[float(v) for v in cell.strip("[]").split(",")] for cell in frame["eeg"]],
                   dtype=np.float32)
    first = windows.arrays["eeg"][0]                          # P01 trial 1, window 0
    np.testing.assert_allclose(first, eeg[ROW_RATE:2 * ROW_RATE, 1:3].T, atol=1e-5)


def test_cli_prepares_session_csvs(tmp_path, capsys):
    folder = write_sessions(tmp_path / "csv")
    (tmp_path / "sessions.toml").write_text(CSV_SPEC)
    assert main(["prepare", str(folder), "--spec", str(tmp_path / "sessions.toml"), "--rate",
                 "32", "--root", str(tmp_path / "r"), "--quiet"]) == 0
    windows = read_windows(capsys.readouterr().out.strip().splitlines()[-1])
    assert sorted(set(zip(windows.meta["cameras"], windows.meta["robot_speed"]))) == [
        (2, 100), (4, 300)]


def edit_first(edit):
    def hook(participant, trial, frame):
        return edit(frame) if (participant, trial) == ("P01", 1) else frame
    return hook


def session_fails(tmp_path, edit, pattern, spec_text=CSV_SPEC):
    folder = write_sessions(tmp_path / "csv", edit=edit_first(edit))
    with pytest.raises(InputError, match=pattern) as caught:
        prepare_sessions(folder, tmp_path / "r", spec_text=spec_text)
    assert_no_artifact(tmp_path / "r")
    assert "\n" not in str(caught.value)


def test_session_csv_missing_time_column(tmp_path):
    session_fails(tmp_path, lambda f: f.drop(columns=["time_s"]),
                  r"P1_cam_2_speed_100\.csv: no time column 'time_s'")


def test_session_csv_bad_time_value(tmp_path):
    def bad(frame):
        frame.loc[4, "time_s"] = "soon"
        return frame
    session_fails(tmp_path, bad, r"column time_s: row 6: time 'soon' is not a decimal number")


def test_session_csv_time_going_backwards(tmp_path):
    def swap(frame):
        frame.loc[[5, 6], "time_s"] = frame.loc[[6, 5], "time_s"].to_numpy()
        return frame
    # Refused by the reader, naming the file's row (frame row 6 is line 8).
    session_fails(tmp_path, swap, r"column time_s: row 8: time goes back 0.03125 s from the "
                  r"row before \(1 such row\(s\)\)")


def test_session_csv_malformed_list_cell(tmp_path):
    def bad(frame):
        frame.loc[2, "eeg"] = "[1.0, 2.0, oops, 4.0]"
        return frame
    session_fails(tmp_path, bad, r"column eeg: row 4: list cell .* holds a non-number")


def test_session_csv_wrong_array_length(tmp_path):
    def short(frame):
        frame["eeg"] = "[1.0, 2.0, 3.0]"
        return frame
    session_fails(tmp_path, short, r"column eeg: wrong array length: rows hold 3 values, the "
                  "spec's modality 'eeg' expects 4")


def test_session_csv_missing_column_fails_or_drops(tmp_path):
    session_fails(tmp_path, lambda f: f.drop(columns=["bvp"]),
                  r"P1_cam_2_speed_100\.csv: missing topic bvp \(modality 'bvp'")
    folder = write_sessions(tmp_path / "drop", edit=edit_first(lambda f: f.drop(columns=["bvp"])))
    windows = read_windows(prepare_sessions(
        folder, tmp_path / "r2", spec_text=CSV_SPEC + 'on_missing = "drop"\n'))
    assert list(windows.modalities) == ["eeg"]
    assert windows.manifest["info"]["dropped_modalities"][0]["modality"] == "bvp"


def test_session_csv_blank_cells_drop_windows_as_non_finite(tmp_path):
    def blank(frame):
        frame.loc[ROW_RATE + 3:ROW_RATE + 6, "bvp"] = ""     # inside the trial's first second
        return frame
    folder = write_sessions(tmp_path / "csv", edit=edit_first(blank))
    windows = read_windows(prepare_sessions(folder, tmp_path / "r"))
    info = windows.manifest["info"]
    assert info["windows_dropped"]["non_finite"] >= 1
    assert info["windows_kept"] == 2 * 2 * CSV_TRIAL_S - info["windows_dropped"]["non_finite"]


def test_csv_spec_keys(tmp_path):
    from mocas_tools.spec import parse_spec
    with pytest.raises(InputError, match="exactly one of 'topic', 'topics'"):
        parse_spec({"modalities": {"a": {"columns": ["x"], "topic": "t",
                                         "native_rate_hz": 1}}}, "s")
    with pytest.raises(InputError, match="'time_unit' must be one of"):
        parse_spec({"time_unit": "h", "modalities": {"a": {"columns": ["x"],
                                                           "native_rate_hz": 1}}}, "s")
    with pytest.raises(InputError, match="has no message type"):
        parse_spec({"modalities": {"a": {"columns": ["x"], "type": "std_msgs/msg/Float32",
                                         "native_rate_hz": 1}}}, "s")
    whole_list = parse_spec({"modalities": {"lm": {"columns": ["x"], "array_length": 3,
                                                    "native_rate_hz": 1}}}, "s")
    assert whole_list.modalities[0].elements == (0, 1, 2)
    # A bag spec's JSON (so its datasets' fingerprints) has no CSV keys.
    assert "time_column" not in load_spec("mocas").to_json()


# ------------------------------------------------------------ header rows, start + rate, sparse
#
# The same samples three ways: a CSV with a time column and a 4 Hz column left
# blank between its samples; a CSV with two header rows (start, rate) and no time
# column; and a bag with one topic per signal. All three give identical windows.

LAYOUT_START = T0 + 50 * NS
LAYOUT_S = 6
# CSV_SPEC's eeg and bvp, plus a 4 Hz gsr sharing the rows.
LAYOUT_MODALITIES = CSV_SPEC[CSV_SPEC.index("[modalities.eeg]"):] + """
[modalities.gsr]
columns = ["gsr"]
sparse = true
native_rate_hz = 4
target_rate_hz = 4
"""
TIME_COLUMN_SPEC = 'time_column = "time_s"\n' + LAYOUT_MODALITIES
START_RATE_SPEC = "header_rows = 2\nsample_rate_hz = 32\nstart_time_row = 1\n" + LAYOUT_MODALITIES
LAYOUT_BAG_SPEC = BAG_SPEC + """
[modalities.gsr]
topic = "s/gsr"
type = "std_msgs/msg/Float32"
native_rate_hz = 4
target_rate_hz = 4
"""


def layout_signals(seed=11):
    rng = np.random.default_rng(seed)
    count = LAYOUT_S * ROW_RATE
    times = LAYOUT_START + np.arange(count) * (NS // ROW_RATE)
    eeg = rng.normal(size=(count, 4)).astype(np.float32)
    bvp = rng.normal(size=count).astype(np.float32)
    gsr = rng.normal(size=count // 8).astype(np.float32)      # every 8th row: 4 Hz
    return times, eeg, bvp, gsr


def layout_frame(eeg, bvp, gsr):
    return pd.DataFrame({"eeg": ["[" + ", ".join(repr(float(v)) for v in row) + "]"
                                 for row in eeg],
                         "bvp": [repr(float(v)) for v in bvp],
                         "gsr": [repr(float(gsr[i // 8])) if i % 8 == 0 else ""
                                 for i in range(len(bvp))]})


def write_layouts(folder):
    times, eeg, bvp, gsr = layout_signals()
    folder.mkdir(parents=True)
    frame = layout_frame(eeg, bvp, gsr)
    frame.insert(0, "time_s", seconds_text(times))
    frame.to_csv(folder / "with_time.csv", index=False)
    start = seconds_text(times[:1])[0]
    with open(folder / "start_rate.csv", "w", newline="") as handle:
        handle.write(f"{start}\r\n32.000000\r\n")
        layout_frame(eeg, bvp, gsr).to_csv(handle, index=False, lineterminator="\r\n")
    write_mcap(folder / "bag.mcap", {"s/eeg": ("std_msgs/msg/Float32MultiArray", times, eeg),
                                     "s/bvp": ("std_msgs/msg/Float32", times, bvp),
                                     "s/gsr": ("std_msgs/msg/Float32", times[::8], gsr)})
    return folder


def prepare_layout(folder, recording, spec_text, root):
    rows = [{"participant": "P01", "trial": 1, "workload": "low", "recording": recording,
             "start_ns": LAYOUT_START + NS, "end_ns": LAYOUT_START + 5 * NS}]
    pd.DataFrame(rows).to_csv(folder / "trials.csv", index=False)
    return read_windows(prepare_sessions(folder, root, spec_text=spec_text))


def test_header_rows_start_plus_rate_and_sparse_columns_equal_a_bag(tmp_path):
    folder = write_layouts(tmp_path / "rec")
    with_time = prepare_layout(folder, "with_time.csv", TIME_COLUMN_SPEC, tmp_path / "r1")
    start_rate = prepare_layout(folder, "start_rate.csv", START_RATE_SPEC, tmp_path / "r2")
    bag = prepare_layout(folder, "bag.mcap", LAYOUT_BAG_SPEC, tmp_path / "r3")
    assert len(with_time) == 4 and sum(with_time.manifest["info"]["windows_dropped"].values()) == 0
    for name in ("eeg", "bvp", "gsr"):
        np.testing.assert_array_equal(with_time.arrays[name], bag.arrays[name], err_msg=name)
        np.testing.assert_array_equal(start_rate.arrays[name], bag.arrays[name], err_msg=name)
    _, _, _, gsr = layout_signals()
    np.testing.assert_array_equal(with_time.arrays["gsr"][:, 0].reshape(-1), gsr[4:20])


def test_a_sparse_column_not_declared_sparse_is_non_finite_not_filled(tmp_path):
    folder = write_layouts(tmp_path / "rec")
    dense = TIME_COLUMN_SPEC.replace("sparse = true\n", "")
    with pytest.raises(InputError, match=r"every window was dropped \(.*'non_finite': 4"):
        prepare_layout(folder, "with_time.csv", dense, tmp_path / "r")


def test_start_time_given_in_the_spec_and_header_row_errors(tmp_path):
    folder = write_layouts(tmp_path / "rec")
    times, *_ = layout_signals()
    fixed = START_RATE_SPEC.replace("start_time_row = 1",
                                    f'start_time = "{seconds_text(times[:1])[0]}"')
    by_row = prepare_layout(folder, "start_rate.csv", START_RATE_SPEC, tmp_path / "r1")
    by_value = prepare_layout(folder, "start_rate.csv", fixed, tmp_path / "r2")
    np.testing.assert_array_equal(by_row.arrays["eeg"], by_value.arrays["eeg"])
    text = (folder / "start_rate.csv").read_text().replace(seconds_text(times[:1])[0], "noon", 1)
    (folder / "start_rate.csv").write_text(text)
    with pytest.raises(InputError, match=r"start_rate\.csv: start time: row 1: time 'noon' is "
                                         "not a decimal number of s"):
        prepare_layout(folder, "start_rate.csv", START_RATE_SPEC, tmp_path / "r3")


@pytest.mark.parametrize("keys, pattern", [
    ({"time_column": "t", "sample_rate_hz": 32}, "give 'time_column' or 'sample_rate_hz'"),
    ({"start_time_row": 1}, "'start_time' / 'start_time_row' go with 'sample_rate_hz'"),
    ({"sample_rate_hz": 32, "start_time_row": 2, "header_rows": 1},
     "'start_time_row' 2 must be one of the 1 'header_rows'"),
    ({"sample_rate_hz": 32, "start_time": 1.5, "start_time_row": 1, "header_rows": 1},
     "give 'start_time' or 'start_time_row', not both"),
    ({"header_rows": -1}, "'header_rows' must be an integer >= 0"),
    ({"sample_rate_hz": 0}, "'sample_rate_hz' must be a positive number"),
])
def test_csv_layout_spec_errors(keys, pattern):
    from mocas_tools.spec import parse_spec
    with pytest.raises(InputError, match=pattern):
        parse_spec({**keys, "modalities": {"a": {"columns": ["x"], "native_rate_hz": 1}}}, "s")


def test_sparse_only_for_columns_and_layout_keys_only_in_json_when_given():
    from mocas_tools.spec import parse_spec
    with pytest.raises(InputError, match="'sparse' is true or false, and only for a 'columns'"):
        parse_spec({"modalities": {"a": {"topic": "t", "type": "std_msgs/msg/Float32",
                                         "sparse": True, "native_rate_hz": 1}}}, "s")
    spec = parse_spec({"header_rows": 1, "modalities": {
        "a": {"columns": ["x"], "sparse": True, "native_rate_hz": 1},
        "b": {"columns": ["y"], "native_rate_hz": 1}}}, "s")
    document = spec.to_json()
    assert document["header_rows"] == 1 and "sample_rate_hz" not in document
    assert document["modalities"]["a"]["sparse"] is True
    assert "sparse" not in document["modalities"]["b"]
    assert "sparse" not in str(load_spec("mocas").to_json())


@pytest.mark.parametrize("text", ["1560279825.000000", "-1.5", "0.000000001", "12", ".5",
                                  " 7.25 ", "1e3", "1.0000000001", "", "9223372037", "x"])
def test_one_header_time_parses_as_a_column_of_times_does(text):
    from mocas_tools.sources.csv_source import parse_time_ns, time_text_ns

    def outcome(parse):
        try:
            return parse()
        except InputError as err:
            return str(err)
    assert outcome(lambda: time_text_ns(text, "s", "w", 1)) == outcome(
        lambda: int(parse_time_ns(pd.Series([text]), "s", "w", first_row=1)[0]))
