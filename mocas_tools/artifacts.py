"""The artifact store: every stage output is a fingerprinted, verified folder.

A stage output lives in ``<parent>/<name>-<fingerprint>/`` with a
``manifest.json`` that records the stage, its version, its parameters, the
fingerprints of the artifacts it was made from, and the sha256 and size of every
file it holds. The fingerprint is a hash of (stage, stage_version, params,
inputs) only, so the same inputs always map to the same folder and a stage whose
folder exists and verifies is skipped.

Writing goes to a staging folder of its own, ``<folder>.<run>.incomplete``, and
is renamed into place only once the manifest is written, so an interrupted
stage never leaves a folder that looks finished, and a failed ``--force``
re-run leaves the previous good artifact as it was. A lock per artifact
(``fcntl.flock`` on ``<parent>/.<folder>.lock``, there while it is held) makes
a second run of the same stage wait for the first and then reuse what it
published; the kernel drops the lock of a process that dies, so neither a
stale lock nor a dead run's staging folder blocks a later run (the next writer
removes the latter).

`verify` trusts only what the manifest lists: every listed file must match its
size and sha256, a file that is present but not listed is refused, and the
manifest itself carries the sha256 of its canonical form (``manifest_sha256``),
so an edited manifest is refused too. That digest detects edits and
corruption; it is not a signature (whoever can rewrite the folder can rewrite
the digest). `verify_file` checks one file of an artifact (before loading
weights by path), and `recordings_input` identifies a user's input folder by
the content of the files it names.
"""

from __future__ import annotations

import errno
import glob
import hashlib
import json
import os
import platform
import secrets
import shutil
import socket
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

from mocas_tools.errors import ArtifactError, InputError
from mocas_tools.limits import read_json, shown
from mocas_tools.progress import status

MANIFEST = "manifest.json"
INCOMPLETE_SUFFIX = ".incomplete"
LOCK_SUFFIX = ".lock"
DIGEST_KEY = "manifest_sha256"
# Beside an artifact folder, in its parent, for a stage that measures its own
# run (seconds, the paths it read): that run's record. It differs from run to
# run, so it is not part of the artifact, whose files are the same bytes on
# every run.
RUN_RECORDS = ".runs"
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


def manifest_digest(manifest: Mapping[str, Any]) -> str:
    """sha256 of the manifest's canonical JSON, less the digest itself (and the
    ``path`` that `verify` adds)."""
    body = {key: value for key, value in manifest.items() if key not in (DIGEST_KEY, "path")}
    return hashlib.sha256(canonical_json(body).encode()).hexdigest()


def _present_files(folder: Path) -> Iterator[str]:
    """Every entry under ``folder`` that is not a plain folder (files, links,
    anything else), as posix paths relative to it; links are not followed."""
    for directory, folders, files in os.walk(folder):
        base = Path(directory)
        for name in files + [f for f in folders if (base / f).is_symlink()]:
            yield (base / name).relative_to(folder).as_posix()


def read_manifest(path: Path | str, stage: str | None = None) -> dict[str, Any]:
    """An artifact's manifest, checked against its own digest (and ``stage``),
    without hashing the files: what `verify` and `verify_file` start from."""
    folder = Path(path)
    if not folder.is_dir():
        raise ArtifactError(f"{folder}: no such artifact folder")
    manifest_path = folder / MANIFEST
    if not manifest_path.is_file():
        raise ArtifactError(f"{folder}: not an artifact (no {MANIFEST}; an interrupted stage?)")
    manifest = read_json(manifest_path, "its manifest", ArtifactError)
    if not isinstance(manifest, dict) or not isinstance(manifest.get("files"), dict):
        raise ArtifactError(f"{manifest_path}: not an artifact manifest (no 'files' table)")
    recorded = manifest.get(DIGEST_KEY)
    if recorded is None:
        raise ArtifactError(f"{manifest_path}: has no {DIGEST_KEY} (written by hand, or by an "
                            "older awac); re-run the stage with --force")
    try:
        actual = manifest_digest(manifest)
    except (TypeError, ValueError) as err:
        raise ArtifactError(f"{manifest_path}: not canonical JSON ({err})") from err
    if actual != recorded:
        raise ArtifactError(f"{manifest_path}: edited after the stage wrote it (its content does "
                            f"not match its {DIGEST_KEY}); re-run the stage with --force")
    if stage is not None and manifest.get("stage") != stage:
        raise ArtifactError(
            f"{folder}: is a '{manifest.get('stage')}' artifact, expected '{stage}'")
    manifest["path"] = str(folder)
    return manifest


