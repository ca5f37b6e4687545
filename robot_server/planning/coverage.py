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

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import LineString, Point, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.ops import nearest_points, unary_union

from robot_server.planning.decomposition import (
    Cell,
    boustrophedon_cells,
    lane_intervals,
    lane_positions,
)
from robot_server.planning.path import CoveragePath, Segment, SegmentKind
from robot_server.planning.routing import TrackRegion

PolygonLike = Polygon | Sequence[tuple[float, float]]
Point2 = tuple[float, float]


@dataclass(frozen=True)
class CoverageParams:
    """Coverage planner parameters.

    - ``swath_m`` [m] (> 0): swath spacing = width the detector sweeps (thesis 7.2); EXP-4
      used 0.75 m.
    - ``headland_m`` [m] in [0, swath/2]: clearance between the body track and the field's
      outer edge. 0 (default): the body centre may walk on the edge (the ground outside a
      minefield's marked boundary is the cleared base line), which lets it reach acute corners.
    - ``clearance_m`` [m] in [0, swath/2], or None for swath/2: clearance between the body
      track and obstacles / no-go holes.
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
    """

    swath_m: float = 0.75
    headland_m: float = 0.0
    clearance_m: float | None = None
    angle_deg: float | None = None
    angle_candidates: int = 3
    boundary_passes: bool = True
    min_gap_m: float = 0.02
    sliver_m: float = 0.025

    @property
    def clearance(self) -> float:
        """The obstacle clearance actually used [m]."""
        return self.swath_m / 2.0 if self.clearance_m is None else self.clearance_m

    def validate(self) -> None:
        """Raise ValueError naming the first bad parameter."""
        if not (math.isfinite(self.swath_m) and self.swath_m > 0):
            raise ValueError(f"swath_m: must be > 0 m, got {self.swath_m}")
        for name in ("headland_m", "clearance_m"):
            v = getattr(self, name)
            if v is not None and not (0 <= v <= self.swath_m / 2 + 1e-12):
                raise ValueError(
                    f"{name}: must be in [0, swath_m/2 = {self.swath_m / 2}] m so the detector "
                    f"reaches the edge, got {v}"
                )
        if self.angle_deg is not None and not math.isfinite(self.angle_deg):
            raise ValueError(f"angle_deg: must be finite, got {self.angle_deg}")
        if self.angle_candidates < 1:
            raise ValueError(f"angle_candidates: must be >= 1, got {self.angle_candidates}")
        if not self.min_gap_m >= 0:
            raise ValueError(f"min_gap_m: must be >= 0 m, got {self.min_gap_m}")
        if not self.sliver_m >= 0:
            raise ValueError(f"sliver_m: must be >= 0 m, got {self.sliver_m}")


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
    """Field polygon, ground to cover (field minus obstacles) and where the body may walk."""

    field: Polygon
    free: BaseGeometry
    walk: BaseGeometry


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
    h, c = params.headland_m, params.clearance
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
    return _Space(fpoly, free, walk)


def _check_start(start: Point2 | None, fpoly: Polygon, free: BaseGeometry) -> Point2 | None:
    if start is None:
        return None
    p = (float(start[0]), float(start[1]))
    if not (math.isfinite(p[0]) and math.isfinite(p[1])):
        raise ValueError(f"start: non-finite point {p}")
    if not fpoly.covers(Point(p)):
        raise ValueError(f"start: ({p[0]:.3f}, {p[1]:.3f}) is outside the field")
    if not free.buffer(1e-9).covers(Point(p)):
        raise ValueError(f"start: ({p[0]:.3f}, {p[1]:.3f}) is inside an obstacle")
    return p


def _lane_segments(
    problem: _Problem, swath: float, remaining_only: bool
) -> tuple[np.ndarray, list[list[tuple[float, float]]]]:
    _, miny, _, maxy = problem.full.bounds
    ys = lane_positions(miny, maxy, swath)
    ivs = lane_intervals(problem.region.region, ys)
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


@dataclass
class _Route:
    """The path being built, lane frame."""

    region: TrackRegion
    points: list[Point2]
    kinds: list[SegmentKind]

    def go(self, q: Point2, kind: SegmentKind) -> None:
        if not self.points:
            self.points.append(q)
            return
        p = self.points[-1]
        if math.hypot(q[0] - p[0], q[1] - p[1]) < 1e-9:
            return
        if kind is SegmentKind.SWEEP or self.region.straight_ok(p, q):
            chain = [p, q]
        else:
            chain = self.region.route(p, q)
        for r in chain[1:]:
            self.points.append(r)
            self.kinds.append(kind)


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
        route.go((a, y), SegmentKind.TRANSIT)  # connector from the previous lane end
        route.go((b, y), SegmentKind.SWEEP)
        left = not left


