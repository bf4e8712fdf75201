"""The process's allocator, told to give large freed blocks back to the system.

glibc serves a block of at least ``M_MMAP_THRESHOLD`` bytes with its own ``mmap``, returned to the
system when freed. But each time such a block is freed it raises the threshold to that block's size
(up to 32 MB), and from then on blocks of that size come from the heap, whose freed middle is never
returned. SLAM allocates and frees arrays of a few megabytes on every scan (a reference's pyramid,
a replay's raster), so the heap's high-water mark, not what the run holds, sets the resident memory:
on acapulco about 90 MB of the peak. Setting the threshold once turns the raising off.
"""

from __future__ import annotations

import ctypes
import os
import sys

_M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter number
#: Blocks of this size or more are mapped on their own and returned when freed. The arrays that stay on
#: the heap's high-water mark are the matcher's tables of several MB; smaller blocks come from the heap,
#: so the run does not pay a fresh mapping for each (acapulco: peak 471 MB at glibc's 256 KB, 477 at
#: 4 MB, 566 letting it rise; system CPU 15 s and 10 s, against 2 s).
MMAP_THRESHOLD_BYTES = 4 << 20


def return_large_blocks() -> bool:
    """Fix glibc's mmap threshold at :data:`MMAP_THRESHOLD_BYTES`; True if the allocator took it (False on
    another C library or system, where nothing changes, and when the environment already sets the threshold:
    ``MALLOC_MMAP_THRESHOLD_`` or a ``glibc.malloc.mmap_threshold`` tunable is the user's choice and stays).
    ``objectmap`` commands call it first; a program embedding the pipeline may call it too."""
    if not sys.platform.startswith("linux"):
        return False
    if "MALLOC_MMAP_THRESHOLD_" in os.environ or "mmap_threshold" in os.environ.get("GLIBC_TUNABLES", ""):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES))
