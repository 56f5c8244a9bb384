"""A prepared dataset's windows on local disk, read back a few rows at a time.

Training shuffles windows across the whole dataset every epoch, and
Parquet's compressed pages cannot be read a row at a time; reading the
table whole (`mocas_tools.windows.read_windows`) holds every window in
memory. A `WindowStore` decodes the Parquet once, a bounded batch of rows at
a time (`mocas_tools.windows.window_batches`), into one file of fixed-size
float32 records (a window's modalities one after the other, channel-major,
in the order `read_windows` gives the rows), and `read` fetches any rows with
explicit reads into a buffer of just those rows. Not a memory map: the pages
of a mapping that a process has touched count in its resident memory for as
long as it is mapped, so one epoch would bring the whole file in.

The file lives in a temporary folder (under ``TMPDIR``), removed when the
store is closed or garbage-collected, or the process exits.
"""

from __future__ import annotations

import shutil
import tempfile
import weakref
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mocas_tools.errors import InputError
from mocas_tools.windows import (SORT_KEYS, ModalityShape, dataset_labels, read_windows,
                                 window_batches)

RECORDS_FILE = "windows.f32"
# Rows decoded from Parquet at once while the store is built.
BUILD_WINDOWS = 256
_FLOAT = np.dtype(np.float32)


