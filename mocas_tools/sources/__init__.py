"""Recording sources: each reads one recording into per-topic payloads
(log times plus raw CDR bytes, `mocas_tools.decode.TopicPayloads`) or, for
the CSV layouts, arrays. Sources know nothing of windows or modalities.

`read_recording(path, topics)` picks the source from the path.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path

from mocas_tools.decode import TopicPayloads
from mocas_tools.errors import InputError


def find_db3(path: Path) -> Path | None:
    """The .db3 file of a bag given as the file itself or as its ROS2 bag folder."""
    if path.is_file() and path.suffix == ".db3":
        return path
    if path.is_dir():
        files = sorted(path.glob("*.db3"))
        if len(files) > 1:
            raise InputError(f"{path}: bag folder holds {len(files)} .db3 files; "
                             "split bags are not supported, merge them first")
        if files:
            return files[0]
    return None


def read_recording(path: Path | str, topics: Iterable[str] | None = None
                   ) -> dict[str, TopicPayloads]:
    """Every message of the wanted topics (all when None), by topic."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: recording does not exist")
    if path.is_file() and path.suffix == ".mcap":
        from mocas_tools.sources.mcap_source import read_mcap

        return read_mcap(path, topics)
    db3 = find_db3(path)
    if db3 is not None:
        from mocas_tools.sources.db3_source import read_db3

        return read_db3(db3, topics)
    if path.is_dir() and list(path.glob("*.mcap")):
        from mocas_tools.sources.mcap_source import read_mcap

        return read_mcap(sorted(path.glob("*.mcap"))[0], topics)
    raise InputError(f"{path}: not a recording this toolkit reads "
                     "(expected a .mcap file, a .db3 file or a ROS2 bag folder)")


def iter_messages(recording: dict[str, TopicPayloads]) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log_time_ns, payload) per message, topic by topic, in file order."""
    for topic, payloads in recording.items():
        for index in range(len(payloads)):
            yield topic, int(payloads.log_time_ns[index]), payloads.payload(index)
