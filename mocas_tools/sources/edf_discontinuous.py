"""EDF+D and BDF+D recordings (discontinuous: data records with gaps between them),
read by the EDF+ specification (edfplus.info/specs/edfplus.html) with numpy.

Our own code because no reader here reads them with true times: EDFlib, which
pyedflib wraps, refuses them ("the file is discontinuous"), and MNE reads them
as if continuous, each sample after the first gap then at a wrong time. EDF,
EDF+C and BDF(+C) stay with pyedflib (edf_source).

The file is the 256-byte header, 256 bytes per signal of per-signal fields
(label, transducer, dimension, physical min/max, digital min/max, prefilter,
samples per data record, reserved), then its data records: per signal its
samples per record as little-endian int16 (BDF: 24-bit). Each data record
starts at the onset of its time-keeping TAL, the first TAL of the first
"EDF Annotations" signal in it, ``+<onset>\\x14\\x14\\x00`` (seconds after the
header's start); sample j of a signal in record r is at start + onset_r + j /
rate, so a gap between records stays a gap. Every other annotation (of that TAL
after its empty first one, of further TALs) is a marker at start + its onset.
Every field is checked, and the declared sizes against the file's length,
before anything is read; the records are memory-mapped, a signal read at a time.
"""

from __future__ import annotations

import re
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from mocas_tools.errors import InputError
from mocas_tools.limits import check_rate, finite_float32, seconds_to_ns, shown
from mocas_tools.sources import DecodedTopic
from mocas_tools.sources.csv_source import sample_times_ns
from mocas_tools.sources.markers import MarkerStream
from mocas_tools.sources.naming import unique_names

ANNOTATIONS = "EDF Annotations"
# What the annotation signal's label is in EDF+ and in BDF+.
ANNOTATION_LABELS = ("EDF Annotations", "BDF Annotations")
NS = 1_000_000_000
# The per-signal header fields, in order, and their widths.
SIGNAL_FIELDS = (("label", 16), ("transducer", 80), ("dimension", 8), ("physical_min", 8),
                 ("physical_max", 8), ("digital_min", 8), ("digital_max", 8),
                 ("prefilter", 80), ("samples_per_record", 8), ("reserved", 32))
# A TAL's onset and duration, as the specification writes them.
ONSET = re.compile(rb"[+-][0-9]+(\.[0-9]+)?")
DURATION = re.compile(rb"[0-9]+(\.[0-9]+)?")


def is_discontinuous(reserved: str) -> bool:
    """Whether a header's reserved field marks EDF+D or BDF+D."""
    return reserved.startswith(("EDF+D", "BDF+D"))


