"""Subjective sources: which trials-table column(s) give a trial's subjective
CWL, and the scale they are declared on.

A scale is one registered `SubjectiveScale`: the ISA rating (the paper's,
-2..2, the default), raw NASA-TLX (the unweighted mean of the six ``tlx_*``
subscales, 0..100), or any numeric column with a declared range
(``--subjective-column tlx_total --subjective-range 0,100``). The HPM's
subjective CWL axis is the scale's own: the Gaussian's mu and sigma, the
CWL-per-camera slope and the allocator's subjective inputs are in its units.
A value outside the declared range is refused naming its trial and row: a
NASA-TLX total put in the ``isa`` column is not an ISA rating.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pandas as pd

from mocas_tools.errors import InputError
from mocas_tools.settings import SettingError
from mocas_tools.trials import TLX_COLUMNS


@dataclass(frozen=True)
class SubjectiveScale:
    name: str                       # a registered name, or "column"
    columns: tuple[str, ...]        # the trials-table columns read; their mean per trial
    low: float
    high: float
    what: str                       # what the values are, for messages and the figure

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "columns": list(self.columns), "range": [self.low, self.high]}

    def label(self) -> str:
        return f"{self.what}, {self.low:g}..{self.high:g}"


ISA = SubjectiveScale("isa", ("isa",), -2.0, 2.0, "ISA rating")
SUBJECTIVE_SCALES = {scale.name: scale for scale in (
    ISA,
    SubjectiveScale("nasa-tlx", tuple(TLX_COLUMNS), 0.0, 100.0,
                    "raw NASA-TLX (mean of the six tlx_* subscales)"),
)}


def parse_range(text: str, name: str = "subjective_range") -> tuple[float, float]:
    """``LO,HI`` as two finite numbers with LO < HI (a SettingError of
    setting ``name`` otherwise)."""
    parts = str(text).split(",")
    try:
        low, high = (float(part) for part in parts)
    except ValueError as err:
        raise SettingError(name, text, "expected LO,HI (two numbers, e.g. 0,100)") from err
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise SettingError(name, text, "expected finite LO < HI")
    return low, high


def subjective_scale(name: str = "isa", column: str | None = None,
                     value_range: str | tuple[float, float] | None = None) -> SubjectiveScale:
    """The scale fit-hpm reads: a registered one by ``name``, or ``column`` on
    ``value_range`` (required for a column); ``value_range`` also re-declares a
    registered scale's range (a TLX asked on 1..7)."""
    bounds = (parse_range(value_range) if isinstance(value_range, str) else value_range)
    if column is not None:
        if bounds is None:
            raise SettingError("subjective_column", column, "give its scale's range with "
                               "subjective_range LO,HI (e.g. 0,100 for a NASA-TLX total)")
        return SubjectiveScale("column", (column,), float(bounds[0]), float(bounds[1]),
                               f"column {column}")
    if name not in SUBJECTIVE_SCALES:
        raise SettingError("subjective", name, f"must be one of {', '.join(SUBJECTIVE_SCALES)} "
                           "(or a subjective_column with its subjective_range LO,HI)")
    scale = SUBJECTIVE_SCALES[name]
    return scale if bounds is None else replace(scale, low=float(bounds[0]), high=float(bounds[1]))


def outside_range(trials: pd.DataFrame, values: np.ndarray, scale: SubjectiveScale,
                  where: str, rows: np.ndarray | None = None) -> None:
    """Refuse the first value outside the scale, naming its trial and row.
    ``rows``: each of ``trials``' positions in the whole trials table, when
    ``trials`` is a part of it (default: it is the whole table)."""
    bad = (values < scale.low) | (values > scale.high)
    if bad.any():
        position = int(np.argmax(bad))
        row = trials.iloc[position]
        # Row 1 of the table as a file is its header.
        number = (position if rows is None else int(rows[position])) + 2
        raise InputError(
            f"{where}: participant {row['participant']} trial {row['trial']} (row "
            f"{number}): {'/'.join(scale.columns)} {values[position]:g} is outside the "
            f"{scale.what} scale {scale.low:g}..{scale.high:g} ({int(bad.sum())} value(s) "
            "outside; another scale: --subjective, or --subjective-column COL "
            "--subjective-range LO,HI)")
