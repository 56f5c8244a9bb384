"""The artifact store: every stage output is a fingerprinted, verified folder.

A stage output lives in ``<parent>/<name>-<fingerprint>/`` with a
``manifest.json`` that records the stage, its version, its parameters, the
fingerprints of the artifacts it was made from, and the sha256 and size of every
file it holds. The fingerprint is a hash of (stage, stage_version, params,
inputs) only, so the same inputs always map to the same folder and a stage whose
folder exists and verifies is skipped.

Writing goes to ``<folder>.incomplete`` and is renamed into place only once the
manifest is written, so an interrupted stage never leaves a folder that looks
finished, and a failed ``--force`` re-run leaves the previous good artifact as
it was.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import socket
import sys
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

from mocas_tools.errors import ArtifactError
from mocas_tools.progress import status

MANIFEST = "manifest.json"
INCOMPLETE_SUFFIX = ".incomplete"
FINGERPRINT_CHARS = 12

# Libraries whose versions are recorded in every manifest (those installed).
RECORDED_LIBRARIES = (
    "numpy", "pandas", "pyarrow", "scipy", "scikit-learn", "torch", "lightning",
    "torchmetrics", "stable-baselines3", "gymnasium", "mcap", "mcap-ros2-support",
    "neurokit2", "pingouin", "matplotlib",
)


def canonical_json(value: Any) -> str:
    """JSON with sorted keys and no whitespace: the text that gets hashed."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def fingerprint(stage: str, stage_version: int, params: Mapping[str, Any],
                inputs: Mapping[str, str]) -> str:
    """Hash of what determines a stage's output (never of the output itself)."""
    try:
        text = canonical_json({"stage": stage, "stage_version": stage_version,
                               "params": dict(params), "inputs": dict(inputs)})
    except (TypeError, ValueError) as err:
        raise TypeError(f"stage params must be plain finite JSON values: {err}") from err
    return hashlib.sha256(text.encode()).hexdigest()[:FINGERPRINT_CHARS]


