"""Standard ROS 2 types from bags that carry no definitions (Humble's sqlite3),
per-file compressed WAL-mode db3, and values named by field path.

The bags are written by rosbags (an independent implementation) and their
messages serialised by rosbags' CDR serialiser; the expected windows are the
values rosbags itself decodes from the same payloads."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from rosbag2_fixtures import TYPESTORE, as_humble, as_wal_file_compressed, write_typed_rosbag2

from mocas_tools.errors import InputError
from mocas_tools.prepare import PrepareOptions, prepare
from mocas_tools.sources import ReadOptions, read_recording
from mocas_tools.spec import load_spec
from mocas_tools.windows import read_windows

NS = 1_000_000_000
T0 = 1_700_000_000 * NS
RATE = 32
IMU_FIELDS = ["linear_acceleration.x", "linear_acceleration.z", "angular_velocity.y",
              "orientation.w", "orientation_covariance[4]"]
SPEC = f"""
name = "imuspec"
[modalities.imu]
topic = "imu/data"
type = "sensor_msgs/msg/Imu"
fields = {json.dumps(IMU_FIELDS)}
native_rate_hz = {RATE}
target_rate_hz = {RATE}
[modalities.accel]
topic = "imu/accel"
type = "geometry_msgs/msg/Vector3"
fields = ["x", "y", "z"]
native_rate_hz = {RATE}
target_rate_hz = {RATE}
[modalities.effort]
topic = "robot/effort"
type = "std_msgs/msg/Float64"
fields = ["data"]
native_rate_hz = {RATE}
target_rate_hz = {RATE}
"""


def _types():
    names = ("builtin_interfaces/msg/Time", "std_msgs/msg/Header", "geometry_msgs/msg/Quaternion",
             "geometry_msgs/msg/Vector3", "sensor_msgs/msg/Imu", "std_msgs/msg/Float64")
    return [TYPESTORE.types[name] for name in names]


def standard_messages(seed: int = 3):
    """(topic, type, log time, rosbags message) for 6 s of Imu, Vector3 and Float64
    at 32 Hz, from T0 - 1 s; the orientation covariance is constant, as an IMU
    driver publishes it."""
    time_msg, header, quaternion, vector3, imu, float64 = _types()
    rng = np.random.default_rng(seed)
    covariance = np.full(9, 0.01)
    messages = []
    for index in range(6 * RATE):
        time = T0 - NS + index * NS // RATE
        stamp = time_msg(sec=time // NS, nanosec=time % NS)
        q = rng.normal(size=4)
        messages.append(("imu/data", "sensor_msgs/msg/Imu", time, imu(
            header(stamp, "imu_link"), quaternion(*q / np.linalg.norm(q)), covariance,
            vector3(*rng.normal(size=3)), rng.normal(size=9), vector3(*rng.normal(size=3)),
            rng.normal(size=9))))
        messages.append(("imu/accel", "geometry_msgs/msg/Vector3", time,
                         vector3(*rng.normal(size=3))))
        messages.append(("robot/effort", "std_msgs/msg/Float64", time,
                         float64(float(rng.normal()))))
    return messages


def rosbags_values(bag, topic: str, paths: list[str]) -> np.ndarray:
    """What rosbags' own reader decodes for ``paths`` of every message of ``topic``."""
    from rosbags.rosbag2 import Reader

    def value(message, path):
        for part in path.replace("]", "").replace("[", ".").split("."):
            message = message[int(part)] if part.isdigit() else getattr(message, part)
        return float(message)

    with Reader(bag) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        rows = [[value(TYPESTORE.deserialize_cdr(raw, c.msgtype), p) for p in paths]
                for c, _, raw in reader.messages(connections=connections)]
    return np.asarray(rows, dtype=np.float32)


def recordings(folder, bags: dict[str, str]):
    row = {"trial": 1, "cameras": 3, "robot_speed": 200, "isa": 0, **{
        c: 1 for c in ("tlx_mental", "tlx_physical", "tlx_temporal", "tlx_performance",
                       "tlx_effort", "tlx_frustration", "sam_valence", "sam_arousal", "score")},
        "workload": "low", "start_ns": T0, "end_ns": T0 + 4 * NS}
    pd.DataFrame([{**row, "participant": name, "recording": recording}
                  for name, recording in bags.items()]).to_csv(folder / "trials.csv", index=False)
    return folder


