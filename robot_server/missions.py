"""Mission kinds: what a loaded mission asks of the robot, tick by tick — the one place for
open-loop, path and coverage missions (teleoperation is the operator's command source,
``TeleopSource``).

::

    mission = load_mission(request, start=(x, y), tracking=params)   # MissionLoadRequest
    step = mission.step(x, y, yaw, dt, budget_exceeded=flag)         # MissionStep
    mission.progress()                                               # MissionProgress
    record = mission.record(...); mission_from_record(record)        # across a restart

A path mission follows its points with the chapter-7 tracker (``robot_server.tracking``); a
coverage mission is planned over its field from the robot's position
(``robot_server.planning.coverage``) and tracked the same way; an open-loop mission holds a
constant crab angle and yaw rate (the thesis's EXP-1) until it has walked its distance.
Everything here is pure: no I/O, no clock but the ``dt`` it is given.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import uuid
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely

from protocol import messages as m
from robot_server.detour import Detour, plan_detour, segment_to_world, to_world
from robot_server.gait.types import GaitCommand, GaitMode
from robot_server.model import SILO6
from robot_server.planning.coverage import CoverageParams, plan_coverage, replan_coverage
from robot_server.planning.footprint import Footprint, step_on_swept
from robot_server.planning.path import CoveragePath, Segment, SegmentKind
from robot_server.planning.survey import mission_time_s, paced_eta_s
from robot_server.remnants import remnants, swept_polygon
from robot_server.scanning import SweepParams, footprint_extent
from robot_server.tracking import PathTracker, TrackingOutput, TrackingParams

SweptFn = Callable[[np.ndarray], np.ndarray]


@functools.cache
def _silo6_footprint() -> Footprint:
    """SILO6's feet and arm model at the default settings (``Footprint.silo6``)."""
    return Footprint.silo6()


RECORD_VERSION = 2
"""Version of ``Mission.record``'s layout (1: path missions only, still readable)."""

PREFIX_BEYOND_M = 0.5
"""A path mission whose first point lies farther than this [m] from the robot gets a first
segment from the robot's position: the tracker needs a segment to close on (a start a few
decimetres off the line is the thesis's case 1 and is tracked as it is)."""

STOP = GaitCommand()


def along_segment(seg: Segment, p: tuple[float, float]) -> float:
    """Signed distance [m] of ``p``'s projection along ``seg`` from its start (not clamped)."""
    ux, uy = seg.end[0] - seg.start[0], seg.end[1] - seg.start[1]
    return float((ux * (p[0] - seg.start[0]) + uy * (p[1] - seg.start[1]))
                 / max(seg.length, 1e-12))


@dataclass(frozen=True)
class MissionStep:
    """One tick of a mission: the gait ``command``, the ``segment`` index being followed,
    whether the mission is ``done``, whether the robot is ``sweeping`` (walking a sweep
    segment: the part of a survey whose accuracy counts, SPEC §4), the tracker's
    ``stop_reason`` (None = none) and its lateral / heading errors [m, rad] (None without a
    path)."""

    command: GaitCommand
    segment: int = 0
    done: bool = False
    sweeping: bool = True
    stop_reason: str | None = None
    lateral_error: float | None = None
    heading_error: float | None = None
    remaining_m: float | None = None
    """[m] what is left of the current segment (None: no path): how far the command takes
    the body before the next segment asks something else."""


@dataclass
class Mission:
    """A loaded mission. ``kind`` ``path``/``coverage``/``open_loop``; ``speed`` [m/s]."""

    mission_id: str
    kind: str
    speed: float
    done: bool = False
    segment: int = 0

    path: CoveragePath | None = None
    """The path followed (None for open-loop missions)."""
    sweep: SweepParams | None = None
    """The detector's sweep while the mission runs (None: detection off), for the ETA: the
    robot that loads the mission sets it (``RobotLoop.load_mission``)."""

    def step(self, x: float, y: float, yaw: float, dt: float, *,
             budget_exceeded: bool = False) -> MissionStep:
        """The command for the estimated pose (x, y [m], yaw [rad]) over ``dt`` [s];
        ``budget_exceeded``: the estimate is not to be trusted (hold still, switch nothing)."""
        raise NotImplementedError

    def progress(self) -> m.MissionProgress:
        """Telemetry of the mission."""
        raise NotImplementedError

    def record(self) -> dict:
        """The JSON-able description of the mission that survives a restart (the planned
        path, not the request: a coverage mission re-planned from elsewhere would differ)."""
        raise NotImplementedError

    def recover(self, x: float, y: float, zones: Sequence[m.ForbiddenZone], robot: SILO6,
                swept: SweptFn, *, may_end: bool = True) -> str | None:
        """A way on for a robot stuck at (x, y) [m] among ``zones`` (``swept`` its
        swept-ground map): a sentence saying what the mission changed (with ``done`` set
        when it ended there, ``may_end`` allowing), or None when it has nothing left to try
        (the robot waits for its operator)."""
        return None

    def forget_recoveries(self) -> None:
        """The operator stepped in: the mission's own ways on start afresh."""

    def remnants(self, zones: Sequence[m.ForbiddenZone], swept: SweptFn) -> list[m.Remnant]:
        """The parts of the mission's field left unswept (coverage missions)."""
        return []

    def held(self) -> None:
        """The detector's sweep gate held this tick's command (the ground it needs is not
        swept yet): a mission that has another way to go on takes it."""

    def area_polygon(self) -> shapely.Geometry | None:
        """The ground the mission must sweep (None: a path or open-loop mission)."""
        return None


