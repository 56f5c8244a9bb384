"""Benchmark: `prepare` of many short trials (issue 23, "slow at scale").

    .venv/bin/python bench/many_trials.py [--trials 2000 8000 100000] [--quick] [--repeats 3]

For each N it writes (once, into datasets/many-trials-N/, git-ignored) a
recordings folder of N back-to-back one-second trials: MCAP bags of
`TRIALS_PER_RECORDING` seconds each (a 16 Hz signal with clock jitter, so the
cubic interpolation runs, resampled to --rate 32 Hz, and a 4 Hz one kept at
its rate), written with a fixed seed by the tests' MCAP writer (mcap's
Writer, mcap_ros2's serialiser), and a trials.csv. It then times `prepare` in this process
(imports paid), printing seconds (wall and CPU) and ms per trial, the median
of --repeats runs. --quick: N = 200 and 2,000, one repeat.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from common import REPO, cpu_seconds  # bench/common.py: a script's folder is on sys.path

NS = 1_000_000_000
TRIALS_PER_RECORDING = 10_000
FAST_HZ, SLOW_HZ = 16, 4
T0_NS = 1_700_000_000 * NS
SPEC = f"""
name = "many-trials"
[modalities.bvp]
topic = "e4/bvp"
type = "std_msgs/msg/Float32"
native_rate_hz = {FAST_HZ}
[modalities.gsr]
topic = "e4/gsr"
type = "std_msgs/msg/Float32"
native_rate_hz = {SLOW_HZ}
target_rate_hz = {SLOW_HZ}
"""
RATE_HZ = 2.0 * FAST_HZ


def write_recording(path: Path, seconds: int, start_ns: int, rng: np.random.Generator) -> None:
    """One bag: ``seconds`` (plus a second either side) of both signals."""
    sys.path.insert(0, str(REPO / "tests"))
    from bag_fixtures import write_mcap

    topics = {}
    for topic, rate in (("e4/bvp", FAST_HZ), ("e4/gsr", SLOW_HZ)):
        count = (seconds + 2) * rate
        jitter_ns = rng.integers(-2_000_000, 2_000_000, count)
        times_ns = start_ns - NS + np.arange(count) * (NS // rate) + jitter_ns
        t = (times_ns - start_ns) / NS
        values = np.sin(2 * np.pi * 1.1 * t) + 0.1 * rng.standard_normal(count)
        topics[topic] = ("std_msgs/msg/Float32", times_ns, values.astype(np.float32))
    write_mcap(path, topics, chunk_size=1 << 20)


def write_cohort(folder: Path, trials: int, seed: int = 0) -> Path:
    """``folder`` with recordings/ and trials.csv of ``trials`` one-second trials (made once)."""
    if (folder / "trials.csv").is_file():
        return folder
    rng = np.random.default_rng(seed)
    (folder / "recordings").mkdir(parents=True, exist_ok=True)
    rows = []
    for number, first in enumerate(range(0, trials, TRIALS_PER_RECORDING)):
        count = min(TRIALS_PER_RECORDING, trials - first)
        start_ns = T0_NS + number * 100_000 * NS
        name = f"recordings/P{number + 1:02d}.mcap"
        write_recording(folder / name, count, start_ns, rng)
        starts = start_ns + np.arange(count) * NS
        rows.append(pd.DataFrame({
            "participant": f"P{number + 1:02d}", "trial": np.arange(count) + 1,
            "recording": name, "start_ns": starts, "end_ns": starts + NS,
            "workload": np.array(["low", "medium", "high"])[np.arange(count) % 3]}))
    pd.concat(rows).to_csv(folder / "trials.csv", index=False)
    (folder / "spec.toml").write_text(SPEC)
    return folder


def time_prepare(folder: Path) -> tuple[float, float, int]:
    """(wall s, CPU s, windows kept) of one in-process prepare into a fresh root."""
    from mocas_tools.artifacts import verify
    from mocas_tools.prepare import PrepareOptions, prepare
    from mocas_tools.progress import set_quiet
    from mocas_tools.spec import load_spec

    set_quiet(True)
    spec = load_spec(folder / "spec.toml")
    with tempfile.TemporaryDirectory() as root:
        cpu, started = cpu_seconds(), time.perf_counter()
        path = prepare(folder, spec, PrepareOptions(rate_hz=RATE_HZ), root, force=True)
        wall, cpu = time.perf_counter() - started, cpu_seconds() - cpu
        return wall, cpu, verify(path, "prepare")["info"]["windows_kept"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, nargs="+", default=[2_000, 8_000, 100_000])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="N = 200 and 2,000, one repeat")
    parser.add_argument("--data", type=Path, default=REPO / "datasets")
    args = parser.parse_args()
    counts, repeats = ([200, 2_000], 1) if args.quick else (args.trials, args.repeats)
    for count in counts:
        folder = write_cohort(args.data / f"many-trials-{count}", count)
        runs = []
        for repeat in range(repeats):
            wall, cpu, kept = time_prepare(folder)
            runs.append((wall, cpu))
            print(f"N={count} run {repeat + 1}: {kept} windows in {wall:.2f} s wall, "
                  f"{cpu:.2f} s CPU", flush=True)
        wall = statistics.median(run[0] for run in runs)
        cpu = statistics.median(run[1] for run in runs)
        print(f"trials={count} seconds={wall:.2f} (CPU {cpu:.2f}) "
              f"ms_per_trial={wall / count * 1e3:.3f} (CPU {cpu / count * 1e3:.3f})", flush=True)


if __name__ == "__main__":
    main()
