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


def displayable(text: str) -> str:
    """``text`` with the bytes of a file name that is not UTF-8 (which Python
    carries as lone surrogates) shown as ``\\xff`` escapes: encodable as UTF-8."""
    try:
        text.encode("utf-8")
        return text
    except UnicodeEncodeError:
        return text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace").encode(
            "utf-8", "backslashreplace").decode("utf-8")


#: What our messages print that an ASCII terminal cannot show, spelled in ASCII.
_ASCII = {"°": " deg", "×": "x", "…": "...", "≤": "<=", "≥": ">=", "→": "->", "←": "<-", "−": "-", "–": "-",
          "—": "-", "±": "+/-", "²": "^2", "³": "^3", "µ": "u", "θ": "theta", "δ": "delta", "ε": "eps",
          "σ": "sigma", "Σ": "sum", "·": "*", "’": "'", "‘": "'", "“": '"', "”": '"', "≈": "~"}


def _spell(exc: UnicodeError):
    if not isinstance(exc, UnicodeEncodeError):
        raise exc
    bad = exc.object[exc.start:exc.end]
    return "".join(_ASCII.get(c) or (f"\\x{ord(c) - 0xDC00:02x}" if 0xDC80 <= ord(c) <= 0xDCFF else None)
                   or c.encode("ascii", "backslashreplace").decode("ascii") for c in bad), exc.end


def tolerant_streams() -> None:
    """Make stdout and stderr write what their encoding cannot hold in ASCII
    (``°`` as `` deg``, else a ``\\xb0`` escape) instead of failing:
    ``LANG=C``, a pipe into an ASCII consumer, a file name that is not UTF-8.
    A degree sign in a table must not cost the table."""
    import codecs
    import sys

    codecs.register_error("objectmap.spell", _spell)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.reconfigure(errors="objectmap.spell")
        except (AttributeError, ValueError, OSError):
            pass  # replaced by a caller (pytest's capture, StringIO): not a terminal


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
    if path.is_symlink() and not path.exists():
        raise OutputError(path, f"is a symbolic link to {os.readlink(path)}, which does not exist; create that "
                                f"folder or give another {what}")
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


def _real(path: str | Path) -> Path:
    # realpath follows symlinks, dangling ones included: an output written
    # through a link lands where the link points
    return Path(os.path.realpath(path))


def _same(a: Path, b: Path) -> bool:
    if a == b:
        return True
    try:
        return os.path.samefile(a, b)  # hard links
    except OSError:
        return False


def _inside(path: Path, folder: Path) -> bool:
    return path != folder and folder in path.parents


def check_outputs_apart(outputs, inputs, *, cleaned: tuple[str, ...] = ()) -> None:
    """Refuse, before any work, an output that would write over a file the
    command reads.

    ``outputs`` and ``inputs`` are ``(what, path, kind)`` triples (a ``None``
    path is skipped). An input's kind is ``"file"``; ``"tree"``, a folder read
    whole (a ROS 2 bag, a simulation's truth), under which nothing may be
    written; or ``"run"``, a run folder, whose files named ``cleaned`` (a
    run's outputs) may not be written over. An output's kind is ``"file"``,
    ``"tree"`` (a folder written into) or ``"folder"``, a run folder, which
    is cleared of the files named ``cleaned`` before a run (so an input there
    under such a name would be deleted). Raises
    :class:`InputError` naming both paths."""
    ins = [(what, Path(p), _real(p), kind) for what, p, kind in inputs if p is not None and str(p) != ""]
    seen: dict[Path, str] = {}
    for o_what, o_path, o_kind in outputs:
        if o_path is None or str(o_path) == "":
            continue
        out = _real(o_path)
        if out in seen:
            raise InputError(f"{o_path}: given as both the {seen[out]} and the {o_what}; one would overwrite the other")
        seen[out] = o_what
        for i_what, i_path, inp, i_kind in ins:
            clash = None
            if _same(out, inp):
                clash = "is"
            elif i_kind == "tree" and _inside(out, inp):
                clash = "is inside"
            elif i_kind == "run" and _inside(out, inp) and out.parent == inp and out.name in cleaned:
                clash = "is a file of"
            elif o_kind == "folder" and _inside(inp, out) and (inp.parent == out and inp.name in cleaned):
                clash = "holds"
            if clash:
                raise InputError(
                    f"{o_path}: the {o_what} {clash} the {i_what} {i_path}, which this command reads; writing it "
                    "would destroy what it reads: give another path")