@dataclass
class TrackedMission(Mission):
    """A path or coverage mission: the chapter-7 tracker over ``path``."""

    tracker: PathTracker | None = None
    last: TrackingOutput | None = None
    position: tuple[float, float] | None = None
    """The estimated (x, y) [m] of the last ``step``."""
    covered_m: float = 0.0
    """Path length covered so far [m]: the highest ``covered_length`` reached (the projection
    drifts back a few mm while the body spins at a segment start; progress never does)."""
    area: list[tuple[float, float]] | None = None
    """Coverage missions: the field polygon [m] and its ``obstacles`` (no-go polygons)."""
    obstacles: list[list[tuple[float, float]]] = field(default_factory=list)
    coverage: CoverageParams | None = None
    detours: int = 0
    replans: int = 0
    _recoveries: list[tuple[float, float, float]] = field(default_factory=list, repr=False)
    """(x, y, heading [rad] of the way it was stuck on) of each recovery asked for."""
    _trail: deque[tuple[float, float]] = field(
        default_factory=lambda: deque(maxlen=TrackedMission.TRAIL_POINTS), repr=False)
    """The estimated positions walked, every ``TRAIL_STEP_M`` (the way back, ``_retreat``)."""
    _given_up: list[shapely.Geometry] = field(default_factory=list, repr=False)
    """Ground given up by ``recover`` (discs ahead of where the robot was stuck)."""
    _walked_heading: float | None = field(default=None, repr=False)
    """The estimated yaw [rad] when the last trail point was laid: the heading the body
    walked in with (a spin in place lays none)."""
    _blocked_by: dict[str, int] = field(default_factory=dict, repr=False)
    """Zone id → how many times it was near the stuck robot (``_stopped_by``; once per
    stop, a stop being a new spot more than ``HERE_M`` from the last): no-go for the later
    plans while it exists, unless a far one met once walls off the field (``_no_go``)."""
    _last_stuck: tuple[float, float] | None = field(default=None, repr=False)
    """[m] where the robot was stuck at the last ``_stopped_by``."""
    _yaw: float | None = field(default=None, repr=False)
    """The estimated yaw [rad] of the last ``step``."""
    _run_s: float = field(default=0.0, repr=False)
    """[s] the mission has run (the ``dt`` of its steps): the observed pace's time."""
    _paced_s: float = field(default=0.0, repr=False)
    """[s] the model's time for what the plans replaced so far walked (``_retrack``)."""
    _plan_eta0: float | None = field(default=None, repr=False)
    """[s] the model's time left when the current plan began (None: not yet walked)."""

    def step(self, x: float, y: float, yaw: float, dt: float, *,
             budget_exceeded: bool = False) -> MissionStep:
        assert self.tracker is not None
        out = self.tracker.step(x, y, yaw, dt, budget_exceeded=budget_exceeded)
        self.last = out
        self.position = (float(x), float(y))
        self._yaw = float(yaw)
        self._run_s += dt
        if self._plan_eta0 is None:
            self._plan_eta0 = self._model_eta_s()
        if not self._trail or math.dist(self._trail[-1], self.position) >= self.TRAIL_STEP_M:
            self._trail.append(self.position)
            self._walked_heading = float(yaw)
        self.segment = int(out.segment)
        self.done = bool(out.done)
        remaining = None
        if not self.done and self.path is not None:
            seg = self.path.segments[min(self.segment, len(self.path.segments) - 1)]
            remaining = seg.length - along_segment(seg, (x, y))
        return MissionStep(out.command, out.segment, out.done, out.sweeping, out.stop_reason,
                           out.lateral_error, out.heading_error, remaining)

    def covered_length(self) -> float:
        """Path length [m] up to the robot: the lengths of the segments already passed plus the
        projection of the last estimated position on the current segment S^i (clamped to
        [0, |S^i|]; the tracker's eq. 7.8 switching keeps it within the segment)."""
        assert self.path is not None
        segs = self.path.segments
        if self.done or self.segment >= len(segs):
            return self.path.length
        i = max(self.segment, 0)
        along = 0.0
        if self.position is not None:
            along = min(max(along_segment(segs[i], self.position), 0.0), segs[i].length)
        return sum(s.length for s in segs[:i]) + along

    def eta_s(self) -> float:
        """Time left [s]: the model's (``_model_eta_s``) at the mission's observed pace
        (``planning.survey.paced_eta_s``, over every plan it has walked)."""
        if self.done:
            return 0.0
        left = self._model_eta_s()
        done = self._paced_s + (0.0 if self._plan_eta0 is None else self._plan_eta0 - left)
        return paced_eta_s(left, self._run_s, done)

    def _model_eta_s(self) -> float:
        """The model's time left [s] (``planning.survey.mission_time_s``): the rest of the
        path from the robot's place on its segment and its heading, walked at the commanded
        ``speed`` — with the detector on (``sweep``), at the detection-limited speed and
        with the arm's first pass after each spin — plus the spins in place still ahead
        (thesis 7.3.4)."""
        if self.done:
            return 0.0
        assert self.path is not None and self.tracker is not None
        segs = self.path.segments
        i = min(max(self.segment, 0), len(segs) - 1)
        along = 0.0
        if self.position is not None:
            along = min(max(along_segment(segs[i], self.position), 0.0), segs[i].length)
        return mission_time_s(self.path, self.speed, sweep=self.sweep,
                              tracking=self.tracker.params, yaw=self._yaw, segment=i,
                              along_m=along)

    def progress(self) -> m.MissionProgress:
        """Segment, fraction of the path length covered (``covered_length`` / path length,
        never decreasing), ETA [s]."""
        assert self.path is not None
        segs = self.path.segments
        total = self.path.length or 1.0
        self.covered_m = max(self.covered_m, self.covered_length())
        frac = 1.0 if self.done else min(1.0, self.covered_m / total)
        return m.MissionProgress(mission_id=self.mission_id, kind=self.kind,  # type: ignore[arg-type]
                                 segment=self.segment, segments=len(segs), progress=frac,
                                 done=self.done, eta_s=self.eta_s())

    # ------------------------------------------------------------------ ways on
    MAX_TRIES_HERE = 2
    """Detours tried from one place (within ``HERE_M``) before the rest is re-planned."""
    HERE_M = 0.3
    MAX_REPLANS_HERE = 2
    """Re-plans around the zones from one place before the ground ahead is given up."""
    BLOCKED_AHEAD_M = 0.8
    BLOCKED_RADIUS_M = 0.5
    """[m] the ground given up when re-planning around the zones did not free the robot: a
    disc of this radius this far ahead of the body along the segment it could not walk (the
    feet's reach, ``planning.footprint``); it is left unswept and reported as a remnant."""
    BLOCKED_GROWTH_M = 0.25
    """[m] how much the radius of the ground given up grows each time it did not free the
    robot (its near edge stays put: the disc grows away from the body). In 0.5 m steps a
    trap gave up a 2.0 m disc (the 8 m × 6 m L, kinematic, seed 5)."""
    MORE_REACHED_M2 = 0.5
    """[m²] of unswept ground a re-plan without the far zones met once (``_no_go``) must
    reach beyond the plan around them to be taken (``_replan``): less is not worth walking
    back to zones that stopped the robot."""

    def recover(self, x: float, y: float, zones: Sequence[m.ForbiddenZone], robot: SILO6,
                swept: SweptFn, *, may_end: bool = True) -> str | None:
        """Stuck on a segment, a way on that changes something each time it is asked from
        the same place (within ``HERE_M``), so the robot never loops on one plan:

        1. a detour around the zones ahead (``robot_server.detour``), ``MAX_TRIES_HERE``
           times;
        2. a coverage mission re-plans the rest of its field around the zones near the body
           (they become no-go), ``MAX_REPLANS_HERE`` times;
        3. then it also gives up the ground ahead (``BLOCKED_RADIUS_M`` disc
           ``BLOCKED_AHEAD_M`` ahead: a remnant), growing it each time;
        4. a path mission, or after ``TrackingParams.own_recoveries`` from here, None:
           nothing left to try, the robot waits for its operator — unless the mission is a
           coverage one with ``TrackingParams.out_of_ways`` "end" (and ``own_recoveries``
           ≥ 1): it ends there (``done``), the rest of its field left as remnants. Not
           with ``may_end`` False (zones beside it still provisional: they may be withdrawn).
        """
        assert self.tracker is not None
        p = self.tracker.params
        text = self._way_on(x, y, zones, robot, swept)
        # A way that does not apply here (no plan from this spot) is no reason to stop
        # trying: the later ones differ (backing out first, giving up ground ahead).
        while text is None and self.area is not None and self._tries_here(x, y) < \
                p.own_recoveries:
            text = self._way_on(x, y, zones, robot, swept)
        if text is None and may_end and self.area is not None \
                and p.own_recoveries > 0 and p.out_of_ways == "end":
            self.done = True
            left = sum(r.area_m2 for r in self.remnants(zones, swept))
            text = (f"no way on left from here ({p.own_recoveries} tried): the mission ends, "
                    f"the {left:.1f} m² of the field not swept left as remnants (the robot "
                    "stands where it is: drive it out by hand)")
        return text

    def _here(self, x: float, y: float) -> list[tuple[float, float, float]]:
        """The ways on asked for within ``HERE_M`` of (x, y) [m] (``_recoveries``' entries)."""
        return [q for q in self._recoveries if math.hypot(q[0] - x, q[1] - y) < self.HERE_M]

    def _tries_here(self, x: float, y: float) -> int:
        """How many ways on were asked for within ``HERE_M`` of (x, y) [m]."""
        return len(self._here(x, y))

    def forget_recoveries(self) -> None:
        """The operator stepped in (re-planned, resumed, a provisional zone went): the
        mission's own ways on start afresh everywhere."""
        self._recoveries.clear()

    def _way_on(self, x: float, y: float, zones: Sequence[m.ForbiddenZone], robot: SILO6,
                swept: SweptFn) -> str | None:
        """``recover``'s ways on in their order; None when none is left."""
        assert self.path is not None and self.tracker is not None
        segs = self.path.segments
        i = min(self.segment, len(segs) - 1)
        seg = segs[i]
        here = self._here(x, y)
        tries = len(here)
        # The way it was stuck on is the segment of its first stop here: after a re-plan the
        # current segment is the new plan's first leg, whose heading is not where it could
        # not go (the ground given up must lie ahead on the first way, not wander).
        heading = here[0][2] if here else seg.heading
        self._recoveries.append((x, y, heading))
        if tries >= self.tracker.params.own_recoveries:
            return None
        if tries < self.MAX_TRIES_HERE and seg.kind is not SegmentKind.TRANSIT:
            text = self._detour(i, x, y, zones, robot, swept)
            if text:
                return text
        if self.area is None:
            return None
        ahead = max(0, tries - self.MAX_TRIES_HERE - self.MAX_REPLANS_HERE + 1)
        backed_out = tries > self.MAX_TRIES_HERE
        # Every other back-out from here walks off with the heading the body has: the turn
        # back to the walked-in heading (``_replan``) needs a tripod to lift, and a foot whose
        # whole work volume lies in a safety disc pins its tripod down — the turn then never
        # starts and each back-out stopped where it began (MuJoCo's rough ground, the 6 m ×
        # 5 m field, seed 0: seven ways on at one spot, then a wait for the operator).
        # Walking back turned moves the pinned foot's volume off the disc.
        unspin = tries % 2 == 0
        if not backed_out and not self._spin_free(zones)(x, y):
            # A plan from here starts hemmed in: no spin clears the zones and the ground
            # beside is not swept, so its first leg is walked sideways onto ground the sweep
            # gate holds, or spun into a zone (the 6 m × 5 m survey, seed 0: eight stops at
            # one spot). Back along its own track to where it can turn, plan from there.
            text = self._retreat(x, y, zones, swept, heading, spin_clear=True, unspin=unspin)
            if text is not None:
                return text
        if backed_out:
            # A plan from here has not freed it (the gait cannot take the plan's first step
            # from this stance: seed 0 of the 10 m survey stood 60 s at one spot through
            # five re-plans): back out over its own track first, then re-plan from there.
            text = self._retreat(x, y, zones, swept, heading, give_up=ahead, unspin=unspin)
            if text is not None:
                return text
        text = self._replan(x, y, zones, swept, give_up=ahead, heading=heading)
        if text is None and not (backed_out and ahead == 0):  # (that one failed just now)
            text = self._retreat(x, y, zones, swept, heading, unspin=unspin)
        return text

    def _stopped_by(self, zones: Sequence[m.ForbiddenZone], x: float, y: float) -> None:
        """Count the zones within ``NEAR_M`` of (x, y) [m], where the robot is stuck, as
        having stopped it (``_blocked_by``): once per stop — the ways on asked from one spot
        are one stop, but stuck again at a spot where it was stuck before, after a stop
        elsewhere, is another (a robot sent back and forth between two groups of zones)."""
        new = self._last_stuck is None or math.dist(self._last_stuck, (x, y)) >= self.HERE_M
        for z in zones:
            if math.hypot(z.x - x, z.y - y) < self.NEAR_M and (new or z.id not in
                                                                self._blocked_by):
                self._blocked_by[z.id] = self._blocked_by.get(z.id, 0) + 1
        self._last_stuck = (float(x), float(y))

    def _no_go(self, zones: Sequence[m.ForbiddenZone], near: Sequence[tuple[float, float]]
               ) -> tuple[list[m.ForbiddenZone], list[m.ForbiddenZone]]:
        """(the zones no-go for a re-plan, the ones of those it must keep out of whatever it
        reaches): every zone within ``NEAR_M`` of one of the points ``near`` [m] (where it
        is stuck, where the plan starts) or that has stopped the robot before; of those,
        the near ones and the ones that stopped it at two stops or more. Zones that stopped
        it stay no-go — a row of alarms across the field, planned around only where it
        stood, sent the robot to the row's other end and back again (a 4 m × 3 m field, a
        row of seven zones: ten stops, 1,463 s; with them no-go, two, 440 s) — unless a far
        one, met once, walls off ground the plan without it reaches (``_replan``). A far
        zone whose safety disc a foot cannot pass between and a near one's (the gap
        narrower than a foot, chained through any zones) is the same wall: held."""
        def close(z: m.ForbiddenZone) -> bool:
            return any(math.hypot(z.x - a, z.y - b) < self.NEAR_M for a, b in near)
        every = [z for z in zones if z.id in self._blocked_by or close(z)]
        held = {z.id for z in every if self._blocked_by.get(z.id, 0) > 1 or close(z)}
        if len(held) < len(every):
            foot = self._footprint().foot_radius_m
            walls = shapely.union_all([shapely.Point(z.x, z.y).buffer(z.safety_radius + foot,
                                                                      quad_segs=8)
                                       for z in zones])
            walls = getattr(walls, "geoms", [walls])
            inside = [{z.id for z in zones if w.contains(shapely.Point(z.x, z.y))}
                      for w in walls]
            held |= {i for ids in inside if ids & held for i in ids}
        return every, [z for z in every if z.id in held]

    def replan(self, x: float, y: float, zones: Sequence[m.ForbiddenZone], swept: SweptFn,
               heading: float) -> str | None:
        """The operator's *Re-plan from here* for a robot at (x, y) [m] with yaw ``heading``
        [rad]: the rest of the field re-planned from where it stands around the zones near
        it and those that stopped it before (``_replan``). A sentence saying what
        changed, or None when no plan reaches the rest of the field (or for a path mission).
        Unlike ``recover`` it does not back out first: the operator asked for a plan from
        here (and may drive the robot elsewhere by hand first)."""
        if self.area is None:
            return None
        self.forget_recoveries()
        return self._replan(x, y, zones, swept, heading=heading)

    NEAR_M = 1.5
    """[m] the zones this close to where the robot is stuck become no-go for its re-plans."""

    RETREAT_M = (0.5, 1.0, 1.5, 2.5)
    """[m] how far back along its own walked (swept) path a robot the planner sees hemmed
    in — no plan from where it stands reaches the rest of the field — tries to re-plan from."""

    TRAIL_STEP_M = 0.1
    TRAIL_POINTS = 60
    """The trail of walked positions kept: one every ``TRAIL_STEP_M`` [m], the last 6 m."""

    def _walked_back(self, x: float, y: float, dist: float) -> list[tuple[float, float]]:
        """Points [m] of the robot's own trail (the ground its body walked, swept before it
        got there) back from (x, y) over ``dist`` [m], simplified to its corners; [] when
        the trail is shorter."""
        pts, here, left = [], (x, y), dist
        for a in reversed(self._trail):
            d = math.dist(here, a)
            if d < 1e-6:
                continue
            if d >= left:
                f = left / d
                pts.append((here[0] + f * (a[0] - here[0]), here[1] + f * (a[1] - here[1])))
                return list(shapely.LineString([(x, y), *pts]).simplify(0.02).coords)[1:]
            pts.append(a)
            here, left = a, left - d
        return []

    def _retreat(self, x: float, y: float, zones: Sequence[m.ForbiddenZone], swept: SweptFn,
                 heading: float, give_up: int = 0, spin_clear: bool = False,
                 unspin: bool = True) -> str | None:
        """Walk back along the walked path (``RETREAT_M``) and re-plan the rest from there:
        a robot between zones that the planner's body clearance closes off (the gait
        walked in, the planner sees no way out) backs out over its own swept track, legs
        walked backwards without turning (``SegmentKind.DETOUR``); with ``spin_clear`` only
        as far back as where a spin clears every zone (``_spin_free``). The zones around
        where it was stuck stay no-go for the plans from there (``_blocked_by``). With
        ``unspin`` the body first turns back to the heading it walked in with, else it
        keeps the heading it has."""
        spin_free = self._spin_free(zones)
        for dist in self.RETREAT_M:
            back = self._walked_back(x, y, dist)
            if not back or math.dist(back[-1], (x, y)) < 0.25:
                continue
            bx, by = back[-1]
            if spin_clear and not spin_free(bx, by):
                continue
            text = self._replan(bx, by, zones, swept, give_up=give_up, heading=heading,
                                via=[(x, y), *back], unspin=unspin)
            if text is not None:
                turn = "" if unspin else ", holding its heading"
                return f"backed out {dist:.1f} m along its track{turn}, then {text}"
        return None

    def held(self) -> None:
        if self.tracker is not None and self.tracker.recovering:
            self.tracker.give_up_recovery()

    DETOUR_BAND_M = 0.03
    """[m] beyond the feet's lateral reach, the ground a detour's outer feet need swept."""

    def _detour(self, i: int, x: float, y: float, zones: Sequence[m.ForbiddenZone],
                robot: SILO6, swept: SweptFn) -> str | None:
        assert self.path is not None
        seg = self.path.segments[i]
        t = np.subtract(seg.end, seg.start) / max(seg.length, 1e-12)
        u_now = along_segment(seg, (x, y))
        # Only towards ground already swept (the neighbouring lane's strip): the arm sweeps
        # ahead of the body, not beside it, so feet shifted towards unswept ground find
        # nothing to land on and the robot sticks halfway up the ramp (the 36 m² L survey,
        # seed 4: stuck for good on the ramp of a +0.40 m detour).
        for side in (1, -1):
            det = plan_detour(zones, seg.start, seg.end, u_now, robot, sides=(side,))
            if det is not None and self._swept_beside(det, seg, robot, swept):
                break
        else:
            return None
        a, b, c, d = to_world(det, seg.start, seg.end)
        here = tuple(map(float, np.asarray(seg.start) + max(u_now, 0.0) * t))
        pieces: list[Segment] = []

        def add(p: tuple[float, float], q: tuple[float, float], kind: SegmentKind) -> None:
            if math.hypot(q[0] - p[0], q[1] - p[1]) > 1e-3:
                pieces.append(Segment(p, q, kind))

        add(seg.start, here, seg.kind)
        walked = len(pieces)
        add(here, a, SegmentKind.DETOUR)  # back along the swept track when the ramp needs it
        add(a, b, SegmentKind.DETOUR)
        if det.u1 + det.ramp < seg.length:
            add(b, c, SegmentKind.SWEEP)
            add(c, d, SegmentKind.DETOUR)
            add(d, seg.end, seg.kind)
        else:  # past the end of the segment: hold the offset to its end, then back
            off = np.asarray(b) - (np.asarray(seg.start) + (det.u0 + det.ramp) * t)
            end_off = tuple(map(float, np.asarray(seg.end) + off))
            add(b, end_off, SegmentKind.SWEEP)
            add(end_off, seg.end, SegmentKind.DETOUR)
        segs = list(self.path.segments)
        self._retrack(CoveragePath(tuple(segs[:i] + pieces + segs[i + 1:]),
                                   swath_m=self.path.swath_m, angle=self.path.angle),
                      i + walked)
        self.detours += 1
        return (f"detour {det.d:+.2f} m beside zone(s) {', '.join(det.zones)} over "
                f"{det.u1 + det.ramp - det.u0:.1f} m")

    def _swept_beside(self, det: Detour, seg: Segment, robot: SILO6, swept: SweptFn) -> bool:
        """Whether the ground under the detour's outer feet (their lateral reach plus
        ``DETOUR_BAND_M``, along the whole profile) is swept now."""
        u = np.arange(det.u0, det.u1 + det.ramp + 0.05, 0.05)
        side = math.copysign(1.0, det.d)
        v = det.offset(u) + side * (footprint_extent(robot)[2] + self.DETOUR_BAND_M)
        return bool(np.all(swept(segment_to_world(seg.start, seg.end, u, v))))

    def _replan(self, x: float, y: float, zones: Sequence[m.ForbiddenZone],
                swept: SweptFn, give_up: int = 0, heading: float = 0.0,
                via: Sequence[tuple[float, float]] = (), unspin: bool = True) -> str | None:
        """Re-plan the rest of the field from (x, y) [m] around the zones near it and those
        that stopped the robot before — or, when that plan leaves ground walled off that a
        plan around only the near ones, the ones that stopped it twice and their walls
        reaches (``_no_go``, ``MORE_REACHED_M2``), that one; with
        ``give_up`` k ≥ 1 also around the disc of radius ``BLOCKED_RADIUS_M`` + (k − 1) ·
        ``BLOCKED_GROWTH_M`` whose near edge lies ``BLOCKED_AHEAD_M`` − ``BLOCKED_RADIUS_M``
        ahead along ``heading`` [rad] (``recover``); ``via`` the robot's way there first
        (points from where it is stuck, walked backwards; with ``unspin`` turned back to
        the walked-in heading first)."""
        assert self.path is not None and self.area is not None
        stuck = via[0] if via else (x, y)
        self._stopped_by(zones, *stuck)
        every, held = self._no_go(zones, [(x, y), stuck])

        def discs(no_go: Sequence[m.ForbiddenZone]) -> list[shapely.Geometry]:
            # A zone under the body (the robot straddles it: its feet keep out by
            # themselves) would put the plan's start inside an obstacle.
            return [shapely.Point(z.x, z.y).buffer(z.safety_radius, quad_segs=8)
                    for z in no_go if math.hypot(z.x - x, z.y - y) > z.safety_radius]
        done = swept_polygon(shapely.Polygon(self.area), swept)
        params = self.coverage or CoverageParams(swath_m=self.path.swath_m or 0.75)
        path = None
        # The plan the robot is stuck on, from where it stands (a re-plan starts there).
        rest = list(self.path.segments[self.segment:])
        if rest:
            rest[0] = Segment((x, y), rest[0].end, rest[0].kind)
        def plan(no_go: Sequence[m.ForbiddenZone], extra: list[shapely.Geometry]
                 ) -> CoveragePath | None:
            try:
                path = replan_coverage(
                    self.area, self.path, swept=done, start=(x, y), obstacles=self.obstacles,
                    new_obstacles=[list(b.exterior.coords)[:-1]
                                   for b in [*discs(no_go), *extra]], params=params)
            except ValueError:
                return None
            return self._back_off(path, heading, self._spin_free(zones), done)

        half = params.swath_m / 2
        dropping = len(held) < len(every)
        if dropping:
            # Whether the far zones met once wall anything off is read away from them: a
            # plan without them also reaches the ground around them, walled off or not.
            reach = self._footprint().obstacle_clearance[0] + half
            held_ids = {z.id for z in held}
            todo = self.area_polygon().difference(done).difference(shapely.union_all(
                [shapely.Point(z.x, z.y).buffer(z.safety_radius + reach, quad_segs=8)
                 for z in every if z.id not in held_ids]))

        def reached(path: CoveragePath) -> float:
            """[m²] of ``todo`` (the ground not yet swept, away from the far zones met once)
            that ``path``'s sweep lanes cover."""
            lanes = [shapely.LineString([q.start, q.end]).buffer(half, cap_style="flat")
                     for q in path.segments if q.kind is SegmentKind.SWEEP and q.length > 0]
            return shapely.union_all(lanes).intersection(todo).area if lanes else 0.0

        for k in range(give_up, give_up + 4):  # a failed or unchanged plan gives up more
            extra, given_up, disc = list(self._given_up), "", None
            if k:
                r = self.BLOCKED_RADIUS_M + (k - 1) * self.BLOCKED_GROWTH_M
                d = self.BLOCKED_AHEAD_M + r - self.BLOCKED_RADIUS_M
                ox, oy = stuck  # ahead of where it was stuck
                cx, cy = ox + d * math.cos(heading), oy + d * math.sin(heading)
                disc = shapely.Point(cx, cy).buffer(r, quad_segs=8)
                extra.append(disc)
                given_up = (f"; gave up the ground within {r:.2f} m of ({cx:.2f}, {cy:.2f}) "
                            "(a remnant)")
            first = plan(every, extra)
            tries = [(every, first)]
            if dropping:
                base = None if first is None else reached(first)
                left = todo.difference(shapely.union_all(extra)).area if extra else todo.area
                if base is None or base < left - self.MORE_REACHED_M2:
                    # Far zones that stopped it once may wall off the rest of the field (the
                    # 6 m × 5 m survey, MuJoCo, seed 5: four stops, the last plan 2.8 m
                    # long, 30 % of the field a remnant): the plan around only the zones
                    # near here, those that stopped it twice and their walls, when it
                    # reaches more.
                    other = plan(held, extra)
                    if other is not None and (base is None or reached(other)
                                              > base + self.MORE_REACHED_M2):
                        tries.insert(0, (held, other))
            # (A plan that is the one the robot is stuck on is no way on: the other, if any.)
            no_go, path = next(((z, q) for z, q in tries if q is not None
                                and not self._same_plan(q.segments, rest)), (every, None))
            if path is not None:
                if disc is not None:
                    self._given_up.append(disc)  # given up for good: later plans keep out
                break
        if path is None:
            return None
        self.replans += 1
        if via:
            legs = tuple(Segment(a, b, SegmentKind.DETOUR)
                         for a, b in zip(via, via[1:], strict=False) if math.dist(a, b) > 1e-3)
            path = CoveragePath(legs + tuple(path.segments), swath_m=path.swath_m,
                                angle=path.angle)
        if not len(path.segments):
            self.done = True
            return "nothing left to reach: the rest of the field is left as remnants"
        # Backing out along its trail, the body holds the heading it walked in with (turned
        # back to first: stuck part-way through a spin, its feet retrace the footholds they
        # had; every other back-out from one spot does not, ``recover``). A plain
        # re-plan's first leg keeps the heading the body has: turned back
        # first, a robot held at the stability floor part-way through its first spin stopped
        # again and again (the 6 m × 5 m survey, seed 1).
        self._retrack(path, 0, hold_heading=self._walked_heading if via and unspin else None)
        return (f"re-planned the rest of the field around zone(s) "
                f"{', '.join(z.id for z in no_go) or '-'}{given_up}: {len(path)} segments, "
                f"{path.length:.1f} m")

    SAME_PLAN_M = 0.05
    """[m] two plans whose segment ends all lie this close are the same plan: a re-plan
    from a spot a few centimetres on (the gait crept before it stopped again) must not
    count as a new way on."""

    @classmethod
    def _same_plan(cls, a: Sequence[Segment], b: Sequence[Segment]) -> bool:
        return len(a) == len(b) and all(
            math.dist(q.start, r.start) <= cls.SAME_PLAN_M
            and math.dist(q.end, r.end) <= cls.SAME_PLAN_M for q, r in zip(a, b, strict=True))

    def _footprint(self) -> Footprint:
        """The feet and arm model the mission plans with (SILO6's defaults without one)."""
        return (self.coverage.footprint if self.coverage is not None else None) \
            or _silo6_footprint()

    def _spin_annulus_m(self) -> tuple[float, float]:
        """(inner, outer) [m]: how near to and how far from the body centre a spin in place
        may put a foot (its radius included). Outer: ``Footprint.obstacle_clearance``, the
        distance the planner keeps its track from a no-go edge; inner: the work volumes'
        nearest point (a zone under the body, straddled, does not hold a spin)."""
        fp = self._footprint()
        inner = min(shapely.Point(0.0, 0.0).distance(leg) for leg in fp.walk_legs)
        return max(0.0, inner - fp.foot_radius_m), fp.obstacle_clearance[0]

    def _spin_free(self, zones: Sequence[m.ForbiddenZone]) -> Callable[[float, float], bool]:
        """A test of whether a spin in place at (x, y) [m] keeps every foot out of the
        safety disc of every one of ``zones``."""
        inner, outer = self._spin_annulus_m()
        zx = np.array([z.x for z in zones], float)
        zy = np.array([z.y for z in zones], float)
        zr = np.array([z.safety_radius for z in zones], float)

        def free(x: float, y: float) -> bool:
            d = np.hypot(zx - x, zy - y)
            return not bool(np.any((d - zr < outer) & (d + zr > inner)))
        return free

    SPIN_PROBE_M = 0.02
    """[m] spacing of the points along a plan's first leg probed for a spin clear of zones."""

    def _back_off(self, path: CoveragePath, heading: float,
                  spin_free: Callable[[float, float], bool] | None = None,
                  swept: shapely.Geometry | None = None) -> CoveragePath:
        """A re-plan that starts by going back along the body's own (swept) track walks that
        first leg backwards, without turning (a ``DETOUR`` leg never spins): a stuck robot's
        spin in place would swing its feet into the zones that stopped it. A first leg from a
        spot where a spin would sweep a foot into a zone's safety disc (``spin_free``
        false) is walked without turning as far as the first spot where a spin clears
        every zone, and goes on from there as planned (the spin there, then the rest) —
        when that piece lies on ``swept`` ground (``footprint.step_on_swept``); a piece
        walked sideways onto unswept ground is one the sweep gate holds (the station's
        *Re-plan from here* beside a row of alarms: the robot never moved), so that leg
        spins where it starts, as planned, the foothold search keeping the feet out of the
        zones."""
        segs = list(path.segments)
        if not segs or segs[0].kind is not SegmentKind.TRANSIT:
            return path
        first = segs[0]
        if abs(math.remainder(first.heading - heading, 2 * math.pi)) > math.pi / 2:
            segs[0] = Segment(first.start, first.end, SegmentKind.DETOUR)
            return CoveragePath(tuple(segs), swath_m=path.swath_m, angle=path.angle)
        if spin_free is None or spin_free(*first.start):
            return path
        c, s = math.cos(first.heading), math.sin(first.heading)
        for u in np.arange(self.SPIN_PROBE_M, first.length - self.SPIN_PROBE_M,
                           self.SPIN_PROBE_M):
            q = (first.start[0] + u * c, first.start[1] + u * s)
            if spin_free(*q):
                pieces = [Segment(first.start, q, SegmentKind.DETOUR),
                          Segment(q, first.end, SegmentKind.TRANSIT)]
                break
        else:
            q, pieces = first.end, [Segment(first.start, first.end, SegmentKind.DETOUR)]
        if swept is not None and not step_on_swept(self._footprint(), first.start, q, swept):
            return path
        segs[0:1] = pieces
        return CoveragePath(tuple(segs), swath_m=path.swath_m, angle=path.angle)

    def _retrack(self, path: CoveragePath, segment: int,
                 hold_heading: float | None = None) -> None:
        assert self.tracker is not None
        if self._plan_eta0 is not None:  # the pace keeps what the old plan walked
            self._paced_s += self._plan_eta0 - self._model_eta_s()
        self.path = path
        self.tracker = PathTracker(path, self.tracker.params, hold_heading=hold_heading)
        self.tracker.segment = segment
        self.segment = segment
        self.covered_m = 0.0
        self._plan_eta0 = None  # the next step measures it where the robot is (driven?)

    def area_polygon(self) -> shapely.Geometry | None:
        """The ground a coverage mission must sweep: its field minus its no-go polygons."""
        if self.area is None:
            return None
        poly = shapely.Polygon(self.area)
        for o in self.obstacles:
            poly = poly.difference(shapely.Polygon(o))
        return poly

    def remnants(self, zones: Sequence[m.ForbiddenZone], swept: SweptFn) -> list[m.Remnant]:
        poly = self.area_polygon()
        return [] if poly is None else remnants(poly, swept, zones)

    def record(self) -> dict:
        assert self.path is not None
        return {
            "version": RECORD_VERSION, "mission_id": self.mission_id, "kind": self.kind,
            "speed": self.speed, "swath_m": self.path.swath_m, "angle": self.path.angle,
            "segments": [[s.start[0], s.start[1], s.end[0], s.end[1], s.kind.value]
                         for s in self.path.segments],
            "segment": self.segment, "done": self.done,
            # What its ways on have learnt, so a restart does not repeat them: the way back
            # (the trail and the heading walked in), the zones that stopped it, the ground
            # given up, where it asked for a way on.
            "trail": [list(p) for p in self._trail], "walked_heading": self._walked_heading,
            "blocked_by": dict(sorted(self._blocked_by.items())),
            "last_stuck": None if self._last_stuck is None else list(self._last_stuck),
            "given_up": [shapely.to_wkt(g, rounding_precision=4) for g in self._given_up],
            "recoveries": [list(r) for r in self._recoveries],
            "detours": self.detours, "replans": self.replans,
            # A coverage mission's field: after a restart it can still re-plan around alarms.
            **({"area": self.area, "obstacles": self.obstacles,
                "coverage": {"swath_m": self.coverage.swath_m,
                             "angle_deg": self.coverage.angle_deg,
                             "headland_m": self.coverage.headland_m}}
               if self.area is not None and self.coverage is not None else {}),
        }


