"""The modality spec: which topics make which model input, read from TOML.

A spec says, per modality (in model order): its topic(s), message type, which
array elements are its channels, their names, the native rate, the target
rate (absent: the common grid, prepare's ``--rate``) and what to do when the
topic is missing (``fail``, or ``drop`` the modality for the whole dataset
and say so in the manifest). docs/prepare.md documents the format; the
shipped ``mocas`` spec is ``mocas_tools/specs/mocas.toml``.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from mocas_tools.decode import EMPTY, FLOAT32
from mocas_tools.errors import InputError
from mocas_tools.limits import MAX_CHANNELS, shown

ON_MISSING = ("fail", "drop")
_MODALITY_KEYS = {"topic", "topics", "columns", "type", "elements", "fields", "array_length",
                  "channel_names", "native_rate_hz", "target_rate_hz", "on_missing", "sparse"}
# A modality read from CSV recordings' columns rather than a bag's topics.
CSV_COLUMNS = "csv/columns"
# Seconds to nanoseconds for a CSV recording's time column.
TIME_UNITS = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1_000, "ns": 1}
# Top-level keys of a spec for CSV recordings (docs/prepare.md).
CSV_LAYOUT_KEYS = ("time_column", "time_unit", "header_rows", "sample_rate_hz", "start_time",
                   "start_time_row")


@dataclass(frozen=True)
class ModalitySpec:
    name: str
    topics: tuple[str, ...]
    type_name: str
    elements: tuple[int, ...]
    channel_names: tuple[str, ...]
    native_rate_hz: float
    target_rate_hz: float | None
    on_missing: str
    array_length: int | None
    # CSV columns only: a column left blank between its samples (a slower
    # stream sharing the rows); its samples are the rows where it has values.
    sparse: bool = False
    # Values named by field path (``linear_acceleration.x``, ``data[3]``) instead
    # of ``elements`` indices; resolved against each topic's first message.
    fields: tuple[str, ...] = ()

    @property
    def channels(self) -> int:
        return len(self.topics) * len(self.fields or self.elements)

    def rate_hz(self, common_rate_hz: float) -> float:
        return self.target_rate_hz if self.target_rate_hz is not None else common_rate_hz


@dataclass(frozen=True)
class Spec:
    name: str
    description: str
    modalities: tuple[ModalitySpec, ...]
    # CSV recordings only (docs/prepare.md, "Down-sampled CSV recordings"):
    # the column holding each row's time and its unit, or instead a rate for
    # the rows and their start; lines above the header. None = not given.
    time_column: str | None = None
    time_unit: str | None = None
    header_rows: int | None = None
    sample_rate_hz: float | None = None
    start_time: str | None = None          # decimal text, in time_unit
    start_time_row: int | None = None      # 1-based line above the header holding it
    # Bags without message definitions: whose published definitions decode them
    # (None: the distribution the bag names, else the default).
    ros_distro: str | None = None

    def to_json(self) -> dict[str, Any]:
        """Plain JSON values, for params and the manifest."""
        document = {"name": self.name, "description": self.description,
                    "modalities": {m.name: {key: list(value) if isinstance(value, tuple)
                                            else value
                                            for key, value in asdict(m).items()
                                            if key != "name" and not (key in ("sparse", "fields")
                                                                      and not value)}
                                   for m in self.modalities}}
        # Only when given, so a bag spec's JSON (and so its datasets' fingerprints)
        # is what it was before CSV recordings existed.
        for key in CSV_LAYOUT_KEYS:
            if getattr(self, key) is not None:
                document[key] = getattr(self, key)
        if self.ros_distro is not None:
            document["ros_distro"] = self.ros_distro
        return document

    def topics(self) -> list[str]:
        return [topic for modality in self.modalities for topic in modality.topics]


def _positive_number(where: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
        raise InputError(f"{where}: '{key}' must be a positive number, got {shown(value)}")
    return float(value)


def _modality(where: str, name: str, table: dict[str, Any], defaults: dict[str, Any]
              ) -> ModalitySpec:
    where = f"{where}: modality '{name}'"
    unknown = sorted(set(table) - _MODALITY_KEYS)
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)} "
                         f"(known: {', '.join(sorted(_MODALITY_KEYS))})")
    if sum(key in table for key in ("topic", "topics", "columns")) != 1:
        raise InputError(f"{where}: give exactly one of 'topic', 'topics' (bags) or "
                         "'columns' (CSV recordings)")
    # CSV columns take the topics' place: each column is read like a topic
    # whose messages are the CSV's rows.
    listed = table["topics"] if "topics" in table else table.get("columns")
    if "topic" not in table and not isinstance(listed, list):  # a string would be its letters
        raise InputError(f"{where}: 'topics' (or 'columns') must be a list of names, "
                         f"got {shown(listed)}")
    topics = (table["topic"],) if "topic" in table else tuple(listed)
    if not topics or not all(isinstance(t, str) and t for t in topics):
        raise InputError(f"{where}: topics must be non-empty strings, got {shown(topics)}")
    type_name = table.get("type", CSV_COLUMNS if "columns" in table else None)
    if "columns" in table and type_name != CSV_COLUMNS:
        raise InputError(f"{where}: a 'columns' modality has no message type "
                         f"(omit 'type' or give {CSV_COLUMNS!r})")
    if not isinstance(type_name, str) or not type_name:
        raise InputError(f"{where}: 'type' (the ROS2 message type, e.g. {FLOAT32}) is required")
    if type_name == EMPTY:
        raise InputError(f"{where}: {EMPTY} carries no values; it cannot be a signal modality")
    default_elements = [0] if type_name == FLOAT32 else None
    if type_name == CSV_COLUMNS:
        # A scalar column is element 0; a list column with array_length, all of it.
        length = table.get("array_length")
        default_elements = (list(range(length)) if isinstance(length, int)
                            and not isinstance(length, bool) and 0 < length <= MAX_CHANNELS
                            else [0])
    fields = _fields(where, table, type_name)
    elements = table.get("elements", [] if fields else default_elements)
    if not fields and (not isinstance(elements, list) or not elements or not all(
            isinstance(e, int) and not isinstance(e, bool) and e >= 0 for e in elements)):
        raise InputError(f"{where}: 'elements' must be a non-empty list of array indices "
                         f"(0-based), got {shown(elements)}")
    array_length = table.get("array_length")
    if array_length is not None:
        if (isinstance(array_length, bool) or not isinstance(array_length, int)
                or array_length <= max(elements, default=0)):
            raise InputError(f"{where}: 'array_length' {shown(array_length)} must be an integer "
                             f"above the largest element index {max(elements, default=0)}")
    per_topic = len(fields or elements)
    channel_names = _channel_names(where, table, name, len(topics) * per_topic)
    if len(channel_names) != len(topics) * per_topic:
        raise InputError(f"{where}: {len(channel_names)} channel_names for "
                         f"{len(topics) * per_topic} channels (topics x "
                         f"{'fields' if fields else 'elements'})")
    native = _positive_number(where, "native_rate_hz", table.get("native_rate_hz"))
    target = table.get("target_rate_hz", defaults.get("target_rate_hz"))
    target = None if target is None else _positive_number(where, "target_rate_hz", target)
    on_missing = table.get("on_missing", defaults.get("on_missing", "fail"))
    if on_missing not in ON_MISSING:
        raise InputError(f"{where}: 'on_missing' must be one of {', '.join(ON_MISSING)}, "
                         f"got {shown(on_missing)}")
    sparse = table.get("sparse", False)
    if not isinstance(sparse, bool) or (sparse and type_name != CSV_COLUMNS):
        raise InputError(f"{where}: 'sparse' is true or false, and only for a 'columns' modality "
                         f"(got {shown(sparse)})")
    return ModalitySpec(name, topics, type_name, tuple(elements), channel_names, native,
                        target, on_missing, array_length, sparse, fields)


def _channel_names(where: str, table: dict[str, Any], name: str, count: int
                   ) -> tuple[str, ...]:
    """A modality's ``channel_names`` (a list of names; a string would be its
    letters), or ``name_0`` ... when absent; ``count`` is bounded before the
    default names are made."""
    names = table.get("channel_names")
    if names is None or names == []:
        if count > MAX_CHANNELS:
            raise InputError(f"{where}: {count} channels, over the limit of {MAX_CHANNELS} "
                             "(mocas_tools.limits.MAX_CHANNELS)")
        return tuple(f"{name}_{i}" for i in range(count))
    if not isinstance(names, list) or not all(isinstance(c, str) and c for c in names):
        raise InputError(f"{where}: 'channel_names' must be a list of non-empty names, "
                         f"got {shown(names)}")
    return tuple(names)


_FIELD_PATH = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\[\d+\])*(\.[A-Za-z_][A-Za-z0-9_]*(\[\d+\])*)*")


def _fields(where: str, table: dict[str, Any], type_name: str) -> tuple[str, ...]:
    """A modality's ``fields``, checked as paths (whether the type has them is
    known only from a message's definition: prepare checks at the first one)."""
    if "fields" not in table:
        return ()
    fields = table["fields"]
    if "elements" in table:
        raise InputError(f"{where}: give 'fields' (values by name) or 'elements' (by index), "
                         "not both")
    if type_name == CSV_COLUMNS:
        raise InputError(f"{where}: 'fields' name a message's values; a 'columns' modality "
                         "has none")
    if (not isinstance(fields, list) or not fields
            or not all(isinstance(f, str) and _FIELD_PATH.fullmatch(f) for f in fields)):
        raise InputError(f"{where}: 'fields' must be a non-empty list of field paths "
                         f"(e.g. \"linear_acceleration.x\", \"orientation_covariance[4]\"), "
                         f"got {shown(fields)}")
    if len(set(fields)) != len(fields):
        raise InputError(f"{where}: 'fields' names a field twice ({shown(fields)})")
    return tuple(fields)


