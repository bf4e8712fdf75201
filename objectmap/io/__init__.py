"""Readers and writers, one small module per format behind one facade.

>>> from objectmap.io import open_log
>>> with open_log("tests/data/mit-csail-head.clf.gz") as log:   # doctest: +SKIP
...     for scan in log: ...
"""

from __future__ import annotations

import contextlib
from pathlib import Path

from objectmap.io.base import LogReader, LogSummary
from objectmap.io.errors import FormatError, LineError, LogError

FORMATS = ("carmen", "rosbag")

_CARMEN_SUFFIXES = (".clf", ".log", ".carmen", ".clf.gz", ".log.gz", ".carmen.gz", ".gz")
_BAG_SUFFIXES = (".bag", ".db3", ".mcap")


def guess_format(path: str | Path) -> str:
    """Tell a log's format from its path (a ROS 2 bag is a folder with metadata.yaml)."""
    path = Path(path)
    name = path.name.lower()
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            return "rosbag"
        raise FormatError(str(path), "a folder, but not a ROS 2 bag (no metadata.yaml)")
    if name.endswith(_BAG_SUFFIXES):
        return "rosbag"
    if name.endswith(_CARMEN_SUFFIXES):
        return "carmen"
    if not path.exists():
        raise FormatError(str(path), "no such file")
    with path.open("rb") as fh:
        head = fh.read(13)
    if head.startswith(b"#ROSBAG V2.0"):
        return "rosbag"
    if head.startswith(b"\x89MCAP"):
        return "rosbag"
    return "carmen"


def open_log(path: str | Path, format: str | None = None, *, skip_bad_lines: bool = False, **options) -> LogReader:
    """Open a log for streaming, guessing its format unless ``format`` is given.

    ``options`` go to the reader (e.g. ``min_range``, ``max_range``; for bags
    ``scan_topic``, ``odom_topic``)."""
    fmt = format or guess_format(path)
    if fmt == "carmen":
        from objectmap.io.carmen import CarmenReader

        return _Closing(CarmenReader(str(path), skip_bad_lines=skip_bad_lines, **options))
    if fmt == "rosbag":
        from objectmap.io.rosbag import BagReader

        return _Closing(BagReader(str(path), skip_bad_lines=skip_bad_lines, **options))
    raise FormatError(str(path), f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")


class _Closing(contextlib.AbstractContextManager):
    """Makes any reader a context manager while passing everything through,
    and turns no-return sentinels into no-return beams on the way
    (:mod:`objectmap.io.sentinels`)."""

    def __init__(self, reader) -> None:
        from objectmap.io.sentinels import SentinelFilter

        self._reader = reader
        self._filter = SentinelFilter(reader)

    def __getattr__(self, name):
        return getattr(self._reader, name)

    def __iter__(self):
        self._filter = type(self._filter)(self._reader)  # each pass detects afresh
        return iter(self._filter)

    @property
    def no_return_sentinels(self) -> dict:
        """Sentinel ranges found in the latest pass and the beams they turned into no-returns."""
        return self._filter.detector.report()

    def __exit__(self, *exc) -> None:
        self._reader.close()


__all__ = ["open_log", "guess_format", "LogReader", "LogSummary", "LogError", "LineError", "FormatError", "FORMATS"]
