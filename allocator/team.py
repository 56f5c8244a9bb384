"""The team model the allocator plans with: a fitted HPM plus the workload -> CWL
maps, loaded from an hpm.json file or a fit-hpm artifact folder.

The performance curves themselves are hpm_fit's (HumanPerformanceModel); this
module only adds what the allocator needs on top: the per-camera slopes k of
S' = S + k * delta_w, the CWL ranges initial states are drawn from, and a table
of each operator's predicted performance for every number of cameras they could
hold, which every method (oracle, greedy, PPO evaluation) scores against.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from allocator.allocations import AllocationBounds
from mocas_tools.artifacts import verify, verify_file
from mocas_tools.errors import InputError

HPM_FILE = "hpm.json"
HPM_STAGE = "fit-hpm"


# The allocator trains in float32 (observations, rewards, PPO's squared value
# loss over returns of about 100 rewards), which overflows long before float64
# does: an HPM whose values exceed this cannot be planned with.
MAX_MAGNITUDE = 1e15


@dataclass(frozen=True)
class TeamModel:
    hpm: Any  # hpm_fit.HumanPerformanceModel
    hpm_path: str
    hpm_fingerprint: str

    # A source the HPM does not have (a one-source fit) is held at CWL 0 with no
    # slope: its range is (0, 0), so initial states draw 0, transitions keep it,
    # the observation scales it to a constant, and its weight 0 keeps it out of
    # P_h. The state keeps both sources' columns, so every consumer stays as it is.
    ABSENT_RANGE = (0.0, 0.0)

    def _per_camera(self, source: str) -> float:
        model = self.hpm.sources.get(source)
        return 0.0 if model is None else float(model.cwl_per_camera)

    def _range(self, source: str) -> tuple[float, float]:
        model = self.hpm.sources.get(source)
        return self.ABSENT_RANGE if model is None else tuple(float(value) for value in model.cwl_range)

    def __post_init__(self) -> None:
        hpm = self.hpm
        sources = hpm.sources  # the sources the HPM has, one or both
        weights = {"objective": hpm.alpha, "subjective": hpm.beta}
        peak = sum(weights[name] * source.peak_performance for name, source in sources.items())
        values = {"peak performance alpha P_o(mu) + beta P_s(mu) (score / the participant's "
                  "mean, so about 1)": peak}
        for name, source in sources.items():
            values.update({f"sources.{name}.mu": source.mu, f"sources.{name}.sigma": source.sigma,
                           f"sources.{name}.cwl_per_camera": source.cwl_per_camera,
                           f"sources.{name}.cwl_range": max(map(abs, source.cwl_range))})
        for what, value in values.items():
            if not abs(value) <= MAX_MAGNITUDE:
                raise InputError(f"{self.hpm_path}: {what} = {value:.3g} is beyond what the "
                                 f"allocator can train on (|value| <= {MAX_MAGNITUDE:g})")

    @property
    def objective_per_camera(self) -> float:
        return self._per_camera("objective")

    @property
    def subjective_per_camera(self) -> float:
        return self._per_camera("subjective")

    @property
    def objective_range(self) -> tuple[float, float]:
        return self._range("objective")

    @property
    def subjective_range(self) -> tuple[float, float]:
        return self._range("subjective")

    def operator_performance(self, objective_cwl: np.ndarray, subjective_cwl: np.ndarray) -> np.ndarray:
        """P_h per operator, elementwise (hpm_fit broadcasts)."""
        return np.asarray(self.hpm.performance(objective_cwl, subjective_cwl), dtype=np.float64)

    def team_performance(self, objective_cwl: np.ndarray, subjective_cwl: np.ndarray) -> np.ndarray:
        """P_team: the mean of P_h over the operator axis (the last axis here)."""
        return self.operator_performance(objective_cwl, subjective_cwl).mean(axis=-1)

    def next_cwl(self, objective_cwl: np.ndarray, subjective_cwl: np.ndarray,
                 current: np.ndarray, proposed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """S' = S + k * (proposed - current), per source (the HPM's Eq. 3)."""
        delta_cameras = np.asarray(proposed, dtype=np.float64) - np.asarray(current, dtype=np.float64)
        return self.hpm.next_state(objective_cwl, subjective_cwl, delta_cameras)

    def performance_by_count(self, objective_cwl: np.ndarray, subjective_cwl: np.ndarray,
                             current: np.ndarray, bounds: AllocationBounds) -> np.ndarray:
        """table[..., i, j]: operator i's predicted P_h if they held min_cameras + j
        cameras next. Shape (..., operators, choices_per_operator).

        P_team' is separable over operators, which is what makes the knapsack
        oracle exact: P_team'(a) = mean_i table[i, a_i - min_cameras]."""
        counts = np.arange(bounds.min_cameras, bounds.max_cameras + 1, dtype=np.float64)
        objective_next, subjective_next = self.next_cwl(
            np.asarray(objective_cwl, dtype=np.float64)[..., None],
            np.asarray(subjective_cwl, dtype=np.float64)[..., None],
            np.asarray(current)[..., None], counts)
        return self.operator_performance(objective_next, subjective_next)


