"""MCAP's conformance suite (foxglove/mcap, tests/conformance), rebuilt byte for byte.

The suite's 416 files are 6 inputs (record lists) written with every
sensible combination of 10 writer features. The .mcap files are binary and
not vendored here; this module writes them again from the MCAP spec: the
same inputs (the records each variant's .json expects), the same rules for
which feature combinations exist, and the same layout choices the suite's
writer makes (one uncompressed chunk holding every Schema, Channel and
Message; attachments and metadata outside it; the summary's groups in the
order repeated schemas, repeated channels, statistics, metadata indexes,
attachment indexes, chunk indexes; summary offsets for the non-empty ones;
DataEnd and Footer CRCs always set; ``pad`` appends three bytes to every
record outside the chunk except Message, Chunk, Footer and, since the spec
forbade it in February 2024, DataEnd).

Byte identity with the suite is pinned by `SUITE_CRCS`: for a sample of
variants, the DataEnd and Footer CRCs and the Footer's offsets as the
suite's .json files state them, in both layouts (DataEnd padded or not).
The two CRCs together cover every byte of a file but the Footer's CRC field
and the closing magic.

`variants()` yields the 416 variants; `write_variant` gives a variant's
bytes; `expected_messages` what a reader must return for it.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field, replace

MAGIC = b"\x89MCAP0\r\n"

# Opcodes (MCAP spec, "Records").
HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX, CHUNK_INDEX = range(1, 9)
ATTACHMENT, ATTACHMENT_INDEX, STATISTICS, METADATA, METADATA_INDEX = range(9, 14)
SUMMARY_OFFSET, DATA_END = 14, 15

# The suite's feature names, in its declaration order (the order combinations
# are generated in); a variant's name lists its features sorted.
FEATURES = ("ch", "mx", "st", "rsh", "rch", "ax", "mdx", "chx", "sum", "pad")
PADDING = b"\x01\xff\xff"


@dataclass(frozen=True)
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class Message:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


@dataclass(frozen=True)
class Attachment:
    log_time: int
    create_time: int
    name: str
    media_type: str
    data: bytes


@dataclass(frozen=True)
class Metadata:
    name: str
    metadata: tuple[tuple[str, str], ...]


Record = Schema | Channel | Message | Attachment | Metadata

_EXAMPLE_SCHEMA = Schema(1, "Example", "c", bytes([4, 5, 6]))
_EXAMPLE_CHANNEL = Channel(1, 1, "example", "a", (("foo", "bar"),))
# TenMessages: log (and publish) times out of order, sequence 0..9.
_TEN_LOG_TIMES = (0, 2, 1, 3, 3, 5, 4, 7, 8, 9)

INPUTS: dict[str, tuple[Record, ...]] = {
    "NoData": (),
    "OneSchemalessMessage": (
        Channel(1, 0, "example", "text"),
        Message(1, 10, 2, 1, bytes([1, 2, 3])),
    ),
    "OneMessage": (
        _EXAMPLE_SCHEMA, _EXAMPLE_CHANNEL,
        Message(1, 10, 2, 1, bytes([1, 2, 3])),
    ),
    "OneAttachment": (
        Attachment(2, 1, "myFile", "application/octet-stream", bytes([1, 2, 3])),
    ),
    "OneMetadata": (Metadata("myMetadata", (("foo", "bar"),)),),
    "TenMessages": (
        _EXAMPLE_SCHEMA, _EXAMPLE_CHANNEL,
        *(Message(1, sequence, time, time, bytes([1, 2, 3]))
          for sequence, time in enumerate(_TEN_LOG_TIMES)),
    ),
}


def _combinations(features: tuple[str, ...]) -> Iterator[frozenset[str]]:
    """Every subset, in the suite's order (without the first feature, then with it)."""
    if not features:
        yield frozenset()
        return
    for rest in _combinations(features[1:]):
        yield rest
        yield rest | {features[0]}


