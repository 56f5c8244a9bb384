"""What `awac study` reads besides its options: the APM's confusion matrix
from fit-apm's metrics.json, and the lineage check between a trained policy
and the HPM it is given."""

from __future__ import annotations

import json
from pathlib import Path

from mocas_tools.errors import InputError
from mocas_tools.settings import SettingError


def load_confusion(path: Path):
    """The confusion_matrix of fit-apm's metrics.json (a file or the artifact folder)."""
    from awac.study.operators import confusion_rows
    from mocas_tools.artifacts import MANIFEST, verify

    path = Path(path)
    if path.is_dir():
        if (path / MANIFEST).is_file():
            verify(path, "fit-apm")
        path = path / "metrics.json"
    if not path.is_file():
        raise SettingError("confusion", str(path), "no such metrics.json")
    try:
        document = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise SettingError("confusion", str(path), f"not readable JSON ({err})") from err
    if not isinstance(document, dict) or "confusion_matrix" not in document:
        raise SettingError("confusion", str(path), "no 'confusion_matrix' key")
    matrix = document["confusion_matrix"]
    confusion_rows(matrix, where=f"--confusion {path}: confusion_matrix")  # validates
    return tuple(tuple(float(value) for value in row) for row in matrix)


def require_policy_hpm(allocator: str, hpm: Path, team) -> None:
    """Lineage: with a trained policy the HPM is the one it plans with (its
    one-source fallbacks), so an --hpm other than the HPM a train-allocator
    artifact was trained on (its hpm.json copy) is refused. A zoo policy
    carries no HPM to compare."""
    from mocas_tools.artifacts import MANIFEST, sha256_file, verify

    folder = Path(allocator)
    if not (folder / MANIFEST).is_file():
        return
    manifest = verify(folder, "train-allocator")
    trained = manifest["files"].get("hpm.json", {}).get("sha256")
    if trained is not None and trained != sha256_file(Path(team.hpm_path)):
        raise InputError(f"--allocator {allocator} was trained on HPM "
                         f"{manifest['inputs'].get('hpm')}, not on --hpm {hpm} (fingerprint "
                         f"{team.hpm_fingerprint}); give the HPM it was trained on (the hpm.json "
                         "in its folder)")
