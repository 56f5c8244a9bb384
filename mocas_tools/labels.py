"""Label rules: how prepare gives each trial of the trials table its class.

A dataset's classes are an ordered scale, from the least workload (or
stress) to the most: their names, in that order, and per trial a class
index 0 .. K-1 (K >= 2). The rules (docs/prepare.md, "Labels"):

- ``workload`` (the default): the ``workload`` column; classes low, medium, high.
- ``label``: the ``label`` column; the classes are the names given
  (``--labels rest,stress``), in scale order. A row whose label is not one of
  them is refused, naming the row; a named class no trial has is allowed
  (and reported in the manifest's ``label_trials``).
- ``thresholds``: a numeric column (``--label-from``) cut at K-1 increasing
  values (``--thresholds 3,6``); a value equal to a cut goes to the lower class.
- ``quantiles``: a numeric column cut at its own 1/K, 2/K, ... quantiles,
  over all trials (``--quantiles all``) or within each participant
  (``--quantiles participant``); a value equal to a cut goes to the lower class.
- ``isa-tertiles``, ``tlx-tertiles``: ``quantiles`` over all trials of ``isa``
  or of raw NASA-TLX (the unweighted mean of the six subscales, Hart 2006),
  into low, medium, high.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mocas_tools.errors import InputError
from mocas_tools.settings import SettingError
from mocas_tools.trials import TLX_COLUMNS, TRIALS_CSV, _first_bad, _shown
from mocas_tools.windows import LABELS

LABEL_RULES = ("workload", "isa-tertiles", "tlx-tertiles", "label", "thresholds", "quantiles")
# The rules whose classes are low, medium, high; the others' are the names given.
THREE_LEVEL_RULES = ("workload", "isa-tertiles", "tlx-tertiles")
QUANTILE_SCOPES = ("all", "participant")
LABEL_COLUMN = "label"
# A class names a probability column (prob_<name>) and a metrics key.
CLASS_NAME_PATTERN = r"[A-Za-z0-9_.\-]+"
_TLX_MEAN = "NASA-TLX"


@dataclass(frozen=True)
class LabelRule:
    """One label rule, resolved: its name, its classes in scale order, and
    what it reads (``column``: the --label-from column of thresholds and quantiles)."""

    name: str = "workload"
    classes: tuple[str, ...] = LABELS
    column: str | None = None
    thresholds: tuple[float, ...] = ()
    scope: str = "all"

    @property
    def columns(self) -> list[str]:
        """The trials-table columns the rule reads."""
        if self.name == "tlx-tertiles":
            return list(TLX_COLUMNS)
        if self.name == "isa-tertiles":
            return ["isa"]
        if self.name in ("thresholds", "quantiles"):
            return [str(self.column)]
        return [LABEL_COLUMN if self.name == "label" else "workload"]

    def params(self) -> dict[str, Any]:
        """The options that made the rule beyond its name, as prepare's options
        name them: none for the three-level rules (so their datasets keep their
        fingerprints), else the classes and what the rule reads."""
        if self.name in THREE_LEVEL_RULES:
            return {}
        document: dict[str, Any] = {"labels": list(self.classes)}
        if self.name in ("thresholds", "quantiles"):
            document["label_from"] = self.column
        if self.name == "thresholds":
            document["thresholds"] = list(self.thresholds)
        if self.name == "quantiles":
            document["quantiles"] = self.scope
        return document

    def trial_labels(self, table: pd.DataFrame, where: Path | str = TRIALS_CSV) -> np.ndarray:
        """Per-trial class index (int8, 0 = classes[0]) of every row of ``table``."""
        missing = [column for column in self.columns if column not in table.columns]
        if missing:
            raise InputError(f"{where}: label rule {self.name} needs column(s) "
                             f"{', '.join(missing)}")
        if self.name == "workload" and LABEL_COLUMN in table.columns:
            raise InputError(f"{where}: has a {LABEL_COLUMN} column and a workload column: "
                             f"--labels A,B,... (its classes, least workload first) labels by "
                             f"{LABEL_COLUMN}; to label by workload, rename the {LABEL_COLUMN} "
                             "column")
        if self.name in ("workload", "label"):
            return self._named(table, where)
        if self.name == "tlx-tertiles":
            values = table[TLX_COLUMNS].mean(axis=1, skipna=False)
        else:
            values = self._numbers(table, where)
        if self.name == "thresholds":
            return np.searchsorted(np.asarray(self.thresholds), values.to_numpy(),
                                   side="left").astype(np.int8)
        return self._quantiles(table, values, where)

    def _named(self, table: pd.DataFrame, where: Path | str) -> np.ndarray:
        column = self.columns[0]
        # workload is validated and lower-cased by read_trials_table; a label is as written.
        names = table[column].astype("string").str.strip()
        listed = names.isin(self.classes).fillna(False)
        flag = " (--labels)" if self.name == "label" else ""
        _first_bad(Path(where), ~listed,
                   lambda row: f"{column} {_shown(table[column].iloc[row])} is not one of "
                               f"{', '.join(self.classes)}{flag}")
        return names.map({name: i for i, name in enumerate(self.classes)}).to_numpy(np.int8)

    def _numbers(self, table: pd.DataFrame, where: Path | str) -> pd.Series:
        column = self.columns[0]
        values = pd.to_numeric(table[column], errors="coerce").astype(np.float64)
        _first_bad(Path(where), ~np.isfinite(values),
                   lambda row: f"label rule {self.name} needs a number in column {column} for "
                               f"every trial, got {_shown(table[column].iloc[row])}")
        return values

    def _quantiles(self, table: pd.DataFrame, values: pd.Series, where: Path | str) -> np.ndarray:
        what = _TLX_MEAN if self.name == "tlx-tertiles" else self.columns[0]
        if values.isna().any():
            raise InputError(f"{where}: {what} quantile labels need every trial's {what}; "
                             f"{int(values.isna().sum())} trial(s) have none")
        fractions = np.arange(1, len(self.classes)) / len(self.classes)
        if self.scope == "all":
            return _cut_at_quantiles(values.to_numpy(), fractions)
        labels = np.empty(len(values), dtype=np.int8)
        for _, positions in table.groupby("participant", sort=False).indices.items():
            labels[positions] = _cut_at_quantiles(values.to_numpy()[positions], fractions)
        return labels

    def class_counts(self, labels: np.ndarray) -> dict[str, int]:
        """Trials per class, every class named (0 for a class no trial has)."""
        counts = np.bincount(np.asarray(labels, dtype=np.int64), minlength=len(self.classes))
        return {name: int(count) for name, count in zip(self.classes, counts)}


def _cut_at_quantiles(values: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """Class index by the values' own quantiles at ``fractions`` (ties go to the lower class)."""
    cuts = np.quantile(values, fractions)
    return np.searchsorted(cuts, values, side="left").astype(np.int8)