class DiscontinuousEdf:
    """An open EDF+D/BDF+D file: the interface of edf_source's pyedflib-backed file."""

    def __init__(self, path: Path):
        self.path = path
        try:
            size = path.stat().st_size
            with open(path, "rb") as handle:
                self._parse_header(handle, size)
        except OSError as err:
            raise InputError(f"{path}: cannot read ({err.strerror})") from err
        self._records = np.memmap(path, dtype=self._record_dtype, mode="r",
                                  offset=self._header_bytes, shape=(self._record_count,))
        self._onsets_ns, self._markers = self._time_keeping()

    # ------------------------------------------------------------- header

    def _refuse(self, what: str) -> InputError:
        return InputError(f"{self.path}: not a readable EDF+D file ({what})")

    def _number(self, text: bytes, what: str, kind=float):
        """A header field's number (``kind``: int or float), refused unless one, finite."""
        field = text.decode("ascii", "replace").strip()
        try:
            value = kind(field)
        except ValueError:
            raise self._refuse(f"{what} {shown(field)} is not a number") from None
        if not np.isfinite(value):
            raise self._refuse(f"{what} {shown(field)} is not finite")
        return value

    def _parse_header(self, handle, size: int) -> None:
        header = handle.read(256)
        if len(header) < 256:
            raise self._refuse(f"{size} bytes, shorter than the 256-byte header")
        reserved = header[192:236].decode("ascii", "replace")
        self.file_type = reserved[:5]
        self._sample_bytes = 3 if self.file_type.startswith("BDF") else 2
        self._start_ns = self._header_start(header[168:176], header[176:184])
        self._header_bytes = self._number(header[184:192], "header size", int)
        self._record_count = self._number(header[236:244], "number of data records", int)
        self.record_duration = self._number(header[244:252], "data record duration")
        signals = self._number(header[252:256], "number of signals", int)
        if not 1 <= signals or 256 * (signals + 1) > size:
            raise self._refuse(f"{signals} signals do not fit its {size} bytes")
        if self._header_bytes != 256 * (signals + 1):
            raise self._refuse(f"header size {self._header_bytes}, its {signals} signals "
                               f"make {256 * (signals + 1)}")
        if self._record_count < 1:
            raise self._refuse(f"number of data records {self._record_count}")
        if self.record_duration <= 0:
            raise self._refuse(f"data record duration {self.record_duration:g}")
        fields = handle.read(256 * signals)
        if len(fields) < 256 * signals:
            raise self._refuse("cut inside the signal headers")
        columns, offset = {}, 0
        for name, width in SIGNAL_FIELDS:
            columns[name] = [fields[offset + k * width:offset + (k + 1) * width]
                             for k in range(signals)]
            offset += width * signals
        self.labels = [label.decode("ascii", "replace").strip() for label in columns["label"]]
        self.samples_per_record = [self._number(text, f"signal {k}: samples per data record",
                                                int)
                                   for k, text in enumerate(columns["samples_per_record"])]
        if min(self.samples_per_record) < 1:
            raise self._refuse(f"samples per data record {min(self.samples_per_record)}")
        record_bytes = sum(self.samples_per_record) * self._sample_bytes
        if self._header_bytes + self._record_count * record_bytes != size:
            raise self._refuse(
                f"{self._record_count} data records of {record_bytes} bytes after a "
                f"{self._header_bytes}-byte header make "
                f"{self._header_bytes + self._record_count * record_bytes} bytes, the file "
                f"has {size}")
        self._annotation_signals = [k for k, label in enumerate(self.labels)
                                    if label in ANNOTATION_LABELS]
        if not self._annotation_signals:
            raise self._refuse("no EDF Annotations signal, which times its data records")
        digital_limit = 1 << (8 * self._sample_bytes - 1)
        self._scales: list[tuple[float, float]] = []
        for k in range(signals):
            physical = [self._number(columns[f"physical_{end}"][k],
                                     f"signal {k}: physical {end}imum") for end in ("min", "max")]
            digital = [self._number(columns[f"digital_{end}"][k],
                                    f"signal {k}: digital {end}imum", int)
                       for end in ("min", "max")]
            if k in self._annotation_signals:
                self._scales.append((1.0, 0.0))
                continue
            if physical[0] == physical[1]:
                raise self._refuse(f"signal {k}: physical minimum equals its maximum")
            if not -digital_limit <= digital[0] < digital[1] < digital_limit:
                raise self._refuse(f"signal {k}: digital range {digital[0]}..{digital[1]}")
            # The specification's linear map of [digital min, max] onto [physical min, max],
            # as EDFlib (pyedflib's reader) writes it: value = bitvalue * (offset + digital).
            bitvalue = (physical[1] - physical[0]) / (digital[1] - digital[0])
            self._scales.append((bitvalue, physical[1] / bitvalue - digital[1]))
        sample_type = "u1" if self._sample_bytes == 3 else "<i2"
        self._record_dtype = np.dtype([
            (f"s{k}", sample_type, (count * (3 if self._sample_bytes == 3 else 1),))
            if k not in self._annotation_signals else
            (f"s{k}", "u1", (count * self._sample_bytes,))
            for k, count in enumerate(self.samples_per_record)])

    def _header_start(self, date: bytes, time: bytes) -> int:
        """The header's start date and time (dd.mm.yy, hh.mm.ss), read as UTC, in unix ns."""
        text = (date + b" " + time).decode("ascii", "replace")
        match = re.fullmatch(r"(\d\d)\.(\d\d)\.(\d\d) (\d\d)\.(\d\d)\.(\d\d)", text)
        try:
            if match is None:
                raise ValueError
            day, month, year, hour, minute, second = (int(part) for part in match.groups())
            # The specification's clipping date: yy from 85 is 19yy, below is 20yy.
            start = datetime(year + (1900 if year >= 85 else 2000), month, day, hour, minute,
                             second, tzinfo=UTC)
        except ValueError:
            raise self._refuse(f"start {shown(text)} is not dd.mm.yy hh.mm.ss") from None
        return int(start.timestamp()) * NS

    # ------------------------------------------------------------- TALs

    def _tals(self, record: int, signal: int) -> list[tuple[bytes, bytes | None, list[bytes]]]:
        """One record's TALs in one annotation signal: (onset, duration, texts) each."""
        raw = self._records[f"s{signal}"][record].tobytes().rstrip(b"\x00")
        tals = []
        for piece in raw.split(b"\x00"):
            if not piece:
                continue  # the padding between and after TALs
            parts = piece.split(b"\x14")
            if len(parts) < 3 or parts[-1] != b"":
                raise self._refuse(f"data record {record}: TAL {shown(piece)} is not "
                                   "onset, \\x14, annotations each ended by \\x14")
            head = parts[0].split(b"\x15")
            if len(head) > 2 or not ONSET.fullmatch(head[0]) or (
                    len(head) == 2 and not DURATION.fullmatch(head[1])):
                raise self._refuse(f"data record {record}: TAL {shown(piece)} has no onset "
                                   "(+seconds, an optional \\x15 duration)")
            tals.append((head[0], head[1] if len(head) == 2 else None, parts[1:-1]))
        return tals

    def _time_keeping(self) -> tuple[np.ndarray, list[tuple[bytes, bytes | None, bytes]]]:
        """Each record's onset (ns after the header's start, checked in order) and every
        other annotation: (onset, duration, text)."""
        onsets = np.empty(self._record_count, np.int64)
        markers = []
        duration_ns = self._record_ns = int(seconds_to_ns(
            self.record_duration, str(self.path), "data record duration"))
        for record in range(self._record_count):
            for position, signal in enumerate(self._annotation_signals):
                tals = self._tals(record, signal)
                if position == 0:
                    if not tals or tals[0][2][0] != b"":
                        raise self._refuse(f"data record {record}: no time-keeping TAL "
                                           "(+onset\\x14\\x14) first")
                    onset, _, texts = tals[0]
                    onsets[record] = seconds_to_ns(float(onset), str(self.path),
                                                   f"data record {record}: onset")
                    markers += [(onset, None, text) for text in texts[1:]]
                    tals = tals[1:]
                markers += [(onset, duration, text) for onset, duration, texts in tals
                            for text in texts]
            if record and onsets[record] < onsets[record - 1] + duration_ns:
                raise self._refuse(
                    f"data record {record} starts at {onsets[record] / NS:g} s, before data "
                    f"record {record - 1} ends ({(onsets[record - 1] + duration_ns) / NS:g} s)")
        if self._start_ns + int(onsets[-1]) + duration_ns >= 2**63:
            raise self._refuse(f"data record {self._record_count - 1} ends past int64 ns")
        return onsets, markers

    # ------------------------------------------------------------- the reader interface

    def __enter__(self) -> DiscontinuousEdf:
        return self

    def __exit__(self, *exc) -> None:
        self._records = None  # the memory map closes with its last reference

    def gaps_note(self) -> str:
        """The data records and the gaps between them, for the recording's notes."""
        ends = self._onsets_ns[:-1] + self._record_ns
        gaps = (self._onsets_ns[1:] - ends) / NS
        return (f"{self._record_count} data records of {self.record_duration:g} s, "
                f"{int((gaps > 0).sum())} gaps between them ({gaps.sum():g} s in all), "
                "kept in the samples' times")

    def start_ns(self) -> int:
        return self._start_ns

    def signal_names(self) -> list[str]:
        return unique_names([label for k, label in enumerate(self.labels)
                             if k not in self._annotation_signals])

    def _data_signals(self) -> list[int]:
        return [k for k in range(len(self.labels)) if k not in self._annotation_signals]

    def signal(self, index: int, name: str, start_ns: int) -> DecodedTopic:
        """Data signal ``index`` (counted without the annotation signals)."""
        k = self._data_signals()[index]
        count = self.samples_per_record[k]
        rate = check_rate(count / self.record_duration, str(self.path),
                          f"signal {shown(name)}: sample rate")
        digital = self._records[f"s{k}"]
        if self._sample_bytes == 3:
            triples = digital.reshape(self._record_count, count, 3).astype(np.int32)
            digital = triples[..., 0] | (triples[..., 1] << 8) | (triples[..., 2] << 16)
            digital = (digital ^ 0x800000) - 0x800000  # 24-bit two's complement
        bitvalue, offset = self._scales[k]
        values = bitvalue * (offset + digital.astype(np.float64).reshape(-1))
        values = finite_float32(values, str(self.path), f"signal {shown(name)}")
        within_ns = sample_times_ns(0, count, rate)
        times = (np.int64(start_ns) + self._onsets_ns[:, None] + within_ns[None, :]).reshape(-1)
        prefix = "bdf" if self.file_type.startswith("BDF") else "edf"
        return DecodedTopic(name, times, values[:, None], f"{prefix}/signal")

    def annotations(self, start_ns: int) -> MarkerStream:
        where = str(self.path)
        onsets = [float(onset) for onset, _, _ in self._markers]
        durations = [float(duration) if duration is not None else -1.0
                     for _, duration, _ in self._markers]
        onset_ns = np.int64(start_ns) + seconds_to_ns(onsets, where, "annotation onset")
        duration_ns = np.where(np.asarray(durations) < 0, -1, seconds_to_ns(
            durations, where, "annotation duration")).astype(np.int64)
        return MarkerStream(ANNOTATIONS, onset_ns.reshape(-1),
                            [text.decode("utf-8", "replace") for _, _, text in self._markers],
                            duration_ns.reshape(-1))
