"""objectmap: map a changing world with a 2D laser and discover the objects in it.

Implements Modayil & Kuipers, *Towards Bootstrap Learning for Object
Discovery*: scan-matching pose-graph SLAM on GTSAM with an occupancy grid whose
cells are transient or permanent, then individuation, tracking, image
description and categorization of the objects in it.
"""

import importlib

__version__ = "0.1.0"

# Every public name is imported on first use, so that importing the package
# (``python -m objectmap`` does, before the command line can catch Ctrl-C)
# costs nothing, and the pipeline's GTSAM loads only when asked for.
_LAZY = {
    "Config": "objectmap.config",
    "ConfigError": "objectmap.config",
    "load_config": "objectmap.config",
    "open_log": "objectmap.io",
    "Pipeline": "objectmap.pipeline",
    "StepResult": "objectmap.pipeline",
    **{name: "objectmap.types" for name in (
        "CellLabel", "LocalizedScan", "Pose", "PoseQuality", "ReadingLabel", "Scan", "Snapshot", "TrackStatus")},
}


def __getattr__(name):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(name)
    return getattr(importlib.import_module(module), name)


__all__ = list(_LAZY)
