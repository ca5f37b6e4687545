"""Static stability (SPEC §2, thesis Def. 2.8–2.12, 3.1–3.4, Appendix D).

All points are horizontal projections in the body frame [m]; the CoG is the body origin
unless given. Tripods are ordered (P_D, P_C, P_T) = front, centre, rear foot as in
``model.TRIPODS``. Functions over tripods are vectorized: ``tripods`` has shape (M, 3, 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_EPS_SLOPE = 1e-12
"""Below this |d distance / d path| an edge counts as parallel to the path."""


# ---------------------------------------------------------------- support polygon, ME, MEL
# The support polygon has at most six vertices and is evaluated several times per control
# tick: plain Python floats beat numpy's per-call overhead by an order of magnitude here.
def _hull(points: np.ndarray) -> list[tuple[float, float]]:
    """Convex hull of the horizontal projections, counter-clockwise (monotone chain)."""
    pts = sorted(set(map(tuple, np.asarray(points, dtype=float)[:, :2].tolist())))
    if len(pts) < 3:
        return pts

    def half(seq: list[tuple[float, float]]) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for q in seq:
            while len(out) >= 2:
                (ax, ay), (bx, by) = out[-2], out[-1]
                if (bx - ax) * (q[1] - ay) - (by - ay) * (q[0] - ax) > 1e-15:
                    break
                out.pop()
            out.append(q)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return lower[:-1] + upper[:-1]


def _halfplanes(hull: list[tuple[float, float]]) -> list[tuple[float, float, float]]:
    """(n_x, n_y, c) per edge of the CCW ``hull``: inward unit normal n and offset c, so that
    n·p − c is the signed distance of p to the edge line (positive inside)."""
    out = []
    for i, (ax, ay) in enumerate(hull):
        bx, by = hull[(i + 1) % len(hull)]
        ex, ey = bx - ax, by - ay
        length = math.hypot(ex, ey)
        nx, ny = -ey / length, ex / length
        out.append((nx, ny, nx * ax + ny * ay))
    return out


def support_polygon(points: np.ndarray) -> np.ndarray:
    """Convex hull (H, 2) [m], counter-clockwise, of the supporting feet ``points`` (K, >=2)
    (Def. 2.8: the horizontal projection of the supporting feet). Collinear points on the hull
    are dropped; fewer than 3 distinct points give a degenerate hull (H < 3)."""
    return np.array(_hull(points), dtype=float).reshape(-1, 2)


def _cog(cog: np.ndarray | None) -> tuple[float, float]:
    return (0.0, 0.0) if cog is None else (float(cog[0]), float(cog[1]))


def _me(planes: list[tuple[float, float, float]], cx: float, cy: float) -> float:
    return min(nx * cx + ny * cy - c for nx, ny, c in planes)


def _mel(planes: list[tuple[float, float, float]], cx: float, cy: float, ax: float,
         ay: float) -> float:
    t_hi, t_lo = math.inf, -math.inf
    for nx, ny, c in planes:
        d0 = nx * cx + ny * cy - c  # signed distance at the CoG
        k = nx * ax + ny * ay  # its rate along the direction
        if k < -_EPS_SLOPE:
            t_hi = min(t_hi, -d0 / k)  # exits ahead
        elif k > _EPS_SLOPE:
            t_lo = max(t_lo, -d0 / k)  # exits behind
    return min(t_hi, -t_lo)


def stability_margin(points: np.ndarray, cog: np.ndarray | None = None) -> float:
    """Stability margin ME [m] (Def. 2.9): smallest distance from the CoG projection to the
    edges of the support polygon of ``points`` (K, >=2); negative when the CoG is outside.
    Fewer than three non-collinear feet give ``-inf`` (no support area)."""
    hull = _hull(points)
    if len(hull) < 3:
        return -np.inf
    return _me(_halfplanes(hull), *_cog(cog))


def longitudinal_margin(
    points: np.ndarray, direction: np.ndarray, cog: np.ndarray | None = None
) -> float:
    """Longitudinal stability margin MEL [m] (Def. 2.12): the smaller of the distances from
    the CoG to the support-polygon boundary, forward and backward along the unit
    ``direction`` (2,). Negative when the CoG is outside; ``-inf`` without a support area."""
    return support_margins(points, direction, cog)[1]


def support_margins(
    points: np.ndarray, direction: np.ndarray, cog: np.ndarray | None = None
) -> tuple[float, float]:
    """(ME, MEL) [m] of the support polygon of ``points`` (K, >=2) — ``stability_margin`` and
    ``longitudinal_margin`` from one hull; (−inf, −inf) without a support area."""
    hull = _hull(points)
    if len(hull) < 3:
        return -np.inf, -np.inf
    planes = _halfplanes(hull)
    cx, cy = _cog(cog)
    ax, ay = float(direction[0]), float(direction[1])
    n = math.hypot(ax, ay)
    return _me(planes, cx, cy), _mel(planes, cx, cy, ax / n, ay / n)


def transfer_point_scalar(
    tripod: np.ndarray, direction: tuple[float, float], r_e: float
) -> tuple[float, float]:
    """(L, ME_t) [m] of one tripod (3, >=2) for the unit path ``direction`` and R_e ``r_e``
    [m] (Def. 3.2–3.4, the same 1-D max-min as ``transfer_points``) with plain Python floats:
    the lift-off planner evaluates it every control tick."""
    (dx, dy), (cx, cy), (tx, ty) = (tuple(map(float, q[:2])) for q in tripod)
    area2 = (cx - dx) * (ty - dy) - (cy - dy) * (tx - dx)
    if abs(area2) <= 1e-12:
        return 0.0, -math.inf
    sgn = 1.0 if area2 >= 0 else -1.0
    ax, ay = float(direction[0]), float(direction[1])
    lines = []
    for (px, py), (qx, qy) in (((dx, dy), (cx, cy)), ((cx, cy), (tx, ty)), ((tx, ty), (dx, dy))):
        ex, ey = qx - px, qy - py
        n = math.hypot(ex, ey)
        nx, ny = -sgn * ey / n, sgn * ex / n
        lines.append((-(nx * px + ny * py), nx * ax + ny * ay))
    best_v, best_s, cap = math.inf, 0.0, math.inf
    for ci, ki in lines:
        if abs(ki) <= _EPS_SLOPE:
            cap = min(cap, ci)
            continue
        if ki <= 0:
            continue
        for cj, kj in lines:
            if kj >= -_EPS_SLOPE:
                continue
            s = (cj + kj * r_e - ci) / (ki - kj)
            val = ci + ki * s
            if val < best_v:
                best_v, best_s = val, s
    return best_s, min(best_v, cap)


# ---------------------------------------------------------------- tripods, vectorized
def tripod_edges(tripods: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edges of the tripods (M, 3, 2): front D–C, rear C–T and side T–D.

    Returns ``(normals, vertex, area2)``: inward unit normals (M, 3, 2), a point on each edge
    (M, 3, 2) and twice the signed triangle area (M,). Degenerate triangles get zero normals.
    """
    t = np.asarray(tripods, dtype=float)[..., :2]
    d, c, r = t[..., 0, :], t[..., 1, :], t[..., 2, :]
    start = np.stack([d, c, r], axis=-2)
    e = np.stack([c - d, r - c, d - r], axis=-2)
    area2 = (c - d)[..., 0] * (r - d)[..., 1] - (c - d)[..., 1] * (r - d)[..., 0]
    length = np.linalg.norm(e, axis=-1)
    ok = (np.abs(area2) > 1e-12) & (length.min(axis=-1) > 1e-12)
    sign = np.where(area2 >= 0, 1.0, -1.0)[..., None]
    safe_len = np.where(length > 1e-12, length, 1.0)
    left = np.stack([-e[..., 1], e[..., 0]], axis=-1) / safe_len[..., None]
    normals = np.where(ok[..., None, None], sign[..., None] * left, 0.0)
    return normals, start, area2


