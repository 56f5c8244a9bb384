"""Shared test fixtures and helpers, made by committed code with a fixed seed.
Tests import what they share from here (or from a writer's own module:
bag_fixtures, exports_fixtures, formats_fixtures, rosbag2_fixtures), never
from another test file.

`make_tiny_cohort(folder, seed=1)` writes exactly what
``awac simulate --preset tiny --seed 1 --out FOLDER`` writes: a `simulate`
artifact with ``recordings/P01_T1.mcap`` ... (5 participants x 3 trials of 20 s,
every topic, clean signals), ``trials.csv``, ``truth.json`` and ``manifest.json``.
It takes a few seconds; share one per test module, e.g.

    @pytest.fixture(scope="module")
    def cohort(tmp_path_factory):
        return make_tiny_cohort(tmp_path_factory.mktemp("cohort") / "tiny")

Also here: window datasets for fit-apm (`make_windows`, `make_dataset`,
`MODALITIES`, the quick run `FAST`), trials drawn from a known performance
model for fit-hpm (`synthetic_trials`, `fake_upstream`), `inspect --json`
(`inspect_json`, `by_name`), a child interpreter's peak memory (`run_child`),
`local_log` and `assert_no_artifact`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from awac.cli import main
from hpm_fit.fit import gaussian
from mocas_tools import artifacts
from mocas_tools.windows import LABELS, ModalityShape, write_windows

REPO = Path(__file__).resolve().parents[1]


def make_tiny_cohort(folder: Path | str, seed: int = 1, bag_format: str = "mcap",
                     participants: int | None = None) -> Path:
    """The tiny preset at ``folder`` (``bag_format`` "mcap" or "db3"; fewer
    ``participants`` for a faster fixture). Returns the folder."""
    from mocas_tools.synthetic.cohort import build_cohort

    return build_cohort(out=Path(folder), preset="tiny", seed=seed, bag_format=bag_format,
                        participants=participants)


def one_torch_thread():
    """Generator for an autouse fixture: tiny tensors, so extra intra-op
    threads only contend on a shared machine and slow tiny training steps
    down many times over. Use as
    ``one_thread = pytest.fixture(autouse=True)(one_torch_thread)``."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def fit_tiny_batch(model, windows, labels, lr: float, steps: int) -> list[str]:
    """Train ``model`` on one batch with Adam; returns the names of the
    parameters that got no gradient at the first step. The model is left in
    eval mode."""
    import torch

    optimiser = torch.optim.Adam(model.parameters(), lr=lr)
    silent = None
    for _ in range(steps):
        optimiser.zero_grad()
        torch.nn.functional.cross_entropy(model(windows), labels).backward()
        if silent is None:
            silent = [name for name, p in model.named_parameters()
                      if p.grad is None or not p.grad.abs().sum() > 0]
        optimiser.step()
    model.eval()
    return silent or []


# ---------------------------------------------------------------- artifacts and tables

def assert_no_artifact(root):
    """No dataset under ``root``: a refused prepare left nothing behind."""
    datasets = root / "datasets"
    assert not datasets.exists() or list(datasets.iterdir()) == []


def local_log(folder, zone: str) -> pd.DataFrame:
    """The folder's trials.csv with its times as naive local text (pandas' tz_convert)
    instead of start_ns/end_ns."""
    trials = pd.read_csv(folder / "trials.csv")
    for column in ("start", "end"):
        times = pd.to_datetime(trials.pop(f"{column}_ns"), unit="ns", utc=True)
        trials[column] = times.dt.tz_convert(zone).dt.strftime("%Y-%m-%d %H:%M:%S.%f")
    trials.to_csv(folder / "trials.csv", index=False)
    return trials


# ---------------------------------------------------------------- awac inspect

def inspect_json(capsys, *paths, options=()):
    """(exit code, the parsed JSON report, stderr) of ``awac inspect PATHS --json``."""
    capsys.readouterr()
    code = main(["inspect", *map(str, paths), "--json", *options])
    captured = capsys.readouterr()
    return code, json.loads(captured.out), captured.err


