"""A run folder, read back for pictures and exports.

``objectmap run LOG --out DIR`` leaves a folder of plain files (see
:mod:`objectmap.run`). :class:`RunFolder` reads each one on first use only, so
a figure that needs the map does not pay for ``labels.npz``, and turns every
problem (a missing file, bad JSON, a missing key) into one
:class:`RunFolderError` naming the file and what was expected there, which
the command line prints as ``objectmap: error: ...``.

What is read is turned into frozen values (:class:`MapImage`,
:class:`PoseGraph`, :class:`Frame`, :class:`ObjectView`, ...), so figure and
export code works on typed data, never on raw JSON dicts.

The input log is re-read (for one scan's readings in Figure 1, snapshots in
Figure 2 and ``/scan`` in an export) only if it is still where ``run.json``
says and has the same sha256 as when the run read it; otherwise
:meth:`RunFolder.log_problem` says why, and callers draw or export without it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from objectmap.geometry import as_points, readonly
from objectmap.objects.scene import StaticEnvironment
from objectmap.runfolder import (SWITCHES, RunFolderError, checked_file, file_checksum, read_labels, read_manifest,
                                 read_run_json)
from objectmap.runfolder.reader import Frame, TrackLog, read_track_log
from objectmap.userfile import load_json_file, load_yaml_file
from objectmap.types import TRACK_KINDS, Pose, TrackStatus




def _points(value, where: str) -> np.ndarray:
    """(n, 2) float array from a JSON list of [x, y]; ``where`` names it for errors."""
    try:
        return readonly(as_points(value if value else np.empty((0, 2)), where), copy=False)
    except (TypeError, ValueError) as exc:
        raise RunFolderError(f"{where}: expected a list of [x, y] pairs ({exc})") from None


_SWITCHES = SWITCHES


# ------------------------------------------------------------------ values
@dataclass(frozen=True, eq=False)
class MapImage:
    """``map.pgm`` + ``map.yaml``: row 0 is the top (largest y), 0 = occupied,
    254 = free, 205 = unknown (ROS map_server, ``negate: 0``)."""

    image: np.ndarray
    resolution: float
    origin: tuple[float, float]
    occupied_thresh: float
    free_thresh: float

    @property
    def shape(self) -> tuple[int, int]:
        return self.image.shape  # type: ignore[return-value]

    def extent(self) -> tuple[float, float, float, float]:
        """(left, right, bottom, top) in metres, for ``imshow(..., origin="upper")``."""
        h, w = self.image.shape
        ox, oy = self.origin
        return (ox, ox + w * self.resolution, oy, oy + h * self.resolution)

    def occupancy(self) -> np.ndarray:
        """int8 ROS OccupancyGrid values (100 occupied, 0 free, −1 unknown),
        row 0 at the **bottom** (the origin), as map_server converts a trinary map."""
        p = (255.0 - self.image.astype(np.float64)) / 255.0
        out = np.full(self.image.shape, -1, dtype=np.int8)
        out[p > self.occupied_thresh] = 100
        out[p < self.free_thresh] = 0
        return out[::-1].copy()


@dataclass(frozen=True, eq=False)
class PoseGraph:
    """``graph.g2o``: keyframe sensor poses and the active factors.

    ``edges`` rows are (i, j) keyframe keys. A factor between keyframes that
    are not consecutive is a loop closure (the front end only links each
    keyframe to the one before it)."""

    keys: np.ndarray  # (n,) int
    poses: np.ndarray  # (n, 3) x, y, θ
    edges: np.ndarray  # (m, 2) int
    fixed: tuple[int, ...] = ()

    def pose_of(self, keys: np.ndarray) -> np.ndarray:
        index = {int(k): i for i, k in enumerate(self.keys)}
        return self.poses[[index[int(k)] for k in keys]] if len(keys) else np.empty((0, 3))

    @property
    def loop_closures(self) -> np.ndarray:
        """The (i, j) rows with |i − j| > 1."""
        return self.edges[np.abs(self.edges[:, 0] - self.edges[:, 1]) > 1] if len(self.edges) else self.edges

    @property
    def sequential(self) -> np.ndarray:
        return self.edges[np.abs(self.edges[:, 0] - self.edges[:, 1]) <= 1] if len(self.edges) else self.edges


def _kind(value) -> str | None:
    if value is not None and value not in TRACK_KINDS:
        raise ValueError(f"kind must be one of {TRACK_KINDS}, got {value!r}")
    return value


@dataclass(frozen=True, eq=False)
class ObjectView:
    """One tracker of ``objects.json``. ``trajectory`` rows are (stamp, x, y);
    ``shape_snapshots`` the shape model split into its snapshots in the order
    they joined it (empty when the run predates ``shape_snapshot_sizes`` or
    the tracker has no model). ``kind`` is the tracker's last kind
    (:data:`objectmap.types.TRACK_KINDS`; None for a run that predates it)."""

    id: int
    first_stamp: float
    last_stamp: float
    state: str
    last_state: str
    moving: bool
    category: int | None
    trajectory: np.ndarray
    shape_model: np.ndarray  # (n, 2), possibly empty
    shape_snapshots: tuple[np.ndarray, ...] = ()
    kind: str | None = None


@dataclass(frozen=True, eq=False)
class CategoryView:
    """One category of ``categories.json``: its standard shape image
    (snapshots in the canonical frame), hull and members."""

    id: int
    members: tuple[int, ...]
    snapshots: tuple[np.ndarray, ...]
    hull: np.ndarray
    radius_m: float


@dataclass(frozen=True, eq=False)
class SceneEntity:
    """One entity of ``scene.json``. ``kind`` is "moving", "classified" or
    "other"; ``outline`` is the trajectory's (x, y) for a mover, the hull for a
    classified object, the current snapshot for the others."""

    kind: str
    id: int
    position: np.ndarray
    outline: np.ndarray
    category: int | None = None
    state: str | None = None
    ended: bool = False


@dataclass(frozen=True, eq=False)
class SceneView:
    """``scene.json`` (Figure 5(d) as data): the robot, the permanent cells
    and the entities."""

    stamp: float | None
    robot: Pose
    static: StaticEnvironment
    entities: tuple[SceneEntity, ...]

    def permanent_mask(self) -> np.ndarray:
        """(rows, cols) bool grid of the permanent cells, row 0 at the origin (bottom)."""
        rows, cols = self.static.shape
        mask = np.zeros(rows * cols, dtype=bool)
        runs = self.static.runs
        if len(runs):
            n = runs[:, 2]
            starts = np.repeat(runs[:, 0] * cols + runs[:, 1] - (np.cumsum(n) - n), n)
            mask[starts + np.arange(int(n.sum()))] = True
        return mask.reshape(rows, cols)

    def of_kind(self, kind: str) -> tuple[SceneEntity, ...]:
        return tuple(e for e in self.entities if e.kind == kind)


@dataclass(frozen=True, eq=False)
class ScanReadings:
    """One scan of the input log with its run's labels: ``points`` are the
    map-frame endpoints of the beams that had a valid reading, ``labels``
    their :class:`~objectmap.types.ReadingLabel` values, ``pose`` the sensor
    pose they were projected with (the one SLAM gave the scan online, as the
    object stages saw it)."""

    index: int
    stamp: float
    pose: Pose
    points: np.ndarray
    labels: np.ndarray


# -------------------------------------------------------------- the folder
#: A run's JSON outputs (scene, objects, categories) hold one entry per object: megabytes at most.
RUN_FILE_MAX_BYTES = 64 << 20


@dataclass(frozen=True, eq=False)
class RunFolder:
    """Lazy, read-only access to one run folder (see module doc).

    ``truth`` is an optional TUM file of true sensor poses; without it
    ``truth.tum`` in the folder, then next to the input log (a simulator
    folder holds ``log.clf`` and ``truth.tum``), is used when present.
    """

    path: Path
    truth: Path | None = None
    _scan_cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))
        if self.truth is not None:
            object.__setattr__(self, "truth", Path(self.truth))
        if not self.path.is_dir():
            raise RunFolderError(f"{self.path}: not a folder; expected the output folder of `objectmap run`")
        # Every file at once, not each on first use: a report or export must
        # not draw some panels from one run and some from another.
        for name in self._manifest or ():
            checked_file(self.path, name, self._manifest)

    def file(self, name: str) -> Path:
        """The path of one output, checked to exist."""
        p = checked_file(self.path, name, self._manifest)
        if not p.is_file():
            switch = _SWITCHES.get(name)
            why = (f"the run writes it unless {switch} is off" if switch
                   else "every run folder of `objectmap run` holds it")
            raise RunFolderError(f"{p}: missing; {why}")
        return p

    @functools.cached_property
    def _manifest(self) -> dict | None:
        return read_manifest(self.path)

    def has(self, name: str) -> bool:
        return (self.path / name).is_file()

    def _json(self, name: str):
        return load_json_file(self.file(name), RunFolderError, f"run's {name}", max_bytes=RUN_FILE_MAX_BYTES)

    def _object(self, name: str, *keys: str) -> dict:
        data = self._json(name)
        if not isinstance(data, dict):
            raise RunFolderError(f"{self.path / name}: expected a JSON object, got {type(data).__name__}")
        for k in keys:
            if k not in data:
                raise RunFolderError(f"{self.path / name}: missing key {k!r}")
        return data

    # ----------------------------------------------------------- run.json
    @functools.cached_property
    def info(self) -> dict:
        """``run.json`` as written (versions, input, counts, seconds, stage_seconds ...)."""
        self.file("run.json")
        return read_run_json(self.path)

    @property
    def counts(self) -> dict[str, int]:
        counts = self.info.get("counts") or {}
        if not isinstance(counts, dict):
            raise RunFolderError(f"{self.path / 'run.json'}: 'counts' must be an object")
        return counts

    @property
    def stage_seconds(self) -> dict[str, float]:
        stages = self.info.get("stage_seconds") or {}
        if not isinstance(stages, dict) or not all(isinstance(v, (int, float)) for v in stages.values()):
            raise RunFolderError(f"{self.path / 'run.json'}: 'stage_seconds' must map stage names to seconds")
        return {str(k): float(v) for k, v in stages.items()}

    @functools.cached_property
    def config_text(self) -> str:
        return self.file("config.yaml").read_text()

    @functools.cached_property
    def config(self):
        """The run's effective :class:`~objectmap.config.Config`."""
        from objectmap.config import ConfigError, load_config

        try:
            return load_config(self.file("config.yaml"), migrate=True)  # a folder written before `experimental`
        except ConfigError as exc:
            raise RunFolderError(str(exc)) from None

    # ------------------------------------------------------- map, poses
    @functools.cached_property
    def map(self) -> MapImage:
        from objectmap.io.mapfile import read_pgm

        yml = self.file("map.yaml")
        meta = load_yaml_file(yml, RunFolderError, "map description")
        if not isinstance(meta, dict):
            raise RunFolderError(f"{yml}: expected a mapping with image, resolution, origin")
        for k in ("image", "resolution", "origin", "occupied_thresh", "free_thresh"):
            if k not in meta:
                raise RunFolderError(f"{yml}: missing key {k!r}")
        pgm = self.path / str(meta["image"])
        if not pgm.is_file():
            raise RunFolderError(f"{pgm}: missing (named by {yml.name} 'image')")
        try:
            image = read_pgm(pgm)
        except (ValueError, IndexError) as exc:
            raise RunFolderError(f"{pgm}: not a binary PGM map ({exc})") from None
        try:
            origin = (float(meta["origin"][0]), float(meta["origin"][1]))
            res = float(meta["resolution"])
        except (TypeError, ValueError, IndexError):
            raise RunFolderError(f"{yml}: 'resolution' must be a number and 'origin' [x, y, yaw]") from None
        if not res > 0:
            raise RunFolderError(f"{yml}: 'resolution' must be > 0, got {res}")
        image = image.copy()
        image.flags.writeable = False
        return MapImage(image, res, origin, float(meta["occupied_thresh"]), float(meta["free_thresh"]))

    @functools.cached_property
    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """``trajectory.tum``: (stamps (n,), sensor poses (n, 3)), one per scan."""
        from objectmap.io.errors import LogError
        from objectmap.io.tum import read_tum

        try:
            stamps, poses = read_tum(self.file("trajectory.tum"))
        except LogError as exc:
            raise RunFolderError(str(exc)) from None
        return readonly(stamps), readonly(poses)

    @functools.cached_property
    def truth_trajectory(self) -> tuple[Path, np.ndarray, np.ndarray] | None:
        """(file, stamps, true sensor poses) when a truth is known, else None."""
        from objectmap.io.errors import LogError
        from objectmap.io.tum import read_tum

        candidates = [self.truth] if self.truth is not None else [self.path / "truth.tum"]
        if self.truth is None and self.log_path is not None:
            candidates.append(self.log_path.parent / "truth.tum")
        for p in candidates:
            if p is not None and p.is_file():
                try:
                    stamps, poses = read_tum(p)
                except LogError as exc:
                    raise RunFolderError(str(exc)) from None
                return p, readonly(stamps), readonly(poses)
        if self.truth is not None:
            raise RunFolderError(f"{self.truth}: no such truth file (expected a TUM trajectory of true sensor poses)")
        return None

    @functools.cached_property
    def graph(self) -> PoseGraph:
        p = self.file("graph.g2o")
        keys, poses, edges, fixed = [], [], [], []
        for lineno, line in enumerate(p.read_text().splitlines(), 1):
            parts = line.split()
            if not parts:
                continue
            try:
                if parts[0] == "VERTEX_SE2":
                    keys.append(int(parts[1]))
                    poses.append((float(parts[2]), float(parts[3]), float(parts[4])))
                elif parts[0] == "EDGE_SE2":
                    edges.append((int(parts[1]), int(parts[2])))
                elif parts[0] == "FIX":
                    fixed.append(int(parts[1]))
                else:
                    raise ValueError(f"unknown record {parts[0]!r}")
            except (ValueError, IndexError) as exc:
                raise RunFolderError(f"{p}:{lineno}: expected VERTEX_SE2 id x y θ, EDGE_SE2 i j ... or FIX id ({exc})") from None
        known = set(keys)
        for i, j in edges:
            if i not in known or j not in known:
                raise RunFolderError(f"{p}: EDGE_SE2 {i} {j} names a vertex that is not in the file")
        return PoseGraph(readonly(keys, np.int64), readonly(np.reshape(poses, (-1, 3))), readonly(np.reshape(edges, (-1, 2)), np.int64),
                         tuple(fixed))

    # ----------------------------------------------------------- objects
    @functools.cached_property
    def track_log(self) -> TrackLog:
        """``tracks.jsonl`` (:func:`objectmap.runfolder.reader.read_track_log`, as eval reads it)."""
        return read_track_log(self.file("tracks.jsonl"))

    @property
    def frames(self) -> tuple[Frame, ...]:
        """``tracks.jsonl``, one :class:`Frame` per scan."""
        return self.track_log.frames

    @functools.cached_property
    def objects(self) -> tuple[ObjectView, ...]:
        name = "objects.json"
        doc = self._object(name, "objects")
        out = []
        for k, o in enumerate(doc["objects"]):
            where = f"{self.path / name}: objects[{k}]"
            try:
                traj = np.asarray(o["trajectory"], dtype=np.float64).reshape(-1, 3)
                model = _points(o.get("shape_model"), f"{where}.shape_model")
                sizes = o.get("shape_snapshot_sizes")
                snaps: tuple[np.ndarray, ...] = ()
                if sizes:
                    if sum(sizes) != len(model):
                        raise RunFolderError(f"{where}.shape_snapshot_sizes: add up to {sum(sizes)}, "
                                             f"but shape_model has {len(model)} points")
                    snaps = tuple(np.split(model, np.cumsum(sizes)[:-1]))
                out.append(ObjectView(
                    id=int(o["id"]), first_stamp=float(o["first_stamp"]), last_stamp=float(o["last_stamp"]),
                    state=str(o["state"]), last_state=str(o.get("last_state", o["state"])), moving=bool(o["moving"]),
                    category=None if o.get("category") is None else int(o["category"]),
                    trajectory=readonly(traj), shape_model=model, shape_snapshots=snaps, kind=_kind(o.get("kind")),
                ))
            except KeyError as exc:
                raise RunFolderError(f"{where}: missing key {exc}") from None
            except (TypeError, ValueError) as exc:
                raise RunFolderError(f"{where}: {exc}") from None
        return tuple(out)

    @functools.cached_property
    def categories(self) -> tuple[CategoryView, ...]:
        name = "categories.json"
        doc = self._object(name, "categories")
        out = []
        for k, c in enumerate(doc["categories"]):
            where = f"{self.path / name}: categories[{k}]"
            try:
                snaps = tuple(_points(s, f"{where}.snapshots[{i}]") for i, s in enumerate(c["snapshots"]))
                out.append(CategoryView(int(c["id"]), tuple(int(m) for m in c["members"]), snaps,
                                        _points(c.get("hull"), f"{where}.hull"), float(c["radius_m"])))
            except KeyError as exc:
                raise RunFolderError(f"{where}: missing key {exc}") from None
        return tuple(out)

    @functools.cached_property
    def scene(self) -> SceneView:
        name = "scene.json"
        doc = self._object(name, "robot", "static", "moving_objects", "classified_objects", "other_objects")
        where = self.path / name
        try:
            r = doc["robot"]
            robot = Pose(float(r["x"]), float(r["y"]), float(r["theta"]))
            st = doc["static"]
            runs = np.asarray(st["permanent_runs"], dtype=np.int64).reshape(-1, 3)
            runs.flags.writeable = False
            origin = (float(st["origin"][0]), float(st["origin"][1]))
            static = StaticEnvironment(origin, float(st["resolution_m"]), (int(st["rows"]), int(st["cols"])), runs)
            entities = []
            for e in doc["moving_objects"]:
                traj = np.asarray(e["trajectory"], dtype=np.float64).reshape(-1, 3)
                entities.append(SceneEntity("moving", int(e["id"]), readonly(e["position"]), readonly(traj[:, 1:])))
            for e in doc["classified_objects"]:
                entities.append(SceneEntity("classified", int(e["id"]), readonly(e["position"]), _points(e["hull"], f"{where}: hull"),
                                            category=int(e["category"]), ended=bool(e.get("ended", False))))
            for e in doc["other_objects"]:
                entities.append(SceneEntity("other", int(e["id"]), readonly(e["position"]),
                                            _points(e["snapshot"], f"{where}: snapshot"), state=str(e.get("state"))))
        except KeyError as exc:
            raise RunFolderError(f"{where}: missing key {exc}") from None
        except (TypeError, ValueError) as exc:
            raise RunFolderError(f"{where}: {exc}") from None
        stamp = doc.get("stamp")
        return SceneView(None if stamp is None else float(stamp), robot, static, tuple(entities))

    @functools.cached_property
    def labels(self) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """``labels.npz``: (stamps, per scan the label of every beam, −1 = no valid reading)."""
        p = self.file("labels.npz")
        try:
            stamps, rows = read_labels(p)
        except (OSError, KeyError, ValueError) as exc:
            raise RunFolderError(f"{p}: expected an npz with arrays labels, offsets, stamps ({exc})") from None
        return stamps, tuple(rows)

    @functools.cached_property
    def changes(self) -> dict | None:
        """``changes.json`` (what became of the objects of the run ``--from`` named) when present."""
        if not self.has("changes.json"):
            return None
        doc = self._object("changes.json", "known", "added", "counts")
        if not isinstance(doc["known"], list) or not isinstance(doc["added"], list):
            raise RunFolderError(f"{self.path / 'changes.json'}: known and added must be lists")
        return doc

    # --------------------------------------------------------------- eval
    @functools.cached_property
    def eval_metrics(self) -> dict | None:
        """``eval.json`` (written by ``objectmap eval all``) when present."""
        return self._object("eval.json") if self.has("eval.json") else None

    @functools.cached_property
    def eval_markdown(self) -> str | None:
        return (self.path / "eval.md").read_text() if self.has("eval.md") else None

    # ---------------------------------------------------------- the input log
    @functools.cached_property
    def _log(self) -> tuple[Path | None, str | None]:
        entry = self.info.get("input")
        if not isinstance(entry, dict) or not entry.get("path"):
            return None, "run.json does not name the input log"
        p = Path(str(entry["path"]))
        candidates = [p] if p.is_absolute() else [Path.cwd() / p, self.path / p]
        found = next((c for c in candidates if c.exists()), None)
        if found is None:
            return None, f"the input log {p} is no longer there"
        digest = entry.get("sha256")
        if digest and file_checksum(found) != digest:
            return None, f"the input log {found} has changed since the run (its sha256 differs from run.json's)"
        return found, None

    @property
    def log_path(self) -> Path | None:
        """The input log, when it is still there and unchanged (else None; see :meth:`log_problem`)."""
        return self._log[0]

    @property
    def log_problem(self) -> str | None:
        """Why the input log cannot be re-read, or None when it can."""
        return self._log[1]

    def scans(self) -> Iterator:
        """The input log's scans, read with the run's sensor settings.
        Raises RunFolderError when the log is unavailable (see :meth:`log_problem`)."""
        from objectmap.io import open_log, sensor_options

        if self.log_path is None:
            raise RunFolderError(f"{self.path}: cannot re-read the input log: {self.log_problem}")
        sensor = self.config.sensor
        with open_log(self.log_path, **sensor_options(sensor)) as reader:
            yield from reader

    def readings(self, indices: Iterable[int]) -> dict[int, ScanReadings]:
        """Map-frame readings and labels of the scans ``indices`` (positions in
        ``labels.npz`` / ``tracks.jsonl``), from one pass over the log; scans
        already read are cached.

        Scans are matched to the run's by stamp, so a run over the first part
        of a log (or one that dropped scans) still lines up."""
        wanted = {int(i) for i in indices} - set(self._scan_cache)
        if wanted:
            stamps, rows = self.labels
            poses = self._online_poses()
            by_stamp = {round(float(stamps[i]), 6): i for i in wanted if 0 <= i < len(stamps)}
            for scan in self.scans():
                i = by_stamp.pop(round(float(scan.stamp), 6), None)
                if i is not None:
                    row = rows[i]
                    if len(row) != scan.num_beams:
                        raise RunFolderError(f"{self.path / 'labels.npz'}: scan {i} has {len(row)} labels, "
                                             f"the log's scan at {scan.stamp:.6f} has {scan.num_beams} beams")
                    beams = np.flatnonzero(row >= 0)
                    r, a = scan.ranges[beams], scan.angles[beams]
                    pose = poses[i]
                    pts = pose.transform(np.column_stack((r * np.cos(a), r * np.sin(a))))
                    self._scan_cache[i] = ScanReadings(i, float(scan.stamp), pose, readonly(pts), readonly(row[beams], np.int8))
                if not by_stamp:
                    break
        return {i: self._scan_cache[i] for i in indices if i in self._scan_cache}

    def _online_poses(self) -> list[Pose]:
        """Per scan the pose the object stages used (``tracks.jsonl``), else the
        final optimized one (``trajectory.tum``)."""
        if self.has("tracks.jsonl"):
            return [f.pose for f in self.frames]
        return [Pose.from_array(p) for p in self.trajectory[1]]


def finite_radius(t: TrackStatus, default: float) -> float:
    """A tracker's radius, or ``default`` when this frame had no snapshot (NaN)."""
    return t.radius if math.isfinite(t.radius) and t.radius > 0 else default
