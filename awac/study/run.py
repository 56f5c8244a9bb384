"""A whole simulated study: teams through all eight tasks in a random order
each, team performance normalised as the paper does, and the paper's
statistics (awac.reproduce.stats) on the simulated Tables S1 and S3.

Normalisation (paper Sec. V, Tables S1/S3): a team's score in a task divided
by that team's mean score over the eight tasks, so each team's row averages 1.
A team whose mean score is <= 0 cannot be normalised that way; it is left out
and counted (`dropped_teams`), which the default parameters never produce.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from awac.reproduce import compare, stats
from awac.reproduce.paper_data import FRIEND_TEAMS, TABLES
from awac.study.operators import StudyParams, draw_operators
from awac.study.tasks import STREAM_OPERATORS, STREAM_ORDER, TASK_NAMES, TASKS, TaskRun, run_task, stream
from mocas_tools.errors import InputError

# Table name -> the tasks it holds, in the paper's column order (S1: A, D, F, H; S3: B, C, E, G).
TABLE_TASKS = {name: tuple(tasks) for name, (_, tasks) in TABLES.items()}
MIN_TEAMS = 8
ANOVA_TABLES = {"table_s2": "table_s1", "table_s4": "table_s3"}  # statistics table -> data table


@dataclass
class StudyResult:
    params: StudyParams
    controller: str
    seed: int
    order: pd.DataFrame          # team x position -> task letter
    raw: pd.DataFrame            # team x task: mission score summed over operators and sets
    normalised: pd.DataFrame     # raw / the team's mean over tasks (teams kept)
    runs: dict[str, TaskRun] = field(repr=False)
    dropped_teams: list[int] = field(default_factory=list)

    def table(self, name: str) -> pd.DataFrame:
        """Simulated Table S1 or S3: teams x that table's tasks, normalised."""
        return self.normalised[list(TABLE_TASKS[name])]

    def sets_frame(self) -> pd.DataFrame:
        """One row per team, task and set: cameras, scores, what the sessions
        reported, the proposal after the set and whether it was applied."""
        rows = []
        position = {(team, task): slot for team, tasks in self.order.iterrows()
                    for slot, task in enumerate(tasks)}
        for task, run in self.runs.items():
            teams, sets, operators = run.cameras.shape
            for team_index in range(teams):
                team = team_index + 1
                for set_index in range(sets):
                    row = {"team": team, "task": task, "position": position[(team, task)],
                           "set": set_index + 1,
                           "team_score": float(run.scores[team_index, set_index].sum())}
                    for op in range(operators):
                        row[f"cameras_{op + 1}"] = int(run.cameras[team_index, set_index, op])
                        row[f"latent_{op + 1}"] = float(run.latent[team_index, set_index, op])
                        row[f"score_{op + 1}"] = float(run.scores[team_index, set_index, op])
                        row[f"isa_{op + 1}"] = float(run.isa[team_index, set_index, op])
                        row[f"objective_{op + 1}"] = float(run.objective[team_index, set_index, op])
                        row[f"sensor_failed_{op + 1}"] = bool(run.sensor_failed[team_index, set_index, op])
                        row[f"proposed_{op + 1}"] = (int(run.proposed[team_index, set_index, op])
                                                     if set_index < sets - 1 else -1)
                    row["applied"] = bool(run.approved[team_index, set_index]) if set_index < sets - 1 else False
                    rows.append(row)
        return pd.DataFrame(rows).sort_values(["team", "position", "set"]).reset_index(drop=True)

    def set_means(self) -> pd.DataFrame:
        """Mean normalised team performance per task and set (the paper's Fig. 7b):
        each set's team score over a third of the team's mean task score."""
        kept = self.normalised.index
        team_mean = self.raw.loc[kept].mean(axis=1).to_numpy()
        rows = {}
        for task, run in self.runs.items():
            per_set = run.scores.sum(axis=2)[kept.to_numpy() - 1]  # (teams kept, sets)
            rows[task] = (per_set / (team_mean[:, None] / per_set.shape[1])).mean(axis=0)
        sets = self.params.sets_per_task
        return pd.DataFrame(rows, index=pd.Index(range(1, sets + 1), name="set")).T.rename_axis("task")


def simulate_study(params: StudyParams, controller, teams: int, seed: int) -> StudyResult:
    """Draw `teams` teams and run each through Tasks A-H in its own random order."""
    if teams < MIN_TEAMS:
        raise InputError(f"teams={teams}: the paper's analyses need at least {MIN_TEAMS} teams "
                         "(the friendship test compares Teams 1, 7, 8, 9, 10 with the rest)")
    operators = draw_operators(params, teams, stream(seed, STREAM_OPERATORS))
    order_rng = stream(seed, STREAM_ORDER)
    order = np.stack([order_rng.permutation(len(TASK_NAMES)) for _ in range(teams)])  # task indices
    position_of = np.argsort(order, axis=1)  # (teams, tasks): slot each task took
    runs = {}
    for task_index, name in enumerate(TASK_NAMES):
        runs[name] = run_task(TASKS[name], operators, controller, position_of[:, task_index],
                              seed, task_index)
    team_index = pd.Index(range(1, teams + 1), name="team")
    raw = pd.DataFrame({name: run.team_score for name, run in runs.items()}, index=team_index)
    means = raw.mean(axis=1)
    dropped = [int(team) for team in raw.index[means <= 0]]
    kept = raw.loc[means > 0]
    if len(kept) < 2:
        raise InputError(f"only {len(kept)} of {teams} simulated teams have a positive mean score; "
                         "the parameters leave nothing to normalise (see docs/study.md)")
    normalised = kept.div(kept.mean(axis=1), axis=0)
    order_frame = pd.DataFrame(np.asarray(TASK_NAMES)[order], index=team_index,
                               columns=[f"slot_{slot + 1}" for slot in range(len(TASK_NAMES))])
    return StudyResult(params=params, controller=getattr(controller, "name", type(controller).__name__),
                       seed=seed, order=order_frame, raw=raw, normalised=normalised, runs=runs,
                       dropped_teams=dropped)


