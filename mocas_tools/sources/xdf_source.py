"""XDF recordings (Lab Streaming Layer's LabRecorder), read by pyxdf: ``.xdf``,
or gzip-compressed as ``.xdfz`` / ``.xdf.gz``.

Each stream is one topic named by its StreamHeader ``name`` (a name that
occurs more than once gets ``-0``, ``-1``, ...): a numeric stream's samples
are (N, channel_count) values, channel k being element k (a spec names a
stream through ``columns`` and picks channels with ``elements``; the
channel labels of the header's ``desc`` are in ``awac inspect``'s notes).
String streams, and streams of type ``Markers``, are marker streams: a
topic of no values (one message per marker) whose labels (channel 0's
text) mark trials (`mocas_tools.sources.markers`). The type ``awac
inspect`` shows is ``xdf/<the stream's type>``.

Times: pyxdf.load_xdf's with its defaults, in ns: each sample's LSL time
stamp with the file's ClockOffset chunks applied (``synchronize_clocks``:
every stream on the clock of the computer that recorded; clock resets
handled), and a regular stream's stamps dejittered (``dejitter_timestamps``:
within each segment between breaks of a second or 500 samples, the
least-squares line through the stamps, so sample k is at a + k * b). An
irregular stream (``nominal_srate`` 0) keeps its own times. The note per
stream gives pyxdf's ``effective_srate``. That clock is LSL's
``local_clock``, seconds since an arbitrary point (usually the recorder's
boot), not unix time: the file header's ``datetime`` is only when recording
began, to the second and not tied to that clock, so no unix time is made up
from it. A trials table for an XDF recording gives its trials in this clock,
as the markers do.

Before pyxdf reads the file its chunk structure is walked
(`mocas_tools.sources.xdf_chunks`: pyxdf allocates by the lengths and counts
a file declares), and a gzip-compressed file is decompressed within
`mocas_tools.limits.MAX_DECODED_BYTES`. A chunk that does not hold what it
declares, and damage pyxdf reads on past (logging it), are a refusal naming
the file, unless ``--recover``: then pyxdf reads the chunks before the first
bad one, and the damage is noted.
"""

from __future__ import annotations

import gzip
import io
import logging
from collections.abc import Collection
from pathlib import Path
from typing import Any

import numpy as np

from mocas_tools.errors import InputError
from mocas_tools.limits import (DECOMPRESSION_ERRORS, finite_float32, read_bounded,
                                seconds_to_ns, shown)
from mocas_tools.sources import (DecodedTopic, ReadOptions, Recording, RecordingInfo,
                                 wanted_keys)
from mocas_tools.sources.markers import MarkerStream, marker_topic
from mocas_tools.sources.naming import unique_names

MAGIC = b"XDF:"


class _Damage(logging.Handler):
    """Collects what pyxdf logs as errors while it reads on past damage."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(" ".join(record.getMessage().split()))


def _field(info: dict[str, Any], key: str, default: str = "") -> str:
    value = info.get(key)
    if isinstance(value, list) and value and isinstance(value[0], str):
        return value[0]
    return default


def channel_labels(info: dict[str, Any]) -> list[str]:
    """The labels of ``desc/channels/channel`` (empty where the header has none)."""
    try:
        channels = info["desc"][0]["channels"][0]["channel"]
        return [_field(channel, "label") for channel in channels]
    except (KeyError, IndexError, TypeError):
        return []


def is_marker_stream(info: dict[str, Any]) -> bool:
    return (_field(info, "channel_format") == "string"
            or _field(info, "type").lower() == "markers")


def is_compressed(path: Path) -> bool:
    """An .xdfz or .xdf.gz: gzip-compressed XDF, which pyxdf reads as such."""
    return path.suffix.lower() == ".xdfz" or path.name.lower().endswith(".xdf.gz")


def load_streams(path: Path, recover: bool = False) -> tuple[list[dict[str, Any]], list[str]]:
    """pyxdf's streams of the file (load_xdf's defaults: clocks synchronised, regular
    streams dejittered), and its damage (refused unless ``recover``)."""
    import pyxdf

    from mocas_tools.sources.xdf_chunks import Damage, intact_prefix, scan

    if is_compressed(path):
        try:
            with gzip.open(path, "rb") as compressed:
                handle = io.BytesIO(read_bounded(compressed, str(path), "the decompressed file"))
        except DECOMPRESSION_ERRORS as err:
            raise InputError(f"{path}: not a readable gzip file ({err})") from err
    else:
        try:
            handle = open(path, "rb")
        except OSError as err:
            raise InputError(f"{path}: cannot read ({err.strerror})") from err
    with handle:
        if handle.read(4) != MAGIC:
            raise InputError(f"{path}: not an XDF file (it does not start with {MAGIC!r})")
        found = []
        try:
            scan(handle, handle.seek(0, io.SEEK_END), str(path))
        except Damage as err:
            if not recover:
                raise InputError(f"{path}: corrupt or truncated XDF file ({err}); --recover "
                                 "reads the chunks before it") from None
            found.append(f"{err}: the chunks from it on are not read")
            handle = io.BytesIO(intact_prefix(handle, err.intact_end, str(path)))
        # pyxdf reads what was checked: the decompressed bytes, the intact chunks, the file.
        source = handle if isinstance(handle, io.BytesIO) else str(path)
        handle.seek(0)
        streams, damage = _load(pyxdf, path, source)
    if damage and not recover:
        raise InputError(f"{path}: corrupt or truncated XDF file ({damage[0]}); "
                         "--recover reads what pyxdf can")
    return streams, found + damage


def _load(pyxdf, path: Path, source) -> tuple[list[dict[str, Any]], list[str]]:
    """pyxdf's streams of ``source`` and the damage it logged."""
    damage = _Damage()
    logger = logging.getLogger("pyxdf.pyxdf")
    level = logger.level
    # Its warnings (e.g. "segments and clock-segments differ" for every stream
    # without clock offsets) are not the user's concern; its errors are damage.
    logger.setLevel(logging.ERROR)
    logger.addHandler(damage)
    try:
        # pyxdf's defaults, named: the times are those its users get.
        streams, _ = pyxdf.load_xdf(source, synchronize_clocks=True, handle_clock_resets=True,
                                    dejitter_timestamps=True)
    except Exception as err:  # pyxdf raises assorted errors (and MemoryError) for damage
        # the chunk scan let through, e.g. a header without the fields it parses
        raise InputError(f"{path}: corrupt or truncated XDF file "
                         f"({type(err).__name__}: {' '.join(str(err).split())})") from err
    finally:
        logger.removeHandler(damage)
        logger.setLevel(level)
    return streams, damage.messages


