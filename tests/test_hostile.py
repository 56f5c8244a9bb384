"""Hostile and broken inputs (issue 23): every case is made at test time by the
generator code here, small on disk, and each must end in one InputError line
(or a documented outcome), never a hang, an unbounded allocation, a traceback
or silently wrong data.

Bombs run in a child process that reports its own peak RSS, so the bound is
measured rather than assumed; everything else runs in this process.
"""

from __future__ import annotations

import json
import os
import resource
import signal
import sqlite3
import struct
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

from exports_fixtures import write_e4_export, write_emotivpro_csv, zip_e4_export
from fixtures import PEAK_RSS_BYTES, READ_AND_REPORT, run_child
from mocas_tools import limits
from mocas_tools.errors import ArtifactError, InputError
from mocas_tools.ros2_cdr import FLOAT32, MSG_DEFINITIONS, float32_encode
from mocas_tools.sources import read_recording

REPO = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------- generators

def float32_mcap(path: Path, values, compression: str = "lz4", start_ns: int = 10**18,
                 rate_hz: int = 32) -> Path:
    """A one-topic MCAP of std_msgs/Float32 without summary statistics, written by
    the mcap library's writer."""
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as handle:
        # No statistics: inspect then counts by reading the chunks, as for a file
        # whose summary is missing.
        writer = Writer(handle, compression={"lz4": CompressionType.LZ4,
                                             "zstd": CompressionType.ZSTD}[compression],
                        use_statistics=False)
        writer.start("ros2", "test")
        schema = writer.register_schema(FLOAT32, "ros2msg", MSG_DEFINITIONS[FLOAT32].encode())
        channel = writer.register_channel("/sensor/value", "cdr", schema)
        for index, payload in enumerate(float32_encode(np.asarray(values))):
            time_ns = start_ns + index * 10**9 // rate_hz
            writer.add_message(channel, time_ns, payload.tobytes(), time_ns)
        writer.finish()
    return path


def _first_record(data: bytearray, opcode: int) -> int:
    """Where an MCAP file's first record of ``opcode`` starts (after the magic,
    each record is an opcode byte and a u64 length, then its content)."""
    position = 8
    while data[position] != opcode:
        position += 9 + struct.unpack_from("<Q", data, position + 1)[0]
    return position


def declare_chunk_size(path: Path, size: int) -> None:
    """Overwrite the first chunk's declared uncompressed_size (opcode 0x06:
    u64 length, two u64 times, then the size)."""
    data = bytearray(path.read_bytes())
    struct.pack_into("<Q", data, _first_record(data, 0x06) + 9 + 16, size)
    path.write_bytes(bytes(data))


