"""awac simulate: the synthetic cohort, its bags, tables and truth."""

from __future__ import annotations

import io
import json
import math
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from fixtures import make_tiny_cohort
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2.decoder import DecoderFactory
from scipy import signal as sps

from mocas_tools import artifacts, ros2_cdr
from mocas_tools.errors import InputError
from mocas_tools.synthetic import cohort as cohort_module
from mocas_tools.synthetic import model
from mocas_tools.synthetic import write as synthetic_write
from mocas_tools.synthetic.check import quick_classifier_check, window_features
from mocas_tools.synthetic.params import MOCAS_CONDITIONS, TINY, preset_params
from mocas_tools.synthetic.signals import trial_streams

REPO = Path(__file__).resolve().parents[1]

# What a user of the recordings expects, written out here rather than imported,
# so the test does not share the generator's own tables.
EXPECTED_TOPICS = {
    "biosensors/empatica_e4/bvp": ("std_msgs/msg/Float32", 64.0),
    "biosensors/empatica_e4/gsr": ("std_msgs/msg/Float32", 4.0),
    "biosensors/empatica_e4/st": ("std_msgs/msg/Float32", 4.0),
    "biosensors/empatica_e4/acc": ("std_msgs/msg/Float32MultiArray", 32.0),
    "biosensors/empatica_e4/hr": ("std_msgs/msg/Float32", 1.0),
    "biosensors/empatica_e4/ibi": ("std_msgs/msg/Float32", None),
    "biosensors/empatica_e4/tag": ("std_msgs/msg/Empty", None),
    "biosensors/emotiv_insight/eeg": ("std_msgs/msg/Float32MultiArray", 128.0),
    "biosensors/emotiv_insight/pow": ("std_msgs/msg/Float32MultiArray", 8.0),
    "biosensors/emotiv_insight/met": ("std_msgs/msg/Float32MultiArray", 2.0),
    "biosensors/webcam/ear": ("std_msgs/msg/Float32MultiArray", 30.0),
    "biosensors/webcam/expression": ("std_msgs/msg/Float32MultiArray", 30.0),
}
WIDTHS = {"acc": 3, "eeg": 8, "pow": 25, "met": 7, "ear": 3, "expression": 8}
TRIALS_COLUMNS = ["participant", "trial", "cameras", "robot_speed", "isa", "tlx_mental",
                  "tlx_physical", "tlx_temporal", "tlx_performance", "tlx_effort",
                  "tlx_frustration", "sam_valence", "sam_arousal", "score", "workload",
                  "recording", "start_ns", "end_ns"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return make_tiny_cohort(tmp_path_factory.mktemp("sim") / "tiny", seed=1)


def _files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != "manifest.json"}


def _mcap_messages(path: Path) -> list[tuple[str, int, bytes]]:
    with open(path, "rb") as stream:
        return [(channel.topic, message.log_time, message.data)
                for _, channel, message in make_reader(stream).iter_messages(log_time_order=False)]


# ------------------------------------------------------------------ determinism

@pytest.mark.slow
def test_same_seed_gives_byte_identical_cohort_and_another_seed_does_not(tiny, tmp_path):
    again = make_tiny_cohort(tmp_path / "again", seed=1)
    first, second = _files(tiny), _files(again)
    assert sorted(first) == sorted(second)
    assert any(name.endswith(".mcap") for name in first)
    for name in first:
        assert first[name] == second[name], f"{name} differs between two runs with seed 1"
    other = make_tiny_cohort(tmp_path / "other", seed=2, participants=1)
    assert other.joinpath("recordings/P01_T1.mcap").read_bytes() != first["recordings/P01_T1.mcap"]


@pytest.mark.slow
def test_a_participant_does_not_depend_on_cohort_size(tiny, tmp_path):
    small = make_tiny_cohort(tmp_path / "small", seed=1, participants=2)
    for name in ("P01_T1", "P02_T3"):
        assert (small / f"recordings/{name}.mcap").read_bytes() == (tiny / f"recordings/{name}.mcap").read_bytes()


# ---------------------------------------------- what plain mcap code sees in it

