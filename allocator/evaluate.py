"""Evaluation: every method allocates for the same random initial states and the
predicted P_team' of its allocation is recorded; then means, ratios to the
oracle, a repeated-measures ANOVA across methods and Bonferroni-corrected paired
t-tests (pingouin), as the paper's validation of AWAC against random (p < .01).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from allocator.allocations import AllocationBounds
from allocator.baselines import oracle_allocation
from allocator.methods import EvaluationStates, Method, make_states, policy_method, registered
from allocator.team import TeamModel, allocation_value
from mocas_tools.settings import SettingError

SIGNIFICANCE = 0.01
# What the learned method is compared with in eval.json's summary keys.
CONTROL = "random"


def oracle_ratio(states: EvaluationStates, bounds: AllocationBounds, allocation: np.ndarray,
                 oracle_value: np.ndarray | None = None) -> float:
    """Mean P_team' of `allocation` over the oracle's mean P_team'."""
    if oracle_value is None:
        oracle_value = allocation_value(
            states.table, oracle_allocation(states.table, states.current, bounds), bounds)
    return float(allocation_value(states.table, allocation, bounds).mean() / oracle_value.mean())


def _finite(value: Any) -> Any:
    """JSON has no NaN: a statistic that is undefined (e.g. a paired test of two
    identical columns) is written as null."""
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    return value


def statistics(p_team: dict[str, np.ndarray]) -> dict[str, Any]:
    """rmANOVA across methods and Bonferroni-corrected paired t-tests (pingouin)."""
    import pandas as pd
    import pingouin as pg

    names = list(p_team)
    size = len(next(iter(p_team.values())))
    long = pd.DataFrame({
        "state": np.tile(np.arange(size), len(names)),
        "method": np.repeat(names, size),
        "p_team": np.concatenate([p_team[name] for name in names]),
    })
    with warnings.catch_warnings():
        # pingouin warns on pandas deprecations of its own, and when two methods
        # agree on every state (then T is undefined, written as null below).
        warnings.filterwarnings("ignore", message="x and y are equals")
        warnings.filterwarnings("ignore", message="The inplace keyword", module="pingouin")
        anova = pg.rm_anova(data=long, dv="p_team", within="method", subject="state", detailed=False)
        pairwise = pg.pairwise_tests(data=long, dv="p_team", within="method", subject="state",
                                     padjust="bonf", parametric=True)
    row = anova.iloc[0]
    anova_out = {key: _finite(row[key]) for key in ("F", "p_unc", "ng2", "eps") if key in row}
    for key in ("DF", "ddof1", "ddof2"):
        if key in row:
            anova_out[key] = _finite(row[key])
    tests = []
    for _, test in pairwise.iterrows():
        tests.append({"a": str(test["A"]), "b": str(test["B"]),
                      "T": _finite(test["T"]), "dof": _finite(test["dof"]),
                      "p_unc": _finite(test["p_unc"]), "p_bonf": _finite(test.get("p_corr")),
                      "hedges": _finite(test.get("hedges"))})
    return {"rm_anova": anova_out, "pairwise_ttests_bonferroni": tests}


# Random states of an evaluation (evaluate's --states, train-allocator's --eval-states).
STATES = 10_000
# The evaluation holds every state's table of predicted performance per
# allocation in memory at once, so its size is bounded.
MAX_STATES = 1_000_000


def check_states(states: int, name: str = "states") -> None:
    """A SettingError (about setting ``name``) for a state count the
    statistics or the memory cannot take."""
    if not 2 <= states <= MAX_STATES:
        raise SettingError(name, states, f"need 2 to {MAX_STATES:,} states (2 for the "
                           "statistics; memory grows with the count)")


