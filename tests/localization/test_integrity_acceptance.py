"""Issue 14 "Done when", through the public runner (``sim.run.run_scenario`` on
``parse_scenario(dict)``, its summary.json and trajectory.csv): the realistic sensor model,
the EKF's protection level and integrity alarm, and the stop they cause (today through
``budget_exceeded`` → the path tracker's zero speed; after the one-loop redesign through the
safety machine's ``Reason.INTEGRITY``).

Cost: the mis-fix runs (one seed each) are in CI; the 20-seed acceptance runs are
``slow`` (realistic consistency, ~1 min) and ``long`` (compass bias, ~2 min; a 5-seed sample of
it runs under ``slow``)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from sim.run import run_scenario
from sim.scenario import parse_scenario

ROOT = Path(__file__).resolve().parents[2]
EFFECTS = [{"type": "backlash", "shift_m": 0.003, "bias": 0.6, "jitter_m": 0.001},
           {"type": "foot_slip", "sigma_m": 0.002, "max_m": 0.006}]


def _scenario(name: str, **changes) -> dict:
    d = json.loads((ROOT / "scenarios" / name).read_text())
    d.update(changes)
    return d


def _run(d: dict, out: Path) -> tuple[dict, dict[str, np.ndarray]]:
    s = run_scenario(parse_scenario(d), out, progress=False, plots=False)
    with (out / "trajectory.csv").open() as f:
        rows = list(csv.DictReader(f))
    tr = {k: np.array([float(r[k]) for r in rows]) for k in ("t", "x", "y", "x_est", "y_est")}
    return s, tr


def _speed(tr: dict[str, np.ndarray]) -> np.ndarray:
    """True body speed [m/s] over each tick (the last tick repeats)."""
    v = np.hypot(np.diff(tr["x"]), np.diff(tr["y"])) / np.diff(tr["t"])
    return np.append(v, v[-1])


def _check_misfix_run(s: dict, tr: dict[str, np.ndarray], t0: float, t1: float,
                      out: Path) -> None:
    """The issue's mis-fix criteria on one run (mis-fix flagged RTK fixed from t0 to t1;
    ``out`` the run's directory)."""
    t, v = tr["t"], _speed(tr)
    li = s["localization_integrity"]
    # Stopped within 2 s of the first bad fix (it reaches the robot at t0 + the 0.05 s latency
    # rounded to the next tick), and stays stopped while the wrong fixes last.
    # "Stopped": the body no longer walks — under 1 cm in all while held — and no foot
    # touches down: a tripod in the air when the stop came holds its feet up (its footholds
    # were chosen at a pose now in doubt), and lands once the fix is consistent again.
    held = (t >= t0 + 0.1 + 2.0) & (t < t1)
    assert np.all(v[held] < 0.05), float(v[held].max())
    assert float(np.sum(v[held] * 0.1)) < 0.01
    stop = max(float(r["t"]) for r in csv.DictReader((out / "events.csv").open())
               if r["event"].startswith("stopped (localization_integrity)")
               and float(r["t"]) <= t0 + 2.1)  # (after an outage: stopped before t0)
    td = np.array([float(r["t"]) for r in csv.DictReader((out / "footholds.csv").open())])
    assert not np.any((td > stop) & (td < t1)), td[(td > stop) & (td < t1)]
    assert li["alarms"] and t0 <= li["alarms"][0]["t0"] <= t0 + 1.0
    assert "disagrees with dead reckoning" in li["alarms"][0]["reason"]
    assert li["refixes"] == 0  # nothing re-initialised onto the wrong fix
    # The true body never left its path by more than 0.05 m, no foot on unswept ground,
    # and the mission resumed after the mis-fix and completed.
    assert s["transverse_error_max_m"] <= 0.05
    assert s["touchdowns_outside_swept"] == 0
    assert s["end_reason"] == "mission_complete"
    assert np.any(v[t > t1] > 0.02)
    assert li["max_error_m"] < 0.05 and li["pl_bounds_fraction"] >= 0.999


def test_misfix_after_a_60s_outage_stops_then_resumes(tmp_path: Path) -> None:
    """scenarios/integrity_misfix.json: 60 s outage, then a 1 m mis-fix flagged RTK-fixed for
    60 s (the Trimble 5700 guide: wrong initialisations of 1–3 m, 1–4 min to detect)."""
    d = _scenario("integrity_misfix.json")
    s, tr = _run(d, tmp_path)
    _check_misfix_run(s, tr, 90.0, 150.0, tmp_path)


