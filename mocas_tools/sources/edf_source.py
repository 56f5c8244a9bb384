"""EDF, EDF+ and BDF(+) recordings (clinical systems, BioSemi, OpenBCI's BDF
export), read by pyedflib (the EDFlib reader).

Each signal is one topic named by its label (as pyedflib gives it: trailing
spaces dropped; a label that occurs more than once gets ``-0``, ``-1``, ...
appended, as MNE names them), of physical values (the header's digital to
physical scaling applied) at the signal's own rate: sample k of a signal is
at start + k / rate. The start is the header's start date and time (EDF+
adds a subsecond part), which EDF keeps as the recording site's clock
without a time zone: it is read as if UTC, so times are unix ns of that
wall-clock reading (a lab in another zone gives its trials in the same
convention). EDF+ annotations (onset, duration, text) are a marker stream
``EDF Annotations`` (a topic of no values, one message per annotation).
EDF+D and BDF+D (discontinuous: data records with gaps between them) are
read by edf_discontinuous (EDFlib does not read them, MNE reads them as if
continuous): each data record's samples at that record's own start, so a gap
between records stays a gap in the samples' times.

Types, as ``awac inspect`` shows them: ``edf/signal`` (``bdf/signal``) and
``edf/annotations``. A spec names signals by label through ``columns``.
"""

from __future__ import annotations

import ctypes
import os
import sys
from collections.abc import Collection, Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from mocas_tools.errors import InputError
from mocas_tools.limits import check_rate, finite_float32, seconds_to_ns, shown
from mocas_tools.sources import DecodedTopic, ReadOptions, Recording, RecordingInfo, wanted_keys
from mocas_tools.sources.csv_source import sample_times_ns
from mocas_tools.sources.edf_discontinuous import DiscontinuousEdf, is_discontinuous
from mocas_tools.sources.markers import MarkerStream, marker_topic
from mocas_tools.sources.naming import unique_names

SUFFIXES = (".edf", ".bdf")
ANNOTATIONS = "EDF Annotations"
NS = 1_000_000_000
# pyedflib's file types: EDF, EDF+, BDF, BDF+.
FILE_TYPES = {0: "EDF", 1: "EDF+", 2: "BDF", 3: "BDF+"}
# Characters of pyedflib's reason that a refusal shows.
REASON_CHARS = 200


def _reserved_field(path: Path) -> str:
    """The header's 44-byte reserved field (bytes 192..236): "EDF+C", "EDF+D", "BDF+C",
    ... in EDF+ and BDF+, "24BIT" or blank in BDF and EDF."""
    try:
        with open(path, "rb") as handle:
            header = handle.read(236)
    except OSError as err:
        raise InputError(f"{path}: cannot read ({err.strerror})") from err
    return header[192:236].decode("ascii", "replace").strip()


@contextmanager
def _c_stdout_silenced() -> Iterator[None]:
    """File descriptor 1 pointed at /dev/null while EDFlib opens a file: for some damage
    (a file shorter than its header declares) it prints its finding with C's printf
    before refusing, which would land in the middle of ``awac inspect --json``'s output.
    Its refusal itself comes back as the exception read below."""
    sys.stdout.flush()
    saved = os.dup(1)
    quiet = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(quiet, 1)
        yield
    finally:
        ctypes.CDLL(None).fflush(None)  # C's buffered output goes to /dev/null, not later
        os.dup2(saved, 1)
        os.close(saved)
        os.close(quiet)


def _open(path: Path) -> _EdfFile | DiscontinuousEdf:
    """The file by pyedflib, or an EDF+D/BDF+D one (which EDFlib refuses) by our own reader."""
    if is_discontinuous(_reserved_field(path)):
        return DiscontinuousEdf(path)
    return _EdfFile(path)


