"""One robot loop for the headless runner and the robot server (issue 12): the same scenario
and seed give the same trajectory, byte for byte, whether the runner walks it or a robot
server does after an operator's map.load / mission.load / mission.start; and every run goes
through the safety machine."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from protocol import codec
from protocol import messages as m
from robot_server.safety import SafetyParams
from robot_server.server import RobotServer, RuntimeParams
from sim.run import Recorder, mission_request, prepare, run_scenario
from sim.scenario import parse_scenario

SCENARIO = {
    "seed": 7, "duration_s": 60.0, "localization": "ekf",
    "terrain": {"type": "rough", "amplitude_m": 0.01, "wavelength_m": 1.5, "seed": 7},
    "field": [[0.0, -0.4], [2.2, -0.4], [2.2, 1.1], [0.0, 1.1]],
    "start": {"x": 0.0, "y": 0.0, "yaw_deg": 0},
    "sensors": {"dgps": {"mode": 4, "rate_hz": 10}},
    "minefield": {"density_per_m2": 0.6, "clutter_per_m2": 0.6, "seed": 3},
    "mission": {"type": "coverage", "swath_m": 0.75},
}


def serve(sc, ticks: int, out: Path) -> Recorder:
    """The scenario's robot under a robot server (no Zenoh session: the RPCs go through
    ``RobotServer.handle`` as a station's would), ``ticks`` control periods, recorded."""
    run = prepare(sc, start_mission=False)
    server = RobotServer(RuntimeParams(robot_id="silo6", rate=100.0, robot_clock=True,
                                       safety=SafetyParams(link_policy="continue")), run.loop)
    rec: Recorder | None = None

    def feed(_s, r) -> None:
        rec.feed(r, run.loop.terrain)  # type: ignore[union-attr]

    server.tick_hooks = (feed,)
    # The requests travel as bytes, as over the wire.
    req = codec.decode_request("mission.load",
                               codec.encode(mission_request(sc, "one-loop")))
    assert server.handle("mission.load", req).ok
    assert server.handle("mission.start", m.MissionControlRequest()).ok
    rec = Recorder.for_mission(run.loop, sc)  # follows the loaded mission as the runner's does
    server.run(max_ticks=ticks)
    rec.touchdowns(run.hardware.port.read(), run.loop.terrain)
    out.mkdir(parents=True, exist_ok=True)
    rec.write(out)
    return rec


@pytest.mark.slow
def test_runner_and_robot_server_walk_the_same_trajectory(tmp_path: Path) -> None:
    sc = parse_scenario(SCENARIO)
    summary = run_scenario(sc, tmp_path / "runner", progress=False, plots=False,
                           source="one-loop.json")
    ticks = summary["ticks"]
    assert ticks == 600  # 60 s: the field is not done yet, nothing stopped it early
    serve(sc, ticks, tmp_path / "server")
    for name in ("trajectory.csv", "footholds.csv", "alarms.csv"):
        a = (tmp_path / "runner" / name).read_bytes()
        b = (tmp_path / "server" / name).read_bytes()
        assert a == b, f"{name} differs"
    rows = (tmp_path / "runner" / "trajectory.csv").read_text().splitlines()
    assert len(rows) == ticks + 1 and len(set(rows[1:])) == ticks  # a real walk
    # Every tick of the runner went through the safety machine, in state "mission".
    assert summary["safety_state_ticks"] == {"mission": ticks}
    assert json.loads((tmp_path / "runner" / "summary.json").read_text())["end_reason"] \
        == "duration"


def test_the_runner_lets_the_robot_spend_its_own_ways_on_before_calling_it_stalled() -> None:
    # The 8 m × 6 m L, kinematic, seed 5: six ways on at one spot, each after a 20 s stop,
    # and the runner's 120 s window ended the run as "stalled" 7 s before the robot's own
    # seventh stop would have ended the mission with its remnants.
    from sim.run import STALL_WINDOW_S, StallWatch, stall_window_s

    loop = prepare(parse_scenario(SCENARIO), start_mission=False).loop
    own = loop.tracking.own_recoveries * loop.safety.params.stall_timeout_s
    window = stall_window_s(loop)
    assert window >= STALL_WINDOW_S and window > own + loop.safety.params.stall_timeout_s
    assert StallWatch(window).window_s == window
