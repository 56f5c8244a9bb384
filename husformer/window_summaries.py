"""What fit-apm needs of every window besides the network's batches, made in
one pass over a window source (a `WindowSet` or a
`mocas_tools.window_store.WindowStore`) a bounded chunk at a time.

The logistic-regression baseline's features (`husformer.baselines.window_features`:
each channel's mean and sd per window, EEG log band powers) are computed per
chunk, row by row as for the whole array. The per-channel normalisation
statistics of any set of windows follow exactly from the per-window means and
sds (Chan et al.'s pairwise update: every window has the same number of
samples), so no part's arrays are ever gathered to compute them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from husformer.baselines import channel_labels, window_features
from mocas_tools.windows import ModalityShape

# Windows summarised at once.
CHUNK_WINDOWS = 256


@dataclass(frozen=True)
class WindowSummaries:
    """``features``: (N, F) float64, the baseline's features of every window
    (NaN where a window holds a non-finite value); ``names``: their names;
    ``columns``: per modality the columns of its per-window channel means and sds."""

    features: np.ndarray
    names: list[str]
    columns: Mapping[str, tuple[np.ndarray, np.ndarray]]

    @classmethod
    def of(cls, source, chunk_windows: int = CHUNK_WINDOWS) -> WindowSummaries:
        """One pass over ``source`` (``chunks``, ``modalities``, ``len``)."""
        features, names = None, []
        for start, arrays in source.chunks(chunk_windows):
            block, names = window_features(arrays, source.modalities)
            if features is None:
                features = np.empty((len(source), block.shape[1]), dtype=np.float64)
            features[start:start + len(block)] = block
        if features is None:  # no windows: the columns all the same
            features, names = window_features(
                {name: np.zeros((0, shape.channels, shape.samples), dtype=np.float32)
                 for name, shape in source.modalities.items()}, source.modalities)
        return cls(features, names, _columns(names, source.modalities))

    def window_means(self, name: str) -> np.ndarray:
        """(N, C) each window's mean of each channel of modality ``name``."""
        return self.features[:, self.columns[name][0]]

    def window_sds(self, name: str) -> np.ndarray:
        """(N, C) each window's sd (ddof 0) of each channel."""
        return self.features[:, self.columns[name][1]]

    def finite(self, name: str) -> bool:
        """Whether every value of modality ``name`` is finite (a window's mean
        is finite exactly when its values are: float32 values cannot overflow
        a float64 sum)."""
        return bool(np.isfinite(self.window_means(name)).all())

    def channel_statistics(self, name: str, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(C,), (C,) float64: the mean and sd (ddof 0) of each channel over
        the windows ``rows`` and all their samples, as ``values[rows].mean(axis=(0, 2))``
        and ``.std(axis=(0, 2))`` give them (to rounding)."""
        rows = np.asarray(rows, dtype=np.int64)
        mean_columns, sd_columns = self.columns[name]
        means = self.features[np.ix_(rows, mean_columns)]
        sds = self.features[np.ix_(rows, sd_columns)]
        mean = means.mean(axis=0)
        # Equal sample counts: the pooled variance is the mean within-window
        # variance plus the variance of the window means.
        variance = (sds ** 2).mean(axis=0) + ((means - mean) ** 2).mean(axis=0)
        return mean, np.sqrt(variance)


def summaries_of(source) -> WindowSummaries:
    """`WindowSummaries.of` the source, made once per `WindowStore` (a
    store's windows do not change; an in-memory set's arrays may)."""
    from mocas_tools.window_store import WindowStore

    if isinstance(source, WindowStore):
        return source.derived("summaries", lambda: WindowSummaries.of(source))
    return WindowSummaries.of(source)


def _columns(names: list[str], modalities: Mapping[str, ModalityShape]
             ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Which of window_features' columns are each modality's channel means and sds."""
    column = {name: k for k, name in enumerate(names)}
    return {modality: tuple(np.array([column[f"{modality}.{channel}.{kind}"]
                                      for channel in channel_labels(shape)])
                            for kind in ("mean", "sd"))
            for modality, shape in modalities.items()}
