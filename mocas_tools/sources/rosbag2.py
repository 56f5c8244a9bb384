"""Which files make a rosbag2 bag, and what its metadata.yaml says.

What ``ros2 bag record`` leaves is a folder ``<bag>/`` holding
``metadata.yaml`` and the storage files it lists in ``relative_file_paths``
(``<bag>_0.mcap``, ``<bag>_1.mcap``, ... when split; ``.db3`` for sqlite3;
``<name>.zstd`` when the bag is compressed per file). `find_bag` turns what a
trials.csv names into the bag's files, in order:

- a bag folder: every file its metadata.yaml lists, in its order;
- one file of a bag folder (listed by its metadata.yaml): the whole bag,
  and a note saying so: a split bag is never read in part;
- a folder without metadata.yaml (a recording interrupted before rosbag2
  wrote it): its one storage file, or its files ``<prefix>_<N>.<ext>`` of
  one prefix and one storage in split order (N), with a note; anything
  else there is refused as ambiguous;
- a file ``<bag>_<N>.<ext>`` in a folder named ``<bag>`` without
  metadata.yaml: the whole split sequence, with a note (rosbag2 names its
  files after their folder, so this finds the bag the file belongs to);
- any other .mcap / .db3 (optionally .zstd) file: itself.

metadata.yaml is read as rosbag2 writes it, versions 1 to 9 (the fields
rosbag2_storage's yaml.hpp decodes per version): ``version``,
``storage_identifier``, ``relative_file_paths``, ``duration``,
``starting_time``, ``message_count``, ``topics_with_message_count``;
``compression_format``/``compression_mode`` from 3; ``ros_distro``
(which standard definitions a bag without them decodes by); what later
versions add besides (``files``, ``custom_data``) reading does not need. A
listed path is taken by its file name inside the bag folder (versions 1-3
wrote ``<bag>/<file>``), so a listed file can never lie outside the folder.

rosbags reads the same folders, but its DirectoryReader opens every storage
file (and decompresses a file-compressed bag into a temporary folder) to
give the metadata; here the metadata alone is read, and the storage files
only by the fast readers of this package.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import Any

from mocas_tools.errors import InputError
from mocas_tools.limits import MAX_BAG_FILES, SHOWN_CHARS, shown

METADATA = "metadata.yaml"
STORAGES = {".mcap": "mcap", ".db3": "sqlite3"}
FILE_COMPRESSION_SUFFIX = ".zstd"
_SPLIT_NAME = re.compile(r"(?P<prefix>.+)_(?P<index>\d+)")


def storage_of(path: Path) -> tuple[str, bool] | None:
    """(storage, file-compressed) of a storage file's name, or None."""
    name = path.name
    compressed = name.endswith(FILE_COMPRESSION_SUFFIX)
    if compressed:
        name = name[:-len(FILE_COMPRESSION_SUFFIX)]
    storage = STORAGES.get(PurePath(name).suffix)
    return (storage, compressed) if storage else None


def _stem(path: Path) -> str:
    """The file's name less its storage and compression suffixes."""
    name = path.name
    if name.endswith(FILE_COMPRESSION_SUFFIX):
        name = name[:-len(FILE_COMPRESSION_SUFFIX)]
    return PurePath(name).stem


@dataclass
class TopicMetadata:
    name: str
    type_name: str
    serialization_format: str
    message_count: int


@dataclass
class BagMetadata:
    path: Path                            # the metadata.yaml
    version: int
    storage: str
    files: list[Path]                     # relative_file_paths, in the bag folder
    start_ns: int
    duration_ns: int
    message_count: int
    topics: list[TopicMetadata]
    compression_format: str | None = None
    compression_mode: str | None = None   # None, "file" or "message"
    ros_distro: str | None = None         # version 6 on (rosbags writes "rosbags")


@dataclass
class BagLayout:
    named: Path                           # what trials.csv named
    folder: Path | None                   # the bag folder, when it is one
    storage: str                          # "mcap" or "sqlite3"
    files: list[Path]                     # in reading order
    compression_mode: str | None          # None, "file" or "message"
    metadata: BagMetadata | None = None
    missing: list[Path] = field(default_factory=list)   # listed but absent
    notes: list[str] = field(default_factory=list)

    @property
    def format(self) -> str:
        return "rosbag2" if self.folder is not None else self.storage.replace("sqlite3", "db3")


