"""Leg odometry (thesis 6.4.1.2): body motion from the support feet seen by the encoders.

Between two frames the feet that stayed in support are fixed in the world, so the body's planar
motion is the rigid 2-D transform that carries their current body-frame positions onto their
previous ones (``SILO6.forward_kinematics`` of the encoder angles). The odometry estimator
integrates those increments, heading included (the thesis's odometry did not track heading at
all; here it is integrated from the feet, so it drifts only by what the feet cannot see:
backlash slides and yaw slips).

Also here: the pose estimate type every estimator returns, and the body-frame dead-reckoning
noise model shared by odometry, dr1/dr2 and the EKF (erratum 3: built along/across track and
rotated, never cos θ / sin θ on a diagonal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Annotated

import numpy as np
from msgspec import Meta

from robot_server import config
from robot_server.localization.integrity import ALERT_LIMIT_M, protection_level
from robot_server.model import SILO6
from robot_server.port import SensorFrame


@dataclass(frozen=True)
class PoseEstimate:
    """What every estimator returns for one frame.

    - ``t`` [s]; ``x``, ``y`` [m] local east/north; ``yaw`` [rad] CCW from east.
    - ``P`` (3, 3) covariance of (x, y, yaw) [m², m·rad, rad²].
    - ``fix_quality`` ρ and ``hdop`` of the last GGA fix seen (0 / nan: none yet).
    - ``sigma_xy`` [m]: sqrt of the largest eigenvalue of the position covariance.
    - ``budget_exceeded``: the robot should stop and wait: k·sigma_xy above the configured
      limit, or (EKF) the protection level above the alert limit, or an integrity alarm.
    - ``innovation`` (2,) [m], ``innovation_cov`` (S_xx, S_xy, S_yy) [m²] and
      ``mahalanobis2`` [-] of the last DGPS fix processed (nan if none); ``rejected_fixes``:
      fixes refused so far (gate, quality or parse), ``gated_fixes`` of them by the
      Mahalanobis gate, ``consecutive_rejections`` gated in a row now, ``accepted_fixes``.
    - ``protection_level_m`` [m]: bound on the horizontal position error at the stated
      ``integrity_risk`` per tick (``localization.integrity``; nan when not computed);
      ``alert_limit_m`` [m] the limit it is compared with; ``nis_window`` mean normalised
      innovation squared of the recent accepted fixes (1 when consistent, nan if none).
    - ``integrity_alarm``: why the estimate cannot be trusted (persistent DGPS ↔ dead
      reckoning disagreement, inconsistent innovations), None when it can;
      ``refix_pending``: the operator accepted a re-fix that the next fix will apply;
      ``refixes`` re-fixes applied so far.
    - ``support_feet``: number of feet used by the odometry in this frame.
    """

    t: float
    x: float
    y: float
    yaw: float
    P: np.ndarray
    fix_quality: int = 0
    hdop: float = float("nan")
    budget_exceeded: bool = False
    sigma_xy: float = 0.0
    innovation: tuple[float, float] = (float("nan"), float("nan"))
    mahalanobis2: float = float("nan")
    rejected_fixes: int = 0
    support_feet: int = 0
    protection_level_m: float = float("nan")
    alert_limit_m: float = float("nan")
    integrity_alarm: str | None = None
    innovation_cov: tuple[float, float, float] = (float("nan"),) * 3
    gated_fixes: int = 0
    consecutive_rejections: int = 0
    accepted_fixes: int = 0
    nis_window: float = float("nan")
    refix_pending: bool = False
    refixes: int = 0


@dataclass(frozen=True)
class DeadReckoningNoise:
    """Body-frame noise of one dead-reckoning increment (erratum 3 replaces eq. 6.7/6.9).

    Variances grow with the distance travelled ``s`` [m] and the turn ``|Δψ|`` [rad]:
    var_along = ``along_var_per_m``·s + ``floor_var_m2``, var_across likewise, and
    var_yaw = ``yaw_var_per_m``·s + ``yaw_var_per_rad``·|Δψ| + ``yaw_floor_var``. Each tripod lift
    (load transfer: backlash, foot slip; thesis 6.2.2) adds ``along_var_per_lift``,
    ``across_var_per_lift`` [m²] and ``yaw_var_per_lift`` [rad²]: on a walking robot most of the
    dead-reckoning error arrives at the tripod changes, not continuously.

    A *blind* frame (fewer than ``min_support_feet`` feet stayed down since the previous
    one: the feet cannot say how the body moved, and the increment is zero) adds
    ``blind_var_m2_per_s`` [m²/s] on each axis and ``blind_yaw_var_rad2_per_s`` [rad²/s]
    times the frame's duration: with fewer than three feet down the body is not supported
    — it tips or slides until a foot lands. Measured on MuJoCo's 2 cm rough ground (open
    loop, 9 seeds, 0.1 s frames; docs/localization.md): 83 blind frames in 13,945, the body
    moved 13.9 mm RMS in each (up to 41 mm) and turned 1.1° RMS (up to 3.1°), i.e. (0.01
    m)² per axis and (0.02 rad)² per 0.1 s; on flat ground no frame was blind. A measurement
    of the simulator, not of SILO6.
    """

    along_var_per_m: Annotated[float, Meta(ge=0.0, description=
                               "along-track variance per metre [m²/m]")] = 2e-6
    across_var_per_m: Annotated[float, Meta(ge=0.0, description=
                                "across-track variance per metre [m²/m]")] = 2e-6
    floor_var_m2: Annotated[float, Meta(ge=0.0, description=
                            "position variance floor per increment [m²]")] = 1e-10
    yaw_var_per_m: Annotated[float, Meta(ge=0.0, description=
                             "yaw variance per metre [rad²/m]")] = 1e-6
    yaw_var_per_rad: Annotated[float, Meta(ge=0.0, description=
                               "yaw variance per radian turned [rad²/rad]")] = 1e-5
    yaw_floor_var: Annotated[float, Meta(ge=0.0, description=
                             "yaw variance floor per increment [rad²]")] = 1e-10
    along_var_per_lift: Annotated[float, Meta(ge=0.0, description=
                                  "along-track variance per tripod lift [m²]")] = 4e-6
    across_var_per_lift: Annotated[float, Meta(ge=0.0, description=
                                   "across-track variance per tripod lift [m²]")] = 4e-6
    yaw_var_per_lift: Annotated[float, Meta(ge=0.0, description=
                                "yaw variance per tripod lift [rad²]")] = 1e-6
    blind_var_m2_per_s: Annotated[float, Meta(ge=0.0, description=
                                  "position variance per axis per second blind [m²/s]")] = \
        1e-3
    blind_yaw_var_rad2_per_s: Annotated[float, Meta(ge=0.0, description=
                                        "yaw variance per second blind [rad²/s]")] = 4e-3

    def scaled(self, k: float) -> DeadReckoningNoise:
        """The same model with its position variances (per metre and per lift) times ``k``
        (> 0): the feet slip more on rough ground than the defaults assume (2 cm rough
        ground on MuJoCo wants k ≈ 9, σ × 3: docs/localization.md)."""
        if not (math.isfinite(k) and k > 0):
            raise ValueError(f"noise scale: must be a finite value > 0, got {k}")
        return replace(self, **{n: getattr(self, n) * k for n in (
            "along_var_per_m", "across_var_per_m", "along_var_per_lift", "across_var_per_lift")})

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first negative variance."""
        config.check(self, "noise")
        config.check_finite(self, self.__dataclass_fields__, "noise")

    def body_covariance(self, dx_b: float, dy_b: float, dyaw: float, lifts: int,
                        blind_s: float = 0.0) -> np.ndarray:
        """(3, 3) covariance of (Δx_b, Δy_b, Δψ) in the body frame, along = body x;
        ``blind_s`` [s]: how long of this increment the odometry saw none of the motion."""
        s = float(np.hypot(dx_b, dy_b))
        vb = self.blind_var_m2_per_s * blind_s
        va = self.along_var_per_m * s + self.floor_var_m2 + self.along_var_per_lift * lifts + vb
        vc = self.across_var_per_m * s + self.floor_var_m2 + self.across_var_per_lift * lifts + vb
        vy = (
            self.yaw_var_per_m * s
            + self.yaw_var_per_rad * abs(dyaw)
            + self.yaw_floor_var
            + self.yaw_var_per_lift * lifts
            + self.blind_yaw_var_rad2_per_s * blind_s
        )
        return np.diag([va, vc, vy])


