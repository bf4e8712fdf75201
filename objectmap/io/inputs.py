"""Checks on an input log before any reader opens it."""

from __future__ import annotations

import stat
from pathlib import Path

from objectmap.io.errors import FormatError


def check_input_file(path: str | Path) -> Path:
    """A log to read must be a regular file or a folder (ROS 2 bag): a FIFO,
    a device (``/dev/zero``) or a socket would hang the checksum or drain it."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise FormatError(str(path), "no such file") from None
    except OSError as exc:
        raise FormatError(str(path), f"cannot read: {exc.strerror or exc}") from None
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        kind = ("a FIFO" if stat.S_ISFIFO(mode) else "a character device" if stat.S_ISCHR(mode)
                else "a block device" if stat.S_ISBLK(mode) else "a socket" if stat.S_ISSOCK(mode) else "not a file")
        raise FormatError(str(path), f"is {kind}, not a log file; save the stream to a file first")
    if stat.S_ISREG(mode):
        try:
            open(path, "rb").close()  # noqa: SIM115 - only asks whether it can be opened
        except OSError as exc:
            raise FormatError(str(path), f"cannot read: {exc.strerror or exc}") from None
    return path
