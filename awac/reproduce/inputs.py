"""The optional inputs of ``awac reproduce``: a fitted HPM and an allocation-transition example.

Both are read and checked here, so the figure functions only ever see plain,
valid data, and a bad file fails before anything is written.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pandas as pd

from mocas_tools.artifacts import MANIFEST, sha256_file, verify
from mocas_tools.errors import InputError

HPM_FILE = "hpm.json"


def load_hpm_sources(path: Path | str) -> tuple[dict[str, dict[str, Any]], str]:
    """The ``sources`` of an hpm.json (a file, or a fit-hpm artifact folder
    holding one), checked by hpm_fit's own loader; and an identity for the
    artifact params (the artifact's fingerprint, or the file's sha256)."""
    from hpm_fit.model import HumanPerformanceModel

    path = Path(path)
    if path.is_dir():
        identity = verify(path, "fit-hpm")["fingerprint"] if (path / MANIFEST).is_file() else None
        path = path / HPM_FILE
        if not path.is_file():
            raise InputError(f"{path.parent}: no {HPM_FILE} in this folder")
    elif path.is_file():
        identity = None
    else:
        raise InputError(f"{path}: no such HPM file or folder")
    model = HumanPerformanceModel.from_json(path)
    return model.to_dict()["sources"], identity or sha256_file(path)


def load_transitions(path: Path | str) -> tuple[pd.DataFrame, str]:
    """Allocation transitions from a .csv, or a .json list of row objects
    (docs/interfaces.md, "transitions"), checked; and the file's sha256."""
    from awac.reproduce.figures import check_transitions

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such transitions file")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        try:
            frame = pd.read_csv(path)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as err:
            raise InputError(f"{path}: unreadable CSV ({err})") from err
    elif suffix == ".json":
        try:
            rows = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise InputError(f"{path}: not valid JSON ({err})") from err
        if isinstance(rows, dict) and "rows" in rows:
            rows = rows["rows"]
        if not isinstance(rows, list) or not all(isinstance(row, dict) for row in rows):
            raise InputError(f"{path}: expected a JSON list of row objects (or {{\"rows\": [...]}})")
        frame = pd.DataFrame(rows)
    else:
        raise InputError(f"{path}: transitions must be a .csv or .json file")
    return check_transitions(frame, where=str(path)), sha256_file(path)
