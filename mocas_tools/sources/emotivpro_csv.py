"""EmotivPRO CSV exports of an Emotiv Insight recording, read as the topics the
MOCAS ROS2 Emotiv driver publishes.

The layout (Emotiv's "EmotivPRO v3.0 > Exported data files > CSV files"):
line 1 is metadata, comma-separated ``key:value`` pairs (``title``, ``start
timestamp``, ``stop timestamp``, ``headset type``, ``headset serial``,
``headset firmware``, ``channels``, ``sampling rate`` (per stream, as in
``eeg_128;mot_32;pm_0.1;pow_8``), ``samples``, ``version``); line 2 the column
names; then one row per time stamp. ``Timestamp`` is unix seconds. Streams of
different rates share the rows, so a slower stream's columns are blank on
most rows: each stream here is read on its own, its samples being the rows
where its columns hold values, at those rows' times (a blank is not a gap).

Topics and their elements, in the MOCAS order:

- ``eeg`` (8): EEG.Counter, EEG.Interpolated, EEG.AF3, EEG.T7, EEG.Pz,
  EEG.T8, EEG.AF4, EEG.RawCq (the five sensors are required; the other three
  are NaN when the export lacks them);
- ``pow`` (25): POW.<sensor>.<band> for each of AF3, T7, Pz, T8, AF4 the bands
  Theta, Alpha, BetaL, BetaH, Gamma (channel-major);
- ``met`` (7): the performance metrics' scaled values (0..1, what the Cortex
  ``met`` stream and so the driver carry): PM.Engagement.Scaled,
  PM.Excitement.Scaled, PM.LongTermExcitement, PM.Stress.Scaled,
  PM.Relaxation.Scaled, PM.Interest.Scaled, PM.Focus.Scaled (also read as
  PM.Attention.Scaled, its newer name, and with a MET. prefix for PM.).

A topic is present when all its required columns are; an export holding only
some of them is an error naming the missing ones (when the topic is wanted).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from mocas_tools.decode import FLOAT32_MULTI_ARRAY
from mocas_tools.errors import InputError
from mocas_tools.limits import finite_float32, shown
from mocas_tools.sources.csv_source import parse_time_ns
from mocas_tools.sources import DecodedTopic, ReadOptions, Recording, RecordingInfo, wanted_keys

PREFIX = "biosensors/emotiv_insight/"
TIME_COLUMN = "Timestamp"
SENSORS = ("AF3", "T7", "Pz", "T8", "AF4")
BANDS = ("Theta", "Alpha", "BetaL", "BetaH", "Gamma")


@dataclass(frozen=True)
class Element:
    names: tuple[str, ...]      # the export's column name, then accepted aliases
    required: bool = True


@dataclass(frozen=True)
class Stream:
    topic: str
    elements: tuple[Element, ...]


def _metric(name: str, *aliases: str) -> Element:
    names = [f"PM.{n}" for n in (name, *aliases)]
    return Element(tuple(names + ["MET." + n[3:] for n in names]))


STREAMS = (
    Stream(PREFIX + "eeg", (Element(("EEG.Counter",), False), Element(("EEG.Interpolated",), False),
                            *(Element((f"EEG.{sensor}",)) for sensor in SENSORS),
                            Element(("EEG.RawCq",), False))),
    Stream(PREFIX + "pow", tuple(Element((f"POW.{sensor}.{band}",))
                                 for sensor in SENSORS for band in BANDS)),
    Stream(PREFIX + "met", (_metric("Engagement.Scaled"), _metric("Excitement.Scaled"),
                            _metric("LongTermExcitement"), _metric("Stress.Scaled"),
                            _metric("Relaxation.Scaled"), _metric("Interest.Scaled"),
                            _metric("Focus.Scaled", "Attention.Scaled"))),
)


def parse_metadata(line: str) -> dict[str, str]:
    """Line 1, ``key1:value1, key2:value2, ...``, as a dict (keys lower-case)."""
    metadata = {}
    for pair in line.split(","):
        key, colon, value = pair.partition(":")
        if colon and key.strip():
            metadata[key.strip().lower()] = value.strip()
    return metadata


def stream_rates(metadata: dict[str, str]) -> dict[str, float]:
    """``sampling rate:eeg_128;mot_32;pm_0.1`` as {"eeg": 128.0, ...} (what it declares)."""
    rates = {}
    for part in metadata.get("sampling rate", "").split(";"):
        name, _, rate = part.strip().rpartition("_")
        try:
            rates[name or "eeg"] = float(rate)
        except ValueError:
            continue
    return rates


def _head(path: Path) -> tuple[str, str]:
    try:
        with open(path, encoding="utf-8-sig", newline="") as handle:
            first, second = handle.readline(), handle.readline()
    except UnicodeDecodeError as err:
        raise InputError(f"{path}: not a text file ({err.reason} at byte {err.start})") from err
    except OSError as err:
        raise InputError(f"{path}: cannot read ({err.strerror})") from err
    return first.strip(), second.strip()


def _header_cells(line: str) -> list[str]:
    return [cell.strip().strip('"') for cell in line.split(",")]


def is_emotivpro_csv(path: Path) -> bool:
    """A .csv whose line 1 is ``key:value`` metadata and line 2 a header with
    Timestamp and EEG.* columns."""
    path = Path(path)
    if not (path.is_file() and path.suffix.lower() == ".csv"):
        return False
    try:
        first, second = _head(path)
    except InputError:
        return False
    header = _header_cells(second)
    return (":" in first and TIME_COLUMN in header
            and any(cell.startswith("EEG.") for cell in header))


def _resolve(stream: Stream, header: list[str]) -> tuple[list[str | None], list[str]]:
    """Per element the export's column (None where absent), and the required ones missing."""
    present = set(header)
    columns, missing = [], []
    for element in stream.elements:
        found = next((name for name in element.names if name in present), None)
        columns.append(found)
        if found is None and element.required:
            missing.append(element.names[0])
    return columns, missing


