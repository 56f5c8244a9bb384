"""Vendor exports and several sources per trial, end to end through `prepare`:
E4 connect exports (folder and .zip) with `--spec e4`, EmotivPRO CSVs with
sparse band-power and metric streams, a trials.csv `recording` naming several
sources, and every bad input a one-line InputError naming the file.

The fixtures (tests/exports_fixtures.py) write the exports as the vendors'
software does and return the numbers they wrote, so each check compares the
windows with the export's own values at the export's own times."""

from __future__ import annotations

import zipfile

import numpy as np
import pandas as pd
import pytest
from exports_fixtures import (E4_START_S, EMOTIV_START_S, NS, write_e4_export,
                              write_emotivpro_csv, zip_e4_export)
from bag_fixtures import write_mcap

from mocas_tools.errors import InputError
from mocas_tools.prepare import PrepareOptions, prepare
from mocas_tools.sources import read_recording, recording_files, source_for
from mocas_tools.sources.e4_export import read_e4_export
from mocas_tools.sources.emotivpro_csv import read_emotivpro_csv
from mocas_tools.spec import load_spec
from mocas_tools.windows import read_windows

E4 = "biosensors/empatica_e4/"
EMOTIV = "biosensors/emotiv_insight/"
E4_FILES = {"BVP.csv": "bvp", "EDA.csv": "gsr", "TEMP.csv": "st", "ACC.csv": "acc",
            "HR.csv": "hr", "IBI.csv": "ibi", "tags.csv": "tag"}
EMOTIV_SPEC = 'name = "emotiv"\nbase = "mocas"\ntake = ["eeg", "pow", "met"]\n'
BOTH_SPEC = ('name = "both"\nbase = "mocas"\n'
             'take = ["eeg", "pow", "met", "bvp", "gsr", "st", "acc", "hr"]\n')


def trials_csv(folder, rows):
    """trials.csv with only the required columns (participant, trial, recording, times,
    workload)."""
    pd.DataFrame([{"participant": "P01", "trial": index + 1, "recording": recording,
                   "start_ns": start, "end_ns": end, "workload": ("low", "high")[index % 2]}
                  for index, (recording, start, end) in enumerate(rows)]
                 ).to_csv(folder / "trials.csv", index=False)


def run(folder, root, spec="e4", rate=64.0, **options):
    spec = load_spec(spec if "=" not in spec else _spec_file(folder, spec))
    return read_windows(prepare(folder, spec, PrepareOptions(rate_hz=rate, **options), root))


def _spec_file(folder, text):
    path = folder.parent / "spec.toml"
    path.write_text(text)
    return path


def fails(folder, root, pattern, spec="e4", **options):
    with pytest.raises(InputError, match=pattern) as caught:
        run(folder, root, spec, **options)
    assert "\n" not in str(caught.value)
    assert not (root / "datasets").exists() or not any((root / "datasets").iterdir())
    return str(caught.value)


def at(start_s, seconds):
    return (start_s * NS, (start_s + seconds) * NS)


# ---------------------------------------------------------------- E4 connect

def test_e4_folder_and_zip_give_identical_windows(tmp_path):
    folder = tmp_path / "rec"
    export = write_e4_export(folder / "session", seconds=40, crlf=True, spaces=True, bom=True,
                             trailing_blank=True)
    zip_e4_export(export, folder / "1560279825_A01B2C.zip", subfolder="1560279825_A01B2C",
                  macos_copies=True)
    trials_csv(folder, [("session", *at(E4_START_S + 12, 20)),
                        ("1560279825_A01B2C.zip", *at(E4_START_S + 12, 20))])
    windows = run(folder, tmp_path / "root")
    assert len(windows) == 40 and windows.manifest["info"]["windows_dropped"]["gap"] == 0
    first, second = windows.meta["trial"] == 1, windows.meta["trial"] == 2
    for name, array in windows.arrays.items():
        np.testing.assert_array_equal(array[first.to_numpy()], array[second.to_numpy()],
                                      err_msg=name)


