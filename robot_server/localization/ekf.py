"""The localization EKF (thesis 6.2–6.3, with SPEC errata 1, 3, 5, 6, 7, 8 fixed).

State x = [x, y, θ] (local east/north [m], yaw [rad] CCW from east).

Prediction, every frame and every gait (erratum 8: walking, turning, spinning, standing):
  x⁻ = [x + ΔX₁, y + ΔX₂, θ + Δψ]                                   (eq. 6.2)
  with (ΔX₁, ΔX₂) = R(θ)·(Δx_b, Δy_b) the dead-reckoning increment (leg odometry, plus the dr2
  roll-method slide) in the previous body frame, Δψ the yaw increment of the support feet.
  F = ∂f/∂x = [[1, 0, −ΔX₂], [0, 1, ΔX₁], [0, 0, 1]]                 (eq. 6.6 with v·T → ΔX)
  Q = R Σ_b Rᵀ, Σ_b = diag(var_along, var_across, var_yaw) built in the body frame (erratum 3).

Heading model (erratum 5). The thesis set θ = the filtered compass (J₃₃ = λ), which ignores the
filter's memory, and never corrected θ from the DGPS. Here θ is integrated from the feet
(J₃₃ = 1) and corrected by two measurements:
  - the calibrated compass heading (eq. 6.18–6.19, *unfiltered*: the eq. 6.3 output is
    autocorrelated and would make the filter over-confident), every ``compass_period_s``,
    with variance ``compass_var_rad2`` and a χ²(1) gate against vibration spikes;
  - the DGPS positions themselves: while the robot moves, the F coupling makes θ observable
    from consecutive fixes, so RTK corrects the heading too.

Update from DGPS GGA (eq. 6.10–6.16): z = [E, N] − origin, H = [[1, 0, 0], [0, 1, 0]],
  y = z − Hx⁻                 (erratum 1: the thesis's eq. 6.15 has the sign reversed)
  S = H P⁻ Hᵀ + C_g,  d² = yᵀ S⁻¹ y, rejected if d² > χ²₂(1 − gate_alpha)   (erratum 6)
  K = P⁻ Hᵀ S⁻¹,  x = x⁻ + K y,  P = (I − KH) P⁻ (I − KH)ᵀ + K C_g Kᵀ (Joseph form of eq. 6.16)
C_g from the fix quality ρ and HDOP ζ (erratum 7, see ``dgps_covariance``). By default only
ρ = 4 (RTK fixed) updates, as in the thesis; ``use_qualities`` changes that.

Uncertainty budget: ``budget_exceeded`` when ``budget_k_sigma``·σ_xy > ``budget_limit_m``
(σ_xy = sqrt of the largest eigenvalue of the position covariance), so the robot can stop and
wait for the fix (thesis 6.4.1: dead reckoning holds ±0.02 m for about a minute).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from protocol.geo import Datum
from robot_server.localization.deadreckoning import DeadReckoningConfig, DeadReckoningFrontEnd
from robot_server.localization.heading import wrap_angle, wrap_scalar
from robot_server.localization.nmea import GgaFix, parse_gga
from robot_server.localization.odometry import PoseEstimate, sigma_xy, world_covariance
from robot_server.model import SILO6
from robot_server.port import SensorFrame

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

    sigma_table: dict[int, tuple[float, float]] = field(
        default_factory=lambda: dict(DGPS_SIGMA_TABLE_6_1)
    )
    hdop_ref: float = 1.0
    sigma_floor_m: float = 0.001
    scale: float = 1.0

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad parameter."""
        if not self.hdop_ref > 0:
            raise ValueError(f"dgps_noise.hdop_ref must be > 0, got {self.hdop_ref}")
        if not self.sigma_floor_m >= 0:
            raise ValueError(f"dgps_noise.sigma_floor_m must be >= 0, got {self.sigma_floor_m}")
        if not self.scale > 0:
            raise ValueError(f"dgps_noise.scale must be > 0, got {self.scale}")
        for q, (se, sn) in self.sigma_table.items():
            if not (se > 0 and sn > 0):
                raise ValueError(f"dgps_noise.sigma_table[{q}] must be positive, got {(se, sn)}")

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


