"""`awac inspect`: what recordings hold, as ``ros2 bag info`` and ``mcap info``
report it, for every format a source reads; writes nothing but an optional
trials.csv template.

Per recording: format, storage, compression, files, start and end (UTC),
duration, and per topic its name as recorded, type, message count and mean
rate. A recordings folder (one with trials.csv) adds which rows point to
which recordings, which of the spec's topics each row's recording lacks, and
what prepare would refuse in the table (its columns, times and labels, a trial
outside its recording's span).
A folder that is neither a recording nor a recordings folder is searched one
level deep for recordings.

``rate_hz`` of a topic is (count - 1) / (last - first), its messages' mean
rate between its own first and last message (null for fewer than two
messages or no time between them); exact for a regularly sampled topic (N
samples at f Hz span (N - 1) / f s), whatever else the recording holds.
``ros2 bag info`` reports no rate; ``mcap info`` reports the range
(count - 1) / D .. count / D over the whole file's duration D, so for a topic
spanning the recording ``rate_hz`` is the lower end of mcap's range. Bag
summaries time only the whole file, so a bag topic's own first and last come
from its files' indexes (`with_topic_spans`); where no index can be read (a
file-compressed bag) they are null and ``rate_hz`` is taken over the
recording's span, as mcap does (``rate_span`` says which: "topic" or
"recording").
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pandas as pd

from mocas_tools.errors import InputError
from mocas_tools.limits import check_csv_header
from mocas_tools.sources import (ReadOptions, RecordingInfo, TopicInfo, source_for, sources,
                                 topic_key)
from mocas_tools.sources.bag import BagSource
from mocas_tools.sources.csv_source import CsvSource
from mocas_tools.sources.summary import info_from_recording
from mocas_tools.spec import Spec, read_options
from mocas_tools.trial_times import describe_miss
from mocas_tools.trials import (TRIALS_CSV, read_trials_table, recording_parts, required_columns,
                                trial_labels)

NS = 1_000_000_000
TEMPLATE_COLUMNS = required_columns("workload")   # what prepare needs by default


def rate_hz(topic: TopicInfo) -> float | None:
    """(count - 1) / (last - first) in Hz; None below two messages or with no span."""
    if topic.count < 2 or topic.start_ns is None or topic.end_ns is None:
        return None
    span_ns = topic.end_ns - topic.start_ns
    return (topic.count - 1) * NS / span_ns if span_ns > 0 else None


# ---------------------------------------------------------------- per-topic spans of bags
#
# A bag's summary (MCAP Statistics, metadata.yaml) counts messages per topic but
# times only the whole file. A topic's own first and last message come cheaply
# from the storage files' indexes: MCAP MessageIndex records (a few bytes per
# message, read only for the chunks that can hold a channel's first or last
# message), or one aggregate query on a db3.

def _mcap_spans(path: Path) -> dict[str, tuple[int, int]] | None:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap.records import MessageIndex
    from mcap.stream_reader import StreamReader

    try:
        with open(path, "rb") as handle:
            summary = make_reader(handle).get_summary()
            if summary is None or not summary.chunk_indexes:
                return _mcap_spans_by_reading(handle)
            chunks: dict[int, list] = {}
            for chunk in summary.chunk_indexes:
                for channel_id in chunk.message_index_offsets:
                    chunks.setdefault(channel_id, []).append(chunk)
            spans: dict[str, tuple[int, int]] = {}
            for channel_id, held in chunks.items():
                # Only chunks that may hold the channel's first or last message.
                earliest_end = min(chunk.message_end_time for chunk in held)
                latest_start = max(chunk.message_start_time for chunk in held)
                times = []
                for chunk in held:
                    if (chunk.message_start_time > earliest_end
                            and chunk.message_end_time < latest_start):
                        continue
                    handle.seek(chunk.message_index_offsets[channel_id])
                    record = next(StreamReader(handle, skip_magic=True).records)
                    if not isinstance(record, MessageIndex):
                        return None
                    held_times = [time for time, _ in record.records]
                    if held_times and not (chunk.message_start_time <= min(held_times)
                                           and max(held_times) <= chunk.message_end_time):
                        return None  # a damaged index: its times are not its chunk's
                    times += held_times
                if not times:
                    continue
                topic = summary.channels[channel_id].topic
                first, last = spans.get(topic, (min(times), max(times)))
                spans[topic] = (min(first, *times), max(last, *times))
            return spans
    except (McapError, OSError, StopIteration, KeyError, ValueError):
        return None     # no usable index: the describe's times stand


def _mcap_spans_by_reading(handle) -> dict[str, tuple[int, int]]:
    """An MCAP without chunk indexes (unchunked, or no summary): its messages, in order."""
    from mcap.reader import make_reader

    handle.seek(0)
    spans: dict[str, tuple[int, int]] = {}
    for _, channel, message in make_reader(handle).iter_messages(log_time_order=False):
        first, last = spans.get(channel.topic, (message.log_time, message.log_time))
        spans[channel.topic] = (min(first, message.log_time), max(last, message.log_time))
    return spans


def _db3_spans(path: Path) -> dict[str, tuple[int, int]] | None:
    import sqlite3

    from mocas_tools.sources.db3_source import connect_read_only

    try:
        with connect_read_only(path) as connection:
            rows = connection.execute(
                "SELECT topics.name, MIN(messages.timestamp), MAX(messages.timestamp) "
                "FROM messages JOIN topics ON messages.topic_id = topics.id "
                "GROUP BY topics.id").fetchall()
    except (sqlite3.DatabaseError, UnicodeDecodeError):
        return None
    return {name: (int(first), int(last)) for name, first, last in rows
            if isinstance(first, int) and isinstance(last, int)}


def with_topic_spans(info: RecordingInfo) -> RecordingInfo:
    """Each bag topic's own first and last message time, from its files' indexes."""
    spans: dict[str, tuple[int, int]] = {}
    for file in map(Path, info.files):
        found = (_mcap_spans(file) if file.suffix == ".mcap" else
                 _db3_spans(file) if file.suffix == ".db3" else None)
        if found is None:
            # A compressed or unreadable file: no topic's own times are known, and the
            # summary's are the file's; rates fall back to the recording's span.
            for topic in info.topics:
                topic.start_ns = topic.end_ns = None
            return info
        for topic, (first, last) in found.items():
            known = spans.get(topic, (first, last))
            spans[topic] = (min(known[0], first), max(known[1], last))
    for topic in info.topics:
        if topic.name in spans:
            topic.start_ns, topic.end_ns = spans[topic.name]
    if spans and all(topic.name in spans for topic in info.topics if topic.count):
        # The first and last message, whatever duration convention a metadata.yaml used.
        info.start_ns = min(first for first, _ in spans.values())
        info.end_ns = max(last for _, last in spans.values())
    return info


def utc(time_ns: int | None) -> str | None:
    """ISO 8601 UTC to the nanosecond, as ``mcap info`` prints it."""
    if time_ns is None:
        return None
    seconds, nanoseconds = divmod(int(time_ns), NS)
    stamp = datetime.fromtimestamp(seconds, tz=UTC).strftime("%Y-%m-%dT%H:%M:%S")
    return f"{stamp}.{nanoseconds:09d}Z"


def recording_json(info: RecordingInfo) -> dict[str, Any]:
    """One recording's entry of the report."""
    document = info.to_json()
    document["start"], document["end"] = utc(info.start_ns), utc(info.end_ns)
    document["duration_s"] = (None if info.start_ns is None or info.end_ns is None
                              else (info.end_ns - info.start_ns) / NS)
    document["messages"] = sum(topic.count for topic in info.topics)
    document["topics"] = []
    for topic in info.topics:
        entry = {**topic.to_json(), "rate_hz": rate_hz(topic), "rate_span": "topic"}
        if entry["rate_hz"] is None and topic.start_ns is None and topic.count >= 2:
            # The topic's own times are unknown: over the recording, as mcap info does.
            entry["rate_hz"] = rate_hz(TopicInfo(topic.name, topic.type_name, topic.count,
                                                 info.start_ns, info.end_ns))
            entry["rate_span"] = "recording"
        document["topics"].append(entry)
    return document


