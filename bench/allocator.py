"""Allocator benchmark: environment steps per second (one env and vectorised),
PPO wall time and steps to 99 % of the oracle at the default setting, and the
exact oracle's time at n = 8, W = 40. Medians of repeats; last line
`ppo_ratio_to_oracle=<x>` (PPO's mean P_team over the oracle's on 10,000 states).

    .venv/bin/python bench/allocator.py [--repeats 3] [--ppo-repeats 3] [--timesteps N]
"""

from __future__ import annotations

import argparse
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


def env_steps_per_second(team, steps: int, n_envs: int) -> float:
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    from allocator.env import WorkloadAllocationEnv

    if n_envs == 1:
        env = WorkloadAllocationEnv(team, reward="dense")
        env.reset(seed=0)
        actions = np.random.default_rng(0).integers(env.action_space.n, size=steps)
        started = time.perf_counter()
        for action in actions:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        return steps / (time.perf_counter() - started)
    vec_env = make_vec_env(WorkloadAllocationEnv, n_envs=n_envs, seed=0, vec_env_cls=DummyVecEnv,
                           env_kwargs={"hpm": team, "reward": "dense"})
    vec_env.reset()
    rounds = steps // n_envs
    actions = np.random.default_rng(0).integers(vec_env.action_space.n, size=(rounds, n_envs))
    started = time.perf_counter()
    for action in actions:
        vec_env.step(action)
    return rounds * n_envs / (time.perf_counter() - started)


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
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--ppo-repeats", type=int, default=3, help="PPO trainings (seeds 0..)")
    parser.add_argument("--timesteps", type=int, default=None, help="override the default PPO timesteps")
    args = parser.parse_args()

    from allocator.evaluate import evaluate_methods
    from allocator.team import load_team_model
    from allocator.train import TrainConfig, steps_to_ratio, train

    team = load_team_model(HPM_FIXTURE)
    single = statistics.median(env_steps_per_second(team, 20_000, 1) for _ in range(args.repeats))
    vectorised = statistics.median(env_steps_per_second(team, 40_000, 8) for _ in range(args.repeats))
    print(f"env_steps_per_s_one_env={single:.0f}")
    print(f"env_steps_per_s_8_envs_dummyvec={vectorised:.0f}")
    one_state = statistics.median(oracle_seconds(team, 1) for _ in range(max(args.repeats, 5)))
    batch = statistics.median(oracle_seconds(team, 10_000) for _ in range(args.repeats))
    print(f"oracle_seconds_n8_w40_one_state={one_state:.6f}")
    print(f"oracle_seconds_n8_w40_10000_states={batch:.3f}")

    walls, reached, ratios = [], [], []
    for seed in range(args.ppo_repeats):
        config = TrainConfig(seed=seed)
        if args.timesteps is not None:
            config.timesteps = args.timesteps
        started = time.perf_counter()
        model, curve = train(team, config, show_progress=False)
        walls.append(time.perf_counter() - started)
        reached.append(steps_to_ratio(curve))
        env = model.get_env().envs[0].unwrapped

        def ppo(objective, subjective, current, model=model, env=env):
            action, _ = model.predict(env.scaling.observe(objective, subjective, current), deterministic=True)
            return env.allocations[action]

        ratios.append(evaluate_methods(team, config.bounds(), ppo, 10_000, seed=0)["ppo_ratio_to_oracle"])
        print(f"ppo_seed={seed} timesteps={config.timesteps} wall_s={walls[-1]:.1f} "
              f"steps_to_99pct={reached[-1]} ratio={ratios[-1]:.4f}")
    print(f"ppo_wall_s_median={statistics.median(walls):.1f}")
    known = [steps for steps in reached if steps is not None]
    print(f"ppo_steps_to_99pct_median={statistics.median(known) if known else None} "
          f"(reached in {len(known)}/{len(reached)} runs)")
    print(f"ppo_ratio_to_oracle={statistics.median(ratios):.4f}")


if __name__ == "__main__":
    main()
