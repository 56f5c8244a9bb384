"""Saved models, predictors (ONNX Runtime and torch), streaming, and the model
zoo's machinery on a temporary registry with a tiny random model."""

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from fixtures import one_torch_thread

from awac.cli import main
from husformer import Husformer, HusformerConfig, load_pretrained, zoo
from husformer.export import FORMAT, load_model, save_model
from husformer.inference import Predictor
from mocas_tools.errors import InputError

TINY = [{"name": "eeg", "channels": 2, "samples": 16, "rate_hz": 16.0},
        {"name": "gsr", "channels": 1, "samples": 4, "rate_hz": 4.0},
        {"name": "ear", "channels": 3, "samples": 8, "rate_hz": 8.0}]


one_thread = pytest.fixture(autouse=True)(one_torch_thread)


def _tiny_model(seed=0):
    torch.manual_seed(seed)
    model = Husformer(HusformerConfig(modalities=TINY, width=8, heads=2, layers=2)).eval()
    model.set_normalisation({m["name"]: (np.linspace(1, 2, m["channels"]),
                                         np.linspace(0.5, 3, m["channels"])) for m in TINY})
    return model


def _windows(batch, seed=0):
    rng = np.random.default_rng(seed)
    return {m["name"]: (1 + 2 * rng.standard_normal((batch, m["channels"], m["samples"])))
            .astype(np.float32) for m in TINY}


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A fold artifact holding the tiny model (loading by path verifies it)."""
    from mocas_tools.artifacts import build, plan

    artifact = plan(tmp_path_factory.mktemp("folds"), "fold_0", "fit-apm-fold", 1, {"seed": 0})
    return build(artifact, lambda writer: save_model(writer.folder / "model.pt", _tiny_model()))


@pytest.fixture(scope="module")
def onnx_predictor(saved):
    return load_pretrained(saved / "model.pt", backend="onnx")


def test_saved_file_is_plain_and_round_trips(saved):
    checkpoint = torch.load(saved / "model.pt", weights_only=True)
    assert checkpoint["format"] == FORMAT and checkpoint["format_version"] == 2
    assert checkpoint["architecture"] == "husformer"
    assert checkpoint["config"]["modalities"][0]["rate_hz"] == 16.0
    assert "inputs.0.input_std" in checkpoint["state_dict"]
    loaded = load_model(saved / "model.pt")
    original = _tiny_model()
    windows = {k: torch.from_numpy(v) for k, v in _windows(3).items()}
    with torch.no_grad():
        assert torch.equal(loaded(windows), original(windows))
    np.testing.assert_allclose(loaded.normalisation()["ear"][1], [0.5, 1.75, 3.0], rtol=1e-6)


@pytest.mark.slow
def test_onnx_runtime_equals_torch(saved, onnx_predictor):
    eager = load_pretrained(saved, backend="torch")
    assert onnx_predictor.backend == "onnx" and eager.backend == "torch"
    windows = _windows(9, seed=1)
    onnx_proba = onnx_predictor.predict_proba(windows)
    torch_proba = eager.predict_proba(windows)
    assert onnx_proba.shape == (9, 3)
    np.testing.assert_allclose(onnx_proba, torch_proba, atol=1e-4, rtol=0)
    np.testing.assert_allclose(onnx_proba.sum(axis=1), 1.0, atol=1e-5)
    # Not a constant function: different windows, different probabilities.
    assert np.ptp(onnx_proba[:, 0]) > 1e-4


@pytest.mark.slow
def test_single_window_equals_its_row_in_a_batch(onnx_predictor):
    windows = _windows(4, seed=2)
    batch = onnx_predictor.predict_proba(windows)
    single = onnx_predictor.predict_proba({k: v[2] for k, v in windows.items()})
    assert single.shape == (3,)
    np.testing.assert_allclose(single, batch[2], atol=1e-6)
    assert onnx_predictor.predict({k: v[2] for k, v in windows.items()}) == int(batch[2].argmax())
    expected = batch @ np.arange(3)
    np.testing.assert_allclose(onnx_predictor.expected_level(windows), expected, atol=1e-6)
    assert onnx_predictor.labels == ["low", "medium", "high"]


@pytest.mark.slow
@pytest.mark.parametrize("change, message", [
    (lambda w: w.pop("gsr"), "missing modality 'gsr'"),
    (lambda w: w.update(gsr=np.zeros((2, 1, 5), np.float32)), r"'gsr' must be \(1, 4\)"),
    (lambda w: w.update(gsr=np.zeros((1, 4), np.float32)), "mix of single"),
    (lambda w: w.update(gsr=np.zeros((3, 1, 4), np.float32)), "different batch sizes"),
    (lambda w: w["eeg"].__setitem__((0, 0, 0), np.nan), "NaN"),
])
def test_bad_windows_are_refused(onnx_predictor, change, message):
    windows = _windows(2)
    change(windows)
    with pytest.raises(InputError, match=message):
        onnx_predictor.predict_proba(windows)


def test_name_resolution_errors(tmp_path, saved):
    (tmp_path / "apm" / "fold_3").mkdir(parents=True)
    save_model(tmp_path / "apm" / "fold_3" / "model.pt", _tiny_model())
    with pytest.raises(InputError, match=r"fold_3/model.pt.*pick one fold"):
        load_pretrained(tmp_path / "apm")
    with pytest.raises(InputError, match="not inside an awac artifact.*verify=False"):
        load_pretrained(tmp_path / "apm" / "fold_3")
    assert load_pretrained(tmp_path / "apm" / "fold_3", backend="torch",
                           verify=False).backend == "torch"
    with pytest.raises(InputError, match="not a model file, a fit-apm artifact or fold folder"):
        load_pretrained("no-such-model", zoo_root=tmp_path / "empty-zoo")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="junk.pt: not a loadable"):
        load_model(tmp_path / "junk.pt")
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(InputError, match="not an awac-apm"):
        load_model(tmp_path / "other.pt")
    torch.save({**torch.load(saved / "model.pt", weights_only=True), "architecture": "nope"},
               tmp_path / "unknown.pt")
    with pytest.raises(InputError, match="unknown APM architecture 'nope'"):
        load_model(tmp_path / "unknown.pt")
    checkpoint = torch.load(saved / "model.pt", weights_only=True)
    checkpoint["config"]["width"] = 12
    checkpoint["config"]["heads"] = 3
    torch.save(checkpoint, tmp_path / "mismatch.pt")
    with pytest.raises(InputError, match="weights do not fit its config"):
        load_model(tmp_path / "mismatch.pt")


OLD_CHECKPOINT = Path(__file__).parent / "data" / "husformer_v1_tiny.pt"


@pytest.mark.slow
def test_a_checkpoint_from_before_the_registry_loads_as_husformer_with_its_outputs():
    """tests/data/husformer_v1_tiny.pt and its golden output were written by
    awac before the architecture registry (commit b3cfb64, format
    awac-husformer version 1, no architecture key); they stay as written."""
    raw = torch.load(OLD_CHECKPOINT, weights_only=True)
    assert raw["format"] == "awac-husformer" and raw["format_version"] == 1
    assert "architecture" not in raw
    model = load_model(OLD_CHECKPOINT)
    assert type(model) is Husformer and model.config.token_mode == "time"
    window, expected = zoo.load_golden(OLD_CHECKPOINT.with_name("husformer_v1_tiny_golden.npz"))
    for backend in ("torch", "onnx"):
        # A committed file in no artifact: loaded unchecked, as a user's own file would be.
        predictor = load_pretrained(OLD_CHECKPOINT, backend=backend, verify=False)
        np.testing.assert_allclose(predictor.predict_proba(window), expected, atol=1e-5)
    # Saved again, it is a current file of the same model.
    with tempfile.TemporaryDirectory() as scratch:
        again = save_model(Path(scratch) / "model.pt", model)
        assert torch.load(again, weights_only=True)["architecture"] == "husformer"
        np.testing.assert_allclose(load_pretrained(again, backend="torch", verify=False)
                                   .predict_proba(window),
                                   expected, atol=1e-5)


@pytest.mark.slow
def test_stream_at_model_rates_predicts_every_10ms_on_the_samples_themselves(onnx_predictor):
    """At the model's own rates the native grid is the samples: the window of
    a tick is the last samples at or before it (prepare's equivalence at
    native rates is tests/test_streaming.py)."""
    stream = onnx_predictor.stream()
    rng = np.random.default_rng(3)
    signals = {m["name"]: rng.standard_normal((int(3 * m["rate_hz"]), m["channels"]))
               for m in TINY}
    emitted = []
    for step in range(300):  # 3 s of stream in 10 ms chunks
        start, end = step / 100, (step + 1) / 100
        for m in TINY:
            rate = m["rate_hz"]
            first, last = int(np.ceil(start * rate - 1e-9)), int(np.ceil(end * rate - 1e-9))
            if last > first:
                stream.push(m["name"], signals[m["name"]][first:last], np.arange(first, last) / rate)
        emitted += stream.poll()
    times = np.array([t for t, _ in emitted])
    # Ticks are multiples of 10 ms; the first is the first at which every
    # modality holds a full window (the last one fills at 15/16 s); the last
    # is latency_s (two samples of the slowest modality, gsr at 4 Hz) behind.
    full_at = max((m["samples"] - 1) / m["rate_hz"] for m in TINY)
    assert times[0] == pytest.approx(np.ceil(full_at * 100) / 100)
    assert stream.latency_s == pytest.approx(0.5) and times[-1] == pytest.approx(2.49)
    np.testing.assert_allclose(np.diff(times), 0.01, atol=1e-9)
    assert stream.skipped_ticks == 0
    # The prediction at t = 2 s is the model's on the windows ending there.
    tick = int(np.argmin(np.abs(times - 2.0)))
    window = {}
    for m in TINY:
        last = int(np.floor(2.0 * m["rate_hz"] + 1e-9))
        window[m["name"]] = signals[m["name"]][last - m["samples"] + 1:last + 1].T
    np.testing.assert_allclose(emitted[tick][1], onnx_predictor.predict_proba(window), atol=1e-5)


# -- the zoo machinery, on a temporary registry -----------------------------------------

@pytest.fixture(scope="module")
def tiny_zoo(tmp_path_factory):
    root = tmp_path_factory.mktemp("zoo")
    entry = zoo.add_model("tiny-random", _tiny_model(seed=7), root=root,
                          trained_on={"dataset": "none (random weights)", "windows": 0},
                          metrics={"macro_f1": 0.0}, licence="MIT (test fixture)",
                          description="randomly initialised, for tests")
    return root, entry


@pytest.mark.slow
def test_zoo_model_loads_by_name_and_reproduces_its_golden_output(tiny_zoo, monkeypatch):
    root, entry = tiny_zoo
    assert set(entry["files"]) == {"model", "onnx", "golden"}
    assert zoo.check_golden("tiny-random", root=root, backend="onnx") < 1e-5
    assert zoo.check_golden("tiny-random", root=root, backend="torch") < 1e-5
    monkeypatch.setenv(zoo.ZOO_ENV, str(root))
    predictor = load_pretrained("tiny-random")
    window, expected = zoo.load_golden(root / "tiny-random" / "golden.npz")
    np.testing.assert_allclose(predictor.predict_proba(window), expected, atol=1e-4)
    # The golden output is this model's: another model's output differs.
    other = Predictor(_tiny_model(seed=8), backend="torch").predict_proba(window)
    assert np.abs(other - expected).max() > 1e-3


@pytest.mark.slow
def test_zoo_refuses_a_tampered_file_and_unknown_names(tiny_zoo, tmp_path):
    root, _ = tiny_zoo
    copy = tmp_path / "zoo"
    shutil.copytree(root, copy)
    model_file = copy / "tiny-random" / "model.pt"
    data = bytearray(model_file.read_bytes())
    data[len(data) // 2] ^= 0xFF
    model_file.write_bytes(bytes(data))
    with pytest.raises(InputError, match="does not match its sha256"):
        load_pretrained("tiny-random", zoo_root=copy)
    with pytest.raises(InputError, match=r"unknown zoo model 'nope' \(known: tiny-random\)"):
        zoo.get_entry("nope", root=root)
    with pytest.raises(InputError, match="already exists"):
        zoo.add_model("tiny-random", _tiny_model(), root=copy, trained_on={}, metrics={},
                      licence="MIT")


def test_zoo_registry_is_generic(tmp_path):
    policy = tmp_path / "policy.zip"
    policy.write_bytes(b"stand-in for a policy file")
    entry = zoo.add_files("ppo-tiny", "allocator", {"policy": policy}, root=tmp_path / "zoo",
                          trained_on={"hpm": "x"}, metrics={"mean_reward": 1.5}, licence="MIT")
    assert zoo.fetch("ppo-tiny", root=tmp_path / "zoo")["policy"].read_bytes() == policy.read_bytes()
    assert entry["files"]["policy"]["size"] == policy.stat().st_size
    assert zoo.model_names(kind="apm", root=tmp_path / "zoo") == []
    with pytest.raises(InputError, match="is a allocator model, not apm"):
        zoo.fetch("ppo-tiny", kind="apm", root=tmp_path / "zoo")
    with pytest.raises(InputError, match="zoo model name 'Bad Name'"):
        zoo.add_files("Bad Name", "apm", {"policy": policy}, root=tmp_path / "zoo",
                      trained_on={}, metrics={}, licence="MIT")


@pytest.mark.slow
def test_zoo_cli_lists_shows_and_checks(tiny_zoo, capsys):
    root, _ = tiny_zoo
    assert main(["zoo", "list", "--zoo", str(root)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1 and lines[0].split()[0] == "tiny-random" and "apm" in lines[0]
    assert main(["zoo", "show", "tiny-random", "--zoo", str(root)]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["files"]["model"]["sha256"] == zoo.get_entry("tiny-random", root)["files"]["model"]["sha256"]
    assert main(["zoo", "check", "tiny-random", "--zoo", str(root)]) == 0
    assert "golden output reproduced" in capsys.readouterr().out
    assert main(["zoo", "show", "nope", "--zoo", str(root)]) == 2
    assert "unknown zoo model 'nope'" in capsys.readouterr().err


@pytest.mark.parametrize("name", zoo.model_names(kind="apm"))
def test_shipped_models_reproduce_their_golden_output(name):
    assert zoo.check_golden(name) <= zoo.GOLDEN_TOLERANCE


def test_shipped_registry_lists_only_verifiable_files():
    registry = zoo.load_registry()
    assert registry["registry_version"] == zoo.REGISTRY_VERSION
    for entry in registry["models"]:
        assert entry["kind"] in zoo.KINDS and entry["licence"] and entry["trained_on"]
        zoo.fetch(entry["name"])  # raises on a missing or modified file
    assert os.path.isfile(zoo.zoo_root() / zoo.REGISTRY_FILE)


def _tiny_dataset(root, participants=3, windows=7, seed=0):
    """A prepare artifact of TINY's modalities: ``windows`` windows of each
    of ``participants`` people, each person's signals on a level of their own."""
    import pandas as pd

    from mocas_tools import artifacts
    from mocas_tools.windows import LABELS, ModalityShape, write_windows

    shapes = {m["name"]: ModalityShape(m["channels"], m["samples"], m["rate_hz"],
                                       [f"{m['name']}{c}" for c in range(m["channels"])])
              for m in TINY}
    rng = np.random.default_rng(seed)
    meta = pd.DataFrame([{"participant": f"P{p + 1:02d}", "trial": 1, "window": w,
                          "t_start_ns": w * 10**9, "label": w % 3}
                         for p in range(participants) for w in range(windows)])
    level = meta["participant"].str[1:].astype(int).to_numpy()[:, None, None]
    arrays = {m["name"]: (level * 3 + rng.standard_normal((len(meta), m["channels"],
                                                           m["samples"]))).astype(np.float32)
              for m in TINY}
    art = artifacts.plan(root / "datasets", "tiny", "prepare", 1, {"seed": seed})

    def fill(writer):
        write_windows(writer.folder, meta, arrays, shapes)
        writer.info.update({"modalities": {n: s.to_json() for n, s in shapes.items()},
                            "labels": list(LABELS), "windows_kept": len(meta)})

    return artifacts.build(art, fill)


