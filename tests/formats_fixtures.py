"""Recordings of the lab formats beside ROS2, written as their own tools write
them, with fixed seeds; each writer returns what it wrote so a test compares
a reader's output with the numbers and times put in.

- XDF: `write_xdf`, a writer following the XDF specification
  (github.com/sccn/xdf wiki "Specifications"): the magic ``XDF:``, chunks of
  [NumLengthBytes][Length][Tag][Content], a FileHeader, per stream a
  StreamHeader XML, Samples chunks (each sample a time stamp or none, to be
  deduced as the previous plus 1 / nominal_srate), ClockOffset chunks,
  Boundary chunks and a StreamFooter. The tests check it against pyxdf.
- EDF, EDF+ (annotations), BDF, BDF+: pyedflib's writer (EDFlib).
- EDF+D and BDF+D (discontinuous), which EDFlib does not write:
  `write_edf_discontinuous`, a writer following the EDF+ specification
  (edfplus.info/specs/edfplus.html): the 256-byte header, 256 bytes of fields
  per signal, data records of little-endian int16 (BDF: 24-bit) samples and an
  "EDF Annotations" signal whose first TAL in each record, ``+onset\x14\x14``,
  is that record's start.
- BIDS physiology: ``*_physio.tsv.gz`` (no header row) with its JSON sidecar
  (SamplingFrequency, StartTime, Columns), ``*_events.tsv`` and a
  ``*_scans.tsv`` giving the scan's acq_time, per the BIDS specification.
- OpenBCI GUI "Raw EXG Data" text files, as the GUI v5 writes them, and the
  "Raw EEG Data" layouts of v4 (a zeros row where the names belong, ms
  Timestamps) and v3 (no names, formatted time then unix ms last), per the
  layouts of the GUI's own sample recordings.
"""

from __future__ import annotations

import gzip
import json
import struct
from dataclasses import dataclass, field
from datetime import datetime
from decimal import Decimal
from pathlib import Path

import numpy as np

NS = 1_000_000_000

# ---------------------------------------------------------------- XDF

BOUNDARY_UUID = bytes([0x43, 0xA5, 0x46, 0xDC, 0xCB, 0xF5, 0x41, 0x0F,
                       0xB3, 0x0E, 0xD5, 0x46, 0x73, 0x83, 0xCB, 0xE4])
XDF_FORMATS = {"float32": "<f4", "double64": "<f8", "int8": "<i1", "int16": "<i2",
               "int32": "<i4", "int64": "<i8"}


def varlen(value: int) -> bytes:
    """XDF's variable-length integer: 1, 4 or 8 bytes, after a byte saying which."""
    if value < 1 << 8:
        return b"\x01" + struct.pack("<B", value)
    if value < 1 << 32:
        return b"\x04" + struct.pack("<I", value)
    return b"\x08" + struct.pack("<Q", value)


def chunk(tag: int, content: bytes) -> bytes:
    return varlen(len(content) + 2) + struct.pack("<H", tag) + content


@dataclass
class XdfStream:
    name: str
    type: str
    channel_format: str            # float32, double64, int16, ..., string
    nominal_srate: float
    stamps: np.ndarray             # (N,) LSL seconds, on the stream's own clock
    values: np.ndarray | list      # (N, channels) numbers, or a list of (channels,) strings
    labels: list[str] = field(default_factory=list)
    clock_offsets: list[tuple[float, float]] = field(default_factory=list)  # (time, offset)
    stamped_every: int = 1         # a time stamp on every k-th sample, the others deduced

    @property
    def channel_count(self) -> int:
        return len(self.values[0]) if len(self.values) else len(self.labels) or 1


