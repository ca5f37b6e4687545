"""Closed loop for the gait's acceptance tests: helper B's kinematic simulator
(``sim.kinematic_backend.KinematicBackend``) driven through the hardware port, the gait in the
loop as the robot software runs it (SPEC §2, issue 2)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from robot_server.gait import FreeGait, GaitCommand, GaitOutput, GaitParams, SensedState, TerrainMap
from robot_server.model import SILO6
from robot_server.port import BodyPose
from sim.kinematic_backend import KinematicBackend
from sim.world import World


@dataclass
class Run:
    """What a closed-loop run recorded, one row per control period."""

    t: list[float] = field(default_factory=list)
    pose: list[BodyPose] = field(default_factory=list)
    out: list[GaitOutput] = field(default_factory=list)
    touchdowns: list[tuple[int, float, float, float]] = field(default_factory=list)
    ik_ok: list[bool] = field(default_factory=list)
    gait: FreeGait | None = None

    @property
    def xy(self) -> np.ndarray:
        return np.array([[p.x, p.y] for p in self.pose])

    @property
    def yaw(self) -> np.ndarray:
        return np.unwrap([p.yaw for p in self.pose])

    @property
    def margins(self) -> np.ndarray:
        return np.array([o.stability_margin for o in self.out])

    @property
    def walking(self) -> np.ndarray:
        """True where the gait moved the body horizontally this period."""
        return np.array([np.hypot(o.body_velocity[0], o.body_velocity[1]) > 1e-9
                         or abs(o.body_velocity[5]) > 1e-9 for o in self.out])


def run_loop(
    command: Callable[[float], GaitCommand] | GaitCommand,
    duration: float,
    world: World | None = None,
    terrain: TerrainMap | None = None,
    params: GaitParams | None = None,
    dt: float = 0.1,
    start: BodyPose | None = None,
    until: Callable[[Run], bool] | None = None,
) -> Run:
    """Run the gait on the kinematic simulator for ``duration`` [s] (or until ``until``)."""
    robot = SILO6()
    world = world or World.build()
    terrain = terrain or TerrainMap()
    params = params or GaitParams()
    port = KinematicBackend(world, robot, start=start)
    gait = FreeGait(robot, params, terrain)
    run = Run(gait=gait)
    n = int(round(duration / dt))
    for _ in range(n):
        frame = port.read()
        pose = frame.truth
        assert pose is not None
        feet_body = robot.forward_kinematics(frame.joint_angles)
        sensed = SensedState(t=frame.t, pose=pose, feet_body=feet_body, contact=frame.contact,
                             roll=pose.roll, pitch=pose.pitch)
        cmd = command(frame.t) if callable(command) else command
        out = gait.step(cmd, sensed, dt)
        q, ok = robot.inverse_kinematics(out.feet_body)
        port.command(q)
        port.step(dt)
        run.t.append(frame.t)
        run.pose.append(pose)
        run.out.append(out)
        run.ik_ok.append(bool(ok.all()))
        run.touchdowns.extend(frame.extras.get("touchdowns", ()))
        if until is not None and until(run):
            break
    return run
