"""When a fitted Gaussian says more than its data do: the `degenerate` flag.

A least-squares Gaussian fits a handful of noisy points (a pilot) all too well:
a spike through one point, or a peak placed in a gap of the data, held up by
its tails. Such a curve predicts performances nobody observed, and an allocator
that maximises it chases them. Three rules, each judged on the source's own
per-trial points (docs/hpm.md, "Degenerate fits"):

- ``peak_in_gap``: the peak lies inside the data's CWL range, yet no point lies
  within one sigma of it: the top of the curve (where it is above exp(-1/2),
  61 %, of its peak) holds no data, so its height is an extrapolation from the
  flanks.
- ``sigma_below_spacing``: the peak lies inside the range and the curve is
  narrower than the data resolve there: sigma is at most half the median
  spacing between consecutive distinct CWL levels (the fit's lower bound), or
  fewer than MIN_LEVELS_UNDER_PEAK levels lie under the curve, counting each
  distinct CWL level by the curve's height there relative to its peak,
  sum exp(-(level - mu)^2 / (2 sigma^2)). On levels spaced h apart that count
  is about sqrt(2 pi) sigma / h wherever the peak sits between them, so the
  threshold 1.5 means sigma below about 0.6 of the local spacing: the curve
  then rests on one level and falls to a few per cent at the next.
- ``implausible_height``: the peak P(mu) exceeds HEIGHT_FACTOR times the largest
  |performance| of the points. Performance is normalised (each participant's
  mean is 1), and a least-squares curve through the points cannot honestly rise
  far above all of them. The fit bounds the height there, so such a fit ends on
  that bound.

The rules are numpy only (no scipy), so a reader of hpm.json can apply the
refusal without the fitting code.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from mocas_tools.errors import InputError

# Peak height allowed relative to the largest |performance| in the data.
HEIGHT_FACTOR = 2.0
# Height-weighted count of distinct CWL levels a peak needs under it.
MIN_LEVELS_UNDER_PEAK = 1.5
# Relative slack for "on the bound" comparisons (the optimiser stops close to,
# not exactly on, a bound).
BOUND_SLACK = 1e-3


def narrowest_sigma(levels: np.ndarray) -> float:
    """Half the median spacing of the distinct CWL levels (sorted): the narrowest
    curve the data still resolve (exp(-2) of the peak at a neighbouring level)."""
    return 0.5 * float(np.median(np.diff(levels)))


def height_limit(performance: np.ndarray) -> float:
    """The largest peak height taken as plausible for these points."""
    return HEIGHT_FACTOR * float(np.abs(performance).max())


def degenerate_reasons(cwl: np.ndarray, performance: np.ndarray, mu: float, sigma: float,
                       peak_height: float) -> list[str]:
    """The rules above that this fit breaks, each as 'code: why' (empty: sound)."""
    cwl = np.asarray(cwl, dtype=np.float64)
    performance = np.asarray(performance, dtype=np.float64)
    levels = np.unique(cwl)
    low, high = float(levels[0]), float(levels[-1])
    reasons = []
    if low <= mu <= high:
        nearest = float(np.abs(cwl - mu).min())
        if nearest > sigma:
            reasons.append(f"peak_in_gap: the peak mu={mu:.3g} lies in a gap of the data (the nearest "
                           f"point is {nearest:.3g} away, more than sigma={sigma:.3g}), so its height "
                           "is not observed")
        floor = narrowest_sigma(levels)
        under_peak = float(np.exp(-((levels - mu) ** 2) / (2.0 * sigma ** 2)).sum())
        if sigma <= floor * (1.0 + BOUND_SLACK):
            reasons.append(f"sigma_below_spacing: sigma={sigma:.3g} is at most half the median spacing "
                           f"of the data's CWL levels ({floor:.3g}): a spike the data cannot resolve")
        elif under_peak < MIN_LEVELS_UNDER_PEAK:
            reasons.append(f"sigma_below_spacing: sigma={sigma:.3g} is narrower than the spacing of "
                           f"the data under the peak ({under_peak:.2f} CWL levels under the curve, "
                           f"weighted by its height; a peak needs {MIN_LEVELS_UNDER_PEAK:g})")
    limit = height_limit(performance)
    if peak_height >= limit * (1.0 - BOUND_SLACK):
        reasons.append(f"implausible_height: the peak performance {peak_height:.3g} is at least "
                       f"{HEIGHT_FACTOR:g} times the largest in the data ({limit / HEIGHT_FACTOR:.3g}) "
                       "on the normalised scale (participant mean 1)")
    return reasons


def reason_codes(reasons) -> str:
    """'peak_in_gap, implausible_height' from full 'code: why' reasons."""
    return ", ".join(str(reason).split(":")[0] for reason in reasons)


def refuse_degenerate(model, where: str, allow: bool = False) -> dict[str, tuple[str, ...]]:
    """InputError (one line) when a source of ``model`` (a HumanPerformanceModel)
    is flagged degenerate, unless ``allow``; returns the flagged sources and
    their reasons either way, so a caller that allows them can say so."""
    flagged: Mapping[str, tuple[str, ...]] = {
        name: source.degenerate_reasons for name, source in model.sources.items()
        if source.degenerate_reasons}
    if flagged and not allow:
        detail = "; ".join(f"{name}: {reason_codes(reasons)}" for name, reasons in flagged.items())
        raise InputError(f"{where}: the HPM is degenerate ({detail}; see its hpm.json "
                         "degenerate_reasons): refit it on more data, or pass --allow-degenerate "
                         "to use it anyway")
    return dict(flagged)