def _header_xml(stream: XdfStream) -> bytes:
    channels = "".join(f"<channel><label>{label}</label></channel>" for label in stream.labels)
    desc = f"<desc><channels>{channels}</channels></desc>" if stream.labels else "<desc/>"
    return (f'<?xml version="1.0"?><info><name>{stream.name}</name><type>{stream.type}</type>'
            f"<channel_count>{stream.channel_count}</channel_count>"
            f"<nominal_srate>{stream.nominal_srate}</nominal_srate>"
            f"<channel_format>{stream.channel_format}</channel_format>"
            f"<source_id>{stream.name}-src</source_id><version>1.1</version>"
            f"<created_at>100.0</created_at><uid>uid-{stream.name}</uid>"
            f"<session_id>default</session_id><hostname>lab</hostname>{desc}</info>"
            ).encode()


def _samples(stream: XdfStream, rows: range) -> bytes:
    out = bytearray(varlen(len(rows)))
    for row in rows:
        if (row - rows.start) % stream.stamped_every == 0:
            out += b"\x08" + struct.pack("<d", stream.stamps[row])
        else:
            out += b"\x00"
        if stream.channel_format == "string":
            for text in stream.values[row]:
                data = text.encode()
                out += varlen(len(data)) + data
        else:
            out += np.asarray(stream.values[row], XDF_FORMATS[stream.channel_format]).tobytes()
    return bytes(out)


def deduced_stamps(first: np.ndarray, srate: float, stamped_every: int) -> np.ndarray:
    """The time stamps a reader deduces: every k-th as written, the ones between as the
    previous plus 1 / srate (in float64, step by step, as the specification says)."""
    stamps = np.array(first, np.float64)
    for row in range(len(stamps)):
        if row % stamped_every:
            stamps[row] = stamps[row - 1] + 1.0 / srate
    return stamps


def write_xdf(path: Path, streams: list[XdfStream], chunk_samples: int = 50,
              footer: bool = True) -> Path:
    """An XDF file holding ``streams``, their samples interleaved in chunks as a
    recorder writes them."""
    body = bytearray(b"XDF:")
    body += chunk(1, b'<?xml version="1.0"?><info><version>1.0</version>'
                     b"<datetime>2024-05-14T14:31:05+0000</datetime></info>")
    for index, stream in enumerate(streams, start=1):
        body += chunk(2, struct.pack("<I", index) + _header_xml(stream))
    longest = max(len(stream.stamps) for stream in streams)
    for first in range(0, longest, chunk_samples):
        for index, stream in enumerate(streams, start=1):
            rows = range(first, min(first + chunk_samples, len(stream.stamps)))
            if len(rows):
                body += chunk(3, struct.pack("<I", index) + _samples(stream, rows))
        body += chunk(5, BOUNDARY_UUID)
    for index, stream in enumerate(streams, start=1):
        for time, offset in stream.clock_offsets:
            body += chunk(4, struct.pack("<Idd", index, time, offset))
    if footer:
        for index, stream in enumerate(streams, start=1):
            offsets = "".join(f"<offset><time>{t}</time><value>{v}</value></offset>"
                              for t, v in stream.clock_offsets)
            first_stamp = stream.stamps[0] if len(stream.stamps) else 0.0
            last_stamp = stream.stamps[-1] if len(stream.stamps) else 0.0
            xml = (f'<?xml version="1.0"?><info><first_timestamp>{first_stamp}</first_timestamp>'
                   f"<last_timestamp>{last_stamp}</last_timestamp>"
                   f"<sample_count>{len(stream.stamps)}</sample_count>"
                   f"<clock_offsets>{offsets}</clock_offsets></info>")
            body += chunk(6, struct.pack("<I", index) + xml.encode())
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(bytes(body))
    return path


XDF_T0 = 5000.0                    # LSL seconds: the recording computer's clock
EEG_OFFSET = 0.25                  # the EEG amplifier's clock runs 0.25 s behind


