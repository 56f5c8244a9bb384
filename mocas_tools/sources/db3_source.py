"""One ROS2 sqlite3 storage file (.db3) into per-topic payload arrays, through
the standard library's sqlite3. Same payloads as MCAP, so `mocas_tools.decode`
reads both.

Every rosbag2 sqlite3 schema has ``topics(id, name, type,
serialization_format, ...)`` and ``messages(id, topic_id, timestamp, data)``,
``timestamp`` being the log time in ns. Iron and later add
``message_definitions(topic_type, encoding, encoded_message_definition, ...)``:
where it is present the definitions travel with the payloads, as an MCAP
schema does. Where it is not (Foxy to Humble), `mocas_tools.sources.bag`
takes the standard types' definitions from the distribution the ``schema``
table (Humble on) names, or another (`mocas_tools.ros2_definitions`).

The file is opened read-only and immutable through an escaped ``file:`` URI
(a path may hold ``#``, ``?`` or ``%``), so sqlite never writes beside it.
A bag whose writer left a ``-wal`` file has committed rows in it: the two are
copied to a temporary folder and read there, never in the input folder.
A file's bytes (a per-file compressed ``.db3.zstd``, decompressed in memory)
are read as an in-memory database, a WAL-mode one marked as rollback-journal
mode first (`_without_wal`).

Damage: a file shorter than its header's page count is truncated; rows are
read in id (insertion) order up to the first one sqlite cannot read, and
`Db3File.damage` says what stopped them.
"""

from __future__ import annotations

import shutil
import sqlite3
import tempfile
from collections.abc import Iterable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mocas_tools.decode import TopicPayloads
from mocas_tools.errors import InputError
from mocas_tools.limits import MAX_DECODED_BYTES, check_declared, shown
from mocas_tools.sources import topic_key, wanted_keys

SQLITE_MAGIC = b"SQLite format 3\x00"
# Header bytes 18-19, the file format write and read versions: 1 legacy
# (rollback journal), 2 WAL (sqlite file format, section 1.3.3).
WAL_VERSIONS, LEGACY_VERSIONS = b"\x02\x02", b"\x01\x01"


@dataclass
class Db3File:
    topics: dict[str, TopicPayloads]
    available: list[str]
    messages: int                        # rows read, all topics
    start_ns: int | None
    end_ns: int | None
    damage: str | None = None            # why reading stopped early; None: every row read
    offset: int | None = None            # the first byte missing, where known
    ros_distro: str | None = None        # the ``schema`` table's (Humble and later)


def _header_size(header: bytes) -> int | None:
    """Bytes the database says it has (page size x page count), when its header knows."""
    if len(header) < 100:
        return None
    page_size = int.from_bytes(header[16:18], "big")
    page_size = 65536 if page_size == 1 else page_size
    pages = int.from_bytes(header[28:32], "big")
    # The in-header page count is valid only when its version-valid-for number
    # equals the change counter (sqlite file format, section 1.3.7).
    if pages == 0 or header[92:96] != header[24:28]:
        return None
    return page_size * pages


@contextmanager
def connect_read_only(source: Path | bytes) -> Iterator[sqlite3.Connection]:
    """A connection to a .db3 file (or its bytes) that writes nothing beside the file."""
    with ExitStack() as stack:
        if isinstance(source, bytes):
            connection = sqlite3.connect(":memory:")
            connection.deserialize(_without_wal(source))
        elif (wal := source.with_name(source.name + "-wal")).is_file() and wal.stat().st_size:
            # Committed rows may still sit in the write-ahead log; only a writable
            # copy can fold them in, so copy the pair out of the input folder.
            folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="awac-db3-")))
            shutil.copyfile(source, folder / "bag.db3")
            shutil.copyfile(wal, folder / "bag.db3-wal")
            connection = sqlite3.connect(folder / "bag.db3")
        else:
            connection = sqlite3.connect(f"{source.resolve().as_uri()}?mode=ro&immutable=1",
                                         uri=True)
        try:
            yield connection
        finally:
            connection.close()


