"""Benchmark: foothold search over all N³ candidate triples (thesis 3.9, 3.11).

The thesis checks 15³ = 3375 triples in < 0.07 s on a Pentium III inside a 0.1 s control
period. Compares, in the same run, the vectorized ``search_footholds`` with the per-triple
Python loop ``search_footholds_loop`` for N = 15 (3,375 triples) and N = 40 (64,000), on a
field of forbidden discs (4 per m²). Targets: N = 15 ≤ 1 ms, N = 40 ≤ 10 ms, ≥ 50× the loop.

Run: ``.venv/bin/python bench/bench_footholds.py``; writes ``bench/results/footholds.json``.
"""

from __future__ import annotations

import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from robot_server.gait import GaitParams, TerrainMap  # noqa: E402
from robot_server.gait.footholds import (  # noqa: E402
    SearchInput,
    search_footholds,
    search_footholds_loop,
)
from robot_server.gait.transfer import ground_flow, kinematic_time, work_volume_bounds  # noqa: E402
from robot_server.model import SILO6, TRIPODS, candidate_footholds  # noqa: E402

TARGET_MS = {15: 1.0, 40: 10.0}
MIN_SPEEDUP = 50.0


def problem(n: int, speed: float = 0.025) -> SearchInput:
    robot, p = SILO6(), GaitParams()
    lo, hi, _, _ = work_volume_bounds(robot)
    legs, sup = list(TRIPODS[0]), list(TRIPODS[1])
    v = np.array([speed, 0.0])
    feet = robot.nominal_feet()
    p1 = feet[legs].copy()
    p1[:, :2] = ground_flow(p1[:, :2], v, 0.0, p.t1)
    # Lifted by H_1 from the standing plane; phase 2 ends H_3/2 above flat ground.
    p1[:, 2] = -robot.standing_height + p.lift_height
    cands = tuple(np.column_stack([candidate_footholds(robot, leg, 0.0, n),
                                   np.full(n, -robot.standing_height + p.max_descent / 2)])
                  for leg in legs)
    kin_s = kinematic_time(feet[sup, :2], lo[sup], hi[sup], v, 0.0, p)
    return SearchInput(cands, p1, np.zeros(3, bool), lo[legs], hi[legs], v, 0.0,
                       speed * float(kin_s.min()))


def terrain(seed: int = 0) -> TerrainMap:
    rng = np.random.default_rng(seed)
    tm = TerrainMap()
    for _ in range(rng.poisson(4.0 * 2.0 * 1.6)):
        tm.add_forbidden(rng.uniform(-1.0, 1.0), rng.uniform(-0.8, 0.8), 0.025, 0.075)
    return tm


def median_time(fn, repeats: int, clock=time.perf_counter) -> float:  # noqa: ANN001
    """Median duration [s] of ``fn()`` over ``repeats`` calls. The CPU clock
    (``time.process_time``) is also reported: on a shared machine wall time includes waiting
    for a core."""
    times = []
    for _ in range(repeats):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return statistics.median(times)


def swept_margin_rows(params: GaitParams) -> list[dict]:
    """The search with unswept ground forbidden (``TerrainMap.swept_around`` probes the margin
    in 8 directions at radii half a cell apart, so its cost grows with the margin)."""
    tm = terrain()
    tm.require_swept = True
    tm.mark_swept_polygon(np.array([[-1.0, -0.655], [1.0, -0.655], [1.0, 0.655],
                                    [-1.0, 0.655]]))
    rows = []
    for n in (15, 40):
        prob = problem(n)
        base = None
        for margin in (0.02, 0.035):
            tm.swept_margin = margin
            t = median_time(lambda prob=prob: search_footholds(prob, params, tm.forbidden),
                            repeats=51 if n == 15 else 21, clock=time.process_time)
            base = base or t
            rows.append({"n": n, "swept_margin_m": margin, "cpu_ms": 1e3 * t,
                         "ratio": t / base})
    return rows


def main() -> dict:
    params, tm = GaitParams(), terrain()
    rows = []
    for n, speed in ((15, 0.025), (40, 0.025), (15, 0.05), (40, 0.05)):
        prob = problem(n, speed)
        fast = search_footholds(prob, params, tm.forbidden)
        full = search_footholds(prob, params, tm.forbidden, prune=False)
        slow = search_footholds_loop(prob, params, tm.forbidden)
        same = all(c.index == slow.index and abs(c.ev - slow.ev) < 1e-12 for c in (fast, full))
        reps = 51 if n == 15 else 21
        t_vec = median_time(lambda prob=prob: search_footholds(prob, params, tm.forbidden),
                            repeats=reps)
        t_full = median_time(lambda prob=prob: search_footholds(prob, params, tm.forbidden,
                                                                prune=False), repeats=reps)
        t_cpu = median_time(lambda prob=prob: search_footholds(prob, params, tm.forbidden),
                            repeats=reps, clock=time.process_time)
        t_loop = median_time(lambda prob=prob: search_footholds_loop(prob, params,
                                                                     tm.forbidden),
                             repeats=3 if n == 15 else 1)
        rows.append({
            "n": n, "speed_m_s": speed, "triples": n**3, "vectorized_ms": 1e3 * t_vec,
            "cpu_ms": 1e3 * t_cpu, "full_no_pruning_ms": 1e3 * t_full, "loop_ms": 1e3 * t_loop,
            "speedup": t_loop / t_vec, "speedup_full": t_loop / t_full,
            "target_ms": TARGET_MS[n],
            # Judged on CPU time: the machine is shared, wall time includes waiting for a core.
            "meets_target": 1e3 * t_cpu <= TARGET_MS[n] and t_loop / t_vec >= MIN_SPEEDUP,
            "same_result": bool(same), "level": fast.level, "n_valid": fast.n_valid,
        })
    print("| N | V [m/s] | triples | level | search [ms] | search CPU [ms] | "
          "full N³, no pruning [ms] | loop [ms] | speed-up (full) | target [ms] | ok | same |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['n']} | {r['speed_m_s']} | {r['triples']} | {r['level']} | "
              f"{r['vectorized_ms']:.3f} | {r['cpu_ms']:.3f} | {r['full_no_pruning_ms']:.2f} | "
              f"{r['loop_ms']:.0f} | "
              f"{r['speedup']:.0f}× ({r['speedup_full']:.0f}×) | ≤ {r['target_ms']:.0f} | "
              f"{'yes' if r['meets_target'] else 'NO'} | {'yes' if r['same_result'] else 'NO'} |")
    swept = swept_margin_rows(params)
    print("\nSwept ground required (a 1.31 m swath swept ahead, 4 zones per m²): the search "
          "at the old fixed swept margin and at stop 30's (0.02 + one σ of the head, ~0.035 m)")
    print("| N | swept margin [m] | search CPU [ms] | of the 0.02 m margin's |")
    print("|---|---|---|---|")
    for r in swept:
        print(f"| {r['n']} | {r['swept_margin_m']:.3f} | {r['cpu_ms']:.3f} | "
              f"{r['ratio']:.2f}× |")
    result = {
        "benchmark": "footholds",
        "swept_margin": swept,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "machine": platform.machine(),
        "rows": rows,
    }
    out = Path(__file__).resolve().parent / "results" / "footholds.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
