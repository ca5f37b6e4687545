"""The detection step shared by the runner and the robot server (``robot_server.detection``)
on the real kinematic backend: the port reads the detector along the head path the robot
commanded, the gate holds the body until the first pass is swept and says why."""

import math

import numpy as np

from robot_server.gait.types import GaitCommand
from robot_server.port import DetectorSamples, ScanningPort
from sim.run import build_simulation
from sim.scenario import parse_scenario

SCENARIO = {"seed": 4, "field": [[0, -1], [3, -1], [3, 1], [0, 1]],
            "mines": [{"x": 0.70, "y": 0.10, "depth_m": 0.02, "metal_g": 4.0}],
            "start": {"x": 0.0, "y": 0.0, "yaw_deg": 0}, "localization": "truth",
            "mission": {"type": "path", "points": [[0, 0], [2, 0]]}}


def _loop(sim, command: GaitCommand, ticks: int, log: list) -> None:
    frame = sim.port.read() if not log else log[-1][0]
    for _ in range(ticks):
        est = sim.controller.estimate(frame)
        det = sim.detection.step(frame, est, command, 0.1)
        tick = sim.controller.act(frame, est, det.command, 0.1)
        sim.port.command(tick.joint_targets)
        sim.port.command_arm(det.arm_t, det.arm_head_body)
        sim.port.step(0.1)
        frame = sim.port.read()
        log.append((frame, det))


def test_head_path_readings_gate_and_events() -> None:
    sim = build_simulation(parse_scenario(SCENARIO))
    assert isinstance(sim.port, ScanningPort) and sim.terrain.require_swept
    log: list = []
    _loop(sim, GaitCommand(speed=0.05), 120, log)
    dets = [d for _, d in log]
    # 50 samples/s × 0.1 s = 5 head samples a tick, read back in the next frame.
    samples = [f.extras["detector"] for f, _ in log]
    assert all(isinstance(s, DetectorSamples) and len(s.t) == 5 for s in samples)
    assert all(np.array_equal(s.t, d.arm_t) for s, d in zip(samples, dets, strict=True))
    assert sim.detection.dropped_ticks == 0
    # No pass is complete at t = 0: the body waits (speed 0) and says so, then walks.
    assert dets[0].event.startswith("stopped: sweep lead -inf m")
    assert dets[0].command.speed == 0.0
    first_ok = next(i for i, d in enumerate(dets) if d.gate.ok)
    # The first pass takes 2·0.58 m / 0.5 m/s = 2.32 s.
    assert 20 <= first_ok <= 25 and dets[first_ok].event == "sweep ahead: full speed"
    # The 4 g mine 0.70 m ahead becomes one alarm, within 0.05 m.
    alarms = [a for d in dets for a in d.alarms] + list(sim.detection.flush().alarms)
    assert len(alarms) == 1
    assert math.hypot(alarms[0].x - 0.70, alarms[0].y - 0.10) <= 0.05
    # Its provisional zones (0.06 + 0.10 + 3σ, issued while the passes crossed it) gave way
    # to the final one at the alarm (0.06 + 3σ): the feet may step past a located mine.
    assert sum(z.alarm_id is None for d in dets for z in d.zones) >= 1
    zones = sim.terrain.forbidden_zones
    assert len(zones) == 1
    np.testing.assert_allclose(zones[0], [alarms[0].x, alarms[0].y, alarms[0].radius_m,
                                          alarms[0].radius_m + 0.035])
    # Crabbing at 90° would put footholds on unswept ground beside the strip: stop, say why.
    _loop(sim, GaitCommand(crab_angle=math.pi / 2, speed=0.05), 3, log)
    d = log[-3][1]
    assert not d.gate.ok and d.command.speed == 0.0
    assert d.event == "stopped: crab angle 90.0° drifts footholds out of the swept strip"
