"""Artifacts you can trust (docs/interfaces.md, "What is guaranteed"): verify
reads only what the manifest lists and refuses an edited manifest, a user's
recordings folder is known by its content, stages refuse inputs that do not
belong together, weights loaded by path are checked first, a name is not a
path, the zoo records where a model's data came from, and every bad input of
every stage is an InputError.

One real chain is built once, from a user's recordings folder (the tiny cohort
with its manifest removed, so it is not an artifact): prepare, fit-apm (tiny
settings), fit-hpm, and train-allocator on a fit-hpm artifact holding the
committed HPM fixture (so that the allocator's tests do not hang on how good a
fit of three participants is).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from awac.cli import main
from fixtures import make_tiny_cohort
from mocas_tools import artifacts
from mocas_tools.errors import ArtifactError, InputError
from mocas_tools.windows import read_windows

pytestmark = pytest.mark.slow

HPM_FIXTURE = Path(__file__).parent / "data" / "hpm_fixture.json"
APM_OPTIONS = ["--folds", "3", "--max-epochs", "1", "--batch-size", "32", "--husformer.width",
               "10", "--husformer.layers", "1", "--jobs", "1"]


def awac(*args) -> Path:
    """Run a stage in this process (quiet) and return the path it printed."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main([str(arg) for arg in args] + ["--quiet"])
    assert code == 0, f"awac {' '.join(map(str, args))} exited {code}"
    return Path(out.getvalue().strip().splitlines()[-1])


def handmade(parent: Path, name: str, stage: str, inputs: dict, files: dict[str, bytes],
             params: dict | None = None) -> Path:
    """An artifact of ``stage`` holding ``files`` (a stage's output layout
    without running the stage)."""
    artifact = artifacts.plan(parent, name, stage, 1, params or {"handmade": name}, inputs)

    def fill(writer):
        for relative, content in files.items():
            (writer.folder / relative).parent.mkdir(parents=True, exist_ok=True)
            (writer.folder / relative).write_bytes(content)

    return artifacts.build(artifact, fill)


def copy_artifact(folder: Path, root: Path) -> Path:
    """A copy of an artifact under another root, at the same place in the layout."""
    parts = folder.parts[-3:] if folder.parent.parent.name == "checkpoints" else folder.parts[-2:]
    target = root.joinpath(*parts)
    shutil.copytree(folder, target)
    return target


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    base = tmp_path_factory.mktemp("trust")
    own = make_tiny_cohort(base / "own", participants=4)
    (own / "manifest.json").unlink()  # a user's recordings folder, not an artifact
    root = base / "root"
    dataset = awac("prepare", own, "--root", root)
    # The same recordings with another option: same participants and trials, another dataset.
    other = awac("prepare", own, "--root", root, "--gap-tolerance-s", "0.2")
    apm = awac("fit-apm", dataset, "--root", root, *APM_OPTIONS)
    hpm = awac("fit-hpm", "--dataset", dataset, "--apm", apm, "--root", root, "--bootstrap", "0")
    fixture_hpm = handmade(root / "checkpoints" / "hpm", "hpm", "fit-hpm",
                           {"dataset": artifacts.verify(dataset)["fingerprint"],
                            "apm": artifacts.verify(apm)["fingerprint"]},
                           {"hpm.json": HPM_FIXTURE.read_bytes()})
    allocator = awac("train-allocator", "--hpm", fixture_hpm, "--root", root, "--timesteps", "256",
                     "--n-envs", "2", "--eval-states", "50")
    shifted = json.loads(HPM_FIXTURE.read_text())
    shifted["sources"]["objective"]["mu"] = 1.2  # another plausible HPM of the same data
    other_hpm = handmade(root / "checkpoints" / "hpm", "hpm", "fit-hpm",
                         {"dataset": artifacts.verify(dataset)["fingerprint"],
                          "apm": artifacts.verify(apm)["fingerprint"]},
                         {"hpm.json": json.dumps(shifted).encode()}, params={"shifted": True})
    return SimpleNamespace(base=base, own=own, root=root, dataset=dataset, other=other, apm=apm,
                           hpm=hpm, fixture_hpm=fixture_hpm, other_hpm=other_hpm,
                           allocator=allocator)


def fingerprint_of(folder: Path) -> str:
    return artifacts.verify(folder)["fingerprint"]


# --- verify trusts only what is listed ---------------------------------------------------


