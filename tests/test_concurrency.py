"""Stages as separate processes: two runs of one stage into one root at once,
a run killed with SIGKILL, and the worker processes of a killed parent.

Each test starts `python -m awac ...` (or a small script) as a real process,
because locks, staging folders and orphaned workers only show between
processes. The data are the tiny cohort (tests/fixtures.py) and the fit-apm
test's synthetic window dataset, both made here with fixed seeds.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from fixtures import FAST, make_dataset, make_tiny_cohort
from mocas_tools import artifacts
from mocas_tools.windows import read_windows

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not sys.platform.startswith("linux"),
                                 reason="reads /proc to find worker processes")]

TIMEOUT_S = 600


class Run:
    """`python -m awac ARGS` in its own process, its output in files (so that
    a test can watch stderr while it runs)."""

    def __init__(self, folder: Path, *args) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.out, self.err = folder / "stdout", folder / "stderr"
        with open(self.out, "w") as out, open(self.err, "w") as err:
            self.process = subprocess.Popen([sys.executable, "-m", "awac", *map(str, args)],
                                            stdout=out, stderr=err)

    def stderr(self) -> str:
        return self.err.read_text()

    def finish(self) -> tuple[int, str, str]:
        code = self.process.wait(timeout=TIMEOUT_S)
        return code, self.out.read_text(), self.stderr()


def _wait_for(condition, what: str, process: subprocess.Popen | None = None,
              timeout_s: float = TIMEOUT_S):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = condition()
        if found:
            return found
        if process is not None and process.poll() is not None:
            out, err = process.communicate()
            pytest.fail(f"the process ended (exit {process.returncode}) before {what}:\n{err}")
        time.sleep(0.05)
    pytest.fail(f"timed out waiting for {what}")


def _staging(folder: Path) -> list[Path]:
    return sorted(folder.glob(f"*{artifacts.INCOMPLETE_SUFFIX}")) if folder.is_dir() else []


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    return make_tiny_cohort(tmp_path_factory.mktemp("cohort") / "tiny", participants=3)


@pytest.fixture(scope="module")
def reference(cohort, tmp_path_factory):
    """The cohort's dataset made by one undisturbed run."""
    from awac.cli import main

    root = tmp_path_factory.mktemp("reference")
    assert main(["prepare", str(cohort), "--root", str(root), "--quiet"]) == 0
    (path,) = (root / "datasets").iterdir()
    return path


def test_two_prepares_at_once_take_turns_and_share_one_whole_dataset(cohort, reference, tmp_path):
    root = tmp_path / "root"
    lock = root / "datasets" / f".{reference.name}{artifacts.LOCK_SUFFIX}"
    # Hold the dataset's lock while both start, so both reach it and wait.
    with artifacts.exclusive_lock(lock):
        runs = [Run(tmp_path / f"run{k}", "prepare", cohort, "--root", root) for k in range(2)]
        for run in runs:
            _wait_for(lambda: "another run is writing" in run.stderr(), "the run to wait",
                      run.process)
    (code_1, out_1, err_1), (code_2, out_2, err_2) = (run.finish() for run in runs)
    assert (code_1, code_2) == (0, 0), err_1 + err_2
    path = root / "datasets" / reference.name
    assert out_1.strip().splitlines()[-1] == out_2.strip().splitlines()[-1] == str(path)
    # One built it, the other waited again and then reused what it published.
    assert ("made by another run meanwhile" in err_1) != ("made by another run meanwhile" in err_2)
    manifest = artifacts.verify(path, "prepare")
    assert len(read_windows(path, manifest, modalities=[])) == manifest["info"]["windows_kept"] > 0
    assert manifest["files"] == artifacts.verify(reference)["files"]
    # Nothing else is left: no staging folder, no lock file.
    assert [p.name for p in (root / "datasets").iterdir()] == [path.name]


def test_kill_9_leaves_only_staging_and_a_rerun_is_byte_identical(cohort, reference, tmp_path):
    from awac.cli import main

    root = tmp_path / "killed"
    victim = Run(tmp_path / "victim", "prepare", cohort, "--root", root)
    _wait_for(lambda: _staging(root / "datasets"), "the staging folder", victim.process)
    victim.process.send_signal(signal.SIGKILL)
    victim.process.wait(timeout=60)
    left = sorted(p.name for p in (root / "datasets").iterdir())
    assert left and all(name.endswith((artifacts.INCOMPLETE_SUFFIX, artifacts.LOCK_SUFFIX))
                        for name in left), left
    # The dead run's lock and staging block nothing; the re-run removes its staging.
    assert main(["prepare", str(cohort), "--root", str(root), "--quiet"]) == 0
    assert [p.name for p in (root / "datasets").iterdir()] == [reference.name]
    rerun = artifacts.verify(root / "datasets" / reference.name)
    assert rerun["files"] == artifacts.verify(reference)["files"]


