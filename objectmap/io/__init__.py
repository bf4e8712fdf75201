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
from objectmap.io.inputs import check_input_file

FORMATS = ("carmen", "rosbag")

_CARMEN_SUFFIXES = (".clf", ".log", ".carmen", ".clf.gz", ".log.gz", ".carmen.gz", ".gz")
_BAG_SUFFIXES = (".bag", ".db3", ".mcap", ".zip")  # a zip: a zipped .bag (objectmap.io.bagzip)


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


def sensor_options(sensor) -> dict:
    """``open_log`` options from a run's ``sensor`` config section."""
    return {
        "min_range": sensor.min_range_m,
        "max_range": sensor.max_range_m,
        "physical_max_range": sensor.physical_max_range_m,
        "detect_sentinels": sensor.no_return_sentinels,
        "max_beams": sensor.max_beams,
    }


def open_log(
    path: str | Path,
    format: str | None = None,
    *,
    skip_bad_lines: bool = False,
    physical_max_range: float | None = None,
    detect_sentinels: bool = True,
    max_beams: int | None = None,
    **options,
) -> LogReader:
    """Open a log for streaming, guessing its format unless ``format`` is given.

    ``options`` go to the reader (e.g. ``min_range``, ``max_range``; for bags
    ``scan_topic``, ``odom_topic``). A FIFO, a device or anything else that is
    not a regular file or a bag folder is refused before any byte is read.

    Scans come out through :class:`~objectmap.io.sentinel.NoReturnFilter`:
    readings beyond ``physical_max_range`` and detected "no return" sentinel
    values (unless ``detect_sentinels`` is false) are no-returns; a scan of
    more than ``max_beams`` beams is a :class:`FormatError`."""
    check_input_file(path)
    fmt = format or guess_format(path)
    if fmt == "carmen":
        from objectmap.io.carmen import CarmenReader

        reader = CarmenReader(str(path), skip_bad_lines=skip_bad_lines, **options)
    elif fmt == "rosbag":
        from objectmap.io.rosbag import BagReader

        reader = BagReader(str(path), skip_bad_lines=skip_bad_lines, **options)
    else:
        raise FormatError(str(path), f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")
    from objectmap.io.sentinel import NoReturnFilter

    return _Closing(NoReturnFilter(reader, physical_max_range=physical_max_range, detect_sentinels=detect_sentinels,
                                   max_beams=max_beams))


class _Closing(contextlib.AbstractContextManager):
    """Makes any reader a context manager while passing everything through."""

    def __init__(self, reader) -> None:
        self._reader = reader

    def __getattr__(self, name):
        return getattr(self._reader, name)

    def __iter__(self):
        return iter(self._reader)

    def __exit__(self, *exc) -> None:
        self._reader.close()


__all__ = ["open_log", "sensor_options", "guess_format", "LogReader", "LogSummary", "LogError", "LineError", "FormatError", "FORMATS"]