def world_covariance(body_cov: np.ndarray, yaw: float) -> np.ndarray:
    """Rotate a body-frame (3, 3) increment covariance to the world frame: R Σ Rᵀ
    (erratum 3), R = rotation by ``yaw`` [rad] on the (x, y) block."""
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return R @ body_cov @ R.T


def rigid_fit_2d(p_from: np.ndarray, p_to: np.ndarray) -> tuple[float, float, float]:
    """Least-squares rigid 2-D transform (dx, dy, dψ) with p_to ≈ R(dψ) p_from + (dx, dy).

    ``p_from``, ``p_to``: (N, ≥2) matching points [m], N ≥ 2 (closed-form 2-D Kabsch)."""
    a = np.asarray(p_from, float)[:, :2]
    b = np.asarray(p_to, float)[:, :2]
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    a0, b0 = a - ca, b - cb
    cross = float(np.dot(a0[:, 0], b0[:, 1]) - np.dot(a0[:, 1], b0[:, 0]))
    dot = float(np.vdot(a0, b0))
    dpsi = float(np.arctan2(cross, dot))
    c, s = np.cos(dpsi), np.sin(dpsi)
    return (float(cb[0] - (c * ca[0] - s * ca[1])), float(cb[1] - (s * ca[0] + c * ca[1])), dpsi)


