"""`awac demo`: every stage, from the synthetic cohort to the evaluated allocator
and the paper's reproduction, through the same command functions a user runs.

Each stage is invoked by parsing its own command line (so the demo exercises the
CLI's defaults and checks exactly as a user would) and calling its ``run``.
Stages skip themselves when their artifact exists and verifies, so a re-run of
the demo only redoes what changed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from awac.demo.transitions import write_transitions
from mocas_tools.progress import status

LFLSTM_STAGE = "fit-apm lflstm (participant)"

# Per-preset stage options. `tiny` is sized for the test suite (about a minute
# on 2 cores), `default` for the 10-minute demo.
PRESET_OPTIONS: dict[str, dict[str, list[str]]] = {
    "tiny": {
        "simulate": ["--preset", "tiny"],
        "prepare": ["--workers", "1"],
        "fit-apm": ["--max-epochs", "2", "--folds", "4"],
        "fit-apm lflstm": ["--model", "lflstm", "--max-epochs", "2", "--folds", "4"],
        "fit-hpm": ["--bootstrap", "50"],
        # Nine usable trials give a degenerate HPM (docs/hpm.md); the tiny run
        # exists to exercise every stage, so it trains on it anyway, and the
        # report says that it is flagged.
        "train-allocator": ["--timesteps", "4096", "--n-envs", "4", "--eval-states", "1000",
                            "--allow-degenerate"],
        "evaluate": ["--states", "1000"],
    },
    "default": {
        "simulate": ["--preset", "default"],
        "prepare": ["--workers", "2"],
        "fit-apm": ["--folds", "5"],
        "fit-apm lflstm": ["--model", "lflstm", "--folds", "5"],
        "fit-hpm": [],
        "train-allocator": [],
        "evaluate": ["--states", "10000"],
    },
}


@dataclass
class StageRun:
    label: str
    path: Path
    seconds: float
    reused: bool


@dataclass
class DemoRun:
    preset: str
    root: Path
    stages: dict[str, StageRun] = field(default_factory=dict)

    def path(self, label: str) -> Path:
        return self.stages[label].path

    def relative(self, path: Path) -> str:
        """``path`` relative to the root (posix), or as it is when outside it."""
        try:
            return Path(path).resolve().relative_to(Path(self.root).resolve()).as_posix()
        except ValueError:
            return str(path)


def _run_stage(run: DemoRun, label: str, argv: list[str], common: list[str]) -> Path:
    """Parse one stage's command line and run it, timing it."""
    from awac.cli import build_parser, print_summary

    args = build_parser().parse_args(argv + common)
    status(f"[bold cyan]demo[/bold cyan] {label}: awac {' '.join(argv)}")
    started_wall, started = time.time(), time.perf_counter()
    path = Path(args.run(args))
    seconds = time.perf_counter() - started
    print_summary(args, path)
    # A stage that reused its artifact left the manifest as it was.
    manifest = path / "manifest.json"
    reused = manifest.is_file() and manifest.stat().st_mtime < started_wall
    run.stages[label] = StageRun(label, path, seconds, reused)
    print(f"{label:<30} {seconds:7.1f} s  {'(reused) ' if reused else ''}{path}")
    return path


def run_pipeline(preset: str, root: Path, seed: int, force: bool) -> DemoRun:
    """simulate -> prepare -> fit-apm (Husformer, both splits; LF-LSTM, participant
    split) -> fit-hpm -> train-allocator -> evaluate -> reproduce. Returns where
    every artifact is and how long it took. (--quiet is the process's, set once
    by the command line; each stage's errors reach the demo's own handling.)"""
    options = PRESET_OPTIONS[preset]
    # prepare and reproduce draw no random numbers, and take no --seed.
    unseeded = ["--root", str(root)] + ["--force"] * force
    common = [*unseeded, "--seed", str(seed)]
    run = DemoRun(preset, root)
    cohort = _run_stage(run, "simulate", ["simulate", *options["simulate"]], common)
    dataset = _run_stage(run, "prepare",
                         ["prepare", str(cohort), "--spec", "mocas", *options["prepare"]], unseeded)
    apm = _run_stage(run, "fit-apm (participant)",
                     ["fit-apm", str(dataset), "--split", "participant", *options["fit-apm"]], common)
    # The window split only shows how much the published protocol's leak
    # inflates the score: its folds, no model to deploy.
    _run_stage(run, "fit-apm (window)",
               ["fit-apm", str(dataset), "--split", "window", "--no-final-model",
                *options["fit-apm"]], common)
    if "fit-apm lflstm" in options:  # the second APM, on the same participant folds
        _run_stage(run, LFLSTM_STAGE, ["fit-apm", str(dataset), "--split", "participant",
                                       *options["fit-apm lflstm"]], common)
    hpm = _run_stage(run, "fit-hpm",
                     ["fit-hpm", "--dataset", str(dataset), "--apm", str(apm), *options["fit-hpm"]],
                     common)
    allocator = _run_stage(run, "train-allocator",
                           ["train-allocator", "--hpm", str(hpm), *options["train-allocator"]], common)
    _run_stage(run, "evaluate", ["evaluate", "--allocator", str(allocator), *options["evaluate"]],
               common)
    transitions = write_transitions(allocator, hpm, root / "reports" / "demo-inputs", seed)
    _run_stage(run, "reproduce",
               ["reproduce", "--out", str(root / "reports" / "reproduce"), "--hpm", str(hpm),
                "--transitions", str(transitions)], unseeded)
    return run
