"""Lifelong mapping: a new session starts from what an earlier one learnt (``--from``).

* ``--from RUN``: a run folder's saved state (:mod:`objectmap.slam.state`).
  Without ``--localize`` the new log *continues* the run: its keyframes extend
  the saved graph, close loops against the saved keyframes, and one final
  optimisation moves everything; the grid keeps its ever-free memory. The
  category library of the run (``categories.json``) is the new run's start,
  and its object library the objects whose fate the new run reports
  (``changes.json``, :mod:`objectmap.objects.changes`).
* ``--from RUN --localize``: the map is frozen and the robot localized in it
  (:class:`objectmap.slam.relocalize.Localizer`).
* ``--from map.yaml`` (ROS map_server) or ``--from BAG`` (its
  ``nav_msgs/OccupancyGrid`` on ``/map``): free cells count as seen free
  (transient), occupied ones as permanent. With ``--localize`` the robot is
  localized in it; without, a new map is made in its frame, the ROS map's
  cells labelling readings as well (``Slam.start_on_map``).

The folder named by ``--from`` is only read.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from objectmap.config import Config
from objectmap.errors import InputError
from objectmap.slam.state import StateError, has_state, load_state
from objectmap.types import Pose

_BAG_SUFFIXES = (".bag", ".mcap", ".db3")


class PriorError(InputError):
    """A --from that cannot be used: names the file and what was expected."""


@dataclass(frozen=True, eq=False)
class Prior:
    """The SLAM stage a new session starts with, and what run.json says about it."""

    slam: object  # Slam (continue) or Localizer
    categories: dict | None  # the earlier run's category library (its JSON), if it has one
    info: dict  # run.json's "from"
    categories_source: Path | None = None
    objects: tuple | None = None  # the earlier run's object library (KnownObject), None from a ROS map


def parse_initial_pose(values) -> Pose | None:
    """``--initial-pose X Y THETA`` (metres, metres, degrees) as a Pose."""
    if values is None:
        return None
    x, y, theta_deg = (float(v) for v in values)
    if not all(math.isfinite(v) for v in (x, y, theta_deg)):
        raise PriorError(f"--initial-pose {' '.join(map(str, values))}: expected three finite numbers (X Y in metres, "
                         "THETA in degrees)")
    return Pose(x, y, math.radians(theta_deg))


def same_folder(a: str | Path, b: str | Path) -> bool:
    try:
        return Path(a).resolve() == Path(b).resolve()
    except OSError:
        return False


def open_prior(source: str | Path, cfg: Config, *, localize: bool, initial_pose: Pose | None = None) -> Prior:
    """Load ``--from`` and build the SLAM stage for the new session."""
    from objectmap.slam.grid import OccupancyGrid
    from objectmap.slam.relocalize import Localizer

    src = Path(source)
    t0 = time.perf_counter()
    info: dict = {"source": str(src.resolve()), "mode": "localize" if localize else "continue"}
    if src.is_dir() and has_state(src):
        state = load_state(src, required=("grid_offset", "kf_keys"))
        info["state_version"] = state.manifest["version"]
        info["state_bytes"] = state.manifest["bytes"]
        try:
            if localize:
                grid = OccupancyGrid(_grid_config(cfg, state.resolution))
                grid.restore_arrays(state.arrays)
                slam = Localizer(cfg.slam, cfg.grid, grid, initial=initial_pose, keyframes=len(state.arrays["kf_keys"]))
            else:
                if not math.isclose(state.resolution, cfg.grid.resolution_m, rel_tol=1e-9):
                    raise ValueError(f"the saved grid has cells of {state.resolution:g} m and this configuration "
                                     f"{cfg.grid.resolution_m:g} m (grid.resolution_m): continue with the same cells")
                from objectmap.slam.mapping import Slam

                slam = Slam(cfg.slam, cfg.grid)
                slam.resume(state.arrays, start=initial_pose, search=lambda pts: _search(slam, cfg, pts))
        except (ValueError, KeyError) as exc:
            raise StateError(src / "state.npz", f"cannot be used: {exc}") from None
        info["keyframes"] = int(len(state.arrays["kf_keys"]))
        info["scans"] = int(len(state.arrays["scan_stamps"]))
        run_json = src / "run.json"
        if run_json.is_file():
            import json

            try:
                info["run_id"] = json.loads(run_json.read_text()).get("run_id")
            except (OSError, ValueError, AttributeError):
                info["run_id"] = None
        objects = _library(state.manifest, src / "state.json")
        info["known_objects"] = len(objects)
        info["load_seconds"] = round(time.perf_counter() - t0, 4)
        return Prior(slam, state.manifest.get("categories"), info, src / "state.json", objects)
    if src.is_dir() and not (src / "metadata.yaml").is_file():
        raise PriorError(f"{src}: neither a run folder with a saved state (state.json) nor a ROS 2 bag")
    if src.suffix in (".yaml", ".yml"):
        image, resolution, origin = read_map_server(src)
        info["kind"] = "map_server"
    elif src.is_dir() or src.suffix in _BAG_SUFFIXES:
        image, resolution, origin = read_bag_map(src)
        info["kind"] = "bag /map"
    else:
        raise PriorError(f"{src}: --from takes a run folder, a map_server map.yaml or a bag with a /map")
    grid = OccupancyGrid(_grid_config(cfg, resolution))
    grid.restore_arrays(occupancy_arrays(image, resolution, origin, grid))
    try:
        if localize:
            slam = Localizer(cfg.slam, cfg.grid, grid, initial=initial_pose)
        else:
            from objectmap.slam.mapping import Slam

            slam = Slam(cfg.slam, cfg.grid)
            slam.start_on_map(grid, initial_pose)
    except ValueError as exc:
        raise PriorError(f"{src}: {exc}") from None
    info["load_seconds"] = round(time.perf_counter() - t0, 4)
    return Prior(slam, None, info)


def _library(manifest: dict, source: Path) -> tuple:
    """The object library saved with a state (none in a state written before there was one)."""
    from objectmap.objects.changes import read_library

    data = manifest.get("objects")
    return () if data is None else read_library(data, source)


def _search(slam, cfg: Config, thinned: np.ndarray):
    """The global search of a continued run's first scan, over the saved map (built only if it is needed)."""
    from objectmap.slam.relocalize import GlobalSearch, map_points

    walls = map_points(slam.grid)
    return GlobalSearch(cfg.slam.matcher, walls).find(thinned) if len(walls) else None


