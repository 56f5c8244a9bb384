"""The model zoo's registry: shipped models by name, with sha256-verified files.

Generic over the kinds of model (an APM from husformer, an allocator policy),
so it sits in the bottom layer: `husformer.zoo` (APM_KIND: ONNX export and
golden output) and `allocator.zoo` (ALLOCATOR_KIND) are the two kinds,
imported by name only when one is asked for, and neither needs the other.

The registry (``registry.json``) and its files live in the package
``awac_zoo`` (source: ``checkpoints/zoo/awac_zoo/``), which is part of the
wheel, so a name resolves from any installed copy, offline. ``AWAC_ZOO_DIR``
(or the ``root`` argument) points at another zoo folder of the same layout,
e.g. a temporary one in tests.

``registry.json``::

    {"registry_version": 1,
     "models": [{"name": "...", "kind": "apm" | "allocator", "description": "...",
                 "files": {"model": {"path": "<name>/model.pt", "sha256": "...", "size": 0}, ...},
                 "trained_on": {...}, "metrics": {...}, "licence": "...",
                 "awac_version": "...", "added": "<iso time>"}]}

Every file's sha256 is checked (by `fetch`) before it is handed out.

One way for every kind of model to be added (`add_artifact`: verify the
artifact, read its card, default the licence, register), checked (`check`)
and described (`describe`); a `Kind` says only what differs: the artifact
stage it is made from, the files it needs to load, how its card (files,
metrics, training data) is read, what `check` proves beyond the sha256s and
its headline metrics.
"""

from __future__ import annotations

import importlib
import importlib.resources
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from mocas_tools.artifacts import (
    confined_path,
    exclusive_lock,
    make_folder,
    package_version,
    sha256_file,
)
from mocas_tools.errors import InputError
from mocas_tools.limits import SHOWN_CHARS, read_json, shown

REGISTRY_FILE = "registry.json"
REGISTRY_VERSION = 1
ZOO_ENV = "AWAC_ZOO_DIR"
# Each kind of model by name -> "module:attribute" of its `Kind`, imported on
# first use: registering a policy never imports husformer, nor an APM allocator.
KIND_TABLE = {"apm": "husformer.zoo:APM_KIND", "allocator": "allocator.zoo:ALLOCATOR_KIND"}
KINDS = tuple(KIND_TABLE)
SYNTHETIC_LICENCE = "synthetic data, MIT like the code"
NAME_PATTERN = re.compile(r"^[a-z0-9][a-z0-9._-]{0,99}$")
# The zoo inside the source tree: where developers add the models that ship.
SOURCE_ZOO = Path(__file__).resolve().parents[1] / "checkpoints" / "zoo" / "awac_zoo"


def zoo_root(root: Path | str | None = None) -> Path:
    """The zoo folder: ``root``, else $AWAC_ZOO_DIR, else the installed awac_zoo."""
    chosen = root if root is not None else os.environ.get(ZOO_ENV) or None
    if chosen is not None:
        if Path(chosen).exists() and not Path(chosen).is_dir():
            raise InputError(f"zoo folder {chosen}: exists and is not a folder")
        return Path(chosen)
    try:
        # Installed packages are unpacked on disk (wheels are), so the
        # resource folder is a real path.
        return Path(str(importlib.resources.files("awac_zoo")))
    except ModuleNotFoundError:
        # An editable install made before awac_zoo existed: use the source tree.
        if SOURCE_ZOO.is_dir():
            return SOURCE_ZOO
        raise InputError("the model zoo (package awac_zoo) is not installed") from None


def source_zoo() -> Path:
    """The source tree's zoo folder (for adding the models that ship); InputError
    in an installed copy, which has no source tree to write into."""
    if not (SOURCE_ZOO / "__init__.py").is_file():
        raise InputError(f"{SOURCE_ZOO}: no source-tree zoo here (an installed awac); "
                         "pass --zoo DIR")
    return SOURCE_ZOO


