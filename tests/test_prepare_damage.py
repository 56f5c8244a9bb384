"""Interrupted and damaged recordings: refused in one line that names the file,
the byte and what is recoverable; with --recover, the complete part before the
damage gives exactly the whole recording's windows for the time it covers; CRCs
of unchunked MCAP; and prepare's bad inputs (issue 13 item 7), each an
InputError and never another exception."""

from __future__ import annotations

import math
import shutil
import sqlite3
import struct

import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
from rosbag2_fixtures import bag_messages, write_rosbag2
from bag_fixtures import (
    NS,
    T0,
    TEST_RATE,
    TEST_SPEC,
    TRIAL_ROW,
    mcap_to_db3,
    signal_topics,
    write_folder,
    write_mcap,
)

from awac.cli import main
from mocas_tools.errors import InputError
from mocas_tools.prepare import PrepareOptions, prepare
from mocas_tools.sources import ReadOptions, read_recording
from mocas_tools.spec import load_spec
from mocas_tools.windows import read_windows

TRIAL_S = 12


def two_rows(folder, recordings: dict[str, str], start=T0, seconds=TRIAL_S):
    pd.DataFrame([{"participant": name, "trial": 1, **TRIAL_ROW, "workload": "low",
                   "recording": recording, "start_ns": start, "end_ns": start + seconds * NS}
                  for name, recording in recordings.items()]).to_csv(folder / "trials.csv",
                                                                      index=False)
    return folder


def run(folder, root, **options):
    spec_path = folder.parent / "spec.toml"
    spec_path.write_text(TEST_SPEC)
    return prepare(folder, load_spec(spec_path),
                   PrepareOptions(**{"rate_hz": TEST_RATE, **options}), root)


