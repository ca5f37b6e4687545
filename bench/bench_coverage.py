"""Benchmark: coverage planning time and coverage rate (issue 5).

1. Planning time for a 100 m × 100 m field with 20 obstacles (seeded, turned squares of
   1–4 m) at a 0.75 m swath — target ≤ 1 s — for the full planner (angle search + boundary
   passes), a fixed operator angle, and, as the baseline in the same run, the thesis's plain
   boustrophedon (fixed angle, no boundary passes). Coverage of field minus obstacles on a
   0.05 m grid for each.
2. Coverage rate [m²/h] at the nominal 0.05 m/s against the thesis's EXP-4 pattern
   (0.75 m × 0.05 m/s = 135 m²/h before turns): the planner's estimate for the big field, and
   the chapter-7 tracker in closed loop on an ideal crab/yaw body over EXP-4-like fields
   (swaths 2 m and 10 m), connectors walked thesis-style (spin, walk, spin) or as crab
   connectors (sideways, turning on the way, or keeping the heading).

Run: ``.venv/bin/python bench/bench_coverage.py``; writes ``bench/results/bench_coverage.json``.
"""

from __future__ import annotations

import json
import math
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import box

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from robot_server.gait.types import GaitMode  # noqa: E402
from robot_server.planning import (  # noqa: E402
    CoverageParams,
    CoveragePath,
    coverage_fraction,
    plan_coverage,
    swept_area,
)
from robot_server.tracking import PathTracker, TrackingParams  # noqa: E402

SWATH = 0.75
SPEED = 0.05
TARGET_PLAN_S = 1.0
THESIS_RATE = SWATH * SPEED * 3600.0  # 135 m²/h before turns


def big_field(seed: int = 5) -> tuple[shapely.Polygon, list[shapely.Polygon]]:
    """100 m × 100 m with 20 seeded obstacles (squares of 1–4 m turned 0–90°, ≥ 2 m apart)."""
    rng = np.random.default_rng(seed)
    obstacles: list[shapely.Polygon] = []
    while len(obstacles) < 20:
        c = rng.uniform(5, 95, 2)
        s = rng.uniform(1, 4)
        o = affinity.rotate(box(c[0] - s / 2, c[1] - s / 2, c[0] + s / 2, c[1] + s / 2),
                            rng.uniform(0, 90))
        if all(o.distance(q) > 2 for q in obstacles):
            obstacles.append(o)
    return box(0, 0, 100, 100), obstacles


def time_plan(field, obstacles, params: CoverageParams, repeats: int = 3):
    """Median wall and CPU time [s] of ``repeats`` plans (the CPU time is what the planner
    costs; the wall time also counts other processes sharing the cores)."""
    wall, cpu, path = [], [], None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        path = plan_coverage(field, params, obstacles=obstacles, start=(1.0, 1.0))
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    assert path is not None
    return statistics.median(wall), statistics.median(cpu), path


def fly(path: CoveragePath, params: TrackingParams, dt: float = 0.1,
        t_max: float = 1e5) -> tuple[float, np.ndarray]:
    """Mission time [s] and body track (N, 2) of the tracker on an ideal crab/yaw body."""
    tr = PathTracker(path, params)
    x, y = path.segments[0].start
    yaw = path.segments[0].heading
    track = [(x, y)]
    t = 0.0
    while t < t_max:
        out = tr.step(x, y, yaw, dt)
        if out.done:
            return t, np.asarray(track)
        c = out.command
        if c.mode is not GaitMode.SPIN:
            x += c.speed * math.cos(yaw + c.crab_angle) * dt
            y += c.speed * math.sin(yaw + c.crab_angle) * dt
        yaw += c.yaw_rate * dt
        track.append((x, y))
        t += dt
    raise RuntimeError("mission did not finish")


