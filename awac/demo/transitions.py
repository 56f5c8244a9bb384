"""Fig. 8's example: the trained policy allocating cameras to two operators over
three sets, with the HPM's dynamics (S' = S + k delta_w) moving their CWL."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

SETS = 3


def allocation_transitions(policy, team, seed: int, sets: int = SETS) -> pd.DataFrame:
    """One row per operator and step: ISA (the subjective CWL as a rating),
    team performance, cameras, predicted (objective) CWL. Step 0 is the start
    (the equal split, CWLs drawn from the HPM's data ranges); before each of
    the sets 1..3 the policy decides from the state the last set left."""
    rng = np.random.default_rng(seed)
    bounds = policy.bounds
    current = np.full(bounds.operators, bounds.cameras // bounds.operators)
    current[: bounds.cameras - current.sum()] += 1
    objective = rng.uniform(*team.objective_range, size=bounds.operators)
    subjective = rng.uniform(*team.subjective_range, size=bounds.operators)
    rows = []

    def record(step: int) -> None:
        team_performance = float(team.team_performance(objective, subjective))
        for operator in range(bounds.operators):
            rows.append({"operator": chr(ord("A") + operator), "step": step,
                         # + 0.0 turns a rounded -0.0 into 0.0
                         "isa": float(np.clip(np.round(subjective[operator]), -2, 2)) + 0.0,
                         "team_performance": team_performance,
                         "cameras": int(current[operator]),
                         "predicted_cwl": float(np.clip(objective[operator], 0.0, 2.0))})

    record(0)
    for set_index in range(1, sets + 1):
        proposed = policy.allocate(objective, subjective, current)
        objective, subjective = team.next_cwl(objective, subjective, current, proposed)
        current = proposed
        record(set_index)
    return pd.DataFrame(rows)


def write_transitions(allocator_folder: Path, hpm_folder: Path, folder: Path, seed: int) -> Path:
    from allocator.policy import load_policy
    from allocator.team import load_team_model

    frame = allocation_transitions(load_policy(allocator_folder), load_team_model(hpm_folder), seed)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "transitions.csv"
    frame.to_csv(path, index=False)
    return path
