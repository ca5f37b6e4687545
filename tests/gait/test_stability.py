"""Static stability (Def. 2.8–2.12) and the transfer points of Def. 3.2 / Appendix D."""

import numpy as np
import pytest
from scipy.optimize import brentq

from robot_server.gait.stability import (
    longitudinal_margin,
    stability_margin,
    support_polygon,
    transfer_points,
    transfer_points_appendix_d,
    tripod_margin,
)
from robot_server.model import SILO6, TRIPODS

SQUARE = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0], [0.0, 0.5]])


def test_support_polygon_is_the_ccw_hull() -> None:
    hull = support_polygon(SQUARE)
    assert len(hull) == 4  # the inner point (0, 0.5) is not on the hull
    x, y = hull[:, 0], hull[:, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) == pytest.approx(4.0)


def test_stability_margin_hand_computed() -> None:
    assert stability_margin(SQUARE) == pytest.approx(1.0)
    assert stability_margin(SQUARE, cog=np.array([0.5, 0.0])) == pytest.approx(0.5)
    assert stability_margin(SQUARE, cog=np.array([2.0, 0.0])) == pytest.approx(-1.0)
    # 3-4-5 triangle: the incircle radius (3 + 4 − 5)/2 = 1 is centred at (1, 1).
    tri = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 3.0]])
    assert stability_margin(tri, cog=np.array([1.0, 1.0])) == pytest.approx(1.0)
    assert tripod_margin(tri[None], cog=np.array([1.0, 1.0]))[0] == pytest.approx(1.0)
    assert stability_margin(tri[:2]) == -np.inf  # two feet: no support area


def test_nominal_silo6_tripod_margin() -> None:
    # Tripod 1 = FL (0.42, 0.38), MR (0, −0.50), RL (−0.42, 0.38). Edge FL–MR:
    # |(−0.42)(−0.38) − (−0.88)(−0.42)| / √(0.42² + 0.88²) = 0.21 / 0.975090 = 0.215365 m,
    # closer than the side edge y = 0.38.
    feet = SILO6().nominal_feet()[list(TRIPODS[0]), :2]
    assert tripod_margin(feet[None])[0] == pytest.approx(0.21 / np.hypot(0.42, 0.88))
    assert stability_margin(feet) == pytest.approx(0.21 / np.hypot(0.42, 0.88))


def test_longitudinal_margin_hand_computed() -> None:
    c = np.array([0.5, 0.0])
    # Forward 0.5 m to x = 1, backward 1.5 m to x = −1: MEL = 0.5.
    assert longitudinal_margin(SQUARE, np.array([1.0, 0.0]), c) == pytest.approx(0.5)
    # Along the diagonal from the centre the corner is √2 away both ways.
    assert longitudinal_margin(SQUARE, np.array([1.0, 1.0])) == pytest.approx(np.sqrt(2))
    assert longitudinal_margin(SQUARE, np.array([1.0, 0.0]), np.array([3.0, 0.0])) == \
        pytest.approx(-2.0)


def test_transfer_points_symmetric_tripod_by_hand() -> None:
    # D (1, 1), C (0, −1), T (−1, 1), walking +x with R_e = 0.4: by symmetry I = (−0.2, 0),
    # T = (0.2, 0); ME_t = dist(I, C–T) = |(−1)(1) − (2)(−0.2)| / √5 = 0.6/√5 = 0.268328.
    tri = np.array([[[1.0, 1.0], [0.0, -1.0], [-1.0, 1.0]]])
    for fn in (transfer_points, transfer_points_appendix_d):
        tp = fn(tri, np.array([1.0, 0.0]), 0.4)
        assert tp.L[0] == pytest.approx(-0.2, abs=1e-12)
        assert tp.start[0] == pytest.approx([-0.2, 0.0], abs=1e-12)
        assert tp.end[0] == pytest.approx([0.2, 0.0], abs=1e-12)
        assert tp.margin[0] == pytest.approx(0.6 / np.sqrt(5), abs=1e-12)
    # The side edge y = 1 is parallel to the path (no crossing): harmless.
    # Walking up +y (slope m = ∞ in D.1) towards the side edge and away from vertex C:
    tp = transfer_points(tri, np.array([0.0, 1.0]), 0.4)
    assert np.isfinite(tp.margin[0]) and tp.valid[0]
    # With R_e = 0 the transfer point is the most stable point of the path: the incentre
    # height along x = 0 is where dist to y = 1 equals dist to the slanted edges.
    tp0 = transfer_points(tri, np.array([0.0, 1.0]), 0.0)
    y = tp0.start[0, 1]
    assert 1 - y == pytest.approx(abs(2 * 0 - (y + 1) * 1 + 0) / np.sqrt(5) * 1, abs=1e-9) or \
        1 - y == pytest.approx(tp0.margin[0], abs=1e-12)


