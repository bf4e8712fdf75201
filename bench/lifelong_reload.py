"""How long a saved run state takes to load (issue 25): read and check it, rebuild the SLAM stage to
continue, build the frozen map to localize. Medians of five, CPU and wall seconds.

    python bench/lifelong_reload.py RUN_FOLDER
"""

from __future__ import annotations

import statistics
import sys
import time

from objectmap.config import load_config
from objectmap.lifelong import open_prior
from objectmap.slam.state import load_state


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    src, cfg = argv[0], load_config()
    open_prior(src, cfg, localize=False)  # imports and compiled kernels out of the figures
    steps = {"read and check": lambda: load_state(src),
             "continue": lambda: open_prior(src, cfg, localize=False),
             "localize": lambda: open_prior(src, cfg, localize=True)}
    state = load_state(src)
    print(f"{src}: state.npz {state.manifest['bytes'] / 1e6:.2f} MB, {state.manifest['summary']}")
    for name, step in steps.items():
        cpu, wall = [], []
        for _ in range(5):
            c, w = time.process_time(), time.perf_counter()
            step()
            cpu.append(time.process_time() - c)
            wall.append(time.perf_counter() - w)
        print(f"  {name:15s} CPU {statistics.median(cpu):.3f} s, wall {statistics.median(wall):.3f} s (medians of 5)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
