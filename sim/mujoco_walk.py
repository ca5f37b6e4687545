"""The control loop on the MuJoCo backend: free gait → IK → servos → physics, one tick at a
time, with the time spent in each part (for ``bench/bench_mujoco.py``, the walking tests and
``sim.render walk``).

It is the loop of ``robot_server.controller`` (read → estimate → gait + IK → command → step)
with the true pose as the estimate (``localization: truth``); scenario runs with localization,
tracking and missions go through the scenario runner (``python -m sim run``, backend
``mujoco``) instead.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from robot_server.controller import Controller, TickResult
from robot_server.gait.params import GaitParams
from robot_server.gait.stability import stability_margin
from robot_server.gait.types import GaitCommand
from robot_server.port import SensorFrame
from sim.mujoco_backend import MujocoBackend
from sim.world import World, terrain_map_from


@dataclass
class TickTimes:
    """Time [s] spent per part, summed over the ticks run: wall clock (``gait``, ``ik``,
    ``physics``) and this thread's CPU time (``*_cpu``: the one-core figure on a shared
    machine, where the wall clock also counts waiting for a core)."""

    gait: float = 0.0
    ik: float = 0.0
    physics: float = 0.0
    ticks: int = 0
    gait_cpu: float = 0.0
    ik_cpu: float = 0.0
    physics_cpu: float = 0.0


@dataclass
class GaitLoop:
    """Drive ``backend`` with the free gait on ``world``'s terrain map, control period ``dt``
    [s] (SPEC §1: 0.1 s). ``tick(command)`` runs one period and returns the controller's
    ``TickResult`` and the frame read *after* the physics step."""

    backend: MujocoBackend
    world: World
    params: GaitParams = field(default_factory=GaitParams)
    dt: float = 0.1
    times: TickTimes = field(default_factory=TickTimes)

    def __post_init__(self) -> None:
        from robot_server.gait import FreeGait  # helper A's gait

        robot = self.backend.robot
        self.terrain_map = terrain_map_from(self.world)
        self.gait = FreeGait(robot, self.params, self.terrain_map)
        self.controller = Controller(robot, _TimedGait(self.gait, self.times),
                                     terrain_height=self.terrain_map.height)
        self.frame: SensorFrame = self.backend.read()

    def tick(self, command: GaitCommand | None = None) -> tuple[TickResult, SensorFrame]:
        command = command or GaitCommand(speed=self.backend.robot.nominal_body_speed)
        frame = self.frame
        est = self.controller.estimate(frame)
        tt = self.times
        t0, c0 = time.perf_counter(), time.thread_time()
        g0, gc0 = tt.gait, tt.gait_cpu
        res = self.controller.act(frame, est, command, self.dt)
        t1, c1 = time.perf_counter(), time.thread_time()
        tt.ik += t1 - t0 - (tt.gait - g0)
        tt.ik_cpu += c1 - c0 - (tt.gait_cpu - gc0)
        self.backend.command(res.joint_targets)
        self.backend.step(self.dt)
        self.frame = self.backend.read()
        tt.physics += time.perf_counter() - t1
        tt.physics_cpu += time.thread_time() - c1
        tt.ticks += 1
        return res, self.frame


class _TimedGait:
    """The gait with its step timed into ``TickTimes.gait``."""

    def __init__(self, gait, times: TickTimes) -> None:
        self._gait = gait
        self._times = times

    def step(self, command, sensed, dt):
        t0, c0 = time.perf_counter(), time.thread_time()
        out = self._gait.step(command, sensed, dt)
        self._times.gait += time.perf_counter() - t0
        self._times.gait_cpu += time.thread_time() - c0
        return out


def contact_stability_margin(frame: SensorFrame) -> float:
    """Stability margin ME [m] (Def. 2.9) of the support polygon of the feet the *physics*
    has in contact (true world foot points), about the true whole-robot CoM projection;
    negative when the CoM is outside, −inf with fewer than three contacts."""
    c = np.asarray(frame.contact, bool)
    if c.sum() < 3 or frame.truth_feet is None:
        return float("-inf")
    com = np.asarray(frame.extras["com"])[:2]
    return float(stability_margin(frame.truth_feet[c, :2], com))
