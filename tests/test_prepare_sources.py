"""Recording sources: MCAP (chunked and not), .db3, and their bad-file errors."""

from __future__ import annotations

import sqlite3

import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
from bag_fixtures import NS, T0, mcap_to_db3, signal_topics, write_mcap

from mocas_tools.decode import decode_topic
from mocas_tools.errors import InputError
from mocas_tools.sources import iter_messages, read_recording
from mocas_tools.sources.db3_source import read_db3
from mocas_tools.sources.mcap_source import read_mcap


def raw_messages(path):
    """topic -> (log times, payloads) by mcap's own reader, file order."""
    out = {}
    with open(path, "rb") as handle:
        for _, channel, message in make_reader(handle).iter_messages(log_time_order=False):
            times, payloads = out.setdefault(channel.topic, ([], []))
            times.append(message.log_time)
            payloads.append(message.data)
    return out


@pytest.mark.parametrize("use_chunking, index_types", [
    (True, IndexType.ALL),     # chunks with message indexes: the numpy index path
    (True, IndexType.NONE),    # chunks without: the record walk
    (False, IndexType.ALL),    # no chunks: the plain stream reader path
])
def test_mcap_payloads_match_the_mcap_reader(tmp_path, use_chunking, index_types):
    path = write_mcap(tmp_path / "b.mcap", signal_topics(T0, 2), chunk_size=700,
                      use_chunking=use_chunking, index_types=index_types)
    ours = read_mcap(path)
    expected = raw_messages(path)
    assert set(ours) == set(expected)
    for topic, (times, payloads) in expected.items():
        np.testing.assert_array_equal(ours[topic].log_time_ns, times)
        assert [ours[topic].payload(i) for i in range(len(times))] == payloads
    assert ours["sensors/eeg"].type_name == "std_msgs/msg/Float32MultiArray"


MCAP_LAYOUTS = {
    "zstd, 4 KiB chunks": {"compression": CompressionType.ZSTD},
    "lz4, 4 KiB chunks": {"compression": CompressionType.LZ4},
    "no compression": {"compression": CompressionType.NONE},
    "one chunk": {"chunk_size": 10_000_000},
    "a chunk per message": {"chunk_size": 1},
    "300-byte chunks, lz4": {"chunk_size": 300, "compression": CompressionType.LZ4},
    "no message index": {"index_types": IndexType.NONE},
    "no chunk index": {"index_types": IndexType.MESSAGE},
    "no summary": {"index_types": IndexType.NONE, "repeat_channels": False,
                   "repeat_schemas": False, "use_statistics": False,
                   "use_summary_offsets": False},
    "no CRCs": {"enable_crcs": False},
    "data CRC": {"enable_data_crcs": True},
    "unchunked": {"use_chunking": False},
    "unchunked, no summary": {"use_chunking": False, "index_types": IndexType.NONE,
                              "use_statistics": False, "repeat_channels": False,
                              "repeat_schemas": False},
    "topic by topic": {"order": "topic"},
    "reverse topic order": {"order": "reverse"},
    "round robin, tiny chunks": {"order": "round", "chunk_size": 64},
}


def write_layout(path, topics, order="time", **writer_options):
    """The topics' messages in one MCAP layout (mcap's Writer), each topic in its own order."""
    from mcap_ros2._dynamic import serialize_dynamic
    from bag_fixtures import MSGDEFS, message_for

    events = [(topic, type_name, int(time), value) for topic, (type_name, times, values)
              in topics.items() for time, value in zip(times, values)]
    if order == "time":
        events.sort(key=lambda e: e[2])
    elif order == "reverse":
        events.sort(key=lambda e: (-sorted(topics).index(e[0]), e[2]))
    elif order == "round":
        per_topic = {t: [e for e in events if e[0] == t] for t in topics}
        events = [e for group in zip(*per_topic.values()) for e in group] + [
            e for group in per_topic.values() for e in group[min(map(len, per_topic.values())):]]
    with open(path, "wb") as handle:
        writer = McapWriter(handle, **{"chunk_size": 4096, **writer_options})
        writer.start(profile="ros2", library="awac-tests")
        schemas, channels, encoders = {}, {}, {}
        for topic, type_name, time, value in events:
            if type_name not in schemas:
                schemas[type_name] = writer.register_schema(type_name, "ros2msg",
                                                            MSGDEFS[type_name].encode())
                encoders[type_name] = serialize_dynamic(type_name, MSGDEFS[type_name])[type_name]
            if topic not in channels:
                channels[topic] = writer.register_channel(topic, "cdr", schemas[type_name])
            writer.add_message(channels[topic], time, encoders[type_name](
                message_for(type_name, value)), time)
        writer.finish()
    return path