def lab_xdf_streams(seconds: int = 20, seed: int = 0, channels: int = 8) -> list[XdfStream]:
    """An 8-channel (``channels``) 250 Hz EEG stream (float32, on a clock 0.25 s off, stamps on every
    10th sample), a 3-channel irregular int16 stream, and a string marker stream marking
    two trials ("trial start" .. "trial end")."""
    rng = np.random.default_rng(seed)
    rate = 250.0
    count = int(seconds * rate)
    eeg_first = XDF_T0 - EEG_OFFSET + np.arange(count) / rate
    eeg = XdfStream("BioSemi", "EEG", "float32", rate, deduced_stamps(eeg_first, rate, 10),
                    rng.normal(0, 20, (count, channels)).astype(np.float32),
                    [f"Ch{k + 1}" for k in range(channels)],
                    [(XDF_T0 + t, EEG_OFFSET) for t in (0.0, 5.0, 10.0, 15.0)], stamped_every=10)
    irregular_times = XDF_T0 + np.sort(rng.uniform(0, seconds, 40))
    events = XdfStream("Gaze", "Gaze", "int16", 0.0, irregular_times,
                       rng.integers(-500, 500, (40, 3)).astype(np.int16), ["x", "y", "pupil"])
    marks = [(2.0, "trial start"), (7.0, "trial end"), (9.5, "probe"), (11.0, "trial start"),
             (17.0, "trial end")]
    markers = XdfStream("Markers", "Markers", "string", 0.0,
                        np.array([XDF_T0 + t for t, _ in marks]), [[m] for _, m in marks])
    return [eeg, events, markers]


# ---------------------------------------------------------------- EDF / BDF

EDF_START = datetime(2024, 5, 14, 14, 31, 5)
EDF_START_NS = 1715697065 * NS   # EDF_START read as UTC


@dataclass
class EdfSignal:
    label: str
    rate: int
    values: np.ndarray             # physical values written
    dimension: str = "uV"


def edf_signals(seconds: int = 20, seed: int = 0) -> list[EdfSignal]:
    """Two EEG derivations at 256 Hz and a respiration belt at 32 Hz."""
    rng = np.random.default_rng(seed)
    return [EdfSignal("EEG Fpz-Cz", 256, rng.uniform(-200, 200, seconds * 256)),
            EdfSignal("EEG Pz-Oz", 256, rng.uniform(-200, 200, seconds * 256)),
            EdfSignal("Resp chest", 32, rng.uniform(-1, 1, seconds * 32), "")]


def write_edf(path: Path, signals: list[EdfSignal], kind: str = "edf+",
              annotations: list[tuple[float, float, str]] = ()) -> Path:
    """An EDF, EDF+, BDF or BDF+ file (``kind``) through pyedflib; annotations only in
    the + kinds."""
    import pyedflib

    file_type = {"edf": pyedflib.FILETYPE_EDF, "edf+": pyedflib.FILETYPE_EDFPLUS,
                 "bdf": pyedflib.FILETYPE_BDF, "bdf+": pyedflib.FILETYPE_BDFPLUS}[kind]
    bits = 23 if kind.startswith("bdf") else 15
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = pyedflib.EdfWriter(str(path), len(signals), file_type)
    try:
        writer.setSignalHeaders([
            {"label": s.label, "dimension": s.dimension, "sample_frequency": s.rate,
             "physical_min": float(np.floor(s.values.min())) - 1,
             "physical_max": float(np.ceil(s.values.max())) + 1,
             "digital_min": -(1 << bits), "digital_max": (1 << bits) - 1,
             "transducer": "", "prefilter": ""} for s in signals])
        writer.setStartdatetime(EDF_START)
        writer.writeSamples([s.values for s in signals])
        for onset, duration, text in annotations:
            writer.writeAnnotation(onset, duration, text)
    finally:
        writer.close()
    return path


EDF_ANNOTATIONS = [(2.0, 5.0, "task easy"), (8.0, -1, "probe"), (10.0, 6.0, "task hard")]



