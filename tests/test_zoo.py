"""The model zoo for both kinds of model: the generic registry (mocas_tools.zoo),
an APM added from a fit-apm artifact (its final model, or a fold's; an
artifact written before the registry, without a final model and without a
"model" key, still gives its folds), an allocator policy added from a
train-allocator artifact, loading each by name, and the developer CLI. All on
temporary zoos and small hand-built artifacts (the real stages are tested in
their own files; here only their output layout matters)."""

import json
import shutil

import numpy as np
import pytest
import torch

from allocator.policy import (POLICY_CONFIG, POLICY_FORMAT, POLICY_FORMAT_VERSION,
                              POLICY_WEIGHTS, build_network, load_policy)
from allocator.zoo import add_policy
from awac.cli import main
from husformer import Husformer, HusformerConfig, load_pretrained
from husformer import zoo as apm_zoo
from husformer.export import read_checkpoint, save_model
from mocas_tools import zoo
from mocas_tools.artifacts import plan
from mocas_tools.errors import ArtifactError, InputError

TINY = [{"name": "eeg", "channels": 2, "samples": 16, "rate_hz": 16.0},
        {"name": "gsr", "channels": 1, "samples": 4, "rate_hz": 4.0}]
COHORT = {"preset": "tiny", "seed": 3, "participants": 4, "windows": 48}


def _artifact(root, kind_folder, name, stage, params, inputs, fill, info=None):
    artifact = plan(root / kind_folder, name, stage, 1, params, inputs)
    with artifact.write() as writer:
        fill(writer.folder)
        writer.info.update(info or {})
    return artifact


