"""Ground motion in the body frame and kinematic travel (thesis 3.6.3, eqs. 3.9–3.17, 3.27)."""

import numpy as np
import pytest

from robot_server.gait import GaitParams
from robot_server.gait.transfer import (
    TIME_CAP,
    ground_flow,
    kinematic_time,
    phase2_time,
    time_to_wall,
    transfer_travel,
    work_volume_bounds,
)
from robot_server.model import SILO6


@pytest.fixture(scope="module")
def robot() -> SILO6:
    return SILO6()


def test_straight_time_to_wall_is_travel_to_wall_over_speed(robot: SILO6) -> None:
    lo, hi, _, _ = work_volume_bounds(robot)
    rng = np.random.default_rng(1)
    for leg, wv in enumerate(robot.work_volumes):
        p = rng.uniform(lo[leg], hi[leg], (50, 2))
        for ang in (0.0, 0.35, np.pi / 2, np.pi, -2.0):
            v = 0.05 * np.array([np.cos(ang), np.sin(ang)])
            # ξ of eq. 3.15: travel opposite to the motion, divided by V_CH.
            xi = wv.travel_to_wall(p, -v / 0.05)
            assert time_to_wall(p, lo[leg], hi[leg], v, 0.0) == pytest.approx(xi / 0.05)
    # Nominal stance walking forward at 0.05 m/s: ξ = wv_half_x = 0.18 m, C = ξ − R_1 =
    # 0.18 − 0.05·0.7 = 0.145 m (eq. 3.15).
    feet = robot.nominal_feet()
    kin = kinematic_time(feet[:, :2], lo, hi, np.array([0.05, 0.0]), 0.0, GaitParams())
    assert 0.05 * kin == pytest.approx(np.full(6, 0.145))


def test_rotating_time_to_wall_matches_stepping(robot: SILO6) -> None:
    lo, hi, _, _ = work_volume_bounds(robot)
    rng = np.random.default_rng(2)
    for v, w in [((0.0, 0.0), 0.1), ((0.05, 0.0), 0.05), ((0.03, 0.02), -0.2)]:
        v = np.array(v)
        for leg in range(6):
            p = rng.uniform(lo[leg], hi[leg], (20, 2))
            t = time_to_wall(p, lo[leg], hi[leg], v, w)
            ts = np.arange(0, 60, 1e-3)
            for i in range(len(p)):
                path = ground_flow(p[i], v, w, ts)
                out = ~np.all((path >= lo[leg]) & (path <= hi[leg]), axis=-1)
                t_num = ts[np.argmax(out)] if out.any() else TIME_CAP
                assert t[i] == pytest.approx(t_num, abs=2e-3)


def test_ground_flow_inverts_and_gives_eq_3_20() -> None:
    f = np.array([[0.4, 0.3], [-0.2, -0.5]])
    v, w = np.array([0.05, 0.01]), 0.07
    back = ground_flow(ground_flow(f, v, w, 3.0), v, w, -3.0)
    assert back == pytest.approx(f)
    # Straight: F' = F + a·R_T2 with R_T2 = V_CH·t_T2 (eq. 3.20).
    a = np.array([np.cos(0.3), np.sin(0.3)])
    assert ground_flow(f, 0.05 * a, 0.0, -2.0) == pytest.approx(f + a * 0.05 * 2.0)


def test_transfer_magnitudes() -> None:
    p = GaitParams()
    # t_2 = max(horizontal / V_2, vertical / V_1): 0.3 m at 0.3 m/s → 1 s.
    assert phase2_time(np.array([0.0, 0.0, -0.18]), np.array([0.3, 0.0, -0.2]), p) == \
        pytest.approx(1.0)
    # R = V (H_1/V_1 + t_T2 + H_3/V_3) = 0.05 (0.7 + 0.5 + 0.9) = 0.105 m (eq. 3.14).
    assert transfer_travel(0.05, 0.5, p) == pytest.approx(0.105)


def test_residual_yaw_rate_of_a_tracker_is_a_straight_walk(robot: SILO6) -> None:
    """A tracker on its line commands yaw rates of ~1e-8 rad/s: a turn of thousands of km
    radius. Its kinematic travel must be that of the straight walk (regression: the circle
    formulas and their outward probe called every foot 'at the wall' and stalled the gait)."""
    lo, hi, _, _ = work_volume_bounds(robot)
    feet = robot.nominal_feet()[:, :2]
    v = np.array([0.05, 1e-7])
    straight = time_to_wall(feet, lo, hi, v, 0.0)
    for w in (1e-8, -2e-8, 1e-6, 2e-5):
        t = time_to_wall(feet, lo, hi, v, w)
        # 0.18 m to the rear wall at 0.05 m/s = 3.6 s; the arc changes it by < 0.1 s here.
        assert straight == pytest.approx(np.full(6, 3.6), abs=1e-4)
        assert t == pytest.approx(straight, abs=0.1), w


@pytest.mark.parametrize("omega", [0.1, -0.2, 1e-4, -0.03])
def test_the_few_feet_shortcut_is_the_array_formula(robot: SILO6, omega: float) -> None:
    # The gait asks for ≤ 16 feet with their own boxes in plain floats (turning or not);
    # a (1, K, 2) stack takes the vectorised formula: same times, points on walls included.
    lo, hi, _, _ = work_volume_bounds(robot)
    rng = np.random.default_rng(7)
    for v in [(0.0, 0.0), (0.05, 0.0), (0.03, -0.02), (0.0, 0.05)]:
        v = np.array(v)
        for _ in range(20):
            p = rng.uniform(lo - 0.02, hi + 0.02)
            on_wall = rng.random(6) < 0.3
            p[on_wall, 0] = np.where(rng.random(on_wall.sum()) < 0.5, lo[on_wall, 0],
                                     hi[on_wall, 0])
            rows = time_to_wall(p, lo, hi, v, omega)
            stacked = time_to_wall(p[None], lo[None], hi[None], v, omega)[0]
            np.testing.assert_allclose(rows, stacked, rtol=1e-9, atol=1e-9)