def zstd_stream(path: Path, size: int) -> Path:
    """``size`` zero bytes as one zstd frame that does not record its size."""
    import zstandard

    with open(path, "wb") as handle, zstandard.ZstdCompressor(level=1).stream_writer(
            handle, closefd=False) as writer:
        block = bytes(2**20)
        for _ in range(size // len(block)):
            writer.write(block)
    return path


def bvp_bomb(zip_path: Path, size: int) -> Path:
    """An E4 zip whose BVP.csv expands to ``size`` bytes of one repeated row."""
    with zipfile.ZipFile(zip_path, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        with archive.open("BVP.csv", "w", force_zip64=True) as member:
            member.write(b"1560279825.000000\n64.000000\n")
            row = b"1.0\n" * 2**18
            for _ in range(size // len(row)):
                member.write(row)
    return zip_path


def alias_bomb(levels: int = 9) -> str:
    """YAML whose value ``lol`` expands to 10**levels leaves (the parser shares them)."""
    lines = ['a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for level in range(1, levels):
        refs = ",".join([f"*a{level - 1}"] * 10)
        lines.append(f"a{level}: &a{level} [{refs}]")
    return "\n".join(lines) + "\n"


def rosbag2_metadata(folder: Path, field: str, value: str) -> Path:
    """A bag folder whose metadata.yaml sets ``field`` to the YAML text ``value``."""
    folder.mkdir(parents=True, exist_ok=True)
    fields = {"version": "5", "storage_identifier": "mcap",
              "relative_file_paths": "[bag_0.mcap]", "compression_mode": "''",
              "compression_format": "''"}
    fields[field] = value
    body = "\n".join(f"  {key}: {text}" for key, text in fields.items())
    (folder / "metadata.yaml").write_text(
        alias_bomb() + "rosbag2_bagfile_information:\n" + body + textwrap.dedent("""
          duration: {nanoseconds: 1}
          starting_time: {nanoseconds_since_epoch: 1}
          message_count: 0
          topics_with_message_count: []
        """).replace("\n", "\n  ").rstrip() + "\n")
    return folder


def db3(path: Path, topics=((1, "/sensor/value", FLOAT32, "cdr"),), messages=None) -> Path:
    """A rosbag2 sqlite3 file written with sqlite3 (any values, as a damaged file holds)."""
    connection = sqlite3.connect(path)
    connection.executescript(
        "CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT, type TEXT, "
        "serialization_format TEXT, offered_qos_profiles TEXT);"
        "CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER, timestamp INTEGER, "
        "data BLOB);")
    connection.executemany("INSERT INTO topics VALUES (?, ?, ?, ?, '')", topics)
    payload = float32_encode(np.array([1.0]))[0].tobytes()
    rows = messages if messages is not None else [(1, 10**18 + i * 10**7, payload)
                                                  for i in range(10)]
    connection.executemany("INSERT INTO messages(topic_id, timestamp, data) VALUES (?, ?, ?)",
                           rows)
    connection.commit()
    connection.close()
    return path


# ---------------------------------------------------------------- bounded decompression

BOMBS = {
    # name: (generator(tmp) -> path, what the refusal says)
    "e4 zip member 300 MB": (lambda tmp: bvp_bomb(tmp / "e4.zip", 300 * 2**20),
                             "BVP.csv: uncompressed size declares"),
    "bag file compressed per file, 300 MB": (
        lambda tmp: zstd_stream(tmp / "bag_0.mcap.zstd", 300 * 2**20),
        "the zstd-compressed file exceeds"),
    "lz4 chunk declaring 3 GB": (
        lambda tmp: _declared(float32_mcap(tmp / "lz4.mcap", np.ones(64), "lz4"), 3 * 10**9),
        "chunk declares 3000000000 bytes, over the limit"),
    "zstd chunk declaring 1 TB": (
        lambda tmp: _declared(float32_mcap(tmp / "zstd.mcap", np.ones(64), "zstd"), 2**40),
        "chunk declares 1099511627776 bytes, over the limit"),
    "lz4 chunk holding more than it declares": (
        lambda tmp: _declared(float32_mcap(tmp / "more.mcap", np.ones(64), "lz4"), 40),
        "its lz4 frame says"),
    "zstd chunk holding more than it declares": (
        lambda tmp: _declared(float32_mcap(tmp / "more.mcap", np.ones(64), "zstd"), 40),
        "its zstd frame says"),
}


def _declared(path: Path, size: int) -> Path:
    declare_chunk_size(path, size)
    return path


# Each case is a fresh interpreter, seconds apiece (make test runs them all);
# one chunk refusal per reader stays in make test-fast.
FAST_BOMBS = (("lz4 chunk declaring 3 GB", "read"), ("zstd chunk declaring 1 TB", "inspect"))


@pytest.mark.parametrize("case, reader", [
    pytest.param(case, reader, marks=[] if (case, reader) in FAST_BOMBS else [pytest.mark.slow])
    for case in BOMBS for reader in ("read", "inspect")])
def test_a_bomb_is_refused_in_one_line_within_the_memory_bound(tmp_path, case, reader):
    make, message = BOMBS[case]
    path = make(tmp_path)
    assert path.stat().st_size < 2**20  # small on disk
    line, peak = run_child(READ_AND_REPORT.format(path=str(path), reader=reader), timeout=120)
    assert line.startswith(("InputError:", "note:") if reader == "inspect" else "InputError:")
    assert message in line, line
    assert str(path) in line
    assert peak < PEAK_RSS_BYTES, f"peak RSS {peak / 2**20:.0f} MiB"


def test_a_db3_blob_longer_than_the_limit_is_refused_before_it_is_read(tmp_path, monkeypatch):
    from mocas_tools.sources import db3_source

    payload = float32_encode(np.array([1.0]))[0].tobytes()
    path = db3(tmp_path / "big.db3", messages=[(1, 10**18, payload), (1, 10**18 + 1, bytes(5000))])
    monkeypatch.setattr(db3_source, "MAX_DECODED_BYTES", 4096)
    with pytest.raises(InputError, match=r"row id 2: data blob declares 5000 bytes, over"):
        db3_source.read_db3(path)


def test_per_message_frames_share_one_budget(tmp_path, monkeypatch):
    import zstandard

    from mocas_tools.decode import TopicPayloads
    from mocas_tools.sources import bag

    frames = [zstandard.ZstdCompressor().compress(bytes(3000)) for _ in range(3)]
    payloads = TopicPayloads.from_payloads("/t", FLOAT32, np.arange(3), frames)
    monkeypatch.setattr(bag, "MAX_DECODED_BYTES", 8000)
    with pytest.raises(InputError, match="message 2 declares 3000 bytes, over the limit"):
        bag._decompress_messages(payloads, "bag")


# ---------------------------------------------------------------- messages never expand input

@pytest.mark.parametrize("field", ["relative_file_paths", "version", "compression_mode",
                                   "compression_format", "storage_identifier"])
def test_an_alias_bomb_in_metadata_is_refused_at_once(tmp_path, field):
    folder = rosbag2_metadata(tmp_path / "bag", field, "*a8")
    code = f"""
from mocas_tools.errors import InputError
from mocas_tools.sources.rosbag2 import parse_metadata
from pathlib import Path
try:
    parse_metadata(Path({str(folder / 'metadata.yaml')!r}))
except InputError as err:
    print(str(err))
"""
    line, peak = run_child(code, timeout=30)
    assert f"'{field}'" in line or field in line
    assert len(line) < 400 and peak < PEAK_RSS_BYTES


@pytest.mark.slow
def test_a_bag_listing_300000_files_is_refused_at_once(tmp_path):
    names = "[" + ",".join(f"b_{i}.mcap" for i in range(300_000)) + "]"
    folder = rosbag2_metadata(tmp_path / "bag", "relative_file_paths", names)
    from mocas_tools.sources.rosbag2 import parse_metadata

    with pytest.raises(InputError, match="lists 300000 files, over the limit of 10000"):
        parse_metadata(folder / "metadata.yaml")


@pytest.mark.parametrize("value, shown", [
    ("abc", "'abc'"),
    ([1, [2, 3]], "[1, [2, 3]]"),
    ({"k": None}, "{'k': None}"),
    pytest.param("x" * 500, "'" + "x" * 59 + "...", id="a long string"),
    pytest.param(10**5000, "<an integer of 16610 bits>", id="a 5000-digit integer"),
])
def test_shown_cuts_values_and_never_walks_a_whole_structure(value, shown):
    assert limits.shown(value) == shown
    nested: list = ["lol"] * 10
    for _ in range(12):  # 10**13 leaves if printed
        nested = [nested] * 10
    assert len(limits.shown(nested)) <= limits.SHOWN_CHARS + 3


# ---------------------------------------------------------------- finite means finite

def test_resampling_near_float32s_largest_value_marks_instead_of_overflowing():
    from mocas_tools.align import NON_FINITE, OK, signal_resample

    big = float(np.finfo(np.float32).max)
    grid = np.where(np.arange(400) < 200, big, -big)[None, :]  # a step: the filter rings
    values, mark = signal_resample(grid, np.zeros(400, np.uint8), 128.0, 256.0)
    assert values.dtype == np.float32
    overflowing = ~np.isfinite(values[0])
    # The input is finite; where the float32 result would not be, the point is
    # marked NON_FINITE (its windows dropped and counted), never silently inf.
    assert overflowing.any()
    assert (mark[overflowing] == NON_FINITE).all()
    assert (mark[~overflowing] == OK).all()


@pytest.mark.parametrize("stamps, message", [
    ({5: "-5.000000"}, r"row 8: Timestamp -5 s is negative"),
    ({5: "1.000000"}, r"row 8: Timestamp goes back in time"),
])
def test_emotivpro_negative_or_decreasing_timestamps_are_refused(tmp_path, stamps, message):
    export = write_emotivpro_csv(tmp_path / "emotiv.csv", seconds=2)
    lines = export.path.read_text().splitlines()
    for row, stamp in stamps.items():
        cells = lines[row + 2].split(",")
        cells[0] = stamp
        lines[row + 2] = ",".join(cells)
    export.path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=message):
        read_recording(export.path)


# ---------------------------------------------------------------- one line, never an internal error

def _corrupt_deflate(tmp_path: Path) -> Path:
    export = write_e4_export(tmp_path / "e4", seconds=20)
    path = zip_e4_export(export, tmp_path / "e4.zip")
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as archive:
        info = archive.getinfo("BVP.csv")
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    data[start:start + 64] = bytes(range(64))  # not a deflate stream
    path.write_bytes(bytes(data))
    return path


def _schema_not_utf8(path: Path) -> Path:
    """Damaged bytes in the messages table's name as sqlite_master's row stores it
    (type, name, tbl_name, ..., the CREATE TABLE text)."""
    data = path.read_bytes()
    assert data.count(b"tablemessagesmessages") == 1
    path.write_bytes(data.replace(b"tablemessagesmessages", b"table\xc8\xffssagesmessages"))
    return path


def _fifo(tmp_path: Path) -> Path:
    path = tmp_path / "live.mcap"
    os.mkfifo(path)
    return path


BROKEN_RECORDINGS = {
    "corrupt deflate stream in an E4 zip": (_corrupt_deflate, r"BVP.csv: cannot read"),
    "db3 topics.name NULL": (lambda tmp: db3(tmp / "a.db3", topics=[(1, None, FLOAT32, "cdr")]),
                             r"topics row id 1: name None"),
    "db3 text topic id": (lambda tmp: db3(tmp / "a.db3", messages=[("one", 1, b"\0\1\0\0")]),
                          r"topic_id 'one' is not an integer"),
    "db3 text timestamp": (lambda tmp: db3(tmp / "a.db3", messages=[(1, "noon", b"\0\1\0\0")]),
                           r"timestamp 'noon' is not an integer"),
    "a FIFO": (_fifo, r"not a regular file or folder"),
    "db3 schema text not UTF-8": (lambda tmp: _schema_not_utf8(db3(tmp / "a.db3")),
                                  r"unreadable .db3 bag \('utf-8' codec can't decode"),
}


@pytest.mark.parametrize("reader", ["read", "inspect"])
@pytest.mark.parametrize("case", list(BROKEN_RECORDINGS))
def test_a_broken_recording_is_one_input_error(tmp_path, case, reader):
    from mocas_tools.inspect import inspect_paths
    from mocas_tools.spec import load_spec

    make, message = BROKEN_RECORDINGS[case]
    path = make(tmp_path)
    if reader == "read":
        with pytest.raises(InputError, match=message):
            read_recording(path)
    else:
        try:
            errors = inspect_paths([path], load_spec("mocas")).errors()
        except InputError as err:
            errors = [str(err)]
        assert errors and any(__import__("re").search(message, e) for e in errors), errors


def test_a_nul_byte_in_a_recording_cell_is_refused(tmp_path):
    from mocas_tools.trials import recording_parts

    with pytest.raises(InputError, match="holds a NUL byte"):
        recording_parts("bags/P01\x00.mcap")


@pytest.mark.slow
def test_a_full_disk_is_could_not_write_and_leaves_nothing(tmp_path):
    from fixtures import make_tiny_cohort

    own = make_tiny_cohort(tmp_path / "own", participants=2)
    root = tmp_path / "root"

    def limited() -> None:  # as a full disk: writes past 20 kB fail with EFBIG
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))

    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "tests")])}
    done = subprocess.run([sys.executable, "-m", "awac", "prepare", str(own), "--root", str(root),
                           "--quiet"], capture_output=True, text=True, preexec_fn=limited,
                          env=env, cwd=REPO, timeout=300)
    assert done.returncode == 2
    assert "could not write" in done.stderr and "file too large" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    assert not [p for p in root.rglob("*") if p.is_file() and not p.name.endswith(".lock")]


