"""Large-sample runs of the same study under other assumptions, so that a
reader sees which of the simulated findings hang on a modelling choice."""

from __future__ import annotations

import pandas as pd

from awac.study.calibration import simulated_mocas_hpm
from awac.study.controllers import OracleController, team_model_from_hpm
from awac.study.run import simulate_study
from mocas_tools.progress import track

# Teams per sensitivity run: enough that the task means are close to the
# model's expectations rather than one study's draw.
SENSITIVITY_TEAMS = 400


def sensitivity_runs(params, controller, team, bounds, seed: int, trained_policy: bool) -> pd.DataFrame:
    """Task means (one row per variant): as run; with the other planner and with
    an HPM fitted by hpm_fit on a simulated MOCAS session (oracle planning only);
    and with perfect sensing."""
    variants = {"as run": (params, controller)}
    if not trained_policy:
        other = OracleController(team, bounds, max_moves=None if controller.name != "oracle" else 1)
        variants[f"planner {other.name}"] = (params, other)
        fitted = simulated_mocas_hpm(params, seed, team.hpm.alpha, team.hpm.beta)
        variants["HPM fitted by hpm_fit on a simulated MOCAS session (22 operators x 9 trials)"] = (
            params, OracleController(team_model_from_hpm(fitted, "simulated-mocas"), bounds,
                                     controller.max_moves))
    perfect = params.replace(confusion=((1, 0, 0), (0, 1, 0), (0, 0, 1)), false_isa=0.0,
                             sensor_failure=0.0)
    variants["perfect sensing (identity APM, honest ISA, no sensor failure)"] = (perfect, controller)
    rows = {}
    for variant in track(list(variants), "sensitivity runs"):
        variant_params, variant_controller = variants[variant]
        big = simulate_study(variant_params, variant_controller, SENSITIVITY_TEAMS, seed + 1)
        rows[variant] = {"teams": len(big.normalised), **big.normalised.mean().to_dict()}
    return pd.DataFrame(rows).T.rename_axis("variant")