def _policy_config():
    return {"format": POLICY_FORMAT, "format_version": POLICY_FORMAT_VERSION,
            "operators": 2, "cameras": 6, "min_cameras": 1, "max_cameras": 5,
            "observation_size": 10, "action_count": 5, "hidden_sizes": [16],
            "activation": "tanh",
            "scaling": {"objective_range": [0.0, 2.0], "subjective_range": [-2.0, 2.0],
                        "min_cameras": 1, "max_cameras": 5, "objective_per_camera": 0.3,
                        "subjective_per_camera": 0.8,
                        "blocks": ["objective_cwl", "subjective_cwl", "cameras",
                                   "objective_cwl_at_zero_cameras",
                                   "subjective_cwl_at_zero_cameras"]}}


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory):
    """An artifact root with the chain simulate -> prepare -> fit-apm (2 folds)
    and fit-hpm -> train-allocator, shaped like the real stages' outputs."""
    root = tmp_path_factory.mktemp("root")
    recordings = _artifact(
        root, "datasets", "cohort", "simulate", {"preset": COHORT["preset"], "seed": COHORT["seed"]},
        {}, lambda folder: (folder / "trials.csv").write_text("participant\nP01\n"),
        info={"participants": COHORT["participants"]})
    dataset = _artifact(root, "datasets", "cohort-windows", "prepare", {"spec": "mocas"},
                        {"recordings": recordings.fingerprint},
                        lambda folder: (folder / "trials.parquet").write_bytes(b"x"),
                        info={"windows_kept": COHORT["windows"]})

    def fill_apm(folder, final=True):
        folds = []
        if final:
            torch.manual_seed(9)
            model = Husformer(HusformerConfig(modalities=TINY, width=8, heads=2, layers=1)).eval()
            save_model(folder / "final" / "model.pt", model,
                       info={"final": True, "epochs": 2, "trained_on": ["P01", "P02", "P03", "P04"]})
            (folder / "final" / "metrics.json").write_text(json.dumps(
                {"model": "husformer", "final": True, "epochs": 2, "windows": 48,
                 "trained_on": ["P01", "P02", "P03", "P04"], "train_loss": [1.0, 0.9]}))
        for fold in range(2):
            torch.manual_seed(fold)
            model = Husformer(HusformerConfig(modalities=TINY, width=8, heads=2, layers=1)).eval()
            model.set_normalisation({m["name"]: (np.linspace(1, 2, m["channels"]),
                                                 np.linspace(0.5, 3, m["channels"])) for m in TINY})
            save_model(folder / f"fold_{fold}" / "model.pt", model,
                       info={"fold": fold, "trained_on": ["P01", "P02"], "validated_on": ["P03"],
                             "held_out": [f"P0{4 - fold}"]})
            metrics = {"fold": fold, "windows": {"train": 24, "val": 12, "test": 12},
                       "participants": {"train": ["P01", "P02"], "val": ["P03"],
                                        "test": [f"P0{4 - fold}"]},
                       "husformer": {"accuracy": 0.5 + 0.1 * fold, "macro_f1": 0.4 + 0.2 * fold}}
            (folder / f"fold_{fold}" / "metrics.json").write_text(json.dumps(metrics))
            folds.append(metrics)
        f1 = [m["husformer"]["macro_f1"] for m in folds]
        accuracy = [m["husformer"]["accuracy"] for m in folds]
        (folder / "metrics.json").write_text(json.dumps({
            "split": "participant", "folds": 2,
            "husformer": {"macro_f1": {"mean": float(np.mean(f1)), "sd": float(np.std(f1, ddof=1))},
                          "accuracy": {"mean": float(np.mean(accuracy)),
                                       "sd": float(np.std(accuracy, ddof=1))}},
            "majority": {"macro_f1": {"mean": 0.17, "sd": 0.0}},
            "logistic_regression": {"macro_f1": {"mean": 0.45, "sd": 0.05}}}))

    apm = _artifact(root, "checkpoints/apm", "apm", "fit-apm", {"folds": 2, "split": "participant"},
                    {"dataset": dataset.fingerprint}, fill_apm, info={"folds": 2})
    legacy = _artifact(root, "checkpoints/apm", "apm", "fit-apm",
                       {"folds": 2, "split": "participant", "legacy": True},
                       {"dataset": dataset.fingerprint},
                       lambda folder: fill_apm(folder, final=False), info={"folds": 2})
    hpm = _artifact(root, "checkpoints/hpm", "hpm", "fit-hpm", {"bootstrap": 0},
                    {"dataset": dataset.fingerprint},
                    lambda folder: (folder / "hpm.json").write_text("{}"))

    def fill_allocator(folder):
        torch.manual_seed(5)
        config = _policy_config()
        network = build_network(config["observation_size"], config["hidden_sizes"],
                                config["action_count"], config["activation"])
        torch.save(network.state_dict(), folder / POLICY_WEIGHTS)
        (folder / POLICY_CONFIG).write_text(json.dumps(config))
        (folder / "eval.json").write_text(json.dumps({
            "states": 100, "seed": 1, "ppo_ratio_to_oracle": 0.97, "ppo_beats_random": True,
            "methods": {"ppo": {"mean": 0.97, "ratio_to_oracle": 0.97},
                        "random": {"mean": 0.7, "ratio_to_oracle": 0.7},
                        "oracle": {"mean": 1.0, "ratio_to_oracle": 1.0}},
            "pairwise_ttests_bonferroni": [
                {"a": "oracle", "b": "ppo", "p_bonf": 0.5},
                {"a": "ppo", "b": "random", "p_bonf": 1e-9}]}))

    allocator = _artifact(root, "checkpoints/allocator", "allocator", "train-allocator",
                          {"operators": 2, "cameras": 6, "min_cameras": 1, "max_cameras": 5,
                           "timesteps": 4096, "n_envs": 4, "seed": 9, "reward": "dense"},
                          {"hpm": hpm.fingerprint}, fill_allocator)
    return {"root": root, "apm": apm.path, "legacy_apm": legacy.path,
            "allocator": allocator.path, "hpm": hpm.path}


@pytest.fixture(scope="module")
def filled_zoo(artifacts, tmp_path_factory):
    root = tmp_path_factory.mktemp("zoo")
    apm_entry = apm_zoo.add_fit_apm("tiny-apm", artifacts["apm"], 1, root=root)
    allocator_entry = add_policy("tiny-allocator", artifacts["allocator"], root=root)
    return root, apm_entry, allocator_entry


def _teams(count, seed=0):
    rng = np.random.default_rng(seed)
    current = np.stack([(first, 6 - first) for first in rng.integers(1, 6, count)])
    return rng.uniform(0, 2, (count, 2)), rng.uniform(-2, 2, (count, 2)), current


