"""The headless scenario runner (DESIGN "Headless scenario runner", a contract).

``run_scenario(scenario, out_dir)`` builds the simulated hardware of the scenario
(``sim.hardware.simulate``: world, backend, sensors, detector), the robot on it
(``robot_server.compose.build_robot`` — the same robot the robot server runs), tells the
robot its map (``map.load``: terrain prior and known zones) and its mission (``mission.load``
+ ``mission.start``, the scenario's ``mission`` as a protocol request), then steps the one
robot loop (``robot_server.loop.RobotLoop``, safety machine included) until the mission ends
or ``duration_s`` passes, recording every tick (``Recorder``). It writes into ``out_dir``:

- ``trajectory.csv``: ``t,x,y,yaw,x_est,y_est,yaw_est,var_x,var_y,var_yaw,segment,gait,``
  ``transverse,segment_kind`` (true distance [m] to the line of the segment being tracked, of
  the path as it stands after detours and re-plans, and that segment's kind)
  (true pose, estimate, covariance diagonal; every control tick);
- ``footholds.csv``: ``t,leg,x,y,z`` (true world position of every touchdown; leg 1..6);
- ``alarms.csv``: ``id,t,x,y,sigma_m`` then ``signal,fix_quality,hdop`` (one row per alarm
  as the robot's outbox recorded it, estimated local frame; header only without detection);
- ``summary.json``: the run's metrics (with detection: mines found/total, alarms within
  0.05 m, false alarms, touchdowns outside swept ground, closest foot to a mine);
- ``events.csv``: the robot's events (gait, sweep lead, safety, DGPS);
- plots (``sim.plots``): ``gait_diagram.png``, ``margins.png``, ``footholds.png`` and, with
  detection, ``alarms.png`` (alarms, mines, clutter, footholds, swept ground).
"""

from __future__ import annotations

import csv
import json
import math
import re
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from protocol import messages as m
from robot_server.compose import build_robot
from robot_server.gait.terrain import TerrainMap
from robot_server.gait.types import StopReason
from robot_server.loop import RobotLoop, TickRecord
from robot_server.missions import load_mission
from robot_server.outbox import AlarmOutbox
from robot_server.port import BodyPose
from robot_server.scanning import START_MARGIN_M, start_footprint
from robot_server.tracking import TrackingParams
from sim.detector import SweptTruth
from sim.hardware import SimulatedHardware, simulate
from sim.localization_report import LocalizationLog
from sim.scenario import Scenario
from sim.world import World

TRAJECTORY_COLUMNS = ("t", "x", "y", "yaw", "x_est", "y_est", "yaw_est", "var_x", "var_y",
                      "var_yaw", "segment", "gait", "transverse", "segment_kind")
FOOTHOLD_COLUMNS = ("t", "leg", "x", "y", "z")
ALARM_COLUMNS = ("id", "t", "x", "y", "sigma_m", "signal", "fix_quality", "hdop")
ALARM_MATCH_M = 0.05
"""An alarm "locates" an object when it lies within this of it (issue 8: 0.05 m)."""
SUMMARY_SCHEMA = "dylema.sim.summary/1"
RUN_EPOCH = "sim"
"""Outbox epoch of a headless run (alarm ids ``<robot>-sim-<seq>``: a run repeats exactly)."""

STALL_WINDOW_S = 120.0
"""A run ends early as "stalled" when the body has neither moved 5 mm nor turned 0.5° over
this long while the mission still asks for motion — or over the robot's own ways on from one
spot, if longer (``stall_window_s``)."""


