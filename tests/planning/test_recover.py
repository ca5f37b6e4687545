"""A stuck coverage mission never loops on one plan (issue 13): asked again and again from
the same place, ``TrackedMission.recover`` changes something each time — detours, re-plans
around the zones, then a growing piece of ground given up as a remnant — and finally says it
has nothing left: the mission ends with the rest of its field as remnants (or, with
``out_of_ways`` "wait", the robot waits for its operator) instead of re-planning forever."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely

from protocol import messages as m
from robot_server.missions import TrackedMission, load_mission
from robot_server.model import SILO6
from robot_server.planning.path import CoveragePath, Segment, SegmentKind
from robot_server.tracking import TrackingParams

FIELD = [(0.0, 0.0), (6.0, 0.0), (6.0, 5.0), (0.0, 5.0)]
ROBOT = SILO6()


def mission() -> TrackedMission:
    req = m.MissionLoadRequest(mission=m.CoverageMission(field=FIELD, swath_m=0.75),
                               speed_mps=0.05, mission_id="c1")
    out = load_mission(req, (0.5, 0.5))
    assert isinstance(out, TrackedMission)
    return out


def on_first_lane() -> tuple[TrackedMission, int, Segment]:
    """A fresh mission whose tracker is on its first sweep lane: (mission, index, lane)."""
    mis = mission()
    lane = next(i for i, s in enumerate(mis.path.segments) if s.kind.value == "sweep")
    mis.tracker.segment = mis.segment = lane
    return mis, lane, mis.path.segments[lane]


def walk_lane(mis: TrackedMission, lane: Segment, dist: float) -> tuple[float, float]:
    """Step ``mis`` along ``lane`` from its start every 5 cm for ``dist`` [m] (its trail laid
    as the body walked); where it stands then (x, y) [m]."""
    h = np.array([np.cos(lane.heading), np.sin(lane.heading)])
    for u in np.arange(0.0, dist + 0.01, 0.05):
        p = np.asarray(lane.start) + u * h
        mis.step(float(p[0]), float(p[1]), lane.heading, 0.1)
    x, y = np.asarray(lane.start) + dist * h
    return float(x), float(y)


def lane_swept(lane: Segment, x: float, y: float):
    """A swept-ground map: the arm's strip (0.64 m either side) of ``lane`` walked from its
    start to (x, y) [m], reaching 0.9 m ahead of the body."""
    h = np.array([np.cos(lane.heading), np.sin(lane.heading)])
    strip = shapely.LineString([lane.start, np.array([x, y]) + 0.9 * h]).buffer(
        0.64, cap_style="flat")
    return lambda xy: shapely.contains_xy(strip, np.asarray(xy)[..., 0],
                                          np.asarray(xy)[..., 1])


def swept_below(y0: float):
    """A swept-ground map: everything south of ``y0`` [m] swept."""
    return lambda xy: np.asarray(xy)[..., 1] < y0


def test_recoveries_from_one_place_escalate_and_end() -> None:
    mis, lane, s = on_first_lane()
    x, y = s.start[0] + 0.5 * (s.end[0] - s.start[0]), s.start[1] + 0.5 * (s.end[1] - s.start[1])
    zones = [m.ForbiddenZone(x=x + 0.5, y=y + 0.3, radius=0.09, safety_radius=0.125,
                             source="alarm", id="z1", alarm_id="r-1")]
    texts, paths = [], []
    for _ in range(TrackingParams().own_recoveries + 1):
        text = mis.recover(x, y, zones, ROBOT, swept_below(y))
        texts.append(text)
        paths.append(None if text is None or mis.done else mis.path)
        if text is None or mis.done:
            break
    assert texts[-1] is None or mis.done, texts
    # Re-plans first go around the zones, then give up ground ahead, wider each time.
    gave_up = [t for t in texts if t and "gave up the ground within" in t]
    assert any(t and t.startswith("re-planned") and "gave up" not in t for t in texts), texts
    assert gave_up, texts
    radii = [float(t.split("within ")[1].split(" m")[0]) for t in gave_up]
    assert radii == sorted(radii) and radii[0] >= TrackedMission.BLOCKED_RADIUS_M
    # No two consecutive recoveries hand the tracker the same plan.
    plans = [tuple((seg.start, seg.end) for seg in p.segments) for p in paths if p is not None]
    assert all(a != b for a, b in zip(plans, plans[1:], strict=False)), texts
    # The ground given up is left unswept: a remnant of the mission.
    rem = mis.remnants(zones, swept_below(y))
    assert rem and sum(r.area_m2 for r in rem) > 0


@pytest.mark.parametrize("out_of_ways", ["end", "wait"])
def test_spent_ways_on_end_the_mission_or_wait(out_of_ways: str) -> None:
    mis, lane, s = on_first_lane()
    mis.tracker.params = dataclasses.replace(mis.tracker.params, out_of_ways=out_of_ways)
    x, y = s.start[0] + 0.5 * (s.end[0] - s.start[0]), s.start[1] + 0.5 * (s.end[1] - s.start[1])
    # Beside provisional zones it may not end (they may be withdrawn): it waits.
    texts = [mis.recover(x, y, [], ROBOT, swept_below(y), may_end=False)
             for _ in range(TrackingParams().own_recoveries + 1)]
    assert all(texts[:-1]) and texts[-1] is None and not mis.done, texts
    text = mis.recover(x, y, [], ROBOT, swept_below(y))  # its ways on from here are spent
    if out_of_ways == "wait":
        assert text is None and not mis.done
        return
    assert mis.done and text is not None and text.startswith("no way on left from here"), text
    left = float(text.split("the ")[2].split(" m²")[0])
    rem = mis.remnants([], swept_below(y))
    assert abs(left - sum(r.area_m2 for r in rem)) < 0.2, (text, [r.area_m2 for r in rem])


def test_the_operators_replan_starts_the_ways_on_afresh() -> None:
    # Spent at one spot, then the operator re-plans from there (or resumes): stuck there
    # again, the mission tries its own ways once more instead of ending at once.
    mis, lane, s = on_first_lane()
    x, y = walk_lane(mis, s, 1.5)
    swept = lane_swept(s, x, y)
    for _ in range(TrackingParams().own_recoveries):
        mis.recover(x, y, [], ROBOT, swept, may_end=False)
    assert mis._tries_here(x, y) >= TrackingParams().own_recoveries
    mis.replan(x, y, [], swept, s.heading)
    assert mis._tries_here(x, y) == 0
    text = mis.recover(x, y, [], ROBOT, swept)
    assert text is not None and not mis.done, text


def test_a_recovery_elsewhere_starts_again_with_a_detour_or_plain_replan() -> None:
    mis = mission()
    far = [(1.0, 1.0), (4.0, 3.5)]
    texts = [mis.recover(x, y, [], ROBOT, swept_below(0.2)) for x, y in far]
    assert all(t is not None and "gave up" not in t for t in texts), texts


def test_the_given_up_disc_lies_ahead_of_the_body() -> None:
    mis, lane, _ = on_first_lane()
    x, y = mis.path.segments[lane].start
    for _ in range(TrackingParams().own_recoveries):
        seg = mis.path.segments[min(mis.segment, len(mis.path.segments) - 1)]
        text = mis.recover(x, y, [], ROBOT, swept_below(0.0))
        if text is None or "gave up" in text:
            break
    assert text is not None and "gave up the ground within 0.50 m" in text, text
    cx, cy = (float(v) for v in text.split(" of (")[1].split(")")[0].split(", "))
    ahead = (cx - x) * np.cos(seg.heading) + (cy - y) * np.sin(seg.heading)
    assert abs(ahead - TrackedMission.BLOCKED_AHEAD_M) < 0.01  # the text rounds to cm
    disc = shapely.Point(cx, cy).buffer(TrackedMission.BLOCKED_RADIUS_M)
    assert not disc.contains(shapely.Point(x, y))  # the robot is not inside what it gave up


def test_a_robot_creeping_between_stops_gets_a_new_plan_each_time() -> None:
    # The 10 m × 10 m survey benchmark: the gait crept a few centimetres between stops, and
    # each re-plan from the new spot was the plan it was stuck on (13 segments, 44.9 m, five
    # times) — new by its exact coordinates only. Plans within SAME_PLAN_M are one plan.
    mis, lane, s = on_first_lane()
    x, y = s.start[0] + 0.4 * (s.end[0] - s.start[0]), s.start[1] + 0.4 * (s.end[1] - s.start[1])
    zones = [m.ForbiddenZone(x=x + 0.6, y=y - 0.45, radius=0.09, safety_radius=0.125,
                             source="alarm", id="z1", alarm_id="r-1")]
    step = 0.02 * np.array([np.cos(s.heading), np.sin(s.heading)])
    plans, texts = [mis.path.segments[lane:]], []
    for k in range(1, 5):
        px, py = np.array([x, y]) + k * step
        text = mis.recover(float(px), float(py), zones, ROBOT, swept_below(y))
        texts.append(text)
        if text is None or mis.done:
            break
        plans.append(mis.path.segments[mis.segment:])
    assert len(plans) >= 3, texts
    for a, b in zip(plans, plans[1:], strict=False):
        assert not TrackedMission._same_plan(a, b), texts


def test_a_hemmed_in_robot_backs_out_along_its_own_trail_then_replans() -> None:
    # Between zones the planner's body clearance closes (the gait walked in, no plan from
    # where it stands reaches the rest: the 30 m² survey, seed 4), the robot walks back
    # over the ground its body came along — swept before it got there — without turning,
    # and the rest of the field is planned from there.
    mis, lane, s = on_first_lane()
    h = np.array([np.cos(s.heading), np.sin(s.heading)])
    walked = [np.asarray(s.start) + u * h for u in np.arange(0.0, 2.01, 0.05)]
    for p in walked:
        mis.step(float(p[0]), float(p[1]), s.heading, 0.1)
    x, y = (float(v) for v in walked[-1])
    text = mis._retreat(x, y, [], swept_below(y), s.heading)
    assert text is not None and text.startswith("backed out 0.5 m along its track"), text
    back = [q for q in mis.path.segments if q.kind.value == "detour"]
    first = mis.path.segments[0]
    assert first.kind.value == "detour" and np.allclose(first.start, (x, y))
    end = np.asarray(back[-1].end)
    # Back along the lane it walked, 0.5 m, on its line.
    assert np.dot(end - (x, y), h) == pytest.approx(-0.5, abs=0.02)
    off = end - np.asarray(s.start)
    assert abs(h[0] * off[1] - h[1] * off[0]) < 0.01
    assert mis.path.segments[len(back)].kind.value != "detour"
    # No trail (nothing walked yet): nothing to back out along.
    assert mission()._retreat(x, y, [], swept_below(y), s.heading) is None


def test_a_detour_shifts_the_feet_towards_swept_ground_only() -> None:
    # A zone in the middle feet's band beside the lane, on the side already swept (the
    # neighbouring lane): the body may crab aside onto swept ground, never away from the
    # zone towards ground the arm has not swept — the arm sweeps ahead of the body, not
    # beside it, and the feet would find nothing to land on (the 36 m² L survey, seed 4,
    # stuck for good half-way up such a ramp).
    for swept_side in (1, -1):
        mis, lane, s = on_first_lane()
        h = np.array([np.cos(s.heading), np.sin(s.heading)])
        n = np.array([-h[1], h[0]])
        p = np.asarray(s.start) + 1.0 * h

        def swept(xy, p=p, n=n, side=swept_side):
            return side * ((np.asarray(xy)[..., :2] - p) @ n) > -0.655

        for zone_side, detour_ok in ((-swept_side, True), (swept_side, False)):
            zone = p + 0.8 * h + zone_side * 0.5 * n
            zones = [m.ForbiddenZone(x=float(zone[0]), y=float(zone[1]), radius=0.09,
                                     safety_radius=0.125, source="alarm", id="z1",
                                     alarm_id="a")]
            mis, _, _ = on_first_lane()
            text = mis.recover(float(p[0]), float(p[1]), zones, ROBOT, swept)
            assert text is not None
            if detour_ok:  # the zone on the unswept side: crab away from it, onto swept ground
                assert text.startswith("detour"), text
            if text.startswith("detour"):
                offset = float(text.split("detour ")[1].split(" m")[0])
                assert np.sign(offset) == swept_side, (swept_side, zone_side, text)


def test_a_robot_a_replan_did_not_free_backs_out_first_and_gives_up_ahead_of_where_it_was():
    # The 10 m × 10 m survey, seed 0: five re-plans from one spot, each a plan whose first
    # step the gait could not take from that stance; the robot stood there 60 s, then waited
    # for its operator. After one re-plan from here it now backs out over its own track first.
    mis, lane, s = on_first_lane()
    x, y = walk_lane(mis, s, 2.0)
    h = np.array([np.cos(s.heading), np.sin(s.heading)])
    texts = [mis.recover(x, y, [], ROBOT, swept_below(y)) for _ in range(5)]
    first_back = next(i for i, t in enumerate(texts) if t and t.startswith("backed out"))
    assert first_back == TrackedMission.MAX_TRIES_HERE + 1, texts
    assert texts[first_back - 1].startswith("re-planned"), texts
    given = [t for t in texts[first_back:] if t and "gave up the ground within" in t]
    assert given, texts
    cx, cy = (float(v) for v in given[0].split(" of (")[1].split(")")[0].split(", "))
    # The ground given up lies ahead of where it was stuck, not of where it backed out to.
    r = float(given[0].split("within ")[1].split(" m")[0])
    ahead = (cx - x) * h[0] + (cy - y) * h[1]
    assert ahead == pytest.approx(TrackedMission.BLOCKED_AHEAD_M + r
                                  - TrackedMission.BLOCKED_RADIUS_M, abs=0.01)


def test_a_coverage_mission_keeps_its_field_and_margin_across_a_restart() -> None:
    import json

    from robot_server.missions import mission_from_record
    from robot_server.planning.coverage import CoverageParams, plan_coverage

    nogo = [(2.0, 2.0), (3.0, 2.0), (3.0, 3.0), (2.0, 3.0)]
    req = m.MissionLoadRequest(mission=m.CoverageMission(
        field=FIELD, swath_m=0.75, angle_deg=90.0, obstacles=[nogo], headland_m=0.5),
        speed_mps=0.05, mission_id="c2")
    mis = load_mission(req, (0.5, 0.5))
    # What the station previewed with the same inputs is what the robot walks.
    preview = plan_coverage(FIELD, CoverageParams(swath_m=0.75, angle_deg=90.0,
                                                  headland_m=0.5), obstacles=[nogo],
                            start=(0.5, 0.5))
    assert mis.path.segments == preview.segments
    back = mission_from_record(json.loads(json.dumps(mis.record())))
    assert back.area == mis.area and back.obstacles == mis.obstacles
    assert back.coverage == mis.coverage and back.coverage.headland_m == 0.5
    assert back.path.segments == mis.path.segments


def _replanned_around(mis: TrackedMission, spot: tuple[float, float],
                      zones: list[m.ForbiddenZone], swept) -> set[str]:
    """The ids of the zones the re-plan from ``spot`` [m] (past the detours tried there)
    keeps out of."""
    for _ in range(TrackedMission.MAX_TRIES_HERE + 1):
        text = mis.recover(*spot, zones, ROBOT, swept)
        if text and not text.startswith("detour"):
            break
    assert text and text.startswith("re-planned"), text
    return set(text.split("zone(s) ")[1].split(":")[0].split(";")[0].split(", "))


def _gapped_row(bridge: bool = False) -> list[m.ForbiddenZone]:
    """A row of zones across the field at x = 3 m with a gap a foot passes but the planner's
    body clearance (0.6 m either side) does not: z0–z2 south of it, z5–z11 north; with
    ``bridge`` a zone "zc" in the gap, touching the north part (a foot cannot pass between)
    and near enough to the south end to stop the robot there."""
    row = [m.ForbiddenZone(x=3.0, y=0.45 * k, radius=0.1, safety_radius=0.35,
                           source="alarm", id=f"z{k}", alarm_id=f"a{k}")
           for k in range(12) if k not in (3, 4)]
    if bridge:
        row.append(m.ForbiddenZone(x=3.0, y=2.05, radius=0.1, safety_radius=0.35,
                                   source="alarm", id="zc", alarm_id="ac"))
    return row


SOUTH, NORTH = (2.4, 0.8), (2.4, 3.8)


def near_side(xy):
    """A swept-ground map: the row's near side swept."""
    return np.asarray(xy)[..., 0] < 2.6