@pytest.mark.slow
def test_registry_round_trip_holds_both_kinds_with_their_provenance(filled_zoo, artifacts):
    root, apm_entry, allocator_entry = filled_zoo
    registry = json.loads((root / zoo.REGISTRY_FILE).read_text())
    assert [e["name"] for e in registry["models"]] == ["tiny-apm", "tiny-allocator"]
    assert zoo.model_names(kind="apm", root=root) == ["tiny-apm"]
    assert zoo.model_names(kind="allocator", root=root) == ["tiny-allocator"]
    assert zoo.get_entry("tiny-allocator", root) == allocator_entry
    # The APM entry: its fold's own test metrics, the CV mean and sd, and the cohort.
    assert apm_entry["metrics"]["fold"] == 1
    assert apm_entry["metrics"]["fold_test"]["macro_f1"] == pytest.approx(0.6)
    assert apm_entry["metrics"]["cv_macro_f1"] == pytest.approx(
        {"mean": 0.5, "sd": float(np.std([0.4, 0.6], ddof=1))})
    assert apm_entry["metrics"]["fold_test"]["participants"] == ["P03"]
    assert {key: apm_entry["trained_on"][key] for key in COHORT} == COHORT
    assert apm_entry["licence"] == "synthetic data, MIT like the code"
    # The shipped weights are the fold's, and keep its checkpoint info.
    shipped = read_checkpoint(zoo.fetch("tiny-apm", root=root)["model"])
    original = read_checkpoint(artifacts["apm"] / "fold_1" / "model.pt")
    assert shipped["info"] == original["info"] and shipped["config"] == original["config"]
    for key, value in original["state_dict"].items():
        assert torch.equal(shipped["state_dict"][key], value), key
    assert apm_zoo.check_golden("tiny-apm", root=root) <= apm_zoo.GOLDEN_TOLERANCE
    # The allocator entry: eval metrics, the setting, the cohort behind its HPM.
    assert allocator_entry["metrics"]["ppo_ratio_to_oracle"] == 0.97
    assert allocator_entry["metrics"]["p_ppo_vs_random"] == 1e-9
    assert allocator_entry["trained_on"]["setting"] == {"operators": 2, "cameras": 6,
                                                        "min_cameras": 1, "max_cameras": 5}
    assert allocator_entry["trained_on"]["ppo_seed"] == 9
    assert {key: allocator_entry["trained_on"][key] for key in COHORT} == COHORT
    assert set(allocator_entry["files"]) == {"config", "weights"}


@pytest.mark.slow
def test_re_adding_an_artifact_gives_byte_identical_files(filled_zoo, artifacts, tmp_path):
    # What build_zoo.sh relies on: the same artifact yields the same shipped files.
    root, apm_entry, allocator_entry = filled_zoo
    again_apm = apm_zoo.add_fit_apm("tiny-apm", artifacts["apm"], 1, root=tmp_path)
    again_allocator = add_policy("tiny-allocator", artifacts["allocator"], root=tmp_path)
    assert again_apm["files"] == apm_entry["files"]
    assert again_allocator["files"] == allocator_entry["files"]
    other_fold = apm_zoo.add_fit_apm("fold-0", artifacts["apm"], 0, root=tmp_path)
    assert other_fold["files"]["model"]["sha256"] != apm_entry["files"]["model"]["sha256"]


@pytest.mark.slow
def test_the_final_model_is_what_add_apm_ships_by_default(artifacts, tmp_path):
    entry = apm_zoo.add_fit_apm("final", artifacts["apm"], root=tmp_path)
    shipped = read_checkpoint(zoo.fetch("final", root=tmp_path)["model"])
    original = read_checkpoint(artifacts["apm"] / "final" / "model.pt")
    for key, value in original["state_dict"].items():
        assert torch.equal(shipped["state_dict"][key], value), key
    assert shipped["architecture"] == "husformer" and shipped["info"]["final"] is True
    metrics = entry["metrics"]
    assert metrics["architecture"] == "husformer" and "fold" not in metrics
    assert metrics["final"] == {"epochs": 2, "windows": 48,
                                "participants": ["P01", "P02", "P03", "P04"]}
    assert metrics["cv_macro_f1"]["mean"] == pytest.approx(0.5)
    assert "final model on all participants" in entry["description"]
    # An artifact from before the final model has none: its folds still ship.
    with pytest.raises(InputError, match="no final model"):
        apm_zoo.add_fit_apm("legacy", artifacts["legacy_apm"], root=tmp_path)
    legacy = apm_zoo.add_fit_apm("legacy", artifacts["legacy_apm"], 0, root=tmp_path)
    assert legacy["metrics"]["architecture"] == "husformer"  # no "model" key: Husformer


@pytest.mark.slow
def test_policy_by_name_allocates_as_by_path(filled_zoo, artifacts):
    root, _, _ = filled_zoo
    objective, subjective, current = _teams(200)
    by_path = load_policy(artifacts["allocator"]).allocate(objective, subjective, current)
    by_name = load_policy("tiny-allocator", zoo_root=root).allocate(objective, subjective, current)
    np.testing.assert_array_equal(by_name, by_path)
    assert by_name.shape == (200, 2) and (by_name.sum(axis=1) == 6).all()
    assert len({tuple(row) for row in by_name}) > 1  # the comparison is not vacuous