def tripod_margin(tripods: np.ndarray, cog: np.ndarray | None = None) -> np.ndarray:
    """ME [m] (Def. 2.9) of each tripod (M, 3, 2) for the CoG ``cog`` (2,) or (M, 2)
    (default origin); negative outside; ``-inf`` for degenerate (collinear) tripods."""
    n, v, area2 = tripod_edges(tripods)
    c = np.zeros(2) if cog is None else np.asarray(cog, dtype=float)
    d = np.einsum("...ei,...ei->...e", n, c[..., None, :] - v)
    return np.where(np.abs(area2) > 1e-12, d.min(axis=-1), -np.inf)


@dataclass(frozen=True)
class TransferPoints:
    """Start/end-of-transfer points for M tripods (Def. 3.2–3.4), body frame [m].

    - ``s_start`` (M,): signed path coordinate of I; ``L`` (eq. 3.5) = ``s_start`` — the
      distance the body must still travel before the transfer should start. The thesis's L
      (D.13) is unsigned; here negative means I is already behind the CoG (lift late), which
      conditions 3.21–3.23 need to tell apart.
    - ``start`` I (M, 2), ``end`` T (M, 2) = I + R_e·a.
    - ``margin`` ME_t (M,) (eqs. 3.6/3.7): stability margin at I and at T.
    - ``valid`` (M,): False for degenerate tripods (then margin = −inf, L = 0).
    """

    s_start: np.ndarray
    start: np.ndarray
    end: np.ndarray
    margin: np.ndarray
    valid: np.ndarray

    @property
    def L(self) -> np.ndarray:  # noqa: N802 - the thesis's symbol
        return self.s_start


