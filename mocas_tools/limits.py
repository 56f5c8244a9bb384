"""What an input may make awac hold in memory, and how a message shows a value.

A file declares sizes (a zip member's uncompressed size, an MCAP chunk's
``uncompressed_size``, a zstd or lz4 frame's content size, a db3 blob's
length, a CDR sequence's count) that a damaged or hostile file can set to
anything. Every reader that decompresses or allocates by such a size goes
through this module: the declared size is checked against the limit before
anything is allocated, and the bytes actually produced are counted as they
come, so a file that lies about its size is refused at the limit too. The
refusal is one `InputError` line naming the file and the limit.

`shown` is how a message shows a value taken from an input: its repr, written
piece by piece up to a bounded length and never expanded whole (a YAML alias
bomb is a small file whose values expand to billions of items).
"""

from __future__ import annotations

import io
import lzma
import zlib
from typing import BinaryIO

from mocas_tools.errors import InputError

# One decompressed unit: a zip member, a db3 blob, an MCAP chunk, a bag file
# compressed per file, one message compressed per message.
MAX_DECODED_BYTES = 256 * 2**20
# Storage files one bag may list (rosbag2 splits a recording into files of
# hundreds of MB, so a real bag has tens).
MAX_BAG_FILES = 10_000
# Characters of a value a message shows.
SHOWN_CHARS = 60
# A JSON or YAML document read whole into Python objects (a BIDS sidecar is kilobytes).
MAX_DOCUMENT_BYTES = 16 * 2**20
# One header line of a text recording (a column-name line of a thousand channels is
# tens of KiB).
MAX_LINE_CHARS = 2**20
# Channels of one modality a spec or a header may declare (a high-density EEG cap
# has 256; a landmark list column ~1400 values).
MAX_CHANNELS = 2**16
# Sample rates a header may declare: times are int64 ns, so a period under 1 ns has
# no time of its own, and one over 31 years is no recording's.
MAX_RATE_HZ = 1e9
MIN_RATE_HZ = 1e-9
NS = 1_000_000_000

_READ_BYTES = 2**20


def size_text(size: int) -> str:
    """Bytes in MiB/GiB for a message (``256 MiB``)."""
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if size >= scale:
            return f"{size / scale:g} {unit}"
    return f"{size} bytes"


def _too_large(where: str, what: str, size: int | None, limit: int) -> InputError:
    found = f"declares {size} bytes, over" if size is not None else "exceeds"
    name = "MAX_DOCUMENT_BYTES" if limit == MAX_DOCUMENT_BYTES else "MAX_DECODED_BYTES"
    return InputError(f"{where}: {what} {found} the limit of {size_text(limit)} "
                      f"(mocas_tools.limits.{name})")


def read_json(path, what: str = "JSON document", error: type[InputError] = InputError):
    """The JSON document at ``path`` (a manifest, a registry, an hpm.json...), read
    within `MAX_DOCUMENT_BYTES`; unreadable, not UTF-8, not JSON or nested too deeply
    for Python's parser is one ``error`` line naming the file."""
    import json

    try:
        with open(path, "rb") as handle:
            data = read_bounded(handle, str(path), what, MAX_DOCUMENT_BYTES)
        return json.loads(data.decode("utf-8"))
    except InputError as err:
        raise error(str(err)) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise error(f"{path}: {what} is not JSON ({' '.join(str(err).split())})") from err
    except RecursionError:
        raise error(f"{path}: {what} is nested too deeply to read") from None
    except OSError as err:
        raise error(f"{path}: cannot read {what} ({err.strerror})") from err


def check_csv_header(path, skip_lines: int = 0) -> None:
    """Refuse, before pandas reads ``path``, a header line (after ``skip_lines``) over
    `MAX_LINE_CHARS` or naming a column twice: pandas renames repeated names (``c``,
    ``c.1``...) in time quadratic in their count, and a table whose column appears
    twice has no one value for it."""
    import csv

    try:
        with open(path, "rb") as handle:
            for _ in range(skip_lines + 1):
                line = handle.readline(MAX_LINE_CHARS + 1)
    except OSError as err:
        raise InputError(f"{path}: cannot read ({err.strerror})") from err
    if len(line) > MAX_LINE_CHARS:
        raise InputError(f"{path}: its header line exceeds the limit of {MAX_LINE_CHARS} "
                         "characters (mocas_tools.limits.MAX_LINE_CHARS)")
    text = line.decode("utf-8", errors="replace").lstrip("\ufeff").rstrip("\r\n")
    try:
        names = next(csv.reader([text]), [])
    except csv.Error:  # a line pandas reads its own way (a bare CR inside): left to it
        return
    seen: set[str] = set()
    for name in names:
        name = name.strip()
        if name and name in seen:
            raise InputError(f"{path}: the header names column {shown(name)} twice")
        seen.add(name)