def test_degenerate_tripods_are_flagged() -> None:
    collinear = np.array([[[1.0, 0.0], [0.0, 0.0], [-1.0, 0.0]]])
    tp = transfer_points(collinear, np.array([1.0, 0.0]), 0.2)
    assert not tp.valid[0] and tp.margin[0] == -np.inf and np.isfinite(tp.L[0])
    # Path parallel to the rear edge C–T (K_3 = 0 in D.8): finite answer.
    tri = np.array([[[1.0, 1.0], [0.0, -1.0], [-1.0, 1.0]]])
    tp = transfer_points(tri, np.array([-1.0, 2.0]) / np.sqrt(5), 0.2)
    assert tp.valid[0] and np.isfinite(tp.margin[0]) and np.isfinite(tp.L[0])


def _forward_tripods(rng: np.random.Generator, m: int) -> np.ndarray:
    side = rng.choice([-1.0, 1.0], m)
    d = np.column_stack([rng.uniform(0.2, 0.6, m), side * rng.uniform(0.2, 0.6, m)])
    c = np.column_stack([rng.uniform(-0.15, 0.15, m), -side * rng.uniform(0.3, 0.6, m)])
    t = np.column_stack([rng.uniform(-0.6, -0.2, m), side * rng.uniform(0.2, 0.6, m)])
    return np.stack([d, c, t], axis=1)


def _dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Unsigned distance of p (..., 2) to the line a b (δ_PR of eq. 3.4)."""
    e = b - a
    return np.abs(e[0] * (p[..., 1] - a[1]) - e[1] * (p[..., 0] - a[0])) / np.hypot(*e)


def test_appendix_d_matches_numerical_solution_of_def_3_2() -> None:
    """Closed form vs brentq on Def. 3.2's conditions (eqs. 3.1–3.4) on 1000 random tripods."""
    rng = np.random.default_rng(20070101)
    m = 1000
    tri = _forward_tripods(rng, m)
    ang = rng.uniform(-0.6, 0.6, m)
    dirs = np.column_stack([np.cos(ang), np.sin(ang)])
    r_e = rng.uniform(0.0, 0.3, m)
    r_e[:20] = 0.0
    tp = transfer_points_appendix_d(tri, dirs, r_e)
    checked = 0
    for i in range(m):
        d, c, t = tri[i]
        a = dirs[i]

        def inner(p: np.ndarray, u: np.ndarray, w: np.ndarray, third: np.ndarray) -> bool:
            e = w - u
            s1 = e[0] * (p[1] - u[1]) - e[1] * (p[0] - u[0])
            s2 = e[0] * (third[1] - u[1]) - e[1] * (third[0] - u[0])
            return s1 * s2 >= 0

        def h(s: np.ndarray, a: np.ndarray = a, d: np.ndarray = d, c: np.ndarray = c,
              t: np.ndarray = t, r: float = r_e[i]) -> np.ndarray:
            """Eq. 3.4 with I = s·a, T = I + R_e·a (eqs. 3.1–3.3)."""
            s = np.atleast_1d(np.asarray(s, dtype=float))[:, None]
            return _dist(s * a, c, t) - _dist((s + r) * a, d, c)

        grid = np.linspace(-3, 3, 2001)
        vals = h(grid)
        roots = [brentq(lambda x: float(h(x)[0]), grid[j], grid[j + 1], xtol=1e-14)
                 for j in np.flatnonzero(np.sign(vals[:-1]) != np.sign(vals[1:]))]
        # The solution of Def. 3.2: I and T on the same side (inner, or both outer when the
        # tripod cannot hold the CoG) of their edges C–T and D–C: the sign branch of D.9.
        good = [s for s in roots
                if inner(s * a, c, t, d) == inner((s + r_e[i]) * a, d, c, t)]
        assert len(good) == 1, (i, roots)
        s = good[0]
        assert tp.L[i] == pytest.approx(s, abs=1e-9)
        sign = 1.0 if inner(s * a, c, t, d) else -1.0
        assert tp.margin[i] == pytest.approx(sign * _dist(s * a, c, t), abs=1e-9)
        assert np.hypot(*(tp.end[i] - tp.start[i])) == pytest.approx(r_e[i], abs=1e-12)
        checked += 1
    assert checked == m


