"""rosbag2 bags as `ros2 bag record` leaves them, written by rosbags (an
independent implementation): every variant prepares with the shipped mocas
spec to exactly the windows of the plain bag holding the same messages; and
the bag-folder rules (one file named, no metadata.yaml, a missing file,
namespaces, message definitions, topic names with and without '/')."""

from __future__ import annotations

import shutil

import numpy as np
import pandas as pd
import pytest
import yaml
from fixtures import make_tiny_cohort
from rosbag2_fixtures import bag_messages, write_rosbag2
from bag_fixtures import NS, T0, TEST_RATE, TEST_SPEC, signal_topics, write_folder, write_mcap

from mocas_tools.errors import InputError
from mocas_tools.prepare import PrepareOptions, prepare
from mocas_tools.sources import describe_recording, read_recording, recording_files
from mocas_tools.spec import load_spec
from mocas_tools.windows import read_windows

VARIANTS = {
    "mcap": {},
    "mcap_v8": {"version": 8},
    "mcap_chunk_zstd": {"compression": "storage"},
    "mcap_file": {"compression": "file"},
    "mcap_message": {"compression": "message"},
    "mcap_split3": {"splits": 3},
    "mcap_split3_file": {"splits": 3, "compression": "file"},
    "mcap_split2_message": {"splits": 2, "compression": "message"},
    "db3": {"storage": "sqlite3"},
    "db3_v8": {"storage": "sqlite3", "version": 8},
    "db3_file": {"storage": "sqlite3", "compression": "file"},
    "db3_message": {"storage": "sqlite3", "compression": "message"},
    "db3_split2_file": {"storage": "sqlite3", "splits": 2, "compression": "file"},
    # As rosbags writes bags whose topics have no leading '/' (versions 8 and 9).
    "mcap_v8_plain_names": {"version": 8, "rename": str},
    "mcap_v9_plain_names": {"rename": str},
    "db3_v8_plain_names": {"storage": "sqlite3", "version": 8, "rename": str},
    "db3_v9_plain_names": {"storage": "sqlite3", "rename": str},
}


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    return make_tiny_cohort(tmp_path_factory.mktemp("cohort") / "tiny", participants=1)


def assert_same_windows(data, participant, reference="plain"):
    meta = data.meta
    mine, base = (meta.participant == participant).to_numpy(), (meta.participant == reference
                                                                ).to_numpy()
    assert mine.sum() == base.sum() > 0
    columns = [c for c in meta.columns if c not in ("participant", "namespace")]
    pd.testing.assert_frame_equal(meta.loc[mine, columns].reset_index(drop=True),
                                  meta.loc[base, columns].reset_index(drop=True))
    for name, array in data.arrays.items():
        np.testing.assert_array_equal(array[mine], array[base], err_msg=f"{participant} {name}")


def recordings_folder(folder, cohort, bags):
    """trials.csv with one row per bag, each the cohort's first trial under another name."""
    row = pd.read_csv(cohort / "trials.csv").iloc[0].to_dict()
    (folder / "recordings").mkdir(parents=True, exist_ok=True)
    shutil.copy(cohort / "recordings" / "P01_T1.mcap", folder / "recordings" / "plain.mcap")
    rows = [{**row, "participant": "plain", "recording": "recordings/plain.mcap"}]
    rows += [{**row, "participant": name, "recording": recording, **extra}
             for name, (recording, extra) in bags.items()]
    pd.DataFrame(rows).to_csv(folder / "trials.csv", index=False)
    return folder


@pytest.mark.slow
def test_every_rosbag2_variant_gives_the_plain_bags_windows(cohort, tmp_path):
    messages = bag_messages(cohort / "recordings" / "P01_T1.mcap")
    for name, options in VARIANTS.items():
        write_rosbag2(tmp_path / "rec" / "recordings" / name, messages, **options)
    folder = recordings_folder(tmp_path / "rec", cohort, {
        name: (f"recordings/{name}", {}) for name in VARIANTS})
    data = read_windows(prepare(folder, load_spec("mocas"), PrepareOptions(), tmp_path / "out"))
    for name in VARIANTS:
        assert_same_windows(data, name)
    info = data.manifest["info"]
    assert info["bad_recordings"] == [] and info["recovered_recordings"] == []