def check_declared(size: int, where: str, what: str, limit: int = MAX_DECODED_BYTES) -> int:
    """``size`` (as the input declares it) when it is within ``limit``; else refused."""
    if size > limit:
        raise _too_large(where, what, size, limit)
    return size


def read_bounded(handle: BinaryIO, where: str, what: str,
                 limit: int = MAX_DECODED_BYTES) -> bytes:
    """All of ``handle`` (a file or a decompressing stream), refused once it yields
    more than ``limit`` bytes: never more than the limit plus one read is held."""
    out = io.BytesIO()
    while chunk := handle.read(min(_READ_BYTES, limit + 1 - out.tell())):
        out.write(chunk)
        if out.tell() > limit:
            raise _too_large(where, what, None, limit)
    return out.getvalue()


def zstd_decompress(data: bytes, where: str, what: str, expected: int | None = None,
                    limit: int = MAX_DECODED_BYTES) -> bytes:
    """One or more zstd frames, decompressed within ``limit``; ``expected``, the size
    the container declares, must match the frame's own and the output."""
    import zstandard

    if expected is not None:
        check_declared(expected, where, what, limit)
    try:
        declared = zstandard.frame_content_size(data)
    except zstandard.ZstdError as err:
        raise InputError(f"{where}: {what} is not zstd ({err})") from err
    if declared >= 0:
        check_declared(declared, where, what, limit)
        # The first frame's size is known and allowed (zstd refuses a frame whose
        # content differs from it): decompressed in one go, as a bag compressed per
        # message has a frame per message. Further frames are read below, bounded.
        try:
            first = zstandard.ZstdDecompressor().decompressobj()
            out = first.decompress(data)
        except zstandard.ZstdError as err:
            raise InputError(f"{where}: {what} does not decompress as zstd ({err})") from err
        if not first.unused_data:
            if expected is not None and declared != expected:
                raise InputError(f"{where}: {what}: its zstd frame says {declared} bytes, "
                                 f"its header {expected}")
            if len(out) != declared:
                raise InputError(f"{where}: {what}: {len(out)} bytes after decompression, its "
                                 f"zstd frame says {declared}")
            return out
    try:
        reader = zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True)
        out = read_bounded(reader, where, what, limit if expected is None else expected)
    except zstandard.ZstdError as err:
        raise InputError(f"{where}: {what} does not decompress as zstd ({err})") from err
    except InputError:
        if expected is None:
            raise
        raise InputError(f"{where}: {what}: more than the {expected} bytes its header "
                         "declares") from None
    if expected is not None and len(out) != expected:
        raise InputError(f"{where}: {what}: {len(out)} bytes after decompression, its header "
                         f"says {expected}")
    return out


def lz4_decompress(data: bytes, where: str, what: str, expected: int,
                   limit: int = MAX_DECODED_BYTES) -> bytes:
    """One lz4 frame holding exactly ``expected`` bytes (within ``limit``)."""
    import lz4.frame

    check_declared(expected, where, what, limit)
    try:
        declared = lz4.frame.get_frame_info(data).get("content_size") or 0
        if declared and declared != expected:
            raise InputError(f"{where}: {what}: its lz4 frame says {declared} bytes, "
                             f"its header {expected}")
        decompressor = lz4.frame.LZ4FrameDecompressor()
        out = decompressor.decompress(data, max_length=expected + 1)
    except RuntimeError as err:  # lz4.frame raises RuntimeError for a bad frame
        raise InputError(f"{where}: {what} does not decompress as lz4 ({err})") from err
    if len(out) != expected or not decompressor.eof:
        raise InputError(f"{where}: {what}: lz4 frame holds "
                         f"{'more than ' if len(out) > expected else ''}{len(out)} bytes, "
                         f"its header says {expected}")
    return out


