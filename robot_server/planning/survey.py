"""Survey rate with detection on: the swath bound, the detection-limited body speed and the
mission time of a coverage path (issue 13). Pure functions of ``SweepParams``/``ArmGeometry``
and the tracker's parameters; SI units.

**Swath bound** (``max_swath_m``). A pass sweeps its head track, ``h`` =
``scanning.pass_half_width`` either side of the lane (0.571 m at the far edge of the band,
where the arm's reach is shortest), plus the detector's footprint radius r: ±(h + r) =
±0.646 m (±0.655 m nominal). Neighbouring lanes must overlap by what the detector and the
tracking need:

- detector: a sample within ``edge_m`` of a pass end is flagged and an object peaking there is
  left to the neighbouring lane (``alarms.AlarmMerger.feed``), so each lane rates objects only
  within h − ``edge_m`` of its track: overlap 2 (r + edge_m);
- tracking: each lane runs within ±e = ±0.02 m of its plan (SPEC §1): overlap 2 e.

Widest swath = 2 (h + r) − 2 (r + edge_m) − 2 e = 2 (h − edge_m − e) = 2 (0.571 − 0.03 − 0.02)
= 1.042 m for the default sweep and arm (the thesis's 0.75 m uses 57 % of the sweep).

**Detection-limited speed** (``detection_speed_limit``). The sweep-lead gate
(``scanning.sweep_lead``) lets the body walk while the last *completed* pass lies
``min_lead_m`` ahead of the front feet. Walking at v, the passes are laid at the far edge of
the band (``line_x_max_m``) one pass time T apart, so a completed line is v·T behind the
current one when it completes and 2 v·T behind when the next completes: the body walks without
stopping only while line_x_max + r − x_front − 2 v T ≥ min_lead, i.e. v ≤
(line_x_max + r − x_front − min_lead) / (2 T) = (0.78 + 0.075 − 0.625 − 0.02) / 4.64 =
0.0453 m/s; above it the gate stops and starts the body at that mean rate. It is also never
faster than the raster's own advance g / T = 0.0517 m/s. Turning in place, the far end of the
pass line (``line_end_radius_m`` = 0.97 m) may not move faster than g / T: ω ≤ 0.0533 rad/s.

**Mission time** (``mission_time_s``): the path flown like ``tracking.PathTracker`` —
a spin at each segment start whose heading differs by ``spin_exit`` or more, at
ω = −Kp_φ ε saturated at the tracker's ``max_yaw_rate`` (the planner turns only where the
spin's ground is swept, and there the sweep-lead gate does not hold the turn:
``detection.DetectionPipeline``), or at the sweep's limit when that is not so, until
|ε| < ``spin_exit`` (the rest is turned while walking); each walk at the
detection-limited speed, plus one pass time after the start and after every spin while the
arm lays its first pass ahead (the raster restarts at the near edge of the band after a
turn, ``scanning.ArmSweep``). Crab connectors (``connector_mode="crab"``) walk at the
commanded speed while turning toward the next swath at that rate; the rest of the turn is
spun at the swath's start. Detour legs (the mission's ways on) walk at a crab angle with the
heading held, never spinning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from robot_server.model import SILO6
from robot_server.planning.path import CoveragePath, SegmentKind
from robot_server.scanning import ArmGeometry, SweepParams, pass_half_width

if TYPE_CHECKING:
    from robot_server.tracking import TrackingParams

DEFAULT_SWEEP = SweepParams()
"""The default detector sweep (``mission_time``'s default: detection on)."""

TRACKING_ERROR_M = 0.02
"""[m] the required alarm/robot accuracy of SPEC §1: how far a lane may run off its plan."""


def max_swath_m(sweep: SweepParams | None = None, arm: ArmGeometry | None = None) -> float:
    """Widest swath [m] the operator may choose: 2 (h − edge_m − e) with h the shortest pass
    half length over the band of pass lines (module docstring: 1.042 m by default)."""
    sweep = sweep or SweepParams()
    arm = arm or ArmGeometry()
    h = min(pass_half_width(sweep, arm, x) for x in (sweep.line_x_min_m, sweep.line_x_max_m))
    return 2.0 * (h - sweep.edge_m - TRACKING_ERROR_M)


def sweep_speed_limit_mps(sweep: SweepParams | None = None,
                          robot: SILO6 | None = None) -> float:
    """Fastest body speed [m/s] straight ahead that the sweep-lead gate sustains
    (module docstring): min(g / T, (line_x_max + r − x_front − min_lead) / (2 T))."""
    sweep = sweep or SweepParams()
    robot = robot or SILO6()
    x_front = max(wv.x_range[1] for wv in robot.work_volumes) + robot.foot_radius
    room = sweep.line_x_max_m + sweep.footprint_radius_m - x_front - sweep.min_lead_m
    return max(0.0, min(sweep.advance_rate_mps(), room / (2.0 * sweep.pass_time_s())))


def detection_speed_limit(speed_mps: float, sweep: SweepParams | None = None,
                          robot: SILO6 | None = None) -> float:
    """Mean body speed [m/s] walking straight ahead when the tracker commands ``speed_mps``
    [m/s] with the detector sweeping (``sweep``; None = the default sweep):
    min(speed_mps, ``sweep_speed_limit_mps``)."""
    if not (math.isfinite(speed_mps) and speed_mps >= 0):
        raise ValueError(f"speed_mps: must be a finite value >= 0 m/s, got {speed_mps}")
    return min(speed_mps, sweep_speed_limit_mps(sweep, robot))


def detection_yaw_rate_limit(yaw_rate: float, sweep: SweepParams | None = None) -> float:
    """Yaw rate [rad/s] of a spin in place commanded at |``yaw_rate``| with the detector
    sweeping: min(|yaw_rate|, (g / T) / line_end_radius) (``scanning.sweep_lead``)."""
    sweep = sweep or SweepParams()
    return min(abs(yaw_rate), sweep.advance_rate_mps() / sweep.line_end_radius_m())


def spin_time_s(angle: float, yaw_rate: float, kp_heading: float, spin_exit: float) -> float:
    """Time [s] the tracker spins to turn by |``angle``| [rad]: ε̇ = −Kp ε saturated at
    ``yaw_rate`` [rad/s] until |ε| < ``spin_exit`` [rad]. Saturated while ε > ε_s = ω/Kp:
    (|angle| − ε_s)/ω, then exponential: ln(min(|angle|, ε_s)/spin_exit)/Kp; 0 below the exit."""
    a = abs(angle)
    if a < spin_exit:
        return 0.0
    if not (yaw_rate > 0 and kp_heading > 0):
        raise ValueError(f"yaw_rate and kp_heading must be > 0, got {yaw_rate}, {kp_heading}")
    eps_s = yaw_rate / kp_heading
    t = max(a - eps_s, 0.0) / yaw_rate
    return t + math.log(max(min(a, eps_s), spin_exit) / spin_exit) / kp_heading


@dataclass(frozen=True)
class MissionTime:
    """Breakdown of ``mission_time``: ``walk_s``, ``spin_s``, ``wait_s`` (the arm's first
    pass ahead after the start and after each spin) [s]; ``spins`` how many; ``speed_mps``
    the walking speed used, ``yaw_rate`` the spinning rate [rad/s]."""

    walk_s: float
    spin_s: float
    wait_s: float
    spins: int
    speed_mps: float
    yaw_rate: float

    @property
    def total_s(self) -> float:
        return self.walk_s + self.spin_s + self.wait_s


def mission_time(
    path: CoveragePath,
    speed_mps: float,
    *,
    sweep: SweepParams | None = DEFAULT_SWEEP,
    tracking: TrackingParams | None = None,
    yaw: float | None = None,
    segment: int = 0,
    along_m: float = 0.0,
    robot: SILO6 | None = None,
    swept_turns: bool = True,
) -> MissionTime:
    """Time left [s] to fly ``path`` from segment ``segment`` with ``along_m`` [m] of it
    already walked and the body at ``yaw`` [rad] (None: facing the segment), commanded at
    ``speed_mps`` [m/s]; ``sweep`` the detector sweep (None: detection off, no speed limit
    and no waits); ``tracking`` the tracker's parameters (default ``TrackingParams()``:
    Kp_φ 0.2 s⁻¹, 0.08 rad/s, spin exit 5°, spin connectors); ``swept_turns``: every turn in
    place happens on ground already swept (the feet planner's paths), where the sweep-lead
    gate lets it go at the tracker's rate; False: at the sweep's limit. Module docstring: the
    model."""
    from robot_server.tracking import TrackingParams

    tp = tracking or TrackingParams()
    if not (math.isfinite(speed_mps) and speed_mps > 0):
        raise ValueError(f"speed_mps: must be > 0 m/s, got {speed_mps}")
    segs = path.segments
    if not (0 <= segment <= len(segs)):
        raise ValueError(f"segment: must be in [0, {len(segs)}], got {segment}")
    detect = sweep is not None
    v = detection_speed_limit(speed_mps, sweep, robot) if detect else speed_mps
    w = tp.max_yaw_rate
    if detect and not swept_turns:
        w = detection_yaw_rate_limit(tp.max_yaw_rate, sweep)
    wait = sweep.pass_time_s() if detect else 0.0
    walk_s = spin_s = wait_s = 0.0
    spins = 0
    if segment == 0 and along_m <= 0.0:
        wait_s += wait  # at the start the first pass must complete before the body walks
    heading = yaw
    for i in range(segment, len(segs)):
        s = segs[i]
        crab = (tp.connector_mode == "crab" and s.kind is SegmentKind.TRANSIT
                and s.length <= tp.crab_connector_max_m and i > 0)
        rest = max(s.length - (along_m if i == segment else 0.0), 0.0)
        if crab:
            t_c = rest / speed_mps
            walk_s += t_c
            nxt = next((t.heading for t in segs[i + 1:] if t.kind is SegmentKind.SWEEP), None)
            if nxt is not None:
                if heading is None:
                    heading = nxt
                else:  # turned toward the next swath while walking, at most ω t_c
                    d = math.remainder(nxt - heading, 2 * math.pi)
                    heading += math.copysign(min(abs(d), w * t_c), d)
            continue
        if s.kind is SegmentKind.DETOUR:
            # A detour walks at a crab angle with the heading held (``PathTracker``): no
            # spin, whichever way the leg goes (a back-out walks backwards).
            walk_s += rest / v
            if heading is None:
                heading = next((t.heading for t in reversed(segs[:i])
                                if t.kind is SegmentKind.SWEEP), s.heading)
            continue
        if heading is not None:
            turn = abs(math.remainder(s.heading - heading, 2 * math.pi))
            if turn >= tp.spin_exit:
                spin_s += spin_time_s(turn, w, tp.kp_heading, tp.spin_exit)
                spins += 1
                wait_s += wait
        heading = s.heading
        walk_s += rest / v
    return MissionTime(walk_s, spin_s, wait_s, spins, v, w)


def mission_time_s(
    path: CoveragePath,
    speed_mps: float,
    *,
    sweep: SweepParams | None = DEFAULT_SWEEP,
    tracking: TrackingParams | None = None,
    yaw: float | None = None,
    segment: int = 0,
    along_m: float = 0.0,
    swept_turns: bool = True,
) -> float:
    """``mission_time(…).total_s`` [s]: the ETA of the station and of the robot's
    ``MissionProgress.eta_s`` (arguments as ``mission_time``)."""
    return mission_time(path, speed_mps, sweep=sweep, tracking=tracking, yaw=yaw,
                        segment=segment, along_m=along_m, swept_turns=swept_turns).total_s


PACE_SETTLE_S = 300.0
"""[s] of modelled mission time walked at which the observed pace counts half in the ETA
(``paced_eta_s``)."""
PACE_LIMITS = (0.5, 3.0)
"""The observed pace (running time ÷ modelled time) is clipped to this range."""


def paced_eta_s(remaining_s: float, run_s: float, model_done_s: float) -> float:
    """The ETA [s] of a running mission: the model's time left ``remaining_s``
    (``mission_time_s``) times the mission's observed pace k = ``run_s`` / ``model_done_s``
    (the time it has run [s] ÷ the model's time for what it has walked [s]: turns, detours,
    the gait's stops and the arm's waits the model does not count), k clipped to
    ``PACE_LIMITS`` and weighted by w = done / (done + ``PACE_SETTLE_S``): remaining ·
    (1 + w (k − 1)). At the start it is the model's; on a long mission it converges on the
    pace the robot keeps (the demo field: the model alone was −4 … −15 % off)."""
    if not (math.isfinite(remaining_s) and remaining_s >= 0.0):
        raise ValueError(f"remaining_s: must be a finite value >= 0 s, got {remaining_s}")
    if not (math.isfinite(model_done_s) and model_done_s > 1.0 and run_s > 0.0):
        return remaining_s
    k = min(max(run_s / model_done_s, PACE_LIMITS[0]), PACE_LIMITS[1])
    w = model_done_s / (model_done_s + PACE_SETTLE_S)
    return remaining_s * (1.0 + w * (k - 1.0))


def survey_rate_bound_m2_per_h(path: CoveragePath, area_m2: float, speed_mps: float,
                               max_yaw_rate: float) -> float:
    """The fastest any survey of ``path`` can cover ``area_m2`` [m²], in m²/h: the body at
    ``speed_mps`` [m/s] on every segment, with no wait for the arm, and every change of
    heading between segments turned at ``max_yaw_rate`` [rad/s] from the first instant:
    area / (length / v + Σ |Δψ| / ω_max). With the thesis's limits (0.05 m/s, and support
    feet at 0.05 m/s 0.6 m from the centre: 0.08 rad/s) a 10 m × 10 m field at the 0.75 m
    swath is bounded by 107 m²/h and a 20 m × 20 m one by 121 m²/h (bench/bench_survey.py):
    a survey rate is judged against this bound, not only against the thesis's 135 m²/h
    before turns."""
    if not (math.isfinite(speed_mps) and speed_mps > 0 and math.isfinite(max_yaw_rate)
            and max_yaw_rate > 0):
        raise ValueError(f"speed_mps and max_yaw_rate must be > 0, got {speed_mps}, "
                         f"{max_yaw_rate}")
    if not (math.isfinite(area_m2) and area_m2 >= 0):
        raise ValueError(f"area_m2: must be a finite value >= 0 m², got {area_m2}")
    segs = [s for s in path.segments if s.length > 1e-9]
    turn = sum(abs(math.remainder(b.heading - a.heading, 2 * math.pi))
               for a, b in zip(segs, segs[1:], strict=False))
    return area_m2 / (path.length / speed_mps + turn / max_yaw_rate) * 3600.0
