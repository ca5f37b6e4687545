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
transfer < ρ_e; cost C_G + k_ev·ME. Its fallbacks: (level 1) conditions 1–2 with C_G > 0,
(level 2) conditions 1–2 — a new tripod with no travel left would be chosen to lift again
at once and the other tripod would never get its turn.

When no triple satisfies all conditions (speeds the work volumes cannot sustain, dense
forbidden zones) the search falls back, in order, to triples that keep (level 1) conditions
1 and 5 with C(F) > 0, then (level 2) condition 1 and a new tripod with ME > ME_min. The body
motion planner's speed gating (3.8) keeps the robot safe on such footholds; ``level`` reports
which set was used. No triple at all: ``index`` is None.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from robot_server.gait.params import GaitParams
from robot_server.gait.stability import transfer_points, tripod_margin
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
    - ``drift``: the ground moves under the body during phase 2 (F' = flow of F back over
      t_T2, eq. 3.20). False when the body is held still for the rest of the transfer (speed
      gating, 3.8): then F' = F, while (v, ω) still orient the candidates, the kinematic
      travel and conditions 2–6 for when the body walks on.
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
    drift: bool = True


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


def _pair_lines(p: np.ndarray, q: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, ...]:
    """Edge p→q for all pairs (len(p), len(q)): signed distance of the origin to the edge
    line along its left unit normal (c) and its rate along the unit path direction a (k)."""
    e = q[None, :, :] - p[:, None, :]
    length = np.hypot(e[..., 0], e[..., 1])
    inv = np.where(length > 1e-12, 1.0 / np.where(length > 1e-12, length, 1.0), 0.0)
    nx, ny = -e[..., 1] * inv, e[..., 0] * inv
    c = -(nx * p[:, None, 0] + ny * p[:, None, 1])
    k = nx * a[0] + ny * a[1]
    return c, k


def _path_margins(f: list[np.ndarray], a: np.ndarray, r_e: float, need_l: bool = True,
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ME_t, L, ME) over all triples of the candidates ``f`` (three (N_i, 2) arrays) for the
    path direction ``a`` — ``stability.transfer_points`` and ``tripod_margin`` computed per
    edge on N² pairs instead of per triple (edge D–C depends on (i, j) only, and so on); the
    triple's orientation sign and the 1-D max-min of Def. 3.2 are then broadcast to N³."""
    fd, fc, ft = f
    c_dc, k_dc = _pair_lines(fd, fc, a)  # (i, j)
    c_ct, k_ct = _pair_lines(fc, ft, a)  # (j, k)
    c_td, k_td = _pair_lines(ft, fd, a)  # (k, i)

    def cr(u: np.ndarray, w: np.ndarray) -> np.ndarray:
        return u[:, None, 0] * w[None, :, 1] - u[:, None, 1] * w[None, :, 0]

    area2 = cr(fd, fc)[:, :, None] + cr(fc, ft)[None, :, :] + cr(ft, fd).T[:, None, :]
    lo_a, hi_a = float(area2.min()), float(area2.max())
    # Candidates inside the work volumes all give tripods of one orientation: then the sign
    # is a scalar and the edge lines stay (N, N) arrays until they meet.
    sgn = (np.sign(lo_a) if lo_a * hi_a > 0 else np.sign(area2))
    c = [sgn * c_dc[:, :, None], sgn * c_ct[None, :, :], sgn * c_td.T[:, None, :]]
    k = [sgn * k_dc[:, :, None], sgn * k_ct[None, :, :], sgn * k_td.T[:, None, :]]
    me = np.minimum(np.minimum(c[0], c[1]), c[2])
    margin = np.full(area2.shape, np.inf)
    ell = np.zeros(area2.shape)
    eps = 1e-12
    for e, g in ((0, 1), (1, 2), (2, 0)):
        ke, kf, ce, cf = k[e], k[g], c[e], c[g]
        cross = ke * kf < -eps * eps
        den = np.where(cross, ke - kf, 1.0)
        # Rising edge at I, falling edge at T: value (k_e c_f − k_f c_e)/D − |k_e k_f| R/|D|.
        val = (ke * cf - kf * ce) / den - np.abs(ke * kf) * r_e / np.abs(den)
        better = cross & (val < margin)
        margin = np.where(better, val, margin)
        if need_l:
            k_fall = np.where(ke > 0, kf, ke)
            s_i = (cf - ce) / den + r_e * k_fall / np.abs(den)
            ell = np.where(better, s_i, ell)
    for e in range(3):
        par = np.abs(k[e]) <= eps
        margin = np.where(par, np.minimum(margin, c[e]), margin)
    bad = np.abs(area2) <= 1e-12
    margin = np.where(bad | ~np.isfinite(margin), -np.inf, margin)
    me = np.where(bad, -np.inf, me)
    return margin, np.where(bad, 0.0, ell), me


