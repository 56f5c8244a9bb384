"""The human performance model (paper section III-B, Eqs. 1-4).

One Yerkes-Dodson Gaussian per measurement source,

    P(S) = A / (sigma sqrt(2 pi)) exp(-(S - mu)^2 / (2 sigma^2)),

for the objective CWL S^o (the APM's expected level, 0..2) and the subjective
CWL S^s (the ISA rating, -2..2), combined as P_h = alpha P(S^o) + beta P(S^s)
(Eq. 2). Team performance is the mean of P_h over operators.

Everything is plain numpy broadcasting: the allocator evaluates this millions
of times over (operators x candidate allocations) arrays, so there is no Python
loop over operators or candidates anywhere on the evaluation path.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mocas_tools.errors import InputError
from mocas_tools.limits import read_json, shown

SOURCES = ("objective", "subjective")
SLOPE_RULES = ("fitted", "unit")

_SQRT_2PI = math.sqrt(2.0 * math.pi)


@dataclass(frozen=True)
class SourceModel:
    """The fitted Gaussian of one source, its workload->CWL slope and the data's range.

    ``cwl_per_camera`` is k in S' = S + k * delta_cameras (Eq. 3), in this
    source's CWL units; ``cwl_range`` is the [min, max] CWL seen in the data.
    Intervals are ``None`` when no bootstrap was run.
    """

    mu: float
    sigma: float
    A: float
    cwl_range: tuple[float, float]
    cwl_per_camera: float
    r2: float = float("nan")
    n_points: int = 0
    mu_ci: tuple[float, float] | None = None
    sigma_ci: tuple[float, float] | None = None
    A_ci: tuple[float, float] | None = None
    cwl_per_camera_ci: tuple[float, float] | None = None
    peak_in_range: bool = True
    sigma_at_bound: bool = False
    # hpm_fit.degenerate's rules the fit broke, each 'code: why'; empty when sound.
    degenerate_reasons: tuple[str, ...] = ()
    # Precomputed so performance() is one subtract, one multiply and one exp.
    _scale: float = field(init=False, repr=False, compare=False)
    _inverse_two_variance: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("mu", "sigma", "A", "cwl_per_camera"):
            value = getattr(self, name)
            try:
                number = float(value)   # numpy scalars of any width are accepted
            except (TypeError, ValueError):
                number = float("nan")
            if not math.isfinite(number):
                raise InputError(f"HPM source parameter {name}={value!r} is not a finite number")
            object.__setattr__(self, name, number)
        object.__setattr__(self, "cwl_range", (float(self.cwl_range[0]), float(self.cwl_range[1])))
        object.__setattr__(self, "degenerate_reasons", tuple(str(r) for r in self.degenerate_reasons))
        if self.sigma <= 0:
            raise InputError(f"HPM source parameter sigma={self.sigma} must be > 0")
        if self.A < 0:
            raise InputError(f"HPM source parameter A={self.A} must be >= 0 (an inverted U, not a U)")
        low, high = self.cwl_range
        if not (math.isfinite(low) and math.isfinite(high) and low <= high):
            raise InputError(f"HPM source cwl_range={self.cwl_range!r} must be finite with min <= max")
        scale = self.A / (self.sigma * _SQRT_2PI)
        variance = 2.0 * self.sigma ** 2
        if not (math.isfinite(scale) and variance > 0 and math.isfinite(1.0 / variance)):
            raise InputError(f"HPM source parameters sigma={self.sigma!r}, A={self.A!r}: the curve "
                             "cannot be evaluated in floating point (its peak A / (sigma sqrt(2 pi)) "
                             "or 1 / sigma^2 overflows)")
        object.__setattr__(self, "_scale", scale)
        object.__setattr__(self, "_inverse_two_variance", 1.0 / variance)

    @property
    def degenerate(self) -> bool:
        return bool(self.degenerate_reasons)

    @property
    def peak_performance(self) -> float:
        """P(mu), the best performance this source's curve predicts."""
        return self._scale

    def performance(self, cwl: Any) -> np.ndarray:
        """P(S) of Eq. 1, elementwise over an array of any shape."""
        deviation = np.asarray(cwl, dtype=np.float64) - self.mu
        return self._scale * np.exp(-(deviation * deviation) * self._inverse_two_variance)

    def shifted(self, cwl: Any, delta_cameras: Any) -> np.ndarray:
        """S + k * delta_cameras (Eq. 3 with this source's slope), broadcasting."""
        return np.asarray(cwl, dtype=np.float64) + self.cwl_per_camera * np.asarray(
            delta_cameras, dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        def interval(value: tuple[float, float] | None) -> list[float] | None:
            return None if value is None else [float(value[0]), float(value[1])]

        return {
            "mu": float(self.mu), "sigma": float(self.sigma), "A": float(self.A),
            "mu_ci": interval(self.mu_ci), "sigma_ci": interval(self.sigma_ci),
            "A_ci": interval(self.A_ci),
            "r2": float(self.r2) if math.isfinite(self.r2) else None,
            "cwl_range": [float(self.cwl_range[0]), float(self.cwl_range[1])],
            "cwl_per_camera": float(self.cwl_per_camera),
            "cwl_per_camera_ci": interval(self.cwl_per_camera_ci),
            "n_points": int(self.n_points), "peak_in_range": bool(self.peak_in_range),
            "sigma_at_bound": bool(self.sigma_at_bound),
            "degenerate": self.degenerate, "degenerate_reasons": list(self.degenerate_reasons),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "source") -> SourceModel:
        def number(key: str, value: Any) -> float:
            # float(True) is 1.0, float("1e3") 1000.0: neither is a number JSON wrote.
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InputError(f"{where}: {key} {shown(value)} is not a number")
            return float(value)

        def interval(key: str) -> tuple[float, float] | None:
            value = data.get(key)
            if value is None:
                return None
            if not isinstance(value, list | tuple) or len(value) != 2:
                raise InputError(f"{where}: {key} must be [low, high], got {shown(value)}")
            low, high = number(key, value[0]), number(key, value[1])
            if not (math.isfinite(low) and math.isfinite(high) and low <= high):
                raise InputError(f"{where}: {key} must be [low, high] of finite numbers, low "
                                 f"first, got {shown(value)}")
            return (low, high)

        missing = [key for key in ("mu", "sigma", "A", "cwl_range", "cwl_per_camera") if key not in data]
        if missing:
            raise InputError(f"{where}: missing key(s) {', '.join(missing)}")
        cwl_range = data["cwl_range"]
        if not isinstance(cwl_range, (list, tuple)) or len(cwl_range) != 2:
            raise InputError(f"{where}: cwl_range must be [min, max], got {cwl_range!r}")
        reasons = data.get("degenerate_reasons") or []
        if not isinstance(reasons, list) or not all(isinstance(reason, str) for reason in reasons):
            raise InputError(f"{where}: degenerate_reasons must be a list of strings, got {reasons!r}")
        if data.get("degenerate") and not reasons:
            # A file may carry the flag alone (hand-edited): it still counts.
            reasons = ["flagged degenerate in the file"]
        try:
            return cls(
                mu=number("mu", data["mu"]), sigma=number("sigma", data["sigma"]),
                A=number("A", data["A"]),
                cwl_range=(number("cwl_range", cwl_range[0]), number("cwl_range", cwl_range[1])),
                cwl_per_camera=number("cwl_per_camera", data["cwl_per_camera"]),
                r2=float("nan") if data.get("r2") is None else float(data["r2"]),
                n_points=int(data.get("n_points", 0)),
                mu_ci=interval("mu_ci"), sigma_ci=interval("sigma_ci"), A_ci=interval("A_ci"),
                cwl_per_camera_ci=interval("cwl_per_camera_ci"),
                peak_in_range=bool(data.get("peak_in_range", True)),
                sigma_at_bound=bool(data.get("sigma_at_bound", False)),
                degenerate_reasons=tuple(reasons),
            )
        except InputError as err:
            raise err if str(err).startswith(where) else InputError(f"{where}: {err}") from err
        except (TypeError, ValueError, OverflowError) as err:
            raise InputError(f"{where}: a value is not a number ({err})") from err


@dataclass(frozen=True)
class HumanPerformanceModel:
    """P_h = alpha P_o(S^o) + beta P_s(S^s), and the team mean over operators.

    A model may have one source only (fit-hpm --beta 0: objective only,
    --alpha 0: subjective only): the other is ``None`` and its weight 0. Its
    CWL then counts for nothing and does not move (``next_state`` returns it
    unchanged), so callers may pass any value, or ``None``, for it.
    """

    objective: SourceModel | None
    subjective: SourceModel | None
    alpha: float = 0.5
    beta: float = 0.5
    slope_rule: str = "fitted"
    area_rule: str = "fitted"
    inputs: dict[str, str] = field(default_factory=dict)
    # False: fitted from a study without a camera count, so the unit slope is
    # an assumption the data could not test.
    cameras_in_data: bool = True

    def __post_init__(self) -> None:
        for name in ("alpha", "beta"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                raise InputError(f"HPM weight {name}={value} must be a finite number >= 0")
        if self.alpha == 0 and self.beta == 0:
            raise InputError("HPM weights alpha and beta are both 0: performance would be 0 everywhere")
        for name, weight in (("objective", "alpha"), ("subjective", "beta")):
            if getattr(self, name) is None and getattr(self, weight) != 0:
                raise InputError(f"the HPM has no {name} source, so its weight {weight} must be 0 "
                                 f"(got {getattr(self, weight):g})")
        if self.slope_rule not in SLOPE_RULES:
            raise InputError(f"HPM slope_rule={self.slope_rule!r}: expected one of {SLOPE_RULES}")
        if not self.cameras_in_data and self.slope_rule != "unit":
            raise InputError("an HPM fitted without cameras has no fitted CWL-per-camera slope; "
                             "its slope_rule must be 'unit'")
        if self.slope_rule == "unit":
            # The paper's assumption, one CWL unit per camera on both scales, holds
            # whatever slope a (hand-written) file carries: every user of the model
            # then sees the same dynamics.
            for name, source in self.sources.items():
                unit = dataclasses.replace(source, cwl_per_camera=1.0, cwl_per_camera_ci=(1.0, 1.0))
                object.__setattr__(self, name, unit)  # frozen: set once, while being built

    @property
    def sources(self) -> dict[str, SourceModel]:
        """The sources this model has (one or both), by name."""
        return {name: source for name, source in
                (("objective", self.objective), ("subjective", self.subjective)) if source is not None}

    def _source(self, source: str) -> SourceModel:
        if source not in SOURCES:
            raise InputError(f"unknown HPM source {source!r}: expected one of {SOURCES}")
        model = self.sources.get(source)
        if model is None:
            raise InputError(f"the HPM has no {source} source (fitted from {', '.join(self.sources)} only)")
        return model

    def source_performance(self, source: str, cwl: Any) -> np.ndarray:
        """P(S) of one source ('objective' or 'subjective'), elementwise."""
        return self._source(source).performance(cwl)

    def performance(self, objective: Any, subjective: Any) -> np.ndarray:
        """P_h (Eq. 2) for broadcastable arrays of objective and subjective CWL
        (an absent source's argument may be None)."""
        if self.objective is not None and self.subjective is not None:
            return (self.alpha * self.objective.performance(objective)
                    + self.beta * self.subjective.performance(subjective))
        if self.objective is not None:
            weight, source, cwl, other = self.alpha, self.objective, objective, subjective
        else:
            weight, source, cwl, other = self.beta, self.subjective, subjective, objective
        value = weight * source.performance(cwl)
        # The absent source's argument still shapes the result, as it would with both.
        return value if other is None else np.broadcast_to(value, np.broadcast_shapes(
            value.shape, np.shape(other))).copy()

    def team_performance(self, objective: Any, subjective: Any, axis: int = -1) -> np.ndarray:
        """Mean of P_h over the operator axis (the paper's P_team)."""
        return self.performance(objective, subjective).mean(axis=axis)

    def next_state(self, objective: Any, subjective: Any, delta_cameras: Any
                   ) -> tuple[np.ndarray, np.ndarray]:
        """(S^o', S^s') after a change of cameras (Eq. 3 with each source's slope;
        an absent source's CWL is returned as it came, broadcast to the change)."""
        def step(source: SourceModel | None, cwl: Any) -> np.ndarray:
            if source is None:
                return np.asarray(cwl, dtype=np.float64) + 0.0 * np.asarray(delta_cameras, dtype=np.float64)
            return source.shifted(cwl, delta_cameras)

        return step(self.objective, objective), step(self.subjective, subjective)

    def to_dict(self) -> dict[str, Any]:
        data = {
            "alpha": float(self.alpha), "beta": float(self.beta),
            "slope_rule": self.slope_rule, "area_rule": self.area_rule,
            "sources": {name: model.to_dict() for name, model in self.sources.items()},
            "inputs": dict(self.inputs),
        }
        if not self.cameras_in_data:   # only then, so that hpm.json of camera studies is unchanged
            data["cameras_in_data"] = False
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "hpm") -> HumanPerformanceModel:
        if not isinstance(data, dict):
            raise InputError(f"{where}: not an HPM (the top level is a {type(data).__name__}, "
                             "expected an object with 'sources')")
        sources = data.get("sources")
        if not isinstance(sources, dict):
            raise InputError(f"{where}: no 'sources' object")
        unknown = sorted(set(sources) - set(SOURCES))
        if unknown:
            raise InputError(f"{where}: unknown source(s) {', '.join(unknown)} (expected {SOURCES})")
        if all(value is None for value in sources.values()):
            raise InputError(f"{where}: missing source(s): 'sources' holds neither of {SOURCES}")
        for name in SOURCES:
            if sources.get(name) is not None and not isinstance(sources[name], dict):
                raise InputError(f"{where}: sources.{name} must be an object, got "
                                 f"{type(sources[name]).__name__}")
        if not isinstance(data.get("inputs") or {}, dict):
            raise InputError(f"{where}: 'inputs' must be an object of fingerprints")
        try:
            alpha, beta = float(data.get("alpha", 0.5)), float(data.get("beta", 0.5))
        except (TypeError, ValueError, OverflowError) as err:
            raise InputError(f"{where}: alpha or beta is not a number ({err})") from err
        for name, weight, value in (("objective", "alpha", alpha), ("subjective", "beta", beta)):
            if sources.get(name) is None and value != 0:
                raise InputError(f"{where}: missing source {name} while {weight} = {value:g}; a "
                                 f"one-source HPM has {weight} 0")

        def source(name: str) -> SourceModel | None:
            if sources.get(name) is None:
                return None
            return SourceModel.from_dict(sources[name], f"{where}: sources.{name}")

        return cls(
            objective=source("objective"), subjective=source("subjective"),
            alpha=alpha, beta=beta,
            slope_rule=str(data.get("slope_rule", "fitted")),
            area_rule=str(data.get("area_rule", "fitted")),
            inputs={str(k): str(v) for k, v in (data.get("inputs") or {}).items()},
            cameras_in_data=data.get("cameras_in_data", True) is not False,
        )

    def to_json(self, path: Path | str) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n")

    @classmethod
    def from_json(cls, path: Path | str) -> HumanPerformanceModel:
        """Load an hpm.json file, or the hpm.json inside an fit-hpm artifact folder."""
        path = Path(path)
        if path.is_dir():
            path = path / "hpm.json"
        if not path.is_file():
            raise InputError(f"{path}: no such HPM file")
        return cls.from_dict(read_json(path, "the HPM"), where=str(path))
