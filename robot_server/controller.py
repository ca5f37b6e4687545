"""The per-tick control pipeline shared by the scenario runner and the robot-server runtime.

One control period (10 Hz in the thesis, SPEC §1)::

    frame    = port.read()
    estimate = controller.estimate(frame)            # localization (SPEC §3)
    command  = <tracker | open loop | teleop>(estimate)
    tick     = controller.act(frame, estimate, command, dt)   # gait (SPEC §2) + IK
    port.command(tick.joint_targets); port.step(dt)

The caller chooses the ``GaitCommand`` between the two calls. The controller does no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from robot_server.gait.types import GaitCommand, GaitOutput, SensedState
from robot_server.localization.odometry import PoseEstimate
from robot_server.model import SILO6
from robot_server.port import BodyPose, SensorFrame


class Localizer(Protocol):
    """A pose estimator (helper C's odometry, dr1, dr2, EKF): one update per sensor frame."""

    def update(self, frame: SensorFrame) -> PoseEstimate: ...


class Gait(Protocol):
    """The free gait (``robot_server.gait.FreeGait``)."""

    def step(self, command: GaitCommand, sensed: SensedState, dt: float) -> GaitOutput: ...


@dataclass(frozen=True)
class TickResult:
    """One control tick.

    - ``t`` [s] frame time; ``estimate`` the pose the controller trusted; ``command`` what was
      asked of the gait; ``gait`` its answer.
    - ``joint_targets`` (6, 3) [rad] IK of ``gait.feet_body`` (clamped to the joint limits).
    - ``reachable`` (6,) bool: False where a foot target was out of reach or limits.
    - ``sensed`` the ``SensedState`` handed to the gait.
    """

    t: float
    estimate: PoseEstimate
    command: GaitCommand
    gait: GaitOutput
    joint_targets: np.ndarray
    reachable: np.ndarray
    sensed: SensedState | None = None


def truth_estimate(frame: SensorFrame) -> PoseEstimate:
    """The simulator's true pose as a zero-covariance estimate (``localization: truth``)."""
    if frame.truth is None:
        raise ValueError("localization 'truth' needs a simulator frame with a true pose")
    p = frame.truth
    return PoseEstimate(frame.t, p.x, p.y, p.yaw, np.zeros((3, 3)),
                        support_feet=int(np.count_nonzero(frame.contact)))


class Controller:
    """Localization → gait → IK for one tick.

    - ``robot``: geometry (FK of the encoders, IK of the gait's foot targets).
    - ``gait``: the free gait, already built with its terrain map and start footprint.
    - ``localizer``: a ``Localizer``; None = trust the simulator's true pose.
    - ``terrain_height``: the robot's terrain map as a height function xy (..., 2) → (...)
      [m], used to estimate the body height the localizers do not track; None = the
      body height is taken from ``robot.standing_height`` above z = 0.
    - ``detection``: the robot's detection step (``robot_server.detection.DetectionPipeline``)
      the caller runs before ``act`` to gate the command (issue 8); None = no scanning arm.
    """

    def __init__(
        self,
        robot: SILO6,
        gait: Gait,
        localizer: Localizer | None = None,
        terrain_height: Any = None,
        detection: Any = None,
    ) -> None:
        self.robot = robot
        self.gait = gait
        self.localizer = localizer
        self.terrain_height = terrain_height
        self.detection = detection

    def estimate(self, frame: SensorFrame) -> PoseEstimate:
        """The pose estimate for this frame: the localizer's update, or the truth."""
        if self.localizer is None:
            return truth_estimate(frame)
        return self.localizer.update(frame)

    def sensed_state(self, frame: SensorFrame, estimate: PoseEstimate) -> SensedState:
        """What the gait is told: the estimated pose (x, y, yaw from localization; roll and
        pitch from the inclinometer; height from the terrain map under the supporting feet),
        the measured feet (FK of the encoders) and the contact switches."""
        feet_body = self.robot.forward_kinematics(frame.joint_angles)
        if self.localizer is None and frame.truth is not None:
            pose = frame.truth
            roll, pitch = pose.roll, pose.pitch
        else:
            if frame.inclinometer is not None:
                roll, pitch = frame.inclinometer
            elif frame.truth is not None:  # simulator without an inclinometer model
                roll, pitch = frame.truth.roll, frame.truth.pitch
            else:
                roll = pitch = 0.0
            z = self._body_height(feet_body, frame.contact, estimate, roll, pitch)
            pose = BodyPose(estimate.x, estimate.y, z, roll, pitch, estimate.yaw)
        return SensedState(t=frame.t, pose=pose, feet_body=feet_body,
                           contact=np.asarray(frame.contact, bool), roll=roll, pitch=pitch)

    def act(
        self, frame: SensorFrame, estimate: PoseEstimate, command: GaitCommand, dt: float
    ) -> TickResult:
        """Run the gait on this frame and turn its foot targets into joint targets."""
        sensed = self.sensed_state(frame, estimate)
        out = self.gait.step(command, sensed, dt)
        q, ok = self.robot.inverse_kinematics(out.feet_body)
        return TickResult(frame.t, estimate, command, out, q, ok, sensed)

    def _body_height(self, feet_body: np.ndarray, contact: np.ndarray,
                     est: PoseEstimate, roll: float, pitch: float) -> float:
        # z = mean over supporting feet of H_TM(foot) − (R p_body)_z: the body sits on its feet.
        c = np.asarray(contact, bool)
        if self.terrain_height is None or not c.any():
            return self.robot.standing_height
        rot = BodyPose(0.0, 0.0, 0.0, roll, pitch, est.yaw).rotation()
        off = feet_body[c] @ rot.T
        xy = off[:, :2] + np.array([est.x, est.y])
        return float(np.mean(np.asarray(self.terrain_height(xy)) - off[:, 2]))
