"""Transfer magnitudes and ground motion seen from the body (SPEC §2, thesis 3.6).

The body moves with a horizontal twist (v, ω): linear velocity v (2,) [m/s] and yaw rate ω
[rad/s], body frame. A point fixed on the ground then moves in the body frame with velocity
−(v + ω × p); for ω ≠ 0 it circles the turn centre c = (−v_y/ω, v_x/ω). Every "distance the
body travels" of the thesis (R_1, R_2, R_3, R_e, C) is here a time multiplied by the path speed
|v| (crab and circular gaits) or by |ω| (angular quantities of the turning gaits, 3.10), so
one set of functions serves the three gaits:

- R_1 = V_CH·H_1/V_1 (eq. 3.9), R_2(F) = V_CH·t_2(F) (eq. 3.11), R_3 = V_CH·H_3/V_3
  (eq. 3.12), R_T2 = max R_2 over the tripod (eq. 3.13), R = R_1 + R_T2 + R_3 (eq. 3.14);
- C(P) = ξ − R_1 (eq. 3.15), with ξ measured along the ground flow (a circular arc when
  turning: ψ − ρ_1 of eq. 3.27), C of a triple = min (eq. 3.16), of the robot = min over the
  supporting legs (eq. 3.17).
"""

from __future__ import annotations

import math

import numpy as np

from robot_server.gait.params import GaitParams
from robot_server.model import SILO6

TIME_CAP = 1.0e3
"""[s] stand-in for "never" (no motion, or a circle that stays inside the volume), so that
margins stay finite."""

_EPS_W = 1e-9
"""[rad/s] yaw rates below this are a straight translation."""

MAX_TURN_RADIUS = 1.0e3
"""[m] turns wider than this are a straight translation. Over a 0.4 m stroke such an arc
departs from its chord by s²/8r < 0.02 mm, while the circle formulas about a centre
kilometres away lose precision (arccos near ±1): a tracker's residual yaw rate of 1e-8 rad/s
at 0.05 m/s (r = 5000 km) made every foot look outside its volume and stalled the gait."""


def is_straight(v: np.ndarray, omega: float) -> bool:
    """True when the twist (v (2,) [m/s], ω [rad/s]) is treated as a straight translation:
    |ω| below 1e-9 rad/s, or a turn radius |v|/|ω| above ``MAX_TURN_RADIUS``."""
    w = abs(float(omega))
    if w < _EPS_W:
        return True
    return float(np.hypot(float(v[0]), float(v[1]))) > MAX_TURN_RADIUS * w


