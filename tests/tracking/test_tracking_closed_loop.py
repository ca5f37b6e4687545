"""The tracker in closed loop on an ideal crab/yaw body (unit level; the real gait and the
kinematic simulator are in test_tracking_gait_integration.py). Reference cases of SPEC §4
(thesis 7.4)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from shapely.geometry import box

from robot_server.gait.types import GaitMode
from robot_server.planning import CoveragePath, Segment, SegmentKind, coverage_fraction, swept_area
from robot_server.tracking import PathTracker, TrackingParams, lateral_offset

DT = 0.1  # controller period [s] (SPEC §1)
CONVERGED_M = 0.002  # 10 % of the ±0.02 m accuracy budget
CONVERGED_RAD = math.radians(0.5)


@dataclass
class Log:
    t: list[float] = field(default_factory=list)
    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    yaw: list[float] = field(default_factory=list)
    e: list[float] = field(default_factory=list)
    eps: list[float] = field(default_factory=list)
    mode: list[str] = field(default_factory=list)  # GaitMode values
    speed: list[float] = field(default_factory=list)
    sweeping: list[bool] = field(default_factory=list)
    done_t: float | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items() if isinstance(v, list)}


def fly(path, params: TrackingParams, x: float, y: float, yaw: float, t_end: float,
        kicks: dict[float, tuple[float, float, float]] | None = None) -> Log:
    """Ideal omnidirectional body: x += V cos(yaw + α) dt, y += V sin(yaw + α) dt,
    yaw += ω dt; the spinning gait turns in place. ``kicks`` {t: (dx, dy, dyaw)}."""
    tr = PathTracker(path, params)
    log = Log()
    kicks = dict(kicks or {})
    n = int(round(t_end / DT))
    for k in range(n):
        t = k * DT
        for tk in [tk for tk in kicks if tk <= t + 1e-9]:
            dx, dy, dyaw = kicks.pop(tk)
            x, y, yaw = x + dx, y + dy, yaw + dyaw
        out = tr.step(x, y, yaw, DT)
        c = out.command
        log.t.append(t)
        log.x.append(x)
        log.y.append(y)
        log.yaw.append(yaw)
        log.e.append(out.lateral_error)
        log.eps.append(out.heading_error)
        log.mode.append(c.mode.value)
        log.speed.append(c.speed)
        log.sweeping.append(out.sweeping)
        if out.done:
            log.done_t = t
            break
        if c.mode is not GaitMode.SPIN:
            x += c.speed * math.cos(yaw + c.crab_angle) * DT
            y += c.speed * math.sin(yaw + c.crab_angle) * DT
        yaw += c.yaw_rate * DT
    return log


def test_case1_spin_then_converge_within_1_5_m() -> None:
    # 0.2 m to the right of an east line, −20° off heading (thesis Fig. 7.5).
    log = fly([(0.0, 0.0), (8.0, 0.0)], TrackingParams(), 0.0, -0.2, math.radians(-20), 120.0)
    a = log.arrays()
    crab = np.flatnonzero(a["mode"] == "crab")
    k0 = int(crab[0])
    # Spinning in place until |ε| < 5°, then crab; no translation while spinning.
    assert np.all(a["mode"][:k0] == "spin")
    assert abs(a["eps"][k0]) < math.radians(5) <= abs(a["eps"][k0 - 1])
    assert np.allclose(a["x"][:k0 + 1], 0.0) and np.allclose(a["y"][:k0 + 1], -0.2)
    # Converged (|e| ≤ 2 mm, |ε| ≤ 0.5°) within 1.5 m of travel after the spin, and stays.
    ok = (np.abs(a["e"]) <= CONVERGED_M) & (np.abs(a["eps"]) <= CONVERGED_RAD)
    k1 = k0 + int(np.argmax(ok[k0:]))
    assert ok[k1:].all()
    travel = float(np.sum(np.hypot(np.diff(a["x"][k0:k1 + 1]), np.diff(a["y"][k0:k1 + 1]))))
    assert travel <= 1.5, travel
    # The crab always closes the gap: |e| never grows once walking.
    assert np.all(np.diff(np.abs(a["e"][k0:k1])) <= 1e-12)


def test_case2_heading_kicks_recovered() -> None:
    # Kicks of 5°, 10°, −5°, −10° at t = 30, 60, 90, 120 s (thesis Fig. 7.6).
    kicks = {30.0: (0, 0, math.radians(5)), 60.0: (0, 0, math.radians(10)),
             90.0: (0, 0, math.radians(-5)), 120.0: (0, 0, math.radians(-10))}
    log = fly([(0.0, 0.0), (20.0, 0.0)], TrackingParams(), 0.0, 0.0, 0.0, 150.0, kicks)
    a = log.arrays()
    for tk in (30.0, 60.0, 90.0, 120.0):
        k = int(round(tk / DT))
        assert abs(a["eps"][k]) >= math.radians(4.9)  # the kick is seen
        back = k + int(round(28.0 / DT))  # recovered before the next kick
        assert abs(a["eps"][back]) <= CONVERGED_RAD
        assert abs(a["e"][back]) <= CONVERGED_M
        # Each kick pushes the CoG off the line toward the side the body now points to:
        # +ε drifts left (e > 0), −ε right, then the crab brings it back.
        peak = a["e"][k:back][np.argmax(np.abs(a["e"][k:back]))]
        assert math.copysign(1, peak) == math.copysign(1, a["eps"][k]) or abs(peak) < 1e-4
    # The 10° kicks stop the body (7.7): speed 0 while |ε| ≥ 5°.
    k = int(round(60.0 / DT))
    assert a["speed"][k] == 0.0 and a["mode"][k] == "spin"


def test_case3_lateral_kicks_recovered_by_crab_at_constant_heading() -> None:
    # y kicks of 5, −10, 10, −5 mm every 40 s (thesis Fig. 7.7, the backlash slides of 6.2.2).
    kicks = {40.0: (0, 0.005, 0), 80.0: (0, -0.010, 0), 120.0: (0, 0.010, 0),
             160.0: (0, -0.005, 0)}
    log = fly([(0.0, 0.0), (20.0, 0.0)], TrackingParams(), 0.0, 0.0, 0.0, 199.0, kicks)
    a = log.arrays()
    assert np.max(np.abs(a["yaw"])) == 0.0  # the heading never moves
    assert np.all(a["mode"] == "crab")
    for tk, dy in zip((40.0, 80.0, 120.0, 160.0), (0.005, -0.010, 0.010, -0.005), strict=True):
        k = int(round(tk / DT))
        assert a["e"][k] == np.float64(a["e"][k - 1] + dy) or abs(a["e"][k] - dy) < 1e-4
        # ė = −V sin(Kp_α e) ≈ −0.25 e: after 20 s the error is e^-5 ≈ 0.7 % of the kick.
        later = k + int(round(20.0 / DT))
        assert abs(a["e"][later]) <= 0.01 * abs(dy) + 1e-6


def exp4_path(n_swaths: int = 3) -> CoveragePath:
    """EXP-4 pattern (thesis 7.5.2): swaths 2 m, connectors 0.75 m, alternating."""
    segs: list[Segment] = []
    for i in range(n_swaths):
        y = 0.75 * i
        a, b = ((0.0, y), (2.0, y)) if i % 2 == 0 else ((2.0, y), (0.0, y))
        if segs:
            segs.append(Segment(segs[-1].end, a, SegmentKind.TRANSIT))
        segs.append(Segment(a, b, SegmentKind.SWEEP))
    return CoveragePath(tuple(segs), swath_m=0.75)


def test_crab_connectors_save_time_without_losing_accuracy_or_coverage() -> None:
    path = exp4_path(5)
    spin = fly(path, TrackingParams(connector_mode="spin"), 0.0, 0.0, 0.0, 2000.0)
    crab = fly(path, TrackingParams(connector_mode="crab"), 0.0, 0.0, 0.0, 2000.0)
    assert spin.done_t is not None and crab.done_t is not None
    # Spin-turn-spin: 8 spins of 90° ≈ 8 × 18.6 s plus 11 m / 0.05 = 220 s of walking.
    # Crab: 4 connectors walked sideways while turning, the rest of each 180° spun.
    assert crab.done_t < 0.9 * spin.done_t, (crab.done_t, spin.done_t)
    field_poly = box(0.0, -0.375, 2.0, 3.375)
    cov: dict[str, float] = {}
    rms: dict[str, float] = {}
    for name, log in (("spin", spin), ("crab", crab)):
        a = log.arrays()
        sweeping = a["sweeping"]
        # Transverse error on the sweeping segments, measured from the path itself.
        err = [min(abs(lateral_offset((x, y), s)) for s in path.segments
                   if s.kind is SegmentKind.SWEEP)
               for x, y in zip(a["x"][sweeping], a["y"][sweeping], strict=True)]
        # The switch happens within one tick past the perpendicular: the overshoot, at most
        # V dt = 5 mm, is the next segment's initial lateral error.
        assert max(err) <= 0.05 * DT + 5e-4, (name, max(err))
        rms[name] = float(np.sqrt(np.mean(np.square(err))))
        cov[name] = coverage_fraction(field_poly, swept_area(np.c_[a["x"], a["y"]], 0.75))
    assert rms["crab"] <= 0.002 and rms["spin"] <= 0.002, rms
    assert cov["crab"] >= cov["spin"] - 1e-3, cov
