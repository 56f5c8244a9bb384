"""One MCAP file into per-topic payload arrays, with damage found and located.

mcap's own readers build a Python ``Message`` object per record, which caps
them at tens of thousands of messages a second. Here the file's top-level
records are walked by their length prefixes (so every problem has a byte
offset), Schema, Channel, Chunk and Footer records are parsed by mcap's own
record classes, and each chunk is decompressed once (its CRC checked).
Where each Message record starts comes from the MessageIndex records that
follow the chunk, read as numpy arrays and checked against the chunk's
bytes; a chunk without a usable index is walked record by record (one
``struct.unpack_from`` each), as are the Message records of an unchunked
file. Channel ids, log times and payload positions are then gathered for
all messages at once with numpy, and the payloads stay in the decompressed
bytes (or the file's) for `mocas_tools.decode` to read in bulk.

Damage: a record that runs past the end of the file or into bytes that are
no MCAP record, a chunk that does not decompress or fails its CRC, a
DataEnd or Footer CRC that does not match (checked when set), or a file
that stops before its Footer, is *corrupt or truncated at byte N*. What
precedes it in complete records (whole chunks, loose messages) is counted
as recoverable; `McapFile.damage` says where and why, and the caller
decides between refusing and ``--recover``.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Schema

from mocas_tools.decode import TopicPayloads, gather_words
from mocas_tools.errors import InputError
from mocas_tools.limits import lz4_decompress, zstd_decompress
from mocas_tools.sources import topic_key, wanted_keys

MAGIC = b"\x89MCAP0\r\n"
# opcode (uint8) + record length (uint64), the prefix of every MCAP record.
_RECORD_PREFIX = struct.Struct("<BQ")
_PREFIX_BYTES = _RECORD_PREFIX.size
# Message record body: channel_id u16, sequence u32, log_time u64, publish_time u64, data.
_MESSAGE_HEAD_BYTES = 22
# A Message record's first 23 bytes, as one row per message: one gather for
# all the fields read (a gather per field costs as much as this one).
_MESSAGE_HEAD = np.dtype({"names": ["opcode", "length", "channel_id", "log_time"],
                          "formats": ["u1", "<u8", "<u2", "<u8"],
                          "offsets": [0, 1, _PREFIX_BYTES, _PREFIX_BYTES + 2 + 4],
                          "itemsize": _PREFIX_BYTES + 2 + 4 + 8})
# Footer body: summary_start u64, summary_offset_start u64, summary_crc u32.
_FOOTER_CRC_COVERS = _PREFIX_BYTES + 16
# Opcodes 0x01-0x0F are MCAP's records, 0x80-0xFF are reserved for private
# records (skipped); anything else at a record boundary is not MCAP.
_KNOWN_OPCODES = frozenset(int(opcode) for opcode in Opcode)
# The type of a channel without a schema (schema id 0): MCAP allows it, ROS2 never writes it.
NO_SCHEMA = "<no schema>"


class _Corrupt(Exception):
    """A record that cannot be used: at ``offset`` when known (a chunk found damaged
    only when the next record arrives), else where the walker stands."""

    def __init__(self, reason: str, offset: int | None = None):
        super().__init__(reason)
        self.offset = offset


@dataclass
class Damage:
    offset: int           # byte offset in the (decompressed) file
    reason: str
    verified_before: bool = True   # False: nothing before it can be vouched for (a data CRC)


@dataclass
class McapFile:
    topics: dict[str, TopicPayloads]     # wanted topics, by name as recorded
    available: list[str]                 # every topic of the file
    messages: int                        # every message read (all topics)
    start_ns: int | None
    end_ns: int | None
    damage: Damage | None = None
    # wanted topic -> its channels' message encoding ("cdr" for ROS2; several
    # channels of one topic that disagree give "cdr, json")
    encodings: dict[str, str] = field(default_factory=dict)


def _decompressor(compression: str):
    """A chunk's decompression, bounded by its declared ``uncompressed_size`` (which
    `mocas_tools.limits` checks against its limit before decompressing)."""
    if compression == "zstd":
        return lambda chunk, where: zstd_decompress(chunk.data, where, "chunk",
                                                    chunk.uncompressed_size)
    if compression == "lz4":
        return lambda chunk, where: lz4_decompress(chunk.data, where, "chunk",
                                                   chunk.uncompressed_size)
    if compression == "":
        return lambda chunk, where: chunk.data
    raise _Corrupt(f"chunk compression '{compression}' is not one MCAP defines (zstd, lz4)")


@dataclass
class _RawMessageIndex:
    """A MessageIndex record as two numpy arrays instead of a list of tuples:
    mcap's parser makes two Python calls per entry, half the reading time of a bag."""

    channel_id: int
    log_times: np.ndarray
    offsets: np.ndarray

    @classmethod
    def parse(cls, body: bytes) -> _RawMessageIndex | None:
        try:
            channel_id, entries_bytes = struct.unpack_from("<HI", body, 0)
            entries = np.frombuffer(body, dtype="<u8", count=entries_bytes // 8, offset=6)
        except (struct.error, ValueError):
            return None  # a damaged index: the chunk walk does without it
        entries = entries.astype(np.int64).reshape(-1, 2)
        return cls(channel_id, entries[:, 0], entries[:, 1])


def _message_heads(view: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """The `_MESSAGE_HEAD` fields of the records at ``starts`` (each at least that long)."""
    return gather_words(view, starts, _MESSAGE_HEAD.itemsize, "u1").view(_MESSAGE_HEAD)[:, 0]


class _Collector:
    """Message positions per channel, from chunks and loose records, in file order.

    A chunk counts once it is finished (decompressed, CRC checked, its
    messages found); until then it can still turn out damaged.
    """

    def __init__(self, data: bytes, topics: set[str] | None):
        self.data = data
        self.topics = topics
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.buffers: list[bytes] = []
        self.base = 0
        self.file_base: int | None = None     # where the file's own bytes sit, once needed
        # channel id -> list of (log_times, offsets, lengths) parts in file order
        self.parts: dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = defaultdict(list)
        self.loose: list[int] = []            # record starts of unchunked messages
        # Every message finished so far, of any topic (what --recover reports).
        self.count, self.first, self.last = 0, np.iinfo(np.int64).max, 0
        self.decompressors = {}
        # The last chunk read (offset, record, bytes), with the MessageIndex records after it.
        self.pending: tuple[int, Chunk, bytes, list[_RawMessageIndex]] | None = None

    # -------------------------------------------------------------- records

    def schema(self, body: memoryview) -> None:
        record = Schema.read(ReadDataStream(io.BytesIO(body)))
        self.schemas[record.id] = record

    def channel(self, body: memoryview) -> None:
        record = Channel.read(ReadDataStream(io.BytesIO(body)))
        self.channels[record.id] = record

    def chunk(self, offset: int, body: memoryview) -> None:
        self.finish_chunk()
        chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
        if chunk.compression not in self.decompressors:
            self.decompressors[chunk.compression] = _decompressor(chunk.compression)
        where = f"chunk of messages {chunk.message_start_time}..{chunk.message_end_time} ns"
        try:
            data = self.decompressors[chunk.compression](chunk, where)
        except InputError as err:
            raise _Corrupt(str(err)) from err
        if len(data) != chunk.uncompressed_size:
            raise _Corrupt(f"{where}: {len(data)} bytes after decompression, header says "
                           f"{chunk.uncompressed_size}")
        if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
            raise _Corrupt(f"{where}: CRC mismatch")
        self.pending = (offset, chunk, data, [])

    def message_index(self, body: memoryview) -> None:
        if self.pending is not None:
            index = _RawMessageIndex.parse(bytes(body))
            if index is not None:
                self.pending[3].append(index)

    def loose_message(self, offset: int) -> None:
        self.finish_chunk()
        self.loose.append(offset)

    # -------------------------------------------------------------- positions

    def _wanted(self, channel_ids: np.ndarray, present: list[int]) -> np.ndarray:
        """Messages of wanted topics (and of channels not yet known, to decide later)."""
        if self.topics is None:
            return np.ones(len(channel_ids), dtype=bool)
        wanted = np.zeros(present[-1] + 1, dtype=bool)
        wanted[[cid for cid in present if (channel := self.channels.get(cid)) is None
                or topic_key(channel.topic) in self.topics]] = True
        return wanted[channel_ids]

    def _keep(self, buffer: bytes | np.ndarray) -> int:
        """Where ``buffer`` starts in the joined buffer of everything kept."""
        base = self.base
        self.buffers.append(buffer)
        self.base += len(buffer)
        return base

    def _add_messages(self, data: bytes, starts: np.ndarray, is_file: bool = False,
                      heads: np.ndarray | None = None) -> None:
        """The messages whose records start at ``starts`` of ``data`` (a chunk, or the
        file); ``heads``: their `_message_heads` where the caller has them already."""
        if len(starts) == 0:
            return
        view = np.frombuffer(data, dtype=np.uint8)
        if heads is None:
            if starts[-1] + _MESSAGE_HEAD.itemsize > len(view):
                raise _Corrupt("a message record is shorter than its header")
            heads = _message_heads(view, starts)
        record_lengths = heads["length"].astype(np.int64)
        if (record_lengths < _MESSAGE_HEAD_BYTES).any():
            raise _Corrupt("a message record is shorter than its header")
        channel_ids = heads["channel_id"].astype(np.int64)
        if (heads["log_time"] >= 2**63).any():  # u64 on disk; int64 would wrap it negative
            raise _Corrupt("a message's log_time is past int64 nanoseconds")
        log_times = heads["log_time"].astype(np.int64)
        payload_starts = starts + _PREFIX_BYTES + _MESSAGE_HEAD_BYTES
        payload_lengths = record_lengths - _MESSAGE_HEAD_BYTES
        self.count += len(starts)
        self.first = min(self.first, int(log_times.min()))
        self.last = max(self.last, int(log_times.max()))
        present = np.flatnonzero(np.bincount(channel_ids)).tolist()
        keep = self._wanted(channel_ids, present)
        if not keep.any():
            return
        if not keep.all():
            channel_ids, log_times = channel_ids[keep], log_times[keep]
            payload_starts, payload_lengths = payload_starts[keep], payload_lengths[keep]
        wanted_bytes = int(payload_lengths.sum())
        if wanted_bytes * 2 < len(view):
            # Mostly other topics (a camera's images): keep only the wanted
            # payloads rather than the whole decompressed chunk.
            compact_starts = np.cumsum(payload_lengths) - payload_lengths
            index = (np.repeat(payload_starts - compact_starts, payload_lengths)
                     + np.arange(wanted_bytes))
            payload_starts = compact_starts + self._keep(view[index])
        elif is_file:
            if self.file_base is None:
                self.file_base = self._keep(data)
            payload_starts = payload_starts + self.file_base
        else:
            payload_starts = payload_starts + self._keep(data)
        for channel_id in present:
            mine = channel_ids == channel_id
            if mine.any():   # (a channel of no wanted topic is present but not kept)
                self.parts[channel_id].append(
                    (log_times[mine], payload_starts[mine], payload_lengths[mine]))

    def _flush_loose(self) -> None:
        if not self.loose:
            return
        starts = np.asarray(self.loose, dtype=np.int64)
        self.loose = []
        self._add_messages(self.data, starts, is_file=True)

    def finish_chunk(self) -> None:
        """Find the pending chunk's messages, through its message indexes when it has them."""
        if self.pending is None:
            return
        offset, chunk, data, indexes = self.pending
        self.pending = None
        view = np.frombuffer(data, dtype=np.uint8)
        try:
            starts, heads = self._indexed_starts(data, view, indexes) if indexes else (None, None)
            if starts is None:
                starts = np.asarray(self._walk(data), dtype=np.int64)
            if len(starts) == 0:
                return
            # A file mixing loose messages and chunks keeps its file order.
            self._flush_loose()
            self._add_messages(data, starts, heads=heads)
        except _Corrupt as err:
            raise _Corrupt(f"chunk of messages {chunk.message_start_time}.."
                           f"{chunk.message_end_time} ns: {err}", offset) from err

    def _indexed_starts(self, data: bytes, view: np.ndarray, indexes: list[_RawMessageIndex]
                        ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Message starts from the MessageIndex records, checked against the chunk,
        with the messages' `_message_heads` (None where walked messages joined them).

        Every indexed offset must hold a Message record of that channel, and
        the records must tile the chunk: whatever lies between them is walked
        record by record (the Schema and Channel records, and any message an
        incomplete index missed). (None, None), to walk the whole chunk
        instead, when the index does not fit the chunk.
        """
        offsets = np.concatenate([index.offsets for index in indexes])
        size = len(data)
        if (len(offsets) == 0 or offsets.min() < 0
                or offsets.max() + _PREFIX_BYTES + _MESSAGE_HEAD_BYTES > size):
            return None, None
        # Offset and channel in one integer (an offset fits 47 bits: it is inside
        # the chunk), so one sort orders both by position.
        keyed = np.sort(np.concatenate([(index.offsets << 16) | index.channel_id
                                        for index in indexes]))
        starts, channels = keyed >> 16, keyed & 0xFFFF
        heads = _message_heads(view, starts)
        if (heads["opcode"] != Opcode.MESSAGE).any() or (heads["channel_id"] != channels).any():
            return None, None
        ends = starts + _PREFIX_BYTES + heads["length"].astype(np.int64)
        if ends[-1] > size or (ends[:-1] > starts[1:]).any():
            return None, None
        gap_from = np.concatenate([[0], ends])
        gap_to = np.concatenate([starts, [size]])
        extra = []
        for begin, stop in zip(gap_from[gap_from < gap_to], gap_to[gap_from < gap_to]):
            extra.extend(begin + start for start in self._walk(data[begin:stop]))
        if extra:
            return np.sort(np.concatenate([starts, np.asarray(extra, dtype=np.int64)])), None
        return starts, heads

    def _walk(self, data: bytes) -> list[int]:
        """Start of each Message record of a chunk; its Schema/Channel records parsed."""
        message_starts = []
        append = message_starts.append
        unpack = _RECORD_PREFIX.unpack_from
        message, end, position = Opcode.MESSAGE, len(data), 0
        try:
            while position < end:
                opcode, length = unpack(data, position)
                if opcode == message:
                    append(position)
                elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                    body = memoryview(data)[position + _PREFIX_BYTES:
                                            position + _PREFIX_BYTES + length]
                    (self.schema if opcode == Opcode.SCHEMA else self.channel)(body)
                position += _PREFIX_BYTES + length
        except (struct.error, EndOfFile, UnicodeDecodeError, ValueError) as err:
            raise _Corrupt(f"chunk record at byte {position} of the chunk is cut short "
                           f"({err})") from err
        if position != end:
            raise _Corrupt(f"the chunk's last record runs {position - end} bytes past its end")
        return message_starts

    # -------------------------------------------------------------- results

    def committed(self) -> tuple[int, int | None, int | None]:
        """(messages, first log time, last log time) of everything finished so far,
        every topic's."""
        self._flush_loose()
        if self.count == 0:
            return 0, None, None
        return self.count, self.first, self.last

    def forget(self) -> None:
        """Nothing read so far can be vouched for (a failed data section CRC)."""
        self.parts.clear()
        self.loose.clear()
        self.buffers.clear()        # nothing refers to them now: result() joins none
        self.base, self.file_base = 0, None
        self.count, self.first, self.last = 0, np.iinfo(np.int64).max, 0

    def available(self) -> list[str]:
        return list(dict.fromkeys(channel.topic for channel in self.channels.values()))

    def encodings(self) -> dict[str, str]:
        """Message encoding per wanted topic that has messages (see `McapFile.encodings`)."""
        found: dict[str, list[str]] = defaultdict(list)
        for channel_id in self.parts:
            channel = self.channels.get(channel_id)
            if channel is not None and (self.topics is None
                                        or topic_key(channel.topic) in self.topics):
                found[channel.topic].append(channel.message_encoding)
        return {topic: ", ".join(dict.fromkeys(names)) for topic, names in found.items()}

    def result(self, where: str) -> dict[str, TopicPayloads]:
        self._flush_loose()
        if len(self.buffers) == 1:
            buffer = np.frombuffer(self.buffers[0], dtype=np.uint8)
        else:
            buffer = np.concatenate([np.frombuffer(b, dtype=np.uint8) for b in self.buffers]
                                    ) if self.buffers else np.zeros(0, np.uint8)
        by_topic: dict[str, list[TopicPayloads]] = defaultdict(list)
        for channel_id, parts in self.parts.items():
            channel = self.channels.get(channel_id)
            if channel is None:
                raise InputError(f"{where}: messages on channel {channel_id}, "
                                 "which has no Channel record")
            if self.topics is not None and topic_key(channel.topic) not in self.topics:
                continue
            schema = self.schemas.get(channel.schema_id)
            type_name = schema.name if schema is not None else NO_SCHEMA
            by_topic[channel.topic].append(TopicPayloads(
                channel.topic, type_name,
                np.concatenate([p[0] for p in parts]), buffer,
                np.concatenate([p[1] for p in parts]), np.concatenate([p[2] for p in parts]),
                schema.data.decode("utf-8", "replace") if schema is not None else None,
                schema.encoding if schema is not None else None))
        return {topic: _merge_same_topic(parts, where) for topic, parts in by_topic.items()}


def _merge_same_topic(parts: list[TopicPayloads], where: str) -> TopicPayloads:
    """Several channels of one topic (e.g. a re-started publisher), time-ordered."""
    if len(parts) == 1:
        return parts[0]
    types = {p.type_name for p in parts}
    if len(types) > 1:
        raise InputError(f"{where}: topic {parts[0].topic}: channels with different types "
                         f"{sorted(types)}")
    first = parts[0]
    times = np.concatenate([p.log_time_ns for p in parts])
    order = np.argsort(times, kind="stable")
    return TopicPayloads(first.topic, first.type_name, times[order], first.buffer,
                         np.concatenate([p.offsets for p in parts])[order],
                         np.concatenate([p.lengths for p in parts])[order],
                         first.schema_text, first.schema_encoding)


def _walk_file(data: bytes, collector: _Collector) -> Damage | None:
    """Every top-level record, in order, into the collector; the first damage, or None."""
    size = len(data)
    unpack = _RECORD_PREFIX.unpack_from
    position = len(MAGIC)
    in_summary = False
    handlers = {Opcode.SCHEMA: collector.schema, Opcode.CHANNEL: collector.channel,
                Opcode.MESSAGE_INDEX: collector.message_index}
    while True:
        if position == size:
            return Damage(position, "the file ends before its footer")
        if position + _PREFIX_BYTES > size:
            return Damage(position, "the file ends inside a record header")
        opcode, length = unpack(data, position)
        body_start = position + _PREFIX_BYTES
        end = body_start + length
        if end > size:
            return Damage(position, f"a record of {length} bytes runs past the end of the file "
                                    f"({size - body_start} bytes left)")
        if opcode not in _KNOWN_OPCODES and opcode < 0x80:
            return Damage(position, f"opcode 0x{opcode:02x} is not an MCAP record")
        body = memoryview(data)[body_start:end]
        try:
            if opcode == Opcode.FOOTER:
                return _check_footer(data, position, body)
            if opcode == Opcode.DATA_END:
                (crc,) = struct.unpack_from("<I", body, 0)
                if crc != 0 and zlib.crc32(memoryview(data)[:position]) != crc:
                    return Damage(position, "the data section fails its CRC (DataEnd)",
                                  verified_before=False)
                in_summary = True
            elif in_summary:
                pass  # the summary repeats what the data section held
            elif opcode == Opcode.MESSAGE:
                collector.loose_message(position)
            elif opcode == Opcode.CHUNK:
                collector.chunk(position, body)
            elif opcode in handlers:
                handlers[opcode](body)
        except _Corrupt as err:
            return Damage(position if err.offset is None else err.offset, str(err))
        except (struct.error, EndOfFile, UnicodeDecodeError, ValueError) as err:
            name = Opcode(opcode).name.lower() if opcode in _KNOWN_OPCODES else hex(opcode)
            return Damage(position, f"unreadable {name} record ({err})")
        position = end


def _check_footer(data: bytes, position: int, body: memoryview) -> Damage | None:
    footer = Footer.read(ReadDataStream(io.BytesIO(body)))
    end = position + _PREFIX_BYTES + len(body)
    if footer.summary_crc != 0:
        covered_from = footer.summary_start or position
        if not 0 < covered_from <= position:
            return Damage(position, f"the footer's summary start {footer.summary_start} is "
                                    "outside the file")
        covered = memoryview(data)[covered_from:position + _FOOTER_CRC_COVERS]
        if zlib.crc32(covered) != footer.summary_crc:
            return Damage(covered_from, "the summary fails its CRC (Footer)")
    if data[end:] != MAGIC:
        return Damage(end, "no closing magic bytes after the footer")
    return None


def read_mcap_data(data: bytes, where: str, topics: Iterable[str] | None = None) -> McapFile:
    """The wanted topics (all when None) of one MCAP file's bytes, and its first damage.

    ``where`` names the file in messages. Damage does not raise: the file's
    complete records before it are returned with `McapFile.damage` set.
    InputError for what is no MCAP at all.
    """
    if data[:len(MAGIC)] != MAGIC:
        raise InputError(f"{where}: not an MCAP file (bad magic bytes)")
    collector = _Collector(data, wanted_keys(topics))
    damage = _walk_file(data, collector)
    try:
        collector.finish_chunk()
    except _Corrupt as err:  # the last chunk, before whatever damage followed it
        damage = Damage(err.offset, str(err))
    if damage is not None and not damage.verified_before:
        collector.forget()
    messages, start, end = collector.committed()
    return McapFile(collector.result(where), collector.available(), messages, start, end, damage,
                    collector.encodings())


def read_mcap(path: Path | str, topics: Iterable[str] | None = None) -> dict[str, TopicPayloads]:
    """Every message of the wanted topics (all when None) of one undamaged MCAP file.

    InputError, naming the file, for a file that is not MCAP or is damaged
    (`mocas_tools.sources.bag` reads bags, with ``--recover``).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise InputError(f"{path}: cannot read ({err.strerror})") from err
    read = read_mcap_data(data, str(path), topics)
    if read.damage is not None:
        raise InputError(f"{path}: corrupt or truncated at byte {read.damage.offset} "
                         f"({read.damage.reason})")
    return read.topics