def test_two_fit_apm_runs_at_once_both_succeed_with_a_whole_artifact(tmp_path):
    dataset = make_dataset(tmp_path / "data")
    root = tmp_path / "root"
    command = ["fit-apm", dataset, "--root", root, *FAST]
    first = Run(tmp_path / "first", *command)
    _wait_for(lambda: _staging(root / "checkpoints" / "apm" / "folds"),
              "the first run's fold staging folder", first.process)
    # Pause the first inside its first fold (holding that fold's lock) until
    # the second has reached the lock: then each waits for what the other is
    # building and reuses it, and both merge the same folds.
    first.process.send_signal(signal.SIGSTOP)
    try:
        second = Run(tmp_path / "second", *command)
        _wait_for(lambda: "another run is writing" in second.stderr(), "the second run to wait",
                  second.process)
    finally:
        first.process.send_signal(signal.SIGCONT)
    (code_1, out_1, err_1), (code_2, out_2, err_2) = first.finish(), second.finish()
    assert (code_1, code_2) == (0, 0), err_1 + err_2
    merged = Path(out_1.strip().splitlines()[-1])
    assert out_2.strip().splitlines()[-1] == str(merged)
    assert "made by another run meanwhile" in err_1 + err_2
    manifest = artifacts.verify(merged, "fit-apm")
    for k in range(3):
        for name in ("model.pt", "metrics.json", "predictions.parquet", "logs/metrics.csv"):
            assert f"fold_{k}/{name}" in manifest["files"]
    assert "final/model.pt" in manifest["files"]
    folds = root / "checkpoints" / "apm" / "folds"
    stages = sorted(artifacts.verify(folder)["stage"] for folder in folds.iterdir())
    assert stages == ["fit-apm-final", *["fit-apm-fold"] * 3]
    assert sorted(p.name for p in (root / "checkpoints" / "apm").iterdir()) == sorted(
        ["folds", merged.name])


# --- workers die with their parent ----------------------------------------------------


def _stat_fields(pid: int) -> list[str] | None:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text.rsplit(")", 1)[1].split()  # [state, ppid, ...]; the name may hold spaces


def _children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            fields = _stat_fields(int(entry.name))
            if fields is not None and int(fields[1]) == pid:
                found.append(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    fields = _stat_fields(pid)
    return fields is not None and fields[0] not in ("Z", "X")  # a zombie has ended


def _command_line(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _replace(options: list[str], values: dict[str, str]) -> list[str]:
    options = list(options)
    for flag, value in values.items():
        options[options.index(flag) + 1] = value
    return options


def _kill_parent_and_expect_workers_gone(parent: subprocess.Popen, workers: list[int]) -> None:
    assert all(_alive(pid) for pid in workers)
    parent.send_signal(signal.SIGKILL)
    parent.wait(timeout=60)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(_alive(pid) for pid in workers):
        time.sleep(0.1)
    survivors = [pid for pid in workers if _alive(pid)]
    for pid in survivors:  # do not leave them running after a failure
        os.kill(pid, signal.SIGKILL)
    assert not survivors, f"workers outlived their killed parent: {survivors}"


def test_fit_apm_jobs_workers_die_when_the_parent_is_killed(tmp_path):
    dataset = make_dataset(tmp_path / "data")
    # Two workers with folds that would train for a long time.
    options = _replace(FAST, {"--jobs": "2", "--max-epochs": "500"})
    run = Run(tmp_path / "run", "fit-apm", dataset, "--root", tmp_path / "root", *options,
              "--patience", "1000")
    parent = run.process

    def spawned_workers():
        workers = [pid for pid in _children(parent.pid) if "spawn_main" in _command_line(pid)]
        return workers if len(workers) == 2 else None

    workers = _wait_for(spawned_workers, "two fold workers", parent)
    # Let them get into training (reading the windows), not just started.
    _wait_for(lambda: _staging(tmp_path / "root" / "checkpoints" / "apm" / "folds"),
              "a fold's staging folder", parent)
    _kill_parent_and_expect_workers_gone(parent, workers)


def test_prepare_workers_die_when_the_parent_is_killed(tmp_path):
    # prepare's own run_jobs, with recordings that take minutes each.
    script = textwrap.dedent("""
        import time
        import mocas_tools.prepare as prepare

        def slow_recording(job):
            time.sleep(300)

        prepare.prepare_recording = slow_recording
        jobs = [prepare.RecordingJob(str(i), str(i), [], {}, {}) for i in range(4)]
        prepare.run_jobs(jobs, workers=2)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script])

    def forked_workers():
        workers = [pid for pid in _children(parent.pid)
                   if "resource_tracker" not in _command_line(pid)]
        return workers if len(workers) == 2 else None

    workers = _wait_for(forked_workers, "two prepare workers", parent, timeout_s=120)
    time.sleep(1.0)  # past the pool's initializer
    _kill_parent_and_expect_workers_gone(parent, workers)