def _times_ns(stamps: np.ndarray, where: str) -> np.ndarray:
    return seconds_to_ns(stamps, where, "time stamp")


def _marker_label(sample: Any) -> str:
    value = sample[0] if isinstance(sample, (list, tuple, np.ndarray)) and len(sample) else sample
    if isinstance(value, (float, np.floating)) and float(value).is_integer():
        return str(int(value))
    return str(value)


def _marker_stream(name: str, stream: dict[str, Any], path: Path) -> MarkerStream:
    return MarkerStream(name, _times_ns(stream["time_stamps"], f"{path}: stream {shown(name)}"),
                        [_marker_label(sample) for sample in stream["time_series"]])


def _signal(name: str, stream: dict[str, Any], path: Path) -> DecodedTopic:
    info = stream["info"]
    values = np.asarray(stream["time_series"])
    # pyxdf has parsed channel_count and nominal_srate already (a bad one is refused).
    channels = int(_field(info, "channel_count", "0"))
    values = values.reshape(len(values), channels if len(values) == 0 else -1)
    where = f"{path}: stream {shown(name)}"
    return DecodedTopic(name, _times_ns(stream["time_stamps"], where),
                        finite_float32(values, where, "values"),
                        "xdf/" + (_field(info, "type") or "untyped"))


def _note(name: str, info: dict[str, Any]) -> str:
    labels = channel_labels(info)
    rate = float(_field(info, "nominal_srate", "0"))
    effective = info.get("effective_srate") or 0
    rate_text = ("irregular" if rate == 0 else f"nominal {rate:g} Hz"
                 + (f" (effective {float(effective):.6g} Hz)" if effective else ""))
    text = (f"stream {name}: {_field(info, 'channel_count', '?')} channel(s) "
            f"{_field(info, 'channel_format', '?')}, {rate_text}")
    return text + (f"; channels {', '.join(labels)}" if labels else "")


def read_xdf(path: Path | str, topics: Collection[str] | None = None,
             recover: bool = False) -> tuple[Recording, dict[str, MarkerStream]]:
    """The file's streams as topics (only ``topics`` when given), and its marker streams."""
    path = Path(path)
    streams, damage = load_streams(path, recover)
    wanted = wanted_keys(topics)
    names = unique_names([_field(s["info"], "name") or f"stream {s['info'].get('stream_id')}"
                          for s in streams])
    result, markers = {}, {}
    notes = ["times are the LSL clock (seconds since the recording computer's clock "
             "origin), not unix time"]
    for name, stream in zip(names, streams):
        info = stream["info"]
        notes.append(_note(name, info))
        if is_marker_stream(info):
            markers[name] = _marker_stream(name, stream, path)
            if wanted is None or name in wanted:
                topic = marker_topic(markers[name])
                topic.type_name = "xdf/" + (_field(info, "type") or "Markers")
                result[name] = topic
        elif wanted is None or name in wanted:
            result[name] = _signal(name, stream, path)
    notes += [f"damage read past (--recover): {message}" for message in damage[:3]]
    return Recording(path, "xdf", result, names, [str(path)], notes), markers


class XdfSource:
    """An .xdf file behind the reader protocol."""

    name = "xdf"

    def claims(self, path: Path) -> bool:
        return path.is_file() and (path.suffix.lower() == ".xdf" or is_compressed(path))

    def read(self, path: Path, topics, options: ReadOptions) -> Recording:
        return read_xdf(path, topics, options.recover)[0]

    def files(self, path: Path) -> list[Path]:
        return [path]

    def describe(self, path: Path) -> RecordingInfo:
        from mocas_tools.sources.summary import info_from_recording

        return info_from_recording(read_xdf(path)[0], "xdf",
                                   "gzip (file)" if is_compressed(path) else "none")

    def markers(self, path: Path) -> dict[str, MarkerStream]:
        return read_xdf(path)[1]
