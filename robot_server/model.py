"""SILO6 geometry and leg kinematics (SPEC §1, thesis Appendix B).

This module is the single source of truth for the robot's dimensions: the gait, the
kinematic simulator and the generated MuJoCo model all read them from here.

Conventions (see docs/conventions.md):
- Body frame: origin at the geometric centre of the body (= CoG, SPEC §2), x forward,
  y left, z up, on the plane of the hip (coxa) joints. SI units.
- Legs are numbered as in thesis Fig. 2.5a: odd on the left, even on the right, front to
  back: 1 FL, 2 FR, 3 ML, 4 MR, 5 RL, 6 RR. Arrays indexed by leg use index ``leg - 1``.
- A *foot point* is the lowest point of the hemispherical foot (the point that touches flat
  ground); IK accounts for the foot radius.
- Joint angles per leg: q1 coxa yaw about the body z axis (0 = leg pointing straight out
  from its side), q2 femur pitch (positive = femur raised), q3 tibia pitch relative to the
  femur (negative = knee above the foot, the insect configuration).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

LEG_NAMES: tuple[str, ...] = ("FL", "FR", "ML", "MR", "RL", "RR")
"""Leg names, index ``leg - 1`` (thesis numbering 1..6). Used in code, MJCF, messages, db."""

TRIPOD_1: tuple[int, ...] = (0, 3, 4)
"""Tripod 1 = legs {1, 4, 5} = FL, MR, RL (0-based indices), ordered front, centre, rear."""
TRIPOD_2: tuple[int, ...] = (1, 2, 5)
"""Tripod 2 = legs {2, 3, 6} = FR, ML, RR (0-based indices), ordered front, centre, rear."""
TRIPODS: tuple[tuple[int, ...], tuple[int, ...]] = (TRIPOD_1, TRIPOD_2)


class Leg(IntEnum):
    """0-based leg index with the thesis's names."""

    FL = 0
    FR = 1
    ML = 2
    MR = 3
    RL = 4
    RR = 5


