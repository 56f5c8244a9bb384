"""Lab formats beside ROS2 (XDF, EDF/EDF+/BDF, BIDS physio, OpenBCI GUI text):
`awac inspect` agrees with the formats' reference readers (pyxdf, pyedflib,
pandas) on streams, counts and rates; prepare's windows are the recorded
samples; marker streams fill the trials template; bad files are one-line
InputErrors. Fixtures: tests/formats_fixtures.py (XDF by a writer following
the specification and checked against pyxdf here; EDF/BDF by pyedflib)."""

from __future__ import annotations

import gzip
import importlib.util
import json
import re
from datetime import datetime
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import pyedflib
import pyxdf
from formats_fixtures import (BIDS_ACQ_NS, BIDS_START_TIME, EDF_ANNOTATIONS, EDF_START_NS,
                              EEG_OFFSET, NS, OPENBCI_START_NS, OPENBCI_START_S, XDF_T0,
                              EdfDiscontinuous, XdfStream, edf_signals, java_double,
                              lab_xdf_streams, write_bids_physio, write_edf,
                              write_edf_discontinuous, write_openbci_txt, write_xdf)
from fixtures import by_name, inspect_json

from awac.cli import main
from mocas_tools.errors import InputError
from mocas_tools.prepare import PrepareOptions, prepare
from mocas_tools.sources import read_recording, recording_files, source_for
from mocas_tools.sources.markers import recording_markers
from mocas_tools.sources.naming import unique_names
from mocas_tools.spec import load_spec
from mocas_tools.windows import read_windows


def inspected(capsys, path):
    """`awac inspect --json` of one recording: its entry and its topics by name."""
    code, report, _ = inspect_json(capsys, path)
    assert code == 0
    entry = report["recordings"][0]
    return entry, by_name(entry)


def trials_csv(folder, rows):
    pd.DataFrame([{"participant": "P01", "trial": index + 1, "recording": recording,
                   "start_ns": start, "end_ns": end, "workload": ("low", "high")[index % 2]}
                  for index, (recording, start, end) in enumerate(rows)]
                 ).to_csv(folder / "trials.csv", index=False)


def run(folder, root, spec_text, rate):
    spec_path = folder.parent / "spec.toml"
    spec_path.write_text(spec_text)
    return read_windows(prepare(folder, load_spec(spec_path), PrepareOptions(rate_hz=rate), root))


def samples_in(times, values, start, end):
    inside = (times >= start) & (times < end)
    return np.asarray(values, np.float32)[inside]


def windows_as_samples(windows, name, channels):
    return windows.arrays[name].transpose(0, 2, 1).reshape(-1, channels)


def one_line_refusal(call, pattern):
    with pytest.raises(InputError, match=pattern) as caught:
        call()
    assert "\n" not in str(caught.value)
    return str(caught.value)


# ---------------------------------------------------------------- XDF

def test_the_xdf_writer_is_read_by_pyxdf_as_written(tmp_path):
    streams = lab_xdf_streams()
    path = write_xdf(tmp_path / "s.xdf", streams)
    loaded, header = pyxdf.load_xdf(str(path), synchronize_clocks=False,
                                    dejitter_timestamps=False)
    assert header["info"]["version"] == ["1.0"]
    assert [s["info"]["name"][0] for s in loaded] == [s.name for s in streams]
    for written, read in zip(streams, loaded):
        np.testing.assert_array_equal(read["time_stamps"], written.stamps)
        if written.channel_format == "string":
            assert read["time_series"] == written.values
        else:
            np.testing.assert_array_equal(read["time_series"], written.values)
        assert read["footer"]["info"]["sample_count"] == [str(len(written.stamps))]
        assert read["clock_values"] == [offset for _, offset in written.clock_offsets]


def test_xdf_inspect_agrees_with_pyxdf(tmp_path, capsys):
    path = write_xdf(tmp_path / "s.xdf", lab_xdf_streams())
    reference, _ = pyxdf.load_xdf(str(path))       # its defaults, as the reader's
    entry, topics = inspected(capsys, path)
    assert entry["format"] == "xdf"
    assert list(topics) == [s["info"]["name"][0] for s in reference]
    for stream in reference:
        topic = topics[stream["info"]["name"][0]]
        stamps = stream["time_stamps"]
        assert topic["type"] == "xdf/" + stream["info"]["type"][0]
        assert topic["count"] == len(stamps)
        assert topic["start_ns"] == round(stamps[0] * NS)
        assert topic["rate_hz"] == pytest.approx((len(stamps) - 1) / (stamps[-1] - stamps[0]),
                                                 rel=1e-9)
    assert topics["BioSemi"]["rate_hz"] == pytest.approx(250.0, rel=1e-9)
    assert any("channels Ch1, Ch2" in note for note in entry["notes"])


def test_xdf_clock_offsets_are_applied(tmp_path):
    streams = lab_xdf_streams()
    path = write_xdf(tmp_path / "s.xdf", streams)
    recording = read_recording(path)
    eeg = recording.topics["BioSemi"]
    # The amplifier's clock runs EEG_OFFSET behind: on the recorder's clock, sample k is
    # at XDF_T0 + k / 250.
    expected = np.round((XDF_T0 + np.arange(len(eeg)) / 250.0) * NS).astype(np.int64)
    assert np.abs(eeg.log_time_ns - expected).max() <= 1
    assert eeg.log_time_ns[0] - round(streams[0].stamps[0] * NS) == pytest.approx(
        EEG_OFFSET * NS, abs=1)
    assert recording.topics["Markers"].values.shape == (5, 0)     # markers, not a signal