# ---------------------------------------------------------------- policies from anyone

ZOO_POLICY = REPO / "checkpoints" / "zoo" / "awac_zoo" / "synthetic-default-allocator"


def _policy(tmp_path: Path, **config) -> Path:
    """The shipped allocator's policy with ``config`` fields changed."""
    import shutil

    folder = tmp_path / "policy"
    folder.mkdir()
    shutil.copy(ZOO_POLICY / "policy.pt", folder / "policy.pt")
    document = {**json.loads((ZOO_POLICY / "policy.json").read_text()), **config}
    (folder / "policy.json").write_text(json.dumps(document))
    return folder


def test_the_unchanged_policy_loads(tmp_path):
    from allocator.policy import load_policy

    assert load_policy(_policy(tmp_path), verify=False).operators == 2


@pytest.mark.parametrize("config, message", [
    ({"cameras": 1_000_000, "max_cameras": 1_000_000}, "too many to count"),
    ({"hidden_sizes": [-5]}, "malformed|parameters"),
    ({"hidden_sizes": [10**9, 10**9]}, "declares a network of"),
    ({"observation_size": 10**12}, "declares a network of"),
])
def test_a_hostile_policy_config_is_one_input_error_at_once(tmp_path, config, message):
    from allocator.policy import load_policy

    with pytest.raises(InputError, match=message):
        load_policy(_policy(tmp_path, **config), verify=False)


