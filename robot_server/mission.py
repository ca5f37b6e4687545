"""A loaded mission: the path the robot follows, its tracker and its progress.

``plan_mission(request, start)`` turns a validated ``MissionLoadRequest`` into a
``CoveragePath`` (a path mission as given; a coverage mission planned over its field from the
robot's position by ``robot_server.planning.coverage``). ``Mission`` then runs the chapter-7
path tracker on it tick by tick.
"""

from __future__ import annotations

import dataclasses
import math
import uuid
from dataclasses import dataclass

from protocol.messages import CoverageMission, MissionLoadRequest, MissionProgress, PathMission
from robot_server.gait.types import GaitCommand
from robot_server.planning.coverage import CoverageParams, plan_coverage
from robot_server.planning.path import CoveragePath
from robot_server.tracking import PathTracker, TrackingOutput, TrackingParams


def plan_mission(req: MissionLoadRequest, start: tuple[float, float]) -> CoveragePath:
    """The path [m, world frame] of a mission request, starting near ``start`` (x, y) [m].

    A path mission is prefixed with the robot's position when it does not start there (the
    tracker needs a segment from where the robot stands). Raises ``ValueError`` naming the
    problem (the RPC answers it as ``invalid``).
    """
    m = req.mission
    if isinstance(m, PathMission):
        pts = [tuple(map(float, p)) for p in m.points]
        if math.hypot(pts[0][0] - start[0], pts[0][1] - start[1]) > 0.05:
            pts = [start, *pts]
        return CoveragePath.from_points(pts)
    assert isinstance(m, CoverageMission)
    params = CoverageParams(swath_m=m.swath_m, angle_deg=m.angle_deg)
    return plan_coverage(m.field, params, obstacles=m.obstacles, start=start)


@dataclass
class Mission:
    """A mission being flown: ``path``, ``speed`` [m/s], the tracker and progress."""

    mission_id: str
    kind: str
    path: CoveragePath
    speed: float
    tracker: PathTracker
    segment: int = 0
    done: bool = False
    last: TrackingOutput | None = None

    @classmethod
    def load(cls, req: MissionLoadRequest, start: tuple[float, float],
             params: TrackingParams | None = None) -> Mission:
        """Plan and prepare ``req`` (``ValueError`` naming the problem on a bad mission)."""
        path = plan_mission(req, start)
        tp = params or TrackingParams()
        tp = dataclasses.replace(tp, speed=req.speed_mps)
        tracker = PathTracker(path, tp)
        return cls(
            mission_id=req.mission_id or uuid.uuid4().hex[:12],
            kind=req.mission.__struct_config__.tag,
            path=path, speed=req.speed_mps, tracker=tracker,
        )

    def step(self, x: float, y: float, yaw: float, dt: float) -> GaitCommand:
        """The gait command for the estimated pose (x, y [m], yaw [rad]) over ``dt`` [s]."""
        out = self.tracker.step(x, y, yaw, dt)
        self.last = out
        self.segment = int(out.segment)
        self.done = bool(out.done)
        return out.command

    def progress(self) -> MissionProgress:
        """Telemetry of the mission: segment, fraction of path length done."""
        segs = self.path.segments
        total = self.path.length or 1.0
        done_len = sum(s.length for s in segs[: min(self.segment, len(segs))])
        frac = 1.0 if self.done else min(1.0, done_len / total)
        return MissionProgress(mission_id=self.mission_id, kind=self.kind,  # type: ignore[arg-type]
                               segment=self.segment, segments=len(segs), progress=frac,
                               done=self.done)