def test_a_copied_partition_is_refused_and_never_read(chain, tmp_path):
    copy = copy_artifact(chain.dataset, tmp_path)
    manifest = artifacts.verify(copy, "prepare")
    before = len(read_windows(copy, manifest, modalities=[]))
    shutil.copytree(copy / "windows" / "participant=P01", copy / "windows" / "participant=P99")
    with pytest.raises(ArtifactError, match="windows/participant=P99/part-0.parquet is not listed"):
        artifacts.verify(copy)
    # A reader given the manifest verified before the copy reads only listed files.
    windows = read_windows(copy, manifest, modalities=[])
    assert len(windows) == before and "P99" not in set(windows.meta["participant"])
    with pytest.raises(InputError, match="participant=P99"):
        main(["fit-apm", str(copy), "--root", str(tmp_path), *APM_OPTIONS, "--debug"])


def test_an_edited_manifest_is_refused(chain, tmp_path):
    copy = copy_artifact(chain.dataset, tmp_path)
    manifest_path = copy / artifacts.MANIFEST
    document = json.loads(manifest_path.read_text())
    document["info"]["windows_kept"] += 1
    manifest_path.write_text(json.dumps(document, indent=2))
    with pytest.raises(ArtifactError, match="edited after the stage wrote it"):
        artifacts.verify(copy)
    del document[artifacts.DIGEST_KEY]
    manifest_path.write_text(json.dumps(document))
    with pytest.raises(ArtifactError, match="has no manifest_sha256"):
        artifacts.verify(copy)


