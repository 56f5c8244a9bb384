"""The ROS2 bag source: rosbag2 bag folders (mcap or sqlite3 storage, split,
compressed per file or per message) and bare .mcap / .db3 files.

`mocas_tools.sources.rosbag2` says which files make the bag; each is read
by the fast reader of its storage (`mcap_source`, `db3_source`), after
zstd decompression in memory when the bag is compressed per file, and the
topics are joined across the files in their order (one buffer, no copy per
topic). Per-message compression is undone payload by payload; a bag
without metadata.yaml whose payloads are zstd frames is taken as
per-message compressed (a CDR payload never starts with the zstd magic).

Damage stops the reading at the first damaged file: by default it is
refused in one line that names the file, the byte, and what is recoverable
before it; with ``recover`` the complete part before it is returned with a
`Recovery` saying what was kept and lost.
"""

from __future__ import annotations

import io
from collections.abc import Collection
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mocas_tools.decode import TopicPayloads
from mocas_tools.errors import InputError
from mocas_tools.limits import MAX_DECODED_BYTES, read_bounded, zstd_decompress
from mocas_tools.sources import (
    ReadOptions,
    Recording,
    RecordingInfo,
    Recovery,
    TopicInfo,
)
from mocas_tools.sources import rosbag2
from mocas_tools.sources.rosbag2 import BagLayout

NS = 1_000_000_000
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"


def _decompress_file(path: Path) -> bytes:
    try:
        with open(path, "rb") as handle:
            data = read_bounded(handle, str(path), "compressed size")
    except OSError as err:
        raise InputError(f"{path}: cannot read ({err.strerror})") from err
    return zstd_decompress(data, str(path), "the zstd-compressed file")


def _decompress_messages(payloads: TopicPayloads, where: str) -> TopicPayloads:
    out, total = [], 0
    for index in range(len(payloads)):
        # One budget for the topic: many small frames may not add up to a bomb either.
        out.append(zstd_decompress(payloads.payload(index), where,
                                   f"topic {payloads.topic}: message {index}",
                                   limit=MAX_DECODED_BYTES - total))
        total += len(out[-1])
    return TopicPayloads.from_payloads(payloads.topic, payloads.type_name, payloads.log_time_ns,
                                       out, payloads.schema_text, payloads.schema_encoding)


def _looks_message_compressed(topics: dict[str, TopicPayloads]) -> bool:
    for payloads in topics.values():
        if len(payloads):
            return payloads.payload(0)[:4] == ZSTD_MAGIC
    return False


@dataclass
class _FileRead:
    path: Path
    topics: dict[str, TopicPayloads]
    available: list[str]
    messages: int
    start_ns: int | None
    end_ns: int | None
    damage: str | None      # "<file>: corrupt or truncated at byte N (why)"
    encodings: dict[str, str] = field(default_factory=dict)   # MCAP: topic -> message encoding
    ros_distro: str | None = None   # db3: the distribution its schema table names


def _read_file(path: Path, storage: str, compressed: bool,
               topics: Collection[str] | None) -> _FileRead:
    data = _decompress_file(path) if compressed else None
    where = f"{path} (decompressed)" if compressed else str(path)
    if storage == "mcap":
        from mocas_tools.sources.mcap_source import read_mcap_data

        if data is None:
            try:
                data = path.read_bytes()
            except OSError as err:
                raise InputError(f"{path}: cannot read ({err.strerror})") from err
        read = read_mcap_data(data, where, topics)
        damage = read.damage and (f"{where}: corrupt or truncated at byte {read.damage.offset} "
                                  f"({read.damage.reason})")
        return _FileRead(path, read.topics, read.available, read.messages, read.start_ns,
                         read.end_ns, damage, read.encodings)
    from mocas_tools.sources.db3_source import read_db3_data

    read = read_db3_data(path if data is None else data, where, topics)
    damage = read.damage and (f"{where}: corrupt or truncated"
                              + (f" at byte {read.offset}" if read.offset is not None else "")
                              + f" ({read.damage})")
    return _FileRead(path, read.topics, read.available, read.messages, read.start_ns,
                     read.end_ns, damage, ros_distro=read.ros_distro)