def trend_counts(teams: int) -> tuple[int, ...]:
    """Teams 1-4, 1-8, ... as the paper's Fig. S4, ending at all teams."""
    return tuple(sorted({*range(4, teams + 1, 4), teams}))


def second_set_table(result: StudyResult) -> pd.DataFrame:
    """Normalised team performance in the 2nd set of Tasks A, D, F, H (the
    paper's Sec. V-A per-set test): the set's score over a third of the
    team's mean task score."""
    kept = result.normalised.index
    team_mean = result.raw.loc[kept].mean(axis=1).to_numpy()
    sets = result.params.sets_per_task
    return pd.DataFrame({task: result.runs[task].scores.sum(axis=2)[kept.to_numpy() - 1, 1] / (team_mean / sets)
                         for task in TABLE_TASKS["table_s1"]}, index=kept)


def study_results(result: StudyResult) -> compare.Results:
    """reproduce's Results (every analysis of the paper's Sec. V) on the
    simulated Tables S1 and S3, computed with awac.reproduce.stats exactly as
    `awac reproduce` computes them on the paper's tables."""
    tables = {name: result.table(name) for name in TABLE_TASKS}
    counts = trend_counts(len(result.normalised))
    anova, posthoc, trends = {}, {}, {}
    for anova_name, table_name in ANOVA_TABLES.items():
        tasks = "".join(TABLE_TASKS[table_name])
        anova[anova_name] = stats.rm_anova(tables[table_name], name=f"simulated {table_name}")
        posthoc[tasks] = stats.pairwise_paired_tests(tables[table_name], name=f"simulated {table_name}")
        trends[tasks] = stats.p_value_trend(tables[table_name], counts, name=f"simulated {table_name}")
    a_and_b = result.normalised[["A", "B"]]
    both = pd.concat([a_and_b["A"], a_and_b["B"]], ignore_index=True)
    task_a = tables["table_s1"]["A"]
    # Simulated teams have no friendships: Teams 1, 7, 8, 9, 10 against the
    # rest is a comparison with no effect by construction (a false-positive check).
    return compare.Results(
        tables=tables, anova=anova, posthoc=posthoc,
        a_vs_b=stats.rm_anova(a_and_b, name="simulated Tasks A and B"),
        a_vs_b_paired_t=float(stats.pairwise_paired_tests(a_and_b).loc[0, "t"]),
        a_vs_b_between=stats.between_groups_anova(both, np.arange(len(both)) < len(a_and_b),
                                                  name="simulated Tasks A and B"),
        friendship=stats.between_groups_anova(task_a, task_a.index.isin(FRIEND_TEAMS),
                                              name="simulated Task A"),
        trends=trends)


def study_entries(result: StudyResult, results: compare.Results | None = None) -> dict[str, compare.Entry]:
    """numbers.json entries with awac reproduce's keys: `ours` is the
    simulation's, `paper` the paper's printed value, `match` whether ours
    rounds to it. Notes are the study's own (reproduce's notes explain the
    paper's printing, which a simulation cannot)."""
    entries = compare.compare(results if results is not None else study_results(result))
    for entry in entries.values():
        entry.note = ""
    set2 = stats.rm_anova(second_set_table(result), name="simulated 2nd sets")
    for key in ("F", "p", "np2"):
        if f"set2.{key}" in entries:
            entries[f"set2.{key}"].ours = float(getattr(set2, key))
            entries[f"set2.{key}"].match = (compare.matches_printed(entries[f"set2.{key}"].ours,
                                                                    compare.PAPER_NUMBERS[f"set2.{key}"]))
    for key, entry in entries.items():
        if key.startswith("questionnaires."):
            entry.ours, entry.match = None, None
            entry.note = "Not simulated: the study simulates mission scores, not SAM/ISA/NASA-TLX surveys."
        elif key.startswith("friendship."):
            entry.note = "Simulated teams have no friendships: a comparison with no true effect."
        elif key.startswith("set2."):
            entry.note = "2nd set of Tasks A, D, F, H, normalised by a third of the team's mean task score."
        elif key.endswith(".p") and entry.ours is not None and entry.paper is not None:
            ours_sig, paper_sig = entry.ours < compare.PAPER_ALPHA, entry.paper < compare.PAPER_ALPHA
            entry.note = (f"At alpha = .10: simulated {'significant' if ours_sig else 'not significant'}, "
                          f"paper {'significant' if paper_sig else 'not significant'}"
                          f"{'' if ours_sig == paper_sig else ' (conclusions differ)'}.")
    return entries