def sha256_file(path: Path, chunk_bytes: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while chunk := handle.read(chunk_bytes):
            digest.update(chunk)
    return digest.hexdigest()


def _library_versions() -> dict[str, str]:
    versions = {}
    for name in RECORDED_LIBRARIES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return versions


def package_version() -> str:
    try:
        return metadata.version("awac")
    except metadata.PackageNotFoundError:
        return "0+unknown"


def _file_table(folder: Path) -> dict[str, dict[str, Any]]:
    table = {}
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        relative = path.relative_to(folder).as_posix()
        if relative == MANIFEST:
            continue
        table[relative] = {"sha256": sha256_file(path), "size": path.stat().st_size}
    return table


def verify(path: Path | str, stage: str | None = None) -> dict[str, Any]:
    """Load an artifact's manifest after checking every file it lists.

    Raises ArtifactError, naming the folder and the first problem, when the
    folder is missing, has no manifest, is of another stage, or a file is
    missing or differs from its recorded size or sha256.
    """
    folder = Path(path)
    if not folder.is_dir():
        raise ArtifactError(f"{folder}: no such artifact folder")
    manifest_path = folder / MANIFEST
    if not manifest_path.is_file():
        raise ArtifactError(f"{folder}: not an artifact (no {MANIFEST}; an interrupted stage?)")
    try:
        manifest = json.loads(manifest_path.read_text())
    except json.JSONDecodeError as err:
        raise ArtifactError(f"{manifest_path}: unreadable manifest ({err})") from err
    if stage is not None and manifest.get("stage") != stage:
        raise ArtifactError(
            f"{folder}: is a '{manifest.get('stage')}' artifact, expected '{stage}'")
    for relative, entry in manifest.get("files", {}).items():
        file_path = folder / relative
        if not file_path.is_file():
            raise ArtifactError(f"{folder}: file {relative} listed in the manifest is missing")
        if file_path.stat().st_size != entry["size"] or sha256_file(file_path) != entry["sha256"]:
            raise ArtifactError(
                f"{folder}: file {relative} does not match its sha256 in the manifest "
                "(modified or corrupt); re-run the stage with --force")
    manifest["path"] = str(folder)
    return manifest


@dataclass
class Artifact:
    """A planned stage output: where it goes and what identifies it."""

    path: Path
    stage: str
    stage_version: int
    params: dict[str, Any]
    inputs: dict[str, str] = field(default_factory=dict)

    @property
    def fingerprint(self) -> str:
        return fingerprint(self.stage, self.stage_version, self.params, self.inputs)

    def is_complete(self) -> bool:
        """True when the folder holds this exact artifact and every file verifies."""
        try:
            manifest = verify(self.path, self.stage)
        except ArtifactError:
            return False
        return manifest.get("fingerprint") == self.fingerprint

    @contextmanager
    def write(self) -> Iterator[ArtifactWriter]:
        """Write into ``<path>.incomplete``; rename into place only on success.

        On any exception the partial folder is removed and an existing artifact
        at ``path`` is left untouched.
        """
        staging = self.path.with_name(self.path.name + INCOMPLETE_SUFFIX)
        if staging.exists():
            shutil.rmtree(staging)
        staging.mkdir(parents=True)
        writer = ArtifactWriter(staging)
        try:
            yield writer
            self._write_manifest(staging, writer.info)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        if self.path.exists():
            retired = self.path.with_name(f"{self.path.name}.old-{os.getpid()}")
            os.replace(self.path, retired)
            os.replace(staging, self.path)
            shutil.rmtree(retired, ignore_errors=True)
        else:
            os.replace(staging, self.path)

    def _write_manifest(self, folder: Path, info: dict[str, Any]) -> None:
        manifest = {
            "stage": self.stage,
            "stage_version": self.stage_version,
            "fingerprint": self.fingerprint,
            "params": self.params,
            "inputs": self.inputs,
            "info": info,
            "files": _file_table(folder),
            "package_version": package_version(),
            "libraries": _library_versions(),
            "python": sys.version.split()[0],
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "host": {"platform": platform.platform(), "hostname": socket.gethostname()},
        }
        (folder / MANIFEST).write_text(json.dumps(manifest, indent=2, allow_nan=False) + "\n")


@dataclass
class ArtifactWriter:
    """Handed to the code that fills an artifact: a folder, and a dict of
    stage-specific facts (shapes, counts, dropped windows) for the manifest."""

    folder: Path
    info: dict[str, Any] = field(default_factory=dict)


def plan(parent: Path | str, name: str, stage: str, stage_version: int,
         params: Mapping[str, Any], inputs: Mapping[str, str] | None = None) -> Artifact:
    """An artifact in ``parent/<name>-<fingerprint>``."""
    draft = Artifact(Path(parent), stage, stage_version, dict(params), dict(inputs or {}))
    draft.path = Path(parent) / f"{name}-{draft.fingerprint}"
    return draft


def refuse_foreign_folder(path: Path | str, stage: str) -> None:
    """Writing an artifact at a user-chosen path (``--out``) replaces what is
    there: allow that only for an earlier artifact of the same stage, never for
    a user's folder that happens to have that name."""
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise ArtifactError(f"--out {folder}: exists and is not a folder")
    if not folder.is_dir() or not any(folder.iterdir()):
        return
    try:
        found = json.loads((folder / MANIFEST).read_text()).get("stage")
    except (OSError, ValueError, AttributeError):
        found = None
    if found != stage:
        what = "a non-empty folder that is not" if found is None else f"a '{found}' artifact, not"
        raise ArtifactError(f"--out {folder}: {what} a {stage} artifact; refusing to replace it "
                            "(choose another folder)")


def build(artifact: Artifact, fill: Callable[[ArtifactWriter], None], force: bool = False) -> Path:
    """Skip when the artifact is present and verifies; otherwise (or with
    ``force``) run ``fill`` into a staging folder and publish it."""
    if not force and artifact.is_complete():
        status(f"[dim]{artifact.stage}: up to date, reusing {artifact.path}[/dim]")
        return artifact.path
    if artifact.path.exists() and not force:
        try:
            verify(artifact.path, artifact.stage)
            reason = "holds this stage's output for other parameters or inputs; replacing it"
        except ArtifactError:
            reason = "does not verify; rebuilding"
        status(f"[yellow]{artifact.stage}: {artifact.path} {reason}[/yellow]")
    with artifact.write() as writer:
        fill(writer)
    return artifact.path
