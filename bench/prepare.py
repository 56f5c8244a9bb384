"""Benchmark: `prepare` end to end against mcap_ros2's generic decoding, and
reading throughput of recordings as users bring them.

    .venv/bin/python bench/prepare.py [--cohort datasets/cohort-default] [--workers 1]

On a simulated cohort (made with ``awac simulate --preset default`` when the
folder is absent; datasets/ is git-ignored) it times, in one run:

- ``awac prepare`` from the command line (a new process each time, so
  interpreter start and imports are counted) with --workers N (default 1, so
  both sides use one core), in messages per second of the spec's topics;
- prepare called in this process (imports already paid), the same way;
- decode only, with mcap_ros2's reader
  (``make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()``)
  on a subset of the same bags, in messages per second;
- throughput cases (`THROUGHPUT_CASES`): reading and decoding the spec's
  topics from a recording in another layout, in MB/s of its files on disk.

Each figure is the median of --repeats runs, in wall time and in CPU time
(this process's, or the child's for the command line; CPU time is what to
compare on a loaded machine). The last line is
``cli_vs_generic_decode=<ratio>`` (target: at least 10), by CPU time.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from common import REPO, cpu_seconds, ensure_cohort  # bench/common.py: a script's folder is on sys.path


def children_cpu() -> float:
    return cpu_seconds(resource.RUSAGE_CHILDREN)


def time_cli(cohort: Path, workers: int) -> tuple[float, float, int]:
    """(wall s, CPU s, messages) of one ``awac prepare`` process into a fresh root."""
    from mocas_tools.artifacts import verify

    with tempfile.TemporaryDirectory() as root:
        cpu, started = children_cpu(), time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "awac", "prepare", str(cohort), "--spec",
                               "mocas", "--workers", str(workers), "--root", root, "--quiet"],
                              check=True, capture_output=True, text=True, cwd=REPO)
        wall, cpu = time.perf_counter() - started, children_cpu() - cpu
        path = done.stdout.strip().splitlines()[-1]
        return wall, cpu, verify(path, "prepare")["info"]["messages_read"]


def time_in_process(cohort: Path, workers: int) -> tuple[float, float, int]:
    from mocas_tools.artifacts import verify
    from mocas_tools.prepare import PrepareOptions, prepare
    from mocas_tools.progress import set_quiet
    from mocas_tools.spec import load_spec

    set_quiet(True)
    with tempfile.TemporaryDirectory() as root:
        # With --workers > 1 the pool's processes do the work: their CPU time
        # is this process's children's once the pool has joined them.
        cpu, started = time.process_time() + children_cpu(), time.perf_counter()
        path = prepare(cohort, load_spec("mocas"), PrepareOptions(), root, workers=workers,
                       force=True)
        wall = time.perf_counter() - started
        cpu = time.process_time() + children_cpu() - cpu
        return wall, cpu, verify(path, "prepare")["info"]["messages_read"]


def time_generic(bags: list[Path], topics: set[str]) -> tuple[float, float, int]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    count = 0
    cpu, started = time.process_time(), time.perf_counter()
    for bag in bags:
        with open(bag, "rb") as handle:
            reader = make_reader(handle, decoder_factories=[DecoderFactory()])
            for _ in reader.iter_decoded_messages(topics=sorted(topics)):
                count += 1
    return time.perf_counter() - started, time.process_time() - cpu, count


# ------------------------------------------------------------ throughput cases
#
# A case builds one recording of another layout from a cohort bag into a
# scratch folder and returns its path; the benchmark then times reading and
# decoding the spec's topics from it, in MB/s of its files. Add a case by
# appending (label, builder) to THROUGHPUT_CASES.

def split_zstd_rosbag2(bag: Path, scratch: Path) -> Path:
    """The bag as a rosbag2 folder written by rosbags: 3 files, each zstd per file."""
    sys.path.insert(0, str(REPO / "tests"))
    from rosbag2_fixtures import bag_messages, write_rosbag2

    return write_rosbag2(scratch / "split_zstd", bag_messages(bag), splits=3, compression="file")


E4_EXPORT_MINUTES = 60


def e4_export_folder(bag: Path, scratch: Path) -> Path:
    """An E4 connect session folder of E4_EXPORT_MINUTES (BVP, EDA, TEMP, ACC, HR,
    IBI, tags), written by the tests' generator (fixed seed); the bag is not used."""
    sys.path.insert(0, str(REPO / "tests"))
    from exports_fixtures import write_e4_export

    return write_e4_export(scratch / "e4_session", seconds=E4_EXPORT_MINUTES * 60, seed=0).folder