class _EdfFile:
    """An open EDF/BDF file: its header, signals and annotations."""

    def __init__(self, path: Path):
        import pyedflib

        self.path = path
        try:
            with _c_stdout_silenced():
                self.reader = pyedflib.EdfReader(str(path))
        except Exception as err:  # OSError for what EDFlib checks; others for what it lets by
            reason = " ".join(str(err).split())
            reason = reason.split(": ", 1)[-1] if reason.startswith(str(path)) else reason
            raise InputError(f"{path}: not a readable EDF/BDF file "
                             f"({(reason or type(err).__name__)[:REASON_CHARS]})") from err

    def _read(self, what: str, call):
        """``call()``'s result; EDFlib's error reading the data (the file changed or
        cut since it was opened) as a one-line refusal naming the file."""
        try:
            return call()
        except (OSError, ValueError, RuntimeError) as err:
            raise InputError(f"{self.path}: cannot read {what} "
                             f"({' '.join(str(err).split())[:REASON_CHARS]})") from err

    def __enter__(self) -> _EdfFile:
        return self

    def __exit__(self, *exc) -> None:
        self.reader.close()

    @property
    def file_type(self) -> str:
        return FILE_TYPES.get(self.reader.filetype, "EDF")

    def start_ns(self) -> int:
        start = self.reader.getStartdatetime().replace(microsecond=0)
        seconds = int(start.replace(tzinfo=UTC).timestamp())
        # EDFlib gives the subsecond part (EDF+'s first TAL, "+0.05") in units of 100 ns;
        # pyedflib's getStartdatetime divides it by 100 as if it were ns, so it is read here.
        return seconds * NS + int(self.reader.starttime_subsecond) * 100

    def signal_names(self) -> list[str]:
        return unique_names([label.strip() for label in self.reader.getSignalLabels()])

    def signal(self, index: int, name: str, start_ns: int) -> DecodedTopic:
        try:
            rate = float(self.reader.getSampleFrequency(index))
        except ZeroDivisionError:  # a data record duration of 0
            rate = float("inf")
        # Samples per record over the record duration.
        rate = check_rate(rate, str(self.path), f"signal {shown(name)}: sample rate")
        values = self._read(f"signal {shown(name)}", lambda: self.reader.readSignal(index))
        prefix = "bdf" if self.file_type.startswith("BDF") else "edf"
        # A physical range beyond float32's (e.g. 1e300) scales finite samples past it.
        values = finite_float32(values, str(self.path), f"signal {shown(name)}")
        return DecodedTopic(name, sample_times_ns(start_ns, len(values), rate, str(self.path)),
                            values[:, None], f"{prefix}/signal")

    def annotations(self, start_ns: int) -> MarkerStream | None:
        if not self.file_type.endswith("+"):
            return None
        onsets, durations, texts = self._read("the annotations", self.reader.readAnnotations)
        onset_ns = start_ns + seconds_to_ns(onsets, str(self.path), "annotation onset")
        # EDFlib gives -1 for an annotation without a duration.
        duration_ns = np.where(np.asarray(durations) < 0, -1, seconds_to_ns(
            durations, str(self.path), "annotation duration")).astype(np.int64)
        return MarkerStream(ANNOTATIONS, onset_ns, [str(text) for text in texts], duration_ns)


def read_edf(path: Path | str, topics: Collection[str] | None = None) -> Recording:
    """The file's signals (only ``topics`` when given) and its annotations."""
    path = Path(path)
    wanted = wanted_keys(topics)
    with _open(path) as edf:
        start = edf.start_ns()
        names = edf.signal_names()
        result = {name: edf.signal(index, name, start) for index, name in enumerate(names)
                  if wanted is None or name in wanted}
        annotations = edf.annotations(start)
        available = list(names)
        if annotations is not None:
            available.append(ANNOTATIONS)
            if wanted is None or ANNOTATIONS in wanted:
                result[ANNOTATIONS] = marker_topic(annotations)
                result[ANNOTATIONS].type_name = "edf/annotations"
        seconds, fraction = divmod(start, NS)
        clock = datetime.fromtimestamp(seconds, UTC).strftime("%Y-%m-%dT%H:%M:%S")
        notes = [f"{edf.file_type}; start {clock}.{fraction:09d} (the header's clock, "
                 "read as UTC)"]
        if isinstance(edf, DiscontinuousEdf):
            notes.append(edf.gaps_note())
    return Recording(path, "edf", result, available, [str(path)], notes)


class EdfSource:
    """An EDF/EDF+/BDF/BDF+ file behind the reader protocol."""

    name = "edf"

    def claims(self, path: Path) -> bool:
        return path.is_file() and path.suffix.lower() in SUFFIXES

    def read(self, path: Path, topics, options: ReadOptions) -> Recording:
        return read_edf(path, topics)

    def files(self, path: Path) -> list[Path]:
        return [path]

    def describe(self, path: Path) -> RecordingInfo:
        from mocas_tools.sources.summary import info_from_recording

        with _open(path) as edf:
            storage = edf.file_type
        return info_from_recording(read_edf(path), storage, "none")

    def markers(self, path: Path) -> dict[str, MarkerStream]:
        with _open(path) as edf:
            annotations = edf.annotations(edf.start_ns())
        return {} if annotations is None else {ANNOTATIONS: annotations}