def stall_window_s(loop: RobotLoop) -> float:
    """[s] how long the runner lets a body stand while its mission asks for motion: at least
    ``STALL_WINDOW_S``, and at least what the robot's own ways on from one spot may take
    (``TrackingParams.own_recoveries`` of them, each after a stop of
    ``SafetyParams.stall_timeout_s``, then the stop that ends the mission, and one more for
    the way back to it). Shorter, the runner ended as "stalled" runs the robot was about to
    end itself with its remnants (the 8 m × 6 m L, kinematic, seed 5: six ways on at one
    spot, 20 s apart, cut short 7 s before the seventh stop)."""
    stops = loop.tracking.own_recoveries + 2
    return max(STALL_WINDOW_S, stops * loop.safety.params.stall_timeout_s)


def mission_request(sc: Scenario, mission_id: str | None = None) -> m.MissionLoadRequest:
    """The scenario's ``mission`` as the ``mission.load`` request a station would send."""
    mis = sc.mission
    if mis.type == "open_loop":
        body: Any = m.OpenLoopMission(crab_deg=mis.crab_deg, yaw_rate_dps=mis.yaw_rate_dps,
                                      distance_m=mis.distance_m)
    elif mis.type == "path":
        pts = [tuple(map(float, p)) for p in mis.points]
        pts = [p for i, p in enumerate(pts) if i == 0 or p != pts[i - 1]]
        body = m.PathMission(points=pts)
    else:
        if sc.field is None:
            raise ValueError("mission: a coverage mission needs a field")
        body = m.CoverageMission(field=[tuple(map(float, p)) for p in sc.field],
                                 swath_m=mis.swath_m,
                                 obstacles=[[tuple(map(float, p)) for p in o]
                                            for o in sc.obstacles])
    return m.MissionLoadRequest(mission=body, speed_mps=sc.speed_mps, mission_id=mission_id)


def mission_id_of(source: str | None) -> str | None:
    """A mission id from a scenario file name (letters, digits, ``_``, ``-``)."""
    if not source:
        return None
    return re.sub(r"[^A-Za-z0-9_-]", "_", Path(source).stem)[:64] or None


@dataclass
class SimulatedRun:
    """A scenario ready to run: its simulated hardware and the robot on it (map loaded,
    mission loaded and started)."""

    hardware: SimulatedHardware
    loop: RobotLoop

    @property
    def world(self) -> World:
        return self.hardware.world

    @property
    def terrain(self) -> TerrainMap:
        return self.loop.terrain


def prepare(sc: Scenario, backend: str | None = None, *, robot_id: str = "silo6",
            mission_id: str | None = None, outbox: AlarmOutbox | None = None,
            localizer_factory: Callable[..., Any] | None = None,
            tracking: TrackingParams | None = None,
            start_mission: bool = True) -> SimulatedRun:
    """The simulated hardware of ``sc`` with its robot built, its map loaded and (unless
    ``start_mission`` is False) its mission loaded and started, as an operator would.
    ``outbox`` (default: in memory, epoch ``RUN_EPOCH``); ``localizer_factory`` as in
    ``build_robot``; ``tracking`` replaces the scenario's tracker parameters. ``ValueError``
    naming the problem (a mission the robot refuses)."""
    hw = simulate(sc, backend, robot_id=robot_id)
    if tracking is not None:
        hw.config = replace(hw.config, tracking=tracking)
    box = outbox or AlarmOutbox(":memory:", robot_id, epoch=RUN_EPOCH)
    loop = build_robot(hw.config, hw.port, box, localizer_factory=localizer_factory)
    loop.load_map(hw.prior)
    if start_mission:
        req = mission_request(sc, mission_id)
        x, y, _ = loop.pose()
        loop.load_mission(load_mission(req, (x, y), hw.config.tracking))
        loop.start()
    return SimulatedRun(hw, loop)


