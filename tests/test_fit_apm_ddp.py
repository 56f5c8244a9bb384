"""fit-apm under Lightning's DDP on the CPU: two gloo processes, default
settings (the final model included), one complete artifact written by rank 0,
with the fingerprint, metrics keys, folds and classes of a one-process fit (its
weights need not be that fit's: Lightning shards the training windows between
the ranks)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from fixtures import FAST, make_dataset

from mocas_tools import artifacts


def _fit(dataset: Path, root: Path, *options: str) -> subprocess.CompletedProcess:
    environment = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "awac", "fit-apm", str(dataset), "--root",
                           str(root), *FAST, *options], capture_output=True, text=True,
                          env=environment, timeout=600)


@pytest.mark.slow
def test_ddp_on_two_cpu_processes_writes_one_complete_artifact_shaped_as_one_process(tmp_path):
    dataset = make_dataset(tmp_path / "data")
    single = _fit(dataset, tmp_path / "single")
    assert single.returncode == 0, single.stderr
    ddp = _fit(dataset, tmp_path / "ddp", "--strategy", "ddp", "--devices", "2",
               "--accelerator", "cpu")
    assert ddp.returncode == 0, ddp.stderr
    assert "internal error" not in ddp.stderr
    # One path on stdout: rank 0's; the helper rank prints nothing.
    (path,) = ddp.stdout.split()
    ddp_path, single_path = Path(path), Path(single.stdout.split()[-1])
    manifest = artifacts.verify(ddp_path, "fit-apm")
    assert manifest["fingerprint"] == artifacts.verify(single_path, "fit-apm")["fingerprint"]
    ddp_metrics = json.loads((ddp_path / "metrics.json").read_text())
    single_metrics = json.loads((single_path / "metrics.json").read_text())
    assert ddp_metrics.keys() == single_metrics.keys()
    assert ddp_metrics["final"]["trained_on"] == single_metrics["final"]["trained_on"]
    assert len(ddp_metrics["best_epochs"]) == 3
    assert ddp_metrics["labels"] == single_metrics["labels"]
    # Each status line once: the helper rank is silent.
    assert ddp.stderr.count("final model, every window") == 1

    import husformer
    from mocas_tools.windows import read_windows

    predictor = husformer.load_pretrained(ddp_path)
    windows = read_windows(dataset)
    first = {name: array[:4] for name, array in windows.arrays.items()}
    probabilities = predictor.predict_proba(first)
    assert probabilities.shape == (4, len(predictor.labels))
    assert abs(probabilities.sum(axis=1) - 1).max() < 1e-5
