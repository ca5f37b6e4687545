"""Leg odometry, dr1 and dr2 with the roll method (thesis 6.2.1-6.2.2, eq. 6.8), in the
thesis's idealised sensor world (``SensorsConfig.preset("white")``: these tests are about
the roll method itself; the realistic inclinometer is in test_sensors.py and the
experiments)."""

from dataclasses import replace

import numpy as np
import pytest
from walker import WalkSpec, frames, walk

from protocol.geo import Datum
from robot_server.localization import LocalizationConfig, make_localizer
from robot_server.localization.deadreckoning import (
    K_D,
    RollMethod,
    RollMethodConfig,
    calibrate_roll_thresholds,
    gait_state,
    slide_from_roll,
)
from robot_server.localization.odometry import (
    DeadReckoningNoise,
    LegOdometry,
    rigid_fit_2d,
    world_covariance,
)
from robot_server.model import SILO6
from sim.effects import Backlash
from sim.sensors import SensorsConfig, SensorSuite

WHITE = SensorsConfig.preset("white")


def _final_error(kind: str, fr, robot, cfg, datum) -> float:
    loc = make_localizer(kind, robot, cfg, datum)
    for f in fr:
        e = loc.update(f)
    return float(np.hypot(e.x - fr[-1].truth.x, e.y - fr[-1].truth.y))


def test_rigid_fit_recovers_a_known_motion() -> None:
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.5, 0.5, (4, 2))
    c, s = np.cos(0.1), np.sin(0.1)
    q = p @ np.array([[c, -s], [s, c]]).T + [0.03, -0.01]
    assert rigid_fit_2d(p, q) == pytest.approx((0.03, -0.01, 0.1), abs=1e-12)


def test_odometry_is_exact_without_slips(robot: SILO6) -> None:
    spec = WalkSpec(duration_s=40.0, backlash=None, yaw_slip_mean=0.0, yaw_slip_sigma=0.0,
                    slip_sigma_m=0.0, yaw_rate=0.01)
    w = walk(spec, seed=0)
    lo = LegOdometry(robot)
    x = y = yaw = 0.0
    for s in w:
        st = lo.step(s.q, s.contact)  # true joint angles: no quantization
        c, si = np.cos(yaw), np.sin(yaw)
        x, y, yaw = x + c * st.dx_b - si * st.dy_b, y + si * st.dx_b + c * st.dy_b, yaw + st.dyaw
    assert np.hypot(x - w[-1].truth.x, y - w[-1].truth.y) < 1e-6
    assert yaw == pytest.approx(w[-1].truth.yaw, abs=1e-9)


def test_odometry_with_2000_ppr_encoders_stays_within_1_percent(robot, datum) -> None:
    spec = WalkSpec(duration_s=60.0, backlash=None, yaw_slip_mean=0.0, yaw_slip_sigma=0.0,
                    slip_sigma_m=0.0)
    fr = frames(walk(spec, seed=1), WHITE, datum, seed=2)
    dist = np.hypot(fr[-1].truth.x, fr[-1].truth.y)
    err = _final_error("odometry", fr, robot, LocalizationConfig(), datum)
    assert 0 < err < 0.01 * dist


def test_body_frame_noise_is_rotated_not_put_on_a_diagonal() -> None:
    # Thesis eq. 6.7: diag(0.0047 cos θ, 0.0047 sin θ, ...) is negative at θ = 2 rad.
    assert 0.0047 * np.cos(2.0) < 0
    n = DeadReckoningNoise()
    body = n.body_covariance(0.005, 0.0, 0.0, lifts=1)
    for th in np.linspace(-np.pi, np.pi, 13):
        W = world_covariance(body, th)
        assert np.allclose(W, W.T)
        assert np.allclose(np.sort(np.linalg.eigvalsh(W)), np.sort(np.diag(body)))
    # Along-track variance lands on x at θ = 0 and on y at θ = π/2 (erratum 3).
    W = world_covariance(np.diag([4.0, 1.0, 0.0]), np.pi / 2)
    assert W[0, 0] == pytest.approx(1.0) and W[1, 1] == pytest.approx(4.0)


