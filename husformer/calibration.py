"""Per-participant input normalisation of an APM (fit-apm's
``--normalisation participant``): each person's windows standardised, per
modality and channel, by the mean and sd of that person's own windows,
before the network sees them.

People differ far more from each other in the level of their skin
conductance, skin temperature or heart rate than one person differs
between workload levels; a network given raw levels learns who someone is
before it learns how loaded they are. Standardising within each person
removes the level and scale of each channel, and leaves the changes.

It uses no label, but it does use windows of the person being predicted:
a calibration. In cross-validation the test participants' statistics come
from all their windows; at inference the predictor needs a `Calibration`
of the new person's unlabelled windows (`Predictor.calibrate`) before its
first prediction, e.g. a few minutes recorded in the conditions they will
work in, and its probabilities are relative to that recording.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from husformer.settings import NORMALISATIONS
from mocas_tools.errors import InputError
from mocas_tools.windows import WindowSet

if TYPE_CHECKING:
    from mocas_tools.window_store import WindowStore

# A channel whose sd within a person is below this is constant for them: centred, not scaled.
MIN_STD = 1e-6


def _values(name: str, array, dims: str) -> np.ndarray:
    """A modality's windows as float64, refused unless numeric with at least
    ``dims``' (``"(N, C, T)"``, ``"(C, T)"``) axes."""
    try:
        values = np.asarray(array, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(f"calibration: modality {name!r} is not numeric windows "
                         f"({type(err).__name__})") from err
    if values.ndim < dims.count(",") + 1:
        raise InputError(f"calibration: modality {name!r} needs {dims} windows, got shape "
                         f"{values.shape}")
    return values


@dataclass(frozen=True)
class Calibration:
    """One person's per-channel mean and sd of each modality: {name: (mean[C], std[C])}."""

    statistics: Mapping[str, tuple[np.ndarray, np.ndarray]]
    windows: int

    @classmethod
    def of(cls, arrays: Mapping[str, np.ndarray]) -> Calibration:
        """From one person's windows, {modality: (N, C, T)}."""
        statistics, counts = {}, set()
        for name, array in arrays.items():
            values = _values(name, array, "(N, C, T)")
            if values.ndim != 3 or values.shape[0] == 0:
                raise InputError(f"calibration: modality {name!r} needs (N, C, T) windows with "
                                 f"N >= 1, got {values.shape}")
            if not np.isfinite(values).all():
                raise InputError(f"calibration: modality {name!r} has NaN or infinite values")
            std = values.std(axis=(0, 2))
            statistics[name] = (values.mean(axis=(0, 2)), np.where(std < MIN_STD, 1.0, std))
            counts.add(values.shape[0])
        if len(counts) > 1:
            raise InputError(f"calibration: modalities have different window counts {counts}")
        return cls(statistics, counts.pop() if counts else 0)

    @classmethod
    def identity(cls, channels: Mapping[str, int]) -> Calibration:
        """Statistics that leave windows as they are ({modality: channel count}):
        for inputs that already are one person's standardised windows, as a
        zoo model's golden input stands for what its network sees."""
        return cls({name: (np.zeros(count), np.ones(count)) for name, count in channels.items()}, 0)

    def apply(self, arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """{modality: (..., C, T)} standardised with these statistics (float32)."""
        missing = sorted(set(arrays) - set(self.statistics))
        if missing:
            raise InputError(f"calibration: no statistics for modalities {missing} "
                             f"(calibrated on {sorted(self.statistics)})")
        standardised = {}
        for name, array in arrays.items():
            mean, std = self.statistics[name]
            values = _values(name, array, "(C, T)")
            if values.shape[-2] != len(mean):
                raise InputError(f"calibration: modality {name!r} has {values.shape[-2]} "
                                 f"channels, calibrated on {len(mean)}")
            standardised[name] = ((values - mean[:, None]) / std[:, None]).astype(np.float32)
        return standardised


def by_participant(windows: WindowSet) -> WindowSet:
    """``windows`` with each participant's arrays standardised by that
    participant's own `Calibration` (the same rows, metadata and shapes)."""
    participants = windows.meta["participant"].astype(str).to_numpy()
    arrays = {name: np.empty(array.shape, dtype=np.float32)
              for name, array in windows.arrays.items()}
    for participant in np.unique(participants):
        rows = np.flatnonzero(participants == participant)
        own = {name: array[rows] for name, array in windows.arrays.items()}
        for name, values in Calibration.of(own).apply(own).items():
            arrays[name][rows] = values
    return WindowSet(windows.meta, arrays, windows.modalities, windows.manifest)


def by_participant_on_disk(store: WindowStore) -> WindowStore:
    """`by_participant` of windows on disk, a bounded chunk at a time, into a
    new store beside ``store``: each participant's statistics from one pass
    of per-window summaries (`husformer.window_summaries`; equal to
    `Calibration.of` of their windows to rounding, about 1e-16 relative),
    applied as `Calibration.apply` does."""
    from husformer.window_summaries import CHUNK_WINDOWS, summaries_of
    from mocas_tools.window_store import WindowStore

    summaries = summaries_of(store)
    participants = store.meta["participant"].astype(str).to_numpy()
    calibrations = {}
    for participant in np.unique(participants):
        rows = np.flatnonzero(participants == participant)
        statistics = {}
        for name in store.modalities:
            if not summaries.finite(name):
                raise InputError(f"calibration: modality {name!r} has NaN or infinite values")
            mean, std = summaries.channel_statistics(name, rows)
            statistics[name] = (mean, np.where(std < MIN_STD, 1.0, std))
        calibrations[participant] = Calibration(statistics, len(rows))
    standardised = WindowStore(store.meta, store.modalities, store.manifest,
                               directory=store.directory)
    for start, arrays in store.chunks(CHUNK_WINDOWS):
        owners = participants[start:start + len(next(iter(arrays.values())))]
        values = {name: np.empty(array.shape, dtype=np.float32) for name, array in arrays.items()}
        for participant in np.unique(owners):
            rows = np.flatnonzero(owners == participant)
            own = {name: array[rows] for name, array in arrays.items()}
            for name, array in calibrations[participant].apply(own).items():
                values[name][rows] = array
        standardised.write(np.arange(start, start + len(owners)), values)
    return standardised


def prepared(windows: WindowSet | WindowStore, normalisation: str) -> WindowSet | WindowStore:
    """The windows a network of this ``normalisation`` trains on (for windows
    on disk, made once per store and kept with it)."""
    from mocas_tools.window_store import WindowStore

    if normalisation not in NORMALISATIONS:
        raise InputError(f"normalisation {normalisation!r}: expected one of "
                         f"{', '.join(NORMALISATIONS)}")
    if normalisation != "participant":
        return windows
    if isinstance(windows, WindowStore):
        return windows.derived("participant", lambda: by_participant_on_disk(windows))
    return by_participant(windows)
