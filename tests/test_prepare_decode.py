"""The vectorised CDR decoder, value for value against mcap_ros2's own decoding."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2._dynamic import generate_dynamic
from mcap_ros2.decoder import DecoderFactory
from bag_fixtures import MSGDEFS, T0, write_mcap

from mocas_tools.decode import DecodeError, TopicPayloads, decode_topic
from mocas_tools.sources.mcap_source import read_mcap

F32MA = "std_msgs/msg/Float32MultiArray"


def reference(path):
    """topic -> list of decoded messages, by mcap_ros2's reader."""
    decoded = {}
    with open(path, "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, channel, _, message in reader.iter_decoded_messages(log_time_order=False):
            decoded.setdefault(channel.topic, []).append(message)
    return decoded


def test_float32_multi_array_with_layout_dims_matches_reference(tmp_path):
    rng = np.random.default_rng(3)
    times = T0 + np.arange(50) * 10_000_000
    # layout dims with labels of every length mod 4, so each alignment case occurs
    dims_cases = [(), (("x", 2, 6),), (("ab", 3, 3), ("rows_", 1, 1)), (("abc", 7, 7),)]
    topics = {}
    for index, dims in enumerate(dims_cases):
        values = rng.normal(size=(50, 6)).astype(np.float32) * 1e3
        topics[f"t{index}"] = (F32MA, times, values, dims)
    topics["scalar"] = ("std_msgs/msg/Float32", times, rng.normal(size=50).astype(np.float32))
    topics["empty"] = ("std_msgs/msg/Empty", times[:5], [None] * 5)
    path = write_mcap(tmp_path / "bag.mcap", topics, chunk_size=512)
    ours = read_mcap(path)
    expected = reference(path)
    for topic in [f"t{i}" for i in range(len(dims_cases))]:
        want = np.array([m.data for m in expected[topic]], dtype=np.float32)
        np.testing.assert_array_equal(decode_topic(ours[topic]), want)
    want = np.array([[m.data] for m in expected["scalar"]], dtype=np.float32)
    np.testing.assert_array_equal(decode_topic(ours["scalar"]), want)
    assert decode_topic(ours["empty"]).shape == (5, 0)
    np.testing.assert_array_equal(ours["scalar"].log_time_ns, times)


def _big_endian_multi_array(values, label=b"dim"):
    body = struct.pack(">I", 1) + struct.pack(">I", len(label) + 1) + label + b"\x00"
    body += b"\x00" * (-len(body) % 4)
    body += struct.pack(">II", len(values), 1) + struct.pack(">I", 0)
    body += struct.pack(">I", len(values)) + struct.pack(f">{len(values)}f", *values)
    return b"\x00\x00\x00\x00" + body


def test_big_endian_and_mixed_endianness_payloads():
    rng = np.random.default_rng(4)
    rows = rng.normal(size=(6, 3)).astype(np.float32)
    big = [_big_endian_multi_array(row, label=b"ab" * (i % 3)) for i, row in enumerate(rows)]
    decoder = generate_dynamic(F32MA, MSGDEFS[F32MA])[F32MA]
    for payload, row in zip(big, rows):  # the reference agrees on the hand-made bytes
        np.testing.assert_array_equal(np.float32(decoder(payload).data), row)
    little = [b"\x00\x01\x00\x00" + struct.pack("<III", 0, 0, 3) + row.astype("<f4").tobytes()
              for row in rows]
    mixed = [big[i] if i % 2 else little[i] for i in range(6)]
    payloads = TopicPayloads.from_payloads("t", F32MA, np.arange(6), mixed)
    np.testing.assert_array_equal(decode_topic(payloads), rows)
    scalar = [b"\x00\x00\x00\x00" + struct.pack(">f", v) for v in rows[:, 0]]
    np.testing.assert_array_equal(
        decode_topic(TopicPayloads.from_payloads("s", "std_msgs/msg/Float32", np.arange(6),
                                                 scalar))[:, 0], rows[:, 0])


def test_nan_and_inf_survive_decoding(tmp_path):
    values = np.array([[1, np.nan, np.inf], [-np.inf, 2, 3]], dtype=np.float32)
    path = write_mcap(tmp_path / "b.mcap", {"t": (F32MA, [T0, T0 + 1], values)})
    np.testing.assert_array_equal(decode_topic(read_mcap(path)["t"]), values)


def test_arrays_of_differing_length_are_an_error():
    payloads = [b"\x00\x01\x00\x00" + struct.pack("<III", 0, 0, n) + b"\x00" * 4 * n
                for n in (3, 3, 2)]
    with pytest.raises(DecodeError, match=r"differing length \(2 values x1, 3 values x2\)"):
        decode_topic(TopicPayloads.from_payloads("topic/x", F32MA, np.arange(3), payloads))


def test_truncated_payload_and_non_cdr_encapsulation_are_errors():
    short = [b"\x00\x01\x00\x00" + struct.pack("<III", 0, 0, 4) + b"\x00" * 8]
    with pytest.raises(DecodeError, match="too short for its float32 data"):
        decode_topic(TopicPayloads.from_payloads("topic/x", F32MA, [0], short))
    parameter_list = [b"\x00\x03\x00\x00" + b"\x00" * 4]
    with pytest.raises(DecodeError, match="encapsulation kind 3"):
        decode_topic(TopicPayloads.from_payloads("t", "std_msgs/msg/Float32", [0], parameter_list))


def test_other_types_fall_back_to_the_generic_decoder(tmp_path):
    msgdef = "float64 x\nint32 n\nfloat32[] more\nstring note\n"
    messages = [{"x": 0.5 * i, "n": i, "more": [1.0, 2.0 * i], "note": "hi" * i} for i in range(4)]
    path = write_mcap(tmp_path / "b.mcap",
                      {"custom": ("pkg/msg/Thing", T0 + np.arange(4), messages)},
                      msgdefs={"pkg/msg/Thing": msgdef})
    values = decode_topic(read_mcap(path)["custom"])
    expected = np.array([[0.5 * i, i, 1.0, 2.0 * i] for i in range(4)], dtype=np.float32)
    np.testing.assert_array_equal(values, expected)


def test_unknown_type_without_schema_is_an_error():
    payloads = TopicPayloads.from_payloads("t", "pkg/msg/Thing", [0], [b"\x00\x01\x00\x00abcd"])
    with pytest.raises(DecodeError, match="unknown message type pkg/msg/Thing"):
        decode_topic(payloads)
