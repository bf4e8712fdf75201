"""The grid as plain arrays for a run's saved state (:mod:`objectmap.slam.state`), and back."""

from __future__ import annotations

import math

import numpy as np

from objectmap.slam.grid.cells import _LOGODDS, _OBSERVED, _TRANSIENT, _WAS_FREE
from objectmap.slam.grid.records import _Record
from objectmap.slam.grid.tiles import TiledCells
from objectmap.slam.state import Parts
from objectmap.types import Pose


class _Saving:
    """The part of :class:`~objectmap.slam.grid.OccupancyGrid` that saves and restores it: its window and
    tiles, every submap's record, the anchors, and a ROS map it labels by. It has no state of its own."""

    def state_arrays(self) -> dict[str, np.ndarray]:
        """The cells and every submap's record as plain arrays, for a saved
        run state: enough to keep mapping (records follow the graph as they
        would have) or to label readings against the frozen map. The cells
        and the records' entries are the grid's own arrays, not copies (the
        entries as :class:`~objectmap.slam.state.Parts`): save them before
        the grid changes again."""
        while self._job is not None:
            self.advance(1 << 40)
        recs = sorted((r for lst in self._records.values() for r in lst), key=lambda r: r.seq)
        sub_of = {id(r): sub for sub, lst in self._records.items() for r in lst}
        counts = np.array([r.n for r in recs], dtype=np.int64)

        def cat(name: str, dtype) -> Parts:
            return Parts(tuple(getattr(r, name)[: r.n] for r in recs), np.dtype(dtype))

        prior = {}
        if self._prior is not None:  # a ROS map this run labelled by: the next session reads it too
            p = self._prior
            prior = {**_tile_arrays("prior", p._cells), "prior_resolution": np.array(p.resolution),
                     "prior_frame": (self._prior_frame or Pose()).as_array()}
        return {
            **prior,
            **_tile_arrays("grid", self._cells),
            "grid_resolution": np.array(self.resolution),
            "rec_submap": np.array([sub_of[id(r)] for r in recs], dtype=np.int64),
            "rec_seq": np.array([r.seq for r in recs], dtype=np.int64),
            "rec_ref": np.array([r.ref.as_array() for r in recs], dtype=np.float64).reshape(-1, 3),
            "rec_placed": np.array([r.placed.as_array() for r in recs], dtype=np.float64).reshape(-1, 3),
            "rec_base": np.array([r.base for r in recs], dtype=np.int64).reshape(-1, 2),
            "rec_count": counts,
            "rec_folded": np.array([r.folded for r in recs], dtype=bool),
            "grid_anchor_submap": np.array(list(self._anchor_pose), dtype=np.int64),
            "grid_anchor_pose": np.array([p.as_array() for p in self._anchor_pose.values()], dtype=np.float64).reshape(-1, 3),
            "rec_dy": cat("_dy", self._coord_dtype),
            "rec_dx": cat("_dx", self._coord_dtype),
            "rec_delta": cat("_delta", np.int16),
            "rec_flags": cat("_flags", np.uint8),
        }

    def restore_arrays(self, a: dict[str, np.ndarray]) -> None:
        """The grid :meth:`state_arrays` gave, on a fresh grid of the same resolution.
        Raises ValueError (what is inconsistent) for arrays that do not fit together."""
        if self._records or self.shape[0]:
            raise RuntimeError("OccupancyGrid.restore_arrays: the grid is not empty")
        a = {k: np.asarray(v) if isinstance(v, Parts) else v for k, v in a.items()}  # state_arrays' own output
        if not math.isclose(float(a["grid_resolution"]), self.resolution, rel_tol=1e-9):
            raise ValueError(f"the saved grid has cells of {float(a['grid_resolution']):g} m, this configuration "
                             f"{self.resolution:g} m (grid.resolution_m)")
        cells = _saved_cells(a, "grid")
        counts = np.asarray(a["rec_count"], dtype=np.int64)
        n = len(counts)
        for name, shape in (("rec_submap", (n,)), ("rec_seq", (n,)), ("rec_ref", (n, 3)), ("rec_placed", (n, 3)),
                            ("rec_base", (n, 2))):
            if np.shape(a[name]) != shape:
                raise ValueError(f"{name} has shape {np.shape(a[name])}, expected {shape}")
        total = int(counts.sum()) if n else 0
        if (counts < 0).any() or any(len(a[k]) != total for k in ("rec_dy", "rec_dx", "rec_delta", "rec_flags")):
            raise ValueError(f"the records' entry arrays do not hold the {total} entries rec_count says")
        info = np.iinfo(self._coord_dtype)
        for k in ("rec_dy", "rec_dx"):
            if total and (int(a[k].min()) < info.min or int(a[k].max()) > info.max):
                raise ValueError(f"{k} holds offsets beyond this grid's record range")
        self._cells = cells
        fl = cells.fl[1 : cells.n]
        self._counts = np.array([np.count_nonzero(fl & bit) for bit in (_OBSERVED, _WAS_FREE, _TRANSIENT)], dtype=np.int64)
        folded = np.asarray(a.get("rec_folded", np.zeros(n, dtype=bool)), dtype=bool)
        if folded.shape != (n,):
            raise ValueError(f"rec_folded has shape {folded.shape}, expected {(n,)}")
        start = 0
        for i in range(n):
            rec = _Record(int(a["rec_seq"][i]), Pose.from_array(a["rec_ref"][i]),
                          (int(a["rec_base"][i][0]), int(a["rec_base"][i][1])), self._coord_dtype)
            rec.placed = Pose.from_array(a["rec_placed"][i])
            k = int(counts[i])
            sl = slice(start, start + k)
            rec._dy = a["rec_dy"][sl].astype(self._coord_dtype)
            rec._dx = a["rec_dx"][sl].astype(self._coord_dtype)
            rec._delta = a["rec_delta"][sl].astype(np.int16)
            rec._flags = a["rec_flags"][sl].astype(np.uint8)
            rec.n = k
            start += k
            sub = int(a["rec_submap"][i])
            self._records.setdefault(sub, []).append(rec)
            self._anchor_pose[sub] = rec.placed
            if folded[i]:
                rec.owner_submap, rec.cells_box = sub, rec.bounds() if k else None
                self._base.setdefault(self._tile_key(rec), []).append(rec)
            elif self.cfg.fold_after_submaps is not None:
                self._settling.append((sub, rec))
        if "grid_anchor_submap" in a:
            subs, poses = np.asarray(a["grid_anchor_submap"]), np.asarray(a["grid_anchor_pose"], dtype=np.float64)
            if subs.ndim != 1 or poses.shape != (len(subs), 3):
                raise ValueError(f"grid_anchor_pose has shape {poses.shape}, expected {(len(subs), 3)}")
            self._anchor_pose.update({int(k): Pose.from_array(p) for k, p in zip(subs, poses)})
        self._newest_submap = max(self._anchor_pose, default=-1)
        self._seq = int(a["rec_seq"].max()) + 1 if n else 0
        if "prior_logodds" in a or "prior_tile_yx" in a:
            self.set_prior(*self._saved_prior(a))

    def _saved_prior(self, a: dict[str, np.ndarray]) -> tuple["OccupancyGrid", Pose]:
        """The prior map :meth:`state_arrays` saved with the grid (a frozen grid, no records) and its frame."""
        cells = _saved_cells(a, "prior")
        res, frame = float(a["prior_resolution"]), np.asarray(a["prior_frame"], dtype=np.float64)
        if not (math.isfinite(res) and res > 0) or frame.shape != (3,) or not np.isfinite(frame).all():
            raise ValueError("prior_resolution must be a positive cell size and prior_frame a finite (x, y, theta)")
        prior = type(self)(self.cfg.model_copy(update={"resolution_m": res}))
        prior._cells = cells
        return prior, Pose.from_array(frame)