def test_a_far_zone_met_once_does_not_wall_off_the_field() -> None:
    # Clustered mines (the 6 m × 5 m survey, MuJoCo, seed 5): every zone that had stopped
    # the robot stayed no-go, and at its fourth stop they walled off the rest of the field
    # (a last plan of 2.8 m, 30 % of the field a remnant). Stopped at the gapped row's south
    # end, then at its north end, the plan from there keeps out of the north part (near) and
    # of "zc" (met once at the south end, far from here, but one wall with the north part)
    # and not of the south part met once: it reaches the field beyond the row again.
    mis, _, _ = on_first_lane()
    row, swept = _gapped_row(bridge=True), near_side
    assert {"z0", "z2", "zc"} <= _replanned_around(mis, SOUTH, row, swept)
    north = _replanned_around(mis, NORTH, row, swept)
    assert {"z6", "z11", "zc"} <= north and not {"z0", "z2"} & north, north
    beyond = shapely.box(3.5, 0.0, 6.0, 5.0)
    legs = shapely.MultiLineString([[q.start, q.end] for q in mis.path.segments
                                    if q.kind is SegmentKind.SWEEP])
    assert legs.intersection(beyond).length > 5.0  # the field beyond the row is planned


def test_zones_that_stop_the_robot_twice_stay_no_go() -> None:
    # Sent back to the south end by a plan that dropped it, stopped there again: that is a
    # second stop by the south part (the same spot as its first), and it is held from then
    # on — the robot goes back and forth at most once more, not until its ways on are spent.
    mis, _, _ = on_first_lane()
    row, swept = _gapped_row(), near_side
    named, counts = [], []
    for spot in (SOUTH, NORTH, SOUTH, NORTH):
        mis.forget_recoveries()  # (it walked away in between: each visit starts afresh)
        named.append(_replanned_around(mis, spot, row, swept))
        counts.append((mis._blocked_by["z0"], mis._blocked_by.get("z11", 0)))
    assert not {"z0", "z2"} & named[1] and not {"z6", "z11"} & named[2], named
    assert counts == [(1, 0), (1, 1), (2, 1), (2, 2)], counts
    assert {"z0", "z2", "z6", "z11"} <= named[3], named  # both parts held now
    # A record from before the stops were counted keeps its zones no-go for good.
    import json

    from robot_server.missions import mission_from_record
    rec = {**json.loads(json.dumps(mis.record())), "blocked_by": ["z6", "z11"]}
    rec.pop("last_stuck")
    back = mission_from_record(rec)
    assert back._blocked_by == {"z6": 2, "z11": 2} and back._last_stuck is None