def work_volume_bounds(robot: SILO6) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-leg work-volume walls: ``lo``, ``hi`` (6, 2) [m] horizontal, ``z_lo``, ``z_hi`` (6,)."""
    lo = np.array([[wv.x_range[0], wv.y_range[0]] for wv in robot.work_volumes])
    hi = np.array([[wv.x_range[1], wv.y_range[1]] for wv in robot.work_volumes])
    z_lo = np.array([wv.z_min for wv in robot.work_volumes])
    z_hi = np.array([wv.z_max for wv in robot.work_volumes])
    return lo, hi, z_lo, z_hi


def ground_velocity(points: np.ndarray, v: np.ndarray, omega: float) -> np.ndarray:
    """Velocity (..., 2) [m/s] in the body frame of ground points ``points`` (..., 2):
    −(v + ω × p)."""
    p = np.asarray(points, dtype=float)[..., :2]
    return -(np.asarray(v, dtype=float)[:2] + omega * np.stack([-p[..., 1], p[..., 0]], -1))


def ground_flow(
    points: np.ndarray, v: np.ndarray, omega: float, t: np.ndarray | float
) -> np.ndarray:
    """Where ground points now at ``points`` (..., 2) [m, body frame] will be after ``t`` [s]
    (scalar or broadcastable to (...)) of body twist (v, ω). Negative t looks back: the ground
    point that will be under F after t is ``ground_flow(F, v, ω, -t)`` (eq. 3.20's F')."""
    p = np.asarray(points, dtype=float)[..., :2]
    v = np.asarray(v, dtype=float)[:2]
    t = np.asarray(t, dtype=float)
    if is_straight(v, omega):
        return p - v * t[..., None]
    c = np.array([-v[1] / omega, v[0] / omega])
    q = p - c
    ang = -omega * t
    ca, sa = np.cos(ang), np.sin(ang)
    return c + np.stack([ca * q[..., 0] - sa * q[..., 1], sa * q[..., 0] + ca * q[..., 1]], -1)


def time_to_wall(
    points: np.ndarray, lo: np.ndarray, hi: np.ndarray, v: np.ndarray, omega: float
) -> np.ndarray:
    """Time [s] until ground points ``points`` (..., 2) leave the box [lo, hi] (..., 2) [m]
    while the body moves with twist (v, ω); 0 for points already outside, ``TIME_CAP`` for
    points that never leave. ξ of eq. 3.15 is this times the path speed."""
    p = np.asarray(points, dtype=float)[..., :2]
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.asarray(v, dtype=float)[:2]
    straight = is_straight(v, omega)
    if p.ndim == 2 and lo.shape == p.shape and hi.shape == p.shape and len(p) <= 16:
        return (_time_to_wall_straight_rows(p, lo, hi, v) if straight
                else _time_to_wall_turning_rows(p, lo, hi, v, float(omega)))
    inside = np.all((p >= lo - 1e-12) & (p <= hi + 1e-12), axis=-1)
    if straight:
        # Per axis the ground moves at −v: the wall ahead of that motion is hit first.
        t = np.full(p.shape[:-1], TIME_CAP)
        for axis in (0, 1):
            u = -float(v[axis])
            if u > 1e-15:
                t = np.minimum(t, (hi[..., axis] - p[..., axis]) / u)
            elif u < -1e-15:
                t = np.minimum(t, (lo[..., axis] - p[..., axis]) / u)
        return np.where(inside, np.maximum(t, 0.0), 0.0)
    # Circle about the turn centre c; angle(θ) = φ + σθ with θ = |ω| t, σ = −sign ω.
    c = np.array([-v[1] / omega, v[0] / omega])
    q = p - c
    r = np.hypot(q[..., 0], q[..., 1])
    phi = np.arctan2(q[..., 1], q[..., 0])
    sigma = -np.sign(omega)
    two_pi = 2 * np.pi
    safe_r = np.where(r > 1e-12, r, 1.0)[..., None]
    # The four walls at once: x = lo_x, hi_x at angles ±arccos, y = lo_y, hi_y at arcsin and
    # π − arcsin (all eight roots stacked on the last axis).
    lo_b, hi_b = np.broadcast_to(lo, p.shape), np.broadcast_to(hi, p.shape)
    ux = (np.stack([lo_b[..., 0], hi_b[..., 0]], -1) - c[0]) / safe_r
    uy = (np.stack([lo_b[..., 1], hi_b[..., 1]], -1) - c[1]) / safe_r
    ax = np.arccos(np.clip(ux, -1.0, 1.0))
    ay = np.arcsin(np.clip(uy, -1.0, 1.0))
    roots = np.concatenate([ax, -ax, ay, np.pi - ay], axis=-1)
    okx, oky = np.abs(ux) <= 1.0, np.abs(uy) <= 1.0
    ok = np.concatenate([okx, okx, oky, oky], axis=-1) & (r > 1e-12)[..., None]
    th = np.mod(sigma * (roots - phi[..., None]), two_pi)
    th = np.where(th < 1e-12, two_pi, th)
    psi = np.where(ok, th, np.inf).min(axis=-1)
    # A point on a wall and moving outwards leaves at once: probe 1e-7 m along its circle
    # (a fixed time step would carry slow, far-out points metres away).
    probe = ground_flow(p, v, omega, 1e-7 / (abs(omega) * np.maximum(r, 1e-6)))
    leaving = ~np.all((probe >= lo - 1e-15) & (probe <= hi + 1e-15), axis=-1)
    psi = np.where(inside & ~leaving, psi, 0.0)
    return np.minimum(psi / abs(omega), TIME_CAP)


def _in_box(px: float, py: float, x0: float, y0: float, x1: float, y1: float,
            eps: float) -> bool:
    """(px, py) inside the box [x0, x1] × [y0, y1] grown by ``eps`` (the array version's
    ``(p >= lo − eps) & (p <= hi + eps)``, in plain floats)."""
    return x0 - eps <= px <= x1 + eps and y0 - eps <= py <= y1 + eps


def _time_to_wall_straight_rows(
    p: np.ndarray, lo: np.ndarray, hi: np.ndarray, v: np.ndarray
) -> np.ndarray:
    """``time_to_wall`` for a straight translation and a few points (K, 2) with their own
    boxes (K, 2), in plain floats (the same IEEE operations as the array version, which the
    gait otherwise pays numpy's per-call overhead for several times per tick)."""
    ux, uy = -float(v[0]), -float(v[1])
    out = []
    for (px, py), (x0, y0), (x1, y1) in zip(p.tolist(), lo.tolist(), hi.tolist(), strict=True):
        if not _in_box(px, py, x0, y0, x1, y1, 1e-12):
            out.append(0.0)
            continue
        t = TIME_CAP
        if ux > 1e-15:
            t = min(t, (x1 - px) / ux)
        elif ux < -1e-15:
            t = min(t, (x0 - px) / ux)
        if uy > 1e-15:
            t = min(t, (y1 - py) / uy)
        elif uy < -1e-15:
            t = min(t, (y0 - py) / uy)
        out.append(t if t > 0.0 else 0.0)
    return np.array(out, dtype=float)


def _time_to_wall_turning_rows(
    p: np.ndarray, lo: np.ndarray, hi: np.ndarray, v: np.ndarray, omega: float
) -> np.ndarray:
    """``time_to_wall`` for a turn and a few points (K, 2) with their own boxes (K, 2), in
    plain floats: the array version's roots, probe and cap, point by point (the gait asks
    for a handful of feet several times per tick, and numpy's per-call overhead on the
    eight-root stack cost more than the arithmetic)."""
    vx, vy = float(v[0]), float(v[1])
    cx, cy = -vy / omega, vx / omega
    sigma = -1.0 if omega > 0 else 1.0
    w = abs(omega)
    two_pi = 2 * math.pi
    out = []
    for (px, py), (x0, y0), (x1, y1) in zip(p.tolist(), lo.tolist(), hi.tolist(), strict=True):
        if not _in_box(px, py, x0, y0, x1, y1, 1e-12):
            out.append(0.0)
            continue
        qx, qy = px - cx, py - cy
        r = math.hypot(qx, qy)
        psi = math.inf
        if r > 1e-12:
            phi = math.atan2(qy, qx)
            roots = []
            for wall in (x0, x1):
                u = (wall - cx) / r
                if abs(u) <= 1.0:
                    a = math.acos(u)
                    roots += (a, -a)
            for wall in (y0, y1):
                u = (wall - cy) / r
                if abs(u) <= 1.0:
                    a = math.asin(u)
                    roots += (a, math.pi - a)
            for root in roots:
                th = (sigma * (root - phi)) % two_pi
                psi = min(psi, two_pi if th < 1e-12 else th)
        # The probe 1e-7 m along the circle: a point on a wall moving outwards leaves at once.
        ang = -omega * (1e-7 / (w * max(r, 1e-6)))
        ca, sa = math.cos(ang), math.sin(ang)
        fx, fy = cx + ca * qx - sa * qy, cy + sa * qx + ca * qy
        if not _in_box(fx, fy, x0, y0, x1, y1, 1e-15):
            psi = 0.0
        out.append(min(psi / w, TIME_CAP))
    return np.array(out, dtype=float)


def kinematic_time(
    points: np.ndarray, lo: np.ndarray, hi: np.ndarray, v: np.ndarray, omega: float,
    params: GaitParams,
) -> np.ndarray:
    """Kinematic travel as a time [s]: time to the wall minus the phase-1 time H_1/V_1, i.e.
    C(P)/V_CH of eq. 3.15 (or C_G(P)/|ω| of eq. 3.27). Shape (...)."""
    return time_to_wall(points, lo, hi, v, omega) - params.t1


def phase2_time(p1: np.ndarray, f: np.ndarray, params: GaitParams) -> np.ndarray:
    """Phase-2 duration t_2 [s] from the lifted point P_1 (..., 3) to F (..., 3): the body
    frame move at V_2 horizontally (eq. 3.10/3.11: R_2 = V_CH·t_2), or V_1 vertically when the
    height change takes longer."""
    d = np.asarray(f, float) - np.asarray(p1, float)
    horiz = np.hypot(d[..., 0], d[..., 1]) / params.move_speed
    return np.maximum(horiz, np.abs(d[..., 2]) / params.lift_speed)


def transfer_travel(speed: float, t_t2: np.ndarray | float, params: GaitParams) -> np.ndarray:
    """R = R_1 + R_T2 + R_3 [m] (eq. 3.14) for path speed ``speed`` [m/s] and the tripod's
    phase-2 time t_T2 [s] (R_T2 = V_CH·t_T2, eq. 3.13)."""
    return speed * (params.t1 + np.asarray(t_t2, float) + params.t3)