def test_a_frame_with_fewer_than_three_feet_down_is_blind_and_grows_the_uncertainty(
        robot: SILO6, datum: Datum) -> None:
    """With two feet down between two frames the rigid fit has nothing to stand on: the
    increment is zero and the body moved unseen (it tips or slides until a foot lands), so
    every estimator adds ``blind_var_m2_per_s`` per axis for the frame's duration (odometry
    and the EKF also ``blind_yaw_var_rad2_per_s``; dr1/dr2 take the heading from the
    compass)."""
    lo = LegOdometry(robot)
    q = np.zeros((6, 3))
    all_down, two_down = np.ones(6, bool), np.array([True, True, False, False, False, False])
    assert not lo.step(q, all_down).blind  # the first frame: nothing to compare yet
    assert not lo.step(q, all_down).blind
    st = lo.step(q, two_down)
    assert st.blind and not st.ok and (st.dx_b, st.dy_b, st.dyaw) == (0.0, 0.0, 0.0)
    n = DeadReckoningNoise()
    extra = n.body_covariance(0, 0, 0, 0, blind_s=0.1) - n.body_covariance(0, 0, 0, 0)
    # Measured per 0.1 s frame on MuJoCo's rough ground: (0.01 m)² per axis, (0.02 rad)².
    assert np.allclose(extra, np.diag([1e-4, 1e-4, 4e-4]))
    # Through the estimators: one frame of a walk with two feet down (a support foot's
    # switch open while the other tripod is lifted) grows the position variance by it.
    fr = frames(walk(WalkSpec(duration_s=12.0), seed=3), WHITE, datum, seed=4)
    k = next(i for i, f in enumerate(fr) if i > 80 and int(f.contact.sum()) == 3)
    blind = [*fr[:k], replace(fr[k], contact=fr[k].contact & (np.cumsum(fr[k].contact) <= 2))]
    for kind in ("odometry", "dr2", "ekf"):
        a = make_localizer(kind, robot, LocalizationConfig(), datum)
        b = make_localizer(kind, robot, LocalizationConfig(), datum)
        pa = [a.update(f) for f in fr[:k + 1]][-1].P
        pb = [b.update(f) for f in blind][-1].P
        grown = np.trace(pb[:2, :2]) - np.trace(pa[:2, :2])
        if kind == "ekf":  # the frame's DGPS fix takes most of it back at once
            assert grown > 0.1 * np.trace(pa[:2, :2]), (grown, pa)
        else:
            assert grown == pytest.approx(2 * 1e-4, rel=0.05), kind


@pytest.mark.parametrize(
    "delta, thr, expected",
    [
        (0.010, 0.002, 1.37 * 0.008),  # = 0.01096 m to the left
        (-0.010, 0.002, -1.37 * 0.008),  # sign of Δroll gives the side
        (0.0015, 0.002, 0.0),  # below the threshold: noise, no slide
    ],
)
def test_eq_6_8_by_hand(delta: float, thr: float, expected: float) -> None:
    assert K_D == 1.37
    assert slide_from_roll(delta, thr) == pytest.approx(expected)


def test_gait_states_from_contacts() -> None:
    c = np.ones(6, bool)
    assert gait_state(c) == "support"
    c[[0, 3, 4]] = False  # legs 1, 4, 5
    assert gait_state(c) == "tripod1"
    c = np.ones(6, bool)
    c[[1, 2, 5]] = False  # legs 2, 3, 6
    assert gait_state(c) == "tripod2"