def _check_cdr(read: _FileRead) -> None:
    """ROS2 bags carry CDR; an MCAP channel in another encoding (json, protobuf,
    ...) is refused here, where the bag is read for its messages, and not by the
    MCAP reader, which reads (and `describe_bag` counts) any encoding."""
    for topic, encoding in read.encodings.items():
        if encoding != "cdr":
            raise InputError(f"{read.path}: topic {topic} has message encoding '{encoding}', "
                             "only ROS2 'cdr' is read")


def _join(files: list[_FileRead]) -> dict[str, TopicPayloads]:
    """Each topic's messages over the files, in file order, over one shared buffer."""
    if len(files) == 1:
        return files[0].topics
    buffers, bases, base = [], {}, 0
    for read in files:
        for payloads in read.topics.values():
            if id(payloads.buffer) not in bases:
                bases[id(payloads.buffer)] = base
                buffers.append(payloads.buffer)
                base += len(payloads.buffer)
    buffer = np.concatenate(buffers) if buffers else np.zeros(0, np.uint8)
    by_topic: dict[str, list[TopicPayloads]] = {}
    for read in files:
        for name, payloads in read.topics.items():
            by_topic.setdefault(name, []).append(payloads)
    joined = {}
    for name, parts in by_topic.items():
        types = {part.type_name for part in parts}
        if len(types) > 1:
            raise InputError(f"{files[0].path.parent}: topic {name} has different types in "
                             f"different files ({', '.join(sorted(types))})")
        first = next((p for p in parts if p.schema_text is not None), parts[0])
        joined[name] = TopicPayloads(
            name, parts[0].type_name, np.concatenate([p.log_time_ns for p in parts]), buffer,
            np.concatenate([p.offsets + bases[id(p.buffer)] for p in parts]),
            np.concatenate([p.lengths for p in parts]), first.schema_text, first.schema_encoding)
    return joined


def _standard_definitions(joined: dict[str, TopicPayloads], layout: BagLayout,
                          reads: list[_FileRead], options: ReadOptions, notes: list[str]
                          ) -> dict[str, TopicPayloads]:
    """Topics whose bag holds no definition (sqlite3 before Iron) given the published
    one of their distribution (`mocas_tools.ros2_definitions`), said in a note."""
    from mocas_tools.decode import NATIVE_TYPES
    from mocas_tools.ros2_definitions import (definition_text, pick_distro,
                                              unknown_type_advice)

    needing = sorted({p.type_name for p in joined.values()
                      if p.schema_text is None and p.type_name not in NATIVE_TYPES})
    if not needing or layout.storage != "sqlite3":  # an MCAP file embeds its own
        return joined
    named = [layout.metadata.ros_distro if layout.metadata is not None else None,
             *(read.ros_distro for read in reads)]
    distro, origin = pick_distro(options.ros_distro, named)
    texts = {type_name: definition_text(type_name, distro) for type_name in needing}
    known = [type_name for type_name, text in texts.items() if text is not None]
    if known:
        notes.append(f"{layout.named}: no message definitions in the bag: {', '.join(known)} "
                     f"decoded by the published ROS 2 {distro} definitions ({origin})")
    return {name: payloads if payloads.type_name not in texts else replace(
                payloads, schema_text=texts[payloads.type_name],
                schema_encoding="ros2msg" if texts[payloads.type_name] else None,
                missing_definition=None if texts[payloads.type_name] else
                unknown_type_advice(payloads.type_name, distro, origin))
            for name, payloads in joined.items()}


def _seconds(start: int | None, end: int | None) -> float:
    return 0.0 if start is None or end is None else (end - start) / NS


def _recovery(layout: BagLayout, reads: list[_FileRead], damage: str) -> Recovery:
    messages = sum(read.messages for read in reads)
    starts = [read.start_ns for read in reads if read.start_ns is not None]
    ends = [read.end_ns for read in reads if read.end_ns is not None]
    start, end = min(starts, default=None), max(ends, default=None)
    lost_messages = lost_seconds = None
    metadata = layout.metadata
    if metadata is not None:
        lost_messages = max(metadata.message_count - messages, 0)
        recorded_end = metadata.start_ns + metadata.duration_ns
        lost_seconds = max(_seconds(end if end is not None else metadata.start_ns,
                                    recorded_end), 0.0)
    return Recovery(damage, messages, _seconds(start, end), lost_messages, lost_seconds)