def allocation_value(table: np.ndarray, allocation: np.ndarray, bounds: AllocationBounds) -> np.ndarray:
    """P_team' of each allocation (..., operators) under its table (..., operators, choices)."""
    index = np.asarray(allocation) - bounds.min_cameras
    return np.take_along_axis(table, index[..., None], axis=-1)[..., 0].mean(axis=-1)


def resolve_hpm_path(path: Path | str) -> tuple[Path, str]:
    """The hpm.json to load and a fingerprint for it: the fit-hpm artifact's own
    fingerprint for a folder (verified), the file's sha256 for a bare file."""
    path = Path(path)
    if path.is_dir():
        manifest = verify(path, HPM_STAGE)
        hpm_file = path / HPM_FILE
        if not hpm_file.is_file():
            raise InputError(f"{path}: fit-hpm artifact has no {HPM_FILE}")
        return hpm_file.resolve(), str(manifest["fingerprint"])
    if not path.is_file():
        raise InputError(f"{path}: no such hpm.json file or fit-hpm artifact folder")
    # A hand-written hpm.json is welcome; one inside an artifact is checked
    # against its manifest, and a fit-hpm artifact's own is known by its name.
    manifest = verify_file(path, required=False)
    if manifest is not None and manifest.get("stage") == HPM_STAGE and \
            path.resolve() == (Path(manifest["path"]) / HPM_FILE).resolve():
        return path.resolve(), str(manifest["fingerprint"])
    return path.resolve(), hashlib.sha256(path.read_bytes()).hexdigest()[:12]


def load_team_model(path: Path | str) -> TeamModel:
    """Load the HPM with hpm_fit and take the allocator's dynamics from it."""
    from hpm_fit import HumanPerformanceModel

    hpm_file, hpm_fingerprint = resolve_hpm_path(path)
    try:
        hpm = HumanPerformanceModel.from_json(hpm_file)
    except InputError as err:
        raise InputError(f"{hpm_file}: {err}") if str(hpm_file) not in str(err) else err
    except (OSError, UnicodeDecodeError, KeyError, TypeError, ValueError) as err:
        raise InputError(f"{hpm_file}: not a loadable hpm.json ({type(err).__name__}: {err})") from err
    for source in hpm.sources:
        low, high = (float(value) for value in hpm.sources[source].cwl_range)
        if not low < high:
            raise InputError(f"{hpm_file}: sources.{source}.cwl_range {[low, high]} is "
                             "empty; initial states need low < high")
    return TeamModel(hpm=hpm, hpm_path=str(hpm_file), hpm_fingerprint=hpm_fingerprint)