def test_zones_that_stopped_the_robot_stay_no_go_for_later_replans() -> None:
    # A row of alarms across the field (x = 3 m, y = 0 … 5 m, discs overlapping: no foot gets
    # through). Planned around only the zones near where it stood, the robot was sent to the
    # row's other end, stuck there, re-planned around those only and sent back through the
    # first end: a 4 m × 3 m field took ten stops and 1,463 s (now two, 440 s, the
    # ground beyond the row a remnant). Zones that stopped it once stay no-go.
    mis, _, _ = on_first_lane()
    # (Waiting when it has nothing left, so the second spot is asked too.)
    mis.tracker.params = dataclasses.replace(mis.tracker.params, out_of_ways="wait")
    row = [m.ForbiddenZone(x=3.0, y=0.45 * k, radius=0.1, safety_radius=0.35,
                           source="alarm", id=f"z{k}", alarm_id=f"a{k}") for k in range(12)]
    swept = lambda xy: np.asarray(xy)[..., 0] < 2.6  # noqa: E731 (the row's near side)
    texts: list[str | None] = []
    for spot in ((2.4, 1.2), (2.4, 3.8)):
        for _ in range(TrackedMission.MAX_TRIES_HERE + 1):  # past the detours tried here
            texts.append(mis.recover(*spot, row, ROBOT, swept))
            if texts[-1] and not texts[-1].startswith("detour"):
                break
        if texts[-1] is None:
            continue  # no plan from here: it waits for its operator (no trail to back along)
        # Each plan keeps out of every zone that has stopped the robot so far.
        named = texts[-1].split("zone(s) ")[1].split(":")[0].split(";")[0].split(", ")
        assert {"z0", "z5"} <= set(named), texts
        stopped = shapely.union_all([shapely.Point(z.x, z.y).buffer(z.safety_radius - 0.02)
                                     for z in row if z.id in named])
        legs = shapely.MultiLineString([[q.start, q.end] for q in mis.path.segments])
        assert not legs.intersects(stopped), texts
    assert texts[0] and texts[0].startswith("re-planned") and "z0" in texts[0], texts
    # From the second end no plan crosses the row again (before: one through its first end).
    second = [t for t in texts[1:] if t is not None]
    assert all("z0" in t and "z11" in t for t in second), texts
    # A restart of the robot server keeps what the ways on learnt (the mission record):
    # the zones that stopped it, the way back, where it asked, the ground given up.
    import json

    from robot_server.missions import mission_from_record

    back = mission_from_record(json.loads(json.dumps(mis.record())))
    assert back._blocked_by == mis._blocked_by and {"z0", "z11"} <= back._blocked_by.keys()
    assert np.allclose(back._recoveries, mis._recoveries) and back._recoveries
    assert len(back._given_up) == len(mis._given_up)
    assert all(a.equals_exact(b, 1e-3) for a, b in zip(back._given_up, mis._given_up,
                                                       strict=True))
    assert (back.detours, back.replans) == (mis.detours, mis.replans)
    # Damaged, it says what is wrong.
    with pytest.raises(ValueError, match="mission record"):
        mission_from_record({**mis.record(), "given_up": ["POLYGON ((0 0, 1"]})


