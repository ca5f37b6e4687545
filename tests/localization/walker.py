"""A synthetic tripod-gait walker for the localization tests (a stand-in for the kinematic
backend): true body poses, true joint angles and contacts at a fixed control period.

The body follows constant body-frame commands (speed along a crab angle, yaw rate). The feet
are kept in the body frame the encoders see: support feet move by the inverse of the commanded
increment, swing feet travel to their next foothold. Joint backlash (``sim.effects.Backlash``)
slides the true body sideways at each tripod lift and tilts its roll while that tripod is in
transfer; an extra yaw slip per lift (``yaw_slip_*``) turns it. The encoders see neither, so leg
odometry drifts exactly by those slips; a random slip per lift (``slip_sigma_m``, feet sliding
on soil) is seen by nothing, not even the inclinometer.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from protocol.geo import Datum
from robot_server.model import SILO6, TRIPODS
from robot_server.port import BodyPose, SensorFrame
from sim.effects import Backlash
from sim.sensors import SensorsConfig, SensorSuite


@dataclass(frozen=True)
class WalkSpec:
    """Walk parameters: ``duration_s``; ``speed`` [m/s] along ``crab`` [rad]; ``yaw_rate``
    [rad/s]; gait timing ``support_s``/``transfer_s``; ``stops`` ((t0, t1), ...) with the
    robot standing still (gait paused in full support); ``start`` (x, y, yaw)."""

    duration_s: float = 60.0
    speed: float = 0.05
    crab: float = 0.0
    yaw_rate: float = 0.0
    support_s: float = 0.5
    transfer_s: float = 1.5
    dt: float = 0.1
    stops: tuple[tuple[float, float], ...] = ()
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    backlash: Backlash | None = field(default_factory=lambda: Backlash(shift_m=0.002,
                                                                        jitter_m=0.0005))
    yaw_slip_mean: float = float(np.radians(0.03))
    yaw_slip_sigma: float = float(np.radians(0.03))
    slip_sigma_m: float = 0.002
    """σ [m] of a random body slip (both body axes) at each lift that no sensor sees."""


@dataclass(frozen=True)
class WalkSample:
    t: float
    truth: BodyPose
    q: np.ndarray
    contact: np.ndarray
    state: str


def walk(spec: WalkSpec, seed: int, robot: SILO6 | None = None) -> list[WalkSample]:
    """The seeded truth of one walk, one sample per ``spec.dt``."""
    robot = robot or SILO6()
    rng = np.random.default_rng(seed)
    nominal = robot.nominal_feet()
    feet = nominal.copy()
    x, y, yaw = spec.start
    roll = 0.0
    cycle = ("support", "tripod1", "support", "tripod2")
    durations = (spec.support_s, spec.transfer_s, spec.support_s, spec.transfer_s)
    phase, phase_t = 0, 0.0
    lift_from = feet.copy()
    out: list[WalkSample] = []
    n = int(round(spec.duration_s / spec.dt))
    t_sup = spec.transfer_s + 2 * spec.support_s  # time a foot spends in support per cycle
    for k in range(n + 1):
        t = k * spec.dt
        stopped = any(a <= t < b for a, b in spec.stops)
        state = cycle[phase]
        contact = np.ones(6, bool)
        if state != "support":
            contact[list(TRIPODS[0 if state == "tripod1" else 1])] = False
        out.append(WalkSample(t, BodyPose(x, y, 0.0, roll, 0.0, yaw),
                              robot.inverse_kinematics(feet)[0], contact, state))
        if k == n:
            break
        if stopped and state == "support":
            continue
        v = spec.speed
        dxb, dyb = v * np.cos(spec.crab) * spec.dt, v * np.sin(spec.crab) * spec.dt
        dpsi = spec.yaw_rate * spec.dt
        c, s = np.cos(dpsi), np.sin(dpsi)
        rot_inv = np.array([[c, s], [-s, c]])  # R(−dψ)
        sup = contact
        feet[sup, :2] = (feet[sup, :2] - [dxb, dyb]) @ rot_inv.T
        phase_t += spec.dt
        if state != "support":
            legs = list(TRIPODS[0 if state == "tripod1" else 1])
            frac = min(phase_t / spec.transfer_s, 1.0)
            half = 0.5 * t_sup
            ch, sh = np.cos(spec.yaw_rate * half), np.sin(spec.yaw_rate * half)
            tgt = nominal[legs, :2] @ np.array([[ch, -sh], [sh, ch]]).T
            tgt = tgt + half * v * np.array([np.cos(spec.crab), np.sin(spec.crab)])
            feet[legs, :2] = lift_from[legs, :2] + frac * (tgt - lift_from[legs, :2])
            feet[legs, 2] = nominal[legs, 2] + 0.05 * np.sin(np.pi * frac)
        # True body: commanded motion in its own frame.
        cy, sy = np.cos(yaw), np.sin(yaw)  # the feet move by the same rigid step
        x, y, yaw = x + cy * dxb - sy * dyb, y + sy * dxb + cy * dyb, yaw + dpsi
        if phase_t >= durations[phase] - 1e-9:
            phase, phase_t = (phase + 1) % 4, 0.0
            new = cycle[phase]
            if new != "support":
                lift_from = feet.copy()
                d = spec.backlash.slide(new, rng) if spec.backlash else 0.0  # type: ignore
                x, y = x - np.sin(yaw) * d, y + np.cos(yaw) * d
                roll = spec.backlash.roll_offset(d) if spec.backlash else 0.0
                yaw += spec.yaw_slip_mean + spec.yaw_slip_sigma * rng.standard_normal()
                ua, uc = spec.slip_sigma_m * rng.standard_normal(2)
                x += np.cos(yaw) * ua - np.sin(yaw) * uc
                y += np.sin(yaw) * ua + np.cos(yaw) * uc
            else:
                feet[:, 2] = nominal[:, 2]
                roll = 0.0
        yaw = float((yaw + np.pi) % (2 * np.pi) - np.pi)
    return out


def frames(
    samples: list[WalkSample], sensors: SensorsConfig | None, datum: Datum, seed: int
) -> list[SensorFrame]:
    """Sensor frames for a walk through a seeded ``SensorSuite``."""
    suite = SensorSuite(sensors or SensorsConfig(), datum, seed)
    return [
        suite.measure(s.t, s.truth, s.q).frame(s.t, s.contact, truth=s.truth) for s in samples
    ]
