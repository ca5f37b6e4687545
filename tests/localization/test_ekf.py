"""The EKF (thesis 6.2-6.3) with errata 1, 3, 5, 6, 7, 8 fixed: equations by hand, then seeded
consistency, a 60 s DGPS outage, 5 % bad fixes and spinning in the thesis's idealised world
(``"model": "white"`` sensors and filter: these tests are about the thesis's numbers); the
bias states, the lever arm and the integrity alarm of the realistic filter (issue 14)."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2
from thesis_tables import TABLE_6_1
from walker import WalkSpec, frames, walk

from protocol.geo import Datum
from robot_server.localization import LocalizationConfig, make_localizer
from robot_server.localization.ekf import (
    DgpsNoiseModel,
    EkfConfig,
    LocalizationEKF,
    dgps_covariance,
)
from robot_server.localization.nmea import format_gga
from robot_server.port import SensorFrame
from sim.sensors import SensorsConfig

WHITE = {"model": "white"}


def _ekf(x=(0.0, 0.0, 0.0), P=(1e-4, 1e-4, 1e-4), model="white") -> LocalizationEKF:
    """A filter at state ``x`` (x, y, θ; biases 0) with diagonal covariance ``P`` on (x, y, θ)
    (the white model's bias states have zero variance, so the 3-state arithmetic holds)."""
    ekf = LocalizationEKF(EkfConfig.preset(model))
    ekf.x = np.array([*x, 0.0, 0.0, 0.0], float)
    ekf.P = np.diag([*P, *np.diag(ekf.P)[3:]])
    return ekf


def test_jacobian_eq_6_6_matches_finite_differences() -> None:
    dx_b, dy_b, dyaw, th = 0.004, 0.001, 0.002, 0.7

    def f(x):
        e = _ekf(x[:3], model="realistic")
        e.x = np.array(x, float)
        e.predict_dr(dx_b, dy_b, dyaw, np.zeros((3, 3)), dt=0.1)
        return e.x

    x0 = np.array([1.0, 2.0, th, 0.004, -0.003, 0.01])
    ekf = _ekf(x0[:3], model="realistic")
    ekf.x = x0.copy()
    ekf.predict_dr(dx_b, dy_b, dyaw, np.zeros((3, 3)), dt=0.1)
    num = np.column_stack([(f(x0 + h) - f(x0 - h)) / 2e-6 for h in np.eye(6) * 1e-6])
    assert np.allclose(ekf.F, num, atol=1e-9)
    # Gauss-Markov bias states: φ = exp(−0.1/120) for the RTK bias, exp(−0.1/600) compass.
    assert ekf.F[3, 3] == pytest.approx(np.exp(-0.1 / 120)) and ekf.F[5, 5] == pytest.approx(
        np.exp(-0.1 / 600))
    assert ekf.Q[3, 3] == pytest.approx(0.01**2 * (1 - np.exp(-0.2 / 120)))
    # Thesis form with v·T = |Δ| and Δy_b = 0: J13 = −vT sin θ, J23 = vT cos θ.
    e2 = _ekf((0, 0, th))
    e2.predict_dr(0.005, 0.0, 0.0, np.zeros((3, 3)))
    assert e2.F[0, 2] == pytest.approx(-0.005 * np.sin(th))
    assert e2.F[1, 2] == pytest.approx(0.005 * np.cos(th))
    assert e2.F[2, 2] == 1.0  # erratum 5: θ integrated from the feet, not J33 = λ


def test_cg_from_quality_and_hdop_by_hand() -> None:
    # ρ = 4, HDOP 0.9 (≤ 1): Table 6.1 σ plus the 1 mm floor: 0.003² + 0.001², 0.004² + 0.001².
    assert np.diag(dgps_covariance(4, 0.9)) == pytest.approx([1.0e-5, 1.7e-5])
    # HDOP 1.85: σ × sqrt(1.85) = 0.00408 / 0.00544 m; Table 6.2 measured 0.004 / 0.005-0.007.
    se, sn = DgpsNoiseModel().sigma(4, 1.85)
    assert (se, sn) == pytest.approx((0.003 * 1.3601, 0.004 * 1.3601), rel=1e-4)
    for q, (s_e, s_n) in TABLE_6_1.items():
        assert DgpsNoiseModel().sigma(q, 1.0) == pytest.approx((s_e, s_n))
    # The thesis's C_g = 0.02 as a variance is σ = 0.14 m: 35x the RTK σ_N (erratum 7).
    assert np.sqrt(0.02) / 0.004 > 35


def test_innovation_sign_moves_towards_the_fix() -> None:
    ekf = _ekf()
    R = dgps_covariance(4, 0.9)
    assert ekf.update_position(np.array([0.01, 0.0]), R, True, 13.8)
    # y = z − Hx⁻ (erratum 1): the estimate moves east, towards the fix; the thesis's
    # eq. 6.15 (Hx⁻ − z) would have moved it west.
    assert ekf.y == pytest.approx([0.01, 0.0])
    K = 1e-4 / (1e-4 + 1e-5)
    assert ekf.x[0] == pytest.approx(K * 0.01)
    assert ekf.P[0, 0] == pytest.approx((1 - K) * 1e-4)


def test_mahalanobis_gate_squared_distance() -> None:
    cfg = EkfConfig()
    assert cfg.gate_d2 == pytest.approx(13.8155, abs=1e-3)  # χ²₂(0.999)
    ekf = _ekf(P=(1e-5, 1e-5, 1e-4))
    R = dgps_covariance(4, 0.9)
    # S_xx = 1e-5 + 1e-5 = 2e-5: a 0.015 m offset gives d² = 0.015²/2e-5 = 11.25 (kept),
    # 0.02 m gives 20 (rejected).
    assert ekf.update_position(np.array([0.015, 0.0]), R, True, cfg.gate_d2)
    assert ekf.mahalanobis2 == pytest.approx(11.25)
    ekf = _ekf(P=(1e-5, 1e-5, 1e-4))
    assert not ekf.update_position(np.array([0.02, 0.0]), R, True, cfg.gate_d2)
    assert ekf.mahalanobis2 == pytest.approx(20.0)
    assert ekf.x[0] == 0.0


def _still_frame(t: float, nmea: tuple[str, ...], robot) -> SensorFrame:
    q = robot.inverse_kinematics(robot.nominal_feet())[0]
    return SensorFrame(t=t, joint_angles=q, contact=np.ones(6, bool), nmea=nmea)


def test_only_rtk_fixes_update_by_default(robot, datum: Datum) -> None:
    lat, lon = datum.local_to_latlon(0.01, 0.0)
    loc = make_localizer("ekf", robot, LocalizationConfig.from_dict(WHITE), datum)
    e = loc.update(_still_frame(0.0, (format_gga(0, lat, lon, 5, hdop=0.9),), robot))
    assert e.x == 0.0 and e.rejected_fixes == 1 and e.fix_quality == 5
    e = loc.update(_still_frame(0.1, (format_gga(0.1, lat, lon, 4, hdop=0.9),
                                      "$GPGGA,garbage*00"), robot))
    assert e.x > 0.008 and e.rejected_fixes == 2 and e.fix_quality == 4
    cfg = LocalizationConfig.from_dict({"use_qualities": [4, 5]})
    loc = make_localizer("ekf", robot, cfg, datum)
    assert loc.update(_still_frame(0.0, (format_gga(0, lat, lon, 5),), robot)).x > 0.0


def test_realistic_filter_splits_a_fix_between_position_and_rtk_bias(robot, datum) -> None:
    """With the RTK bias state (σ_b = 0.01 m) a fix 0.01 m east moves the position by
    K = P0/(P0 + σ_b² + C_g) of it: 1e-4/(1e-4 + 1e-4 + 1e-5) = 0.476, the rest goes to b_E."""
    lat, lon = datum.local_to_latlon(0.01, 0.0)
    loc = make_localizer("ekf", robot, LocalizationConfig(), datum)
    e = loc.update(_still_frame(0.0, (format_gga(0, lat, lon, 4, hdop=0.9),), robot))
    assert e.x == pytest.approx(0.01 * 1e-4 / 2.1e-4, rel=1e-2)
    assert loc.ekf.x[3] == pytest.approx(0.01 * 1e-4 / 2.1e-4, rel=1e-2)
    # The position σ cannot drop below what the correlated bias allows: the white filter
    # would report sqrt(1e-4·1e-5/1.1e-4) = 3.0 mm here.
    assert e.sigma_xy > 0.0069


def test_lever_arm_tilt_moves_the_antenna_not_the_body(robot, datum) -> None:
    """Antenna 0.30 m above the body centre; the body rolled by 5° (left side up) puts it
    0.30·sin 5° = 0.026 m to the right (−y at yaw 0): a fix there says the body is at 0."""
    lat, lon = datum.local_to_latlon(0.0, -0.30 * np.sin(np.radians(5.0)))
    loc = make_localizer("ekf", robot, LocalizationConfig.from_dict(WHITE), datum)
    q = robot.inverse_kinematics(robot.nominal_feet())[0]
    for k in range(20):
        f = SensorFrame(t=0.1 * k, joint_angles=q, contact=np.ones(6, bool),
                        inclinometer=(np.radians(5.0), 0.0),
                        nmea=(format_gga(0.1 * k, lat, lon, 4, hdop=0.9),))
        e = loc.update(f)
    assert e.integrity_alarm is None
    assert (e.x, e.y) == pytest.approx((0.0, 0.0), abs=5e-4)


def test_a_wrong_start_is_an_integrity_alarm_until_the_operator_accepts_a_refix(
        robot, datum) -> None:
    """The robot really starts 0.58 m away: the fixes disagree with dead reckoning. No rule
    re-initialises onto them (a wrong RTK fix looks the same); after 5 rejected fixes the
    integrity alarm stops the robot, and only ``accept_refix`` moves it onto the DGPS."""
    lat, lon = datum.local_to_latlon(0.5, -0.3)
    loc = make_localizer("ekf", robot, LocalizationConfig(), datum)
    for k in range(40):
        e = loc.update(_still_frame(0.1 * k, (format_gga(0.1 * k, lat, lon, 4),), robot))
        assert (e.integrity_alarm is not None) == (k >= 4), k
    assert "disagrees with dead reckoning" in e.integrity_alarm and e.budget_exceeded
    assert e.gated_fixes == 40 and e.consecutive_rejections == 40
    assert (e.x, e.y) == pytest.approx((0.0, 0.0), abs=1e-6)  # still where it was
    assert loc.accept_refix()
    e = loc.update(_still_frame(4.0, (format_gga(4.0, lat, lon, 4),), robot))
    assert e.refixes == 1 and not e.refix_pending
    assert (e.x, e.y) == pytest.approx((0.5, -0.3), abs=2e-4)  # GGA rounding
    for k in range(41, 60):  # the alarm is gone, the robot may move again
        e = loc.update(_still_frame(0.1 * k, (format_gga(0.1 * k, lat, lon, 4),), robot))
    assert e.integrity_alarm is None and not e.budget_exceeded


def _calibrated(cfg: LocalizationConfig, **ekf_kw) -> LocalizationConfig:
    return replace(cfg, ekf=replace(cfg.ekf, **ekf_kw))


def _run(spec, seed, sensors, cfg, robot, datum):
    w = walk(spec, seed=seed)
    fr = frames(w, SensorsConfig.from_dict({"model": "white", **sensors}), datum, seed + 100)
    loc = make_localizer("ekf", robot, cfg, datum)
    rows = []
    for f in fr:
        e = loc.update(f)
        ex, ey = e.x - f.truth.x, e.y - f.truth.y
        nees = float(np.array([ex, ey]) @ np.linalg.solve(e.P[:2, :2], [ex, ey]))
        rows.append((f.t, ex, ey, e.sigma_xy, float(e.budget_exceeded), nees))
    return np.array(rows), loc


def test_nees_consistency_over_20_seeded_runs(robot, datum, calibrated_config) -> None:
    """Mean position NEES over 20 runs ~ χ²₄₀/20: inside its 95 % band [1.22, 2.97] at least
    90 % of the time (too small = pessimistic, too large = over-confident)."""
    runs = [_run(WalkSpec(duration_s=60.0), s, {}, calibrated_config, robot, datum)[0][:, 5]
            for s in range(20)]
    nees = np.mean(runs, axis=0)[10:]  # skip the first second (P0 settling)
    lo, hi = chi2.ppf([0.025, 0.975], 40) / 20
    inside = np.mean((nees > lo) & (nees < hi))
    assert inside >= 0.90, (inside, nees.mean())


def test_60s_outage_error_within_3_sigma_and_budget_flag_first(
    robot, datum, calibrated_config
) -> None:
    spec = WalkSpec(duration_s=165.0)
    ok_3sigma = ok_flag = 0
    crossed = 0
    for seed in range(10):
        rows, _ = _run(spec, seed, {"dgps": {"outages": [[100, 160]]}}, calibrated_config,
                       robot, datum)
        t, err = rows[:, 0], np.hypot(rows[:, 1], rows[:, 2])
        i_end = int(np.searchsorted(t, 160.0 - 1e-6)) - 1
        ok_3sigma += bool(err[i_end] <= 3 * rows[i_end, 3])
        assert rows[: int(np.searchsorted(t, 100.0)), 4].sum() == 0  # no flag with RTK
        assert rows[i_end, 4] == 1.0  # flag up at the end of the outage
        over = np.nonzero(err > 0.02)[0]
        flag = np.nonzero(rows[:, 4] > 0)[0]
        if len(over):
            crossed += 1
            ok_flag += bool(flag[0] < over[0])
        else:
            ok_flag += 1
        assert err[-1] < 0.01  # the fix comes back at 160 s and pulls the estimate in
    assert ok_3sigma >= 9 and ok_flag >= 9
    assert crossed >= 3  # the outage is long enough for the true error to pass 0.02 m


def test_bad_fixes_gated_vs_not(robot, datum, calibrated_config) -> None:
    """5 % of the fixes offset 0.2-2 m but labelled ρ = 4 (multipath)."""
    sensors = {"dgps": {"bad_fix_rate": 0.05, "bad_fix_offset_m": [0.2, 2.0]}}
    spec = WalkSpec(duration_s=120.0)
    gated, loc = _run(spec, 3, sensors, calibrated_config, robot, datum)
    free, _ = _run(spec, 3, sensors, _calibrated(calibrated_config, gating=False), robot, datum)
    e_gated = np.hypot(gated[:, 1], gated[:, 2])
    e_free = np.hypot(free[:, 1], free[:, 2])
    assert e_gated.max() <= 0.02
    assert e_free.max() > 0.02 and e_free.mean() > 3 * e_gated.mean()
    assert 0.03 * 1200 < loc.ekf.rejected["mahalanobis gate"] < 0.08 * 1200


def test_estimation_through_spinning(robot, datum, calibrated_config) -> None:
    """Erratum 8: spin in place at 3 deg/s; position and heading keep being estimated, also
    through a 20 s outage in the middle of the spin."""
    spec = WalkSpec(duration_s=80.0, speed=0.0, yaw_rate=np.radians(3.0))
    rows, loc = _run(spec, 5, {"dgps": {"outages": [[30, 50]]}}, calibrated_config, robot, datum)
    err = np.hypot(rows[:, 1], rows[:, 2])
    assert err.max() < 0.02
    assert abs(loc.ekf.x[2] - walk(spec, seed=5)[-1].truth.yaw) < np.radians(1.0)


def test_config_validation_names_the_parameter() -> None:
    with pytest.raises(ValueError, match="gate_alpha"):
        EkfConfig(gate_alpha=0.0).validate()
    with pytest.raises(ValueError, match="use_qualities"):
        EkfConfig(use_qualities=frozenset({3})).validate()
    with pytest.raises(ValueError, match="budget_limit_m"):
        EkfConfig(budget_limit_m=-1).validate()
    with pytest.raises(ValueError, match="unknown keys"):
        LocalizationConfig.from_dict({"gatting": True})
    cal = LocalizationConfig.from_dict(
        {"compass_calibration": {"sense": -1, "offset": 0.5, "knots": [-3.0, 0.0, 2.0],
                                 "corrections": [0.01, -0.02, 0.0]}}
    ).ekf.dead_reckoning.compass
    assert cal.offset == 0.5 and cal.knots == (-3.0, 0.0, 2.0)
    with pytest.raises(ValueError, match="knots"):
        LocalizationConfig.from_dict({"compass_calibration": {"knots": [1.0, 0.0],
                                                              "corrections": [0.0, 0.0]}})
    with pytest.raises(ValueError, match="kind"):
        make_localizer("kalman", None, None, None)  # type: ignore[arg-type]


def test_odometry_noise_scale_multiplies_the_position_variances_only() -> None:
    # Rough ground (2 cm on MuJoCo): the feet slip more than the flat-ground defaults say,
    # the filter grows overconfident (NEES ~80) and rejects good RTK fixes for good.
    base = LocalizationConfig().ekf.dead_reckoning.noise
    rough = LocalizationConfig.from_dict({"odometry_noise_scale": 9}).ekf.dead_reckoning.noise
    cov0 = base.body_covariance(0.05, 0.0, 0.01, 1)
    cov9 = rough.body_covariance(0.05, 0.0, 0.01, 1)
    floor = base.floor_var_m2
    assert cov9[0, 0] - floor == pytest.approx(9 * (cov0[0, 0] - floor))
    assert cov9[1, 1] - floor == pytest.approx(9 * (cov0[1, 1] - floor))
    assert cov9[2, 2] == pytest.approx(cov0[2, 2])  # heading left alone: the compass bounds it
    for bad in (0, -1, float("nan")):
        with pytest.raises(ValueError, match="noise scale"):
            LocalizationConfig.from_dict({"odometry_noise_scale": bad})
