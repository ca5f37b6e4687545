"""Closed loop of the real parts for the tracking integration tests: scenario file → world,
kinematic simulator, terrain map, free gait, controller, and the chapter-7 tracker.

It mirrors ``sim.run.run_scenario``'s loop but lets a test choose the ``TrackingParams`` and
apply the thesis's disturbances (7.4: sudden heading and lateral changes) to the simulated
robot, which the scenario format has no key for yet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot_server.controller import Controller
from robot_server.gait import FreeGait
from robot_server.model import SILO6
from robot_server.planning import CoverageParams, CoveragePath, plan_coverage
from robot_server.tracking import PathTracker, TrackingParams
from sim.run import build_backend
from sim.scenario import load_scenario
from sim.world import terrain_map_from

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def kick(port: object, dx: float, dy: float, dyaw: float) -> None:
    """Move the whole simulated robot rigidly: body and every foot shift by (dx, dy) [m] and
    turn by dyaw [rad] about the body centre (a slide of all feet, thesis 7.4)."""
    p = port._p  # type: ignore[attr-defined]
    c, s = math.cos(dyaw), math.sin(dyaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    feet = port._feet_w  # type: ignore[attr-defined]
    port._feet_w = (feet - p) @ rz.T + p + np.array([dx, dy, 0.0])  # type: ignore[attr-defined]
    port._r_leg = rz @ port._r_leg  # type: ignore[attr-defined]
    port._p = p + np.array([dx, dy, 0.0])  # type: ignore[attr-defined]


@dataclass
class Run:
    """Per-tick logs (true pose, tracker output) of one closed-loop run."""

    path: CoveragePath
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    e: np.ndarray
    eps: np.ndarray
    mode: np.ndarray
    speed: np.ndarray
    sweeping: np.ndarray
    segment: np.ndarray
    done_t: float | None
    footholds: np.ndarray


def fly(name: str, params: TrackingParams | None = None,
        kicks: dict[float, tuple[float, float, float]] | None = None,
        t_end: float | None = None) -> Run:
    """Run scenario ``scenarios/<name>.json`` (path or coverage mission, truth localization)."""
    sc = load_scenario(SCENARIOS / f"{name}.json")
    robot = SILO6()
    world = sc.world()
    port = build_backend(sc, world, robot, None)
    tmap = terrain_map_from(world, sc.terrain_map.uncertainty_m, sc.terrain_map.height_error_m,
                            seed=sc.seed + 2)
    frame = port.read()
    gait = FreeGait(robot, sc.gait, tmap,
                    initial_feet_body=robot.forward_kinematics(frame.joint_angles))
    ctrl = Controller(robot, gait, None, terrain_height=tmap.height)
    if sc.mission.type == "path":
        path = CoveragePath.from_points(sc.mission.points)
    else:
        path = plan_coverage(world.field, CoverageParams(swath_m=sc.mission.swath_m),
                             obstacles=world.obstacles, start=(sc.start.x, sc.start.y))
    tracker = PathTracker(path, params or TrackingParams(speed=sc.speed_mps))
    pending = dict(kicks or {})
    rows: list[tuple] = []
    feet: list[tuple[float, float]] = []
    done_t = None
    dt = sc.dt_s
    for k in range(int(round((t_end or sc.duration_s) / dt))):
        t = k * dt
        for tk in [tk for tk in pending if tk <= t + 1e-9]:
            kick(port, *pending.pop(tk))
            frame = port.read()
        est = ctrl.estimate(frame)
        out = tracker.step(est.x, est.y, est.yaw, dt)
        tick = ctrl.act(frame, est, out.command, dt)
        port.command(tick.joint_targets)
        port.step(dt)
        p = frame.truth
        rows.append((t, p.x, p.y, p.yaw, out.lateral_error, out.heading_error,
                     out.command.mode.value, out.command.speed, out.sweeping, out.segment))
        frame = port.read()
        feet.extend((x, y) for _, x, y, _ in frame.extras.get("touchdowns", ()))
        if out.done:
            done_t = t
            break
    cols = list(zip(*rows, strict=True))
    return Run(path, *(np.asarray(c) for c in cols), done_t=done_t,
               footholds=np.asarray(feet).reshape(-1, 2))