@dataclass(frozen=True)
class EkfConfig:
    """EKF parameters (defaults, units, bounds).

    - ``dead_reckoning``: the prediction's front end (compass calibration, roll method with
      ``use_roll_method`` = dr2 increments, noise); its x0/y0/yaw0 are the initial state.
    - ``P0_diag`` (3,) [m², m², rad²] > 0: initial covariance.
    - ``compass_var_rad2`` [rad²] > 0: compass heading measurement variance (calibration
      residual + noise, ~1.5°); ``compass_period_s`` [s] ≥ 0 between compass updates
      (0 = every frame); ``compass_gate_alpha``: tail probability of its χ²(1) gate.
    - ``use_qualities``: fix qualities ρ that update (default {4}).
    - ``dgps_noise``: C_g model; ``gate_alpha`` in (0, 1): tail probability of the χ²(2) gate
      on the squared Mahalanobis distance (0.001 → d² > 13.8 rejected); ``gating`` False
      disables it (for comparison only).
    - ``budget_limit_m`` [m] > 0 (0.02, SPEC §1) and ``budget_k_sigma`` > 0: flag when
      k·σ_xy > limit (k = 3: the ±0.02 m requirement read as a 99 % bound, so the
      flag rises before the true error reaches the limit).
    - ``antenna_offset_b`` (2,) [m]: DGPS antenna position in the body frame.
    - ``reinit_after_rejections`` ≥ 1: that many *consecutive* gated-out ρ-accepted fixes mean
      the estimate, not the fixes, is wrong (a bad start, a long slip): the position is reset
      to the fix with P_xy = C_g (multipath outliers come alone or in short bursts).
    """

    dead_reckoning: DeadReckoningConfig = field(
        default_factory=lambda: DeadReckoningConfig(use_roll_method=True)
    )
    P0_diag: tuple[float, float, float] = (1e-4, 1e-4, float(np.radians(2.0) ** 2))
    compass_var_rad2: float = float(np.radians(1.5) ** 2)
    compass_period_s: float = 1.0
    compass_gate_alpha: float = 0.001
    use_qualities: frozenset[int] = frozenset({4})
    dgps_noise: DgpsNoiseModel = field(default_factory=DgpsNoiseModel)
    gate_alpha: float = 0.001
    gating: bool = True
    budget_limit_m: float = 0.02
    budget_k_sigma: float = 3.0
    antenna_offset_b: tuple[float, float] = (0.0, 0.0)
    reinit_after_rejections: int = 20

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad parameter."""
        self.dead_reckoning.validate()
        self.dgps_noise.validate()
        if len(self.P0_diag) != 3 or not all(v > 0 for v in self.P0_diag):
            raise ValueError(f"ekf.P0_diag must be 3 positive variances, got {self.P0_diag}")
        if not self.compass_var_rad2 > 0:
            raise ValueError(f"ekf.compass_var_rad2 must be > 0, got {self.compass_var_rad2}")
        if not self.compass_period_s >= 0:
            raise ValueError(f"ekf.compass_period_s must be >= 0, got {self.compass_period_s}")
        for name in ("gate_alpha", "compass_gate_alpha"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise ValueError(f"ekf.{name} must be in (0, 1), got {v}")
        bad = set(self.use_qualities) - set(self.dgps_noise.sigma_table)
        if bad:
            raise ValueError(f"ekf.use_qualities {sorted(bad)} have no sigma in dgps_noise")
        if not self.budget_limit_m > 0:
            raise ValueError(f"ekf.budget_limit_m must be > 0, got {self.budget_limit_m}")
        if self.reinit_after_rejections < 1:
            raise ValueError(
                f"ekf.reinit_after_rejections must be >= 1, got {self.reinit_after_rejections}"
            )
        if not self.budget_k_sigma > 0:
            raise ValueError(f"ekf.budget_k_sigma must be > 0, got {self.budget_k_sigma}")

    @property
    def gate_d2(self) -> float:
        """χ²₂ quantile: fixes with a squared Mahalanobis distance above it are rejected."""
        return float(chi2.ppf(1.0 - self.gate_alpha, 2))


def _H_position(x: np.ndarray) -> np.ndarray:
    return np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # eq. 6.11


def _H_heading(x: np.ndarray) -> np.ndarray:
    return np.array([[0.0, 0.0, 1.0]])


def _angle_residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return wrap_angle(np.asarray(a) - np.asarray(b))


class LocalizationEKF(ExtendedKalmanFilter):
    """filterpy EKF with the dead-reckoning prediction (eq. 6.2, 6.5–6.6) and DGPS/compass
    updates. Attributes as in filterpy: ``x`` (3,), ``P``, ``F``, ``Q``, ``R``, ``K``, ``y``,
    ``S``; plus ``mahalanobis2`` (last DGPS d²) and ``rejected`` counts by reason."""

    def __init__(self, config: EkfConfig) -> None:
        super().__init__(dim_x=3, dim_z=2)
        self.config = config
        dr = config.dead_reckoning
        self.x = np.array([dr.x0, dr.y0, dr.yaw0], float)
        self.P = np.diag(np.asarray(config.P0_diag, float))
        self.R = dgps_covariance(4, 1.0, config.dgps_noise)
        self.mahalanobis2 = float("nan")
        self.rejected: dict[str, int] = {}

    def predict_dr(self, dx_b: float, dy_b: float, dyaw: float, body_cov: np.ndarray) -> None:
        """Prediction from one dead-reckoning increment (body frame) and its (3, 3) body-frame
        covariance."""
        th = self.x[2]
        # The support-feet fit gives the rigid step in the *previous* body frame: rotate by θ.
        c, s = np.cos(th), np.sin(th)
        dX1, dX2 = c * dx_b - s * dy_b, s * dx_b + c * dy_b  # eq. 6.2 increments
        self.F = np.array([[1.0, 0.0, -dX2], [0.0, 1.0, dX1], [0.0, 0.0, 1.0]])  # eq. 6.6
        self.Q = world_covariance(body_cov, th)  # Q = R Σ_b Rᵀ (erratum 3)
        # x⁻ = [x + ΔX₁, y + ΔX₂, θ + Δψ] (eq. 6.2)
        self.x = np.array([self.x[0] + dX1, self.x[1] + dX2, wrap_scalar(float(th + dyaw))])
        self.P = self.F @ self.P @ self.F.T + self.Q  # P⁻ = F P Fᵀ + Q (eq. 6.5)
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()

    def update_position(self, z: np.ndarray, R: np.ndarray, gating: bool, gate_d2: float) -> bool:
        """DGPS update with z (2,) [m] and C_g R (2, 2); False when gated out."""
        H = _H_position(self.x)
        y = z - H @ self.x  # y = z − Hx⁻ (erratum 1)
        S = H @ self.P @ H.T + R  # S = HP⁻Hᵀ + C_g
        d2 = float(y @ np.linalg.solve(S, y))  # d² = yᵀS⁻¹y (erratum 6)
        self.mahalanobis2 = d2
        self.y, self.S = y, S
        if gating and d2 > gate_d2:
            return False
        self.update(z, _H_position, lambda x: x[:2], R=R)  # K = P⁻HᵀS⁻¹; x = x⁻ + Ky; Joseph P
        return True

    def reset_position(self, z: np.ndarray, R: np.ndarray) -> None:
        """Re-initialise the position at z (2,) [m] with covariance R; heading kept, its
        correlations with the position dropped."""
        self.x[:2] = z
        P = self.P.copy()
        P[:2, :] = 0.0
        P[:, :2] = 0.0
        P[:2, :2] = R
        self.P = P

    def update_heading(self, yaw_meas: float, var: float, gate_d2: float) -> bool:
        """Compass heading update z = θ (wrapped residual); False when gated out."""
        y = wrap_scalar(float(yaw_meas - self.x[2]))  # y = z − θ⁻
        S = self.P[2, 2] + var  # S = HP⁻Hᵀ + R
        if y * y / S > gate_d2:
            return False
        self.update(
            np.array([yaw_meas]), _H_heading, lambda x: x[2:3], R=np.array([[var]]),
            residual=_angle_residual,
        )
        self.x[2] = wrap_scalar(float(self.x[2]))
        return True


class EkfLocalizer:
    """Dead reckoning (dr2 by default, dr1 with ``use_roll_method=False``) fused with DGPS."""

    kind = "ekf"

    def __init__(self, robot: SILO6, config: EkfConfig | None, datum: Datum) -> None:
        self.config = config or EkfConfig()
        self.config.validate()
        self.datum = datum
        self.front = DeadReckoningFrontEnd(robot, self.config.dead_reckoning)
        self.ekf = LocalizationEKF(self.config)
        self._gate_d2 = self.config.gate_d2
        self._compass_gate = float(chi2.ppf(1.0 - self.config.compass_gate_alpha, 1))
        self._last_compass_t = -np.inf
        self.fix_quality = 0
        self.hdop = float("nan")
        self.rejected_fixes = 0
        self.accepted_fixes = 0
        self.last_fix: GgaFix | None = None
        self.innovation = (float("nan"), float("nan"))
        self.consecutive_gated = 0
        self.reinitialisations = 0

    def _reject(self, reason: str) -> None:
        self.rejected_fixes += 1
        self.ekf.rejected[reason] = self.ekf.rejected.get(reason, 0) + 1

    def update(self, frame: SensorFrame) -> PoseEstimate:
        """Predict with this frame's dead reckoning, then apply its compass and DGPS data."""
        cfg = self.config
        st = self.front.step(frame)
        body_cov = cfg.dead_reckoning.noise.body_covariance(st.dx_b, st.dy_b, st.dyaw_feet,
                                                            st.lifts)
        self.ekf.predict_dr(st.dx_b, st.dy_b, st.dyaw_feet, body_cov)
        if np.isfinite(st.compass_yaw) and frame.t - self._last_compass_t >= cfg.compass_period_s:
            self._last_compass_t = frame.t
            if not self.ekf.update_heading(st.compass_yaw, cfg.compass_var_rad2,
                                           self._compass_gate):
                self.ekf.rejected["compass gate"] = self.ekf.rejected.get("compass gate", 0) + 1
        for sentence in frame.nmea:
            fix = parse_gga(sentence)
            if not isinstance(fix, GgaFix):
                self._reject(f"nmea: {fix.reason.split(' (')[0]}")
                continue
            self.fix_quality, self.hdop, self.last_fix = fix.quality, fix.hdop, fix
            if fix.quality not in cfg.use_qualities:
                self._reject(f"quality {fix.quality} not used")
                continue
            zx, zy = self.datum.latlon_to_local(fix.lat, fix.lon)
            ox, oy = cfg.antenna_offset_b
            if ox or oy:
                c, s = np.cos(self.ekf.x[2]), np.sin(self.ekf.x[2])
                zx, zy = zx - (c * ox - s * oy), zy - (s * ox + c * oy)
            R = dgps_covariance(fix.quality, fix.hdop, cfg.dgps_noise)
            ok = self.ekf.update_position(np.array([zx, zy]), R, cfg.gating, self._gate_d2)
            self.innovation = (float(self.ekf.y[0]), float(self.ekf.y[1]))
            if ok:
                self.accepted_fixes += 1
                self.consecutive_gated = 0
            else:
                self._reject("mahalanobis gate")
                self.consecutive_gated += 1
                if self.consecutive_gated >= cfg.reinit_after_rejections:
                    self.ekf.reset_position(np.array([zx, zy]), R)
                    self.consecutive_gated = 0
                    self.reinitialisations += 1
        x = self.ekf.x
        P = self.ekf.P.copy()
        sxy = sigma_xy(P)
        return PoseEstimate(
            t=frame.t, x=float(x[0]), y=float(x[1]), yaw=float(x[2]), P=P,
            fix_quality=self.fix_quality, hdop=self.hdop,
            budget_exceeded=bool(cfg.budget_k_sigma * sxy > cfg.budget_limit_m),
            sigma_xy=sxy, innovation=self.innovation, mahalanobis2=self.ekf.mahalanobis2,
            rejected_fixes=self.rejected_fixes, support_feet=st.feet,
        )