@dataclass
class Report:
    """What `inspect_paths` found: ``{"recordings": [...], "folders": [...]}`` as JSON."""

    spec: Spec
    recordings: list[dict[str, Any]] = field(default_factory=list)
    folders: list[dict[str, Any]] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {"recordings": self.recordings, "folders": self.folders}

    def errors(self) -> list[str]:
        """Every recording that could not be read, or that a trials.csv row names and
        is missing; every spec topic a row's recording lacks that prepare would refuse
        it for; every trials.csv row prepare would refuse."""
        found = [entry["error"] for entry in self.recordings if entry.get("error")]
        found += [problem for folder in self.folders for item in folder["recordings"]
                  for problem in item["problems"]]
        found += [f"{folder['trials']}: row(s) {', '.join(map(str, item['rows']))} -> "
                  f"{item['recording']}: lacks {', '.join(item['fails'])} (on_missing = fail)"
                  for folder in self.folders for item in folder["recordings"] if item.get("fails")]
        found += [problem["problem"] if problem["row"] is None else
                  f"{folder['trials']}: row {problem['row']}: {problem['problem']}"
                  for folder in self.folders for problem in folder.get("problems", [])]
        return list(dict.fromkeys(found))

    def _describe(self, path: Path) -> RecordingInfo:
        source = source_for(path)
        options = read_options(self.spec.to_json())
        if source.name == CsvSource.name and options != ReadOptions():
            # A CSV recording is read as the spec lays it out (header rows, a
            # rate instead of a time column, sparse columns).
            return info_from_recording(source.read(path, None, options), "csv", "none")
        info = source.describe(path)
        return with_topic_spans(info) if source.name == BagSource.name else info

    def add(self, path: Path) -> dict[str, Any]:
        """Describe one recording (once), or record why it could not be."""
        for entry in self.recordings:
            if entry["path"] == str(path):
                return entry
        try:
            entry = recording_json(self._describe(path))
            entry["path"] = str(path)
        except InputError as err:
            entry = {"path": str(path), "format": None, "topics": [], "error": str(err)}
        self.recordings.append(entry)
        return entry