def test_a_robot_stuck_mid_spin_beside_a_zone_turns_back_then_backs_out_along_its_lane():
    # The L 8 m × 6 m survey, seed 1 (MuJoCo): at a lane's end an object seen only at pass
    # ends kept a zone 0.65 m from the body; the spin towards the next lane stopped 34° in
    # with a leg's whole work volume in it, and every plan from there began by spinning or
    # by walking back turned, which found no foothold. Where no spin is free it backs out
    # along its own track, after turning back in place to the heading it walked in with
    # (its feet retrace the footholds they had).
    mis, lane, s = on_first_lane()
    x, y = walk_lane(mis, s, 2.0)
    h = np.array([np.cos(s.heading), np.sin(s.heading)])
    turned = s.heading + 0.6
    for _ in range(20):  # spinning in place lays no trail point
        mis.step(x, y, turned, 0.1)
    right = np.array([h[1], -h[0]])  # towards the next lane, not swept yet
    zx, zy = np.array([x, y]) + 0.65 * right
    zone = m.ForbiddenZone(x=float(zx), y=float(zy), radius=0.2, safety_radius=0.235,
                           source="alarm", id="z65")
    swept = lane_swept(s, x, y)
    text = mis.recover(x, y, [zone], ROBOT, swept)
    assert text is not None and text.startswith("backed out"), text
    first = mis.path.segments[0]
    assert first.kind.value == "detour" and np.allclose(first.start, (x, y))
    assert mis.tracker.hold_heading == pytest.approx(s.heading)
    # The way back survives a restart of the robot server (the mission record).
    import json

    from robot_server.missions import mission_from_record

    back = mission_from_record(json.loads(json.dumps(mis.record())))
    assert len(back._trail) > 5 and np.allclose(back._trail, mis._trail)
    assert back._walked_heading == pytest.approx(mis._walked_heading)
    out = mis.tracker.step(x, y, turned, 0.1)
    assert out.command.mode.value == "spin" and out.command.yaw_rate < 0  # back, first
    # Back along the lane it walked (swept), not sideways off it.
    d = np.asarray(first.end) - (x, y)
    assert np.dot(d, h) < -0.3 and abs(np.dot(d, right)) < 0.05
    # A plain re-plan (not along its trail) keeps the heading the body has.
    mis._replan(x, y, [zone], swept)
    assert mis.tracker.hold_heading is None
    # Stuck again at the same spot (the turn back never started: MuJoCo's rough ground, the
    # 6 m × 5 m field, seed 0 — a foot pinned by a zone over its whole work volume), the
    # next back-out walks off with the heading the body has; the one after turns again.
    texts = [mis.recover(x, y, [zone], ROBOT, swept) for _ in range(2)]
    assert texts[0] is not None and texts[0].startswith("backed out") and (
        "along its track, holding its heading, then" in texts[0]), texts[0]
    assert texts[1] is not None and "holding its heading" not in texts[1], texts[1]
    mis.recover(x, y, [zone], ROBOT, swept)
    assert mis.tracker.hold_heading is None
    out = mis.tracker.step(x, y, turned, 0.1)
    assert out.command.mode.value == "crab" and out.command.speed > 0


