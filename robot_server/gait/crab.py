"""Lift-off planner (thesis 3.7) and body motion planner (3.8) of the crab gait.

Pure functions on body-frame foot positions; the state machine lives in ``free_gait``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot_server.gait.params import GaitParams
from robot_server.gait.stability import stability_margin, transfer_point_scalar
from robot_server.gait.transfer import kinematic_time
from robot_server.model import TRIPODS


def feet_velocity(points: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Body-frame velocity (..., 3) [m/s] of world-fixed points (..., 3) when the body moves
    with ``twist`` (vx, vy, vz, wx, wy, wz) [m/s, rad/s]: −(v + ω × p) (3.8, last paragraph)."""
    p = np.asarray(points, dtype=float)
    t0, t1, t2, wx, wy, wz = np.asarray(twist, dtype=float).tolist()
    if p.ndim == 2:
        # ω × p written out in plain floats (the gait calls this a few times per tick on
        # (6, 3) arrays, where numpy's per-call overhead dominates).
        rows = [(-(t0 + wy * z - wz * y), -(t1 + wz * x - wx * z), -(t2 + wx * y - wy * x))
                for x, y, z in p.tolist()]
        return np.array(rows, dtype=float).reshape(p.shape)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    out = np.empty(p.shape)
    out[..., 0] = -(t0 + wy * z - wz * y)
    out[..., 1] = -(t1 + wz * x - wx * z)
    out[..., 2] = -(t2 + wx * y - wy * x)
    return out


def vertical_speed(support: np.ndarray, params: GaitParams, height: float,
                   rise_band: tuple[float, float] | None = None) -> float:
    """V_BV = Kp_vv (H_m − Z_pm) [m/s] (eq. 3.18), Z_pm = mean height of the hip plane above
    the supporting feet ``support`` (K, 3) [m, body frame], H_m = ``height`` [m].

    ``rise_band`` (lo, hi) [m], when given, clamps the height error H_m − Z_pm: how far the
    body may rise (or sink, negative) so that the estimated ground under the work volumes
    stays within the legs' vertical reach (``FreeGait``'s terrain look-ahead; an addition to
    the thesis, whose constant H_m puts feet out of reach on 3 cm RMS rough ground)."""
    if not len(support):
        return 0.0
    zs = support[:, 2].tolist()
    # For K < 8 numpy's mean is this sequential sum (its pairwise blocks start at 8).
    z_pm = -(sum(zs) / len(zs)) if len(zs) < 8 else -float(np.mean(support[:, 2]))
    err = height - z_pm
    if rise_band is not None:
        lo, hi = rise_band
        err = min(max(err, lo), hi)
    return params.kp_vv * err


def levelling_rates(roll: float, pitch: float, params: GaitParams) -> tuple[float, float]:
    """Body roll/pitch rates (ω_x, ω_y) [rad/s] = (−Kp θ, −Kp φ) (eq. 3.19) from the
    inclinometer's roll θ and pitch φ [rad]."""
    return -params.kp_level * roll, -params.kp_level * pitch


