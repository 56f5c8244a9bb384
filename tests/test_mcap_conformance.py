"""MCAP's conformance suite through this toolkit's MCAP reader and ROS2 bag source.

The suite's 416 files are rebuilt byte for byte by `tests/mcap_conformance.py`
(checked here against the CRCs its .json files state), in both layouts the
suite has had (DataEnd padded under ``pad`` before February 2024, not since).
Every file must give exactly the messages mcap's own streamed reader gives
and the suite's .json lists: topics, schema names, log times, payload bytes,
file order. The suite has no invalid files; its files cut short or with a
flipped byte must be refused, naming the byte.
"""

from __future__ import annotations

import io
import re
import struct
import zlib
from collections import Counter, defaultdict

import pytest
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from mcap_conformance import (
    FEATURES,
    SUITE_CRCS,
    Variant,
    expected_messages,
    footer_fields,
    variants,
    write_variant,
)
from mocas_tools.errors import InputError
from mocas_tools.sources import ReadOptions, describe_recording, read_recording
from mocas_tools.sources.mcap_source import NO_SCHEMA, read_mcap, read_mcap_data

VARIANTS = list(variants())
LAYOUTS = pytest.mark.parametrize("padded_data_end", [False, True],
                                  ids=["since 2024", "before 2024"])


def _ours(data: bytes, where: str) -> dict[str, tuple[str | None, list[tuple[int, bytes]]]]:
    read = read_mcap_data(data, where)
    assert read.damage is None, f"{where}: {read.damage}"
    return {topic: (None if payloads.type_name == NO_SCHEMA else payloads.type_name,
                    [(int(payloads.log_time_ns[i]), payloads.payload(i))
                     for i in range(len(payloads))])
            for topic, payloads in read.topics.items()}


def _mcap_streamed(data: bytes) -> dict[str, tuple[str | None, list[tuple[int, bytes]]]]:
    """What mcap's StreamReader (CRCs checked) reads, as `expected_messages` gives it."""
    schemas, channels, found = {}, {}, {}
    for record in StreamReader(io.BytesIO(data), validate_crcs=True).records:
        if isinstance(record, Schema):
            schemas[record.id] = record.name
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message):
            channel = channels[record.channel_id]
            _, messages = found.setdefault(channel.topic, (schemas.get(channel.schema_id), []))
            messages.append((record.log_time, record.data))
    return found


def _refusal(read, *args, **kwargs) -> str:
    """The InputError ``read`` raises (pytest.raises is too slow for a loop of 2,500)."""
    try:
        read(*args, **kwargs)
    except InputError as err:
        return str(err)
    raise AssertionError(f"{args[0]} was not refused")


def _indexed_reader_reads(variant: Variant) -> bool:
    """The variants the suite runs mcap's Python indexed reader on: it needs the
    chunk, message indexes and the summary's channels and schemas."""
    return variant.has_messages and {"ch", "chx", "mx", "rch", "rsh"} <= variant.features


def test_the_suite_has_its_416_variants():
    names = [variant.name for variant in VARIANTS]
    assert len(names) == len(set(names)) == 416
    assert Counter(variant.base for variant in VARIANTS) == {
        "NoData": 6, "OneSchemalessMessage": 74, "OneMessage": 154, "OneAttachment": 14,
        "OneMetadata": 14, "TenMessages": 154}
    assert set().union(*(variant.features for variant in VARIANTS)) == set(FEATURES)


@pytest.mark.parametrize("name, padded_data_end", sorted(SUITE_CRCS))
def test_rebuilt_files_are_the_suites_bytes(name, padded_data_end):
    variant = next(v for v in VARIANTS if v.name == name)
    data_crc, *footer = footer_fields(write_variant(variant, padded_data_end))
    expected_crc, *expected_footer = SUITE_CRCS[name, padded_data_end]
    assert footer == expected_footer
    if expected_crc is not None:
        assert data_crc == expected_crc


@LAYOUTS
def test_every_variant_reads_exactly_as_mcaps_reader(padded_data_end):
    failures = []
    for variant in VARIANTS:
        data = write_variant(variant, padded_data_end)
        expected = expected_messages(variant)
        assert _mcap_streamed(data) == expected, variant.name   # the generator itself
        if _ours(data, variant.name) != expected:
            failures.append(variant.name)
    assert failures == []


