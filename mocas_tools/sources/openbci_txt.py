"""OpenBCI GUI recordings: the text file the GUI writes, ``OpenBCI-RAW-<date>.txt``.

Three layouts, told apart by their first lines (the GUI's DataWriterODF and
the sample recordings the GUI ships in ``data/EEG_Sample_Data``):

- GUI v5 on: ``%OpenBCI Raw EXG Data``, ``%Number of channels = N``,
  ``%Sample Rate = R Hz``, ``%Board = <class>``; then the column names
  (BrainFlow's: ``Sample Index``, ``EXG Channel 0`` .. ``EXG Channel N-1``,
  ``Accel Channel 0..2``, ``Other`` or ``Digital Channel k (Dnn)``, ``Analog
  Channel 0..2``, ``Timestamp``, ``Other`` or ``Marker Channel``,
  ``Timestamp (Formatted)``, varying by board and version) separated by
  ``", "``; then one row per sample, the last cell the formatted local time.
- GUI v4: the same with ``%OpenBCI Raw EEG Data`` on line 1; its names row
  may be a row of zeros in place of the names (as the GUI's own v4 sample
  recording has it).
- GUI v3 and before: ``%OpenBCI Raw EEG Data``, ``%Sample Rate = R Hz``,
  ``%First Column = SampleIndex`` and other %-lines, no names row: the sample
  index, the EEG channels, three accelerometer (aux) channels, and in later
  v3 files a formatted local time and a unix Timestamp in ms.

Where a file gives no names they are the v5 names the cells stand for:
``Sample Index``, ``EXG Channel k`` (``%Number of channels`` of them, else all
numeric cells but the index, three aux ones and the time columns), ``Accel
Channel 0..2``, then ``Other``; a cell of text (``12:00:53.329``) is
``Timestamp (Formatted)`` and a number of unix-time size (at least 10^9)
after the channels is ``Timestamp``. ``EXG`` values are microvolts as the GUI
scaled them.

Every numeric column except ``Sample Index`` and the time columns is one
topic named as its header (repeated names such as ``Other`` get ``-0``,
``-1``, ...; a spec names them through ``columns``), of type
``openbci/<the name's first word, lower case>`` (``openbci/exg``,
``openbci/accel``, ...). Times: sample i is at the first row's
``Timestamp`` (unix seconds, the computer's clock; a value of 10^11 and
more is milliseconds, as v3 and v4 write it) + i / the header's rate.
``Timestamp`` itself is when the computer received each packet, several
samples sharing one stamp and arriving in bursts, so it is no sample clock:
its repeats are expected, and where it goes back (the computer's clock set
back) or the rows' stamps run more than a second off the rate's times
(samples lost on the radio link) a note says so. ``Sample Index`` counts
0..255 and wraps (by board), so it says nothing of time. Without a
``Timestamp`` column the times start at 0. The GUI's ``Marker Channel``
(v5.1 on; 0 except where a marker was inserted) is a topic like the others
and also a marker stream of its non-zero rows, labelled by their value.

A row of another number of cells than the names row (a cut or merged line)
is refused, naming its line.
"""

from __future__ import annotations

import io
import re
from decimal import Decimal, DecimalException
from pathlib import Path

import numpy as np
import pandas as pd

from mocas_tools.errors import InputError
from mocas_tools.limits import MAX_LINE_CHARS, check_rate, finite_float32, shown
from mocas_tools.sources import DecodedTopic, ReadOptions, Recording, RecordingInfo, wanted_keys
from mocas_tools.sources.csv_source import sample_times_ns
from mocas_tools.sources.markers import MarkerStream
from mocas_tools.sources.naming import unique_names

FIRST_LINE = "%OpenBCI Raw EXG Data"
# GUI v4 and before (v5 renamed EEG to EXG).
FIRST_LINES = (FIRST_LINE, "%OpenBCI Raw EEG Data")
AUX_CHANNELS = 3
# A Timestamp cell of at least this is unix time (2001 on in s); of MS_STAMP on, ms.
UNIX_STAMP, MS_STAMP = 1e9, 1e11
NOT_SIGNALS = ("Sample Index", "Timestamp", "Timestamp (Formatted)")
MARKER_COLUMNS = ("Marker Channel",)
NS = 1_000_000_000


