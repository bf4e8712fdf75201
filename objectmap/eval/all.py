"""Every stage of a run scored against a simulation's ground truth.

:func:`evaluate_all` reads a run folder (``objectmap run``) and the
simulation folder whose log it processed (``objectmap simulate``: truth.npz,
truth.json, truth.tum) and scores, in the run's own order of stages:

* **SLAM** — ATE (after SE(2) alignment) and RPE over 1 m of path of
  ``trajectory.tum`` against ``truth.tum``; the alignment is also the map →
  world transform every later stage uses (:func:`~objectmap.eval.runfiles.map_to_world`);
* **individuation** — the dynamic label per reading (:mod:`objectmap.eval.labels`);
* **tracking** — CLEAR MOT (:mod:`objectmap.eval.mot`) of the movers
  (``tracks.jsonl`` entries with ``"kind": "mover"``; ``"moving": true`` for
  a run written before tracks had a kind) against the true movers;
* **shape models and categories** (:mod:`objectmap.eval.categories`).

True movers, per scan: a **person** while in the world, an **object** while
``entity_moving``; either only when at least :data:`MIN_MOVER_BEAMS` (3)
beams of that scan hit it. A person standing still is still a mover — the
paper's amorphous moving object, and what leg-tracker annotations mark —
but an entity the laser barely grazes (1–2 returns) is not something any
tracker fed by that scan could report, so scoring it would measure the
sensor, not the tracker. Three beams is also the default
``objects.tracking.new_track_min_points``.

:attr:`Evaluation.metrics` is a flat ``{name: float}`` with stable names
(NaN where undefined, e.g. MOTA without movers); sweeps collect exactly these:

========================================  =====================================================
``slam.ate_rmse_m``                       ATE RMSE after alignment (m)
``slam.ate_mean_m``, ``slam.ate_max_m``   ATE mean and max (m)
``slam.ate_heading_rmse_deg``             heading RMSE after alignment (deg)
``slam.rpe_trans_rmse_m``                 RPE over 1 m of path, translation RMSE (m)
``slam.rpe_rot_rmse_deg``                 RPE over 1 m of path, rotation RMSE (deg)
``slam.poses``                            poses paired with truth
``individuation.dynamic_precision``       of the dynamic label, per reading
``individuation.dynamic_recall``          〃
``individuation.dynamic_f1``              〃
``individuation.static_precision``        of the static label
``individuation.static_recall``           〃
``individuation.unlabelled_rate``         unlabelled readings / evaluated readings
``individuation.readings``                readings evaluated
``individuation.true_dynamic``            of which hit an entity
``tracking.mota``                         CLEAR MOT accuracy (1 is perfect; may be < 0)
``tracking.motp_m``                       mean distance of matches (m)
``tracking.misses``                       annotations without a track
``tracking.false_positives``              movers without a true mover
``tracking.id_switches``                  〃
``tracking.matches``                      〃
``tracking.annotations``                  true movers summed over evaluated scans
``tracking.frames``                       scans with at least one true mover
``tracking.mota_sensor_frame``            MOTA with tracks and truth compared in each scan's sensor frame
                                          (``--frame sensor``: a map that drifted does not count)
``categories.purity``                     of classified trackers → learned categories
``categories.ari``                        adjusted Rand index, same instances
``categories.nmi``                        normalized mutual information, same instances
``categories.instances``                  classified trackers belonging to a true object
``categories.learned``                    categories in categories.json
``categories.true_classes``               distinct classes of the true objects
``categories.uncertain_rate``             uncertain / (classified + uncertain) object trackers
``categories.objects_seen``               true objects hit by a beam at least once
``categories.objects_completed``          … whose shape model completed
``categories.objects_classified``         … that got a category
``categories.time_to_complete_mean_s``    mean time from first seen to complete model (s)
``categories.time_to_classify_mean_s``    mean time from first seen to first category (s)
========================================  =====================================================

The results are written to ``RUN_DIR/eval.md`` (one table of all metrics,
then each stage's details), ``eval.csv`` (``metric,value`` per metric) and
``eval.json``, each atomically.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from objectmap.eval.categories import CategoryResult, evaluate_categories
from objectmap.eval.labels import LabelScores, evaluate_labels
from objectmap.eval.mot import GATE_M, MOTFrame, MOTResult, clear_mot
from objectmap.eval.runfiles import (
    TrackRows,
    map_to_world,
    read_category_count,
    read_objects,
    read_tracks,
)
from objectmap.eval.trajectory import (
    ATEResult,
    RPEResult,
    associate,
    relative_pose_error,
)
from objectmap.io.atomic import write_json, write_text
from objectmap.io.tum import read_tum
from objectmap.runfolder.reader import run_file
from objectmap.sim.truth import Truth, TruthError, read_truth
from objectmap.types import Pose

MIN_MOVER_BEAMS = 3
RPE_DELTA_M = 1.0

#: Every key of :attr:`Evaluation.metrics`, in order (the table above).
METRIC_NAMES = (
    "slam.ate_rmse_m", "slam.ate_mean_m", "slam.ate_max_m", "slam.ate_heading_rmse_deg",
    "slam.rpe_trans_rmse_m", "slam.rpe_rot_rmse_deg", "slam.poses",
    "individuation.dynamic_precision", "individuation.dynamic_recall", "individuation.dynamic_f1",
    "individuation.static_precision", "individuation.static_recall", "individuation.unlabelled_rate",
    "individuation.readings", "individuation.true_dynamic",
    "tracking.mota", "tracking.motp_m", "tracking.misses", "tracking.false_positives", "tracking.id_switches",
    "tracking.matches", "tracking.annotations", "tracking.frames", "tracking.mota_sensor_frame",
    "categories.purity", "categories.ari", "categories.nmi", "categories.instances", "categories.learned",
    "categories.true_classes", "categories.uncertain_rate", "categories.objects_seen",
    "categories.objects_completed", "categories.objects_classified", "categories.time_to_complete_mean_s",
    "categories.time_to_classify_mean_s",
)


def _json_number(v: float) -> float | None:
    return None if isinstance(v, float) and not math.isfinite(v) else v


def metrics_csv(metrics: Mapping[str, float]) -> str:
    """``metric,value`` lines (NaN written as ``nan``)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(("metric", "value"))
    for k, v in metrics.items():
        w.writerow((k, f"{v:.10g}"))
    return buf.getvalue()