def _makes_sense(features: frozenset[str], records: tuple[Record, ...]) -> bool:
    """The suite's rules: a feature only where the input has what it indexes or repeats."""
    has = {type(record) for record in records}
    if "ax" in features and Attachment not in has:
        return False
    if "mdx" in features and Metadata not in has:
        return False
    if "rsh" in features and Schema not in has:
        return False
    if "rch" in features and Channel not in has:
        return False
    if features & {"ch", "chx", "mx"} and not has & {Message, Channel, Schema}:
        return False
    if "sum" in features and not features & {"chx", "rsh", "rch", "mdx", "ax", "st"}:
        return False
    return not (features & {"chx", "mx"} and "ch" not in features)


@dataclass(frozen=True)
class Variant:
    base: str
    features: frozenset[str]
    records: tuple[Record, ...]

    @property
    def name(self) -> str:
        return "-".join([self.base, *sorted(self.features)])

    @property
    def has_messages(self) -> bool:
        return any(isinstance(record, Message) for record in self.records)

    def with_message_encoding(self, encoding: str) -> Variant:
        """The same variant with its channels in another message encoding (the suite
        uses "a" and "text"; a ROS2 bag source reads only "cdr")."""
        return Variant(self.base, self.features, tuple(
            replace(record, message_encoding=encoding) if isinstance(record, Channel) else record
            for record in self.records))


def variants() -> Iterator[Variant]:
    """The suite's 416 variants, in its order."""
    for base, records in INPUTS.items():
        for features in _combinations(FEATURES):
            if _makes_sense(features, records):
                yield Variant(base, features, records)


# ------------------------------------------------------------------ encoding


def _string(text: str) -> bytes:
    raw = text.encode("utf-8")
    return struct.pack("<I", len(raw)) + raw


def _string_map(pairs: tuple[tuple[str, str], ...]) -> bytes:
    body = b"".join(_string(key) + _string(value) for key, value in pairs)
    return struct.pack("<I", len(body)) + body


def _id_map(pairs: dict[int, int]) -> bytes:
    body = b"".join(struct.pack("<HQ", key, value) for key, value in pairs.items())
    return struct.pack("<I", len(body)) + body


def _schema_body(schema: Schema) -> bytes:
    return (struct.pack("<H", schema.id) + _string(schema.name) + _string(schema.encoding)
            + struct.pack("<I", len(schema.data)) + schema.data)


def _channel_body(channel: Channel) -> bytes:
    return (struct.pack("<HH", channel.id, channel.schema_id) + _string(channel.topic)
            + _string(channel.message_encoding) + _string_map(channel.metadata))


def _message_body(message: Message) -> bytes:
    return struct.pack("<HIQQ", message.channel_id, message.sequence, message.log_time,
                       message.publish_time) + message.data


def _attachment_body(attachment: Attachment) -> bytes:
    body = (struct.pack("<QQ", attachment.log_time, attachment.create_time)
            + _string(attachment.name) + _string(attachment.media_type)
            + struct.pack("<Q", len(attachment.data)) + attachment.data)
    return body + struct.pack("<I", zlib.crc32(body))


@dataclass
class _Out:
    """The file as it is written; ``pad`` grows every record that may carry extra bytes."""

    pad: bool
    data: bytearray = field(default_factory=bytearray)

    def record(self, opcode: int, body: bytes, paddable: bool = True) -> tuple[int, int]:
        """Append one record; (its offset, its length including opcode and length field)."""
        if self.pad and paddable:
            body += PADDING
        offset = len(self.data)
        self.data += struct.pack("<BQ", opcode, len(body)) + body
        return offset, len(self.data) - offset


@dataclass
class _Chunk:
    """The one chunk of a ``ch`` variant: records unpadded, message index per channel."""

    indexed: bool
    data: bytearray = field(default_factory=bytearray)
    start: int = 0
    end: int = 0
    count: int = 0
    # channel id -> [(log time, offset in the chunk)], channels in the order first seen
    index: dict[int, list[tuple[int, int]]] = field(default_factory=dict)

    def add(self, record: Record) -> None:
        if isinstance(record, Schema):
            self._put(SCHEMA, _schema_body(record))
        elif isinstance(record, Channel):
            if self.indexed:
                self.index.setdefault(record.id, [])
            self._put(CHANNEL, _channel_body(record))
        else:
            if self.count == 0 or record.log_time < self.start:
                self.start = record.log_time
            if self.count == 0 or record.log_time > self.end:
                self.end = record.log_time
            if self.indexed:
                self.index.setdefault(record.channel_id, []).append(
                    (record.log_time, len(self.data)))
            self.count += 1
            self._put(MESSAGE, _message_body(record))

    def _put(self, opcode: int, body: bytes) -> None:
        self.data += struct.pack("<BQ", opcode, len(body)) + body


