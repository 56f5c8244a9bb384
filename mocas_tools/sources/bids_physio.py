"""BIDS physiological and other continuous recordings: ``*_physio.tsv.gz``
(and ``*_stim.tsv.gz``), with their JSON sidecar, the run's
``*_events.tsv`` and the session's ``*_scans.tsv``.

Per the BIDS specification ("Physiological and other continuous
recordings"): the .tsv.gz is tab-separated numbers without a header row; its
sidecar gives ``SamplingFrequency`` (Hz), ``StartTime`` (s, of the first
sample relative to the start of the run's data file, e.g. the first volume
of its bold: may be negative) and ``Columns`` (one name per column). The
sidecar is found by BIDS's inheritance principle: ``<same name>.json``
beside the file, or a ``*_physio.json`` (``*_stim.json``) in a folder up to
the dataset root whose entities are all the file's, the nearer one's keys
winning. A file without any is refused.

Each column is one topic named as ``Columns`` names it (a spec names them
through ``columns``), type ``bids/physio`` (``bids/stim``); ``n/a`` is NaN.
The run's ``events.tsv`` (``onset``, ``duration`` in s from the same run
start; ``trial_type``, else ``value``, as the label) is a marker stream
``events`` (type ``bids/events``). It is found by the same inheritance: the
nearest ``*_events.tsv`` whose entities are all the physio file's but
``recording-`` (so every ``recording-<label>`` file of a run shares it, and a
dataset's ``task-x_events.tsv`` serves the runs of task x without their own).
Rows out of onset order are taken in onset order, with a note naming the
first.

Times: the run's start is the ``acq_time`` that the subject's (session's)
``*_scans.tsv`` gives the run's data file (the row whose file name begins
with the physio file's entities less ``recording-``); sample i is at
acq_time + StartTime + i / SamplingFrequency, an event at acq_time + onset.
``acq_time`` without a zone is read as UTC (BIDS writes local time or
shifted dates for anonymity); without a scans.tsv row the times count from
the run's start (0), with a note.
"""

from __future__ import annotations

import gzip
import io
import re
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mocas_tools.errors import InputError
from mocas_tools.limits import (DECOMPRESSION_ERRORS, check_rate, finite_float32, read_bounded,
                                read_json, seconds_to_ns, shown)
from mocas_tools.sources import DecodedTopic, ReadOptions, Recording, RecordingInfo, wanted_keys
from mocas_tools.sources.csv_source import sample_times_ns
from mocas_tools.sources.markers import MarkerStream, marker_topic

SUFFIXES = ("_physio.tsv.gz", "_stim.tsv.gz")
EVENTS = "events"
NS = 1_000_000_000


def _suffix(path: Path) -> str | None:
    return next((s for s in SUFFIXES if path.name.endswith(s)), None)


def _entities(stem: str) -> tuple[dict[str, str], str]:
    """``sub-01_task-rest_recording-card_physio`` as ({sub: 01, ...}, "physio")."""
    parts = stem.split("_")
    entities = {}
    for part in parts[:-1]:
        key, dash, value = part.partition("-")
        if dash:
            entities[key] = value
    return entities, parts[-1]


def _dataset_root(path: Path) -> Path:
    for folder in path.parents:
        if (folder / "dataset_description.json").is_file():
            return folder
    return path.parent


def _inherited(path: Path, suffix: str, extension: str, entities: dict[str, str]) -> list[Path]:
    """The ``*_<suffix><extension>`` files that apply to ``path`` by BIDS's inheritance
    principle (in its folder or one above it up to the dataset root, their entities all
    among ``entities``), farthest first."""
    root = _dataset_root(path)
    found = []
    folder = path.parent
    while True:
        for candidate in sorted(folder.glob(f"*_{suffix}{extension}")):
            theirs, their_suffix = _entities(candidate.name[:-len(extension)])
            if their_suffix == suffix and all(entities.get(k) == v for k, v in theirs.items()):
                found.append(candidate)
        if folder == root or folder.parent == folder:
            break
        folder = folder.parent
    # Nearer folders override farther ones; within a folder, more entities are nearer.
    return sorted(found, key=lambda p: (len(p.parents), len(p.name.split("_"))))


def find_sidecars(path: Path) -> list[Path]:
    """The JSON sidecars that apply to ``path``, farthest first (BIDS inheritance)."""
    entities, suffix = _entities(path.name[:-len(".tsv.gz")])
    return _inherited(path, suffix, ".json", entities)