@dataclass
class Recorder:
    """What a run records from its ``TickRecord``s (the contract's files and the summary's
    inputs). ``feed`` every record; the runner and the robot server share it."""

    segments: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    line: tuple[np.ndarray, np.ndarray] | None = None
    """(start, direction) of an open-loop straight line (transverse error to it)."""
    traj: list[tuple] = field(default_factory=list)
    footholds: list[tuple] = field(default_factory=list)
    support: list[np.ndarray] = field(default_factory=list)
    margins: list[tuple[float, float, float]] = field(default_factory=list)
    stop_ticks: Counter = field(default_factory=Counter)
    tracker_stops: Counter = field(default_factory=Counter)
    events: list[tuple[float, str]] = field(default_factory=list)
    loc_err: list[float] = field(default_factory=list)
    transverse: list[float] = field(default_factory=list)
    sweeping: list[bool] = field(default_factory=list)
    unreachable_ticks: int = 0
    alarms: list[m.Alarm] = field(default_factory=list)
    unswept_touchdowns: list[tuple[float, int, float, float]] = field(default_factory=list)
    swept_truth: SweptTruth | None = None
    """With detection, the ground truly swept (``sim.detector.SweptTruth``): the rated
    footprint around the true head track, and the start footprint cleared by hand."""
    gate_stop_ticks: int = 0
    gate_slow_ticks: int = 0
    segment: int = 0
    safety_ticks: Counter = field(default_factory=Counter)
    loclog: LocalizationLog = field(default_factory=LocalizationLog)
    """Issue 14: the estimate's integrity against the truth (``sim.localization_report``)."""

    kinds: list[str] = field(default_factory=list)
    mission: Any = None
    """The loop's mission: its path is re-read when a detour or re-plan replaces it."""
    _path: Any = None

    @classmethod
    def for_mission(cls, loop: RobotLoop, sc: Scenario) -> Recorder:
        rec = cls()
        if loop.detection is not None:
            rec.swept_truth = SweptTruth(loop.detection.unit.arm_sweep.params.footprint_radius_m)
            # The operator put the robot down on ground cleared by hand: the start footprint
            # and its margin (what the robot counts as swept, ``ScanningUnit.mark_start``).
            start = BodyPose(sc.start.x, sc.start.y, yaw=math.radians(sc.start.yaw_deg))
            rec.swept_truth.mark_cleared(start_footprint(start, loop.robot, START_MARGIN_M))
        rec.mission = loop.mission
        rec._follow_path()
        if (not rec.segments and sc.mission.type == "open_loop"
                and sc.mission.yaw_rate_dps == 0):
            a = math.radians(sc.start.yaw_deg + sc.mission.crab_deg)
            rec.line = (np.array([sc.start.x, sc.start.y]),
                        np.array([math.cos(a), math.sin(a)]))
        return rec

    def _follow_path(self) -> None:
        """The segments of the mission's current path (a detour or re-plan replaces it)."""
        path = None if self.mission is None else self.mission.path
        if path is not None and path is not self._path:
            self._path = path
            self.segments = [(np.asarray(s.start, float), np.asarray(s.end, float))
                             for s in path.segments]
            self.kinds = [s.kind.value for s in path.segments]

    def feed(self, r: TickRecord, terrain: TerrainMap | None = None) -> None:
        """Record one tick; ``terrain`` (with detection) checks touchdowns on swept ground."""
        frame, est = r.frame, r.estimate
        self.touchdowns(frame, terrain)
        truth = frame.truth
        if r.mission is not None:
            self.segment = r.mission.segment
            if r.mission.stop_reason:
                self.tracker_stops[r.mission.stop_reason] += 1
        self.safety_ticks[r.safety.state.value] += 1
        self._follow_path()
        transverse, sweeping = self._transverse(np.array([truth.x, truth.y]), r)
        if transverse is not None:
            self.transverse.append(transverse)
            self.sweeping.append(sweeping)
        var = np.diag(est.P)
        self.traj.append((frame.t, truth.x, truth.y, truth.yaw, est.x, est.y, est.yaw,
                          var[0], var[1], var[2], self.segment, r.requested.mode.value,
                          math.nan if transverse is None else transverse,
                          self.kinds[self.segment] if self.segment < len(self.kinds) else ""))
        g = r.gait
        if g is not None:
            self.support.append(np.asarray(g.support, bool))
            self.margins.append((g.stability_margin, g.longitudinal_margin,
                                 g.kinematic_margin))
            if g.stop_reason is not StopReason.NONE:
                self.stop_ticks[g.stop_reason.value] += 1
        else:
            self.support.append(np.asarray(frame.contact, bool))
            self.margins.append((math.nan, math.nan, math.nan))
        self.events.extend((frame.t, e.text) for e in r.events)
        if not np.all(r.reachable):
            self.unreachable_ticks += 1
        self.loc_err.append(math.hypot(est.x - truth.x, est.y - truth.y))
        self.loclog.record(frame.t, est, truth)
        self.alarms.extend(r.alarms)
        if r.detection is not None:
            self.gate_stop_ticks += not r.detection.gate.ok
            self.gate_slow_ticks += r.detection.gate.ok and r.detection.gate.speed_factor < 1.0

    def _transverse(self, txy: np.ndarray, r: TickRecord) -> tuple[float | None, bool]:
        """True distance [m] of the body to the line of the segment being tracked (or of an
        open-loop straight walk), and whether that segment is a sweep."""
        if self.segments and self.segment < len(self.segments):
            a, b = self.segments[self.segment]
            u = b - a
            d = abs(float(u[0] * (txy - a)[1] - u[1] * (txy - a)[0])) / float(np.linalg.norm(u))
            return d, bool(r.mission.sweeping) if r.mission is not None else False
        if self.line is not None:
            v = txy - self.line[0]
            d = self.line[1]
            return abs(float(d[0] * v[1] - d[1] * v[0])), True
        return None, False

    def touchdowns(self, frame: Any, terrain: TerrainMap | None) -> None:
        """The true touchdowns a frame reports (those of the period before it)."""
        tds = frame.extras.get("touchdowns", ())
        for leg, x, y, z in tds:
            self.footholds.append((frame.t, leg + 1, x, y, z))
        if terrain is None or not terrain.require_swept:
            return
        # The rule of issue 8: a foot lands only where the sweep has already been — in the
        # world: the true touchdown against the ground the head truly swept (the robot's
        # own map is drawn through its pose estimate, a centimetre off either way).
        if tds:
            xy = np.array([[x, y] for _, x, y, _ in tds])
            for (leg, x, y, _), ok in zip(tds, self.swept_truth.swept(xy), strict=True):
                if not ok:
                    self.unswept_touchdowns.append((frame.t, leg + 1, x, y))
        head = frame.extras.get("head_truth_xy")
        if head is not None:
            self.swept_truth.mark(head)

    def write(self, out: Path) -> None:
        """The contract's CSV files."""
        _write_csv(out / "trajectory.csv", TRAJECTORY_COLUMNS, self.traj,
                   ("{:.3f}", "{:.6f}", "{:.6f}", "{:.6f}", "{:.6f}", "{:.6f}", "{:.6f}",
                    "{:.6e}", "{:.6e}", "{:.6e}", "{}", "{}", "{:.6f}", "{}"))
        _write_csv(out / "footholds.csv", FOOTHOLD_COLUMNS, self.footholds,
                   ("{:.3f}", "{}", "{:.6f}", "{:.6f}", "{:.6f}"))
        _write_csv(out / "alarms.csv", ALARM_COLUMNS,
                   [(a.id, a.t, a.x, a.y, a.sigma_m, a.signal, a.fix_quality,
                     "" if a.hdop is None else a.hdop) for a in self.alarms],
                   ("{}", "{:.3f}", "{:.6f}", "{:.6f}", "{:.6f}", "{:.4f}", "{}", "{}"))
        if self.unswept_touchdowns:
            _write_csv(out / "unswept_touchdowns.csv", ("t", "leg", "x", "y"),
                       self.unswept_touchdowns, ("{:.3f}", "{}", "{:.6f}", "{:.6f}"))
        if self.events:
            _write_csv(out / "events.csv", ("t", "event"), self.events, ("{:.3f}", "{}"))
        if self.loclog.rows:
            self.loclog.write(out)