def confined_path(folder: Path, relative: Any, where: str) -> Path:
    """``folder / relative`` for a path a manifest or registry lists, refused unless it
    stays inside ``folder``: relative, no ``..``, and no link that resolves outside."""
    if not isinstance(relative, str) or not relative:
        raise InputError(f"{where}: listed path {shown(relative)} is not a file name")
    parts = PurePosixPath(relative.replace("\\", "/")).parts
    if relative.startswith(("/", "\\")) or PureWindowsPath(relative).drive or ".." in parts:
        raise InputError(f"{where}: listed path {shown(relative)} leaves its folder "
                         "(absolute, or through '..')")
    path = folder / relative
    inside = folder.resolve()
    if not path.resolve().is_relative_to(inside):
        raise InputError(f"{where}: listed path {shown(relative)} resolves outside {folder} "
                         "(a link out of the folder)")
    return path


def _check_listed_file(folder: Path, relative: str, entry: Any) -> None:
    try:
        file_path = confined_path(folder, relative, str(folder))
    except InputError as err:
        raise ArtifactError(str(err)) from None
    if not file_path.is_file():
        raise ArtifactError(f"{folder}: file {relative} listed in the manifest is missing")
    try:
        size, sha256 = int(entry["size"]), str(entry["sha256"])
    except (KeyError, TypeError, ValueError) as err:
        raise ArtifactError(f"{folder}: the manifest's entry for {relative} is malformed") from err
    if file_path.stat().st_size != size or sha256_file(file_path) != sha256:
        raise ArtifactError(
            f"{folder}: file {relative} does not match its sha256 in the manifest "
            "(modified or corrupt); re-run the stage with --force")


def verify(path: Path | str, stage: str | None = None) -> dict[str, Any]:
    """Load an artifact's manifest after checking it and every file it lists.

    Raises ArtifactError, naming the folder and the first problem, when the
    folder is missing, has no manifest, the manifest was edited, it is of
    another stage, a listed file is missing or differs from its recorded size
    or sha256, or a file is present that the manifest does not list.
    """
    folder = Path(path)
    manifest = read_manifest(folder, stage)
    files = manifest["files"]
    for relative in _present_files(folder):
        if relative != MANIFEST and relative not in files:
            raise ArtifactError(
                f"{folder}: file {relative} is not listed in the manifest (added after the stage "
                "ran?); remove it, or re-run the stage with --force")
    for relative, entry in files.items():
        _check_listed_file(folder, relative, entry)
    return manifest


def listed_path(manifest: Mapping[str, Any], relative: str) -> Path:
    """The path of a file that a verified manifest lists; ArtifactError naming
    the file when the artifact does not hold it."""
    if relative not in manifest.get("files", {}):
        raise ArtifactError(f"{manifest['path']}: the {manifest.get('stage')} artifact holds no "
                            f"{relative}")
    return Path(manifest["path"]) / relative


def require_made_from(manifest: Mapping[str, Any], key: str, source: Mapping[str, Any]) -> None:
    """Lineage: ArtifactError, naming both fingerprints, unless the artifact of
    verified ``manifest`` was made from the artifact of verified ``source``
    (its input ``key`` records that fingerprint)."""
    recorded = manifest.get("inputs", {}).get(key)
    if recorded != source.get("fingerprint"):
        raise ArtifactError(
            f"{manifest['path']}: this {manifest.get('stage')} artifact was made from {key} "
            f"{recorded}, not from {source['path']} (fingerprint {source.get('fingerprint')}); "
            "the inputs do not belong together")


def find_artifact(path: Path | str) -> Path | None:
    """The artifact folder that holds ``path`` (the nearest folder at or above
    it with an artifact manifest), or None."""
    candidate = Path(path).resolve()
    for folder in [candidate, *candidate.parents]:
        manifest_path = folder / MANIFEST
        if not manifest_path.is_file():
            continue
        try:
            manifest = json.loads(manifest_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError):
            manifest = None
        # A manifest.json that is not an artifact's (a web app's, say) is not a claim.
        if isinstance(manifest, dict) and "files" in manifest and "stage" in manifest:
            return folder
    return None


