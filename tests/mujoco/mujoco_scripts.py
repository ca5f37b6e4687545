"""Scripted leg motions for the MuJoCo backend tests (not the free gait: plain, predictable
foot paths in the body frame, so the tests see the physics and the effects alone)."""

from __future__ import annotations

import numpy as np

from robot_server.model import SILO6, TRIPODS
from robot_server.port import SensorFrame
from sim.mujoco_backend import MujocoBackend

ROBOT = SILO6()
DT = 0.1
"""Control period [s] (SPEC §1)."""


def command_feet(b: MujocoBackend, feet_body: np.ndarray, dt: float = DT) -> SensorFrame:
    """IK the body-frame foot targets (6, 3) [m], command them, step ``dt``, read."""
    q, ok = ROBOT.inverse_kinematics(feet_body)
    assert ok.all(), "scripted foot target out of reach"
    b.command(q)
    b.step(dt)
    return b.read()


def lift_tripod(
    b: MujocoBackend, tripod: int, height: float = 0.05, ticks: int = 6
) -> list[SensorFrame]:
    """Raise tripod ``tripod`` (0/1) by ``height`` [m] in ``ticks`` control periods and put it
    back down in as many; returns the frames read after every tick."""
    f0 = ROBOT.nominal_feet()
    frames = []
    for k in range(1, 2 * ticks + 1):
        s = k / ticks if k <= ticks else 2 - k / ticks
        feet = f0.copy()
        feet[list(TRIPODS[tripod]), 2] += height * s
        frames.append(command_feet(b, feet))
    return frames


def place_foot(
    b: MujocoBackend,
    leg: int,
    target_world_xy: np.ndarray,
    clearance: float = 0.06,
    descend_step: float = 0.01,
    max_descent: float = 0.2,
) -> tuple[SensorFrame, np.ndarray]:
    """Transfer one foot to ``target_world_xy`` (2,) [m] like thesis 3.6.1: lift by
    ``clearance``, move above the target (the body's true pose converts world → body), descend
    ``descend_step`` per tick until the foot's contact closes (at most ``max_descent``).
    Returns the frame at touchdown and the commanded body-frame foot targets (6, 3)."""
    frame = b.read()
    feet = b.feet_body()
    feet[:, :] = ROBOT.nominal_feet()
    for _ in range(3):
        feet[leg, 2] += clearance / 3
        frame = command_feet(b, feet)
    pose = frame.truth
    tgt = pose.to_body(np.array([target_world_xy[0], target_world_xy[1], pose.z]))
    start = feet[leg, :2].copy()
    for k in range(1, 5):
        feet[leg, :2] = start + (tgt[:2] - start) * k / 4
        frame = command_feet(b, feet)
    descended = 0.0
    while not frame.contact[leg] and descended < max_descent:
        feet[leg, 2] -= descend_step
        descended += descend_step
        frame = command_feet(b, feet)
    return frame, feet


def tripod_walk(b: MujocoBackend, ticks: int, v: float = 0.05, stride_ahead: float = 0.04):
    """A plain alternating-tripod walk straight ahead, open loop, in the body frame: the
    lifted tripod rises 1 cm/tick for 4 ticks, moves ``stride_ahead`` [m] ahead of its nominal
    foothold in 4 ticks, then descends 1 cm/tick until its contacts close; feet in contact move
    back at ``v`` [m/s]. Yields the frame after every tick."""
    fb = ROBOT.nominal_feet()
    nominal = ROBOT.nominal_feet()
    swing, k_phase = 0, 0
    frame = b.read()
    for _ in range(ticks):
        legs = list(TRIPODS[swing])
        target = fb.copy()
        support = np.ones(6, bool)
        support[legs] = False
        target[support, 0] -= v * DT
        if k_phase < 4:
            target[legs, 2] += 0.01
        elif k_phase < 8:
            goal = nominal[legs, :2] + [stride_ahead, 0.0]
            target[legs, :2] += (goal - fb[legs, :2]) / (8 - k_phase)
        else:
            air = [i for i in legs if not frame.contact[i]]
            target[air, 2] -= 0.01
        frame = command_feet(b, target)
        fb = target
        yield frame
        k_phase += 1
        if k_phase > 8 and frame.contact[legs].all():
            # Re-level the feet that just landed at the nominal height so the body keeps H_m.
            fb[legs, 2] = nominal[legs, 2]
            swing, k_phase = 1 - swing, 0