def _head(path: Path, lines: int = 64) -> list[str]:
    try:
        with open(path, encoding="utf-8-sig", newline="") as handle:
            head = []
            for number in range(1, lines + 1):
                # readline bounded: a file of one endless line is not read whole.
                line = handle.readline(MAX_LINE_CHARS + 1)
                if len(line) > MAX_LINE_CHARS:
                    raise InputError(f"{path}: line {number} is longer than "
                                     f"{MAX_LINE_CHARS} characters "
                                     "(mocas_tools.limits.MAX_LINE_CHARS)")
                if not line:
                    break
                head.append(line.rstrip("\r\n"))
            return head
    except UnicodeDecodeError as err:
        raise InputError(f"{path}: not a text file ({err.reason} at byte {err.start})") from err
    except OSError as err:
        raise InputError(f"{path}: cannot read ({err.strerror})") from err


def is_openbci_txt(path: Path) -> bool:
    """A .txt or .csv whose first line is the GUI's ``%OpenBCI Raw EXG Data`` (v5 on)
    or ``%OpenBCI Raw EEG Data`` (before)."""
    if not (path.is_file() and path.suffix.lower() in (".txt", ".csv")):
        return False
    try:
        head = _head(path, 1)
    except InputError:
        return False
    return bool(head) and head[0].strip() in FIRST_LINES


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _cells(line: str) -> list[str]:
    return [cell.strip() for cell in line.split(",")]


def _inferred_names(header: dict[str, str], cells: list[str], path: Path) -> list[str]:
    """The v5 names of a row of a file without names (GUI v3, v4's zeros row)."""
    numeric = [_is_number(cell) for cell in cells]
    stamps = [k for k in range(1, len(cells)) if numeric[k] and abs(float(cells[k])) >= UNIX_STAMP]
    channels_text = header.get("number of channels", "")
    signals = [k for k in range(1, len(cells)) if numeric[k] and k not in stamps[-1:]]
    if channels_text.isdigit():
        channels = int(channels_text)
        if not 0 < channels <= len(signals):
            raise InputError(f"{path}: a first sample of {len(cells)} cells cannot hold "
                             f"'%Number of channels = {shown(channels_text)}' and the index")
    else:
        channels = len(signals) - AUX_CHANNELS
        if channels <= 0:
            raise InputError(f"{path}: a first sample of {len(cells)} cells leaves no EXG "
                             f"channel beside the sample index and {AUX_CHANNELS} aux channels "
                             "(and no names row says otherwise)")
    names = ["Sample Index"]
    for index, signal in enumerate(signals):
        names.append(f"EXG Channel {index}" if index < channels else
                     f"Accel Channel {index - channels}" if index < channels + AUX_CHANNELS
                     else "Other")
    # Cells of text are the formatted time; the last unix-sized number is Timestamp.
    by_cell = dict(zip(signals, names[1:]))
    by_cell.update({k: "Timestamp" for k in stamps[-1:]})
    by_cell.update({k: "Timestamp (Formatted)" for k in range(1, len(cells)) if not numeric[k]})
    return ["Sample Index", *(by_cell[k] for k in range(1, len(cells)))]


def parse_header(path: Path) -> tuple[dict[str, str], list[str], int]:
    """(the ``%key = value`` lines, the column names, lines before the first sample)."""
    lines = _head(path)
    if not lines or lines[0].strip() not in FIRST_LINES:
        raise InputError(f"{path}: not an OpenBCI GUI recording (line 1 must be "
                         f"{FIRST_LINE!r} or, before GUI v5, {FIRST_LINES[1]!r})")
    header: dict[str, str] = {}
    row = 1
    while row < len(lines) and lines[row].startswith("%"):
        key, _, value = lines[row][1:].partition("=")
        header[key.strip().lower()] = value.strip()
        row += 1
    if row >= len(lines):
        raise InputError(f"{path}: no column names or samples after the %-header lines")
    columns = _cells(lines[row])
    if "EXG Channel 0" in columns:
        return header, columns, row + 1
    if not _is_number(columns[0]):
        raise InputError(f"{path}: line {row + 1} is not the GUI's column names (no "
                         "'EXG Channel 0') nor a sample")
    # GUI v4 (its %Board line tells it from v3) wrote a row of zeros where the names
    # belong: it is no sample.
    placeholder = "board" in header and all(_is_number(c) and float(c) == 0 for c in columns)
    first = row + 1 if placeholder else row
    if first >= len(lines):
        raise InputError(f"{path}: no samples after the %-header lines")
    return header, _inferred_names(header, _cells(lines[first]), path), first