@pytest.mark.slow
def test_every_mcap_layout_reads_the_same_messages(tmp_path):
    topics = signal_topics(T0, 3, seed=9)
    reference = read_recording(write_layout(tmp_path / "reference.mcap", topics)).topics
    for index, (name, options) in enumerate(MCAP_LAYOUTS.items()):
        path = write_layout(tmp_path / f"layout{index}.mcap", topics, **options)
        ours = read_recording(path).topics
        assert sorted(ours) == sorted(reference), name
        for topic, payloads in reference.items():
            np.testing.assert_array_equal(ours[topic].log_time_ns, payloads.log_time_ns,
                                          err_msg=name)
            assert [ours[topic].payload(i) for i in range(len(payloads))] == [
                payloads.payload(i) for i in range(len(payloads))], name
        expected = raw_messages(path)
        assert {t: len(v[0]) for t, v in expected.items()} == {t: len(p) for t, p in ours.items()}


def test_topic_filter_and_iter_messages(tmp_path):
    path = write_mcap(tmp_path / "b.mcap", signal_topics(T0, 1))
    ours = read_recording(path, topics=["sensors/gsr"])
    assert list(ours.topics) == ["sensors/gsr"]
    assert sorted(ours.available) == ["sensors/bvp", "sensors/eeg", "sensors/gsr"]
    triples = list(iter_messages(ours))
    assert triples[0][0] == "sensors/gsr" and len(triples) == len(ours.topics["sensors/gsr"])
    assert triples[1][1] > triples[0][1] and isinstance(triples[0][2], bytes)


def test_db3_gives_the_same_values_as_mcap(tmp_path):
    path = write_mcap(tmp_path / "b.mcap", signal_topics(T0, 2))
    folder = tmp_path / "bag"
    mcap_to_db3(path, folder / "bag_0.db3")
    from_mcap, from_db3 = read_mcap(path), read_recording(folder).topics
    assert set(from_mcap) == set(from_db3)
    for topic in from_mcap:
        np.testing.assert_array_equal(from_db3[topic].log_time_ns, from_mcap[topic].log_time_ns)
        np.testing.assert_array_equal(decode_topic(from_db3[topic]), decode_topic(from_mcap[topic]))


def test_truncated_mcap_is_named(tmp_path):
    path = write_mcap(tmp_path / "b.mcap", signal_topics(T0, 2))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"b\.mcap: corrupt or truncated at byte \d+ \(a record"):
        read_mcap(path)


def test_corrupt_chunk_is_named(tmp_path):
    path = write_mcap(tmp_path / "b.mcap", signal_topics(T0, 2), chunk_size=100_000)
    data = bytearray(path.read_bytes())
    middle = len(data) // 3  # inside the one compressed chunk
    data[middle:middle + 16] = bytes(16)
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match=r"b\.mcap: corrupt or truncated at byte \d+ \(chunk"):
        read_mcap(path)


def test_not_an_mcap_file(tmp_path):
    path = tmp_path / "x.mcap"
    path.write_bytes(b"hello, this is not a bag at all")
    with pytest.raises(InputError, match=r"x\.mcap: not an MCAP file"):
        read_mcap(path)


def test_db3_that_is_not_a_bag(tmp_path):
    text = tmp_path / "text.db3"
    text.write_text("just text")
    with pytest.raises(InputError, match=r"text\.db3: not a ROS2 \.db3 bag \(not an SQLite"):
        read_db3(text)
    other = tmp_path / "other.db3"
    connection = sqlite3.connect(other)
    connection.execute("CREATE TABLE people(name TEXT)")
    connection.close()
    with pytest.raises(InputError, match=r"other\.db3: not a ROS2 \.db3 bag \(no 'topics'"):
        read_recording(other)


def test_recording_that_does_not_exist(tmp_path):
    with pytest.raises(InputError, match=r"nope\.mcap: recording does not exist"):
        read_recording(tmp_path / "nope.mcap")
    (tmp_path / "empty_dir").mkdir()
    with pytest.raises(InputError, match="not a recording this toolkit reads"):
        read_recording(tmp_path / "empty_dir")