def verify_file(path: Path | str, required: bool = True) -> dict[str, Any] | None:
    """Check one file against the manifest of the artifact that holds it, before
    it is loaded: the manifest's digest, that it lists the file, and the file's
    size and sha256. Returns that verified manifest. A file in no artifact is an
    InputError unless ``required`` is False (then None: the caller loads it
    unchecked, as asked)."""
    # The artifact that holds the file where it is (its folders resolved, not
    # the file itself: a listed file replaced by a link to another one fails
    # its sha256 rather than being a file in no artifact, which verify=False
    # would load unchecked); for a link from outside, the one holding its target.
    file_path = Path(path).parent.resolve() / Path(path).name
    folder = find_artifact(file_path.parent)
    if folder is None and file_path.is_symlink():
        file_path = file_path.resolve()
        folder = find_artifact(file_path.parent)
    if folder is None:
        if not required:
            return None
        raise InputError(f"{path}: not inside an awac artifact (no {MANIFEST} above it), so "
                         "its sha256 cannot be checked; the awac commands take only artifacts (from "
                         "Python, verify=False loads it unchecked)")
    manifest = read_manifest(folder)
    relative = file_path.relative_to(folder).as_posix()
    if relative not in manifest["files"]:
        raise ArtifactError(f"{folder}: file {relative} is not listed in the manifest "
                            "(added after the stage ran?); refusing to load it")
    _check_listed_file(folder, relative, manifest["files"][relative])
    return manifest


def content_fingerprint(folder: Path | str, members: Iterable[str]) -> str:
    """A hash of the bytes of ``members`` (paths relative to ``folder``; a
    folder stands for every file under it, a missing path for itself), so any
    change to their content gives a new fingerprint, whatever the files'
    sizes and times. Nothing is cached: hashing is cheap next to reading the
    same files in prepare (bench/fingerprint.py; docs/interfaces.md has the
    figures), and a cache keyed by file times would be one more thing to trust."""
    folder = Path(folder)
    digest = hashlib.sha256()
    for member in sorted(set(members)):
        path = folder / member
        files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
        for file_path in files:
            name = file_path.relative_to(folder).as_posix() if file_path.is_relative_to(folder) \
                else file_path.as_posix()
            content = sha256_file(file_path) if file_path.is_file() else "missing"
            digest.update(canonical_json([name, content]).encode())
    return digest.hexdigest()[:FINGERPRINT_CHARS]


RECORDINGS_ARTIFACT_INPUT = "recordings"          # a verifying simulate artifact
RECORDINGS_CONTENT_INPUT = "recordings_content"   # a user's folder, by content


def recordings_input(folder: Path | str, recordings: Iterable[str],
                     table: str = "trials.csv", stage: str = "simulate") -> dict[str, str]:
    """The input entry that identifies a recordings folder:
    ``{"recordings": <fingerprint>}`` for an ``awac simulate`` artifact that
    verifies, else ``{"recordings_content": <content fingerprint>}`` of its
    trials table and the recordings given (paths relative to the folder, or
    absolute for an allowed root outside it; a trials.csv cell may name
    several joined by ';'; prepare gives every file each recording is read
    from, so all files of a split bag count). A manifest.json that does not verify as a simulate
    artifact (written by hand, or a cohort whose trials.csv was edited) is
    ignored, so it cannot hide an edit."""
    folder = Path(folder)
    if (folder / MANIFEST).is_file():
        try:
            return {RECORDINGS_ARTIFACT_INPUT: str(verify(folder, stage)["fingerprint"])}
        except ArtifactError as err:
            status(f"[yellow]{folder}: not used as a {stage} artifact ({err}); identifying the "
                   "folder by its content[/yellow]")
    paths = [part.strip() for cell in recordings for part in str(cell).split(";") if part.strip()]
    return {RECORDINGS_CONTENT_INPUT: content_fingerprint(folder, [table, *paths])}