def test_plain_mcap_reader_lists_topics_with_counts_near_rate_times_duration(tiny):
    truth = json.loads((tiny / "truth.json").read_text())
    generator = truth["generator"]
    bag_s = generator["prep_s"] + generator["trial_s"] + generator["post_s"]
    bags = sorted((tiny / "recordings").glob("*.mcap"))
    assert len(bags) == 5 * 3
    for bag in bags:
        with open(bag, "rb") as stream:
            summary = make_reader(stream).get_summary()
        topics = {channel.topic: channel for channel in summary.channels.values()}
        assert set(topics) == set(EXPECTED_TOPICS)
        counts = summary.statistics.channel_message_counts
        for topic, (msg_type, rate) in EXPECTED_TOPICS.items():
            channel = topics[topic]
            assert channel.message_encoding == "cdr"
            schema = summary.schemas[channel.schema_id]
            assert (schema.name, schema.encoding) == (msg_type, "ros2msg")
            count = counts[channel.id]
            if rate is not None:
                assert abs(count - rate * bag_s) <= 0.01 * rate * bag_s, (bag.name, topic, count)
            elif topic.endswith("/ibi"):
                assert 40 / 60 * bag_s <= count <= 110 / 60 * bag_s  # one per beat
            else:
                assert count == 2  # tag: trial start and end