def sample_rate(header: dict[str, str], path: Path) -> float:
    text = header.get("sample rate", "")
    match = re.fullmatch(r"([0-9]+(?:\.[0-9]*)?|\.[0-9]+)\s*(hz)?", text, re.IGNORECASE)
    rate = float(match.group(1)) if match else float("nan")
    if not np.isfinite(rate) or rate <= 0:
        raise InputError(f"{path}: '%Sample Rate = {shown(text)}' is not a positive rate in Hz")
    return check_rate(rate, str(path), "'%Sample Rate'")


def _check_widths(text: str, skip: int, width: int, path: Path) -> None:
    """Every sample line holds ``width`` cells: pandas would pad a short one with NaN
    (samples made up) or refuse a long one without saying which. Blank lines are
    skipped, as pandas skips them."""
    for number, line in enumerate(text.splitlines()[skip:], start=skip + 1):
        cells = line.count(",") + 1
        if cells != width and line.strip():
            raise InputError(f"{path}: line {number} holds {cells} cells, the column names "
                             f"{width} (a cut or merged line)")


def _rows(path: Path, skip: int, names: list[str], used: list[str]) -> pd.DataFrame:
    """The ``used`` columns of every sample row: numbers parsed by pandas' C reader
    (the time columns as text); on any doubt all as text, for `_numbers` to name the
    bad cell."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: cannot read ({err})") from err
    _check_widths(text, skip, len(names), path)

    def read(dtype) -> pd.DataFrame:
        return pd.read_csv(io.StringIO(text), skiprows=skip, header=None, names=names,
                           usecols=used, skipinitialspace=True, dtype=dtype,
                           keep_default_na=False, index_col=False)

    try:
        return read({name: (str if name in NOT_SIGNALS else np.float64) for name in used})
    except pd.errors.EmptyDataError:
        return pd.DataFrame(columns=used, dtype=str)
    except (ValueError, pd.errors.ParserError):
        pass
    try:
        return read(str)
    except (pd.errors.ParserError, ValueError) as err:
        raise InputError(f"{path}: unreadable rows ({' '.join(str(err).split())})") from err


def _numbers(frame: pd.DataFrame, column: str, path: Path, first_row: int) -> np.ndarray:
    if pd.api.types.is_numeric_dtype(frame[column]):
        return frame[column].to_numpy(dtype=np.float64)
    cells = frame[column].str.strip()
    values = pd.to_numeric(cells, errors="coerce")
    bad = values.isna() & ~cells.str.lower().isin(["", "nan"])
    if bad.any():
        row = int(np.argmax(bad.to_numpy()))
        raise InputError(f"{path}: line {first_row + row}: column {column}: "
                         f"{shown(cells.iloc[row])} is not a number")
    return values.to_numpy(dtype=np.float64)


def unix_ns(text: str, where: str) -> int:
    """A ``Timestamp`` cell as exact unix ns: decimal seconds, or Java's scientific form
    (the GUI prints doubles of 10^7 and above as ``1.613068917155E9``); a value of
    `MS_STAMP` and more is milliseconds (GUI v3 and v4)."""
    try:
        value = Decimal(text.strip())
        value = value * (NS // 1000 if abs(value) >= Decimal(MS_STAMP) else NS)
    except DecimalException:  # InvalidOperation for text, Overflow past Decimal's exponent
        value = Decimal("nan")
    # Compared before int(): 1e999999999 would be a billion-digit integer.
    if not value.is_finite() or abs(value) >= 2**62:
        raise InputError(f"{where}: {shown(text)} is not a unix time in seconds "
                         "or milliseconds")
    return int(value.to_integral_value())


def _stamp_notes(stamps: pd.Series, times: np.ndarray, skip: int, path: Path) -> list[str]:
    """What the Timestamp column says of the rows: where it goes back, and where its
    last stamp is more than a second off the rate's time of the last sample."""
    notes = []
    seconds = pd.to_numeric(stamps, errors="coerce").to_numpy(np.float64)
    seconds = np.where(np.abs(seconds) >= MS_STAMP, seconds / 1000, seconds)
    back = np.flatnonzero(np.diff(seconds) < 0)
    if len(back):
        notes.append(f"the Timestamp column goes back at line {skip + int(back[0]) + 2} "
                     f"({len(back)} time(s): the computer's clock set back?); sample times "
                     "follow the rate")
    last_ns = unix_ns(stamps.iloc[-1], f"{path}: line {skip + len(stamps)}: column Timestamp")
    drift = (last_ns - int(times[-1])) / NS
    if abs(drift) > 1:
        notes.append(f"the Timestamp column ends {drift:+.1f} s from the rate's time of "
                     "the last sample (samples lost?)")
    return notes


