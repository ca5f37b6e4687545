"""A stuck robot is a state with three ways out (issue 13), on the real robot loop over the
kinematic simulator with the detector sweeping (feet only on swept ground): a wall of alarm
zones across the way, no detour; the robot says it is stuck (state, reason, the blocking
zones) and waits — then the operator frees it by driving it back along its own swept track
(crab 180°), by releasing the zones (their alarms marked false), or by re-planning a coverage
mission from where it stands."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from robot_server.gait.types import GaitCommand
from robot_server.missions import TrackedMission, load_mission
from robot_server.safety import Reason, SafetyState
from sim.run import mission_request, prepare
from sim.scenario import parse_scenario

WALL_X = 2.3
STUCK_WITHIN_S = 400.0


def scenario(mission: dict, field: list | None = None, start: tuple = (0.6, 0.0, 0.0)) -> dict:
    return {"seed": 3, "backend": "kinematic", "duration_s": 900,
            "field": field or [[0.0, -2.0], [5.0, -2.0], [5.0, 2.0], [0.0, 2.0]],
            "start": {"x": start[0], "y": start[1], "yaw_deg": start[2]},
            "localization": "truth",
            "speed_mps": 0.05, "sensors": {"detector": {}}, "mission": mission}


def wall(run, at: tuple[float, float] = (WALL_X, 0.0), heading: float = 0.0) -> list[str]:
    """A band of alarm zones across the way at ``at`` [m] for a robot walking along
    ``heading`` [rad]: 0.15 m apart, 2.4 m across and 0.9 m deep, deeper than a step (the
    feet step over a single row, as they straddle a mine under the body) and wider than any
    detour within the feet's reach."""
    ids = []
    c, s = math.cos(heading), math.sin(heading)
    for i, along in enumerate(np.arange(0.0, 0.9001, 0.15)):
        for k, across in enumerate(np.arange(-1.2, 1.2001, 0.15)):
            x = at[0] + along * c - across * s
            y = at[1] + along * s + across * c
            z = run.loop.terrain.add_forbidden(float(x), float(y), 0.05, 0.125,
                                               source="alarm", alarm_id=f"silo6-w-{i}-{k}")
            ids.append(z.id)
    return ids


def tick_until(run, cond, limit_s: float, what: str):
    loop = run.loop
    t0 = run.hardware.port.read().t
    while True:
        rec = loop.step()
        if cond(rec):
            return rec
        if rec.t - t0 > limit_s:
            raise AssertionError(f"{what} not within {limit_s} s (state "
                                 f"{rec.safety.state.value}, reason {rec.safety.reason.value})")


def stuck_waiting(run) -> tuple:
    """Walk until the robot is stuck with nothing left to try (it waits for its operator)."""
    events: list[str] = []

    def waiting(rec) -> bool:
        events.extend(e.text for e in rec.events)
        return rec.safety.state is SafetyState.STUCK and any(
            "release a zone" in t for t in events)

    rec = tick_until(run, waiting, STUCK_WITHIN_S, "stuck, waiting for the operator")
    return rec, events


def test_a_path_mission_stuck_at_a_wall_is_driven_back_by_crab_180_and_freed_by_release():
    run = prepare(parse_scenario(scenario({"type": "path", "points": [[0.6, 0.0], [4.5, 0.0]]})))
    ids = wall(run)
    rec, events = stuck_waiting(run)
    assert rec.safety.reason in (Reason.NO_FOOTHOLD, Reason.STABILITY, Reason.SWEEP_BLOCKED)
    text = next(t for t in events if "release a zone" in t)
    assert any(i in text for i in ids), text  # the blocking zones are named
    x_stuck = rec.frame.truth.x
    assert x_stuck < WALL_X  # no foot crossed the wall
    # Way 1: drive out backwards along its own swept track (crab 180°).
    back = GaitCommand(crab_angle=math.pi, speed=0.05, yaw_rate=0.0)
    unswept = 0
    for _ in range(200):
        run.loop.teleop(back)
        r = run.loop.step()
        assert r.safety.state is SafetyState.TELEOP, (r.safety.state, r.safety.reason,
                                                      r.safety.detail)
        tds = r.frame.extras.get("touchdowns", ())
        if tds:
            xy = np.array([[x, y] for _, x, y, _ in tds])
            unswept += int((~run.loop.terrain.swept(xy)).sum())
    assert rec.frame.truth.x - run.loop.step().frame.truth.x > 0.1  # walked back ≥ 0.1 m
    assert unswept == 0
    # The operator lets go: the deadman stops it; then the mission can be resumed.
    tick_until(run, lambda r: r.safety.state is not SafetyState.TELEOP, 5.0, "deadman stop")
    # Way 2: the zones released (their alarms marked false): resumed, it walks through.
    gone = run.loop.release_zones(zone_ids=ids)
    assert {z.id for z in gone} == set(ids)
    run.loop.resume()
    tick_until(run, lambda r: r.frame.truth.x > WALL_X + 1.2, 300.0, "walking past the wall")