def main() -> None:
    field, obstacles = big_field()
    free = field.difference(shapely.union_all(obstacles))
    rows = []
    for name, params in (
        ("baseline: thesis boustrophedon (0°, no boundary passes)",
         CoverageParams(SWATH, angle_deg=0.0, boundary_passes=False)),
        ("operator angle 0° + boundary passes", CoverageParams(SWATH, angle_deg=0.0)),
        ("angle search + boundary passes", CoverageParams(SWATH)),
    ):
        dt, cpu, path = time_plan(field, obstacles, params)
        cov = coverage_fraction(free, swept_area(path, SWATH))
        t_walk = path.time_estimate(SPEED)
        t_turn = path.time_estimate(SPEED, spin_rate=TrackingParams().max_yaw_rate)
        rows.append({
            "planner": name, "plan_time_s": round(dt, 3), "plan_cpu_s": round(cpu, 3),
            "segments": len(path),
            "length_m": round(path.length, 1), "angle_deg": round(math.degrees(path.angle), 2),
            "coverage_fraction": round(cov, 5),
            "rate_m2_per_h_no_turns": round(free.area / t_walk * 3600, 1),
            "rate_m2_per_h_with_spins": round(free.area / t_turn * 3600, 1),
        })
    print(f"Planning, 100 m × 100 m, 20 obstacles, swath {SWATH} m (target ≤ {TARGET_PLAN_S} s)")
    print(f"{'planner':58s} {'wall s':>7s} {'cpu s':>6s} {'segs':>6s} {'length m':>9s}"
          f" {'cover':>7s} {'m²/h':>7s} {'m²/h+turns':>10s}")
    for r in rows:
        print(f"{r['planner']:58s} {r['plan_time_s']:7.3f} {r['plan_cpu_s']:6.3f} "
              f"{r['segments']:6d} "
              f"{r['length_m']:9.1f} {r['coverage_fraction']:7.4f} "
              f"{r['rate_m2_per_h_no_turns']:7.1f} {r['rate_m2_per_h_with_spins']:10.1f}")

    # Coverage rate of EXP-4-like fields in closed loop (ideal body, thesis gains).
    modes = {
        "spin-turn-spin (thesis)": TrackingParams(connector_mode="spin"),
        "crab connector, turning on the way": TrackingParams(connector_mode="crab"),
        "crab connector, keeping the heading": TrackingParams(connector_mode="crab",
                                                              connector_turn=False),
    }
    loops = []
    for swath_len, n in ((2.0, 6), (10.0, 6)):
        f = box(0.0, -SWATH / 2, swath_len, (n - 0.5) * SWATH)
        path = plan_coverage(f, CoverageParams(SWATH, angle_deg=0.0), start=(0.0, 0.0))
        base = None
        for mname, tp in modes.items():
            t, track = fly(path, tp)
            cov = coverage_fraction(f, swept_area(track, SWATH))
            base = base or t
            loops.append({
                "field": f"{swath_len:g} m × {n} swaths", "mode": mname,
                "mission_time_s": round(t, 1), "vs_thesis_mode": round(t / base, 3),
                "coverage_fraction": round(cov, 4),
                "rate_m2_per_h": round(f.area / t * 3600, 1),
            })
    print(f"\nCoverage rate at {SPEED} m/s, ideal crab/yaw body, thesis gains "
          f"(thesis EXP-4 pattern before turns: {THESIS_RATE:.0f} m²/h)")
    print(f"{'field':18s} {'connectors':38s} {'time s':>8s} {'ratio':>6s} {'cover':>7s}"
          f" {'m²/h':>7s}")
    for r in loops:
        print(f"{r['field']:18s} {r['mode']:38s} {r['mission_time_s']:8.1f} "
              f"{r['vs_thesis_mode']:6.3f} {r['coverage_fraction']:7.4f} {r['rate_m2_per_h']:7.1f}")

    out = {
        "benchmark": "bench_coverage",
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
        "target_plan_time_s": TARGET_PLAN_S,
        "thesis_rate_m2_per_h": THESIS_RATE,
        "planning": rows,
        "closed_loop": loops,
    }
    dest = ROOT / "bench" / "results" / "bench_coverage.json"
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(json.dumps(out, indent=2) + "\n")
    print(f"\n→ {dest.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