class StallWatch:
    """Ends a run as "stalled": the mission wants motion but the true body has neither moved
    5 mm nor turned 0.5° for ``window_s`` [s]."""

    def __init__(self, window_s: float = STALL_WINDOW_S) -> None:
        self.ref: tuple[float, float, float, float] | None = None
        self.window_s = window_s

    def stalled(self, r: TickRecord, next_truth: Any, t: float) -> bool:
        p = next_truth
        cmd = r.requested
        if self.ref is None or cmd.speed == 0 and cmd.yaw_rate == 0:
            self.ref = (t, p.x, p.y, p.yaw)
        elif (math.hypot(p.x - self.ref[1], p.y - self.ref[2]) > 0.005
              or abs(math.remainder(p.yaw - self.ref[3], 2 * math.pi)) > math.radians(0.5)):
            self.ref = (t, p.x, p.y, p.yaw)
        elif t - self.ref[0] >= self.window_s:
            return True
        return False


# ---------------------------------------------------------------------- the run
def run_scenario(sc: Scenario, out_dir: str | Path, backend: str | None = None,
                 progress: bool = True, plots: bool = True,
                 source: str | None = None,
                 localizer_factory: Callable[..., Any] | None = None) -> dict:
    """Run ``sc`` and write the contract's files into ``out_dir``; returns the summary.
    ``localizer_factory`` as in ``robot_server.compose.build_robot``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()
    run = prepare(sc, backend, mission_id=mission_id_of(source),
                  localizer_factory=localizer_factory)
    loop, port = run.loop, run.hardware.port
    detecting = loop.detection is not None
    rec = Recorder.for_mission(loop, sc)
    stall = StallWatch(stall_window_s(loop))
    dt = sc.dt_s
    n_max = int(math.ceil(sc.duration_s / dt - 1e-9))
    end_reason = "duration"
    bar = _progress(n_max, progress)
    frame = port.read()
    n = 0
    for _ in range(n_max):
        r = loop.tick(frame)
        port.step(dt)
        rec.feed(r, loop.terrain if detecting else None)
        n += 1
        frame = port.read()
        if bar is not None:
            bar.update(1)
        if (r.mission is not None and r.mission.done) or (
                loop.mission is not None and loop.mission.done):
            # done by its last segment, or by giving the rest up as remnants when stuck
            end_reason = "mission_complete"
            break
        if stall.stalled(r, frame.truth, frame.t):
            end_reason = "stalled"
            break
    rec.touchdowns(frame, loop.terrain if detecting else None)
    if bar is not None:
        bar.close()
    rec.alarms.extend(loop.finish())
    port.close()
    wall = time.perf_counter() - wall0
    summary = summarize(sc, rec, run, n, wall, end_reason, backend, source)
    rec.write(out)
    if plots:
        summary["plots"] = _plots(sc, rec, run, out)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def summarize(sc: Scenario, rec: Recorder, run: SimulatedRun, n: int, wall: float,
              end_reason: str, backend: str | None, source: str | None) -> dict[str, Any]:
    """The run's ``summary.json`` (DESIGN contract)."""
    world, tmap = run.world, run.terrain
    dt = sc.dt_s
    sim_time = n * dt
    fh = np.array([f[2:4] for f in rec.footholds]).reshape(-1, 2)
    track = np.array([r[1:3] for r in rec.traj])
    margins = np.array(rec.margins, float).reshape(-1, 3)
    summary: dict[str, Any] = {
        "schema": SUMMARY_SCHEMA,
        "scenario": source,
        "seed": sc.seed,
        "backend": backend or sc.backend,
        "localization": sc.localization,
        "mission": sc.mission.type,
        "end_reason": end_reason,
        "completed": end_reason == "mission_complete"
        or (end_reason == "duration" and sc.mission.type == "open_loop"
            and sc.mission.distance_m is None),
        "ticks": n,
        "sim_time_s": round(sim_time, 6),
        "wall_time_s": round(wall, 3),
        "real_time_factor": round(sim_time / wall, 1) if wall > 0 else None,
        "distance_m": float(np.sum(np.hypot(*np.diff(track, axis=0).T))) if n > 1 else 0.0,
        "footholds": len(rec.footholds),
        "forbidden_footholds": int(world.in_forbidden(fh).sum()),
        "safety_disc_footholds": int(world.in_forbidden(fh, safety=True).sum()),
        "min_stability_margin_m": _nanmin(margins[:, 0]),
        "min_longitudinal_margin_m": _nanmin(margins[:, 1]),
        "min_kinematic_margin": _nanmin(margins[:, 2]),
        "localization_error_mean_m": float(np.mean(rec.loc_err)),
        "localization_error_max_m": float(np.max(rec.loc_err)),
        "localization_error_final_m": float(rec.loc_err[-1]),
        "transverse_error_rms_m": float(np.sqrt(np.mean(np.square(rec.transverse))))
        if rec.transverse else None,
        "transverse_error_max_m": float(np.max(rec.transverse)) if rec.transverse else None,
        **_sweeping_transverse(np.asarray(rec.transverse), np.asarray(rec.sweeping, bool)),
        "coverage_fraction": _coverage(sc, world, track,
                                       np.array([row[3] for row in rec.traj], float)),
        "mines_found": None,
        "mines_total": len(world.mines),
        "stop_reasons": dict(sorted(rec.stop_ticks.items())),
        "tracker_stop_reasons": dict(sorted(rec.tracker_stops.items())),
        "safety_state_ticks": dict(sorted(rec.safety_ticks.items())),
        "unreachable_ticks": rec.unreachable_ticks,
        "gait_events": len(rec.events),
        "not_yet_used": [],
    }
    if sc.localization != "truth":
        summary["localization_integrity"] = rec.loclog.summary()
    if run.loop.detection is not None:
        summary.update(detection_summary(world, rec.alarms, fh, rec.unswept_touchdowns, sc))
        summary["sweep_stop_ticks"] = int(rec.gate_stop_ticks)
        summary["sweep_slow_ticks"] = int(rec.gate_slow_ticks)
        summary["sweep_dropped_ticks"] = run.loop.detection.dropped_ticks
        summary.update(swept_field(world, tmap, sim_time))
    summary.update(survey_summary(run.loop))
    return summary


