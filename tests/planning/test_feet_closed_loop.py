"""Multi-lane surveys through the public runner (``sim.run.run_scenario``) with detection on:
kinematic backend, RTK DGPS + EKF, the feet planner's path, the real gait, arm, detector model
and alarm merger (issue 13). Mines and clutter lie under the lanes' centre lines, away from
every foot band (mines beside the lanes call for detours, tested with the robot loop)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely
from survey_fields import survey_scenario

from robot_server.planning.survey import mission_time
from robot_server.scanning import SweepParams
from sim.detector import DetectorParams, detectable
from sim.run import run_scenario
from sim.scenario import parse_scenario


@pytest.mark.slow
@pytest.mark.parametrize(("name", "field", "seed", "mine_every_m"), [
    # CI runs a 12 m² rectangle (four lanes, turns at both ends); the 30 m² rectangle and
    # the 36 m² L (1-2 min each, issue 13's field sizes) with the long suite.
    ("rectangle 4 m × 3 m", [[0, 0], [4, 0], [4, 3], [0, 3]], 1, 2.0),
    pytest.param("rectangle 6 m × 5 m", [[0, 0], [6, 0], [6, 5], [0, 5]], 1, 4.0,
                 marks=pytest.mark.long),
    pytest.param("L 8 m × 6 m", [[0, 0], [8, 0], [8, 3], [4, 3], [4, 6], [0, 6]], 2, 4.0,
                 marks=pytest.mark.long),
])
def test_multi_lane_survey_runs_to_the_end_on_swept_ground(tmp_path: Path, name: str,
                                                          field: list, seed: int,
                                                          mine_every_m: float) -> None:
    sc, path = survey_scenario(field, 0.75, seed, mine_every_m=mine_every_m)
    assert sum(1 for s in path if s.kind.value == "sweep") >= 4  # multi-lane, turns at both ends
    s = run_scenario(parse_scenario(sc), tmp_path / "run", progress=False, plots=False)
    # The mission ran to its end, and no foot came down on ground not swept at the time, nor
    # on a mine.
    assert s["end_reason"] == "mission_complete", (name, s["end_reason"], s["stop_reasons"])
    assert s["touchdowns_outside_swept"] == 0, name
    assert s["mine_touchdowns"] == 0 and s["mines_found"] == s["mines_total"] > 0
    assert s["swept_field_fraction"] >= 0.98, (name, s["swept_field_fraction"])
    # The planner's mission-time estimate (the station's and the robot's ETA) is within 15 %
    # of the simulated time (measured: −6 % on the 6 m × 5 m rectangle, −8 % on the L; the
    # gait's own stops and the start-up of each walk are not modelled).
    eta = mission_time(path, sc["speed_mps"]).total_s
    assert abs(eta / s["sim_time_s"] - 1.0) < 0.15, (name, eta, s["sim_time_s"])


RECT_FIELD = [[0, 0], [6, 0], [6, 5], [0, 5]]
L_FIELD = [[0, 0], [8, 0], [8, 3], [4, 3], [4, 6], [0, 6]]


@pytest.mark.long  # 1–3 min each on this machine (a stuck run: up to 10): long-tests.sh
@pytest.mark.timeout(3600)
@pytest.mark.parametrize(("field", "seed"), [
    (RECT_FIELD, 0),
    (RECT_FIELD, 1),  # 12-24: stopped for good at 49 s before the gait pressed hovering feet
    *((RECT_FIELD, s) for s in range(2, 7)),
    *((L_FIELD, s) for s in range(6)),
])
@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_mines_beside_lanes_at_lane_ends_and_in_turns_end_in_detours_or_remnants(
        tmp_path: Path, field: list, seed: int,
        backend: str) -> None:
    """Issue 13's acceptance with mines where they hurt (``survey_fields.hurting_scenario``):
    the survey ends ``mission_complete`` — around each alarm by a detour, a re-plan or a
    remnant — never with a foot on a mine or on unswept ground, remnants ≤ 3 % of the field
    and the rest swept; on the kinematic backend and on MuJoCo (docs/coverage.md has both
    tables)."""
    from survey_fields import hurting_scenario

    sc, _ = hurting_scenario(field, 0.75, seed)
    sc["backend"] = backend
    s = run_scenario(parse_scenario(sc), tmp_path / "run", progress=False, plots=False)
    assert s["end_reason"] == "mission_complete", (s["end_reason"], s["stop_reasons"])
    assert s["touchdowns_outside_swept"] == 0 and s["mine_touchdowns"] == 0
    assert s["remnant_fraction"] is not None and s["remnant_fraction"] <= 0.03, s["remnants"]
    assert s["swept_field_fraction"] >= 0.97 * (1.0 - s["remnant_fraction"])
    # Every rated mine is alarmed within 0.05 m, but those in a remnant (left for the
    # deminers to clear by hand, which is what a remnant says).
    rem = shapely.union_all([shapely.Polygon(r["polygon"]) for r in s["remnants"]])
    alarms = np.loadtxt(tmp_path / "run" / "alarms.csv", delimiter=",", skiprows=1,
                        usecols=(2, 3), ndmin=2)
    for mine in sc["mines"]:
        if not detectable(mine["metal_g"], mine["depth_m"], SweepParams().footprint_radius_m,
                          DetectorParams()) or rem.buffer(0.1).contains(
                              shapely.Point(mine["x"], mine["y"])):
            continue
        d = np.hypot(alarms[:, 0] - mine["x"], alarms[:, 1] - mine["y"]).min(initial=np.inf)
        assert d <= 0.05, (mine, d)
