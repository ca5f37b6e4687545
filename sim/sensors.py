"""Seeded sensor models of SILO6's localization sensors (SPEC §1, thesis 6.4.1), fed by the truth.

``SensorSuite(config, datum, seed).measure(t, truth, joint_angles)`` returns what the robot's
hardware would deliver at time ``t`` [s]:

- joint encoders: angles quantized to ``counts_per_rev`` (1000–2000 ppr on SILO6);
- the 1525 compass as its sine/cosine voltages: the inverse of eq. 6.18 (offsets 2.488987 /
  2.471974 V, peak-to-peak ranges 1.371311 / 1.437199 V) applied to a raw angle
  α = wrap(mount_offset − (ψ + distortion(ψ) + bias)) that turns opposite to the yaw ψ as in
  Table 6.4; the heading-dependent distortion (first and second harmonics: hard and soft iron)
  is what the 6-zone piecewise-linear calibration (eq. 6.19) removes; plus angle noise,
  voltage noise and vibration spikes (the "large fluctuations" of 6.2.1);
- the AccuStar II inclinometer: roll/pitch + bias + noise, 0.01° resolution, ±20° range;
- the Trimble DGPS: real NMEA GGA sentences (with checksums) at ``rate_hz`` (1–10 Hz), fix
  quality ρ ∈ {1, 2, 4, 5} with the σ of Table 6.1 scaled by sqrt(max(HDOP, 1)) (the model the
  EKF's C_g assumes, erratum 7), outages (time intervals without a fix: quality-0 sentences with
  empty position, or silence) and occasional bad fixes (multipath offsets still labelled with
  the current quality, at a configurable rate).

The scenario's ``"sensors"`` block maps onto ``SensorsConfig`` (``SensorsConfig.from_dict``);
every key is optional, e.g. ``{"dgps": {"mode": 4, "outages": [[100, 160]]}}``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from protocol.geo import Datum
from robot_server.localization.heading import (
    V_COS_MEAN,
    V_COS_RANGE,
    V_SIN_MEAN,
    V_SIN_RANGE,
    wrap_angle,
)
from robot_server.localization.nmea import format_gga
from robot_server.port import BodyPose, SensorFrame

TABLE_6_1_SIGMA: dict[int, tuple[float, float]] = {
    1: (0.297, 0.255),
    2: (0.152, 0.200),
    4: (0.003, 0.004),
    5: (0.072, 0.095),
}
"""σ_E, σ_N [m] per fix quality ρ (SPEC Table 6.1)."""


@dataclass(frozen=True)
class EncoderConfig:
    """``counts_per_rev`` [counts/rev] in [100, 100000] (SILO6: 1000–2000); 0 = no quantization."""

    counts_per_rev: int = 2000

    def validate(self) -> None:
        if self.counts_per_rev != 0 and not 100 <= self.counts_per_rev <= 100_000:
            raise ValueError(
                f"sensors.encoders.counts_per_rev must be 0 or in [100, 100000], "
                f"got {self.counts_per_rev}"
            )


@dataclass(frozen=True)
class CompassConfig:
    """1525 compass model (angles in degrees at this edge, as a data sheet gives them).

    - ``mount_offset_deg``: raw angle at yaw 0 (declination, grid convergence, mounting).
    - ``bias_deg``: constant heading bias; ``noise_deg`` ≥ 0: white heading noise σ.
    - ``distortion_deg`` (a1, a2) ≥ 0 and ``distortion_phase_deg`` (φ1, φ2): distortion
      a1 sin(ψ + φ1) + a2 sin(2ψ + φ2).
    - ``voltage_noise_v`` ≥ 0: σ on each output [V].
    - ``spike_prob`` in [0, 1] per sample, ``spike_deg`` (min, max) size of vibration spikes.
    """

    mount_offset_deg: float = 0.0
    bias_deg: float = 0.0
    noise_deg: float = 0.5
    distortion_deg: tuple[float, float] = (1.0, 0.5)
    distortion_phase_deg: tuple[float, float] = (30.0, 70.0)
    voltage_noise_v: float = 0.002
    spike_prob: float = 0.01
    spike_deg: tuple[float, float] = (10.0, 40.0)

    def validate(self) -> None:
        for name in ("noise_deg", "voltage_noise_v"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"sensors.compass.{name} must be >= 0, got {getattr(self, name)}")
        if len(self.distortion_deg) != 2 or min(self.distortion_deg) < 0:
            raise ValueError("sensors.compass.distortion_deg must be two amplitudes >= 0")
        if len(self.distortion_phase_deg) != 2:
            raise ValueError("sensors.compass.distortion_phase_deg must be two phases")
        if not 0.0 <= self.spike_prob <= 1.0:
            raise ValueError(f"sensors.compass.spike_prob must be in [0, 1], got {self.spike_prob}")
        lo, hi = self.spike_deg
        if not 0 <= lo <= hi <= 180:
            raise ValueError(f"sensors.compass.spike_deg must be 0 <= min <= max <= 180, got "
                             f"{self.spike_deg}")

    def distortion_rad(self, yaw):
        """Heading-dependent distortion [rad] at yaw ψ [rad]."""
        a1, a2 = np.radians(self.distortion_deg)
        p1, p2 = np.radians(self.distortion_phase_deg)
        return a1 * np.sin(np.asarray(yaw) + p1) + a2 * np.sin(2 * np.asarray(yaw) + p2)

    def raw_angle(self, yaw):
        """Noise-free raw angle α [rad] (what eq. 6.18 recovers) at yaw ψ [rad]."""
        return wrap_angle(
            np.radians(self.mount_offset_deg)
            - (np.asarray(yaw) + self.distortion_rad(yaw) + np.radians(self.bias_deg))
        )


def compass_voltages(alpha):
    """(V_sin, V_cos) [V] of raw angle α [rad]: the inverse of eq. 6.18 (amplitude = range/2)."""
    a = np.asarray(alpha, float)
    return V_SIN_MEAN + 0.5 * V_SIN_RANGE * np.sin(a), V_COS_MEAN + 0.5 * V_COS_RANGE * np.cos(a)


@dataclass(frozen=True)
class InclinometerConfig:
    """AccuStar II: ``noise_deg`` σ ≥ 0, ``bias_deg`` (roll, pitch), ``resolution_deg`` > 0
    (0.01), ``range_deg`` > 0 (±20, readings saturate)."""

    noise_deg: float = 0.01
    bias_deg: tuple[float, float] = (0.0, 0.0)
    resolution_deg: float = 0.01
    range_deg: float = 20.0

    def validate(self) -> None:
        if not self.noise_deg >= 0:
            raise ValueError(f"sensors.inclinometer.noise_deg must be >= 0, got {self.noise_deg}")
        if not self.resolution_deg > 0:
            raise ValueError("sensors.inclinometer.resolution_deg must be > 0")
        if not self.range_deg > 0:
            raise ValueError("sensors.inclinometer.range_deg must be > 0")


@dataclass(frozen=True)
class DgpsConfig:
    """Trimble 5700 DGPS model.

    - ``mode`` ρ ∈ {1, 2, 4, 5}: fix quality when no ``mode_schedule`` entry applies;
      ``mode_schedule`` ((t0, t1, ρ), ...) [s]: quality per interval.
    - ``rate_hz`` in [1, 10]; ``hdop`` > 0; ``sats`` ≥ 4.
    - ``sigma_m`` {ρ: (σ_E, σ_N)} [m]: Table 6.1 by default, scaled by sqrt(max(hdop, 1)).
    - ``outages`` ((t0, t1), ...) [s]: no fix; ``outage_output`` "no_fix" (quality-0
      sentences with empty position, as receivers do) or "silent".
    - ``bad_fix_rate`` in [0, 1]: fraction of fixes with a multipath offset of length uniform in
      ``bad_fix_offset_m`` (min, max) [m] in a random direction, labelled with the current ρ.
    - ``antenna_offset_m`` (x, y) [m]: antenna in the body frame. ``utc_start_s`` [s]: UTC
      time of day at t = 0. ``talker``: "GP" or "GN".
    """

    mode: int = 4
    mode_schedule: tuple[tuple[float, float, int], ...] = ()
    rate_hz: float = 10.0
    hdop: float = 0.9
    sats: int = 9
    sigma_m: dict[int, tuple[float, float]] = field(default_factory=lambda: dict(TABLE_6_1_SIGMA))
    outages: tuple[tuple[float, float], ...] = ()
    outage_output: str = "no_fix"
    bad_fix_rate: float = 0.0
    bad_fix_offset_m: tuple[float, float] = (0.2, 2.0)
    antenna_offset_m: tuple[float, float] = (0.0, 0.0)
    utc_start_s: float = 36000.0
    talker: str = "GP"

    def validate(self) -> None:
        modes = [self.mode] + [m for *_, m in self.mode_schedule]
        for m in modes:
            if m not in (1, 2, 4, 5):
                raise ValueError(f"sensors.dgps.mode must be one of 1, 2, 4, 5, got {m}")
            if m not in self.sigma_m:
                raise ValueError(f"sensors.dgps.sigma_m has no entry for mode {m}")
        for t0, t1, _ in self.mode_schedule:
            if not t1 > t0:
                raise ValueError(f"sensors.dgps.mode_schedule interval [{t0}, {t1}] is empty")
        if not 1.0 <= self.rate_hz <= 10.0:
            raise ValueError(f"sensors.dgps.rate_hz must be in [1, 10], got {self.rate_hz}")
        if not self.hdop > 0:
            raise ValueError(f"sensors.dgps.hdop must be > 0, got {self.hdop}")
        if not 4 <= self.sats <= 99:
            raise ValueError(f"sensors.dgps.sats must be in [4, 99], got {self.sats}")
        for iv in self.outages:
            if len(iv) != 2 or not iv[1] > iv[0]:
                raise ValueError(f"sensors.dgps.outages entries must be [t0, t1] with t1 > t0, "
                                 f"got {list(iv)}")
        if self.outage_output not in ("no_fix", "silent"):
            raise ValueError(
                f"sensors.dgps.outage_output must be 'no_fix' or 'silent', got "
                f"{self.outage_output!r}"
            )
        if not 0.0 <= self.bad_fix_rate <= 1.0:
            raise ValueError(f"sensors.dgps.bad_fix_rate must be in [0, 1], got "
                             f"{self.bad_fix_rate}")
        lo, hi = self.bad_fix_offset_m
        if not 0 <= lo <= hi:
            raise ValueError("sensors.dgps.bad_fix_offset_m must be 0 <= min <= max")
        if self.talker not in ("GP", "GN"):
            raise ValueError(f"sensors.dgps.talker must be 'GP' or 'GN', got {self.talker!r}")

    def quality_at(self, t: float) -> int:
        """Fix quality ρ at time t [s] (schedule, else ``mode``)."""
        for t0, t1, m in self.mode_schedule:
            if t0 <= t < t1:
                return int(m)
        return int(self.mode)

    def in_outage(self, t: float) -> bool:
        """True inside an outage interval."""
        return any(t0 <= t < t1 for t0, t1 in self.outages)


@dataclass(frozen=True)
class SensorsConfig:
    """The scenario's ``"sensors"`` block."""

    encoders: EncoderConfig = field(default_factory=EncoderConfig)
    compass: CompassConfig = field(default_factory=CompassConfig)
    inclinometer: InclinometerConfig = field(default_factory=InclinometerConfig)
    dgps: DgpsConfig = field(default_factory=DgpsConfig)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad parameter."""
        self.encoders.validate()
        self.compass.validate()
        self.inclinometer.validate()
        self.dgps.validate()

    @classmethod
    def from_dict(cls, d: dict | None) -> SensorsConfig:
        """From ``{"encoders": {...}, "compass": {...}, "inclinometer": {...}, "dgps": {...}}``;
        unknown keys and wrong types raise ``ValueError`` naming them."""
        d = d or {}
        if not isinstance(d, dict):
            raise ValueError(f"sensors must be an object, got {d!r}")
        parts = {"encoders": EncoderConfig, "compass": CompassConfig,
                 "inclinometer": InclinometerConfig, "dgps": DgpsConfig}
        unknown = set(d) - set(parts)
        if unknown:
            raise ValueError(f"sensors: unknown keys {sorted(unknown)} (allowed: {sorted(parts)})")
        built: dict[str, Any] = {}
        for name, kind in parts.items():
            sub = d.get(name, {})
            if not isinstance(sub, dict):
                raise ValueError(f"sensors.{name} must be an object, got {sub!r}")
            built[name] = _build(kind, sub, f"sensors.{name}")
        cfg = cls(**built)
        cfg.validate()
        return cfg


def _convert(value: Any, default: Any, where: str) -> Any:
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"{where} must be a boolean, got {value!r}")
        return value
    if isinstance(default, int | float) and not isinstance(default, bool):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{where} must be a number, got {value!r}")
        if isinstance(default, int) and not float(value).is_integer():
            raise ValueError(f"{where} must be an integer, got {value!r}")
        return type(default)(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ValueError(f"{where} must be a string, got {value!r}")
        return value
    if isinstance(default, dict):
        if not isinstance(value, dict):
            raise ValueError(f"{where} must be an object, got {value!r}")
        try:
            return {int(k): tuple(float(x) for x in v) for k, v in value.items()}
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where} must map fix quality to [sigma_E, sigma_N]") from exc
    if isinstance(default, tuple):
        if not isinstance(value, list | tuple):
            raise ValueError(f"{where} must be a list, got {value!r}")
        try:
            return tuple(
                tuple(float(x) for x in v) if isinstance(v, list | tuple) else float(v)
                for v in value
            )
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where} must be a list of numbers, got {value!r}") from exc
    return value


def _build(kind: type, d: dict, where: str) -> Any:
    defaults = kind()
    names = {f.name for f in fields(kind)}
    unknown = set(d) - names
    if unknown:
        raise ValueError(f"{where}: unknown keys {sorted(unknown)} (allowed: {sorted(names)})")
    kw = {k: _convert(v, getattr(defaults, k), f"{where}.{k}") for k, v in d.items()}
    if "mode_schedule" in kw:
        kw["mode_schedule"] = tuple((a, b, int(m)) for a, b, m in kw["mode_schedule"])
    return replace(defaults, **kw)


@dataclass(frozen=True)
class SensorReadings:
    """One ``measure`` call's output.

    - ``joint_angles`` (6, 3) [rad], quantized by the encoders.
    - ``compass_v`` (V_sin, V_cos) [V]; ``inclinometer`` (roll, pitch) [rad].
    - ``nmea``: GGA sentences emitted since the previous call.
    - ``dgps_truth``: for scoring, ((t, x, y, bad) ...) of the emitted fixes' true antenna
      position [m, local] and whether it was a planted bad fix.
    """

    joint_angles: np.ndarray
    compass_v: tuple[float, float]
    inclinometer: tuple[float, float]
    nmea: tuple[str, ...]
    dgps_truth: tuple[tuple[float, float, float, bool], ...] = ()

    def frame(
        self,
        t: float,
        contact: np.ndarray,
        truth: BodyPose | None = None,
        truth_feet: np.ndarray | None = None,
    ) -> SensorFrame:
        """The ``SensorFrame`` a backend hands to the robot, with these readings."""
        return SensorFrame(
            t=t, joint_angles=self.joint_angles, contact=np.asarray(contact, bool),
            compass_v=self.compass_v, inclinometer=self.inclinometer, nmea=self.nmea,
            truth=truth, truth_feet=truth_feet,
        )


class SensorSuite:
    """All localization sensors of one robot, seeded. Call ``measure`` once per control tick
    with increasing ``t``."""

    def __init__(self, config: SensorsConfig | None, datum: Datum, seed: int) -> None:
        self.config = config or SensorsConfig()
        self.config.validate()
        self.datum = datum
        self.rng = np.random.default_rng(seed)
        self._next_epoch: int | None = None
        """Index n of the next DGPS epoch, at n / rate_hz [s] (integer: no drift)."""

    def quantize_joints(self, q: np.ndarray) -> np.ndarray:
        """Encoder reading (6, 3) [rad] of true joint angles ``q``."""
        cpr = self.config.encoders.counts_per_rev
        q = np.asarray(q, float)
        if cpr == 0:
            return q.copy()
        step = 2 * np.pi / cpr
        return np.round(q / step) * step

    def compass(self, yaw: float) -> tuple[float, float]:
        """(V_sin, V_cos) [V] for true yaw [rad], with noise and spikes."""
        c = self.config.compass
        alpha = float(c.raw_angle(yaw))
        alpha += np.radians(c.noise_deg) * self.rng.standard_normal()
        if c.spike_prob > 0 and self.rng.random() < c.spike_prob:
            alpha += np.radians(self.rng.uniform(*c.spike_deg)) * self.rng.choice([-1.0, 1.0])
        vs, vc = compass_voltages(alpha)
        n = c.voltage_noise_v * self.rng.standard_normal(2)
        return float(vs + n[0]), float(vc + n[1])

    def inclinometer(self, roll: float, pitch: float) -> tuple[float, float]:
        """(roll, pitch) [rad] readings: bias, noise, 0.01° resolution, ±20° saturation."""
        c = self.config.inclinometer
        true = np.degrees([roll, pitch]) + np.asarray(c.bias_deg)
        meas = true + c.noise_deg * self.rng.standard_normal(2)
        meas = np.clip(np.round(meas / c.resolution_deg) * c.resolution_deg, -c.range_deg,
                       c.range_deg)
        r, p = np.radians(meas)
        return float(r), float(p)

    def dgps(self, t: float, truth: BodyPose) -> tuple[tuple[str, ...], tuple]:
        """GGA sentences for every DGPS epoch in (previous call, t]."""
        c = self.config.dgps
        period = 1.0 / c.rate_hz
        if self._next_epoch is None:
            self._next_epoch = int(np.ceil(t / period - 1e-9))
        out: list[str] = []
        info: list[tuple[float, float, float, bool]] = []
        ox, oy = c.antenna_offset_m
        cy, sy = np.cos(truth.yaw), np.sin(truth.yaw)
        ax, ay = truth.x + cy * ox - sy * oy, truth.y + sy * ox + cy * oy
        while self._next_epoch * period <= t + 1e-9:
            te = self._next_epoch * period
            self._next_epoch += 1
            utc = c.utc_start_s + te
            if c.in_outage(te):
                if c.outage_output == "no_fix":
                    out.append(format_gga(utc, None, None, 0, sats=3, hdop=99.9,
                                          talker=c.talker))
                continue
            q = c.quality_at(te)
            se, sn = c.sigma_m[q]
            h = np.sqrt(max(c.hdop, 1.0))
            ex, ny = se * h * self.rng.standard_normal(), sn * h * self.rng.standard_normal()
            bad = bool(c.bad_fix_rate > 0 and self.rng.random() < c.bad_fix_rate)
            if bad:
                r = self.rng.uniform(*c.bad_fix_offset_m)
                a = self.rng.uniform(-np.pi, np.pi)
                ex, ny = ex + r * np.cos(a), ny + r * np.sin(a)
            lat, lon = self.datum.local_to_latlon(ax + ex, ay + ny)
            out.append(format_gga(utc, lat, lon, q, sats=c.sats, hdop=c.hdop, talker=c.talker))
            info.append((te, ax, ay, bad))
        return tuple(out), tuple(info)

    def measure(self, t: float, truth: BodyPose, joint_angles: np.ndarray) -> SensorReadings:
        """All readings at time ``t`` [s] for the true body pose and true joint angles (6, 3)."""
        nmea, info = self.dgps(t, truth)
        return SensorReadings(
            joint_angles=self.quantize_joints(joint_angles),
            compass_v=self.compass(truth.yaw),
            inclinometer=self.inclinometer(truth.roll, truth.pitch),
            nmea=nmea,
            dgps_truth=info,
        )


def record_calibration_spin(
    config: SensorsConfig | None,
    seed: int,
    stops: int = 41,
    samples_per_stop: int = 200,
    start_yaw: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The thesis's compass calibration run (6.4.1.3, Table 6.4): the robot spins 2π
    counter-clockwise stopping ``stops`` times; at each stop the compass is read
    ``samples_per_stop`` times (20 s at 10 Hz) and the outputs averaged, and the reference
    heading is measured (DGPS over two minutes: here the true yaw plus Table 6.1's RTK σ over
    the antenna's 0.5 m lever, averaged). Returns (raw angle α (stops,) [rad] from eq. 6.18,
    reference yaw (stops,) [rad])."""
    from robot_server.localization.heading import raw_compass_angle

    suite = SensorSuite(config, Datum(), seed)
    yaws = wrap_angle(start_yaw + 2 * np.pi * np.arange(stops) / stops)
    alpha = np.empty(stops)
    ref = np.empty(stops)
    for i, psi in enumerate(yaws):
        v = np.array([suite.compass(float(psi)) for _ in range(samples_per_stop)])
        # The spikes are rejected before averaging, as the thesis's filtering did.
        a = raw_compass_angle(v[:, 0], v[:, 1])
        med = np.angle(np.mean(np.exp(1j * a)))
        keep = np.abs(wrap_angle(a - med)) < np.radians(5.0)
        alpha[i] = np.angle(np.mean(np.exp(1j * a[keep])))
        ref[i] = psi + suite.rng.normal(0.0, 0.004 / np.sqrt(120) / 0.5)
    return alpha, ref