def by_name(entry):
    """An inspected recording's topics by name."""
    return {topic["name"]: topic for topic in entry["topics"]}


# ---------------------------------------------------------------- fit-apm: window datasets

MODALITIES = {"eeg": ModalityShape(5, 32, 32.0, ["AF3", "T7", "Pz", "T8", "AF4"]),
              "gsr": ModalityShape(1, 4, 4.0, ["gsr"]),
              "hr": ModalityShape(1, 1, 1.0, ["hr"])}


def make_windows(participants: int = 6, trials: int = 3, windows_per_trial: int = 12,
                 seed: int = 0) -> tuple[pd.DataFrame, dict[str, np.ndarray]]:
    """Window rows and MODALITIES arrays in which the label moves EEG alpha, GSR and
    HR, over a per-participant offset."""
    rng = np.random.default_rng(seed)
    rows = []
    for p in range(participants):
        for trial in range(1, trials + 1):
            level = (trial - 1 + p) % 3
            for window in range(windows_per_trial):
                rows.append({"participant": f"P{p + 1:02d}", "trial": trial, "window": window,
                             "t_start_ns": window * 10**9, "cameras": level + 2,
                             "robot_speed": 200, "label": level,
                             "isa": float(level - 1), "score": 10.0})
    meta = pd.DataFrame(rows)
    n = len(meta)
    level = meta["label"].to_numpy()
    person = meta["participant"].str[1:].astype(int).to_numpy()
    offset = rng.normal(size=participants + 1)[person]
    t = np.arange(32) / 32.0
    alpha = (2.0 - 0.8 * level)[:, None, None] * np.sin(2 * np.pi * 10 * t + rng.uniform(0, 6, (n, 5, 1)))
    arrays = {
        "eeg": (4000 + 50 * offset[:, None, None] + alpha + rng.normal(0, 1.0, (n, 5, 32))),
        "gsr": (2.0 + 0.5 * level + 0.3 * offset)[:, None, None] + rng.normal(0, 0.3, (n, 1, 4)),
        "hr": (70 + 5 * level + 3 * offset)[:, None, None] + rng.normal(0, 3, (n, 1, 1)),
    }
    return meta, {name: array.astype(np.float32) for name, array in arrays.items()}


def make_dataset(root, seed: int = 0, **sizes):
    """`make_windows` as a prepare artifact under ``root/datasets``."""
    meta, arrays = make_windows(seed=seed, **sizes)
    return windows_artifact(root, "test", {"seed": seed, **sizes}, meta, arrays)


def windows_artifact(root, name: str, params: dict, meta, arrays):
    """A prepare artifact at root/datasets of these windows (of MODALITIES)."""
    art = artifacts.plan(root / "datasets", name, "prepare", 1, params)

    def fill(writer):
        write_windows(writer.folder, meta, arrays, MODALITIES)
        writer.info.update({"modalities": {n: s.to_json() for n, s in MODALITIES.items()},
                            "labels": list(LABELS), "windows_kept": len(meta)})

    return artifacts.build(art, fill)


# One process: spawning fold workers costs more than these tiny folds.
FAST_RUN = ["--folds", "3", "--max-epochs", "2", "--batch-size", "16", "--jobs", "1"]
FAST = [*FAST_RUN, "--husformer.width", "10", "--husformer.layers", "1"]


# ---------------------------------------------------------------- fit-hpm: trials of a known model

# The known model the synthetic trials below are drawn from. The latent CWL is
# on the ISA scale, so the subjective source sees it directly and the
# objective source (the APM's 0..2 level) sees (latent + 2) / 2.
TRUE_MU, TRUE_SIGMA = 0.4, 1.1
TRUE_SUBJECTIVE_PER_CAMERA = 0.8
CAMERAS_PER_TRIAL = (1, 2, 3, 4, 5, 1, 3, 5, 3)