# ---------------------------------------------------------------- windowed CSV

WINDOWED_LAYOUT = "husformer-csv"
_WINDOWED_TOP_KEYS = {"name", "description", "layout", "window_s", "label_column",
                      "participant_column", "trial_column", "modalities"}
_WINDOWED_MODALITY_KEYS = {"column", "channels", "samples", "rate_hz", "channel_names"}


@dataclass(frozen=True)
class WindowedModality:
    """One list column of a windowed CSV: channels x samples, channel-major."""

    name: str
    column: str
    channels: int
    samples: int
    rate_hz: float
    channel_names: tuple[str, ...]


@dataclass(frozen=True)
class WindowedCsvSpec:
    """A spec for CSVs whose rows are already windows (``layout = "husformer-csv"``)."""

    name: str
    description: str
    window_s: float
    label_column: str
    participant_column: str
    trial_column: str
    modalities: tuple[WindowedModality, ...]

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "description": self.description, "layout": WINDOWED_LAYOUT,
                "window_s": self.window_s, "label_column": self.label_column,
                "participant_column": self.participant_column, "trial_column": self.trial_column,
                "modalities": {m.name: {key: list(value) if isinstance(value, tuple) else value
                                        for key, value in asdict(m).items() if key != "name"}
                               for m in self.modalities}}

    def shapes(self) -> dict[str, tuple[int, int]]:
        """CSV column -> (channels, samples), as `read_husformer_csv` takes it."""
        return {m.column: (m.channels, m.samples) for m in self.modalities}


