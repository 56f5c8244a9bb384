"""Hostile and broken inputs for the readers added after issue 23's hardening (XDF,
EDF/BDF, BIDS physio, OpenBCI, the public datasets) and for schema-decoded CDR
messages. As in test_hostile.py: every input is made at test time by the
generator code here, and each case ends in one InputError line or correct data;
a bomb runs in a child process whose peak RSS is measured.
"""

from __future__ import annotations

import gzip
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from fixtures import PEAK_RSS_BYTES, READ_AND_REPORT, run_child

from formats_fixtures import (chunk, edf_signals, varlen, write_bids_physio, write_edf,
                              write_edf_discontinuous, write_openbci_txt)
from mocas_tools.decode import TopicPayloads, decode_topic
from mocas_tools.errors import InputError
from mocas_tools.ros2_definitions import definition_text
from mocas_tools.sources import read_recording

# ---------------------------------------------------------------- CDR lengths

COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
POINT_CLOUD = "sensor_msgs/msg/PointCloud2"
VECTOR3 = "geometry_msgs/msg/Vector3"


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _header(store, frame: str = "cam"):
    return store.types["std_msgs/msg/Header"](
        stamp=store.types["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id=frame)


def compressed_image(data: bytes = b"xyz", frame: str = "cam") -> bytes:
    """A sensor_msgs/CompressedImage serialised by rosbags (an independent writer)."""
    store = _typestore()
    message = store.types[COMPRESSED_IMAGE](header=_header(store, frame), format="jpeg",
                                            data=np.frombuffer(data, np.uint8))
    return bytes(store.serialize_cdr(message, COMPRESSED_IMAGE))


def point_cloud() -> bytes:
    """A PointCloud2 of one PointField and no points, serialised by rosbags."""
    store = _typestore()
    field = store.types["sensor_msgs/msg/PointField"](name="x", offset=0, datatype=7, count=1)
    message = store.types[POINT_CLOUD](
        header=_header(store), height=1, width=0, fields=[field], is_bigendian=False,
        point_step=4, row_step=0, data=np.zeros(0, np.uint8), is_dense=True)
    return bytes(store.serialize_cdr(message, POINT_CLOUD))


def vector3() -> bytes:
    store = _typestore()
    return bytes(store.serialize_cdr(store.types[VECTOR3](x=1.0, y=2.0, z=3.0), VECTOR3))


def with_u32(payload: bytes, offset: int, value: int, keep: int | None = None) -> bytes:
    """``payload`` with the uint32 at ``offset`` set to ``value``, cut to ``keep`` bytes."""
    data = bytearray(payload)
    struct.pack_into("<I", data, offset, value)
    return bytes(data[:keep])


def topic(type_name: str, *payloads: bytes) -> TopicPayloads:
    return TopicPayloads.from_payloads("/camera", type_name, range(len(payloads)),
                                       list(payloads), definition_text(type_name, "humble"),
                                       "ros2msg")


IMAGE = compressed_image()
# CompressedImage: header (stamp 8, frame_id 4 + 4), format (4 + 5, padded to 4), then
# data's uint32 count at byte 32 of the body (36 of the payload) and its bytes.
IMAGE_DATA_COUNT = len(IMAGE) - 3 - 4
# PointCloud2: header (16), height, width, then fields' uint32 count.
CLOUD_FIELDS_COUNT = 4 + 16 + 8

TRUNCATED_CDR = {
    # name: (type, payload, what the refusal says)
    "uint8[] claiming 2^31 bytes, holding 1": (
        COMPRESSED_IMAGE, with_u32(IMAGE, IMAGE_DATA_COUNT, 2**31, keep=len(IMAGE) - 2),
        "field 'data' needs 2147483648 bytes"),
    "string longer than the payload": (
        COMPRESSED_IMAGE, with_u32(IMAGE, 12, 10**6), "field 'header.frame_id' needs 1000000"),
    "string length cut off": (COMPRESSED_IMAGE, IMAGE[:14], "field 'header.frame_id' needs 4"),
    "2^32-1 nested messages in a few bytes": (
        POINT_CLOUD, with_u32(point_cloud(), CLOUD_FIELDS_COUNT, 2**32 - 1),
        "field 'fields' declares 4294967295 messages"),
    "fixed-size message one byte short": (VECTOR3, vector3()[:-1], "27 bytes, every"),
}


@pytest.mark.parametrize("case", list(TRUNCATED_CDR))
def test_a_truncated_schema_decoded_message_is_refused_naming_topic_and_index(case):
    type_name, payload, message = TRUNCATED_CDR[case]
    good = {COMPRESSED_IMAGE: IMAGE, POINT_CLOUD: point_cloud(), VECTOR3: vector3()}[type_name]
    with pytest.raises(InputError, match="truncated") as caught:
        decode_topic(topic(type_name, good, payload))
    text = str(caught.value)
    assert "\n" not in text
    assert text.startswith("topic /camera: message 1 ")
    assert message in text, text


def test_a_fixed_size_type_is_checked_on_every_message_not_only_the_first():
    with pytest.raises(InputError, match="message 2 .*7 bytes, every"):
        decode_topic(topic(VECTOR3, vector3(), vector3(), vector3()[:7]))


@pytest.mark.parametrize("data, frame", [(b"", ""), (b"\x00\xff" * 50, "a" * 13)])
def test_whole_messages_decode_as_rosbags_wrote_them(data, frame):
    values = decode_topic(topic(COMPRESSED_IMAGE, compressed_image(data, frame)))
    assert values.tolist() == [[1.0, 2.0, *map(float, data)]]


def test_a_truncated_message_in_an_mcap_is_refused_by_its_index(tmp_path):
    """Through the MCAP reader (payloads inside a chunk's buffer), written by mcap's
    own writer."""
    from mcap.writer import Writer

    path = tmp_path / "camera.mcap"
    with open(path, "wb") as handle:
        writer = Writer(handle)
        writer.start("ros2", "test")
        schema = writer.register_schema(
            COMPRESSED_IMAGE, "ros2msg", definition_text(COMPRESSED_IMAGE, "humble").encode())
        channel = writer.register_channel("/camera/image", "cdr", schema)
        truncated = TRUNCATED_CDR["uint8[] claiming 2^31 bytes, holding 1"][1]
        for index, payload in enumerate([IMAGE, IMAGE, truncated]):
            writer.add_message(channel, 10**18 + index * 10**8, payload, 10**18 + index * 10**8)
        writer.finish()
    with pytest.raises(InputError, match=r"^topic /camera/image: message 2 .*'data' needs"):
        decode_topic(read_recording(path).topics["/camera/image"])


# ---------------------------------------------------------------- XDF

def xdf_header(channels: int | str = 2, channel_format: str = "float32") -> bytes:
    """XDF magic, a FileHeader and one StreamHeader (stream id 1)."""
    info = (f'<?xml version="1.0"?><info><name>S</name><type>EEG</type>'
            f"<channel_count>{channels}</channel_count><nominal_srate>10</nominal_srate>"
            f"<channel_format>{channel_format}</channel_format></info>").encode()
    return (b"XDF:" + chunk(1, b'<?xml version="1.0"?><info><version>1.0</version></info>')
            + chunk(2, struct.pack("<I", 1) + info))


def samples_chunk(count: int, body: bytes) -> bytes:
    return chunk(3, struct.pack("<I", 1) + varlen(count) + body)


def float_samples(rows: int, channels: int = 2) -> bytes:
    return b"".join(b"\x08" + struct.pack("<d", row / 10) + bytes(4 * channels)
                    for row in range(rows))


def write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def xdf_gzip_bomb(path: Path, size: int) -> Path:
    """A .xdf.gz whose one Samples chunk decompresses to ``size`` bytes of zeros."""
    rows = size // 9
    with gzip.open(path, "wb", compresslevel=9) as handle:
        handle.write(xdf_header(channels=0) + b"\x08" + struct.pack("<Q", 2 + 4 + 9 + 9 * rows)
                     + struct.pack("<HI", 3, 1) + b"\x08" + struct.pack("<Q", rows))
        block = b"\x08" + bytes(8)
        for _ in range(rows // 2**16):
            handle.write(block * 2**16)
    return path


HOSTILE_XDF = {
    # name: (generator(tmp) -> path, what the refusal says)
    "chunk length 2^60": (
        lambda tmp: write(tmp / "a.xdf", xdf_header() + b"\x08" + struct.pack("<Q", 2**60)
                          + b"\x03\x00"),
        "declares 1152921504606846976 bytes, "),
    "a chunk of 1000 bytes where 8 remain": (
        lambda tmp: write(tmp / "a.xdf", xdf_header() + b"\x04" + struct.pack("<I", 1000)
                          + struct.pack("<HI", 3, 1) + b"\x01\x02"),
        "chunk 2 at byte 241 declares 1000 bytes, 8 remain in the file"),
    "a samples chunk cut 5 bytes short": (
        lambda tmp: write(tmp / "a.xdf", xdf_header() + samples_chunk(3, float_samples(3))[:-5]),
        "declares 59 bytes, 54 remain in the file"),
    "2^40 float samples in one chunk": (
        lambda tmp: write(tmp / "a.xdf", xdf_header() + samples_chunk(2**40, float_samples(1))),
        "1099511627776 samples of 2 float32 channel(s) cannot fit"),
    "10^9 string samples in one chunk": (
        lambda tmp: write(tmp / "a.xdf", xdf_header(1, "string")
                          + samples_chunk(10**9, b"\x00" + varlen(1) + b"x")),
        "1000000000 samples of 1 string channel(s) cannot fit"),
    "a string sample declaring 2^40 bytes": (
        lambda tmp: write(tmp / "a.xdf", xdf_header(1, "string")
                          + samples_chunk(1, b"\x00\x08" + struct.pack("<Q", 2**40) + b"x")),
        "declares 1099511627776 bytes, over the limit"),
    "channel_count 10^12 in a chunk of no samples": (
        lambda tmp: write(tmp / "a.xdf", xdf_header(10**12) + samples_chunk(0, b"")),
        "one sample declares 4000000000000 bytes, over the limit"),
    "a variable-length integer of 3 bytes": (
        lambda tmp: write(tmp / "a.xdf", xdf_header() + b"\x03\x01\x02\x03"),
        "a variable-length integer of 3 bytes"),
    "gzip bomb of 300 MB": (lambda tmp: xdf_gzip_bomb(tmp / "a.xdf.gz", 300 * 2**20),
                            "the decompressed file exceeds the limit"),
    "a time stamp of inf": (
        lambda tmp: write(tmp / "a.xdf", xdf_header(1, "double64") + samples_chunk(
            1, b"\x08" + struct.pack("<dd", float("inf"), 1.0))),
        # pyxdf's dejittering (its default, the reader's) makes the line through it NaN.
        "stream 'S': time stamp nan (index 0) is not a finite number of seconds"),
    "a double64 value past float32": (
        lambda tmp: write(tmp / "a.xdf", xdf_header(1, "double64") + samples_chunk(
            1, b"\x08" + struct.pack("<dd", 1.0, 1e300))),
        "stream 'S': values: value 1e+300 at index 0, 0 is outside float32's range"),
}


# Each case is a fresh interpreter, seconds apiece: one stays in make test-fast.
FAST_XDF = ("a string sample declaring 2^40 bytes",)


@pytest.mark.parametrize("case", [
    case if case in FAST_XDF else pytest.param(case, marks=pytest.mark.slow)
    for case in HOSTILE_XDF])
def test_a_hostile_xdf_is_one_input_error_within_the_memory_bound(tmp_path, case):
    make, message = HOSTILE_XDF[case]
    path = make(tmp_path)
    assert path.stat().st_size < 2**20
    line, peak = run_child(READ_AND_REPORT.format(path=str(path), reader="read"), timeout=120)
    assert line.startswith("InputError:"), line
    assert message in line and str(path) in line, line
    assert peak < PEAK_RSS_BYTES, f"peak RSS {peak / 2**20:.0f} MiB"


def test_a_cut_samples_chunk_is_read_up_to_it_with_recover(tmp_path):
    from mocas_tools.sources import ReadOptions

    whole = xdf_header() + samples_chunk(3, float_samples(3))
    path = write(tmp_path / "a.xdf", whole + samples_chunk(3, float_samples(3))[:-5])
    with pytest.raises(InputError, match="remain in the file.*--recover"):
        read_recording(path)
    recording = read_recording(path, options=ReadOptions(recover=True))
    assert recording.topics["S"].values.shape == (3, 2)
    assert any("are not read" in note for note in recording.notes)


# ---------------------------------------------------------------- EDF / BDF

# Per-signal header fields of EDF, in order, and their widths (the header's first
# 256 bytes are the file's own fields).
EDF_SIGNAL_FIELDS = {"label": 16, "transducer": 80, "dimension": 8, "physical_min": 8,
                     "physical_max": 8, "digital_min": 8, "digital_max": 8,
                     "prefilter": 80, "samples_per_record": 8, "reserved": 32}
EDF_FILE_FIELDS = {"records": (236, 8), "record_duration": (244, 8), "signals": (252, 4),
                   "header_bytes": (184, 8)}


def _set_edf_fields(data: bytearray, signal_fields: dict[str, str],
                    file_fields: dict[str, str]) -> None:
    """An EDF's header fields (of signal 0) set as given, in place."""
    signals = int(data[252:256])
    for name, text in signal_fields.items():
        offset = 256
        for field, width in EDF_SIGNAL_FIELDS.items():
            if field == name:
                data[offset:offset + width] = text.encode().ljust(width)
            offset += width * signals
    for name, text in file_fields.items():
        offset, width = EDF_FILE_FIELDS[name]
        data[offset:offset + width] = text.encode().ljust(width)


def edf_with(tmp: Path, signal_fields: dict[str, str] = {}, file_fields: dict[str, str] = {},
             keep: float = 1.0) -> Path:
    """A pyedflib-written EDF whose header fields (of signal 0) are set as given."""
    good = write_edf(tmp / "good.edf", edf_signals(seconds=4), kind="edf")
    data = bytearray(good.read_bytes())
    _set_edf_fields(data, signal_fields, file_fields)
    return write(tmp / "hostile.edf", bytes(data[:int(len(data) * keep)]))


HOSTILE_EDF = {
    "10^8 records in a 5 kB file": (dict(file_fields={"records": "99999999"}), "Filesize"),
    "10^8 samples per record": (dict(signal_fields={"samples_per_record": "99999999"}),
                                "Sample in Datarecord"),
    "10^4 signals": (dict(file_fields={"signals": "9999"}), "number of signals"),
    "cut in half": (dict(keep=0.5), "Filesize"),
    "physical min equal to max": (
        dict(signal_fields={"physical_min": "5", "physical_max": "5"}), "Physical Maximum"),
    "physical max inf": (dict(signal_fields={"physical_max": "inf"}), "Physical Maximum"),
    "physical max nan": (dict(signal_fields={"physical_max": "nan"}), "Physical Maximum"),
    "physical max 1e300": (dict(signal_fields={"physical_max": "1e300"}),
                           "outside float32's range"),
    "record duration 0": (dict(file_fields={"record_duration": "0"}),
                          "sample rate inf is not a number of Hz"),
    "record duration nan": (dict(file_fields={"record_duration": "nan"}), "Duration"),
    "a record count of -5": (dict(file_fields={"records": "-5"}), "Number of Datarecords"),
    "cut inside the signal headers": (dict(keep=0.02), "a read error occurred"),
    "cut after the headers": (dict(keep=0.2), "Filesize"),
    "a header size that is not the header's": (dict(file_fields={"header_bytes": "99999"}),
                                               "Bytes Header"),
    "-3 signals": (dict(file_fields={"signals": "-3"}), "number of signals"),
}


@pytest.mark.parametrize("method", ["readSignal", "readAnnotations"])
def test_an_edflib_error_reading_data_is_one_line_naming_the_file(tmp_path, monkeypatch,
                                                                  method):
    import pyedflib

    path = write_edf(tmp_path / "a.edf", edf_signals(seconds=2), "edf+", [(0.5, 1.0, "x")])

    def failing(*args, **kwargs):
        raise OSError("read error: the file shrank\nwhile read")

    monkeypatch.setattr(pyedflib.EdfReader, method, failing)
    with pytest.raises(InputError, match=r"^\S+a\.edf: cannot read .*\(read error: the file "
                                         r"shrank while read\)$"):
        read_recording(path)


def test_edflibs_printed_findings_stay_out_of_stdout(tmp_path, capfd):
    # EDFlib printf()s "filesize ... != ..." before refusing a file cut after its headers.
    path = edf_with(tmp_path, keep=0.2)
    capfd.readouterr()
    with pytest.raises(InputError, match="Filesize"):
        read_recording(path)
    assert capfd.readouterr().out == ""


def test_a_physical_range_at_float32s_edge_reads_finite(tmp_path):
    path = edf_with(tmp_path, signal_fields={"physical_min": "-3e38", "physical_max": "3e38"})
    values = next(iter(read_recording(path).topics.values())).values
    assert np.isfinite(values).all() and np.abs(values).max() > 1e37



def edfd_with(tmp: Path, replace: tuple[bytes, bytes] = (b"", b""), onsets=(0.0, 4.0, 11.5),
              signal_fields: dict[str, str] = {}, file_fields: dict[str, str] = {},
              keep: int = 0) -> Path:
    """An EDF+D (the spec writer's, three records) with ``replace`` done once in its bytes
    (the new bytes as long as the old), header fields (of signal 0) set, ``keep`` bytes
    cut off its end."""
    signals = edf_signals(seconds=4 * len(onsets))[:2]
    data = bytearray(write_edf_discontinuous(tmp / "good.edf", signals, list(onsets),
                                             annotations=[(1.0, 2.0, "task")]).path.read_bytes())
    old, new = replace
    if old:
        assert len(new) <= len(old)
        at = data.index(old)
        data[at:at + len(old)] = new.ljust(len(old), b"\x00")
    _set_edf_fields(data, signal_fields, file_fields)
    return write(tmp / "hostile.edf", bytes(data[:len(data) - keep]))


PAD = b"\x00" * 30
HOSTILE_EDFD = {
    "a truncated record": (dict(keep=100), "the file has"),
    "an onset going back": (dict(onsets=(0.0, 4.0, 2.0)),
                            "data record 2 starts at 2 s, before data record 1 ends (8 s)"),
    "overlapping records": (dict(onsets=(0.0, 3.0, 9.0)), "before data record 0 ends"),
    "a TAL without onset": (dict(replace=(b"+4\x14\x14\x00", b"4\x14\x14\x00")),
                            "has no onset"),
    "a TAL without its end": (dict(replace=(b"+4\x14\x14\x00", b"+4\x14\x00")),
                              "is not onset"),
    "a first TAL that keeps no time": (dict(replace=(b"+4\x14\x14\x00\x00",
                                                     b"+4\x14x\x14\x00")),
                                       "no time-keeping TAL"),
    "an onset of 10^25 s": (dict(replace=(b"+4\x14\x14\x00" + PAD,
                                          b"+" + b"9" * 25 + b"\x14\x14\x00")),
                            "is not a finite number of seconds"),
    "a samples-per-record mismatch": (dict(signal_fields={"samples_per_record": "1000"}),
                                      "the file has"),
    "10^8 samples per record": (dict(signal_fields={"samples_per_record": "99999999"}),
                                "the file has"),
    "10^8 records": (dict(file_fields={"records": "99999999"}), "the file has"),
    "no records": (dict(file_fields={"records": "0"}), "number of data records 0"),
    "a record count that is no number": (dict(file_fields={"records": "many"}),
                                         "number of data records 'many' is not a number"),
    "record duration 0": (dict(file_fields={"record_duration": "0"}),
                          "data record duration 0"),
    "record duration nan": (dict(file_fields={"record_duration": "nan"}), "is not finite"),
    "10^4 signals": (dict(file_fields={"signals": "9999"}), "9999 signals do not fit"),
    "a header size that is not the header's": (dict(file_fields={"header_bytes": "99999"}),
                                               "header size 99999"),
    "physical min equal to max": (
        dict(signal_fields={"physical_min": "5", "physical_max": "5"}), "physical minimum"),
    "physical max inf": (dict(signal_fields={"physical_max": "inf"}), "is not finite"),
    "digital min above max": (dict(signal_fields={"digital_min": "40000"}), "digital range"),
    "physical max 1e300": (dict(signal_fields={"physical_max": "1e300"}),
                           "outside float32's range"),
    "no annotation signal": (dict(replace=(b"EDF Annotations", b"EDF Annotation_")),
                             "no EDF Annotations signal"),
    "a start date that is no date": (dict(replace=(b"14.05.24", b"32.13.24")),
                                     "is not dd.mm.yy hh.mm.ss"),
}


# ---------------------------------------------------------------- BIDS physio

def _bids(tmp: Path, sidecar: dict | None = None, sidecar_text: str | None = None,
          events: str | None = None, physio_bomb: int = 0) -> Path:
    run_ = write_bids_physio(tmp / "ds", seconds=2)
    json_path = run_.physio.with_name(run_.physio.name.replace(".tsv.gz", ".json"))
    if sidecar is not None:
        base = {"SamplingFrequency": 100, "StartTime": 0, "Columns": run_.columns}
        json_path.write_text(json.dumps({**base, **sidecar}))
    if sidecar_text is not None:
        json_path.write_text(sidecar_text)
    if events is not None:
        (run_.physio.parent / "sub-01_task-nback_run-1_events.tsv").write_text(
            "onset\tduration\ttrial_type\n" + events)
    if physio_bomb:
        with gzip.open(run_.physio, "wb", compresslevel=9) as handle:
            row = b"0\t0\t0\n" * 2**16
            for _ in range(physio_bomb // len(row)):
                handle.write(row)
    return run_.physio


def _sidecar_of_size(tmp: Path, size: int) -> str:
    return json.dumps({"SamplingFrequency": 100, "StartTime": 0,
                       "Columns": ["cardiac", "respiratory", "trigger"], "pad": "x" * size})


def _folder_named_scans(physio: Path) -> Path:
    (physio.parent.parent / "sub-00_scans.tsv").mkdir()   # listed before the real one
    return physio


HOSTILE_BIDS = {
    # name: (generator(tmp) -> physio path, what the refusal says)
    "SamplingFrequency 0": (lambda tmp: _bids(tmp, {"SamplingFrequency": 0}),
                            "SamplingFrequency must be a positive number"),
    "SamplingFrequency -5": (lambda tmp: _bids(tmp, {"SamplingFrequency": -5}),
                             "SamplingFrequency must be a positive number"),
    "SamplingFrequency NaN": (lambda tmp: _bids(tmp, sidecar_text=(
        '{"SamplingFrequency": NaN, "StartTime": 0, "Columns": ["a", "b", "c"]}')),
        "SamplingFrequency must be a positive number"),
    "SamplingFrequency Infinity": (lambda tmp: _bids(tmp, sidecar_text=(
        '{"SamplingFrequency": Infinity, "StartTime": 0, "Columns": ["a", "b", "c"]}')),
        "SamplingFrequency inf is not a number of Hz"),
    "SamplingFrequency 1e300": (lambda tmp: _bids(tmp, {"SamplingFrequency": 1e300}),
                                "SamplingFrequency 1e+300 is not a number of Hz"),
    "SamplingFrequency 1e-300": (lambda tmp: _bids(tmp, {"SamplingFrequency": 1e-300}),
                                 "SamplingFrequency 1e-300 is not a number of Hz"),
    "StartTime 1e300": (lambda tmp: _bids(tmp, {"StartTime": 1e300}),
                        "StartTime 1e+300 is not a finite number of seconds"),
    "StartTime NaN": (lambda tmp: _bids(tmp, sidecar_text=(
        '{"SamplingFrequency": 100, "StartTime": NaN, "Columns": ["a", "b", "c"]}')),
        "StartTime nan is not a finite number of seconds"),
    "StartTime an integer of 400 digits": (lambda tmp: _bids(tmp, {"StartTime": 10**400}),
                                           "StartTime <an integer of"),
    "Columns of 100000 names, one twice": (lambda tmp: _bids(tmp, {"Columns": [
        *(f"c{i}" for i in range(100_000)), "c7"]}), "Columns names a column twice ('c7')"),
    "a folder named like a scans.tsv": (lambda tmp: _folder_named_scans(_bids(tmp)),
                                        "sub-00_scans.tsv: unreadable TSV"),
    "sidecar nested 100000 deep": (lambda tmp: _bids(tmp, sidecar_text="[" * 100_000),
                                   "nested too deeply"),
    "sidecar of 20 MB": (lambda tmp: _bids(tmp, sidecar_text=_sidecar_of_size(tmp, 20 * 2**20)),
                         "the JSON sidecar exceeds the limit of 16 MiB"),
    "events onset inf": (lambda tmp: _bids(tmp, events="inf\t1\teasy\n"),
                         "onset inf (index 0) is not a finite number of seconds"),
    "events duration 1e300": (lambda tmp: _bids(tmp, events="1\t1e300\teasy\n"),
                              "duration 1e+300 (index 0) is not a finite number"),
    "a value past float32": (lambda tmp: write_gzip(_bids(tmp), b"1e39\t0\t0\n"),
                             "value 1e+39 at index 0, 0 is outside float32's range"),
}


def write_gzip(path: Path, data: bytes) -> Path:
    with gzip.open(path, "wb") as handle:
        handle.write(data)
    return path


@pytest.mark.slow
def test_a_bids_physio_gzip_bomb_is_refused_within_the_memory_bound(tmp_path):
    path = _bids(tmp_path, physio_bomb=300 * 2**20)
    assert path.stat().st_size < 2**20
    line, peak = run_child(READ_AND_REPORT.format(path=str(path), reader="read"), timeout=120)
    assert line.startswith("InputError:") and str(path) in line, line
    assert "the decompressed TSV exceeds the limit of 256 MiB" in line, line
    assert peak < PEAK_RSS_BYTES, f"peak RSS {peak / 2**20:.0f} MiB"


# ---------------------------------------------------------------- OpenBCI GUI text

def openbci_with(tmp: Path, header_rate: str | None = None, first_line_tail: str = "",
                 cell: tuple[int, int, str] | None = None, stamp: str | None = None,
                 cut: tuple[int, int] | None = None) -> Path:
    """A GUI recording (the fixture's writer) with its rate line, a line after the
    first made endless, a cell (line, column, text) or the first Timestamp replaced, or
    a line cut to its first cells (line, cells kept)."""
    path = write_openbci_txt(tmp / "OpenBCI-RAW.txt", seconds=1).path
    lines = path.read_text().split("\n")
    if cut is not None:
        row, kept = cut
        lines[row] = ", ".join(lines[row].split(", ")[:kept])
    if header_rate is not None:
        lines[2] = f"%Sample Rate = {header_rate}"
    lines[1] += first_line_tail
    if cell is not None:
        row, column, text = cell
        cells = lines[row].split(", ")
        cells[column] = text
        lines[row] = ", ".join(cells)
    if stamp is not None:
        cells = lines[5].split(", ")
        cells[-3] = stamp
        lines[5] = ", ".join(cells)
    return write(path, "\n".join(lines).encode())


HOSTILE_OPENBCI = {
    "%Sample Rate = 0": (dict(header_rate="0 Hz"), "is not a positive rate in Hz"),
    "%Sample Rate = NaN": (dict(header_rate="NaN Hz"), "is not a positive rate in Hz"),
    "%Sample Rate = 1.2.3": (dict(header_rate="1.2.3 Hz"), "is not a positive rate in Hz"),
    "%Sample Rate of 300 digits": (dict(header_rate="9" * 300 + " Hz"),
                                   "'%Sample Rate' 1e+300 is not a number of Hz"),
    "a header line of 2 MB": (dict(first_line_tail="x" * 2 * 2**20),
                              "line 2 is longer than 1048576 characters"),
    "a sample past float32": (dict(cell=(5, 1, "1e39")),
                              "column 'EXG Channel 0': value 1e+39 at index 0"),
    "a Timestamp of 1e999999999": (dict(stamp="1e999999999"), "is not a unix time in seconds"),
    "a Timestamp of 1e300": (dict(stamp="1e300"), "is not a unix time in seconds"),
    "a row cut short": (dict(cut=(40, 9)), "line 41 holds 9 cells, the column names 25"),
    "a row of one cell": (dict(cut=(7, 1)), "line 8 holds 1 cells, the column names 25"),
    "a row of extra cells": (dict(cell=(9, 3, "1, 2, 3")), "line 10 holds 27 cells"),
}


def test_non_finite_openbci_samples_stay_marked_not_made(tmp_path):
    path = openbci_with(tmp_path, cell=(5, 1, "inf"))
    values = read_recording(path).topics["EXG Channel 0"].values[:, 0]
    assert np.isinf(values[0]) and np.isfinite(values[1:]).all()


# ---------------------------------------------------------------- time columns out of order

def _e4_with_lines(tmp: Path, name: str, edit) -> Path:
    from exports_fixtures import write_e4_export

    folder = tmp / "e4"
    write_e4_export(folder, seconds=20, tags=4)
    lines = (folder / name).read_text().splitlines()
    (folder / name).write_text("\n".join(edit(lines)) + "\n")
    return folder


def _swapped(lines: list[str], row: int) -> list[str]:
    """``lines`` with line ``row`` (1-based) and the next exchanged."""
    lines = list(lines)
    lines[row - 1], lines[row] = lines[row], lines[row - 1]
    return lines


def _csv_recording(tmp: Path, times: list[str]) -> Path:
    path = tmp / "rec.csv"
    path.write_text("timestamp,hr\n" + "".join(f"{t},{k}\n" for k, t in enumerate(times)))
    return path


TIME_GOING_BACK = {
    # A sample clock that goes back is refused, naming the row: sorting would make up an order.
    "a CSV time column": (lambda tmp: _csv_recording(tmp, ["1.0", "1.5", "1.25", "2.0"]),
                          "column timestamp: row 4: time goes back 0.25 s"),
    "E4 IBI.csv beat times": (lambda tmp: _e4_with_lines(tmp, "IBI.csv",
                                                         lambda ls: _swapped(ls, 4)),
                              "IBI.csv: column 1: row 5: time goes back"),
    "E4 tags.csv": (lambda tmp: _e4_with_lines(tmp, "tags.csv", lambda ls: _swapped(ls, 2)),
                    "tags.csv: row 3: time goes back"),
}


def test_a_repeated_csv_time_is_kept_for_the_alignment_to_count_as_a_duplicate(tmp_path):
    path = _csv_recording(tmp_path, ["1.0", "1.5", "1.5", "2.0"])
    topic = read_recording(path).topics["hr"]
    np.testing.assert_array_equal(topic.log_time_ns, np.array([1.0, 1.5, 1.5, 2.0]) * 1e9)


# ---------------------------------------------------------------- found by fuzzing

def _scans_acq_time(physio: Path, acq_time: str) -> Path:
    """The run's scans.tsv giving ``acq_time`` for its bold."""
    scans = next(physio.parent.parent.glob("*_scans.tsv"))
    scans.write_text("filename\tacq_time\nfunc/sub-01_task-nback_run-1_bold.nii.gz\t"
                     f"{acq_time}\n")
    return physio


FOUND_BY_FUZZING = {
    # Each was an internal error or a hang before (docs: issue 23's fuzz report).
    "E4 row of 200000 cells": (lambda tmp: _e4_with_lines(
        tmp, "EDA.csv", lambda ls: ls[:2] + [",".join(["1"] * 200_000)] + ls[2:]),
        "EDA.csv: row 3 holds 200000 values, over the 1000"),
    "E4 sample past float32": (lambda tmp: _e4_with_lines(
        tmp, "EDA.csv", lambda ls: ls[:3] + ["3.5e38"] + ls[4:]),
        "EDA.csv: samples: value 3.5e+38 at index 1, 0 is outside float32's range"),
    "E4 beat interval past float32": (lambda tmp: _e4_with_lines(
        tmp, "IBI.csv", lambda ls: ls[:2] + [ls[2].split(",")[0] + ",1e39"] + ls[3:]),
        "IBI.csv: intervals: value 1e+39 at index 1 is outside float32's range"),
    "E4 rate of 1e300 Hz": (lambda tmp: _e4_with_lines(
        tmp, "BVP.csv", lambda ls: ls[:1] + ["1e300"] + ls[2:]),
        "BVP.csv: row 2: rate 1e+300 is not a number of Hz"),
    "BIDS acq_time in the year 9924": (lambda tmp: _scans_acq_time(
        _bids(tmp), "9924-05-14T14:31:05.5"), "run past the times int64 nanoseconds hold"),
}


# ---------------------------------------------------------------- every table above

HOSTILE_RECORDINGS = {
    **{f"edf: {name}": (lambda tmp, fields=fields: edf_with(tmp, **fields), message)
       for name, (fields, message) in HOSTILE_EDF.items()},
    **{f"edf+d: {name}": (lambda tmp, fields=fields: edfd_with(tmp, **fields), message)
       for name, (fields, message) in HOSTILE_EDFD.items()},
    **{f"bids: {name}": case for name, case in HOSTILE_BIDS.items()},
    **{f"openbci: {name}": (lambda tmp, fields=fields: openbci_with(tmp, **fields), message)
       for name, (fields, message) in HOSTILE_OPENBCI.items()},
    **{f"time going back: {name}": case for name, case in TIME_GOING_BACK.items()},
    **{f"fuzz: {name}": case for name, case in FOUND_BY_FUZZING.items()},
}


@pytest.mark.parametrize("case", list(HOSTILE_RECORDINGS))
def test_a_hostile_recording_is_one_input_error_naming_its_file(tmp_path, case):
    make, message = HOSTILE_RECORDINGS[case]
    path = make(tmp_path)
    with pytest.raises(InputError) as caught:
        read_recording(path)
    text = str(caught.value)
    assert "\n" not in text and len(text) < 400 and str(tmp_path) in text, text
    assert message in text, text


# ---------------------------------------------------------------- public datasets

def _public_make():
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "public_make", Path(__file__).parent / "data" / "public" / "make.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


SESSION = "Wearable_Dataset/STRESS/S01"


def _link_file_out(download: Path, tmp: Path) -> None:
    outside = write(tmp / "secret.csv", b"not the dataset's\n")
    (download / SESSION / "BVP.csv").unlink()
    (download / SESSION / "BVP.csv").symlink_to(outside)


def _link_folder_out(download: Path, tmp: Path) -> None:
    import shutil

    shutil.move(download / SESSION, tmp / "elsewhere")
    (download / SESSION).symlink_to(tmp / "elsewhere")


def _link_loop(download: Path, tmp: Path) -> None:
    (download / SESSION / "BVP.csv").unlink()
    (download / SESSION / "BVP.csv").symlink_to(download / SESSION / "BVP.csv")


@pytest.mark.parametrize("damage, link", [(_link_file_out, f"{SESSION}/BVP.csv"),
                                          (_link_folder_out, SESSION),
                                          pytest.param(_link_loop, f"{SESSION}/BVP.csv",
                                                       marks=pytest.mark.slow)])
def test_a_symbolic_link_out_of_the_download_is_not_followed(tmp_path, damage, link):
    from mocas_tools.public import convert

    download = tmp_path / "download"
    _public_make().write_wearable_stress(download)
    damage(download, tmp_path)
    with pytest.raises(InputError, match="a symbolic link leading out of the download") as err:
        convert("wearable-stress", download, tmp_path / "out")
    assert str(err.value).startswith(f"{download / link}: ") and "\n" not in str(err.value)
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_tags_csv_of_5000_presses_leaves_out_its_session_and_says_so(tmp_path):
    from mocas_tools.public import convert

    download = tmp_path / "download"
    _public_make().write_wearable_stress(download)
    (download / SESSION / "tags.csv").write_text(
        "".join(f"{1_767_084_300 + second}.0\n" for second in range(5000)))
    _, report = convert("wearable-stress", download, tmp_path / "out")
    dropped = report.of("S01").dropped
    assert "S01/tags.csv: 5000 presses, protocol v1 has 13: phases cannot be assigned, " \
           "no trials" in dropped
    assert report.of("S01").trials == 0 and report.of("S02").trials > 0


def test_a_cogwear_header_of_huge_names_is_reported_cut(tmp_path):
    from mocas_tools.public import convert

    download = tmp_path / "download"
    _public_make().write_cogwear(download)
    (download / "pilot/0/baseline/empatica_bvp.csv").write_text(
        ",".join(["x" * 100_000] * 30) + "\n1\n")
    _, report = convert("cogwear", download, tmp_path / "out")
    (line,) = [d for d in report.of("0").dropped if "empatica_bvp.csv" in d]
    assert "no column(s) bvp, time" in line and len(line) < 300, line[:400]
