"""The headless runner end to end (DESIGN contract): real gait, real kinematic backend, real
tracker; every file with the contract's columns; the same seed gives identical outputs."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim.run import ALARM_COLUMNS, FOOTHOLD_COLUMNS, TRAJECTORY_COLUMNS, run_scenario
from sim.scenario import parse_scenario

ROOT = Path(__file__).resolve().parents[2]

SCENARIO = {
    "seed": 3,
    "duration_s": 25,
    "forbidden": [{"x": 0.9, "y": 0.35, "radius_m": 0.025},
                  {"x": 1.0, "y": -0.4, "radius_m": 0.025}],
    "mines": [{"x": 2.0, "y": 1.1, "depth_m": 0.05, "metal_g": 1.0}],
    "effects": [{"type": "foot_slip", "sigma_m": 0.002, "max_m": 0.005}],
    "start": {"x": 0.0, "y": 0.0, "yaw_deg": 10},
    "mission": {"type": "path", "points": [[0.0, 0.0], [3.0, 0.5]]},
}
TIMING = ("wall_time_s", "real_time_factor")


def read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    with path.open() as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict]:
    sc = parse_scenario(SCENARIO)
    a, b = tmp_path_factory.mktemp("a"), tmp_path_factory.mktemp("b")
    summary = run_scenario(sc, a, progress=False)
    run_scenario(sc, b, progress=False, plots=False)
    return a, b, summary


def test_every_contract_file_with_its_columns(two_runs: tuple[Path, Path, dict]) -> None:
    out, _, summary = two_runs
    header, traj = read_csv(out / "trajectory.csv")
    assert tuple(header) == TRAJECTORY_COLUMNS
    # One row per 0.1 s control tick over the 25 s (unless the path ended earlier).
    assert len(traj) == summary["ticks"] and 0 < len(traj) <= 250
    t = np.array([float(r[0]) for r in traj])
    np.testing.assert_allclose(np.diff(t), 0.1, atol=1e-9)
    assert {r[11] for r in traj} <= {"crab", "circular", "spin"}
    header, feet = read_csv(out / "footholds.csv")
    assert tuple(header) == FOOTHOLD_COLUMNS
    assert len(feet) == summary["footholds"]
    assert all(1 <= int(r[1]) <= 6 for r in feet)
    assert np.allclose([float(r[4]) for r in feet], 0.0)  # flat ground: touchdowns at z = 0
    header, alarms = read_csv(out / "alarms.csv")
    assert tuple(header) == ALARM_COLUMNS and alarms == []
    s = json.loads((out / "summary.json").read_text())
    for key in ("forbidden_footholds", "min_stability_margin_m", "localization_error_mean_m",
                "localization_error_max_m", "transverse_error_rms_m", "transverse_error_max_m",
                "coverage_fraction", "mines_found", "mines_total", "sim_time_s", "wall_time_s",
                "real_time_factor", "stop_reasons", "not_yet_used"):
        assert key in s
    # The mine lies 0.9 m beside the path, out of the sweep's reach (half width 0.58 +
    # footprint 0.075 m): detection runs, finds nothing, and every foot lands on swept ground.
    assert s["mines_total"] == 1 and s["mines_found"] == 0 and s["not_yet_used"] == []
    assert s["touchdowns_outside_swept"] == 0 and s["mine_touchdowns"] == 0
    assert s["footholds"] > 0
    assert s["localization_error_max_m"] == 0.0  # localization: truth
    assert s["sim_time_s"] == pytest.approx(0.1 * len(traj))
    for png in s["plots"]:
        assert (out / png).stat().st_size > 10_000


def test_same_seed_identical_outputs(two_runs: tuple[Path, Path, dict]) -> None:
    a, b, _ = two_runs
    for name in ("trajectory.csv", "footholds.csv", "alarms.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    sa = json.loads((a / "summary.json").read_text())
    sb = json.loads((b / "summary.json").read_text())
    for s in (sa, sb):
        for k in (*TIMING, "plots"):
            s.pop(k, None)
    assert sa == sb


def test_footholds_are_the_backends_true_touchdowns(two_runs: tuple[Path, Path, dict]) -> None:
    out, _, summary = two_runs
    _, feet = read_csv(out / "footholds.csv")
    xy = np.array([[float(r[2]), float(r[3])] for r in feet])
    zones = np.array([[0.9, 0.35], [1.0, -0.4]])
    d = np.linalg.norm(xy[:, None] - zones[None], axis=-1).min(axis=1)
    assert summary["forbidden_footholds"] == int((d < 0.025).sum())
    # Thesis 3.12: with known forbidden zones no foot lands in one.
    assert summary["forbidden_footholds"] == 0
    assert summary["safety_disc_footholds"] == int((d < 0.075).sum())


def test_cli_run_writes_the_files(tmp_path: Path) -> None:
    p = tmp_path / "s.json"
    p.write_text(json.dumps({**SCENARIO, "duration_s": 3}))
    r = subprocess.run([sys.executable, "-m", "sim", "run", str(p), "--out", str(tmp_path / "o"),
                        "--no-plots"], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "not yet used" not in r.stdout
    assert "detection: 0 alarms, mines found 0/1" in r.stdout
    for name in ("trajectory.csv", "footholds.csv", "alarms.csv", "summary.json"):
        assert (tmp_path / "o" / name).exists()


def test_ekf_localization_with_sensors_is_wired(tmp_path: Path) -> None:
    # The controller trusts the EKF (encoders + compass + RTK DGPS, SPEC §3) instead of the
    # truth: the estimate differs from the truth, but stays within a few centimetres over a
    # short walk, and its covariance is reported.
    sc = parse_scenario({**SCENARIO, "duration_s": 15, "localization": "ekf",
                         "sensors": {"dgps": {"mode": 4}},
                         "effects": [{"type": "backlash", "shift_m": 0.002}]})
    s = run_scenario(sc, tmp_path, progress=False, plots=False)
    assert 0.0 < s["localization_error_mean_m"] < 0.05
    _, traj = read_csv(tmp_path / "trajectory.csv")
    assert all(float(r[7]) > 0 and float(r[8]) > 0 for r in traj[1:])


def test_coverage_mission_plans_over_the_field_and_spins_onto_the_first_swath(
    tmp_path: Path,
) -> None:
    # Thesis 7.3.4: at each segment start the robot spins in place until the azimuth error is
    # small. Starting at yaw 90° across swaths planned along the field, the first ticks spin.
    sc = parse_scenario({"seed": 2, "duration_s": 8, "start": {"x": 0.0, "y": 0.0,
                                                              "yaw_deg": 90},
                         "field": [[-0.5, -0.5], [2.5, -0.5], [2.5, 1.5], [-0.5, 1.5]],
                         "mission": {"type": "coverage", "swath_m": 0.75}})
    s = run_scenario(sc, tmp_path, progress=False, plots=False)
    _, traj = read_csv(tmp_path / "trajectory.csv")
    assert traj[0][11] == "spin" and traj[0][10] == "0"
    assert 0.0 < s["coverage_fraction"] < 0.5  # 8 s of a ~6 m survey
