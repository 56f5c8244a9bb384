"""Fitting one source's Yerkes-Dodson Gaussian to (CWL, performance) points.

``curve_fit`` (scipy) does the least squares. The area A is either a third
free parameter (``area_rule="fitted"``, the default) or fixed beforehand by the
trapezoidal rule over the data's range (``area_rule="trapezoid"``, the paper's
choice). The paper prints that rule as sum (x_{i+1} - x_i)(y_{i+1} - y_i)/2,
which is not the trapezoidal rule (it integrates the *change* of y and can be
negative); the rule is sum (x_{i+1} - x_i)(y_{i+1} + y_i)/2, which is what
``scipy.integrate.trapezoid`` computes and what is used here.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.integrate import trapezoid
from scipy.optimize import OptimizeWarning, curve_fit

from mocas_tools.errors import InputError

AREA_RULES = ("fitted", "trapezoid")
# Three parameters need at least three distinct CWL levels; a few more points
# than parameters keep the fit (and R^2) from being trivially perfect.
MIN_POINTS = 6
MIN_DISTINCT_CWL = 3

_SQRT_2PI = math.sqrt(2.0 * math.pi)


def gaussian(cwl: np.ndarray, mu: float, sigma: float, area: float) -> np.ndarray:
    """Eq. 1: area / (sigma sqrt(2 pi)) exp(-(cwl - mu)^2 / (2 sigma^2))."""
    return area / (sigma * _SQRT_2PI) * np.exp(-((cwl - mu) ** 2) / (2.0 * sigma ** 2))


@dataclass(frozen=True)
class GaussianFit:
    mu: float
    sigma: float
    A: float
    r2: float
    cwl_range: tuple[float, float]
    n_points: int
    # sigma ended on one of its bounds: the curve is a spike through one level
    # or flat over the data, and its shape says little (a warning, not an error).
    sigma_at_bound: bool = False

    @property
    def peak_in_range(self) -> bool:
        return self.cwl_range[0] <= self.mu <= self.cwl_range[1]


def level_means(cwl: np.ndarray, performance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct CWL levels (sorted) and the mean performance at each."""
    levels, inverse = np.unique(cwl, return_inverse=True)
    means = np.bincount(inverse, weights=performance) / np.bincount(inverse)
    return levels, means


def trapezoid_area(cwl: np.ndarray, performance: np.ndarray) -> float:
    """The trapezoidal rule over the data's CWL range.

    Points at the same CWL (ISA is an integer rating, so most points share a
    level) are first averaged: the rule over raw points sorted by CWL would
    depend on the arbitrary order of tied points at each level boundary.
    """
    levels, means = level_means(np.asarray(cwl, float), np.asarray(performance, float))
    return float(trapezoid(means, levels))


def check_points(cwl: np.ndarray, performance: np.ndarray, source: str) -> None:
    """InputError, naming the source, for points no Gaussian can be fitted to."""
    if cwl.shape != performance.shape or cwl.ndim != 1:
        raise InputError(f"{source}: CWL and performance must be 1-D arrays of one length, "
                         f"got shapes {cwl.shape} and {performance.shape}")
    for name, values in (("CWL", cwl), ("performance", performance)):
        bad = int(np.count_nonzero(~np.isfinite(values)))
        if bad:
            raise InputError(f"{source}: {bad} non-finite {name} value(s)")
    if cwl.size < MIN_POINTS:
        raise InputError(f"{source}: {cwl.size} point(s), need at least {MIN_POINTS} to fit the Gaussian")
    distinct = np.unique(cwl).size
    if distinct == 1:
        raise InputError(f"{source}: the CWL is constant ({cwl[0]:g}) over all {cwl.size} points; "
                         "no peak can be fitted")
    if distinct < MIN_DISTINCT_CWL:
        raise InputError(f"{source}: only {distinct} distinct CWL values, "
                         f"need at least {MIN_DISTINCT_CWL} to fit the Gaussian")
    if np.ptp(performance) == 0:
        raise InputError(f"{source}: all {performance.size} performances are equal "
                         f"({performance[0]:g}); the curve's shape is undetermined")


