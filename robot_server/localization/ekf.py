"""The localization EKF (thesis 6.2–6.3, with SPEC errata 1, 3, 5, 6, 7, 8 fixed; issue 14).

State x = [x, y, θ, b_E, b_N, b_c]: local east/north [m], yaw [rad] CCW from east, the RTK
position bias b_E, b_N [m] and the compass bias b_c [rad]. The two bias kinds are first-order
Gauss-Markov states (σ, τ): the RTK error is correlated over minutes (thesis Table 6.2: session
means ~10 mm apart at 2–6 mm within-session σ; Trimble 5700: 2 cm + 2 ppm RMS low latency) and
the compass error that the calibration leaves (drift, buried steel, tilt) over tens of minutes.
A filter that took them for white noise reports σ ≈ 1 mm while the truth is 15 mm away.

Prediction, every frame and every gait (erratum 8: walking, turning, spinning, standing):
  x⁻ = [x + ΔX₁, y + ΔX₂, θ + Δψ, φ_g b_E, φ_g b_N, φ_c b_c],  φ = exp(−Δt/τ)   (eq. 6.2)
  with (ΔX₁, ΔX₂) = R(θ)·(Δx_b, Δy_b) the dead-reckoning increment (leg odometry, plus the dr2
  roll-method slide) in the previous body frame, Δψ the yaw increment of the support feet.
  F = ∂f/∂x: [[1, 0, −ΔX₂], [0, 1, ΔX₁], [0, 0, 1]] on (x, y, θ) (eq. 6.6 with v·T → ΔX), φ on
  the biases. Q = R Σ_b Rᵀ on (x, y, θ) (erratum 3) and σ²(1 − φ²) on each bias.

Heading model (erratum 5). The thesis set θ = the filtered compass (J₃₃ = λ), which ignores the
filter's memory, and never corrected θ from the DGPS. Here θ is integrated from the feet
(J₃₃ = 1) and corrected by two measurements:
  - the calibrated compass heading (eq. 6.18–6.19, *unfiltered*: the eq. 6.3 output is
    autocorrelated and would make the filter over-confident), z = θ + b_c, every
    ``compass_period_s``, with variance ``compass_var_rad2`` and a χ²(1) gate;
  - the DGPS positions themselves: while the robot moves, the F coupling makes θ observable
    from consecutive fixes, so RTK corrects the heading and, through it, learns b_c.

Update from DGPS GGA (eq. 6.10–6.16): the fix is the antenna, z = p + R(θ)·l' + b + v with l'
the lever arm ``antenna_offset_b`` tilted by the inclinometer's roll and pitch,
  H = [[1, 0, ∂/∂θ, 1, 0, 0], [0, 1, ∂/∂θ, 0, 1, 0]],
  y = z − h(x⁻)               (erratum 1: the thesis's eq. 6.15 has the sign reversed)
  S = H P⁻ Hᵀ + C_g,  d² = yᵀ S⁻¹ y, rejected if d² > χ²₂(1 − gate_alpha)   (erratum 6)
  K = P⁻ Hᵀ S⁻¹,  x = x⁻ + K y,  P = (I − KH) P⁻ (I − KH)ᵀ + K C_g Kᵀ (Joseph form of eq. 6.16)
The fix describes the antenna ``dgps_age_s`` ago (receiver latency + link): z is moved by the
dead-reckoning displacement since then, and C_g grows along the motion by (v·σ_age)². C_g from
the fix quality ρ and HDOP ζ (erratum 7, see ``dgps_covariance``). By default only ρ = 4 (RTK
fixed) updates, as in the thesis; ``use_qualities`` changes that.

Integrity (``localization.integrity``): the protection level PL = k·σ_major·sqrt(λ) from the
position covariance and the innovation consistency; an integrity alarm when the fixes
persistently disagree with dead reckoning. **No rule re-initialises onto a fix that disagrees
with dead reckoning** (a wrong RTK fix is flagged RTK-fixed); only the operator can accept a
re-fix (``EkfLocalizer.accept_refix``).

``budget_exceeded`` (the robot stops and waits, thesis 6.4.1): ``budget_k_sigma``·σ_xy >
``budget_limit_m``, or PL > the alert limit, or an integrity alarm.

Two named models (``EkfConfig.preset``): ``"realistic"`` (the default, above) and ``"white"``
(the filter of the thesis's idealised world: no bias states, no latency, the ±0.02 m budget).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Annotated, Literal

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from msgspec import Meta
from scipy.stats import chi2

from protocol.geo import Datum
from robot_server import config
from robot_server.localization.deadreckoning import (
    DeadReckoningConfig,
    DeadReckoningFrontEnd,
    RollMethodConfig,
)
from robot_server.localization.heading import wrap_angle, wrap_scalar
from robot_server.localization.integrity import (
    IntegrityConfig,
    IntegrityMonitor,
    protection_level,
)
from robot_server.localization.nmea import GgaFix, parse_gga
from robot_server.localization.odometry import PoseEstimate, sigma_xy, world_covariance
from robot_server.model import SILO6
from robot_server.port import SensorFrame

ANTENNA_LEVER_ARM_B_M: tuple[float, float, float] = (0.0, 0.0, 0.30)
"""DGPS antenna in the body frame [m]: on a 0.30 m mast over the body centre (an installation
value, measured once on the robot; the simulator's default antenna is the same)."""

DGPS_SIGMA_TABLE_6_1: dict[int, tuple[float, float]] = {
    1: (0.297, 0.255),
    2: (0.152, 0.200),
    4: (0.003, 0.004),
    5: (0.072, 0.095),
}
"""Static σ_E, σ_N [m] per fix quality ρ (SPEC Table 6.1)."""


@dataclass(frozen=True)
class DgpsNoiseModel:
    """C_g(ρ, ζ) (erratum 7). σ_E, σ_N of Table 6.1 were measured with HDOP ≈ ``hdop_ref``;
    they scale with sqrt(max(ζ, hdop_ref)/hdop_ref): Table 6.2's static ρ = 4 tests give
    0.003/0.005 m at HDOP < 1 and 0.004/0.007 m at HDOP 1.8–1.9, a ratio ≈ 1.35–1.4 =
    sqrt(1.85). A floor ``sigma_floor_m`` covers antenna motion/latency (20 ms at 0.05 m/s =
    1 mm); ``scale`` inflates everything (e.g. for multipath-prone sites). Variances [m²]:

        C_g = diag((scale·σ_E(ρ)·h)² + floor², (scale·σ_N(ρ)·h)² + floor²), h = sqrt(max(ζ, ζ₀)/ζ₀)

    The thesis's C_g = diag(0.02, 0.02) (eq. 6.14) is a 0.02 m *range* used as a *variance*
    (σ = 0.14 m), 35× the RTK σ: it made the filter trust the DGPS far too little."""

    sigma_table: Annotated[dict[int, tuple[Annotated[float, Meta(gt=0.0)],
                                           Annotated[float, Meta(gt=0.0)]]], Meta(
        description="(σ_E, σ_N) per fix quality ρ, Table 6.1 [m]")] = field(
        default_factory=lambda: dict(DGPS_SIGMA_TABLE_6_1)
    )
    hdop_ref: Annotated[float, Meta(gt=0.0, description=
                        "HDOP the table was measured at")] = 1.0
    sigma_floor_m: Annotated[float, Meta(ge=0.0, description=
                             "floor for antenna motion and latency [m]")] = 0.001
    scale: Annotated[float, Meta(gt=0.0, description="inflates every σ [-]")] = 1.0

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad parameter."""
        config.check(self, "dgps_noise")

    def sigma(self, quality: int, hdop: float) -> tuple[float, float]:
        """(σ_E, σ_N) [m] of one fix (without the floor)."""
        if quality not in self.sigma_table:
            raise ValueError(f"no DGPS sigma for fix quality {quality}")
        se, sn = self.sigma_table[quality]
        h = np.sqrt(max(hdop, self.hdop_ref) / self.hdop_ref) if np.isfinite(hdop) else 3.0
        return self.scale * se * h, self.scale * sn * h


def dgps_covariance(quality: int, hdop: float, model: DgpsNoiseModel | None = None) -> np.ndarray:
    """C_g (2, 2) [m²] for a fix of quality ρ and HDOP ζ (erratum 7, ``DgpsNoiseModel``)."""
    m = model or DgpsNoiseModel()
    se, sn = m.sigma(quality, hdop)
    f2 = m.sigma_floor_m**2
    return np.diag([se * se + f2, sn * sn + f2])


_Pos = Annotated[float, Meta(gt=0.0)]


@dataclass(frozen=True)
class EkfConfig:
    """EKF parameters (defaults, units, bounds).

    - ``dead_reckoning``: the prediction's front end (compass calibration, roll method with
      ``use_roll_method`` = dr2 increments, noise); its x0/y0/yaw0 are the initial state.
    - ``P0_diag`` (3,) [m², m², rad²] > 0: initial covariance of (x, y, θ).
    - ``compass_var_rad2`` [rad²] > 0: compass heading measurement variance (calibration
      residual + noise, ~1.5°); ``compass_period_s`` [s] ≥ 0 between compass updates
      (0 = every frame); ``compass_gate_alpha``: tail probability of its χ²(1) gate.
    - ``use_qualities``: fix qualities ρ that update (default {4}).
    - ``dgps_noise``: C_g model; ``gate_alpha`` in (0, 1): tail probability of the χ²(2) gate
      on the squared Mahalanobis distance (0.001 → d² > 13.8 rejected); ``gating`` False
      disables it (for comparison only).
    - ``dgps_bias_sigma_m`` [m] ≥ 0 and ``dgps_bias_tau_s`` [s] > 0: the RTK bias state
      (0.010 m, 120 s: Table 6.2 and the Trimble 5700 RMS; 0 = no bias state).
    - ``compass_bias_sigma_rad`` [rad] ≥ 0 and ``compass_bias_tau_s`` [s] > 0: the compass
      bias state (2°, 600 s: the calibration residual of Table 6.4 plus drift and anomalies).
    - ``dgps_age_s`` [s] ≥ 0: age of a fix when the loop reads it (receiver latency + serial
      link: 0.05 s); ``dgps_age_sigma_s`` [s] ≥ 0 its uncertainty (C_g grows along the motion).
    - ``budget_limit_m`` [m] > 0 and ``budget_k_sigma`` > 0: flag when k·σ_xy > limit (the
      alert limit by default; the thesis's ±0.02 m in the ``white`` preset).
    - ``antenna_offset_b`` (x, y, z) [m]: DGPS antenna in the body frame
      (``ANTENNA_LEVER_ARM_B_M``).
    - ``integrity``: protection level and alarm parameters (``IntegrityConfig``).
    - ``model``: the preset this config was built from (``preset``).
    """

    dead_reckoning: DeadReckoningConfig = field(
        default_factory=lambda: DeadReckoningConfig(use_roll_method=True)
    )
    P0_diag: Annotated[tuple[_Pos, _Pos, _Pos], Meta(description=
                       "initial covariance of (x, y, θ) [m², m², rad²]")] = \
        (1e-4, 1e-4, float(np.radians(2.0) ** 2))
    compass_var_rad2: Annotated[float, Meta(gt=0.0, description=
                                "compass heading measurement variance [rad²]")] = \
        float(np.radians(1.5) ** 2)
    compass_period_s: Annotated[float, Meta(ge=0.0, description=
                                "between compass updates, 0 = every frame [s]")] = 1.0
    compass_gate_alpha: Annotated[float, Meta(gt=0.0, lt=1.0, description=
                                  "tail probability of the compass χ²(1) gate")] = 0.001
    use_qualities: Annotated[frozenset[int], Meta(description=
                             "fix qualities ρ that update")] = frozenset({4})
    dgps_noise: DgpsNoiseModel = field(default_factory=DgpsNoiseModel)
    gate_alpha: Annotated[float, Meta(gt=0.0, lt=1.0, description=
                          "tail probability of the DGPS χ²(2) gate")] = 0.001
    gating: Annotated[bool, Meta(description="false disables the gate (comparison only)")] = \
        True
    dgps_bias_sigma_m: Annotated[float, Meta(ge=0.0, description=
                                 "RTK bias state σ, 0 = none [m]")] = 0.010
    dgps_bias_tau_s: Annotated[float, Meta(gt=0.0, description=
                               "RTK bias time constant [s]")] = 120.0
    compass_bias_sigma_rad: Annotated[float, Meta(ge=0.0, description=
                                      "compass bias state σ, 0 = none [rad]")] = \
        float(np.radians(2.0))
    compass_bias_tau_s: Annotated[float, Meta(gt=0.0, description=
                                  "compass bias time constant [s]")] = 600.0
    dgps_age_s: Annotated[float, Meta(ge=0.0, description=
                          "age of a fix when the loop reads it [s]")] = 0.05
    dgps_age_sigma_s: Annotated[float, Meta(ge=0.0, description=
                                "uncertainty of that age [s]")] = 0.05
    budget_limit_m: Annotated[float, Meta(gt=0.0, description=
                              "flag when k·σ_xy exceeds it [m]")] = \
        IntegrityConfig().alert_limit_m
    budget_k_sigma: Annotated[float, Meta(gt=0.0, description="k of that flag")] = 3.0
    antenna_offset_b: Annotated[tuple[float, float, float], Meta(description=
                                "DGPS antenna in the body frame [m]")] = ANTENNA_LEVER_ARM_B_M
    integrity: IntegrityConfig = field(default_factory=IntegrityConfig)
    model: Annotated[Literal["realistic", "white"], Meta(description=
                     "the preset this config was built from")] = "realistic"

    @classmethod
    def preset(cls, model: str = "realistic", **overrides) -> EkfConfig:
        """``"realistic"`` (the defaults) or ``"white"``: the filter of the thesis's idealised
        world (white DGPS and compass noise: no bias states, no latency, budget 3σ ≤ 0.02 m,
        the roll method reading the first readings after a lift)."""
        if model == "realistic":
            return cls(**overrides)
        if model == "white":
            dr = DeadReckoningConfig(use_roll_method=True,
                                     roll_method=RollMethodConfig(settle_samples=0))
            base = cls(dead_reckoning=dr, dgps_bias_sigma_m=0.0, compass_bias_sigma_rad=0.0,
                       dgps_age_s=0.0, dgps_age_sigma_s=0.0, budget_limit_m=0.02,
                       model="white")
            return replace(base, **overrides)
        raise ValueError(f"localization model must be 'realistic' or 'white', got {model!r}")

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad parameter."""
        self.dead_reckoning.validate()
        self.dgps_noise.validate()
        self.integrity.validate()
        config.check(self, "ekf")
        config.check_finite(self, ("dgps_bias_sigma_m", "compass_bias_sigma_rad",
                                   "dgps_age_s", "dgps_age_sigma_s", "dgps_bias_tau_s",
                                   "compass_bias_tau_s"), "ekf")
        bad = set(self.use_qualities) - set(self.dgps_noise.sigma_table)
        if bad:
            raise ValueError(f"ekf.use_qualities {sorted(bad)} have no sigma in dgps_noise")

    @property
    def gate_d2(self) -> float:
        """χ²₂ quantile: fixes with a squared Mahalanobis distance above it are rejected."""
        return float(chi2.ppf(1.0 - self.gate_alpha, 2))


def _H_heading(x: np.ndarray) -> np.ndarray:
    return np.array([[0.0, 0.0, 1.0, 0.0, 0.0, 1.0]])  # z = θ + b_c


def _angle_residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return wrap_angle(np.asarray(a) - np.asarray(b))


def tilted_lever_arm(lever_b: np.ndarray, roll: float, pitch: float) -> np.ndarray:
    """(l'_x, l'_y) [m]: the horizontal part of the body-frame lever arm ``lever_b`` (3,)
    after the roll and pitch [rad] (R_y(pitch) R_x(roll) l), before the yaw."""
    lx, ly, lz = lever_b
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    y1, z1 = cr * ly - sr * lz, sr * ly + cr * lz
    return np.array([cp * lx + sp * z1, y1])


class LocalizationEKF(ExtendedKalmanFilter):
    """filterpy EKF with the dead-reckoning prediction (eq. 6.2, 6.5–6.6), the two bias states
    and DGPS/compass updates. Attributes as in filterpy: ``x`` (6,), ``P``, ``F``, ``Q``,
    ``R``, ``K``, ``y``, ``S``; plus ``mahalanobis2`` (last DGPS d²) and ``rejected`` counts by
    reason."""

    def __init__(self, config: EkfConfig) -> None:
        super().__init__(dim_x=6, dim_z=2)
        self.config = config
        dr = config.dead_reckoning
        self.x = np.array([dr.x0, dr.y0, dr.yaw0, 0.0, 0.0, 0.0], float)
        sb, sc = config.dgps_bias_sigma_m, config.compass_bias_sigma_rad
        self.P = np.diag([*np.asarray(config.P0_diag, float), sb * sb, sb * sb, sc * sc])
        self.R = dgps_covariance(4, 1.0, config.dgps_noise)
        self.mahalanobis2 = float("nan")
        self.rejected: dict[str, int] = {}

    def predict_dr(self, dx_b: float, dy_b: float, dyaw: float, body_cov: np.ndarray,
                   dt: float = 0.0) -> None:
        """Prediction from one dead-reckoning increment (body frame), its (3, 3) body-frame
        covariance, and the elapsed time ``dt`` [s] for the bias states."""
        cfg = self.config
        th = self.x[2]
        # The support-feet fit gives the rigid step in the *previous* body frame: rotate by θ.
        c, s = np.cos(th), np.sin(th)
        dX1, dX2 = c * dx_b - s * dy_b, s * dx_b + c * dy_b  # eq. 6.2 increments
        pg = math.exp(-dt / cfg.dgps_bias_tau_s)
        pc = math.exp(-dt / cfg.compass_bias_tau_s)
        F = np.eye(6)
        F[0, 2], F[1, 2] = -dX2, dX1  # eq. 6.6
        F[3, 3] = F[4, 4] = pg
        F[5, 5] = pc
        Q = np.zeros((6, 6))
        Q[:3, :3] = world_covariance(body_cov, th)  # Q = R Σ_b Rᵀ (erratum 3)
        Q[3, 3] = Q[4, 4] = cfg.dgps_bias_sigma_m**2 * (1.0 - pg * pg)  # Gauss-Markov
        Q[5, 5] = cfg.compass_bias_sigma_rad**2 * (1.0 - pc * pc)
        self.F, self.Q = F, Q
        # x⁻ = [x + ΔX₁, y + ΔX₂, θ + Δψ, φ_g b, φ_c b_c] (eq. 6.2)
        x = self.x
        self.x = np.array([x[0] + dX1, x[1] + dX2, wrap_scalar(float(th + dyaw)),
                           pg * x[3], pg * x[4], pc * x[5]])
        self.P = F @ self.P @ F.T + Q  # P⁻ = F P Fᵀ + Q (eq. 6.5)
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()

    def antenna_model(self, lever_h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """h(x) (2,) [m] and H (2, 6) of a fix of the antenna at the tilted lever ``lever_h``."""
        th = float(self.x[2])
        c, s = math.cos(th), math.sin(th)
        lx, ly = float(lever_h[0]), float(lever_h[1])
        h = np.array([self.x[0] + c * lx - s * ly + self.x[3],
                      self.x[1] + s * lx + c * ly + self.x[4]])
        H = np.array([[1.0, 0.0, -s * lx - c * ly, 1.0, 0.0, 0.0],
                      [0.0, 1.0, c * lx - s * ly, 0.0, 1.0, 0.0]])
        return h, H

    def update_position(self, z: np.ndarray, R: np.ndarray, gating: bool, gate_d2: float,
                        lever_h: np.ndarray | None = None) -> bool:
        """DGPS update with z (2,) [m] (the antenna) and C_g R (2, 2); False when gated out."""
        h, H = self.antenna_model(np.zeros(2) if lever_h is None else lever_h)
        y = z - h  # y = z − h(x⁻) (erratum 1)
        S = H @ self.P @ H.T + R  # S = HP⁻Hᵀ + C_g
        d2 = float(y @ np.linalg.solve(S, y))  # d² = yᵀS⁻¹y (erratum 6)
        self.mahalanobis2 = d2
        self.y, self.S = y, S
        if gating and d2 > gate_d2:
            return False
        # K = P⁻HᵀS⁻¹; x = x⁻ + Ky; Joseph P (filterpy)
        self.update(z, lambda _x: H, lambda _x: h, R=R)
        self.x[2] = wrap_scalar(float(self.x[2]))
        self.y, self.S = y, S
        return True

    def reset_position(self, z: np.ndarray, R: np.ndarray,
                       lever_h: np.ndarray | None = None) -> None:
        """Re-initialise the position at the fix z (2,) [m] (the antenna, with covariance R):
        p = z − R(θ) l' − b with the bias unknown again (its prior σ); heading kept, its
        correlations with the position and the position bias dropped. Only the operator's
        ``accept_refix`` calls this."""
        h0, _ = self.antenna_model(np.zeros(2) if lever_h is None else lever_h)
        lever_w = h0 - self.x[:2] - self.x[3:5]
        self.x[:2] = z - lever_w
        self.x[3:5] = 0.0
        sb2 = self.config.dgps_bias_sigma_m**2
        P = self.P.copy()
        P[[0, 1, 3, 4], :] = 0.0
        P[:, [0, 1, 3, 4]] = 0.0
        P[:2, :2] = R + sb2 * np.eye(2)  # p = z − b: var R + σ_b²
        P[3:5, 3:5] = sb2 * np.eye(2)
        P[:2, 3:5] = P[3:5, :2] = -sb2 * np.eye(2)
        P[3:5, 3:5] += 1e-12 * np.eye(2)  # σ_b = 0 (white model): keep P positive definite
        self.P = P

    def update_heading(self, yaw_meas: float, var: float, gate_d2: float) -> bool:
        """Compass heading update z = θ + b_c (wrapped residual); False when gated out."""
        y = wrap_scalar(float(yaw_meas - self.x[2] - self.x[5]))  # y = z − (θ⁻ + b_c)
        S = self.P[2, 2] + 2 * self.P[2, 5] + self.P[5, 5] + var  # S = HP⁻Hᵀ + R
        if y * y / S > gate_d2:
            return False
        self.update(
            np.array([yaw_meas]), _H_heading, lambda x: np.array([x[2] + x[5]]),
            R=np.array([[var]]), residual=_angle_residual,
        )
        self.x[2] = wrap_scalar(float(self.x[2]))
        return True


class EkfLocalizer:
    """Dead reckoning (dr2 by default, dr1 with ``use_roll_method=False``) fused with DGPS,
    with its protection level and integrity alarm."""

    kind = "ekf"

    def __init__(self, robot: SILO6, config: EkfConfig | None, datum: Datum) -> None:
        self.config = config or EkfConfig()
        self.config.validate()
        self.datum = datum
        self.front = DeadReckoningFrontEnd(robot, self.config.dead_reckoning)
        self.ekf = LocalizationEKF(self.config)
        self.integrity = IntegrityMonitor(self.config.integrity)
        self._gate_d2 = self.config.gate_d2
        self._compass_gate = float(chi2.ppf(1.0 - self.config.compass_gate_alpha, 1))
        self._last_compass_t = -np.inf
        self._last_t: float | None = None
        self._track: deque[tuple[float, float, float]] = deque(maxlen=32)
        """(t, Σ ΔX₁, Σ ΔX₂) [s, m]: the dead-reckoning walk (for the fix latency)."""
        self._walk = (0.0, 0.0)
        self.fix_quality = 0
        self.hdop = float("nan")
        self.rejected_fixes = 0
        self.accepted_fixes = 0
        self.gated_fixes = 0
        self.last_fix: GgaFix | None = None
        self.innovation = (float("nan"), float("nan"))
        self.innovation_cov = (float("nan"),) * 3
        self.refix_pending = False
        self.refixes = 0

    def _reject(self, reason: str) -> None:
        self.rejected_fixes += 1
        self.ekf.rejected[reason] = self.ekf.rejected.get(reason, 0) + 1

    def accept_refix(self) -> bool:
        """The operator accepts a re-fix: the next fix of a used quality re-initialises the
        position onto the DGPS (``LocalizationEKF.reset_position``) whatever dead reckoning
        says, and the integrity monitor starts afresh. Returns True (a re-fix is pending until
        that fix arrives; ``PoseEstimate.refix_pending``)."""
        self.refix_pending = True
        return True

    def _displacement_since(self, age: float, t: float) -> np.ndarray:
        """Dead-reckoning displacement (2,) [m] over the last ``age`` [s]: the walk, not the
        corrections (the sum of the predicted increments, interpolated in time)."""
        pts = self._track
        if age <= 0 or len(pts) < 2:
            return np.zeros(2)
        tq = t - age
        now = np.array(pts[-1][1:])
        for (ta, xa, ya), (tb, xb, yb) in zip(list(pts)[:-1], list(pts)[1:], strict=True):
            if ta <= tq <= tb:
                w = (tq - ta) / (tb - ta) if tb > ta else 1.0
                return now - np.array([xa + w * (xb - xa), ya + w * (yb - ya)])
        return now - np.array(pts[0][1:]) if tq < pts[0][0] else np.zeros(2)

    def update(self, frame: SensorFrame) -> PoseEstimate:
        """Predict with this frame's dead reckoning, then apply its compass and DGPS data."""
        cfg = self.config
        st = self.front.step(frame)
        body_cov = cfg.dead_reckoning.noise.body_covariance(st.dx_b, st.dy_b, st.dyaw_feet,
                                                            st.lifts, st.blind_s)
        dt = 0.0 if self._last_t is None else max(0.0, frame.t - self._last_t)
        self._last_t = frame.t
        th = float(self.ekf.x[2])
        self.ekf.predict_dr(st.dx_b, st.dy_b, st.dyaw_feet, body_cov, dt)
        c, s = math.cos(th), math.sin(th)
        self._walk = (self._walk[0] + c * st.dx_b - s * st.dy_b,
                      self._walk[1] + s * st.dx_b + c * st.dy_b)
        self._track.append((frame.t, *self._walk))
        if np.isfinite(st.compass_yaw) and frame.t - self._last_compass_t >= cfg.compass_period_s:
            self._last_compass_t = frame.t
            if not self.ekf.update_heading(st.compass_yaw, cfg.compass_var_rad2,
                                           self._compass_gate):
                self.ekf.rejected["compass gate"] = self.ekf.rejected.get("compass gate", 0) + 1
        roll, pitch = frame.inclinometer if frame.inclinometer is not None else (0.0, 0.0)
        lever_h = tilted_lever_arm(np.asarray(cfg.antenna_offset_b, float), roll, pitch)
        for sentence in frame.nmea:
            self._fix(sentence, frame.t, lever_h)
        return self._estimate(frame, st.feet)

    def _fix(self, sentence: str, t: float, lever_h: np.ndarray) -> None:
        cfg = self.config
        fix = parse_gga(sentence)
        if not isinstance(fix, GgaFix):
            self._reject(f"nmea: {fix.reason.split(' (')[0]}")
            return
        self.fix_quality, self.hdop, self.last_fix = fix.quality, fix.hdop, fix
        if fix.quality not in cfg.use_qualities:
            self._reject(f"quality {fix.quality} not used")
            return
        z = np.array(self.datum.latlon_to_local(fix.lat, fix.lon))
        R = dgps_covariance(fix.quality, fix.hdop, cfg.dgps_noise)
        if cfg.dgps_age_s > 0 or cfg.dgps_age_sigma_s > 0:
            # The fix is the antenna dgps_age_s ago: move it by the walk since then, and let
            # C_g grow along the motion by the uncertainty of that age.
            d = self._displacement_since(cfg.dgps_age_s, t)
            z = z + d
            v = self._displacement_since(0.5, t) / 0.5
            R = R + cfg.dgps_age_sigma_s**2 * np.outer(v, v)
        if self.refix_pending:
            self.ekf.reset_position(z, R, lever_h)
            self.integrity.reset()
            self.refix_pending = False
            self.refixes += 1
            self.accepted_fixes += 1
            self.innovation = (0.0, 0.0)
            return
        ok = self.ekf.update_position(z, R, cfg.gating, self._gate_d2, lever_h)
        S = self.ekf.S
        self.innovation = (float(self.ekf.y[0]), float(self.ekf.y[1]))
        self.innovation_cov = (float(S[0, 0]), float(S[0, 1]), float(S[1, 1]))
        self.integrity.fix(self.ekf.mahalanobis2, ok)
        if ok:
            self.accepted_fixes += 1
        else:
            self.gated_fixes += 1
            self._reject("mahalanobis gate")

    def _estimate(self, frame: SensorFrame, feet: int) -> PoseEstimate:
        cfg = self.config
        x = self.ekf.x
        P = self.ekf.P[:3, :3].copy()
        sxy = sigma_xy(P)
        mon = self.integrity
        pl = protection_level(P[:2, :2], cfg.integrity.integrity_risk, mon.inflation)
        alarm = mon.alarm
        al = cfg.integrity.alert_limit_m
        stop = cfg.budget_k_sigma * sxy > cfg.budget_limit_m or pl > al or alarm is not None
        return PoseEstimate(
            t=frame.t, x=float(x[0]), y=float(x[1]), yaw=float(x[2]), P=P,
            fix_quality=self.fix_quality, hdop=self.hdop, budget_exceeded=bool(stop),
            sigma_xy=sxy, innovation=self.innovation, mahalanobis2=self.ekf.mahalanobis2,
            rejected_fixes=self.rejected_fixes, support_feet=feet,
            protection_level_m=pl, alert_limit_m=al, integrity_alarm=alarm,
            innovation_cov=self.innovation_cov, gated_fixes=self.gated_fixes,
            consecutive_rejections=mon.consecutive_gated, accepted_fixes=self.accepted_fixes,
            nis_window=mon.window_nis, refix_pending=self.refix_pending, refixes=self.refixes,
        )