def _without_wal(data: bytes) -> bytes:
    """A WAL-mode database's bytes marked as rollback-journal mode.

    sqlite opens a WAL-mode database only where it can create its -wal and
    -shm files, which an in-memory one cannot ("unable to open database
    file"). Bytes held in memory (a decompressed ``.db3.zstd``: rosbag2
    compresses a file once it is closed, its log checkpointed) have no log
    beside them, so the pages are the whole database and only the mode
    bytes change; the input file is not touched.
    """
    if data[18:20] == WAL_VERSIONS:
        return data[:18] + LEGACY_VERSIONS + data[20:]
    return data


def _whole_pages(data: bytes) -> bytes:
    """A truncated database as its whole pages, the header's page count made to match:
    sqlite refuses a file shorter than its header says, but reads a consistent
    smaller one up to the first page that is gone (in memory: the input is not touched)."""
    page_size = int.from_bytes(data[16:18], "big")
    page_size = 65536 if page_size == 1 else page_size
    pages = len(data) // page_size
    return data[:28] + pages.to_bytes(4, "big") + data[32:pages * page_size]


def read_db3_data(source: Path | bytes, where: str, topics: Iterable[str] | None = None
                  ) -> Db3File:
    """The wanted topics (all when None) of one .db3 file (a path, or its bytes once
    decompressed), read in insertion order up to any damage. ``where`` names it."""
    if isinstance(source, Path):
        try:
            with open(source, "rb") as handle:
                header = handle.read(100)
            size = source.stat().st_size
        except OSError as err:
            raise InputError(f"{where}: cannot read ({err.strerror})") from err
    else:
        header, size = source[:100], len(source)
    if header[:len(SQLITE_MAGIC)] != SQLITE_MAGIC:
        raise InputError(f"{where}: not a ROS2 .db3 bag (not an SQLite database)")
    expected = _header_size(header)
    damage = offset = None
    if expected is not None and size < expected:
        damage, offset = f"the file has {size} of its {expected} bytes", size
        source = _whole_pages(source.read_bytes() if isinstance(source, Path) else source)
    try:
        with connect_read_only(source) as connection:
            return _read(connection, where, wanted_keys(topics), damage, offset)
    except (sqlite3.Error, UnicodeDecodeError) as err:  # the latter: damaged schema text
        raise InputError(f"{where}: unreadable .db3 bag ({' '.join(str(err).split())})") from err