@pytest.mark.slow
def test_apm_by_name_predicts_as_the_fold_model(filled_zoo, artifacts):
    root, _, _ = filled_zoo
    window, _ = apm_zoo.load_golden(zoo.fetch("tiny-apm", root=root)["golden"])
    by_name = load_pretrained("tiny-apm", zoo_root=root, backend="torch").predict_proba(window)
    by_path = load_pretrained(artifacts["apm"] / "fold_1" / "model.pt",
                              backend="torch").predict_proba(window)
    np.testing.assert_allclose(by_name, by_path, atol=1e-6)


@pytest.mark.slow
def test_tampered_files_and_unknown_names_are_refused(filled_zoo, tmp_path):
    root, _, _ = filled_zoo
    copy = tmp_path / "zoo"
    shutil.copytree(root, copy)
    weights = copy / "tiny-allocator" / POLICY_WEIGHTS
    tampered = bytearray(weights.read_bytes())
    tampered[len(tampered) // 2] ^= 0xFF
    weights.write_bytes(bytes(tampered))
    with pytest.raises(InputError, match="does not match its sha256"):
        load_policy("tiny-allocator", zoo_root=copy)
    (copy / "tiny-apm" / "model.onnx").unlink()
    with pytest.raises(InputError, match="missing"):
        load_pretrained("tiny-apm", zoo_root=copy)
    with pytest.raises(InputError, match=r"zoo allocators: tiny-allocator\)"):
        load_policy("no-such-policy", zoo_root=root)
    with pytest.raises(InputError, match="is a apm model, not allocator"):
        load_policy("tiny-apm", zoo_root=root)
    with pytest.raises(InputError, match=r"unknown zoo model 'nope' \(known: tiny-apm, tiny-allocator\)"):
        zoo.fetch("nope", root=root)


def test_an_entry_without_the_files_its_kind_loads_from_is_refused(filled_zoo, tmp_path):
    root, _, _ = filled_zoo
    zoo.add_files("half", "allocator", {"config": root / "tiny-allocator" / POLICY_CONFIG},
                  root=tmp_path, trained_on={}, metrics={}, licence="test")
    with pytest.raises(InputError, match="'half': no weights file"):
        load_policy("half", zoo_root=tmp_path)


def test_an_artifact_whose_metrics_lack_what_the_zoo_records_is_refused(artifacts, tmp_path):
    def fill(folder):
        for name in (POLICY_CONFIG, POLICY_WEIGHTS):
            shutil.copyfile(artifacts["allocator"] / name, folder / name)
        (folder / "eval.json").write_text(json.dumps({"methods": {}}))

    bare = _artifact(tmp_path, "checkpoints/allocator", "allocator", "train-allocator",
                     {"operators": 2}, {}, fill)
    with pytest.raises(InputError, match=r"eval.json lacks what the zoo records \(KeyError"):
        add_policy("bare", bare.path, root=tmp_path / "zoo")
    assert not (tmp_path / "zoo").exists()


@pytest.mark.slow
@pytest.mark.parametrize("kind, other", [("allocator", "husformer"), ("apm", "allocator")])
def test_registering_one_kind_imports_nothing_of_the_other(artifacts, tmp_path, kind, other):
    import subprocess
    import sys

    script = ("import sys\nfrom mocas_tools import zoo\n"
              "zoo.add_artifact('m', sys.argv[1], sys.argv[2], root=sys.argv[3], "
              "**({'fold': 0} if sys.argv[1] == 'apm' else {}))\n"
              "print(sorted({name.split('.')[0] for name in sys.modules}))\n")
    folder = artifacts["allocator" if kind == "allocator" else "apm"]
    done = subprocess.run([sys.executable, "-c", script, kind, str(folder), str(tmp_path)],
                          capture_output=True, text=True, check=True)
    imported = done.stdout.strip().splitlines()[-1]
    assert zoo.get_entry("m", tmp_path)["kind"] == kind
    assert f"'{other}'" not in imported and ("'allocator'" if kind == "allocator" else "'husformer'") in imported


@pytest.mark.slow
def test_bad_adds_leave_the_zoo_unchanged(artifacts, filled_zoo, tmp_path):
    root, _, _ = filled_zoo
    before = (root / zoo.REGISTRY_FILE).read_text()
    with pytest.raises(InputError, match="lists no fold_5/model.pt"):
        apm_zoo.add_fit_apm("other", artifacts["apm"], 5, root=root)
    with pytest.raises(ArtifactError, match="expected 'train-allocator'"):
        add_policy("other", artifacts["apm"], root=root)
    with pytest.raises(InputError, match="already exists"):
        add_policy("tiny-allocator", artifacts["allocator"], root=root)
    assert (root / zoo.REGISTRY_FILE).read_text() == before
    assert sorted(p.name for p in root.iterdir()) == [zoo.REGISTRY_FILE, "tiny-allocator", "tiny-apm"]
    # A tampered artifact is refused before anything is copied.
    copy = tmp_path / "allocator"
    shutil.copytree(artifacts["allocator"], copy)
    (copy / "eval.json").write_text("{}")
    with pytest.raises(ArtifactError, match="eval.json does not match"):
        add_policy("other", copy, root=tmp_path / "zoo")
    assert not (tmp_path / "zoo").exists()


@pytest.mark.slow
def test_allocator_without_its_hpm_artifact_still_registers(artifacts, tmp_path):
    alone = tmp_path / "checkpoints" / "allocator" / artifacts["allocator"].name
    shutil.copytree(artifacts["allocator"], alone)
    entry = add_policy("alone", alone, root=tmp_path / "zoo")
    assert "not beside" in entry["trained_on"]["data"] and "preset" not in entry["trained_on"]


@pytest.mark.slow
def test_cli_adds_lists_and_checks_both_kinds(artifacts, tmp_path, capsys):
    target = tmp_path / "cli-zoo"
    assert main(["zoo", "add-apm", str(artifacts["apm"]), "--fold", "0", "--name", "cli-apm",
                 "--zoo", str(target)]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == str(target / "cli-apm")
    assert main(["zoo", "add-allocator", str(artifacts["allocator"]), "--name", "cli-allocator",
                 "--zoo", str(target)]) == 0
    capsys.readouterr()
    assert main(["zoo", "list", "--zoo", str(target)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split("\t")[:2] for line in lines] == [["cli-apm", "apm"],
                                                        ["cli-allocator", "allocator"]]
    assert "husformer,macro_f1=0.500±0.141 (participant CV, 2 folds)" in lines[0]
    assert "fold0_test_macro_f1=0.400" in lines[0]
    assert "ppo/oracle=0.9700" in lines[1] and "preset=tiny" in lines[1]
    assert main(["zoo", "check", "cli-allocator", "--zoo", str(target)]) == 0
    assert "policy loads (2 operators, 6 cameras)" in capsys.readouterr().out
    assert main(["zoo", "add-apm", str(artifacts["apm"]), "--name", "cli-final",
                 "--zoo", str(target)]) == 0
    capsys.readouterr()
    assert main(["zoo", "list", "--zoo", str(target)]) == 0
    final_line = capsys.readouterr().out.strip().splitlines()[-1]
    assert final_line.startswith("cli-final\tapm") and "final model (2 epochs" in final_line
    assert main(["zoo", "list", "--fold", "1", "--zoo", str(target)]) == 2
    assert main(["zoo", "add-allocator", str(artifacts["allocator"]), "--name", "cli-allocator",
                 "--zoo", str(target)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["zoo", "add-allocator", str(artifacts["allocator"]), "--name", "cli-allocator",
                 "--zoo", str(target), "--overwrite"]) == 0


@pytest.mark.parametrize("name", zoo.model_names(kind="allocator"))
def test_every_shipped_allocator_loads_by_name_and_allocates_feasibly(name):
    policy = load_policy(name)
    rng = np.random.default_rng(0)
    shape = (50, policy.operators)
    current = policy.allocations[rng.integers(0, len(policy.allocations), 50)]
    cameras = policy.allocate(rng.uniform(0, 2, shape), rng.uniform(-2, 2, shape), current)
    assert policy.bounds.is_feasible(cameras).all()
    entry = zoo.get_entry(name)
    assert entry["licence"] and entry["trained_on"] and "ppo_ratio_to_oracle" in entry["metrics"]


def test_policy_fingerprint_is_the_same_by_name_and_by_path(tmp_path):
    """The study and evaluate name a policy by its weights and config, so the
    same policy must get the same fingerprint wherever it is loaded from."""
    registry_entries = zoo.model_names("allocator")
    if not registry_entries:
        pytest.skip("no shipped allocator")
    by_name = load_policy(registry_entries[0])
    files = zoo.fetch(registry_entries[0], kind="allocator")
    folder = tmp_path / "policy"
    folder.mkdir()
    for path in files.values():
        (folder / path.name).write_bytes(path.read_bytes())
    assert load_policy(folder, verify=False).fingerprint() == by_name.fingerprint()
    with pytest.raises(InputError, match="not inside an awac artifact"):
        load_policy(folder)  # a copy in no artifact loads only when asked to, unchecked
