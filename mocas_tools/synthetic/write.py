"""Bag writers: one trial's streams as a ROS2 MCAP file or a ROS2 Foxy sqlite3 bag.

Both take the same pre-encoded CDR payloads (mocas_tools.ros2_cdr) in log-time
order, so a .db3 bag carries byte for byte the messages of the .mcap one.
Nothing written depends on the wall clock: the same streams give the same bytes.
"""

from __future__ import annotations

import json
import sqlite3
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from mocas_tools import ros2_cdr
from mocas_tools.synthetic.signals import TOPICS, Stream

# The QoS profile rosbag2 (Foxy) records for a default-QoS publisher.
OFFERED_QOS_PROFILES = (
    "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n"
    "  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  liveliness: 1\n  liveliness_lease_duration:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  avoid_ros_namespace_conventions: false"
)
# rosbag2_storage_default_plugins' sqlite3 schema as of Foxy.
DB3_SCHEMA = (
    "CREATE TABLE topics(id INTEGER PRIMARY KEY,name TEXT NOT NULL,type TEXT NOT NULL,"
    "serialization_format TEXT NOT NULL,offered_qos_profiles TEXT NOT NULL);",
    "CREATE TABLE messages(id INTEGER PRIMARY KEY,topic_id INTEGER NOT NULL,"
    "timestamp INTEGER NOT NULL, data BLOB NOT NULL);",
    "CREATE INDEX timestamp_idx ON messages (timestamp ASC);",
)
MCAP_CHUNK_BYTES = 4 * 1024 * 1024  # larger chunks than the default: fewer, better-compressed blocks


@dataclass
class EncodedBag:
    """A bag's messages in log-time order: topic index, log time and payload of each."""

    topics: list[str]
    topic_index: np.ndarray      # int, into topics
    times_ns: np.ndarray         # int64, non-decreasing
    payloads: list[bytes]
    counts: dict[str, int]

    @property
    def message_count(self) -> int:
        return len(self.payloads)


def encode_streams(streams: dict[str, Stream]) -> EncodedBag:
    """CDR-encode every topic in bulk and merge them into log-time order."""
    topics = list(TOPICS)
    blobs, sizes, times, owners = [], [], [], []
    for index, topic in enumerate(topics):
        msg_type, width = TOPICS[topic]
        stream = streams[topic]
        if msg_type == ros2_cdr.FLOAT32:
            encoded = ros2_cdr.float32_encode(stream.values)
        elif msg_type == ros2_cdr.FLOAT32_MULTI_ARRAY:
            encoded = ros2_cdr.float32_multi_array_encode(stream.values.reshape(-1, width))
        else:
            encoded = ros2_cdr.empty_encode(stream.times_ns.size)
        blobs.append(encoded.tobytes())
        sizes.append(encoded.shape[1])
        times.append(stream.times_ns)
        owners.append(np.full(stream.times_ns.size, index))
    all_times = np.concatenate(times)
    all_owners = np.concatenate(owners)
    rows = np.concatenate([np.arange(t.size) for t in times])
    # Ties in log time keep the topic order, so the merge is deterministic.
    order = np.lexsort((all_owners, all_times))
    payloads = []
    for owner, row in zip(all_owners[order].tolist(), rows[order].tolist(), strict=True):
        size = sizes[owner]
        payloads.append(blobs[owner][row * size:(row + 1) * size])
    counts = {topic: int(t.size) for topic, t in zip(topics, times, strict=True)}
    return EncodedBag(topics, all_owners[order], all_times[order], payloads, counts)


def mcap_write(path: Path, bag: EncodedBag) -> None:
    """A ROS2 MCAP file as rosbag2 writes it: ros2 profile, ros2msg schemas, cdr channels."""
    with open(path, "wb") as stream:
        writer = Writer(stream, chunk_size=MCAP_CHUNK_BYTES, compression=CompressionType.ZSTD)
        writer.start(profile="ros2")
        schema_ids: dict[str, int] = {}
        channel_ids = []
        for topic in bag.topics:
            msg_type = TOPICS[topic][0]
            if msg_type not in schema_ids:
                schema_ids[msg_type] = writer.register_schema(
                    name=msg_type, encoding="ros2msg",
                    data=ros2_cdr.MSG_DEFINITIONS[msg_type].encode())
            channel_ids.append(writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=schema_ids[msg_type],
                metadata={"offered_qos_profiles": OFFERED_QOS_PROFILES}))
        add_message = writer.add_message  # the hot loop: millions of calls for the mocas preset
        for owner, log_time, payload in zip(bag.topic_index.tolist(), bag.times_ns.tolist(),
                                            bag.payloads, strict=True):
            add_message(channel_ids[owner], log_time, payload, log_time)
        writer.finish()


def db3_write(folder: Path, bag: EncodedBag) -> None:
    """A ROS2 Foxy bag: ``folder/<name>_0.db3`` (sqlite3) and ``folder/metadata.yaml``."""
    folder.mkdir(parents=True)
    db_name = f"{folder.name}_0.db3"
    connection = sqlite3.connect(folder / db_name)
    try:
        for statement in DB3_SCHEMA:
            connection.execute(statement)
        connection.executemany(
            "INSERT INTO topics (id, name, type, serialization_format, offered_qos_profiles) "
            "VALUES (?, ?, ?, 'cdr', ?)",
            [(index + 1, topic, TOPICS[topic][0], OFFERED_QOS_PROFILES)
             for index, topic in enumerate(bag.topics)])
        connection.executemany(
            "INSERT INTO messages (id, topic_id, timestamp, data) VALUES (?, ?, ?, ?)",
            zip(range(1, bag.message_count + 1), (bag.topic_index + 1).tolist(),
                bag.times_ns.tolist(), bag.payloads, strict=True))
        connection.commit()
    finally:
        connection.close()
    (folder / "metadata.yaml").write_text(db3_metadata_yaml(db_name, bag))


def db3_metadata_yaml(db_name: str, bag: EncodedBag) -> str:
    """metadata.yaml in rosbag2's Foxy layout (version 4). Written as text, not
    through a YAML library, so the layout matches what rosbag2 emits exactly."""
    start = int(bag.times_ns[0]) if bag.message_count else 0
    duration = int(bag.times_ns[-1]) - start if bag.message_count else 0
    lines = [
        "rosbag2_bagfile_information:",
        "  version: 4",
        "  storage_identifier: sqlite3",
        "  relative_file_paths:",
        f"    - {db_name}",
        "  duration:",
        f"    nanoseconds: {duration}",
        "  starting_time:",
        f"    nanoseconds_since_epoch: {start}",
        f"  message_count: {bag.message_count}",
        "  topics_with_message_count:",
    ]
    for topic in bag.topics:
        lines += [
            "    - topic_metadata:",
            f"        name: {topic}",
            f"        type: {TOPICS[topic][0]}",
            "        serialization_format: cdr",
            f"        offered_qos_profiles: {json.dumps(OFFERED_QOS_PROFILES)}",
            f"      message_count: {bag.counts[topic]}",
        ]
    lines += ['  compression_format: ""', '  compression_mode: ""']
    return "\n".join(lines) + "\n"
