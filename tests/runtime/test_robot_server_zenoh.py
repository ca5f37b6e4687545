"""The robot server over real Zenoh sessions: robot servers are subprocesses on the loopback,
the client (no operator UI) is this test process or a station subprocess."""

from __future__ import annotations

import math
import signal
import sys
import textwrap

import msgspec
import pytest
from harness import (
    Hub,
    Proc,
    StateLog,
    client_session,
    wait_for,
    wait_ready,
    write_scenario,
)

from protocol import keys
from protocol import messages as m
from protocol.client import RobotClient, Station

PERIOD = 0.1


def moved(a: m.Pose, b: m.Pose) -> float:
    return math.hypot(a.x - b.x, a.y - b.y)


def test_coverage_mission_load_start_pause_resume_finish(robot, tmp_path):
    r = robot(rate=40.0)  # the sim may fall behind 40x on a loaded machine: that only slows it
    with client_session(r.endpoint) as s:
        station = Station(s, "op1")
        c = station.robot(r.rid, timeout_s=20)
        log = StateLog(c)
        wait_ready(c, r)
        field = [[0.2, 0.2], [1.4, 0.2], [1.4, 0.95], [0.2, 0.95]]
        load = c.call("mission.load", m.MissionLoadRequest(
            mission=m.CoverageMission(field=field, swath_m=0.375, angle_deg=0.0),
            speed_mps=0.05, mission_id="cov1"))
        assert load.ok, load.error
        assert load.mission_id == "cov1" and load.segments >= 3
        # At least two passes along the 1.2 m field; they stop 0.345 m inside its ends, where
        # the front feet are 0.3 m outside it (CoverageParams.outside_m): 2 × 0.51 m.
        assert load.length_m > 2 * 0.5
        start = c.call("mission.start", m.MissionControlRequest(mission_id="cov1"))
        assert start.ok and start.safety.state == "mission"
        log.wait(lambda st: st.mission is not None and st.mission.segment >= 1, 60,
                 "the mission to reach its second segment")
        assert c.call("mission.pause").safety.reason == "operator"
        paused = log.wait(lambda st: st.safety.state == "paused", 5, "paused telemetry")
        held = log.wait(lambda st: st.tick >= paused.tick + 30, 10, "3 s more of telemetry")
        assert moved(held.true_pose, paused.true_pose) < 0.005  # body speed 0 while paused
        assert held.mission.progress == paused.mission.progress
        assert c.call("mission.resume").safety.state == "mission"
        done = log.wait(lambda st: st.safety.reason == "mission_done", 120, "mission_done")
        assert done.safety.state == "idle"
        print(f"coverage mission: {load.length_m:.2f} m in {done.t:.1f} s simulated")
        # The robot ended near the path's last point.
        last = load.path[-1]
        assert math.hypot(done.true_pose.x - last[0], done.true_pose.y - last[1]) < 0.1
        codes = [e.code for e in log.events]
        assert "mission:none" in codes or "mission" in codes
        assert "idle:mission_done" in codes


BAD_RPCS = [
    ("mission.load", b'{"mission": {"type": "path", "points": [[0, 0], [1, "x"]]}}',
     "invalid", "$.mission.points[1][1]"),
    ("mission.load", b'{"speed_mps": 0.05}', "invalid", "mission"),
    ("mission.load", b'{"mission": {"type": "path", "points": [[0, 0], [1, 0]]}, '
                     b'"speed_mps": 3}', "invalid", "$.speed_mps"),
    ("mission.load", b'{"mission": {"type": "coverage", "field": [[0,0],[1,0],[0.5,1]], '
                     b'"swath_m": 0.3}, "extra": 1}', "invalid", "extra"),
    ("mission.load", b'{"mission": {"type": "coverage", "field": [[0,0],[2,2],[2,0],[0,2]]}}',
     "invalid", "mission"),  # self-intersecting field: the planner's error, named
    ("mission.start", b"", "rejected", "no mission loaded"),
    ("mission.start", b'{"mission_id": 7}', "invalid", "$.mission_id"),
    ("estop", b'{"action": "maybe"}', "invalid", "$.action"),
    ("estop", b'{"action": "reset"}', "rejected", "not engaged"),
    ("config", b'{"deadman_s": -1}', "invalid", "$.deadman_s"),
    ("config", b'{"state_rate_hz": "fast"}', "invalid", "$.state_rate_hz"),
    ("config", b'{"link_timeout_s": 0.1}', "invalid", "$.link_timeout_s"),
    ("alarms", b'{"since_seq": "zero"}', "invalid", "$.since_seq"),
    ("mode", b'{"link_policy": 1}', "invalid", "$.link_policy"),
    ("mode", b"\xff\xfe", "bad_json", "malformed"),
    ("mission.start", b'{"schema": 2}', "unsupported_schema", "version 2"),
    ("dance", b"{}", "unknown_verb", "'dance'"),
]


