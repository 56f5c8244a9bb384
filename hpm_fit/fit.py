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

from hpm_fit.degenerate import degenerate_reasons, height_limit, narrowest_sigma
from mocas_tools.errors import InputError

AREA_RULES = ("fitted", "trapezoid")
# Three parameters need at least three distinct CWL levels; a few more points
# than parameters keep the fit (and R^2) from being trivially perfect.
MIN_POINTS = 6
MIN_DISTINCT_CWL = 3
# The starting grid (fit_gaussian): mu values inside the data's range and on
# each side of it, log-spaced sigma values.
GRID_MU_INSIDE, GRID_MU_OUTSIDE, GRID_SIGMA = 41, 12, 40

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
    # hpm_fit.degenerate's rules this fit breaks ('code: why'); empty when sound.
    degenerate_reasons: tuple[str, ...] = ()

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


def _grid_start(cwl: np.ndarray, performance: np.ndarray, mu_grid: np.ndarray, sigma_grid: np.ndarray,
                fixed_area: float | None, height_max: float) -> tuple[float, float, float]:
    """The (mu, sigma, peak height) of a grid with the smallest residual.

    The height enters the curve linearly, so for each (mu, sigma) its best
    value is closed-form, <y, g> / <g, g> clipped to [0, height_max], with g the
    unit-height Gaussian (variable projection); with the area fixed, the height
    follows from sigma. One vectorised pass over the grid finds the
    basin of the global minimum, so a single local fit from there replaces the
    several blind starts scipy's optimisers need on this non-convex problem
    (scipy.optimize.brute would call the model once per grid point in Python).
    """
    offsets = cwl[None, None, :] - mu_grid[:, None, None]
    shape = np.exp(-(offsets ** 2) / (2.0 * sigma_grid[None, :, None] ** 2))  # (mu, sigma, point)
    shape_y = shape @ performance
    shape_shape = np.einsum("msn,msn->ms", shape, shape)
    if fixed_area is None:
        with np.errstate(divide="ignore", invalid="ignore"):
            height = np.where(shape_shape > 1e-300, shape_y / shape_shape, 0.0)
        height = np.clip(height, 0.0, height_max)
    else:
        height = np.broadcast_to(fixed_area / (sigma_grid[None, :] * _SQRT_2PI), shape_y.shape)
    residual = -2.0 * height * shape_y + height ** 2 * shape_shape   # + sum(y^2), the same everywhere
    i, j = np.unravel_index(int(np.argmin(residual)), residual.shape)
    return float(mu_grid[i]), float(sigma_grid[j]), float(height[i, j])