def metrics_markdown(metrics: Mapping[str, float]) -> str:
    def fmt(v: float) -> str:
        if math.isnan(v):
            return "–"
        return f"{v:.0f}" if float(v).is_integer() and abs(v) < 1e12 else f"{v:.4f}"

    return "| metric | value |\n| --- | --- |\n" + "".join(f"| `{k}` | {fmt(v)} |\n" for k, v in metrics.items())


def write_metrics(metrics: Mapping[str, float], *, csv_path=None, json_path=None, details: dict | None = None) -> None:
    """The CLI's ``--csv`` / ``--json`` outputs, atomically."""
    if csv_path:
        write_text(csv_path, metrics_csv(metrics))
    if json_path:
        write_json(json_path, {"metrics": {k: _json_number(v) for k, v in metrics.items()}, **(details or {})})


# ------------------------------------------------------------ the pairing
@dataclass(frozen=True, eq=False)
class RunVsTruth:
    """A run folder paired with a simulation: the map → world alignment, the
    run's tracks in the world frame, and which scans correspond.

    ``truth_to_run[n]`` is the tracks.jsonl scan of truth scan ``n`` (−1 if
    the run has none); ``row_truth_scan[k]`` the truth scan of track row ``k``."""

    truth: Truth
    ate: ATEResult
    tracks: TrackRows
    truth_to_run: np.ndarray
    row_truth_scan: np.ndarray
    truth_trajectory: tuple[np.ndarray, np.ndarray]
    run_trajectory: tuple[np.ndarray, np.ndarray]
    tracks_path: str = "tracks.jsonl"  # for errors about the tracks


def truth_trajectory(truth_dir: str | Path, truth: Truth) -> tuple[np.ndarray, np.ndarray]:
    """``truth.tum`` when the folder has it (the contract), else the same
    poses from ``truth.npz``."""
    path = Path(truth_dir) / "truth.tum"
    return read_tum(path) if path.is_file() else (truth.stamps, truth.sensor_poses)


def check_truth_dir(truth_dir: str | Path) -> Path:
    """``truth_dir`` as a Path, or a :class:`TruthError` when it is not a folder."""
    truth_dir = Path(truth_dir)
    if not truth_dir.is_dir():
        raise TruthError(f"{truth_dir}: no such truth folder (expected the --out folder of `objectmap simulate`)")
    return truth_dir


def pair_run_with_truth(run_dir: str | Path, truth_dir: str | Path, *, tolerance_s: float = 1e-3) -> RunVsTruth:
    """Read and pair a run folder and a truth folder (see :class:`RunVsTruth`)."""
    truth_dir = check_truth_dir(truth_dir)
    truth = read_truth(truth_dir)
    ts, tp = truth_trajectory(truth_dir, truth)
    rs, rp = read_tum(run_file(run_dir, "trajectory.tum"))
    ate = map_to_world(rs, rp, ts, tp, tolerance_s=tolerance_s)
    tracks_path = run_file(run_dir, "tracks.jsonl")
    tracks = read_tracks(tracks_path).transformed(ate.alignment)
    it, ir = associate(truth.stamps, tracks.stamps, tolerance_s)
    truth_to_run = np.full(truth.scans, -1, dtype=np.int64)
    truth_to_run[it] = ir
    run_to_truth = np.full(tracks.scans, -1, dtype=np.int64)
    run_to_truth[ir] = it
    row_truth_scan = run_to_truth[tracks.scan] if len(tracks.scan) else np.zeros(0, dtype=np.int64)
    return RunVsTruth(truth, ate, tracks, truth_to_run, row_truth_scan, (ts, tp), (rs, rp), str(tracks_path))