def test_jittered_xdf_stamps_are_dejittered_as_pyxdf_does_by_default(tmp_path):
    streams = lab_xdf_streams(seconds=8)
    eeg = streams[0]
    rng = np.random.default_rng(3)
    # Every sample stamped, each off its sample clock by up to 2 ms (the host's jitter).
    eeg.stamps = eeg.stamps + rng.uniform(-0.002, 0.002, len(eeg.stamps))
    eeg.stamped_every = 1
    path = write_xdf(tmp_path / "s.xdf", streams)
    reference, _ = pyxdf.load_xdf(str(path))
    recording = read_recording(path)
    for stream in reference:
        topic = recording.topics[stream["info"]["name"][0]]
        assert len(topic.log_time_ns) == len(stream["time_stamps"])
        np.testing.assert_array_equal(topic.log_time_ns,
                                      np.round(stream["time_stamps"] * NS).astype(np.int64))
    times = recording.topics["BioSemi"].log_time_ns
    # Dejittered: one straight line, not the jittered stamps.
    steps = np.diff(times)
    assert steps.max() - steps.min() <= 2, (steps.min(), steps.max())
    assert np.abs(times / NS - (eeg.stamps + EEG_OFFSET)).max() > 1e-3
    effective = reference[0]["info"]["effective_srate"]
    assert any(f"effective {effective:.6g} Hz" in note for note in recording.notes)


def test_the_xdf_minimal_example_layout_reads_as_pyxdf_reads_it(tmp_path):
    # The layout of xdf-modules/example-files' minimal.xdf as its minimal.md describes it:
    # an int16 and a string stream, both nominally 10 Hz, stamped 5.1 .. 5.9, with two
    # clock offsets; a regular string stream is dejittered too (pyxdf's default).
    stamps = np.round(5.1 + np.arange(9) / 10, 10)
    rows = np.array([[192, 255, 238]] + [[10 + k, 20 + k, 30 + k] for k in (2, 3, 4, 5)] * 2,
                    np.int16)
    offsets = [(50979.76, -0.01), (50979.86, -0.02)]
    words = [["<info/>"]] + [[w] for w in ("Hello", "World", "from", "LSL")] * 2
    path = write_xdf(tmp_path / "minimal.xdf", [
        XdfStream("SendDataC", "EEG", "int16", 10.0, stamps, rows, clock_offsets=offsets),
        XdfStream("SendDataString", "StringMarker", "string", 10.0, stamps, words,
                  clock_offsets=offsets)], chunk_samples=4)
    reference, _ = pyxdf.load_xdf(str(path))
    recording = read_recording(path)
    for stream in reference:
        topic = recording.topics[stream["info"]["name"][0]]
        np.testing.assert_array_equal(topic.log_time_ns,
                                      np.round(stream["time_stamps"] * NS).astype(np.int64))
    np.testing.assert_array_equal(recording.topics["SendDataC"].values, rows)
    assert recording_markers(path)["SendDataString"].labels == [w for w, in words]


def test_a_drifting_xdf_clock_is_mapped_by_its_offsets(tmp_path):
    streams = lab_xdf_streams(seconds=10)
    eeg = streams[0]
    # The amplifier's clock loses 1 ms per 10 s: each ClockOffset says so at its time.
    drift = 1e-4
    eeg.clock_offsets = [(XDF_T0 + t, EEG_OFFSET + drift * t) for t in (0.0, 2.5, 5.0, 7.5, 10.0)]
    recording = read_recording(write_xdf(tmp_path / "s.xdf", streams))
    expected = eeg.stamps + EEG_OFFSET + drift * (eeg.stamps - XDF_T0)
    np.testing.assert_allclose(recording.topics["BioSemi"].log_time_ns / NS, expected,
                               rtol=0, atol=1e-6)


def test_numeric_and_multi_channel_marker_streams_are_markers(tmp_path):
    codes = XdfStream("Codes", "Markers", "int32", 0.0, np.array([XDF_T0 + 1, XDF_T0 + 2]),
                      np.array([[11], [12]], np.int32))
    pairs = XdfStream("Pairs", "Events", "string", 0.0, np.array([XDF_T0 + 3]),
                      [["go", "left"]])
    path = write_xdf(tmp_path / "s.xdf", [*lab_xdf_streams(seconds=4), codes, pairs])
    markers = recording_markers(path)
    assert markers["Codes"].labels == ["11", "12"]
    assert markers["Pairs"].labels == ["go"]           # channel 0 is the label
    recording = read_recording(path)
    assert recording.topics["Codes"].values.shape == (2, 0)
    assert recording.topics["Pairs"].type_name == "xdf/Events"


XDF_SPEC = """name = "lab-xdf"
[modalities.eeg]
columns = ["BioSemi"]
elements = [0, 1, 2, 3, 4, 5, 6, 7]
native_rate_hz = 250
"""


def test_xdf_windows_are_the_streams_samples(tmp_path):
    folder = tmp_path / "rec"
    streams = lab_xdf_streams()
    write_xdf(folder / "session.xdf", streams)
    start, end = round((XDF_T0 + 2) * NS), round((XDF_T0 + 7) * NS)
    trials_csv(folder, [("session.xdf", start, end)])
    windows = run(folder, tmp_path / "root", XDF_SPEC, 250.0)
    assert windows.meta["t_start_ns"].tolist() == [start + k * NS for k in range(5)]
    times = np.round((XDF_T0 + np.arange(len(streams[0].stamps)) / 250.0) * NS)
    np.testing.assert_array_equal(windows_as_samples(windows, "eeg", 8),
                                  samples_in(times, streams[0].values, start, end))


def test_a_gzipped_xdf_reads_as_the_xdf(tmp_path):
    import gzip

    path = write_xdf(tmp_path / "s.xdf", lab_xdf_streams(seconds=4))
    (tmp_path / "s.xdfz").write_bytes(gzip.compress(path.read_bytes(), mtime=0))
    plain, packed = read_recording(path), read_recording(tmp_path / "s.xdfz")
    for name, topic in plain.topics.items():
        np.testing.assert_array_equal(packed.topics[name].log_time_ns, topic.log_time_ns)
        np.testing.assert_array_equal(packed.topics[name].values, topic.values)
    (tmp_path / "bad.xdfz").write_bytes(path.read_bytes())      # not gzip
    one_line_refusal(lambda: read_recording(tmp_path / "bad.xdfz"), "not a readable gzip")


