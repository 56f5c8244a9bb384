"""`awac inspect`: its JSON agrees with independent readers (mcap's own summary
and message iteration; rosbags' rosbag2 reader) on topic names, types, counts,
times and rates; exports and CSVs are reported as they were written; a
recordings folder says which rows point where and what each lacks;
--trials-template writes a trials.csv that prepares; nothing else is written."""

from __future__ import annotations


import numpy as np
import pandas as pd
import pytest
from exports_fixtures import E4_START_S, NS, write_e4_export, write_emotivpro_csv, zip_e4_export
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from bag_fixtures import T0, signal_topics, write_folder, write_mcap
from fixtures import by_name, inspect_json

from awac.cli import main
from mocas_tools.errors import InputError
from mocas_tools.inspect import inspect_paths, rate_hz, write_trials_template
from mocas_tools.sources import TopicInfo
from mocas_tools.spec import load_spec

MOCAS = load_spec("mocas")


def rosbags_truth(bag):
    """rosbags' view of a bag: {topic: (type, count)}, each topic's message times, and
    the reader's (start_time, end_time)."""
    with Reader(bag) as reader:
        expected = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        times = {}
        for connection, timestamp, _ in reader.messages():
            times.setdefault(connection.topic, []).append(timestamp)
        return expected, times, (reader.start_time, reader.end_time)


def test_rate_is_count_minus_one_over_the_topics_own_span():
    assert rate_hz(TopicInfo("t", None, 65, 0, NS)) == 64.0
    assert rate_hz(TopicInfo("t", None, 1, 5, 5)) is None
    assert rate_hz(TopicInfo("t", None, 3, 7, 7)) is None
    assert rate_hz(TopicInfo("t", None, 0)) is None


def test_json_agrees_with_mcaps_own_summary_and_messages(tmp_path, capsys):
    topics = signal_topics(T0, 6, seed=3)
    # A topic that starts late and one with a single message: rates from their own span.
    topics["late/hr"] = ("std_msgs/msg/Float32", T0 + 3 * NS + np.arange(4) * NS, np.ones(4))
    topics["once/tag"] = ("std_msgs/msg/Empty", [T0 + 2 * NS], [{}])
    bags = [write_mcap(tmp_path / "a.mcap", topics),
            write_mcap(tmp_path / "b.mcap", signal_topics(T0, 3, seed=4), use_chunking=False)]
    code, report, _ = inspect_json(capsys, *bags)
    assert code == 0 and [entry["path"] for entry in report["recordings"]] == list(map(str, bags))
    for bag, entry in zip(bags, report["recordings"]):
        with open(bag, "rb") as handle:
            reader = make_reader(handle)
            summary = reader.get_summary()
            first, last = {}, {}
            for _, channel, message in reader.iter_messages(log_time_order=False):
                first.setdefault(channel.topic, message.log_time)
                last[channel.topic] = message.log_time
        statistics = summary.statistics
        expected = {channel.topic: (summary.schemas[channel.schema_id].name,
                                    statistics.channel_message_counts[channel_id])
                    for channel_id, channel in summary.channels.items()}
        got = by_name(entry)
        assert {name: (t["type"], t["count"]) for name, t in got.items()} == expected
        assert entry["start_ns"] == statistics.message_start_time
        assert entry["end_ns"] == statistics.message_end_time
        assert entry["messages"] == statistics.message_count
        duration_ns = statistics.message_end_time - statistics.message_start_time
        for name, topic in got.items():
            assert (topic["start_ns"], topic["end_ns"]) == (first[name], last[name])
            count = topic["count"]
            if count < 2:
                assert topic["rate_hz"] is None
                continue
            assert topic["rate_hz"] == pytest.approx((count - 1) * NS / (last[name] - first[name]),
                                                     rel=1e-12)
            # mcap info's range for this channel: (count - 1) / D .. count / D.
            assert (count - 1) * NS / duration_ns <= topic["rate_hz"] * (1 + 1e-12)
    rates = {name: t["rate_hz"] for name, t in by_name(report["recordings"][0]).items()}
    assert rates["late/hr"] == pytest.approx(1.0) and rates["once/tag"] is None
    assert rates["sensors/bvp"] == pytest.approx(16.0) and rates["sensors/gsr"] == pytest.approx(4.0)