@pytest.mark.slow
def test_one_file_of_a_split_bag_reads_the_whole_bag_and_says_so(cohort, tmp_path):
    messages = bag_messages(cohort / "recordings" / "P01_T1.mcap")
    bag = write_rosbag2(tmp_path / "rec" / "recordings" / "split", messages, splits=3)
    folder = recordings_folder(tmp_path / "rec", cohort, {
        "by_file": ("recordings/split/split_1.mcap", {})})
    data = read_windows(prepare(folder, load_spec("mocas"), PrepareOptions(), tmp_path / "out"))
    assert_same_windows(data, "by_file")
    (note,) = data.manifest["info"]["recording_notes"]
    assert note["recording"] == "recordings/split/split_1.mcap"
    assert "one of the 3 files of the bag" in note["note"] and "read the whole bag" in note["note"]
    assert recording_files(bag / "split_1.mcap") == [bag / "metadata.yaml"] + [
        bag / f"split_{i}.mcap" for i in range(3)]


@pytest.mark.slow
def test_interrupted_split_bag_without_metadata_reads_in_split_order(cohort, tmp_path):
    messages = bag_messages(cohort / "recordings" / "P01_T1.mcap")
    bag = write_rosbag2(tmp_path / "rec" / "recordings" / "cut", messages, splits=12)
    (bag / "metadata.yaml").unlink()  # split order is numeric: cut_10 after cut_9
    folder = recordings_folder(tmp_path / "rec", cohort, {
        "folder": ("recordings/cut", {}), "file": ("recordings/cut/cut_4.mcap", {})})
    data = read_windows(prepare(folder, load_spec("mocas"), PrepareOptions(), tmp_path / "out"))
    assert_same_windows(data, "folder")
    assert_same_windows(data, "file")
    notes = {n["recording"]: n["note"] for n in data.manifest["info"]["recording_notes"]}
    assert "no metadata.yaml" in notes["recordings/cut"] and "12 files" in notes["recordings/cut"]
    assert "cut_0.mcap .. cut_11.mcap" in notes["recordings/cut"]
    assert "one of the 12 files" in notes["recordings/cut/cut_4.mcap"]


def test_folder_of_unrelated_storage_files_is_refused(tmp_path):
    folder = tmp_path / "bag"
    for name in ("a.mcap", "b_0.mcap"):
        write_mcap(folder / name, signal_topics(T0, 1))
    with pytest.raises(InputError, match=r"bag: 2 storage files \(a\.mcap, b_0\.mcap\) and no "
                                         r"metadata\.yaml, not one split sequence"):
        read_recording(folder)


def test_missing_listed_file_is_refused_and_recover_reads_what_precedes(tmp_path):
    messages = bag_messages(write_mcap(tmp_path / "plain.mcap", signal_topics(T0, 4)))
    bag = write_rosbag2(tmp_path / "bag", messages, splits=3)
    (bag / "bag_1.mcap").unlink()
    with pytest.raises(InputError, match=r"bag_1\.mcap: missing \(listed in .*metadata\.yaml\); "
                                         r"the bag is incomplete; [\d.]+ s \(\d+ messages\) "
                                         r"before it are recoverable: --recover"):
        read_recording(bag)
    from mocas_tools.sources import ReadOptions

    recovered = read_recording(bag, options=ReadOptions(recover=True))
    assert recovered.recovery.lost_messages == len(messages) - recovered.recovery.messages > 0
    assert recovered.files == [str(bag / "bag_0.mcap")]


def test_bare_compressed_file_and_message_compression_without_metadata(tmp_path):
    messages = bag_messages(write_mcap(tmp_path / "plain.mcap", signal_topics(T0, 2)))
    plain = read_recording(tmp_path / "plain.mcap").topics
    for compression in ("file", "message"):
        bag = write_rosbag2(tmp_path / compression, messages, compression=compression)
        (bag / "metadata.yaml").unlink()
        (storage_file,) = [p for p in bag.iterdir()]
        recording = read_recording(storage_file)
        assert sorted(recording.topics) == sorted("/" + t for t in plain)
        for topic, payloads in plain.items():
            ours = recording.topics["/" + topic]
            assert [ours.payload(i) for i in range(len(ours))] == [
                payloads.payload(i) for i in range(len(payloads))]
        if compression == "message":
            assert any("compressed per message" in note for note in recording.notes)