@LAYOUTS
def test_mcaps_indexed_reader_agrees_where_the_suite_runs_it(padded_data_end):
    checked = 0
    for variant in filter(_indexed_reader_reads, VARIANTS):
        data = write_variant(variant, padded_data_end)
        found = defaultdict(list)
        for schema, channel, message in make_reader(io.BytesIO(data)).iter_messages(
                log_time_order=False):
            found[channel.topic].append((message.log_time, message.data))
        ours = _ours(data, variant.name)
        assert {topic: messages for topic, (_, messages) in ours.items()} == found
        checked += 1
    assert checked == 8 + 8   # OneMessage and TenMessages, with or without st, sum, pad


@pytest.mark.slow
def test_bag_source_reads_every_variant_in_cdr(tmp_path):
    """The ROS2 bag source gives the same messages once the channels are CDR, and
    refuses the suite's own encodings ("a", "text") naming topic and encoding."""
    for variant in VARIANTS:
        path = tmp_path / f"{variant.name}.mcap"
        path.write_bytes(write_variant(variant))
        if variant.has_messages:
            assert re.search(r"topic example has message encoding '(a|text)', only ROS2 'cdr' "
                             "is read", _refusal(read_recording, path))
        else:
            assert read_recording(path).topics == {}
        path.write_bytes(write_variant(variant.with_message_encoding("cdr")))
        recording = read_recording(path)
        got = {topic: (None if p.type_name == NO_SCHEMA else p.type_name,
                       [(int(p.log_time_ns[i]), p.payload(i)) for i in range(len(p))])
               for topic, p in recording.topics.items()}
        assert got == expected_messages(variant), variant.name
        wanted = read_recording(path, ["/example"]).topics   # the spec's name, with its "/"
        assert {t: len(p) for t, p in wanted.items()} == {t: len(p) for t, p in
                                                          recording.topics.items()}
        assert read_recording(path, ["other"]).topics == {}
        assert recording.available == (["example"] if variant.has_messages else [])


def test_inspect_describes_every_variant(tmp_path):
    """`awac inspect`'s description, from the summary where it names every counted
    channel and schema, else by reading: topics, types, counts and time spans."""
    for variant in VARIANTS:
        path = tmp_path / f"{variant.name}.mcap"
        path.write_bytes(write_variant(variant))
        topics = {topic.name: (topic.type_name, topic.count, topic.start_ns, topic.end_ns)
                  for topic in describe_recording(path).topics}
        expected = {topic: (schema, len(messages), min(t for t, _ in messages),
                            max(t for t, _ in messages))
                    for topic, (schema, messages) in expected_messages(variant).items()}
        assert topics == expected, variant.name


def _damaged(data: bytes) -> dict[str, bytes]:
    """The variant cut short or with one byte flipped, each where a reader must notice."""
    footer_at = len(data) - 8 - 29
    _, summary_start, _, _ = footer_fields(data)
    data_end = summary_start or footer_at        # DataEnd's last byte + 1 (unpadded layout)
    last = data_end - 14                         # the data section's last byte
    cases = {
        "interrupted before DataEnd": data[:data_end - 13],
        "no footer": data[:footer_at],
        "no closing magic": data[:-1] + b"x",
        "data section byte flipped": data[:last] + bytes([data[last] ^ 0xFF]) + data[last + 1:],
        "unknown opcode": data[:data_end - 13] + b"\x50" + data[data_end - 12:],
    }
    if summary_start:
        cases["summary byte flipped"] = (data[:footer_at - 1]
                                         + bytes([data[footer_at - 1] ^ 0x01]) + data[footer_at:])
    return cases