def _topic_type(name: str) -> str:
    return "openbci/" + name.split(" ", 1)[0].lower()


def read_openbci_txt(path: Path | str, topics=None) -> Recording:
    """The recording's signal columns as topics (only ``topics`` when given)."""
    path = Path(path)
    header, columns, skip = parse_header(path)
    rate = sample_rate(header, path)
    names = unique_names(columns)
    kinds = {name: _topic_type(column) for name, column in zip(names, columns)}
    signals = [name for name, column in zip(names, columns) if column not in NOT_SIGNALS]
    wanted = wanted_keys(topics)
    reading = [name for name in signals if wanted is None or name in wanted]
    # The first column too, so a file of only the time columns still counts its rows.
    used = list(dict.fromkeys([names[0], *reading,
                               *(["Timestamp"] if "Timestamp" in names else [])]))
    frame = _rows(path, skip, names, used)
    notes = [f"board {header.get('board', 'unknown')}, {rate:g} Hz (the header's rate)"]
    if "EXG Channel 0" not in _cells(_head(path, skip)[-1]):
        notes.append("no column names (GUI v4 or before): the columns are named as GUI v5 "
                     "names them, from the first sample's cells")
    start_ns, stamps = 0, None
    if "Timestamp" in frame.columns and len(frame):
        stamps = frame["Timestamp"].str.strip()
        start_ns = unix_ns(stamps.iloc[0], f"{path}: line {skip + 1}: column Timestamp")
    else:
        notes.append("no Timestamp column: times start at 0")
    times = sample_times_ns(start_ns, len(frame), rate, str(path))
    if stamps is not None and len(frame) > 1:
        notes += _stamp_notes(stamps, times, skip, path)
    result = {}
    for name in reading:
        values = _numbers(frame, name, path, skip + 1)
        values = finite_float32(values, str(path), f"column {shown(name)}")
        result[name] = DecodedTopic(name, times, values[:, None], kinds[name])
    return Recording(path, "openbci-txt", result, signals, [str(path)], notes)


def read_markers(path: Path | str) -> dict[str, MarkerStream]:
    """The GUI's marker column (``Marker Channel``, v5.1 on: BrainFlow's inserted markers,
    0 between them) as a marker stream of its non-zero rows, labelled by their value."""
    path = Path(path)
    _, columns, _ = parse_header(path)
    names = unique_names(columns)
    column = next((name for name in names if name in MARKER_COLUMNS), None)
    if column is None:
        return {}
    topic = read_openbci_txt(path, [column]).topics[column]
    values = topic.values[:, 0].astype(np.float64)
    marked = np.flatnonzero(np.nan_to_num(values) != 0)
    labels = [f"{values[i]:g}" for i in marked]
    return {column: MarkerStream(column, topic.log_time_ns[marked], labels)}


class OpenBciSource:
    """An OpenBCI GUI text recording behind the reader protocol."""

    name = "openbci-txt"

    def claims(self, path: Path) -> bool:
        return is_openbci_txt(path)

    def read(self, path: Path, topics, options: ReadOptions) -> Recording:
        return read_openbci_txt(path, topics)

    def files(self, path: Path) -> list[Path]:
        return [path]

    def describe(self, path: Path) -> RecordingInfo:
        from mocas_tools.sources.summary import info_from_recording

        return info_from_recording(read_openbci_txt(path), "text", "none")

    def markers(self, path: Path) -> dict[str, MarkerStream]:
        return read_markers(path)