@dataclass(frozen=True)
class OdometryStep:
    """One odometry increment in the previous body frame: ``dx_b``, ``dy_b`` [m], ``dyaw``
    [rad]; ``feet`` used; ``ok`` False when fewer than ``min_support_feet`` stayed down (then
    the increment is zero) or on the first frame; ``blind`` the former (the body moved
    unseen: ``DeadReckoningNoise.blind_var_m2_per_s``) and ``blind_s`` [s] the frame's
    duration then (0 without frame times); ``lifts`` 1 when a tripod lifted in this frame
    (a foot off the ground that was down: the load transfer of
    ``DeadReckoningNoise.along_var_per_lift``), else 0."""

    dx_b: float
    dy_b: float
    dyaw: float
    feet: int
    ok: bool
    blind: bool = False
    blind_s: float = 0.0
    lifts: int = 0


class LegOdometry:
    """Stateful support-feet odometry: feed frames, get body-frame increments.

    ``min_support_feet`` (≥ 2) feet must be in contact in both frames for a rigid fit."""

    def __init__(self, robot: SILO6, min_support_feet: int = 3) -> None:
        if min_support_feet < 2:
            raise ValueError(f"min_support_feet must be >= 2, got {min_support_feet}")
        self.robot = robot
        self.min_support_feet = min_support_feet
        self._feet: np.ndarray | None = None
        self._contact: np.ndarray | None = None
        self._lifted = np.zeros(6, bool)
        self._t: float | None = None

    def step(self, joint_angles: np.ndarray, contact: np.ndarray,
             t: float | None = None) -> OdometryStep:
        """Increment since the previous call from encoder angles (6, 3) [rad] and contacts
        (6,) at time ``t`` [s] (None: unknown, and a blind frame's ``blind_s`` is 0)."""
        feet = self.robot.forward_kinematics(np.asarray(joint_angles, float))
        contact = np.asarray(contact, bool)
        lifts = int(np.any(~contact & ~self._lifted))
        self._lifted = ~contact
        t_prev, self._t = self._t, t
        if self._feet is None or self._contact is None:
            self._feet, self._contact = feet, contact
            return OdometryStep(0.0, 0.0, 0.0, int(contact.sum()), False, lifts=lifts)
        both = contact & self._contact
        n = int(both.sum())
        if n < self.min_support_feet:
            blind_s = 0.0 if t is None or t_prev is None else max(0.0, t - t_prev)
            out = OdometryStep(0.0, 0.0, 0.0, n, False, blind=True, blind_s=blind_s,
                               lifts=lifts)
        else:
            # The support feet are world-fixed: previous body frame ← current body frame.
            dx, dy, dpsi = rigid_fit_2d(feet[both], self._feet[both])
            out = OdometryStep(dx, dy, dpsi, n, True, lifts=lifts)
        self._feet, self._contact = feet, contact
        return out


