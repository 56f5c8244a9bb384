"""Benchmark: what identifying a recordings folder by its content costs.

    .venv/bin/python bench/fingerprint.py [--cohort datasets/bench-default] [--repeats 5] [--prepare]

On the default cohort (``awac simulate --seed 1``, made into --cohort when the
folder is absent; datasets/ is git-ignored) it times, in one run:

- ``content_fingerprint`` of trials.csv and every recording (what prepare
  computes for a user's folder, `mocas_tools.artifacts.recordings_input`),
  first with the files dropped from the page cache (``posix_fadvise
  DONTNEED`` on each file, so only these files are evicted: "first run"), then
  with them cached (median of --repeats: "again");
- ``recordings_input`` on the cohort as it is (a simulate artifact, so it is
  `verify`: the same bytes hashed, plus the manifest checks);
- with --prepare, ``prepare`` of the same cohort (one worker), as the
  reference the fingerprint is paid next to.

Wall and process CPU seconds for each, and the load average at the start.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from common import REPO, cpu_seconds, ensure_cohort  # bench/common.py: a script's folder is on sys.path


def timed(function) -> tuple[float, float]:
    wall, cpu = time.perf_counter(), cpu_seconds()
    function()
    return time.perf_counter() - wall, cpu_seconds() - cpu


def drop_from_page_cache(files: list[Path]) -> None:
    for path in files:
        descriptor = os.open(path, os.O_RDONLY)
        try:
            os.posix_fadvise(descriptor, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(descriptor)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cohort", type=Path, default=REPO / "datasets" / "bench-default")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--prepare", action="store_true", help="also time prepare (minutes)")
    args = parser.parse_args()
    ensure_cohort(args.cohort, "--seed", "1")

    import pandas as pd

    from mocas_tools.artifacts import content_fingerprint, recordings_input
    from mocas_tools.progress import set_quiet

    set_quiet(True)
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    recordings = list(pd.read_csv(args.cohort / "trials.csv")["recording"])
    members = ["trials.csv", *recordings]
    files = sorted({p for member in members for p in ([args.cohort / member] if
                    (args.cohort / member).is_file() else (args.cohort / member).rglob("*"))
                    if p.is_file()})
    megabytes = sum(p.stat().st_size for p in files) / 1e6
    print(f"{len(files)} files, {megabytes:.1f} MB")

    drop_from_page_cache(files)
    wall, cpu = timed(lambda: content_fingerprint(args.cohort, members))
    print(f"content fingerprint, first run (files not cached): wall {wall:.3f} s, cpu {cpu:.3f} s, "
          f"{megabytes / wall:.0f} MB/s")
    again = [timed(lambda: content_fingerprint(args.cohort, members)) for _ in range(args.repeats)]
    wall, cpu = (statistics.median(values) for values in zip(*again))
    print(f"content fingerprint, again (cached, median of {args.repeats}): wall {wall:.3f} s, "
          f"cpu {cpu:.3f} s, {megabytes / wall:.0f} MB/s")
    verified = [timed(lambda: recordings_input(args.cohort, recordings))
                for _ in range(args.repeats)]
    wall, cpu = (statistics.median(values) for values in zip(*verified))
    print(f"recordings_input of the simulate artifact (verify), median of {args.repeats}: "
          f"wall {wall:.3f} s, cpu {cpu:.3f} s")
    if args.prepare:
        from mocas_tools.prepare import PrepareOptions, prepare
        from mocas_tools.spec import load_spec

        with tempfile.TemporaryDirectory() as root:
            wall, cpu = timed(lambda: prepare(args.cohort, load_spec("mocas"), PrepareOptions(),
                                              root, workers=1, force=True))
        print(f"prepare of the same cohort (1 worker): wall {wall:.1f} s, cpu {cpu:.1f} s")


if __name__ == "__main__":
    main()