def synthetic_trials(seed: int, participants: int = 10, score_noise: float = 0.05):
    """Trials whose score follows the known Gaussian of the latent CWL, with a
    per-participant CWL offset and score scale (which normalisation removes)."""
    rng = np.random.default_rng(seed)
    trials, objective = [], []
    for index in range(participants):
        name = f"P{index + 1:02d}"
        offset = rng.normal(0.0, 0.3)
        scale = rng.uniform(20, 60)
        for trial, cameras in enumerate(CAMERAS_PER_TRIAL, start=1):
            latent = offset + TRUE_SUBJECTIVE_PER_CAMERA * (cameras - 3) + rng.normal(0.0, 0.2)
            latent = float(np.clip(latent, -2.0, 2.0))   # an ISA rating is on its scale, -2..2
            performance = gaussian(latent, TRUE_MU, TRUE_SIGMA, 2.0)
            score = scale * performance * (1.0 + rng.normal(0.0, score_noise))
            trials.append({"participant": name, "trial": trial, "cameras": cameras,
                           "robot_speed": 100, "isa": latent, "score": score})
            objective.append({"participant": name, "trial": trial, "objective_cwl": (latent + 2) / 2})
    return pd.DataFrame(trials), pd.DataFrame(objective)


def fake_upstream(root: Path, trials: pd.DataFrame, objective: pd.DataFrame, expected_cwl_nan=False):
    """A tiny prepare artifact (trials.parquet) and fit-apm artifact (oof.parquet)."""
    def fill_dataset(writer):
        pq.write_table(pa.Table.from_pandas(trials, preserve_index=False), writer.folder / "trials.parquet")

    windows = objective.loc[objective.index.repeat(2)].reset_index(drop=True)
    windows["window"] = np.tile([0, 1], len(objective))
    # two windows whose mean is the trial's objective CWL
    windows["expected_cwl"] = windows["objective_cwl"] + np.tile([-0.05, 0.05], len(objective))
    if expected_cwl_nan:
        windows.loc[1, "expected_cwl"] = np.nan
    windows["label"], windows["fold"] = 1, 0
    oof = windows.drop(columns="objective_cwl")

    def fill_apm(writer):
        pq.write_table(pa.Table.from_pandas(oof, preserve_index=False), writer.folder / "oof.parquet")

    dataset = artifacts.build(
        artifacts.plan(root / "datasets", "tiny", "prepare", 1, {"n": len(trials)}), fill_dataset)
    apm = artifacts.build(
        artifacts.plan(root / "checkpoints" / "apm", "tiny", "fit-apm", 1,
                       {"nan": expected_cwl_nan}, {"dataset": artifacts.verify(dataset)["fingerprint"]}),
        fill_apm)
    return dataset, apm


# ---------------------------------------------------------------- a child interpreter's peak memory

PEAK_RSS_BYTES = 500 * 2**20


def run_child(code: str, timeout: float = 60) -> tuple[str, int]:
    """Run ``code`` in a fresh interpreter; (its last stdout line, its peak RSS)."""
    # VmHWM, not getrusage's ru_maxrss: Linux carries ru_maxrss across fork and
    # exec, so a child of a large pytest process would report the parent's peak.
    script = code + textwrap.dedent("""
        with open("/proc/self/status") as status:
            print(next(int(line.split()[1]) * 1024 for line in status
                       if line.startswith("VmHWM:")))
    """)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "tests")]),
           "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=REPO)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.strip().splitlines()
    return lines[-2], int(lines[-1])


READ_AND_REPORT = """
from mocas_tools.errors import InputError
from mocas_tools.inspect import inspect_paths
from mocas_tools.sources import read_recording
from mocas_tools.spec import load_spec
try:
    if {reader!r} == "inspect":
        # inspect describes a damaged file (a note) and refuses an unreadable one
        (entry,) = inspect_paths([{path!r}], load_spec("mocas")).recordings
        print("InputError:" if entry.get("error") else "note:",
              entry.get("error") or " ".join(entry.get("notes", [])))
    else:
        read_recording({path!r})
        print("READ")
except InputError as err:
    print("InputError:", " ".join(str(err).split()))
"""