def _is_recording(path: Path) -> bool:
    return any(source.claims(path) for source in sources())


def _lacks(entries: list[dict[str, Any]], spec: Spec, namespace: str) -> list[str]:
    """The spec topics (inside the row's namespace) none of a row's recordings holds."""
    from mocas_tools.prepare import qualified

    present = {topic_key(topic["name"]) for entry in entries for topic in entry["topics"]}
    wanted = [qualified(namespace, topic) for topic in spec.topics()]
    return [topic for topic in wanted if topic_key(topic) not in present]


def _failing(lacks: list[str], spec: Spec, namespace: str) -> list[str]:
    """The lacking topics of modalities prepare refuses a recording without."""
    from mocas_tools.prepare import qualified

    required = {topic_key(qualified(namespace, topic)) for modality in spec.modalities
                if modality.on_missing == "fail" for topic in modality.topics}
    return [topic for topic in lacks if topic_key(topic) in required]


def trials_problems(folder: Path, path: Path, report: Report, label_rule="workload",
                    timezone: str | None = None) -> list[dict[str, Any]]:
    """What prepare would refuse in a trials table, before reading a message: the
    table itself (columns, types, times, labels: one problem, ``row`` None, as
    prepare words it) or, per row, a trial lying outside its recording's span."""
    try:
        table = read_trials_table(path, label_rule, timezone)
        trial_labels(table, label_rule)
    except InputError as err:
        return [{"row": None, "problem": str(err)}]
    described = {entry["path"]: entry for entry in report.recordings}
    problems = []
    for position, row in enumerate(table.itertuples()):
        entries = [described.get(str(folder / part)) for part in recording_parts(row.recording)]
        if any(entry is None or entry.get("error") or entry.get("start_ns") is None
               for entry in entries):
            continue   # a missing or unreadable recording is its own problem
        miss = describe_miss(min(entry["start_ns"] for entry in entries),
                             max(entry["end_ns"] for entry in entries),
                             int(row.start_ns), int(row.end_ns))
        if miss is not None:
            problems.append({"row": position + 2,
                             "problem": f"trial {row.participant}/{row.trial}: {miss}"})
    return problems