# --------------------------------------------------------------- tracking
def true_movers(truth: Truth, *, min_beams: int = MIN_MOVER_BEAMS) -> np.ndarray:
    """(N, E) bool: entity ``e + 1`` counts as a mover at scan ``n`` (see module docstring)."""
    person = np.array([e.kind == "person" for e in truth.entities], dtype=bool)
    mover = np.where(person[None, :], truth.present(), truth.entity_moving & truth.present())
    return mover & (truth.beams_on() >= min_beams)


def tracking_frames(pair: RunVsTruth, *, min_beams: int = MIN_MOVER_BEAMS, seen_only: bool = False,
                    annotations: str = "all", frames: str = "all", gate_m: float = GATE_M,
                    frame: str = "world") -> list[MOTFrame]:
    """One :class:`MOTFrame` per truth scan: the true movers and the run's
    movers of the same scan (none when the run lacks it); with ``seen_only``
    only the movers with a snapshot in that scan.

    ``frame="world"`` compares them in the world frame, the run's map frame
    aligned to it through the whole trajectory; ``frame="sensor"`` in the
    sensor frame of each scan, the truth through the true sensor pose and
    the tracks through the pose the run computed them with (tracks.jsonl),
    as an annotated bag is scored: SLAM error cancels out, so a run whose
    map drifted is scored for its tracking, not its map.

    ``annotations="walkers"`` scores only the true movers whose positions
    while scored spread more than ``gate_m`` from their first one; the others
    are don't-care. ``frames="span"`` keeps the scans from the first scan with a
    true mover (scored or not) to the last (as :func:`objectmap.eval.bag.evaluate_bag_mot`)."""
    truth, tracks = pair.truth, pair.tracks
    movers = true_movers(truth, min_beams=min_beams)
    scored = movers.copy()
    if annotations == "walkers":
        for e in range(movers.shape[1]):
            seen = np.flatnonzero(movers[:, e])
            xy = truth.entity_poses[seen, e, :2]
            if len(seen) < 2 or np.hypot(*(xy - xy[0]).T).max() <= gate_m:
                scored[:, e] = False
    elif annotations != "all":
        raise ValueError(f"annotations must be 'all' or 'walkers', got {annotations!r}")
    if frames not in ("all", "span"):
        raise ValueError(f"frames must be 'all' or 'span', got {frames!r}")
    moving_rows = tracks.people("mover" if tracks.kind is not None else "moving", pair.tracks_path, seen_only=seen_only)
    row_scan = tracks.scan[moving_rows]  # sorted: tracks.jsonl is in scan order
    lo = np.searchsorted(row_scan, pair.truth_to_run, side="left")
    hi = np.searchsorted(row_scan, pair.truth_to_run, side="right")
    if frame not in ("world", "sensor"):
        raise ValueError(f"frame must be 'world' or 'sensor', got {frame!r}")
    span = np.flatnonzero(movers.any(axis=1))
    first, last = (int(span[0]), int(span[-1])) if frames == "span" and len(span) else (0, truth.scans - 1)
    to_map = pair.ate.alignment.inverse()
    out = []
    for n in range(first, last + 1):
        e = np.flatnonzero(scored[n])
        dc = np.flatnonzero(movers[n] & ~scored[n])
        rows = moving_rows[lo[n]:hi[n]] if pair.truth_to_run[n] >= 0 else moving_rows[:0]
        gt, dc_xy, hyp = truth.entity_poses[n, e, :2], truth.entity_poses[n, dc, :2], tracks.xy[rows]
        if frame == "sensor":
            sensor = Pose.from_array(truth.sensor_poses[n]).inverse()
            gt, dc_xy = sensor.transform(gt), sensor.transform(dc_xy)
            if len(rows):
                hyp = Pose.from_array(tracks.poses[pair.truth_to_run[n]]).inverse().transform(to_map.transform(hyp))
        out.append(MOTFrame(e + 1, gt, tracks.track_id[rows], hyp, float(truth.stamps[n]), dc_xy=dc_xy))
    return out


