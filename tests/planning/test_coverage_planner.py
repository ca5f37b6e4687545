"""Coverage planner in the thesis's mode (``feet=False``: the body track is a point; SPEC §4,
thesis 7.2): swaths, cells, coverage, bad input, re-planning. The planning for SILO6's feet and
arm (the default) is tested in test_feet_planning.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from shapely import affinity
from shapely.geometry import LineString, Polygon, box

from robot_server.planning import (
    CoverageParams,
    CoveragePath,
    Segment,
    SegmentKind,
    coverage_fraction,
    plan_coverage,
    replan_coverage,
    swept_area,
)
from robot_server.planning.footprint import Footprint

SWATH = 0.75  # EXP-4 swath [m] (thesis 7.5.2: connectors of 0.750 m)


def THESIS(**kw: object) -> CoverageParams:  # noqa: N802 - reads like the params it builds
    """The thesis's planner (no feet model) at the EXP-4 swath."""
    return CoverageParams(SWATH, feet=False, **kw)


def test_rectangle_boustrophedon_hand_worked() -> None:
    # 4 m × 3 m field, swath 0.75 m, swaths along x, default headland 0 (the body centre may
    # walk on the marked edge): lanes at y = 0.375, 1.125, 1.875, 2.625 (4 = 3 / 0.75), each
    # x ∈ [0, 4]; 3 connectors of 0.75 m on alternate sides. Length = 4 × 4 + 3 × 0.75 = 18.25 m.
    field = [(0, 0), (4, 0), (4, 3), (0, 3)]
    path = plan_coverage(field, CoverageParams(SWATH, feet=False, angle_deg=0.0))
    sweeps = [s for s in path if s.kind is SegmentKind.SWEEP]
    transits = [s for s in path if s.kind is SegmentKind.TRANSIT]
    assert len(sweeps) == 4 and len(transits) == 3
    assert path.length == pytest.approx(18.25, abs=1e-9)
    assert sorted(round(s.start[1], 6) for s in sweeps) == [0.375, 1.125, 1.875, 2.625]
    assert all(s.length == pytest.approx(4.0) for s in sweeps)
    dirs = [math.copysign(1.0, s.end[0] - s.start[0]) for s in sweeps]
    assert all(a == -b for a, b in zip(dirs[:-1], dirs[1:], strict=True))  # alternating
    assert all(t.length == pytest.approx(SWATH) for t in transits)
    # At 0.05 m/s (SILO6 nominal): 18.25 / 0.05 = 365 s; with 6 spins of 90° at 0.08 rad/s
    # add 6 × (π/2) / 0.08 = 117.8 s.
    assert path.time_estimate(0.05) == pytest.approx(365.0)
    assert path.time_estimate(0.05, spin_rate=0.08) == pytest.approx(365.0 + 6 * math.pi / 2 / 0.08)
    # Lane ends on the edge: their round footprints reach every edge point (e.g. (0, 0.75) is
    # 0.375 m from the lane end (0, 0.375)), so the whole field is swept.
    rect = box(0, 0, 4, 3)
    assert coverage_fraction(rect, swept_area(path, SWATH)) == pytest.approx(1.0)


