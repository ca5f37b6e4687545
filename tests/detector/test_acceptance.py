"""Issue 8 acceptance: full coverage missions over seeded random minefields through the
headless runner (``python -m sim run``, DESIGN contract). Skipped until the runner runs the
detector (its summary lists ``mines`` under ``not_yet_used``)."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from robot_server.scanning import SweepParams
from sim.detector import DetectorParams, detectable
from sim.minefield import Minefield, MinefieldParams, generate_minefield

ROOT = Path(__file__).resolve().parents[2]
FIELD = [[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]]


def run_mission(tmp: Path, seed: int, backend: str = "kinematic") -> tuple[Minefield, dict,
                                                                             Path]:
    mf = generate_minefield(FIELD, MinefieldParams(mine_density=0.3, clutter_density=0.3),
                            seed)
    scenario = {"seed": seed, "backend": backend, "duration_s": 3600, "field": FIELD,
                **mf.to_scenario_entries(), "start": {"x": 0.4, "y": 0.4, "yaw_deg": 0},
                "localization": "ekf", "mission": {"type": "coverage", "swath_m": 0.75}}
    path = tmp / f"scenario_{seed}.json"
    path.write_text(json.dumps(scenario))
    out = tmp / f"run_{backend}_{seed}"
    r = subprocess.run([sys.executable, "-m", "sim", "run", str(path), "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=3600)
    assert r.returncode == 0, r.stderr[-2000:]
    return mf, json.loads((out / "summary.json").read_text()), out


@pytest.fixture(scope="module")
def runner_ready() -> None:
    try:
        from sim.run import not_yet_used
        from sim.scenario import parse_scenario
    except ImportError as exc:
        pytest.skip(f"no headless runner yet ({exc})")
    probe = parse_scenario({"field": FIELD, "mines": [{"x": 1, "y": 1}],
                            "mission": {"type": "coverage", "swath_m": 0.75}})
    if "mines" in not_yet_used(probe):
        pytest.skip("the runner does not run the detector yet (sim.run.not_yet_used: mines)")


def _rows(path: Path) -> list[dict]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
@pytest.mark.parametrize(("seed", "backend"),
                         [(s, "kinematic") for s in range(30)] + [(s, "mujoco") for s in
                                                                 range(3)])
def test_full_mission(runner_ready: None, tmp_path: Path, seed: int, backend: str) -> None:
    mf, summary, out = run_mission(tmp_path, seed, backend)
    feet = np.array([[float(r["x"]), float(r["y"])] for r in _rows(out / "footholds.csv")])
    alarms = np.array([[float(r["x"]), float(r["y"])] for r in _rows(out / "alarms.csv")]
                      ).reshape(-1, 2)
    # No foot ever lands within a mine's radius.
    assert not mf.mines_near(feet).any()
    # Every mine above the detection threshold inside the field is alarmed within 0.05 m.
    rated = detectable(mf.metal, mf.depths, SweepParams().footprint_radius_m, DetectorParams())
    for i in np.flatnonzero(rated & mf.is_mine & mf.inside_field(mf.positions)):
        assert np.min(np.linalg.norm(alarms - mf.positions[i], axis=1)) <= 0.05
    # 95 % of alarms within 0.05 m of their object.
    near = np.min(np.linalg.norm(alarms[:, None] - mf.positions[None], axis=-1), axis=1)
    assert np.mean(near <= 0.05) >= 0.95
    assert summary["mines_total"] == len(mf.mines)