@pytest.mark.slow
def test_plain_mcap_ros2_decoder_decodes_every_message(tiny):
    bag = tiny / "recordings/P01_T1.mcap"
    values: dict[str, list] = {topic: [] for topic in EXPECTED_TOPICS}
    with open(bag, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for schema, channel, _, decoded in reader.iter_decoded_messages():
            assert schema.name == EXPECTED_TOPICS[channel.topic][0]
            values[channel.topic].append(getattr(decoded, "data", None))
    short = {topic.rsplit("/", 1)[1]: data for topic, data in values.items()}
    for name, width in WIDTHS.items():
        assert {len(row) for row in short[name]} == {width}, name
    eeg = np.asarray(short["eeg"])
    assert np.all(np.diff(eeg[:, 0]) % 128 == 1)                 # COUNTER
    assert 3900 < eeg[:, 2:7].mean() < 4400                     # the Emotiv's raw offset
    assert np.all(np.asarray(short["gsr"]) > 0)
    assert 30 < np.mean(short["st"]) < 35
    assert 50 < np.mean(short["hr"]) < 110
    assert np.all((np.asarray(short["ibi"]) > 0.4) & (np.asarray(short["ibi"]) < 1.5))
    ear = np.asarray(short["ear"])
    assert 0.2 < np.median(ear[:, 2]) < 0.32 and ear[:, 2].min() < 0.16  # open eyes, and blinks
    np.testing.assert_allclose(np.asarray(short["expression"]).sum(axis=1), 1.0, atol=1e-5)
    assert np.all(np.asarray(short["pow"]) > 0)


def test_band_powers_agree_with_the_eeg_they_come_from(tiny):
    eeg_times, eeg, pow_times, powers = [], [], [], []
    with open(tiny / "recordings/P02_T2.mcap", "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages(
                topics=["biosensors/emotiv_insight/eeg", "biosensors/emotiv_insight/pow"]):
            if channel.topic.endswith("eeg"):
                eeg_times.append(message.log_time)
                eeg.append(decoded.data[2:7])
            else:
                pow_times.append(message.log_time)
                powers.append(decoded.data)
    eeg_times, eeg = np.asarray(eeg_times), np.asarray(eeg, dtype=np.float64)
    for k in (40, 100):  # after the first 2 s, the window lies inside the bag
        end = np.searchsorted(eeg_times, pow_times[k], side="right")
        freqs, psd = sps.welch(eeg[end - 256:end].T, fs=128, nperseg=128)
        theta = psd[:, (freqs >= 4) & (freqs < 8)].mean(axis=1)
        alpha = psd[:, (freqs >= 8) & (freqs < 12)].mean(axis=1)
        reported = np.asarray(powers[k]).reshape(5, 5)
        np.testing.assert_allclose(reported[:, 0], theta, rtol=2e-3)
        np.testing.assert_allclose(reported[:, 1], alpha, rtol=2e-3)


# --------------------------------------------------------------- trials and truth

def test_trials_csv_columns_and_values(tiny):
    trials = pd.read_csv(tiny / "trials.csv")
    assert list(trials.columns) == TRIALS_COLUMNS
    assert len(trials) == 15 and trials["participant"].nunique() == 5
    assert trials["isa"].between(-2, 2).all()
    for column in TRIALS_COLUMNS[5:11]:
        assert trials[column].between(1, 7).all(), column
    assert trials["sam_valence"].between(-4, 4).all() and trials["sam_arousal"].between(-4, 4).all()
    assert set(trials["workload"]) == {"low", "medium", "high"}
    assert trials["cameras"].between(1, 5).all() and trials["robot_speed"].isin([100, 200, 300]).all()
    assert (trials["end_ns"] - trials["start_ns"] == 20 * 10**9).all()
    for _, rows in trials.groupby("participant"):
        assert sorted(rows["trial"]) == [1, 2, 3]
        assert len(set(zip(rows["cameras"], rows["robot_speed"], strict=True))) == 3
    # The trial's span lies inside its bag, after the preparation, and the
    # E4 tag marks it.
    for row in trials.head(4).itertuples():
        messages = _mcap_messages(tiny / row.recording)
        first = min(t for _, t, _ in messages)
        last = max(t for _, t, _ in messages)
        assert first < row.start_ns - 10**9 and row.end_ns <= last
        assert sorted(t for topic, t, _ in messages if topic.endswith("/tag")) == [row.start_ns, row.end_ns]


def test_truth_json_holds_parameters_and_derived_optima(tiny):
    truth = json.loads((tiny / "truth.json").read_text())
    assert truth["preset"] == "tiny" and truth["seed"] == 1
    assert truth["generator"]["participants"] == 5
    assert len(truth["participants"]) == 5
    for person in truth["participants"]:
        for key in ("participant", "cwl_offset", "optimum_latent", "width_latent", "isa_bias", "isa_mode"):
            assert key in person
    for scale in ("latent", "subjective", "objective"):
        assert set(truth[scale]) == {"mu", "sigma", "cwl_per_camera"}
        assert all(math.isfinite(v) for v in truth[scale].values())
    assert -2 < truth["subjective"]["mu"] < 2 and 0 < truth["objective"]["mu"] < 2
    assert len(truth["trials"]) == 15


def test_derived_scales_follow_from_the_latent_model():
    params = preset_params("default")
    people = model.make_participants(params, seed=3)
    summary = model.truth_summary(params, people)
    # Objective: 0 at the easiest, 2 at the hardest condition, linear between.
    span = params.latent_max - params.latent_min
    assert summary["objective"]["cwl_per_camera"] == pytest.approx(2 * params.latent_per_camera / span)
    assert model.objective_level(params, params.latent_min) == 0.0
    assert model.objective_level(params, params.latent_max) == pytest.approx(2.0)
    # Subjective: the expected (rounded, clipped) ISA is monotone and centred.
    isa = [model.expected_isa(params, latent) for latent in np.linspace(0, 6, 25)]
    assert np.all(np.diff(isa) > 0) and isa[0] > -2 and isa[-1] < 2
    assert model.expected_isa(params, params.isa_center) == pytest.approx(0.0, abs=1e-9)
    # A Monte Carlo of the answer model agrees with the closed form.
    rng = np.random.default_rng(0)
    latent = summary["latent"]["mu"]
    answers = np.clip(np.round(params.isa_slope * (latent - params.isa_center)
                               + rng.normal(0, params.isa_bias_sd, 200_000)
                               + rng.normal(0, params.isa_noise_sd, 200_000)), -2, 2)
    assert answers.mean() == pytest.approx(summary["subjective"]["mu"], abs=0.01)


def test_conditions_classes_and_false_isa_share():
    params = preset_params("default", participants=10, false_isa_share=0.3)
    classes = [params.workload_class(c, v) for c, v in MOCAS_CONDITIONS]
    assert sorted(classes.count(name) for name in ("low", "medium", "high")) == [3, 3, 3]
    assert params.workload_class(1, 100) == "low" and params.workload_class(5, 300) == "high"
    latents = [[params.condition_latent(c, v) for v in (100, 200, 300)] for c in range(1, 6)]
    assert np.all(np.diff(latents, axis=0) > 0) and np.all(np.diff(latents, axis=1) > 0)
    people = model.make_participants(params, seed=4)
    assert sum(person.isa_mode != "honest" for person in people) == 3
    plans = model.plan_trials(params, 4, people)
    orders = {tuple(p.condition_index for p in plans if p.participant is person) for person in people}
    assert len(orders) > 1  # each participant has an own random order
    for plan in plans:
        trace = model.latent_trace(params, 4, plan)
        isa = model.answers(params, 4, plan, trace)["isa"]
        if plan.participant.isa_mode == "zero":
            assert isa == 0


def test_latent_drift_and_offsets_move_the_trial_mean():
    params = preset_params("default")
    people = model.make_participants(params, seed=5)
    plans = model.plan_trials(params, 5, people)
    offsets = np.array([[model.latent_trace(params, 5, p).trial_mean_latent
                         - params.condition_latent(p.cameras, p.robot_speed) for p in plans
                         if p.participant is person] for person in people])
    # Offsets differ between people far more than the drift moves one person's trials.
    assert offsets.mean(axis=1).std() > 2 * offsets.std(axis=1).mean()
    assert offsets.std(axis=1).mean() > 0.01


def test_dropouts_and_artefacts_are_switchable():
    params = preset_params("default", participants=1).replace(dropout_probability=1.0,
                                                              motion_artifacts_per_min=6.0)
    people = model.make_participants(params, 6)
    plan = model.plan_trials(params, 6, people)[0]
    streams, events = trial_streams(params, 6, plan, model.latent_trace(params, 6, plan))
    assert {gap["device"] for gap in events["dropouts"]} == {"e4", "emotiv", "webcam"}
    assert events["motion_artifacts"]
    for gap in events["dropouts"]:
        prefix = {"e4": "biosensors/empatica_e4/bvp", "emotiv": "biosensors/emotiv_insight/eeg",
                  "webcam": "biosensors/webcam/ear"}[gap["device"]]
        times = streams[prefix].times_ns
        assert not np.any((times >= gap["start_ns"]) & (times < gap["end_ns"]))
        assert np.diff(times).max() >= 0.9e9
    clean, clean_events = trial_streams(TINY, 6, *_first_tiny_plan_and_trace())
    assert clean_events == {"dropouts": [], "motion_artifacts": []}
    eeg = clean["biosensors/emotiv_insight/eeg"].times_ns
    assert np.diff(eeg).max() < 0.01e9


def _first_tiny_plan_and_trace():
    people = model.make_participants(TINY, 6)
    plan = model.plan_trials(TINY, 6, people)[0]
    return plan, model.latent_trace(TINY, 6, plan)


# ------------------------------------------------------------------------- db3

@pytest.mark.slow
def test_db3_bags_are_readable_with_sqlite3_and_carry_the_mcap_payloads(tiny, tmp_path):
    yaml = pytest.importorskip("yaml")  # PyYAML comes with lightning

    out = make_tiny_cohort(tmp_path / "db3", seed=1, bag_format="db3", participants=1)
    trials = pd.read_csv(out / "trials.csv")
    assert trials["recording"].iloc[0] == "recordings/P01_T1"
    for name in ("P01_T1", "P01_T3"):
        folder = out / "recordings" / name
        metadata = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert metadata["storage_identifier"] == "sqlite3" and metadata["version"] == 4
        assert metadata["relative_file_paths"] == [f"{name}_0.db3"]
        connection = sqlite3.connect(folder / f"{name}_0.db3")
        columns = {table: [row[1] for row in connection.execute(f"PRAGMA table_info({table})")]
                   for table in ("topics", "messages")}
        assert columns == {"topics": ["id", "name", "type", "serialization_format", "offered_qos_profiles"],
                           "messages": ["id", "topic_id", "timestamp", "data"]}
        topics = dict(connection.execute("SELECT id, name FROM topics"))
        types = dict(connection.execute("SELECT name, type FROM topics"))
        assert types == {topic: msg_type for topic, (msg_type, _) in EXPECTED_TOPICS.items()}
        rows = [(topics[topic_id], timestamp, bytes(data)) for topic_id, timestamp, data in
                connection.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id")]
        connection.close()
        assert rows == _mcap_messages(tiny / f"recordings/{name}.mcap")
        assert metadata["message_count"] == len(rows)
        assert metadata["starting_time"]["nanoseconds_since_epoch"] == rows[0][1]
        counted = {entry["topic_metadata"]["name"]: entry["message_count"]
                   for entry in metadata["topics_with_message_count"]}
        assert sum(counted.values()) == len(rows)
        assert all(entry["topic_metadata"]["serialization_format"] == "cdr"
                   for entry in metadata["topics_with_message_count"])
    again = make_tiny_cohort(tmp_path / "db3-again", seed=1, bag_format="db3", participants=1)
    assert _files(again) == _files(out)  # sqlite files, metadata and tables: byte-identical


# ------------------------------------------------------------------------- CDR

def test_cdr_encoder_round_trips_through_mcap_ros2():
    rng = np.random.default_rng(0)
    scalars = rng.normal(size=5).astype(np.float32)
    rows = rng.normal(size=(4, 25)).astype(np.float32)
    buffer = io.BytesIO()
    writer = Writer(buffer)
    writer.start(profile="ros2")
    ids = {}
    for msg_type in (ros2_cdr.FLOAT32, ros2_cdr.FLOAT32_MULTI_ARRAY, ros2_cdr.EMPTY):
        schema = writer.register_schema(msg_type, "ros2msg", ros2_cdr.MSG_DEFINITIONS[msg_type].encode())
        ids[msg_type] = writer.register_channel(msg_type, "cdr", schema)
    encoded = {ros2_cdr.FLOAT32: ros2_cdr.float32_encode(scalars),
               ros2_cdr.FLOAT32_MULTI_ARRAY: ros2_cdr.float32_multi_array_encode(rows),
               ros2_cdr.EMPTY: ros2_cdr.empty_encode(2)}
    assert [payloads.shape[1] for payloads in encoded.values()] == [8, 16 + 4 * 25, 5]
    for msg_type, payloads in encoded.items():
        for payload in payloads:
            writer.add_message(ids[msg_type], 0, payload.tobytes(), 0)
    writer.finish()
    buffer.seek(0)
    decoded: dict[str, list] = {key: [] for key in encoded}
    for schema, _, _, message in make_reader(buffer, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
        decoded[schema.name].append(message)
    assert [m.data for m in decoded[ros2_cdr.FLOAT32]] == scalars.tolist()
    np.testing.assert_array_equal([m.data for m in decoded[ros2_cdr.FLOAT32_MULTI_ARRAY]], rows)
    assert len(decoded[ros2_cdr.EMPTY]) == 2


# ------------------------------------------------------ learnable, not trivial

@pytest.fixture(scope="module")
def features(tiny) -> pd.DataFrame:
    return window_features(tiny, window_s=5.0)


@pytest.mark.slow
def test_physiology_moves_with_workload_within_participants(features):
    # Columns: f0 heart rate, f3 acc std, f4.. log band powers (AF3 theta = f4,
    # Pz alpha = f4 + 2*5 + 1 = f15), f29..f35 metrics (stress f32), f37 blinks.
    means = features.groupby(["participant", "label"]).mean()
    high_minus_low = (means.xs(2, level="label") - means.xs(0, level="label")).mean()
    assert high_minus_low["f0"] > 1.0          # heart rate up (bpm)
    assert high_minus_low["f4"] > 0.0          # frontal theta up
    assert high_minus_low["f15"] < 0.0         # parietal alpha down
    assert high_minus_low["f32"] > 0.05        # Emotiv stress up
    assert high_minus_low["f33"] < -0.05       # Emotiv relaxation down
    assert high_minus_low["f37"] < 0.0         # fewer blinks
    assert high_minus_low["f3"] > 0.0          # more mouse movement


@pytest.mark.slow
def test_quick_check_is_above_chance_and_below_perfect(tiny):
    scores = quick_classifier_check(tiny, window_s=5.0)
    assert scores["windows"] == 5 * 3 * 4
    assert scores["chance_accuracy"] == pytest.approx(1 / 3)
    assert 0.36 < scores["macro_f1_participant_grouped"] < 0.95
    assert scores["macro_f1_window_level"] > scores["macro_f1_participant_grouped"]
    assert scores["macro_f1_window_level"] < 0.99


# ------------------------------------------------------------------ CLI, errors

def _awac(*arguments: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "awac", *arguments], cwd=cwd, capture_output=True,
                          text=True, timeout=120, env=None)


@pytest.mark.slow
def test_cli_writes_an_artifact_prints_its_path_and_reuses_it(tmp_path, capsys):
    from awac.cli import main
    from mocas_tools.progress import set_quiet

    # In-process (the subprocess tests below cover the real entry point): the
    # heavy imports are already loaded here.
    arguments = ["simulate", "--preset", "tiny", "--participants", "1", "--seed", "3",
                 "--root", str(tmp_path)]
    try:
        assert main(arguments + ["--quiet"]) == 0
        path = Path(capsys.readouterr().out.strip().splitlines()[-1])
        assert path.parent == tmp_path / "datasets" and path.name.startswith("cohort-tiny-")
        manifest = artifacts.verify(path, "simulate")
        assert manifest["params"]["seed"] == 3 and manifest["info"]["trials"] == 3
        assert {"trials.csv", "truth.json", "recordings/P01_T1.mcap"} <= set(manifest["files"])
        assert main(arguments) == 0
        again = capsys.readouterr()
        assert again.out.strip().splitlines()[-1] == str(path)
        assert "reusing" in again.err
    finally:
        set_quiet(False)


@pytest.mark.slow
def test_cli_entry_point_prints_the_path_last(tmp_path):
    out = tmp_path / "cohort"
    result = _awac("simulate", "--preset", "tiny", "--participants", "1", "--seed", "3",
                   "--out", str(out), "--quiet", cwd=REPO)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().splitlines()[-1] == str(out)
    assert artifacts.verify(out, "simulate")["info"]["trials"] == 3


@pytest.mark.parametrize("arguments, needle", [  # a process each: one in make test-fast
    (["--preset", "huge"], "preset 'huge'"),
    pytest.param(["--preset", "tiny", "--format", "bag"], "--format bag", marks=pytest.mark.slow),
    pytest.param(["--preset", "tiny", "--participants", "0"], "participants=0",
                 marks=pytest.mark.slow),
    pytest.param(["--preset", "tiny", "--false-isa-share", "1.5"], "false_isa_share=1.5",
                 marks=pytest.mark.slow),
])
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, arguments, needle):
    result = _awac("simulate", *arguments, "--root", str(tmp_path), cwd=REPO)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], result.stderr
    assert not (tmp_path / "datasets").exists() or not any((tmp_path / "datasets").iterdir())


def test_out_never_replaces_a_foreign_folder(tmp_path):
    precious = tmp_path / "mine"
    precious.mkdir()
    (precious / "thesis.tex").write_text("keep me")
    with pytest.raises(InputError, match="refusing to replace"):
        cohort_module.build_cohort(out=precious, preset="tiny", seed=1, participants=1)
    assert (precious / "thesis.tex").read_text() == "keep me"


def test_failed_generation_leaves_no_artifact(tmp_path, monkeypatch):
    calls = []

    def failing_write(path, bag):
        calls.append(path)
        if len(calls) == 2:
            raise RuntimeError("disk full")
        path.write_bytes(b"partial")

    monkeypatch.setattr(synthetic_write, "mcap_write", failing_write)
    out = tmp_path / "cohort"
    with pytest.raises(RuntimeError):
        cohort_module.build_cohort(out=out, preset="tiny", seed=1, participants=1)
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_preset_errors_name_the_value():
    with pytest.raises(InputError, match="huge"):
        preset_params("huge")
    with pytest.raises(InputError, match="condition"):
        preset_params("tiny", conditions=((6, 100),))