def test_an_unsafe_pickle_is_refused_without_advice_to_disable_the_check(tmp_path):
    import pickle

    from mocas_tools.weights import load_weights

    class Hostile:
        def __reduce__(self):
            return (os.system, ("echo owned > " + str(tmp_path / "ran"),))

    path = tmp_path / "model.pt"
    import torch

    torch.save({"x": Hostile()}, path, pickle_module=pickle)
    with pytest.raises(InputError) as caught:
        load_weights(path, "APM model")
    assert "trusted source" in str(caught.value)
    assert "weights_only=False" not in str(caught.value)
    assert not (tmp_path / "ran").exists()


def test_a_golden_file_with_an_object_array_is_refused(tmp_path):
    from husformer.zoo import load_golden

    path = tmp_path / "golden.npz"
    np.savez(path, x=np.array([{"a": 1}], dtype=object), __proba__=np.zeros(2))
    with pytest.raises(InputError, match="not a golden file of plain arrays"):
        load_golden(path)


# ---------------------------------------------------------------- paths confined to their folder

@pytest.mark.parametrize("relative, message", [
    ("../outside/model.pt", "leaves its folder"),
    ("/etc/passwd", "leaves its folder"),
    ("sub/../../x", "leaves its folder"),
    ("link/model.pt", "resolves outside"),
    ("", "is not a file name"),
    (None, "is not a file name"),
])
def test_a_listed_path_stays_inside_its_folder(tmp_path, relative, message):
    from mocas_tools.artifacts import confined_path

    folder = tmp_path / "zoo"
    folder.mkdir()
    (tmp_path / "outside").mkdir()
    (folder / "link").symlink_to(tmp_path / "outside")
    with pytest.raises(InputError, match=message):
        confined_path(folder, relative, "zoo")
    assert confined_path(folder, "models/a.pt", "zoo") == folder / "models/a.pt"