def test_a_robot_hemmed_in_where_it_cannot_turn_backs_out_to_where_it_can_first():
    # The 6 m × 5 m survey, seed 0 (kinematic): on a lane with alarms beside it ahead and
    # unswept ground on its other side, every plan from where it stood began with a spin
    # into a zone or a walk sideways onto ground the sweep gate holds (eight stops at one
    # spot). It backs along its own track to the first spot where a spin clears every
    # zone, and plans the rest from there.
    mis, lane, s = on_first_lane()
    x, y = walk_lane(mis, s, 2.5)
    h = np.array([np.cos(s.heading), np.sin(s.heading)])
    right = np.array([h[1], -h[0]])
    zones = [m.ForbiddenZone(x=float(q[0]), y=float(q[1]), radius=0.2, safety_radius=0.235,
                             source="alarm", id=f"z{k}")
             for k, q in enumerate([np.array([x, y]) + 0.55 * right + 0.1 * h,
                                    np.array([x, y]) + 0.6 * right + 0.4 * h])]
    free = mis._spin_free(zones)
    assert not free(x, y)
    swept = lane_swept(s, x, y)
    text = mis.recover(x, y, zones, ROBOT, swept)
    assert text is not None and text.startswith("backed out"), text
    legs = [q for q in mis.path.segments]
    back = [q for q in legs[:next(i for i, q in enumerate(legs) if q.kind.value != "detour")]]
    assert back and np.allclose(back[0].start, (x, y))
    end = back[-1].end
    assert free(*end)  # it can turn there
    d = np.asarray(end) - (x, y)
    assert np.dot(d, h) < -0.25 and abs(np.dot(d, right)) < 0.05  # back along its lane
    # A zone straddled under the body does not hold a spin.
    under = m.ForbiddenZone(x=x, y=y, radius=0.1, safety_radius=0.2, source="alarm", id="u")
    assert mis._spin_free([under])(x, y)