# What a zip member's decompressor raises for a damaged stream (bz2 raises OSError).
DECOMPRESSION_ERRORS = (zlib.error, lzma.LZMAError, EOFError, OSError)


def check_rate(rate: object, where: str, what: str = "sample rate") -> float:
    """A declared sample rate in Hz, refused unless a number within
    [`MIN_RATE_HZ`, `MAX_RATE_HZ`] (not 0, negative, NaN or inf)."""
    if (isinstance(rate, bool) or not isinstance(rate, int | float)
            or not MIN_RATE_HZ <= rate <= MAX_RATE_HZ):  # NaN compares False
        raise InputError(f"{where}: {what} {shown(rate)} is not a number of Hz from "
                         f"{MIN_RATE_HZ:g} to {MAX_RATE_HZ:g}")
    return float(rate)


def seconds_to_ns(seconds, where: str, what: str):
    """Times in seconds (a number or an array) as int64 ns, refused in one line where
    one is not finite or its ns do not fit int64 (never wrapped around)."""
    import numpy as np

    try:
        values = np.asarray(seconds, dtype=np.float64)
    except OverflowError:  # a Python integer past float64's range (JSON allows one)
        raise InputError(f"{where}: {what} {shown(seconds)} is not a finite number of seconds "
                         f"within +-{2**62 / NS:.3g}") from None
    # 2^62 rather than 2^63 ns: the float product may round up past the last int64.
    bad = ~(np.abs(values) < 2**62 / NS)  # NaN and inf fail too
    if bad.any():
        first = int(np.argmax(bad.reshape(-1)))
        raise InputError(f"{where}: {what} {shown(float(values.reshape(-1)[first]))}"
                         f"{f' (index {first})' if values.ndim else ''} is not a finite "
                         f"number of seconds within +-{2**62 / NS:.3g}")
    return np.round(values * NS).astype(np.int64)


def finite_float32(values, where: str, what: str):
    """``values`` (numbers) as float32, refused in one line where a finite value is
    outside float32's range (it would become inf); NaN and inf in the input stay as
    they are (prepare marks such messages)."""
    import numpy as np

    values = np.asarray(values)
    with np.errstate(over="ignore"):
        narrowed = values.astype(np.float32)
    overflow = np.isinf(narrowed) & np.isfinite(values)
    if overflow.any():
        first = np.unravel_index(int(np.argmax(overflow)), values.shape)
        raise InputError(f"{where}: {what}: value {shown(float(values[first]))} at index "
                         f"{', '.join(str(int(i)) for i in first)} is outside float32's range")
    return narrowed


class _Enough(Exception):
    pass


def shown(value: object, limit: int = SHOWN_CHARS) -> str:
    """``value`` as a message shows it: its repr, cut after ``limit`` characters.

    Written piece by piece and stopped at the limit, so a nested value is never
    expanded whole (an alias bomb's leaves are not visited) and a long string is
    never copied whole."""
    pieces: list[str] = []
    size = 0

    def emit(text: str) -> None:
        nonlocal size
        pieces.append(text)
        size += len(text)
        if size > limit:
            raise _Enough

    def walk(item: object) -> None:
        if isinstance(item, dict):
            emit("{")
            for index, (key, inner) in enumerate(item.items()):
                emit(", " if index else "")
                walk(key)
                emit(": ")
                walk(inner)
            emit("}")
        elif isinstance(item, list | tuple | set):
            opening, closing = {list: "[]", tuple: "()"}.get(type(item), "{}")
            emit(opening)
            for index, inner in enumerate(item):
                emit(", " if index else "")
                walk(inner)
            emit(closing)
        elif isinstance(item, str | bytes | bytearray):
            emit(repr(item[:limit + 1]))
        elif isinstance(item, int) and item.bit_length() > 4 * limit:
            emit(f"<an integer of {item.bit_length()} bits>")
        else:
            emit(repr(item))

    try:
        walk(value)
    except _Enough:
        return "".join(pieces)[:limit] + "..."
    return "".join(pieces)