@dataclass
class OpenLoopMission(Mission):
    """Constant crab angle ``crab`` [rad] and yaw rate ``yaw_rate`` [rad/s] at ``speed``
    (EXP-1: no tracking); done after ``distance_m`` [m] travelled according to the estimate
    (None = never)."""

    crab: float = 0.0
    yaw_rate: float = 0.0
    distance_m: float | None = None
    travelled_m: float = 0.0
    _last: tuple[float, float] | None = field(default=None, repr=False)

    def step(self, x: float, y: float, yaw: float, dt: float, *,
             budget_exceeded: bool = False) -> MissionStep:
        if self._last is not None:
            self.travelled_m += math.hypot(x - self._last[0], y - self._last[1])
        self._last = (x, y)
        self.done = self.distance_m is not None and self.travelled_m >= self.distance_m
        if self.done:
            return MissionStep(STOP, 0, True)
        return MissionStep(GaitCommand(self.crab, self.speed, self.yaw_rate, GaitMode.CRAB))

    def progress(self) -> m.MissionProgress:
        d = self.distance_m
        frac = 1.0 if self.done else (min(1.0, self.travelled_m / d) if d else 0.0)
        eta = None if d is None else max(d - self.travelled_m, 0.0) / self.speed
        return m.MissionProgress(mission_id=self.mission_id, kind="open_loop", segment=0,
                                 segments=1, progress=frac, done=self.done, eta_s=eta)

    def record(self) -> dict:
        return {"version": RECORD_VERSION, "mission_id": self.mission_id, "kind": self.kind,
                "speed": self.speed, "crab": self.crab, "yaw_rate": self.yaw_rate,
                "distance_m": self.distance_m, "travelled_m": self.travelled_m,
                "done": self.done}