def test_e4_windows_hold_the_exports_own_samples_at_its_times(tmp_path):
    folder = tmp_path / "rec"
    export = write_e4_export(folder / "e4", seconds=40, seed=3)
    start, end = at(E4_START_S + 14, 10)     # after HR's start (10 s late), on every grid
    trials_csv(folder, [("e4", start, end)])
    # bvp and acc go onto the common grid (--rate): at 64 Hz it is BVP's own, at 32 ACC's.
    for rate, files in ((64.0, ("BVP.csv", "EDA.csv", "TEMP.csv", "HR.csv")),
                        (32.0, ("ACC.csv",))):
        windows = run(folder, tmp_path / f"root{rate:g}", rate=rate)
        assert windows.meta["t_start_ns"].tolist() == [start + k * NS for k in range(10)]
        for file in files:
            written = export.streams[file]
            inside = (written.time_ns >= start) & (written.time_ns < end)
            expected = written.values[inside].astype(np.float32)        # (samples, channels)
            got = windows.arrays[E4_FILES[file]].transpose(0, 2, 1).reshape(
                -1, expected.shape[1])
            np.testing.assert_array_equal(got, expected, err_msg=file)


def test_e4_trials_inside_a_longer_session(tmp_path):
    folder = tmp_path / "rec"
    export = write_e4_export(folder / "e4", seconds=120, seed=5)
    early, late = at(E4_START_S + 20, 15), at(E4_START_S + 70, 20)
    beyond = at(E4_START_S + 110, 15)        # runs 5 s past the session's end
    trials_csv(folder, [("e4", *early), ("e4", *late), ("e4", *beyond)])
    windows = run(folder, tmp_path / "root")
    bvp = export.streams["BVP.csv"]
    for trial, (start, _) in enumerate((early, late, beyond), start=1):
        rows = windows.meta["trial"] == trial
        starts = windows.meta.loc[rows, "t_start_ns"].to_numpy()
        assert starts[0] == start
        for row, t_start in zip(np.flatnonzero(rows), starts):
            index = np.searchsorted(bvp.time_ns, t_start)
            np.testing.assert_array_equal(windows.arrays["bvp"][row, 0],
                                          bvp.values[index:index + 64, 0].astype(np.float32))
    counts = windows.meta.groupby("trial").size().to_dict()
    assert counts == {1: 15, 2: 20, 3: 10}
    assert windows.manifest["info"]["windows_dropped"]["outside_recording"] == 5


@pytest.mark.parametrize("variant", [{}, {"crlf": True}, {"spaces": True}, {"bom": True},
                                     {"trailing_blank": True}, {"tags": 0, "beats": False}])
def test_e4_reader_reads_every_file_as_written(tmp_path, variant):
    export = write_e4_export(tmp_path / "e4", seconds=30, seed=1, **variant)
    topics = read_e4_export(tmp_path / "e4")
    assert sorted(topics) == sorted(E4 + topic for topic in E4_FILES.values())
    for file, topic in E4_FILES.items():
        written, data = export.streams[file], topics[E4 + topic]
        np.testing.assert_array_equal(data.log_time_ns, written.time_ns, err_msg=file)
        np.testing.assert_array_equal(np.asarray(data.values).reshape(written.values.shape),
                                      written.values.astype(np.float32), err_msg=file)
    assert topics[E4 + "hr"].log_time_ns[0] == (E4_START_S + 10) * NS
    assert topics[E4 + "acc"].type_name == "std_msgs/msg/Float32MultiArray"
    assert topics[E4 + "tag"].type_name == "std_msgs/msg/Empty"


def test_e4_zip_in_a_subfolder_and_a_partial_export(tmp_path):
    export = write_e4_export(tmp_path / "e4", seconds=20, files=("BVP.csv", "EDA.csv"))
    archive = zip_e4_export(export, tmp_path / "x.zip", subfolder="deep/er", macos_copies=True)
    recording = read_recording(archive, None)
    assert recording.format == "e4-export" and source_for(archive).name == "e4-export"
    assert recording_files(archive) == [archive] and recording.files == [str(archive)]
    assert recording_files(export.folder) == [export.folder / "BVP.csv",
                                              export.folder / "EDA.csv",
                                              export.folder / "info.txt"]
    assert sorted(recording.topics) == [E4 + "bvp", E4 + "gsr"]
    assert recording.available == [E4 + "bvp", E4 + "gsr"]


# ---------------------------------------------------------------- EmotivPRO