def fit_gaussian(cwl, performance, area_rule: str = "fitted", source: str = "source") -> GaussianFit:
    """Least-squares fit of Eq. 1 to per-trial points of one source.

    A grid over (mu, sigma) with the height profiled out finds the global
    basin; ``curve_fit`` then polishes from there. The fit is bounded (see the
    comments below and docs/hpm.md), and what hpm_fit.degenerate's rules say
    about the result is recorded with it.
    """
    if area_rule not in AREA_RULES:
        raise InputError(f"area rule {area_rule!r}: expected one of {AREA_RULES}")
    cwl = np.asarray(cwl, dtype=np.float64).ravel()
    performance = np.asarray(performance, dtype=np.float64).ravel()
    check_points(cwl, performance, source)

    low, high = float(cwl.min()), float(cwl.max())
    span = high - low
    levels = np.unique(cwl)
    # Bounds keep the optimiser in a region where the curve is still a curve
    # the data can speak to. sigma far above the span makes P(S) a constant.
    # A sigma well below the spacing of the CWL levels is a spike through one
    # level (ISA is an integer rating; a pilot's APM levels cluster by
    # participant) that the data cannot tell from any narrower spike: the
    # optimiser used to creep towards sigma = 0 for thousands of steps. Half
    # the median spacing is the narrowest curve the levels still resolve. The
    # height is bounded by degenerate.HEIGHT_FACTOR times the largest
    # |performance|: unbounded, a narrow peak in a gap of the data, held up by
    # its tails, rose without limit on a pilot (docs/hpm.md).
    height_max = height_limit(performance)
    sigma_low = max(span * 1e-3, narrowest_sigma(levels))
    fixed_area = None
    if area_rule == "trapezoid":
        fixed_area = trapezoid_area(cwl, performance)
        if not fixed_area > 0:
            raise InputError(f"{source}: the trapezoidal area of the performance is {fixed_area:g}; "
                             "it must be > 0 (are the performances negative?)")
        # With A fixed the height is A / (sigma sqrt(2 pi)): bounding it bounds sigma.
        sigma_low = max(sigma_low, fixed_area / (_SQRT_2PI * height_max))
    mu_bounds = (low - 3 * span, high + 3 * span)
    sigma_bounds = (sigma_low, max(span * 100, sigma_low * 10))

    # The optimiser works on (mu, sigma, peak height) rather than (mu, sigma, A):
    # with A free, A and sigma are nearly collinear when the curve is flat over
    # the data (only A / sigma is identified), which made trust-region steps
    # crawl for thousands of evaluations on degenerate bootstrap resamples.
    # The analytic Jacobian saves the finite-difference evaluations.
    if fixed_area is not None:
        def model(x, mu, sigma):
            return gaussian(x, mu, sigma, fixed_area)

        def jacobian(x, mu, sigma):
            value = gaussian(x, mu, sigma, fixed_area)
            offset = x - mu
            return np.column_stack([value * offset / sigma ** 2,
                                    value * (offset ** 2 / sigma ** 3 - 1.0 / sigma)])

        lower, upper = [mu_bounds[0], sigma_bounds[0]], [mu_bounds[1], sigma_bounds[1]]
    else:
        def model(x, mu, sigma, height):
            return height * np.exp(-((x - mu) ** 2) / (2.0 * sigma ** 2))

        def jacobian(x, mu, sigma, height):
            offset = x - mu
            shape = np.exp(-(offset ** 2) / (2.0 * sigma ** 2))
            return np.column_stack([height * shape * offset / sigma ** 2,
                                    height * shape * offset ** 2 / sigma ** 3, shape])

        lower, upper = [mu_bounds[0], sigma_bounds[0], 0.0], [mu_bounds[1], sigma_bounds[1], height_max]

    # mu densely over the data, sparsely over the rest of its bounds.
    mu_grid = np.unique(np.concatenate([np.linspace(low, high, GRID_MU_INSIDE),
                                        np.linspace(mu_bounds[0], low, GRID_MU_OUTSIDE),
                                        np.linspace(high, mu_bounds[1], GRID_MU_OUTSIDE)]))
    sigma_grid = np.geomspace(sigma_bounds[0], sigma_bounds[1], GRID_SIGMA)
    mu_start, sigma_start, height_start = _grid_start(cwl, performance, mu_grid, sigma_grid,
                                                      fixed_area, height_max)
    start = [mu_start, sigma_start] + ([] if fixed_area is not None else [height_start])
    try:
        with warnings.catch_warnings():
            # A singular covariance is no reason to reject the point estimate:
            # the intervals come from the bootstrap, not pcov.
            warnings.simplefilter("ignore", OptimizeWarning)
            best, _ = curve_fit(model, cwl, performance, p0=start, bounds=(lower, upper),
                                jac=jacobian, x_scale="jac", max_nfev=1000)
    except (RuntimeError, ValueError) as err:
        raise InputError(f"{source}: the Gaussian fit did not converge on {cwl.size} points") from err
    residual = float(np.sum((performance - model(cwl, *best)) ** 2))

    mu, sigma = float(best[0]), float(best[1])
    height = float(best[2]) if fixed_area is None else fixed_area / (sigma * _SQRT_2PI)
    total = float(np.sum((performance - performance.mean()) ** 2))
    at_bound = not (sigma_bounds[0] * 1.01 < sigma < sigma_bounds[1] * 0.99)
    return GaussianFit(mu=mu, sigma=sigma, A=height * sigma * _SQRT_2PI, r2=1.0 - residual / total,
                       cwl_range=(low, high), n_points=int(cwl.size), sigma_at_bound=at_bound,
                       degenerate_reasons=tuple(degenerate_reasons(cwl, performance, mu, sigma, height)))