def inspect_folder(folder: Path, spec: Spec, report: Report, trials: Path | None = None,
                   label_rule="workload", timezone: str | None = None) -> None:
    """A recordings folder: its trials table's rows (trials.csv, or ``trials``), their
    recordings, what each lacks, and what prepare would refuse."""
    path = folder / TRIALS_CSV if trials is None else trials
    check_csv_header(path)
    try:
        table = pd.read_csv(path, dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: unreadable CSV ({' '.join(str(err).split())})") from err
    if "recording" not in table.columns:
        raise InputError(f"{path}: no recording column")
    recordings = []
    namespace = table["namespace"] if "namespace" in table.columns else ""
    for (cell, space), rows in table.assign(namespace=namespace).groupby(
            ["recording", "namespace"], sort=True):
        paths = [folder / part for part in recording_parts(cell)]
        entries = []
        for part in paths:
            entries.append(report.add(part) if part.exists() else
                           {"path": str(part), "topics": [],
                            "error": f"{part}: recording does not exist"})
        problems = [entry["error"] for entry in entries if entry.get("error")]
        lacks = None if problems else _lacks(entries, spec, space)
        recordings.append({"recording": cell, "namespace": space,
                           "rows": [int(row) + 2 for row in rows.index],
                           "paths": [str(part) for part in paths],
                           "lacks": lacks, "fails": _failing(lacks or [], spec, space),
                           "problems": problems})
    report.folders.append({"path": str(folder), "trials": str(path), "rows": len(table),
                           "spec": spec.name, "recordings": recordings,
                           "problems": trials_problems(folder, path, report, label_rule,
                                                       timezone)})


def inspect_paths(paths: list[Path | str], spec: Spec, trials: Path | str | None = None,
                  label_rule="workload", timezone: str | None = None) -> Report:
    """Every path: a recording, a recordings folder, or a folder of recordings.
    ``trials``: the trials table of the one folder given, in place of its trials.csv."""
    report = Report(spec)
    if trials is not None:
        if len(paths) != 1 or not Path(paths[0]).is_dir():
            raise InputError(f"--trials {trials}: give one recordings folder, the one its "
                             "recording paths are relative to")
        if not Path(trials).is_file():
            raise InputError(f"--trials {trials}: does not exist")
    for path in map(Path, paths):
        if not path.exists():
            raise InputError(f"{path}: does not exist")
        if not (path.is_file() or path.is_dir()):
            raise InputError(f"{path}: not a regular file or folder")
        if path.is_dir() and (trials is not None or (path / TRIALS_CSV).is_file()):
            inspect_folder(path, spec, report, None if trials is None else Path(trials),
                           label_rule, timezone)
        elif _is_recording(path) or path.is_file():
            report.add(path)
        else:
            found = sorted(child for child in path.iterdir() if _is_recording(child))
            if not found:
                raise InputError(f"{path}: holds no recording this toolkit reads (and no "
                                 f"{TRIALS_CSV})")
            for child in found:
                report.add(child)
    return report


# ---------------------------------------------------------------- text

def _decimal(time_ns: int) -> str:
    seconds, nanoseconds = divmod(int(time_ns), NS)
    return f"{seconds}.{nanoseconds:09d}"


def _rate(value: float | None) -> str:
    return "" if value is None else f"{value:.4g} Hz"


def render(report: Report) -> str:
    """The report as text, one block per recording, then per recordings folder."""
    lines: list[str] = []
    for entry in report.recordings:
        lines.append(f"Path:        {entry['path']}")
        if entry.get("error"):
            lines += [f"Error:       {entry['error']}", ""]
            continue
        detail = ", ".join(f"{key} {entry[key]}" for key in ("storage", "compression")
                           if entry.get(key))
        lines.append(f"Format:      {entry['format']}" + (f" ({detail})" if detail else ""))
        lines += [f"Files:       {name}" if i == 0 else f"             {name}"
                  for i, name in enumerate(entry["files"])]
        if entry.get("start"):
            lines.append(f"Start:       {entry['start']} ({_decimal(entry['start_ns'])})")
            lines.append(f"End:         {entry['end']} ({_decimal(entry['end_ns'])})")
            lines.append(f"Duration:    {entry['duration_s']:.3f} s")
        lines.append(f"Messages:    {entry['messages']}")
        lines.append(f"Topics:      {len(entry['topics'])}")
        width = max((len(topic["name"]) for topic in entry["topics"]), default=0)
        type_width = max((len(topic["type"] or "") for topic in entry["topics"]), default=0)
        for topic in entry["topics"]:
            lines.append(f"  {topic['name']:<{width}}  {topic['type'] or '-':<{type_width}}  "
                         f"{topic['count']:>8} msgs  {_rate(topic['rate_hz'])}".rstrip())
        lines += [f"Note:        {note}" for note in entry.get("notes", [])]
        lines.append("")
    for folder in report.folders:
        lines.append(f"Folder:      {folder['path']} ({folder['rows']} row(s) in {TRIALS_CSV}, "
                     f"spec {folder['spec']})")
        for item in folder["recordings"]:
            rows = ", ".join(map(str, item["rows"]))
            state = ("; ".join(item["problems"]) if item["problems"] else
                     "lacks " + ", ".join(item["lacks"]) if item["lacks"] else
                     "every spec topic present")
            space = f" (namespace {item['namespace']})" if item["namespace"] else ""
            lines.append(f"  row(s) {rows} -> {item['recording']}{space}: {state}")
        lines += _problem_lines(folder.get("problems", []))
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


# How many of a table's problems the text report lists (the JSON has them all).
SHOWN_PROBLEMS = 10


def _problem_lines(problems: list[dict[str, Any]]) -> list[str]:
    if not problems:
        return []
    lines = [f"  {len(problems)} problem(s) prepare would refuse:"]
    lines += [f"    {problem['problem']}" if problem["row"] is None else
              f"    row {problem['row']}: {problem['problem']}"
              for problem in problems[:SHOWN_PROBLEMS]]
    if len(problems) > SHOWN_PROBLEMS:
        lines.append(f"    ... and {len(problems) - SHOWN_PROBLEMS} more (--json lists them all)")
    return lines


def render_json(report: Report) -> str:
    return json.dumps(report.to_json(), indent=2) + "\n"


# ---------------------------------------------------------------- trials template

def write_trials_template(report: Report, file: Path | str, markers=None) -> Path:
    """A trials.csv to fill in: one row per recording found, with its start and end;
    with ``markers`` (a `mocas_tools.sources.markers.MarkerChoice`) one row per
    interval its marker stream marks, numbered in ``trial``, its label in ``marker``.

    Recording paths are written relative to the file's folder (trials.csv's
    convention), so the file belongs in the folder that holds the recordings.
    """
    file = Path(file)
    if file.exists():
        raise InputError(f"{file}: exists; the template is written only to a new file")
    base = file.resolve().parent
    rows = []
    for entry in report.recordings:
        if entry.get("error") or entry.get("start_ns") is None:
            continue
        try:
            relative = Path(entry["path"]).resolve().relative_to(base)
        except ValueError as err:
            raise InputError(f"{entry['path']}: not inside {base} (trials.csv names its "
                             "recordings relative to its own folder)") from err
        if markers is None:
            rows.append({"participant": "", "trial": "", "recording": relative.as_posix(),
                         "start_ns": entry["start_ns"], "end_ns": entry["end_ns"],
                         "workload": ""})
            continue
        from mocas_tools.sources.markers import recording_intervals

        rows += [{"participant": "", "trial": index, "recording": relative.as_posix(),
                  "start_ns": interval.start_ns, "end_ns": interval.end_ns, "workload": "",
                  "marker": interval.label}
                 for index, interval in enumerate(recording_intervals(entry["path"], markers),
                                                  start=1)]
    if not rows:
        raise InputError("no readable recording with a start and end to write a template for")
    columns = TEMPLATE_COLUMNS if markers is None else [*TEMPLATE_COLUMNS, "marker"]
    pd.DataFrame(rows, columns=columns).to_csv(file, index=False)
    return file