def test_emotivpro_streams_are_read_at_their_own_rows(tmp_path):
    export = write_emotivpro_csv(tmp_path / "emotiv.csv", seconds=6, seed=2, crlf=True)
    topics = read_emotivpro_csv(tmp_path / "emotiv.csv")
    assert sorted(topics) == [EMOTIV + "eeg", EMOTIV + "met", EMOTIV + "pow"]
    for stream in ("eeg", "pow", "met"):
        written, data = export.streams[stream], topics[EMOTIV + stream]
        np.testing.assert_array_equal(data.log_time_ns, written.time_ns, err_msg=stream)
        np.testing.assert_array_equal(data.values, written.values.astype(np.float32),
                                      err_msg=stream)
    assert topics[EMOTIV + "pow"].values.shape == (6 * 8, 25)
    assert topics[EMOTIV + "met"].values.shape == (6 * 2, 7)


def test_emotivpro_with_sparse_pow_and_met_equals_the_same_streams_in_a_bag(tmp_path):
    folder = tmp_path / "rec"
    export = write_emotivpro_csv(folder / "emotiv.csv", seconds=20, seed=4)
    write_mcap(folder / "emotiv.mcap", {
        f"/{EMOTIV}{stream}": ("std_msgs/msg/Float32MultiArray", written.time_ns,
                               written.values.astype(np.float32))
        for stream, written in export.streams.items()})
    start, end = at(EMOTIV_START_S + 3, 12)
    trials_csv(folder, [("emotiv.csv", start, end), ("emotiv.mcap", start, end)])
    windows = run(folder, tmp_path / "root", EMOTIV_SPEC, rate=128.0)
    info = windows.manifest["info"]
    assert info["windows_kept"] == 24 and sum(info["windows_dropped"].values()) == 0
    first, second = (windows.meta["trial"] == 1).to_numpy(), (windows.meta["trial"] == 2).to_numpy()
    for name in ("eeg", "pow", "met"):
        np.testing.assert_array_equal(windows.arrays[name][first], windows.arrays[name][second],
                                      err_msg=name)
    # The band powers are the export's, within the interpolation a microsecond
    # timestamp (off the 8 Hz grid by up to 0.5 us) brings.
    powers = export.streams["pow"]
    index = np.searchsorted(powers.time_ns, start)
    np.testing.assert_allclose(windows.arrays["pow"][0].T, powers.values[index:index + 8],
                               atol=1e-4)


def test_emotivpro_export_without_band_powers_has_no_pow_topic(tmp_path):
    write_emotivpro_csv(tmp_path / "e.csv", seconds=2, pow_columns=False)
    recording = read_recording(tmp_path / "e.csv", None)
    assert sorted(recording.topics) == [EMOTIV + "eeg", EMOTIV + "met"]
    assert EMOTIV + "pow" not in recording.available


# ---------------------------------------------------------------- several sources

@pytest.mark.slow
def test_several_sources_equal_the_same_data_in_one_bag(tmp_path):
    folder = tmp_path / "rec"
    e4 = write_e4_export(folder / "e4", seconds=40, start_s=EMOTIV_START_S - 10, seed=6)
    emotiv = write_emotivpro_csv(folder / "emotiv.csv", seconds=20, seed=7)
    topics = {f"/{EMOTIV}{stream}": ("std_msgs/msg/Float32MultiArray", written.time_ns,
                                     written.values.astype(np.float32))
              for stream, written in emotiv.streams.items()}
    for file in ("BVP.csv", "EDA.csv", "TEMP.csv", "HR.csv"):
        written = e4.streams[file]
        topics[f"/{E4}{E4_FILES[file]}"] = ("std_msgs/msg/Float32", written.time_ns,
                                           written.values[:, 0].astype(np.float32))
    acc = e4.streams["ACC.csv"]
    topics[f"/{E4}acc"] = ("std_msgs/msg/Float32MultiArray", acc.time_ns,
                           acc.values.astype(np.float32))
    write_mcap(folder / "all.mcap", topics)
    start, end = at(EMOTIV_START_S + 4, 10)
    trials_csv(folder, [("e4; emotiv.csv", start, end), ("all.mcap", start, end)])
    windows = run(folder, tmp_path / "root", BOTH_SPEC, rate=128.0)
    assert windows.manifest["info"]["windows_kept"] == 20
    first, second = (windows.meta["trial"] == 1).to_numpy(), (windows.meta["trial"] == 2).to_numpy()
    assert sorted(windows.arrays) == sorted(["eeg", "pow", "met", "bvp", "gsr", "st", "acc", "hr"])
    for name, array in windows.arrays.items():
        np.testing.assert_array_equal(array[first], array[second], err_msg=name)


