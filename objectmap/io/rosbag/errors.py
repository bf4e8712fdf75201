"""The bag readers' errors, and what rosbags (and the storage under it) raises on unreadable data."""

from __future__ import annotations

import sqlite3
import struct

from rosbags.highlevel import AnyReaderError
from rosbags.rosbag1 import ReaderError as Ros1ReaderError
from rosbags.rosbag2 import ReaderError as Ros2ReaderError
from rosbags.serde import SerdeError
from rosbags.typesys import TypesysError

from objectmap.io.errors import FormatError, LineError

# What rosbags (and the storage libraries under it) raise on unreadable data.
_READ_ERRORS = (
    AnyReaderError,
    Ros1ReaderError,
    Ros2ReaderError,
    SerdeError,
    TypesysError,
    sqlite3.Error,
    struct.error,
    OSError,
    EOFError,
    UnicodeDecodeError,
    ValueError,
    KeyError,
    IndexError,
    RuntimeError,
    AssertionError,
)


class BagFormatError(FormatError):
    """The bag as a whole is unusable: unreadable, or lacking a topic we need."""


class BagMessageError(LineError):
    """One message is unusable; ``skip_bad_lines=True`` skips it. ``where`` is
    ``topic#index`` with the message's 0-based index on that topic."""
