"""A loaded mission: the path the robot follows, its tracker and its progress.

``plan_mission(request, start)`` turns a validated ``MissionLoadRequest`` into a
``CoveragePath`` (a path mission as given; a coverage mission planned over its field from the
robot's position by ``robot_server.planning.coverage``). ``Mission`` then runs the chapter-7
path tracker on it tick by tick.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import uuid
from dataclasses import dataclass
from pathlib import Path

from protocol.messages import CoverageMission, MissionLoadRequest, MissionProgress, PathMission
from robot_server.gait.types import GaitCommand, GaitMode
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
    position: tuple[float, float] | None = None
    """The estimated (x, y) [m] of the last ``step``."""
    covered_m: float = 0.0
    """Path length covered so far [m]: the highest ``covered_length`` reached (the projection
    drifts back a few mm while the body spins at a segment start; progress never does)."""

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
        self.position = (float(x), float(y))
        self.segment = int(out.segment)
        self.done = bool(out.done)
        return out.command

    def covered_length(self) -> float:
        """Path length [m] up to the robot: the lengths of the segments already passed plus the
        projection of the last estimated position on the current segment S^i (clamped to
        [0, |S^i|]; the tracker's eq. 7.8 switching keeps it within the segment)."""
        segs = self.path.segments
        if self.done or self.segment >= len(segs):
            return self.path.length
        i = max(self.segment, 0)
        along = 0.0
        if self.position is not None:
            seg = segs[i]
            ux, uy = seg.end[0] - seg.start[0], seg.end[1] - seg.start[1]
            vx, vy = self.position[0] - seg.start[0], self.position[1] - seg.start[1]
            along = min(max((ux * vx + uy * vy) / max(seg.length, 1e-12), 0.0), seg.length)
        return sum(s.length for s in segs[:i]) + along

    def eta_s(self) -> float:
        """Time left [s]: the remaining length at the commanded ``speed`` [m/s] plus the
        spins still ahead (the heading changes at the remaining segment starts, and the
        heading error left at the current one while spinning there) at the tracker's
        ``max_yaw_rate`` [rad/s] (thesis 7.3.4: the body turns in place at each corner)."""
        if self.done:
            return 0.0
        segs = self.path.segments
        i = min(max(self.segment, 0), len(segs) - 1)
        turn = 0.0
        for a, b in zip(segs[i:-1], segs[i + 1:], strict=False):
            turn += abs((b.heading - a.heading + math.pi) % (2 * math.pi) - math.pi)
        if self.last is not None and self.last.command.mode is GaitMode.SPIN:
            turn += abs(float(self.last.heading_error))
        remaining = max(self.path.length - self.covered_m, 0.0)
        return remaining / self.speed + turn / self.tracker.params.max_yaw_rate

    def progress(self) -> MissionProgress:
        """Telemetry of the mission: segment, fraction of the path length covered
        (``covered_length`` / path length, never decreasing), ETA [s]."""
        segs = self.path.segments
        total = self.path.length or 1.0
        self.covered_m = max(self.covered_m, self.covered_length())
        frac = 1.0 if self.done else min(1.0, self.covered_m / total)
        return MissionProgress(mission_id=self.mission_id, kind=self.kind,  # type: ignore[arg-type]
                               segment=self.segment, segments=len(segs), progress=frac,
                               done=self.done, eta_s=self.eta_s())


def mission_record(mission: Mission, *, state: str, reason: str,
                   pose: tuple[float, float, float],
                   truth: tuple[float, float, float] | None) -> dict:
    """The JSON-able record of ``mission`` that survives a robot-server restart: the planned
    path (segments with their kind), speed, the segment reached, the safety ``state`` and
    ``reason`` it was in, and the last estimated ``pose`` (x, y [m], yaw [rad]) plus the
    simulator's ``truth`` (None on a real robot). The path is stored, not the request: a
    coverage mission re-planned from another position would be a different path."""
    return {
        "version": 1, "mission_id": mission.mission_id, "kind": mission.kind,
        "speed": mission.speed, "swath_m": mission.path.swath_m, "angle": mission.path.angle,
        "segments": [[s.start[0], s.start[1], s.end[0], s.end[1], s.kind.value]
                     for s in mission.path.segments],
        "segment": mission.segment, "done": mission.done, "state": state, "reason": reason,
        "pose": list(pose), "truth": None if truth is None else list(truth),
    }


def mission_from_record(rec: dict, params: TrackingParams | None = None) -> Mission:
    """The ``Mission`` of a ``mission_record``, its tracker at the stored segment
    (``ValueError`` naming the problem on a damaged record)."""
    from robot_server.planning.path import Segment, SegmentKind

    try:
        if rec.get("version") != 1:
            raise ValueError(f"unknown mission record version {rec.get('version')!r}")
        segs = tuple(Segment((float(a), float(b)), (float(c), float(d)), SegmentKind(k))
                     for a, b, c, d, k in rec["segments"])
        path = CoveragePath(segs, swath_m=float(rec["swath_m"]), angle=float(rec["angle"]))
        tp = dataclasses.replace(params or TrackingParams(), speed=float(rec["speed"]))
        tracker = PathTracker(path, tp)
        segment = int(rec["segment"])
        if not 0 <= segment <= len(segs):
            raise ValueError(f"segment {segment} outside 0..{len(segs)}")
        tracker.segment = segment
        return Mission(mission_id=str(rec["mission_id"]), kind=str(rec["kind"]), path=path,
                       speed=float(rec["speed"]), tracker=tracker, segment=segment,
                       done=bool(rec["done"]))
    except (KeyError, TypeError) as e:
        raise ValueError(f"mission record: missing or malformed {e}") from None


class MissionFile:
    """The mission record on disk (``path``, JSON), replaced atomically: written to a
    temporary file, fsync'ed, renamed over the old one — a crash leaves the old or the new
    record, never half of one."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def save(self, rec: dict | None) -> None:
        """Store ``rec`` (None: remove the record — no mission). ``OSError`` if the disk
        refuses (the caller reports it)."""
        if rec is None:
            self.path.unlink(missing_ok=True)
            return
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(rec, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)

    def load(self) -> dict | None:
        """The stored record, or None when there is none (``ValueError`` if unreadable)."""
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return None
        try:
            rec = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"mission record {self.path}: not JSON ({e})") from None
        if not isinstance(rec, dict):
            raise ValueError(f"mission record {self.path}: not an object")
        return rec
