"""objectmap: map a changing world with a 2D laser and discover the objects in it.

Implements Modayil & Kuipers, *Towards Bootstrap Learning for Object
Discovery*: scan-matching pose-graph SLAM on GTSAM with an occupancy grid whose
cells are transient or permanent, then individuation, tracking, image
description and categorization of the objects in it.
"""

from objectmap.config import Config, ConfigError, load_config
from objectmap.io import open_log
from objectmap.types import (
    CellLabel,
    LocalizedScan,
    Pose,
    PoseQuality,
    ReadingLabel,
    Scan,
    Snapshot,
    TrackStatus,
)

__version__ = "0.1.0"


def __getattr__(name):
    # The pipeline pulls in GTSAM; import it only when asked for.
    if name in ("Pipeline", "StepResult"):
        from objectmap import pipeline

        return getattr(pipeline, name)
    raise AttributeError(name)


__all__ = [
    "Config",
    "ConfigError",
    "load_config",
    "open_log",
    "Pipeline",
    "StepResult",
    "Pose",
    "PoseQuality",
    "ReadingLabel",
    "CellLabel",
    "Scan",
    "LocalizedScan",
    "Snapshot",
    "TrackStatus",
]