def test_a_coverage_mission_that_gave_up_is_freed_by_a_replan_from_here():
    # Its own ways on off (``own_recoveries`` 0): the operator decides at once.
    run = prepare(parse_scenario({**scenario(
        {"type": "coverage", "swath_m": 0.75},
        field=[[0.0, -4.0], [4.0, -4.0], [4.0, 4.0], [0.0, 4.0]], start=(0.6, -3.4, 90.0)),
        "tracking": {"own_recoveries": 0}}))
    mis = run.loop.mission
    assert isinstance(mis, TrackedMission)
    assert mis.tracker.params.own_recoveries == 0
    # An alarm band appears ahead of the robot on its third lane (a field of 3.3 m lanes).
    lanes = [i for i, s in enumerate(mis.path.segments) if s.kind.value == "sweep"]
    third = lanes[2]
    tick_until(run, lambda r: mis.segment == third, 900.0, "the third lane")
    lane = mis.path.segments[third]
    x, y, _ = run.loop.pose()
    ids = wall(run, (x + 0.9 * math.cos(lane.heading), y + 0.9 * math.sin(lane.heading)),
               lane.heading)
    rec, _ = stuck_waiting(run)
    before = mis.path
    text = run.loop.replan()
    assert text.startswith("re-planned") and mis.path is not before
    run.loop.resume()
    r = tick_until(run, lambda r: r.safety.state is SafetyState.MISSION
                   and r.command.speed > 0, 120.0, "moving again")
    assert r.safety.reason is Reason.NONE
    assert set(ids) <= {z.id for z in run.loop.terrain.zones}


def test_a_robot_waiting_beside_provisional_zones_goes_on_once_they_are_withdrawn():
    # The merger's provisional zones (an object not located yet: no alarm id) are large;
    # the final zone that replaces them is smaller. A robot that waits for its operator
    # beside them goes on by itself once one is withdrawn (the 1.5 m strip, seed 13).
    run = prepare(parse_scenario(scenario({"type": "path", "points": [[0.6, 0.0], [4.5, 0.0]]})))
    ids = wall(run)
    provisional = []
    for z in run.loop.terrain.remove_zones(ids=ids):
        provisional.append(run.loop.terrain.add_forbidden(z.x, z.y, z.radius, z.safety_radius,
                                                          source="alarm").id)
    rec, events = stuck_waiting(run)
    assert rec.safety.state is SafetyState.STUCK
    # Still waiting while nothing changes.
    for _ in range(20):
        assert run.loop.step().safety.state is SafetyState.STUCK
    run.loop.terrain.remove_zones(ids=provisional)  # as the merger withdraws them
    r = tick_until(run, lambda r: r.safety.state is SafetyState.MISSION, 1.0, "resumed")
    assert any("withdrawn: resuming" in e.text for e in r.events)
    tick_until(run, lambda r: r.frame.truth.x > WALL_X + 1.2, 300.0, "walking past the wall")


ROW_X = 2.0
ROW_Y = [0.45 * k for k in range(7)]