def test_a_topic_in_two_sources_is_an_error_naming_both(tmp_path):
    folder = tmp_path / "rec"
    write_e4_export(folder / "a", seconds=20)
    write_e4_export(folder / "b", seconds=20, files=("EDA.csv",))
    trials_csv(folder, [("a;b", *at(E4_START_S + 2, 5))])
    message = fails(folder, tmp_path / "root", r"topic biosensors/empatica_e4/gsr is in two "
                    r"sources of one recording")
    assert str(folder / "a") in message and str(folder / "b") in message


def test_a_missing_source_of_several_is_named(tmp_path):
    folder = tmp_path / "rec"
    write_e4_export(folder / "a", seconds=20)
    trials_csv(folder, [("a;nowhere.csv", *at(E4_START_S + 2, 5))])
    fails(folder, tmp_path / "root", r"nowhere\.csv: recording does not exist")


# ---------------------------------------------------------------- bad input

def _edit(folder, name, text):
    (folder / "e4" / name).write_text(text)


E4_BAD = [
    ("BVP.csv", "start\n64.0\n1.0\n", r"BVP\.csv: row 1: start 'start' is not a unix time"),
    ("BVP.csv", "1560279825.0\n0\n1.0\n", r"BVP\.csv: row 2: rate '0' is not a positive number"),
    ("BVP.csv", "1560279825.0\n64.0\n1.0\nabc\n", r"BVP\.csv: row 4: 'abc' is not a number"),
    ("BVP.csv", "1560279825.0\n", r"BVP\.csv: only 1 row"),
    ("ACC.csv", "1560279825.0, 1560279825.0, 1560279825.0\n32.0, 32.0, 32.0\n1, 2\n",
     r"ACC\.csv: rows hold 2 values, expected 3"),
    ("ACC.csv", "1560279825.0, 1560279826.0, 1560279825.0\n32.0, 32.0, 32.0\n1, 2, 3\n",
     r"ACC\.csv: row 1: the columns give different start times"),
    ("EDA.csv", "1560279825.0, 1560279825.0\n4.0, 4.0\n1.0\n",
     r"EDA\.csv: 2 start value\(s\) and 2 rate\(s\), EDA\.csv has 1 column"),
]
# Files the e4 spec does not read: the error comes when they are read (inspect, or a spec
# with ibi / tag).
E4_BAD_EVENTS = [
    ("IBI.csv", "1560279825.0, IBI\n1.5, 0.7, 9\n", r"IBI\.csv: rows hold 3 values, expected 2"),
    ("IBI.csv", "1560279825.0, IBI\nsoon, 0.7\n", r"IBI\.csv: column 1: row 2: time 'soon'"),
    ("tags.csv", "1560279830.5\nlater\n", r"tags\.csv: row 2: time 'later' is not a decimal"),
]


@pytest.mark.parametrize("name, text, pattern", E4_BAD, ids=[p for _, _, p in E4_BAD])
def test_bad_e4_file_is_one_line_naming_it(tmp_path, name, text, pattern):
    folder = tmp_path / "rec"
    write_e4_export(folder / "e4", seconds=20)
    _edit(folder, name, text)
    trials_csv(folder, [("e4", *at(E4_START_S + 2, 5))])
    spec = 'base = "mocas"\ntake = ["bvp", "gsr", "acc"]\n'
    message = fails(folder, tmp_path / "root", pattern, spec=spec)
    assert str(folder / "e4") in message


@pytest.mark.parametrize("name, text, pattern", E4_BAD_EVENTS,
                         ids=[p for _, _, p in E4_BAD_EVENTS])
def test_bad_e4_event_file_is_named_when_read(tmp_path, name, text, pattern):
    write_e4_export(tmp_path / "e4", seconds=20)
    _edit(tmp_path, name, text)
    with pytest.raises(InputError, match=pattern) as caught:
        read_e4_export(tmp_path / "e4")
    assert str(tmp_path / "e4") in str(caught.value) and "\n" not in str(caught.value)
    assert E4 + "bvp" in read_e4_export(tmp_path / "e4", [E4 + "bvp"])   # unwanted: unread