def survey_summary(loop: RobotLoop) -> dict[str, Any]:
    """The survey's outcome (issue 13): ``remnants`` (``[{polygon, area_m2, reason,
    zone_ids, alarm_ids}]``: ground the mission left unswept), ``remnant_fraction`` of the
    field, ``stuck_events``, ``detours`` and ``replans`` (the robot's own ways out)."""
    mis = loop.mission
    report = loop.report
    if report is None or mis is None or report.mission_id != mis.mission_id:
        rem = [] if mis is None else mis.remnants(loop.terrain.zones, loop.terrain.swept)
        poly = None if mis is None else mis.area_polygon()
        area = 0.0 if poly is None else float(poly.area)
    else:
        rem, area = report.remnants, report.field_area_m2
    return {
        "remnants": [msgspec.to_builtins(r) for r in rem],
        "remnant_fraction": (sum(r.area_m2 for r in rem) / area) if area > 0 else None,
        "stuck_events": loop.stuck_events,
        "detours": getattr(mis, "detours", 0),
        "replans": getattr(mis, "replans", 0),
    }


def _plots(sc: Scenario, rec: Recorder, run: SimulatedRun, out: Path) -> list[str]:
    from sim import plots as sim_plots

    world, tmap = run.world, run.terrain
    t = np.array([r[0] for r in rec.traj])
    track = np.array([r[1:3] for r in rec.traj])
    segs = rec.segments
    planned = [s[0] for s in segs] + [segs[-1][1]] if segs else None
    margins = np.array(rec.margins, float).reshape(-1, 3)
    names = [p.name for p in (
        sim_plots.gait_diagram(t, np.array(rec.support).reshape(-1, 6), out / "gait_diagram.png"),
        sim_plots.margins(t, margins, sc.gait.me_min, out / "margins.png"),
        sim_plots.footholds_map(world, np.array([f[1:4] for f in rec.footholds]).reshape(-1, 3),
                                track, out / "footholds.png", planned=planned),
    )]
    names.append(sim_plots.localization_map(
        np.array([r[:9] for r in rec.traj], dtype=float), out / "localization.png",
        planned=planned,
        sensor_width_m=sc.mission.swath_m if sc.mission.type == "coverage" else None,
        world=world).name)
    if run.loop.detection is not None:
        fh = np.array([f[2:4] for f in rec.footholds]).reshape(-1, 2)
        names.append(sim_plots.alarms_map(
            world, np.array([[a.x, a.y] for a in rec.alarms]).reshape(-1, 2), fh, tmap,
            track, out / "alarms.png").name)
    return names