def _read(connection: sqlite3.Connection, where: str, wanted: set[str] | None,
          damage: str | None, offset: int | None) -> Db3File:
    try:
        tables = {row[0] for row in connection.execute(
            "SELECT name FROM sqlite_master WHERE type='table'")}
        if not {"topics", "messages"} <= tables:
            raise InputError(f"{where}: not a ROS2 .db3 bag (no 'topics' and 'messages' tables; "
                             f"has {', '.join(sorted(tables)) or 'none'})")
        definitions = {}
        if "message_definitions" in tables:
            definitions = {type_name: (encoding, text) for type_name, encoding, text in
                           connection.execute("SELECT topic_type, encoding, "
                                              "encoded_message_definition FROM "
                                              "message_definitions")}
        topic_rows = connection.execute(
            "SELECT id, name, type, serialization_format FROM topics ORDER BY id").fetchall()
        ros_distro = None
        if "schema" in tables:
            row = connection.execute("SELECT ros_distro FROM schema").fetchone()
            ros_distro = row[0] if row and isinstance(row[0], str) else None
    except sqlite3.DatabaseError as err:
        raise InputError(f"{where}: unreadable .db3 bag ({err})") from err
    for topic_id, name, type_name, _ in topic_rows:
        if type(topic_id) is not int or type(name) is not str or type(type_name) is not str:
            raise InputError(f"{where}: topics row id {shown(topic_id)}: name {shown(name)} and "
                             f"type {shown(type_name)} must be an integer id and two strings")
    available = [name for _, name, _, _ in topic_rows]
    chosen = {}
    for topic_id, name, type_name, serialization in topic_rows:
        if wanted is not None and topic_key(name) not in wanted:
            continue
        if serialization != "cdr":
            raise InputError(f"{where}: topic {name} is serialised as '{serialization}', "
                             "only ROS2 'cdr' is read")
        chosen[topic_id] = (name, type_name)
    rows, all_times, stopped = _rows(connection, list(chosen), where)
    if stopped is not None and damage is None:
        damage = f"sqlite stops at a row it cannot read ({stopped})"
    topic_ids = np.fromiter((row[0] for row in rows), np.int64, len(rows))
    result = {}
    for topic_id, (name, type_name) in chosen.items():
        mine = np.flatnonzero(topic_ids == topic_id)
        encoding, text = definitions.get(type_name, (None, None))
        result[name] = TopicPayloads.from_payloads(
            name, type_name, np.fromiter((rows[i][1] for i in mine), np.int64, len(mine)),
            [rows[i][2] for i in mine], text or None, encoding if text else None)
    messages, start, end = all_times
    return Db3File(result, available, messages, start, end, damage, offset, ros_distro)


def _rows(connection: sqlite3.Connection, topic_ids: list[int], where: str
          ) -> tuple[list[tuple], tuple[int, int | None, int | None], str | None]:
    """(topic_id, timestamp, data) of the wanted topics' rows in id order, the count and
    time span of every row read (all topics), and why reading stopped early (or None)."""
    rows: list[tuple] = []
    count, start, end, stopped = 0, None, None, None
    wanted = set(topic_ids)
    try:
        # Row by row (sqlite steps one row at a time anyway), so rows before an
        # unreadable page are kept; other topics' blobs are never copied out.
        placeholders = ",".join("?" * len(topic_ids)) or "NULL"
        # A blob's length comes from its record header, without reading it: one
        # longer than the budget left is refused before sqlite allocates it.
        budget = MAX_DECODED_BYTES
        for row_id, topic_id, timestamp, size, data in connection.execute(
                "SELECT id, topic_id, timestamp, length(data), CASE WHEN topic_id IN "
                f"({placeholders}) AND length(data) <= ? THEN data END FROM messages ORDER BY id",
                [*topic_ids, budget]):
            if type(timestamp) is not int:
                raise InputError(f"{where}: messages row id {shown(row_id)}: timestamp "
                                 f"{shown(timestamp)} is not an integer (log time in ns)")
            if type(topic_id) is not int:
                raise InputError(f"{where}: messages row id {shown(row_id)}: topic_id "
                                 f"{shown(topic_id)} is not an integer")
            if topic_id in wanted:
                if size is not None and size > budget:
                    check_declared(size, f"{where}: messages row id {row_id}", "data blob",
                                   budget)
                if type(data) is not bytes:
                    raise InputError(f"{where}: messages row id {row_id}: data {shown(data)} is "
                                     "not a blob of CDR bytes")
                budget -= len(data)
                rows.append((topic_id, timestamp, data))
            count += 1
            if start is None or timestamp < start:
                start = timestamp
            if end is None or timestamp > end:
                end = timestamp
    except sqlite3.DatabaseError as err:
        stopped = str(err)
    return rows, (count, start, end), stopped


def read_db3(path: Path | str, topics: Iterable[str] | None = None) -> dict[str, TopicPayloads]:
    """Every message of the wanted topics (all when None) of one undamaged .db3 file."""
    path = Path(path)
    read = read_db3_data(path, str(path), topics)
    if read.damage is not None:
        raise InputError(f"{path}: corrupt or truncated .db3 ({read.damage})")
    return read.topics
