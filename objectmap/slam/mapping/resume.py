"""A saved state written and resumed: what it takes to continue mapping, and a resumed run's first scan found
in the saved map."""

from __future__ import annotations

import math

import numpy as np

from objectmap.slam.mapping.records import _Keyframe
from objectmap.slam.mapping.registration import _Guess
from objectmap.types import Pose, PoseQuality

#: A match that explains this share of a scan is trusted to say where a robot is in a whole map (a resumed
#: run's start, a global fix): a narrow match can fit a wrong place with a third of its points on walls.
TRUSTED_MATCH_SCORE = 0.6
#: A run started on a map whose first scan the map does not hold searches again every this many scans,
#: at most MAP_RETRIES times (a search over a whole building is not free).
MAP_RETRY_SCANS = 10
MAP_RETRIES = 20


def _rounded(p: Pose) -> list[float]:
    return [round(p.x, 5), round(p.y, 5), round(p.theta, 6)]


class _Resume:
    """The part of :class:`~objectmap.slam.mapping.Slam` that writes its saved state (objectmap.slam.state) and
    continues a saved run, and reports how that run started."""

    def state_arrays(self) -> dict[str, np.ndarray]:
        """What it takes to continue mapping, as plain arrays: the graph, every keyframe's thinned scan, the
        grid with its records and every scan's pose relative to its keyframe. Call after :meth:`finish`."""
        if not self._finished:
            raise RuntimeError("Slam.state_arrays: call finish() first")
        clouds = [pts for _, pts in self._saved_keyframes]
        lengths = np.array([len(c) for c in clouds], dtype=np.int64)
        out = {
            **self.graph.state_arrays(),
            **self.grid.state_arrays(),
            "kf_stamps": np.array([t for t, _ in self._saved_keyframes], dtype=np.float64),
            "kf_point_offsets": np.concatenate(([0], np.cumsum(lengths))).astype(np.int64),
            "kf_points": np.concatenate(clouds).astype(np.float64) if clouds else np.empty((0, 2)),
            **self._closure_clouds(),
            "anchor_submaps": np.array(list(self._anchors), dtype=np.int64),
            "anchor_keys": np.array(list(self._anchors.values()), dtype=np.int64),
            "scan_stamps": np.asarray(self.trajectory.stamps, dtype=np.float64),
            "scan_keys": np.asarray(self.trajectory.keys, dtype=np.int64),
            "scan_relative": np.asarray(self.trajectory.relative, dtype=np.float64).reshape(-1, 3),
        }
        return out

    def _closure_clouds(self) -> dict[str, np.ndarray]:
        """The loop closer's own (re-thinned) keyframe clouds: stored, so a resumed run need not thin them again."""
        if self.loops is None:
            return {}
        clouds = [self.loops.cloud(k) for k in range(self.counts.keyframes)]
        lengths = np.array([len(c) for c in clouds], dtype=np.int64)
        return {"lc_point_offsets": np.concatenate(([0], np.cumsum(lengths))).astype(np.int64),
                "lc_points": np.concatenate(clouds).astype(np.float64) if clouds else np.empty((0, 2))}

    def resume(self, a: dict[str, np.ndarray], start: Pose | None = None, search=None) -> None:
        """Continue the run whose :meth:`state_arrays` ``a`` holds, on this fresh Slam: new keyframes extend its
        graph (the first matched against its last keyframes, later ones closing loops with any of them) and its
        grid. ``start`` is the pose of the next scan in the map; without it, where the saved run's last scan was,
        unless the next scan does not match there and ``search`` (thinned points -> a match in the map, or None;
        :class:`objectmap.slam.relocalize.GlobalSearch`) finds it elsewhere.
        Raises ValueError for arrays that do not fit together."""
        if self.counts.scans or self.counts.keyframes:
            raise RuntimeError("Slam.resume: this Slam has already processed scans")
        keys = np.asarray(a["kf_keys"])
        k = len(keys)
        if not np.array_equal(keys, np.arange(k)):
            raise ValueError("kf_keys must be 0, 1, ... in order")
        offsets, points = np.asarray(a["kf_point_offsets"]), np.asarray(a["kf_points"], dtype=np.float64)
        if (len(offsets) != k + 1 or len(a["kf_stamps"]) != k or offsets[0] != 0 or offsets[-1] != len(points)
                or (np.diff(offsets) < 0).any() or points.ndim != 2 or points.shape[1] != 2):
            raise ValueError("kf_point_offsets, kf_stamps and kf_points do not describe one cloud per keyframe")
        n = len(a["scan_stamps"])
        if np.shape(a["scan_keys"]) != (n,) or np.shape(a["scan_relative"]) != (n, 3) or k == 0 or n == 0:
            raise ValueError("scan_stamps, scan_keys and scan_relative must describe the same scans (at least one)")
        if (np.asarray(a["scan_keys"]) >= k).any() or (np.asarray(a["scan_keys"]) < 0).any():
            raise ValueError("scan_keys names keyframes that kf_keys does not list")
        if len(a["anchor_submaps"]) != len(a["anchor_keys"]) or (np.asarray(a["anchor_keys"]) >= k).any():
            raise ValueError("anchor_submaps and anchor_keys do not name one keyframe per submap")
        self.graph.restore(a)
        self.grid.restore_arrays(a)
        self._anchors = {int(s): int(key) for s, key in zip(a["anchor_submaps"], a["anchor_keys"], strict=True)}
        lc = None
        if "lc_points" in a and "lc_point_offsets" in a:
            lc_off, lc_pts = np.asarray(a["lc_point_offsets"]), np.asarray(a["lc_points"], dtype=np.float64)
            if len(lc_off) == k + 1 and lc_off[0] == 0 and lc_off[-1] == len(lc_pts) and (np.diff(lc_off) >= 0).all():
                lc = (lc_off, lc_pts)
            else:
                raise ValueError("lc_point_offsets and lc_points do not describe one cloud per keyframe")
        for key in range(k):
            stamp, pts = float(a["kf_stamps"][key]), points[offsets[key]:offsets[key + 1]]
            self._saved_keyframes.append((stamp, pts))
            if self.loops is not None:
                if lc is None:
                    self.loops.add_keyframe(key, pts)
                else:
                    self.loops.add_keyframe(key, lc[1][lc[0][key]:lc[0][key + 1]], thinned=True)
            if key >= k - self._keyframes.maxlen:
                self._keyframes.append(_Keyframe(key, stamp, pts, key // self.grid_cfg.submap_keyframes))
        self.counts.keyframes = self._recomposed_at = k
        self.trajectory.stamps = [float(t) for t in a["scan_stamps"]]
        self.trajectory.keys = [int(key) for key in a["scan_keys"]]
        self.trajectory.relative = [tuple(float(v) for v in r) for r in a["scan_relative"]]
        source = "initial_pose"
        if start is None:
            last = self.graph.pose(self.trajectory.keys[-1])
            start = last.compose(Pose(*self.trajectory.relative[-1]))
            source, self._start_search = "last_pose", search
        self._resumed = {"mode": "continue", "start": {"source": source, "pose": _rounded(start)}}
        self._last_pose = start
        self._prepare_reference()

    def start_on_map(self, prior, start: Pose | None = None, search=None) -> None:
        """Map from nothing, in the frame of ``prior`` (an :class:`~objectmap.slam.grid.OccupancyGrid` of a map
        that no loop closure moves, a ROS map): its cells label readings too (``OccupancyGrid.set_prior``) and
        its walls pin keyframes (:class:`~objectmap.slam.mapping.prior_map.MapAnchor`). The first scan is at
        ``start`` (the sensor in the map frame) or, without it, where ``search`` (thinned points -> a match in
        the map, or None; without it, the global search over the map's walls, built once when first needed)
        finds it. Not found there, the run maps in its own frame (the first scan at the
        origin) and the search is tried again every :data:`MAP_RETRY_SCANS` scans, at most
        :data:`MAP_RETRIES` times; once found, the prior is read through the transform between the two
        frames."""
        if self.counts.scans or self.counts.keyframes:
            raise RuntimeError("Slam.start_on_map: this Slam has already processed scans")
        from objectmap.slam.mapping.prior_map import MapAnchor
        from objectmap.slam.relocalize import GlobalSearch, map_points

        walls = map_points(prior)
        self._map_anchor = MapAnchor(self.matcher, self.cfg.matcher, walls, TRUSTED_MATCH_SCORE)
        self._map_prior = prior
        self._start_pose = start
        if start is None and search is None:
            searches: list[GlobalSearch] = []

            def search(points):  # built at the first search, kept for the retries
                if not searches:
                    searches.append(GlobalSearch(self.cfg.matcher, walls))
                return searches[0].find(points)

        self._map_search = None if start is not None else search
        self._map_tries = 0
        if start is not None:
            self.grid.set_prior(prior)
            self._resumed = {"mode": "continue", "prior": "map",
                             "start": {"source": "initial_pose", "pose": _rounded(start)}}
        else:
            self._map_anchor.active = False  # until the run is placed in the map
            self._resumed = {"mode": "continue", "prior": "map", "start": {"source": "not_found"}}

    def _search_map(self, thinned: np.ndarray, pose: Pose | None) -> None:
        """The global search in the map of a run started on it without a start pose: for the first scan
        (``pose`` None: the run's frame becomes the map's), or again for a later one at ``pose`` in the run's
        own frame (the map is then read through the transform)."""
        self._map_tries += 1
        fix = self._map_search(thinned) if len(thinned) else None
        if fix is None or not fix.score >= TRUSTED_MATCH_SCORE:
            if self._map_tries >= MAP_RETRIES:
                self._map_search = None  # the map does not hold where this robot goes
            return
        self._map_search = None
        where = {"source": "global_search", "scan": self.counts.scans, "pose": _rounded(fix.pose),
                 "score": round(float(fix.score), 4)}
        if pose is None:
            self._start_pose = fix.pose
            frame = Pose()
        else:
            frame = fix.pose.compose(pose.inverse())  # map <- run
            where["frame"] = _rounded(frame)
        self.grid.set_prior(self._map_prior, frame)
        self._map_anchor.frame, self._map_anchor.active = frame, True
        self._resumed["start"] = where

    def _find_start(self, thinned: np.ndarray, pose: Pose, score: float, quality: PoseQuality):
        """A resumed run's first scan, when it did not match where the saved run stopped: found by the global
        search, then matched against the saved keyframes nearest to it, the last of which the first new
        keyframe hangs on."""
        search, self._start_search = self._start_search, None
        if quality is PoseQuality.CONSTRAINED and score >= TRUSTED_MATCH_SCORE:
            return pose, score, quality
        fix = search(thinned)
        if fix is None or not fix.score > (score if math.isfinite(score) else 0.0):
            self._resumed["start"]["matched"] = bool(quality is PoseQuality.CONSTRAINED)
            return pose, score, quality
        here = fix.pose
        poses = self.graph.poses()
        keys = sorted(poses, key=lambda k: -poses[k].between(here).translation_norm())[-self._keyframes.maxlen:]
        self._keyframes.clear()
        for key in keys:  # nearest last
            stamp, pts = self._saved_keyframes[key]
            self._keyframes.append(_Keyframe(key, stamp, pts, key // self.grid_cfg.submap_keyframes))
        self._last_pose = here
        self._prepare_reference()
        guess = _Guess(here, np.array(fix.covariance), "stationary")
        pose, score, quality = self._register(thinned, [guess])
        self._resumed["start"] = {"source": "global_search", "pose": _rounded(pose), "score": round(float(score), 4)}
        return pose, score, quality

    def report(self) -> dict | None:
        """run.json's ``localization`` for a resumed run (how it started; started on a map, how many keyframes
        the map pinned); None for a run from nothing."""
        if self._resumed is not None and self._map_anchor is not None:
            self._resumed["map_matches"] = {"keyframes": self._map_anchor.tried, "pinned": self._map_anchor.fixes}
        return self._resumed