def header_of(path: Path) -> tuple[dict[str, str], list[str]]:
    """(metadata, column names) of an EmotivPRO CSV."""
    first, second = _head(path)
    header = _header_cells(second)
    if ":" not in first or TIME_COLUMN not in header:
        raise InputError(f"{path}: not an EmotivPRO CSV (line 1 must be its key:value metadata, "
                         f"line 2 a header with {TIME_COLUMN})")
    return parse_metadata(first), header


def read_emotivpro_csv(path: Path | str, topics: Iterable[str] | None = None
                       ) -> dict[str, DecodedTopic]:
    """The export's eeg, pow and met streams as their MOCAS topics (only ``topics`` when given)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: recording does not exist")
    metadata, header = header_of(path)
    wanted = wanted_keys(topics)
    plans = []
    for stream in STREAMS:
        if wanted is not None and stream.topic not in wanted:
            continue
        columns, missing = _resolve(stream, header)
        if len(missing) == len([e for e in stream.elements if e.required]):
            continue        # none of it: the export does not hold this stream
        if missing:
            raise InputError(f"{path}: {stream.topic} needs column(s) {', '.join(missing)}, "
                             f"absent from the export (headset type "
                             f"{metadata.get('headset type', 'unknown')})")
        plans.append((stream, columns))
    if not plans:
        return {}
    used = sorted({c for _, columns in plans for c in columns if c is not None})
    try:
        frame = pd.read_csv(path, skiprows=1, usecols=[TIME_COLUMN, *used],
                            dtype={TIME_COLUMN: str, **dict.fromkeys(used, np.float64)},
                            encoding="utf-8-sig",
                            skipinitialspace=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: unreadable CSV ({' '.join(str(err).split())})") from err
    except ValueError as err:    # a column read as numbers holding text
        raise InputError(f"{path}: {_first_non_number(path, used)}") from err
    result = {}
    for stream, columns in plans:
        required = [c for c, e in zip(columns, stream.elements) if e.required]
        values = frame[required].to_numpy(dtype=np.float64)
        rows = np.flatnonzero(~np.isnan(values).all(axis=1))
        stamps = frame[TIME_COLUMN].iloc[rows]
        if stamps.isna().any():
            row = int(rows[np.argmax(stamps.isna().to_numpy())])
            raise InputError(f"{path}: row {row + 3}: no {TIME_COLUMN}")
        times = parse_time_ns(stamps.reset_index(drop=True), "s",
                              f"{path}: column {TIME_COLUMN}", first_row=3) if len(rows) else (
            np.zeros(0, np.int64))
        _check_times(np.asarray(times, np.int64), rows, path)
        out = np.full((len(rows), len(columns)), np.nan, dtype=np.float32)
        for index, column in enumerate(columns):
            if column is not None:
                out[:, index] = finite_float32(frame[column].to_numpy(dtype=np.float64)[rows],
                                               str(path), f"column {shown(column)}")
        result[stream.topic] = DecodedTopic(stream.topic, np.asarray(times, np.int64), out,
                                            FLOAT32_MULTI_ARRAY)
    return result


def _check_times(times: np.ndarray, rows: np.ndarray, path: Path) -> None:
    """An export's rows are in time order, in unix seconds: a negative or decreasing
    Timestamp is damage, refused (not sorted into place)."""
    bad = np.flatnonzero(times < 0)
    if len(bad):
        raise InputError(f"{path}: row {int(rows[bad[0]]) + 3}: {TIME_COLUMN} "
                         f"{times[bad[0]] / 1e9:g} s is negative (unix seconds)")
    back = np.flatnonzero(np.diff(times) < 0)
    if len(back):
        raise InputError(f"{path}: row {int(rows[back[0] + 1]) + 3}: {TIME_COLUMN} goes back in "
                         "time (the export's rows are in time order)")


def _first_non_number(path: Path, columns: list[str]) -> str:
    """Where a value column holds text (only on failure: re-read as text)."""
    frame = pd.read_csv(path, skiprows=1, usecols=columns, dtype=str, keep_default_na=False,
                        encoding="utf-8-sig", skipinitialspace=True)
    for column in columns:
        cells = frame[column].str.strip()
        numbers = pd.to_numeric(cells.replace("", np.nan), errors="coerce")
        bad = numbers.isna() & (cells != "")
        if bad.any():
            row = int(np.argmax(bad.to_numpy()))
            return f"row {row + 3}: column {column}: {shown(cells.iloc[row])} is not a number"
    return "a value column holds something that is not a number"


class EmotivProSource:
    """An EmotivPRO CSV export behind the reader protocol."""

    name = "emotivpro-csv"

    def claims(self, path: Path) -> bool:
        return is_emotivpro_csv(path)

    def read(self, path: Path, topics, options: ReadOptions) -> Recording:
        metadata, header = header_of(path)
        available = [stream.topic for stream in STREAMS if not _resolve(stream, header)[1]]
        return Recording(path, self.name, read_emotivpro_csv(path, topics), available,
                         [str(path)], notes=_notes(metadata))

    def files(self, path: Path) -> list[Path]:
        return [path]

    def describe(self, path: Path) -> RecordingInfo:
        from mocas_tools.sources.summary import info_from_recording

        return info_from_recording(self.read(path, None, ReadOptions()), "csv", "none")


def _notes(metadata: dict[str, str]) -> list[str]:
    notes = []
    if metadata.get("headset type"):
        notes.append(f"headset {metadata['headset type']}")
    rates = stream_rates(metadata)
    if rates:
        notes.append("declared rates: " + ", ".join(f"{name} {rate:g} Hz"
                                                    for name, rate in rates.items()))
    return notes