def evaluate_methods(team: TeamModel, bounds: AllocationBounds,
                     learned: dict[str, Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]] | None = None,
                     states: int = STATES, seed: int = 0,
                     methods: dict[str, Method] | None = None) -> dict[str, Any]:
    """The eval.json document. `learned` maps a learned method's name (its
    algorithm: "ppo", ...) to its batch `allocate(objective, subjective,
    current)`; `methods` are the baselines (default: every registered one,
    allocator.methods.registered(), which must include the oracle)."""
    evaluation = make_states(team, bounds, states, seed)
    every = {**{name: policy_method(allocate) for name, allocate in (learned or {}).items()},
             **(registered() if methods is None else methods)}
    if "oracle" not in every:
        raise ValueError("the evaluation needs the oracle: every ratio is to it")
    # One generator, used by the methods in order (the random baseline draws first).
    rng = np.random.default_rng(seed + 1)
    allocations = {name: method(evaluation, bounds, rng) for name, method in every.items()}
    for name, chosen in allocations.items():
        if chosen.shape != evaluation.current.shape or not np.all(bounds.is_feasible(chosen)):
            raise AssertionError(f"method {name!r} returned an infeasible allocation")
    p_team = {name: allocation_value(evaluation.table, chosen, bounds)
              for name, chosen in allocations.items()}
    p_team_now = allocation_value(evaluation.table, evaluation.current, bounds)
    oracle_mean = float(p_team["oracle"].mean())
    summary = {name: {"mean": float(values.mean()), "sd": float(values.std(ddof=1)),
                      "ratio_to_oracle": float(values.mean() / oracle_mean),
                      "share_optimal": float(np.mean(values >= p_team["oracle"] - 1e-12))}
               for name, values in p_team.items()}
    document: dict[str, Any] = {
        "states": states, "seed": seed,
        "operators": bounds.operators, "cameras": bounds.cameras,
        "min_cameras": bounds.min_cameras, "max_cameras": bounds.max_cameras,
        "feasible_allocations": bounds.count(),
        "initial_p_team_mean": float(p_team_now.mean()),
        "learned_methods": list(learned or {}),
        "methods": summary,
        **statistics(p_team),
    }
    for name in learned or {}:
        document[f"{name}_ratio_to_oracle"] = summary[name]["ratio_to_oracle"]
        document[f"{name}_beats_random"] = beats_control(document, name)
    return document


def p_against(document: dict[str, Any], method: str, other: str = CONTROL) -> float | None:
    """The Bonferroni-corrected p of the paired t-test of two methods in an eval.json."""
    for test in document.get("pairwise_ttests_bonferroni") or []:
        if {test.get("a"), test.get("b")} == {method, other}:
            return test.get("p_bonf")
    return None


def beats_control(document: dict[str, Any], method: str) -> bool:
    """Higher mean P_team than the random baseline, at p < SIGNIFICANCE (Bonferroni)."""
    methods = document["methods"]
    p_value = p_against(document, method)
    return bool(methods[method]["mean"] > methods[CONTROL]["mean"]
                and p_value is not None and p_value < SIGNIFICANCE)


def summary_lines(document: dict[str, Any]) -> list[str]:
    """An eval.json in a few lines (each under 80 characters): each method's
    mean P_team over the oracle's, and each learned method's p against random."""
    methods = document["methods"]
    lines = [f"{document['states']:,} random states, n = {document['operators']}, W = "
             f"{document['cameras']} ({document['min_cameras']}..{document['max_cameras']} each), "
             f"{document['feasible_allocations']:,} allocations",
             f"mean P_team over the oracle's ({methods['oracle']['mean']:.4f}):"]
    width = max(len(name) for name in methods)
    for name, values in methods.items():
        line = f"  {name:<{width}}  {values['ratio_to_oracle']:.4f}"
        if name in document.get("learned_methods", []):
            line += f"  p vs {CONTROL} {_p_text(p_against(document, name))}"
        lines.append(line)
    return lines


def _p_text(p_value: float | None) -> str:
    if p_value is None:
        return "n/a"
    # 0.0 is the t distribution's tail underflowing a double, not an exact zero.
    return "< 1e-300" if p_value == 0 else f"{p_value:.2g}"
