"""Typed settings: a dataclass field declared once, with its help, its
allowed values and its checks, from which a command line is derived
(`awac.cli.add_settings_options`) and against which a library caller's
values are checked (`check_settings`).

    @dataclass
    class FitSettings:
        folds: int = setting(5, "number of folds", minimum=2)
        split: str = setting("participant", "how folds are made", choices=SPLITS)

        def __post_init__(self):
            check_settings(self)

A field without ``setting(...)`` metadata (or with ``cli=False``) is not an
option: it is filled by code (a dataset's modalities, a derived value).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from mocas_tools.errors import InputError
from mocas_tools.limits import shown

_KEY = "awac_setting"


class SettingError(InputError):
    """A setting's value is not allowed; ``name`` is the field's name, so a
    command line can say which option was wrong in its own spelling."""

    def __init__(self, name: str, value: Any, reason: str, owner: str = "") -> None:
        self.name, self.value, self.reason, self.owner = name, value, reason, owner
        prefix = f"{owner}: " if owner else ""
        given = "" if value is None else f" {shown(value)}"   # None: no value was given
        super().__init__(f"{prefix}{name}{given}: {reason}")


def setting(default: Any = dataclasses.MISSING, help: str = "", *,
            choices: Sequence[Any] | None = None, minimum: float | None = None,
            maximum: float | None = None, below: float | None = None,
            above: float | None = None, nullable: bool = False, cli: bool = True, flag: str | None = None,
            metavar: str | None = None, default_factory: Callable[[], Any] | None = None,
            positional: bool = False, parse: Callable[[str], Any] | None = None) -> Any:
    """A dataclass field with what a command line and a check need.

    ``minimum``/``maximum`` are inclusive bounds, ``above``/``below``
    exclusive ones (a probability: ``minimum=0, below=1``; a rate:
    ``above=0``); ``nullable``: None is
    allowed (and skips the checks); ``flag``: the option's name when it is not
    the field's (``--max-epochs`` from ``max_epochs`` by default);
    ``positional``: a command-line argument, not an option (a stage's input);
    ``parse``: how the command line's text becomes the value, for a field of
    another type than int, float, str, bool, Path or a tuple of them ("LO,HI"
    to a pair, say). A field without a default is a required input.
    """
    metadata = {_KEY: {"help": help, "choices": tuple(choices) if choices else None,
                       "minimum": minimum, "maximum": maximum, "below": below, "above": above,
                       "nullable": nullable, "cli": cli, "flag": flag, "metavar": metavar,
                       "positional": positional, "parse": parse}}
    if default_factory is not None:
        return dataclasses.field(default_factory=default_factory, metadata=metadata)
    if isinstance(default, (list, dict, set)):
        value = default
        return dataclasses.field(default_factory=lambda: type(value)(value), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def setting_info(field: dataclasses.Field) -> dict[str, Any] | None:
    """The metadata `setting` stored on ``field``, or None for a plain field."""
    return field.metadata.get(_KEY)


def field_types(cls: type) -> dict[str, Any]:
    """Field name -> its resolved annotation (a class or a typing construct)."""
    return typing.get_type_hints(cls)


SCALARS = (int, float, str, bool, Path)


def _without_none(annotation: Any) -> tuple[Any, bool]:
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        arguments = [a for a in typing.get_args(annotation) if a is not type(None)]
        allows_none = len(arguments) < len(typing.get_args(annotation))
        return (arguments[0] if len(arguments) == 1 else None), allows_none
    return annotation, False


def scalar_type(annotation: Any) -> tuple[type | None, bool]:
    """(int, float, str, bool or Path, whether None is allowed) for a field's
    annotation; (None, ...) for anything else (lists, dicts)."""
    annotation, allows_none = _without_none(annotation)
    return (annotation if annotation in SCALARS else None), allows_none


def sequence_type(annotation: Any) -> type | None:
    """The item type of ``tuple[X, ...]`` or ``list[X]`` (X a scalar, None
    allowed around it), else None."""
    annotation, _ = _without_none(annotation)
    origin, arguments = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is tuple and len(arguments) == 2 and arguments[1] is Ellipsis:
        item = arguments[0]
    elif origin is list and len(arguments) == 1:
        item = arguments[0]
    else:
        return None
    return item if item in SCALARS else None


@dataclasses.dataclass(frozen=True)
class OptionKind:
    """How a setting is typed on a command line: ``kind`` converts one
    token (int, float, str, bool, Path, or the field's ``parse``), ``many``:
    one or more tokens make a tuple."""

    kind: Callable[[str], Any]
    many: bool = False


def option_kind(cls: type, field: dataclasses.Field, annotation: Any) -> OptionKind:
    info = setting_info(field) or {}
    if info.get("parse") is not None:
        return OptionKind(info["parse"])
    kind, _ = scalar_type(annotation)
    if kind is not None:
        return OptionKind(kind)
    item = sequence_type(annotation)
    if item is not None and item is not bool:
        return OptionKind(item, many=True)
    raise TypeError(f"{cls.__name__}.{field.name}: only int, float, str, bool, Path and tuples "
                    "of them can be options without parse= (or mark it cli=False)")


def option_fields(cls: type) -> list[tuple[dataclasses.Field, dict[str, Any], OptionKind]]:
    """(field, its setting metadata, how it is typed) of every field that is
    a command-line option or argument."""
    types = field_types(cls)
    return [(field, info, option_kind(cls, field, types[field.name]))
            for field in dataclasses.fields(cls)
            if (info := setting_info(field)) is not None and info["cli"]]


def default_of(field: dataclasses.Field) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return field.default_factory()  # type: ignore[misc]
    return dataclasses.MISSING


def check_value(name: str, value: Any, info: Mapping[str, Any], owner: str = "") -> None:
    """Raise SettingError when ``value`` breaks the field's declared checks."""
    if value is None:
        if info["nullable"]:
            return
        raise SettingError(name, value, "needs a value", owner)
    choices = info["choices"]
    if choices is not None and value not in choices:
        raise SettingError(name, value, f"expected one of {', '.join(map(str, choices))}", owner)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    if isinstance(value, float) and not math.isfinite(value):
        raise SettingError(name, value, "must be a finite number", owner)
    low, high, below, above = info["minimum"], info["maximum"], info["below"], info["above"]
    if ((low is None or value >= low) and (above is None or value > above)
            and (high is None or value <= high) and (below is None or value < below)):
        return
    # The allowed interval: each end inclusive (minimum, maximum) or not (above, below).
    lower = (low, "[", ">=") if low is not None else (above, "(", ">") if above is not None \
        else None
    upper = (high, "]", "<=") if high is not None else (below, ")", "<") if below is not None \
        else None
    if lower and upper:
        reason = f"must be in {lower[1]}{_plain(lower[0])}, {_plain(upper[0])}{upper[1]}"
    else:
        bound, _, relation = lower or upper
        reason = f"must be {relation} {_plain(bound)}"
    raise SettingError(name, value, reason, owner)


def _plain(number: float) -> str:
    return str(int(number)) if float(number).is_integer() else str(number)


def check_settings(instance: Any, owner: str = "", names: Iterable[str] | None = None) -> None:
    """Check every setting field of a dataclass instance (or only ``names``),
    converting ints given for float fields; SettingError on the first bad one."""
    wanted = set(names) if names is not None else None
    types = field_types(type(instance))
    for field in dataclasses.fields(instance):
        info = setting_info(field)
        if info is None or (wanted is not None and field.name not in wanted):
            continue
        value = _converted(getattr(instance, field.name), types[field.name])
        object.__setattr__(instance, field.name, value)   # a frozen dataclass's too
        item = sequence_type(types[field.name])
        if item is not None and isinstance(value, (tuple, list)):
            for each in value:
                _check_kind(field.name, each, item, owner)
                check_value(field.name, each, {**info, "nullable": False}, owner)
            continue
        if item is not None and value is not None:
            # A string would pass as a sequence of its letters.
            raise SettingError(field.name, value, f"must be a sequence of {item.__name__}",
                               owner)
        kind, _ = scalar_type(types[field.name])
        if kind is not None:
            _check_kind(field.name, value, kind, owner)
        check_value(field.name, value, info, owner)


def _converted(value: Any, annotation: Any) -> Any:
    """An int given for a float, a str for a Path, a list for a tuple: the
    declared type, as a command line would have made it."""
    kind, _ = scalar_type(annotation)
    item = sequence_type(annotation)
    if item is not None and isinstance(value, (list, tuple)):
        converted = [_converted(each, item) for each in value]
        return tuple(converted) if typing.get_origin(_without_none(annotation)[0]) is tuple \
            else converted
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind is Path and isinstance(value, str):
        return Path(value)
    return value


def _check_kind(name: str, value: Any, kind: type, owner: str) -> None:
    if value is not None and not isinstance(value, kind) \
            and not (kind is float and isinstance(value, int) and not isinstance(value, bool)):
        raise SettingError(name, value, f"must be {'a path' if kind is Path else kind.__name__}",
                           owner)


def check_values(cls: type, values: Mapping[str, Any], owner: str = "") -> None:
    """Check a mapping of (some of) ``cls``'s setting fields without building
    an instance (for settings whose instance needs more, e.g. a dataset)."""
    by_name = {f.name: f for f in dataclasses.fields(cls)}
    for name, value in values.items():
        field = by_name.get(name)
        info = setting_info(field) if field is not None else None
        if info is None:
            known = ", ".join(n for n, f in by_name.items() if (setting_info(f) or {}).get("cli"))
            raise SettingError(name, value, f"no such setting (known: {known})", owner)
        check_value(name, value, info, owner)