def plan_path(req: m.MissionLoadRequest, start: tuple[float, float]) -> CoveragePath:
    """The path [m, world frame] of a path or coverage request, starting near ``start``
    (x, y) [m]: a path mission as given (prefixed with the robot's position when its first
    point is farther than ``PREFIX_BEYOND_M``), a coverage mission planned over its field from
    the robot's position. ``ValueError`` naming the problem."""
    mis = req.mission
    if isinstance(mis, m.PathMission):
        pts = [(float(p[0]), float(p[1])) for p in mis.points]
        if math.hypot(pts[0][0] - start[0], pts[0][1] - start[1]) > PREFIX_BEYOND_M:
            pts = [start, *pts]
        return CoveragePath.from_points(pts)
    if isinstance(mis, m.CoverageMission):
        return plan_coverage(mis.field, coverage_params(mis), obstacles=mis.obstacles,
                             start=start)
    raise ValueError(f"mission: {type(mis).__name__} has no path")


def load_mission(req: m.MissionLoadRequest, start: tuple[float, float],
                 tracking: TrackingParams | None = None) -> Mission:
    """The mission of a validated ``mission.load`` request, from the robot's estimated
    position ``start`` (x, y) [m]; ``tracking`` the tracker's parameters (its speed becomes
    the request's). ``ValueError`` naming the problem (the RPC answers it as ``invalid``)."""
    mid = req.mission_id or uuid.uuid4().hex[:12]
    mis = req.mission
    if isinstance(mis, m.OpenLoopMission):
        return OpenLoopMission(mission_id=mid, kind="open_loop", speed=req.speed_mps,
                               crab=math.radians(mis.crab_deg),
                               yaw_rate=math.radians(mis.yaw_rate_dps),
                               distance_m=mis.distance_m)
    path = plan_path(req, start)
    tp = dataclasses.replace(tracking or TrackingParams(), speed=req.speed_mps)
    kind = mis.__struct_config__.tag
    out = TrackedMission(mission_id=mid, kind=str(kind), speed=req.speed_mps, path=path,
                         tracker=PathTracker(path, tp))
    if isinstance(mis, m.CoverageMission):
        out.area = [tuple(map(float, p)) for p in mis.field]  # type: ignore[misc]
        out.obstacles = [[tuple(map(float, p)) for p in o] for o in mis.obstacles]  # type: ignore[misc]
        out.coverage = coverage_params(mis)
    return out


