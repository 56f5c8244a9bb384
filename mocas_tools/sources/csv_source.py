"""MOCAS's processed CSV releases (mocas-format.md, "Processed releases").

- The down-sampled release: one CSV per session named
  ``P{participant}_cam_{cameras}_speed_{speed}.csv``, a column per signal;
  cells holding lists (e.g. 468 landmark coordinates) are written as text
  ``"[a, b, ...]"``. `read_downsampled_csv` returns the session's condition
  from the file name and every column as a float array ((N,) for scalars,
  (N, L) for lists).
- The windowed release read by the original Husformer code: one row per
  window, each modality a list written as text, the label as the string
  ``low``, ``medium`` or ``high``. `read_husformer_csv` returns the label
  and the other scalar columns as a DataFrame and each list column as a
  float32 (N, channels, samples) array.

These readers know nothing of windows' meaning or of the modality spec.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from mocas_tools.errors import InputError

LABELS = ("low", "medium", "high")
SESSION_NAME = re.compile(r"P(?P<participant>\d+)_cam_(?P<cameras>\d+)_speed_(?P<speed>\d+)\.csv")


@dataclass
class DownsampledSession:
    participant: str        # "P01"
    cameras: int
    robot_speed: int
    columns: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0


def _read_csv(path: Path) -> pd.DataFrame:
    if not path.is_file():
        raise InputError(f"{path}: CSV file does not exist")
    try:
        return pd.read_csv(path, dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: unreadable CSV ({' '.join(str(err).split())})") from err


def _is_list_column(cells: pd.Series) -> bool:
    stripped = cells.str.strip()
    return bool(len(cells)) and bool(stripped.str.startswith("[").all())


def parse_list_cells(cells: pd.Series, where: str) -> np.ndarray:
    """Text cells ``"[a, b, ...]"`` (nesting flattened) as one (N, L) float32 array.

    All cells are parsed in one pass: the brackets are dropped, the cells
    joined and split once, so a column costs one numpy conversion.
    """
    flat_cells = cells.str.replace(r"[\[\]\s]", "", regex=True)
    lengths = np.where(flat_cells.str.len().to_numpy() == 0, 0,
                       flat_cells.str.count(",").to_numpy() + 1)
    if len(lengths) and (lengths != lengths[0]).any():
        row = int(np.argmax(lengths != lengths[0]))
        raise InputError(f"{where}: row {row + 2} holds {lengths[row]} values, "
                         f"row 2 holds {lengths[0]} (list cells must all have one length)")
    width = int(lengths[0]) if len(lengths) else 0
    if width == 0:
        return np.zeros((len(cells), 0), dtype=np.float32)
    try:
        values = np.array(",".join(flat_cells).split(","), dtype=np.float32)
    except ValueError as err:
        raise InputError(f"{where}: a list cell holds a non-number ({err})") from err
    return values.reshape(len(cells), width)


def _numbers(cells: pd.Series, where: str) -> np.ndarray:
    numbers = pd.to_numeric(cells.replace("", np.nan), errors="coerce")
    bad = numbers.isna() & (cells != "")
    if bad.any():
        row = int(np.argmax(bad.to_numpy()))
        raise InputError(f"{where}: row {row + 2}: {cells.iloc[row]!r} is not a number")
    return numbers.to_numpy(dtype=np.float64)


def read_downsampled_csv(path: Path | str) -> DownsampledSession:
    """One session of the down-sampled release, condition from its file name."""
    path = Path(path)
    match = SESSION_NAME.fullmatch(path.name)
    if match is None:
        raise InputError(f"{path}: name does not follow P{{p}}_cam_{{c}}_speed_{{s}}.csv")
    frame = _read_csv(path)
    columns = {}
    for name in frame.columns:
        where = f"{path}: column {name}"
        cells = frame[name]
        columns[name] = (parse_list_cells(cells, where) if _is_list_column(cells)
                         else _numbers(cells, where))
    return DownsampledSession(f"P{int(match['participant']):02d}", int(match["cameras"]),
                              int(match["speed"]), columns)


def read_husformer_csv(path: Path | str, shapes: Mapping[str, tuple[int, int]] | None = None,
                       label_column: str = "label") -> tuple[pd.DataFrame, dict[str, np.ndarray]]:
    """The windowed release: (meta with an int8 ``label``, modality -> (N, C, T) float32).

    ``shapes`` gives (channels, samples) per list column; a list column not
    in it is read as one channel. A given shape that does not match the
    number of values is an error naming the column.
    """
    path = Path(path)
    frame = _read_csv(path)
    if label_column not in frame.columns:
        raise InputError(f"{path}: no '{label_column}' column (columns: {', '.join(frame.columns)})")
    labels = frame[label_column].str.strip().str.lower()
    bad = ~labels.isin(LABELS)
    if bad.any():
        row = int(np.argmax(bad.to_numpy()))
        raise InputError(f"{path}: row {row + 2}: label {frame[label_column].iloc[row]!r} is not "
                         f"one of {', '.join(LABELS)}")
    meta = {"label": labels.map({name: i for i, name in enumerate(LABELS)}).to_numpy(np.int8)}
    arrays = {}
    for name in frame.columns:
        if name == label_column:
            continue
        where = f"{path}: column {name}"
        cells = frame[name]
        if not _is_list_column(cells):
            meta[name] = _numbers(cells, where) if not cells.str.match(r"^[A-Za-z]").any() else cells
            continue
        values = parse_list_cells(cells, where)
        channels, samples = (shapes or {}).get(name, (1, values.shape[1]))
        if channels * samples != values.shape[1]:
            raise InputError(f"{where}: {values.shape[1]} values per row, expected "
                             f"{channels} x {samples}")
        arrays[name] = values.reshape(len(values), channels, samples)
    missing = sorted(set(shapes or {}) - set(arrays))
    if missing:
        raise InputError(f"{path}: no list column(s) {', '.join(missing)}")
    return pd.DataFrame(meta), arrays