def test_misfix_while_walking_on_rtk_stops_within_two_seconds(tmp_path: Path) -> None:
    """The same 1 m mis-fix arriving while the robot walks on good RTK fixes (PL far below
    the alert limit): only the integrity alarm can stop it, within 2 s."""
    d = _scenario("integrity_misfix.json", seed=5)
    d["sensors"] = {"dgps": {"misfixes": [{"t0": 40, "t1": 70, "offset_m": [0.0, 1.0]}],
                             "quality_process": {}}, "detector": {}}
    s, tr = _run(d, tmp_path)
    t, v = tr["t"], _speed(tr)
    assert np.mean(v[(t > 30) & (t < 40)] > 0.02) > 0.8  # it was walking
    _check_misfix_run(s, tr, 40.0, 70.0, tmp_path)


def _consistency(seed: int, out: Path) -> dict:
    d = {"seed": seed, "duration_s": 150, "localization": "ekf", "effects": EFFECTS,
         "start": {"x": 0.0, "y": 0.0, "yaw_deg": 0},
         # The realistic default model (bias 10 mm / 120 s, latency 50 ms, random quality
         # changes) plus one float period in every run.
         "sensors": {"dgps": {"mode_schedule": [[60, 90, 5]]}},
         "mission": {"type": "path", "points": [[0, 0], [3, 0], [3, 1.5], [0, 1.5]]}}
    return run_scenario(parse_scenario(d), out, progress=False,
                        plots=False)["localization_integrity"]


def _check_consistency(seeds: range, out: Path) -> None:
    """NEES inside its 95 % band ≥ 80 % of ticks, true error inside 3σ ≥ 99 % of ticks, the
    protection level bounds the true error ≥ 99.9 % of ticks (pooled over ``seeds``)."""
    res = [_consistency(s, out / str(s)) for s in seeds]
    n = np.array([r["ticks"] for r in res], float)

    def pooled(key: str) -> float:
        return float(np.sum(n * np.array([r[key] for r in res])) / n.sum())

    assert pooled("nees_in_band_fraction") >= 0.80, [r["nees_in_band_fraction"] for r in res]
    assert pooled("within_3sigma_fraction") >= 0.99
    assert pooled("pl_bounds_fraction") >= 0.999
    assert all(r["alarm_ticks"] == 0 for r in res)  # no false integrity alarm


@pytest.mark.slow  # CI's sample: 5 runs of 150 s
def test_realistic_model_consistency_sample(tmp_path: Path) -> None:
    _check_consistency(range(5), tmp_path)


@pytest.mark.long  # scripts/long-tests.sh: 20 runs, ~3 min on a loaded core
def test_realistic_model_consistency_over_20_seeds(tmp_path: Path) -> None:
    _check_consistency(range(20), tmp_path)


def test_the_thesis_filter_is_overconfident_in_the_realistic_world(tmp_path: Path) -> None:
    """The old white-noise filter (``"model": "white"``) on the realistic sensors: it reports
    σ ≈ 1 mm while the RTK bias puts the truth ~10 mm away, so its NEES leaves the band (the
    review's 0.9 %); the realistic filter on the same frames stays consistent."""
    base = {"seed": 2, "duration_s": 90, "localization": "ekf", "effects": EFFECTS,
            "mission": {"type": "open_loop", "distance_m": 4.0}}
    old = run_scenario(parse_scenario({**base, "localization_config": {"model": "white"}}),
                       tmp_path / "white", progress=False, plots=False)
    new = run_scenario(parse_scenario(base), tmp_path / "real", progress=False, plots=False)
    assert old["localization_integrity"]["nees_in_band_fraction"] < 0.3
    assert new["localization_integrity"]["nees_in_band_fraction"] > 0.8


def _compass_bias_run(seed: int, out: Path) -> bool:
    """60 s outage + 30 s float + 3° compass bias: True when the robot never walked with a
    true error ≥ 0.05 m (it stopped before, or the error never got there)."""
    d = _scenario("integrity_compass_bias.json", seed=seed)
    s, tr = _run(d, out)
    err = np.hypot(tr["x"] - tr["x_est"], tr["y"] - tr["y_est"])
    v = _speed(tr)
    assert s["end_reason"] == "mission_complete"
    return bool(np.all(err[v > 0.005] < 0.05))


@pytest.mark.slow
def test_outage_float_and_compass_bias_stop_in_time_sample(tmp_path: Path) -> None:
    """The CI sample (5 seeds) of the long acceptance below: every seed must pass."""
    assert all(_compass_bias_run(s, tmp_path / str(s)) for s in range(5))


@pytest.mark.long  # scripts/long-tests.sh
def test_outage_float_and_compass_bias_stop_in_time_20_seeds(tmp_path: Path) -> None:
    """≥ 95 % of 20 seeds stop before the true error reaches 0.05 m."""
    ok = [_compass_bias_run(s, tmp_path / str(s)) for s in range(20)]
    assert np.mean(ok) >= 0.95, ok
