"""Turning gaits (SPEC §2, thesis 3.10): which rules apply and where the turn centre is.

The circular gait (3.10.1) keeps the crab gait's rules with angular quantities; in this
package every travel is a time times a rate (see ``transfer``), so the circular gait needs no
separate formulas: the ground flow is a rotation about the turn centre, landing points F'
follow that circle, and the kinematic travel is measured along it (C_G = ψ − ρ_1, eq. 3.27).
Stability along the curved CoG path uses the path tangent at the CoG (for the 1 m radii of
tracking, the arc over R_e ≈ 0.2 m departs from its tangent by R_e²/8r ≈ 5 mm).

Tight turns (radius below ``GaitParams.min_turn_radius``) and pure rotations use the spinning
gait (3.10.2): its lift rule is "a tripod starts its transfer when the other finishes".
"""

from __future__ import annotations

import numpy as np

from robot_server.gait.params import GaitParams
from robot_server.gait.transfer import is_straight
from robot_server.gait.types import GaitCommand, GaitMode


def commanded_twist(command: GaitCommand) -> tuple[np.ndarray, float]:
    """Horizontal body twist asked for: v (2,) [m/s] = speed·(cos α, sin α) and yaw rate ω
    [rad/s] (3.8 items 1, 2, 5). The spinning gait ignores the speed."""
    if command.mode == GaitMode.SPIN:
        return np.zeros(2), float(command.yaw_rate)
    a = command.crab_angle
    return command.speed * np.array([np.cos(a), np.sin(a)]), float(command.yaw_rate)


def uses_spin_rules(v: np.ndarray, omega: float, mode: GaitMode, params: GaitParams) -> bool:
    """True when the spinning gait's rules apply: SPIN mode, or a turn whose radius
    |v|/|ω| is below ``min_turn_radius`` (3.10.2), or rotation without translation."""
    speed = float(np.hypot(*v))
    if mode == GaitMode.SPIN:
        return True
    if speed > 1e-9 and is_straight(v, omega):
        return False
    return speed < params.min_turn_radius * abs(omega)


def turn_centre(v: np.ndarray, omega: float) -> np.ndarray | None:
    """Turn centre (2,) [m, body frame] of twist (v, ω): the point with zero velocity,
    c = (−v_y/ω, v_x/ω); None for a straight motion."""
    if is_straight(v, omega):
        return None
    return np.array([-v[1] / omega, v[0] / omega])


def leg_motion_directions(
    points: np.ndarray, v: np.ndarray, omega: float, fallback: float
) -> np.ndarray:
    """Per point (K, 2) the angle [rad] of the body's motion over the ground there,
    v + ω × p: the direction in which a new foothold should lie ahead of the leg (the crab
    angle of ``model.candidate_footholds``). ``fallback`` where that motion is zero."""
    p = np.asarray(points, dtype=float)[..., :2]
    m = np.asarray(v, float)[:2] + omega * np.stack([-p[..., 1], p[..., 0]], -1)
    ang = np.arctan2(m[..., 1], m[..., 0])
    return np.where(np.hypot(m[..., 0], m[..., 1]) > 1e-12, ang, fallback)