@pytest.mark.parametrize("version", [1, 2, 3, 4, 5, 6, 7, 8, 9])
def test_metadata_of_every_version(tmp_path, version):
    """metadata.yaml with only the fields rosbag2 wrote at that version (v1-3: paths
    under the bag's folder name, no QoS; v3+: compression; v5+: files)."""
    messages = bag_messages(write_mcap(tmp_path / "plain.mcap", signal_topics(T0, 2)))
    bag = write_rosbag2(tmp_path / "bag", messages, compression="file" if version >= 3 else None)
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    keep = {"version", "storage_identifier", "relative_file_paths", "duration", "starting_time",
            "message_count", "topics_with_message_count"}
    keep |= {"compression_format", "compression_mode"} if version >= 3 else set()
    keep |= {"files"} if version >= 5 else set()
    keep |= {"custom_data"} if version >= 6 else set()
    keep |= {"ros_distro"} if version >= 8 else set()
    info = {key: value for key, value in info.items() if key in keep}
    info["version"] = version
    if version <= 3:
        info["relative_file_paths"] = [f"bag/{name}" for name in info["relative_file_paths"]]
        for entry in info["topics_with_message_count"]:
            entry["topic_metadata"] = {k: v for k, v in entry["topic_metadata"].items()
                                       if k in ("name", "type", "serialization_format")}
    (bag / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}))
    recording = read_recording(bag, ["sensors/eeg"])
    assert list(recording.topics) == ["/sensors/eeg"]
    assert len(recording.topics["/sensors/eeg"]) == sum(1 for m in messages
                                                        if m[0] == "sensors/eeg")
    described = describe_recording(bag)
    assert {t.name: t.count for t in described.topics}["/sensors/gsr"] == sum(
        1 for m in messages if m[0] == "sensors/gsr")


def test_bad_metadata_is_named(tmp_path):
    messages = bag_messages(write_mcap(tmp_path / "plain.mcap", signal_topics(T0, 1)))
    bag = write_rosbag2(tmp_path / "bag", messages)
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: 9\n")
    with pytest.raises(InputError, match=r"bag/metadata\.yaml: rosbag2 metadata without "
                                         r"'storage_identifier'"):
        read_recording(bag)


@pytest.mark.parametrize("field, value, message", [
    ("message_count", "many", r"topic /sensors/\w+: message_count 'many' is not a whole number"),
    ("files", [{"path": "x", "starting_time": 7, "duration": [1]}], None),  # not read: no error
])
def test_bad_metadata_values_are_named(tmp_path, field, value, message):
    messages = bag_messages(write_mcap(tmp_path / "plain.mcap", signal_topics(T0, 1)))
    bag = write_rosbag2(tmp_path / "bag", messages)
    document = yaml.safe_load((bag / "metadata.yaml").read_text())
    info = document["rosbag2_bagfile_information"]
    if field == "message_count":
        info["topics_with_message_count"][0]["message_count"] = value
    else:
        info[field] = value
    (bag / "metadata.yaml").write_text(yaml.safe_dump(document))
    if message is None:
        assert read_recording(bag).topics
    else:
        with pytest.raises(InputError, match=message):
            describe_recording(bag)


# ------------------------------------------------------------ names, namespaces, definitions

def test_topics_match_with_or_without_the_leading_slash(tmp_path):
    folder = write_folder(tmp_path / "rec", participants=("P01",), trials=(1, 2))
    bag = folder / "recordings" / "P01_T2.mcap"
    write_rosbag2(folder / "recordings" / "P01_T2", bag_messages(bag))
    bag.unlink()
    table = pd.read_csv(folder / "trials.csv")
    table.loc[table.trial == 2, "recording"] = "recordings/P01_T2"
    table.to_csv(folder / "trials.csv", index=False)
    slashed = TEST_SPEC.replace('topic = "sensors/', 'topic = "/sensors/')
    for text in (TEST_SPEC, slashed):
        (tmp_path / "spec.toml").write_text(text)
        data = read_windows(prepare(folder, load_spec(tmp_path / "spec.toml"),
                                    PrepareOptions(rate_hz=TEST_RATE), tmp_path / "out"))
        assert sorted(set(data.meta.trial)) == [1, 2] and len(data) == 2 * 4