def _positive_int(where: str, key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise InputError(f"{where}: '{key}' must be a positive integer, got {shown(value)}")
    return value


def _column_name(where: str, key: str, value: Any) -> str:
    if not isinstance(value, str) or not value:
        raise InputError(f"{where}: '{key}' must be a non-empty column name, got {shown(value)}")
    return value


def parse_windowed_spec(document: dict[str, Any], where: str) -> WindowedCsvSpec:
    unknown = sorted(set(document) - _WINDOWED_TOP_KEYS)
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)} "
                         f"(known: {', '.join(sorted(_WINDOWED_TOP_KEYS))})")
    window_s = _positive_number(where, "window_s", document.get("window_s", 1.0))
    tables = document.get("modalities")
    if not isinstance(tables, dict) or not tables:
        raise InputError(f"{where}: no [modalities.<name>] tables")
    parsed, columns = [], {}
    for name, table in tables.items():
        here = f"{where}: modality '{name}'"
        unknown = sorted(set(table) - _WINDOWED_MODALITY_KEYS)
        if unknown:
            raise InputError(f"{here}: unknown key(s) {', '.join(unknown)} "
                             f"(known: {', '.join(sorted(_WINDOWED_MODALITY_KEYS))})")
        column = _column_name(here, "column", table.get("column", name))
        if column in columns:
            raise InputError(f"{where}: column {column} is used by both '{columns[column]}' "
                             f"and '{name}'")
        columns[column] = name
        channels = _positive_int(here, "channels", table.get("channels"))
        samples = _positive_int(here, "samples", table.get("samples"))
        # Absent: the samples span the window (e.g. 128 samples in 1 s = 128 Hz).
        rate = _positive_number(here, "rate_hz", table.get("rate_hz", samples / window_s))
        names = _channel_names(here, table, name, channels)
        if len(names) != channels:
            raise InputError(f"{here}: {len(names)} channel_names for {channels} channels")
        parsed.append(WindowedModality(name, column, channels, samples, rate, names))
    return WindowedCsvSpec(
        str(document.get("name", Path(where).stem)), str(document.get("description", "")),
        window_s, _column_name(where, "label_column", document.get("label_column", "label")),
        _column_name(where, "participant_column",
                     document.get("participant_column", "participant")),
        _column_name(where, "trial_column", document.get("trial_column", "trial")),
        tuple(parsed))