def sidecar(path: Path) -> dict[str, Any]:
    """The merged sidecar, checked for the keys the file needs."""
    files = find_sidecars(path)
    if not files:
        raise InputError(f"{path}: no JSON sidecar ({path.name[:-len('.tsv.gz')]}.json, or one "
                         "it inherits): SamplingFrequency, StartTime and Columns are required")
    merged: dict[str, Any] = {}
    for file in files:
        document = read_json(file, "the JSON sidecar")
        if not isinstance(document, dict):
            raise InputError(f"{file}: not a JSON object")
        merged.update(document)
    where = files[-1]
    rate = merged.get("SamplingFrequency")
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not rate > 0:
        raise InputError(f"{where}: SamplingFrequency must be a positive number of Hz, "
                         f"got {shown(rate)}")
    check_rate(rate, str(where), "SamplingFrequency")
    start = merged.get("StartTime")
    if isinstance(start, bool) or not isinstance(start, int | float):
        raise InputError(f"{where}: StartTime must be a number of seconds, got {shown(start)}")
    seconds_to_ns(start, str(where), "StartTime")  # NaN, inf and past int64 ns refused
    columns = merged.get("Columns")
    if (not isinstance(columns, list) or not columns
            or not all(isinstance(c, str) and c for c in columns)):
        raise InputError(f"{where}: Columns must be a list of column names, got {shown(columns)}")
    if len(set(columns)) != len(columns):
        seen: set[str] = set()
        twice = next(name for name in columns if name in seen or seen.add(name))
        raise InputError(f"{where}: Columns names a column twice ({shown(twice)})")
    merged["_where"] = str(where)
    return merged


def _run_prefix(path: Path) -> str:
    """The run's entities: the file name less ``_recording-<label>`` and its suffix."""
    stem = path.name[:-len(_suffix(path) or ".tsv.gz")]
    return re.sub(r"_recording-[A-Za-z0-9]+", "", stem)


def scans_files(path: Path) -> list[Path]:
    """The ``*_scans.tsv`` that can time the run: its session's and its subject's (names
    only)."""
    return [scans for folder in (path.parent.parent, path.parent)
            for scans in sorted(folder.glob("*_scans.tsv"))]


def _acq_time_ns(path: Path) -> tuple[int | None, str]:
    """The run's acq_time from the scans.tsv of its session or subject, as unix ns
    (and where it says so)."""
    prefix = _run_prefix(path)
    for scans in scans_files(path):
        try:
            table = pd.read_csv(scans, sep="\t", dtype=str, keep_default_na=False)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError,
                OSError) as err:
            raise InputError(f"{scans}: unreadable TSV ({' '.join(str(err).split())})") from err
        if "filename" not in table.columns or "acq_time" not in table.columns:
            continue
        for name, acq in zip(table["filename"], table["acq_time"]):
            base = name.replace("\\", "/").rsplit("/", 1)[-1]
            if base.startswith(prefix + "_") and acq not in ("", "n/a"):
                try:
                    stamp = datetime.fromisoformat(acq.replace("Z", "+00:00"))
                except ValueError as err:
                    raise InputError(f"{scans}: acq_time {shown(acq)} of {name} is not an ISO "
                                     "date-time") from err
                if stamp.tzinfo is None:
                    stamp = stamp.replace(tzinfo=UTC)
                delta = stamp - datetime(1970, 1, 1, tzinfo=UTC)
                return ((delta.days * 86400 + delta.seconds) * NS
                        + delta.microseconds * 1000), f"{scans.name}: {name} at {acq}"
    return None, ""


def _read_table(path: Path, columns: list[str]) -> np.ndarray:
    try:
        with gzip.open(path, "rb") as handle:
            # pandas would decompress it whole: read within the limit first.
            text = read_bounded(handle, str(path), "the decompressed TSV")
        frame = pd.read_csv(io.BytesIO(text), sep="\t", header=None, dtype=str,
                            keep_default_na=False, encoding="utf-8")
    except pd.errors.EmptyDataError:
        return np.zeros((0, len(columns)))
    except (*DECOMPRESSION_ERRORS, UnicodeDecodeError, pd.errors.ParserError) as err:
        raise InputError(f"{path}: not a readable gzip-compressed TSV "
                         f"({' '.join(str(err).split())})") from err
    if frame.shape[1] != len(columns):
        raise InputError(f"{path}: rows hold {frame.shape[1]} values, the sidecar's Columns "
                         f"names {len(columns)}")
    cells = frame.apply(lambda column: column.str.strip())
    values = cells.apply(lambda column: pd.to_numeric(column.replace("n/a", "nan"),
                                                      errors="coerce"))
    bad = values.isna().to_numpy() & ~cells.isin(["n/a", "nan", "NaN"]).to_numpy()
    if bad.any():
        row, column = np.argwhere(bad)[0]
        raise InputError(f"{path}: row {row + 1}: column {columns[column]}: "
                         f"{shown(cells.iat[row, column])} is not a number")
    return values.to_numpy(dtype=np.float64)


def events_file(path: Path) -> Path | None:
    """The run's events.tsv: the nearest ``*_events.tsv`` that BIDS's inheritance gives
    the run (its entities all the physio file's but ``recording``; a dataset's
    ``task-x_events.tsv`` at its root serves every run of task x without its own)."""
    entities, _ = _entities(_run_prefix(path) + "_physio")
    found = [file for file in _inherited(path, "events", ".tsv", entities) if file.is_file()]
    return found[-1] if found else None