def search_footholds(
    problem: SearchInput, params: GaitParams, forbidden: ForbiddenFn, prune: bool = True
) -> FootholdChoice:
    """Evaluate every candidate triple with numpy (no loop over triples) and return the best
    (eqs. 3.20–3.26, or the spinning rules). ``forbidden`` is called on (N_i, 3N, 2) arrays.

    With ``prune`` a leg's candidates that no valid triple can contain are dropped before the
    N³ evaluation — exact, so the result is the same: conditions 3 and 4 together need
    C(F) > R_e + R_3, and C(F) is the minimum over the legs, so every leg's own C must exceed
    it; condition 6 needs every leg's R_2 < R_e − R_1 − R_3 (R_T2 is their maximum). The
    spinning rules prune the same way with C_G > ρ_e; the first fallback with C > 0.
    """
    if not prune:
        return _search_all(problem, params, forbidden, (0, 1, 2))
    v = np.asarray(problem.v, dtype=float)[:2]
    w = float(problem.omega)
    speed = float(np.hypot(*v))
    spin = problem.spin or speed < 1e-9
    fixed = np.asarray(problem.fixed, bool)
    cand = [np.asarray(c, dtype=float).reshape(-1, 3) for c in problem.candidates]
    kin = [kinematic_time(cand[i][:, :2], problem.lo[i], problem.hi[i], v, w, params)
           for i in range(3)]
    t2 = [phase2_time(problem.p1[i], cand[i], params) for i in range(3)]
    t2_max = params.transfer_time - params.t1 - params.t3
    if spin:
        rate = abs(w)
        need = params.transfer_time if rate > 1e-9 else -np.inf  # C_G > ρ_e ⇔ kin > t_e
        keep0 = [np.ones(len(c), bool) if fixed[i] else
                 (kin[i] > need) & ((t2[i] < t2_max) | (rate <= 1e-9))
                 for i, c in enumerate(cand)]
        keep1 = [np.ones(len(c), bool) if fixed[i] else (kin[i] > 0) | (rate <= 1e-9)
                 for i, c in enumerate(cand)]
        keep2 = [np.ones(len(c), bool) for c in cand]
        stages = ((0, keep0), (1, keep1), (2, keep2))
    else:
        need = params.transfer_time + params.t3  # (R_e + R_3) / V_CH
        keep0 = [np.ones(len(c), bool) if fixed[i] else (kin[i] > need) & (t2[i] < t2_max)
                 for i, c in enumerate(cand)]
        keep1 = [np.ones(len(c), bool) if fixed[i] else kin[i] > 0 for i, c in enumerate(cand)]
        keep2 = [np.ones(len(c), bool) for c in cand]
        stages = ((0, keep0), (1, keep1), (2, keep2))
    for level, keep in stages:
        if not all(k.any() for k in keep):
            continue
        idx = [np.flatnonzero(k) for k in keep]
        sub = dataclasses.replace(problem, candidates=tuple(c[i] for c, i in zip(cand, idx,
                                                                                 strict=True)))
        ch = _search_all(sub, params, forbidden, (level,))
        if ch.index is not None:
            orig = tuple(int(idx[leg][ch.index[leg]]) for leg in range(3))
            return dataclasses.replace(ch, index=orig, n_valid=ch.n_valid if level == 0 else 0)
    return FootholdChoice(index=None, level=-1, n_valid=0)