def write_variant(variant: Variant, padded_data_end: bool = False) -> bytes:
    """The variant's file, as the suite's writer lays it out.

    ``padded_data_end``: the suite as it was until February 2024, when the spec
    stopped DataEnd from growing (foxglove/mcap#1061): ``pad`` then padded
    DataEnd too. Readers meet both.
    """
    features = variant.features
    out = _Out(pad="pad" in features)
    out.data += MAGIC
    out.record(HEADER, _string("") + _string(""))     # profile, library
    chunk = _Chunk(indexed="mx" in features) if "ch" in features else None

    counts = {"schema": 0, "channel": 0, "attachment": 0, "metadata": 0}
    per_channel: dict[int, int] = {}
    times: list[int] = []
    metadata_indexes, attachment_indexes = [], []
    for record in variant.records:
        if isinstance(record, Schema):
            counts["schema"] += 1
            chunk.add(record) if chunk else out.record(SCHEMA, _schema_body(record))
        elif isinstance(record, Channel):
            counts["channel"] += 1
            chunk.add(record) if chunk else out.record(CHANNEL, _channel_body(record))
        elif isinstance(record, Message):
            per_channel[record.channel_id] = per_channel.get(record.channel_id, 0) + 1
            times.append(record.log_time)
            if chunk:
                chunk.add(record)
            else:
                out.record(MESSAGE, _message_body(record), paddable=False)
        elif isinstance(record, Attachment):
            counts["attachment"] += 1
            offset, length = out.record(ATTACHMENT, _attachment_body(record))
            if "ax" in features:
                attachment_indexes.append(
                    struct.pack("<QQQQQ", offset, length, record.log_time, record.create_time,
                                len(record.data))
                    + _string(record.name) + _string(record.media_type))
        else:
            counts["metadata"] += 1
            offset, length = out.record(METADATA, _string(record.name)
                                        + _string_map(record.metadata))
            if "mdx" in features:
                metadata_indexes.append(struct.pack("<QQ", offset, length) + _string(record.name))

    chunk_indexes = []
    if chunk:
        records = bytes(chunk.data)
        chunk_offset, chunk_length = out.record(CHUNK, struct.pack(
            "<QQQI", chunk.start, chunk.end, len(records), zlib.crc32(records))
            + _string("") + struct.pack("<Q", len(records)) + records, paddable=False)
        index_offsets, index_length = {}, 0
        for channel_id, entries in chunk.index.items():
            body = b"".join(struct.pack("<QQ", time, at) for time, at in entries)
            offset, length = out.record(MESSAGE_INDEX, struct.pack("<HI", channel_id, len(body))
                                        + body)
            index_offsets[channel_id] = offset
            index_length += length
        if "chx" in features:
            chunk_indexes.append(
                struct.pack("<QQQQ", chunk.start, chunk.end, chunk_offset, chunk_length)
                + _id_map(index_offsets) + struct.pack("<Q", index_length) + _string("")
                + struct.pack("<QQ", len(records), len(records)))

    out.record(DATA_END, struct.pack("<I", zlib.crc32(out.data)), paddable=padded_data_end)
    summary_start = len(out.data)

    def group(opcode: int, bodies: list[bytes]) -> tuple[int, int, int]:
        start = len(out.data)
        for body in bodies:
            out.record(opcode, body)
        return opcode, start, len(out.data) - start

    groups = [
        group(SCHEMA, [_schema_body(r) for r in variant.records if isinstance(r, Schema)]
              if "rsh" in features else []),
        group(CHANNEL, [_channel_body(r) for r in variant.records if isinstance(r, Channel)]
              if "rch" in features else []),
        group(STATISTICS, [
            struct.pack("<QHIIIIQQ", len(times), counts["schema"], counts["channel"],
                        counts["attachment"], counts["metadata"], 1 if chunk else 0,
                        min(times, default=0), max(times, default=0)) + _id_map(per_channel)
        ] if "st" in features else []),
        group(METADATA_INDEX, metadata_indexes),
        group(ATTACHMENT_INDEX, attachment_indexes),
        group(CHUNK_INDEX, chunk_indexes),
    ]
    has_summary = len(out.data) != summary_start
    summary_offset_start = 0
    if "sum" in features:
        summary_offset_start = len(out.data)
        for opcode, start, length in groups:
            if length:
                out.record(SUMMARY_OFFSET, struct.pack("<BQQ", opcode, start, length))

    footer = struct.pack("<BQQQ", FOOTER, 20, summary_start if has_summary else 0,
                         summary_offset_start)
    summary_crc = zlib.crc32(bytes(out.data[summary_start:]) + footer)
    out.data += footer + struct.pack("<I", summary_crc) + MAGIC
    return bytes(out.data)


