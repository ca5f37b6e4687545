"""Local detours around forbidden zones on a straight segment (issue 13): shift the body
sideways so that every leg's landing region passes clear of the zones, walk past them, come
back to the line.

Frame: the segment's own — ``u`` along it from its start, ``v`` to its left [m]. A detour is
an offset profile: from ``u0`` the body ramps to the lateral offset ``d`` over ``ramp`` (at
most ``max_ramp_angle`` to the line: the arm sweeps ahead of the body, and a shallow crab keeps
the feet on the strip it sweeps — ``scanning.sweep_lead``), holds ``d`` past the zones to
``u1``, and ramps back. ``plan_detour`` searches the smallest ``d`` whose legs clear every zone
(each leg's landing region swept along the profile, grown by the zones' safety radii), tried
in order of size, either side; pure, vectorized over sample poses.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from protocol.messages import ForbiddenZone
from robot_server.model import SILO6

MAX_RAMP_ANGLE = math.radians(12.0)
"""Steepest ramp to the line [rad]: the sweep-lead gate lets the middle feet drift sideways
by (x_line − x_foot)·tan α ≤ the sweep's half width − their lateral reach: ≈ 14° for SILO6.
That bound holds for ground the neighbouring lane swept; a ramp towards ground nobody swept
leaves the middle feet nothing to land on (the arm sweeps ahead of the body, not beside it),
so ``TrackedMission`` takes a detour only towards swept ground (issue 13)."""
OFFSETS_M = tuple(round(0.04 * k, 2) for k in range(1, 11))
"""Lateral offsets tried [m] (0.04 … 0.40; both sides each): at most 0.40 m, within the
0.56 m the neighbouring lanes' sweeps overlap by (1.31 m swept, 0.75 m apart), so the
detoured strip is swept by the next lane."""
CLEARANCE_M = 0.01
"""[m] kept between a leg's landing region and a zone's safety disc (placement error)."""


@dataclass(frozen=True)
class Detour:
    """A detour on a segment: ramp out from ``u0`` to offset ``d`` at ``u0 + ramp``, hold to
    ``u1``, ramp back to the line at ``u1 + ramp`` [m, segment frame]. ``zones`` the ids of
    the zones it avoids."""

    u0: float
    d: float
    u1: float
    ramp: float
    zones: tuple[str, ...]

    def offset(self, u: np.ndarray) -> np.ndarray:
        """The body's lateral offset [m] at along-positions ``u`` (K,)."""
        u = np.asarray(u, float)
        up = np.clip((u - self.u0) / max(self.ramp, 1e-9), 0.0, 1.0)
        down = np.clip((self.u1 + self.ramp - u) / max(self.ramp, 1e-9), 0.0, 1.0)
        return self.d * np.minimum(up, down)

    def waypoints(self) -> list[tuple[float, float]]:
        """(u, v) of the profile's corners."""
        return [(self.u0, 0.0), (self.u0 + self.ramp, self.d), (self.u1, self.d),
                (self.u1 + self.ramp, 0.0)]


def leg_boxes(robot: SILO6) -> np.ndarray:
    """(6, 4) per leg its landing box in the body frame: x0, x1, y0, y1 [m] (the work volume
    grown by the foot radius)."""
    r = robot.foot_radius
    return np.array([[wv.x_range[0] - r, wv.x_range[1] + r, wv.y_range[0] - r,
                      wv.y_range[1] + r] for wv in robot.work_volumes])