@pytest.mark.parametrize("drive_out_m", [0.15, 0.17, 0.22])
def test_the_station_journey_frees_the_robot_each_way_wherever_it_stops(drive_out_m: float):
    # tests/ui/test_browser_stuck.py in batch, without the browser: the demo field, the
    # station's plan (margin 0.375 m, lanes along x), a row of alarms across it; stuck at
    # the row, driven out by hand ``drive_out_m`` (the browser drives out "0.15 m or more"),
    # resumed, stuck again, the blocking zones released, resumed past the row, stuck at the
    # rest of the row on the next lane and freed by *Re-plan from here*. Where the robot
    # stops at the rest of the row changes by centimetres with the drive-out (a chaotic
    # walk); from some of those spots a middle foot had no free ground in reach and the
    # re-plan stuck again at once (the browser test: 3 runs of 4).
    sc = {**scenario({"type": "coverage", "swath_m": 0.75},
                     field=[[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]],
                     start=(-0.4, 0.375, 0.0)),
          "duration_s": 3600, "tracking": {"own_recoveries": 0}}
    run = prepare(parse_scenario(sc), start_mission=False)
    req = mission_request(parse_scenario(sc))
    req = msgspec.structs.replace(req, mission=msgspec.structs.replace(
        req.mission, angle_deg=0.0, headland_m=0.375))
    x, y, _ = run.loop.pose()
    run.loop.load_mission(load_mission(req, (x, y), run.hardware.config.tracking))
    run.loop.start()
    row = [run.loop.terrain.add_forbidden(ROW_X, y, 0.1, 0.35, source="alarm",
                                          alarm_id=f"row-{k}").id
           for k, y in enumerate(ROW_Y)]
    rec, _ = stuck_waiting(run)
    x_stuck = rec.frame.truth.x
    assert x_stuck < ROW_X - 0.35
    # 1. Driven out by hand, back along its track (crab 180°), then resumed.
    back = GaitCommand(crab_angle=math.pi, speed=0.01, yaw_rate=0.0)
    while run.loop.step().frame.truth.x > x_stuck - drive_out_m:
        run.loop.teleop(back)
    tick_until(run, lambda r: r.safety.state is not SafetyState.TELEOP, 5.0, "deadman stop")
    run.loop.resume()
    stuck_waiting(run)
    # 2. The blocking zones released (their alarms marked false): on through the row.
    blocking = [z.id for z in run.loop.blocking_zones()]
    assert blocking and set(blocking) <= set(row)
    run.loop.release_zones(zone_ids=blocking)
    run.loop.resume()
    tick_until(run, lambda r: r.frame.truth.x > ROW_X + 0.5, 600.0, "past the row")
    # 3. Stuck at the rest of the row on the next lane: Re-plan from here, and on it goes.
    stuck_waiting(run)
    rest = [z.id for z in run.loop.blocking_zones()]
    assert rest and not set(rest) & set(blocking)
    assert run.loop.replan().startswith("re-planned")
    run.loop.resume()
    x0, y0, _ = run.loop.pose()
    tick_until(run, lambda r: math.hypot(r.frame.truth.x - x0, r.frame.truth.y - y0) > 0.3,
               120.0, "walking on 0.3 m after the re-plan")


def test_a_coverage_mission_whose_ways_on_are_spent_ends_with_its_remnants():
    # "It never waits forever" (issue 13): a robot ringed in by alarms (four rings 0.95–1.4 m
    # round it, deeper than a step, no way out over swept ground) tries its own ways on —
    # one here (``own_recoveries`` 1) — and then the mission ends (``out_of_ways`` "end",
    # the default): complete, the rest of the field a remnant that names the alarms, the
    # robot standing still where it is for its operator to drive out.
    sc = {**scenario({"type": "coverage", "swath_m": 0.75},
                     field=[[0.0, -2.0], [4.0, -2.0], [4.0, 2.0], [0.0, 2.0]],
                     start=(0.6, -1.4, 90.0)),
          "tracking": {"own_recoveries": 1}}
    run = prepare(parse_scenario(sc))
    assert run.loop.mission.tracker.params.out_of_ways == "end"
    x, y, _ = run.loop.pose()
    ring = []
    for rad in (0.95, 1.1, 1.25, 1.4):
        for a in np.linspace(0.0, 2 * math.pi, int(2 * math.pi * rad / 0.15), endpoint=False):
            ring.append(run.loop.terrain.add_forbidden(
                x + rad * math.cos(a), y + rad * math.sin(a), 0.05, 0.125, source="alarm",
                alarm_id=f"ring-{len(ring)}"))
    events: list[str] = []
    on_zone = 0
    rec = None
    while not run.loop.mission.done:
        rec = run.loop.step()
        events.extend(e.text for e in rec.events)
        for _, fx, fy, _ in rec.frame.extras.get("touchdowns", ()):
            on_zone += sum(math.hypot(fx - z.x, fy - z.y) < z.radius for z in ring)
        assert rec.t < 600.0, (rec.safety.state.value, events[-3:])
    assert not any("release a zone" in t for t in events), events  # it never waited
    end = next(t for t in events if "no way on left from here" in t)
    assert "the mission ends" in end and "remnants" in end, end
    (report,) = run.loop.take_reports()
    assert report.end == "complete"
    field_m2 = 16.0
    assert sum(r.area_m2 for r in report.remnants) > 0.5 * field_m2
    assert any(r.alarm_ids and set(r.alarm_ids) <= {z.alarm_id for z in ring}
               for r in report.remnants)
    assert on_zone == 0
    # It stands still: no command moves it once the mission has ended.
    for _ in range(20):
        r = run.loop.step()
        assert r.command.speed == 0.0 and r.command.yaw_rate == 0.0
