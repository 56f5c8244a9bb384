"""Benchmark: fit-apm's peak memory as the window dataset grows.

    python bench/memory.py [--work datasets/bench-memory] [--factors 1 4 16] [--code DIR]
                           [--dataset PREPARED ...]

Prepares the tiny synthetic cohort once (``awac simulate --preset tiny``,
``awac prepare``; into --work, which datasets/ keeps out of git), then writes
datasets of 1x, 4x and 16x the windows of a base dataset with the same
Parquet schema, as prepare artifacts: the tiny dataset's participants
repeated under new names (``P01-r2``, ...; --base-copies of them in every
dataset), and for Nx each of their trials N times (numbered on), so the
files stay as many and grow longer; each copy's values scaled by 1 + N(0,
1e-3) so that it compresses as distinct windows do; written one participant
copy at a time through `mocas_tools.windows.write_windows`.
On each it runs ``awac fit-apm`` in a fresh child process (Husformer width
10, one epoch, fold 0 of 2, one thread) and reads the child's own peak
resident memory as it ends (VmHWM in /proc/self/status: getrusage's
``ru_maxrss`` of children is carried across fork and exec, so a child would
report at least the parent's peak). Prints a markdown table: windows, Parquet
MB, peak RSS MB, its ratio to the smallest dataset's, seconds of the child.

``--dataset`` adds a row for a prepare artifact of one's own (ratio to
the first row). ``--code DIR`` runs the child with another checkout's ``awac`` first on
PYTHONPATH (e.g. one from before fit-apm streamed its windows), on the same
datasets.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

from common import REPO  # bench/common.py: a script's folder is on sys.path

FIT_OPTIONS = ["--folds", "2", "--fold", "0", "--max-epochs", "1", "--batch-size", "64",
               "--husformer.width", "10", "--husformer.layers", "1", "--jobs", "1",
               "--threads", "1", "--quiet"]

# The child: fit-apm in this process, then its own peak resident memory.
CHILD = """
import sys
from awac.cli import main
code = main(sys.argv[1:])
peak = [line.split()[1] for line in open('/proc/self/status') if line.startswith('VmHWM:')]
print(f'peak_rss_kb={peak[0]}', flush=True)
sys.exit(code)
"""


def base_dataset(work: Path) -> Path:
    """The tiny cohort, prepared (made once)."""
    from mocas_tools.artifacts import verify

    cohort, root = work / "cohort-tiny", work / "root"
    marker = work / "tiny-dataset.txt"
    if marker.is_file():
        return Path(marker.read_text().strip())
    subprocess.run([sys.executable, "-m", "awac", "simulate", "--preset", "tiny", "--seed", "0",
                    "--out", str(cohort), "--quiet"], check=True, cwd=REPO)
    found = subprocess.run([sys.executable, "-m", "awac", "prepare", str(cohort), "--root",
                            str(root), "--quiet"], check=True, cwd=REPO, capture_output=True,
                           text=True)
    dataset = Path(found.stdout.strip().splitlines()[-1])
    verify(dataset, "prepare")
    marker.write_text(f"{dataset}\n")
    return dataset


def replicated(tiny: Path, participant_copies: int, trial_copies: int, work: Path) -> Path:
    """A prepare artifact holding ``participant_copies`` of every participant
    of ``tiny``, each with ``trial_copies`` of every trial (numbered on): the
    same files, each longer, as the dataset grows."""
    import numpy as np
    import pandas as pd

    from mocas_tools import artifacts
    from mocas_tools.windows import read_windows, write_windows

    windows = read_windows(tiny)
    info = windows.manifest["info"]
    plan = artifacts.plan(work / "datasets", f"replicated-{participant_copies}x{trial_copies}",
                          "prepare", 1, {"participants": participant_copies,
                                         "trials": trial_copies, "jitter": 1e-3},
                          {"dataset": windows.manifest["fingerprint"]})
    if plan.is_complete():
        return plan.path
    trial_span = int(windows.meta["trial"].max())

    def copied(copy: int, repeat: int) -> dict[str, np.ndarray]:
        # Each copy scaled by its own 1 + N(0, 1e-3) per value, so that the
        # Parquet compresses as distinct windows do, not as repeats.
        rng = np.random.default_rng([copy, repeat])
        return {name: (array * (1 + 1e-3 * rng.standard_normal(array.shape))).astype(np.float32)
                for name, array in windows.arrays.items()}

    def fill(writer) -> None:
        for copy in range(participant_copies):  # one participant copy's files at a time
            metas, parts = [], []
            for repeat in range(trial_copies):
                meta = windows.meta.copy()
                meta["trial"] = meta["trial"] + repeat * trial_span
                if copy:
                    meta["participant"] = meta["participant"] + f"-r{copy + 1}"
                metas.append(meta)
                parts.append(copied(copy, repeat))
            arrays = {name: np.concatenate([part[name] for part in parts])
                      for name in windows.arrays}
            write_windows(writer.folder, pd.concat(metas, ignore_index=True), arrays,
                          windows.modalities)
        writer.info.update({"modalities": info["modalities"], "labels": windows.labels,
                            "windows_kept": participant_copies * trial_copies * len(windows)})

    return artifacts.build(plan, fill)


def measure(dataset: Path, root: Path, code: Path) -> tuple[float, float]:
    """Peak RSS (MB) and wall seconds of fit-apm on ``dataset`` in a fresh child."""
    environment = {**os.environ, "PYTHONPATH": os.pathsep.join([str(code), str(code / "checkpoints"
                                                                              / "zoo")]),
                   "OMP_NUM_THREADS": "1"}
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", CHILD, "fit-apm", str(dataset), "--root",
                           str(root), "--force", *FIT_OPTIONS], cwd=code, env=environment,
                          capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        sys.exit(f"fit-apm failed on {dataset}:\n{done.stderr[-2000:]}")
    peak = [line for line in done.stdout.splitlines() if line.startswith("peak_rss_kb=")]
    return int(peak[-1].split("=")[1]) / 1024, seconds


def parquet_mb(dataset: Path) -> float:
    return sum(path.stat().st_size for path in (dataset / "windows").rglob("*.parquet")) / 2**20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, default=REPO / "datasets" / "bench-memory")
    parser.add_argument("--factors", type=int, nargs="+", default=[1, 4, 16])
    parser.add_argument("--base-copies", type=int, default=4,
                        help="copies of the tiny dataset's participants (in every dataset)")
    parser.add_argument("--code", type=Path, default=REPO,
                        help="the checkout whose awac runs fit-apm (default: this one)")
    parser.add_argument("--dataset", type=Path, action="append", default=[],
                        help="a prepare artifact to measure too (a row of its own; repeatable)")
    args = parser.parse_args()
    from mocas_tools.artifacts import verify

    work = args.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    tiny = base_dataset(work)
    named = [(f"{factor}x", replicated(tiny, args.base_copies, factor, work))
             for factor in args.factors]
    named += [(path.name, path.resolve()) for path in args.dataset]
    rows, first = [], None
    for name, dataset in named:
        windows = verify(dataset, "prepare")["info"]["windows_kept"]
        peak, seconds = measure(dataset, work / "fit-root", args.code.resolve())
        first = first or peak
        rows.append(f"| {name} | {windows} | {parquet_mb(dataset):.1f} | {peak:.0f} | "
                    f"{peak / first:.2f} | {seconds:.1f} |")
        print(f"{name}: {windows} windows, peak {peak:.0f} MB, {seconds:.1f} s",
              file=sys.stderr, flush=True)
    print(f"fit-apm {' '.join(FIT_OPTIONS)} (code: {args.code.resolve()})\n")
    print("| dataset | windows | Parquet MB | peak RSS MB | ratio to 1x | seconds |")
    print("| --- | --- | --- | --- | --- | --- |")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
