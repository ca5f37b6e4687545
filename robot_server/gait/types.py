"""The gait's interface: what it is told each control tick and what it answers.

The gait is deterministic and does no I/O: ``FreeGait.step(command, sensed) -> GaitOutput``.
Everything here is in SI units; "body frame" and "world frame" as in ``robot_server.model``
and ``robot_server.port``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from robot_server.port import BodyPose


class GaitMode(StrEnum):
    """Which base gait generates the motion (SPEC §2, thesis 3.2 and 3.10)."""

    CRAB = "crab"
    """Crab (drift) gait: body translates at the crab angle, optional slow yaw."""
    CIRCULAR = "circular"
    """Circular gait: turn of radius speed / yaw_rate about a centre beside the body."""
    SPIN = "spin"
    """Spinning gait: turn in place (radius 0); speed is ignored."""


class LegPhase(StrEnum):
    """State of one leg (thesis 3.6.1)."""

    SUPPORT = "support"
    """On the ground, carrying the body."""
    LIFT = "lift"
    """Transfer phase 1: vertical lift by H_1 in the world frame."""
    MOVE = "move"
    """Transfer phase 2: straight move to H_3/2 above the chosen foothold."""
    DESCEND = "descend"
    """Transfer phase 3: vertical descent until touchdown is detected (at most H_3)."""
    WAIT = "wait"
    """Finished its phase; waiting for the other legs of its tripod (3.6.2)."""


class StopReason(StrEnum):
    """Why the gait forced the body speed to zero (thesis 3.8), or NONE."""

    NONE = "none"
    STABILITY = "stability_margin_at_floor"
    KINEMATIC = "kinematic_travel_exhausted"
    TOUCHDOWN_FAILED = "touchdown_failed"
    NO_FOOTHOLD = "no_valid_foothold"
    COMMANDED = "commanded_zero_speed"
    STUMBLE = "foot_struck_ground"
    """A foot in phase 2 struck the ground short of its target and lifts clear."""
    POSE_DOUBT = "pose_in_doubt"
    """A tripod in the air holds its feet there: the pose is in doubt
    (``SensedState.pose_doubt``)."""


@dataclass(frozen=True)
class GaitCommand:
    """What the level above (tracking controller or operator) asks of the gait.

    - ``crab_angle`` α [rad]: direction of the body's horizontal motion relative to its own
      x axis, counter-clockwise (0 = forward, π/2 = left).
    - ``speed`` V_CH [m/s] >= 0: horizontal body speed.
    - ``yaw_rate`` ω_CG [rad/s], counter-clockwise positive.
    - ``mode``: which gait; CIRCULAR derives its radius from speed / yaw_rate.
    """

    crab_angle: float = 0.0
    speed: float = 0.0
    yaw_rate: float = 0.0
    mode: GaitMode = GaitMode.CRAB


@dataclass(frozen=True)
class SensedState:
    """What the gait needs to know about the robot each tick.

    - ``t`` [s]; ``pose`` the body pose the robot believes (world frame; from localization).
    - ``feet_body`` (6, 3) [m] measured foot points in the body frame (encoders + FK).
    - ``contact`` (6,) bool foot contact sensors.
    - ``roll``, ``pitch`` [rad] body attitude (inclinometer), for levelling (eq. 3.19).
    - ``pose_doubt``: the pose may be wrong by more than the feet's margin to a zone or to
      unswept ground (the localization over its budget, the protection level over the
      alert limit, an integrity alarm; ``RobotLoop`` sets it in any state but teleop). A
      tripod in the air then holds its feet where they are; once the pose is trusted again
      its targets are checked at that pose and searched again if one is no longer valid
      (``FreeGait``).
    """

    t: float
    pose: BodyPose
    feet_body: np.ndarray
    contact: np.ndarray
    roll: float = 0.0
    pitch: float = 0.0
    pose_doubt: bool = False


@dataclass(frozen=True)
class Foothold:
    """A touchdown: which leg, when, and where (world frame, estimated)."""

    t: float
    leg: int
    position: tuple[float, float, float]


@dataclass(frozen=True)
class GaitOutput:
    """The gait's answer for one tick.

    - ``feet_body`` (6, 3) [m] foot targets in the body frame (what IK turns into joints).
    - ``phases`` the phase of each leg; ``support`` (6,) bool.
    - ``body_velocity`` (vx, vy, vz, wx, wy, wz) the body twist actually applied [m/s, rad/s],
      body frame (after speed gating).
    - ``stability_margin`` ME [m] of the current support polygon (Def. 2.9);
      ``longitudinal_margin`` MEL [m] along the motion (Def. 2.12);
      ``kinematic_margin`` C of the robot [m] (eq. 3.17, or angular [rad] when turning).
    - ``stop_reason`` why the body speed was forced to 0, if it was.
    - ``touchdowns`` footholds reached this tick; ``events`` human-readable notes
      (e.g. "touchdown failed: forbidden zone declared at …").
    """

    feet_body: np.ndarray
    phases: tuple[LegPhase, ...]
    support: np.ndarray
    body_velocity: tuple[float, float, float, float, float, float]
    stability_margin: float
    longitudinal_margin: float
    kinematic_margin: float
    stop_reason: StopReason = StopReason.NONE
    touchdowns: tuple[Foothold, ...] = ()
    events: tuple[str, ...] = ()
    extras: dict = field(default_factory=dict)
