"""The modality spec: which topics make which model input, read from TOML.

A spec says, per modality (in model order): its topic(s), message type, which
array elements are its channels, their names, the native rate, the target
rate (absent: the common grid, prepare's ``--rate``) and what to do when the
topic is missing (``fail``, or ``drop`` the modality for the whole dataset
and say so in the manifest). docs/prepare.md documents the format; the
shipped ``mocas`` spec is ``mocas_tools/specs/mocas.toml``.
"""

from __future__ import annotations

import tomllib
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from mocas_tools.decode import EMPTY, FLOAT32
from mocas_tools.errors import InputError

ON_MISSING = ("fail", "drop")
_MODALITY_KEYS = {"topic", "topics", "type", "elements", "array_length", "channel_names",
                  "native_rate_hz", "target_rate_hz", "on_missing"}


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

    @property
    def channels(self) -> int:
        return len(self.topics) * len(self.elements)

    def rate_hz(self, common_rate_hz: float) -> float:
        return self.target_rate_hz if self.target_rate_hz is not None else common_rate_hz


@dataclass(frozen=True)
class Spec:
    name: str
    description: str
    modalities: tuple[ModalitySpec, ...]

    def to_json(self) -> dict[str, Any]:
        """Plain JSON values, for params and the manifest."""
        return {"name": self.name, "description": self.description,
                "modalities": {m.name: {key: list(value) if isinstance(value, tuple) else value
                                        for key, value in asdict(m).items() if key != "name"}
                               for m in self.modalities}}

    def topics(self) -> list[str]:
        return [topic for modality in self.modalities for topic in modality.topics]


def _positive_number(where: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
        raise InputError(f"{where}: '{key}' must be a positive number, got {value!r}")
    return float(value)


def _modality(where: str, name: str, table: dict[str, Any], defaults: dict[str, Any]
              ) -> ModalitySpec:
    where = f"{where}: modality '{name}'"
    unknown = sorted(set(table) - _MODALITY_KEYS)
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)} "
                         f"(known: {', '.join(sorted(_MODALITY_KEYS))})")
    if ("topic" in table) == ("topics" in table):
        raise InputError(f"{where}: give exactly one of 'topic' or 'topics'")
    topics = (table["topic"],) if "topic" in table else tuple(table["topics"])
    if not topics or not all(isinstance(t, str) and t for t in topics):
        raise InputError(f"{where}: topics must be non-empty strings, got {list(topics)!r}")
    type_name = table.get("type")
    if not isinstance(type_name, str) or not type_name:
        raise InputError(f"{where}: 'type' (the ROS2 message type, e.g. {FLOAT32}) is required")
    if type_name == EMPTY:
        raise InputError(f"{where}: {EMPTY} carries no values; it cannot be a signal modality")
    elements = table.get("elements", [0] if type_name == FLOAT32 else None)
    if (not isinstance(elements, list) or not elements
            or not all(isinstance(e, int) and not isinstance(e, bool) and e >= 0 for e in elements)):
        raise InputError(f"{where}: 'elements' must be a non-empty list of array indices "
                         f"(0-based), got {elements!r}")
    array_length = table.get("array_length")
    if array_length is not None:
        if not isinstance(array_length, int) or array_length <= max(elements):
            raise InputError(f"{where}: 'array_length' {array_length!r} must be an integer "
                             f"above the largest element index {max(elements)}")
    channel_names = tuple(table.get("channel_names") or
                          [f"{name}_{i}" for i in range(len(topics) * len(elements))])
    if len(channel_names) != len(topics) * len(elements):
        raise InputError(f"{where}: {len(channel_names)} channel_names for "
                         f"{len(topics) * len(elements)} channels (topics x elements)")
    native = _positive_number(where, "native_rate_hz", table.get("native_rate_hz"))
    target = table.get("target_rate_hz", defaults.get("target_rate_hz"))
    target = None if target is None else _positive_number(where, "target_rate_hz", target)
    on_missing = table.get("on_missing", defaults.get("on_missing", "fail"))
    if on_missing not in ON_MISSING:
        raise InputError(f"{where}: 'on_missing' must be one of {', '.join(ON_MISSING)}, "
                         f"got {on_missing!r}")
    return ModalitySpec(name, topics, type_name, tuple(elements), channel_names, native,
                        target, on_missing, array_length)


def parse_spec(document: dict[str, Any], where: str) -> Spec:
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
    return Spec(str(document.get("name", Path(where).stem)), str(document.get("description", "")),
                parsed)


def load_spec(name_or_path: str | Path) -> Spec:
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
