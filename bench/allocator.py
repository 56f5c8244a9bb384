"""Allocator benchmark, per team size: training with train-allocator's defaults
for that size (TrainConfig.for_team), the steps, wall and process CPU seconds
until the training curve stays at >= 0.99 of the oracle, and the final ratio
of the exported policy on 10,000 states (with greedy's ratio and the p of the
learned policy against random); then environment steps per second and the
exact oracle's time at n = 8, W = 40, 1..10 each.

    .venv/bin/python bench/allocator.py [--hpm H] [--teams 2,4,8] [--seeds 1]
        [--timesteps N] [--designs] [--skip-env]

Teams: 2 = n 2, W 6, 1..5; 4 = n 4, W 12, 1..5; 8 = n 8, W 40, 1..10. The HPM
defaults to tests/data/hpm_fixture.json; docs/allocator.md's table uses the
demo's fitted HPM (checkpoints/hpm/hpm-<fp> after `make demo`). `--designs`
compares the action designs at n = 8 (and the index codec where it fits) for
--timesteps steps: the index codec with SB3's categorical, the score codec
with SB3's Gaussian over the scores, and the score codec with the allocation
distribution, with the MLP and with the per-operator actor. Training runs with
one torch thread; run it under `nice` on a shared machine, and read the CPU
seconds, the load average is printed beside them. Last line:
`ppo_ratio_to_oracle=<x>`, the lowest final ratio over the team sizes run.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
# Run as a script, this file's folder comes first on sys.path and this file
# (allocator.py) would shadow the allocator package it benchmarks.
sys.path[:] = [entry for entry in sys.path if Path(entry or ".").resolve() != REPO / "bench"]
sys.path.insert(0, str(REPO))
HPM_FIXTURE = REPO / "tests" / "data" / "hpm_fixture.json"
TEAMS = {2: (2, 6, 1, 5), 4: (4, 12, 1, 5), 8: (8, 40, 1, 10)}


def load() -> str:
    return "load average " + " ".join(f"{value:.2f}" for value in os.getloadavg())


def cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def train_and_evaluate(team_path: Path, config, label: str) -> dict:
    """One train-allocator stage in a scratch root: its manifest info (curve,
    times) and eval.json (the exported policy on 10,000 states)."""
    import json
    import tempfile

    from allocator.evaluate import p_against
    from allocator.train import EVAL_FILE, train_allocator_artifact
    from mocas_tools.artifacts import run_record

    with tempfile.TemporaryDirectory() as root:
        started, cpu_started = time.perf_counter(), cpu_seconds()
        folder = train_allocator_artifact(team_path, config, root, show_progress=False)
        wall, cpu = time.perf_counter() - started, cpu_seconds() - cpu_started
        info = json.loads((folder / "manifest.json").read_text())["info"]
        run = run_record(folder)["info"]
        document = json.loads((folder / EVAL_FILE).read_text())
    name = config.algorithm
    reached = info["steps_to_99_percent_of_oracle"]
    # The curve's seconds are in the run record (the artifact holds only what a seed fixes).
    cpu_to_99 = next((row["cpu_s"] for row in run["curve_seconds"]
                      if reached is not None and int(row["timesteps"]) == reached), None)
    result = {"label": label, "allocations": document["feasible_allocations"],
              "timesteps": config.timesteps, "wall_s": wall, "cpu_s": cpu,
              "train_cpu_s": run["train_cpu_seconds"], "steps_to_99": reached,
              "wall_s_to_99": run["seconds_to_99_percent_of_oracle"], "cpu_s_to_99": cpu_to_99,
              "curve_final": info["final_curve_ratio_to_oracle"],
              "ratio": document[f"{name}_ratio_to_oracle"],
              "greedy": document["methods"]["greedy"]["ratio_to_oracle"],
              "p_vs_random": p_against(document, name)}
    print(f"{label} seed={config.seed} allocations={result['allocations']} timesteps={config.timesteps} "
          f"stage_wall_s={wall:.1f} stage_cpu_s={cpu:.1f} train_cpu_s={result['train_cpu_s']} "
          f"steps_to_99pct={reached} wall_s_to_99pct={result['wall_s_to_99']} "
          f"cpu_s_to_99pct={cpu_to_99} curve_final={result['curve_final']:.4f} "
          f"ratio={result['ratio']:.4f} greedy={result['greedy']:.4f} "
          f"p_vs_random={result['p_vs_random']} ({load()})", flush=True)
    return result


def team_sizes(team_path: Path, sizes: list[int], seeds: int, timesteps: int | None) -> list[float]:
    from allocator.train import TrainConfig

    ratios = []
    for size in sizes:
        operators, cameras, low, high = TEAMS[size]
        results = []
        for seed in range(seeds):
            overrides = {"seed": seed, **({"timesteps": timesteps} if timesteps else {})}
            config = TrainConfig.for_team(operators, cameras, low, high, **overrides)
            results.append(train_and_evaluate(team_path, config, f"n={operators} W={cameras} {low}..{high}"))
        ratio = statistics.median(result["ratio"] for result in results)
        print(f"n={operators}_ratio_to_oracle_median={ratio:.4f}")
        ratios.append(ratio)
    return ratios


def designs(team_path: Path, timesteps: int) -> None:
    """The action designs side by side, same steps and seed (docs/allocator.md)."""
    from allocator import train as train_module
    from allocator.train import TrainConfig

    def gaussian_policy(config):
        # SB3's own answer to a Box action: a diagonal Gaussian over the scores.
        return "MlpPolicy", {}

    settings = [((4, 12, 1, 5), "index", "mlp", None), ((8, 40, 4, 6), "index", "mlp", None)]
    for bounds in ((4, 12, 1, 5), (8, 40, 4, 6), (8, 40, 1, 10)):
        settings += [(bounds, "scores", "mlp", gaussian_policy), (bounds, "scores", "mlp", None),
                     (bounds, "scores", "per-operator", None)]
    real_policy = train_module.policy_for
    for (operators, cameras, low, high), codec, actor, policy in settings:
        config = TrainConfig.for_team(operators, cameras, low, high, codec=codec, actor=actor,
                                      timesteps=timesteps)
        head = ("gaussian" if policy else "categorical" if codec == "index" else "allocation")
        train_module.policy_for = policy or real_policy
        try:
            train_and_evaluate(team_path, config, f"design n={operators} W={cameras} {low}..{high} "
                                             f"codec={codec} head={head} actor={actor}")
        finally:
            train_module.policy_for = real_policy


def env_steps_per_second(team, steps: int, codec: str) -> float:
    from allocator.env import WorkloadAllocationEnv

    env = WorkloadAllocationEnv(team, operators=8, cameras=40, min_cameras=1, max_cameras=10,
                                reward="dense", codec=codec) if codec == "scores" else \
        WorkloadAllocationEnv(team, reward="dense", codec=codec)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = env.codec.to_action(env.bounds.sample(rng, size=steps))
    started = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - started)


def oracle_seconds(team, states: int) -> float:
    from allocator.allocations import AllocationBounds
    from allocator.baselines import knapsack_oracle
    from allocator.evaluate import make_states

    bounds = AllocationBounds(8, 40, 1, 10)
    evaluation = make_states(team, bounds, states, seed=0)
    started = time.perf_counter()
    knapsack_oracle(evaluation.table, evaluation.current, bounds)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--hpm", type=Path, default=HPM_FIXTURE, help="hpm.json or a fit-hpm folder")
    parser.add_argument("--teams", default="2,4,8", help="team sizes to train, of 2, 4, 8")
    parser.add_argument("--seeds", type=int, default=1, help="trainings per team size (seeds 0..)")
    parser.add_argument("--timesteps", type=int, default=None, help="override the default steps")
    parser.add_argument("--designs", action="store_true", help="compare the action designs instead")
    parser.add_argument("--skip-env", action="store_true", help="skip env and oracle timings")
    parser.add_argument("--repeats", type=int, default=3, help="repeats of the env and oracle timings")
    args = parser.parse_args()

    from allocator.team import load_team_model

    team = load_team_model(args.hpm)
    print(f"hpm={args.hpm} ({load()})")
    if not args.skip_env:
        for codec in ("index", "scores"):
            rate = statistics.median(env_steps_per_second(team, 5_000, codec) for _ in range(args.repeats))
            print(f"env_steps_per_s_one_env_{codec}={rate:.0f}"
                  + (" (n=2, W=6)" if codec == "index" else " (n=8, W=40, 1..10)"))
        one_state = statistics.median(oracle_seconds(team, 1) for _ in range(max(args.repeats, 5)))
        batch = statistics.median(oracle_seconds(team, 10_000) for _ in range(args.repeats))
        print(f"oracle_seconds_n8_w40_one_state={one_state:.6f}")
        print(f"oracle_seconds_n8_w40_10000_states={batch:.3f}")
    if args.designs:
        designs(args.hpm, args.timesteps or 50_000)
        return
    sizes = [int(size) for size in args.teams.split(",")]
    if not set(sizes) <= set(TEAMS):
        parser.error(f"--teams {args.teams}: choose among {', '.join(map(str, TEAMS))}")
    ratios = team_sizes(args.hpm, sizes, args.seeds, args.timesteps)
    print(f"ppo_ratio_to_oracle={min(ratios):.4f}")


if __name__ == "__main__":
    main()