def read_events(path: Path, start_ns: int) -> tuple[MarkerStream | None, list[str]]:
    """The run's events.tsv as a marker stream (None when the run has none), and notes
    on it."""
    file = events_file(path)
    if file is None:
        return None, []
    try:
        table = pd.read_csv(file, sep="\t", dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError,
            OSError) as err:
        raise InputError(f"{file}: unreadable TSV ({' '.join(str(err).split())})") from err
    missing = [c for c in ("onset", "duration") if c not in table.columns]
    if missing:
        raise InputError(f"{file}: no {' or '.join(missing)} column (BIDS requires both)")
    onsets = pd.to_numeric(table["onset"], errors="coerce")
    if onsets.isna().any():
        row = int(np.argmax(onsets.isna().to_numpy()))
        raise InputError(f"{file}: row {row + 2}: onset {shown(table['onset'].iloc[row])} is not a "
                         "number of seconds")
    durations = pd.to_numeric(table["duration"].replace("n/a", "-1"), errors="coerce")
    if durations.isna().any():
        row = int(np.argmax(durations.isna().to_numpy()))
        raise InputError(f"{file}: row {row + 2}: duration {shown(table['duration'].iloc[row])} is "
                         "not a number of seconds or n/a")
    label = next((c for c in ("trial_type", "value") if c in table.columns), None)
    labels = table[label].tolist() if label else ["event"] * len(table)
    onset_ns = start_ns + seconds_to_ns(onsets.to_numpy(np.float64), str(file), "onset")
    duration_ns = np.where(durations < 0, -1, seconds_to_ns(
        durations.to_numpy(np.float64), str(file), "duration")).astype(np.int64)
    # BIDS asks for rows sorted by onset but does not require it: events are instants
    # with a label each, so their order is taken from their onsets (stable for ties).
    order = np.argsort(onset_ns, kind="stable")
    back = np.flatnonzero(np.diff(onset_ns) < 0)
    notes = [f"{file.name}: row {int(back[0]) + 3} goes back in onset ({len(back)} row(s)): "
             "the events are taken in onset order"] if len(back) else []
    return MarkerStream(EVENTS, onset_ns[order], [labels[i] for i in order],
                        duration_ns[order]), notes


def read_bids_physio(path: Path | str, topics=None) -> tuple[Recording, MarkerStream | None]:
    """The file's columns as topics (only ``topics`` when given), and the run's events."""
    path = Path(path)
    meta = sidecar(path)
    columns = list(meta["Columns"])
    acq_ns, acq_note = _acq_time_ns(path)
    notes = [f"sidecar {meta['_where']}"]
    notes.append(f"run start: {acq_note}" if acq_ns is not None else
                 "no scans.tsv acq_time for this run: times count from the run's start")
    run_start = acq_ns or 0
    start_ns = run_start + round(float(meta["StartTime"]) * NS)
    wanted = wanted_keys(topics)
    reading = [name for name in columns if wanted is None or name in wanted]
    values = _read_table(path, columns) if reading else np.zeros((0, len(columns)))
    times = sample_times_ns(start_ns, len(values), float(meta["SamplingFrequency"]),
                            str(path))
    kind = "bids/" + (_suffix(path) or "_physio")[1:].split(".")[0]
    values = finite_float32(values, str(path), "values")
    result = {name: DecodedTopic(name, times, values[:, [index]], kind)
              for index, name in enumerate(columns) if name in reading}
    events, event_notes = read_events(path, run_start)
    available = list(columns)
    if events is not None:
        available.append(EVENTS)
        notes += [f"events {events_file(path)}", *event_notes]
        if wanted is None or EVENTS in wanted:
            result[EVENTS] = marker_topic(events)
            result[EVENTS].type_name = "bids/events"
    files = [str(p) for p in BidsPhysioSource().files(path)]
    return Recording(path, "bids-physio", result, available, files, notes), events


class BidsPhysioSource:
    """A BIDS ``*_physio.tsv.gz`` (or ``*_stim.tsv.gz``) behind the reader protocol."""

    name = "bids-physio"

    def claims(self, path: Path) -> bool:
        return path.is_file() and _suffix(path) is not None

    def read(self, path: Path, topics, options: ReadOptions) -> Recording:
        return read_bids_physio(path, topics)[0]

    def files(self, path: Path) -> list[Path]:
        # The sidecars, events and scans.tsv say the times: they are part of the recording.
        events = [events_file(path)] if events_file(path) is not None else []
        return [path, *find_sidecars(path), *events, *scans_files(path)]

    def describe(self, path: Path) -> RecordingInfo:
        from mocas_tools.sources.summary import info_from_recording

        return info_from_recording(read_bids_physio(path)[0], "tsv.gz", "gzip")

    def markers(self, path: Path) -> dict[str, MarkerStream]:
        events = read_bids_physio(path, [])[1]
        return {} if events is None else {EVENTS: events}