def _refusal(recovery: Recovery) -> str:
    if recovery.messages == 0:
        return f"{recovery.damage}; nothing before it is recoverable"
    return (f"{recovery.damage}; {recovery.seconds:.1f} s ({recovery.messages} messages) before "
            "it are recoverable: --recover reads them")


def read_bag(path: Path, topics: Collection[str] | None, options: ReadOptions) -> Recording:
    layout = rosbag2.find_bag(path)
    if layout is None:
        raise InputError(f"{path}: no ROS2 bag here (no {rosbag2.METADATA}, .mcap or .db3)")
    reads: list[_FileRead] = []
    damage = None
    missing = set(layout.missing)
    ordered = (layout.metadata.files if layout.metadata is not None else layout.files)
    present = iter(layout.files)
    for listed in ordered:
        if listed in missing:
            damage = (f"{listed}: missing (listed in {layout.metadata.path}); the bag is "
                      "incomplete")
            break
        file = next(present)
        storage_compressed = rosbag2.storage_of(file)[1] or layout.compression_mode == "file"
        read = _read_file(file, layout.storage, storage_compressed, topics)
        _check_cdr(read)
        reads.append(read)
        if read.damage is not None:
            damage = read.damage
            break
    recovery = None
    if damage is not None:
        recovery = _recovery(layout, reads, damage)
        if not options.recover or recovery.messages == 0:
            raise InputError(_refusal(recovery))
    joined = _join(reads) if reads else {}
    notes = list(layout.notes)
    per_message = layout.compression_mode == "message"
    if layout.metadata is None and not per_message and _looks_message_compressed(joined):
        per_message = True
        notes.append(f"{path}: payloads are zstd frames: read as a bag compressed per message")
    if per_message:
        joined = {name: _decompress_messages(payloads, str(path))
                  for name, payloads in joined.items()}
    joined = _standard_definitions(joined, layout, reads, options, notes)
    available = list(dict.fromkeys(name for read in reads for name in read.available))
    return Recording(path, layout.format, joined, available, [str(r.path) for r in reads],
                     notes, recovery, message_count=None)


def _compression(layout: BagLayout) -> str | None:
    if layout.compression_mode:
        return f"zstd ({layout.compression_mode})"
    return None


def describe_bag(path: Path) -> RecordingInfo:
    """From metadata.yaml when the bag has one; else from each file's summary
    (MCAP) or one aggregate query (db3), reading messages only where neither exists."""
    layout = rosbag2.find_bag(path)
    if layout is None:
        raise InputError(f"{path}: no ROS2 bag here (no {rosbag2.METADATA}, .mcap or .db3)")
    info = RecordingInfo(str(path), layout.format, layout.storage, _compression(layout),
                         [str(p) for p in layout.files], notes=list(layout.notes))
    metadata = layout.metadata
    if metadata is not None:
        info.start_ns = metadata.start_ns if metadata.message_count else None
        info.end_ns = metadata.start_ns + metadata.duration_ns if metadata.message_count else None
        info.topics = [TopicInfo(t.name, t.type_name, t.message_count) for t in metadata.topics]
        if layout.missing:
            info.notes.append(f"listed in {rosbag2.METADATA} but missing: "
                              f"{', '.join(p.name for p in layout.missing)}")
        return info
    counts: dict[str, TopicInfo] = {}
    for file in layout.files:
        compressed = rosbag2.storage_of(file)[1]
        topics, damage = _describe_file(file, layout.storage, compressed)
        if damage is not None:
            info.notes.append(f"{damage}: counted are the messages before it")
        for topic in topics:
            known = counts.get(topic.name)
            if known is None:
                counts[topic.name] = topic
                continue
            known.count += topic.count
            known.start_ns = _extreme(min, known.start_ns, topic.start_ns)
            known.end_ns = _extreme(max, known.end_ns, topic.end_ns)
    info.topics = list(counts.values())
    info.start_ns = _extreme(min, *[t.start_ns for t in info.topics])
    info.end_ns = _extreme(max, *[t.end_ns for t in info.topics])
    return info


def _extreme(pick, *values):
    present = [v for v in values if v is not None]
    return pick(present) if present else None