def _edge_lines(
    tripods: np.ndarray, direction: np.ndarray, cog: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Signed distances to the three edges along the path p(s) = cog + s·a, as lines
    c_e + k_e·s: returns (c (M,3), k (M,3), a (M,2), cog (M,2) or (2,))."""
    n, v, area2 = tripod_edges(tripods)
    a = np.asarray(direction, dtype=float)[..., :2]
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    a = np.broadcast_to(a, n.shape[:-2] + (2,))
    c0 = np.zeros(2) if cog is None else np.asarray(cog, dtype=float)
    c = np.einsum("...ei,...ei->...e", n, c0[..., None, :] - v)
    k = np.einsum("...ei,...i->...e", n, a)
    return c, k, a, c0


def transfer_points_appendix_d(
    tripods: np.ndarray, direction: np.ndarray, r_e: np.ndarray | float,
    cog: np.ndarray | None = None,
) -> TransferPoints:
    """I, T, L, ME_t of Def. 3.2 exactly as Appendix D poses them: the CoG moves along the
    path through ``cog`` with unit ``direction`` a (2,) or (M, 2); dist(I, P_C P_T) =
    dist(T, P_D P_C) and |I T| = ``r_e`` R_e [m] (scalar or (M,)).

    Appendix D parameterizes the path by its slope m (D.1, D.2), which fails for vertical
    paths; here I = cog + s·a, T = cog + (s + R_e)·a. Then D.7 reads
    |c_r + k_r s| = |c_f + k_f (s + R_e)| (K_1..K_6 of D.8 become the inward unit normals'
    offsets c and rates k), and the quadratic D.11 in T factors into the two roots
    s_T − s_I = ±R_e. Taking T ahead of I (the body moves along +a) and both distances on the
    inside of the tripod (the signs of D.9/D.10 that keep the CoG in the polygon) leaves the
    single root of (k_r − k_f)·s = c_f + k_f R_e − c_r — no square root, defined whenever the
    path is not parallel to both edges (k_r ≠ k_f; the case K_3 = 0 of D.10 is then fine).
    Tripods where that fails are marked invalid. This is the pair the thesis means for
    forward walking; ``transfer_points`` generalises it to any crab angle.
    """
    c, k, a, c0 = _edge_lines(tripods, direction, cog)
    r_e = np.broadcast_to(np.asarray(r_e, dtype=float), c.shape[:-1])
    cf, kf, cr, kr = c[..., 0], k[..., 0], c[..., 1], k[..., 1]
    den = kr - kf
    ok = np.abs(den) > _EPS_SLOPE
    s = np.where(ok, (cf + kf * r_e - cr) / np.where(ok, den, 1.0), 0.0)
    margin = np.where(ok, cr + kr * s, -np.inf)
    return _points(s, margin, ok & np.isfinite(margin), a, c0, r_e)


def transfer_points(
    tripods: np.ndarray, direction: np.ndarray, r_e: np.ndarray | float,
    cog: np.ndarray | None = None,
) -> TransferPoints:
    """I, T, L and ME_t (Def. 3.2–3.4, Appendix D) for tripods (M, 3, 2), for any crab angle.

    Def. 3.2 places the transfer [I, T] on the path so that the margin at its start (to the
    rear edge P_C P_T) equals the margin at its end (to the front edge P_D P_C): the best
    worst-case margin over the transfer. Along the path p(s) = cog + s·a the margin
    m(s) = min_e (c_e + k_e s) is concave, so the transfer's worst margin is
    g(s) = min(m(s), m(s + R_e)); its maximum is the 1-D linear programme
    max_s min over {c_e + k_e s : k_e > 0} ∪ {c_f + k_f (s + R_e) : k_f < 0}, whose value is
    the smallest crossing of a rising edge taken at I with a falling edge taken at T (each
    crossing is Appendix D's D.9 with the roles of the edges given by the motion). For
    forward walking the rising edge is C–T and the falling one D–C: exactly
    ``transfer_points_appendix_d``. Sideways or backwards the side edge T–D or the swapped
    pair take over, and edges parallel to the path (k_e = 0) cap the margin at c_e.
    ``r_e`` = 0 gives the point of maximum margin on the path.
    """
    c, k, a, c0 = _edge_lines(tripods, direction, cog)
    r_e = np.broadcast_to(np.asarray(r_e, dtype=float), c.shape[:-1])
    rise = k > _EPS_SLOPE
    fall = k < -_EPS_SLOPE
    # Crossing of rising edge i (at I) with falling edge j (at T = I + R_e a), all 3x3 pairs.
    ci, ki = c[..., :, None], k[..., :, None]
    cj, kj = c[..., None, :] + k[..., None, :] * r_e[..., None, None], k[..., None, :]
    pair = rise[..., :, None] & fall[..., None, :]
    den = np.where(pair, ki - kj, 1.0)
    s_pair = (cj - ci) / den
    v_pair = np.where(pair, ci + ki * s_pair, np.inf)
    flat = v_pair.reshape(v_pair.shape[:-2] + (9,))
    best = np.argmin(flat, axis=-1)
    margin = np.take_along_axis(flat, best[..., None], axis=-1)[..., 0]
    s = np.take_along_axis(s_pair.reshape(flat.shape), best[..., None], axis=-1)[..., 0]
    # Edges parallel to the path: constant distance, an upper bound on the margin.
    par = ~(rise | fall)
    cap = np.where(par, c, np.inf).min(axis=-1)
    margin = np.minimum(margin, cap)
    _, _, area2 = tripod_edges(tripods)
    valid = np.isfinite(margin) & (np.abs(area2) > 1e-12)
    s = np.where(valid, s, 0.0)
    margin = np.where(valid, margin, -np.inf)
    return _points(s, margin, valid, a, c0, r_e)


def _points(
    s: np.ndarray, margin: np.ndarray, valid: np.ndarray, a: np.ndarray, c0: np.ndarray,
    r_e: np.ndarray,
) -> TransferPoints:
    start = c0 + s[..., None] * a
    end = start + r_e[..., None] * a
    return TransferPoints(s_start=s, start=start, end=end, margin=margin, valid=valid)