def test_headland_gaps_are_closed_by_boundary_passes() -> None:
    # Same field with a 0.375 m headland: lanes x ∈ [0.375, 3.625] (3.25 m), plain length
    # 4 × 3.25 + 3 × 0.75 = 15.25 m. Where no connector joins two lane ends the round sensor
    # footprints leave a gap at the edge: 0.375 × 0.75 − 2 quarter discs of r 0.375 = 0.0603 m²
    # per gap, 3 gaps, plus 4 unreachable corners of 0.375² (1 − π/4) = 0.0302 m²: 0.302 m² of
    # 12 m² → 97.5 %.
    field = [(0, 0), (4, 0), (4, 3), (0, 3)]
    rect = box(0, 0, 4, 3)
    p = CoverageParams(SWATH, feet=False, angle_deg=0.0, headland_m=0.375, boundary_passes=False)
    plain = plan_coverage(field, p)
    assert plain.length == pytest.approx(15.25, abs=1e-9)
    f_plain = coverage_fraction(rect, swept_area(plain, SWATH))
    assert f_plain == pytest.approx(1 - 0.302 / 12, abs=0.003)
    # The boundary passes walk the side edges (x = 0.375 or 3.625) and close the gaps; only the
    # four corners stay out of reach: 1 − 0.121 / 12 = 99.0 %.
    full = plan_coverage(field, CoverageParams(SWATH, feet=False, angle_deg=0.0, headland_m=0.375))
    extra = full.segments[len(plain.segments):]
    assert full.segments[: len(plain.segments)] == plain.segments
    assert all(
        s.kind is SegmentKind.TRANSIT
        or min(abs(s.start[0] - 0.375), abs(s.start[0] - 3.625)) < 1e-6
        for s in extra
    )
    f_full = coverage_fraction(rect, swept_area(full, SWATH))
    assert f_full == pytest.approx(1 - 4 * 0.375**2 * (1 - math.pi / 4) / 12, abs=0.003)


def test_angle_minimises_path_length() -> None:
    # A 20 m × 3 m strip rotated by 30°: swaths along its long side need 4 lanes and 3 short
    # connectors; across it ~27 lanes and 26 connectors. The optimiser must pick 30°.
    strip = affinity.rotate(box(0, 0, 20, 3), 30, origin=(0, 0))
    path = plan_coverage(strip, CoverageParams(SWATH, feet=False))
    assert math.degrees(path.angle) % 180 == pytest.approx(30.0, abs=1e-6)
    across = plan_coverage(strip, CoverageParams(SWATH, feet=False, angle_deg=120.0))
    assert path.length < across.length


def test_operator_angle_is_kept() -> None:
    path = plan_coverage(box(0, 0, 6, 6), CoverageParams(SWATH, feet=False, angle_deg=45.0))
    headings = {round(math.degrees(s.heading) % 180, 6)
                for s in path if s.kind is SegmentKind.SWEEP}
    assert 45.0 in headings


def _random_field(rng: np.random.Generator) -> tuple[Polygon, list[Polygon]]:
    """A non-convex star-shaped field with 0–2 no-go holes and 1–3 obstacles (seeded)."""
    while True:  # redraw until the star is non-convex (it is, most of the time)
        n = int(rng.integers(6, 11))
        radius = rng.uniform(5.0, 9.0)
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        r = radius * rng.uniform(0.6, 1.0, n)
        outer = Polygon(np.c_[r * np.cos(ang), r * np.sin(ang)])
        if outer.is_valid and outer.convex_hull.area > outer.area * 1.02:
            break
    holes: list = []
    obstacles: list[Polygon] = []
    core = outer.buffer(-2.0)
    for kind, count in (("hole", int(rng.integers(0, 3))), ("obstacle", int(rng.integers(1, 4)))):
        for _ in range(count):
            for _try in range(20):
                c = rng.uniform(-radius, radius, 2)
                w, h = rng.uniform(0.4, 1.5, 2)
                shape = affinity.rotate(
                    box(c[0] - w / 2, c[1] - h / 2, c[0] + w / 2, c[1] + h / 2), rng.uniform(0, 180)
                )
                if core.contains(shape) and all(shape.distance(o) > 1.8 for o in holes + obstacles):
                    (holes if kind == "hole" else obstacles).append(shape)
                    break
    field = Polygon(outer.exterior.coords, [h.exterior.coords for h in holes])
    return field, obstacles


def test_fifty_random_fields_are_covered() -> None:
    rng = np.random.default_rng(20070507)  # seeded: the thesis year and the day of EXP-4
    fractions = []
    for _ in range(50):
        field, obstacles = _random_field(rng)
        assert not field.convex_hull.equals(field)  # non-convex by construction
        path = plan_coverage(field, CoverageParams(SWATH, feet=False), obstacles=obstacles)
        free = field.difference(shapely.union_all(obstacles))
        f = coverage_fraction(free, swept_area(path, SWATH), cell_m=0.05)
        fractions.append(f)
        # The body track stays in the field and keeps swath/2 from obstacles and no-go holes.
        track = LineString(path.points)
        walls = shapely.union_all([*[o.boundary for o in obstacles],
                                   *[LineString(r.coords) for r in field.interiors]])
        if not walls.is_empty:
            assert track.distance(walls) >= SWATH / 2 - 1e-6
        assert field.buffer(1e-9).contains(track)
        for o in obstacles:
            assert not track.intersects(o)
    assert min(fractions) >= 0.995, f"worst coverage {min(fractions):.4f}"