def test_bad_rpcs_get_precise_errors_and_the_server_keeps_running(robot):
    r = robot(rate=5.0)
    with client_session(r.endpoint) as s:
        c = RobotClient(s, r.rid, timeout_s=10)
        log = StateLog(c)
        wait_ready(c, r)
        before = c.call("config")
        for verb, payload, code, names in BAD_RPCS:
            reply = msgspec.json.decode(c.call_raw(verb, payload))
            assert reply["ok"] is False, (verb, payload, reply)
            assert reply["error"]["code"] == code, (verb, payload, reply)
            assert names in reply["error"]["message"], (verb, payload, reply)
        assert r.alive()
        after = c.call("config")
        assert msgspec.structs.replace(after, stamp=None) == \
            msgspec.structs.replace(before, stamp=None)  # nothing changed
        st = log.wait(lambda st: st.tick > 0, 10, "telemetry")
        assert st.safety.state == "idle" and st.mission is None
        ok = c.call("mission.load", {"mission": {"type": "path", "points": [[1.0, 0.5]]}})
        assert not ok.ok and "$.mission.points" in ok.error.message
        ok = c.call("mission.load", {"mission": {"type": "path",
                                                 "points": [[0.5, 0.5], [0.8, 0.5]]}})
        assert ok.ok and ok.segments == 1


def test_teleop_moves_the_robot_and_the_deadman_stops_it(robot):
    r = robot(rate=1.0)  # wall-clock property: real time
    with client_session(r.endpoint) as s:
        c = Station(s, "op1").robot(r.rid)  # a live station: the command gate wants one
        log = StateLog(c)
        wait_ready(c, r)
        first = log.wait(lambda st: st.true_pose is not None, 10, "telemetry")
        import time
        t_end = time.monotonic() + 4.0
        while time.monotonic() < t_end:  # 10 Hz stream: straight ahead, 0.05 m/s, for 4 s
            c.teleop(crab_angle=0.0, speed=0.05)
            time.sleep(0.1)
        driving = log.last()
        assert driving.safety.state == "teleop"
        assert driving.true_pose.x - first.true_pose.x > 0.05  # moved forward (x, yaw 0)
        stopped = log.wait(lambda st: st.safety.state == "stopped", 5, "the deadman")
        assert stopped.safety.reason == "teleop_deadman"
        # It stopped within deadman + one control period of the last command (robot clock).
        assert stopped.safety.since - stopped.last_teleop_t <= 0.5 + PERIOD + 1e-6
        later = log.wait(lambda st: st.tick >= stopped.tick + 20, 5, "2 s more")
        assert moved(later.true_pose, stopped.true_pose) < 0.002


def test_estop_holds_still_within_two_control_periods(robot):
    r = robot(rate=1.0)
    with client_session(r.endpoint) as s:
        c = Station(s, "op1").robot(r.rid)  # a live station: the command gate wants one
        log = StateLog(c)
        wait_ready(c, r)
        import time
        for _ in range(30):
            c.teleop(crab_angle=math.pi / 2, speed=0.05)  # walking sideways
            time.sleep(0.1)
        assert log.last().safety.state == "teleop"
        reply = c.call("estop")
        assert reply.ok and reply.safety.state == "estopped"
        assert reply.safety.reason == "estop_station"
        tick_e = reply.safety.tick  # last tick completed before the request took effect
        for _ in range(10):  # the stream goes on: refused while estopped
            c.teleop(crab_angle=math.pi / 2, speed=0.05)
            time.sleep(0.1)
        states = {st.tick: st for st in log.snapshot()}
        held = [states[k] for k in sorted(states) if k >= tick_e + 2]
        assert len(held) >= 5
        ref = held[0]
        for st in held:  # nothing moves from 2 control periods after the request
            assert moved(st.true_pose, ref.true_pose) < 1e-6
            assert [leg.joints for leg in st.legs] == [leg.joints for leg in ref.legs]
            assert st.safety.state == "estopped"
        rejected = c.call("mission.start")
        assert not rejected.ok
        assert c.call("estop", m.EstopRequest(action="reset")).safety.state == "idle"


STATION_SCRIPT = textwrap.dedent("""
    import os, sys, time
    from protocol import messages as m
    from protocol.client import Station
    from protocol.session import SessionOptions, open_session
    s = open_session(SessionOptions(connect=(sys.argv[1],)))
    st = Station(s, "field-station")
    c = st.robot(sys.argv[2], timeout_s=20)
    pts = [[0.5, 0.5], [2.5, 0.5]]
    # The robot takes commands once it counts this station (its first heartbeat): retry
    # until it does, and say why when it never does (Zenoh's threads would keep a failed
    # script alive, so it leaves with os._exit).
    deadline, why = time.monotonic() + 60, "no reply"
    while time.monotonic() < deadline:
        try:
            load = c.call("mission.load", m.MissionLoadRequest(
                mission=m.PathMission(points=pts), mission_id="long"))
            start = c.call("mission.start") if load.ok else load
            if start.ok:
                print("started", flush=True)
                break
            why = start.error
        except Exception as e:
            why = repr(e)
        time.sleep(0.2)
    else:
        print(f"failed: {why}", flush=True)
        os._exit(1)
    time.sleep(600)
""")


