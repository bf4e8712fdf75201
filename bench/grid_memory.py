"""The grid's memory per 1,000 m² mapped and per 1,000 scans, from run folders (issue 27).

    python -m bench.grid_memory RUN [RUN ...]

Area observed: cells with the observed flag in the run's ``state.npz``. Grid arrays: 3 bytes per
cell the grid stores (int16 log-odds and uint8 flags: the tiles written, or the whole bounding box for
a run made before the grid was tiled); records: 7 bytes per entry (int16 offsets and change, uint8
flags), as ``run.json`` → ``memory`` counts them. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from objectmap.slam.grid.cells import _OBSERVED
from objectmap.slam.state import load_state

CELL_BYTES, ENTRY_BYTES = 3, 7


def row(run: Path) -> dict:
    info = json.loads((run / "run.json").read_text())
    state = load_state(run, required=("grid_offset",))
    res = state.resolution
    flags = state.arrays["grid_tile_flags"] if "grid_tile_flags" in state.arrays else state.arrays["grid_flags"]
    observed_m2 = int(np.count_nonzero(flags & _OBSERVED)) * res * res
    mem, scans = info["memory"], info["counts"]["scans"]
    grid_mb = mem.get("grid_cells_stored", mem["grid_cells"]) * CELL_BYTES / 1e6
    records_mb = mem["grid_record_entries"] * ENTRY_BYTES / 1e6
    return {"run": run.name, "scans": scans, "observed_m2": observed_m2, "box_m2": mem["grid_cells"] * res * res,
            "grid_mb": grid_mb, "records_mb": records_mb, "peak_rss_mb": mem["peak_rss_mb"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+")
    args = ap.parse_args(argv)
    print("| log | scans | area observed (m²) | grid bounding box (m²) | grid arrays (MB) | records (MB) | grid MB per "
          "1,000 m² observed | records MB per 1,000 m² | records MB per 1,000 scans | peak RSS (MB) |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for run in args.runs:
        r = row(run)
        per_area = 1000 / max(r["observed_m2"], 1e-9)
        print(f"| {r['run']} | {r['scans']} | {r['observed_m2']:,.0f} | {r['box_m2']:,.0f} | {r['grid_mb']:.1f} | "
              f"{r['records_mb']:.1f} | {r['grid_mb'] * per_area:.1f} | {r['records_mb'] * per_area:.1f} | "
              f"{1000 * r['records_mb'] / max(r['scans'], 1):.1f} | {r['peak_rss_mb'] or 0:,.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