def test_namespace_column_picks_one_operators_topics(tmp_path):
    operators = {"operator_a": signal_topics(T0, 4, seed=1), "operator_b": signal_topics(T0, 4, seed=2)}
    messages = []
    for namespace, topics in operators.items():
        plain = write_mcap(tmp_path / f"{namespace}.mcap", topics)
        messages += [(f"{namespace}/{t}", ty, time, data) for t, ty, time, data in
                     bag_messages(plain)]
    messages.sort(key=lambda m: m[2])
    folder = tmp_path / "rec"
    write_rosbag2(folder / "recordings" / "team", messages)
    for namespace in operators:
        shutil.copy(tmp_path / f"{namespace}.mcap", folder / "recordings" / f"{namespace}.mcap")
    row = {"trial": 1, "cameras": 3, "robot_speed": 200, "isa": 0, **{
        c: 1 for c in ("tlx_mental", "tlx_physical", "tlx_temporal", "tlx_performance",
                       "tlx_effort", "tlx_frustration", "sam_valence", "sam_arousal", "score")},
        "workload": "low", "start_ns": T0, "end_ns": T0 + 4 * NS}
    pd.DataFrame([
        {**row, "participant": "A", "recording": "recordings/team", "namespace": "/operator_a"},
        {**row, "participant": "B", "recording": "recordings/team", "namespace": "operator_b"},
        {**row, "participant": "plainA", "recording": "recordings/operator_a.mcap",
         "namespace": ""},
        {**row, "participant": "plainB", "recording": "recordings/operator_b.mcap"},
    ]).to_csv(folder / "trials.csv", index=False)
    (tmp_path / "spec.toml").write_text(TEST_SPEC)
    spec = load_spec(tmp_path / "spec.toml")
    data = read_windows(prepare(folder, spec, PrepareOptions(rate_hz=TEST_RATE), tmp_path / "o"))
    assert_same_windows(data, "A", "plainA")
    assert_same_windows(data, "B", "plainB")
    assert not np.array_equal(data.arrays["eeg"][(data.meta.participant == "A").to_numpy()],
                              data.arrays["eeg"][(data.meta.participant == "B").to_numpy()])
    # Without the namespace the bag's topics are not the spec's: the hint says why.
    table = pd.read_csv(folder / "trials.csv")
    table["namespace"] = ""
    table.to_csv(folder / "trials.csv", index=False)
    with pytest.raises(InputError, match=r"team: missing topic sensors/eeg \(modality 'eeg'.*"
                                         r"and 2 more.*namespace column in trials\.csv"):
        prepare(folder, spec, PrepareOptions(rate_hz=TEST_RATE), tmp_path / "o2")


VECTOR_SPEC = """
name = "vectors"
[modalities.imu]
topic = "imu/accel"
type = "geometry_msgs/msg/Vector3"
elements = [0, 1, 2]
native_rate_hz = 16
target_rate_hz = 16
"""