def _grid_config(cfg: Config, resolution: float):
    return cfg.grid.model_copy(update={"resolution_m": float(resolution)})


# ---------------------------------------------------------------- ROS maps
def occupancy_arrays(occ: np.ndarray, resolution: float, origin: tuple[float, float], grid) -> dict[str, np.ndarray]:
    """Grid arrays (``OccupancyGrid.restore_arrays``) of a ROS map: ``occ`` (H, W) int8, row 0 = min y, -1 unknown,
    else occupancy in percent. Free cells are seen free (transient), occupied ones permanent; no records (the map
    is frozen)."""
    from objectmap.slam import grid as g

    pad = 4  # the grid keeps touched cells away from its border
    h, w = occ.shape
    lo = np.zeros((h + 2 * pad, w + 2 * pad), dtype=np.int16)
    fl = np.zeros(lo.shape, dtype=np.uint8)
    occupied = occ > round(100 * grid.cfg.occupied_probability)
    free = (occ >= 0) & (occ < round(100 * grid.cfg.unoccupied_probability))
    inner = (slice(pad, pad + h), slice(pad, pad + w))
    lo[inner][occupied], lo[inner][free] = grid._q_max, grid._q_min
    fl[inner][occupied | free] = g._OBSERVED
    fl[inner][free] |= g._WAS_FREE | g._TRANSIENT
    ox, oy = origin[0] / resolution, origin[1] / resolution
    offset = (round(oy) - pad, round(ox) - pad)
    empty = np.empty(0, dtype=np.int64)
    return {
        "grid_logodds": lo, "grid_flags": fl, "grid_offset": np.array(offset, dtype=np.int64),
        "grid_resolution": np.array(float(resolution)), "rec_submap": empty, "rec_seq": empty,
        "rec_ref": np.empty((0, 3)), "rec_placed": np.empty((0, 3)), "rec_base": np.empty((0, 2), dtype=np.int64),
        "rec_count": empty, "rec_dy": np.empty(0, dtype=np.int32), "rec_dx": np.empty(0, dtype=np.int32),
        "rec_delta": np.empty(0, dtype=np.int16), "rec_flags": np.empty(0, dtype=np.uint8),
    }