def test_killing_the_station_pauses_and_a_returning_station_resumes(robot, tmp_path):
    r = robot(rate=5.0)
    station = Proc("station", [sys.executable, "-c", STATION_SCRIPT, r.endpoint, r.rid],
                   tmp_path / "station.log", ready="started")
    try:
        with client_session(r.endpoint) as s:
            c = RobotClient(s, r.rid, timeout_s=10)  # an observer: no station token
            log = StateLog(c)
            log.wait(lambda st: st.safety.state == "mission" and st.safety.stations == 1, 20,
                     "the mission to run with one station")
            station.kill9()  # the station's session dies without saying goodbye
            paused = log.wait(lambda st: st.safety.state == "paused", 10, "link-loss pause")
            assert paused.safety.reason == "station_link_lost"
            assert paused.safety.stations == 0
            later = log.wait(lambda st: st.tick >= paused.tick + 20, 10, "more telemetry")
            assert later.safety.state == "paused"
            assert moved(later.true_pose, paused.true_pose) < 0.005
            back = Station(s, "field-station-2")  # a station reconnects…
            log.wait(lambda st: st.safety.stations == 1, 10, "the new station's token")
            assert later.safety.state == "paused"  # …and nothing resumes until it says so
            reply = back.robot(r.rid).call("mission.resume",
                                           m.MissionControlRequest(mission_id="long"))
            assert reply.ok and reply.safety.state == "mission"
            resumed = log.wait(lambda st: st.tick >= reply.safety.tick + 40, 10, "resume")
            assert resumed.true_pose.x > later.true_pose.x + 0.01
    finally:
        station.kill9()


@pytest.mark.parametrize("topology", ["direct", "hub"])
def test_two_robots_one_station_commands_reach_only_the_addressed_robot(robot, tmp_path,
                                                                        topology):
    hub = None
    extra: tuple[str, ...] = ()
    if topology == "hub":
        hub = Hub(tmp_path)
        extra = ("--connect", hub.endpoint)
    r1 = robot("r1", rate=5.0, args=extra)
    r2 = robot("r2", rate=5.0, args=extra, scenario=write_scenario(tmp_path, "r2.json", start={
        "x": 1.5, "y": 1.0, "yaw_deg": 90}))
    assert r1.port != r2.port
    endpoints = (hub.endpoint,) if hub else (r1.endpoint, r2.endpoint)
    try:
        _two_robots(endpoints, r1, r2)
    finally:
        if hub is not None:
            hub.stop()


def _two_robots(endpoints, r1, r2):
    with client_session(*endpoints) as s:
        station = Station(s, "op1")
        c1, c2 = station.robot("r1"), station.robot("r2")
        log1, log2 = StateLog(c1), StateLog(c2)
        wait_ready(c1, r1)
        wait_ready(c2, r2)
        wait_for(lambda: station.robots == {"r1", "r2"}, 10, "both liveliness tokens")
        s1 = log1.wait(lambda st: st.tick > 0, 10, "r1 telemetry")
        s2 = log2.wait(lambda st: st.tick > 0, 10, "r2 telemetry")
        assert (s1.robot_id, s2.robot_id) == ("r1", "r2")
        assert abs(s2.true_pose.x - 1.5) < 0.05 and abs(s1.true_pose.x - 0.5) < 0.05
        assert c1.call("estop").safety.state == "estopped"
        assert c2.call("config", m.ConfigRequest(deadman_s=1.0)).deadman_s == 1.0
        log1.wait(lambda st: st.safety.state == "estopped", 5, "r1 estopped")
        after2 = log2.wait(lambda st: st.tick > s2.tick + 5, 5, "r2 telemetry")
        assert after2.safety.state == "idle"
        assert c1.call("config").deadman_s == 0.5
        wildcard: list[str] = []
        sub = s.declare_subscriber(keys.ALL_ROBOTS_STATE,
                                   lambda smp: wildcard.append(str(smp.key_expr)))
        wait_for(lambda: {keys.state("r1"), keys.state("r2")} <= set(wildcard), 5,
                 "both robots on the wildcard")
        sub.undeclare()


def test_local_estop_from_signal_and_file(robot, tmp_path):
    flag = tmp_path / "ESTOP"
    r = robot(rate=5.0, args=("--estop-file", str(flag)))
    with client_session(r.endpoint) as s:
        c = RobotClient(s, r.rid)
        log = StateLog(c)
        wait_ready(c, r)
        r.proc.send_signal(signal.SIGUSR1)
        st = log.wait(lambda st: st.safety.state == "estopped", 10, "SIGUSR1 e-stop")
        assert st.safety.reason == "estop_local"
        assert c.call("estop", m.EstopRequest(action="reset")).safety.state == "idle"
        flag.write_text("")
        st = log.wait(lambda st: st.safety.state == "estopped", 10, "file e-stop")
        assert st.safety.reason == "estop_local"
        assert r.alive()
    assert r.stop() == 0  # SIGTERM: clean exit
