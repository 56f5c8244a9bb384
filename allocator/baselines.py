"""Allocation methods to compare PPO against, all scored on the same table of
predicted performance (TeamModel.performance_by_count): each takes the table
(batch, operators, choices), the current allocations (batch, operators) and the
bounds, and returns the next allocations (batch, operators).

- random_allocation: a feasible allocation drawn uniformly,
- fixed_allocation: the equal split, whatever the state,
- greedy_allocation: one-camera moves from the current allocation, the best
  improving move each time, until no move improves P_team',
- brute_force_oracle: every feasible allocation scored (small n, W),
- knapsack_oracle: an exact dynamic programme over operators (any n, W).
"""

from __future__ import annotations

import numpy as np

from allocator.allocations import AllocationBounds
from allocator.team import allocation_value


def random_allocation(table: np.ndarray, current: np.ndarray, bounds: AllocationBounds,
                      rng: np.random.Generator) -> np.ndarray:
    return bounds.sample(rng, size=table.shape[0])


def fixed_allocation(table: np.ndarray, current: np.ndarray, bounds: AllocationBounds) -> np.ndarray:
    return np.broadcast_to(bounds.equal_split(), (table.shape[0], bounds.operators)).copy()


def greedy_allocation(table: np.ndarray, current: np.ndarray, bounds: AllocationBounds,
                      max_moves: int | None = None) -> np.ndarray:
    """Hill climbing on P_team' with moves of one camera from one operator to another.

    Every state in the batch moves at once; a state stops when its best move no
    longer strictly improves P_team'. Each move strictly increases a bounded
    quantity over a finite set, so it ends; max_moves (default W * n) caps it anyway."""
    allocation = np.array(current, dtype=np.int64, copy=True)
    batch, operators = allocation.shape
    rows = np.arange(batch)
    offset = bounds.min_cameras
    for _ in range(max_moves if max_moves is not None else bounds.cameras * operators):
        held = allocation - offset
        value_now = np.take_along_axis(table, held[..., None], axis=-1)[..., 0]
        # Gain of giving one camera (i loses one) and of taking one (j gains one);
        # -inf where the bounds forbid it.
        lose = np.where(held > 0, np.take_along_axis(
            table, np.clip(held - 1, 0, None)[..., None], axis=-1)[..., 0] - value_now, -np.inf)
        gain = np.where(held < bounds.choices_per_operator - 1, np.take_along_axis(
            table, np.clip(held + 1, None, bounds.choices_per_operator - 1)[..., None],
            axis=-1)[..., 0] - value_now, -np.inf)
        move_gain = lose[:, :, None] + gain[:, None, :]  # (batch, giver, taker)
        move_gain[:, np.arange(operators), np.arange(operators)] = -np.inf
        best = move_gain.reshape(batch, -1).argmax(axis=1)
        improving = move_gain.reshape(batch, -1)[rows, best] > 1e-12
        if not improving.any():
            break
        giver, taker = np.divmod(best, operators)
        allocation[rows[improving], giver[improving]] -= 1
        allocation[rows[improving], taker[improving]] += 1
    return allocation


def brute_force_oracle(table: np.ndarray, current: np.ndarray, bounds: AllocationBounds,
                       allocations: np.ndarray | None = None) -> np.ndarray:
    """The feasible allocation with the highest P_team', by scoring all of them."""
    candidates = bounds.enumerate() if allocations is None else allocations
    index = candidates - bounds.min_cameras  # (K, operators)
    operators = np.arange(bounds.operators)
    scores = table[:, operators[None, :], index].mean(axis=-1)  # (batch, K)
    return candidates[scores.argmax(axis=1)]


def knapsack_oracle(table: np.ndarray, current: np.ndarray, bounds: AllocationBounds) -> np.ndarray:
    """Exact maximiser of P_team' = mean_i table[i, a_i] subject to sum a_i = W.

    P_team' is a sum of per-operator terms, so best[i][c] (the best total of
    operators 0..i holding c cameras) = max_a best[i-1][c - a] + table[i, a]:
    O(n * W * choices) per state instead of the number of allocations, which is
    millions at n = 8, W = 40."""
    batch = table.shape[0]
    choices = bounds.choices_per_operator
    held_counts = np.arange(bounds.min_cameras, bounds.max_cameras + 1)
    best = np.full((batch, bounds.cameras + 1), -np.inf)
    best[:, 0] = 0.0
    choice_made = np.zeros((batch, bounds.operators, bounds.cameras + 1), dtype=np.int64)
    totals = np.arange(bounds.cameras + 1)
    for operator in range(bounds.operators):
        before = totals[:, None] - held_counts[None, :]  # (W+1, choices)
        reachable = before >= 0
        candidate = np.where(reachable[None], best[:, np.clip(before, 0, None)], -np.inf)
        candidate = candidate + table[:, operator, None, :]
        choice_made[:, operator] = candidate.argmax(axis=2)
        best = candidate.max(axis=2)
    allocation = np.empty((batch, bounds.operators), dtype=np.int64)
    remaining = np.full(batch, bounds.cameras)
    rows = np.arange(batch)
    for operator in range(bounds.operators - 1, -1, -1):
        held = held_counts[choice_made[rows, operator, remaining]]
        allocation[:, operator] = held
        remaining = remaining - held
    assert np.all(remaining == 0) and choices > 0
    return allocation


def oracle_allocation(table: np.ndarray, current: np.ndarray, bounds: AllocationBounds) -> np.ndarray:
    """The reference: the exact knapsack oracle."""
    return knapsack_oracle(table, current, bounds)


__all__ = ["random_allocation", "fixed_allocation", "greedy_allocation", "brute_force_oracle",
           "knapsack_oracle", "oracle_allocation", "allocation_value"]
