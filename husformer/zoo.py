"""The model zoo: shipped models by name, with verified files.

The registry (``registry.json``) and its files live in the package
``awac_zoo`` (source: ``checkpoints/zoo/awac_zoo/``), which is part of the
wheel, so ``load_pretrained("<name>")`` works from any installed copy, offline.
``AWAC_ZOO_DIR`` (or the ``root`` argument) points at another zoo folder of
the same layout, e.g. a temporary one in tests.

``registry.json``::

    {"registry_version": 1,
     "models": [{"name": "...", "kind": "apm" | "allocator", "description": "...",
                 "files": {"model": {"path": "<name>/model.pt", "sha256": "...", "size": 0}, ...},
                 "trained_on": {...}, "metrics": {...}, "licence": "...",
                 "awac_version": "...", "added": "<iso time>"}]}

The registry is generic: an APM has files ``model`` (husformer.export format),
``onnx`` and ``golden`` (a stored input and its output, ``.npz``); another
kind ships whatever files it needs, added with `add_files`. Every file's
sha256 is checked before it is handed out.
"""

from __future__ import annotations

import importlib.resources
import json
import os
import re
import shutil
from collections.abc import Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from mocas_tools.artifacts import package_version, sha256_file
from mocas_tools.errors import InputError

REGISTRY_FILE = "registry.json"
REGISTRY_VERSION = 1
ZOO_ENV = "AWAC_ZOO_DIR"
KINDS = ("apm", "allocator")
NAME_PATTERN = re.compile(r"^[a-z0-9][a-z0-9._-]{0,99}$")
GOLDEN_OUTPUT = "__proba__"  # key of the stored output in golden.npz
GOLDEN_TOLERANCE = 1e-4


def zoo_root(root: Path | str | None = None) -> Path:
    """The zoo folder: ``root``, else $AWAC_ZOO_DIR, else the installed awac_zoo."""
    if root is not None:
        return Path(root)
    if os.environ.get(ZOO_ENV):
        return Path(os.environ[ZOO_ENV])
    try:
        # Installed packages are unpacked on disk (wheels are), so the
        # resource folder is a real path.
        return Path(str(importlib.resources.files("awac_zoo")))
    except ModuleNotFoundError:
        # An editable install made before awac_zoo existed: use the source tree.
        source = Path(__file__).resolve().parents[1] / "checkpoints" / "zoo" / "awac_zoo"
        if source.is_dir():
            return source
        raise InputError("the model zoo (package awac_zoo) is not installed") from None


def load_registry(root: Path | str | None = None) -> dict[str, Any]:
    folder = zoo_root(root)
    path = folder / REGISTRY_FILE
    if not path.is_file():
        return {"registry_version": REGISTRY_VERSION, "models": []}
    try:
        registry = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise InputError(f"{path}: unreadable model registry ({err})") from err
    if not isinstance(registry, dict) or not isinstance(registry.get("models"), list):
        raise InputError(f"{path}: not a model registry (no 'models' list)")
    if registry.get("registry_version", 0) > REGISTRY_VERSION:
        raise InputError(f"{path}: registry version {registry['registry_version']} is newer "
                         "than this awac reads; upgrade awac")
    return registry


def model_names(kind: str | None = None, root: Path | str | None = None) -> list[str]:
    return [entry["name"] for entry in load_registry(root)["models"]
            if kind is None or entry.get("kind") == kind]


def is_model_name(name: str, root: Path | str | None = None) -> bool:
    return bool(NAME_PATTERN.match(name)) and name in model_names(root=root)


def get_entry(name: str, root: Path | str | None = None) -> dict[str, Any]:
    """The registry entry of ``name``; InputError listing the known names."""
    for entry in load_registry(root)["models"]:
        if entry["name"] == name:
            return entry
    known = ", ".join(model_names(root=root)) or "none"
    raise InputError(f"unknown zoo model {name!r} (known: {known})")


def fetch(name: str, kind: str | None = None, root: Path | str | None = None) -> dict[str, Path]:
    """Paths of ``name``'s files by role, after checking every sha256."""
    entry = get_entry(name, root)
    if kind is not None and entry.get("kind") != kind:
        raise InputError(f"zoo model {name!r} is a {entry.get('kind')} model, not {kind}")
    folder = zoo_root(root)
    paths = {}
    for role, record in entry["files"].items():
        path = folder / record["path"]
        if not path.is_file():
            raise InputError(f"zoo model {name!r}: file {record['path']} is missing from {folder}")
        if sha256_file(path) != record["sha256"]:
            raise InputError(f"zoo model {name!r}: file {record['path']} does not match its "
                             "sha256 in the registry (modified or corrupt)")
        paths[role] = path
    return paths


def _write_registry(folder: Path, registry: Mapping[str, Any]) -> None:
    staging = folder / (REGISTRY_FILE + ".incomplete")
    staging.write_text(json.dumps(registry, indent=2, allow_nan=False) + "\n")
    os.replace(staging, folder / REGISTRY_FILE)


