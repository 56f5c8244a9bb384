
import pytest

from mocas_tools import artifacts
from mocas_tools.errors import ArtifactError


def _fill(text):
    def fill(writer):
        (writer.folder / "data.txt").write_text(text)
        (writer.folder / "sub").mkdir()
        (writer.folder / "sub" / "more.bin").write_bytes(b"\x00\x01")
        writer.info["rows"] = 2
    return fill


def test_same_inputs_same_fingerprint_changed_param_new_one():
    a = artifacts.fingerprint("prepare", 1, {"window_s": 1.0, "hop_s": 1.0}, {"cohort": "abc"})
    b = artifacts.fingerprint("prepare", 1, {"hop_s": 1.0, "window_s": 1.0}, {"cohort": "abc"})
    assert a == b
    assert artifacts.fingerprint("prepare", 1, {"window_s": 2.0, "hop_s": 1.0}, {"cohort": "abc"}) != a
    assert artifacts.fingerprint("prepare", 2, {"window_s": 1.0, "hop_s": 1.0}, {"cohort": "abc"}) != a
    assert artifacts.fingerprint("prepare", 1, {"window_s": 1.0, "hop_s": 1.0}, {"cohort": "abd"}) != a


def test_build_writes_manifest_with_hashes_and_verifies(tmp_path):
    art = artifacts.plan(tmp_path, "demo", "test-stage", 1, {"x": 1})
    path = artifacts.build(art, _fill("hello"))
    assert path == tmp_path / f"demo-{art.fingerprint}"
    manifest = artifacts.verify(path, "test-stage")
    assert set(manifest["files"]) == {"data.txt", "sub/more.bin"}
    assert manifest["files"]["data.txt"]["sha256"] == artifacts.sha256_file(path / "data.txt")
    assert manifest["info"] == {"rows": 2}
    assert manifest["fingerprint"] == art.fingerprint
    assert "numpy" in manifest["libraries"]


def test_present_artifact_is_skipped_and_force_redoes_it(tmp_path):
    art = artifacts.plan(tmp_path, "demo", "test-stage", 1, {"x": 1})
    artifacts.build(art, _fill("first"))
    calls = []
    artifacts.build(art, lambda w: calls.append(w))
    assert calls == []
    artifacts.build(art, _fill("second"), force=True)
    assert (art.path / "data.txt").read_text() == "second"
    artifacts.verify(art.path)


def test_interrupted_write_leaves_nothing_that_looks_finished(tmp_path):
    art = artifacts.plan(tmp_path, "demo", "test-stage", 1, {"x": 1})

    def crash(writer):
        (writer.folder / "data.txt").write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        artifacts.build(art, crash)
    assert not art.path.exists()
    assert list(tmp_path.iterdir()) == []
    assert not art.is_complete()


def test_failed_force_rerun_keeps_the_good_artifact(tmp_path):
    art = artifacts.plan(tmp_path, "demo", "test-stage", 1, {"x": 1})
    artifacts.build(art, _fill("good"))

    def fail(writer):
        (writer.folder / "data.txt").write_text("bad")
        raise ValueError("boom")

    with pytest.raises(ValueError):
        artifacts.build(art, fail, force=True)
    assert (art.path / "data.txt").read_text() == "good"
    artifacts.verify(art.path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [art.path.name]


def test_tampered_file_is_refused_on_load(tmp_path):
    art = artifacts.plan(tmp_path, "demo", "test-stage", 1, {"x": 1})
    path = artifacts.build(art, _fill("hello"))
    (path / "data.txt").write_text("hellO")
    with pytest.raises(ArtifactError, match="data.txt does not match its sha256"):
        artifacts.verify(path)
    assert not art.is_complete()
    (path / "data.txt").unlink()
    with pytest.raises(ArtifactError, match="missing"):
        artifacts.verify(path)


def test_wrong_stage_and_missing_manifest_are_refused(tmp_path):
    art = artifacts.plan(tmp_path, "demo", "test-stage", 1, {"x": 1})
    path = artifacts.build(art, _fill("hello"))
    with pytest.raises(ArtifactError, match="expected 'prepare'"):
        artifacts.verify(path, "prepare")
    (path / "manifest.json").unlink()
    with pytest.raises(ArtifactError, match="not an artifact"):
        artifacts.verify(path)


def test_params_must_be_plain_json():
    with pytest.raises(TypeError):
        artifacts.fingerprint("s", 1, {"x": float("nan")}, {})
    with pytest.raises(TypeError):
        artifacts.fingerprint("s", 1, {"x": object()}, {})


def test_out_guard_refuses_a_users_folder_and_another_stages_artifact(tmp_path):
    users = tmp_path / "mine"
    users.mkdir()
    (users / "notes.txt").write_text("keep me")
    with pytest.raises(ArtifactError, match="not a reproduce artifact"):
        artifacts.refuse_foreign_folder(users, "reproduce")
    other = artifacts.build(artifacts.plan(tmp_path, "x", "simulate", 1, {}), _fill("a"))
    with pytest.raises(ArtifactError, match="a 'simulate' artifact, not a reproduce artifact"):
        artifacts.refuse_foreign_folder(other, "reproduce")
    artifacts.refuse_foreign_folder(other, "simulate")
    artifacts.refuse_foreign_folder(tmp_path / "absent", "reproduce")
    (tmp_path / "empty").mkdir()
    artifacts.refuse_foreign_folder(tmp_path / "empty", "reproduce")
    assert (users / "notes.txt").read_text() == "keep me"