@pytest.fixture
def humble_bag(tmp_path):
    bag = write_typed_rosbag2(tmp_path / "rec" / "humble", standard_messages())
    return as_humble(bag)


def test_humble_bag_without_definitions_prepares_imu_fields_by_path(humble_bag, tmp_path):
    import sqlite3

    (database,) = humble_bag.glob("*.db3")
    tables = {row[0] for row in sqlite3.connect(database).execute(
        "SELECT name FROM sqlite_master WHERE type='table'")}
    assert "message_definitions" not in tables
    folder = recordings(humble_bag.parent, {"P01": "humble"})
    (tmp_path / "spec.toml").write_text(SPEC)
    out = prepare(folder, load_spec(tmp_path / "spec.toml"), PrepareOptions(), tmp_path / "out")
    data = read_windows(out)
    for modality, topic, paths in (("imu", "imu/data", IMU_FIELDS),
                                   ("accel", "imu/accel", ["x", "y", "z"]),
                                   ("effort", "robot/effort", ["data"])):
        expected = rosbags_values(humble_bag, topic, paths)[RATE:RATE + 4 * RATE]
        windows = data.arrays[modality]          # (W, C, T), 1 s windows, no overlap
        got = np.concatenate(list(windows), axis=1).T
        np.testing.assert_array_equal(got, expected, err_msg=modality)
    manifest = json.loads((out / "manifest.json").read_text())
    notes = " ".join(n["note"] for n in manifest["info"]["recording_notes"])
    assert "published ROS 2 humble definitions" in notes and "sensor_msgs/msg/Imu" in notes
    # The constant covariance is taken: warned about, and recorded.
    assert manifest["info"]["constant_channels"] == [
        {"recording": "humble", "modality": "imu", "channel": "imu_4",
         "value": float(np.float32(0.01))}]   # windows hold float32
    from mocas_tools.prepare_stage import summary_lines as summarize

    assert any("1 channel(s) constant" in line and "imu/imu_4 in humble" in line
               for line in summarize(out))


def test_wal_mode_file_compressed_db3_reads_like_the_plain_bag(tmp_path):
    messages = standard_messages(seed=5)
    plain = write_typed_rosbag2(tmp_path / "plain", messages)
    wal = as_wal_file_compressed(write_typed_rosbag2(tmp_path / "x", messages))
    (compressed,) = wal.glob("*.db3.zstd")
    import zstandard

    assert zstandard.ZstdDecompressor().stream_reader(open(compressed, "rb")).read(20)[18:20] \
        == b"\x02\x02"   # really WAL mode
    topics = ["imu/data", "imu/accel", "robot/effort"]
    a = read_recording(plain, topics)
    b = read_recording(wal, topics)
    for topic in topics:
        assert len(b.topics[topic]) == len(a.topics[topic]) == 6 * RATE
        assert [b.topics[topic].payload(i) for i in range(len(b.topics[topic]))] == \
            [a.topics[topic].payload(i) for i in range(len(a.topics[topic]))]


def test_wal_mode_db3_on_disk_reads_and_nothing_is_written_beside_it(tmp_path):
    import sqlite3

    bag = write_typed_rosbag2(tmp_path / "wal", standard_messages()[:30])
    (database,) = bag.glob("*.db3")
    connection = sqlite3.connect(database)
    assert connection.execute("PRAGMA journal_mode=WAL").fetchone()[0] == "wal"
    connection.close()
    before = sorted(p.name for p in bag.iterdir())
    assert len(read_recording(bag, ["imu/data"]).topics["imu/data"]) == 10
    assert sorted(p.name for p in bag.iterdir()) == before     # no -wal or -shm made