def conflicts(zones_uv: np.ndarray, radii: np.ndarray, boxes: np.ndarray, u: np.ndarray,
              v: np.ndarray) -> np.ndarray:
    """(Z,) bool: zone z (centre ``zones_uv`` (Z, 2), clearance radius ``radii`` (Z,)) meets
    a leg's landing box (``boxes`` (L, 4), body frame) with the body at any of the poses
    (``u`` (K,), ``v`` (K,)) heading along the segment."""
    if not len(zones_uv) or not len(u):
        return np.zeros(len(zones_uv), bool)
    # Boxes in the segment frame at every pose: (K, L, 4).
    bx0 = u[:, None] + boxes[None, :, 0]
    bx1 = u[:, None] + boxes[None, :, 1]
    by0 = v[:, None] + boxes[None, :, 2]
    by1 = v[:, None] + boxes[None, :, 3]
    zu, zv = zones_uv[:, 0][:, None, None], zones_uv[:, 1][:, None, None]
    dx = np.maximum(np.maximum(bx0[None] - zu, zu - bx1[None]), 0.0)
    dy = np.maximum(np.maximum(by0[None] - zv, zv - by1[None]), 0.0)
    return np.any(dx * dx + dy * dy < radii[:, None, None] ** 2, axis=(1, 2))


def plan_detour(zones: Sequence[ForbiddenZone], start: tuple[float, float],
                end: tuple[float, float], u_now: float, robot: SILO6, *,
                u_min: float = 0.0, look_m: float = 2.0, offsets: Sequence[float] = OFFSETS_M,
                max_ramp_angle: float = MAX_RAMP_ANGLE, clearance_m: float = CLEARANCE_M,
                sides: Sequence[int] = (1, -1), step_m: float = 0.02) -> Detour | None:
    """The smallest detour that takes the legs clear of ``zones`` on the segment ``start`` →
    ``end`` [m, world] for the body now at along-position ``u_now`` [m]; None when no offset
    works (or nothing blocks within ``look_m`` ahead). The ramp may start behind the body (it
    walks back along its own swept track first) but not before ``u_min``; ``sides`` the
    offsets' signs tried, in order (left = +1)."""
    p0, p1 = np.asarray(start, float), np.asarray(end, float)
    t = p1 - p0
    length = float(np.hypot(*t))
    if length <= 1e-9:
        return None
    t /= length
    n = np.array([-t[1], t[0]])
    if not len(zones):
        return None
    c = np.array([[z.x, z.y] for z in zones]) - p0
    uv = np.column_stack([c @ t, c @ n])
    radii = np.array([z.safety_radius for z in zones]) + clearance_m
    boxes = leg_boxes(robot)
    front, rear = float(boxes[:, 1].max()), float(boxes[:, 0].min())
    ahead = np.arange(u_now, min(u_now + look_m, length) + step_m, step_m)
    hit = conflicts(uv, radii, boxes, ahead, np.zeros(len(ahead)))
    if not hit.any():
        return None
    near = uv[hit]
    u_first = float(np.min(near[:, 0] - radii[hit])) - front  # the front feet reach them
    u_last = float(np.max(near[:, 0] + radii[hit])) - rear  # the rear feet have passed
    ids = tuple(z.id for z, h in zip(zones, hit, strict=True) if h)
    for d in offsets:
        ramp = d / math.tan(max_ramp_angle)
        u0 = max(min(u_first - ramp, u_now), u_min)
        u1 = max(u_last, u0 + ramp)
        for side in sides:
            det = Detour(u0, side * d, u1, ramp, ids)
            u = np.arange(u0, min(u1 + ramp + front - rear, length + front) + step_m, step_m)
            if not conflicts(uv, radii, boxes, u, det.offset(u)).any():
                return det
    return None


def segment_to_world(start: tuple[float, float], end: tuple[float, float], u: np.ndarray,
                     v: np.ndarray) -> np.ndarray:
    """Points (K, 2) [m, world] at along-positions ``u`` (K,) and left offsets ``v`` (K,)
    [m] in the frame of the segment ``start`` → ``end``."""
    p0, p1 = np.asarray(start, float), np.asarray(end, float)
    t = (p1 - p0) / float(np.hypot(*(p1 - p0)))
    n = np.array([-t[1], t[0]])
    return p0 + np.asarray(u, float)[:, None] * t + np.asarray(v, float)[:, None] * n


def to_world(det: Detour, start: tuple[float, float], end: tuple[float, float]
             ) -> list[tuple[float, float]]:
    """The detour's corner points [m, world] on the segment ``start`` → ``end``."""
    u, v = np.array(det.waypoints()).T
    return [tuple(map(float, q)) for q in segment_to_world(start, end, u, v)]