def _check_origin(path, resolution: float, origin) -> tuple[float, float]:
    x, y = float(origin[0]), float(origin[1])
    yaw = float(origin[2]) if len(origin) > 2 else 0.0
    if abs(yaw) > 1e-6:
        raise PriorError(f"{path}: origin yaw {yaw} rad; only maps with yaw 0 are supported")
    for v, name in ((x, "x"), (y, "y")):
        cells = v / resolution
        if abs(cells - round(cells)) > 0.05:
            raise PriorError(f"{path}: origin {name} = {v} m is not a whole number of {resolution} m cells "
                             "(the map's cells would not sit on the grid's lattice)")
    return x, y


def read_map_server(path: str | Path) -> tuple[np.ndarray, float, tuple[float, float]]:
    """A map_server ``map.yaml`` and its PGM as (occupancy int8 with row 0 = min y, resolution, origin)."""
    from objectmap.io.mapfile import read_pgm

    path = Path(path)
    try:
        meta = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise PriorError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise PriorError(f"{path}: not YAML ({exc})") from None
    if not isinstance(meta, dict):
        raise PriorError(f"{path}: expected a map_server map.yaml (image, resolution, origin, thresholds)")
    try:
        image = path.parent / str(meta["image"])
        resolution = float(meta["resolution"])
        origin = [float(v) for v in meta["origin"]]
        occ_t, free_t = float(meta.get("occupied_thresh", 0.65)), float(meta.get("free_thresh", 0.196))
        negate = int(meta.get("negate", 0))
        mode = str(meta.get("mode", "trinary"))
    except (KeyError, TypeError, ValueError) as exc:
        raise PriorError(f"{path}: field {exc} missing or not a number (expected image, resolution, origin)") from None
    if not resolution > 0 or len(origin) < 2:
        raise PriorError(f"{path}: resolution must be > 0 and origin [x, y, yaw]")
    if image.suffix.lower() != ".pgm":
        raise PriorError(f"{image}: only PGM map images are read")
    try:
        pix = read_pgm(image).astype(np.float64)
    except OSError as exc:
        raise PriorError(f"{image}: cannot read: {exc.strerror or exc}") from None
    except (ValueError, IndexError) as exc:
        raise PriorError(f"{image}: not a binary 8-bit PGM ({exc})") from None
    p = pix / 255.0 if negate else (255.0 - pix) / 255.0
    occ = np.full(pix.shape, -1, dtype=np.int8)
    if mode == "raw":
        occ = np.where(pix <= 100, pix, -1).astype(np.int8)
    else:
        occ[p > occ_t] = 100
        occ[p < free_t] = 0
    return occ[::-1].copy(), resolution, _check_origin(path, resolution, origin)


def read_bag_map(path: str | Path) -> tuple[np.ndarray, float, tuple[float, float]]:
    """The last ``nav_msgs/OccupancyGrid`` of a bag (``/map`` when there are several topics)."""
    from objectmap.io.rosbag.storage import _open_any_reader, _topics_of_type

    _, reader = _open_any_reader(path)  # opened
    try:
        topics = _topics_of_type(reader, "nav_msgs/msg/OccupancyGrid")
        if not topics:
            raise PriorError(f"{path}: no nav_msgs/OccupancyGrid topic (a bag's /map) in it")
        topic = "/map" if "/map" in topics else topics[0]
        conns = [c for c in reader.connections if c.topic == topic]
        last = None
        for conn, _, raw in reader.messages(conns):
            last = (conn, raw)
        if last is None:
            raise PriorError(f"{path}: {topic} holds no message")
        msg = reader.deserialize(last[1], last[0].msgtype)
    finally:
        reader.close()
    info = msg.info
    w, h, res = int(info.width), int(info.height), float(info.resolution)
    data = np.asarray(msg.data, dtype=np.int8)
    if w * h != len(data) or not res > 0:
        raise PriorError(f"{path}: {topic}: {len(data)} cells for {w} x {h} at resolution {res}")
    q = info.origin.orientation
    yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
    origin = _check_origin(f"{path} ({topic})", res, (info.origin.position.x, info.origin.position.y, yaw))
    return data.reshape(h, w), res, origin