def expected_messages(variant: Variant) -> dict[str, tuple[str | None, list[tuple[int, bytes]]]]:
    """Per topic, its schema name (None: schemaless) and the (log time, payload) of
    every message in file order: what the suite's .json lists for the variant."""
    schemas = {r.id: r.name for r in variant.records if isinstance(r, Schema)}
    channels = {r.id: r for r in variant.records if isinstance(r, Channel)}
    found: dict[str, tuple[str | None, list[tuple[int, bytes]]]] = {}
    for record in variant.records:
        if isinstance(record, Message):
            channel = channels[record.channel_id]
            _, messages = found.setdefault(channel.topic, (schemas.get(channel.schema_id), []))
            messages.append((record.log_time, record.data))
    return found


def footer_fields(data: bytes) -> tuple[int, int, int, int]:
    """(data_section_crc, summary_start, summary_offset_start, summary_crc) of a written
    file: the values a variant's .json gives for its DataEnd and Footer."""
    footer_at = len(data) - len(MAGIC) - 29
    summary_start, summary_offset_start, summary_crc = struct.unpack_from(
        "<QQI", data, footer_at + 9)
    data_end = summary_start or footer_at
    if data[data_end - 13] != DATA_END:     # a padded DataEnd (the suite before 2024)
        data_end -= len(PADDING)
    (data_crc,) = struct.unpack_from("<I", data, data_end - 4)
    return data_crc, summary_start, summary_offset_start, summary_crc


# What the suite's .json files state for a sample of variants: DataEnd's
# data_section_crc (None where the version read predates it, 0) and the
# Footer's summary_start, summary_offset_start and summary_crc. The versions
# read span the change of February 2024: the key's bool is the
# ``padded_data_end`` of its layout (where no ``pad`` feature or no summary
# follows DataEnd, both layouts are the same bytes).
SUITE_CRCS: dict[tuple[str, bool], tuple[int | None, int, int, int]] = {
    ("OneMetadata-mdx-pad-sum", False): (3118667413, 85, 127, 3808970324),
    ("OneMetadata-pad-st", False): (3118667413, 85, 0, 977562306),
    ("OneMetadata-mdx", False): (None, 79, 0, 1882959022),
    ("OneAttachment-pad", False): (1702036232, 0, 0, 1875167664),
    ("OneSchemalessMessage-ch-chx-sum", False): (1671129779, 157, 230, 1290591749),
    ("TenMessages", False): (406842951, 0, 0, 1875167664),
    ("TenMessages-ch-mx", False): (2749581515, 0, 0, 1875167664),
    ("TenMessages-ch-chx-mx-st-sum", False): (2749581515, 683, 831, 4262170905),
    ("OneAttachment-ax-pad-sum", True): (None, 125, 215, 3288356607),
    ("OneSchemalessMessage-pad-rch-st-sum", True): (1897196271, 117, 224, 3015044366),
    ("OneSchemalessMessage-ch-chx-mx-pad-rch-st-sum", True): (3715123221, 197, 390, 239768738),
    ("TenMessages-pad-rch-rsh-st-sum", True): (1473564290, 471, 626, 1987992992),
    ("TenMessages-ch-chx-pad-st-sum", True): (3408260942, 514, 658, 1597196059),
    ("TenMessages-ch-chx-mx-pad-rch-rsh-st-sum", True): (3282868494, 692, 933, 829723996),
}