@pytest.mark.parametrize("workers", [1, 2])
def test_unknown_field_path_is_refused_naming_the_nearest(humble_bag, tmp_path, workers):
    import shutil

    for copy in ("humble2", "humble3"):
        shutil.copytree(humble_bag, humble_bag.parent / copy)
    folder = recordings(humble_bag.parent, {"P01": "humble", "P02": "humble2", "P03": "humble3"})
    (tmp_path / "spec.toml").write_text(SPEC.replace("linear_acceleration.z",
                                                     "linear_acceleraton.z"))
    with pytest.raises(InputError) as caught:
        prepare(folder, load_spec(tmp_path / "spec.toml"), PrepareOptions(skip_bad=True),
                tmp_path / "out", workers=workers)
    message = str(caught.value)
    assert "no field 'linear_acceleraton.z'" in message
    assert "nearest: 'linear_acceleration.z'" in message
    assert "more bad recording" not in message     # a spec error, not per recording
    assert not (tmp_path / "out" / "datasets").exists() or not any(
        (tmp_path / "out" / "datasets").glob("*/manifest.json"))


@pytest.mark.parametrize("field, expected", [
    ("orientation_covariance[9]", "past the end of the array"),
    ("linear_acceleration", "is a message or array of 3 values"),
    ("header.frame_id", "no field 'header.frame_id'"),
])
def test_field_that_is_no_value_is_refused(humble_bag, tmp_path, field, expected):
    folder = recordings(humble_bag.parent, {"P01": "humble"})
    (tmp_path / "spec.toml").write_text(SPEC.replace('"orientation.w"', json.dumps(field)))
    with pytest.raises(InputError, match=expected.replace("[", r"\[")):
        prepare(folder, load_spec(tmp_path / "spec.toml"), PrepareOptions(), tmp_path / "out")


def test_unknown_type_without_definitions_says_what_to_do(tmp_path):
    bag = as_humble(write_typed_rosbag2(tmp_path / "rec" / "humble", standard_messages()))
    import sqlite3

    (database,) = bag.glob("*.db3")
    connection = sqlite3.connect(database)
    with connection:
        connection.execute("UPDATE topics SET type = 'lab_msgs/msg/Grip' "
                           "WHERE name = 'robot/effort'")
    connection.close()
    folder = recordings(bag.parent, {"P01": "humble"})
    (tmp_path / "spec.toml").write_text(SPEC.replace("std_msgs/msg/Float64", "lab_msgs/msg/Grip"))
    with pytest.raises(InputError) as caught:
        prepare(folder, load_spec(tmp_path / "spec.toml"), PrepareOptions(), tmp_path / "out")
    message = str(caught.value)
    assert "unknown message type lab_msgs/msg/Grip" in message
    assert "not a standard ROS 2 humble type" in message and "MCAP" in message


def test_spec_ros_distro_picks_the_definitions_and_is_checked(humble_bag, tmp_path):
    (tmp_path / "spec.toml").write_text('ros_distro = "foxy"\n' + SPEC)
    spec = load_spec(tmp_path / "spec.toml")
    assert spec.ros_distro == "foxy" and spec.to_json()["ros_distro"] == "foxy"
    recording = read_recording(humble_bag, ["imu/data"], ReadOptions(ros_distro="foxy"))
    assert any("ROS 2 foxy definitions (the spec's ros_distro)" in n for n in recording.notes)
    (tmp_path / "bad.toml").write_text('ros_distro = "rolling-ish"\n' + SPEC)
    with pytest.raises(InputError, match="'ros_distro' 'rolling-ish' is not a ROS 2 distribution"):
        load_spec(tmp_path / "bad.toml")
    # Specs without the new keys keep their JSON (and their datasets' fingerprints).
    mocas = load_spec("mocas").to_json()
    assert "ros_distro" not in mocas
    assert not any("fields" in entry for entry in mocas["modalities"].values())


@pytest.mark.parametrize("table, message", [
    ('fields = ["x"]\nelements = [0]', "not both"),
    ('fields = ["x", "x"]', "names a field twice"),
    ('fields = ["x..y"]', "field paths"),
    ('fields = []', "field paths"),
])
def test_bad_fields_are_refused_by_the_spec(tmp_path, table, message):
    (tmp_path / "spec.toml").write_text(
        f'[modalities.a]\ntopic = "a"\ntype = "geometry_msgs/msg/Vector3"\n{table}\n'
        "native_rate_hz = 10\n")
    with pytest.raises(InputError, match=message):
        load_spec(tmp_path / "spec.toml")