def evaluate_tracking(pair: RunVsTruth, *, gate_m: float = GATE_M, seen_only: bool = False,
                      annotations: str = "all", frames: str = "all", frame: str = "world") -> MOTResult:
    """CLEAR MOT of the run's movers against the true movers (options as :func:`tracking_frames`)."""
    missing = int((pair.truth_to_run < 0).sum())
    return clear_mot(tracking_frames(pair, seen_only=seen_only, annotations=annotations, frames=frames, gate_m=gate_m,
                                     frame=frame),
                     gate_m=gate_m, extra={"truth scans missing from the run": missing})


# ------------------------------------------------------------------- all
@dataclass(frozen=True, eq=False)
class Evaluation:
    """Everything :func:`evaluate_all` measured; ``metrics`` is the flat view."""

    run_dir: str
    truth_dir: str
    ate: ATEResult
    rpe: RPEResult | None
    labels: LabelScores
    tracking: MOTResult
    categories: CategoryResult
    metrics: Mapping[str, float]

    def to_dict(self) -> dict:
        return {
            "run_dir": self.run_dir,
            "truth_dir": self.truth_dir,
            "metrics": {k: _json_number(v) for k, v in self.metrics.items()},
            "slam": {"ate": self.ate.to_dict(), f"rpe_{RPE_DELTA_M:g}m": None if self.rpe is None else self.rpe.to_dict()},
            "individuation": self.labels.to_dict(),
            "tracking": self.tracking.to_dict(),
            "categories": self.categories.to_dict(),
        }

    def to_markdown(self) -> str:
        a = self.ate.alignment
        parts = [
            f"# Evaluation of `{self.run_dir}` against `{self.truth_dir}`\n",
            metrics_markdown(self.metrics),
            f"## SLAM\n\nmap → world: x {a.x:.3f} m, y {a.y:.3f} m, θ {math.degrees(a.theta):.2f}°\n",
            self.ate.to_markdown(),
            self.rpe.to_markdown() if self.rpe is not None else f"RPE: no pose pair {RPE_DELTA_M:g} m apart\n",
            "## Individuation\n", self.labels.to_markdown(),
            f"## Tracking (movers hit by ≥ {MIN_MOVER_BEAMS} beams)\n", self.tracking.to_markdown(),
            "## Shape models and categories\n", self.categories.to_markdown(),
        ]
        return "\n".join(parts)


def _slam_metrics(ate: ATEResult, rpe: RPEResult | None) -> dict[str, float]:
    nan = math.nan
    return {
        "slam.ate_rmse_m": ate.rmse_m,
        "slam.ate_mean_m": ate.mean_m,
        "slam.ate_max_m": ate.max_m,
        "slam.ate_heading_rmse_deg": ate.rot_rmse_deg,
        "slam.rpe_trans_rmse_m": rpe.trans_rmse_m if rpe else nan,
        "slam.rpe_rot_rmse_deg": rpe.rot_rmse_deg if rpe else nan,
        "slam.poses": float(ate.count),
    }


def evaluate_all(run_dir: str | Path, truth_dir: str | Path, *, write: bool = True,
                 tolerance_s: float = 1e-3) -> Evaluation:
    """Score every stage of ``run_dir`` against ``truth_dir`` (see module
    docstring); with ``write`` also write ``eval.md``, ``eval.csv`` and
    ``eval.json`` into ``run_dir``."""
    run_dir = Path(run_dir)
    pair = pair_run_with_truth(run_dir, truth_dir, tolerance_s=tolerance_s)
    (ts, tp), (rs, rp) = pair.truth_trajectory, pair.run_trajectory
    try:
        rpe = relative_pose_error(ts, tp, rs, rp, delta_m=RPE_DELTA_M, tolerance_s=tolerance_s)
    except ValueError:  # a path shorter than 1 m: RPE over 1 m is undefined
        rpe = None
    labels = evaluate_labels(run_dir, pair.truth, tolerance_s=tolerance_s)
    tracking = evaluate_tracking(pair)
    in_sensor_frame = evaluate_tracking(pair, frame="sensor").mota
    categories = evaluate_categories(
        pair.tracks, pair.truth, pair.row_truth_scan,
        read_objects(run_file(run_dir, "objects.json")),
        read_category_count(run_file(run_dir, "categories.json")),
    )
    metrics = {**_slam_metrics(pair.ate, rpe), **labels.metrics(), **tracking.metrics(),
               "tracking.mota_sensor_frame": in_sensor_frame, **categories.metrics()}
    ev = Evaluation(str(run_dir), str(truth_dir), pair.ate, rpe, labels, tracking, categories, metrics)
    if write:
        write_text(run_dir / "eval.md", ev.to_markdown())
        write_text(run_dir / "eval.csv", metrics_csv(metrics))
        write_json(run_dir / "eval.json", ev.to_dict())
    return ev
