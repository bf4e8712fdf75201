"""Where the public datasets live: one setting, the ``OBJECTMAP_DATA`` variable.

The real logs (README, "Public datasets") are kept in one folder with
``carmen/`` and ``rosbag/`` inside. ``$OBJECTMAP_DATA`` names it; unset, it is
``~/objectmap_data``. Sweep specs write dataset paths as
``$OBJECTMAP_DATA/carmen/mit-csail.clf``, and the benchmarks look there too,
so a clone finds the data wherever the user keeps it.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["DATA_ENV", "DEFAULT_DATA_ROOT", "data_root", "expand_data_path"]

DATA_ENV = "OBJECTMAP_DATA"
DEFAULT_DATA_ROOT = "~/objectmap_data"
_PREFIXES = (f"${{{DATA_ENV}}}", f"${DATA_ENV}")


def data_root() -> Path:
    """``$OBJECTMAP_DATA``, else ``~/objectmap_data`` (not checked to exist)."""
    return Path(os.environ.get(DATA_ENV) or DEFAULT_DATA_ROOT).expanduser()


def expand_data_path(text: str) -> tuple[str, bool]:
    """``text`` with a leading ``$OBJECTMAP_DATA`` (or ``${OBJECTMAP_DATA}``)
    replaced by :func:`data_root`, and whether it had one."""
    for prefix in _PREFIXES:
        if text == prefix or text.startswith(prefix + "/"):
            return str(data_root()) + text[len(prefix):], True
    return text, False
