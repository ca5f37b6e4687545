"""EXP-1 and EXP-2 replicas (thesis 6.4.1.2, 6.4.1.4, 6.4.2) through the headless runner with
the kinematic backend; every estimator is fed the same sensor frames."""

from pathlib import Path

import pytest
from thesis_tables import EXP2_EKF_DR1

from robot_server.localization.experiments import format_tables, run_experiment


@pytest.mark.slow  # ~7 s alone, > 20 s on a loaded 2-core CI box
def test_exp1_replica_ordering_and_ekf_accuracy(tmp_path: Path) -> None:
    """7 m straight line, open loop, backlash on: final error odometry > dr1 > dr2 > EKF
    (thesis: odometry 0.51 m, dr 0.30 m), and the EKF within 0.02 m mean, 0.05 m max."""
    res = run_experiment("exp1", tmp_path)
    s = res.summary
    assert s["odometry"]["final"] > s["dr1"]["final"] > s["dr2"]["final"] > s["ekf"]["final"]
    assert s["ekf"]["mean_run"] <= 0.02 and s["ekf"]["max_run"] <= 0.05
    assert len(res.stops) == 17 and res.stops[-1]["X"] > 6.5  # 7 m walked, slightly curved
    assert "EXP1 summary" in format_tables(res)
    assert (tmp_path / "exp1" / "localization_error.png").stat().st_size > 10_000


@pytest.mark.slow
def test_exp2_replica_rtk_beats_table_6_6(tmp_path: Path) -> None:
    """Straight line at 0.04 m/s with RTK: EKF mean ≤ 0.010 m and max ≤ 0.025 m (thesis Table
    6.6: 0.016 / 0.045)."""
    res = run_experiment("exp2", tmp_path)
    ekf = res.summary["ekf"]
    assert ekf["mean_run"] <= 0.010 and ekf["max_run"] <= 0.025
    assert ekf["mean_stops"] < EXP2_EKF_DR1["mean"] and ekf["max_stops"] < EXP2_EKF_DR1["max"]
    assert len(res.stops) == 14
    assert res.summary["dr1"]["final"] > res.summary["ekf"]["final"]
