"""The simulator's ground truth: what every beam hit and where everything was.

A simulation folder holds ``log.clf`` (what the robot sensed: the laser and
drifting odometry, as CARMEN), ``truth.tum`` (the true sensor pose of every
scan) and this module's two files:

``truth.npz`` (arrays only, loaded with ``allow_pickle=False``)
    ``stamps`` (N,)
        the scan stamps, equal to those in ``log.clf``;
    ``sensor_poses`` (N, 3)
        true sensor pose ``x, y, θ`` in the world frame (m, rad);
    ``beam_entity`` (N, B) int32
        what each beam hit: ``NO_RETURN`` (−1: max range or a dropout),
        ``STATIC_WORLD`` (0: walls, furniture and vegetation, which never
        move) or the id
        ``k ≥ 1`` of an entity;
    ``entity_poses`` (N, E, 3)
        pose of entity ``id = e + 1`` at each scan (a person: the midpoint of
        the legs, heading along the walk); NaN while it is not in the world;
    ``entity_moving`` (N, E) bool
        the entity moves at that scan (speed above :data:`MOVING_SPEED_MPS`).

``truth.json``
    ``{"format": "objectmap-sim-truth", "version": 1, "scenario", "seed",
    "laser": {...}, "entities": [{"id", "name", "kind", "class"}]}`` where
    ``kind`` is ``"object"`` or ``"person"`` and ``class`` the true class
    (``"person"`` for people).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from objectmap.errors import InputError
from objectmap.io.atomic import atomic_open, write_json
from objectmap.userfile import load_json_file

FORMAT = "objectmap-sim-truth"
VERSION = 1
NO_RETURN = -1
STATIC_WORLD = 0
MOVING_SPEED_MPS = 0.05
KINDS = ("object", "person")


class TruthError(InputError):
    """A ground-truth folder that is missing a file or holds the wrong thing."""


@dataclass(frozen=True)
class Entity:
    id: int  # ≥ 1; column id - 1 of entity_poses
    name: str
    kind: str  # "object" or "person"
    cls: str  # the true class, "person" for people

    def to_json(self) -> dict:
        return {"id": self.id, "name": self.name, "kind": self.kind, "class": self.cls}


@dataclass(frozen=True, eq=False)
class Truth:
    stamps: np.ndarray
    sensor_poses: np.ndarray
    beam_entity: np.ndarray
    entity_poses: np.ndarray
    entity_moving: np.ndarray
    entities: tuple[Entity, ...]
    scenario: str = ""
    seed: int = 0
    laser: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.stamps)
        e = len(self.entities)
        checks = {
            "sensor_poses": (self.sensor_poses, (n, 3)),
            "entity_poses": (self.entity_poses, (n, e, 3)),
            "entity_moving": (self.entity_moving, (n, e)),
        }
        for name, (a, shape) in checks.items():
            if a.shape != shape:
                raise TruthError(f"truth: {name} has shape {a.shape}, expected {shape}")
        if self.beam_entity.ndim != 2 or len(self.beam_entity) != n:
            raise TruthError(f"truth: beam_entity has shape {self.beam_entity.shape}, expected ({n}, beams)")
        ids = [x.id for x in self.entities]
        if ids != list(range(1, e + 1)):
            raise TruthError(f"truth: entity ids must be 1..{e} in order, got {ids}")
        bad = (self.beam_entity < NO_RETURN) | (self.beam_entity > e)
        if bad.any():
            i, j = map(int, np.argwhere(bad)[0])
            raise TruthError(f"truth: beam_entity[{i}, {j}] = {self.beam_entity[i, j]}, expected -1..{e}")

    @property
    def scans(self) -> int:
        return len(self.stamps)

    def entity(self, entity_id: int) -> Entity:
        return self.entities[entity_id - 1]

    def present(self) -> np.ndarray:
        """(N, E): the entity is in the world at that scan."""
        return np.isfinite(self.entity_poses[:, :, 0])

    def beams_on(self) -> np.ndarray:
        """(N, E): how many beams of each scan hit each entity."""
        e = len(self.entities)
        hits = np.zeros((self.scans, e + 2), dtype=np.int64)
        rows = np.repeat(np.arange(self.scans), self.beam_entity.shape[1])
        np.add.at(hits, (rows, self.beam_entity.ravel() + 1), 1)
        return hits[:, 2:]


def write_truth(folder: str | os.PathLike, truth: Truth) -> None:
    """Write ``truth.npz`` and ``truth.json`` atomically into ``folder``."""
    folder = Path(folder)
    with atomic_open(folder / "truth.npz", "wb") as fh:
        np.savez_compressed(
            fh,
            stamps=np.asarray(truth.stamps, dtype=np.float64),
            sensor_poses=np.asarray(truth.sensor_poses, dtype=np.float64),
            beam_entity=np.asarray(truth.beam_entity, dtype=np.int32),
            entity_poses=np.asarray(truth.entity_poses, dtype=np.float64),
            entity_moving=np.asarray(truth.entity_moving, dtype=bool),
        )
    write_json(
        folder / "truth.json",
        {
            "format": FORMAT,
            "version": VERSION,
            "scenario": truth.scenario,
            "seed": truth.seed,
            "laser": truth.laser,
            "entities": [x.to_json() for x in truth.entities],
        },
    )


def read_truth(folder: str | os.PathLike) -> Truth:
    """Load a simulation folder's truth; :class:`TruthError` names what is wrong."""
    folder = Path(folder)
    meta_path, arrays_path = folder / "truth.json", folder / "truth.npz"
    for p in (meta_path, arrays_path):
        if not p.is_file():
            raise TruthError(f"{p}: no such file (expected a folder written by `objectmap simulate`)")
    meta = load_json_file(meta_path, TruthError, "simulation truth", max_bytes=64 << 20)
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise TruthError(f"{meta_path}: 'format' must be {FORMAT!r}")
    if meta.get("version") != VERSION:
        raise TruthError(f"{meta_path}: 'version' must be {VERSION}, got {meta.get('version')!r}")
    entities = []
    for i, x in enumerate(meta.get("entities", [])):
        try:
            ent = Entity(int(x["id"]), str(x["name"]), str(x["kind"]), str(x["class"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise TruthError(f"{meta_path}: entities[{i}]: expected id, name, kind and class ({exc})") from None
        if ent.kind not in KINDS:
            raise TruthError(f"{meta_path}: entities[{i}].kind: expected one of {KINDS}, got {ent.kind!r}")
        entities.append(ent)
    try:
        with np.load(arrays_path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in ("stamps", "sensor_poses", "beam_entity", "entity_poses", "entity_moving")}
    except KeyError as exc:
        raise TruthError(f"{arrays_path}: missing array {exc}") from None
    except (OSError, ValueError) as exc:
        raise TruthError(f"{arrays_path}: not a readable .npz: {exc}") from None
    e = len(entities)
    if e == 0:  # savez keeps (N, 0, 3) shapes, but be lenient with hand-made files
        arrays["entity_poses"] = arrays["entity_poses"].reshape(len(arrays["stamps"]), 0, 3)
        arrays["entity_moving"] = arrays["entity_moving"].reshape(len(arrays["stamps"]), 0)
    try:
        return Truth(
            entities=tuple(entities),
            scenario=str(meta.get("scenario", "")),
            seed=int(meta.get("seed", 0)),
            laser=dict(meta.get("laser", {})),
            **arrays,
        )
    except TruthError as exc:
        raise TruthError(f"{folder}: {exc}") from None
