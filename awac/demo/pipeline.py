"""`awac demo`: every stage, from the synthetic cohort to the evaluated allocator
and the paper's reproduction, through the same stage functions a user calls
(`awac.stages`, whose settings and defaults are the commands').

Stages skip themselves when their artifact exists and verifies, so a re-run of
the demo only redoes what changed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from awac.demo.transitions import write_transitions
from mocas_tools.progress import status

LFLSTM_STAGE = "fit-apm lflstm (participant)"

# Per-preset stage settings (by the stage functions' names). `tiny` is sized
# for the test suite (about a minute on 2 cores), `default` for the 10-minute demo.
PRESET_OPTIONS: dict[str, dict[str, dict[str, Any]]] = {
    "tiny": {
        "simulate": {"preset": "tiny"},
        "prepare": {"workers": 1},
        "fit-apm": {"max_epochs": 2, "folds": 4},
        "fit-apm lflstm": {"model": "lflstm", "max_epochs": 2, "folds": 4},
        "fit-hpm": {"bootstrap": 50},
        # Nine usable trials give a degenerate HPM (docs/hpm.md); the tiny run
        # exists to exercise every stage, so it trains on it anyway, and the
        # report says that it is flagged.
        "train-allocator": {"timesteps": 4096, "n_envs": 4, "eval_states": 1000,
                            "allow_degenerate": True},
        "evaluate": {"states": 1000},
    },
    "default": {
        "simulate": {"preset": "default"},
        "prepare": {"workers": 2},
        "fit-apm": {"folds": 5},
        "fit-apm lflstm": {"model": "lflstm", "folds": 5},
        "fit-hpm": {},
        "train-allocator": {},
        "evaluate": {"states": 10_000},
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


def _run_stage(run: DemoRun, label: str, command: str, common: dict[str, Any],
               **values: Any) -> Path:
    """Run one stage's function (awac.stages) with ``values`` and the root,
    force and (for a stage that takes one) seed in ``common``, timing it."""
    from awac import stages

    stage = stages.stage(command)
    taken = {parameter.name for parameter in stage.parameters()}
    values = {**{key: value for key, value in common.items() if key in taken}, **values}
    shown = ", ".join(f"{key}={value!r}" for key, value in values.items()
                      if key not in ("root", "force"))
    status(f"[bold cyan]demo[/bold cyan] {label}: awac.stages.{stage.function_name}({shown})")
    started_wall, started = time.time(), time.perf_counter()
    path = Path(stage(**values))
    seconds = time.perf_counter() - started
    for line in stage.summarize(path) if stage.summarize else ():
        status(line)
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
    common = {"root": root, "force": force, "seed": seed}
    run = DemoRun(preset, root)
    cohort = _run_stage(run, "simulate", "simulate", common, **options["simulate"])
    dataset = _run_stage(run, "prepare", "prepare", common, source=cohort, spec="mocas",
                         **options["prepare"])
    apm = _run_stage(run, "fit-apm (participant)", "fit-apm", common, dataset=dataset,
                     split="participant", **options["fit-apm"])
    # The window split only shows how much the published protocol's leak
    # inflates the score: its folds, no model to deploy.
    _run_stage(run, "fit-apm (window)", "fit-apm", common, dataset=dataset, split="window",
               final_model=False, **options["fit-apm"])
    if "fit-apm lflstm" in options:  # the second APM, on the same participant folds
        _run_stage(run, LFLSTM_STAGE, "fit-apm", common, dataset=dataset, split="participant",
                   **options["fit-apm lflstm"])
    hpm = _run_stage(run, "fit-hpm", "fit-hpm", common, dataset=dataset, apm=apm,
                     **options["fit-hpm"])
    allocator = _run_stage(run, "train-allocator", "train-allocator", common, hpm=hpm,
                           **options["train-allocator"])
    _run_stage(run, "evaluate", "evaluate", common, allocator=str(allocator),
               **options["evaluate"])
    transitions = write_transitions(allocator, hpm, root / "reports" / "demo-inputs", seed)
    _run_stage(run, "reproduce", "reproduce", common, out=root / "reports" / "reproduce",
               hpm=hpm, transitions=transitions)
    return run
