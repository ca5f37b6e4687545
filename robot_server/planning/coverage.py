"""Complete-coverage path planning (SPEC §4, thesis 7.2; García & González de Santos 2004 after
Acar & Choset 2001).

Field polygon (convex or not, holes = no-go areas) minus obstacles → parallel swaths spaced by
the swept width, alternating direction inside boustrophedon cells, joined by connectors; the
cells are visited one after the other; boundary passes pick up what the swath ends leave out
near slanted edges. The body track keeps ``headland_m`` from the field's outer edge and
``clearance_m`` from every obstacle and no-go hole; both are ≤ swath/2, so the detector still
reaches the edge.

Frames: world frame [m] in and out; internally the lane frame (world rotated by −angle) where
swaths run along +x'.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Annotated

import numpy as np
import shapely
from msgspec import Meta
from shapely import affinity
from shapely.geometry import LineString, Point, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.ops import nearest_points, unary_union

from robot_server import config
from robot_server.planning.decomposition import (
    Cell,
    boustrophedon_cells,
    lane_intervals,
    lane_positions,
)
from robot_server.planning.footprint import (
    Footprint,
    start_ground,
    step_on_swept,
    walk_swept,
)
from robot_server.planning.path import CoveragePath, Segment, SegmentKind
from robot_server.planning.routing import TrackRegion, manhattan_route
from robot_server.planning.survey import max_swath_m
from robot_server.planning.verify import SweptBeforeWalked
from robot_server.scanning import ArmGeometry, SweepParams

PolygonLike = Polygon | Sequence[tuple[float, float]]
Point2 = tuple[float, float]


@dataclass(frozen=True)
class CoverageParams:
    """Coverage planner parameters.

    - ``swath_m`` [m] (> 0): swath spacing = width the detector sweeps (thesis 7.2); EXP-4
      used 0.75 m. With ``feet`` at most ``survey.max_swath_m(sweep, arm)`` (1.04 m for the
      default arm): what the arm really sweeps minus the overlap the detector and the
      tracking error need.
    - ``feet`` (default True): plan for SILO6's feet and arm (``planning.footprint``): every
      foot lands on ground the arm swept before (``planning.verify``), no foot (its radius
      included) within an obstacle or no-go area, none farther than ``outside_m`` outside
      the field. False: the thesis's plain boustrophedon (the body track is a point).
    - ``outside_m`` [m] in [0, 1] (``feet`` only): how far beyond the field polygon a foot may
      land — always on ground the arm has swept, never on an obstacle or no-go area, which
      are respected wherever they lie. Default 0.3 m: a lane along an edge at swath/2
      (0.375 m) puts its side feet 0.22 m and, where a connector arrives at it facing the
      edge, its front feet 0.27 m outside; the arm sweeps 0.6 m beyond it anyway. Lane ends
      stay 0.345 m inside the end edges (the arm's lead, 0.645 m, still sweeps to them). 0
      keeps every foot inside the field (edge lanes ≥ 0.6 m inside it; objects closer than
      ~0.08 m to an edge along the lanes are then swept but at the pass ends, where alarms
      are not rated).
    - ``headland_m`` [m] in [0, swath/2] (``feet``: in [0, arm reach]), or None: clearance
      between the body track and the field's outer edge. With ``feet`` never less than what
      keeps the side feet within ``outside_m`` of the field (0.595 − 0.3 = 0.295 m, the
      default; lane ends are shortened further until the front feet are); without,
      0 (the body centre may walk on the edge: the ground outside a minefield's marked
      boundary is the cleared base line).
    - ``clearance_m`` [m], or None: clearance between the body track and obstacles / no-go
      holes. With ``feet`` never less than the feet's clearance
      (``Footprint.obstacle_clearance``, 0.595 m, the default); without, default swath/2. At
      most swath/2 (without ``feet``) or the arm's lateral sweep (with), so the detector still
      reaches the obstacle's edge.
    - ``angle_deg`` [deg] or None: swath direction, counter-clockwise from east; None = chosen
      to minimise the total path length.
    - ``angle_candidates`` (≥ 1): when the angle is optimised, how many directions (parallel
      to the convex-hull edges across which the field is narrowest) are planned in full.
    - ``boundary_passes``: add passes along the edges where the swath ends leave ground
      uncovered (slanted edges); off = the thesis's plain boustrophedon.
    - ``min_gap_m`` [m] (≥ 0): uncovered gaps thinner than this are not worth a boundary pass
      (an anti-personnel mine is 0.05–0.10 m across: a gap under 0.02 m cannot hide one).
    - ``sliver_m`` [m] (≥ 0): when re-planning, remaining ground thinner than 2 × this is
      considered swept (a real body track wobbles by millimetres).
    - ``sweep``, ``arm``: the detector sweep and the scanning arm (``feet`` only; defaults
      ``SweepParams()``, ``ArmGeometry()``) the swath bound and the footprint come from.
    """

    swath_m: Annotated[float, Meta(gt=0.0, description=
                       "swath spacing; with feet at most max_swath_m(sweep, arm) [m]")] = 0.75
    headland_m: Annotated[float | None, Meta(description=
                          "body track to field edge, in [0, swath/2] (feet: [0, arm sweep]); "
                          "null = derived [m]")] = None
    clearance_m: Annotated[float | None, Meta(description=
                           "body track to obstacles, same range; null = derived [m]")] = None
    angle_deg: Annotated[float | None, Meta(description=
                         "swath direction CCW from east; null = shortest path [deg]")] = None
    angle_candidates: Annotated[int, Meta(ge=1, description=
                                "directions planned in full when optimising")] = 3
    boundary_passes: Annotated[bool, Meta(description=
                               "add passes along edges the swath ends leave uncovered")] = True
    min_gap_m: Annotated[float, Meta(ge=0.0, description=
                         "gaps thinner than this get no boundary pass [m]")] = 0.02
    sliver_m: Annotated[float, Meta(ge=0.0, description=
                        "re-planning: ground thinner than 2× this counts as swept [m]")] = 0.025
    feet: Annotated[bool, Meta(description=
                    "plan for SILO6's feet and arm (false: the thesis's boustrophedon)")] = True
    outside_m: Annotated[float, Meta(description=
                         "feet only, in [0, 1]: how far outside the field a foot may land "
                         "[m]")] = 0.3
    sweep: SweepParams | None = None
    arm: ArmGeometry | None = None

    @cached_property
    def footprint(self) -> Footprint | None:
        """The feet/arm model (``feet``), else None."""
        return Footprint.silo6(sweep=self.sweep, arm=self.arm) if self.feet else None

    @property
    def clearance(self) -> float:
        """The obstacle clearance actually used [m]: with feet, at least the feet's."""
        fp = self.footprint
        if fp is None:
            return self.swath_m / 2.0 if self.clearance_m is None else self.clearance_m
        need = fp.obstacle_clearance[0]
        return need if self.clearance_m is None else max(self.clearance_m, need)

    @property
    def headland(self) -> float:
        """The headland actually used [m]: with feet, at least what keeps the side feet within
        ``outside_m`` of the field."""
        fp = self.footprint
        need = max(0.0, fp.obstacle_clearance[0] - self.outside_m) if fp is not None else 0.0
        return need if self.headland_m is None else max(self.headland_m, need)

    def validate(self) -> None:
        """Raise ValueError naming the first bad parameter."""
        config.check(self, "coverage")
        config.check_finite(self, ("swath_m", "angle_deg"), "coverage")
        fp = self.footprint
        if fp is not None:
            widest = max_swath_m(self.sweep, self.arm)
            if self.swath_m > widest + 1e-9:
                raise ValueError(
                    f"swath_m: {self.swath_m} m is wider than the arm sweeps with the overlap "
                    f"the detector and the tracking need (at most {widest:.3f} m)"
                )
            if not (0 <= self.outside_m <= 1.0):
                raise ValueError(f"outside_m: must be in [0, 1] m, got {self.outside_m}")
            reach = fp.sweep_half_m
            for name in ("headland_m", "clearance_m"):
                v = getattr(self, name)
                if v is not None and not (0 <= v <= reach + 1e-12):
                    raise ValueError(
                        f"{name}: must be in [0, {reach:.3f}] m (the arm's lateral sweep) so "
                        f"the detector reaches the edge, got {v}"
                    )
        else:
            for name in ("headland_m", "clearance_m"):
                v = getattr(self, name)
                if v is not None and not (0 <= v <= self.swath_m / 2 + 1e-12):
                    raise ValueError(
                        f"{name}: must be in [0, swath_m/2 = {self.swath_m / 2}] m so the "
                        f"detector reaches the edge, got {v}"
                    )


def as_polygon(shape: PolygonLike, name: str) -> Polygon:
    """A valid shapely Polygon from a Polygon or an (N, 2) ring [m]; ValueError naming ``name``."""
    if isinstance(shape, Polygon):
        poly = shape
    else:
        pts = np.asarray(shape, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
            raise ValueError(f"{name}: expected at least 3 (x, y) points, got shape {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError(f"{name}: non-finite coordinates")
        poly = Polygon(pts)
    if not poly.is_valid:
        reason = shapely.is_valid_reason(poly)
        if "Self-intersection" in reason:
            raise ValueError(f"{name}: self-intersecting polygon ({reason})")
        raise ValueError(f"{name}: invalid polygon ({reason})")
    if poly.is_empty or poly.area <= 0:
        raise ValueError(f"{name}: polygon has zero area")
    return poly


@dataclass(frozen=True)
class _Problem:
    """A planning problem in the lane frame."""

    target: BaseGeometry  # ground still to cover
    region: TrackRegion  # where the body may walk
    full: BaseGeometry  # field minus obstacles (lane positions come from it)
    start: Point2 | None
    allowed: BaseGeometry | None = None  # where a foot may land (feet only)
    fp: Footprint | None = None
    blocked: BaseGeometry | None = None  # obstacles and no-go areas (feet only)
    cleared: tuple[BaseGeometry, ...] = ()  # ground swept before (re-planning)
    lanes: np.ndarray | None = None  # lane positions y' (feet: fixed with the staircases)
    edge_room: float = 0.0  # the least room between the walkable region and a wall [m]


def _rotate(g: BaseGeometry, angle: float) -> BaseGeometry:
    return affinity.rotate(g, -angle, origin=(0.0, 0.0), use_radians=True)


def _to_world(p: Point2, angle: float) -> Point2:
    c, s = math.cos(angle), math.sin(angle)
    return (c * p[0] - s * p[1], s * p[0] + c * p[1])


def _to_lane(p: Point2, angle: float) -> Point2:
    c, s = math.cos(angle), math.sin(angle)
    return (c * p[0] + s * p[1], -s * p[0] + c * p[1])


@dataclass(frozen=True)
class _Space:
    """Field polygon, ground to cover (field minus obstacles), where the body may walk and,
    with feet, where a foot may land (field grown by ``outside_m`` minus obstacles and no-go
    areas; None without feet)."""

    field: Polygon
    free: BaseGeometry
    walk: BaseGeometry
    allowed: BaseGeometry | None = None
    blocked: BaseGeometry | None = None


def _free_space(
    field: PolygonLike, obstacles: Sequence[PolygonLike], params: CoverageParams
) -> _Space:
    fpoly = as_polygon(field, "field")
    obs = [as_polygon(o, f"obstacles[{i}]") for i, o in enumerate(obstacles)]
    free = fpoly.difference(unary_union(obs)) if obs else fpoly
    if free.is_empty or free.area <= 0:
        raise ValueError("obstacles: they cover the whole field, nothing to plan")
    outer = Polygon(fpoly.exterior.coords)
    blocked = unary_union([*obs, *(Polygon(r.coords) for r in fpoly.interiors)])
    h, c = params.headland, params.clearance
    # Mitre joins keep the clearance exact along edges and let the track reach every point
    # within swath/2 of a convex obstacle corner (the mitre tip is closer to it than a round
    # join would be), with few vertices for the visibility graph.
    walk = outer.buffer(-h, join_style="mitre", mitre_limit=2.0) if h > 0 else outer
    if not blocked.is_empty:
        grown = blocked.buffer(c, join_style="mitre", mitre_limit=2.0) if c > 0 else blocked
        walk = walk.difference(grown)
    walk = shapely.simplify(walk.buffer(0), 1e-4, preserve_topology=True)
    if walk.is_empty:
        raise ValueError(
            f"field: no room for the body track with headland {h} m and obstacle clearance {c} m"
        )
    allowed = None
    if params.footprint is not None:
        allowed = outer.buffer(params.outside_m, join_style="mitre") \
            if params.outside_m > 0 else outer
        if not blocked.is_empty:
            # Obstacles and no-go areas count wherever they lie, outside the field too.
            allowed = allowed.difference(blocked)
    return _Space(fpoly, free, walk, allowed, blocked)


def _check_start(start: Point2 | None, space: _Space) -> Point2 | None:
    if start is None:
        return None
    p = (float(start[0]), float(start[1]))
    if not (math.isfinite(p[0]) and math.isfinite(p[1])):
        raise ValueError(f"start: non-finite point {p}")
    pt = Point(p)
    if space.allowed is None:
        if not space.field.covers(pt):
            raise ValueError(f"start: ({p[0]:.3f}, {p[1]:.3f}) is outside the field")
        if not space.free.buffer(1e-9).covers(pt):
            raise ValueError(f"start: ({p[0]:.3f}, {p[1]:.3f}) is inside an obstacle")
        return p
    # With feet the robot may start outside the field (on the cleared base line where the
    # operator put it: it walks in straight ahead, sweeping), but not on an obstacle or in a
    # no-go area.
    if space.blocked is not None and space.blocked.covers(pt):
        raise ValueError(f"start: ({p[0]:.3f}, {p[1]:.3f}) is inside an obstacle or no-go area")
    return p


def _lane_segments(
    problem: _Problem, swath: float, remaining_only: bool
) -> tuple[np.ndarray, list[list[tuple[float, float]]]]:
    _, miny, _, maxy = problem.full.bounds
    ys = lane_positions(miny, maxy, swath) if problem.lanes is None else problem.lanes
    ivs = lane_intervals(problem.region.region, ys)
    if problem.fp is not None:
        ys, ivs = _edge_lanes(problem.region.region, ys, ivs,
                              problem.fp.rated_half_m - problem.edge_room,
                              _front_inset(problem.fp))
    if problem.fp is not None and problem.allowed is not None:
        ivs = _trim_lane_ends(ys, ivs, problem.allowed, problem.fp)
    if not remaining_only:
        return ys, ivs
    # Re-planning: keep only the parts of each lane whose detector strip still meets
    # unswept ground.
    target = problem.target
    shapely.prepare(target)
    out: list[list[tuple[float, float]]] = []
    for y, lane in zip(ys, ivs, strict=True):
        kept: list[tuple[float, float]] = []
        for x0, x1 in lane:
            strip = shapely.box(x0 - swath / 2, y - swath / 2, x1 + swath / 2, y + swath / 2)
            left = strip.intersection(target)
            for part in shapely.get_parts(left):
                if part.is_empty or part.area <= 0:
                    continue
                bx0, _, bx1, _ = part.bounds
                a, b = max(x0, bx0), min(x1, bx1)
                if b - a > 1e-6:
                    kept.append((a, b))
                elif x1 - x0 > 1e-6:
                    # The piece lies beyond the lane end: sweep the nearest lane end.
                    a = min(max(bx0, x0), x1 - 1e-3)
                    kept.append((a, a + 1e-3))
        kept.sort()
        merged: list[tuple[float, float]] = []
        for a, b in kept:
            if merged and a <= merged[-1][1] + swath:  # join near pieces: no short hops
                merged[-1] = (merged[-1][0], max(merged[-1][1], b))
            else:
                merged.append((a, b))
        out.append(merged)
    return ys, out


def _front_inset(fp: Footprint) -> float:
    """[m] how much further than its side feet a body's front feet reach (0.05 m): lanes a
    connector reaches facing an edge keep that much more room from it."""
    lateral, front = fp.obstacle_clearance
    return max(front - lateral, 1e-6)


def _edge_lanes(region: BaseGeometry, ys: np.ndarray, ivs: list[list[tuple[float, float]]],
                reach: float, inset: float) -> tuple[np.ndarray, list[list[tuple[float, float]]]]:
    """Extra lanes (lane frame) along the walkable region's edges that run parallel to the
    lanes between two of them, where the lane beside the edge does not sweep to the wall
    beyond it (the edge farther than ``reach`` [m] from it: the rated half sweep minus the
    least room between the walkable region and a wall): e.g. the inner edge of an L-shaped
    field's notch.
    Each extra lane covers only the stretch where the lane beyond the edge is missing, so it
    forms its own cell. (Without feet the boundary passes pick such gaps up; with feet a pass
    entered across the lanes after the last cell could not spin on swept ground.)"""
    edges: list[tuple[float, float, float, bool]] = []  # y, x0, x1, region below the edge?
    for comp in shapely.get_parts(region):
        for ring in [comp.exterior, *comp.interiors]:
            pts = np.asarray(ring.coords)[:, :2]
            for a, b in zip(pts[:-1], pts[1:], strict=True):
                if abs(a[1] - b[1]) > 2e-4 or abs(a[0] - b[0]) < 1e-6:  # simplify moved it
                    continue
                y_e = 0.5 * (a[1] + b[1])
                below = bool(region.covers(Point(0.5 * (a[0] + b[0]), y_e - 1e-3)))
                edges.append((float(y_e), float(min(a[0], b[0])), float(max(a[0], b[0])), below))
    extra: dict[float, list[tuple[float, float]]] = {}
    for y, x0, x1, below in edges:
        k = int(np.searchsorted(ys, y))
        if k == 0 or k >= len(ys) or min(abs(ys[k - 1] - y), abs(ys[k] - y)) < 1e-6:
            continue  # beyond the outer lanes (they sit on the region's edge) or on a lane
        near, far = (k - 1, k) if below else (k, k - 1)
        if abs(y - ys[near]) <= reach or abs(y - ys[near]) <= inset + 1e-6:
            continue
        yl = y - inset if below else y + inset  # the connector arrives facing the edge
        # Where along the edge is the lane beyond it missing?
        todo = [(x0, x1)]
        for a, b in ivs[far]:
            todo = [piece for lo, hi in todo
                    for piece in ((lo, min(hi, a)), (max(lo, b), hi)) if piece[1] - piece[0] > 1e-6]
        if todo:
            extra.setdefault(yl, []).extend(todo)
    if not extra:
        return ys, ivs
    out_y = list(map(float, ys))
    out_iv = [list(iv) for iv in ivs]
    for yl, pieces in extra.items():
        line = lane_intervals(region, np.array([yl]))[0]
        kept = [(max(a, lo), min(b, hi)) for a, b in line for lo, hi in pieces
                if min(b, hi) - max(a, lo) > 1e-3]
        if kept:
            k = int(np.searchsorted(out_y, yl))
            out_y.insert(k, yl)
            out_iv.insert(k, sorted(kept))
    return np.asarray(out_y), out_iv


BACK_OFF_M = 0.6
"""[m] how far a transit may first walk back along the lane just swept (``_Route._backed``)."""

MIN_LANE_M = 0.1
"""[m] with feet, shorter lane pieces are not walked: the arm's lead (0.645 m) beyond the
neighbouring lanes' ends and connectors sweeps that ground anyway, and a lane that short
would cost two spins."""


def _trim_lane_ends(ys: np.ndarray, ivs: list[list[tuple[float, float]]],
                    allowed: BaseGeometry, fp: Footprint) -> list[list[tuple[float, float]]]:
    """Lane intervals (lane frame) shortened at each end until the feet of a body standing
    there facing out (its front feet reach further than the walkable region's lateral
    clearance) lie in ``allowed``, the ground a foot may land on; intervals that vanish are
    dropped."""
    feet = shapely.union_all([leg.buffer(fp.foot_radius_m, quad_segs=2)
                              for leg in fp.walk_legs])
    back = affinity.scale(feet, xfact=-1.0, origin=(0.0, 0.0))
    shapely.prepare(allowed)

    def fits(shape: BaseGeometry, x: float, y: float) -> bool:
        return bool(allowed.covers(affinity.translate(shape, x, y)))

    def trimmed(shape: BaseGeometry, x: float, y: float, inward: float) -> float:
        if fits(shape, x, y):
            return 0.0
        lo, hi = 0.0, 0.5
        if not fits(shape, x + inward * hi, y):
            return hi
        for _ in range(10):  # bisection to 0.5 mm
            mid = 0.5 * (lo + hi)
            if fits(shape, x + inward * mid, y):
                hi = mid
            else:
                lo = mid
        return hi

    out = []
    for y, lane in zip(ys, ivs, strict=True):
        kept = []
        for x0, x1 in lane:
            a = x0 + trimmed(back, x0, float(y), +1.0)
            b = x1 - trimmed(feet, x1, float(y), -1.0)
            if b - a > MIN_LANE_M:
                kept.append((a, b))
        out.append(kept)
    return out


@dataclass
class _Route:
    """The path being built, lane frame. With ``check`` (feet) every motion goes through the
    swept-before-walked check (``planning.verify``) as it is added, and a transit is the
    first of its candidate routes that passes it (``go``)."""

    region: TrackRegion
    points: list[Point2]
    kinds: list[SegmentKind]
    check: SweptBeforeWalked | None = None
    put_down: bool = False
    """No start given: the start footprint is where the route begins."""
    transit_regions: tuple[BaseGeometry, ...] = ()
    """Where transits along and across the lanes may run (feet): the walkable region shrunk
    so that the front feet clear every edge the body faces square, and, tried first, so that
    they clear it whatever its angle (the far corner of the front feet)."""

    def go(self, q: Point2, kind: SegmentKind) -> None:
        if not self.points:
            self.points.append(q)
            if self.check is not None:
                self.check.pos = (float(q[0]), float(q[1]))
                if self.put_down:
                    # No start given: the robot is put down at the first lane entry.
                    self.check.swept = shapely.union(
                        self.check.swept, start_ground(self.check.fp, q[0], q[1], 0.0))
            return
        p = self.points[-1]
        if math.hypot(q[0] - p[0], q[1] - p[1]) < 1e-9:
            return
        if kind is SegmentKind.SWEEP:
            chain = [p, q]
        elif self.check is not None:
            chain = self._best_transit(p, q)
        elif self.region.straight_ok(p, q):
            chain = [p, q]
        else:
            chain = self.region.route(p, q)
        for r in chain[1:]:
            self.points.append(r)
            self.kinds.append(kind)
            if self.check is not None:
                self.check.walk(r)

    def _candidates(self, p: Point2, q: Point2) -> list[list[Point2]]:
        """Transit routes p → q inside the walkable region, in order of preference: straight;
        along the lanes then across, or across then along (a leg at right angles to the last
        walk starts on the crossing of the two swept strips, ``planning.footprint``); the
        shortest route through the region's visibility graph."""
        out = []
        if self.region.straight_ok(p, q):
            out.append([p, q])
        if abs(p[0] - q[0]) > 1e-6 and abs(p[1] - q[1]) > 1e-6:
            for corner in ((q[0], p[1]), (p[0], q[1])):
                if self.region.straight_ok(p, corner) and self.region.straight_ok(corner, q):
                    out.append([p, corner, q])
        for region in self.transit_regions:
            m = manhattan_route(region, p, q, end_region=self.region.region)
            if m is not None and m not in out:
                out.append(m)
        try:
            out.append(self.region.route(p, q))
        except ValueError:
            if not out:
                raise
        return out

    def _backed(self, p: Point2, q: Point2) -> list[list[Point2]]:
        """Transits that first walk back along the last walk (over the ground it swept) by
        ``BACK_OFF_M``, then go on as ``_candidates``: a leg that starts with a spin needs the
        ground around it swept, which a short leg from p may not give."""
        if len(self.points) < 2:
            return []
        a = self.points[-2]
        d = math.hypot(p[0] - a[0], p[1] - a[1])
        if d < BACK_OFF_M + 1e-6:
            return []
        b = (p[0] + (a[0] - p[0]) * BACK_OFF_M / d, p[1] + (a[1] - p[1]) * BACK_OFF_M / d)
        if not self.region.straight_ok(p, b):
            return []
        try:
            return [[p, *c] for c in self._candidates(b, q)]
        except ValueError:
            return []

    def _best_transit(self, p: Point2, q: Point2) -> list[Point2]:
        assert self.check is not None
        best = self._first_safe(self._candidates(p, q))
        if best[0] > 0.0:
            backed = self._first_safe(self._backed(p, q))
            if backed[0] < best[0]:
                best = backed
        return best[1]

    def _first_safe(self, chains: list[list[Point2]]) -> tuple[float, list[Point2]]:
        """(violation area [m²], chain): the first chain with none, else the least bad."""
        assert self.check is not None
        best: tuple[float, list[Point2]] = (math.inf, [])
        for chain in chains:
            trial = self.check.fork()
            bad = 0.0
            for r in chain[1:]:
                bad += sum(v.area_m2 for v in trial.walk(r))
            if bad <= 0.0:
                return 0.0, chain
            if bad < best[0]:
                best = (bad, chain)
        return best

    def snapshot(self) -> tuple[int, SweptBeforeWalked | None]:
        """State to ``restore`` when a tentative piece of route turns out unsafe."""
        return len(self.points), None if self.check is None else self.check.fork()

    def restore(self, state: tuple[int, SweptBeforeWalked | None]) -> None:
        n, chk = state
        del self.points[n:]
        del self.kinds[max(n - 1, 0):]
        self.check = chk

    def violations_since(self, state: tuple[int, SweptBeforeWalked | None]) -> int:
        """How many violations were added since ``state``."""
        if self.check is None or state[1] is None:
            return 0
        return len(self.check.violations) - len(state[1].violations)

    def violation_area_since(self, state: tuple[int, SweptBeforeWalked | None]) -> float:
        """Ground [m²] of the violations added since ``state``."""
        if self.check is None or state[1] is None:
            return 0.0
        return sum(v.area_m2 for v in self.check.violations[len(state[1].violations):])


def _cell_entries(cell: Cell) -> list[tuple[Point2, bool, bool]]:
    """(entry point, bottom-up?, start at x0?) for the four ways into a cell."""
    out = []
    for up in (True, False):
        y, x0, x1 = cell.lanes[0] if up else cell.lanes[-1]
        out.append(((x0, y), up, True))
        out.append(((x1, y), up, False))
    return out


def _sweep_cell(route: _Route, cell: Cell, up: bool, from_x0: bool) -> None:
    lanes = cell.lanes if up else cell.lanes[::-1]
    left = from_x0
    for y, x0, x1 in lanes:
        a, b = (x0, x1) if left else (x1, x0)
        if route.check is not None:
            # With feet: if this way round a foot would land on unswept ground (a lane
            # starting beside ground no strip has reached yet), sweep the lane the other way.
            state = route.snapshot()
            route.go((a, y), SegmentKind.TRANSIT)
            route.go((b, y), SegmentKind.SWEEP)
            bad = route.violation_area_since(state)
            if bad <= 0.0:
                left = not left
                continue
            first = (route.points[state[0]:], route.kinds[max(state[0] - 1, 0):], route.check)
            route.restore(state)
            route.go((b, y), SegmentKind.TRANSIT)
            route.go((a, y), SegmentKind.SWEEP)
            if route.violation_area_since(state) < bad:
                continue  # the other way round: the next lane starts at this end again
            route.restore(state)
            route.points.extend(first[0])
            route.kinds.extend(first[1])
            route.check = first[2]
            left = not left
            continue
        route.go((a, y), SegmentKind.TRANSIT)  # connector from the previous lane end
        route.go((b, y), SegmentKind.SWEEP)
        left = not left


def _checker(problem: _Problem) -> SweptBeforeWalked | None:
    """The swept-before-walked check in the lane frame (feet only): the robot starts at the
    problem's start facing along the lanes (or at the first lane entry, facing along it)."""
    if problem.fp is None:
        return None
    blocked = [] if problem.blocked is None or problem.blocked.is_empty else [problem.blocked]
    start = (0.0, 0.0, 0.0) if problem.start is None else (*problem.start, 0.0)
    chk = SweptBeforeWalked(problem.fp, start, obstacles=blocked, allowed=problem.allowed,
                            cleared=problem.cleared)
    if problem.start is None:
        # No start given: the robot will be put down at the first lane entry (``_Route.go``).
        chk.swept = shapely.union_all(problem.cleared) if problem.cleared else Polygon()
    return chk


def _plan_in_lane_frame(problem: _Problem, params: CoverageParams, replan: bool) -> _Route:
    swath = params.swath_m
    ys, ivs = _lane_segments(problem, swath, replan)
    cells = [c for c in boustrophedon_cells(ys, ivs) if c.lanes]
    region = problem.region
    route = _Route(region, [], [], check=_checker(problem), put_down=problem.start is None)
    if problem.fp is not None:
        lateral, front = problem.fp.obstacle_clearance
        corner = problem.fp.corner_clearance
        route.transit_regions = tuple(
            g for g in (region.region.buffer(-(d - lateral), join_style="mitre")
                        for d in (corner, front)) if not g.is_empty)

    # A re-plan's start is where the robot steps onto the walkable region (``_step_onto``).
    entry = (_step_onto(problem) if replan else problem.start) if problem.start else None
    start_comp = region.component_of(entry) if entry else None
    if start_comp is None and cells:
        y, x0, _ = cells[0].lanes[0]
        start_comp = region.component_of((x0, y))
    reachable = []
    for cell in cells:
        y, x0, x1 = cell.lanes[0]
        if start_comp is not None and region.component_of(((x0 + x1) / 2, y)) != start_comp:
            if replan:
                # A stuck robot's re-plan covers what it can reach; the rest stays unswept,
                # a remnant ("not reached"). Refusing the whole plan for one cell shut
                # every way on at once (MuJoCo rough, the 8 m × 6 m L, seed 5: six ways in
                # one tick, then 62 % of the field a remnant).
                continue
            raise ValueError(
                f"unreachable cell: the cell around lane-frame ({(x0 + x1) / 2:.2f}, {y:.2f}) "
                "cannot be reached from the start without crossing an obstacle or the "
                "headland clearance"
            )
        reachable.append(cell)
    cells = reachable

    if problem.start is not None:
        s = problem.start
        route.go(s, SegmentKind.TRANSIT)
        step_on = _step_onto(problem)
        if step_on != s:
            # Start in the headland strip, in an obstacle's clearance (a stuck robot beside
            # its zones) or outside the field: step straight onto the walkable region first.
            route.points.append(step_on)
            route.kinds.append(SegmentKind.TRANSIT)
            if route.check is not None:
                route.check.walk(step_on)

    _visit_greedy(route, cells, square=problem.fp is not None)
    return route


STEP_RAYS = 32
"""Directions ``_step_onto`` tries besides the nearest points of the walkable region."""
STEP_MAX_M = 1.5
"""[m] the longest step onto the walkable region ``_step_onto`` tries along a ray."""


def _step_onto(problem: _Problem) -> Point2:
    """Where a route from the start (lane frame) enters the walkable region: the start
    itself when it lies in it, else the nearest of the points where the region's parts
    come nearest and where rays from the start enter it that a straight step reaches
    without crossing an obstacle or no-go area (a robot stuck in the clearance of a row of
    zones steps back to its own side, not through the row) and, with feet and swept ground
    known (re-planning), whose feet corridor (the feet's reach either side of the step)
    lies on ground swept already: a robot stuck at a lane end beside a zone backs along its
    own lane rather than sideways onto unswept ground the sweep gate will not let it walk
    (the L 8 m × 6 m survey, seed 1, MuJoCo). The nearest point of all when no step does."""
    assert problem.start is not None
    region, s = problem.region, Point(problem.start)
    if region.loose.covers(s):
        return problem.start
    steps = [nearest_points(g, s)[0] for g in
             sorted(shapely.get_parts(region.region), key=lambda g: g.distance(s))]
    on_swept = problem.fp is not None and bool(problem.cleared)
    if on_swept:
        for a in np.linspace(0.0, 2 * math.pi, STEP_RAYS, endpoint=False):
            ray = LineString([s, (s.x + STEP_MAX_M * math.cos(a),
                                  s.y + STEP_MAX_M * math.sin(a))])
            hit = ray.intersection(region.region)
            if not hit.is_empty:
                steps.append(nearest_points(hit, s)[0])
    blocked = problem.blocked
    clear = [q for q in steps
             if blocked is None or not LineString([s, q]).intersects(blocked)]
    if on_swept:
        swept = shapely.union_all(problem.cleared)
        for q in sorted(clear, key=s.distance):
            if step_on_swept(problem.fp, problem.start, (q.x, q.y), swept):
                return (q.x, q.y)
    q = clear[0] if clear else steps[0]
    return (q.x, q.y)


def _approach(route: _Route, entry: Point2) -> None:
    """From the start to the first lane's ``entry`` (lane frame) across the lanes first, then
    along them: two legs at right angles to the lanes, hence to a robot facing along them,
    whose start footprint then carries the feet until the arm's strip ahead takes over (a
    slanted leg would put the middle feet on unswept ground beside the start footprint)."""
    p = route.points[-1]
    corner = (p[0], entry[1])
    if (abs(p[1] - entry[1]) > 1e-6 and abs(p[0] - entry[0]) > 1e-6
            and route.region.straight_ok(p, corner) and route.region.straight_ok(corner, entry)):
        route.go(corner, SegmentKind.TRANSIT)
    route.go(entry, SegmentKind.TRANSIT)  # (along, across) if the above did not fit


def _visit_greedy(route: _Route, cells: list[Cell], square: bool = False) -> None:
    """Visit the cells, each time entering the nearest unvisited cell by its nearest corner.
    With feet (``route.check``), the ``ENTRY_TRIALS`` nearest (cell, corner) choices are
    tried in turn and the first whose transit and sweep put no foot on unswept ground wins
    (else the one that puts the least)."""
    todo = list(range(len(cells)))
    while todo:
        here = route.points[-1] if route.points else None
        options = []
        for ci in todo:
            for entry, up, x0 in _cell_entries(cells[ci]):
                d = 0.0 if here is None else math.hypot(entry[0] - here[0], entry[1] - here[1])
                options.append((d, ci, up, x0, entry))
        options.sort(key=lambda o: o[0])
        if route.check is None:
            options = options[:1]
        else:
            options = options[:ENTRY_TRIALS]
        best = None
        for _, ci, up, x0, entry in options:
            state = route.snapshot()
            _enter_and_sweep(route, cells[ci], up, x0, entry, square)
            bad = route.violation_area_since(state)
            if route.check is None or bad <= 0.0:
                best = None
                break
            if best is None or bad < best[0]:
                best = (bad, ci, up, x0, entry)
            route.restore(state)
        else:
            assert best is not None
            _, ci, up, x0, entry = best
            _enter_and_sweep(route, cells[ci], up, x0, entry, square)
        todo.remove(ci)


ENTRY_TRIALS = 6
"""With feet, how many of the nearest (cell, entry corner) choices ``_visit_greedy`` tries."""


def _enter_and_sweep(route: _Route, cell: Cell, up: bool, x0: bool, entry: Point2,
                     square: bool) -> None:
    if route.points:
        if square and len(route.points) == 1:
            _approach(route, entry)
        else:
            route.go(entry, SegmentKind.TRANSIT)
    _sweep_cell(route, cell, up, x0)


def _add_boundary_passes(route: _Route, problem: _Problem, swath: float, min_gap: float) -> None:
    if len(route.points) < 2:
        return
    pts = np.asarray(route.points)
    keep = np.any(pts[1:] != pts[:-1], axis=1)
    lines = shapely.linestrings(np.stack([pts[:-1][keep], pts[1:][keep]], axis=1))
    walk = problem.region.region
    fp = problem.fp
    # Ground a lane misses lies within half a sweep of the walkable region's boundary
    # (elsewhere the nearest lane, at most swath/2 away across the region, sweeps it): work in
    # that band. Without feet a lane sweeps a disc-ended swath; with feet the arm's rated
    # strip, which reaches ``sweep_front_m`` beyond each lane end.
    half = swath / 2 if fp is None else fp.rated_half_m
    band = walk.boundary.buffer(1.1 * half, quad_segs=2)
    shapely.prepare(band)
    near_lines = lines[shapely.intersects(band, lines)]
    if fp is None:
        clipped = shapely.intersection(near_lines, band.buffer(0.5 * swath, quad_segs=2))
        covered = shapely.union_all(shapely.buffer(clipped, swath / 2, quad_segs=4))
    else:
        seg = np.stack([pts[:-1][keep], pts[1:][keep]], axis=1)
        seg = seg[np.hypot(*(seg[:, 1] - seg[:, 0]).T) > 1e-9]
        strips = [walk_swept(fp, tuple(a), tuple(b), half) for a, b in seg]
        # The start footprint (at the first lane entry when no start is given): the
        # operator's cleared ground (the robot faces along the lanes).
        strips.append(affinity.translate(fp.stand, *route.points[0]))
        covered = shapely.union_all(strips)
    # Only ground the detector can reach from the walkable region can be picked up (a convex
    # corner of the field lies h·√2 > swath/2 from the body track: it stays out of reach).
    reach = walk.buffer(0.98 * half, quad_segs=4)
    missing = problem.target.intersection(band).intersection(reach).difference(covered)
    # Gaps thinner than min_gap (and buffer quantisation slivers) are not worth a pass.
    r = max(min_gap / 2, 2e-3)
    missing = missing.buffer(-r, quad_segs=1).buffer(r, quad_segs=1)
    parts = [g for g in shapely.get_parts(missing) if g.area >= 1e-4]
    if not parts:
        return
    missing = shapely.union_all(parts)
    shapely.prepare(missing)
    route_lines = shapely.multilinestrings(near_lines)
    shapely.prepare(route_lines)
    pieces: list[LineString] = []
    for comp in problem.region.components:
        for ring in [comp.exterior, *comp.interiors]:
            pieces.extend(_ring_pieces(np.asarray(ring.coords)[:, :2], missing, route_lines,
                                       reach=half + 0.05, step=0.05))
    pieces = [pc for pc in pieces if pc.length > 1e-6]
    if not pieces:
        return
    coords = [np.asarray(pc.coords)[:, :2] for pc in pieces]
    ends = np.array([[c[0], c[-1]] for c in coords])  # (n, 2 ends, 2)
    done = np.zeros(len(pieces), dtype=bool)
    for _ in range(len(pieces)):
        here = np.asarray(route.points[-1])
        d = np.hypot(*(ends - here).transpose(2, 0, 1))  # (n, 2)
        d[done] = np.inf
        pi, end = np.unravel_index(int(np.argmin(d)), d.shape)
        done[pi] = True
        chain = coords[pi] if end == 0 else coords[pi][::-1]
        state = route.snapshot()
        try:
            route.go((float(chain[0, 0]), float(chain[0, 1])), SegmentKind.TRANSIT)
        except ValueError:
            route.restore(state)
            continue
        for c in chain[1:]:
            route.go((float(c[0]), float(c[1])), SegmentKind.SWEEP)
        if route.violations_since(state):
            # With feet: a pass that would put a foot on unswept ground (a slanted edge's
            # spins and short legs) is not walked; the gap it would close stays.
            route.restore(state)


def _ring_pieces(
    ring: np.ndarray, missing: BaseGeometry, walked: BaseGeometry, reach: float, step: float
) -> list[LineString]:
    """Stretches of a boundary ring (M, 2) [m] worth walking: edges (densified to ``step``)
    with an end within ``reach`` of ``missing`` ground that the route does not walk already."""
    pts = [ring[:1]]
    for a, b in zip(ring[:-1], ring[1:], strict=True):
        n = max(1, int(math.ceil(math.hypot(*(b - a)) / step)))
        pts.append(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    p = np.concatenate(pts)
    close = shapely.dwithin(missing, shapely.points(p), reach)
    mid = shapely.points((p[1:] + p[:-1]) / 2)
    keep = (close[1:] | close[:-1]) & ~shapely.dwithin(walked, mid, 1e-6)
    out: list[LineString] = []
    i = 0
    while i < len(keep):
        if not keep[i]:
            i += 1
            continue
        j = i
        while j < len(keep) and keep[j]:
            j += 1
        out.append(LineString(shapely.simplify(LineString(p[i:j + 1]), 1e-9).coords))
        i = j
    return out


def _to_path(route: _Route, angle: float, swath: float) -> CoveragePath:
    pts = [_to_world(p, angle) for p in route.points]
    segs = [
        Segment(a, b, k)
        for a, b, k in zip(pts[:-1], pts[1:], route.kinds, strict=True)
        if math.hypot(b[0] - a[0], b[1] - a[1]) > 1e-7
    ]
    # Zero-length drops can leave tiny gaps from rounding: re-chain exactly.
    chained: list[Segment] = []
    for s in segs:
        if chained and s.start != chained[-1].end:
            s = Segment(chained[-1].end, s.end, s.kind)
        chained.append(s)
    return CoveragePath(tuple(chained), swath_m=swath, angle=angle)


def _problem(
    space: _Space, target: BaseGeometry, angle: float, start: Point2 | None,
    params: CoverageParams, cleared: Sequence[BaseGeometry] = (),
) -> _Problem:
    fp = params.footprint
    walk = _rotate(space.walk, angle)
    blocked = None if space.blocked is None else _rotate(space.blocked, angle)
    full = _rotate(space.free, angle)
    ys = None
    if fp is not None:
        swath = params.swath_m
        outer = _rotate(Polygon(space.field.exterior.coords), angle)
        h, c = params.headland, params.clearance
        bare = outer.buffer(-h, join_style="mitre", mitre_limit=2.0) if h > 0 else outer
        # The edge lanes swath/2 inside the ground to cover, or on the walkable region's edge
        # when the feet need more room than that (the arm sweeps beyond swath/2).
        _, miny, _, maxy = full.bounds
        _, wy0, _, wy1 = bare.bounds
        # A connector reaches an edge lane facing the edge: its front feet need the room.
        inset = _front_inset(fp)
        ys = lane_positions(miny, maxy, swath, first=max(miny + swath / 2, wy0 + inset),
                            last=min(maxy - swath / 2, wy1 - inset))
        if blocked is not None and not blocked.is_empty:
            # Obstacles and no-go areas are planned around as staircases of rectangles, one
            # per lane (``_staircase``): lane ends, connectors and transits then meet their
            # sides square, so the front feet of a body facing one keep the clearance and
            # every turn beside them sits on the crossing of two swept strips.
            walk = bare.difference(_staircase(blocked, ys).buffer(
                c, join_style="mitre", mitre_limit=2.0))
            walk = shapely.simplify(walk.buffer(0), 1e-4, preserve_topology=True)
            if walk.is_empty:
                raise ValueError(f"field: no room for the body track with headland {h} m and "
                                 f"obstacle clearance {c} m")
    return _Problem(
        target=_rotate(target, angle),
        region=TrackRegion(walk),
        full=full,
        start=None if start is None else _to_lane(start, angle),
        allowed=None if space.allowed is None else _rotate(space.allowed, angle),
        fp=fp,
        blocked=blocked,
        cleared=tuple(_rotate(g, angle) for g in cleared),
        lanes=ys,
        edge_room=min(params.headland, params.clearance),
    )


def _staircase(blocked: BaseGeometry, ys: np.ndarray) -> BaseGeometry:
    """``blocked`` (lane frame) covered by one rectangle per lane band (between the midlines
    of neighbouring lanes ``ys``), each spanning the blocked ground's extent along the lanes
    within its band: a lane meets it square, and no band holds two steps (which would split
    the field into cells of one short lane)."""
    edges = np.concatenate([[-np.inf], 0.5 * (ys[:-1] + ys[1:]), [np.inf]])
    out = []
    for part in shapely.get_parts(blocked):
        x0, y0, x1, y1 = part.bounds
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            if hi <= y0 or lo >= y1:
                continue
            band = shapely.box(x0 - 1.0, max(lo, y0 - 1.0), x1 + 1.0, min(hi, y1 + 1.0))
            cut = part.intersection(band)
            if cut.is_empty or cut.area <= 0:
                continue
            bx0, by0, bx1, by1 = cut.bounds
            out.append(shapely.box(bx0, by0, bx1, by1))
    return shapely.union_all(out) if out else blocked


def _candidate_angles(fpoly: Polygon, n: int, own_edges: bool = False) -> list[float]:
    """Swath directions [rad] worth planning in full: parallel to the ``n`` convex-hull edges
    across which the field is narrowest (fewest lanes, hence fewest turns and connectors; for a
    convex field the optimum is parallel to a hull edge — the rotating-calipers argument).

    ``own_edges`` (feet): parallel to the field's own edges at least a fifth as long as its
    longest instead: lanes then meet the edges square, which puts every turn on the crossing of
    two swept strips (an L-shaped field's hull has a slanted edge across its notch)."""
    hull = np.asarray(fpoly.convex_hull.exterior.coords)
    ring = np.asarray(fpoly.exterior.coords) if own_edges else hull
    longest = float(np.max(np.hypot(*np.diff(ring, axis=0).T)))
    out: list[tuple[float, float]] = []
    for a, b in zip(ring[:-1], ring[1:], strict=True):
        d = b - a
        if math.hypot(*d) < max(1e-9, 0.2 * longest if own_edges else 0.0):
            continue
        ang = math.atan2(d[1], d[0]) % math.pi
        normal = np.array([-math.sin(ang), math.cos(ang)])
        proj = hull @ normal
        width = float(proj.max() - proj.min())
        if all(abs(math.remainder(ang - o, math.pi)) > 1e-6 for _, o in out):
            out.append((width, ang))
    out.sort()
    return [a for _, a in out[:n]]


def plan_coverage(
    field: PolygonLike,
    params: CoverageParams = CoverageParams(),
    *,
    obstacles: Sequence[PolygonLike] = (),
    start: Point2 | None = None,
) -> CoveragePath:
    """Plan a complete-coverage path over ``field`` minus ``obstacles`` (SPEC §4, thesis 7.2).

    ``field``: polygon [m], world frame (holes = no-go areas); ``obstacles``: polygons [m] the
    body and its track must avoid; ``start``: (x, y) [m] where the robot stands (inside the
    field, outside the obstacles), or None to start at the first swath.
    Returns the ordered path (swaths = SWEEP, connectors and transits = TRANSIT).
    Raises ValueError for a self-intersecting polygon, a bad parameter (swath ≤ 0, …), a start
    outside the field or a cell the body cannot reach.
    """
    params.validate()
    space = _free_space(field, obstacles, params)
    p0 = _check_start(start, space)
    if params.angle_deg is not None:
        angles = [math.radians(params.angle_deg)]
    else:
        angles = _candidate_angles(space.field, params.angle_candidates,
                                   own_edges=params.feet)
    # Every candidate is planned (cells, swaths, connectors); the boundary passes, the costly
    # geometry, are added to the two shortest and the shorter result wins. With feet a
    # direction whose lanes the feet cannot fit (a field too narrow across them) sweeps less:
    # only the directions that sweep (nearly) the most compete on length.
    plans = []
    for a in angles:
        prob = _problem(space, space.free, a, p0, params)
        route = _plan_in_lane_frame(prob, params, replan=False)
        plans.append((_to_path(route, a, params.swath_m).length, a, prob, route))
    if params.feet:
        swept = [_swept_share(r, pr) for _, _, pr, r in plans]
        plans = [p for p, f in zip(plans, swept, strict=True) if f >= max(swept) - 0.005]
    plans.sort(key=lambda t: t[0])
    best: CoveragePath | None = None
    for _, a, prob, route in plans[:2]:
        if params.boundary_passes:
            _add_boundary_passes(route, prob, params.swath_m, params.min_gap_m)
        path = _to_path(route, a, params.swath_m)
        if best is None or path.length < best.length:
            best = path
    assert best is not None
    return best


def _swept_share(route: _Route, problem: _Problem) -> float:
    """Share (0…1) of the ground to cover that the route's arm strips sweep (feet only)."""
    if route.check is None or problem.target.area <= 0:
        return 1.0
    return float(problem.target.intersection(route.check.swept).area / problem.target.area)


def replan_coverage(
    field: PolygonLike,
    previous: CoveragePath,
    *,
    swept: BaseGeometry,
    start: Point2,
    obstacles: Sequence[PolygonLike] = (),
    new_obstacles: Sequence[PolygonLike] = (),
    blocked: Sequence[tuple[Point2, Point2]] = (),
    blocked_width_m: float = 0.05,
    params: CoverageParams = CoverageParams(),
) -> CoveragePath:
    """Re-plan after a newly found obstacle or a blocked segment (thesis 7.2: "the obstacle is
    recorded so the cells left behind are covered later").

    ``swept``: area already covered [m²] (e.g. ``swept_area(track, swath)``); ``start``: the
    robot's position now; ``new_obstacles`` polygons and ``blocked`` segments ((x0, y0),
    (x1, y1)) [m] (made no-go as a band ``blocked_width_m`` wide) join ``obstacles``.
    Returns a path from ``start`` that covers every part of the field not yet swept and still
    reachable, with the swath direction of ``previous``. Raises ValueError like plan_coverage.
    """
    params.validate()
    if not blocked_width_m > 0:
        raise ValueError(f"blocked_width_m: must be > 0 m, got {blocked_width_m}")
    extra = [as_polygon(o, f"new_obstacles[{i}]") for i, o in enumerate(new_obstacles)]
    for i, (a, b) in enumerate(blocked):
        line = LineString([a, b])
        if line.length <= 0:
            raise ValueError(f"blocked[{i}]: zero-length segment")
        extra.append(line.buffer(blocked_width_m / 2, cap_style="square"))
    space = _free_space(field, [*obstacles, *extra], params)
    p0 = _check_start(start, space)
    assert p0 is not None
    free = space.free
    target = free.difference(swept)
    if params.sliver_m > 0 and not target.is_empty:
        target = target.buffer(-params.sliver_m, quad_segs=2).buffer(params.sliver_m, quad_segs=2)
        target = target.intersection(free)
    angle = previous.angle
    if target.is_empty or target.area < 1e-6:
        return CoveragePath((), swath_m=params.swath_m, angle=angle)
    prob = _problem(space, target, angle, p0, params, cleared=[swept])
    route = _plan_in_lane_frame(prob, params, replan=True)
    if params.boundary_passes:
        _add_boundary_passes(route, prob, params.swath_m, params.min_gap_m)
    return _to_path(route, angle, params.swath_m)
