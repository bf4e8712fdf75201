"""Opening a bag: a ROS 1 ``.bag``, a ROS 2 folder (its metadata.yaml checked first) or a lone
``.db3``/``.mcap``, through one AnyReader; its topics, and its messages streamed with their index."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from objectmap.io.rosbag.errors import _READ_ERRORS, BagFormatError
from objectmap.userfile import ListOf, Required, load_yaml_file

_BAG_SUFFIXES = (".bag", ".db3", ".mcap")


def _bag_kind(path: Path) -> str:
    if path.is_dir():
        storage = {p.suffix for p in path.iterdir()} & {".db3", ".mcap"}
        return "rosbag2/" + ("mcap" if ".mcap" in storage else "sqlite3")
    return {".bag": "rosbag1", ".db3": "rosbag2/sqlite3", ".mcap": "rosbag2/mcap"}[path.suffix]


class _DefaultTypestore:
    """The typestore AnyReader falls back on for a bag without type definitions
    of its own, built only then: building ROS 1 Noetic's takes ~0.2 s, and a
    ROS 1 bag always carries its definitions."""

    def __init__(self, store: Stores) -> None:
        self._store = store
        self._typestore = None

    def __getattr__(self, name: str):
        if self._typestore is None:
            self._typestore = get_typestore(self._store)
        return getattr(self._typestore, name)


#: The part of a ROS 2 bag's metadata.yaml that rosbags needs to open it.
_METADATA = {"rosbag2_bagfile_information": Required({
    "version": Required(int), "storage_identifier": Required(str), "relative_file_paths": Required(ListOf(str)),
    "duration": {"nanoseconds": int}, "starting_time": {"nanoseconds_since_epoch": int},
    "message_count": int, "topics_with_message_count": ListOf(dict),
})}


def _metadata_error(message: str) -> BagFormatError:
    source, _, problem = message.partition(": ")
    return BagFormatError(source, problem)


def _check_metadata(path: Path) -> None:
    """A ROS 2 bag's metadata.yaml through the safe loader: one line naming
    the field, not the YAML library's multi-line report."""
    load_yaml_file(path, _metadata_error, "ROS 2 bag metadata", schema=_METADATA, max_bytes=16 << 20)


def _open_any_reader(path: str | Path) -> tuple[Path, AnyReader]:
    """Check the path, open an AnyReader on it, and turn every failure into a
    :class:`BagFormatError`."""
    p = Path(path)
    if p.name == "metadata.yaml" and p.is_file():
        p = p.parent
    if not p.exists():
        raise BagFormatError(str(path), "no such file or directory")
    if p.is_dir() and not (p / "metadata.yaml").is_file():
        raise BagFormatError(str(path), "a directory, but not a ROS 2 bag (no metadata.yaml in it)")
    if p.is_dir():
        _check_metadata(p / "metadata.yaml")
    if p.is_file() and p.suffix not in _BAG_SUFFIXES:
        raise BagFormatError(
            str(path), f"unrecognised bag file suffix {p.suffix!r}; expected .bag, .db3, .mcap or a ROS 2 bag directory"
        )
    store = Stores.ROS1_NOETIC if p.suffix == ".bag" else Stores.ROS2_HUMBLE
    try:
        reader = AnyReader([p], default_typestore=_DefaultTypestore(store))
        reader.open()
    except UnicodeDecodeError:
        # rosbags decodes a header field of whatever the file holds as text
        raise BagFormatError(str(path), "not a ROS bag: its header does not read as one "
                                        "(corrupt, truncated, or another kind of file)") from None
    except _READ_ERRORS as err:
        raise BagFormatError(str(path), f"cannot read the bag: {err}") from err
    return p, reader


def _describe_topics(reader: AnyReader) -> str:
    topics = sorted({(c.topic, c.msgtype) for c in reader.connections})
    return ", ".join(f"{t} ({m})" for t, m in topics) or "none"


def _topics_of_type(reader: AnyReader, msgtype: str) -> list[str]:
    return sorted({c.topic for c in reader.connections if c.msgtype == msgtype})


def _stream(reader: AnyReader, path: str, conns) -> Iterator[tuple[object, int, bytes, int]]:
    """``reader.messages(conns)`` plus each message's index on its topic, with
    a failure to read the bag (rather than to decode one message) turned into
    a :class:`BagFormatError` naming the last good message."""
    if not conns:
        return  # AnyReader reads every topic for an empty filter
    it = reader.messages(conns)
    counts: dict[str, int] = {}
    last: str | None = None
    while True:
        try:
            conn, t_ns, raw = next(it)
        except StopIteration:
            return
        except _READ_ERRORS as err:
            what = "the bag beyond this message" if last else "the bag's first message"
            raise BagFormatError(path, f"cannot read {what}: {err}", last) from err
        index = counts.get(conn.topic, 0)
        counts[conn.topic] = index + 1
        last = f"{conn.topic}#{index}"
        yield conn, t_ns, raw, index