def test_general_transfer_points_match_brute_force_max_min_any_crab_angle() -> None:
    """For any crab angle (vertical paths included) the generalised closed form equals a
    golden-section maximisation of the transfer's worst margin min(m(I), m(T))."""
    rng = np.random.default_rng(7)
    m = 1000
    tri = rng.uniform(-0.7, 0.7, (m, 3, 2))
    ang = rng.uniform(-np.pi, np.pi, m)
    ang[:50] = np.pi / 2
    ang[50:100] = -np.pi / 2
    dirs = np.column_stack([np.cos(ang), np.sin(ang)])
    dirs[:50] = [0.0, 1.0]  # exactly vertical: slope m = ∞ in D.1
    r_e = rng.uniform(0.0, 0.4, m)
    r_e[100:150] = 0.0
    tp = transfer_points(tri, dirs, r_e)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area2 = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    ok = np.abs(area2) > 1e-3
    assert ok.sum() > 900

    def g(s: np.ndarray) -> np.ndarray:
        mi = tripod_margin(tri, cog=s[:, None] * dirs)
        mt = tripod_margin(tri, cog=(s + r_e)[:, None] * dirs)
        return np.minimum(mi, mt)

    lo, hi = np.full(m, -50.0), np.full(m, 50.0)
    phi = (np.sqrt(5) - 1) / 2
    for _ in range(200):
        x1, x2 = hi - phi * (hi - lo), lo + phi * (hi - lo)
        left = g(x1) > g(x2)
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
    best = g((lo + hi) / 2)
    err = np.abs(tp.margin[ok] - best[ok])
    assert err.max() < 1e-9, (err.max(), np.flatnonzero(ok)[np.argmax(err)])
    # The closed form's own I, T achieve that margin.
    achieved = np.minimum(tripod_margin(tri, cog=tp.start), tripod_margin(tri, cog=tp.end))
    assert np.all(np.abs(achieved[ok] - tp.margin[ok]) < 1e-9)


def test_general_form_reduces_to_appendix_d_when_walking_forward() -> None:
    rng = np.random.default_rng(3)
    tri = _forward_tripods(rng, 500)
    a = np.array([1.0, 0.0])
    gen, app = transfer_points(tri, a, 0.15), transfer_points_appendix_d(tri, a, 0.15)
    side_d = np.minimum(tripod_margin(tri, cog=app.start), tripod_margin(tri, cog=app.end))
    # Where the side edge does not bind, both give the same I and ME_t.
    free = np.isclose(side_d, app.margin, atol=1e-12)
    assert free.sum() > 300
    assert np.allclose(gen.margin[free], app.margin[free], atol=1e-12)
    assert np.allclose(gen.L[free], app.L[free], atol=1e-12)
    assert np.all(gen.margin <= app.margin + 1e-12)