def test_a_zoo_entry_pointing_outside_the_zoo_is_refused(tmp_path):
    from mocas_tools import zoo

    folder = tmp_path / "zoo"
    folder.mkdir()
    (tmp_path / "outside").mkdir()
    (tmp_path / "outside" / "model.pt").write_bytes(b"weights")
    registry = {"registry_version": zoo.REGISTRY_VERSION, "models": [
        {"name": "escape", "kind": "apm", "files": {"model": {
            "path": "../outside/model.pt",
            "sha256": zoo.sha256_file(tmp_path / "outside" / "model.pt")}}}]}
    (folder / zoo.REGISTRY_FILE).write_text(json.dumps(registry))
    with pytest.raises(InputError, match="leaves its folder"):
        zoo.fetch("escape", root=folder)


def test_verify_refuses_a_manifest_listing_a_file_outside(tmp_path):
    from mocas_tools import artifacts

    (tmp_path / "secret.txt").write_text("secret")
    artifact = artifacts.plan(tmp_path / "root", "thing", "prepare", 1, {"p": 1}, {})

    def fill(writer):
        (writer.folder / "a.txt").write_text("a")

    folder = artifacts.build(artifact, fill)
    manifest = json.loads((folder / artifacts.MANIFEST).read_text())
    secret = tmp_path / "secret.txt"
    manifest["files"]["../../../secret.txt"] = {"size": secret.stat().st_size,
                                                "sha256": artifacts.sha256_file(secret)}
    del manifest[artifacts.DIGEST_KEY]
    manifest[artifacts.DIGEST_KEY] = artifacts.manifest_digest(manifest)
    (folder / artifacts.MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(ArtifactError, match="leaves its folder"):
        artifacts.verify(folder)


def test_a_listed_file_that_links_outside_the_artifact_is_refused(tmp_path):
    from mocas_tools import artifacts

    artifact = artifacts.plan(tmp_path / "root", "thing", "prepare", 1, {"p": 2}, {})

    def fill(writer):
        (writer.folder / "final").mkdir()
        (writer.folder / "final" / "model.pt").write_bytes(b"weights")

    folder = artifacts.build(artifact, fill)
    outside = tmp_path / "outside.pt"
    outside.write_bytes(b"weights")  # the same bytes: only the link gives it away
    (folder / "final" / "model.pt").unlink()
    (folder / "final" / "model.pt").symlink_to(outside)
    with pytest.raises(ArtifactError, match="resolves outside"):
        artifacts.verify(folder)


@pytest.mark.slow
def test_a_shipped_onnx_graph_that_disagrees_with_its_weights_is_refused(tmp_path):
    import shutil

    import torch

    from husformer.export import export_onnx, load_model
    from husformer.inference import load_pretrained
    from mocas_tools import zoo

    shipped = REPO / "checkpoints" / "zoo" / "awac_zoo"
    folder = tmp_path / "zoo"
    shutil.copytree(shipped, folder)
    name = "synthetic-default-husformer"
    assert load_pretrained(name, zoo_root=folder, backend="onnx").backend == "onnx"
    model = load_model(folder / name / "model.pt")
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.add_(0.05 * torch.randn_like(parameter, generator=torch.Generator()
                                                   .manual_seed(0)))
    export_onnx(model, folder / name / "model.onnx")
    registry = json.loads((folder / zoo.REGISTRY_FILE).read_text())
    entry = next(e for e in registry["models"] if e["name"] == name)
    entry["files"]["onnx"]["sha256"] = zoo.sha256_file(folder / name / "model.onnx")
    (folder / zoo.REGISTRY_FILE).write_text(json.dumps(registry))
    with pytest.raises(InputError, match="ONNX graph disagrees with the model's weights"):
        load_pretrained(name, zoo_root=folder, backend="onnx")


def test_zstd_frames_are_all_read_and_a_lying_frame_is_refused():
    import zstandard

    compressor = zstandard.ZstdCompressor()
    two = compressor.compress(b"a" * 1000) + compressor.compress(b"b" * 1000)
    assert limits.zstd_decompress(two, "f", "file") == b"a" * 1000 + b"b" * 1000
    assert limits.zstd_decompress(two, "f", "chunk", expected=2000) == b"a" * 1000 + b"b" * 1000
    with pytest.raises(InputError, match="file exceeds the limit of"):
        limits.zstd_decompress(two, "f", "file", limit=1500)
    with pytest.raises(InputError, match="more than the 999 bytes its header declares"):
        limits.zstd_decompress(two, "f", "chunk", expected=999)
    with pytest.raises(InputError, match="its zstd frame says 1000 bytes, its header 999"):
        limits.zstd_decompress(compressor.compress(b"a" * 1000), "f", "chunk", expected=999)


# ---------------------------------------------------------------- found by fuzzing

def _metadata_with(tmp: Path, **fields: str) -> Path:
    """A one-file bag's metadata.yaml with ``fields`` (YAML text) in place of its own."""
    values = {"version": "5", "storage_identifier": "mcap", "relative_file_paths": "[b.mcap]",
              "duration": "{nanoseconds: 1}",
              "starting_time": "{nanoseconds_since_epoch: 1}", "message_count": "1",
              "topics_with_message_count": "[{topic_metadata: {name: /a, type: "
                                           "std_msgs/msg/Float32}, message_count: 1}]",
              **fields}
    path = tmp / "metadata.yaml"
    path.write_text("rosbag2_bagfile_information:\n"
                    + "".join(f"  {key}: {text}\n" for key, text in values.items()))
    return path


def _trials_with(tmp: Path, column: str, value: str) -> Path:
    header = ["participant", "trial", "recording", "start_ns", "end_ns", "workload", "cameras"]
    row = dict(zip(header, ["P01", "1", "a.mcap", "1000", "2000", "low", "2"]), **{column: value})
    path = tmp / "trials.csv"
    path.write_text(",".join(header) + "\n" + ",".join(row[c] for c in header) + "\n")
    return path


def _text_file(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _spec_with(tmp: Path, modality: str, top: str = "") -> Path:
    path = tmp / "spec.toml"
    path.write_text(f'name = "fuzz"\n{top}[modalities.m]\n{modality}\n')
    return path


def _parse_metadata(path: Path):
    from mocas_tools.sources.rosbag2 import parse_metadata

    return parse_metadata(path)


def _read_trials(path: Path):
    from mocas_tools.trials import read_trials_table

    return read_trials_table(path)


def _read_csv_recording(path: Path):
    from mocas_tools.sources.csv_source import read_csv_recording

    return read_csv_recording(path, time_column="t")


def _load_spec(path: Path):
    from mocas_tools.spec import load_spec

    return load_spec(path)


FLOAT32_TOPIC = 'topic = "/a"\ntype = "std_msgs/msg/Float32"\nnative_rate_hz = 4'
FOUND_BY_FUZZING = {
    # name: (writer(tmp) -> path, reader, what the refusal says); each was an internal
    # error (or a silently wrong value) before.
    "metadata duration past int64": (
        lambda tmp: _metadata_with(tmp, duration="{nanoseconds: 99999999999999999999999}"),
        _parse_metadata, "duration.nanoseconds 99999999999999999999999 is not a time"),
    "metadata negative start": (
        lambda tmp: _metadata_with(tmp, starting_time="{nanoseconds_since_epoch: -5}"),
        _parse_metadata, "starting_time.nanoseconds_since_epoch -5 is not a time"),
    "metadata negative message_count": (
        lambda tmp: _metadata_with(tmp, message_count="-3"), _parse_metadata,
        "message_count -3 is not a count of messages"),
    "metadata negative topic count": (
        lambda tmp: _metadata_with(tmp, topics_with_message_count=(
            "[{topic_metadata: {name: /a}, message_count: -2}]")), _parse_metadata,
        "topic /a: message_count -2 is not a whole number from 0"),
    "trials trial 1e18": (lambda tmp: _trials_with(tmp, "trial", "1e18"), _read_trials,
                          "column trial: 1e+18 is past the int32 range"),
    "trials cameras 2^31": (lambda tmp: _trials_with(tmp, "cameras", str(2**31)), _read_trials,
                            f"column cameras: {2**31} is past the int32 range"),
    "trials header naming a column 200000 times": (
        lambda tmp: _text_file(tmp / "trials.csv", ",".join(["c"] * 200_000) + "\n1\n"),
        _read_trials, "the header names column 'c' twice"),
    "trials header of 2 MiB": (
        lambda tmp: _text_file(tmp / "trials.csv", ",".join(f"c{i}" for i in range(300_000))),
        _read_trials, "its header line exceeds the limit"),
    "CSV list cell past float32": (
        lambda tmp: _text_file(tmp / "rec.csv", 't,eeg\n0,"[1, 2]"\n1,"[1e39, 2]"\n'),
        _read_csv_recording, "list cells: value 1e+39 at index 2 is outside float32's range"),
    "CSV header naming a column twice": (
        lambda tmp: _text_file(tmp / "rec.csv", "t,eeg,eeg\n0,1,2\n"),
        _read_csv_recording, "the header names column 'eeg' twice"),
    "spec channel_names a number": (
        lambda tmp: _spec_with(tmp, FLOAT32_TOPIC + "\nchannel_names = -1"), _load_spec,
        "'channel_names' must be a list of non-empty names, got -1"),
    "spec channel_names a string": (
        lambda tmp: _spec_with(tmp, FLOAT32_TOPIC + '\nchannel_names = "x"'), _load_spec,
        "'channel_names' must be a list of non-empty names, got 'x'"),
    "spec topics a string": (
        lambda tmp: _spec_with(tmp, 'topics = "/abc"\ntype = "std_msgs/msg/Float32"\n'
                                    "native_rate_hz = 4"), _load_spec,
        "'topics' (or 'columns') must be a list of names, got '/abc'"),
    "windowed spec of 10^12 channels": (
        lambda tmp: _spec_with(tmp, "channels = 1000000000000\nsamples = 4",
                               top='layout = "husformer-csv"\n'), _load_spec,
        "1000000000000 channels, over the limit of 65536"),
}



def _float32_mcap_at(path: Path, times_ns: list[int]) -> Path:
    """Float32 messages at ``times_ns`` (u64 on disk, so past int64 too), by the mcap
    library's writer."""
    from mcap.writer import Writer

    with open(path, "wb") as handle:
        writer = Writer(handle)
        writer.start("ros2", "test")
        schema = writer.register_schema(FLOAT32, "ros2msg", MSG_DEFINITIONS[FLOAT32].encode())
        channel = writer.register_channel("/sensor/value", "cdr", schema)
        for time_ns, payload in zip(times_ns, float32_encode(np.arange(len(times_ns)))):
            writer.add_message(channel, time_ns, payload.tobytes(), time_ns)
        writer.finish()
    return path


def _message_index_time(path: Path, time_ns: int) -> Path:
    """The first MessageIndex record's first time overwritten (opcode 0x07: u64 length,
    u16 channel, u32 records length, then (u64 time, u64 offset) pairs)."""
    data = bytearray(path.read_bytes())
    struct.pack_into("<Q", data, _first_record(data, 0x07) + 9 + 6, time_ns)
    path.write_bytes(bytes(data))
    return path


def test_a_message_time_past_int64_is_refused_not_wrapped(tmp_path):
    path = _float32_mcap_at(tmp_path / "a.mcap", [10**18, 10**18 + 1, 2**64 - 1])
    with pytest.raises(InputError, match="log_time is past int64 nanoseconds"):
        read_recording(path)


def test_inspect_leaves_out_a_message_index_whose_times_are_not_its_chunks(tmp_path):
    from mocas_tools.inspect import inspect_paths
    from mocas_tools.spec import load_spec

    times = [10**18 + k * 10**9 for k in range(4)]
    path = _message_index_time(_float32_mcap_at(tmp_path / "a.mcap", times), 2**64 - 2)
    (entry,) = inspect_paths([path], load_spec("mocas")).recordings
    assert (entry["start_ns"], entry["end_ns"]) == (times[0], times[-1]), entry


HPM_FIXTURE = REPO / "tests" / "data" / "hpm_fixture.json"
DEEP_JSON = "[" * 100_000


def _hpm_with(tmp: Path, data: bytes | None = None, **objective) -> Path:
    document = json.loads(HPM_FIXTURE.read_text())
    document["sources"]["objective"].update(objective)
    path = tmp / "hpm.json"
    # 10**400 is valid JSON (an integer) that no float holds.
    path.write_bytes(data if data is not None else json.dumps(document).encode())
    return path


def _load_hpm(path: Path):
    from hpm_fit.model import HumanPerformanceModel

    return HumanPerformanceModel.from_json(path)


def _manifest_of(tmp: Path, text: str) -> Path:
    (tmp / "artifact").mkdir()
    (tmp / "artifact" / "manifest.json").write_text(text)
    return tmp / "artifact"


def _registry_of(tmp: Path, text: str) -> Path:
    (tmp / "zoo").mkdir()
    (tmp / "zoo" / "registry.json").write_text(text)
    return tmp / "zoo"


def _read_manifest(path: Path):
    from mocas_tools.artifacts import read_manifest

    return read_manifest(path)


def _load_registry(path: Path):
    from mocas_tools.zoo import load_registry

    return load_registry(path)


def _load_policy(path: Path):
    from allocator.policy import load_policy

    return load_policy(path, verify=False)


def _policy_text(tmp: Path, text: str) -> Path:
    folder = _policy(tmp)
    (folder / "policy.json").write_text(text)
    return folder


HOSTILE_JSON = {
    # name: (writer(tmp) -> path, reader, what the refusal says); each was an internal
    # error (RecursionError, OverflowError, TypeError) before.
    "hpm mu an integer of 400 digits": (lambda tmp: _hpm_with(tmp, mu=10**400), _load_hpm,
                                        "a value is not a number"),
    "hpm sigma true": (lambda tmp: _hpm_with(tmp, sigma=True), _load_hpm,
                       "sources.objective: sigma True is not a number"),
    "hpm sigma_ci high before low": (lambda tmp: _hpm_with(tmp, sigma_ci=[0.8, -1]), _load_hpm,
                                     "sigma_ci must be [low, high] of finite numbers, low first"),
    "hpm nested 100000 deep": (lambda tmp: _hpm_with(tmp, DEEP_JSON.encode()), _load_hpm,
                               "the HPM is nested too deeply"),
    "hpm not UTF-8": (lambda tmp: _hpm_with(tmp, b"\xff{}"), _load_hpm, "the HPM is not JSON"),
    "manifest nested 100000 deep": (lambda tmp: _manifest_of(tmp, DEEP_JSON), _read_manifest,
                                    "its manifest is nested too deeply"),
    "registry nested 100000 deep": (lambda tmp: _registry_of(tmp, DEEP_JSON), _load_registry,
                                    "the model registry is nested too deeply"),
    "registry_version a string": (
        lambda tmp: _registry_of(tmp, '{"registry_version": "1", "models": []}'),
        _load_registry, "registry_version '1' is not a whole number"),
    "registry model entry a number": (
        lambda tmp: _registry_of(tmp, '{"registry_version": 1, "models": [1e308]}'),
        _load_registry, "models[0] 1e+308 is not a model entry"),
    "policy config nested 100000 deep": (lambda tmp: _policy_text(tmp, DEEP_JSON),
                                         _load_policy, "the policy config is nested too deeply"),
}


@pytest.mark.parametrize("case", [*FOUND_BY_FUZZING, *HOSTILE_JSON])
def test_an_input_the_fuzzer_broke_is_one_input_error(tmp_path, case):
    make, read, message = {**FOUND_BY_FUZZING, **HOSTILE_JSON}[case]
    path = make(tmp_path)
    with pytest.raises(InputError) as caught:
        read(path)
    text = str(caught.value)
    assert "\n" not in text and str(tmp_path) in text, text
    assert message in text, text


def test_a_zoo_entry_of_odd_values_is_described_not_an_error():
    from mocas_tools.zoo import describe

    line = describe({"name": "m", "kind": "apm", "trained_on": [1], "metrics": "x",
                     "description": 10**5000})
    assert line.startswith("m\tapm\tdata: -\tmetrics: -"), line
    assert describe({"name": "m", "trained_on": {"preset": 10**5000}}).count("an integer of")


def test_topic_arrays_keeps_an_empty_topics_width_and_refuses_values_past_float32():
    from mocas_tools.sources import DecodedTopic, topic_arrays

    for values, width in ((np.zeros((0, 3)), 3), (np.zeros(0), 1)):
        topic = DecodedTopic("t", np.zeros(0, np.int64), values, "csv")
        assert topic_arrays(topic)[1].shape == (0, width)
    # Numbers past float32 are refused, not made inf (values as a reader returns them).
    topic = DecodedTopic("t", np.zeros(2, np.int64), np.array([1.0, 1e39]), "csv")
    with pytest.raises(InputError, match="topic 't': values: value 1e[+]39 at index 1, 0"):
        topic_arrays(topic)