def compose(x: float, y: float, yaw: float, dx_b: float, dy_b: float) -> tuple[float, float]:
    """World position after moving (dx_b, dy_b) [m] in a body frame at heading ``yaw`` (eq. 6.2:
    the fixed-frame increments ΔX₁, ΔX₂)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return x + c * dx_b - s * dy_b, y + s * dx_b + c * dy_b


def sigma_xy(P: np.ndarray) -> float:
    """sqrt of the largest eigenvalue of the (2, 2) position block [m]."""
    a, b, d = P[0, 0], P[0, 1], P[1, 1]
    lam = 0.5 * (a + d) + np.sqrt(max(0.25 * (a - d) ** 2 + b * b, 0.0))
    return float(np.sqrt(max(lam, 0.0)))


@dataclass(frozen=True)
class OdometryConfig:
    """Odometry estimator parameters: initial pose (``x0``, ``y0`` [m], ``yaw0`` [rad]),
    ``min_support_feet``, the increment ``noise`` model."""

    x0: Annotated[float, Meta(description="initial x [m]")] = 0.0
    y0: Annotated[float, Meta(description="initial y [m]")] = 0.0
    yaw0: Annotated[float, Meta(description="initial yaw [rad]")] = 0.0
    min_support_feet: Annotated[int, Meta(ge=2, le=6, description=
                                "support feet an increment needs")] = 3
    noise: DeadReckoningNoise = field(default_factory=DeadReckoningNoise)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad parameter."""
        config.check(self, "odometry")
        self.noise.validate()


class OdometryLocalizer:
    """Pure leg odometry: position and heading both integrated from the support feet."""

    kind = "odometry"

    def __init__(self, robot: SILO6, config: OdometryConfig | None = None) -> None:
        self.config = config or OdometryConfig()
        self.config.validate()
        self.odometry = LegOdometry(robot, self.config.min_support_feet)
        self.x, self.y, self.yaw = self.config.x0, self.config.y0, self.config.yaw0
        self.P = np.zeros((3, 3))

    def update(self, frame: SensorFrame) -> PoseEstimate:
        """Integrate one frame's odometry increment; P grows with the body-frame noise."""
        st = self.odometry.step(frame.joint_angles, frame.contact, frame.t)
        self.x, self.y = compose(self.x, self.y, self.yaw, st.dx_b, st.dy_b)
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        F = np.array([[1, 0, -s * st.dx_b - c * st.dy_b], [0, 1, c * st.dx_b - s * st.dy_b],
                      [0, 0, 1]])
        Q = world_covariance(self.config.noise.body_covariance(st.dx_b, st.dy_b, st.dyaw,
                                                               st.lifts, st.blind_s), self.yaw)
        self.P = F @ self.P @ F.T + Q
        self.yaw = float((self.yaw + st.dyaw + np.pi) % (2 * np.pi) - np.pi)
        return PoseEstimate(frame.t, self.x, self.y, self.yaw, self.P.copy(),
                            sigma_xy=sigma_xy(self.P), support_feet=st.feet,
                            protection_level_m=protection_level(self.P[:2, :2], 1e-3),
                            alert_limit_m=ALERT_LIMIT_M)
