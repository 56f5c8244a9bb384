"""fit_hpm: from a trials table and per-trial objective CWL to a fitted HPM.

Pure (no files): the CLI stage, the tests and other stages call it alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from hpm_fit.bootstrap import BootstrapResult, bootstrap_participants, source_points
from hpm_fit.fit import AREA_RULES, fit_gaussian, gaussian
from hpm_fit.model import SLOPE_RULES, SOURCES, HumanPerformanceModel, SourceModel
from hpm_fit.points import trial_points
from hpm_fit.slopes import cwl_per_camera
from mocas_tools.errors import InputError
from mocas_tools.progress import status

# Fewer resamples than this give percentile intervals that mostly reflect
# which few resamples happened to be drawn.
MIN_BOOTSTRAP = 10


@dataclass
class HPMFit:
    """The fitted model plus what the figure and the manifest need."""

    model: HumanPerformanceModel
    points: pd.DataFrame
    bootstrap: BootstrapResult | None
    info: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return self.model.to_dict()


def check_options(alpha: float, beta: float, slope_rule: str, area_rule: str,
                   n_bootstrap: int, confidence: float) -> None:
    for name, value in (("alpha", alpha), ("beta", beta)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise InputError(f"--{name} {value}: must be a finite number >= 0")
    if alpha == 0 and beta == 0:
        raise InputError("--alpha and --beta are both 0: the performance would be 0 everywhere")
    if slope_rule not in SLOPE_RULES:
        raise InputError(f"--slope-rule {slope_rule!r}: expected one of {', '.join(SLOPE_RULES)}")
    if area_rule not in AREA_RULES:
        raise InputError(f"--area {area_rule!r}: expected one of {', '.join(AREA_RULES)}")
    if n_bootstrap != 0 and n_bootstrap < MIN_BOOTSTRAP:
        raise InputError(f"--bootstrap {n_bootstrap}: use 0 (no intervals) or at least {MIN_BOOTSTRAP}")
    if not 0 < confidence < 1:
        raise InputError(f"confidence {confidence}: must be between 0 and 1")


def fit_hpm_detailed(trials: pd.DataFrame, objective_cwl_per_trial: pd.DataFrame | pd.Series, *,
                     alpha: float = 0.5, beta: float = 0.5, slope_rule: str = "fitted",
                     area_rule: str = "fitted", n_bootstrap: int = 200, seed: int = 0,
                     confidence: float = 0.95, inputs: dict[str, str] | None = None,
                     where: str = "trials") -> HPMFit:
    """Fit both sources' Gaussians and slopes, with participant-bootstrap intervals.

    ``trials`` needs participant, trial, cameras, isa, score;
    ``objective_cwl_per_trial`` is a DataFrame with participant, trial,
    objective_cwl (as ``points.objective_cwl_per_trial`` returns) or a Series
    indexed by (participant, trial).
    """
    check_options(alpha, beta, slope_rule, area_rule, n_bootstrap, confidence)
    points, info = trial_points(trials, objective_cwl_per_trial, where=where)

    fits, slopes = {}, {}
    for source in SOURCES:
        rows = source_points(points, source)
        fits[source] = fit_gaussian(rows[f"{source}_cwl"], rows["performance"],
                                    area_rule=area_rule, source=f"{source} CWL")
        slopes[source] = cwl_per_camera(rows["cameras"], rows[f"{source}_cwl"], rows["participant"],
                                        source=f"{source} CWL")
        if fits[source].sigma_at_bound:
            status(f"[yellow]fit-hpm: the {source} sigma={fits[source].sigma:.3g} ended on its bound: "
                   "the curve is a spike or flat over the data (too little CWL spread, or no "
                   "peak in it)[/yellow]")
        if not fits[source].peak_in_range:
            low, high = fits[source].cwl_range
            status(f"[yellow]fit-hpm: the {source} peak mu={fits[source].mu:.3g} lies outside the "
                   f"data's CWL range [{low:.3g}, {high:.3g}]; the curve there is an "
                   "extrapolation[/yellow]")

    result = None
    if n_bootstrap:
        result = bootstrap_participants(points, n_bootstrap, seed, area_rule=area_rule)
        for source in SOURCES:
            if result.n_failed[source] > n_bootstrap // 2:
                raise InputError(f"{source} CWL: {result.n_failed[source]} of {n_bootstrap} bootstrap "
                                 "resamples could not be fitted; too few participants or too "
                                 "little variation for intervals (use --bootstrap 0)")
            if result.n_failed[source]:
                status(f"[yellow]fit-hpm: {result.n_failed[source]} of {n_bootstrap} {source} "
                       "bootstrap resamples were degenerate and left out[/yellow]")

    def interval(source: str, column: str):
        return None if result is None else result.interval(source, column, confidence)

    models = {}
    for source in SOURCES:
        fit = fits[source]
        unit = slope_rule == "unit"
        models[source] = SourceModel(
            mu=fit.mu, sigma=fit.sigma, A=fit.A, cwl_range=fit.cwl_range,
            cwl_per_camera=1.0 if unit else slopes[source], r2=fit.r2, n_points=fit.n_points,
            mu_ci=interval(source, "mu"), sigma_ci=interval(source, "sigma"),
            A_ci=interval(source, "A"),
            cwl_per_camera_ci=(1.0, 1.0) if unit else interval(source, "cwl_per_camera"),
            peak_in_range=fit.peak_in_range)

    model = HumanPerformanceModel(objective=models["objective"], subjective=models["subjective"],
                                  alpha=float(alpha), beta=float(beta), slope_rule=slope_rule,
                                  area_rule=area_rule, inputs=dict(inputs or {}))
    info.update({
        "fitted_cwl_per_camera": {source: slopes[source] for source in SOURCES},
        "bootstrap_resamples": int(n_bootstrap), "confidence": confidence, "seed": int(seed),
        "bootstrap_failed": None if result is None else dict(result.n_failed),
        "peak_outside_range": [source for source in SOURCES if not fits[source].peak_in_range],
        "sigma_at_bound": [source for source in SOURCES if fits[source].sigma_at_bound],
    })
    return HPMFit(model=model, points=points, bootstrap=result, info=info)


def fit_hpm(trials: pd.DataFrame, objective_cwl_per_trial: pd.DataFrame | pd.Series,
            **options: Any) -> dict[str, Any]:
    """The hpm.json dictionary (docs/interfaces.md) for these trials; options as
    ``fit_hpm_detailed``."""
    return fit_hpm_detailed(trials, objective_cwl_per_trial, **options).to_dict()


def curve_band(fit: HPMFit, source: str, cwl: np.ndarray, confidence: float = 0.95
               ) -> tuple[np.ndarray, np.ndarray] | None:
    """Pointwise bootstrap band of P(S) over ``cwl`` (for the figure)."""
    if fit.bootstrap is None or fit.bootstrap.draws[source].size == 0:
        return None
    draws = fit.bootstrap.draws[source]
    curves = gaussian(cwl[None, :], draws[:, :1], draws[:, 1:2], draws[:, 2:3])
    tail = (1.0 - confidence) / 2.0 * 100.0
    low, high = np.percentile(curves, [tail, 100.0 - tail], axis=0)
    return low, high
