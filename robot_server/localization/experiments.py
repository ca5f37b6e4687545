"""The thesis's localization experiments replayed in the simulator (thesis 6.4, SPEC §3).

    python -m robot_server.localization.experiments [exp1|exp2|all] [--out DIR]

Runs ``scenarios/exp1_open_loop_7m.json`` (EXP-1: 7 m straight line, open loop, backlash) and
``scenarios/exp2_rtk_stops.json`` (EXP-2: straight line at 0.04 m/s, RTK) with the headless
runner (``sim.run``), with *all four* estimators fed the same sensor frames (the controller
trusts the scenario's ``localization``), and prints tables shaped like thesis Tables 6.3 and
6.5–6.8 — stops P, true X, Y, estimated X, Y, Δx, Δy, Δ — next to the thesis's own numbers.

The thesis stopped the robot to measure its position; here the "stops" are checkpoints equally
spaced in time along the run (17 for EXP-1 like Table 6.3, 14 for EXP-2 like Table 6.6); the
true pose is known at every tick. Before each run the compass is calibrated by the thesis's
procedure (a simulated 41-stop spin, ``sim.sensors.record_calibration_spin``, then
``fit_compass_calibration``).

This module is a tool at the edge (it drives the simulator); the estimators never import sim.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from protocol.geo import Datum
from robot_server.localization import KINDS, LocalizationConfig, make_localizer
from robot_server.localization.heading import fit_compass_calibration
from robot_server.localization.odometry import PoseEstimate
from robot_server.model import SILO6
from robot_server.port import SensorFrame

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
EXPERIMENTS: dict[str, tuple[str, int]] = {
    "exp1": ("exp1_open_loop_7m.json", 17),
    "exp2": ("exp2_rtk_stops.json", 14),
}
"""Experiment name → (scenario file, number of stops)."""

THESIS_RESULTS: dict[str, dict[str, dict[str, float]]] = {
    # Δ [m] at the stops: final / mean / max, from the thesis's tables.
    "exp1": {
        "odometry": {"final": 0.5072, "mean": 0.1562, "max": 0.5072},  # Table 6.3
        "dr1": {"final": 0.3003, "mean": 0.1195, "max": 0.3003},  # Table 6.5
    },
    "exp2": {
        "ekf": {"final": 0.0451, "mean": 0.0162, "max": 0.0451},  # Table 6.6 (EKF + dr1)
        "ekf_dr2": {"final": 0.0530, "mean": 0.0355, "max": 0.0664},  # Table 6.7
        "dr1": {"final": 0.6308, "mean": 0.3194, "max": 0.6308},  # Table 6.8
        "dr2": {"final": 0.5410, "mean": 0.2735, "max": 0.5410},  # Table 6.8
    },
}


class RecordingLocalizer:
    """Runs every estimator on each frame, returns the one the controller trusts, and keeps
    (t, truth, estimates) for the tables."""

    def __init__(self, trusted: str, localizers: dict[str, object]) -> None:
        self.kind = trusted
        self.localizers = localizers
        self.rows: list[tuple[float, float, float, dict[str, PoseEstimate]]] = []

    def update(self, frame: SensorFrame) -> PoseEstimate:
        est = {k: loc.update(frame) for k, loc in self.localizers.items()}  # type: ignore[attr-defined]
        if frame.truth is not None:
            self.rows.append((frame.t, frame.truth.x, frame.truth.y, est))
        return est[self.kind]


def calibrated_config(sensors: dict, seed: int, base: LocalizationConfig) -> LocalizationConfig:
    """``base`` with the compass calibrated from a simulated spin of this scenario's compass."""
    from sim.sensors import SensorsConfig, record_calibration_spin

    cfg = SensorsConfig.from_dict({k: v for k, v in sensors.items() if k != "detector"})
    alpha, ref = record_calibration_spin(cfg, seed)
    fit = fit_compass_calibration(alpha, ref)
    dr = replace(base.ekf.dead_reckoning, compass=fit.calibration)
    return replace(base, ekf=replace(base.ekf, dead_reckoning=dr))


@dataclass
class ExperimentResult:
    """Per-estimator errors at the stops and over the whole run."""

    name: str
    stops: list[dict] = field(default_factory=list)
    summary: dict[str, dict[str, float]] = field(default_factory=dict)