def parse_spec(document: dict[str, Any], where: str) -> Spec | WindowedCsvSpec:
    layout = document.get("layout")
    if layout == WINDOWED_LAYOUT:
        return parse_windowed_spec(document, where)
    if layout is not None:
        raise InputError(f"{where}: layout {shown(layout)}: must be {WINDOWED_LAYOUT!r} "
                         "(or absent, for bags)")
    if "base" in document:
        return _subset(document, where)
    modalities = document.get("modalities")
    if not isinstance(modalities, dict) or not modalities:
        raise InputError(f"{where}: no [modalities.<name>] tables")
    defaults = document.get("defaults", {})
    parsed = tuple(_modality(where, name, table, defaults) for name, table in modalities.items())
    seen: dict[str, str] = {}
    for modality in parsed:
        for topic in modality.topics:
            if topic in seen:
                raise InputError(f"{where}: topic {topic} is used by both '{seen[topic]}' "
                                 f"and '{modality.name}'")
            seen[topic] = modality.name
    ros_distro = document.get("ros_distro")
    if ros_distro is not None:
        from mocas_tools.ros2_definitions import check_distro

        ros_distro = check_distro(ros_distro, where)
    return Spec(str(document.get("name", Path(where).stem)), str(document.get("description", "")),
                parsed, **_csv_layout(document, where), ros_distro=ros_distro)


def _subset(document: dict[str, Any], where: str) -> Spec:
    """``base = "<spec>"`` with ``take = [names]``: some of another spec's modalities,
    as that spec defines them (so a modality is declared once)."""
    extra = sorted(set(document) - {"name", "description", "base", "take"})
    if extra:
        raise InputError(f"{where}: a spec with 'base' takes only name, description and 'take' "
                         f"(got {', '.join(extra)})")
    base = load_spec(document["base"])
    if not isinstance(base, Spec):
        raise InputError(f"{where}: base {shown(document['base'])} is not a spec for recordings")
    take = document.get("take")
    by_name = {modality.name: modality for modality in base.modalities}
    if not isinstance(take, list) or not take or not all(name in by_name for name in take):
        raise InputError(f"{where}: 'take' must list modalities of {base.name} "
                         f"({', '.join(by_name)}), got {shown(take)}")
    if len(set(take)) != len(take):
        raise InputError(f"{where}: 'take' names a modality twice ({shown(take)})")
    layout = {key: getattr(base, key) for key in CSV_LAYOUT_KEYS}
    return Spec(str(document.get("name", Path(where).stem)),
                str(document.get("description", base.description)),
                tuple(by_name[name] for name in take), **layout, ros_distro=base.ros_distro)


