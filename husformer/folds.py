"""Cross-validation folds, made in one place.

Each fold has three disjoint parts of the window set: ``train`` (fits the
network), ``val`` (early stopping, the learning-rate schedule and checkpoint
selection) and ``test`` (the held-out fold whose windows get their out-of-fold
predictions). Picking the checkpoint on the test windows would leak the test
labels into model selection, so ``val`` is carved out of the training side.

Splits:

- ``participant`` (the default): scikit-learn's seeded StratifiedGroupKFold
  with the participant as the group, both for the outer folds and for the inner
  train/val split, so no participant is ever on two sides.
- ``window``: the published protocol, a seeded KFold over windows (the original
  shuffled windows with no grouping). Windows of one participant, even of one
  trial, land on both sides; it is kept only to show how much that inflates
  the score.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from sklearn.model_selection import KFold, StratifiedGroupKFold

from husformer.settings import SPLITS
from mocas_tools.errors import InputError
from mocas_tools.settings import SettingError


@dataclass(frozen=True)
class Fold:
    """Positions (into the WindowSet's rows) of one fold's three parts."""

    index: int
    train: np.ndarray
    val: np.ndarray
    test: np.ndarray

    def participants(self, meta: pd.DataFrame) -> dict[str, list[str]]:
        """The participants on each side (sorted), so anyone can check the split."""
        column = meta["participant"].to_numpy()
        return {part: sorted(set(column[positions].tolist()))
                for part, positions in (("train", self.train), ("val", self.val),
                                        ("test", self.test))}


def _splitter(split: str, n_splits: int, seed: int):
    if split == "participant":
        return StratifiedGroupKFold(n_splits=n_splits, shuffle=True, random_state=seed)
    return KFold(n_splits=n_splits, shuffle=True, random_state=seed)


def _split_once(split: str, n_splits: int, seed: int, labels: np.ndarray,
                groups: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    splitter = _splitter(split, n_splits, seed)
    if split == "participant":
        return list(splitter.split(np.zeros(len(labels)), labels, groups))
    return list(splitter.split(np.zeros(len(labels))))


def make_folds(meta: pd.DataFrame, n_folds: int = 5, split: str = "participant",
               seed: int = 0) -> list[Fold]:
    """``n_folds`` folds over the rows of ``meta`` (needs ``participant`` and ``label``).

    The inner validation part is one of ``n_folds - 1`` splits of the fold's
    training side (so it is about as large as a test fold), made with the same
    kind of splitter and a seed derived from ``seed`` and the fold number.
    """
    if split not in SPLITS:
        raise SettingError("split", split, f"expected one of {', '.join(SPLITS)}")
    if n_folds < 2:
        raise SettingError("folds", n_folds, "need at least 2 folds")
    labels = meta["label"].to_numpy()
    groups = meta["participant"].to_numpy()
    # The outer folds need n_folds groups and the inner split of each fold's
    # training side n_folds - 1 more, hence n_folds + 1 participants at least.
    units = len(np.unique(groups)) if split == "participant" else len(meta)
    if units < n_folds + 1:
        what = "participants" if split == "participant" else "windows"
        raise InputError(f"{units} {what} cannot make {n_folds} folds with a validation part "
                         f"(need at least {n_folds + 1}); lower --folds")
    folds = []
    for index, (outside, test) in enumerate(_split_once(split, n_folds, seed, labels, groups)):
        inner_splits = max(2, n_folds - 1)
        if split == "participant" and len(np.unique(groups[outside])) < inner_splits:
            raise InputError(f"fold {index}: too few participants outside the test fold for a "
                             "validation part; lower --folds")
        inner_train, inner_val = _split_once(split, inner_splits, seed + 1000 + index,
                                             labels[outside], groups[outside])[0]
        folds.append(Fold(index, np.sort(outside[inner_train]), np.sort(outside[inner_val]),
                          np.sort(test)))
    return folds