def make_folder(folder: Path) -> None:
    """``folder`` and its parents; ArtifactError naming the first one that
    exists as a file (``--root`` given a file) or cannot be created."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as err:
        blocking = next((p for p in [folder, *folder.parents] if p.exists() and not p.is_dir()),
                        folder)
        raise ArtifactError(f"{blocking}: exists and is not a folder (artifacts are written "
                            f"under {folder})") from err
    except OSError as err:
        raise ArtifactError(f"{folder}: cannot create the artifact folder ({err.strerror})") from err


@contextmanager
def exclusive_lock(lock_file: Path, waiting: str | None = None) -> Iterator[None]:
    """Hold an exclusive lock on ``lock_file`` (a file, created for the time
    the lock is held, or an existing folder), showing ``waiting`` while
    another process holds it. flock rather than a lock file's existence: the
    kernel releases it when its holder dies, even by kill -9, so a stale lock
    never blocks a later run (a lock file such a run leaves is taken over)."""
    import fcntl

    lock_file = Path(lock_file)
    is_folder = lock_file.is_dir()
    while True:
        if is_folder:
            descriptor = os.open(lock_file, os.O_RDONLY)
        else:
            make_folder(lock_file.parent)
            descriptor = os.open(lock_file, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if waiting:
                status(waiting)
                waiting = None
            fcntl.flock(descriptor, fcntl.LOCK_EX)
        if is_folder or _same_file(descriptor, lock_file):
            break
        # The holder removed the file as it let go: lock the one there now.
        os.close(descriptor)
    try:
        yield
    finally:
        if not is_folder:
            lock_file.unlink(missing_ok=True)  # still holding it, so no one else has it
        os.close(descriptor)  # releases the lock


def _same_file(descriptor: int, path: Path) -> bool:
    try:
        on_disk = os.stat(path)
    except FileNotFoundError:
        return False
    held = os.fstat(descriptor)
    return (held.st_dev, held.st_ino) == (on_disk.st_dev, on_disk.st_ino)


def _manifest_digest_on_disk(folder: Path) -> str | None:
    """The recorded digest of what is published at ``folder`` now (None when
    nothing readable is): tells a waiting run whether another one published."""
    try:
        return json.loads((folder / MANIFEST).read_text()).get(DIGEST_KEY)
    except (OSError, ValueError, AttributeError):
        return None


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
        """True when the folder holds this exact artifact and every file verifies
        (the files are hashed only when the manifest is this artifact's)."""
        try:
            if read_manifest(self.path, self.stage).get("fingerprint") != self.fingerprint:
                return False
            verify(self.path, self.stage)
        except ArtifactError:
            return False
        return True

    @contextmanager
    def lock(self) -> Iterator[None]:
        """Hold this artifact's lock, waiting while another process holds it."""
        with exclusive_lock(self.path.parent / f".{self.path.name}{LOCK_SUFFIX}",
                            f"[dim]{self.stage}: another run is writing {self.path}; waiting "
                            "for it[/dim]"):
            yield

    @contextmanager
    def write(self) -> Iterator[ArtifactWriter]:
        """Write into a staging folder of this run; rename into place only on
        success, holding the artifact's lock throughout.

        On any exception the partial folder is removed and an existing artifact
        at ``path`` is left untouched.
        """
        with self.lock(), self._staged() as writer:
            yield writer

    def _remove_stale_staging(self) -> None:
        """Staging folders of this artifact left by runs that died (only the
        lock holder stages, so under the lock every other one is stale)."""
        pattern = glob.escape(self.path.name) + ".*" + INCOMPLETE_SUFFIX
        legacy = self.path.with_name(self.path.name + INCOMPLETE_SUFFIX)
        for stale in [*self.path.parent.glob(pattern), legacy]:
            if stale.is_dir() and not stale.is_symlink():
                shutil.rmtree(stale, ignore_errors=True)

    @contextmanager
    def _staged(self) -> Iterator[ArtifactWriter]:
        """The staging and publication of `write`; the caller holds the lock."""
        make_folder(self.path.parent)
        self._remove_stale_staging()
        run = f"{os.getpid()}-{secrets.token_hex(4)}"
        staging = self.path.with_name(f"{self.path.name}.{run}{INCOMPLETE_SUFFIX}")
        staging.mkdir()
        writer = ArtifactWriter(staging)
        try:
            yield writer
            self._write_manifest(staging, writer.info)
        except BaseException as err:
            shutil.rmtree(staging, ignore_errors=True)
            reason = _write_failure(err)
            if reason is not None:
                raise InputError(f"could not write {self.path}: {reason}") from err
            raise
        if self.path.exists():
            # No rename swaps two folders, so the old one steps aside first;
            # a kill between the two renames leaves only .incomplete folders.
            retired = self.path.with_name(f"{self.path.name}.{run}.replaced{INCOMPLETE_SUFFIX}")
            os.replace(self.path, retired)
            os.replace(staging, self.path)
            shutil.rmtree(retired, ignore_errors=True)
        else:
            os.replace(staging, self.path)
        if writer.run_info:
            self._write_run_record(writer.run_info)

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
        }
        manifest[DIGEST_KEY] = manifest_digest(manifest)
        (folder / MANIFEST).write_text(json.dumps(manifest, indent=2, allow_nan=False) + "\n")

    def _write_run_record(self, run_info: dict[str, Any]) -> None:
        """The run's record (`run_record`), after the artifact is in place; a
        record that cannot be written loses nothing of the artifact."""
        record = {"stage": self.stage, "fingerprint": self.fingerprint,
                  "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                  "host": {"platform": platform.platform(), "hostname": socket.gethostname()},
                  "info": run_info}
        path = run_record_path(self.path)
        try:
            path.parent.mkdir(exist_ok=True)
            staging = path.with_name(f"{path.name}.{os.getpid()}{INCOMPLETE_SUFFIX}")
            staging.write_text(json.dumps(record, indent=2, allow_nan=False) + "\n")
            os.replace(staging, path)
        except (OSError, ValueError) as err:
            status(f"[yellow]{self.stage}: {path}: run record not written ({err})[/yellow]")