def _describe_file(path: Path, storage: str, compressed: bool
                   ) -> tuple[list[TopicInfo], str | None]:
    """The file's topics, from its summary where it has one, else by reading it,
    and the damage that reading stopped at (None: none, or not read)."""
    data = _decompress_file(path) if compressed else None
    if storage == "mcap":
        if data is not None:
            topics = _mcap_summary_topics(io.BytesIO(data))
        else:
            with open(path, "rb") as handle:  # seeks to the footer: reads the summary only
                topics = _mcap_summary_topics(handle)
        if topics is not None:
            return topics, None
    else:
        topics = _db3_topics(path if data is None else data, str(path))
        if topics is not None:
            return topics, None
    from mocas_tools.sources.mcap_source import NO_SCHEMA

    read = _read_file(path, storage, compressed, None)
    return [TopicInfo(name, None if p.type_name == NO_SCHEMA else p.type_name, len(p),
                      int(p.log_time_ns.min()) if len(p) else None,
                      int(p.log_time_ns.max()) if len(p) else None)
            for name, p in read.topics.items()], read.damage


def _mcap_summary_topics(stream) -> list[TopicInfo] | None:
    """Per topic counts from the MCAP summary's Statistics, or None where the
    summary cannot give them all: no Statistics, per-channel counts that do not
    add up to the message count, or a counted channel (or its schema) that the
    summary does not repeat (the spec leaves both optional; MCAP's conformance
    suite has files with Statistics but no Channel records in the summary)."""
    from mcap.reader import make_reader

    try:
        summary = make_reader(stream).get_summary()
    except Exception:  # a damaged or summary-less file: count by reading instead
        return None
    if summary is None or summary.statistics is None:
        return None
    statistics = summary.statistics
    counts = statistics.channel_message_counts
    if sum(counts.values()) != statistics.message_count:
        return None
    if statistics.message_count and not (0 <= statistics.message_start_time
                                         <= statistics.message_end_time < 2**63):
        return None  # damaged times (u64 on disk): the messages' own are read instead
    for channel_id in counts:
        channel = summary.channels.get(channel_id)
        if channel is None or (channel.schema_id != 0
                               and channel.schema_id not in summary.schemas):
            return None
    by_topic: dict[str, TopicInfo] = {}
    for channel_id, channel in summary.channels.items():
        schema = summary.schemas.get(channel.schema_id)
        count = counts.get(channel_id, 0)
        entry = by_topic.setdefault(channel.topic, TopicInfo(
            channel.topic, schema.name if schema else None, 0,
            statistics.message_start_time if statistics.message_count else None,
            statistics.message_end_time if statistics.message_count else None))
        entry.count += count
    return list(by_topic.values())


def _db3_topics(source: Path | bytes, where: str) -> list[TopicInfo] | None:
    import sqlite3

    from mocas_tools.sources.db3_source import connect_read_only

    try:
        with connect_read_only(source) as connection:
            rows = connection.execute(
                "SELECT topics.name, topics.type, COUNT(messages.id), MIN(messages.timestamp), "
                "MAX(messages.timestamp) FROM topics LEFT JOIN messages "
                "ON messages.topic_id = topics.id GROUP BY topics.id ORDER BY topics.id"
            ).fetchall()
            mistyped = connection.execute(
                "SELECT COUNT(*) FROM messages WHERE typeof(topic_id) != 'integer' "
                "OR typeof(timestamp) != 'integer'").fetchone()[0]
    except (sqlite3.DatabaseError, UnicodeDecodeError):
        return None
    if mistyped or not all(type(name) is str and type(type_name) is str
               and all(type(t) is int for t in (start, end) if t is not None)
               for name, type_name, _, start, end in rows):
        return None  # a damaged table: reading the file says what is wrong with it
    return [TopicInfo(name, type_name, count, start, end)
            for name, type_name, count, start, end in rows]


class BagSource:
    name = "rosbag2"

    def claims(self, path: Path) -> bool:
        return rosbag2.claims(path)

    def read(self, path: Path, topics: Collection[str] | None,
             options: ReadOptions) -> Recording:
        return read_bag(path, topics, options)

    def describe(self, path: Path) -> RecordingInfo:
        return describe_bag(path)

    def files(self, path: Path) -> list[Path]:
        layout = rosbag2.find_bag(path)
        if layout is None:
            return []
        extra = [layout.metadata.path] if layout.metadata is not None else []
        return [*extra, *layout.files]