@dataclass
class EdfDiscontinuous:
    path: Path
    onsets: list[float]            # each data record's start, s after the header's start
    record_seconds: int
    digital: list[np.ndarray]      # per signal the digital samples written, records in order
    scaling: list[tuple[float, float, int, int]]  # per signal physical min, max, digital min, max


def _field(text: object, width: int) -> bytes:
    return str(text).encode("ascii").ljust(width)[:width]


def write_edf_discontinuous(path: Path, signals: list[EdfSignal], onsets: list[float],
                            record_seconds: int = 4,
                            annotations: list[tuple[float, float, str]] = (),
                            reserved: str = "EDF+D") -> EdfDiscontinuous:
    """An EDF+D (or, with ``reserved`` "BDF+D", a 24-bit BDF+D) file of ``signals``,
    ``len(onsets)`` data records of ``record_seconds`` each, record r starting at
    onsets[r]; an annotation goes in the last record starting at or before it."""
    bdf = reserved.startswith("BDF")
    sample_bytes, bits = (3, 23) if bdf else (2, 15)
    records = len(onsets)
    annotation_bytes = 120
    labels = [s.label for s in signals] + [("BDF" if bdf else "EDF") + " Annotations"]
    per_record = [s.rate * record_seconds for s in signals]
    scaling, digital = [], []
    for s in signals:
        low, high = float(np.floor(s.values.min())) - 1, float(np.ceil(s.values.max())) + 1
        scaling.append((low, high, -(1 << bits), (1 << bits) - 1))
        digital.append(np.round((s.values - low) / (high - low) * ((1 << (bits + 1)) - 1)
                                - (1 << bits)).astype(np.int64))
    spr = per_record + [annotation_bytes // sample_bytes]
    fields = {
        "label": [_field(label, 16) for label in labels],
        "transducer": [_field("", 80)] * len(labels),
        "dimension": [_field(s.dimension, 8) for s in signals] + [_field("", 8)],
        "physical_min": [_field(f"{low:g}", 8) for low, _, _, _ in scaling] + [_field(-1, 8)],
        "physical_max": [_field(f"{high:g}", 8) for _, high, _, _ in scaling] + [_field(1, 8)],
        "digital_min": [_field(dmin, 8) for _, _, dmin, _ in scaling + [(0, 0, -(1 << bits), 0)]],
        "digital_max": [_field(dmax, 8) for *_, dmax in scaling + [(0, 0, 0, (1 << bits) - 1)]],
        "prefilter": [_field("", 80)] * len(labels),
        "samples_per_record": [_field(count, 8) for count in spr],
        "reserved": [_field("", 32)] * len(labels),
    }
    header = b"\xffBIOSEMI" if bdf else _field("0", 8)
    header += _field("X X X X", 80) + _field("Startdate 14-MAY-2024 X X X", 80)
    header += _field(EDF_START.strftime("%d.%m.%y"), 8) + _field(EDF_START.strftime("%H.%M.%S"), 8)
    header += _field(256 * (len(labels) + 1), 8) + _field(reserved, 44)
    header += _field(records, 8) + _field(record_seconds, 8) + _field(len(labels), 4)
    header += b"".join(b"".join(column) for column in fields.values())
    body = bytearray()
    for record, onset in enumerate(onsets):
        for values, count in zip(digital, per_record):
            chunk = values[record * count:(record + 1) * count]
            if bdf:
                little = (chunk & 0xFFFFFF).astype("<u4").view("u1").reshape(-1, 4)
                body += little[:, :3].tobytes()
            else:
                body += chunk.astype("<i2").tobytes()
        tals = f"+{onset:g}\x14\x14\x00"
        for at, duration, text in annotations:
            if record == max([r for r, start in enumerate(onsets) if start <= at], default=0):
                lasting = f"\x15{duration:g}" if duration >= 0 else ""
                tals += f"+{at:g}{lasting}\x14{text}\x14\x00"
        tals = tals.encode("utf-8")
        assert len(tals) <= annotation_bytes
        body += tals.ljust(annotation_bytes, b"\x00")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(header + bytes(body))
    return EdfDiscontinuous(path, list(onsets), record_seconds, digital, scaling)


# ---------------------------------------------------------------- BIDS physio

BIDS_ACQ_TIME = "2024-05-14T14:31:05.500000"
BIDS_ACQ_NS = 1715697065 * NS + 500_000_000
BIDS_START_TIME = -1.5             # physio started 1.5 s before the scan's first volume


@dataclass
class BidsRun:
    physio: Path
    columns: list[str]
    rate: float
    values: np.ndarray             # (N, columns) as written
    events: list[tuple[float, float | None, str]]


def write_bids_physio(root: Path, seconds: int = 20, seed: int = 0, scans: bool = True,
                      sidecar: bool = True, events: bool = True) -> BidsRun:
    """A BIDS dataset of one subject and run: func/ holds the run's physio (cardiac,
    respiratory, trigger at 100 Hz, no header row), its sidecar, its events.tsv; the
    subject's scans.tsv gives the bold's acq_time."""
    rng = np.random.default_rng(seed)
    rate, columns = 100.0, ["cardiac", "respiratory", "trigger"]
    count = int(seconds * rate)
    values = np.column_stack([np.round(rng.normal(0, 1, count), 4),
                              np.round(rng.uniform(-2, 2, count), 3),
                              (np.arange(count) % 200 == 0).astype(float)])
    func = root / "sub-01" / "func"
    func.mkdir(parents=True, exist_ok=True)
    (root / "dataset_description.json").write_text(json.dumps(
        {"Name": "fixture", "BIDSVersion": "1.9.0"}))
    stem = "sub-01_task-nback_run-1_recording-cardresp_physio"
    physio = func / f"{stem}.tsv.gz"
    lines = ["\t".join(f"{v:g}" for v in row) for row in values]
    # mtime 0: the same rows give the same bytes (the committed docs fixture is checked).
    with gzip.GzipFile(physio, "wb", mtime=0) as handle:
        handle.write(("\n".join(lines) + "\n").encode())
    if sidecar:
        (func / f"{stem}.json").write_text(json.dumps(
            {"SamplingFrequency": rate, "StartTime": BIDS_START_TIME, "Columns": columns,
             "cardiac": {"Units": "mV"}}))
    marks = [(2.0, 5.0, "easy"), (8.5, None, "probe"), (10.0, 6.0, "hard")]
    if events:
        rows = ["onset\tduration\ttrial_type"] + [
            f"{onset}\t{'n/a' if duration is None else duration}\t{label}"
            for onset, duration, label in marks]
        (func / "sub-01_task-nback_run-1_events.tsv").write_text("\n".join(rows) + "\n")
    if scans:
        (root / "sub-01" / "sub-01_scans.tsv").write_text(
            "filename\tacq_time\nfunc/sub-01_task-nback_run-1_bold.nii.gz\t"
            f"{BIDS_ACQ_TIME}\n")
    return BidsRun(physio, columns, rate, values, marks if events else [])


# ---------------------------------------------------------------- OpenBCI GUI

OPENBCI_START_S = "1715697065.125"
OPENBCI_START_NS = 1715697065 * NS + 125_000_000
OPENBCI_COLUMNS = (["Sample Index"] + [f"EXG Channel {k}" for k in range(8)]
                   + [f"Accel Channel {k}" for k in range(3)] + ["Other"] * 7
                   + [f"Analog Channel {k}" for k in range(3)]
                   + ["Timestamp", "Other", "Timestamp (Formatted)"])


@dataclass
class OpenBciFile:
    path: Path
    rate: float
    exg: np.ndarray                # (N, 8) microvolts as written
    accel: np.ndarray              # (N, 3)


def java_double(value: float) -> str:
    """A double as Java's Double.toString prints it (the GUI writes its numbers with
    PrintWriter.print(double)): plain from 10^-3 to 10^7 ("7184.93", "0.0"), else
    computerized scientific notation ("1.715697065125E9", "1.0E-4")."""
    if value == 0:
        return "0.0"
    if 1e-3 <= abs(value) < 1e7:
        text = repr(float(value))
        return text if "." in text else text + ".0"
    sign, digits, exponent = Decimal(repr(float(value))).as_tuple()
    text = "".join(map(str, digits))
    while len(text) > 1 and text.endswith("0"):
        text, exponent = text[:-1], exponent + 1
    return (f"{'-' if sign else ''}{text[0]}.{text[1:] or '0'}"
            f"E{len(text) - 1 + exponent}")


def write_openbci_txt(path: Path, seconds: int = 10, seed: int = 0, rate: int = 250,
                      markers: dict[int, float] | None = None,
                      version: str = "v5") -> OpenBciFile:
    """A Cyton recording as the OpenBCI GUI v5 writes it: four %-lines, BrainFlow's column
    names, rows separated by ", " with Java's printing of doubles, the host's Timestamp
    in bursts of 4 samples, the formatted local time last. ``markers`` ({row: value}):
    the column after Timestamp is the GUI's (v5.1) ``Marker Channel`` holding them.
    ``version`` "v4": "Raw EEG Data", a row of zeros for the names, the Timestamp in
    ms before the formatted time; "v3": "Raw EEG Data" and v3's %-lines, no names,
    the index, EXG and accel, the formatted time and the Timestamp in ms."""
    rng = np.random.default_rng(seed)
    count = seconds * rate
    exg = np.round(rng.normal(0, 50, (count, 8)), 2 if version != "v5" else 6)
    accel = np.round(rng.uniform(-1, 1, (count, 3)), 3)
    start = float(OPENBCI_START_S)
    if version == "v5":
        lines = ["%OpenBCI Raw EXG Data", "%Number of channels = 8",
                 f"%Sample Rate = {rate} Hz", "%Board = OpenBCI_GUI$BoardCytonSerial",
                 ", ".join(OPENBCI_COLUMNS[:-2] + (["Marker Channel"] if markers is not None
                                                   else ["Other"]) + OPENBCI_COLUMNS[-1:])]
    elif version == "v4":
        lines = ["%OpenBCI Raw EEG Data", "%Number of channels = 8",
                 f"%Sample Rate = {rate} Hz", "%Board = OpenBCI_GUI$BoardCytonSerial",
                 ",".join(["0.0"] * 24)]
    else:
        lines = ["%OpenBCI Raw EEG Data", "%", f"%Sample Rate = {rate}.0 Hz",
                 "%First Column = SampleIndex", "%Last Column = Timestamp",
                 "%Other Columns = EEG data in microvolts followed by Accel Data (in G) "
                 "interleaved with Aux Data"]
    for row in range(count):
        arrival = start + (row // 4 * 4 + 3) / rate if row >= 4 else start
        if version == "v5":
            numbers = [row % 256, *exg[row], *accel[row], *[0.0] * 10, round(arrival, 3),
                       (markers or {}).get(row, 0.0)]
            lines.append(", ".join([*map(java_double, numbers), "2024-05-14 16:31:05.125"]))
            continue
        cells = [str(row % 256), *(f"{v:.2f}" for v in exg[row]),
                 *(f"{v:.3f}" for v in accel[row])]
        stamp_ms = str(round(arrival * 1000))
        if version == "v4":
            lines.append(", ".join(cells) + "," + ",".join(["0.0"] * 10)
                         + f", {stamp_ms}, 16:31:05.125")
        else:
            lines.append(", ".join([*cells, "16:31:05.125", stamp_ms]))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return OpenBciFile(path, float(rate), exg, accel)