# ------------------------------------------------------------ the CSV releases

def test_downsampled_csv_session(tmp_path):
    from mocas_tools.sources.csv_source import read_downsampled_csv

    rng = np.random.default_rng(5)
    landmarks = rng.normal(size=(4, 6)).round(4)
    path = tmp_path / "P7_cam_3_speed_200.csv"
    pd.DataFrame({"leftEAR": [0.25, 0.3, 0.28, 0.27], "EAR": [0.2, 0.21, "", 0.22],
                  "landmarks_x": ["[" + ", ".join(map(str, row)) + "]" for row in landmarks]}
                 ).to_csv(path, index=False)
    session = read_downsampled_csv(path)
    assert (session.participant, session.cameras, session.robot_speed) == ("P07", 3, 200)
    np.testing.assert_allclose(session.columns["landmarks_x"], landmarks, rtol=1e-6)
    np.testing.assert_array_equal(session.columns["leftEAR"], [0.25, 0.3, 0.28, 0.27])
    assert np.isnan(session.columns["EAR"][2]) and len(session) == 4


def test_downsampled_csv_errors(tmp_path):
    from mocas_tools.sources.csv_source import read_downsampled_csv

    bad_name = tmp_path / "session7.csv"
    bad_name.write_text("a\n1\n")
    with pytest.raises(InputError, match=r"session7\.csv: name does not follow"):
        read_downsampled_csv(bad_name)
    ragged = tmp_path / "P1_cam_1_speed_100.csv"
    ragged.write_text('x\n"[1, 2, 3]"\n"[1, 2]"\n')
    with pytest.raises(InputError, match=r"column x: row 3 holds 2 values, row 2 holds 3"):
        read_downsampled_csv(ragged)
    text = tmp_path / "P1_cam_1_speed_300.csv"
    text.write_text("x\n1\nabc\n")
    with pytest.raises(InputError, match=r"column x: row 3: 'abc' is not a number"):
        read_downsampled_csv(text)


def test_husformer_windowed_csv(tmp_path):
    from mocas_tools.sources.csv_source import read_husformer_csv

    rng = np.random.default_rng(6)
    eeg = rng.normal(size=(3, 5, 4)).astype(np.float32)
    rows = [{"eeg": str(eeg[i].tolist()), "hr": f"[{70 + i}]", "label": label}
            for i, label in enumerate(["high", "low", "Medium"])]
    path = tmp_path / "windows.csv"
    pd.DataFrame(rows).to_csv(path, index=False)
    meta, arrays = read_husformer_csv(path, shapes={"eeg": (5, 4)})
    assert list(meta["label"]) == [2, 0, 1]
    np.testing.assert_allclose(arrays["eeg"], eeg, rtol=1e-6)
    assert arrays["hr"].shape == (3, 1, 1) and arrays["hr"][2, 0, 0] == 72
    with pytest.raises(InputError, match=r"column eeg: 20 values per row, expected 4 x 4"):
        read_husformer_csv(path, shapes={"eeg": (4, 4)})
    pd.DataFrame([{**rows[0], "label": "extreme"}]).to_csv(path, index=False)
    with pytest.raises(InputError, match=r"row 2: label 'extreme' is not one of low"):
        read_husformer_csv(path)


@pytest.mark.slow
def test_wanted_topics_among_large_other_messages_read_exactly(tmp_path):
    """Chunks mostly of another topic's large messages (a camera): the wanted
    payloads are kept on their own, and come out as mcap's reader gives them."""
    topics = signal_topics(T0, 2, seed=11)
    rng = np.random.default_rng(12)
    times = T0 - NS + np.arange(4 * 30) * (NS // 30)
    topics["camera/image"] = ("std_msgs/msg/Float32MultiArray", times,
                              rng.normal(size=(len(times), 2000)).astype(np.float32))
    for options in ({}, {"use_chunking": False}):
        path = write_layout(tmp_path / "camera.mcap", topics, **options)
        ours = read_recording(path, ["sensors/eeg", "/sensors/gsr"]).topics
        assert sorted(ours) == ["sensors/eeg", "sensors/gsr"]
        for topic, (times_ns, payloads) in raw_messages(path).items():
            if topic in ours:
                np.testing.assert_array_equal(ours[topic].log_time_ns, times_ns)
                assert [ours[topic].payload(i) for i in range(len(payloads))] == payloads
