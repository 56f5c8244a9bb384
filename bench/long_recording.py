"""Benchmark: prepare's peak memory on one long recording.

    python bench/long_recording.py [--hours 1 10] [--work datasets/bench-long-recording]

For each length it writes (once, into --work, which datasets/ keeps out of
git) a recordings folder of one E4 connect export of that many hours (the
tests' export writer, tests/exports_fixtures.py: BVP 64 Hz, ACC 32 Hz, EDA
and TEMP 4 Hz, HR, IBI, tags) and a trials.csv of one trial spanning it,
then runs ``awac prepare --spec e4`` on it in a fresh child process and reads
the child's own peak resident memory as it ends (VmHWM in
/proc/self/status). Prints a markdown table: hours, messages, peak RSS MB,
its ratio to the shortest recording's, seconds of the child.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import REPO  # bench/common.py: a script's folder is on sys.path

NS = 1_000_000_000

# The child: prepare in this process, then its own peak resident memory.
CHILD = """
import sys
from awac.cli import main
code = main(sys.argv[1:])
peak = [line.split()[1] for line in open('/proc/self/status') if line.startswith('VmHWM:')]
print(f'peak_rss_kb={peak[0]}', flush=True)
sys.exit(code)
"""


def recordings(work: Path, hours: float) -> Path:
    """A folder of one ``hours``-long E4 export and its one trial (made once)."""
    folder = work / f"e4-{hours:g}h"
    if (folder / "trials.csv").is_file():
        return folder
    sys.path.insert(0, str(REPO / "tests"))
    from exports_fixtures import E4_START_S, write_e4_export

    seconds = int(hours * 3600)
    write_e4_export(folder / "session", seconds=seconds, seed=0)
    start_ns = (E4_START_S + 1) * NS
    end_ns = start_ns + (seconds - 2) * NS  # inside the export on both sides
    (folder / "trials.csv").write_text("participant,trial,recording,start_ns,end_ns,workload\n"
                                       f"P01,1,session,{start_ns},{end_ns},low\n")
    return folder


def measure(folder: Path, root: Path) -> dict[str, float]:
    started = time.perf_counter()
    result = subprocess.run([sys.executable, "-c", CHILD, "prepare", str(folder), "--spec", "e4",
                             "--root", str(root), "--workers", "1"],
                            capture_output=True, text=True, cwd=REPO)
    seconds = time.perf_counter() - started
    if result.returncode != 0:
        sys.exit(f"prepare failed on {folder}: {result.stderr.strip().splitlines()[-1:]}")
    peak_kb = next(int(line.split("=")[1]) for line in result.stdout.splitlines()
                   if line.startswith("peak_rss_kb="))
    messages = next((line for line in result.stderr.splitlines() if "messages" in line), "")
    count = messages.split("hours of trials,")[-1].split("messages")[0].strip().replace(",", "")
    return {"messages": int(count) if count.isdigit() else -1, "peak_mb": peak_kb / 1024,
            "seconds": seconds}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, nargs="+", default=[1.0, 10.0])
    parser.add_argument("--work", type=Path, default=REPO / "datasets" / "bench-long-recording")
    args = parser.parse_args()
    rows = []
    for hours in args.hours:
        folder = recordings(args.work, hours)
        with tempfile.TemporaryDirectory() as root:
            rows.append({"hours": hours, **measure(folder, Path(root))})
    first = rows[0]["peak_mb"]
    print("| hours | messages | peak RSS MB | ratio to the first | seconds |")
    print("| --- | --- | --- | --- | --- |")
    for row in rows:
        print(f"| {row['hours']:g} | {row['messages']:,} | {row['peak_mb']:.0f} | "
              f"{row['peak_mb'] / first:.2f} | {row['seconds']:.1f} |")


if __name__ == "__main__":
    main()
