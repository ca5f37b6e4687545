"""The hardware port: the one interface between the robot software and a robot.

The kinematic simulator, the MuJoCo simulator and a real SILO6 driver all implement
``HardwarePort``. The robot software never sees anything else of the world: it commands
joint angles and reads a ``SensorFrame`` once per control period.

Simulators additionally fill ``SensorFrame.truth`` (the true body pose) so that runs can be
scored; the robot software must not use it except when the scenario asks for
``localization: truth``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class BodyPose:
    """Body pose in the local world frame (east, north, up from the field datum).

    x, y, z [m]; roll, pitch, yaw [rad] (yaw counter-clockwise from east, ZYX Euler).
    """

    x: float
    y: float
    z: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0

    def rotation(self) -> np.ndarray:
        """(3, 3) rotation matrix body → world (R = Rz(yaw) Ry(pitch) Rx(roll))."""
        return rotation_zyx(self.roll, self.pitch, self.yaw)

    def to_world(self, p_body: np.ndarray) -> np.ndarray:
        """Points (..., 3) [m] from the body frame to the world frame."""
        return np.asarray(p_body) @ self.rotation().T + np.array([self.x, self.y, self.z])

    def to_body(self, p_world: np.ndarray) -> np.ndarray:
        """Points (..., 3) [m] from the world frame to the body frame."""
        return (np.asarray(p_world) - np.array([self.x, self.y, self.z])) @ self.rotation()


def rotation_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(3, 3) rotation Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


@dataclass(frozen=True)
class SensorFrame:
    """Everything the robot senses in one control period.

    - ``t`` [s] time of the sample (robot clock).
    - ``joint_angles`` (6, 3) [rad] encoder readings, legs in ``model.LEG_NAMES`` order.
    - ``contact`` (6,) bool foot contact switches (touchdown detection, SPEC §2 phase 3).
    - ``compass_v`` (V_sin, V_cos) [V] raw 1525 compass outputs, or None if not fitted.
    - ``inclinometer`` (roll, pitch) [rad] dual-axis inclinometer, or None.
    - ``nmea`` NMEA 0183 sentences received from the DGPS since the previous frame.
    - ``truth`` true body pose (simulators only; None on a real robot).
    - ``truth_feet`` (6, 3) true foot points in the world frame (simulators only).
    """

    t: float
    joint_angles: np.ndarray
    contact: np.ndarray
    compass_v: tuple[float, float] | None = None
    inclinometer: tuple[float, float] | None = None
    nmea: tuple[str, ...] = ()
    truth: BodyPose | None = None
    truth_feet: np.ndarray | None = None
    extras: dict = field(default_factory=dict)
    """Backend-specific extras (e.g. detector readings); keys documented by the backend."""


def checked_joint_targets(joint_targets: np.ndarray) -> np.ndarray:
    """A copy of ``joint_targets`` as a float (6, 3) array [rad]; ValueError unless finite
    and of that shape (what every ``HardwarePort.command`` accepts)."""
    q = np.asarray(joint_targets, dtype=float)
    if q.shape != (6, 3) or not np.isfinite(q).all():
        raise ValueError(f"joint_targets must be a finite (6, 3) array, got {q.shape}")
    return q.copy()


@runtime_checkable
class HardwarePort(Protocol):
    """A robot (real or simulated) as the control loop sees it.

    The control loop calls, once per control period ``dt``::

        frame = port.read()
        ...                       # localization, tracking, gait, IK
        port.command(q_targets)   # (6, 3) joint targets [rad]
        port.step(dt)             # simulators advance time; a real driver sleeps/syncs
    """

    def read(self) -> SensorFrame:
        """The latest sensor frame."""
        ...

    def command(self, joint_targets: np.ndarray) -> None:
        """Set the joint position targets (6, 3) [rad]."""
        ...

    def step(self, dt: float) -> None:
        """Advance by ``dt`` [s] (simulation) or wait for the next period (real robot)."""
        ...

    def close(self) -> None:
        """Release resources."""
        ...


@dataclass(frozen=True)
class DetectorSamples:
    """Metal detector readings of one control period (``SensorFrame.extras["detector"]``).

    ``t`` (K,) [s] sample times; ``head_body`` (K, 3) [m] the head positions commanded for
    them (body frame, as sent with ``ScanningPort.command_arm``); ``signal`` (K,) detector
    signal [detector units, alarm threshold τ = 1]; ``head_height`` (K,) [m] head height
    above the ground measured by the head's IR sensors (thesis B.3.1).
    """

    t: np.ndarray
    head_body: np.ndarray
    signal: np.ndarray
    head_height: np.ndarray


@runtime_checkable
class ScanningPort(Protocol):
    """A ``HardwarePort`` with the scanning arm and its metal detector (issue 8). The robot
    commands the head's path for the next period before ``step``; the readings along it come
    back in the next frame's ``extras["detector"]`` (a ``DetectorSamples``)."""

    def command_arm(self, t: np.ndarray, head_body: np.ndarray) -> None:
        """Head samples for the next period: times ``t`` (K,) [s] and head centres
        ``head_body`` (K, 3) [m, body frame]."""
        ...