def inside_volumes(points: np.ndarray, lo: np.ndarray, hi: np.ndarray, z_lo: np.ndarray,
                   z_hi: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """True (K,) where the feet (K, 3) lie inside their legs' work volumes (K bounds)."""
    p = np.asarray(points, dtype=float)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    return ((x >= lo[:, 0] - tol) & (x <= hi[:, 0] + tol) & (y >= lo[:, 1] - tol)
            & (y <= hi[:, 1] + tol) & (z >= z_lo - tol) & (z <= z_hi + tol))


def all_inside_volumes(points: np.ndarray | list, bounds: list[tuple[float, ...]],
                       tol: float = 1e-9, z_pad: float = 0.0) -> bool:
    """``inside_volumes(...).all()`` for few feet (K, 3), in plain floats: ``bounds`` per
    foot (x_lo, y_lo, x_hi, y_hi, z_lo, z_hi) [m] (see ``volume_bounds_list``), the vertical
    range widened by ``z_pad`` [m] on both sides."""
    pts = points if isinstance(points, list) else np.asarray(points, float).tolist()
    for (x, y, z), (x0, y0, x1, y1, z0, z1) in zip(pts, bounds, strict=True):
        if z_pad:
            z0, z1 = z0 - z_pad, z1 + z_pad
        if not (x0 - tol <= x <= x1 + tol and y0 - tol <= y <= y1 + tol
                and z0 - tol <= z <= z1 + tol):
            return False
    return True


def moves_inside_volumes(points: list, twist: np.ndarray, dt: float,
                         bounds: list[tuple[float, ...]], tol: float = 1e-9) -> bool:
    """True when world-fixed feet ``points`` [[x, y, z], ...] (K) [m, body frame] stay inside
    their work volumes (``bounds`` as in ``all_inside_volumes``) after ``dt`` [s] of body
    ``twist``: ``all_inside_volumes(p + feet_velocity(p, twist)·dt)`` in one plain-float pass
    (the same operations in the same order)."""
    t0, t1, t2, wx, wy, wz = np.asarray(twist, dtype=float).tolist()
    for (x, y, z), (x0, y0, x1, y1, z0, z1) in zip(points, bounds, strict=True):
        nx = x + -(t0 + wy * z - wz * y) * dt
        ny = y + -(t1 + wz * x - wx * z) * dt
        nz = z + -(t2 + wx * y - wy * x) * dt
        if not (x0 - tol <= nx <= x1 + tol and y0 - tol <= ny <= y1 + tol
                and z0 - tol <= nz <= z1 + tol):
            return False
    return True


def volume_bounds_list(lo: np.ndarray, hi: np.ndarray, z_lo: np.ndarray,
                       z_hi: np.ndarray) -> list[tuple[float, ...]]:
    """Per-foot work-volume bounds (x_lo, y_lo, x_hi, y_hi, z_lo, z_hi) [m] as plain floats
    for ``all_inside_volumes``."""
    return [(float(a[0]), float(a[1]), float(b[0]), float(b[1]), float(c), float(d))
            for a, b, c, d in zip(lo, hi, z_lo, z_hi, strict=True)]


_TRIPOD_IDX = tuple(np.array(t) for t in TRIPODS)


@dataclass(frozen=True)
class LiftDecision:
    """What the lift-off planner decided: ``tripod`` to lift (0/1) or None, and which
    ``condition`` fired (1 = L = 0, 2 = kinematic travel exhausted, 0 = spinning rule,
    -1 = blocked by the stability margin)."""

    tripod: int | None
    condition: int
    L: float = 0.0


def plan_lift(
    feet: np.ndarray, lo: np.ndarray, hi: np.ndarray, v: np.ndarray, omega: float,
    spin: bool, params: GaitParams, last: int | None = None, avoid: int | None = None,
    exhausted: bool = False,
) -> LiftDecision:
    """Lift-off planner (3.7), called while both tripods support.

    The tripod with the smaller kinematic travel lifts when (condition 1) the CoG reaches the
    start-of-transfer point of the other tripod, L(P_D, P_C, P_T, R_e) <= 0, or (condition 2)
    its own kinematic travel is used up — in both cases only if the other tripod alone keeps
    ME > ME_min. The spinning gait lifts at once the tripod that did not transfer ``last``
    (3.10.2: "a tripod starts its transfer when the other finishes"). If the tripod that should lift
    cannot (the other's ME too small) but the other can, that one lifts instead, so the robot
    never locks itself in place. ``avoid``: a tripod whose last transfer found no foothold
    and went back down on its lift-off footholds; when it is the one to lift, the other lifts
    instead if the first alone keeps ME > ME_min (its feet take another stance, from which
    the first may find footholds: a middle foot beside a zone had none on its side for a
    sideways walk, and the same tripod lifted again and again). ``feet`` (6, 3) body frame;
    ``lo``/``hi`` (6, 2) walls.
    """
    kin = kinematic_time(feet[:, :2], lo, hi, v, omega, params)
    kin_l = kin.tolist()
    k_trip = [min(kin_l[i] for i in t) for t in TRIPODS]
    me_other = [stability_margin(feet[_TRIPOD_IDX[1 - i]]) for i in (0, 1)]
    x = 1 if k_trip[1] < k_trip[0] else 0  # np.argmin: the first of equal minima
    speed = float(np.hypot(*v))
    if (spin or speed < 1e-9) and last is not None:
        x = 1 - int(last)
    if spin or speed < 1e-9:
        fire, cond, ell = True, 0, 0.0
    else:
        r_e = speed * params.transfer_time
        ell = transfer_point_scalar(feet[list(TRIPODS[1 - x])],
                                    (float(v[0]) / speed, float(v[1]) / speed), r_e)[0]
        cond1 = ell <= 0.0
        cond2 = k_trip[x] <= 0.0 or exhausted
        fire, cond = cond1 or cond2, (1 if cond1 else 2)
    if not fire:
        return LiftDecision(None, 0, ell)
    if x == avoid and me_other[1 - x] > params.me_min:
        return LiftDecision(1 - x, cond, ell)
    if me_other[x] > params.me_min:
        return LiftDecision(x, cond, ell)
    if (min(k_trip) <= 0.0 or exhausted) and me_other[1 - x] > params.me_min:
        return LiftDecision(1 - x, cond, ell)
    return LiftDecision(None, -1, ell)