def test_a_first_leg_from_where_a_spin_hits_a_zone_is_walked_unturned_until_it_can_turn():
    mis = mission()
    zone = m.ForbiddenZone(x=0.2, y=0.7, radius=0.2, safety_radius=0.235, source="alarm",
                           id="z1")
    free = mis._spin_free([zone])
    first = Segment((0.0, 0.0), (2.0, 0.0), SegmentKind.TRANSIT)
    path = CoveragePath((first, Segment((2.0, 0.0), (2.0, 1.0), SegmentKind.SWEEP)))
    out = mis._back_off(path, math.pi / 2, free).segments
    assert [q.kind.value for q in out] == ["detour", "transit", "sweep"]
    q = out[0].end
    assert free(*q) and not free(q[0] - 0.02, q[1])  # the first spot it can turn
    assert out[1].end == (2.0, 0.0)
    # Where it can turn, the plan is left as it is; a leg back along its track is walked
    # backwards whole.
    assert mis._back_off(path, math.pi / 2, lambda px, py: True) is path
    assert mis._back_off(path, math.pi, free).segments[0].kind.value == "detour"
    assert mis._back_off(path, math.pi, free).segments[0].end == (2.0, 0.0)
    # Walked unturned only over swept ground: sideways onto unswept ground is a walk the
    # sweep gate holds (the station's Re-plan from here beside a row of alarms: the robot
    # never moved), so the leg then spins where it starts, as planned.
    lane = shapely.box(-1.0, -0.7, 3.0, 0.7)
    assert mis._back_off(path, math.pi / 2, free, lane).segments[0].kind.value \
        == "detour"
    assert mis._back_off(path, math.pi / 2, free, shapely.box(-1.0, -0.7, 0.1, 0.7)
                                    ) is path