def label_rule(name: str = "workload", labels: Sequence[str] = (), label_from: str | None = None,
               thresholds: Sequence[float] = (), quantiles: str | None = None) -> LabelRule:
    """The rule prepare's options ask for, checked (SettingError naming the field).

    ``labels`` with ``label_from`` names the classes thresholds or quantiles
    make; without it, the ``label`` column's classes. The rule's name may be
    left at ``workload``: ``labels``, ``label_from`` and ``thresholds`` or
    ``quantiles`` say which rule is meant.
    """
    if name not in LABEL_RULES:
        raise SettingError("label_rule", name, f"must be one of {', '.join(LABEL_RULES)}")
    labels, thresholds = tuple(labels), tuple(thresholds)
    if name in THREE_LEVEL_RULES and not (labels or label_from or thresholds or quantiles):
        return LabelRule(name)
    if name != "workload" and name in THREE_LEVEL_RULES:
        raise SettingError("label_rule", name, f"makes the classes {', '.join(LABELS)}; "
                           "--labels, --label-from, --thresholds and --quantiles make other rules")
    if label_from is None:
        if thresholds or quantiles:
            given = ("thresholds", _typed(thresholds)) if thresholds else ("quantiles", quantiles)
            raise SettingError(*given, "cuts a numeric column: name it with --label-from COLUMN")
        inferred = "label"
    else:
        if bool(thresholds) == bool(quantiles):
            raise SettingError("label_from", label_from, "give either --thresholds T1,T2,... or "
                               f"--quantiles {'|'.join(QUANTILE_SCOPES)}")
        inferred = "thresholds" if thresholds else "quantiles"
    if name not in ("workload", inferred):
        raise SettingError("label_rule", name, "does not fit the label options given (they make "
                           f"the {inferred} rule)")
    classes = check_classes(labels)
    if inferred == "label":
        return LabelRule("label", classes)
    if inferred == "thresholds":
        cuts = _checked_thresholds(thresholds, len(classes))
        return LabelRule("thresholds", classes, column=label_from, thresholds=cuts)
    if quantiles not in QUANTILE_SCOPES:
        raise SettingError("quantiles", quantiles, f"must be one of {', '.join(QUANTILE_SCOPES)}")
    return LabelRule("quantiles", classes, column=label_from, scope=quantiles)


def check_classes(labels: Sequence[str]) -> tuple[str, ...]:
    """The class names given, checked: two or more, distinct, usable as names."""
    import re

    classes = tuple(str(label).strip() for label in labels)
    if len(classes) < 2:
        raise SettingError("labels", _typed(classes), "name two or more classes, least workload "
                           "first (e.g. --labels rest,stress)")
    bad = [name for name in classes if not re.fullmatch(CLASS_NAME_PATTERN, name)]
    if bad:
        raise SettingError("labels", _typed(classes), f"class {bad[0]!r} must be letters, "
                           "digits, '_', '-' or '.' (it names a probability column, prob_<class>)")
    if len(set(classes)) != len(classes):
        twice = next(name for name in classes if classes.count(name) > 1)
        raise SettingError("labels", _typed(classes), f"class {twice!r} is named twice")
    return classes


def _typed(values: Sequence[object]) -> str:
    """A sequence setting as it is typed (``rest,stress``; ``3,6``), for its error."""
    return ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in values) or "(none)"


def _checked_thresholds(thresholds: Sequence[float], classes: int) -> tuple[float, ...]:
    cuts = tuple(float(value) for value in thresholds)
    if len(cuts) != classes - 1:
        raise SettingError("thresholds", _typed(cuts), f"{classes} classes need {classes - 1} "
                           "threshold(s)")
    if not all(math.isfinite(c) for c in cuts) or any(b <= a for a, b in zip(cuts, cuts[1:])):
        raise SettingError("thresholds", _typed(cuts), "must be finite and increasing")
    return cuts


def as_label_rule(rule: str | LabelRule) -> LabelRule:
    """A rule given by name (one of the three-level rules) or already resolved."""
    return rule if isinstance(rule, LabelRule) else label_rule(rule)