def test_threshold_calibration_on_a_stand(datum: Datum) -> None:
    """Body on a stand, legs moving in the air: only the legs' weight shift (tripod 1 lifts the
    body's roll by 0.03 deg, tripod 2 lowers it by 0.02 deg) and sensor noise move the roll."""
    from robot_server.port import BodyPose

    suite = SensorSuite(WHITE, datum, seed=4)
    pattern = ["support"] * 5 + ["tripod1"] * 15 + ["support"] * 5 + ["tripod2"] * 15
    states = pattern * 30
    shift = {"support": 0.0, "tripod1": np.radians(0.03), "tripod2": np.radians(-0.02)}
    rolls = [suite.inclinometer(shift[s], 0.0)[0] for s in states]
    thr = calibrate_roll_thresholds(states, rolls)
    assert thr["tripod1"] == pytest.approx(np.radians(0.03), abs=np.radians(0.006))
    assert thr["tripod2"] == pytest.approx(np.radians(0.02), abs=np.radians(0.006))
    # Entering support undoes either shift: the mean of 0.03 and 0.02 deg.
    assert thr["support"] == pytest.approx(np.radians(0.025), abs=np.radians(0.006))
    del BodyPose
    with pytest.raises(ValueError, match="never completes"):
        calibrate_roll_thresholds(["support"] * 10, np.zeros(10))


def test_roll_method_recovers_the_backlash_slides(datum: Datum) -> None:
    bl = Backlash(shift_m=0.003, jitter_m=0.001, bias=0.0)
    spec = WalkSpec(duration_s=80.0, backlash=bl, slip_sigma_m=0.0)
    w = walk(spec, seed=7)
    fr = frames(w, WHITE, datum, seed=8)
    rm = RollMethod(RollMethodConfig())
    est = [rm.update(f.contact, f.inclinometer[0]) for f in fr]
    # Truth: the lateral slides the walker applied (replayed with the same generator).
    rng = np.random.default_rng(7)
    true = []
    for s0, s1 in zip(w[:-1], w[1:], strict=True):
        if s1.state != s0.state and s1.state != "support":
            true.append(bl.slide(s1.state, rng))
            rng.standard_normal()  # yaw slip draw
            rng.standard_normal(2)  # random slip draw
    est = np.array([e for e in est if e != 0.0])
    assert len(est) == len(true) - (1 if len(est) < len(true) else 0)
    n = len(est)
    # Inclinometer noise 0.01 deg and resolution 0.01 deg, 3-sample means: σ(Δroll) ≈ 0.0085 deg
    # = 1.5e-4 rad → K_d·σ ≈ 0.2 mm, plus the 1e-4 rad threshold (0.14 mm).
    err = est - np.array(true[:n])
    assert np.max(np.abs(err)) < 1e-3
    assert np.sqrt(np.mean(err**2)) < 4e-4


def test_ordering_odometry_dr1_dr2(robot, datum, calibrated_config) -> None:
    """A 150 s walk with backlash (2 mm to the left per lift) and yaw slips: odometry misses
    the heading drift, dr1 the slides, dr2 sees both (thesis Tables 6.3, 6.5, 6.8)."""
    fr = frames(walk(WalkSpec(duration_s=150.0), seed=1), WHITE, datum, seed=2)
    e = {k: _final_error(k, fr, robot, calibrated_config, datum)
         for k in ("odometry", "dr1", "dr2")}
    assert e["odometry"] > e["dr1"] > e["dr2"], e
    assert e["dr2"] < 0.5 * e["dr1"]


def test_dr2_off_equals_dr1(robot, datum, calibrated_config) -> None:
    fr = frames(walk(WalkSpec(duration_s=20.0), seed=3), WHITE, datum, seed=4)
    cfg = replace(calibrated_config)
    a = _final_error("dr1", fr, robot, cfg, datum)
    fr_no_incl = [replace(f, inclinometer=None) for f in fr]
    b = _final_error("dr2", fr_no_incl, robot, cfg, datum)
    assert a == pytest.approx(b)