@dataclass
class ArtifactWriter:
    """Handed to the code that fills an artifact: a folder, a dict of
    stage-specific facts (shapes, counts, dropped windows) for the manifest,
    and one of what only this run found (seconds, paths) for its run record."""

    folder: Path
    info: dict[str, Any] = field(default_factory=dict)
    # What this run found that another would not (seconds, the paths it
    # read): its run record, not the artifact.
    run_info: dict[str, Any] = field(default_factory=dict)


def run_record_path(artifact_path: Path | str) -> Path:
    """Where the record of the run that built an artifact is kept."""
    path = Path(artifact_path)
    return path.parent / RUN_RECORDS / f"{path.name}.json"


def run_record(artifact_path: Path | str) -> dict[str, Any]:
    """The record of the run that built an artifact: ``created``, ``host``
    and its ``info`` (seconds, the paths it read); empty when there is none (an artifact
    copied without it, or made before records were kept). A record is what a
    run says of itself, shown in summaries, never trusted as an input."""
    try:
        record = json.loads(run_record_path(artifact_path).read_text())
    except (OSError, ValueError):
        return {}
    return record if isinstance(record, dict) else {}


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


# A full disk, a quota or a file size limit, as the OS, pyarrow or torch's writer report it.
_WRITE_ERRNOS = {errno.EFBIG: "file too large", errno.ENOSPC: "no space left",
                 errno.EDQUOT: "disk quota exceeded"}
_WRITE_TEXTS = {"file too large": "file too large", "no space left": "no space left",
                "quota exceeded": "disk quota exceeded", "file write failed": "file write failed"}


def _write_failure(err: BaseException) -> str | None:
    """Why writing an artifact failed, when the cause is the disk rather than a bug."""
    if isinstance(err, OSError) and err.errno in _WRITE_ERRNOS:
        return _WRITE_ERRNOS[err.errno]
    if isinstance(err, OSError | RuntimeError):
        text = str(err).lower()
        return next((reason for key, reason in _WRITE_TEXTS.items() if key in text), None)
    return None


def build(artifact: Artifact, fill: Callable[[ArtifactWriter], None], force: bool = False) -> Path:
    """Skip when the artifact is present and verifies; otherwise (or with
    ``force``) run ``fill`` into a staging folder and publish it.

    Runs of the same artifact take turns (its lock): one that waited reuses
    what the other published, also under ``force`` (that artifact was made
    after this run was asked for), so two runs never write it at once."""
    if not force and artifact.is_complete():
        status(f"[dim]{artifact.stage}: up to date, reusing {artifact.path}[/dim]")
        return artifact.path
    published_before = _manifest_digest_on_disk(artifact.path)
    with artifact.lock():
        # Only another run's publication can have made it complete since the
        # check above (without --force) or since this run was asked for (with it).
        if _manifest_digest_on_disk(artifact.path) != published_before \
                and artifact.is_complete():
            status(f"[dim]{artifact.stage}: made by another run meanwhile, reusing "
                   f"{artifact.path}[/dim]")
            return artifact.path
        if artifact.path.exists() and not force:
            try:
                verify(artifact.path, artifact.stage)
                reason = "holds this stage's output for other parameters or inputs; replacing it"
            except ArtifactError as err:
                reason = f"does not verify ({err}); rebuilding"
            status(f"[yellow]{artifact.stage}: {artifact.path} {reason}[/yellow]")
        with artifact._staged() as writer:
            fill(writer)
    return artifact.path