def _search_all(
    problem: SearchInput, params: GaitParams, forbidden: ForbiddenFn, wanted: tuple[int, ...]
) -> FootholdChoice:
    """The N³ evaluation behind ``search_footholds``: the best triple of the first non-empty
    level among ``wanted``."""
    cand = [np.asarray(c, dtype=float).reshape(-1, 3) for c in problem.candidates]
    sizes = [len(c) for c in cand]
    fixed = np.asarray(problem.fixed, bool)
    v = np.asarray(problem.v, dtype=float)[:2]
    w = float(problem.omega)
    speed = float(np.hypot(*v))
    flow = 1.0 if problem.drift else 0.0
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
        land = ground_flow(cand[leg][:, None, :2], v, w, -flow * all_t[None, :])  # (N_i, 3N, 2)
        f_leg = np.asarray(forbidden(land), bool)
        forb |= f_leg[idx[leg], src]

    # Feet at the end of phase 2 (CoG at the origin then); fixed feet drift with the ground.
    tri = np.empty(shp + (3, 2) if fixed.any() else (0, 3, 2))
    for leg in range(3 if fixed.any() else 0):
        if fixed[leg]:
            tri[..., leg, :] = ground_flow(cand[leg][0, :2], v, w, flow * t_t2)
        else:
            tri[..., leg, :] = np.expand_dims(cand[leg][:, :2], tuple(a for a in range(3)
                                                                       if a != leg))
    kin_t = []
    for leg in range(3):
        k = kinematic_time(cand[leg][:, :2], problem.lo[leg], problem.hi[leg], v, w, params)
        kin_t.append(k)
    kt = [kin_t[0][:, None, None], kin_t[1][None, :, None], kin_t[2][None, None, :]]
    kt = [k - flow * t_t2 if fixed[i] else k for i, k in enumerate(np.broadcast_arrays(*kt))]
    kin = np.minimum(np.minimum(kt[0], kt[1]), kt[2])  # [s], min of eq. 3.16

    flat_tri = tri.reshape(-1, 3, 2)
    pairwise = not fixed.any()
    if problem.spin or speed < 1e-9:
        rate = abs(w)
        c_g = rate * kin  # C_G [rad] (eq. 3.27)
        if pairwise:
            me = _path_margins([c[:, :2] for c in cand], np.array([1.0, 0.0]), 0.0)[2]
        else:
            me = tripod_margin(flat_tri).reshape(shp)
        if rate > 1e-9:
            rho_e = rate * params.transfer_time
            g3 = c_g > rho_e
            g4 = rate * (params.t1 + t_t2 + params.t3) < rho_e
        else:
            g3 = g4 = np.ones(shp, bool)
        ok1 = ~forb
        stable = ok1 & (me > params.me_min)
        levels = [stable & g3 & g4, stable & ((c_g > 0) | (rate <= 1e-9)), stable]
        ev = c_g + params.k_ev * me
        margin, ell, kin_out = me, np.zeros(shp), c_g
    else:
        r_e = speed * params.transfer_time
        if pairwise:
            me_t, ell, me_static = _path_margins([c[:, :2] for c in cand], v / speed, r_e,
                                                 need_l=0 in wanted)
        else:
            tp = transfer_points(flat_tri, v / speed, r_e)
            me_t, ell = tp.margin.reshape(shp), tp.L.reshape(shp)
            me_static = tripod_margin(flat_tri).reshape(shp)
        c_f = speed * kin
        ok1 = ~forb
        none = np.zeros(shp, bool)
        levels = [none, none, none]
        if 0 in wanted:
            r_t2 = speed * t_t2
            c2 = ell < problem.support_c - r_t2
            c3 = c_f > ell + r_e
            c4 = ell > speed * params.t3
            c5 = me_t > params.me_min
            c6 = speed * (params.t1 + t_t2 + params.t3) < r_e
            levels[0] = ok1 & c2 & c3 & c4 & c5 & c6
        if 1 in wanted:
            levels[1] = ok1 & (me_t > params.me_min) & (c_f > 0)
        if 2 in wanted:
            levels[2] = ok1 & (me_static > params.me_min)
        ev = c_f + params.k_ev * me_t
        margin, kin_out = me_t, c_f

    n_valid = int(levels[0].sum()) if 0 in wanted else 0
    for level, mask in enumerate(levels):
        if level not in wanted or not mask.any():
            continue
        score = np.where(mask, ev, -np.inf)
        best = int(np.argmax(score))
        i, j, k = (int(x) for x in np.unravel_index(best, shp))
        t_best = float(t_t2[i, j, k])
        landing = np.array([
            ground_flow(cand[leg][(i, j, k)[leg], :2], v, w, -flow * t_best) if not fixed[leg]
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
    flow = 1.0 if problem.drift else 0.0
    t2 = [[0.0] * len(c) if fixed[i] else
          [float(x) for x in phase2_time(problem.p1[i], c, params)] for i, c in enumerate(cand)]
    kin_t = [[float(x) for x in kinematic_time(cand[i][:, :2], problem.lo[i], problem.hi[i],
                                                 v, w, params)] for i in range(3)]
    a = (v[0] / speed, v[1] / speed) if speed > 0 else (1.0, 0.0)
    best: list[tuple[float, tuple[int, int, int], float, float, float, float]] = []
    n_levels = 3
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
                        tri.append(tuple(ground_flow(row[:2], v, w, flow * t_t2)))
                        kin = min(kin, kin_t[leg][ijk[leg]] - flow * t_t2)
                    else:
                        tri.append((float(row[0]), float(row[1])))
                        kin = min(kin, kin_t[leg][ijk[leg]])
                        moving.append(ground_flow(row[:2], v, w, -flow * t_t2))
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
                    stable = ok1 and me > params.me_min
                    masks = [stable and g34, stable and (c_g > 0 or rate <= 1e-9), stable]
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
                ground_flow(cand[leg][ijk[leg], :2], v, w, -flow * t_t2) if not fixed[leg]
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
