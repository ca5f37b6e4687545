"""Localization for SILO6 (SPEC §3, thesis chapter 6): odometry, dr1, dr2 and the EKF.

Every estimator has ``update(frame: SensorFrame) -> PoseEstimate`` and can be used alone;
``make_localizer`` builds one by name for the controller::

    loc = make_localizer("ekf", SILO6(), LocalizationConfig(), Datum())
    est = loc.update(frame)      # est.x, est.y, est.yaw, est.P, est.budget_exceeded, ...
    est.protection_level_m, est.integrity_alarm   # integrity (``localization.integrity``)
    loc.accept_refix()           # EKF only: the operator accepts a re-fix onto the DGPS

``LocalizationConfig.from_dict({"model": "white"})`` is the filter of the thesis's idealised
world (before issue 14); the default is the realistic one (bias states, protection level).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Protocol, runtime_checkable

from protocol.geo import Datum
from robot_server.localization.deadreckoning import DeadReckoningConfig, DeadReckoningLocalizer
from robot_server.localization.ekf import EkfConfig, EkfLocalizer
from robot_server.localization.heading import CompassCalibration
from robot_server.localization.odometry import OdometryConfig, OdometryLocalizer, PoseEstimate
from robot_server.model import SILO6
from robot_server.port import SensorFrame

KINDS: tuple[str, ...] = ("odometry", "dr1", "dr2", "ekf")


@runtime_checkable
class Localizer(Protocol):
    """An estimator: one ``update`` per control frame."""

    kind: str

    def update(self, frame: SensorFrame) -> PoseEstimate:
        """Consume one sensor frame, return the current estimate."""
        ...


@dataclass(frozen=True)
class LocalizationConfig:
    """All estimators' parameters. ``ekf.dead_reckoning`` is used for dr1/dr2 too (with
    ``use_roll_method`` forced per kind), so one compass calibration serves all."""

    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    ekf: EkfConfig = field(default_factory=EkfConfig)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad parameter."""
        self.odometry.validate()
        self.ekf.validate()

    def with_start(self, x: float, y: float, yaw: float) -> LocalizationConfig:
        """The same configuration with the initial pose (x, y [m], yaw [rad]) set everywhere."""
        dr = replace(self.ekf.dead_reckoning, x0=x, y0=y, yaw0=yaw)
        return LocalizationConfig(
            odometry=replace(self.odometry, x0=x, y0=y, yaw0=yaw),
            ekf=replace(self.ekf, dead_reckoning=dr),
        )

    @classmethod
    def from_dict(cls, d: dict | None) -> LocalizationConfig:
        """From a scenario's optional ``"localization_config"`` block: ``{"model":
        "realistic"|"white", "gating": bool, "use_qualities": [4], "budget_limit_m": 0.063,
        "budget_k_sigma": 3, "compass_period_s": 1.0, "use_roll_method": true, "gate_alpha":
        0.001, "dgps_bias_sigma_m": 0.01, "dgps_bias_tau_s": 120, "compass_bias_sigma_deg": 2,
        "compass_bias_tau_s": 600, "dgps_age_s": 0.05, "dgps_age_sigma_s": 0.05,
        "antenna_offset_m": [0, 0, 0.3], "alert_limit_m": 0.063, "integrity_risk": 0.001,
        "odometry_noise_scale": 9 (``DeadReckoningNoise.scaled``: rough ground),
        "compass_calibration": {"sense": -1, "offset": 0.0, "knots": [...], "corrections":
        [...]}}`` (calibration angles in rad, as written by ``CompassCalibration`` /
        ``fit_compass_calibration``); ``model`` picks the EKF preset (``EkfConfig.preset``),
        the other keys override it; unknown keys are an error."""
        d = d or {}
        floats = ("budget_limit_m", "budget_k_sigma", "compass_period_s", "gate_alpha",
                  "dgps_bias_sigma_m", "dgps_bias_tau_s", "compass_bias_tau_s", "dgps_age_s",
                  "dgps_age_sigma_s")
        allowed = {"model", "gating", "use_qualities", "use_roll_method", "compass_calibration",
                   "compass_bias_sigma_deg", "antenna_offset_m", "alert_limit_m",
                   "integrity_risk", "odometry_noise_scale", *floats}
        unknown = set(d) - allowed
        if unknown:
            raise ValueError(f"localization_config: unknown keys {sorted(unknown)}")
        ekf = EkfConfig.preset(str(d.get("model", "realistic")))
        kw: dict = {}
        if "gating" in d:
            kw["gating"] = bool(d["gating"])
        for k in floats:
            if k in d:
                kw[k] = float(d[k])
        if "compass_bias_sigma_deg" in d:
            kw["compass_bias_sigma_rad"] = math.radians(float(d["compass_bias_sigma_deg"]))
        if "antenna_offset_m" in d:
            v = [float(x) for x in d["antenna_offset_m"]]
            if len(v) not in (2, 3):
                raise ValueError("localization_config.antenna_offset_m must be [x, y] or "
                                 "[x, y, z] m")
            kw["antenna_offset_b"] = (v[0], v[1], v[2] if len(v) == 3 else 0.0)
        integrity = {}
        if "alert_limit_m" in d:
            integrity["alert_limit_m"] = float(d["alert_limit_m"])
        if "integrity_risk" in d:
            integrity["integrity_risk"] = float(d["integrity_risk"])
        if integrity:
            kw["integrity"] = replace(ekf.integrity, **integrity)
        if "use_qualities" in d:
            kw["use_qualities"] = frozenset(int(q) for q in d["use_qualities"])
        if "use_roll_method" in d:
            kw["dead_reckoning"] = replace(ekf.dead_reckoning,
                                           use_roll_method=bool(d["use_roll_method"]))
        if "odometry_noise_scale" in d:
            dr = kw.get("dead_reckoning", ekf.dead_reckoning)
            kw["dead_reckoning"] = replace(dr, noise=dr.noise.scaled(
                float(d["odometry_noise_scale"])))
        if "compass_calibration" in d:
            dr = kw.get("dead_reckoning", ekf.dead_reckoning)
            kw["dead_reckoning"] = replace(dr, compass=_calibration_from_dict(
                d["compass_calibration"]))
        cfg = cls(ekf=replace(ekf, **kw))
        cfg.validate()
        return cfg