def add_files(name: str, kind: str, files: Mapping[str, Path | str], *,
              trained_on: Mapping[str, Any], metrics: Mapping[str, Any], licence: str,
              description: str = "", root: Path | str | None = None,
              overwrite: bool = False) -> dict[str, Any]:
    """Copy ``files`` (role -> path) into ``<zoo>/<name>/`` and register them.

    Any kind of model (an allocator policy too). ``trained_on`` and
    ``metrics`` must be plain JSON values. Returns the new registry entry.
    """
    if not NAME_PATTERN.match(name):
        raise InputError(f"zoo model name {name!r}: use lower-case letters, digits, '.', '_' "
                         "or '-', starting with a letter or digit")
    if kind not in KINDS:
        raise InputError(f"zoo model {name!r}: kind must be one of {KINDS}, got {kind!r}")
    if not files:
        raise InputError(f"zoo model {name!r}: no files")
    folder = zoo_root(root)
    registry = load_registry(folder)
    if name in [entry["name"] for entry in registry["models"]] and not overwrite:
        raise InputError(f"zoo model {name!r} already exists in {folder} (overwrite=True "
                         "replaces it)")
    sources = {role: Path(path) for role, path in files.items()}
    for role, path in sources.items():
        if not path.is_file():
            raise InputError(f"zoo model {name!r}: file {path} (role {role}) does not exist")
    entry: dict[str, Any] = {
        "name": name, "kind": kind, "description": description, "files": {},
        "trained_on": dict(trained_on), "metrics": dict(metrics), "licence": licence,
        "awac_version": package_version(),
        "added": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    json.dumps(entry, allow_nan=False)  # refuse non-plain metadata before copying anything
    target = folder / name
    staging = folder / (name + ".incomplete")
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    try:
        for role, path in sources.items():
            shutil.copyfile(path, staging / path.name)
            entry["files"][role] = {"path": f"{name}/{path.name}",
                                    "sha256": sha256_file(staging / path.name),
                                    "size": (staging / path.name).stat().st_size}
        if target.exists():
            shutil.rmtree(target)
        os.replace(staging, target)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    registry["registry_version"] = REGISTRY_VERSION
    registry["models"] = [e for e in registry["models"] if e["name"] != name] + [entry]
    _write_registry(folder, registry)
    return entry


def golden_input(model, seed: int = 0, batch: int = 4) -> dict[str, np.ndarray]:
    """A reproducible input in the model's own value range: each channel
    drawn around its training mean with its training spread."""
    rng = np.random.default_rng(seed)
    stats = model.normalisation()
    window = {}
    for modality in model.config.modalities:
        mean, std = stats[modality["name"]]
        noise = rng.standard_normal((batch, modality["channels"], modality["samples"]))
        window[modality["name"]] = (mean[None, :, None] + std[None, :, None] * noise
                                    ).astype(np.float32)
    return window


def add_model(name: str, model, *, trained_on: Mapping[str, Any], metrics: Mapping[str, Any],
              licence: str, description: str = "", root: Path | str | None = None,
              golden: Mapping[str, np.ndarray] | None = None, overwrite: bool = False
              ) -> dict[str, Any]:
    """Put a Husformer into the zoo: its weights (husformer.export format), its
    ONNX graph, and a golden input with the output this model gives for it."""
    import tempfile

    import torch

    from husformer.export import export_onnx, save_model

    golden = dict(golden) if golden is not None else golden_input(model)
    model.eval()
    with torch.inference_mode():
        proba = torch.softmax(model(
            {key: torch.from_numpy(np.asarray(value, np.float32)) for key, value in golden.items()}
        ), dim=-1).numpy()
    if GOLDEN_OUTPUT in golden:
        raise InputError(f"golden input may not use the key {GOLDEN_OUTPUT!r}")
    with tempfile.TemporaryDirectory() as scratch:
        scratch_path = Path(scratch)
        save_model(scratch_path / "model.pt", model)
        export_onnx(model, scratch_path / "model.onnx")
        np.savez(scratch_path / "golden.npz", **golden, **{GOLDEN_OUTPUT: proba})
        return add_files(name, "apm", {"model": scratch_path / "model.pt",
                                       "onnx": scratch_path / "model.onnx",
                                       "golden": scratch_path / "golden.npz"},
                         trained_on=trained_on, metrics=metrics, licence=licence,
                         description=description, root=root, overwrite=overwrite)


def load_golden(path: Path | str) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """(input per modality, stored probabilities) of a golden file."""
    with np.load(path, allow_pickle=False) as stored:
        arrays = {key: stored[key] for key in stored.files}
    if GOLDEN_OUTPUT not in arrays:
        raise InputError(f"{path}: golden file without stored output")
    return {k: v for k, v in arrays.items() if k != GOLDEN_OUTPUT}, arrays[GOLDEN_OUTPUT]


def check_golden(name: str, root: Path | str | None = None, backend: str = "auto") -> float:
    """Largest difference between the stored golden output and what the
    loaded model gives now; InputError when above GOLDEN_TOLERANCE."""
    from husformer.inference import load_pretrained

    files = fetch(name, kind="apm", root=root)
    if "golden" not in files:
        raise InputError(f"zoo model {name!r} has no golden file")
    window, expected = load_golden(files["golden"])
    predictor = load_pretrained(name, backend=backend, zoo_root=root)
    error = float(np.abs(predictor.predict_proba(window) - expected).max())
    if error > GOLDEN_TOLERANCE:
        raise InputError(f"zoo model {name!r}: output differs from its golden output by "
                         f"{error:.2e} (> {GOLDEN_TOLERANCE})")
    return error
