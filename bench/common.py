"""What the benchmark scripts share: where the repository and the data are,
a progress line, and reading a log into memory before it is timed."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from objectmap import open_log
from objectmap.datasets import data_root
from objectmap.types import Scan

__all__ = ["REPO", "TESTS_DATA", "data_root", "log", "read_scans"]

REPO = Path(__file__).resolve().parent.parent
TESTS_DATA = REPO / "tests" / "data"


def log(msg: str) -> None:
    print(f"[bench {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def read_scans(path: Path, limit: int | None = None, **options) -> tuple[list[Scan], int]:
    """The first ``limit`` scans of a log (all when None), and how many the log holds."""
    scans: list[Scan] = []
    total = 0
    with open_log(path, **options) as reader:
        for scan in reader:
            total += 1
            if limit is None or len(scans) < limit:
                scans.append(scan)
    if not scans:
        raise ValueError(f"{path}: no scans")
    return scans, total
