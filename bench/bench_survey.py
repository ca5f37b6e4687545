"""Benchmark: survey rate with detection on, and the detection pipeline's time per tick
(issue 8).

A coverage mission (0.75 m swath, nominal 0.05 m/s, EKF, kinematic backend) along one 5 m lane
(a 5 m × 0.75 m mined strip: the steady survey rate, without lane-end spins) over a seeded
random minefield at the default ``MinefieldParams`` (0.3 mines/m², 0.3 clutter items/m²) and
the default sweep, detector and alarm parameters; the robot starts on a cleared 0.7 m base
line. Baseline in the same run: the same mission with detection off (no scanning arm, feet
anywhere). Reported: the field area swept by the detector per hour [m²/h] (detection on) or
covered by the swath (off), the time the sweep-lead gate held or slowed the body, and the
wall time per control tick of the detection step (``DetectionPipeline.step``: sweep, merge,
zones, swept marking, gate) and of the simulator's detector model (``DetectorSim.sense``).
The thesis's EXP-4 rate before turns: 0.75 m × 0.05 m/s = 135 m²/h.

Run: ``.venv/bin/python bench/bench_survey.py [--fields 2]``; writes
``bench/results/bench_survey.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import robot_server.detection as detection  # noqa: E402
import sim.detector as sim_detector  # noqa: E402
from sim.minefield import MinefieldParams, generate_minefield  # noqa: E402
from sim.run import run_scenario  # noqa: E402
from sim.scenario import parse_scenario  # noqa: E402

LENGTH, WIDTH = 5.0, 0.75
MINED = [[0.0, 0.0], [LENGTH, 0.0], [LENGTH, WIDTH], [0.0, WIDTH]]
FIELD = [[-0.7, 0.0], [LENGTH, 0.0], [LENGTH, WIDTH], [-0.7, WIDTH]]
THESIS_RATE = 0.75 * 0.05 * 3600.0


class _Timer:
    """Wall time of every call of ``owner.name`` (monkeypatched for the run)."""

    def __init__(self, owner: object, name: str) -> None:
        self.owner, self.name = owner, name
        self.orig = getattr(owner, name)
        self.times: list[float] = []

    def __enter__(self) -> _Timer:
        orig, times = self.orig, self.times

        def timed(*a: object, **k: object) -> object:
            t0 = time.perf_counter()
            try:
                return orig(*a, **k)
            finally:
                times.append(time.perf_counter() - t0)

        setattr(self.owner, self.name, timed)
        return self

    def __exit__(self, *exc: object) -> None:
        setattr(self.owner, self.name, self.orig)

    def ms(self) -> float | None:
        return 1e3 * sum(self.times) / len(self.times) if self.times else None


def run(seed: int, detect: bool, out: Path) -> dict:
    mf = generate_minefield(MINED, MinefieldParams(), seed)
    sc = {"seed": seed, "duration_s": 900, "field": FIELD,
          "start": {"x": -0.7, "y": 0.375, "yaw_deg": 0}, "localization": "ekf",
          "mission": {"type": "coverage", "swath_m": 0.75}}
    if detect:
        sc.update(mf.to_scenario_entries())
        sc["sensors"] = {"detector": {}}
    with _Timer(detection.DetectionPipeline, "step") as t_det, \
            _Timer(sim_detector.DetectorSim, "sense") as t_sense:
        wall0 = time.perf_counter()
        s = run_scenario(parse_scenario(sc), out / f"{'on' if detect else 'off'}_{seed}",
                         progress=False, plots=False)
        wall = time.perf_counter() - wall0
    area = float(WIDTH * (LENGTH + 0.7))
    if detect:
        rate = s["survey_rate_m2_per_h"]
    else:
        rate = (s["coverage_fraction"] or 0.0) * area / s["sim_time_s"] * 3600.0
    return {
        "seed": seed, "detection": detect, "end_reason": s["end_reason"],
        "sim_time_s": s["sim_time_s"], "wall_s": round(wall, 2),
        "survey_rate_m2_per_h": rate,
        "swept_field_fraction": s.get("swept_field_fraction"),
        "coverage_fraction": s["coverage_fraction"],
        "sweep_stop_ticks": s.get("sweep_stop_ticks"),
        "sweep_slow_ticks": s.get("sweep_slow_ticks"),
        "ticks": s["ticks"], "alarms": s.get("alarms"), "mines_found": s.get("mines_found"),
        "mines_total": s.get("mines_total"),
        "detection_step_ms": t_det.ms(), "detector_model_ms": t_sense.ms(),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fields", type=int, default=2, help="seeded minefields (default 2)")
    a = ap.parse_args()
    out = Path("/tmp/bench_survey_runs")
    rows = [run(seed, detect, out) for seed in range(a.fields) for detect in (False, True)]
    print(f"{'seed':>4} {'detect':>6} {'end':>16} {'sim s':>7} {'m²/h':>7} {'stop %':>6} "
          f"{'det ms/tick':>11} {'model ms':>8}")
    for r in rows:
        stop = 100.0 * (r["sweep_stop_ticks"] or 0) / r["ticks"]
        print(f"{r['seed']:>4} {str(r['detection']):>6} {r['end_reason']:>16} "
              f"{r['sim_time_s']:>7.1f} {r['survey_rate_m2_per_h']:>7.1f} {stop:>6.1f} "
              f"{r['detection_step_ms'] or 0:>11.3f} {r['detector_model_ms'] or 0:>8.3f}")
    print(f"thesis EXP-4 rate before turns: {THESIS_RATE:.0f} m²/h")
    res = {"benchmark": "survey", "python": platform.python_version(),
           "machine": platform.machine(), "field_m": [LENGTH + 0.7, WIDTH],
           "thesis_rate_m2_per_h": THESIS_RATE, "runs": rows}
    path = ROOT / "bench" / "results" / "bench_survey.json"
    path.write_text(json.dumps(res, indent=2) + "\n")
    print(f"→ {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
