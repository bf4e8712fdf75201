"""Bytes to lines: the file opened (gzip or plain, hashed as it is read), told from binary, split into bounded lines."""

from __future__ import annotations

import codecs
import gzip
import hashlib
import io
import zlib
from collections.abc import Iterator
from typing import IO

from objectmap.io.carmen.errors import CarmenFormatError
from objectmap.io.carmen.messages import _HEAD_BYTES, MAX_LINE_BYTES


# ---------------------------------------------------------------- reading
class _HashingRaw(io.RawIOBase):
    """A file that computes the sha256 of its bytes as they are read, so a
    run records the checksum of its input without reading it a second time.
    Bytes read again after a seek back (sniffing the head) count once; the
    digest is complete once the end of the file has been read."""

    def __init__(self, raw) -> None:
        self._raw = raw
        self._digest = hashlib.sha256()
        self._hashed = 0
        self._skipped = False  # a seek forward past unread bytes: no whole-file digest
        self.at_end = False

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        return self._raw.seek(offset, whence)

    def tell(self) -> int:
        return self._raw.tell()

    def readinto(self, buffer) -> int:
        pos = self._raw.tell()
        n = self._raw.readinto(buffer)
        if n:
            if pos > self._hashed:
                self._skipped = True
            elif pos + n > self._hashed:
                self._digest.update(memoryview(buffer)[self._hashed - pos : n])
                self._hashed = pos + n
        elif pos >= self._hashed:
            self.at_end = True
        return n

    def sha256(self) -> str | None:
        return self._digest.hexdigest() if self.at_end and not self._skipped else None

    def close(self) -> None:
        self._raw.close()
        super().close()


def _open_binary(path: str, hashing: list | None = None) -> IO[bytes]:
    """Open plain or gzipped (told by the magic bytes, not the suffix). With
    ``hashing`` (a list), the :class:`_HashingRaw` under the stream is appended to it."""
    try:
        raw = open(path, "rb", buffering=0)  # noqa: SIM115 - returned to the caller, who closes it
    except OSError as exc:
        raise CarmenFormatError(path, f"cannot open the file: {exc.strerror or exc}") from None
    hasher = _HashingRaw(raw)
    fh = io.BufferedReader(hasher)
    if hashing is not None:
        hashing.append(hasher)
    try:
        magic = fh.peek(2)[:2]
        if magic == b"\x1f\x8b":
            gz = gzip.GzipFile(fileobj=fh, mode="rb")
            gz.myfileobj = fh  # closing the gzip stream closes the file too
            return gz  # type: ignore[return-value]
        return fh
    except OSError as exc:
        fh.close()
        raise CarmenFormatError(path, f"cannot read the file: {exc.strerror or exc}") from None


def _sniff(path: str, fh: IO[bytes]) -> None:
    """Refuse empty and binary files before parsing line by line."""
    try:
        head = fh.read(_HEAD_BYTES)
        fh.seek(0)
    except (OSError, EOFError, zlib.error) as exc:
        raise CarmenFormatError(path, f"cannot read the file (corrupt gzip?): {exc}") from None
    if not head:
        raise CarmenFormatError(path, "empty file; expected a CARMEN log (one message per line)")
    # Text may hold the odd stray byte (a bad line is a line error); data that
    # is NUL-bearing or more than 1% undecodable or control bytes is binary.
    undecodable = codecs.getincrementaldecoder("utf-8")("replace").decode(head, final=False).count("\ufffd")
    controls = sum(head.count(bytes([c])) for c in range(32) if c not in (9, 10, 12, 13))
    if b"\x00" in head or undecodable + controls > 0.01 * len(head):
        raise CarmenFormatError(path, "binary data, not a CARMEN log (expected ASCII text, one message per line)")


def _lines(path: str, fh: IO[bytes]) -> Iterator[tuple[int, bytes | None, bool]]:
    """(line number, raw bytes or None if over-long, ends with newline)."""
    lineno = 0
    while True:
        try:
            raw = fh.readline(MAX_LINE_BYTES + 1)
            if len(raw) > MAX_LINE_BYTES and not raw.endswith(b"\n"):
                # Drain the rest of the over-long line in bounded pieces.
                while True:
                    rest = fh.readline(MAX_LINE_BYTES)
                    if not rest or rest.endswith(b"\n"):
                        break
                lineno += 1
                yield lineno, None, True
                continue
        except (OSError, EOFError, zlib.error) as exc:
            where = str(lineno + 1)
            raise CarmenFormatError(path, f"reading failed (truncated or corrupt gzip?): {exc}", where) from None
        except ValueError:  # the file was closed under us (CarmenReader.close)
            raise CarmenFormatError(path, "the reader was closed during iteration", str(lineno + 1)) from None
        if not raw:
            return
        lineno += 1
        yield lineno, raw, raw.endswith(b"\n")


def _first_words(path: str) -> Iterator[bytes]:
    """The message names of a file, cheaply (used to choose the message kind)."""
    fh = _open_binary(path)
    try:
        for _, raw, _ in _lines(path, fh):
            if raw:
                head = raw[:32].split(None, 1)
                if head:
                    yield head[0]
    finally:
        fh.close()