@pytest.mark.slow
def test_damaged_variants_are_refused_naming_the_byte(tmp_path):
    """Every variant, every damage: found at a byte (in memory: files on this
    disk cost a millisecond each); one variant per damage also on disk, refused
    with the one-line InputError that names the file."""
    seen = Counter()
    for variant in VARIANTS:
        for case, data in _damaged(write_variant(variant)).items():
            damage = read_mcap_data(data, variant.name).damage
            assert damage is not None and 0 <= damage.offset <= len(data), (variant.name, case)
            seen[case] += 1
    assert seen["summary byte flipped"] == sum(1 for v in VARIANTS
                                               if footer_fields(write_variant(v))[1])
    assert len(seen) == 6
    largest = next(v for v in VARIANTS if v.name == "TenMessages-ch-chx-mx-pad-rch-rsh-st-sum")
    for case, data in _damaged(write_variant(largest)).items():
        path = tmp_path / "x.mcap"
        path.write_bytes(data)
        assert re.match(r".*x\.mcap: corrupt or truncated at byte \d+ \(.+\)$",
                        _refusal(read_mcap, path)), case


@pytest.mark.slow
def test_interrupted_variants_recover_every_message(tmp_path):
    """Cut before DataEnd (a recording stopped before its summary): refused by
    default, and with --recover every message, since every record before the cut
    is complete."""
    for variant in VARIANTS:
        cdr = variant.with_message_encoding("cdr")
        data = write_variant(cdr)
        data_end = footer_fields(data)[1] or len(data) - 8 - 29
        path = tmp_path / f"{variant.name}.mcap"
        path.write_bytes(data[:data_end - 13])
        if not variant.has_messages:
            assert "nothing before it is recoverable" in _refusal(
                read_recording, path, options=ReadOptions(recover=True))
            continue
        assert "before it are recoverable: --recover reads them" in _refusal(read_recording, path)
        recording = read_recording(path, options=ReadOptions(recover=True))
        expected = expected_messages(variant)
        assert {t: [(int(p.log_time_ns[i]), p.payload(i)) for i in range(len(p))]
                for t, p in recording.topics.items()} == {
            t: messages for t, (_, messages) in expected.items()}, variant.name
        assert recording.recovery.messages == sum(len(m) for _, m in expected.values())


def _with_index_entries(data: bytes, edit) -> bytes:
    """The file with its one MessageIndex's (log time, offset) entries replaced by
    ``edit(channel_id, entries) -> (channel_id, entries)``, and DataEnd's CRC redone
    so that only the index is wrong."""
    position = 8
    while data[position] != 7:                      # the MessageIndex after the chunk
        position += 9 + struct.unpack_from("<Q", data, position + 1)[0]
    length = struct.unpack_from("<Q", data, position + 1)[0]
    channel_id, size = struct.unpack_from("<HI", data, position + 9)
    entries = [struct.unpack_from("<QQ", data, position + 15 + 16 * i) for i in range(size // 16)]
    channel_id, entries = edit(channel_id, entries)
    body = struct.pack("<HI", channel_id, 16 * len(entries)) + b"".join(
        struct.pack("<QQ", *entry) for entry in entries)
    patched = data[:position] + struct.pack("<BQ", 7, len(body)) + body + data[
        position + 9 + length:]
    data_end = len(patched) - 8 - 29 - 13            # no summary: DataEnd before the Footer
    assert patched[data_end] == 15
    return (patched[:data_end + 9] + struct.pack("<I", zlib.crc32(patched[:data_end]))
            + patched[data_end + 13:])


@pytest.mark.parametrize("edit", [
    lambda channel, entries: (channel + 1, entries),                          # other channel
    lambda channel, entries: (channel, [(t, o + 1) for t, o in entries]),     # mid-record
    lambda channel, entries: (channel, entries + entries[-1:]),               # listed twice
    lambda channel, entries: (channel, entries[:-1] + [(0, 10**6)]),          # past the chunk
    lambda channel, entries: (channel, entries[1:-1]),                        # incomplete
], ids=["other channel", "mid-record", "listed twice", "past the chunk", "incomplete"])
def test_a_message_index_that_does_not_fit_its_chunk_is_not_trusted(edit):
    variant = next(v for v in VARIANTS if v.name == "TenMessages-ch-mx")
    data = _with_index_entries(write_variant(variant), edit)
    assert _mcap_streamed(data) == expected_messages(variant)   # only the index changed
    assert _ours(data, variant.name) == expected_messages(variant)