def _plan_in_lane_frame(problem: _Problem, params: CoverageParams, replan: bool) -> _Route:
    swath = params.swath_m
    ys, ivs = _lane_segments(problem, swath, replan)
    cells = [c for c in boustrophedon_cells(ys, ivs) if c.lanes]
    region = problem.region
    route = _Route(region, [], [])

    start_comp = region.component_of(problem.start) if problem.start else None
    if start_comp is None and cells:
        y, x0, _ = cells[0].lanes[0]
        start_comp = region.component_of((x0, y))
    for cell in cells:
        y, x0, x1 = cell.lanes[0]
        if start_comp is not None and region.component_of(((x0 + x1) / 2, y)) != start_comp:
            raise ValueError(
                f"unreachable cell: the cell around lane-frame ({(x0 + x1) / 2:.2f}, {y:.2f}) "
                "cannot be reached from the start without crossing an obstacle or the "
                "headland clearance"
            )

    if problem.start is not None:
        s = problem.start
        route.points.append(s)
        if not region.loose.covers(Point(s)):
            # Start in the headland strip: step straight onto the walkable region first.
            q = nearest_points(region.region, Point(s))[0]
            route.points.append((q.x, q.y))
            route.kinds.append(SegmentKind.TRANSIT)

    _visit_greedy(route, cells)
    return route


def _visit_greedy(route: _Route, cells: list[Cell]) -> None:
    todo = list(range(len(cells)))
    while todo:
        here = route.points[-1] if route.points else None
        best = None
        for ci in todo:
            for entry, up, x0 in _cell_entries(cells[ci]):
                d = 0.0 if here is None else math.hypot(entry[0] - here[0], entry[1] - here[1])
                if best is None or d < best[0] - 1e-12:
                    best = (d, ci, up, x0)
        assert best is not None
        _, ci, up, x0 = best
        if route.points:
            entry = _cell_entries(cells[ci])[(0 if up else 2) + (0 if x0 else 1)][0]
            route.go(entry, SegmentKind.TRANSIT)
        _sweep_cell(route, cells[ci], up, x0)
        todo.remove(ci)


def _add_boundary_passes(route: _Route, problem: _Problem, swath: float, min_gap: float) -> None:
    if len(route.points) < 2:
        return
    pts = np.asarray(route.points)
    keep = np.any(pts[1:] != pts[:-1], axis=1)
    lines = shapely.linestrings(np.stack([pts[:-1][keep], pts[1:][keep]], axis=1))
    walk = problem.region.region
    # Ground a lane misses lies within swath/2 of the walkable region's boundary (elsewhere the
    # nearest lane, at most swath/2 away across the region, sweeps it): work in that band.
    band = walk.boundary.buffer(0.55 * swath, quad_segs=2)
    shapely.prepare(band)
    near_lines = lines[shapely.intersects(band, lines)]
    clipped = shapely.intersection(near_lines, band.buffer(0.5 * swath, quad_segs=2))
    covered = shapely.union_all(shapely.buffer(clipped, swath / 2, quad_segs=4))
    # Only ground the detector can reach from the walkable region can be picked up (a convex
    # corner of the field lies h·√2 > swath/2 from the body track: it stays out of reach).
    reach = walk.buffer(0.98 * swath / 2, quad_segs=4)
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
                                       reach=0.5 * swath + 0.05, step=0.05))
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
        route.go((float(chain[0, 0]), float(chain[0, 1])), SegmentKind.TRANSIT)
        for c in chain[1:]:
            route.go((float(c[0]), float(c[1])), SegmentKind.SWEEP)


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
    space: _Space, target: BaseGeometry, angle: float, start: Point2 | None
) -> _Problem:
    return _Problem(
        target=_rotate(target, angle),
        region=TrackRegion(_rotate(space.walk, angle)),
        full=_rotate(space.free, angle),
        start=None if start is None else _to_lane(start, angle),
    )


def _candidate_angles(fpoly: Polygon, n: int) -> list[float]:
    """Swath directions [rad] worth planning in full: parallel to the ``n`` convex-hull edges
    across which the field is narrowest (fewest lanes, hence fewest turns and connectors; for a
    convex field the optimum is parallel to a hull edge — the rotating-calipers argument)."""
    hull = np.asarray(fpoly.convex_hull.exterior.coords)
    out: list[tuple[float, float]] = []
    for a, b in zip(hull[:-1], hull[1:], strict=True):
        d = b - a
        if math.hypot(*d) < 1e-9:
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
    p0 = _check_start(start, space.field, space.free)
    if params.angle_deg is not None:
        angles = [math.radians(params.angle_deg)]
    else:
        angles = _candidate_angles(space.field, params.angle_candidates)
    # Every candidate is planned (cells, swaths, connectors); the boundary passes, the costly
    # geometry, are added to the two shortest and the shorter result wins.
    plans = []
    for a in angles:
        prob = _problem(space, space.free, a, p0)
        route = _plan_in_lane_frame(prob, params, replan=False)
        plans.append((_to_path(route, a, params.swath_m).length, a, prob, route))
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
    p0 = _check_start(start, space.field, space.free)
    assert p0 is not None
    free = space.free
    target = free.difference(swept)
    if params.sliver_m > 0 and not target.is_empty:
        target = target.buffer(-params.sliver_m, quad_segs=2).buffer(params.sliver_m, quad_segs=2)
        target = target.intersection(free)
    angle = previous.angle
    if target.is_empty or target.area < 1e-6:
        return CoveragePath((), swath_m=params.swath_m, angle=angle)
    prob = _problem(space, target, angle, p0)
    route = _plan_in_lane_frame(prob, params, replan=True)
    if params.boundary_passes:
        _add_boundary_passes(route, prob, params.swath_m, params.min_gap_m)
    return _to_path(route, angle, params.swath_m)