def run_experiment(name: str, out_dir: Path, quiet: bool = True) -> ExperimentResult:
    """Run one experiment through ``sim.run.run_scenario``; returns the tables' data."""
    import sim.run as runner
    from sim.scenario import load_scenario

    file, n_stops = EXPERIMENTS[name]
    sc = load_scenario(SCENARIOS / file)
    recorder: list[RecordingLocalizer] = []

    def factory(kind: str, robot: SILO6, cfg: LocalizationConfig, datum: Datum):
        cal = calibrated_config(sc.sensors, sc.seed + 7, cfg)
        locs = {k: make_localizer(k, robot, cal, datum) for k in KINDS}
        ekf1 = replace(cal.ekf, dead_reckoning=replace(cal.ekf.dead_reckoning,
                                                       use_roll_method=False))
        locs["ekf_dr1"] = make_localizer("ekf", robot, replace(cal, ekf=ekf1), datum)
        rec = RecordingLocalizer(kind, locs)
        recorder.append(rec)
        return rec

    runner.run_scenario(sc, out_dir / name, progress=not quiet, plots=False,
                        source=str(SCENARIOS / file), localizer_factory=factory)
    rows = recorder[0].rows
    t = np.array([r[0] for r in rows])
    idx = np.unique(np.linspace(0, len(rows) - 1, n_stops).round().astype(int))
    res = ExperimentResult(name)
    kinds = list(rows[0][3])
    for k in kinds:
        ex = np.array([r[3][k].x - r[1] for r in rows])
        ey = np.array([r[3][k].y - r[2] for r in rows])
        e = np.hypot(ex, ey)
        res.summary[k] = {
            "final": float(e[-1]), "mean_stops": float(e[idx].mean()),
            "max_stops": float(e[idx].max()), "mean_run": float(e.mean()),
            "max_run": float(e.max()),
        }
    _plot_errors(rows, kinds, out_dir / name / "localization_error.png", name)
    for p, i in enumerate(idx, start=1):
        entry = {"P": p, "t": float(t[i]), "X": rows[i][1], "Y": rows[i][2]}
        for k in kinds:
            est = rows[i][3][k]
            entry[k] = (est.x, est.y)
        res.stops.append(entry)
    return res


def _plot_errors(rows: list, kinds: list[str], path: Path, name: str) -> None:
    """Error Δ [m] over the distance walked for each estimator (thesis Figs. 6.21/6.29/6.33)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xy = np.array([(r[1], r[2]) for r in rows])
    dist = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    fig, ax = plt.subplots(figsize=(7, 4))
    for k in kinds:
        e = [np.hypot(r[3][k].x - r[1], r[3][k].y - r[2]) for r in rows]
        ax.plot(dist, e, label=k)
    ax.axhline(0.02, color="k", ls="--", lw=0.8, label="±0.02 m (SPEC §1)")
    ax.set_yscale("log")
    ax.set_xlabel("distance walked [m]")
    ax.set_ylabel("position error Δ [m]")
    ax.set_title(f"{name.upper()}: localization error over distance")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def format_tables(res: ExperimentResult) -> str:
    """Tables shaped like thesis Tables 6.3/6.5–6.8, then a summary next to the thesis."""
    lines: list[str] = []
    for k in res.summary:
        lines.append(f"\n{res.name.upper()} — {k}: stops, true and estimated positions [m]")
        lines.append(f"{'P':>3} {'X':>9} {'Y':>9} {'X_est':>9} {'Y_est':>9} {'Δx':>8} "
                     f"{'Δy':>8} {'Δ':>8}")
        for s in res.stops:
            xe, ye = s[k]
            dx, dy = s["X"] - xe, s["Y"] - ye
            lines.append(f"{s['P']:>3} {s['X']:9.4f} {s['Y']:9.4f} {xe:9.4f} {ye:9.4f} "
                         f"{dx:8.4f} {dy:8.4f} {np.hypot(dx, dy):8.4f}")
    thesis = THESIS_RESULTS.get(res.name, {})
    lines.append(f"\n{res.name.upper()} summary: Δ [m] (ours at the stops / over the run | thesis)")
    lines.append(f"{'estimator':>10} {'final':>8} {'mean':>8} {'max':>8} {'run mean':>9} "
                 f"{'run max':>8} | {'thesis final':>12} {'mean':>7} {'max':>7}")
    for k, v in res.summary.items():
        th = thesis.get(k)
        th_txt = (f"{th['final']:12.4f} {th['mean']:7.4f} {th['max']:7.4f}" if th
                  else f"{'—':>12} {'—':>7} {'—':>7}")
        lines.append(f"{k:>10} {v['final']:8.4f} {v['mean_stops']:8.4f} {v['max_stops']:8.4f} "
                     f"{v['mean_run']:9.4f} {v['max_run']:8.4f} | {th_txt}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("which", nargs="?", default="all", choices=[*EXPERIMENTS, "all"])
    ap.add_argument("--out", type=Path, default=Path("runs/localization_experiments"))
    args = ap.parse_args(argv)
    names = list(EXPERIMENTS) if args.which == "all" else [args.which]
    report = {}
    for n in names:
        res = run_experiment(n, args.out)
        print(format_tables(res))
        report[n] = res.summary
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "experiments.json").write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