def _get(document: dict, key: str, where: Path, kind: type | tuple = object) -> Any:
    if key not in document:
        raise InputError(f"{where}: rosbag2 metadata without '{key}'")
    value = document[key]
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        raise InputError(f"{where}: rosbag2 metadata '{key}' is {shown(value)}")
    return value


def _text(document: dict, key: str, where: Path) -> str:
    """An optional text field ("" when absent or null); anything else is refused, never
    turned into text (str() of a nested value can expand an alias bomb)."""
    value = document.get(key)
    if value is None:
        return ""
    if not isinstance(value, str | int | float):
        raise InputError(f"{where}: rosbag2 metadata '{key}' is {shown(value)}")
    return str(value)


def _count(value: int, where: Path) -> int:
    if not 0 <= value < 2**63:
        raise InputError(f"{where}: rosbag2 metadata message_count {shown(value)} is not a "
                         "count of messages")
    return value


def _nanoseconds(document: dict, key: str, inner: str, where: Path) -> int:
    value = _get(document, key, where, dict)
    nanoseconds = int(_get(value, inner, where, int))
    if not 0 <= nanoseconds < 2**63:  # times are int64 ns from the epoch
        raise InputError(f"{where}: rosbag2 metadata {key}.{inner} {shown(nanoseconds)} is not "
                         "a time in int64 nanoseconds")
    return nanoseconds


def parse_metadata(path: Path) -> BagMetadata:
    """A bag folder's metadata.yaml (rosbag2 versions 1-9), checked."""
    import yaml

    try:
        document = yaml.load(path.read_text(), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except OSError as err:
        raise InputError(f"{path}: cannot read ({err.strerror})") from err
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: not YAML ({' '.join(str(err).split())})") from err
    if not isinstance(document, dict) or not isinstance(
            document.get("rosbag2_bagfile_information"), dict):
        raise InputError(f"{path}: not rosbag2 metadata (no 'rosbag2_bagfile_information')")
    info = document["rosbag2_bagfile_information"]
    version = _get(info, "version", path, int)
    storage = _get(info, "storage_identifier", path, str)
    if storage not in STORAGES.values():
        raise InputError(f"{path}: storage {shown(storage)}: only "
                         f"{', '.join(STORAGES.values())} bags are read")
    names = _get(info, "relative_file_paths", path, list)
    if not names or not all(isinstance(name, str) and name for name in names):
        raise InputError(f"{path}: relative_file_paths ({shown(names)}) must be a list of "
                         "file names")
    if len(names) > MAX_BAG_FILES:
        raise InputError(f"{path}: relative_file_paths lists {len(names)} files, over the limit "
                         f"of {MAX_BAG_FILES} (mocas_tools.limits.MAX_BAG_FILES)")
    folder = path.parent
    topics = []
    for entry in _get(info, "topics_with_message_count", path, list) or []:
        meta = entry.get("topic_metadata") if isinstance(entry, dict) else None
        if not isinstance(meta, dict) or not isinstance(meta.get("name"), str):
            raise InputError(f"{path}: topics_with_message_count entry {shown(entry)} has no "
                             "topic_metadata name")
        count = entry.get("message_count") or 0
        if not isinstance(count, int) or isinstance(count, bool) or not 0 <= count < 2**63:
            raise InputError(f"{path}: topic {meta['name'][:SHOWN_CHARS]}: message_count "
                             f"{shown(count)} is not a whole number from 0 to 2^63")
        topics.append(TopicMetadata(meta["name"], _text(meta, "type", path),
                                    _text(meta, "serialization_format", path), count))
    mode = _text(info, "compression_mode", path).lower() if version >= 3 else ""
    compression_format = _text(info, "compression_format", path) if version >= 3 else ""
    if mode in ("", "none"):
        mode = None
    elif mode not in ("file", "message"):
        raise InputError(f"{path}: compression_mode {shown(info['compression_mode'])} is not "
                         "one rosbag2 writes (FILE, MESSAGE or none)")
    if mode and compression_format != "zstd":
        raise InputError(f"{path}: compression_format {shown(compression_format)}: only zstd "
                         "compression is read")
    return BagMetadata(path, version, storage, [folder / PurePath(name).name for name in names],
                       _nanoseconds(info, "starting_time", "nanoseconds_since_epoch", path),
                       _nanoseconds(info, "duration", "nanoseconds", path),
                       _count(_get(info, "message_count", path, int), path), topics,
                       compression_format or None, mode,
                       info["ros_distro"] if isinstance(info.get("ros_distro"), str) else None)


def _storage_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and storage_of(p) is not None)


