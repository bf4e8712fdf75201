"""numba's ``njit`` with an on-disk cache where one can be written, in memory where not.

``cache=True`` makes numba refuse to decorate at all (``RuntimeError: cannot
cache function ...: no locator available``) when neither the package's
folder, ``NUMBA_CACHE_DIR`` nor the user's cache folder is writable: a
read-only installation, a container, a locked-down home. Then the kernels
are compiled in memory at each start instead (a second or two), and one line
says so.
"""

from __future__ import annotations

import sys

from numba import njit

_told = False


def njit_cached(**options):
    """``numba.njit(cache=True, **options)``, falling back to ``cache=False``."""

    def decorate(fn):
        global _told
        try:
            return njit(cache=True, **options)(fn)
        except RuntimeError as exc:
            if "cannot cache" not in str(exc):
                raise
            if not _told:
                _told = True
                print("objectmap: note: numba cannot cache its compiled kernels here (no writable folder beside the "
                      "package, in NUMBA_CACHE_DIR or in the user's cache); compiling them in memory at each start",
                      file=sys.stderr, flush=True)
            return njit(cache=False, **options)(fn)

    return decorate