def e4_export_zip(bag: Path, scratch: Path) -> Path:
    """The same export as the .zip E4 connect downloads (deflate; MB/s of the zip's bytes)."""
    sys.path.insert(0, str(REPO / "tests"))
    from exports_fixtures import E4Export, zip_e4_export

    folder = e4_export_folder(bag, scratch / "unzipped")
    archive = zip_e4_export(E4Export(folder), scratch / "e4_session.zip", subfolder="session")
    shutil.rmtree(folder.parent)
    return archive


THROUGHPUT_CASES: list[tuple[str, Callable[[Path, Path], Path]]] = [
    ("rosbag2 split in 3, zstd per file", split_zstd_rosbag2),
    (f"E4 connect export, {E4_EXPORT_MINUTES} min, folder", e4_export_folder),
    (f"E4 connect export, {E4_EXPORT_MINUTES} min, zip", e4_export_zip),
]


def files_bytes(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def time_read(path: Path, topics: list[str]) -> tuple[float, float]:
    from mocas_tools.sources import read_recording, topic_arrays

    cpu, started = time.process_time(), time.perf_counter()
    recording = read_recording(path, topics)
    for data in recording.topics.values():
        topic_arrays(data)
    return time.perf_counter() - started, time.process_time() - cpu


def medians(runs: list[tuple[float, float]]) -> tuple[float, float]:
    """(wall, CPU) medians of runs given as (wall, CPU) seconds per unit."""
    return statistics.median(run[0] for run in runs), statistics.median(run[1] for run in runs)


def median_line(name: str, runs: list[tuple[float, float]], unit: str) -> str:
    """Units per second, the median over runs given as (wall, CPU) seconds per unit."""
    wall = statistics.median(1 / run[0] for run in runs)
    cpu = statistics.median(1 / run[1] for run in runs)
    return f"{name}={cpu:,.1f} {unit} by CPU time ({wall:,.1f} by wall time)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cohort", type=Path, default=REPO / "datasets" / "cohort-default")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--generic-bags", type=int, default=3,
                        help="bags the (slow) generic decoder reads per repeat")
    args = parser.parse_args()
    ensure_cohort(args.cohort, "--preset", "default")
    from mocas_tools.spec import load_spec

    topics = load_spec("mocas").topics()
    bags = sorted((args.cohort / "recordings").glob("*.mcap"))
    if not bags:
        raise SystemExit(f"{args.cohort}: no .mcap bags (the benchmark reads MCAP)")
    print(f"load average {os.getloadavg()[0]:.2f} at the start", flush=True)

    cli, in_process, generic = [], [], []
    for repeat in range(args.repeats):
        for label, timer, out in (("awac prepare (CLI)", time_cli, cli),
                                  ("prepare in-process", time_in_process, in_process)):
            wall, cpu, messages = timer(args.cohort, args.workers)
            out.append((wall / messages, cpu / messages))
            print(f"{label} run {repeat + 1}: {messages} messages from {len(bags)} bags in "
                  f"{wall:.2f} s wall, {cpu:.2f} s CPU", flush=True)
        subset = bags[repeat * args.generic_bags:(repeat + 1) * args.generic_bags] or bags[:1]
        wall, cpu, messages = time_generic(subset, set(topics))
        generic.append((wall / messages, cpu / messages))
        print(f"generic decode run {repeat + 1}: {messages} messages from {len(subset)} bags in "
              f"{wall:.2f} s wall, {cpu:.2f} s CPU", flush=True)

    throughput = {}
    with tempfile.TemporaryDirectory() as scratch:
        for label, build in THROUGHPUT_CASES:
            try:
                path = build(bags[0], Path(scratch))
            except ImportError as err:
                print(f"{label}: skipped ({err})")
                continue
            size = files_bytes(path)
            runs = [time_read(path, topics) for _ in range(args.repeats)]
            throughput[label] = [(wall / size * 1e6, cpu / size * 1e6) for wall, cpu in runs]
            shutil.rmtree(path, ignore_errors=True)

    print(median_line("cli_msgs_per_s", cli, "msg/s"))
    print(median_line("in_process_msgs_per_s", in_process, "msg/s"))
    print(median_line("generic_decode_msgs_per_s", generic, "msg/s"))
    for label, runs in throughput.items():
        print(median_line(f"read_mb_per_s[{label}]", runs, "MB/s"))
    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    generic_wall, generic_cpu = medians(generic)
    for name, runs in (("in_process", in_process), ("cli", cli)):
        wall, cpu = medians(runs)
        print(f"{name}_vs_generic_decode={generic_cpu / cpu:.2f} "
              f"(wall {generic_wall / wall:.2f})")


if __name__ == "__main__":
    main()
