"""Benchmark: survey rate with detection on (issue 13).

Closed-loop coverage missions through the public runner (``sim.run.run_scenario``: kinematic
backend, RTK EKF, free gait, scanning arm, detector model, alarm merger, swept-ground rule) on
square fields of 10 m × 10 m and 20 m × 20 m, at the default swath (0.75 m) and at the widest
safe swath (``planning.survey.max_swath_m``, 1.04 m), over a few seeds. Survey rate [m²/h] =
swept field area ÷ mission time including turns and waits (``summary.json``'s
``survey_rate_m2_per_h``), beside the thesis's 0.75 m × 0.05 m/s = 135 m²/h before turns and
the planner's own estimate (``planning.survey.mission_time``).

The fields hold buried mines and metal clutter, placed for now where no foot needs to go:
on the lanes' centre lines (under the body), more than 0.9 m from their ends (mines in the
feet's way call for detours, another issue's work). Mines: one per 4 m of lane, seeded;
clutter: the seeded generator's (1 /m²) items that fall there.

The kinematic backend's speed is measured first (a 60 s sim run) and printed with the
expected wall time of each run; the 20 m × 20 m runs (3–4 h of simulated time each) run only
with ``--big``.

Beside each rate the bench prints its bound (``planning.survey.survey_rate_bound_m2_per_h``):
the path walked at the commanded speed with every turn at the tracker's yaw-rate limit and no
wait for the arm — no survey of that path at those limits is faster.

Run: ``.venv/bin/python bench/bench_survey.py [--seeds 2] [--big]``; writes
``bench/results/bench_survey.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

sys.path.insert(0, str(ROOT / "tests" / "planning"))

from survey_fields import survey_scenario  # noqa: E402

from robot_server.planning.survey import (  # noqa: E402
    max_swath_m,
    mission_time,
    survey_rate_bound_m2_per_h,
)
from robot_server.tracking import TrackingParams  # noqa: E402
from sim.run import run_scenario  # noqa: E402
from sim.scenario import parse_scenario  # noqa: E402

THESIS_RATE = 0.75 * 0.05 * 3600.0
SPEED = 0.05


def scenario(side: float, swath: float, seed: int) -> tuple[dict, object]:
    return survey_scenario([[0, 0], [side, 0], [side, side], [0, side]], swath, seed,
                           speed=SPEED)


def backend_speed() -> float:
    """Real-time factor [sim s / wall s] of a 60 s detection run on a 6 m × 5 m field."""
    sc, _ = scenario(6.0, 0.75, 0)
    sc["duration_s"] = 60.0
    t0 = time.perf_counter()
    run_scenario(parse_scenario(sc), Path("/tmp/bench_survey_runs/speed"), progress=False,
                 plots=False)
    return 60.0 / (time.perf_counter() - t0)


def run(side: float, swath: float, seed: int, out: Path, rtf: float) -> dict:
    sc, path = scenario(side, swath, seed)
    eta = mission_time(path, SPEED)
    tqdm.write(f"{side:.0f} m × {side:.0f} m, swath {swath:.3f} m, seed {seed}: "
               f"{len(sc['mines'])} mines, {len(sc['clutter'])} clutter, estimate "
               f"{eta.total_s:.0f} s sim ≈ {eta.total_s / rtf / 60:.0f} min wall")
    t0 = time.perf_counter()
    s = run_scenario(parse_scenario(sc), out / f"{side:.0f}_{swath:.3f}_{seed}", progress=True,
                     plots=False)
    wall = time.perf_counter() - t0
    return {
        "field_m": side, "swath_m": swath, "seed": seed, "end_reason": s["end_reason"],
        "sim_time_s": s["sim_time_s"], "wall_s": round(wall, 1),
        "survey_rate_m2_per_h": s.get("survey_rate_m2_per_h"),
        "swept_field_fraction": s.get("swept_field_fraction"),
        "rate_bound_m2_per_h": survey_rate_bound_m2_per_h(
            path, side * side, SPEED, TrackingParams().max_yaw_rate),
        "eta_s": eta.total_s, "eta_error": eta.total_s / s["sim_time_s"] - 1.0,
        "eta_walk_s": eta.walk_s, "eta_spin_s": eta.spin_s, "eta_wait_s": eta.wait_s,
        "spins": eta.spins, "path_m": path.length,
        "touchdowns_outside_swept": s.get("touchdowns_outside_swept"),
        "mine_touchdowns": s.get("mine_touchdowns"), "mines_total": s.get("mines_total"),
        "mines_found": s.get("mines_found"), "alarms": s.get("alarms"),
        "clutter_total": s.get("clutter_total"),
    }


def _stats(xs: list[float]) -> str:
    if not xs:
        return "—"
    if len(xs) == 1:
        return f"{xs[0]:.1f}"
    return f"{np.mean(xs):.1f} ± {np.std(xs, ddof=1):.1f} ({min(xs):.1f}–{max(xs):.1f})"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=2, help="seeds per 10 m field (default 2)")
    ap.add_argument("--big-seeds", type=int, default=1, help="seeds per 20 m field")
    ap.add_argument("--big", action="store_true", help="also the 20 m × 20 m fields")
    ap.add_argument("--side", type=float, default=10.0,
                    help="side [m] of the small square fields (default 10; 6 for a quick run)")
    a = ap.parse_args()
    out = Path("/tmp/bench_survey_runs")
    rtf = backend_speed()
    print(f"kinematic backend with detection: {rtf:.1f}× real time on this machine")
    jobs = [(a.side, sw, s) for sw in (0.75, max_swath_m()) for s in range(a.seeds)]
    if a.big:
        jobs += [(20.0, sw, s) for sw in (0.75, max_swath_m()) for s in range(a.big_seeds)]
    rows = [run(*j, out, rtf) for j in tqdm(jobs, desc="survey runs", unit="run")]
    print(f"\n{'field':>9} {'swath':>6} {'runs':>4} {'complete':>8} "
          f"{'rate m²/h (mean ± sd, range)':>34} {'bound':>6} {'ETA err':>8} {'unswept td':>10} "
          f"{'mine td':>7}")
    for side in sorted({r["field_m"] for r in rows}):
        for sw in sorted({r["swath_m"] for r in rows}):
            rs = [r for r in rows if r["field_m"] == side and r["swath_m"] == sw]
            if not rs:
                continue
            done = [r for r in rs if r["end_reason"] == "mission_complete"]
            print(f"{side:>4.0f}×{side:<4.0f} {sw:>6.3f} {len(rs):>4} {len(done):>8} "
                  f"{_stats([r['survey_rate_m2_per_h'] for r in done]):>34} "
                  f"{np.mean([r['rate_bound_m2_per_h'] for r in rs]):>6.1f} "
                  f"{np.mean([r['eta_error'] for r in done]) * 100 if done else 0:>7.1f}% "
                  f"{sum(r['touchdowns_outside_swept'] or 0 for r in rs):>10} "
                  f"{sum(r['mine_touchdowns'] or 0 for r in rs):>7}")
    print(f"thesis EXP-4 rate before turns: {THESIS_RATE:.0f} m²/h")
    res = {"benchmark": "survey", "python": platform.python_version(),
           "machine": platform.machine(), "processor": platform.processor(),
           "real_time_factor": rtf, "speed_mps": SPEED,
           "thesis_rate_m2_per_h": THESIS_RATE, "runs": rows}
    path = ROOT / "bench" / "results" / "bench_survey.json"
    path.write_text(json.dumps(res, indent=2) + "\n")
    print(f"→ {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