def _calibration_from_dict(d: object) -> CompassCalibration:
    if not isinstance(d, dict):
        raise ValueError(f"localization_config.compass_calibration must be an object, got {d!r}")
    names = set(CompassCalibration.__dataclass_fields__)
    unknown = set(d) - names
    if unknown:
        raise ValueError(f"localization_config.compass_calibration: unknown keys {sorted(unknown)}")
    try:
        kw = {k: (tuple(float(x) for x in v) if k in ("knots", "corrections") else float(v))
              for k, v in d.items()}
    except (TypeError, ValueError) as exc:
        raise ValueError("localization_config.compass_calibration: numbers expected") from exc
    cal = CompassCalibration(**kw)
    cal.validate()
    return cal


def make_localizer(
    kind: str,
    robot: SILO6,
    config: LocalizationConfig | None = None,
    datum: Datum | None = None,
) -> Localizer:
    """An estimator by name: ``odometry``, ``dr1`` (encoders + compass), ``dr2`` (dr1 + roll
    method) or ``ekf`` (dr2/dr1 prediction + DGPS). ``datum`` is needed for the EKF's NMEA
    positions (defaults to the thesis datum, UTM 30N)."""
    cfg = config or LocalizationConfig()
    cfg.validate()
    if kind == "odometry":
        return OdometryLocalizer(robot, cfg.odometry)
    if kind in ("dr1", "dr2"):
        dr = replace(cfg.ekf.dead_reckoning, use_roll_method=(kind == "dr2"))
        return DeadReckoningLocalizer(robot, dr)
    if kind == "ekf":
        return EkfLocalizer(robot, cfg.ekf, datum or Datum())
    raise ValueError(f"localization kind must be one of {KINDS}, got {kind!r}")


__all__ = [
    "KINDS",
    "DeadReckoningConfig",
    "EkfConfig",
    "LocalizationConfig",
    "Localizer",
    "OdometryConfig",
    "PoseEstimate",
    "make_localizer",
]
