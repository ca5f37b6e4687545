"""The EKF on MuJoCo's rough ground (2 cm RMS, 0.5 m wavelength), through the public runner:
the thesis's open-loop straight walk (EXP-1's scenario, 6 m, RTK at 10 Hz, the realistic
sensors), where the feet stumble. With fewer than three feet down between two frames the
leg odometry sees nothing of the body's motion (``OdometryStep.blind``); before the blind
frames had a variance (``DeadReckoningNoise.blind_var_m2_per_s``), an unseen slide of 2–4 cm left
the filter confident and wrong, every RTK fix after it was gated out ("DGPS disagrees with
dead reckoning") and the robot stood stopped for the rest of the run: 4 of 9 seeds ran out of
time, stopped 41–83 % of their ticks, mean NEES up to 99. Seeds 3 and 4 are two of them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from robot_server.localization.integrity import ALERT_LIMIT_M
from sim.run import run_scenario
from sim.scenario import parse_scenario

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("seed", [3, 4])
def test_the_ekf_stays_consistent_where_the_feet_stumble(tmp_path: Path, seed: int) -> None:
    sc = json.loads((ROOT / "scenarios" / "exp1_open_loop_7m.json").read_text())
    sc.update(seed=seed, backend="mujoco", effects=[],  # the slips are MuJoCo's own
              terrain={"type": "rough", "amplitude_m": 0.02, "wavelength_m": 0.5})
    sc["mission"]["distance_m"] = 6.0
    s = run_scenario(parse_scenario(sc), tmp_path / "run", progress=False, plots=False)
    li = s["localization_integrity"]
    assert s["end_reason"] == "mission_complete", (s["end_reason"], li)
    # Never stopped on doubt: the fixes stayed consistent with dead reckoning.
    assert li["stop_ticks"] == 0 and not li["alarms"], li
    # Consistent: the mean NEES of a 2-D position is 2 (measured 1.6 and 2.7; before: 6.3
    # and 28.8), and the error stays within the alert limit the feet need (measured 0.020
    # and 0.037 m; before 0.071 and 0.088 m).
    assert li["nees_mean"] < 6.0, li["nees_mean"]
    assert s["localization_error_max_m"] < ALERT_LIMIT_M, s["localization_error_max_m"]
