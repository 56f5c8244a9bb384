"""How many teams the simulated effects need: power by repeated simulation.

For each team count n, `replicates` studies of n teams are simulated and the
paper's tests run on each; the power at a level is the share of studies whose
p falls below it. The paper (Sec. VI) found its effects only at alpha = .10
with 16 teams and asked how many teams p < .05 would take: the answer here is
the smallest simulated n whose power at .05 reaches the target (0.8 by
convention).

Teams are independent, so R studies of n teams are one simulation of R x n
teams cut into R consecutive groups: the same distribution as R separate runs,
at the cost of one vectorised run. The tests are awac.reproduce.stats's
closed-form rm-ANOVA (`rm_anova_sums`, checked there against pingouin); a
two-task contrast is the same test (F = t^2 of the paired t-test).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from awac.reproduce.stats import rm_anova_sums
from awac.study.operators import StudyParams
from awac.study.run import MIN_TEAMS, simulate_study
from mocas_tools.errors import InputError
from mocas_tools.progress import track

# Test name -> tasks: the paper's two rm-ANOVAs, its two post-hoc contrasts
# with p < .10 (A vs F, D vs H), A vs B, and the A vs G contrast its
# conclusion asks for ("particularly between Task A and Task G").
POWER_TESTS: dict[str, tuple[str, ...]] = {
    "table_s2": ("A", "D", "F", "H"),
    "table_s4": ("B", "C", "E", "G"),
    "posthoc.A_F": ("A", "F"),
    "posthoc.D_H": ("D", "H"),
    "posthoc.A_G": ("A", "G"),
    "a_vs_b": ("A", "B"),
}
# The sign of (first task - second task) in the paper's data (Tables S1/S3 means).
PAPER_DIRECTION = {"posthoc.A_F": -1, "posthoc.D_H": -1, "posthoc.A_G": -1, "a_vs_b": -1}
DEFAULT_TEAM_COUNTS = (8, 16, 24, 32, 48, 64, 96, 128)
LEVELS = (0.05, 0.10)


@dataclass
class PowerResult:
    curves: pd.DataFrame             # one row per test and team count
    teams_needed: dict[str, int | None]  # smallest n with power >= target at .05 (None: beyond the largest)
    target: float
    replicates: int
    task_means: dict[str, float]  # mean normalised performance per task, over every simulated team
    teams_needed_paper_direction: dict[str, int | None]  # contrasts: p < .05 *and* the paper's sign

    def to_json(self) -> dict:
        return {"target_power": self.target, "replicates": self.replicates,
                "teams_needed_at_05": self.teams_needed,
                "teams_needed_at_05_in_the_papers_direction": self.teams_needed_paper_direction,
                "task_means": self.task_means,
                "curves": [{key: (None if isinstance(value, float) and not np.isfinite(value) else value)
                            for key, value in row.items()}
                           for row in self.curves.to_dict(orient="records")]}


def power_analysis(params: StudyParams, controller, seed: int,
                   team_counts: Sequence[int] = DEFAULT_TEAM_COUNTS, replicates: int = 200,
                   target: float = 0.8) -> PowerResult:
    counts = sorted({int(count) for count in team_counts})
    if not counts or counts[0] < MIN_TEAMS:
        raise InputError(f"power team counts {list(team_counts)}: each must be >= {MIN_TEAMS}")
    if replicates < 10:
        raise InputError(f"power replicates={replicates}: need at least 10 for a share to mean anything")
    if not 0.0 < target < 1.0:
        raise InputError(f"target power {target}: must be between 0 and 1")
    rows = []
    totals, team_total = None, 0
    for count in track(counts, "power analysis (team counts)"):
        # Its own seed per team count, so adding a count never changes another's curve.
        study = simulate_study(params, controller, count * replicates, seed=hash_seed(seed, count))
        scores = study.normalised
        groups = len(scores) // count  # whole studies (teams dropped for a mean <= 0 shorten it)
        sums = scores.sum()
        totals = sums if totals is None else totals + sums
        team_total += len(scores)
        for test, tasks in POWER_TESTS.items():
            values = scores[list(tasks)].to_numpy()[: groups * count].reshape(groups, count, len(tasks))
            p_values = np.array([rm_anova_sums(values[group])["p"] for group in range(groups)])
            row = {"test": test, "tasks": "".join(tasks), "teams": count, "studies": groups,
                   "median_p": float(np.median(p_values))}
            for level in LEVELS:
                row[f"power_{level:.2f}"] = float((p_values < level).mean())
            if len(tasks) == 2:
                # Mean of the first task minus the second: the effect's direction.
                differences = (values[..., 0] - values[..., 1]).mean(axis=1)  # per study
                row["mean_difference"] = float(differences.mean())
                if test in PAPER_DIRECTION:
                    agrees = np.sign(differences) == PAPER_DIRECTION[test]
                    row["power_0.05_paper_direction"] = float(((p_values < 0.05) & agrees).mean())
            rows.append(row)
    curves = pd.DataFrame(rows)
    needed: dict[str, int | None] = {}
    for test in POWER_TESTS:
        reached = curves[(curves.test == test) & (curves["power_0.05"] >= target)]
        needed[test] = int(reached.teams.min()) if len(reached) else None
    needed_direction: dict[str, int | None] = {}
    for test in PAPER_DIRECTION:
        reached = curves[(curves.test == test) & (curves["power_0.05_paper_direction"] >= target)]
        needed_direction[test] = int(reached.teams.min()) if len(reached) else None
    return PowerResult(curves=curves, teams_needed=needed, target=target, replicates=replicates,
                       task_means={task: float(value) for task, value in (totals / team_total).items()},
                       teams_needed_paper_direction=needed_direction)


def hash_seed(seed: int, count: int) -> int:
    """A seed for the team count's simulation, independent of every other count's."""
    return int(np.random.SeedSequence([seed, 0x504F, count]).generate_state(1)[0])