def load_registry(root: Path | str | None = None) -> dict[str, Any]:
    folder = zoo_root(root)
    path = folder / REGISTRY_FILE
    if not path.is_file():
        return {"registry_version": REGISTRY_VERSION, "models": []}
    registry = read_json(path, "the model registry")
    if not isinstance(registry, dict) or not isinstance(registry.get("models"), list):
        raise InputError(f"{path}: not a model registry (no 'models' list)")
    for index, entry in enumerate(registry["models"]):
        if not isinstance(entry, dict) or not isinstance(entry.get("name"), str):
            raise InputError(f"{path}: models[{index}] {shown(entry)} is not a model entry "
                             "(an object with a name)")
    version = registry.get("registry_version", 0)
    if isinstance(version, bool) or not isinstance(version, int):
        raise InputError(f"{path}: registry_version {shown(version)} is not a whole number")
    if version > REGISTRY_VERSION:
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
        path = confined_path(folder, record.get("path") if isinstance(record, dict) else None,
                             f"zoo model {name!r} (role {role})")
        if not path.is_file():
            raise InputError(f"zoo model {name!r}: file {record['path']} is missing from {folder}")
        if sha256_file(path) != record["sha256"]:
            raise InputError(f"zoo model {name!r}: file {record['path']} does not match its "
                             "sha256 in the registry (modified or corrupt)")
        paths[role] = path
    missing = [role for role in kind_of(kind).roles if role not in paths] if kind else []
    if missing:
        raise InputError(f"zoo model {name!r}: no {' and '.join(missing)} file (a {kind} model "
                         f"needs {', '.join(kind_of(kind).roles)})")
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

    Any kind of model. ``trained_on`` and ``metrics`` must be plain JSON
    values. Nothing is written when an argument is refused. Returns the new
    registry entry.
    """
    if not NAME_PATTERN.match(name):
        raise InputError(f"zoo model name {name!r}: use lower-case letters, digits, '.', '_' "
                         "or '-', starting with a letter or digit")
    if kind not in KINDS:
        raise InputError(f"zoo model {name!r}: kind must be one of {KINDS}, got {kind!r}")
    if not files:
        raise InputError(f"zoo model {name!r}: no files")
    if not licence:
        raise InputError(f"zoo model {name!r}: a licence note is required")
    folder = zoo_root(root)
    make_folder(folder)
    # One writer of a registry at a time (two adds would otherwise lose an
    # entry): a lock on the zoo folder itself, so the zoo holds no lock file.
    with exclusive_lock(folder, f"zoo: another process is adding to {folder}; waiting for it"):
        return _add_files_locked(folder, name, kind, files, trained_on=trained_on,
                                 metrics=metrics, licence=licence, description=description,
                                 overwrite=overwrite)


def _add_files_locked(folder: Path, name: str, kind: str, files: Mapping[str, Path | str], *,
                      trained_on: Mapping[str, Any], metrics: Mapping[str, Any], licence: str,
                      description: str, overwrite: bool) -> dict[str, Any]:
    registry = load_registry(folder)
    if name in [entry["name"] for entry in registry["models"]] and not overwrite:
        raise InputError(f"zoo model {name!r} already exists in {folder} (overwrite=True, "
                         "or --overwrite, replaces it)")
    sources = {role: Path(path) for role, path in files.items()}
    for role, path in sources.items():
        if not path.is_file():
            raise InputError(f"zoo model {name!r}: file {path} (role {role}) does not exist")
    file_names = [path.name for path in sources.values()]
    if len(set(file_names)) != len(file_names):
        raise InputError(f"zoo model {name!r}: two files share a name ({file_names})")
    entry: dict[str, Any] = {
        "name": name, "kind": kind, "description": description, "files": {},
        "trained_on": dict(trained_on), "metrics": dict(metrics), "licence": licence,
        "awac_version": package_version(),
        "added": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    try:  # refuse non-plain metadata before copying anything
        json.dumps(entry, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise InputError(f"zoo model {name!r}: trained_on and metrics must be plain finite "
                         f"JSON values ({err})") from err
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


@dataclass(frozen=True)
class Card:
    """What a kind reads from an artifact for its zoo entry."""

    files: Mapping[str, Path]        # role -> the file to copy into the zoo
    metrics: dict[str, Any]
    trained_on: dict[str, Any]       # the kind's own fields (add_artifact adds the rest)
    origin: dict[str, Any] | None    # data_origin of its training data; None: not known
    description: str                 # the default description


@dataclass(frozen=True)
class Kind:
    """One kind of zoo model: only what differs between kinds."""

    name: str
    stage: str                       # the stage of the artifacts an entry is added from
    roles: tuple[str, ...]           # the files it needs to load
    people: str                      # what a model of people's data was trained on
    # (artifact folder, its verified manifest, the Verified cache, a scratch
    # folder, the kind's options) -> its Card
    card: Callable[..., Card]
    # (name, fetched files, zoo root) -> the line that `check` prints beyond the sha256s
    check: Callable[[str, Mapping[str, Path], Path | str | None], str | None]
    headline: Callable[[Mapping[str, Any]], str]  # its metrics in one line

    @property
    def own_data_licence(self) -> str:
        return (f"terms not stated: trained on {self.people}; ask the data's owner before "
                "sharing it")


def kind_of(name: str) -> Kind:
    """The registered kind ``name`` (imported on first use)."""
    if name not in KIND_TABLE:
        raise InputError(f"zoo model kind {name!r}: expected one of {', '.join(KINDS)}")
    module, attribute = KIND_TABLE[name].split(":")
    return getattr(importlib.import_module(module), attribute)


def default_licence(name: str, kind: Kind, origin: Mapping[str, Any] | None) -> str:
    """The synthetic data's licence, unless the model was trained on people's
    recordings: then a note that the terms are not stated (and a warning)."""
    if origin is None or is_synthetic(origin):
        return SYNTHETIC_LICENCE
    from mocas_tools.progress import status

    licence = kind.own_data_licence
    status(f"[yellow]zoo: {name} was trained on {origin['data']}; its licence note reads "
           f"{licence!r} (--licence states the terms)[/yellow]")
    return licence


def recorded(folder: Path | str, what: str, read: Callable[[], Any]) -> Any:
    """``read()`` of an artifact's files for its card, with a file that lacks
    what the zoo records (a key, a type, a file) as one InputError naming ``what``."""
    try:
        return read()
    except InputError:
        raise
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InputError(f"{folder}: {what} lacks what the zoo records "
                         f"({type(err).__name__}: {err})") from err


def add_artifact(name: str, kind: str, artifact_folder: Path | str, *,
                 root: Path | str | None = None, description: str = "",
                 licence: str | None = None, overwrite: bool = False,
                 **options: Any) -> dict[str, Any]:
    """Register an artifact of ``kind``'s stage (verified) as a zoo model: the
    kind's card (its files, metrics and what it was trained on, with
    ``options``), the artifact's fingerprint and `lineage`, and ``licence``
    (default: `default_licence`). Nothing is written when it is refused."""
    from mocas_tools.artifacts import verify

    spec = kind_of(kind)
    folder = Path(artifact_folder)
    manifest = verify(folder, spec.stage)
    cache: Verified = {folder.resolve(): manifest}  # each artifact of the provenance is hashed once
    with tempfile.TemporaryDirectory() as scratch:
        card = spec.card(folder, manifest, cache, Path(scratch), **options)
        trained_on = {**(card.origin or {}), **card.trained_on,
                      f"{spec.stage.replace('-', '_')}_fingerprint": manifest["fingerprint"],
                      "lineage": lineage(folder, cache)}
        return add_files(name, kind, card.files, trained_on=trained_on, metrics=card.metrics,
                         licence=default_licence(name, spec, card.origin) if licence is None
                         else licence, description=description or card.description,
                         root=root, overwrite=overwrite)


def check(name: str, root: Path | str | None = None) -> Iterator[str]:
    """What ``awac zoo check`` proves, a line at a time: every file's sha256,
    then what the model's kind checks (an APM's golden output, that a policy
    loads); InputError at the first that fails."""
    entry = get_entry(name, root)
    files = fetch(name, root=root)
    yield f"{name}: {len(files)} files match their sha256"
    if entry.get("kind") in KIND_TABLE:
        proof = kind_of(entry["kind"]).check(name, files, root)
        if proof:
            yield proof


def plain_summary(values: Mapping[str, Any], limit: int = 4) -> str:
    plain = [f"{key}={value:.3g}" if isinstance(value, float) else
             f"{key}={value[:SHOWN_CHARS] if isinstance(value, str) else shown(value)}"
             for key, value in values.items() if isinstance(value, (int, float, str))]
    return ",".join(plain[:limit]) or "-"


def data_summary(trained_on: Mapping[str, Any]) -> str:
    keys = ("preset", "seed", "participants", "windows")
    if any(key in trained_on for key in keys):
        return plain_summary({key: trained_on[key] for key in keys if key in trained_on})
    return plain_summary(trained_on)


def metrics_summary(kind: str, metrics: Mapping[str, Any]) -> str:
    """The kind's headline metrics; an entry made by hand or by an older awac
    (or of no known kind) falls back to its plain values."""
    try:
        if kind in KIND_TABLE:
            return kind_of(kind).headline(metrics)
    except (KeyError, TypeError, ValueError):
        pass
    return plain_summary(metrics)


def describe(entry: Mapping[str, Any]) -> str:
    """An entry's model card in one line: name, kind, data, headline metrics."""
    kind = entry.get("kind", "?")
    trained_on, metrics = entry.get("trained_on"), entry.get("metrics")
    # A hand-edited entry may hold anything there: shown as no values, not an error.
    trained_on = trained_on if isinstance(trained_on, dict) else {}
    metrics = metrics if isinstance(metrics, dict) else {}
    return (f"{entry['name']}\t{kind}\tdata: {data_summary(trained_on)}\t"
            f"metrics: {metrics_summary(kind, metrics)}")