def _sweeping_transverse(err: np.ndarray, sweeping: np.ndarray) -> dict[str, float | None]:
    """Transverse error of the true CoG to the path over the *sweeping* ticks only (SPEC §4:
    the accuracy that decides whether a strip was missed): RMS, max, 95th percentile [m] and
    the fraction of sweeping time within the ±0.02 m requirement (SPEC §1)."""
    e = err[sweeping] if len(err) else err
    if not len(e):
        return {"sweep_transverse_error_rms_m": None, "sweep_transverse_error_max_m": None,
                "sweep_transverse_error_p95_m": None, "sweep_within_2cm_fraction": None}
    return {
        "sweep_transverse_error_rms_m": float(np.sqrt(np.mean(e**2))),
        "sweep_transverse_error_max_m": float(np.max(e)),
        "sweep_transverse_error_p95_m": float(np.percentile(e, 95)),
        "sweep_within_2cm_fraction": float(np.mean(e <= 0.02)),
    }


def detection_summary(world: World, alarms: list[m.Alarm], feet: np.ndarray,
                      unswept: list, sc: Scenario) -> dict[str, Any]:
    """Scores of the detection (issue 8) against the simulator's truth.

    - ``mines_found``: mines with an alarm within ``ALARM_MATCH_M``; ``mines_total`` all
      mines; ``mines_detectable``/``detectable_found``: the mines inside the field rated
      detectable (``sim.detector.detectable`` at the sweep's footprint radius) and those found.
    - ``alarms``, ``alarms_within_5cm_fraction`` (of any object, mine or clutter; None with no
      alarm), ``false_alarms`` (no mine within 0.05 m: clutter and spurious), ``spurious_alarms``
      (no object at all within 0.05 m), ``alarm_sigma_max_m``.
    - ``touchdowns_outside_swept``: true touchdowns on ground the head had not truly swept
      when the foot came down (``sim.detector.SweptTruth``: the rated footprint around the
      true head track, plus the start footprint cleared by hand; listed in
      ``unswept_touchdowns.csv``);
      ``mine_touchdowns``: touchdowns within a mine's radius; ``min_foot_mine_distance_m``:
      smallest distance from a touchdown to a mine's edge (centre distance − radius) [m].
    """
    from robot_server.scanning import SweepParams
    from sim.detector import detectable

    mf = world.minefield
    A = np.array([[a.x, a.y] for a in alarms]).reshape(-1, 2)
    P = mf.positions
    mines = P[mf.is_mine]

    def nearest(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        if not len(b):
            return np.full(len(a), np.inf)
        return np.min(np.linalg.norm(a[:, None] - b[None], axis=-1), axis=1) if len(a) \
            else np.zeros(0)

    found = nearest(mines, A) <= ALARM_MATCH_M
    rated = detectable(mf.metal, mf.depths, SweepParams().footprint_radius_m, sc.detector)
    inside = mf.inside_field(P) if mf.field else np.ones(len(P), bool)
    target = (rated & inside)[mf.is_mine]
    d_obj, d_mine = nearest(A, P), nearest(A, mines)
    clear = np.inf
    if len(mines) and len(feet):
        d = np.linalg.norm(feet[:, None] - mines[None], axis=-1) - mf.radii[mf.is_mine][None]
        clear = float(d.min())
    return {
        "mines_found": int(found.sum()),
        "mines_total": len(mines),
        "mines_detectable": int(target.sum()),
        "detectable_found": int((found & target).sum()),
        "clutter_total": int((~mf.is_mine).sum()),
        "alarms": len(alarms),
        "alarms_within_5cm_fraction": float(np.mean(d_obj <= ALARM_MATCH_M)) if len(A)
        else None,
        "false_alarms": int(np.sum(d_mine > ALARM_MATCH_M)),
        "spurious_alarms": int(np.sum(d_obj > ALARM_MATCH_M)),
        "alarm_sigma_max_m": max((a.sigma_m for a in alarms), default=None),
        "touchdowns_outside_swept": len(unswept),
        "mine_touchdowns": int(mf.mines_near(feet).sum()) if len(feet) else 0,
        "min_foot_mine_distance_m": None if not np.isfinite(clear) else clear,
    }


def swept_field(world: World, tmap: TerrainMap, sim_time_s: float) -> dict[str, Any]:
    """``swept_field_fraction`` of the field the detector swept (the robot's swept raster,
    sampled on its own cells), ``swept_field_m2`` [m²] and the survey rate
    ``survey_rate_m2_per_h`` [m²/h] = swept field area / run time."""
    if world.field is None or sim_time_s <= 0:
        return {"swept_field_fraction": None, "swept_field_m2": None,
                "survey_rate_m2_per_h": None}
    import shapely

    res = tmap.swept_resolution
    x0, y0, x1, y1 = world.field.bounds
    gx, gy = np.meshgrid(np.arange(x0 + res / 2, x1, res), np.arange(y0 + res / 2, y1, res))
    inside = shapely.contains_xy(world.field, gx.ravel(), gy.ravel())
    pts = np.column_stack([gx.ravel(), gy.ravel()])[inside]
    frac = float(np.mean(tmap.swept(pts))) if len(pts) else 0.0
    area = frac * float(world.field.area)
    return {"swept_field_fraction": frac, "swept_field_m2": area,
            "survey_rate_m2_per_h": area / sim_time_s * 3600.0}


def _nanmin(a: np.ndarray) -> float | None:
    a = a[np.isfinite(a)]
    return float(a.min()) if len(a) else None


def _coverage(sc: Scenario, world: World, track: np.ndarray, yaw: np.ndarray) -> float | None:
    """Fraction of the field within the swath of the body track or of the detector's band
    ahead of it (``planning.swept_area`` with ``ahead_m``: the arm's far line)."""
    if sc.mission.type != "coverage" or world.field is None or len(track) < 2:
        return None
    from robot_server.planning import coverage_fraction, swept_area
    from robot_server.planning.survey import DEFAULT_SWEEP

    return float(coverage_fraction(world.field, swept_area(
        track, sc.mission.swath_m, yaw=yaw, ahead_m=DEFAULT_SWEEP.line_x_max_m)))


def _write_csv(path: Path, header: tuple[str, ...], rows: list[tuple],
               fmt: tuple[str, ...]) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([f_.format(v) for f_, v in zip(fmt, r, strict=True)])


def _progress(total: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    # delay: only runs that last more than a few seconds show a bar.
    return tqdm(total=total, file=sys.stderr, unit="tick", delay=3.0, mininterval=0.5,
                leave=False)