def _tile_arrays(name: str, cells: TiledCells) -> dict[str, np.ndarray]:
    """A grid's cells for a saved state: its window and the tiles that hold anything."""
    yx, lo, fl = cells.to_arrays()
    return {f"{name}_offset": np.array(cells.offset, dtype=np.int64), f"{name}_shape": np.array(cells.shape, dtype=np.int64),
            f"{name}_tile_yx": yx, f"{name}_tile_logodds": lo, f"{name}_tile_flags": fl}


def _saved_cells(a: dict, name: str) -> TiledCells:
    """The cells :func:`_tile_arrays` saved, or those of a state of format version 1 (dense ``{name}_logodds`` and
    ``{name}_flags``, also what a ROS map becomes, objectmap.lifelong); ValueError (what is wrong) otherwise."""
    offset = np.asarray(a[f"{name}_offset"]).reshape(-1)
    if offset.shape != (2,):
        raise ValueError(f"{name}_offset must hold two integers, got shape {offset.shape}")
    if f"{name}_tile_yx" not in a:
        lo, fl = np.asarray(a[f"{name}_logodds"]), np.asarray(a[f"{name}_flags"])
        if lo.ndim != 2 or lo.shape != fl.shape or lo.dtype != _LOGODDS or fl.dtype != np.uint8:
            raise ValueError(f"{name}_logodds and {name}_flags must be int16 and uint8 arrays of one 2-D shape")
        return TiledCells.from_dense(offset, lo, fl)
    shape = np.asarray(a[f"{name}_shape"]).reshape(-1)
    lo, fl = np.asarray(a[f"{name}_tile_logodds"]), np.asarray(a[f"{name}_tile_flags"])
    if shape.shape != (2,) or (shape < 0).any() or lo.dtype != _LOGODDS or fl.dtype != np.uint8:
        raise ValueError(f"{name}_shape must be two sizes, {name}_tile_logodds int16 and {name}_tile_flags uint8")
    return TiledCells.from_tiles(offset, shape, a[f"{name}_tile_yx"], lo, fl)