def _split_sequence(files: list[Path]) -> list[Path] | None:
    """The files as one split sequence ``<prefix>_<N>`` of one storage, by N; else None."""
    matches = [_SPLIT_NAME.fullmatch(_stem(path)) for path in files]
    if not all(matches):
        return None
    if len({m["prefix"] for m in matches}) != 1 or len({storage_of(p) for p in files}) != 1:
        return None
    indexes = [int(m["index"]) for m in matches]
    if len(set(indexes)) != len(indexes):
        return None
    return [path for _, path in sorted(zip(indexes, files))]


def _from_metadata(named: Path, folder: Path) -> BagLayout:
    metadata = parse_metadata(folder / METADATA)
    files, missing = [], []
    for listed in metadata.files:
        # Tolerate a listing that names the file before or after its compression.
        candidates = [listed, listed.with_name(listed.name + FILE_COMPRESSION_SUFFIX)]
        if listed.name.endswith(FILE_COMPRESSION_SUFFIX):
            candidates.append(listed.with_name(listed.name[:-len(FILE_COMPRESSION_SUFFIX)]))
        present = next((c for c in candidates if c.is_file()), None)
        if present is None:
            missing.append(listed)
        else:
            files.append(present)
    layout = BagLayout(named, folder, metadata.storage, files, metadata.compression_mode,
                       metadata, missing)
    unlisted = sorted(set(_storage_files(folder)) - set(files))
    if unlisted:
        layout.notes.append(f"{folder}: not listed in {METADATA}, not read: "
                            f"{', '.join(p.name for p in unlisted)}")
    return layout


def _layout_of(named: Path, folder: Path | None, files: list[Path]) -> BagLayout:
    storage, compressed = storage_of(files[0])
    return BagLayout(named, folder, storage, files, "file" if compressed else None)


def find_bag(path: Path) -> BagLayout | None:
    """The bag that ``path`` names (module docstring), or None when it is no bag."""
    if path.is_dir():
        if (path / METADATA).is_file():
            return _from_metadata(path, path)
        files = _storage_files(path)
        if not files:
            return None
        if len(files) == 1:
            return _layout_of(path, path, files)
        sequence = _split_sequence(files)
        if sequence is None:
            raise InputError(f"{path}: {len(files)} storage files ({', '.join(p.name for p in files)}) "
                             f"and no {METADATA}, not one split sequence <name>_<N>: name one "
                             f"file, or recreate {METADATA} (ros2 bag reindex)")
        layout = _layout_of(path, path, sequence)
        layout.notes.append(f"{path}: no {METADATA} (an interrupted recording?): read its "
                            f"{len(sequence)} files in split order, "
                            f"{sequence[0].name} .. {sequence[-1].name}")
        return layout
    if not path.is_file() or storage_of(path) is None:
        return None
    folder = path.parent
    if (folder / METADATA).is_file():
        layout = _from_metadata(path, folder)
        if path.resolve() in {f.resolve() for f in layout.files}:
            if len(layout.files) + len(layout.missing) > 1:
                layout.notes.append(f"{path} is one of the {len(layout.files) + len(layout.missing)} "
                                    f"files of the bag {folder}: read the whole bag")
            return layout
        single = _layout_of(path, None, [path])
        single.notes.append(f"{path}: not listed in {folder / METADATA}: read on its own")
        return single
    match = _SPLIT_NAME.fullmatch(_stem(path))
    if match and match["prefix"] == folder.name:
        siblings = [p for p in _storage_files(folder)
                    if (m := _SPLIT_NAME.fullmatch(_stem(p))) and m["prefix"] == folder.name
                    and storage_of(p) == storage_of(path)]
        sequence = _split_sequence(siblings)
        if sequence is not None and len(sequence) > 1:
            layout = _layout_of(path, folder, sequence)
            layout.notes.append(f"{path} is one of the {len(sequence)} files of the bag {folder} "
                                f"(no {METADATA}): read them all in split order")
            return layout
    return _layout_of(path, None, [path])


def claims(path: Path) -> bool:
    """Cheap: a folder with metadata.yaml or a storage file, or a storage file."""
    if path.is_dir():
        return (path / METADATA).is_file() or any(
            storage_of(p) is not None for p in path.iterdir() if p.is_file())
    return path.is_file() and storage_of(path) is not None