def resolve_name_or_path(name_or_path: str | os.PathLike, root: Path | str | None = None
                         ) -> tuple[str, str | Path]:
    """("zoo", name) or ("path", Path): a name is looked up in the zoo, a path
    is a path. A `Path` object is always a path; a string is a zoo name when
    the registry has it, and InputError when it also names something on disk
    (a folder in the working directory named like a zoo model), rather than
    silently preferring one."""
    if isinstance(name_or_path, os.PathLike):
        return "path", Path(name_or_path)
    text = str(name_or_path)
    on_disk = Path(text).exists()
    if not NAME_PATTERN.match(text):
        return "path", Path(text)
    try:
        known = text in model_names(root=root)
    except InputError:
        if on_disk:  # no readable zoo, but the path is there: it is meant
            return "path", Path(text)
        raise
    if known and on_disk:
        raise InputError(f"{text!r} is both a zoo model name and a path ({Path(text).resolve()}); "
                         f"write ./{text} (or pass a Path) to load the path, or leave that folder "
                         "to load the zoo model")
    return ("zoo", text) if known else ("path", Path(text))


def _artifact_root(folder: Path) -> Path | None:
    """ROOT of an artifact in the store's layout (docs/interfaces.md):
    ROOT/datasets/x, ROOT/checkpoints/<kind>/x, ROOT/reports/x."""
    if folder.parent.name in ("datasets", "reports"):
        return folder.parents[1]
    if folder.parent.parent.name == "checkpoints":
        return folder.parents[2]
    return None