def chunk_spans(path):
    with open(path, "rb") as handle:
        summary = make_reader(handle).get_summary()
    return [(c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes]


def assert_kept_windows_are_the_whole_recordings(data, cut="cut", whole="whole"):
    meta = data.meta
    cut_rows, whole_rows = meta[meta.participant == cut], meta[meta.participant == whole]
    assert 0 < len(cut_rows) < len(whole_rows)
    position = {w: i for i, w in zip(whole_rows.index, whole_rows.window)}
    for name, array in data.arrays.items():
        for index, window in zip(cut_rows.index, cut_rows.window):
            np.testing.assert_array_equal(array[index], array[position[window]],
                                          err_msg=f"{name} window {window}")


def test_mcap_cut_inside_a_chunk_refused_then_recovered_identically(tmp_path):
    folder = tmp_path / "rec"
    whole = write_mcap(folder / "whole.mcap", signal_topics(T0, TRIAL_S, seed=3),
                       chunk_size=1500)
    spans = chunk_spans(whole)
    start, length = spans[len(spans) * 2 // 3]
    (folder / "cut.mcap").write_bytes(whole.read_bytes()[:start + length // 2])
    two_rows(folder, {"whole": "whole.mcap", "cut": "cut.mcap"})
    with pytest.raises(InputError) as caught:
        run(folder, tmp_path / "out")
    message = str(caught.value)
    assert "\n" not in message
    assert f"cut.mcap: corrupt or truncated at byte {start} (a record of" in message
    assert "runs past the end of the file" in message
    assert "messages) before it are recoverable: --recover reads them" in message
    data = read_windows(run(folder, tmp_path / "out", recover=True))
    assert_kept_windows_are_the_whole_recordings(data)
    (entry,) = data.manifest["info"]["recovered_recordings"]
    assert entry["recording"] == "cut.mcap" and f"at byte {start}" in entry["damage"]
    kept = [m for m in bag_messages(whole)]
    assert 0 < entry["recovered"]["messages"] < len(kept)
    assert entry["lost"] == {"messages": None, "seconds": None}  # no metadata says how much
    assert data.manifest["info"]["windows_dropped"]["outside_recording"] > 0


def test_truncated_last_file_of_a_bag_folder_records_what_was_lost(tmp_path):
    messages = bag_messages(write_mcap(tmp_path / "plain.mcap", signal_topics(T0, TRIAL_S)))
    bag = write_rosbag2(tmp_path / "rec" / "bag", messages, splits=3)
    last = bag / "bag_2.mcap"
    last.write_bytes(last.read_bytes()[:last.stat().st_size // 2])  # inside its one chunk
    recording = read_recording(bag, options=ReadOptions(recover=True))
    per_part = -(-len(messages) // 3)
    assert recording.recovery.messages == 2 * per_part
    assert recording.recovery.lost_messages == len(messages) - 2 * per_part
    assert recording.recovery.lost_seconds > 0
    assert "bag_2.mcap: corrupt or truncated at byte" in recording.recovery.damage


def test_db3_cut_short_refused_then_recovered_identically(tmp_path):
    folder = tmp_path / "rec"
    whole = write_mcap(tmp_path / "whole.mcap", signal_topics(T0, TRIAL_S, seed=4))
    mcap_to_db3(whole, folder / "whole" / "whole_0.db3")
    mcap_to_db3(whole, folder / "cut" / "cut_0.db3")
    cut = folder / "cut" / "cut_0.db3"
    cut.write_bytes(cut.read_bytes()[:int(cut.stat().st_size * 0.7)])
    two_rows(folder, {"whole": "whole", "cut": "cut"})
    with pytest.raises(InputError, match=r"cut_0\.db3: corrupt or truncated at byte \d+ \(the "
                                         r"file has \d+ of its \d+ bytes\); [\d.]+ s \(\d+ "
                                         r"messages\) before it are recoverable: --recover"):
        run(folder, tmp_path / "out")
    data = read_windows(run(folder, tmp_path / "out", recover=True))
    assert_kept_windows_are_the_whole_recordings(data)


def unchunked_with_crcs(path):
    topics = signal_topics(T0, 2)
    write_mcap(path, topics)  # for the schemas and payloads
    messages = bag_messages(path)
    from bag_fixtures import MSGDEFS

    with open(path, "wb") as handle:
        writer = McapWriter(handle, use_chunking=False, enable_data_crcs=True)
        writer.start(profile="ros2", library="awac-tests")
        schemas, channels = {}, {}
        for topic, type_name, time, data in messages:
            if type_name not in schemas:
                schemas[type_name] = writer.register_schema(type_name, "ros2msg",
                                                            MSGDEFS[type_name].encode())
            if topic not in channels:
                channels[topic] = writer.register_channel(topic, "cdr", schemas[type_name])
            writer.add_message(channels[topic], time, data, time)
        writer.finish()
    return path, messages


def test_unchunked_mcap_data_crc_catches_a_flipped_byte(tmp_path):
    path, messages = unchunked_with_crcs(tmp_path / "b.mcap")
    assert len(read_recording(path).topics["sensors/eeg"]) > 0
    data = bytearray(path.read_bytes())
    payload = messages[len(messages) // 2][3]
    where = bytes(data).index(payload)
    data[where + len(payload) - 1] ^= 0x40
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match=r"b\.mcap: corrupt or truncated at byte \d+ \(the data "
                                         r"section fails its CRC \(DataEnd\)\); nothing before it "
                                         r"is recoverable"):
        read_recording(path, options=ReadOptions(recover=True))


def test_unchunked_mcap_footer_crc_and_a_damaged_length(tmp_path):
    path, messages = unchunked_with_crcs(tmp_path / "b.mcap")
    original = path.read_bytes()
    with open(path, "rb") as handle:
        footer = make_reader(handle).get_summary()
    assert footer is not None
    data = bytearray(original)
    data[-40] ^= 0x01  # inside the summary, just before the footer
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match=r"the summary fails its CRC \(Footer\)\); [\d.]+ s "
                                         rf"\({len(messages)} messages\) before it"):
        read_recording(path)
    # A message record whose length field now runs past the end of the file.
    data = bytearray(original)
    first_message = original.index(messages[0][3]) - 22 - 9
    assert data[first_message] == 0x05
    data[first_message + 1:first_message + 9] = struct.pack("<Q", len(original))
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match=rf"b\.mcap: corrupt or truncated at byte {first_message} "
                                         r"\(a record of \d+ bytes runs past the end of the file"):
        read_recording(path)


def test_garbage_at_a_record_boundary_is_corrupt_at_that_byte(tmp_path):
    path = write_mcap(tmp_path / "b.mcap", signal_topics(T0, 2), use_chunking=False)
    data = bytearray(path.read_bytes())
    boundary = 8 + 9 + struct.unpack_from("<Q", data, 9)[0]   # after the header record
    data[boundary] = 0x42
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match=rf"corrupt or truncated at byte {boundary} \(opcode 0x42 "
                                         r"is not an MCAP record\)"):
        read_recording(path)


# ------------------------------------------------------------ paths, URIs, input folders

def listing(folder):
    return sorted((str(p.relative_to(folder)), p.stat().st_size) for p in folder.rglob("*"))


def test_db3_in_a_path_with_uri_characters_and_nothing_written_beside_it(tmp_path):
    folder = write_folder(tmp_path / "we#ird?na%me", participants=("P01",), fmt="db3")
    before = listing(folder)
    data = read_windows(run(folder, tmp_path / "out"))
    assert len(data) == 2 * 4
    assert listing(folder) == before


def test_committed_rows_in_a_write_ahead_log_are_read_without_touching_the_input(tmp_path):
    source = write_mcap(tmp_path / "b.mcap", signal_topics(T0, 2))
    expected = read_recording(source).topics
    live = tmp_path / "live.db3"
    connection = sqlite3.connect(live)
    connection.execute("PRAGMA journal_mode=WAL")
    connection.execute("PRAGMA wal_autocheckpoint=0")
    connection.commit()
    connection.close()
    mcap_to_db3(source, tmp_path / "rows.db3")
    connection = sqlite3.connect(live)
    connection.execute("PRAGMA wal_autocheckpoint=0")
    connection.execute("ATTACH DATABASE ? AS rows", (str(tmp_path / "rows.db3"),))
    connection.execute("CREATE TABLE topics AS SELECT * FROM rows.topics")
    connection.execute("CREATE TABLE messages AS SELECT * FROM rows.messages")
    connection.commit()
    bag = tmp_path / "bag"
    bag.mkdir()
    shutil.copyfile(live, bag / "bag_0.db3")          # as a recorder killed mid-bag leaves it
    shutil.copyfile(tmp_path / "live.db3-wal", bag / "bag_0.db3-wal")
    connection.close()
    before = listing(bag)
    ours = read_recording(bag).topics
    assert listing(bag) == before
    for topic, payloads in expected.items():
        np.testing.assert_array_equal(ours[topic].log_time_ns, payloads.log_time_ns)


def test_recordings_outside_the_folder_are_refused_unless_allowed(tmp_path):
    folder = write_folder(tmp_path / "rec", participants=("P01",), trials=(1,))
    outside = tmp_path / "outside"
    outside.mkdir()
    shutil.move(folder / "recordings" / "P01_T1.mcap", outside / "x.mcap")
    table = pd.read_csv(folder / "trials.csv")
    for recording, pattern in (("../outside/x.mcap", r"resolves to .*outside/x\.mcap, outside "
                                                     r"the recordings folder"),
                               (str(outside / "x.mcap"), r"is an absolute path")):
        table["recording"] = recording
        table.to_csv(folder / "trials.csv", index=False)
        with pytest.raises(InputError, match=r"trials\.csv: row 2: recording .*" + pattern):
            run(folder, tmp_path / "out")
        spec = folder.parent / "spec.toml"
        data = read_windows(prepare(folder, load_spec(spec), PrepareOptions(rate_hz=TEST_RATE),
                                    tmp_path / "out", allow_outside=[outside]))
        assert len(data) == 4
    (folder / "recordings" / "link.mcap").symlink_to(outside / "x.mcap")
    table["recording"] = "recordings/link.mcap"
    table.to_csv(folder / "trials.csv", index=False)
    with pytest.raises(InputError, match=r"recording 'recordings/link\.mcap' resolves to .*x\.mcap"):
        run(folder, tmp_path / "out")


# ------------------------------------------------------------ prepare's bad inputs

def _db3_folder(tmp_path, edit_sql):
    folder = write_folder(tmp_path / "rec", participants=("P01",), trials=(1,), fmt="db3")
    connection = sqlite3.connect(folder / "recordings" / "P01_T1" / "P01_T1_0.db3")
    # The same table without NOT NULL, as a hand-made or converted bag may have it.
    connection.executescript("CREATE TABLE loose AS SELECT * FROM messages; DROP TABLE messages; "
                             "ALTER TABLE loose RENAME TO messages;")
    connection.execute(edit_sql)
    connection.commit()
    connection.close()
    return folder, {}


def _trials_edit(tmp_path, **changes):
    folder = write_folder(tmp_path / "rec", participants=("P01",), trials=(1,))
    table = pd.read_csv(folder / "trials.csv")
    for column, value in changes.items():
        table[column] = value
    table.to_csv(folder / "trials.csv", index=False)
    return folder, {}


def _options(tmp_path, **options):
    return write_folder(tmp_path / "rec", participants=("P01",), trials=(1,)), options


def _file_edit(tmp_path, name, content):
    folder = write_folder(tmp_path / "rec", participants=("P01",), trials=(1,), fmt="db3")
    (folder / "recordings" / "P01_T1" / name).write_text(content)
    return folder, {}


BAD_INPUTS = {
    "trial at time 0": (lambda p: _trials_edit(p, start_ns=0),
                        r"s of its [0-9.]+ s outside the recording"),
    "trial in seconds": (lambda p: _trials_edit(p, start_ns=1_700_000_000, end_ns=1_700_000_004),
                         r"s before the recording starts"),
    "--rate 1e9": (lambda p: _options(p, rate_hz=1e9), r"not a ratio of integers up to 1000"),
    "--rate inf": (lambda p: _options(p, rate_hz=math.inf), r"rate_hz inf: must be a finite"),
    "--rate nan": (lambda p: _options(p, rate_hz=math.nan), r"rate_hz nan: must be a finite"),
    "--window-s 0": (lambda p: _options(p, window_s=0.0), r"window_s 0.0: must be > 0"),
    "--gap-tolerance-s -1": (lambda p: _options(p, gap_tolerance_s=-1.0),
                             r"gap_tolerance_s -1.0: must be >= 0"),
    "db3 NULL timestamp": (lambda p: _db3_folder(p, "UPDATE messages SET timestamp = NULL "
                                                    "WHERE id = 5"),
                           r"P01_T1_0\.db3: messages row id 5: timestamp None is not an integer"),
    "db3 text timestamp": (lambda p: _db3_folder(p, "UPDATE messages SET timestamp = 'noon' "
                                                    "WHERE id = 7"),
                           r"messages row id 7: timestamp 'noon' is not an integer"),
    "db3 NULL data": (lambda p: _db3_folder(p, "UPDATE messages SET data = NULL WHERE id = 3"),
                      r"messages row id 3: data None is not a blob"),
    "absolute recording path": (lambda p: _trials_edit(p, recording=str(p / "elsewhere.mcap")),
                                r"is an absolute path"),
    "../ recording path": (lambda p: _trials_edit(p, recording="../../x.mcap"),
                           r"outside the recordings folder"),
    "bad namespace": (lambda p: _trials_edit(p, namespace="operator a"),
                      r"namespace 'operator a' is not a ROS namespace"),
    "metadata.yaml not YAML": (lambda p: _file_edit(p, "metadata.yaml", "a: [b\n"),
                               r"metadata\.yaml: not YAML"),
    "metadata.yaml other storage": (
        lambda p: _file_edit(p, "metadata.yaml", "rosbag2_bagfile_information:\n  version: 5\n"
                                                 "  storage_identifier: bag_v2\n"),
        r"storage 'bag_v2': only"),
    "not a bag": (lambda p: _file_edit(p, "P01_T1_0.db3", "text"), r"not an SQLite database"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_prepare_bad_input_is_an_input_error_naming_it(tmp_path, case):
    build, pattern = BAD_INPUTS[case]
    folder, options = build(tmp_path)
    with pytest.raises(InputError, match=pattern) as caught:
        run(folder, tmp_path / "out", **options)
    assert "\n" not in str(caught.value)
    datasets = tmp_path / "out" / "datasets"
    assert not datasets.exists() or not any(datasets.iterdir())


def test_cli_bad_inputs_are_one_line_and_never_internal(tmp_path, capsys):
    folder, _ = _trials_edit(tmp_path, start_ns=0)
    (tmp_path / "spec.toml").write_text(TEST_SPEC)
    for extra in ([], ["--rate", "1e9"]):
        code = main(["prepare", str(folder), "--spec", str(tmp_path / "spec.toml"), "--root",
                     str(tmp_path / "out"), "--quiet", *extra])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and "internal error" not in err


# ------------------------------------------------------------ errors that help, the summary

def test_missing_topics_are_counted_per_recording_with_the_closest_topics_first(tmp_path):
    def hook(participant, trial, topics):
        if trial == 2:
            topics = {name.replace("sensors/", "sensor/"): value for name, value in topics.items()}
        return topics
    folder = write_folder(tmp_path / "rec", participants=("P01", "P02"), topics_hook=hook)
    with pytest.raises(InputError) as caught:
        run(folder, tmp_path / "out")
    message = str(caught.value)
    assert "P01_T2.mcap: missing topic sensors/eeg (modality 'eeg', on_missing = fail) and 2 " \
           "more: sensors/bvp (bvp), sensors/gsr (gsr); did you mean sensor/eeg? its topics, " \
           "closest first: sensor/eeg, " in message
    assert message.endswith("(and 1 more bad recording(s); --skip-bad prepares the rest)")


def test_cli_summary_reads_the_manifest(tmp_path, capsys):
    folder = tmp_path / "rec"
    whole = write_mcap(folder / "whole.mcap", signal_topics(T0, TRIAL_S, seed=3),
                       chunk_size=1500)
    start, length = chunk_spans(whole)[-3]
    (folder / "cut.mcap").write_bytes(whole.read_bytes()[:start + length // 2])
    two_rows(folder, {"whole": "whole.mcap", "cut": "cut.mcap", "gone": "gone.mcap"})
    (tmp_path / "spec.toml").write_text(TEST_SPEC)
    arguments = ["prepare", str(folder), "--spec", str(tmp_path / "spec.toml"), "--rate",
                 str(TEST_RATE), "--root", str(tmp_path / "out"), "--recover", "--skip-bad"]
    for _ in range(2):  # made, then reused: the same lines
        assert main(arguments) == 0
        captured = capsys.readouterr()
        artifact = captured.out.strip().splitlines()[-1]
        info = read_windows(artifact).manifest["info"]
        dropped = sum(info["windows_dropped"].values())
        err = " ".join(captured.err.split())  # the console wraps long lines
        assert (f"prepare: {info['windows_kept']} windows kept, {dropped} dropped "
                f"(outside_recording {info['windows_dropped']['outside_recording']})" in err)
        assert "prepare: 2 recordings (1 bad, skipped; 1 recovered)" in err
        assert (f"prepare: {2 * TRIAL_S / 3600:.2f} hours of trials, "
                f"{info['messages_read']:,} messages") in err
