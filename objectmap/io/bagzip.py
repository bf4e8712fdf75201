"""A ROS bag shipped zipped (``.bag.zip``, how the leg_tracker benchmark
distributes its bags), read as it is.

rosbags needs random access to a bag file, so the one ``.bag`` member is
extracted into a temporary folder that is removed when the reader is done.
Only a member whose name is a plain relative path is accepted.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path, PurePosixPath

from objectmap.errors import InputError
from objectmap.io.errors import FormatError

#: Bytes an extracted bag may have, and how many times its compressed size.
MAX_BAG_BYTES = 64 << 30
MAX_ZIP_RATIO = 200
ROS1_MAGIC = b"#ROSBAG V2.0\n"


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
        inside = f"{path} (member {member.filename})"
        if member.file_size > MAX_ZIP_RATIO * max(member.compress_size, 1) or member.file_size > MAX_BAG_BYTES:
            raise BagZipError(inside, f"{member.file_size:,} bytes from {member.compress_size:,} compressed; refusing "
                                      f"more than {MAX_BAG_BYTES:,} bytes or {MAX_ZIP_RATIO}x (a zip bomb?)")
        try:
            with zf.open(member) as src, open(out, "wb") as dst:
                head = src.read(len(ROS1_MAGIC))
                if head != ROS1_MAGIC:
                    raise BagZipError(inside, f"not a ROS 1 bag (it does not start with {ROS1_MAGIC!r})")
                dst.write(head)
                left = member.file_size - len(head)
                while chunk := src.read(min(1 << 20, left + 1)):
                    left -= len(chunk)
                    if left < 0:
                        raise BagZipError(inside, f"longer than the {member.file_size:,} bytes the zip declares")
                    dst.write(chunk)
        except (OSError, zipfile.BadZipFile, EOFError) as exc:
            raise BagZipError(inside, f"cannot extract it: {exc}") from None
        try:
            yield out
        except InputError as exc:
            # The extracted copy is deleted on the way out: name the zip and its member instead.
            if str(out) not in str(exc):
                raise
            raise BagZipError(inside, str(exc).replace(str(out) + ": ", "").replace(str(out), inside)) from None