def fit_gaussian(cwl, performance, area_rule: str = "fitted", source: str = "source") -> GaussianFit:
    """Least-squares fit of Eq. 1 to per-trial points of one source.

    Several starting peaks (the best level, the data's quartiles) are tried and
    the fit with the smallest residual kept, because a single start near a flat
    part of the data can stop at a local minimum with the peak far outside.
    """
    if area_rule not in AREA_RULES:
        raise InputError(f"area rule {area_rule!r}: expected one of {AREA_RULES}")
    cwl = np.asarray(cwl, dtype=np.float64).ravel()
    performance = np.asarray(performance, dtype=np.float64).ravel()
    check_points(cwl, performance, source)

    low, high = float(cwl.min()), float(cwl.max())
    span = high - low
    levels, means = level_means(cwl, performance)
    sigma_start = max(float(cwl.std()), span / 4)
    mu_starts = sorted({float(levels[np.argmax(means)]), *map(float, np.quantile(cwl, [0.25, 0.5, 0.75]))})
    # Bounds keep the optimiser in a region where the curve is still a curve:
    # sigma far above the span makes P(S) a constant, far below it a spike.
    # On discrete levels (ISA is an integer rating) a sigma well below the gap
    # between levels is a spike through one level's mean that the data cannot
    # tell from any narrower spike: the optimiser then creeps towards sigma = 0
    # for thousands of steps. Half the smallest gap is the narrowest curve the
    # levels still constrain (exp(-2) of the peak at the neighbouring level).
    mu_bounds = (low - 3 * span, high + 3 * span)
    sigma_bounds = (max(span * 1e-3, 0.5 * float(np.diff(levels).min())), span * 100)

    # The optimiser works on (mu, sigma, peak height) rather than (mu, sigma, A):
    # with A free, A and sigma are nearly collinear when the curve is flat over
    # the data (only A / sigma is identified), which made trust-region steps
    # crawl for thousands of evaluations on degenerate bootstrap resamples.
    # The analytic Jacobian saves the finite-difference evaluations.
    if area_rule == "trapezoid":
        fixed_area = trapezoid_area(cwl, performance)
        if not fixed_area > 0:
            raise InputError(f"{source}: the trapezoidal area of the performance is {fixed_area:g}; "
                             "it must be > 0 (are the performances negative?)")

        def model(x, mu, sigma):
            return gaussian(x, mu, sigma, fixed_area)

        def jacobian(x, mu, sigma):
            value = gaussian(x, mu, sigma, fixed_area)
            offset = x - mu
            return np.column_stack([value * offset / sigma ** 2,
                                    value * (offset ** 2 / sigma ** 3 - 1.0 / sigma)])

        lower, upper = [mu_bounds[0], sigma_bounds[0]], [mu_bounds[1], sigma_bounds[1]]
    else:
        fixed_area = None

        def model(x, mu, sigma, height):
            return height * np.exp(-((x - mu) ** 2) / (2.0 * sigma ** 2))

        def jacobian(x, mu, sigma, height):
            offset = x - mu
            shape = np.exp(-(offset ** 2) / (2.0 * sigma ** 2))
            return np.column_stack([height * shape * offset / sigma ** 2,
                                    height * shape * offset ** 2 / sigma ** 3, shape])

        lower, upper = [mu_bounds[0], sigma_bounds[0], 0.0], [mu_bounds[1], sigma_bounds[1], np.inf]

    best, best_residual = None, np.inf
    for mu_start in mu_starts:
        start = [mu_start, sigma_start]
        if fixed_area is None:
            start.append(max(float(means.max()), 1e-6))
        try:
            with warnings.catch_warnings():
                # A singular covariance is no reason to reject the point
                # estimate: the intervals come from the bootstrap, not pcov.
                warnings.simplefilter("ignore", OptimizeWarning)
                params, _ = curve_fit(model, cwl, performance, p0=start, bounds=(lower, upper),
                                      jac=jacobian, x_scale="jac", max_nfev=1000)
        except (RuntimeError, ValueError):
            continue
        residual = float(np.sum((performance - model(cwl, *params)) ** 2))
        if residual < best_residual:
            best, best_residual = params, residual
    if best is None:
        raise InputError(f"{source}: the Gaussian fit did not converge on {cwl.size} points")

    mu, sigma = float(best[0]), float(best[1])
    area = float(best[2]) * sigma * _SQRT_2PI if fixed_area is None else fixed_area
    total = float(np.sum((performance - performance.mean()) ** 2))
    at_bound = not (sigma_bounds[0] * 1.01 < sigma < sigma_bounds[1] * 0.99)
    return GaussianFit(mu=mu, sigma=sigma, A=area, r2=1.0 - best_residual / total,
                       cwl_range=(low, high), n_points=int(cwl.size), sigma_at_bound=at_bound)
