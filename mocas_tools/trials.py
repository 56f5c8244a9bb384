"""The trials table (``trials.csv`` of a recordings folder): one row per trial,
saying which recording holds it, when it runs and how it is labelled.

Required are only the columns prepare uses: ``participant``, ``trial``,
``recording``, ``start_ns``, ``end_ns`` and the column(s) the label rule reads
(``workload``; ``label`` with --labels; ``isa`` for isa-tertiles; the six
``tlx_*`` for tlx-tertiles; the --label-from column; `mocas_tools.labels`).
Every other known column (`OPTIONAL_COLUMNS`) is optional: validated and
carried into the dataset's trials table and window rows when present, absent
from both when absent. A later stage that needs one names it when it is
missing. Unknown columns are carried into the trials table as read.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from mocas_tools.errors import InputError
from mocas_tools.limits import check_csv_header, shown
from mocas_tools.trial_times import with_time_columns
from mocas_tools.windows import LABELS

TRIALS_CSV = "trials.csv"
TLX_COLUMNS = ["tlx_mental", "tlx_physical", "tlx_temporal", "tlx_performance", "tlx_effort",
               "tlx_frustration"]
ANSWER_COLUMNS = ["isa", *TLX_COLUMNS, "sam_valence", "sam_arousal", "score"]
BASE_COLUMNS = ["participant", "trial", "recording", "start_ns", "end_ns"]
# Known columns a trials.csv may leave out: carried (typed) into window rows when present.
INTEGER_CONDITIONS = ["cameras", "robot_speed"]
TEXT_CONDITIONS = ["namespace"]
OPTIONAL_COLUMNS = [*INTEGER_CONDITIONS, *ANSWER_COLUMNS, "workload", *TEXT_CONDITIONS]
_INTEGER_COLUMNS = ["trial", "start_ns", "end_ns", *INTEGER_CONDITIONS]
# The largest integers a float64 holds exactly.
_EXACT_IN_FLOAT = 2**53


# A trial whose signals come from several sources of one session (an E4 export
# and an EmotivPRO file, say) names them all in its recording cell.
SOURCE_SEPARATOR = ";"


def recording_parts(recording: str) -> list[str]:
    """The paths a ``recording`` cell names: one, or several separated by ``;``."""
    if "\x00" in str(recording):  # no path holds one; the OS would refuse it deep inside
        raise InputError(f"recording cell {shown(recording)} holds a NUL byte, not a path")
    parts = [part.strip() for part in str(recording).split(SOURCE_SEPARATOR)]
    return [part for part in parts if part]


def required_columns(label_rule) -> list[str]:
    """What a trials.csv must have for ``label_rule`` (a name or a
    `mocas_tools.labels.LabelRule`)."""
    from mocas_tools.labels import as_label_rule  # the label rules build on this module

    return [*BASE_COLUMNS, *as_label_rule(label_rule).columns]


def window_columns(table: pd.DataFrame) -> list[str]:
    """The optional per-trial columns this table has, in the order window rows carry them."""
    return [column for column in [*INTEGER_CONDITIONS, *ANSWER_COLUMNS, *TEXT_CONDITIONS]
            if column in table.columns]


def _first_bad(path: Path, bad: pd.Series, message: Callable[[int], str]) -> None:
    """InputError at the first row where ``bad`` holds, worded by ``message(row)``."""
    if bad.any():
        row = int(np.argmax(bad.to_numpy()))
        raise InputError(f"{path}: row {row + 2}: {message(row)}")


def _shown(cell) -> str:
    """A cell in a message: text quoted and cut (`limits.shown`), a number as written
    (1.5, not np.float64(1.5))."""
    return shown(cell) if isinstance(cell, str) else str(cell)


def _typed_columns(table: pd.DataFrame, path: Path) -> None:
    """The integer columns as int64 and the answers as float64, in place; an
    InputError names the first cell that is neither."""
    for column in (c for c in _INTEGER_COLUMNS if c in table.columns):
        numbers = pd.to_numeric(table[column], errors="coerce")
        hint = "" if column in BASE_COLUMNS else " (leave the column out where it is not known)"
        # NaN, inf and values past int64 (1e30 ns) would not survive astype(int64).
        whole = np.isfinite(numbers) & (numbers == np.round(numbers)) & (numbers.abs() < 2**63)
        _first_bad(path, ~whole,
                   lambda row: f"column {column} must be an integer, got "
                               f"{_shown(table[column].iloc[row])}{hint}")
        if column not in ("start_ns", "end_ns"):  # int32 in the window rows
            _first_bad(path, numbers.abs() >= 2**31,
                       lambda row: f"column {column}: {_shown(table[column].iloc[row])} is "
                                   "past the int32 range the window rows hold")
        if numbers.dtype.kind == "f" and (numbers.abs() > _EXACT_IN_FLOAT).any():
            # One cell such as 1e18 makes pandas read the whole column as floats,
            # which round the other rows' unix ns times by up to hundreds of ns.
            raise InputError(f"{path}: column {column} was read as floating-point numbers (a "
                             "cell in exponent notation such as 1e18, or with a decimal point), "
                             f"which cannot hold times in ns exactly; write every {column} as a "
                             "whole number")
        table[column] = numbers.astype(np.int64)
    for column in (c for c in ANSWER_COLUMNS if c in table.columns):
        numbers = pd.to_numeric(table[column], errors="coerce")
        _first_bad(path, numbers.isna() & table[column].notna(),
                   lambda row: f"column {column} must be a number, got "
                               f"{_shown(table[column].iloc[row])}")
        table[column] = numbers.astype(np.float64)


def read_trials_table(folder: Path | str, label_rule="workload",
                      timezone: str | None = None) -> pd.DataFrame:
    """trials.csv, validated: the required columns, sane types, one row per trial.

    ``folder`` is a recordings folder or the table's own file; ``start``/``end``
    ISO times (naive ones in ``timezone``) give ``start_ns``/``end_ns``
    (mocas_tools.trial_times)."""
    path = Path(folder) if Path(folder).is_file() else Path(folder) / TRIALS_CSV
    if not path.is_file():
        raise InputError(f"{path}: no trials table (a recordings folder needs {TRIALS_CSV})")
    check_csv_header(path)
    try:
        table = pd.read_csv(path, dtype={"participant": str, "recording": str, "namespace": str,
                                         "label": str})
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: unreadable CSV ({' '.join(str(err).split())})") from err
    table = with_time_columns(table, path, timezone)
    required = required_columns(label_rule)
    missing = [column for column in required if column not in table.columns]
    if missing:
        hint = ("; its label column needs --labels A,B,... naming the classes, least workload "
                "first" if "workload" in missing and "label" in table.columns else "")
        raise InputError(f"{path}: missing required column(s) {', '.join(missing)} "
                         f"(label rule {getattr(label_rule, 'name', label_rule)} needs "
                         f"{', '.join(required)}){hint}")
    if table.empty:
        raise InputError(f"{path}: no trials")
    _typed_columns(table, path)
    if "workload" in table.columns:
        workload = table["workload"].astype("string").str.strip().str.lower()
        # A blank workload is allowed only where another rule labels the trials.
        blank_ok = "workload" not in required_columns(label_rule)
        bad = ~workload.isin(LABELS).fillna(False) & ~(workload.isna() & blank_ok)
        _first_bad(path, bad, lambda row: f"workload must be one of {', '.join(LABELS)}, got "
                                          f"{_shown(table['workload'].iloc[row])}")
        table["workload"] = workload.astype(object).where(workload.notna(), None)
    _first_bad(path, table["end_ns"] <= table["start_ns"],
               lambda row: f"empty trial (end_ns {table['end_ns'].iloc[row]} is not after "
                           f"start_ns {table['start_ns'].iloc[row]})")
    _first_bad(path, table.duplicated(["participant", "trial"]),
               lambda row: f"participant {_shown(table['participant'].iloc[row])} trial "
                           f"{table['trial'].iloc[row]} appears twice")
    if table["participant"].isna().any() or table["recording"].isna().any():
        raise InputError(f"{path}: empty participant or recording cell")
    _first_bad(path, table["recording"].map(lambda cell: not recording_parts(cell)),
               lambda row: f"recording {_shown(table['recording'].iloc[row])} names no path")
    _first_bad(path, ~table["participant"].str.fullmatch(r"[A-Za-z0-9_.\-]+"),
               lambda row: f"participant {_shown(table['participant'].iloc[row])} must be letters, "
                           "digits, '_', '-' or '.' (it names a partition folder)")
    return table


def trial_labels(table: pd.DataFrame, rule) -> np.ndarray:
    """Per-trial label (int8: the class's position in the rule's classes) by the label rule."""
    from mocas_tools.labels import as_label_rule

    return as_label_rule(rule).trial_labels(table)
