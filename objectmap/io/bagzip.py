"""A ROS bag shipped zipped (``.bag.zip``, how the leg_tracker benchmark
distributes its bags), read as it is.

rosbags needs random access to a bag file, so the one ``.bag`` member is
extracted into a temporary folder that is removed when the reader is done.
Only a member whose name is a plain relative path is accepted.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path, PurePosixPath

from objectmap.io.errors import FormatError


class BagZipError(FormatError):
    """A zip that holds no single, safely named ``.bag``, or cannot be read."""


def is_bag_zip(path: str | os.PathLike) -> bool:
    return Path(path).suffix.lower() == ".zip"


@contextlib.contextmanager
def extracted_bag(path: str | os.PathLike) -> Iterator[Path]:
    """``path`` itself, or for a ``.zip`` its one ``.bag`` member extracted
    into a temporary folder that is removed afterwards."""
    path = Path(path)
    if not is_bag_zip(path):
        yield path
        return
    try:
        zf = zipfile.ZipFile(path)
    except (OSError, zipfile.BadZipFile) as exc:
        raise BagZipError(str(path), f"not a readable zip file: {exc}") from None
    with zf, tempfile.TemporaryDirectory(prefix="objectmap-bag-") as tmp:
        bags = [m for m in zf.infolist() if not m.is_dir() and m.filename.lower().endswith(".bag")
                and not PurePosixPath(m.filename).name.startswith(".")]
        if len(bags) != 1:
            names = ", ".join(m.filename for m in bags) or "none"
            raise BagZipError(str(path), f"expected exactly one .bag member, found {names}")
        member = bags[0]
        name = PurePosixPath(member.filename.replace("\\", "/"))
        if name.is_absolute() or ".." in name.parts or ":" in member.filename:
            raise BagZipError(str(path), f"unsafe member name {member.filename!r} (absolute or leaving the folder)")
        out = Path(tmp) / name.name
        try:
            with zf.open(member) as src, open(out, "wb") as dst:
                shutil.copyfileobj(src, dst, 1 << 20)
        except (OSError, zipfile.BadZipFile, EOFError) as exc:
            raise BagZipError(str(path), f"cannot extract {member.filename}: {exc}") from None
        yield out