def test_boundary_passes_close_gaps_at_slanted_obstacle_sides() -> None:
    # A 2 m square obstacle turned 45° in a 10 m × 8 m field: the lanes stop swath/2 before
    # its slanted sides, leaving triangles the round footprints miss (plain: 99.1 %); the
    # boundary passes walk those sides and cover them (checks they are not a no-op).
    field = box(0, 0, 10, 8)
    obstacle = affinity.rotate(box(4, 3, 6, 5), 45)
    free = field.difference(obstacle)
    plain = plan_coverage(field, THESIS(angle_deg=0.0, boundary_passes=False),
                          obstacles=[obstacle])
    full = plan_coverage(field, THESIS(angle_deg=0.0), obstacles=[obstacle])
    f_plain = coverage_fraction(free, swept_area(plain, SWATH))
    f_full = coverage_fraction(free, swept_area(full, SWATH))
    assert f_plain < 0.995 <= f_full


def test_obstacle_splits_field_into_cells_all_visited() -> None:
    # An obstacle in the middle of a 10 m × 6 m field: the lanes crossing it are split in two
    # intervals, so the boustrophedon has cells below, left, right and above it.
    field = box(0, 0, 10, 6)
    obstacle = box(4, 2, 6, 4)
    path = plan_coverage(field, THESIS(angle_deg=0.0), obstacles=[obstacle])
    lane_y = {round(s.start[1], 6) for s in path if s.kind is SegmentKind.SWEEP
              and abs(s.end[1] - s.start[1]) < 1e-9}
    # Lanes y = 1.875 … 3.375 cross the obstacle grown by the 0.375 m clearance
    # (y ∈ [1.625, 4.375], x ∈ [3.625, 6.375]) and split into a left and a right cell.
    left = [s for s in path if s.kind is SegmentKind.SWEEP and max(s.start[0], s.end[0]) <= 3.625]
    right = [s for s in path if s.kind is SegmentKind.SWEEP and min(s.start[0], s.end[0]) >= 6.375]
    assert {round(s.start[1], 6) for s in left} >= {1.875, 2.625, 3.375}
    assert {round(s.start[1], 6) for s in right} >= {1.875, 2.625, 3.375}
    # The 8 = 6 / 0.75 grid lanes, plus boundary passes along the grown obstacle's bottom and
    # top (y = 1.625, 4.375): between lane 1.125 (sweeps up to y = 1.5) and the obstacle
    # (y = 2) nothing else reaches x ∈ (3.625, 6.375).
    assert lane_y == {0.375 + 0.75 * k for k in range(8)} | {1.625, 4.375}
    f = coverage_fraction(field.difference(obstacle), swept_area(path, SWATH))
    assert f >= 0.995
    assert not LineString(path.points).intersects(obstacle)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"field": [(0, 0), (4, 4), (4, 0), (0, 4)]}, "self-intersecting"),
        ({"params": CoverageParams(swath_m=0.0, feet=False)}, "swath_m"),
        ({"params": CoverageParams(swath_m=-0.75, feet=False)}, "swath_m"),
        ({"params": CoverageParams(swath_m=0.75, headland_m=0.5, feet=False)}, "headland_m"),
        ({"start": (5.0, 1.0)}, "outside the field"),
        ({"start": (2.0, 2.0), "obstacles": [box(1.5, 1.5, 2.5, 2.5)]}, "inside an obstacle"),
        # A wall across the field (0.2 m gap to the edges < 2 × headland): the far half is a
        # cell the body cannot reach.
        ({"obstacles": [box(1.9, 0.1, 2.1, 2.9)], "start": (0.5, 0.5)}, "unreachable cell"),
        ({"obstacles": [[(1, 1), (2, 2), (2, 1), (1, 2)]]}, r"obstacles\[0\]: self-intersecting"),
    ],
)
def test_bad_input_names_the_problem(kwargs: dict, message: str) -> None:
    args = {"field": [(0, 0), (4, 0), (4, 3), (0, 3)], "params": CoverageParams(SWATH, feet=False)}
    args.update(kwargs)
    field = args.pop("field")
    params = args.pop("params")
    with pytest.raises(ValueError, match=message):
        plan_coverage(field, params, **args)