Verified = dict[Path, dict[str, Any]]


def verified(folder: Path | str, cache: Verified | None = None) -> dict[str, Any]:
    """``artifacts.verify(folder)``, once per folder for the calls that share
    ``cache``: recording a zoo entry's provenance reaches the same artifacts
    from several sides (its inputs, their origin, the lineage), and a dataset
    can be gigabytes to hash."""
    from mocas_tools.artifacts import verify

    key = Path(folder).resolve()
    if cache is None:
        return verify(key)
    if key not in cache:
        cache[key] = verify(key)
    return cache[key]


def find_input(artifact_folder: Path | str, fingerprint: str,
               cache: Verified | None = None) -> dict[str, Any] | None:
    """The verified manifest of the artifact with ``fingerprint`` in the same
    artifact root as ``artifact_folder`` (or beside it), or None when there is
    none. One that is there but does not verify, or whose manifest names
    another fingerprint than its folder, is an error."""
    folder = Path(artifact_folder).resolve()
    artifact_root = _artifact_root(folder)
    patterns = ([f"datasets/*-{fingerprint}", f"checkpoints/*/*-{fingerprint}",
                 f"reports/*-{fingerprint}"] if artifact_root is not None else [])
    candidates = [path for pattern in patterns for path in sorted(artifact_root.glob(pattern))]
    candidates += sorted(folder.parent.glob(f"*-{fingerprint}"))
    for candidate in candidates:
        if candidate.is_dir() and (candidate / "manifest.json").is_file():
            manifest = verified(candidate, cache)
            if manifest.get("fingerprint") != fingerprint:
                raise InputError(f"{candidate}: its manifest's fingerprint "
                                 f"{manifest.get('fingerprint')} is not the {fingerprint} of its "
                                 "folder name")
            return manifest
    return None