def _csv_layout(document: dict[str, Any], where: str) -> dict[str, Any]:
    """The top-level CSV keys, checked (absent ones None)."""
    layout = {key: document.get(key) for key in CSV_LAYOUT_KEYS}
    time_column = layout["time_column"]
    if time_column is not None and (not isinstance(time_column, str) or not time_column):
        raise InputError(f"{where}: 'time_column' must be a non-empty column name, "
                         f"got {shown(time_column)}")
    if layout["time_unit"] is not None and layout["time_unit"] not in TIME_UNITS:
        raise InputError(f"{where}: 'time_unit' must be one of {', '.join(TIME_UNITS)}, "
                         f"got {shown(layout['time_unit'])}")
    for key in ("header_rows", "start_time_row"):
        value = layout[key]
        if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                                  or value < (0 if key == "header_rows" else 1)):
            raise InputError(f"{where}: '{key}' must be an integer "
                             f"{'>= 0' if key == 'header_rows' else '>= 1'}, got {shown(value)}")
    if layout["sample_rate_hz"] is not None:
        layout["sample_rate_hz"] = _positive_number(where, "sample_rate_hz",
                                                    layout["sample_rate_hz"])
        if time_column is not None:
            raise InputError(f"{where}: give 'time_column' or 'sample_rate_hz' (rows at a fixed "
                             "rate from a start time), not both")
    elif layout["start_time"] is not None or layout["start_time_row"] is not None:
        raise InputError(f"{where}: 'start_time' / 'start_time_row' go with 'sample_rate_hz'")
    start = layout["start_time"]
    if start is not None:
        if layout["start_time_row"] is not None:
            raise InputError(f"{where}: give 'start_time' or 'start_time_row', not both")
        if isinstance(start, bool) or not isinstance(start, int | float | str):
            raise InputError(f"{where}: 'start_time' must be a number (in time_unit), "
                             f"got {shown(start)}")
        # Text keeps every digit of an epoch time; a TOML float has ~16.
        layout["start_time"] = start if isinstance(start, str) else repr(start)
    if layout["start_time_row"] is not None and layout["start_time_row"] > (
            layout["header_rows"] or 0):
        raise InputError(f"{where}: 'start_time_row' {layout['start_time_row']} must be one of "
                         f"the {layout['header_rows'] or 0} 'header_rows' above the header")
    return layout


def read_options(spec_json: dict[str, Any]):
    """What a recording source needs of a spec (as `Spec.to_json` gives it): the CSV
    layout keys and the sparse columns, as `mocas_tools.sources.ReadOptions`."""
    from mocas_tools.sources import ReadOptions

    sparse = {column for entry in spec_json["modalities"].values() if entry.get("sparse")
              for column in entry["topics"]}
    return ReadOptions(**{key: spec_json[key] for key in CSV_LAYOUT_KEYS if key in spec_json},
                       sparse_columns=frozenset(sparse), ros_distro=spec_json.get("ros_distro"))


def load_spec(name_or_path: str | Path) -> Spec | WindowedCsvSpec:
    """A shipped spec by name (``mocas``) or a TOML file."""
    text_name = str(name_or_path)
    if not text_name.endswith(".toml") and "/" not in text_name:
        resource = resources.files("mocas_tools.specs") / f"{text_name}.toml"
        if not resource.is_file():
            shipped = sorted(p.name[:-5] for p in resources.files("mocas_tools.specs").iterdir()
                             if p.name.endswith(".toml"))
            raise InputError(f"spec '{text_name}': no such shipped spec "
                             f"(shipped: {', '.join(shipped)}; or give a .toml path)")
        return parse_spec(tomllib.loads(resource.read_text()), f"spec {text_name}")
    path = Path(name_or_path)
    if not path.is_file():
        raise InputError(f"{path}: spec file does not exist")
    try:
        document = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"{path}: not valid TOML ({err})") from err
    return parse_spec(document, str(path))