def test_replan_covers_every_cell_not_yet_swept() -> None:
    field = box(0, 0, 12, 8)
    params = CoverageParams(SWATH, feet=False, angle_deg=0.0)
    path = plan_coverage(field, params, start=(0.4, 0.4))
    # The robot swept the first 40 % of its path, then found an obstacle ahead and a blocked
    # stretch (excessive irregularity) further on.
    k = int(0.4 * len(path))
    done = CoveragePath(path.segments[:k])
    swept = swept_area(done, SWATH)
    here = done.segments[-1].end
    new_obstacle = box(6.0, 5.0, 7.0, 6.0)
    blocked = [((2.0, 7.0), (3.0, 7.0))]
    again = replan_coverage(
        field, path, swept=swept, start=here, new_obstacles=[new_obstacle], blocked=blocked,
        params=params,
    )
    assert again.segments[0].start == pytest.approx(here)
    blocked_poly = LineString(blocked[0]).buffer(0.025, cap_style="square")
    free = field.difference(new_obstacle).difference(blocked_poly)
    total = swept.union(swept_area(again, SWATH))
    assert coverage_fraction(free, total) >= 0.995
    # It does not sweep everything again: the remaining plan is shorter than the rest of the
    # original path plus a detour allowance of 25 %.
    rest = sum(s.length for s in path.segments[k:])
    assert again.length < 1.25 * rest
    # … and most of what it sweeps is new ground (less than 20 % overlap with the swept part).
    new = swept_area(again, SWATH, sweeping_only=True)
    assert new.intersection(swept).area < 0.2 * new.area
    track = LineString(again.points)
    assert track.distance(new_obstacle) >= SWATH / 2 - 1e-6



def test_a_replan_from_a_zones_clearance_steps_back_along_the_swept_lane() -> None:
    # Stuck at a lane's end beside a zone (the L 8 m × 6 m survey, seed 1, MuJoCo): the
    # nearest walkable point lay sideways, over the unswept band between this lane and the
    # swept ground below, and the sweep gate would not let the feet go there. The step onto
    # the walkable region goes back along the lane the robot swept instead.
    field = [(0, 0), (6, 0), (6, 5), (0, 5)]
    swept = shapely.union_all([box(0, 0, 6, 2.3), box(0, 3.0, 4.57, 4.3)])
    zone = shapely.Point(3.65, 4.2).buffer(0.235, quad_segs=8)
    prev = CoveragePath((Segment((0.5, 3.65), (3.6, 3.65)),), swath_m=0.75, angle=0.0)
    path = replan_coverage(field, prev, swept=swept, start=(3.6, 3.65),
                           new_obstacles=[list(zone.exterior.coords)[:-1]],
                           params=CoverageParams(swath_m=0.75))
    first = path.segments[0]
    assert first.start == (3.6, 3.65)
    assert first.end[0] < 3.6 - 0.3 and first.end[1] == pytest.approx(3.65, abs=0.02)
    reach = Footprint.silo6().obstacle_clearance[0]
    corridor = LineString([first.start, first.end]).buffer(reach)
    assert corridor.difference(swept).area < corridor.area * 0.05

def test_replan_when_all_swept_is_empty() -> None:
    field = box(0, 0, 4, 3)
    path = plan_coverage(field, CoverageParams(SWATH, feet=False, angle_deg=0.0))
    again = replan_coverage(field, path, swept=swept_area(path, SWATH), start=(2.0, 1.5),
                            params=CoverageParams(SWATH, feet=False, angle_deg=0.0))
    assert len(again) == 0


