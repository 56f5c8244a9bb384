"""The Parquet window dataset: one row per window, one fixed-size float32 list
column per modality (channels x samples, channel-major), hive-partitioned by
participant so that pandas, pyarrow.dataset, DuckDB or Spark read it as it is.

This module only writes and reads the table; it knows nothing of recordings or
models. ``prepare`` produces the arrays, ``fit-apm`` consumes them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.parquet as pq

from mocas_tools.errors import InputError

WINDOWS_DIR = "windows"
TRIALS_FILE = "trials.parquet"
# The classes of a dataset whose manifest names none (and of the workload rule).
LABELS = ("low", "medium", "high")
SORT_KEYS = ["participant", "trial", "window"]

# Column types of the per-window metadata (anything else is carried as found).
META_TYPES: dict[str, pa.DataType] = {
    "trial": pa.int32(),
    "cameras": pa.int32(),
    "robot_speed": pa.int32(),
    "window": pa.int32(),
    "t_start_ns": pa.int64(),
    "label": pa.int8(),
}


@dataclass
class ModalityShape:
    """What a modality column holds: channels x samples at rate_hz."""

    channels: int
    samples: int
    rate_hz: float
    channel_names: list[str]

    def to_json(self) -> dict[str, Any]:
        return {"channels": self.channels, "samples": self.samples,
                "rate_hz": self.rate_hz, "channel_names": list(self.channel_names)}

    @classmethod
    def from_json(cls, entry: Mapping[str, Any]) -> ModalityShape:
        return cls(int(entry["channels"]), int(entry["samples"]), float(entry["rate_hz"]),
                   list(entry.get("channel_names") or []))


@dataclass
class WindowSet:
    """Windows in memory: metadata rows and one (N, C, T) float32 array per modality."""

    meta: pd.DataFrame
    arrays: dict[str, np.ndarray]
    modalities: dict[str, ModalityShape]
    manifest: dict[str, Any]

    def __len__(self) -> int:
        return len(self.meta)

    @property
    def labels(self) -> list[str]:
        """The dataset's classes, least workload first (label k is labels[k])."""
        return dataset_labels(self.manifest)

    def subset(self, index: np.ndarray) -> WindowSet:
        """Rows ``index`` (positions), e.g. one fold's training part."""
        return WindowSet(self.meta.iloc[index].reset_index(drop=True),
                         {name: array[index] for name, array in self.arrays.items()},
                         self.modalities, self.manifest)


def dataset_labels(manifest: Mapping[str, Any]) -> list[str]:
    """A prepare manifest's classes, in scale order (low, medium, high for a
    dataset that records none)."""
    return list(manifest.get("info", {}).get("labels") or LABELS)


def _modality_column(array: np.ndarray) -> pa.FixedSizeListArray:
    rows = array.shape[0]
    flat = np.ascontiguousarray(array, dtype=np.float32).reshape(rows, -1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat.ravel(), type=pa.float32()),
                                             flat.shape[1])


def write_windows(folder: Path, meta: pd.DataFrame, arrays: Mapping[str, np.ndarray],
                  modalities: Mapping[str, ModalityShape]) -> None:
    """Write ``folder/windows/participant=<p>/part-0.parquet``.

    ``meta`` has one row per window with a ``participant`` column and the
    window-row fields; ``arrays[name]`` has shape (N, channels, samples).
    Rows are written sorted by participant, trial, window, so the same input
    gives the same bytes.
    """
    if "participant" not in meta.columns:
        raise ValueError("window metadata needs a 'participant' column")
    for name, shape in modalities.items():
        expected = (len(meta), shape.channels, shape.samples)
        if arrays[name].shape != expected:
            raise ValueError(f"modality {name}: array shape {arrays[name].shape}, expected {expected}")
    order = np.lexsort([meta[key].to_numpy() for key in reversed(SORT_KEYS) if key in meta.columns])
    meta = meta.iloc[order].reset_index(drop=True)
    ordered = {name: arrays[name][order] for name in modalities}   # once, not per participant
    root = Path(folder) / WINDOWS_DIR
    for participant, positions in meta.groupby("participant", sort=True).indices.items():
        part = meta.iloc[positions].drop(columns=["participant"])
        columns = {}
        for column in part.columns:
            values = part[column].to_numpy()
            columns[column] = pa.array(values, type=META_TYPES.get(column))
        for name in modalities:
            columns[name] = _modality_column(ordered[name][positions])
        target = root / f"participant={participant}"
        target.mkdir(parents=True, exist_ok=True)
        # Dictionary encoding only for the metadata columns: on the float
        # signal columns it finds no repeats and only slows writing down
        # (docs/prepare.md, Speed).
        pq.write_table(pa.table(columns), target / "part-0.parquet", compression="zstd",
                       use_dictionary=[c for c in columns if c not in modalities])


def read_windows(folder: Path | str, manifest: Mapping[str, Any] | None = None,
                 modalities: list[str] | None = None) -> WindowSet:
    """Read a prepared window dataset (all of it, or only some modalities).

    ``manifest`` is the verified manifest of the prepare artifact (from
    ``mocas_tools.artifacts.verify``); it is read from the folder when absent.
    """
    folder = Path(folder)
    if manifest is None:
        from mocas_tools.artifacts import verify

        manifest = verify(folder, "prepare")
    shapes = {name: ModalityShape.from_json(entry)
              for name, entry in manifest["info"]["modalities"].items()}
    if modalities is not None:
        unknown = sorted(set(modalities) - set(shapes))
        if unknown:
            raise InputError(f"{folder}: no modality {', '.join(unknown)} "
                             f"(the dataset has {', '.join(shapes)})")
        shapes = {name: shapes[name] for name in modalities}
    # Only the files the manifest lists: a partition copied into the folder
    # later (windows/participant=P99/) is not data of this artifact.
    listed = sorted(str(folder / name) for name in manifest.get("files", {})
                    if name.startswith(f"{WINDOWS_DIR}/") and name.endswith(".parquet"))
    if not listed:
        raise InputError(f"{folder}: the manifest lists no window files under {WINDOWS_DIR}/")
    dataset = pads.dataset(listed, format="parquet", partitioning="hive",
                           partition_base_dir=str(folder / WINDOWS_DIR))
    wanted = [name for name in dataset.schema.names if name not in manifest["info"]["modalities"]]
    table = dataset.to_table(columns=wanted + list(shapes))
    meta = table.select(wanted).to_pandas()
    meta["participant"] = meta["participant"].astype(str)
    arrays = {}
    for name, shape in shapes.items():
        column = table.column(name).combine_chunks()
        flat = column.values.to_numpy(zero_copy_only=False)
        arrays[name] = flat.reshape(len(meta), shape.channels, shape.samples)
    order = np.lexsort([meta[key].to_numpy() for key in reversed(SORT_KEYS)])
    meta = meta.iloc[order].reset_index(drop=True)
    arrays = {name: np.ascontiguousarray(array[order]) for name, array in arrays.items()}
    return WindowSet(meta, arrays, shapes, dict(manifest))


def read_trials(folder: Path | str) -> pd.DataFrame:
    """The trials table of a prepare artifact (verified)."""
    from mocas_tools.artifacts import listed_path, verify

    return pd.read_parquet(listed_path(verify(folder, "prepare"), TRIALS_FILE))
