"""The error types the command line turns into exit statuses.

* :class:`InputError`: what the user handed in is wrong (a file, field,
  device or argument). Printed as ``objectmap: error: MESSAGE``, exit 2.
  Each part of the package has its own subclass (a config, a log, a scenario,
  a run folder ...) whose message names the file, line, field or device and
  what was expected there.
* :class:`OutputError` and any :class:`OSError`: the environment refused
  (permission, disk full, a file where a folder should be, ``ulimit -f``).
  One line naming the path and the cause, exit 1.
* Ctrl-C: exit 130, whenever it comes.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path

EXIT_OK = 0
EXIT_ENVIRONMENT = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


class InputError(Exception):
    """Bad input: a file, field, device or argument that is not what was expected."""


class OutputError(Exception):
    """An output cannot be written where it was asked for (not a user's typo
    but the file system's refusal): names the path and the cause."""

    def __init__(self, path: str | Path, cause: str) -> None:
        self.path = str(path)
        self.cause = cause
        super().__init__(f"{self.path}: {cause}")


def describe_os_error(exc: OSError) -> str:
    """One line for an :class:`OSError`: the path(s) it names and its cause."""
    cause = exc.strerror or (errno.errorcode.get(exc.errno, "") if exc.errno else "") or str(exc)
    if exc.errno == errno.EFBIG:
        cause += " (the file size limit, ulimit -f?)"
    elif exc.errno == errno.ENOSPC:
        cause += " (the disk is full)"
    paths = [str(p) for p in (exc.filename, exc.filename2) if p is not None]
    return f"{' -> '.join(paths)}: {cause}" if paths else cause


def check_output_file(path: str | Path, what: str = "output") -> Path:
    """Fail now, not after the work, if ``path`` cannot be written: an empty
    name is an :class:`InputError`; a folder at ``path``, a file where its
    folder should be, or no permission is an :class:`OutputError`."""
    if str(path) == "":
        raise InputError(f"the {what} path is empty (an unset variable?)")
    path = Path(path)
    if path.is_dir():
        raise OutputError(path, f"is a folder; the {what} must be a file")
    if path.exists() and not path.is_file():
        raise OutputError(path, f"is not a regular file; the {what} must be a file")
    parent = _existing_ancestor(path.parent)
    if not parent.is_dir():
        raise OutputError(parent, f"is a file, so the {what} {path} cannot be written under it")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(parent, f"no permission to write the {what} here")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(path, f"no permission to replace the {what}")
    return path


def check_output_folder(path: str | Path, what: str = "output folder") -> Path:
    """Like :func:`check_output_file` for a folder that is to be created or reused."""
    if str(path) == "":
        raise InputError(f"the {what} path is empty (an unset variable?); give --out DIR")
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(path, f"exists and is not a folder; the {what} must be a folder")
    anc = _existing_ancestor(path)
    if not anc.is_dir():
        raise OutputError(anc, f"is a file, so the {what} {path} cannot be made under it")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise OutputError(anc, f"no permission to write the {what} here")
    return path


def _existing_ancestor(path: Path) -> Path:
    p = path if str(path) else Path(".")
    while not p.exists() and p != p.parent:
        p = p.parent
    return p