def test_swept_area_and_grid_fraction() -> None:
    # A 1 m track swept 0.5 m wide: area = 1 × 0.5 + π 0.25² = 0.6963 m².
    area = swept_area([(0.0, 0.0), (1.0, 0.0)], 0.5)
    assert area.area == pytest.approx(0.5 + math.pi * 0.25**2, rel=2e-3)
    assert coverage_fraction(box(0, -0.25, 1, 0.25), area) == pytest.approx(1.0)
    # Twice as wide a strip: half of its 0.05 m cells are swept (± one row of cells).
    assert coverage_fraction(box(0, -0.5, 1, 0.5), area) == pytest.approx(0.5, abs=0.05)
    with pytest.raises(ValueError, match="sensor_width_m"):
        swept_area([(0.0, 0.0), (1.0, 0.0)], 0.0)


def test_replan_covers_what_it_can_reach_when_a_new_obstacle_cuts_a_cell_off() -> None:
    # A wall found across the whole field (gaps of 0.1 m < the 0.375 m clearance) leaves the
    # unswept far side unreachable: a stuck robot's re-plan covers the near side and leaves
    # the far side unswept (the mission reports it as a remnant, "not reached"); refusing
    # the whole plan shut every way on at once (MuJoCo rough, the 8 m × 6 m L, seed 5).
    field = box(0, 0, 8, 4)
    params = CoverageParams(SWATH, feet=False, angle_deg=0.0)
    path = plan_coverage(field, params, start=(0.4, 0.4))
    done = CoveragePath(path.segments[:1])  # the first swath only
    wall = box(0.1, 1.9, 7.9, 2.1)
    new = replan_coverage(field, path, swept=swept_area(done, SWATH),
                          start=done.segments[0].end, new_obstacles=[wall], params=params)
    legs = shapely.MultiLineString([[q.start, q.end] for q in new.segments])
    assert len(new.segments) and legs.bounds[3] < 1.9  # never past the wall
    near = box(0.375, 0.375, 7.625, 1.9 - 0.375)  # the near side inside the clearances
    assert swept_area(done, SWATH).union(swept_area(new, SWATH)).buffer(1e-6).covers(near)
    # A first plan (no re-plan) still refuses a field it cannot cover.
    with pytest.raises(ValueError, match="unreachable cell"):
        plan_coverage(field, params, start=(0.4, 0.4), obstacles=[wall])


def _walked_lanes(x1: float, ys: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A walked boustrophedon track (N, 2): lanes from x = 0.4 to ``x1`` at heights ``ys``,
    steps of 4.5 mm, 2 mm of jitter."""
    xs = np.arange(0.4, x1, 0.0045)
    pts = np.vstack([np.c_[xs[::-1] if k % 2 else xs, np.full_like(xs, y)]
                     for k, y in enumerate(ys)])
    return pts + rng.normal(0.0, 0.002, pts.shape)


def test_a_body_track_of_millimetre_steps_is_buffered_as_its_line() -> None:
    """``swept_area`` of a walked track (steps of ~5 mm with 2 mm of jitter, as the runner
    records a survey) simplifies the line before buffering it: the area is the raw line's
    within 0.1 %, and a whole 10 m × 10 m survey's track (26,000 points; raw: 23 s, 2.8 GB)
    is buffered at all."""
    rng = np.random.default_rng(3)
    track = _walked_lanes(3.6, np.arange(0.4, 3.0, SWATH), rng)
    raw = LineString(track).buffer(SWATH / 2, quad_segs=8)
    assert swept_area(track, SWATH).area == pytest.approx(raw.area, rel=1e-3)
    ys = np.arange(0.4, 10.0, 0.7)  # 5 cm of overlap, as planned lanes have
    band = swept_area(_walked_lanes(9.6, ys, rng), SWATH)
    # Lanes overlapping: the band is their box grown by half a swath, less the rounded outer
    # corners of the turns (< 1 %).
    assert band.contains(box(0.4, 0.4, 9.59, ys[-1]))
    h = SWATH / 2
    assert band.area == pytest.approx(box(0.4 - h, 0.4 - h, 9.6 + h, ys[-1] + h).area, rel=0.015)