def test_e4_zip_with_two_sessions_and_a_broken_zip(tmp_path):
    folder = tmp_path / "rec"
    export = write_e4_export(tmp_path / "e4", seconds=20)
    folder.mkdir()
    with zipfile.ZipFile(folder / "two.zip", "w") as archive:
        for sub in ("a", "b"):
            archive.write(export.folder / "BVP.csv", f"{sub}/BVP.csv")
    (folder / "broken.zip").write_bytes(b"PK\x03\x04 not really a zip")
    trials_csv(folder, [("two.zip", *at(E4_START_S + 2, 5))])
    fails(folder, tmp_path / "r1", r"two\.zip: holds 2 files named bvp\.csv \(a/BVP\.csv, "
          r"b/BVP\.csv\); an E4 export is one session")
    trials_csv(folder, [("broken.zip", *at(E4_START_S + 2, 5))])
    fails(folder, tmp_path / "r2", r"broken\.zip: not a readable zip")
    with zipfile.ZipFile(folder / "other.zip", "w") as archive:
        archive.writestr("notes.txt", "no signals here")
    trials_csv(folder, [("other.zip", *at(E4_START_S + 2, 5))])
    fails(folder, tmp_path / "r3", r"other\.zip: no E4 export files in the zip \(expected "
          r"BVP\.csv, EDA\.csv")


def _emotiv_edit(path, change):
    lines = path.read_text().splitlines()
    path.write_text("\n".join(change(lines)) + "\n")


def test_bad_emotivpro_files(tmp_path):
    folder = tmp_path / "rec"
    path = folder / "e.csv"
    start = at(EMOTIV_START_S + 1, 3)

    def case(change, pattern, root):
        write_emotivpro_csv(path, seconds=6)
        _emotiv_edit(path, change)
        trials_csv(folder, [("e.csv", *start)])
        message = fails(folder, tmp_path / root, pattern, spec=EMOTIV_SPEC, rate=128.0)
        assert str(path) in message

    def text_in_eeg(lines):
        cells = lines[10].split(",")
        cells[4] = "oops"
        lines[10] = ",".join(cells)
        return lines

    case(text_in_eeg, r"e\.csv: row 11: column EEG\.AF3: 'oops' is not a number", "r1")

    def drop_one_band(lines):
        header = lines[1].split(",")
        keep = [i for i, name in enumerate(header) if name != "POW.T8.Gamma"]
        return [lines[0]] + [",".join(line.split(",")[i] for i in keep) for line in lines[1:]]

    case(drop_one_band, r"e\.csv: biosensors/emotiv_insight/pow needs column\(s\) POW\.T8\.Gamma",
         "r2")

    def blank_timestamp(lines):
        lines[20] = "," + lines[20].split(",", 1)[1]
        return lines

    case(blank_timestamp, r"e\.csv: row 21: no Timestamp", "r3")


def test_optional_trials_column_with_a_bad_value_names_the_row(tmp_path):
    folder = tmp_path / "rec"
    write_e4_export(folder / "e4", seconds=20)
    trials_csv(folder, [("e4", *at(E4_START_S + 2, 5))])
    table = pd.read_csv(folder / "trials.csv")
    table["cameras"] = ["two"]
    table.to_csv(folder / "trials.csv", index=False)
    fails(folder, tmp_path / "root", r"trials\.csv: row 2: column cameras must be an integer, "
          r"got 'two' \(leave the column out where it is not known\)")


def test_an_export_linked_from_outside_the_recordings_folder_is_refused(tmp_path):
    export = write_e4_export(tmp_path / "elsewhere" / "e4", seconds=20)
    archive = zip_e4_export(export, tmp_path / "elsewhere" / "e4.zip")
    folder = tmp_path / "rec"
    folder.mkdir()
    (folder / "e4.zip").symlink_to(archive)
    trials_csv(folder, [("e4.zip", *at(E4_START_S + 2, 5))])
    fails(folder, tmp_path / "root", r"e4\.zip.*resolves to .*outside the recordings folder",
          spec='base = "mocas"\ntake = ["bvp"]\n')
