"""Tiny bags for the prepare tests, written with the official ROS2 serialiser
(mcap_ros2.writer), so the decoder is checked against an encoder it shares no
code with. Also: a .db3 twin of an MCAP bag, a recordings folder with its
trials.csv, and a small modality spec. The helpers' own tests are in
test_prepare_bags.py.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pandas as pd
from mcap.reader import make_reader
from mcap.writer import IndexType
from mcap.writer import Writer as McapWriter
from mcap_ros2._dynamic import serialize_dynamic

NS = 1_000_000_000
T0 = 1_700_000_000 * NS
SEP = "=" * 80
MSGDEFS = {
    "std_msgs/msg/Float32": "float32 data\n",
    "std_msgs/msg/Empty": "",
    "std_msgs/msg/Float32MultiArray": (
        "MultiArrayLayout  layout\nfloat32[]         data\n"
        f"{SEP}\nMSG: std_msgs/MultiArrayLayout\nMultiArrayDimension[] dim\nuint32 data_offset\n"
        f"{SEP}\nMSG: std_msgs/MultiArrayDimension\nstring label\nuint32 size\nuint32 stride\n"),
}

TEST_SPEC = """
name = "testspec"
[modalities.eeg]
topic = "sensors/eeg"
type = "std_msgs/msg/Float32MultiArray"
array_length = 4
elements = [1, 2]
channel_names = ["a", "b"]
native_rate_hz = 32
[modalities.bvp]
topic = "sensors/bvp"
type = "std_msgs/msg/Float32"
native_rate_hz = 16
target_rate_hz = 20
[modalities.gsr]
topic = "sensors/gsr"
type = "std_msgs/msg/Float32"
native_rate_hz = 4
target_rate_hz = 4
"""
TEST_RATE = 40.0  # the common rate eeg goes to in the tests
TRIAL_S = 4


def message_for(type_name: str, value, dims=()) -> dict:
    if type_name == "std_msgs/msg/Float32":
        return {"data": float(value)}
    if type_name == "std_msgs/msg/Empty":
        return {}
    return {"layout": {"dim": [{"label": label, "size": size, "stride": stride}
                               for label, size, stride in dims], "data_offset": 0},
            "data": [float(v) for v in np.atleast_1d(value)]}


def write_mcap(path: Path, topics: dict, chunk_size: int = 4096, use_chunking: bool = True,
               msgdefs: dict | None = None, index_types: IndexType = IndexType.ALL) -> Path:
    """topics: name -> (type, times_ns, values[, dims]).

    Topics are interleaved by time, but each topic's messages keep the order
    given, so a test can write time going backwards.
    """
    msgdefs = {**MSGDEFS, **(msgdefs or {})}
    events = []
    for topic, (type_name, times, values, *rest) in topics.items():
        dims = rest[0] if rest else ()
        for time, order_key, value in zip(times, np.sort(times), values):
            events.append((int(time), topic, type_name, value, dims, int(order_key)))
    events.sort(key=lambda e: e[5])
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as handle:
        # mcap's Writer for the container, mcap_ros2's serialiser for the payloads
        # (what mcap_ros2.writer.Writer does, plus the choice of no chunks).
        writer = McapWriter(handle, chunk_size=chunk_size, use_chunking=use_chunking,
                            index_types=index_types)
        writer.start(profile="ros2", library="awac-tests")
        schema_ids, encoders, channel_ids = {}, {}, {}
        for type_name in sorted({e[2] for e in events}):
            schema_ids[type_name] = writer.register_schema(type_name, "ros2msg",
                                                           msgdefs[type_name].encode())
            encoders[type_name] = serialize_dynamic(type_name, msgdefs[type_name])[type_name]
        for time, topic, type_name, value, dims, _ in events:
            if topic not in channel_ids:
                channel_ids[topic] = writer.register_channel(topic, "cdr", schema_ids[type_name])
            message = value if isinstance(value, dict) else message_for(type_name, value, dims)
            writer.add_message(channel_ids[topic], log_time=time, publish_time=time,
                               data=encoders[type_name](message))
        writer.finish()
    return path


def mcap_to_db3(mcap_path: Path, db3_path: Path, type_override: dict | None = None) -> Path:
    """A Foxy-style .db3 bag with the same payloads and log times."""
    db3_path.parent.mkdir(parents=True, exist_ok=True)
    connection = sqlite3.connect(db3_path)
    connection.executescript(
        "CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL, "
        "serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);"
        "CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, "
        "timestamp INTEGER NOT NULL, data BLOB NOT NULL);")
    topic_ids = {}
    with open(mcap_path, "rb") as handle:
        for schema, channel, message in make_reader(handle).iter_messages(log_time_order=False):
            if channel.topic not in topic_ids:
                topic_ids[channel.topic] = len(topic_ids) + 1
                type_name = (type_override or {}).get(channel.topic, schema.name)
                connection.execute("INSERT INTO topics VALUES (?, ?, ?, 'cdr', '')",
                                   (topic_ids[channel.topic], channel.topic, type_name))
            connection.execute("INSERT INTO messages(topic_id, timestamp, data) VALUES (?, ?, ?)",
                               (topic_ids[channel.topic], message.log_time, message.data))
    connection.commit()
    connection.close()
    return db3_path


def signal_topics(start_ns: int, seconds: float, seed: int = 0, phase_jitter: bool = True) -> dict:
    """The three test-spec topics, covering start - 1 s .. start + seconds + 1 s."""
    rng = np.random.default_rng(seed)
    topics = {}
    for topic, type_name, rate, width in (("sensors/eeg", "std_msgs/msg/Float32MultiArray", 32, 4),
                                          ("sensors/bvp", "std_msgs/msg/Float32", 16, 1),
                                          ("sensors/gsr", "std_msgs/msg/Float32", 4, 1)):
        count = int((seconds + 2) * rate)
        offset = int(rng.integers(0, NS // rate)) if phase_jitter else 0
        times = start_ns - NS + offset + np.arange(count) * NS // rate
        values = rng.normal(size=(count, width)).astype(np.float32)
        topics[topic] = (type_name, times, values if width > 1 else values[:, 0])
    return topics


TRIAL_ROW = {"cameras": 3, "robot_speed": 200, "isa": 0, "tlx_mental": 4, "tlx_physical": 2,
             "tlx_temporal": 3, "tlx_performance": 4, "tlx_effort": 4, "tlx_frustration": 3,
             "sam_valence": 1, "sam_arousal": 0, "score": 5}


def write_folder(folder: Path, participants=("P01", "P02"), trials=(1, 2), fmt: str = "mcap",
                 seed: int = 0, topics_hook=None) -> Path:
    """A recordings folder: one bag per trial, trials.csv beside them.

    ``topics_hook(participant, trial, topics)`` may edit a bag's topics.
    """
    rows = []
    workloads = ("low", "medium", "high")
    for p_index, participant in enumerate(participants):
        for trial in trials:
            start = T0 + (p_index * 10 + trial) * 100 * NS
            topics = signal_topics(start, TRIAL_S, seed=seed * 1000 + p_index * 10 + trial)
            if topics_hook is not None:
                topics = topics_hook(participant, trial, topics)
            name = f"{participant}_T{trial}"
            mcap_path = write_mcap(folder / "recordings" / f"{name}.mcap", topics)
            recording = f"recordings/{name}.mcap"
            if fmt == "db3":
                mcap_to_db3(mcap_path, folder / "recordings" / name / f"{name}_0.db3")
                mcap_path.unlink()
                recording = f"recordings/{name}"
            rows.append({"participant": participant, "trial": trial, **TRIAL_ROW,
                         "isa": (p_index + trial) % 5 - 2,
                         "workload": workloads[(p_index + trial) % 3], "recording": recording,
                         "start_ns": start, "end_ns": start + TRIAL_S * NS})
    pd.DataFrame(rows).to_csv(folder / "trials.csv", index=False)
    return folder


def write_spec(folder: Path, text: str = TEST_SPEC) -> Path:
    path = folder / "spec.toml"
    path.write_text(text)
    return path
