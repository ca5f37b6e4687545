"""Foothold search (SPEC §2, thesis 3.9): all N_D × N_C × N_T candidate triples at once.

For the crab and circular gaits a triple (F_D, F_C, F_T) of phase-2 end points is valid when
the six conditions hold (R_e = V_CH·t_e, V_CH the path speed):

1. no landing point F' is forbidden (eq. 3.20; F' is the ground point that will be under F
   when phase 2 ends, following the ground's path — a circle when turning, 3.10.1);
2. L(F, R_e) < C_S − R_T2(F) (eq. 3.21);
3. C(F) > L(F, R_e) + R_e (eq. 3.22);
4. L(F, R_e) > R_3 (eq. 3.23);
5. ME_t(F, R_e) > ME_min (eq. 3.24);
6. R(F) < R_e (eq. 3.25);

and the best maximises Ev = C(F) + k_ev·ME_t(F, R_e) (eq. 3.26).

Erratum (eq. 3.21): the thesis writes C(F_D, F_C, F_T) on the right, but its text explains the
term as the kinematic travel of the *supporting* tripod, which shrinks by R_T2 while the
transferring legs move; with C(F) the condition would be implied by condition 3. Here C_S is
the supporting tripod's kinematic travel at search time.

The spinning gait (3.10.2, also used for turns tighter than ``GaitParams.min_turn_radius``)
uses its four conditions: (1) not forbidden along the circular ground path, (2) ME of the new
tripod > ME_min, (3) its angular kinematic travel C_G > ρ_e, (4) body rotation during the
transfer < ρ_e; cost C_G + k_ev·ME.

When no triple satisfies all conditions (speeds the work volumes cannot sustain, dense
forbidden zones) the search falls back, in order, to triples that keep (level 1) conditions
1 and 5 with C(F) > 0, then (level 2) condition 1 and a new tripod with ME > ME_min. The body
motion planner's speed gating (3.8) keeps the robot safe on such footholds; ``level`` reports
which set was used. No triple at all: ``index`` is None.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from robot_server.gait.params import GaitParams
from robot_server.gait.stability import tripod_margin, transfer_points
from robot_server.gait.transfer import TIME_CAP, ground_flow, kinematic_time, phase2_time

ForbiddenFn = Callable[[np.ndarray], np.ndarray]
"""Maps body-frame ground points (..., 2) [m] to True where a foot must not land."""


@dataclass(frozen=True)
class SearchInput:
    """One foothold search for a tripod in transfer (legs ordered D, C, T).

    - ``candidates``: per leg an (N_i, 3) array of phase-2 end points F [m, body frame]
      (z = estimated ground + H_3/2); for a ``fixed`` leg (already landed) one row: its foot.
    - ``p1`` (3, 3): the lifted feet P_1 (end of phase 1) [m, body frame].
    - ``fixed`` (3,) bool: legs that keep their foothold (after a failed touchdown of another).
    - ``lo``, ``hi`` (3, 2): the legs' work-volume walls [m].
    - ``v`` (2,) [m/s], ``omega`` [rad/s]: the body's planned horizontal twist.
    - ``support_c`` [m]: kinematic travel C_S of the supporting tripod (eq. 3.21).
    - ``spin``: use the spinning-gait conditions.
    """

    candidates: tuple[np.ndarray, np.ndarray, np.ndarray]
    p1: np.ndarray
    fixed: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    v: np.ndarray
    omega: float
    support_c: float
    spin: bool = False


@dataclass(frozen=True)
class FootholdChoice:
    """Result of a search. ``index`` (i_D, i_C, i_T) into the candidates, or None.

    ``level`` 0 = all conditions, 1/2 = fallbacks (module docstring), -1 = nothing found.
    ``t_t2`` [s] phase-2 time of the triple; ``margin`` ME_t (or ME when spinning) [m];
    ``L`` [m]; ``kinematic`` C [m] (C_G [rad] when spinning); ``ev`` cost; ``n_valid`` number
    of triples satisfying all conditions; ``landing`` (3, 2) the landing points F' [m, body
    frame at search time].
    """

    index: tuple[int, int, int] | None
    level: int
    t_t2: float = 0.0
    margin: float = -np.inf
    L: float = 0.0
    kinematic: float = 0.0
    ev: float = -np.inf
    n_valid: int = 0
    landing: np.ndarray | None = None


def search_footholds(
    problem: SearchInput, params: GaitParams, forbidden: ForbiddenFn
) -> FootholdChoice:
    """Evaluate every candidate triple with numpy (no loop over triples) and return the best
    (eqs. 3.20–3.26, or the spinning rules). ``forbidden`` is called on (N_i, 3N, 2) arrays."""
    cand = [np.asarray(c, dtype=float).reshape(-1, 3) for c in problem.candidates]
    sizes = [len(c) for c in cand]
    fixed = np.asarray(problem.fixed, bool)
    v = np.asarray(problem.v, dtype=float)[:2]
    w = float(problem.omega)
    speed = float(np.hypot(*v))
    t2 = [np.zeros(n) if fixed[i] else phase2_time(problem.p1[i], cand[i], params)
          for i, n in enumerate(sizes)]
    shp = tuple(sizes)
    g = [t2[0][:, None, None], t2[1][None, :, None], t2[2][None, None, :]]
    t0, t1, t2b = np.broadcast_arrays(*g)
    t_t2 = np.maximum(np.maximum(t0, t1), t2b)

    # Condition 1 (eq. 3.20): F' depends on the triple only through t_T2, which is one of the
    # legs' own phase-2 times, so each candidate is tested at the 3N possible t_T2 values.
    all_t = np.concatenate(t2)
    ii, jj, kk = np.ix_(*(np.arange(n) for n in sizes))
    src = np.where((t0 >= t1) & (t0 >= t2b), ii,
                   np.where(t1 >= t2b, sizes[0] + jj, sizes[0] + sizes[1] + kk))
    forb = np.zeros(shp, bool)
    idx = (ii, jj, kk)
    for leg in range(3):
        if fixed[leg]:
            continue
        land = ground_flow(cand[leg][:, None, :2], v, w, -all_t[None, :])  # (N_i, 3N, 2)
        f_leg = np.asarray(forbidden(land), bool)
        forb |= f_leg[idx[leg], src]

    # Feet at the end of phase 2 (CoG at the origin then); fixed feet drift with the ground.
    tri = np.empty(shp + (3, 2))
    for leg in range(3):
        if fixed[leg]:
            tri[..., leg, :] = ground_flow(cand[leg][0, :2], v, w, t_t2)
        else:
            tri[..., leg, :] = np.expand_dims(cand[leg][:, :2], tuple(a for a in range(3)
                                                                       if a != leg))
    kin_t = []
    for leg in range(3):
        k = kinematic_time(cand[leg][:, :2], problem.lo[leg], problem.hi[leg], v, w, params)
        kin_t.append(k)
    kt = [kin_t[0][:, None, None], kin_t[1][None, :, None], kin_t[2][None, None, :]]
    kt = [k - t_t2 if fixed[i] else k for i, k in enumerate(np.broadcast_arrays(*kt))]
    kin = np.minimum(np.minimum(kt[0], kt[1]), kt[2])  # [s], min of eq. 3.16

    flat_tri = tri.reshape(-1, 3, 2)
    if problem.spin or speed < 1e-9:
        rate = abs(w)
        c_g = rate * kin  # C_G [rad] (eq. 3.27)
        me = tripod_margin(flat_tri).reshape(shp)
        if rate > 1e-9:
            rho_e = rate * params.transfer_time
            g3 = c_g > rho_e
            g4 = rate * (params.t1 + t_t2 + params.t3) < rho_e
        else:
            g3 = g4 = np.ones(shp, bool)
        ok1 = ~forb
        levels = [ok1 & (me > params.me_min) & g3 & g4, ok1 & (me > params.me_min)]
        ev = c_g + params.k_ev * me
        margin, ell, kin_out = me, np.zeros(shp), c_g
    else:
        r_e = speed * params.transfer_time
        tp = transfer_points(flat_tri, v / speed, r_e)
        me_t = tp.margin.reshape(shp)
        ell = tp.L.reshape(shp)
        c_f = speed * kin
        r_t2 = speed * t_t2
        r_3 = speed * params.t3
        r_tot = speed * (params.t1 + t_t2 + params.t3)
        ok1 = ~forb
        c2 = ell < problem.support_c - r_t2
        c3 = c_f > ell + r_e
        c4 = ell > r_3
        c5 = me_t > params.me_min
        c6 = r_tot < r_e
        me_static = tripod_margin(flat_tri).reshape(shp)
        levels = [ok1 & c2 & c3 & c4 & c5 & c6, ok1 & c5 & (c_f > 0),
                  ok1 & (me_static > params.me_min)]
        ev = c_f + params.k_ev * me_t
        margin, kin_out = me_t, c_f

    n_valid = int(levels[0].sum())
    for level, mask in enumerate(levels):
        if not mask.any():
            continue
        score = np.where(mask, ev, -np.inf)
        best = int(np.argmax(score))
        i, j, k = (int(x) for x in np.unravel_index(best, shp))
        t_best = float(t_t2[i, j, k])
        landing = np.array([
            ground_flow(cand[leg][(i, j, k)[leg], :2], v, w, -t_best) if not fixed[leg]
            else cand[leg][0, :2] for leg in range(3)
        ])
        return FootholdChoice(
            index=(i, j, k), level=level, t_t2=t_best, margin=float(margin[i, j, k]),
            L=float(ell[i, j, k]), kinematic=float(min(kin_out[i, j, k], TIME_CAP)),
            ev=float(ev[i, j, k]), n_valid=n_valid, landing=landing,
        )
    return FootholdChoice(index=None, level=-1, n_valid=0)


# ---------------------------------------------------------------- reference (tests, bench)
def _scalar_transfer(tri: Sequence[Sequence[float]], a: tuple[float, float], r_e: float,
                     ) -> tuple[float, float]:
    """(L, ME_t) of one tripod by plain Python: the 1-D max-min of Def. 3.2 (see
    ``stability.transfer_points``)."""
    d, c, t = tri
    area2 = (c[0] - d[0]) * (t[1] - d[1]) - (c[1] - d[1]) * (t[0] - d[0])
    if abs(area2) <= 1e-12:
        return 0.0, -math.inf
    sgn = 1.0 if area2 >= 0 else -1.0
    lines = []
    for p, q in ((d, c), (c, t), (t, d)):
        ex, ey = q[0] - p[0], q[1] - p[1]
        n = math.hypot(ex, ey)
        nx, ny = -sgn * ey / n, sgn * ex / n
        lines.append((nx * (0.0 - p[0]) + ny * (0.0 - p[1]), nx * a[0] + ny * a[1]))
    best_v, best_s, cap = math.inf, 0.0, math.inf
    for ci, ki in lines:
        if abs(ki) <= 1e-12:
            cap = min(cap, ci)
            continue
        if ki <= 0:
            continue
        for cj, kj in lines:
            if kj >= -1e-12:
                continue
            s = (cj + kj * r_e - ci) / (ki - kj)
            val = ci + ki * s
            if val < best_v:
                best_v, best_s = val, s
    return best_s, min(best_v, cap)


def search_footholds_loop(
    problem: SearchInput, params: GaitParams, forbidden: ForbiddenFn
) -> FootholdChoice:
    """Reference implementation of ``search_footholds``: one Python iteration per triple with
    scalar arithmetic (used only by the tests and the benchmark). Same result."""
    cand = [np.asarray(c, dtype=float).reshape(-1, 3) for c in problem.candidates]
    fixed = [bool(x) for x in problem.fixed]
    v = np.asarray(problem.v, dtype=float)[:2]
    w = float(problem.omega)
    speed = math.hypot(v[0], v[1])
    spin = problem.spin or speed < 1e-9
    t2 = [[0.0] * len(c) if fixed[i] else
          [float(x) for x in phase2_time(problem.p1[i], c, params)] for i, c in enumerate(cand)]
    kin_t = [[float(x) for x in kinematic_time(cand[i][:, :2], problem.lo[i], problem.hi[i],
                                                 v, w, params)] for i in range(3)]
    a = (v[0] / speed, v[1] / speed) if speed > 0 else (1.0, 0.0)
    best: list[tuple[float, tuple[int, int, int], float, float, float, float]] = []
    n_levels = 2 if spin else 3
    best = [(-math.inf, (-1, -1, -1), 0.0, 0.0, 0.0, 0.0)] * n_levels
    n_valid = 0
    for i in range(len(cand[0])):
        for j in range(len(cand[1])):
            for k in range(len(cand[2])):
                ijk = (i, j, k)
                t_t2 = max(t2[0][i], t2[1][j], t2[2][k])
                tri, kin, moving = [], math.inf, []
                for leg in range(3):
                    row = cand[leg][ijk[leg]]
                    if fixed[leg]:
                        tri.append(tuple(ground_flow(row[:2], v, w, t_t2)))
                        kin = min(kin, kin_t[leg][ijk[leg]] - t_t2)
                    else:
                        tri.append((float(row[0]), float(row[1])))
                        kin = min(kin, kin_t[leg][ijk[leg]])
                        moving.append(ground_flow(row[:2], v, w, -t_t2))
                ok1 = not (moving and bool(np.any(forbidden(np.array(moving)))))
                if spin:
                    rate = abs(w)
                    me = _scalar_margin(tri)
                    c_g = rate * kin
                    if rate > 1e-9:
                        rho_e = rate * params.transfer_time
                        g34 = c_g > rho_e and rate * (params.t1 + t_t2 + params.t3) < rho_e
                    else:
                        g34 = True
                    ev = c_g + params.k_ev * me
                    masks = [ok1 and me > params.me_min and g34, ok1 and me > params.me_min]
                    rec = (ev, ijk, t_t2, me, 0.0, c_g)
                else:
                    r_e = speed * params.transfer_time
                    ell, me_t = _scalar_transfer(tri, a, r_e)
                    c_f = speed * kin
                    c2 = ell < problem.support_c - speed * t_t2
                    c3 = c_f > ell + r_e
                    c4 = ell > speed * params.t3
                    c5 = me_t > params.me_min
                    c6 = speed * (params.t1 + t_t2 + params.t3) < r_e
                    ev = c_f + params.k_ev * me_t
                    masks = [ok1 and c2 and c3 and c4 and c5 and c6, ok1 and c5 and c_f > 0,
                             ok1 and _scalar_margin(tri) > params.me_min]
                    rec = (ev, ijk, t_t2, me_t, ell, c_f)
                n_valid += masks[0]
                for lv, m in enumerate(masks):
                    if m and rec[0] > best[lv][0]:
                        best[lv] = rec
    for lv, rec in enumerate(best):
        if rec[1][0] >= 0:
            ev, ijk, t_t2, margin, ell, kin_out = rec
            landing = np.array([
                ground_flow(cand[leg][ijk[leg], :2], v, w, -t_t2) if not fixed[leg]
                else cand[leg][0, :2] for leg in range(3)
            ])
            return FootholdChoice(index=ijk, level=lv, t_t2=t_t2, margin=margin, L=ell,
                                  kinematic=min(kin_out, TIME_CAP), ev=ev, n_valid=n_valid,
                                  landing=landing)
    return FootholdChoice(index=None, level=-1, n_valid=0)


def _scalar_margin(tri: Sequence[Sequence[float]]) -> float:
    """ME [m] of one tripod for the CoG at the origin (plain Python)."""
    d, c, t = tri
    area2 = (c[0] - d[0]) * (t[1] - d[1]) - (c[1] - d[1]) * (t[0] - d[0])
    if abs(area2) <= 1e-12:
        return -math.inf
    sgn = 1.0 if area2 >= 0 else -1.0
    out = math.inf
    for p, q in ((d, c), (c, t), (t, d)):
        ex, ey = q[0] - p[0], q[1] - p[1]
        n = math.hypot(ex, ey)
        out = min(out, (-sgn * ey * (0.0 - p[0]) + sgn * ex * (0.0 - p[1])) / n)
    return out