@pytest.mark.parametrize("normalisation", ["dataset", "participant"])
def test_predict_dataset_reads_in_batches_what_predict_proba_gives(tmp_path, normalisation):
    """predict_dataset, a few windows at a time, gives each window the
    probabilities predict_proba gives it (a participant model: calibrated on
    that person's windows), in read_windows' order."""
    from mocas_tools.windows import read_windows

    dataset = _tiny_dataset(tmp_path)
    predictor = Predictor(_tiny_model(), backend="torch", normalisation=normalisation)
    frame = predictor.predict_dataset(dataset, batch_windows=4)
    windows = read_windows(dataset)
    assert frame[["participant", "trial", "window"]].astype({"participant": str}).equals(
        windows.meta[["participant", "trial", "window"]].astype({"participant": str})
        .reset_index(drop=True))
    expected = np.empty((len(windows.meta), len(predictor.labels)), dtype=np.float32)
    participants = windows.meta["participant"].astype(str).to_numpy()
    for person in np.unique(participants):
        rows = np.flatnonzero(participants == person)
        own = {name: array[rows] for name, array in windows.arrays.items()}
        calibration = predictor.calibrate(own) if normalisation == "participant" else None
        expected[rows] = predictor.predict_proba(own, calibration=calibration)
    np.testing.assert_allclose(frame[predictor.probability_columns].to_numpy(), expected,
                               atol=1e-5)
    with pytest.raises(InputError, match="batch_windows 0"):
        predictor.predict_dataset(dataset, batch_windows=0)
