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
from hpm_fit.points import SCORE, Performance, trial_points
from hpm_fit.subjective import ISA, SubjectiveScale
from hpm_fit.slopes import cwl_per_camera
from mocas_tools.errors import InputError
from mocas_tools.settings import SettingError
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
    """SettingError (by fit-hpm's setting names) for weights, rules or
    resamples a fit cannot use."""
    for name, value in (("alpha", alpha), ("beta", beta)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise SettingError(name, value, "must be a finite number >= 0")
    if alpha == 0 and beta == 0:
        raise SettingError("beta", beta, "alpha and beta are both 0: the performance would be 0 "
                           "everywhere")
    if slope_rule not in SLOPE_RULES:
        raise SettingError("slope_rule", slope_rule, f"expected one of {', '.join(SLOPE_RULES)}")
    if area_rule not in AREA_RULES:
        raise SettingError("area", area_rule, f"expected one of {', '.join(AREA_RULES)}")
    if n_bootstrap != 0 and n_bootstrap < MIN_BOOTSTRAP:
        raise SettingError("bootstrap", n_bootstrap,
                           f"use 0 (no intervals) or at least {MIN_BOOTSTRAP}")
    if not 0 < confidence < 1:
        raise SettingError("confidence", confidence, "must be between 0 and 1")


def fitted_sources(alpha: float, beta: float) -> tuple[str, ...]:
    """The sources a fit with these weights needs: those weighted above 0."""
    return tuple(source for source, weight in zip(SOURCES, (alpha, beta)) if weight > 0)


def fit_hpm_detailed(trials: pd.DataFrame, objective_cwl_per_trial: pd.DataFrame | pd.Series | None, *,
                     alpha: float = 0.5, beta: float = 0.5, slope_rule: str = "fitted",
                     area_rule: str = "fitted", n_bootstrap: int = 200, seed: int = 0,
                     confidence: float = 0.95, inputs: dict[str, str] | None = None,
                     where: str = "trials", subjective: SubjectiveScale = ISA,
                     performance: Performance = SCORE) -> HPMFit:
    """Fit each weighted source's Gaussian and slope, with participant-bootstrap intervals.

    ``trials`` needs participant, trial, cameras, score, and when beta > 0 the
    columns of the ``subjective`` scale (hpm_fit.subjective; isa by default);
    ``objective_cwl_per_trial`` (needed when alpha > 0, else it may be None) is
    a DataFrame with participant, trial, objective_cwl (as
    ``points.objective_cwl_per_trial`` returns) or a Series indexed by
    (participant, trial). A source whose weight is 0 is not fitted and is
    absent from the model (a one-source HPM).

    Without a cameras column the slopes cannot be estimated (no condition
    changed the camera count): only ``slope_rule="unit"`` fits, and the model
    records the slope as assumed (``cameras_in_data`` False).
    """
    check_options(alpha, beta, slope_rule, area_rule, n_bootstrap, confidence)
    sources = fitted_sources(alpha, beta)
    points, info = trial_points(trials, objective_cwl_per_trial, where=where, sources=sources,
                                subjective=subjective, performance=performance,
                                cameras_needed=slope_rule != "unit")
    cameras_in_data = "cameras" in trials.columns
    if "subjective" in sources and subjective != ISA:
        info["subjective_scale"] = subjective.to_json()   # the default's manifest stays as it was
    if performance != SCORE:
        info["performance"] = performance.to_json()
    if not cameras_in_data:
        info["cwl_per_camera_assumed"] = ("no cameras column: one CWL unit per camera "
                                          "(--slope-rule unit), assumed, not fitted")

    fits, slopes = {}, {}
    for source in sources:
        rows = source_points(points, source)
        fits[source] = fit_gaussian(rows[f"{source}_cwl"], rows["performance"],
                                    area_rule=area_rule, source=f"{source} CWL")
        slopes[source] = (cwl_per_camera(rows["cameras"], rows[f"{source}_cwl"], rows["participant"],
                                         source=f"{source} CWL") if cameras_in_data else None)
        reasons = fits[source].degenerate_reasons
        if reasons:
            status(f"[yellow]fit-hpm: the {source} fit is degenerate: {'; '.join(reasons)}[/yellow]")
        elif fits[source].sigma_at_bound:
            status(f"[yellow]fit-hpm: the {source} sigma={fits[source].sigma:.3g} ended on its bound: "
                   "the curve is a spike or flat over the data (too little CWL spread, or no "
                   "peak in it)[/yellow]")
        if not fits[source].peak_in_range:
            low, high = fits[source].cwl_range
            status(f"[yellow]fit-hpm: the {source} peak mu={fits[source].mu:.3g} lies outside the "
                   f"data's CWL range [{low:.3g}, {high:.3g}]; the curve there is an "
                   "extrapolation[/yellow]")

    result = None

    def has_intervals(source: str) -> bool:
        # Intervals come from the sound resamples (bootstrap.py says why); when
        # they are a minority, their spread describes the exception, not the fit.
        sound = 0 if result is None else len(result.draws[source])
        return sound >= max(MIN_BOOTSTRAP, n_bootstrap / 2)

    if n_bootstrap:
        result = bootstrap_participants(points, n_bootstrap, seed, area_rule=area_rule, sources=sources,
                                        slopes=cameras_in_data)
        for source in sources:
            if result.n_failed[source] > n_bootstrap // 2:
                raise InputError(f"{source} CWL: {result.n_failed[source]} of {n_bootstrap} bootstrap "
                                 "resamples could not be fitted; too few participants or too "
                                 "little variation for intervals (use --bootstrap 0)")
            left_out = [f"{count} {what}" for count, what in (
                (result.n_failed[source], "could not be fitted"),
                (result.n_degenerate[source], "gave a degenerate fit")) if count]
            if left_out:
                status(f"[yellow]fit-hpm: {source} bootstrap: of {n_bootstrap} resamples "
                       f"{' and '.join(left_out)}, left out"
                       + ("" if has_intervals(source) else
                          f"; the {len(result.draws[source])} sound ones are too few for intervals, "
                          "none given") + "[/yellow]")

    def interval(source: str, column: str):
        return result.interval(source, column, confidence) if has_intervals(source) else None

    models = {}
    for source in sources:
        fit = fits[source]
        unit = slope_rule == "unit"
        models[source] = SourceModel(
            mu=fit.mu, sigma=fit.sigma, A=fit.A, cwl_range=fit.cwl_range,
            cwl_per_camera=1.0 if unit else slopes[source], r2=fit.r2, n_points=fit.n_points,
            mu_ci=interval(source, "mu"), sigma_ci=interval(source, "sigma"),
            A_ci=interval(source, "A"),
            cwl_per_camera_ci=(1.0, 1.0) if unit else interval(source, "cwl_per_camera"),
            peak_in_range=fit.peak_in_range, sigma_at_bound=fit.sigma_at_bound,
            degenerate_reasons=fit.degenerate_reasons)

    model = HumanPerformanceModel(objective=models.get("objective"), subjective=models.get("subjective"),
                                  alpha=float(alpha), beta=float(beta), slope_rule=slope_rule,
                                  area_rule=area_rule, inputs=dict(inputs or {}),
                                  cameras_in_data=cameras_in_data)
    info.update({
        "sources_fitted": list(sources),
        "fitted_cwl_per_camera": {source: slopes[source] for source in sources},
        "bootstrap_resamples": int(n_bootstrap), "confidence": confidence, "seed": int(seed),
        "bootstrap_failed": None if result is None else dict(result.n_failed),
        "bootstrap_degenerate": None if result is None else dict(result.n_degenerate),
        "peak_outside_range": [source for source in sources if not fits[source].peak_in_range],
        "sigma_at_bound": [source for source in sources if fits[source].sigma_at_bound],
        "degenerate": {source: list(fits[source].degenerate_reasons) for source in sources
                       if fits[source].degenerate_reasons},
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
    # No band where the fit has no intervals (too few sound resamples).
    if fit.bootstrap is None or fit.model.sources[source].mu_ci is None:
        return None
    draws = fit.bootstrap.draws[source]
    curves = gaussian(cwl[None, :], draws[:, :1], draws[:, 1:2], draws[:, 2:3])
    tail = (1.0 - confidence) / 2.0 * 100.0
    low, high = np.percentile(curves, [tail, 100.0 - tail], axis=0)
    return low, high