@dataclass(frozen=True)
class WorkVolume:
    """A leg's work volume (SPEC §2, thesis 3.5): a box in the body frame.

    Bounded by two horizontal planes ``z_min``/``z_max`` and four vertical walls, centred at
    ``center_xy`` with half extents ``half_x`` (along the body) and ``half_y`` (across).
    All in metres, body frame. It lies inside the reachable set of the leg (checked by
    ``SILO6.check_work_volumes`` and the tests).
    """

    center_xy: tuple[float, float]
    half_x: float
    half_y: float
    z_min: float
    z_max: float

    @property
    def x_range(self) -> tuple[float, float]:
        return (self.center_xy[0] - self.half_x, self.center_xy[0] + self.half_x)

    @property
    def y_range(self) -> tuple[float, float]:
        return (self.center_xy[1] - self.half_y, self.center_xy[1] + self.half_y)

    def contains(self, p: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """True where the points ``p`` (..., 3) [m, body frame] are inside the volume."""
        p = np.asarray(p, dtype=float)
        return (
            self.contains_xy(p, tol)
            & (p[..., 2] >= self.z_min - tol)
            & (p[..., 2] <= self.z_max + tol)
        )

    def contains_xy(self, p: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """True where the horizontal projection of ``p`` (..., >=2) is inside the walls."""
        p = np.asarray(p, dtype=float)
        (x0, x1), (y0, y1) = self.x_range, self.y_range
        return (
            (p[..., 0] >= x0 - tol)
            & (p[..., 0] <= x1 + tol)
            & (p[..., 1] >= y0 - tol)
            & (p[..., 1] <= y1 + tol)
        )

    def travel_to_wall(self, p: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """Distance ξ a point can move along the unit ``direction`` (2,) before it leaves the
        walls (used for the kinematic travel, eq. 3.15). ``p`` is (..., >=2); points already
        outside give 0."""
        p = np.asarray(p, dtype=float)[..., :2]
        d = np.asarray(direction, dtype=float)[:2]
        lo = np.array([self.x_range[0], self.y_range[0]])
        hi = np.array([self.x_range[1], self.y_range[1]])
        with np.errstate(divide="ignore", invalid="ignore"):
            t_hi = np.where(d > 1e-12, (hi - p) / d, np.inf)
            t_lo = np.where(d < -1e-12, (lo - p) / d, np.inf)
        t = np.minimum(t_hi, t_lo).min(axis=-1)
        return np.maximum(t, 0.0)


@dataclass(frozen=True)
class LegGeometry:
    """One leg: hip (coxa joint) position and mounting yaw in the body frame, link lengths."""

    name: str
    hip: tuple[float, float, float]
    mount_yaw: float
    """Direction [rad] the leg points at q1 = 0 (+π/2 left side, −π/2 right side)."""


@dataclass(frozen=True)
class SILO6:
    """SILO6 parameters (SPEC §1). Lengths [m], masses [kg], inertias [kg m²], speeds [m/s]."""

    coxa_length: float = 0.094
    femur_length: float = 0.250
    tibia_length: float = 0.250
    coxa_mass: float = 1.0
    femur_mass: float = 0.5
    tibia_mass: float = 0.6
    foot_radius: float = 0.025

    body_length: float = 0.88
    body_width_ends: float = 0.20
    body_width_centre: float = 0.45
    body_height: float = 0.26
    body_mass: float = 44.34
    body_inertia: tuple[float, float, float] = (0.99, 3.11, 0.99)

    hip_x_ends: float = 0.36
    """Longitudinal position of the front/rear hips [m] (assumed; not given in the thesis)."""
    middle_leg_offset: float = 0.125
    """Middle legs are mounted this much further out than front/rear legs (SPEC §1)."""

    standing_height: float = 0.30
    """Nominal height of the hip plane above the ground H_m [m] (eq. 3.18)."""

    # Work volumes (thesis Fig. 3.4): boxes placed inside the reachable set.
    wv_center_x_ends: float = 0.42
    wv_center_y_ends: float = 0.38
    wv_center_y_middle: float = 0.50
    wv_half_x: float = 0.18
    wv_half_y: float = 0.06
    wv_z_min: float = -0.38
    wv_z_max: float = -0.18

    # Joint limits [rad] (assumed from the mechanism's reach).
    q1_limits: tuple[float, float] = (-1.2, 1.2)
    q2_limits: tuple[float, float] = (-1.2, 1.5)
    q3_limits: tuple[float, float] = (-2.8, 0.0)

    nominal_body_speed: float = 0.050
    foot_speed_transfer: float = 0.140
    control_period: float = 0.1

    legs: tuple[LegGeometry, ...] = field(init=False)
    work_volumes: tuple[WorkVolume, ...] = field(init=False)

    def __post_init__(self) -> None:
        half_end = self.body_width_ends / 2
        y_mid = half_end + self.middle_leg_offset
        xe = self.hip_x_ends
        hips = (
            (xe, half_end),
            (xe, -half_end),
            (0.0, y_mid),
            (0.0, -y_mid),
            (-xe, half_end),
            (-xe, -half_end),
        )
        legs = tuple(
            LegGeometry(name, (hx, hy, 0.0), np.pi / 2 if hy > 0 else -np.pi / 2)
            for name, (hx, hy) in zip(LEG_NAMES, hips, strict=True)
        )
        cx, cy, cym = self.wv_center_x_ends, self.wv_center_y_ends, self.wv_center_y_middle
        centres = ((cx, cy), (cx, -cy), (0.0, cym), (0.0, -cym), (-cx, cy), (-cx, -cy))
        wvs = tuple(
            WorkVolume(c, self.wv_half_x, self.wv_half_y, self.wv_z_min, self.wv_z_max)
            for c in centres
        )
        object.__setattr__(self, "legs", legs)
        object.__setattr__(self, "work_volumes", wvs)
        # Cached per-leg arrays for FK/IK, which run several times per control tick (the
        # ``hips``/``mount_yaws`` properties build fresh arrays for callers).
        hips_arr = np.array([leg.hip for leg in legs])
        yaws = np.array([leg.mount_yaw for leg in legs])
        object.__setattr__(self, "_hips_arr", hips_arr)
        object.__setattr__(self, "_hips_cols", tuple(hips_arr[:, k].copy() for k in range(3)))
        object.__setattr__(self, "_yaws_arr", yaws)
        object.__setattr__(self, "_q_lo", np.array([self.q1_limits[0], self.q2_limits[0],
                                                    self.q3_limits[0]]))
        object.__setattr__(self, "_q_hi", np.array([self.q1_limits[1], self.q2_limits[1],
                                                    self.q3_limits[1]]))

    # ------------------------------------------------------------------ derived geometry
    @property
    def total_mass(self) -> float:
        return self.body_mass + 6 * (self.coxa_mass + self.femur_mass + self.tibia_mass)

    @property
    def hips(self) -> np.ndarray:
        """(6, 3) hip positions [m], body frame."""
        return np.array([leg.hip for leg in self.legs])

    @property
    def mount_yaws(self) -> np.ndarray:
        """(6,) mounting yaw of each leg [rad]."""
        return np.array([leg.mount_yaw for leg in self.legs])

    def nominal_feet(self, height: float | None = None) -> np.ndarray:
        """(6, 3) foot points at the centre of each work volume with the body at ``height``
        above flat ground [m], body frame."""
        h = self.standing_height if height is None else height
        return np.array([[*wv.center_xy, -h] for wv in self.work_volumes])

    # ------------------------------------------------------------------ kinematics
    def forward_kinematics(self, q: np.ndarray) -> np.ndarray:
        """Foot points (..., 6, 3) [m, body frame] from joint angles ``q`` (..., 6, 3) [rad]."""
        q = np.asarray(q, dtype=float)
        q2 = q[..., 1]
        q23 = q2 + q[..., 2]
        r = self.coxa_length + self.femur_length * np.cos(q2) + self.tibia_length * np.cos(q23)
        z = self.femur_length * np.sin(q2) + self.tibia_length * np.sin(q23)
        phi = self._yaws_arr + q[..., 0]
        hx, hy, hz = self._hips_cols
        out = np.empty(q.shape[:-1] + (3,))
        out[..., 0] = hx + r * np.cos(phi)
        out[..., 1] = hy + r * np.sin(phi)
        out[..., 2] = hz + z - self.foot_radius
        return out

    def inverse_kinematics(self, feet: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles (..., 6, 3) [rad] that put the foot points at ``feet`` (..., 6, 3)
        [m, body frame], knee-up (insect) solution.

        Returns ``(q, reachable)`` where ``reachable`` (..., 6) is False for targets outside
        the leg's reach or joint limits; those are clamped to the nearest reachable
        configuration so a caller always gets finite angles.
        """
        feet = np.asarray(feet, dtype=float)
        hx, hy, hz = self._hips_cols
        rel_x, rel_y = feet[..., 0] - hx, feet[..., 1] - hy
        rel_z = (feet[..., 2] - hz) + self.foot_radius
        yaw = np.arctan2(rel_y, rel_x) - self._yaws_arr
        # Wrapped to (-pi, pi]; equal to np.angle(np.exp(1j * yaw)) without the complex detour.
        q1 = np.arctan2(np.sin(yaw), np.cos(yaw))
        r = np.hypot(rel_x, rel_y) - self.coxa_length
        l2, l3 = self.femur_length, self.tibia_length
        d2 = r**2 + rel_z**2
        cos_q3 = (d2 - l2**2 - l3**2) / (2 * l2 * l3)
        reach_ok = np.abs(cos_q3) <= 1.0
        # np.minimum/np.maximum: np.clip's Python wrapper costs more than the clip itself here.
        q3 = -np.arccos(np.minimum(np.maximum(cos_q3, -1.0), 1.0))
        q2 = np.arctan2(rel_z, r) - np.arctan2(l3 * np.sin(q3), l2 + l3 * np.cos(q3))
        q = np.empty(feet.shape)
        q[..., 0], q[..., 1], q[..., 2] = q1, q2, q3
        lo, hi = self._q_lo, self._q_hi
        limits_ok = np.all((q >= lo - 1e-9) & (q <= hi + 1e-9), axis=-1)
        np.maximum(q, lo, out=q)
        np.minimum(q, hi, out=q)
        return q, reach_ok & limits_ok

    def check_work_volumes(self, samples: int = 5) -> list[str]:
        """Problems found when sampling every work volume on a grid (corners included):
        points the leg cannot reach or that violate joint limits. Empty list = all good."""
        problems: list[str] = []
        s = np.linspace(0.0, 1.0, samples)
        for i, wv in enumerate(self.work_volumes):
            (x0, x1), (y0, y1) = wv.x_range, wv.y_range
            gx, gy, gz = np.meshgrid(
                x0 + s * (x1 - x0), y0 + s * (y1 - y0), wv.z_min + s * (wv.z_max - wv.z_min)
            )
            pts = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=-1)
            feet = np.repeat(self.nominal_feet()[None], len(pts), axis=0)
            feet[:, i] = pts
            _, ok = self.inverse_kinematics(feet)
            bad = pts[~ok[:, i]]
            if len(bad):
                problems.append(f"{LEG_NAMES[i]}: {len(bad)} unreachable points, e.g. {bad[0]}")
        return problems


def candidate_footholds(
    robot: SILO6, leg: int, crab_angle: float, n: int = 15
) -> np.ndarray:
    """Candidate footholds (n, 2) [m, body frame, horizontal] for ``leg`` (0-based) when the
    body moves at ``crab_angle`` [rad] (SPEC §2, thesis 3.9 and Fig. 3.7).

    The thesis uses N = 15 points per leg, with different subsets for forward (α ≈ 0) and
    backward (α ≈ π) walking: the points lie in the half of the work volume that is ahead
    along the motion, so a landed foot has kinematic travel left. For a general crab angle
    the same pattern is laid out along the motion direction and clipped to the walls.
    The pattern is a grid of ``n_along × n_across`` points with n_along·n_across ≈ n
    (5 × 3 for n = 15); other n use the nearest grid of the same aspect.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    wv = robot.work_volumes[leg]
    n_across = max(1, int(round(np.sqrt(n * 3 / 5))))
    n_along = max(1, int(np.ceil(n / n_across)))
    a = np.array([np.cos(crab_angle), np.sin(crab_angle)])
    b = np.array([-a[1], a[0]])
    c = np.asarray(wv.center_xy)
    # Extent of the box along a and across it (support function of the rectangle).
    ext_a = abs(a[0]) * wv.half_x + abs(a[1]) * wv.half_y
    ext_b = abs(b[0]) * wv.half_x + abs(b[1]) * wv.half_y
    along = np.linspace(-0.25 * ext_a, 0.95 * ext_a, n_along)
    across = np.linspace(-0.8 * ext_b, 0.8 * ext_b, n_across) if n_across > 1 else np.zeros(1)
    ga, gb = np.meshgrid(along, across, indexing="ij")
    pts = c + ga.reshape(-1, 1) * a + gb.reshape(-1, 1) * b
    lo = np.array([wv.x_range[0], wv.y_range[0]]) + 1e-6
    hi = np.array([wv.x_range[1], wv.y_range[1]]) - 1e-6
    pts = np.clip(pts, lo, hi)
    return pts[:n]
