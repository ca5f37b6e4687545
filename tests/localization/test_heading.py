"""Compass heading: eq. 6.18 against Table 6.4, the 6-zone calibration (eq. 6.19) and the
second-order filter with its 5° gate (eq. 6.3-6.4, errata 2 and 4)."""

import numpy as np
import pytest
from thesis_tables import TABLE_6_4, TABLE_6_4_TYPO_ROW, THESIS_CAL_MAX_RESIDUAL_DEG

from robot_server.localization.heading import (
    HeadingFilter,
    HeadingFilterConfig,
    fit_compass_calibration,
    raw_compass_angle,
    wrap_angle,
)
from sim.sensors import CompassConfig, SensorsConfig, record_calibration_spin


def test_eq_6_18_reproduces_table_6_4() -> None:
    ok = np.arange(len(TABLE_6_4)) != TABLE_6_4_TYPO_ROW
    a = raw_compass_angle(TABLE_6_4[ok, 0], TABLE_6_4[ok, 1])
    # Row 1 by hand: atan2((2.0673-2.488987)/1.371311, (1.8564-2.471974)/1.437199) = -2.5189
    assert raw_compass_angle(2.0673, 1.8564) == pytest.approx(-2.5189, abs=1e-4)
    assert np.max(np.abs(wrap_angle(a - TABLE_6_4[ok, 2]))) < np.radians(0.01)


def test_calibration_fitted_on_table_6_4_matches_the_thesis_residual() -> None:
    fit = fit_compass_calibration(TABLE_6_4[:, 2], TABLE_6_4[:, 3], zones=6)
    assert len(fit.calibration.knots) == 6
    assert fit.calibration.sense == -1.0  # the compass turns opposite to the DGPS angle
    assert np.degrees(fit.max_residual) <= THESIS_CAL_MAX_RESIDUAL_DEG


def test_calibration_from_a_simulated_spin_removes_the_distortion() -> None:
    cfg = SensorsConfig(compass=CompassConfig(mount_offset_deg=-138.0, distortion_deg=(4.0, 2.0)))
    alpha, ref = record_calibration_spin(cfg, seed=3)
    fit = fit_compass_calibration(alpha, ref)
    assert np.degrees(fit.max_residual) <= THESIS_CAL_MAX_RESIDUAL_DEG
    # Headings between the stops: the calibration holds there too, eq. 6.18 alone does not.
    yaw = np.linspace(-np.pi, np.pi, 361)
    raw = cfg.compass.raw_angle(yaw)
    err_cal = wrap_angle(fit.calibration.heading_from_raw(raw) - yaw)
    err_const = wrap_angle(-raw - yaw)
    err_const = wrap_angle(err_const - np.angle(np.mean(np.exp(1j * err_const))))
    assert np.degrees(np.max(np.abs(err_cal))) <= 1.1
    assert np.degrees(np.max(np.abs(err_const))) > 4.0


def test_fit_refuses_a_partial_spin() -> None:
    with pytest.raises(ValueError, match="gap"):
        fit_compass_calibration(np.linspace(0, np.pi, 20), -np.linspace(0, np.pi, 20))
    with pytest.raises(ValueError, match="shape"):
        fit_compass_calibration(np.zeros(10), np.zeros(9))


def test_filter_coefficients_by_hand() -> None:
    f = HeadingFilter()
    f.reset()
    f.prev2, f.prev = np.radians(10.0), np.radians(12.0)
    # 0.60*10 + 0.35*12 + 0.05*20 = 11.2 deg
    assert np.degrees(f.update(np.radians(20.0))) == pytest.approx(11.2)
    assert np.degrees(f.prev2) == pytest.approx(12.0)


def test_filter_on_the_circle_across_pi() -> None:
    f = HeadingFilter()
    f.prev2, f.prev = np.radians(179.0), np.radians(-179.0)
    # On the circle: 0.60*179 + 0.35*181 + 0.05*182 = 179.85 deg. The thesis's linear form
    # gives 0.60*179 + 0.35*(-179) + 0.05*(-178) = 35.85 deg (erratum 4).
    out = np.degrees(f.update(np.radians(-178.0)))
    assert out == pytest.approx(179.85)


def test_gate_keeps_the_previous_value() -> None:
    f = HeadingFilter()
    f.prev2 = f.prev = 0.0
    # A 120 deg spike would move the output by 0.05*120 = 6 deg > 5: keep 0 (erratum 2).
    assert f.update(np.radians(120.0)) == 0.0 and f.gated == 1
    # 90 deg moves it 4.5 deg: accepted.
    assert np.degrees(f.update(np.radians(90.0))) == pytest.approx(4.5)


def test_filter_config_validation() -> None:
    with pytest.raises(ValueError, match="sum|must be 1"):
        HeadingFilterConfig(gamma=0.6, beta=0.35, lam=0.1).validate()
    with pytest.raises(ValueError, match="gate_rad"):
        HeadingFilterConfig(gate_rad=0.0).validate()


def test_filter_converges_to_a_constant_heading_with_unit_gain() -> None:
    f = HeadingFilter()
    f.update(np.radians(170.0))
    for _ in range(400):
        out = f.update(np.radians(-175.0))
    assert np.degrees(out) == pytest.approx(-175.0, abs=0.01)