def coverage_params(mis: m.CoverageMission) -> CoverageParams:
    """The planner parameters a coverage request asks for (the rest: the defaults)."""
    return CoverageParams(swath_m=mis.swath_m, angle_deg=mis.angle_deg,
                          headland_m=mis.headland_m)


def teleop_command(cmd: m.TeleopCommand) -> GaitCommand:
    """The gait command of a (validated) teleop message."""
    return GaitCommand(crab_angle=cmd.crab_angle, speed=cmd.speed, yaw_rate=cmd.yaw_rate,
                       mode=GaitMode(cmd.mode))


def mission_from_record(rec: dict, tracking: TrackingParams | None = None) -> Mission:
    """The ``Mission`` of a ``Mission.record``, at the stored segment / distance
    (``ValueError`` naming the problem on a damaged record)."""
    try:
        if rec.get("version") not in (1, RECORD_VERSION):
            raise ValueError(f"unknown mission record version {rec.get('version')!r}")
        if rec["kind"] == "open_loop":
            d = rec["distance_m"]
            return OpenLoopMission(
                mission_id=str(rec["mission_id"]), kind="open_loop", speed=float(rec["speed"]),
                crab=float(rec["crab"]), yaw_rate=float(rec["yaw_rate"]),
                distance_m=None if d is None else float(d),
                travelled_m=float(rec["travelled_m"]), done=bool(rec["done"]))
        segs = tuple(Segment((float(a), float(b)), (float(c), float(d)), SegmentKind(k))
                     for a, b, c, d, k in rec["segments"])
        path = CoveragePath(segs, swath_m=float(rec["swath_m"]), angle=float(rec["angle"]))
        tp = dataclasses.replace(tracking or TrackingParams(), speed=float(rec["speed"]))
        tracker = PathTracker(path, tp)
        segment = int(rec["segment"])
        if not 0 <= segment <= len(segs):
            raise ValueError(f"segment {segment} outside 0..{len(segs)}")
        tracker.segment = segment
        out = TrackedMission(mission_id=str(rec["mission_id"]), kind=str(rec["kind"]),
                             speed=float(rec["speed"]), path=path, tracker=tracker,
                             segment=segment, done=bool(rec["done"]))
        if rec.get("area") is not None:
            out.area = [(float(x), float(y)) for x, y in rec["area"]]
            out.obstacles = [[(float(x), float(y)) for x, y in o] for o in rec["obstacles"]]
            c = rec["coverage"]
            out.coverage = CoverageParams(swath_m=float(c["swath_m"]),
                                          angle_deg=c["angle_deg"], headland_m=c["headland_m"])
        # Records older than these keys restore without them (the ways on start afresh).
        out._trail.extend((float(x), float(y)) for x, y in rec.get("trail", ()))
        h = rec.get("walked_heading")
        out._walked_heading = None if h is None else float(h)
        blocked = rec.get("blocked_by", {})
        if isinstance(blocked, list):  # (before the stops were counted: no-go for good)
            blocked = dict.fromkeys(blocked, 2)
        out._blocked_by = {str(z): int(n) for z, n in blocked.items()}
        last = rec.get("last_stuck")
        out._last_stuck = None if last is None else (float(last[0]), float(last[1]))
        out._given_up = [shapely.from_wkt(str(g)) for g in rec.get("given_up", ())]
        out._recoveries = [(float(x), float(y), float(h)) for x, y, h in
                           rec.get("recoveries", ())]
        out.detours, out.replans = int(rec.get("detours", 0)), int(rec.get("replans", 0))
        return out
    except (KeyError, TypeError, shapely.errors.GEOSException) as e:
        raise ValueError(f"mission record: missing or malformed {e}") from None


@dataclass
class TeleopSource:
    """The operator's command source: the last accepted teleop command (``GaitCommand``),
    None when none is held. The deadman is the safety machine's (``SafetyMachine.teleop``)."""

    command: GaitCommand | None = None

    def take(self, cmd: GaitCommand) -> None:
        """Hold ``cmd`` (already validated and accepted)."""
        self.command = cmd

    def clear(self) -> None:
        self.command = None
