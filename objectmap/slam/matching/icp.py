"""ICP: point-to-line refinement from the odometry guess alone."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from objectmap.slam.matching.reference import ReferenceMap, _as_points
from objectmap.slam.matching.refine import _MatcherBase
from objectmap.slam.matching.result import MatchResult
from objectmap.types import Pose


class IcpMatcher(_MatcherBase):
    """Point-to-line ICP from the initial guess alone (the "no coarse search"
    ablation). It converges only from guesses inside the basin of the walls
    it sees, roughly ``icp_max_correspondence_m``. The search window only
    bounds its covariance (as a prior), it is not searched."""

    name: ClassVar[str] = "icp"

    def prepare(self, points: np.ndarray) -> ReferenceMap:
        return ReferenceMap(_as_points(points, "reference points"), self.cfg.voxel_m)

    def match(
        self,
        points: np.ndarray,
        reference: ReferenceMap,
        initial: Pose,
        *,
        search_xy_m: float | None = None,
        search_theta_deg: float | None = None,
        max_nodes: int | None = None,
        max_search_points: int | None = None,
    ) -> MatchResult:
        window = self._window(search_xy_m, search_theta_deg)
        pts, failed = self._precheck(points, reference, initial, window)
        if failed is not None:
            return failed
        fit = self._icp(reference, pts, initial, initial, window, self.cfg.icp_max_correspondence_m)
        return self._verdict(reference, pts, fit, window)