def test_inspect_fields_lists_paths_indices_types_and_first_values(humble_bag, capsys):
    from awac.cli import main

    capsys.readouterr()
    assert main(["inspect", str(humble_bag), "--fields", "/imu/data", "--json"]) == 0
    listing = json.loads(capsys.readouterr().out)
    fields = listing["fields"]
    assert listing["type"] == "sensor_msgs/msg/Imu" and len(fields) == 39
    assert [f["index"] for f in fields] == list(range(39))
    by_path = {f["path"]: f for f in fields}
    assert "header.frame_id" not in by_path               # a string: no value
    assert by_path["header.stamp.sec"]["type"] == "int32"
    assert by_path["header.stamp.nanosec"]["type"] == "uint32"
    assert by_path["orientation_covariance[4]"]["type"] == "float64"
    first = rosbags_values(humble_bag, "imu/data", [f["path"] for f in fields])[0]
    np.testing.assert_array_equal(np.float32([f["sample"] for f in fields]), first)
    # The index a path has here is the column `elements` takes.
    assert by_path["linear_acceleration.x"]["index"] == 27
    assert main(["inspect", str(humble_bag), "--fields", "imu/dat"]) == 2
    assert "no topic imu/dat" in capsys.readouterr().err


@pytest.mark.parametrize("fmt", ["mcap", "db3"])
def test_fields_of_the_fast_decoded_types_are_their_elements(tmp_path, fmt):
    from bag_fixtures import TEST_SPEC, write_folder

    folder = write_folder(tmp_path / "rec", participants=("P01",), trials=(1,), fmt=fmt)
    by_index = tmp_path / "index.toml"
    by_index.write_text(TEST_SPEC)
    by_name = tmp_path / "name.toml"
    by_name.write_text(TEST_SPEC.replace("elements = [1, 2]", 'fields = ["data[1]", "data[2]"]')
                       .replace('type = "std_msgs/msg/Float32"\n',
                                'type = "std_msgs/msg/Float32"\nfields = ["data"]\n'))
    assert load_spec(by_name).modalities[0].fields == ("data[1]", "data[2]")
    a = read_windows(prepare(folder, load_spec(by_index), PrepareOptions(), tmp_path / "a"))
    b = read_windows(prepare(folder, load_spec(by_name), PrepareOptions(), tmp_path / "b"))
    for name in a.arrays:
        np.testing.assert_array_equal(a.arrays[name], b.arrays[name], err_msg=name)


def test_element_past_the_end_of_a_fixed_type_is_refused_at_once(humble_bag, tmp_path):
    import shutil

    shutil.copytree(humble_bag, humble_bag.parent / "humble2")
    folder = recordings(humble_bag.parent, {"P01": "humble", "P02": "humble2"})
    (tmp_path / "spec.toml").write_text(SPEC.replace(
        f"fields = {json.dumps(IMU_FIELDS)}", "elements = [27, 29, 39]"))
    with pytest.raises(InputError) as caught:
        prepare(folder, load_spec(tmp_path / "spec.toml"), PrepareOptions(skip_bad=True),
                tmp_path / "out")
    message = str(caught.value)
    assert "element 39 is past the end: every sensor_msgs/msg/Imu holds 39 values" in message
    assert "'linear_acceleration_covariance[8]'" in message
    assert "more bad recording" not in message


def test_fixed_length_tells_variable_arrays_from_fixed_ones():
    from mocas_tools.ros2_definitions import definition_text, fixed_length

    assert fixed_length("sensor_msgs/msg/Imu", definition_text("sensor_msgs/msg/Imu", "humble"))
    assert not fixed_length("sensor_msgs/msg/JointState",
                            definition_text("sensor_msgs/msg/JointState", "humble"))
    assert not fixed_length("x/msg/Y", "not a definition ][")


def test_distribution_is_the_specs_then_the_bags_then_humble():
    from mocas_tools.ros2_definitions import pick_distro

    assert pick_distro("foxy", ["humble"]) == ("foxy", "the spec's ros_distro")
    # rosbags writes ros_distro "rosbags": no distribution, so the next one named counts.
    assert pick_distro(None, ["rosbags", "Galactic"]) == ("galactic", "the bag's ros_distro")
    assert pick_distro(None, [None, "rosbags"])[0] == "humble"