def test_bad_xdf_files_are_one_line_refusals(tmp_path):
    good = write_xdf(tmp_path / "good.xdf", lab_xdf_streams(seconds=4))
    data = good.read_bytes()
    (tmp_path / "magic.xdf").write_bytes(b"XDX:" + data[4:])
    one_line_refusal(lambda: read_recording(tmp_path / "magic.xdf"), "not an XDF file")
    (tmp_path / "cut.xdf").write_bytes(data[:len(data) // 2 + 3])
    message = one_line_refusal(lambda: read_recording(tmp_path / "cut.xdf"),
                               "corrupt or truncated XDF file .*--recover")
    assert "cut.xdf" in message
    streams = lab_xdf_streams(seconds=4)
    streams[1].nominal_srate = "fast"
    write_xdf(tmp_path / "rate.xdf", streams)
    one_line_refusal(lambda: read_recording(tmp_path / "rate.xdf"),
                     r"rate.xdf: corrupt or truncated XDF file \(ValueError: .*'fast'")
    (tmp_path / "empty.xdf").write_bytes(b"")
    one_line_refusal(lambda: read_recording(tmp_path / "empty.xdf"), "not an XDF file")


def test_a_cut_xdf_is_read_up_to_its_damage_with_recover(tmp_path):
    from mocas_tools.sources import ReadOptions

    data = write_xdf(tmp_path / "good.xdf", lab_xdf_streams(seconds=4)).read_bytes()
    (tmp_path / "cut.xdf").write_bytes(data[:len(data) // 2 + 3])
    recording = read_recording(tmp_path / "cut.xdf", options=ReadOptions(recover=True))
    full = read_recording(tmp_path / "good.xdf")
    kept = recording.topics["BioSemi"]
    assert 0 < len(kept) < len(full.topics["BioSemi"])
    np.testing.assert_array_equal(kept.values, full.topics["BioSemi"].values[:len(kept)])
    assert any("damage read past" in note for note in recording.notes)


# ---------------------------------------------------------------- EDF / EDF+ / BDF

@pytest.mark.parametrize("kind", ["edf", "edf+", "bdf", "bdf+"])
def test_edf_inspect_agrees_with_pyedflib(tmp_path, capsys, kind):
    path = write_edf(tmp_path / f"s.{kind[:3]}", edf_signals(),
                     kind, EDF_ANNOTATIONS if kind.endswith("+") else ())
    entry, topics = inspected(capsys, path)
    with pyedflib.EdfReader(str(path)) as reference:
        labels = reference.getSignalLabels()
        assert list(topics)[:len(labels)] == labels
        for index, label in enumerate(labels):
            assert topics[label]["count"] == reference.getNSamples()[index]
            assert topics[label]["rate_hz"] == pytest.approx(
                reference.getSampleFrequency(index), rel=1e-9)
            assert topics[label]["start_ns"] == EDF_START_NS
        annotations = reference.readAnnotations()
    assert entry["start_ns"] == EDF_START_NS
    if kind.endswith("+"):
        assert topics["EDF Annotations"]["count"] == len(annotations[0]) == 3
        assert topics["EDF Annotations"]["type"] == "edf/annotations"
    else:
        assert "EDF Annotations" not in topics
    assert topics["EEG Fpz-Cz"]["type"] == f"{kind[:3]}/signal"


EDF_SPEC = """name = "lab-edf"
[modalities.eeg]
columns = ["EEG Fpz-Cz", "EEG Pz-Oz"]
native_rate_hz = 256

[modalities.resp]
columns = ["Resp chest"]
native_rate_hz = 32
target_rate_hz = 32
"""


@pytest.mark.parametrize("kind", ["edf+", "bdf"])
def test_edf_windows_are_pyedflibs_samples(tmp_path, kind):
    folder = tmp_path / "rec"
    path = write_edf(folder / f"night.{kind[:3]}", edf_signals(), kind)
    start, end = EDF_START_NS + 3 * NS, EDF_START_NS + 13 * NS
    trials_csv(folder, [(path.name, start, end)])
    windows = run(folder, tmp_path / "root", EDF_SPEC, 256.0)
    assert len(windows) == 10
    with pyedflib.EdfReader(str(path)) as reference:
        eeg = np.stack([reference.readSignal(0), reference.readSignal(1)], axis=1)
        resp = reference.readSignal(2)[:, None]
    eeg_times = EDF_START_NS + np.arange(len(eeg)) * (NS // 256)
    resp_times = EDF_START_NS + np.arange(len(resp)) * (NS // 32)
    np.testing.assert_array_equal(windows_as_samples(windows, "eeg", 2),
                                  samples_in(eeg_times, eeg, start, end))
    np.testing.assert_array_equal(windows_as_samples(windows, "resp", 1),
                                  samples_in(resp_times, resp, start, end))


# pyedflib's own test recordings, as its package installs them (nothing is copied here).
PYEDFLIB_FILES = sorted((Path(pyedflib.__file__).parent / "tests" / "data").glob("*.[eb]df"))


@pytest.mark.skipif(not PYEDFLIB_FILES, reason="pyedflib installed without its test data")
@pytest.mark.parametrize("path", PYEDFLIB_FILES, ids=lambda path: path.name)
def test_pyedflibs_own_test_files_read_as_pyedflib_reads_them(path):
    recording = read_recording(path)
    annotations = recording_markers(path).get("EDF Annotations")
    with pyedflib.EdfReader(str(path)) as reference:
        plus = reference.filetype in (pyedflib.FILETYPE_EDFPLUS, pyedflib.FILETYPE_BDFPLUS)
        names = unique_names([label.strip() for label in reference.getSignalLabels()])
        # EDF+'s annotations are a marker stream after the signals (a plain EDF's signal
        # labelled "EDF Annotations", as test_legacy.edf has, is a signal like the others).
        assert recording.available == names + (["EDF Annotations"] if plus else [])
        start = recording.topics[names[0]].log_time_ns[0]
        for index, name in enumerate(names):
            topic, samples = recording.topics[name], reference.readSignal(index)
            np.testing.assert_array_equal(topic.values[:, 0], samples.astype(np.float32))
            rate = reference.getSampleFrequency(index)
            expected = start + np.round(np.arange(len(samples)) * (NS / rate)).astype(np.int64)
            np.testing.assert_array_equal(topic.log_time_ns, expected)
        onsets, _, texts = reference.readAnnotations()
    if plus:
        assert annotations.labels == list(texts)
        np.testing.assert_allclose((annotations.onset_ns - start) / NS, onsets, atol=1e-6)
    else:
        assert annotations is None


def test_an_edf_plus_subsecond_start_is_the_first_records_time_stamp(tmp_path):
    signals = edf_signals(seconds=3)
    path = tmp_path / "s.edf"
    writer = pyedflib.EdfWriter(str(path), len(signals), pyedflib.FILETYPE_EDFPLUS)
    writer.setSignalHeaders([{"label": s.label, "dimension": s.dimension,
                              "sample_frequency": s.rate, "physical_min": -300.0,
                              "physical_max": 300.0, "digital_min": -32768,
                              "digital_max": 32767} for s in signals])
    writer.setStartdatetime(datetime(2024, 5, 14, 14, 31, 5, 5000))
    writer.writeSamples([s.values for s in signals])
    writer.close()
    # The specification's record of it: the first data record's annotation signal
    # starts with its time-keeping TAL, "+<seconds after the header's start>".
    data = path.read_bytes()
    header_bytes = int(data[184:192])
    first_tal = re.match(rb"\+([0-9.]+)\x14\x14", data[header_bytes + 2 * (
        sum(s.rate for s in signals)):])
    offset_ns = round(float(first_tal.group(1)) * NS)
    assert offset_ns > 0
    recording = read_recording(path)
    assert recording.topics["EEG Fpz-Cz"].log_time_ns[0] == EDF_START_NS + offset_ns


def test_repeated_edf_labels_become_distinct_topics(tmp_path):
    signals = edf_signals()
    signals[1].label = signals[0].label
    recording = read_recording(write_edf(tmp_path / "s.edf", signals, "edf"))
    assert list(recording.topics) == ["EEG Fpz-Cz-0", "EEG Fpz-Cz-1", "Resp chest"]


def test_a_repeated_label_never_takes_another_labels_name(tmp_path):
    signals = edf_signals()
    signals[1].label = signals[0].label
    signals[2].label = signals[0].label + "-0"
    recording = read_recording(write_edf(tmp_path / "s.edf", signals, "edf"))
    assert list(recording.topics) == ["EEG Fpz-Cz-1", "EEG Fpz-Cz-2", "EEG Fpz-Cz-0"]
    for name, signal in zip(recording.topics, signals):
        assert len(recording.topics[name]) == len(signal.values)


def test_bad_edf_files_are_one_line_refusals(tmp_path):
    good = write_edf(tmp_path / "good.edf", edf_signals(seconds=2), "edf+", EDF_ANNOTATIONS[:1])
    (tmp_path / "cut.edf").write_bytes(good.read_bytes()[:-100])
    message = one_line_refusal(lambda: read_recording(tmp_path / "cut.edf"),
                               "not a readable EDF/BDF file")
    assert message.startswith(str(tmp_path / "cut.edf"))
    (tmp_path / "text.bdf").write_text("0       not an EDF header\n" * 20)
    one_line_refusal(lambda: read_recording(tmp_path / "text.bdf"), "not a readable EDF/BDF")
    assert source_for(good).name == "edf"


def test_a_pyedflib_written_edf_plus_marked_discontinuous_reads_as_pyedflib_reads_it(tmp_path):
    # EDFlib writes no EDF+D, but its EDF+C with the reserved field set to EDF+D is one
    # without gaps: our EDF+D reader's scaling, times and annotations against EDFlib's.
    continuous = write_edf(tmp_path / "c.edf", edf_signals(seconds=5), "edf+", EDF_ANNOTATIONS)
    data = bytearray(continuous.read_bytes())
    data[192:197] = b"EDF+D"
    (tmp_path / "d.edf").write_bytes(bytes(data))
    expected, read = read_recording(continuous), read_recording(tmp_path / "d.edf")
    assert list(read.topics) == list(expected.topics)
    for name, topic in expected.topics.items():
        np.testing.assert_array_equal(read.topics[name].log_time_ns, topic.log_time_ns)
        np.testing.assert_array_equal(read.topics[name].values, topic.values)
    marks, expected_marks = (recording_markers(path)["EDF Annotations"]
                             for path in (tmp_path / "d.edf", continuous))
    assert marks.labels == expected_marks.labels == [text for _, _, text in EDF_ANNOTATIONS]
    np.testing.assert_array_equal(marks.onset_ns, expected_marks.onset_ns)
    np.testing.assert_array_equal(marks.duration_ns, expected_marks.duration_ns)
    assert any(note.startswith("EDF+D;") for note in read.notes)


# Three data records of 4 s, the third after a gap of 3.5 s.
EDFD_ONSETS = [0.0, 4.0, 11.5]


def _edfd_written(written: EdfDiscontinuous, index: int, rate: int):
    """Signal ``index``'s physical values and times as written: the EDF+ specification's
    linear map of the digital samples, sample j of record r at start + onset_r + j / rate."""
    low, high, dmin, dmax = written.scaling[index]
    values = low + (written.digital[index] - dmin) * (high - low) / (dmax - dmin)
    per_record = rate * written.record_seconds
    times = EDF_START_NS + np.concatenate([
        round(onset * NS) + np.arange(per_record) * (NS // rate) for onset in written.onsets])
    return values, times


@pytest.mark.parametrize("reserved", ["EDF+D", "BDF+D"])
def test_edf_plus_d_inspects_and_reads_each_record_at_its_onset(tmp_path, capsys, reserved):
    signals = edf_signals(seconds=12)
    written = write_edf_discontinuous(tmp_path / f"gaps.{reserved[:3].lower()}", signals,
                                      EDFD_ONSETS, annotations=EDF_ANNOTATIONS,
                                      reserved=reserved)
    entry, topics = inspected(capsys, written.path)
    assert list(topics) == [s.label for s in signals] + ["EDF Annotations"]
    assert entry["storage"] == reserved
    recording = read_recording(written.path)
    for index, signal in enumerate(signals):
        values, times = _edfd_written(written, index, signal.rate)
        topic = recording.topics[signal.label]
        assert topics[signal.label]["count"] == len(signal.values) == len(topic)
        assert topics[signal.label]["type"] == f"{reserved[:3].lower()}/signal"
        # inspect's rate is (count - 1) over the first-to-last span: the gap is in it.
        span_ns = times[-1] - times[0]
        assert topics[signal.label]["rate_hz"] == pytest.approx((len(times) - 1) * NS / span_ns)
        assert topics[signal.label]["rate_hz"] < signal.rate * 0.8
        np.testing.assert_array_equal(topic.log_time_ns, times)
        np.testing.assert_allclose(topic.values[:, 0], values, rtol=1e-6, atol=1e-4)
        step = (signal.values.max() - signal.values.min() + 4) / 2 ** (
            24 if reserved.startswith("BDF") else 16)
        np.testing.assert_allclose(topic.values[:, 0], signal.values, atol=step)
    gap = recording.topics["Resp chest"].log_time_ns
    assert gap[256] - gap[255] == round(3.5 * NS) + NS // 32
    marks = recording_markers(written.path)["EDF Annotations"]
    assert marks.labels == [text for _, _, text in EDF_ANNOTATIONS]
    np.testing.assert_array_equal(marks.onset_ns, [EDF_START_NS + round(onset * NS)
                                                   for onset, _, _ in EDF_ANNOTATIONS])
    np.testing.assert_array_equal(marks.duration_ns, [round(d * NS) if d >= 0 else -1
                                                      for _, d, _ in EDF_ANNOTATIONS])
    assert "3 data records of 4 s, 1 gaps between them (3.5 s in all)" in " ".join(
        recording.notes)


@pytest.mark.parametrize("reserved", ["EDF+C", "BDF+C"])
def test_the_edf_plus_d_reader_reads_the_writers_continuous_file_as_pyedflib(tmp_path,
                                                                            reserved):
    # The same writer's file without gaps, marked continuous, goes to pyedflib; our
    # EDF+D reader, given it directly, must read the same samples at the same times.
    from mocas_tools.sources.edf_discontinuous import DiscontinuousEdf

    signals = edf_signals(seconds=12)
    written = write_edf_discontinuous(tmp_path / f"c.{reserved[:3].lower()}", signals,
                                      [0.0, 4.0, 8.0], reserved=reserved)
    expected = read_recording(written.path)
    assert any(note.startswith(reserved[:4] + ";") for note in expected.notes)  # pyedflib's
    with pyedflib.EdfReader(str(written.path)) as reference:
        samples = [reference.readSignal(index) for index in range(len(signals))]
    with DiscontinuousEdf(written.path) as ours:
        start = ours.start_ns()
        for index, signal in enumerate(signals):
            topic = ours.signal(index, signal.label, start)
            np.testing.assert_array_equal(topic.values[:, 0], samples[index].astype(np.float32))
            np.testing.assert_array_equal(topic.log_time_ns,
                                          expected.topics[signal.label].log_time_ns)


def test_edf_plus_d_windows_inside_one_record_are_its_samples(tmp_path):
    folder = tmp_path / "rec"
    written = write_edf_discontinuous(folder / "night.edf", edf_signals(seconds=12),
                                      EDFD_ONSETS)
    start, end = EDF_START_NS + 12 * NS, EDF_START_NS + 15 * NS  # inside record 3
    trials_csv(folder, [(written.path.name, start, end)])
    windows = run(folder, tmp_path / "root", EDF_SPEC, 256.0)
    assert len(windows) == 3
    (eeg_a, eeg_times), (eeg_b, _), (resp, resp_times) = (
        _edfd_written(written, index, rate) for index, rate in enumerate((256, 256, 32)))
    eeg = np.stack([eeg_a, eeg_b], axis=1)
    np.testing.assert_allclose(windows_as_samples(windows, "eeg", 2),
                               samples_in(eeg_times, eeg, start, end), rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(windows_as_samples(windows, "resp", 1),
                               samples_in(resp_times, resp[:, None], start, end),
                               rtol=1e-6, atol=1e-4)
    reading = read_recording(written.path)
    np.testing.assert_array_equal(
        windows_as_samples(windows, "resp", 1),
        samples_in(reading.topics["Resp chest"].log_time_ns,
                   reading.topics["Resp chest"].values, start, end))



def test_edf_plus_d_windows_over_a_gap_are_dropped_as_gaps(tmp_path):
    folder = tmp_path / "rec"
    written = write_edf_discontinuous(folder / "night.edf", edf_signals(seconds=12),
                                      EDFD_ONSETS)
    # 6 s to 14 s: record 2 ends at 8 s, record 3 starts at 11.5 s.
    trials_csv(folder, [(written.path.name, EDF_START_NS + 6 * NS, EDF_START_NS + 14 * NS)])
    windows = run(folder, tmp_path / "root", EDF_SPEC, 256.0)
    assert windows.meta["window"].tolist() == [0, 1, 6, 7]
    assert ((windows.meta["t_start_ns"] - EDF_START_NS) // NS).tolist() == [6, 7, 12, 13]


# ---------------------------------------------------------------- BIDS physio

def test_bids_physio_inspect_agrees_with_pandas(tmp_path, capsys):
    run_ = write_bids_physio(tmp_path / "ds")
    entry, topics = inspected(capsys, run_.physio)
    reference = pd.read_csv(run_.physio, sep="\t", header=None, compression="gzip")
    sidecar = json.loads(run_.physio.with_name(
        run_.physio.name.replace(".tsv.gz", ".json")).read_text())
    assert list(topics) == [*sidecar["Columns"], "events"]
    start = BIDS_ACQ_NS + round(BIDS_START_TIME * NS)
    for column in sidecar["Columns"]:
        assert topics[column]["count"] == len(reference)
        assert topics[column]["type"] == "bids/physio"
        assert topics[column]["start_ns"] == start
        assert topics[column]["rate_hz"] == pytest.approx(sidecar["SamplingFrequency"])
    events = pd.read_csv(run_.physio.parent / "sub-01_task-nback_run-1_events.tsv", sep="\t")
    assert topics["events"]["count"] == len(events)
    # What says the times is part of the recording (and so of its fingerprint).
    assert [Path(file).name for file in recording_files(run_.physio)] == [
        run_.physio.name, run_.physio.name.replace(".tsv.gz", ".json"),
        "sub-01_task-nback_run-1_events.tsv", "sub-01_scans.tsv"]
    assert topics["events"]["start_ns"] == BIDS_ACQ_NS + round(events["onset"].min() * NS)


BIDS_SPEC = """name = "lab-bids"
[modalities.physio]
columns = ["cardiac", "respiratory"]
native_rate_hz = 100
"""


def test_bids_windows_are_the_tsv_samples(tmp_path):
    folder = tmp_path / "ds"
    run_ = write_bids_physio(folder)
    start, end = BIDS_ACQ_NS + 2 * NS, BIDS_ACQ_NS + 12 * NS
    trials_csv(folder, [(run_.physio.relative_to(folder).as_posix(), start, end)])
    windows = run(folder, tmp_path / "root", BIDS_SPEC, 100.0)
    assert len(windows) == 10
    reference = pd.read_csv(run_.physio, sep="\t", header=None, compression="gzip").to_numpy()
    times = BIDS_ACQ_NS + round(BIDS_START_TIME * NS) + np.arange(len(reference)) * (NS // 100)
    np.testing.assert_array_equal(windows_as_samples(windows, "physio", 2),
                                  samples_in(times, reference[:, :2], start, end))


def test_bids_sidecar_is_inherited_and_scans_are_optional(tmp_path):
    run_ = write_bids_physio(tmp_path / "ds", sidecar=False, scans=False)
    (tmp_path / "ds" / "task-nback_physio.json").write_text(json.dumps(
        {"SamplingFrequency": 100, "StartTime": 0, "Columns": ["a", "b", "c"]}))
    (tmp_path / "ds" / "sub-01" / "sub-01_task-nback_physio.json").write_text(json.dumps(
        {"Columns": run_.columns}))
    recording = read_recording(run_.physio)
    assert list(recording.topics) == [*run_.columns, "events"]
    assert recording.topics["cardiac"].log_time_ns[0] == 0
    assert any("times count from the run's start" in note for note in recording.notes)


def test_bids_events_are_inherited_the_nearest_winning_and_taken_in_onset_order(tmp_path):
    run_ = write_bids_physio(tmp_path / "ds", events=False)
    # A dataset-level events.tsv serves every run of the task that has none of its own.
    (tmp_path / "ds" / "task-nback_events.tsv").write_text(
        "onset\tduration\ttrial_type\n9.0\t1.0\tlate\n3.0\t2.0\tearly\n")
    (tmp_path / "ds" / "task-other_events.tsv").write_text("onset\tduration\n1\t1\n")
    recording = read_recording(run_.physio)
    events = recording_markers(run_.physio)["events"]
    assert events.labels == ["early", "late"]
    np.testing.assert_array_equal(events.onset_ns, BIDS_ACQ_NS + np.array([3, 9]) * NS)
    assert any("row 3 goes back in onset" in note for note in recording.notes), recording.notes
    assert tmp_path / "ds" / "task-nback_events.tsv" in map(Path, recording_files(run_.physio))
    # The run's own events.tsv is nearer: it wins.
    (run_.physio.parent / "sub-01_task-nback_run-1_events.tsv").write_text(
        "onset\tduration\tvalue\n4.0\tn/a\t7\n")
    assert recording_markers(run_.physio)["events"].labels == ["7"]


def test_a_run_of_several_recording_labels_gives_each_file_its_own_sidecar(tmp_path):
    run_ = write_bids_physio(tmp_path / "ds", sidecar=False)
    func = run_.physio.parent
    eye = func / "sub-01_task-nback_run-1_recording-eye_physio.tsv.gz"
    with gzip.open(eye, "wt") as handle:
        handle.write("".join(f"{k}\t{k * 2}\n" for k in range(50)))
    # One sidecar for the whole task, each file's own Columns and rate nearer.
    (tmp_path / "ds" / "task-nback_physio.json").write_text(json.dumps(
        {"SamplingFrequency": 100, "StartTime": BIDS_START_TIME}))
    (func / "sub-01_task-nback_run-1_recording-cardresp_physio.json").write_text(json.dumps(
        {"Columns": run_.columns}))
    (func / "sub-01_task-nback_run-1_recording-eye_physio.json").write_text(json.dumps(
        {"Columns": ["gaze_x", "gaze_y"], "SamplingFrequency": 500, "StartTime": 0.25}))
    cardresp, eyes = read_recording(run_.physio), read_recording(eye)
    assert list(cardresp.topics) == [*run_.columns, "events"]
    assert list(eyes.topics) == ["gaze_x", "gaze_y", "events"]
    np.testing.assert_array_equal(eyes.topics["gaze_y"].values[:, 0], np.arange(50) * 2.0)
    start = BIDS_ACQ_NS + NS // 4
    np.testing.assert_array_equal(eyes.topics["gaze_x"].log_time_ns,
                                  start + np.arange(50) * (NS // 500))
    assert cardresp.topics["cardiac"].log_time_ns[0] == BIDS_ACQ_NS + round(BIDS_START_TIME * NS)
    # Both files share the run's events (events.tsv has no recording entity).
    assert (recording_markers(eye)["events"].labels
            == recording_markers(run_.physio)["events"].labels)


def test_bad_bids_files_are_one_line_refusals(tmp_path):
    run_ = write_bids_physio(tmp_path / "a", sidecar=False)
    one_line_refusal(lambda: read_recording(run_.physio), "no JSON sidecar")
    run_ = write_bids_physio(tmp_path / "b")
    run_.physio.write_bytes(run_.physio.read_bytes()[:40])
    one_line_refusal(lambda: read_recording(run_.physio), "not a readable gzip-compressed TSV")
    run_ = write_bids_physio(tmp_path / "c")
    sidecar = run_.physio.with_name(run_.physio.name.replace(".tsv.gz", ".json"))
    sidecar.write_text(json.dumps({"SamplingFrequency": 100, "StartTime": 0,
                                   "Columns": ["cardiac"]}))
    one_line_refusal(lambda: read_recording(run_.physio), "rows hold 3 values.*names 1")
    sidecar.write_text(json.dumps({"StartTime": 0, "Columns": run_.columns}))
    one_line_refusal(lambda: read_recording(run_.physio), "SamplingFrequency must be")


# ---------------------------------------------------------------- OpenBCI GUI

def test_openbci_inspect_agrees_with_pandas(tmp_path, capsys):
    written = write_openbci_txt(tmp_path / "OpenBCI-RAW-2024-05-14_16-31-05.txt")
    entry, topics = inspected(capsys, written.path)
    reference = pd.read_csv(written.path, comment="%", skipinitialspace=True)
    signals = [c for c in reference.columns
               if not c.startswith(("Sample Index", "Timestamp"))]
    assert len(topics) == len(signals) == 22
    assert topics["EXG Channel 0"]["type"] == "openbci/exg"
    assert topics["Other-0"]["type"] == "openbci/other"
    for name in ("EXG Channel 0", "EXG Channel 7", "Accel Channel 2"):
        assert topics[name]["count"] == len(reference)
        assert topics[name]["rate_hz"] == pytest.approx(written.rate)
        assert topics[name]["start_ns"] == OPENBCI_START_NS


OPENBCI_SPEC = """name = "lab-openbci"
[modalities.eeg]
columns = ["EXG Channel 0", "EXG Channel 1", "EXG Channel 2", "EXG Channel 3"]
native_rate_hz = 250

[modalities.accel]
columns = ["Accel Channel 0", "Accel Channel 1", "Accel Channel 2"]
native_rate_hz = 250
"""


def test_openbci_windows_are_the_files_samples(tmp_path):
    folder = tmp_path / "rec"
    written = write_openbci_txt(folder / "OpenBCI-RAW-2024-05-14_16-31-05.txt")
    start, end = OPENBCI_START_NS + 2 * NS, OPENBCI_START_NS + 8 * NS
    trials_csv(folder, [(written.path.name, start, end)])
    windows = run(folder, tmp_path / "root", OPENBCI_SPEC, 250.0)
    assert len(windows) == 6
    times = OPENBCI_START_NS + np.arange(len(written.exg)) * (NS // 250)
    np.testing.assert_array_equal(windows_as_samples(windows, "eeg", 4),
                                  samples_in(times, written.exg[:, :4], start, end))
    np.testing.assert_array_equal(windows_as_samples(windows, "accel", 3),
                                  samples_in(times, written.accel, start, end))


def test_the_openbci_marker_channel_marks_trials(tmp_path, capsys):
    folder = tmp_path / "rec"
    written = write_openbci_txt(folder / "OpenBCI-RAW-x.txt", seconds=10,
                                markers={500: 1.0, 1750: 2.0})
    table = template_of(capsys, folder, written.path.name, "--markers", "Marker Channel",
                        "--start-marker", "1", "--end-marker", "2")
    assert table[["start_ns", "end_ns"]].values.tolist() == [
        [OPENBCI_START_NS + 500 * (NS // 250), OPENBCI_START_NS + 1750 * (NS // 250)]]
    assert recording_markers(written.path)["Marker Channel"].labels == ["1", "2"]
    assert recording_markers(write_openbci_txt(tmp_path / "plain.txt", seconds=1).path) == {}


@pytest.mark.parametrize("version", ["v4", "v3"])
def test_openbci_gui_v4_and_v3_files_read_as_their_cells(tmp_path, version):
    written = write_openbci_txt(tmp_path / "OpenBCI-RAW.txt", seconds=2, version=version)
    recording = read_recording(written.path)
    reference = pd.read_csv(written.path, comment="%", header=None, skipinitialspace=True)
    # v4's row of zeros stands where the names belong.
    reference = reference.iloc[1:].reset_index(drop=True) if version == "v4" else reference
    assert len(reference) == len(written.exg)
    for k in range(8):
        topic = recording.topics[f"EXG Channel {k}"]
        np.testing.assert_array_equal(topic.values[:, 0],
                                      reference[1 + k].to_numpy(np.float32))
    for k in range(3):
        np.testing.assert_array_equal(recording.topics[f"Accel Channel {k}"].values[:, 0],
                                      written.accel[:, k].astype(np.float32))
    times = recording.topics["EXG Channel 0"].log_time_ns
    # The ms Timestamp of row 0 (1715697065125 ms), then the rate's steps.
    assert times[0] == OPENBCI_START_NS
    np.testing.assert_array_equal(np.diff(times), NS // 250)
    others = [name for name in recording.topics if name.startswith("Other")]
    assert len(others) == (10 if version == "v4" else 0)
    assert "Timestamp" not in recording.topics and "Sample Index" not in recording.topics
    assert any("no column names (GUI v4 or before)" in note for note in recording.notes)
    v5 = read_recording(write_openbci_txt(tmp_path / "v5.txt", seconds=1).path)
    assert not any("no column names" in note for note in v5.notes)


def test_an_openbci_timestamp_going_back_is_a_note_not_the_sample_clock(tmp_path):
    written = write_openbci_txt(tmp_path / "a.txt", seconds=2)
    lines = written.path.read_text().splitlines()
    cells = lines[105].split(", ")
    cells[-3] = java_double(float(OPENBCI_START_S) - 5)
    lines[105] = ", ".join(cells)
    written.path.write_text("\n".join(lines) + "\n")
    recording = read_recording(written.path)
    assert any("goes back at line 106" in note for note in recording.notes), recording.notes
    np.testing.assert_array_equal(np.diff(recording.topics["EXG Channel 0"].log_time_ns),
                                  NS // 250)


def test_bad_openbci_files_are_one_line_refusals(tmp_path):
    written = write_openbci_txt(tmp_path / "a.txt", seconds=1)
    lines = written.path.read_text().splitlines()
    (tmp_path / "rate.txt").write_text("\n".join([*lines[:2], "%Sample Rate = fast",
                                                  *lines[3:]]))
    one_line_refusal(lambda: read_recording(tmp_path / "rate.txt"), "is not a positive rate")
    (tmp_path / "cell.txt").write_text("\n".join([*lines[:7], lines[7].replace(", ", ", x", 1),
                                                  *lines[8:]]))
    message = one_line_refusal(lambda: read_recording(tmp_path / "cell.txt"), "is not a number")
    assert "line 8: column EXG Channel 0" in message
    (tmp_path / "few.txt").write_text("%OpenBCI Raw EXG Data\n%Sample Rate = 250 Hz\n1, 2, 3\n")
    one_line_refusal(lambda: read_recording(tmp_path / "few.txt"), "leaves no EXG channel")
    (tmp_path / "names.txt").write_text("%OpenBCI Raw EXG Data\n%Sample Rate = 250 Hz\n"
                                        "Index, Ch 0\n1, 2\n")
    one_line_refusal(lambda: read_recording(tmp_path / "names.txt"), "not the GUI's column names")


# ---------------------------------------------------------------- markers -> trials

def template_of(capsys, folder, recording, *marker_options):
    template = folder / "trials.csv"
    capsys.readouterr()
    code = main(["inspect", str(folder / recording), "--trials-template", str(template),
                 *marker_options])
    capsys.readouterr()
    assert code == 0
    return pd.read_csv(template, dtype={"participant": str, "workload": str},
                       keep_default_na=False)


def test_xdf_start_and_end_markers_make_one_row_per_trial_that_prepares(tmp_path, capsys):
    folder = tmp_path / "rec"
    streams = lab_xdf_streams()
    write_xdf(folder / "session.xdf", streams)
    table = template_of(capsys, folder, "session.xdf", "--markers", "Markers",
                        "--start-marker", "trial start", "--end-marker", "trial end")
    marks = {label: [round(t * NS) for t, [m] in zip(streams[2].stamps, streams[2].values)
                     if m == label] for label in ("trial start", "trial end")}
    assert table["start_ns"].tolist() == marks["trial start"]
    assert table["end_ns"].tolist() == marks["trial end"]
    assert table["trial"].tolist() == [1, 2]
    assert table["recording"].tolist() == ["session.xdf"] * 2
    assert table["marker"].tolist() == ["trial start"] * 2
    table["participant"], table["workload"] = "P01", ["low", "high"]
    table.to_csv(folder / "trials.csv", index=False)
    windows = run(folder, tmp_path / "root", XDF_SPEC, 250.0)
    assert windows.meta.groupby("trial").size().to_dict() == {1: 5, 2: 6}


def test_edf_annotations_and_bids_events_mark_trials_by_their_durations(tmp_path, capsys):
    folder = tmp_path / "rec"
    write_edf(folder / "night.edf", edf_signals(), "edf+", EDF_ANNOTATIONS)
    table = template_of(capsys, folder, "night.edf", "--markers", "EDF Annotations")
    with pyedflib.EdfReader(str(folder / "night.edf")) as reference:
        onsets, durations, texts = reference.readAnnotations()
    timed = durations > 0                  # "probe" has none: it marks no interval
    assert table["start_ns"].tolist() == [EDF_START_NS + round(o * NS) for o in onsets[timed]]
    assert table["end_ns"].tolist() == [EDF_START_NS + round((o + d) * NS)
                                        for o, d in zip(onsets[timed], durations[timed])]
    assert table["marker"].tolist() == list(texts[timed]) == ["task easy", "task hard"]
    bids = write_bids_physio(tmp_path / "ds")
    table = template_of(capsys, tmp_path / "ds", bids.physio.relative_to(tmp_path / "ds"),
                        "--markers", "events")
    events = pd.read_csv(bids.physio.parent / "sub-01_task-nback_run-1_events.tsv", sep="\t",
                         na_values="n/a").dropna()
    assert table["start_ns"].tolist() == [BIDS_ACQ_NS + round(o * NS) for o in events["onset"]]
    assert table["marker"].tolist() == events["trial_type"].tolist()


def test_a_missing_marker_stream_names_ten_of_many_cut():
    from mocas_tools.sources.markers import MarkerStream, find_stream

    streams = {f"stream {i} " + "x" * 1000: MarkerStream(f"s{i}", np.zeros(0, np.int64), [])
               for i in range(1000)}
    with pytest.raises(InputError) as caught:
        find_stream(streams, "Nope", "rec.xdf")
    message = str(caught.value)
    assert len(message) < 1000 and "'stream 9 x" in message and message.endswith(", ...)")


@pytest.mark.parametrize("options, message", [
    (["--markers", "Nope"], "no marker stream 'Nope' .*Markers"),
    (["--markers", "Markers"], "gives no durations"),
    (["--markers", "Markers", "--start-marker", "trial end", "--end-marker", "trial start"],
     "'trial start' at 5002.000 s closes no 'trial end'"),
    (["--markers", "Markers", "--start-marker", "trial start"], "go together"),
    (["--start-marker", "a", "--end-marker", "b"], "go with --markers"),
])
def test_marker_refusals_are_one_line_and_write_nothing(tmp_path, capsys, options, message):
    folder = tmp_path / "rec"
    write_xdf(folder / "session.xdf", lab_xdf_streams(seconds=20))
    capsys.readouterr()
    code = main(["inspect", str(folder / "session.xdf"), "--trials-template",
                 str(folder / "trials.csv"), *options])
    error = capsys.readouterr().err.strip()
    assert code == 2 and len(error.splitlines()) == 1
    assert re.search(message, error), error
    assert not (folder / "trials.csv").exists()


# ---------------------------------------------------------------- the docs' recordings

LAB = Path(__file__).parent / "data" / "formats"


def _content(path):
    """What a file holds: an EDF's signals, labels, start and annotations (its header's
    free-text fields name the writing library's version), else its bytes."""
    if path.suffix == ".edf":
        with pyedflib.EdfReader(str(path)) as edf:
            return (edf.getSignalLabels(), edf.getStartdatetime(),
                    [edf.readSignal(i).tolist() for i in range(edf.signals_in_file)],
                    [list(map(str, column)) for column in edf.readAnnotations()])
    return path.read_bytes()


def _files(root):
    return {p.relative_to(root): _content(p) for p in sorted(root.rglob("*")) if p.is_file()}


def test_the_committed_lab_recordings_are_what_make_py_writes(tmp_path):
    loader = importlib.util.spec_from_file_location("formats_make", LAB / "make.py")
    make = importlib.util.module_from_spec(loader)
    loader.loader.exec_module(make)
    assert _files(make.make(tmp_path / "lab")) == _files(LAB / "lab")
    assert sum(p.stat().st_size for p in (LAB / "lab").rglob("*") if p.is_file()) < 500_000
