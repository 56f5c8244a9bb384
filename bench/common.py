"""What several benchmarks share: the repository on sys.path, a simulated
cohort made once, and process CPU time (the figure that holds on a shared
machine where wall time does not)."""

from __future__ import annotations

import resource
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def ensure_cohort(cohort: Path, *simulate_options: str) -> None:
    """``awac simulate *simulate_options --out cohort``, unless the folder
    already holds a cohort (its trials.csv)."""
    if (cohort / "trials.csv").is_file():
        return
    print(f"generating a cohort (awac simulate {' '.join(simulate_options)}) into {cohort} (once)",
          flush=True)
    subprocess.run([sys.executable, "-m", "awac", "simulate", *simulate_options, "--out",
                    str(cohort), "--quiet"], check=True, cwd=REPO)


def cpu_seconds(who: int = resource.RUSAGE_SELF) -> float:
    """User plus system CPU seconds of this process (or, with
    ``resource.RUSAGE_CHILDREN``, of its finished child processes)."""
    usage = resource.getrusage(who)
    return usage.ru_utime + usage.ru_stime
