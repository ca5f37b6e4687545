"""Benchmark: alarm exports vs number of alarms, and the detection pipeline per control tick.

Prints two tables and writes ``bench/results/bench_export.json``.

- Export time [s] for 1k / 10k / 100k alarms per format (GeoJSON, CSV, KML, GPX), with the
  baseline of the same run: reading the alarms out of SQLite (``Store.alarm_table``) plus
  the geodesy (``db.export.collect``) every export starts with. Target (issue 8): 100,000
  alarms in under 5 s for GeoJSON and CSV.
- Detection pipeline per 0.1 s tick [ms]: arm sweep + detector model + merger + swept-ground
  marking in the real ``TerrainMap``; baseline: the same without the terrain map. The survey
  rate [m²/h] is the swept area the terrain map holds after the run over the run's sim time.

Run: ``.venv/bin/python bench/bench_export.py [--max 100000]``
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from db.export import TEXT_EXPORTERS, collect  # noqa: E402
from db.store import AlarmIn, Store  # noqa: E402
from protocol.geo import Datum  # noqa: E402
from robot_server.gait.terrain import TerrainMap  # noqa: E402
from robot_server.model import SILO6  # noqa: E402
from robot_server.port import BodyPose  # noqa: E402
from robot_server.scanning import ScanningUnit  # noqa: E402
from sim.detector import DetectorSim  # noqa: E402
from sim.minefield import MinefieldParams, generate_minefield  # noqa: E402


def bench_exports(sizes: list[int]) -> list[dict]:
    rows = []
    for n in sizes:
        with tempfile.TemporaryDirectory() as tmp:
            s = Store(Path(tmp) / "b.db")
            s.add_field("B", datum=Datum(32630, 459059.70, 4462629.82),
                        boundary=[[0, 0], [200, 0], [200, 150], [0, 150]])
            s.add_mission("M", robot_id="R1", kind="coverage", field="B")
            rng = np.random.default_rng(n)
            xy = rng.uniform(0, 150, (n, 2))
            s.insert_alarms(AlarmIn(f"R1-{k + 1}", k + 1, 1.7e9 + k, "R1", "M",
                                    float(xy[k, 0]), float(xy[k, 1]), 0.011, 5.0, 4, 0.8,
                                    32630, 459059.70, 4462629.82) for k in range(n))
            t0 = time.perf_counter()
            data = collect(s, "B")
            t_collect = time.perf_counter() - t0
            row = {"alarms": n, "collect_s": t_collect}
            for fmt, fn in TEXT_EXPORTERS.items():
                t0 = time.perf_counter()
                text = fn(data, None)
                row[f"{fmt}_s"] = t_collect + time.perf_counter() - t0
                row[f"{fmt}_mb"] = len(text.encode()) / 1e6
            rows.append(row)
            s.close()
    return rows


def bench_pipeline(seconds: float = 120.0) -> dict:
    field = [[0, 0], [8, 0], [8, 1.6], [0, 1.6]]
    mf = generate_minefield(field, MinefieldParams(mine_density=0.3, clutter_density=0.3), 1)
    robot = SILO6()
    out = {}
    for label, with_map in (("baseline_no_map", False), ("with_terrain_map", True)):
        det = DetectorSim(mf, seed=1)
        terrain = TerrainMap(require_swept=True) if with_map else None
        unit = ScanningUnit("R1", terrain=terrain)
        if terrain is not None:
            unit.mark_start(BodyPose(-0.7, 0.8), robot)
        cov = np.diag([2.5e-5, 2.5e-5, 3e-6])
        dt, x = 0.1, -0.7
        ticks = int(seconds / dt)
        t_sum = 0.0
        for k in range(ticks):
            pose = BodyPose(x, 0.8)
            t0 = time.perf_counter()
            tick = unit.sweep(k * dt, dt, pose)
            sig, _ = det.sense(tick.head_body[:, :2] + [x, 0.8])
            unit.process(tick, sig, cov, 4, 0.8)
            t_sum += time.perf_counter() - t0
            lead = unit.arm_sweep.lead_m(pose, robot)
            x += 0.05 * dt if lead >= unit.arm_sweep.params.min_lead_m else 0.0
        out[f"{label}_ms_per_tick"] = 1000 * t_sum / ticks
        if terrain is not None:
            # Swept area the map holds, minus the start footprint, per hour of sim time.
            cells = int(terrain._swept.sum())  # raster cells (read-only use)
            area = cells * terrain.swept_resolution**2
            out["swept_area_m2"] = area
            out["survey_rate_m2_per_h"] = area / seconds * 3600
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--max", type=int, default=100_000)
    args = ap.parse_args()
    sizes = [n for n in (1_000, 10_000, 100_000) if n <= args.max]
    rows = bench_exports(sizes)
    print("export time [s] (including the SQLite read + geodesy baseline)")
    fmts = list(TEXT_EXPORTERS)
    print(f"{'alarms':>8} {'baseline':>9} " + " ".join(f"{f:>8}" for f in fmts))
    for r in rows:
        print(f"{r['alarms']:>8} {r['collect_s']:>9.3f} "
              + " ".join(f"{r[f + '_s']:>8.3f}" for f in fmts))
    pipe = bench_pipeline()
    print("\ndetection pipeline per 0.1 s tick [ms]")
    print(f"  baseline (no terrain map): {pipe['baseline_no_map_ms_per_tick']:.2f}")
    print(f"  with the real TerrainMap : {pipe['with_terrain_map_ms_per_tick']:.2f}")
    print(f"  survey rate at defaults  : {pipe['survey_rate_m2_per_h']:.0f} m²/h "
          f"(swept {pipe['swept_area_m2']:.1f} m² in 120 s incl. the start footprint)")
    res = {"exports": rows, "pipeline": pipe,
           "target": "100000 alarms GeoJSON/CSV < 5 s",
           "target_met": all(r["geojson_s"] < 5 and r["csv_s"] < 5 for r in rows
                             if r["alarms"] == 100_000)}
    path = ROOT / "bench" / "results" / "bench_export.json"
    path.write_text(json.dumps(res, indent=2))
    print(f"\nwrote {path.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