class WindowStore:
    """Windows in a local file of float32 records: ``meta`` (one row per
    window, as `read_windows` gives it), ``modalities``, ``manifest`` and
    `read` / `chunks` of the arrays, as a `WindowSet` has them.

    ``largest_read``: the most windows one `read` or `chunks` step has held,
    and ``largest_batch`` the most rows decoded from Parquet at once (what
    the store holds in memory is bounded by these, not the dataset's size)."""

    def __init__(self, meta: pd.DataFrame, modalities: Mapping[str, ModalityShape],
                 manifest: Mapping[str, Any], directory: Path | str | None = None):
        self.meta = meta
        self.modalities = dict(modalities)
        self.manifest = dict(manifest)
        self.directory = directory  # where its temporary folder is (None: TMPDIR)
        self._folder = Path(tempfile.mkdtemp(prefix="awac-windows-", dir=directory))
        self._cleanup = weakref.finalize(self, shutil.rmtree, self._folder, True)
        self.path = self._folder / RECORDS_FILE
        sizes = [shape.channels * shape.samples for shape in self.modalities.values()]
        self._offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.record_floats = int(self._offsets[-1])
        self.record_bytes = self.record_floats * _FLOAT.itemsize
        with open(self.path, "wb") as file:
            file.truncate(len(meta) * self.record_bytes)
        self._file = None
        self.largest_read = 0
        self.largest_batch = 0
        # Stores and summaries derived from this one (a normalisation's), made once.
        self._derived: dict[str, Any] = {}

    # --- building ------------------------------------------------------------------

    @classmethod
    def from_dataset(cls, folder: Path | str, manifest: Mapping[str, Any] | None = None,
                     modalities: list[str] | None = None, directory: Path | str | None = None,
                     batch_windows: int = BUILD_WINDOWS) -> WindowStore:
        """The windows of a prepare artifact (verified unless ``manifest`` is
        given), decoded ``batch_windows`` rows at a time."""
        listing = read_windows(folder, manifest=manifest, modalities=[])
        shapes = {name: ModalityShape.from_json(entry)
                  for name, entry in listing.manifest["info"]["modalities"].items()
                  if modalities is None or name in modalities}
        store = cls(listing.meta, shapes, listing.manifest, directory)
        keys = pd.MultiIndex.from_frame(listing.meta[SORT_KEYS])
        if not keys.is_unique:
            raise InputError(f"{folder}: windows with the same participant, trial and window "
                             "number; re-run prepare")
        for batch_keys, arrays in window_batches(folder, listing.manifest, list(shapes),
                                                 windows=batch_windows):
            store.largest_batch = max(store.largest_batch, len(batch_keys))
            positions = keys.get_indexer(pd.MultiIndex.from_frame(batch_keys[SORT_KEYS]))
            if (positions < 0).any():  # the files changed between the two reads
                raise InputError(f"{folder}: the window files changed while being read")
            store.write(positions, arrays)
        return store

    def write(self, positions: np.ndarray, arrays: Mapping[str, np.ndarray]) -> None:
        """Store ``arrays`` ({modality: (k, C, T)}) as rows ``positions``."""
        positions = self._positions(positions)
        records = np.empty((len(positions), self.record_floats), dtype=np.float32)
        for name, start, end in self._slices():
            records[:, start:end] = np.asarray(arrays[name], dtype=np.float32).reshape(
                len(positions), end - start)
        file = self._open()
        for first, last in _runs(positions):
            file.seek(int(positions[first]) * self.record_bytes)
            file.write(memoryview(records[first:last]).cast("B"))
        file.flush()

    # --- reading -------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.meta)

    @property
    def labels(self) -> list[str]:
        """The dataset's classes, least workload first."""
        return dataset_labels(self.manifest)

    def read(self, index: np.ndarray) -> dict[str, np.ndarray]:
        """{modality: (len(index), C, T) float32} of rows ``index`` (positions,
        any order): one read per run of consecutive positions."""
        positions = self._positions(index)
        records = np.empty((len(positions), self.record_floats), dtype=np.float32)
        file = self._open()
        for first, last in _runs(positions):
            file.seek(int(positions[first]) * self.record_bytes)
            _read_into(file, memoryview(records[first:last]).cast("B"))
        self.largest_read = max(self.largest_read, len(positions))
        return {name: np.ascontiguousarray(records[:, start:end]).reshape(
                    len(positions), shape.channels, shape.samples)
                for (name, start, end), shape in zip(self._slices(), self.modalities.values())}

    def chunks(self, windows: int) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
        """(first position, {modality: (k, C, T)}) for consecutive runs of at
        most ``windows`` rows, in order."""
        for start in range(0, len(self), windows):
            yield start, self.read(np.arange(start, min(start + windows, len(self))))

    def derived(self, key: str, make: Callable[[], Any]) -> Any:
        """What ``make()`` returns, made once per store and ``key`` (a
        normalised copy of the windows, their summaries), kept while it lives."""
        if key not in self._derived:
            self._derived[key] = make()
        return self._derived[key]

    def close(self) -> None:
        """Remove the file (and the stores derived from this one)."""
        for value in self._derived.values():
            if isinstance(value, WindowStore):
                value.close()
        self._derived.clear()
        if self._file is not None:
            self._file.close()
            self._file = None
        self._cleanup()

    def __enter__(self) -> WindowStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- helpers -------------------------------------------------------------------

    def _open(self):
        if self._file is None:
            # Unbuffered: reads go straight into the caller's buffer.
            self._file = open(self.path, "r+b", buffering=0)
        return self._file

    def _positions(self, index) -> np.ndarray:
        positions = np.asarray(index, dtype=np.int64).reshape(-1)
        if positions.size and (positions.min() < 0 or positions.max() >= len(self)):
            raise IndexError(f"window positions outside 0..{len(self) - 1}")
        return positions

    def _slices(self) -> Iterator[tuple[str, int, int]]:
        for k, name in enumerate(self.modalities):
            yield name, int(self._offsets[k]), int(self._offsets[k + 1])


def _runs(positions: np.ndarray) -> Iterator[tuple[int, int]]:
    """[first, last) spans of ``positions`` whose values rise by one."""
    if len(positions) == 0:
        return
    breaks = np.flatnonzero(np.diff(positions) != 1) + 1
    edges = [0, *breaks.tolist(), len(positions)]
    yield from zip(edges[:-1], edges[1:])


def _read_into(file, target: memoryview) -> None:
    done = 0
    while done < len(target):
        got = file.readinto(target[done:])
        if not got:
            raise OSError(f"{file.name}: ended {len(target) - done} bytes early")
        done += got