def test_a_listed_file_changed_by_one_bit_is_refused(chain, tmp_path):
    copy = copy_artifact(chain.apm, tmp_path)
    weights = copy / "fold_0" / "model.pt"
    data = bytearray(weights.read_bytes())
    data[len(data) // 2] ^= 0x01
    weights.write_bytes(bytes(data))
    with pytest.raises(ArtifactError, match="fold_0/model.pt does not match its sha256"):
        artifacts.verify(copy)


# --- a user's recordings folder, by content ------------------------------------------------


def _edit_keeping_size_and_times(path: Path, offset: int) -> None:
    stat = path.stat()
    data = bytearray(path.read_bytes())
    data[offset] = ord("7") if data[offset] != ord("7") else ord("8")
    path.write_bytes(bytes(data))
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert path.stat().st_size == stat.st_size and path.stat().st_mtime_ns == stat.st_mtime_ns


def test_recordings_are_known_by_content_not_by_size_and_time(chain, tmp_path):
    folder = tmp_path / "own"
    shutil.copytree(chain.own, folder)
    cells = list(pd.read_csv(folder / "trials.csv")["recording"])
    first = artifacts.recordings_input(folder, cells)
    assert list(first) == [artifacts.RECORDINGS_CONTENT_INPUT]
    assert first == artifacts.recordings_input(chain.own, cells)  # the same bytes elsewhere
    bag = folder / cells[0]
    _edit_keeping_size_and_times(bag, bag.stat().st_size // 2)
    second = artifacts.recordings_input(folder, cells)
    assert second != first
    # A trials.csv edit that keeps size and time (a score's digit) is seen too.
    table = folder / "trials.csv"
    _edit_keeping_size_and_times(table, table.read_text().index("\n") + 5)
    assert artifacts.recordings_input(folder, cells) not in (first, second)
    # Several paths in one cell, joined by ';': each one's bytes count.
    joined = [f"{cells[0]};{cells[1]}"]
    assert artifacts.recordings_input(folder, joined) != artifacts.recordings_input(folder, cells[:1])


def test_prepare_hashes_the_recordings_however_the_folder_is_named(chain, tmp_path, monkeypatch):
    """`awac prepare own` (relative) and `awac prepare /abs/own` hash the same bytes:
    the recordings' paths are taken relative to the folder, so a relative folder's
    prefix does not make them name nothing (whose bytes would not count)."""
    shutil.copytree(chain.own, tmp_path / "own")
    monkeypatch.chdir(tmp_path)
    relative = awac("prepare", "own", "--root", "root")
    assert fingerprint_of(relative) == fingerprint_of(chain.dataset)
    manifest = artifacts.verify(relative)
    cells = list(pd.read_csv(chain.own / "trials.csv")["recording"])
    assert manifest["inputs"] == artifacts.recordings_input(chain.own, cells)


def test_a_hand_written_manifest_does_not_hide_trials_csv_edits(chain, tmp_path):
    folder = tmp_path / "own"
    shutil.copytree(chain.own, folder)
    (folder / "manifest.json").write_text(json.dumps(
        {"stage": "simulate", "fingerprint": "000000000000", "files": {}}))
    root = tmp_path / "root"
    first = awac("prepare", folder, "--root", root)
    text = (folder / "trials.csv").read_text()
    (folder / "trials.csv").write_text(text.replace(",low,", ",high,", 1))
    second = awac("prepare", folder, "--root", root)
    assert second != first  # the edit made a new dataset instead of reusing the stale one
    assert list(artifacts.verify(second)["inputs"]) == [artifacts.RECORDINGS_CONTENT_INPUT]


def test_a_verifying_simulate_cohort_is_known_by_its_own_fingerprint(tmp_path):
    cohort = make_tiny_cohort(tmp_path / "cohort", participants=1)
    assert artifacts.recordings_input(cohort, ["recordings/P01_T1.mcap"]) == {
        artifacts.RECORDINGS_ARTIFACT_INPUT: fingerprint_of(cohort)}


# --- lineage ------------------------------------------------------------------------------


def test_fit_hpm_takes_only_the_dataset_its_apm_was_trained_on(chain):
    assert artifacts.verify(chain.hpm)["inputs"] == {"dataset": fingerprint_of(chain.dataset),
                                                     "apm": fingerprint_of(chain.apm)}
    with pytest.raises(ArtifactError) as refused:
        main(["fit-hpm", "--dataset", str(chain.other), "--apm", str(chain.apm),
              "--root", str(chain.root), "--debug"])
    message = str(refused.value)
    assert fingerprint_of(chain.dataset) in message and fingerprint_of(chain.other) in message
    assert len(message.splitlines()) == 1


def test_study_refuses_an_hpm_its_policy_was_not_trained_on(chain):
    with pytest.raises(InputError) as refused:
        main(["study", "--allocator", str(chain.allocator), "--hpm", str(chain.other_hpm),
              "--teams", "10", "--no-power", "--no-sensitivity", "--root", str(chain.root),
              "--debug"])
    assert fingerprint_of(chain.other_hpm) in str(refused.value)
    assert fingerprint_of(chain.fixture_hpm) in str(refused.value)


def test_evaluate_with_another_hpm_says_so_and_records_it(chain, capsys):
    assert main(["evaluate", "--allocator", str(chain.allocator), "--hpm", str(chain.other_hpm),
                 "--states", "20", "--root", str(chain.root)]) == 0
    captured = capsys.readouterr()
    assert "not the HPM the allocator was trained on" in captured.err
    manifest = artifacts.verify(Path(captured.out.strip().splitlines()[-1]))
    assert manifest["inputs"]["hpm"] == fingerprint_of(chain.other_hpm)
    assert manifest["info"]["allocator_trained_on_hpm"] == fingerprint_of(chain.fixture_hpm)


def test_zoo_add_allocator_refuses_a_policy_whose_hpm_is_not_its_fit_hpm(chain, tmp_path):
    from allocator.zoo import add_policy

    files = {name: (chain.allocator / name).read_bytes()
             for name in ("policy.json", "policy.pt", "eval.json")}
    files["hpm.json"] = (chain.other_hpm / "hpm.json").read_bytes()  # not the HPM it names
    mixed = handmade(chain.root / "checkpoints" / "allocator", "mixed", "train-allocator",
                     {"hpm": fingerprint_of(chain.fixture_hpm)}, files)
    with pytest.raises(InputError, match="is not the hpm.json of the fit-hpm artifact"):
        add_policy("mixed", mixed, root=tmp_path / "zoo")
    assert not (tmp_path / "zoo" / "mixed").exists()


# --- the zoo from a user's own recordings ------------------------------------------------


def test_zoo_add_apm_takes_a_model_of_your_own_recordings(chain, tmp_path, capsys):
    from husformer import load_pretrained, zoo

    target = tmp_path / "zoo"
    assert main(["zoo", "add-apm", str(chain.apm), "--fold", "0", "--name", "x",
                 "--zoo", str(target)]) == 0
    entry = zoo.get_entry("x", target)
    recordings = artifacts.verify(chain.dataset)["inputs"][artifacts.RECORDINGS_CONTENT_INPUT]
    assert entry["trained_on"]["data"].startswith("own recordings")
    assert entry["trained_on"]["recordings_fingerprint"] == recordings
    assert entry["trained_on"]["dataset_fingerprint"] == fingerprint_of(chain.dataset)
    assert entry["trained_on"]["participants"] == 4
    # The whole chain, back to the folder that is no artifact, by its content fingerprint.
    chain_record = entry["trained_on"]["lineage"]
    assert chain_record["stage"] == "fit-apm" and chain_record["fingerprint"] == fingerprint_of(chain.apm)
    assert chain_record["inputs"]["dataset"]["inputs"] == {
        artifacts.RECORDINGS_CONTENT_INPUT: {"fingerprint": recordings, "artifact": None}}
    assert entry["licence"] == zoo.APM_KIND.own_data_licence
    assert entry["licence"].startswith("terms not stated: trained on recordings of people")
    assert zoo.check_golden("x", root=target) <= zoo.GOLDEN_TOLERANCE
    assert load_pretrained("x", zoo_root=target, backend="torch").labels == ["low", "medium", "high"]


def test_zoo_add_allocator_records_the_recordings_behind_its_hpm(chain, tmp_path):
    from allocator.zoo import ALLOCATOR_KIND, add_policy

    entry = add_policy("y", chain.allocator, root=tmp_path / "zoo")
    recordings = artifacts.verify(chain.dataset)["inputs"][artifacts.RECORDINGS_CONTENT_INPUT]
    assert entry["trained_on"]["recordings_fingerprint"] == recordings
    assert entry["trained_on"]["hpm_fingerprint"] == fingerprint_of(chain.fixture_hpm)
    assert entry["licence"] == ALLOCATOR_KIND.own_data_licence
    assert entry["licence"].startswith("terms not stated: trained on an HPM fitted to recordings")


def test_zoo_entries_hash_each_artifact_of_their_provenance_once(chain, tmp_path, monkeypatch):
    """Inputs, data origin and lineage reach the same artifacts from several
    sides; each is verified (hashed) once per entry, not once per side."""
    from collections import Counter

    from allocator.zoo import add_policy
    from husformer.zoo import add_fit_apm

    hashed = Counter()
    verify = artifacts.verify

    def counting_verify(folder, *args, **kwargs):
        hashed[Path(folder).resolve()] += 1
        return verify(folder, *args, **kwargs)

    monkeypatch.setattr(artifacts, "verify", counting_verify)
    add_fit_apm("counted", chain.apm, 0, root=tmp_path / "zoo")
    assert hashed[chain.dataset.resolve()] == 1 and hashed[chain.apm.resolve()] == 1, hashed
    hashed.clear()
    add_policy("counted-policy", chain.allocator, root=tmp_path / "zoo")
    assert hashed[chain.dataset.resolve()] == 1 and hashed[chain.fixture_hpm.resolve()] == 1, hashed


def test_zoo_add_apm_adds_only_what_the_manifest_lists(chain, tmp_path):
    from husformer.zoo import add_fit_apm

    copy = copy_artifact(chain.apm, chain.base / "copies")
    (copy / "fold_7").mkdir()
    shutil.copyfile(copy / "fold_0" / "model.pt", copy / "fold_7" / "model.pt")
    with pytest.raises(ArtifactError, match="fold_7/model.pt is not listed"):
        add_fit_apm("seven", copy, 7, root=tmp_path / "zoo")
    with pytest.raises(InputError, match="lists no fold_9/model.pt"):
        add_fit_apm("nine", chain.apm, 9, root=tmp_path / "zoo")
    assert not (tmp_path / "zoo" / "seven").exists()


# --- verified loading by path; a name is not a path ------------------------------------------


def _window(predictor):
    rng = np.random.default_rng(0)
    return {m["name"]: rng.normal(size=(m["channels"], m["samples"])).astype(np.float32)
            for m in predictor.config.modalities}


def _flip_a_weight_bit(path: Path) -> None:
    """One bit of one float32 weight (its exponent's top bit): what a bad
    copy or a hostile edit does, and what changes predictions."""
    import zipfile

    with zipfile.ZipFile(path) as archive:
        entry = max((info for info in archive.infolist() if "/data/" in info.filename),
                    key=lambda info: info.file_size)
    data = bytearray(path.read_bytes())
    header = entry.header_offset
    name_length = int.from_bytes(data[header + 26:header + 28], "little")
    extra_length = int.from_bytes(data[header + 28:header + 30], "little")
    start = header + 30 + name_length + extra_length
    data[start + (entry.file_size // 8) * 4 + 3] ^= 0x40
    path.write_bytes(bytes(data))


def test_weights_loaded_by_path_are_checked_against_their_manifest(chain, tmp_path):
    from husformer import load_pretrained

    good = load_pretrained(chain.apm / "fold_0", backend="torch")
    copy = copy_artifact(chain.apm, tmp_path)
    weights = copy / "fold_0" / "model.pt"
    _flip_a_weight_bit(weights)
    for target in (copy / "fold_0", weights):
        with pytest.raises(ArtifactError, match="does not match its sha256"):
            load_pretrained(target, backend="torch")
    # Unchecked, as asked explicitly, it loads (and is another model).
    loose = tmp_path / "loose" / "model.pt"
    loose.parent.mkdir()
    shutil.copyfile(weights, loose)
    with pytest.raises(InputError, match="verify=False"):
        load_pretrained(loose, backend="torch")
    tampered = load_pretrained(loose, backend="torch", verify=False)
    window = _window(good)
    assert not np.allclose(good.predict_proba(window), tampered.predict_proba(window))


def test_a_policy_loaded_by_path_is_checked(chain, tmp_path):
    from allocator import load_policy

    copy = copy_artifact(chain.allocator, tmp_path)
    weights = copy / "policy.pt"
    data = bytearray(weights.read_bytes())
    data[-100] ^= 0x01
    weights.write_bytes(bytes(data))
    with pytest.raises(ArtifactError, match="policy.pt does not match its sha256"):
        load_policy(copy)
    policy = load_policy(chain.allocator)
    with pytest.raises(ValueError, match="objective: contains non-finite values"):
        policy.allocate(objective=[np.nan, 1.0], subjective=[0.0, 0.0], current=[3, 3])


def test_a_name_that_is_also_a_folder_here_is_refused(chain, tmp_path, monkeypatch):
    from allocator import load_policy
    from allocator.zoo import add_policy
    from husformer import load_pretrained
    from husformer.zoo import add_fit_apm

    zoo_root = tmp_path / "zoo"
    add_fit_apm("tiny-apm", chain.apm, 0, root=zoo_root)
    add_policy("tiny-policy", chain.allocator, root=zoo_root)
    monkeypatch.chdir(tmp_path)
    assert load_pretrained("tiny-apm", zoo_root=zoo_root, backend="torch")
    for name, load in (("tiny-apm", load_pretrained), ("tiny-policy", load_policy)):
        (tmp_path / name).mkdir()
        with pytest.raises(InputError, match=f"'{name}' is both a zoo model name and a path"):
            load(name, zoo_root=zoo_root)
        # Spelled as a path, it is the path (an empty folder here: refused as such).
        for path in (f"./{name}", Path(name)):
            with pytest.raises(InputError) as refused:
                load(path, zoo_root=zoo_root)
            assert "zoo model name" not in str(refused.value)


# --- one kind of error: every bad input of every stage is an InputError --------------------
#
# Each table row: what to run and a fragment of the one-line reason (which names
# the file or value). The CLI runs with --debug, so any other exception would
# escape instead of being reported.


@pytest.fixture(scope="module")
def bad(chain):
    """Bad inputs made from the chain's good ones."""
    from fixtures import MODALITIES, make_windows

    from mocas_tools.windows import LABELS, write_windows

    folder = chain.base / "bad"
    root = folder / "root"
    (folder / "a-file").parent.mkdir(parents=True)
    (folder / "a-file").write_text("not a folder")

    def windows_dataset(name, labels):
        meta, arrays = make_windows(participants=6)
        meta["label"] = labels(meta)

        def fill(writer):
            write_windows(writer.folder, meta, arrays, MODALITIES)
            writer.info.update({"modalities": {n: s.to_json() for n, s in MODALITIES.items()},
                                "labels": list(LABELS), "windows_kept": len(meta)})

        return artifacts.build(artifacts.plan(root / "datasets", name, "prepare", 1,
                                              {"labels": name}), fill)

    def hpm_file(name, change):
        document = json.loads(HPM_FIXTURE.read_text())
        change(document)
        path = folder / f"{name}.json"
        path.write_text(json.dumps(document))
        return path

    def edited_manifest(artifact):
        copy = copy_artifact(artifact, folder / "edited")
        document = json.loads((copy / artifacts.MANIFEST).read_text())
        document["info"]["edited"] = True
        (copy / artifacts.MANIFEST).write_text(json.dumps(document))
        return copy

    partition = copy_artifact(chain.dataset, folder / "partition")
    shutil.copytree(partition / "windows" / "participant=P01", partition / "windows" / "participant=P99")
    fold_7 = copy_artifact(chain.apm, folder / "fold7")
    (fold_7 / "fold_7").mkdir()
    shutil.copyfile(fold_7 / "fold_0" / "model.pt", fold_7 / "fold_7" / "model.pt")
    bare_policy = folder / "bare-policy"
    bare_policy.mkdir()
    for name in ("policy.json", "policy.pt"):
        shutil.copyfile(chain.allocator / name, bare_policy / name)
    tampered_policy = copy_artifact(chain.allocator, folder / "tampered")
    data = bytearray((tampered_policy / "policy.pt").read_bytes())
    data[-100] ^= 0x01
    (tampered_policy / "policy.pt").write_bytes(bytes(data))
    tampered_apm = copy_artifact(chain.apm, folder / "tampered")
    _flip_a_weight_bit(tampered_apm / "fold_1" / "model.pt")
    big = folder / "big-confusion.json"
    big.write_text(json.dumps({"confusion_matrix": [[1e308] * 3, [1, 1, 1], [1, 1, 1]]}))

    def set_source(key, value, source="objective"):
        return lambda document: document["sources"][source].__setitem__(key, value)

    return SimpleNamespace(
        root=root, file=folder / "a-file", missing=folder / "nowhere",
        one_class=windows_dataset("one-class", lambda meta: 0),
        one_class_fold=windows_dataset(  # only P01 has other labels: its test fold trains on one
            "one-class-fold", lambda meta: np.where(meta["participant"] == "P01", meta["label"], 0)),
        edited_dataset=edited_manifest(chain.dataset), edited_apm=edited_manifest(chain.apm),
        partition=partition, fold_7=fold_7, bare_policy=bare_policy,
        tampered_policy=tampered_policy, tampered_apm=tampered_apm, big_confusion=big,
        hpm_list=_write(folder / "list.json", "[1, 2]"),
        hpm_tiny_sigma=hpm_file("tiny-sigma", set_source("sigma", 1e-200)),
        hpm_huge_area=hpm_file("huge-area", set_source("A", 1e308)),
        hpm_huge_slope=hpm_file("huge-slope", set_source("cwl_per_camera", 1e300, "subjective")),
        hpm_source_string=hpm_file("source-string",
                                   lambda d: d["sources"].__setitem__("objective", "gaussian")),
        hpm_inputs_list=hpm_file("inputs-list", lambda d: d.__setitem__("inputs", ["a"])),
        hpm_range_nan=hpm_file("range-nan", set_source("cwl_range", [0.0, "nan"])))


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _expect_input_error(case, chain, bad):
    build, fragment = case
    target = build(chain, bad)
    if callable(target):
        with pytest.raises(InputError) as refused:
            target()
    else:
        with pytest.raises(InputError) as refused:
            main([str(arg) for arg in target] + ["--debug", "--quiet"])
    message = str(refused.value)
    assert fragment in message and len(message.splitlines()) == 1, message


FIT_APM_CASES = {
    "root that is a file": (lambda c, b: ["fit-apm", c.dataset, "--root", b.file, *APM_OPTIONS],
                            "a-file: exists and is not a folder"),
    "a dataset of one class": (lambda c, b: ["fit-apm", b.one_class, "--root", b.root,
                                             *APM_OPTIONS], "every window has label 'low'"),
    "a fold whose training part has one class": (
        lambda c, b: ["fit-apm", b.one_class_fold, "--root", b.root, *APM_OPTIONS],
        "training windows all have label 'low'"),
    "an unlisted partition": (lambda c, b: ["fit-apm", b.partition, "--root", b.root,
                                            *APM_OPTIONS], "participant=P99"),
    "an edited manifest": (lambda c, b: ["fit-apm", b.edited_dataset, "--root", b.root,
                                         *APM_OPTIONS], "edited after the stage wrote it"),
    "an artifact of another stage": (lambda c, b: ["fit-apm", c.apm, "--root", b.root,
                                                   *APM_OPTIONS], "expected 'prepare'"),
    "no such dataset": (lambda c, b: ["fit-apm", b.missing, "--root", b.root, *APM_OPTIONS],
                        "nowhere: no such artifact folder"),
    "a fold out of range": (lambda c, b: ["fit-apm", c.dataset, "--root", b.root, *APM_OPTIONS,
                                          "--fold", "3"], "--fold 3"),
}

FIT_HPM_CASES = {
    "root that is a file": (lambda c, b: ["fit-hpm", "--dataset", c.dataset, "--apm", c.apm,
                                          "--root", b.file], "a-file: exists and is not a folder"),
    "an APM of another dataset": (lambda c, b: ["fit-hpm", "--dataset", c.other, "--apm", c.apm,
                                                "--root", b.root], "do not belong together"),
    "an APM whose manifest was edited": (
        lambda c, b: ["fit-hpm", "--dataset", c.dataset, "--apm", b.edited_apm, "--root", b.root],
        "edited after the stage wrote it"),
    "the inputs swapped": (lambda c, b: ["fit-hpm", "--dataset", c.apm, "--apm", c.dataset,
                                         "--root", b.root], "expected 'prepare'"),
    "alpha NaN": (lambda c, b: ["fit-hpm", "--dataset", c.dataset, "--apm", c.apm, "--alpha",
                                "nan", "--root", b.root], "alpha"),
}

TRAIN_ALLOCATOR_CASES = {
    f"hpm.json with {what}": (lambda c, b, name=name: [
        "train-allocator", "--hpm", getattr(b, name), "--timesteps", "64", "--root", b.root],
        fragment)
    for what, name, fragment in [
        ("sigma 1e-200", "hpm_tiny_sigma", "sigma=1e-200"),
        ("A 1e308", "hpm_huge_area", "peak performance"),
        ("a top-level list", "hpm_list", "the top level is a list"),
        ("a source that is a string", "hpm_source_string", "sources.objective must be an object"),
        ("inputs that are a list", "hpm_inputs_list", "'inputs' must be an object"),
        ("a slope of 1e300", "hpm_huge_slope", "sources.subjective.cwl_per_camera"),
        ("a NaN range", "hpm_range_nan", "cwl_range"),
        ("no file", "missing", "nowhere: no such hpm.json"),
    ]}
TRAIN_ALLOCATOR_CASES.update({
    "root that is a file": (lambda c, b: ["train-allocator", "--hpm", c.fixture_hpm, "--root",
                                          b.file], "a-file: exists and is not a folder"),
    "a dataset as the HPM": (lambda c, b: ["train-allocator", "--hpm", c.dataset, "--root",
                                           b.root], "expected 'fit-hpm'"),
    "eval states beyond memory": (lambda c, b: ["train-allocator", "--hpm", c.fixture_hpm,
                                                "--eval-states", "100000000", "--root", b.root],
                                  "--eval-states 100000000"),
})

EVALUATE_CASES = {
    "a policy folder in no artifact": (lambda c, b: ["evaluate", "--allocator", b.bare_policy,
                                                     "--hpm", HPM_FIXTURE, "--root", b.root],
                                       "not inside an awac artifact"),
    "tampered policy weights": (lambda c, b: ["evaluate", "--allocator", b.tampered_policy,
                                              "--root", b.root], "policy.pt does not match"),
    "states beyond memory": (lambda c, b: ["evaluate", "--allocator", c.allocator, "--states",
                                           "10000000", "--root", b.root], "--states 10000000"),
    "an HPM that is a list": (lambda c, b: ["evaluate", "--allocator", c.allocator, "--hpm",
                                            b.hpm_list, "--root", b.root], "list.json"),
    "root that is a file": (lambda c, b: ["evaluate", "--allocator", c.allocator, "--states",
                                          "20", "--root", b.file], "a-file: exists and is not"),
}

STUDY = ["study", "--teams", "10", "--no-power", "--no-sensitivity"]
STUDY_CASES = {
    "a policy with another HPM": (lambda c, b: [*STUDY, "--allocator", c.allocator, "--hpm",
                                                c.other_hpm, "--root", b.root], "was trained on HPM"),
    "an HPM with sigma 1e-200": (lambda c, b: [*STUDY, "--hpm", b.hpm_tiny_sigma, "--root",
                                               b.root], "sigma=1e-200"),
    "an HPM with A 1e308": (lambda c, b: [*STUDY, "--hpm", b.hpm_huge_area, "--root", b.root],
                            "peak performance"),
    "a confusion matrix that overflows": (lambda c, b: [*STUDY, "--confusion", b.big_confusion,
                                                        "--root", b.root], "overflow"),
    "an APM artifact as the allocator": (lambda c, b: [*STUDY, "--allocator", c.apm, "--root",
                                                       b.root], "expected 'train-allocator'"),
    "alpha 1e308": (lambda c, b: [*STUDY, "--alpha", "1e308", "--root", b.root],
                    "peak performance"),
    "root that is a file": (lambda c, b: [*STUDY, "--root", b.file], "a-file: exists and is not"),
}

ZOO_CASES = {
    "add-apm of an unlisted fold": (lambda c, b: ["zoo", "add-apm", b.fold_7, "--fold", "7",
                                                  "--name", "seven", "--zoo", b.root / "zoo"],
                                    "fold_7/model.pt is not listed"),
    "add-apm of a fold the manifest lacks": (lambda c, b: ["zoo", "add-apm", c.apm, "--fold", "9",
                                                           "--name", "nine", "--zoo",
                                                           b.root / "zoo"], "fold_9"),
    "add-apm of tampered weights": (lambda c, b: ["zoo", "add-apm", b.tampered_apm, "--fold", "1",
                                                  "--name", "t", "--zoo", b.root / "zoo"],
                                    "fold_1/model.pt does not match"),
    "add-allocator of an APM": (lambda c, b: ["zoo", "add-allocator", c.apm, "--name", "a",
                                              "--zoo", b.root / "zoo"], "expected 'train-allocator'"),
    "a zoo folder that is a file": (lambda c, b: ["zoo", "list", "--zoo", b.file], "a-file"),
    "an unknown name": (lambda c, b: ["zoo", "show", "no-such-model", "--zoo", b.root / "zoo"],
                        "no-such-model"),
}


def _load_pretrained(*args, **options):
    from husformer import load_pretrained

    return lambda: load_pretrained(*args, backend="torch", **options)


def _load_policy(path):
    from allocator import load_policy

    return lambda: load_policy(path)


def _allocate(chain, **values):
    from allocator import load_policy

    arguments = {"objective": [1.0, 1.0], "subjective": [0.0, 0.0], "current": [3, 3], **values}
    return lambda: load_policy(chain.allocator).allocate(**arguments)


def _name_that_is_also_a_folder_here(chain, bad):
    """Inside a zoo folder, its model's own folder is named like the model."""
    from husformer.zoo import add_fit_apm

    zoo_root = bad.root / "named-zoo"
    if not (zoo_root / "named").exists():
        add_fit_apm("named", chain.apm, 0, root=zoo_root)
    os.chdir(zoo_root)
    return _load_pretrained("named", zoo_root=zoo_root)


def _hpm_from_json(path):
    from hpm_fit import HumanPerformanceModel

    return lambda: HumanPerformanceModel.from_json(path)


def _team_model(path):
    from allocator.team import load_team_model

    return lambda: load_team_model(path)


LOADER_CASES = {
    "load_pretrained of tampered weights": (
        lambda c, b: _load_pretrained(b.tampered_apm / "fold_1"), "does not match its sha256"),
    "load_pretrained of a file in no artifact": (
        lambda c, b: _load_pretrained(b.bare_policy / "policy.pt"), "verify=False"),
    "load_pretrained of a name that is also a folder here": (
        _name_that_is_also_a_folder_here, "is both a zoo model name and a path"),
    "load_policy of a folder in no artifact": (lambda c, b: _load_policy(b.bare_policy),
                                               "verify=False"),
    "load_policy of tampered weights": (lambda c, b: _load_policy(b.tampered_policy),
                                        "does not match its sha256"),
    "allocate with a NaN objective": (lambda c, b: _allocate(c, objective=[np.nan, 1.0]),
                                      "objective: contains non-finite values"),
    "allocate with a team of three": (lambda c, b: _allocate(c, objective=[1.0, 1.0, 1.0]),
                                      "objective: expected shape (2,)"),
    "an HPM file that is a list": (lambda c, b: _hpm_from_json(b.hpm_list),
                                   "the top level is a list"),
    "a team model with A 1e308": (lambda c, b: _team_model(b.hpm_huge_area), "peak performance"),
    "read_windows of an unlisted partition": (lambda c, b: lambda: read_windows(b.partition),
                                              "participant=P99"),
    "verify of an edited manifest": (lambda c, b: lambda: artifacts.verify(b.edited_dataset),
                                     "edited after the stage wrote it"),
}


@pytest.mark.parametrize("case", FIT_APM_CASES)
def test_fit_apm_bad_input(case, chain, bad):
    _expect_input_error(FIT_APM_CASES[case], chain, bad)


@pytest.mark.parametrize("case", FIT_HPM_CASES)
def test_fit_hpm_bad_input(case, chain, bad):
    _expect_input_error(FIT_HPM_CASES[case], chain, bad)


@pytest.mark.parametrize("case", TRAIN_ALLOCATOR_CASES)
def test_train_allocator_bad_input(case, chain, bad):
    _expect_input_error(TRAIN_ALLOCATOR_CASES[case], chain, bad)


@pytest.mark.parametrize("case", EVALUATE_CASES)
def test_evaluate_bad_input(case, chain, bad):
    _expect_input_error(EVALUATE_CASES[case], chain, bad)


@pytest.mark.parametrize("case", STUDY_CASES)
def test_study_bad_input(case, chain, bad):
    _expect_input_error(STUDY_CASES[case], chain, bad)


@pytest.mark.parametrize("case", ZOO_CASES)
def test_zoo_bad_input(case, chain, bad):
    _expect_input_error(ZOO_CASES[case], chain, bad)


@pytest.mark.parametrize("case", LOADER_CASES)
def test_library_loader_bad_input(case, chain, bad, monkeypatch):
    monkeypatch.chdir(chain.base)  # a case may chdir; the fixture puts it back
    _expect_input_error(LOADER_CASES[case], chain, bad)


# --- reruns are byte-identical -------------------------------------------------------------


def test_no_artifact_file_records_its_staging_path_or_a_lightning_checkpoint(chain):
    """The staging folder's name (``<name>.<pid>-<random>.incomplete``) changes from run
    to run; a file that recorded it, as Lightning's default checkpoint did, would
    make two clean runs differ."""
    for folder in (chain.dataset, chain.apm, chain.fixture_hpm, chain.allocator):
        listed = artifacts.verify(folder)["files"]
        assert not [name for name in listed if name.endswith(".ckpt")]
        for name in listed:
            content = (folder / name).read_bytes()
            assert artifacts.INCOMPLETE_SUFFIX.encode() not in content, name