def test_db3_message_definitions_decode_non_std_types_as_mcap_schemas_do(tmp_path):
    from mcap_ros2.writer import Writer as Ros2Writer

    from rosbag2_fixtures import TYPESTORE

    definition = TYPESTORE.generate_msgdef("geometry_msgs/msg/Vector3", ros_version=2)[0]
    rng = np.random.default_rng(7)
    times = T0 - NS + np.arange(6 * 16) * (NS // 16)
    values = rng.normal(size=(len(times), 3))
    folder = tmp_path / "rec"
    (folder / "recordings").mkdir(parents=True)
    with open(folder / "recordings" / "plain.mcap", "wb") as handle:
        writer = Ros2Writer(handle)
        schema = writer.register_msgdef("geometry_msgs/msg/Vector3", definition)
        for time, (x, y, z) in zip(times, values):
            writer.write_message("imu/accel", schema, {"x": x, "y": y, "z": z}, int(time),
                                 int(time))
        writer.finish()
    write_rosbag2(folder / "recordings" / "iron", bag_messages(folder / "recordings" /
                                                               "plain.mcap"), storage="sqlite3")
    row = {"trial": 1, "cameras": 3, "robot_speed": 200, "isa": 0, **{
        c: 1 for c in ("tlx_mental", "tlx_physical", "tlx_temporal", "tlx_performance",
                       "tlx_effort", "tlx_frustration", "sam_valence", "sam_arousal", "score")},
        "workload": "low", "start_ns": T0, "end_ns": T0 + 4 * NS}
    pd.DataFrame([{**row, "participant": "plain", "recording": "recordings/plain.mcap"},
                  {**row, "participant": "iron", "recording": "recordings/iron"}]
                 ).to_csv(folder / "trials.csv", index=False)
    (tmp_path / "spec.toml").write_text(VECTOR_SPEC)
    data = read_windows(prepare(folder, load_spec(tmp_path / "spec.toml"), PrepareOptions(),
                                tmp_path / "out"))
    assert_same_windows(data, "iron")
    np.testing.assert_allclose(data.arrays["imu"][0, :, 0], values[16], rtol=1e-6)


@pytest.mark.parametrize("variant", ["mcap", "mcap_file", "db3", "db3_message", "mcap_split3",
                                     "db3_split2_file"])
def test_describe_agrees_with_rosbags_reader(tmp_path, variant):
    from rosbags.rosbag2 import Reader

    messages = bag_messages(write_mcap(tmp_path / "plain.mcap", signal_topics(T0, 2)))
    bag = write_rosbag2(tmp_path / "bag", messages, **VARIANTS[variant])
    with Reader(bag) as reader:
        expected = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        start, end = reader.start_time, reader.end_time - 1
    info = describe_recording(bag)
    assert {t.name: (t.type_name, t.count) for t in info.topics} == expected
    assert (info.start_ns, info.end_ns) == (start, end) and info.format == "rosbag2"
    (bag / "metadata.yaml").unlink()   # then from each file's summary or an aggregate query
    bare = describe_recording(bag)
    assert {t.name: (t.type_name, t.count) for t in bare.topics} == expected
    assert (bare.start_ns, bare.end_ns) == (start, end)


@pytest.mark.slow
def test_recovered_bag_gives_the_whole_bags_windows_for_every_mocas_modality(cohort, tmp_path):
    """A cohort bag rewritten in small chunks and cut inside one two thirds in:
    with --recover every kept window of every modality of the shipped spec is
    the whole bag's window, sample for sample."""
    from mcap.reader import make_reader
    from mcap.writer import Writer as McapWriter

    folder = tmp_path / "rec"
    (folder / "recordings").mkdir(parents=True)
    whole = folder / "recordings" / "whole.mcap"
    with open(cohort / "recordings" / "P01_T1.mcap", "rb") as source, open(whole, "wb") as out:
        reader = make_reader(source)
        writer = McapWriter(out, chunk_size=16 * 1024)
        writer.start(profile="ros2", library="awac-tests")
        schemas, channels = {}, {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding,
                                                            schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(channel.topic, "cdr",
                                                               schemas[schema.id])
            writer.add_message(channels[channel.id], message.log_time, message.data,
                               message.publish_time)
        writer.finish()
    with open(whole, "rb") as handle:
        chunks = make_reader(handle).get_summary().chunk_indexes
    chunk = chunks[len(chunks) * 2 // 3]
    (folder / "recordings" / "cut.mcap").write_bytes(
        whole.read_bytes()[:chunk.chunk_start_offset + chunk.chunk_length // 2])
    recordings_folder(folder, cohort, {"whole": ("recordings/whole.mcap", {}),
                                       "cut": ("recordings/cut.mcap", {})})
    data = read_windows(prepare(folder, load_spec("mocas"), PrepareOptions(recover=True),
                                tmp_path / "out"))
    meta = data.meta
    cut, full = meta[meta.participant == "cut"], meta[meta.participant == "whole"]
    assert 0 < len(cut) < len(full)
    position = dict(zip(full.window, full.index))
    for name, array in data.arrays.items():
        for index, window in zip(cut.index, cut.window):
            np.testing.assert_array_equal(array[index], array[position[window]],
                                          err_msg=f"{name} window {window}")