@pytest.mark.parametrize("plugin", [StoragePlugin.MCAP, StoragePlugin.SQLITE3])
def test_json_agrees_with_rosbags_on_a_rosbag2_folder(tmp_path, capsys, plugin):
    store = get_typestore(Stores.ROS2_HUMBLE)
    float32 = store.types["std_msgs/msg/Float32"]
    array = store.types["std_msgs/msg/Float32MultiArray"]
    layout = store.types["std_msgs/msg/MultiArrayLayout"]
    bag = tmp_path / "session"
    with Writer(bag, version=9, storage_plugin=plugin) as writer:
        bvp = writer.add_connection("/biosensors/empatica_e4/bvp", float32.__msgtype__,
                                    typestore=store)
        acc = writer.add_connection("/biosensors/empatica_e4/acc", array.__msgtype__,
                                    typestore=store)
        for i in range(64 * 3):
            writer.write(bvp, T0 + i * (NS // 64),
                         store.serialize_cdr(float32(data=float(i)), float32.__msgtype__))
        for i in range(32 * 2):
            message = array(layout=layout(dim=[], data_offset=0),
                            data=np.array([i, -i, 2.0], dtype=np.float32))
            writer.write(acc, T0 + NS // 2 + i * (NS // 32),
                         store.serialize_cdr(message, array.__msgtype__))
    code, report, _ = inspect_json(capsys, bag)
    (entry,) = report["recordings"]
    expected, times, (start, end) = rosbags_truth(bag)
    got = by_name(entry)
    assert code == 0 and {n: (t["type"], t["count"]) for n, t in got.items()} == expected
    # rosbags' end_time is one ns past the last message; inspect's end is the last message.
    assert (entry["start_ns"], entry["end_ns"]) == (start, end - 1)
    for name, stamps in times.items():
        assert (got[name]["start_ns"], got[name]["end_ns"]) == (min(stamps), max(stamps))
        assert got[name]["rate_hz"] == pytest.approx((len(stamps) - 1) * NS
                                                     / (max(stamps) - min(stamps)))
    assert got["/biosensors/empatica_e4/bvp"]["rate_hz"] == pytest.approx(64.0)


def test_exports_are_reported_as_written(tmp_path, capsys):
    export = write_e4_export(tmp_path / "e4", seconds=30, seed=2)
    archive = zip_e4_export(export, tmp_path / "e4.zip", subfolder="s")
    emotiv = write_emotivpro_csv(tmp_path / "emotiv.csv", seconds=4)
    code, report, _ = inspect_json(capsys, export.folder, archive, emotiv.path)
    folder, zipped, csv = report["recordings"]
    assert code == 0 and (folder["format"], folder["storage"]) == ("e4-export", "folder")
    assert (zipped["format"], zipped["storage"], zipped["compression"]) == (
        "e4-export", "zip", "deflate")
    assert folder["topics"] == zipped["topics"]
    files = {"BVP.csv": "bvp", "EDA.csv": "gsr", "TEMP.csv": "st", "ACC.csv": "acc",
             "HR.csv": "hr", "IBI.csv": "ibi", "tags.csv": "tag"}
    for file, topic in files.items():
        written, got = export.streams[file], by_name(folder)[f"biosensors/empatica_e4/{topic}"]
        assert got["count"] == len(written.time_ns), file
        assert (got["start_ns"], got["end_ns"]) == (written.time_ns[0], written.time_ns[-1])
    assert by_name(folder)["biosensors/empatica_e4/bvp"]["rate_hz"] == 64.0
    assert by_name(folder)["biosensors/empatica_e4/hr"]["start_ns"] == (E4_START_S + 10) * NS
    assert folder["start"] == "2019-06-11T19:03:45.000000000Z"
    assert folder["duration_s"] == pytest.approx(30 - 1 / 64)
    assert csv["format"] == "emotivpro-csv"
    for stream, rate in (("eeg", 128.0), ("pow", 8.0), ("met", 2.0)):
        got = by_name(csv)[f"biosensors/emotiv_insight/{stream}"]
        assert got["count"] == len(emotiv.streams[stream].time_ns)
        assert got["rate_hz"] == pytest.approx(rate, rel=1e-5)
    assert "declared rates: eeg 128 Hz, pow 8 Hz, pm 2 Hz" in csv["notes"]


def test_recordings_folder_rows_lacks_and_a_missing_recording(tmp_path, capsys):
    folder = write_folder(tmp_path / "rec")
    table = pd.read_csv(folder / "trials.csv")
    table.loc[3, "recording"] = "recordings/gone.mcap"
    table.to_csv(folder / "trials.csv", index=False)
    spec = folder / "spec.toml"
    spec.write_text('[modalities.bvp]\ntopic = "sensors/bvp"\ntype = "std_msgs/msg/Float32"\n'
                    'native_rate_hz = 16\n[modalities.ear]\ntopic = "webcam/ear"\n'
                    'type = "std_msgs/msg/Float32MultiArray"\nelements = [0, 1, 2]\n'
                    'native_rate_hz = 30\n')
    code, report, err = inspect_json(capsys, folder, options=("--spec", str(spec)))
    assert code == 2 and "problem(s)" in err and "gone.mcap: recording does not exist" in err
    (entry,) = report["folders"]
    assert entry["rows"] == 4 and entry["spec"] == "spec"
    rows = {item["recording"]: item for item in entry["recordings"]}
    assert rows["recordings/P01_T1.mcap"]["rows"] == [2]
    assert rows["recordings/P01_T1.mcap"]["lacks"] == ["webcam/ear"]
    assert rows["recordings/P01_T1.mcap"]["fails"] == ["webcam/ear"]   # prepare would refuse it
    assert rows["recordings/gone.mcap"]["problems"] == [
        f"{folder / 'recordings/gone.mcap'}: recording does not exist"]
    assert rows["recordings/gone.mcap"]["lacks"] is None
    assert len(report["recordings"]) == 3          # the three that exist, once each
    code = main(["inspect", str(folder), "--spec", str(spec)])
    text = capsys.readouterr().out
    assert "row(s) 2 -> recordings/P01_T1.mcap: lacks webcam/ear" in text
    assert "row(s) 5 -> recordings/gone.mcap:" in text and "does not exist" in text


def test_several_sources_in_a_row_are_checked_together(tmp_path, capsys):
    folder = tmp_path / "rec"
    write_e4_export(folder / "e4", seconds=20)
    write_emotivpro_csv(folder / "emotiv.csv", seconds=4)
    pd.DataFrame([{"participant": "P01", "trial": 1, "recording": "e4;emotiv.csv",
                   "start_ns": 0, "end_ns": 1, "workload": "low"}]).to_csv(
        folder / "trials.csv", index=False)
    code, report, _ = inspect_json(capsys, folder)
    (item,) = report["folders"][0]["recordings"]
    assert item["paths"] == [str(folder / "e4"), str(folder / "emotiv.csv")]
    assert item["lacks"] == ["biosensors/webcam/ear", "biosensors/webcam/expression"]
    # the trial at 0..1 ns lies before both recordings; prepare would refuse the row
    (problem,) = report["folders"][0]["problems"]
    assert code == 2 and problem["row"] == 2 and "before the recording starts" in problem["problem"]


def test_trials_template_prepares_once_filled_in(tmp_path, capsys):
    folder = tmp_path / "rec"
    write_e4_export(folder / "a", seconds=20)
    write_e4_export(folder / "b", seconds=30, start_s=E4_START_S + 100, seed=1)
    template = folder / "trials.csv"
    assert main(["inspect", str(folder), "--trials-template", str(template), "--quiet"]) == 0
    table = pd.read_csv(template)
    assert table["recording"].tolist() == ["a", "b"]
    assert table["start_ns"].tolist() == [E4_START_S * NS, (E4_START_S + 100) * NS]
    assert table["end_ns"].tolist() == [(E4_START_S + 20) * NS - NS // 64,
                                        (E4_START_S + 130) * NS - NS // 64]
    table["participant"], table["trial"], table["workload"] = "P01", [1, 2], ["low", "high"]
    table["start_ns"] += 12 * NS               # once HR has started (10 s in)
    table["end_ns"] = table["start_ns"] + 6 * NS
    table.to_csv(template, index=False)
    assert main(["prepare", str(folder), "--spec", "e4", "--root", str(tmp_path / "root"),
                 "--quiet"]) == 0
    with pytest.raises(InputError, match="exists; the template is written only to a new file"):
        write_trials_template(inspect_paths([folder / "a"], MOCAS), template)
    with pytest.raises(InputError, match="not inside"):
        write_trials_template(inspect_paths([folder / "a"], MOCAS), tmp_path / "x" / "t.csv")


def test_inspect_writes_nothing_and_stdout_is_the_report(tmp_path, capsys, monkeypatch):
    write_e4_export(tmp_path / "e4", seconds=10)
    monkeypatch.chdir(tmp_path)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    capsys.readouterr()
    assert main(["inspect", "e4"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("Path:        e4\nFormat:      e4-export (storage folder")
    assert "biosensors/empatica_e4/bvp" in out and "64 Hz" in out
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before


def test_bad_paths(tmp_path, capsys):
    code = main(["inspect", str(tmp_path / "nowhere")])
    assert code == 2 and "nowhere: does not exist" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["inspect", str(tmp_path / "empty")]) == 2
    assert "holds no recording this toolkit reads" in capsys.readouterr().err
    (tmp_path / "notes.txt").write_text("hello")
    code, report, err = inspect_json(capsys, tmp_path / "notes.txt")
    assert code == 2 and "not a recording this toolkit reads" in report["recordings"][0]["error"]
    assert len(err.strip().splitlines()) == 1
    assert main(["inspect", str(tmp_path / "notes.txt"), "--spec", "husformer_csv"]) == 2
    assert "a windowed-CSV spec names no topics" in capsys.readouterr().err


def test_a_truncated_bag_is_counted_to_its_damage_and_says_so(tmp_path, capsys):
    whole = write_mcap(tmp_path / "whole.mcap", signal_topics(T0, 4), chunk_size=1500)
    data = whole.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) // 2])
    code, report, _ = inspect_json(capsys, cut)
    entry = report["recordings"][0]
    assert code == 0 and 0 < entry["messages"] < sum(
        topic["count"] for topic in inspect_json(capsys, whole)[1]["recordings"][0]["topics"])
    assert [note for note in entry["notes"] if "cut.mcap: corrupt or truncated at byte" in note
            and note.endswith("counted are the messages before it")]


@pytest.mark.parametrize("variant", [
    {"splits": 3}, {"compression": "storage"}, {"compression": "message"},
    {"compression": "file"}, {"storage": "sqlite3", "splits": 2},
    {"storage": "sqlite3", "compression": "file"}])
def test_json_agrees_with_rosbags_on_split_and_compressed_bags(tmp_path, capsys, variant):
    from rosbag2_fixtures import bag_messages, write_rosbag2

    topics = signal_topics(T0, 4, seed=5)
    topics["late/hr"] = ("std_msgs/msg/Float32", T0 + 2 * NS + np.arange(3) * NS, np.ones(3))
    messages = bag_messages(write_mcap(tmp_path / "plain.mcap", topics))
    bag = write_rosbag2(tmp_path / "bag", messages, **variant)
    code, report, _ = inspect_json(capsys, bag)
    (entry,) = report["recordings"]
    expected, times, _ = rosbags_truth(bag)
    got = by_name(entry)
    assert code == 0 and {n: (t["type"], t["count"]) for n, t in got.items()} == expected
    assert entry["start_ns"] == min(map(min, times.values()))
    file_compressed = variant.get("compression") == "file"
    if not file_compressed:
        assert entry["end_ns"] == max(map(max, times.values()))
    for name, stamps in times.items():
        span = max(stamps) - min(stamps)
        if file_compressed:   # no index to read inside a compressed file: over the recording
            assert got[name]["rate_span"] == "recording" and got[name]["start_ns"] is None
            continue
        assert (got[name]["start_ns"], got[name]["end_ns"]) == (min(stamps), max(stamps))
        assert got[name]["rate_hz"] == pytest.approx((len(stamps) - 1) * NS / span)
        assert got[name]["rate_span"] == "topic"


def test_a_rows_namespace_is_where_its_spec_topics_are_looked_for(tmp_path, capsys):
    topics = {f"/operator_{name}/{topic}": entry for name in ("a", "b")
              for topic, entry in signal_topics(T0, 2, seed=1).items()}
    del topics["/operator_b/sensors/gsr"]
    folder = tmp_path / "rec"
    write_mcap(folder / "team.mcap", topics)
    pd.DataFrame([{"participant": p, "trial": 1, "recording": "team.mcap", "namespace": space,
                   "start_ns": T0, "end_ns": T0 + NS, "workload": "low"}
                  for p, space in (("A", "operator_a"), ("B", "/operator_b/"))]).to_csv(
        folder / "trials.csv", index=False)
    spec = folder / "spec.toml"
    spec.write_text("\n".join(f'[modalities.{n}]\ntopic = "sensors/{n}"\n'
                              f'type = "std_msgs/msg/Float32"\nnative_rate_hz = 4'
                              for n in ("bvp", "gsr")) + "\n")
    code, report, _ = inspect_json(capsys, folder, options=("--spec", str(spec)))
    lacks = {item["namespace"]: item["lacks"] for item in report["folders"][0]["recordings"]}
    assert lacks == {"operator_a": [], "/operator_b/": ["operator_b/sensors/gsr"]}
    assert code == 2 and report["folders"][0]["problems"] == []   # the lack, not the rows