def input_manifest(artifact_folder: Path | str, key: str, stage: str,
                   required: bool = True, cache: Verified | None = None) -> dict[str, Any] | None:
    """The verified manifest of the artifact that ``artifact_folder`` was made
    from under input ``key`` (a fingerprint in its manifest), looked up in the
    same artifact root (``ROOT/datasets``, ``ROOT/checkpoints/<kind>``,
    ``ROOT/reports``), so a zoo entry can record the data it came from. When
    it is not there: InputError, or None with ``required=False``; one that is
    there but does not verify, or is of another stage, is always an error."""
    folder = Path(artifact_folder).resolve()
    manifest = verified(folder, cache)
    fingerprint = manifest.get("inputs", {}).get(key)
    if not fingerprint:
        if not required:
            return None
        raise InputError(f"{folder}: its manifest records no input {key!r}")
    found = find_input(folder, fingerprint, cache)
    if found is not None:
        if found.get("stage") != stage:
            raise InputError(f"{found['path']}: the {key} input of {folder} (fingerprint "
                             f"{fingerprint}) is a '{found.get('stage')}' artifact, expected "
                             f"'{stage}'")
        return found
    if not required:
        return None
    raise InputError(f"{folder}: its {key} artifact (fingerprint {fingerprint}, stage {stage}) "
                     "is not in the same artifact root; the zoo entry needs its provenance")


def lineage(artifact_folder: Path | str, cache: Verified | None = None) -> dict[str, Any]:
    """What an artifact was made from, as far back as its inputs can be
    found: ``{"stage", "fingerprint", "inputs": {key: <the same for that
    artifact> | {"fingerprint": fp, "artifact": None}}}``. An input with no
    artifact in the root (a user's recordings folder by content, a
    hand-written hpm.json by its sha256, an artifact kept elsewhere) is
    recorded by its fingerprint alone."""
    def node(manifest: dict[str, Any]) -> dict[str, Any]:
        inputs = {}
        for key, fingerprint in sorted(manifest.get("inputs", {}).items()):
            found = find_input(manifest["path"], fingerprint, cache)
            inputs[key] = node(found) if found else {"fingerprint": fingerprint, "artifact": None}
        return {"stage": manifest.get("stage"), "fingerprint": manifest.get("fingerprint"),
                "inputs": inputs}

    return node(verified(artifact_folder, cache))


def data_origin(dataset: Mapping[str, Any], cache: Verified | None = None) -> dict[str, Any]:
    """The ``trained_on`` fields that say what a prepare artifact (its verified
    manifest) was made from: an ``awac simulate`` cohort (preset, seed,
    participants, when its artifact is in the same root), a user's recordings
    folder by its content fingerprint, or windowed CSV files by theirs."""
    from mocas_tools.artifacts import RECORDINGS_ARTIFACT_INPUT, RECORDINGS_CONTENT_INPUT

    inputs = dataset.get("inputs", {})
    partitions = {name.split("/")[1] for name in dataset.get("files", {})
                  if name.startswith("windows/participant=") and name.count("/") >= 2}
    origin: dict[str, Any] = {"participants": len(partitions) or None,
                              "windows": dataset.get("info", {}).get("windows_kept"),
                              "dataset_fingerprint": dataset["fingerprint"]}
    if RECORDINGS_ARTIFACT_INPUT in inputs:
        fingerprint = inputs[RECORDINGS_ARTIFACT_INPUT]
        cohort = find_input(dataset["path"], fingerprint, cache)
        if cohort is not None and cohort.get("stage") != "simulate":
            raise InputError(f"{cohort['path']}: the recordings of {dataset['path']} are a "
                             f"'{cohort.get('stage')}' artifact, expected 'simulate'")
        origin.update({"recordings_fingerprint": fingerprint,
                       "data": "synthetic cohort (awac simulate)" if cohort else
                               f"an awac simulate cohort (fingerprint {fingerprint}) kept outside "
                               "this artifact root"})
        if cohort is not None:
            origin.update({"preset": cohort["params"].get("preset"),
                           "seed": cohort["params"].get("seed"),
                           "participants": cohort.get("info", {}).get("participants",
                                                                      origin["participants"])})
    elif RECORDINGS_CONTENT_INPUT in inputs:
        origin.update({"recordings_fingerprint": inputs[RECORDINGS_CONTENT_INPUT],
                       "data": "own recordings (a recordings folder, identified by the content "
                               "of its trials.csv and every recording)"})
    elif "csv" in inputs:
        origin.update({"recordings_fingerprint": inputs["csv"],
                       "data": "windowed CSV files (identified by their content)"})
    else:
        origin["data"] = f"inputs {sorted(inputs)} of the prepare artifact"
    return origin


def is_synthetic(origin: Mapping[str, Any]) -> bool:
    return str(origin.get("data", "")).startswith("synthetic cohort")
