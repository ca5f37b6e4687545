"""From detector samples to alarms: merging repeated detections and the forbidden zones.

Each detector sample is (time, estimated head position in the world, signal). Samples at or
above the alarm threshold τ open or join a *cluster* (single linkage within
``link_radius_m`` over samples ≥ the low threshold, so one object seen on several passes is
one cluster). A cluster *closes* when no sample of it has come for ``close_after_s`` (longer
than the time between two passes over the same spot, 2 × pass time for the raster in
``robot_server.scanning``). On closing, its objects are found by a joint fit of the
detector's response law to all its samples and the quiet ones around them
(``resolve_objects``: candidates from peeling the peaks, ``peel_peaks``; ``joint_fit`` of all
of them at once with the measured head heights; a χ² test drops the candidates the others
explain): one alarm per object. An object the fit still locates poorly waits for the next
passes (pinpointing) before it becomes an alarm.

Alarm uncertainty (SPEC §1: ±0.02 m required): the head position covariance at the peak
sample (EKF pose covariance through the arm kinematics, ``scanning.head_world_covariance``)
plus the pinpointing spread σ_pin² I; ``sigma_m`` = √λ_max of that 2 × 2 covariance, the
1-σ radius of the circle that contains the ellipse.

Closing the loop (SPEC §5): the moment a cluster is confirmed (``min_hits`` samples ≥ τ) the
merger issues a *provisional* forbidden zone at every local signal maximum of the cluster,
and at each new one, with radius object radius + ``provisional_margin_m`` + k σ (the object
lies within about half a pass spacing of its maximum once a pass has crossed it, and no foot
reaches ground the current pass has not crossed). The final alarm adds a zone of
radius object radius + k σ at the estimated position.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Annotated

import numpy as np
from msgspec import Meta

from protocol.messages import ForbiddenZone
from robot_server import config


@dataclass(frozen=True)
class AlarmParams:
    """Alarm extraction parameters. Signals in detector units (τ = 1), lengths [m], times [s].

    - ``threshold`` τ > 0: a sample at or above it is a hit; ``low_threshold`` in (0, τ]:
      samples above it still join an open cluster (hysteresis) and refine its position.
    - ``link_radius_m``: a sample within this of a cluster sample joins it.
    - ``close_after_s``: a cluster with no new sample for this long closes.
    - ``max_open_s``: a cluster open this long closes even while samples keep coming (a robot
      held beside an object keeps sweeping it: the cluster and its provisional zones would
      stay forever).
    - ``min_hits`` >= 1 hits to confirm a cluster (a single noise spike is dropped).
    - ``peak_radius_m`` local-maximum radius; ``separation_m`` two peaks closer than this
      are one object; ``duplicate_radius_m`` a new alarm this close to an earlier alarm of
      this merger is a repeat detection (next lane) and is dropped.
    - ``object_radius_m`` assumed object radius for forbidden zones (largest common AP mine
      ≈ 0.056 m); ``k_sigma`` multiple of σ added; ``safety_margin_m`` added to a zone's
      radius to make the safety disc foot centres stay out of (foot radius 0.025 m plus
      foot placement error, thesis 3.11); ``provisional_margin_m`` the
      provisional zone's extra radius (≥ the pass spacing).
    - ``pinpoint_sigma_m`` σ of the centroid around the object [m]; ``arm_sigma_m`` σ of the
      arm forward kinematics per axis [m].
    - ``fit_support`` in (0, 1): samples above this fraction of a peak's value enter its
      dipole fit (lower: more samples, more contamination by neighbours);
      ``residual_fraction`` >= 0: a further peak must exceed this fraction of the signal the
      objects already found explain at that sample (``peel_peaks``; the joint fit takes
      every residual maximum as a candidate and tests it instead).
    - Joint fit (``resolve_objects``): ``coil_radius_m`` R_c [m] > 0, the response shape of
      eq. D-1 (a detector calibration, not a property of the objects);
      ``nominal_head_height_m`` [m] > 0 the head height assumed when the IR reading is not
      given, and the height at which an object's peak must reach τ; ``noise_sigma`` > 0 the
      signal noise σ_n [detector units]; ``height_sigma_m`` >= 0 the IR height sensor's
      error [m]; ``max_depth_m`` > 0 the deepest object fitted [m]; ``max_objects`` >= 1
      candidates per cluster; ``min_delta_chi2`` > 0 the rise of χ² (in units of the reduced
      χ²) without an object below which its neighbours explain its samples;
      ``max_fit_sigma_m`` > 0 [m]: an object the fit locates worse than this waits for the
      coming passes (pinpointing) before it becomes an alarm; ``candidate_separation_m`` > 0
      [m] the closest two candidate objects may lie (the model test, not this distance,
      decides whether both are real).
    """

    threshold: Annotated[float, Meta(gt=0.0, description=
                         "τ: a sample at or above it is a hit [detector units]")] = 1.0
    low_threshold: Annotated[float, Meta(gt=0.0, description=
                             "hysteresis: samples above it join an open cluster, <= τ")] = 0.6
    link_radius_m: Annotated[float, Meta(gt=0.0, description=
                             "a sample this close to a cluster sample joins it [m]")] = 0.15
    close_after_s: Annotated[float, Meta(gt=0.0, description=
                             "a cluster with no new sample this long closes [s]")] = 5.5
    max_open_s: Annotated[float, Meta(gt=0.0, description=
                          "a cluster open this long closes even while samples keep coming "
                          "[s]")] = 30.0
    min_hits: Annotated[int, Meta(ge=1, description="hits that confirm a cluster")] = 2
    peak_radius_m: Annotated[float, Meta(gt=0.0, description="local-maximum radius [m]")] = \
        0.15
    separation_m: Annotated[float, Meta(gt=0.0, description=
                            "two peaks closer than this are one object [m]")] = 0.15
    duplicate_radius_m: Annotated[float, Meta(ge=0.0, description=
                                  "a new alarm this close to an earlier one is a repeat "
                                  "[m]")] = 0.10
    object_radius_m: Annotated[float, Meta(gt=0.0, description=
                               "assumed object radius of a forbidden zone [m]")] = 0.06
    k_sigma: Annotated[float, Meta(ge=0.0, description=
                       "multiple of σ added to a zone's radius")] = 3.0
    safety_margin_m: Annotated[float, Meta(ge=0.0, description=
                               "added to a zone's radius for its safety disc [m]")] = 0.035
    provisional_margin_m: Annotated[float, Meta(ge=0.0, description=
                                    "the provisional zone's extra radius [m]")] = 0.10
    pinpoint_sigma_m: Annotated[float, Meta(ge=0.0, description=
                                "σ of the centroid around the object [m]")] = 0.008
    arm_sigma_m: Annotated[float, Meta(ge=0.0, description=
                           "σ of the arm forward kinematics per axis [m]")] = 0.002
    fit_support: Annotated[float, Meta(gt=0.0, lt=1.0, description=
                           "samples above this fraction of a peak enter its fit")] = 0.2
    residual_fraction: Annotated[float, Meta(description=
                                 "a further peak must exceed this fraction of the explained "
                                 "signal")] = 0.3
    coil_radius_m: Annotated[float, Meta(gt=0.0, description=
                             "R_c, response shape of eq. D-1 [m]")] = 0.08
    nominal_head_height_m: Annotated[float, Meta(gt=0.0, description=
                                     "head height assumed without the IR reading [m]")] = 0.05
    noise_sigma: Annotated[float, Meta(gt=0.0, description=
                           "σ_n, signal noise [detector units]")] = 0.15
    height_sigma_m: Annotated[float, Meta(ge=0.0, description=
                              "IR height sensor error [m]")] = 0.002
    max_depth_m: Annotated[float, Meta(gt=0.0, description="deepest object fitted [m]")] = 0.3
    max_objects: Annotated[int, Meta(ge=1, description="candidates per cluster")] = 8
    min_delta_chi2: Annotated[float, Meta(gt=0.0, description=
                              "χ² rise without an object below which it is dropped")] = 50.0
    max_fit_sigma_m: Annotated[float, Meta(gt=0.0, description=
                               "objects located worse wait for more passes [m]")] = 0.012
    candidate_separation_m: Annotated[float, Meta(gt=0.0, description=
                                      "closest two candidate objects may lie [m]")] = 0.06

    def validate(self) -> None:
        """Raise ValueError naming the first parameter out of bounds."""
        config.check(self)
        if not self.low_threshold <= self.threshold:
            raise ValueError(f"AlarmParams.low_threshold must be in (0, threshold], got "
                             f"{self.low_threshold}")


@dataclass(frozen=True)
class AlarmRecord:
    """One located object as the detection reports it, before it is an alarm: the robot's
    outbox gives it its identity (``protocol.messages.Alarm.id``, the only alarm id of the
    system) when it records it.

    ``t`` [s] time of the strongest sample; ``x``, ``y`` [m] local frame; ``cov`` (xx, xy, yy)
    [m²]; ``sigma_m`` √λ_max [m]; ``signal`` peak signal; ``fix_quality`` NMEA GGA quality
    (4 = RTK fixed) and ``hdop`` at the peak sample; ``radius_m`` forbidden radius (object +
    k σ); ``safety_radius_m`` the safety disc around it; ``hits`` samples ≥ τ in the cluster.
    """

    t: float
    x: float
    y: float
    sigma_m: float
    cov: tuple[float, float, float]
    signal: float
    fix_quality: int
    hdop: float | None
    radius_m: float
    hits: int
    safety_radius_m: float = 0.0

    def zone(self, alarm_id: str | None) -> ForbiddenZone:
        """The final forbidden zone of this object once recorded as alarm ``alarm_id``."""
        return ForbiddenZone(x=self.x, y=self.y, radius=self.radius_m,
                             safety_radius=max(self.safety_radius_m, self.radius_m),
                             source="alarm", alarm_id=alarm_id)


@dataclass
class _Cluster:
    t: list[float] = field(default_factory=list)
    xy: list[tuple[float, float]] = field(default_factory=list)
    s: list[float] = field(default_factory=list)
    h: list[float] = field(default_factory=list)
    cov: list[np.ndarray] = field(default_factory=list)
    fix: list[tuple[int, float | None]] = field(default_factory=list)
    hits: int = 0
    t_last: float = 0.0
    edge: list[bool] = field(default_factory=list)
    zones_at: list[tuple[float, float]] = field(default_factory=list)
    zones: list[ForbiddenZone] = field(default_factory=list)
    withdrawn: list[ForbiddenZone] = field(default_factory=list)
    fresh: bool = False

    def absorb(self, other: _Cluster) -> None:
        for name in ("t", "xy", "s", "h", "cov", "fix", "edge", "zones_at", "zones"):
            getattr(self, name).extend(getattr(other, name))
        self.hits += other.hits
        self.t_last = max(self.t_last, other.t_last)
        self.fresh = self.fresh or other.fresh


@dataclass(frozen=True)
class MergeResult:
    """What one ``AlarmMerger.feed`` produced: new ``alarms`` (closed clusters: record each,
    then add its final zone ``AlarmRecord.zone``), new provisional ``zones`` (source
    ``alarm``, no alarm id) to add to the terrain map at once; ``withdrawn`` provisional zones
    the final zones replace (remove them after adding the final zones)."""

    alarms: tuple[AlarmRecord, ...] = ()
    zones: tuple[ForbiddenZone, ...] = ()
    withdrawn: tuple[ForbiddenZone, ...] = ()


def sigma_radius(cov_xy: np.ndarray) -> float:
    """√λ_max [m] of a (2, 2) covariance [m²]: the 1-σ radius that encloses the ellipse."""
    a, b, d = float(cov_xy[0, 0]), float(cov_xy[0, 1]), float(cov_xy[1, 1])
    lam = 0.5 * (a + d) + np.sqrt(0.25 * (a - d) ** 2 + b * b)
    return float(np.sqrt(max(lam, 0.0)))


def pinpoint_covariance(fit_cov: np.ndarray, floor_m: float) -> np.ndarray:
    """(2, 2) [m²] uncertainty of an object's position relative to the head track: the joint
    fit's covariance with its eigenvalues floored at ``floor_m``² (the response law is a
    model: below that its statistical precision would overstate the accuracy)."""
    lam, vec = np.linalg.eigh(0.5 * (fit_cov + fit_cov.T))
    lam = np.maximum(lam, floor_m**2)
    return (vec * lam) @ vec.T


@dataclass(frozen=True)
class DipoleFit:
    """A point target fitted to detector samples: position ``p0`` (2,) [m] and the model
    s(p) = 1 / (b |p − p₀|² + a)³ (eq. D-1 rewritten; b > 0)."""

    p0: np.ndarray
    b: float
    a: float

    def signal(self, xy: np.ndarray) -> np.ndarray:
        """Predicted signal at head positions ``xy`` (n, 2) [m]."""
        d2 = np.sum((np.asarray(xy) - self.p0) ** 2, axis=1)
        q = np.maximum(self.b * d2 + self.a, 1e-12)
        return 1.0 / (q * q * q)


def dipole_fit(xy: np.ndarray, s: np.ndarray, noise: float = 0.15,
               relative_floor: float = 0.05) -> DipoleFit | None:
    """Point target from samples ``xy`` (n, 2) [m] with signals ``s`` (n,).

    The detector response s = A / (1 + (d_z² + ρ²)/R_c²)³ (docs/alarms.md, eq. D-1) makes
    s^(−1/3) = b |p − p₀|² + a exactly quadratic in the head position p, i.e. linear in
    (|p|², x, y, 1): s^(−1/3) = c₁|p|² + c₂x + c₃y + c₄ with p₀ = −(c₂, c₃) / (2 c₁),
    b = c₁, a = c₄ − b |p₀|². Solved by weighted least squares, rows weighted by s^(4/3)
    (the noise of s^(−1/3) for a constant noise on s), then refitted with a floor for the
    head-height error (``relative_floor`` of the minimum, ``noise`` the signal noise σ in
    detector units). None when degenerate (b ≤ 0, a ≤ 0 or
    fewer than 4 positive samples)."""
    ok = s > 0
    xy, s = xy[ok], s[ok]
    if len(s) < 4:
        return None
    c = xy.mean(axis=0)  # centred for conditioning
    p = xy - c
    # Samples on one line (a single pass) leave the position across it undetermined.
    if np.linalg.eigvalsh(p.T @ p / len(p))[0] < 0.02**2:
        return None
    A = np.column_stack([np.einsum("ni,ni->n", p, p), p[:, 0], p[:, 1], np.ones(len(p))])
    y = s ** (-1.0 / 3.0)
    w = s ** (4.0 / 3.0)
    coef, *_ = np.linalg.lstsq(A * w[:, None], y * w, rcond=None)
    if coef[0] > 1e-9:
        # Second pass: the head-height servo error adds a noise on s^(−1/3) proportional to
        # its minimum a (d_z² varies), a floor under the signal-noise term
        # (σ_s/3) s^(−4/3): weights 1/√(term² + (relative_floor · a)²), σ_s in units of τ.
        a0 = max(float(coef[3] - (coef[1] ** 2 + coef[2] ** 2) / (4 * coef[0])), 1e-9)
        sd = np.hypot(noise / 3.0 * s ** (-4.0 / 3.0), relative_floor * a0)
        w = 1.0 / sd
        coef, *_ = np.linalg.lstsq(A * w[:, None], y * w, rcond=None)
    b = float(coef[0])
    if not b > 1e-9:
        return None
    p0c = -coef[1:3] / (2.0 * b)
    a = float(coef[3] - b * (p0c @ p0c))
    if not a > 0:
        return None
    return DipoleFit(c + p0c, b, a)


def locate_peaks(
    xy: np.ndarray, s: np.ndarray, params: AlarmParams
) -> list[tuple[int, np.ndarray, bool]]:
    """Objects in a closed cluster (``peel_peaks`` without the residual)."""
    return peel_peaks(xy, s, params)[0]


def unexplained(s: np.ndarray, resid: np.ndarray, params: AlarmParams) -> np.ndarray:
    """(n,) bool: samples whose residual (after ``peel_peaks``) could still be an object of
    its own: ≥ τ and ≥ ``residual_fraction`` × the signal the located objects explain."""
    return (resid >= params.threshold) & (resid >= params.residual_fraction * (s - resid))


def peel_peaks(
    xy: np.ndarray, s: np.ndarray, params: AlarmParams
) -> tuple[list[tuple[int, np.ndarray, bool]], np.ndarray]:
    """Objects in a closed cluster and the residual signal (n,) they leave. Objects:
    (index of the peak sample, estimated position (2,), whether the dipole fit located it),
    strongest first.

    Signals of neighbouring objects add, so objects are taken out one at a time (as CLEAN
    does in radio astronomy): the strongest local maximum ≥ τ of the residual signal is
    fitted (``dipole_fit`` over the samples within ``peak_radius_m`` of it with residual ≥
    ``fit_support`` × its value, or a quarter of that when those lie on one pass), its
    predicted signal is subtracted from every sample, and the next
    maximum is sought. Each object is then refitted once with all the others subtracted.
    A peak within ``separation_m`` of an accepted object is not a new object. When a fit is
    degenerate or lands farther than ``peak_radius_m`` from its peak sample, the half-maximum
    centroid is used and the object's samples are removed from the residual instead."""
    d = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)
    near = d <= params.peak_radius_m
    support = params.fit_support
    resid = s.astype(float).copy()
    objs: list[tuple[int, np.ndarray, DipoleFit | None, np.ndarray]] = []

    def fit_at(i: int, r: np.ndarray) -> tuple[np.ndarray, DipoleFit | None, np.ndarray]:
        # A support on a single pass line is degenerate: widen it once to reach the next.
        for frac in (support, support / 4):
            sel = near[i] & (r >= frac * r[i])
            f = dipole_fit(xy[sel], r[sel])
            if f is not None and np.hypot(*(f.p0 - xy[i])) <= params.peak_radius_m:
                return f.p0, f, sel
        half = 0.5 * r[i]
        sel = near[i] & (r >= half)
        w = r[sel] - half
        pos = (w[:, None] * xy[sel]).sum(axis=0) / w.sum() if w.sum() > 0 else xy[i].copy()
        return pos, None, near[i]

    for _ in range(len(s)):
        stronger = near & (resid[None, :] > resid[:, None])
        # A new object must stand out of what was already explained: residuals of a strong
        # object's imperfect fit (height servo noise) are a fraction of its signal there.
        cand = unexplained(s, resid, params) & ~np.any(stronger, axis=1)
        for _, pos, _, _ in objs:
            cand &= np.hypot(xy[:, 0] - pos[0], xy[:, 1] - pos[1]) >= params.separation_m
        if not np.any(cand):
            break
        i = int(np.flatnonzero(cand)[np.argmax(resid[cand])])
        pos, f, sel = fit_at(i, resid)
        if f is not None:
            resid = resid - f.signal(xy)
        else:
            resid = np.where(sel, 0.0, resid)
        objs.append((i, pos, f, sel))
    if len(objs) > 1:
        refined = []
        for k, (i, pos, f, sel) in enumerate(objs):
            others = sum((g.signal(xy) for j, (_, _, g, _) in enumerate(objs)
                          if j != k and g is not None), np.zeros(len(s)))
            r = s - others
            if r[i] >= params.threshold:
                pos, f, sel = fit_at(i, r)
            refined.append((i, pos, f, sel))
        objs = refined
        resid = s.astype(float).copy()
        for _, _, f, sel in objs:
            resid = resid - f.signal(xy) if f is not None else np.where(sel, 0.0, resid)
    return [(i, pos, f is not None) for i, pos, f, _ in objs], resid


@dataclass(frozen=True)
class ObjectFit:
    """Point targets fitted jointly to a cluster's samples (eq. D-1 with unknown metal and
    depth, ``joint_fit``): ``pos`` (K, 2) [m], ``amp`` (K,) the signal a head at the object's
    depth-free centre would read (k_s · m), ``depth`` (K,) [m] below the ground, ``cov``
    (K, 2, 2) [m²] position covariance of the fit, ``chi2`` weighted residual sum and ``dof``
    its degrees of freedom; ``model`` (n,) the fitted signal at the samples."""

    pos: np.ndarray
    amp: np.ndarray
    depth: np.ndarray
    cov: np.ndarray
    chi2: float
    dof: int
    model: np.ndarray

    def object_signal(self, k: int, xy: np.ndarray, h: np.ndarray,
                      coil_radius_m: float) -> np.ndarray:
        """Signal (n,) object ``k`` alone gives at heads ``xy`` (n, 2) [m], height ``h``
        (n,) [m]."""
        return _response(xy, h, self.pos[k:k + 1], self.amp[k:k + 1],
                         self.depth[k:k + 1], coil_radius_m)[0]


def _response(xy: np.ndarray, h: np.ndarray, pos: np.ndarray, amp: np.ndarray,
              depth: np.ndarray, rc: float) -> np.ndarray:
    """(K, n) signals of K point targets at n heads: A / (1 + ((h + d)² + ρ²)/R_c²)³."""
    dz = h[None, :] + depth[:, None]
    rho2 = np.sum((xy[None, :, :] - pos[:, None, :]) ** 2, axis=-1)
    q = 1.0 + (dz * dz + rho2) / rc**2
    return amp[:, None] / (q * q * q)


def sample_sigma(xy: np.ndarray, h: np.ndarray, model_pos: np.ndarray, amp: np.ndarray,
                 depth: np.ndarray, pos_sigma: np.ndarray, params: AlarmParams
                 ) -> np.ndarray:
    """(n,) standard deviation of each sample about the model: the signal noise σ_n and the
    model's slope times the head position error (EKF + arm, ``pos_sigma`` (n,) [m] per axis)
    and the IR height error: σ² = σ_n² + σ_p² |∇_p s|² + σ_h² (∂s/∂h)²."""
    rc = params.coil_radius_m
    dz = h[None, :] + depth[:, None]
    d = xy[None, :, :] - model_pos[:, None, :]
    q = 1.0 + (dz * dz + np.sum(d * d, axis=-1)) / rc**2
    s = amp[:, None] / (q * q * q)
    g = -6.0 * s / (rc**2 * q)                    # ∂s/∂(ρ²)·2 / 2 per unit offset
    grad = np.sum(g[:, :, None] * d, axis=0)      # (n, 2)
    dh = np.sum(g * dz, axis=0)
    return np.sqrt(params.noise_sigma**2 + pos_sigma**2 * np.sum(grad * grad, axis=1)
                   + (params.height_sigma_m * dh) ** 2)


def joint_fit(xy: np.ndarray, h: np.ndarray, s: np.ndarray, sd: np.ndarray,
              pos0: np.ndarray, amp0: np.ndarray, depth0: np.ndarray,
              params: AlarmParams) -> ObjectFit | None:
    """Least-squares fit of K point targets at once to samples ``xy`` (n, 2) [m], measured
    head heights ``h`` (n,) [m], signals ``s`` (n,) with standard deviations ``sd`` (n,):

        s_i = Σ_k A_k / (1 + ((h_i + d_k)² + |p_i − c_k|²)/R_c²)³          (eq. D-1)

    with unknown centres c_k (within ``peak_radius_m`` of ``pos0``), amplitudes A_k (the
    metal mass times the detector gain) and depths d_k ∈ [0, ``max_depth_m``]; only the
    response *shape* (the coil radius R_c) is known to the robot. Signals add, so a weak
    object next to a strong one is located with the strong one's tail modelled, not
    subtracted after a separate fit. Position covariance from the Gauss-Newton normal matrix,
    scaled by the reduced χ² when above 1. None when the solver fails."""
    rc = params.coil_radius_m
    k = len(pos0)
    if k == 0 or len(s) < 4 * k + 1:
        return None
    w = 1.0 / sd
    x0 = np.column_stack([pos0, np.log(np.maximum(amp0, 1e-3)),
                          np.clip(depth0, 0.0, params.max_depth_m)]).reshape(-1)
    r = params.peak_radius_m
    lo = np.column_stack([pos0 - r, np.full(k, -7.0), np.zeros(k)]).reshape(-1)
    hi = np.column_stack([pos0 + r, np.full(k, 14.0), np.full(k, params.max_depth_m)]
                         ).reshape(-1)
    x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)

    def unpack(v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        v = v.reshape(k, 4)
        return v[:, :2], np.exp(v[:, 2]), v[:, 3]

    def resid(v: np.ndarray) -> np.ndarray:
        pos, amp, dep = unpack(v)
        return (_response(xy, h, pos, amp, dep, rc).sum(axis=0) - s) * w

    def jac(v: np.ndarray) -> np.ndarray:
        pos, amp, dep = unpack(v)
        dz = h[None, :] + dep[:, None]
        d = xy[None, :, :] - pos[:, None, :]
        q = 1.0 + (dz * dz + np.sum(d * d, axis=-1)) / rc**2
        sk = amp[:, None] / (q * q * q)
        g = 6.0 * sk / (rc**2 * q)
        J = np.empty((len(s), k, 4))
        J[:, :, 0] = (g * d[:, :, 0]).T
        J[:, :, 1] = (g * d[:, :, 1]).T
        J[:, :, 2] = sk.T
        J[:, :, 3] = (-g * dz).T
        return J.reshape(len(s), 4 * k) * w[:, None]

    v, J, chi2 = _levenberg_marquardt(resid, jac, x0, lo, hi)
    pos, amp, dep = unpack(v)
    dof = max(len(s) - 4 * k, 1)
    try:
        cov = np.linalg.pinv(J.T @ J) * max(1.0, chi2 / dof)
    except np.linalg.LinAlgError:
        return None
    cxy = np.stack([cov[4 * j:4 * j + 2, 4 * j:4 * j + 2] for j in range(k)])
    model = _response(xy, h, pos, amp, dep, rc).sum(axis=0)
    return ObjectFit(pos, amp, dep, cxy, chi2, dof, model)


def _levenberg_marquardt(resid, jac, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                         max_iter: int = 30) -> tuple[np.ndarray, np.ndarray, float]:
    """Box-bounded Levenberg-Marquardt (steps clipped into [lo, hi]) for a few dozen
    parameters: (solution, Jacobian there, χ²). Hand-written because the small problems at
    every cluster closing are dominated by a general solver's per-iteration overhead."""
    v = x0.copy()
    r = resid(v)
    chi2 = float(r @ r)
    lam = 1e-3
    J = jac(v)
    for _ in range(max_iter):
        A = J.T @ J
        g = J.T @ r
        d = np.maximum(np.diag(A), 1e-12)
        improved = False
        while lam < 1e8:
            try:
                step = np.linalg.solve(A + lam * np.diag(d), -g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            vn = np.clip(v + step, lo, hi)
            rn = resid(vn)
            cn = float(rn @ rn)
            if cn < chi2:
                improved = True
                done = chi2 - cn < 1e-7 * chi2 + 1e-12
                v, r, chi2 = vn, rn, cn
                lam = max(lam / 3.0, 1e-9)
                break
            lam *= 4.0
        J = jac(v)
        if not improved or done:
            break
    return v, J, chi2


def _initial_objects(xy: np.ndarray, h: np.ndarray, s: np.ndarray, params: AlarmParams
                     ) -> tuple[list[int], np.ndarray, np.ndarray, np.ndarray]:
    """Candidate objects for ``joint_fit`` from ``peel_peaks`` (every residual maximum ≥ τ,
    even those a neighbour could explain: the model test decides): peak sample indices,
    positions (K, 2), amplitudes and depths (from the linearised fit where it converged)."""
    cand = replace(params, residual_fraction=0.0,
                   separation_m=min(params.separation_m, params.candidate_separation_m))
    peaks, _ = peel_peaks(xy, s, cand)
    rc = params.coil_radius_m
    h0 = float(np.median(h))
    idx, pos, amp, dep = [], [], [], []
    for i, p, _ in peaks[:params.max_objects]:
        idx.append(i)
        pos.append(p)
        # A point target 0.02 m deep (typical) reading s[i] at the peak sample.
        d = 0.02
        rho2 = float(np.sum((xy[i] - p) ** 2))
        q = 1.0 + ((h0 + d) ** 2 + rho2) / rc**2
        amp.append(max(float(s[i]), params.threshold) * q**3)
        dep.append(d)
    return idx, np.asarray(pos).reshape(-1, 2), np.asarray(amp), np.asarray(dep)


def resolve_objects(xy: np.ndarray, h: np.ndarray, s: np.ndarray, pos_sigma: np.ndarray,
                    params: AlarmParams, primary: int | None = None
                    ) -> tuple[list[tuple[int, np.ndarray, np.ndarray]], np.ndarray]:
    """Objects of a closed cluster by a joint multi-object fit with a model-based test.

    Candidates come from ``peel_peaks``; all are fitted together (``joint_fit``) with each
    sample weighted by its modelled spread (``sample_sigma``: signal noise plus the slope of
    the response times the head position error). Then, weakest first, an object is dropped
    when the fit without it is not significantly worse — its χ² rise, in units of the full
    fit's reduced χ², below ``min_delta_chi2`` — i.e. when the residual of its neighbours
    explains its samples; and an object whose own peak (head at the nominal height straight
    above it) is below τ is no alarm. Returns (peak sample index, position (2,), fit
    covariance (2, 2) [m²]) per object, strongest first, and the residual signal (n,).
    Peak sample indices are among the first ``primary`` samples (default all: the cluster's
    own; the rest are quiet samples around it that constrain the fit).
    Falls back to ``peel_peaks`` (covariance 0) when the joint fit fails."""
    n_primary = len(s) if primary is None else primary
    # Candidates from the cluster's own samples (the quiet ones hold no peak).
    idx, pos, amp, dep = _initial_objects(xy[:n_primary], h[:n_primary], s[:n_primary],
                                          params)
    if not idx:
        return [], s.astype(float).copy()

    def fit(sel: list[int], pos_, amp_, dep_, sd_=None) -> ObjectFit | None:
        sd_ = (sample_sigma(xy, h, pos_[sel], amp_[sel], dep_[sel], pos_sigma, params)
               if sd_ is None else sd_)
        f = joint_fit(xy, h, s, sd_, pos_[sel], amp_[sel], dep_[sel], params)
        if f is None:
            return None
        # Reweight with the fitted model (the slope term depends on where the objects are).
        sd_ = sample_sigma(xy, h, f.pos, f.amp, f.depth, pos_sigma, params)
        return joint_fit(xy, h, s, sd_, f.pos, f.amp, f.depth, params), sd_

    keep = list(range(len(idx)))
    res = fit(keep, pos, amp, dep)
    if res is None or res[0] is None:
        peaks, resid = peel_peaks(xy[:n_primary], s[:n_primary], params)
        return ([(i, p, np.zeros((2, 2))) for i, p, _ in peaks],
                np.concatenate([resid, s[n_primary:]]))
    full, sd = res
    h_nom = params.nominal_head_height_m
    rc = params.coil_radius_m
    while True:
        pos, amp, dep = full.pos.copy(), full.amp.copy(), full.depth.copy()
        peak = amp / (1.0 + (h_nom + dep) ** 2 / rc**2) ** 3
        scale = max(1.0, full.chi2 / full.dof)
        order = np.argsort(peak)
        dropped = False
        for j in order:
            if len(keep) == 1 and peak[j] >= params.threshold:
                break
            rest = [m for m in range(len(keep)) if m != j]
            if not rest:
                keep = []
                dropped = True
                break
            if peak[j] >= params.threshold:
                sub = joint_fit(xy, h, s, sd, pos[rest], amp[rest], dep[rest], params)
                if sub is not None and (sub.chi2 - full.chi2) / scale >= params.min_delta_chi2:
                    continue
            keep = [keep[m] for m in rest]
            res = fit(list(range(len(rest))), pos[rest], amp[rest], dep[rest])
            if res is None or res[0] is None:
                keep = []
            else:
                full, sd = res
            dropped = True
            break
        if not dropped or not keep:
            break
    if not keep:
        return [], s.astype(float).copy()
    out = []
    for m in range(len(keep)):
        own = full.object_signal(m, xy, h, rc)
        i = int(np.argmax(own[:n_primary]))
        out.append((i, full.pos[m].copy(), full.cov[m], float(own[i])))
    out.sort(key=lambda o: -o[3])
    return [(i, p, c) for i, p, c, _ in out], s - full.model


class AlarmMerger:
    """Turns detector samples into located objects (``AlarmRecord``), one ``feed`` per
    control tick; no I/O."""

    def __init__(self, params: AlarmParams | None = None) -> None:
        self.params = params or AlarmParams()
        self.params.validate()
        self._open: list[_Cluster] = []
        # Recent samples below the low threshold, (t, xy, s, h, σ_pos) per tick: they join
        # no cluster but tell the joint fit where the objects are not.
        self._quiet: list[tuple[np.ndarray, ...]] = []
        self._deferred: list[tuple[_Cluster, int, np.ndarray, np.ndarray, float]] = []
        # Objects only ever seen peaking at a pass end (left to a neighbouring lane that may
        # never come: a lane re-planned around their zones), in the same form: reported at
        # ``flush`` if no alarm has located them by then.
        self._edge_waiting: list[tuple[_Cluster, int, np.ndarray, np.ndarray, float]] = []
        self._alarm_xy: list[tuple[float, float]] = []
        # Provisional zones kept for an object that waits (a pass-end or vague peak: its
        # position, its zones) until an alarm locates it, and those such alarms released.
        self._kept: list[tuple[np.ndarray, list[ForbiddenZone]]] = []
        self._released: list[ForbiddenZone] = []
        self.repeats = 0
        """Closed peaks dropped as repeat detections of an earlier alarm."""
        self.edge_dropped = 0
        """Closed peaks dropped because they lay at the end of a pass (beyond the strip)."""
        self.edge_reported = 0
        """Objects seen only at pass ends, reported at ``flush`` (no later pass located them)."""

    @property
    def open_clusters(self) -> int:
        return len(self._open)

    def _near_alarm(self, x: float, y: float) -> bool:
        """Whether (x, y) [m] lies within ``duplicate_radius_m`` of an alarm already given:
        the same object seen again."""
        r = self.params.duplicate_radius_m
        return any(np.hypot(x - ax, y - ay) < r for ax, ay in self._alarm_xy)

    def _zone_radius(self, sigma: float, provisional: bool) -> float:
        p = self.params
        extra = p.provisional_margin_m if provisional else 0.0
        return p.object_radius_m + extra + p.k_sigma * sigma

    def feed(
        self,
        t: np.ndarray,
        head_xy: np.ndarray,
        signal: np.ndarray,
        head_cov: np.ndarray,
        fix_quality: int = 0,
        hdop: float | None = None,
        at_edge: np.ndarray | None = None,
        now: float | None = None,
        head_height: np.ndarray | None = None,
    ) -> MergeResult:
        """Process one tick's samples: ``t`` (K,) [s], ``head_xy`` (K, 2) [m, world frame,
        estimated], ``signal`` (K,), ``head_cov`` (2, 2) [m²] head position covariance this
        tick (``scanning.head_world_covariance``); DGPS ``fix_quality``/``hdop`` now;
        ``at_edge`` (K,) bool: samples at the end of a pass, where an object beyond the
        pass end peaks. A peak on such a sample is not reported: the response is truncated
        there, so its position is biased inward, and the object lies beyond this pass's
        extent — coverage lanes must overlap so that the neighbouring lane's passes reach
        over it (lane spacing ≤ 2 × (``SweepParams.half_width_m`` − ``edge_m``) − 0.1 m). Its
        forbidden zones stay. ``now`` [s] the tick's time for closing clusters (default: the
        last sample's; give it when a tick has no samples, e.g. the arm idles);
        ``head_height`` (K,) [m] the head's IR height readings (``DetectorSamples``; default
        ``nominal_head_height_m``), used by the joint fit."""
        p = self.params
        t = np.asarray(t, dtype=float).reshape(-1)
        xy = np.asarray(head_xy, dtype=float).reshape(-1, 2)
        s = np.asarray(signal, dtype=float).reshape(-1)
        zones: list[ForbiddenZone] = []
        cov = np.asarray(head_cov, dtype=float)
        at_edge = np.zeros(len(s), bool) if at_edge is None else np.asarray(at_edge, bool)
        hh = (np.full(len(s), p.nominal_head_height_m) if head_height is None
              else np.asarray(head_height, dtype=float).reshape(-1))
        for i in np.flatnonzero(s >= p.low_threshold):
            pt = xy[i]
            linked = [c for c in self._open
                      if np.min(np.sum((np.asarray(c.xy) - pt) ** 2, axis=1))
                      <= p.link_radius_m**2]
            joined = linked[0] if linked else None
            for other in linked[1:]:  # the sample bridges clusters: they are one
                joined.absorb(other)
                self._open.remove(other)
            if joined is None:
                if s[i] < p.threshold:
                    continue
                joined = _Cluster()
                self._open.append(joined)
            joined.t.append(float(t[i]))
            joined.xy.append((float(pt[0]), float(pt[1])))
            joined.s.append(float(s[i]))
            joined.h.append(float(hh[i]))
            joined.cov.append(cov)
            joined.fix.append((fix_quality, hdop))
            joined.edge.append(bool(at_edge[i]))
            joined.t_last = float(t[i])
            if s[i] >= p.threshold:
                joined.hits += 1
                joined.fresh = True
        low = s < p.low_threshold
        if np.any(low):
            sig = np.full(int(low.sum()), float(np.sqrt(0.5 * np.trace(cov))))
            self._quiet.append((t[low], xy[low], s[low], hh[low], sig))
        for c in self._open:
            if c.fresh and c.hits >= p.min_hits:
                zones.extend(self._provisional_zones(c, cov))
            c.fresh = False
        if now is None:
            now = float(t[-1]) if len(t) else -np.inf
        closing = [c for c in self._open if now - c.t_last > p.close_after_s
                   or now - c.t[0] > p.max_open_s]
        alarms = self._close(closing)
        oldest = min((c.t[0] for c in self._open), default=now) - p.close_after_s
        self._quiet = [q for q in self._quiet if len(q[0]) and q[0][-1] >= oldest]
        return MergeResult(tuple(alarms), tuple(zones), self._withdrawn(closing))

    def _withdrawn(self, closed: list[_Cluster]) -> tuple[ForbiddenZone, ...]:
        """Provisional zones of closed clusters that the final zones replace (set by
        ``_close``, see ``_explained_zones``), and the kept zones of waiting objects an
        alarm has located since (``_record``)."""
        out = [z for c in closed for z in c.withdrawn] + self._released
        self._released = []
        return tuple(out)

    def _explained_zones(self, c: _Cluster, xy: np.ndarray, s: np.ndarray,
                         resid: np.ndarray, located: list[np.ndarray],
                         kept_at: list[np.ndarray]) -> list[ForbiddenZone]:
        """The provisional zones of a closing cluster its located objects explain, by the
        peeling's own test for "another object here": the sample a zone stands on is no
        longer ``unexplained`` once the objects are subtracted, or it lies within
        ``separation_m`` of a located object (alarmed or a repeat of an earlier alarm); and
        no peak dropped at a pass end (reported by no alarm) lies within ``separation_m``.
        Those zones go, the final zones of the alarms take over; the others stay."""
        p = self.params
        if not c.zones:
            return []
        free = unexplained(s, resid, p)
        out = []
        for z in c.zones:
            j = int(np.argmin(np.hypot(xy[:, 0] - z.x, xy[:, 1] - z.y)))
            near_located = any(np.hypot(q[0] - z.x, q[1] - z.y) < p.separation_m
                               for q in located)
            if (free[j] and not near_located) or any(
                    np.hypot(q[0] - z.x, q[1] - z.y) < p.separation_m for q in kept_at):
                continue
            out.append(z)
        return out

    def _provisional_zones(self, c: _Cluster, cov: np.ndarray) -> list[ForbiddenZone]:
        """A zone at every local signal maximum of the cluster not yet holding one (within
        0.02 m): the object lies near its strongest sample once a pass has crossed it, and
        a neighbour of a stronger object has a maximum of its own."""
        p = self.params
        xy = np.asarray(c.xy)
        s = np.asarray(c.s)
        hit = s >= p.threshold
        xy_h, s_h = xy[hit], s[hit]
        d2 = np.sum((xy_h[:, None, :] - xy[None, :, :]) ** 2, axis=-1)
        stronger = (d2 <= p.peak_radius_m**2) & (s[None, :] > s_h[:, None])
        out = []
        sig = float(np.sqrt(p.pinpoint_sigma_m**2 + np.trace(cov) / 2))
        rad = self._zone_radius(sig, True)
        for x, y in xy_h[~np.any(stronger, axis=1)]:
            if any(np.hypot(x - zx, y - zy) <= 0.02 for zx, zy in c.zones_at):
                continue
            # An object already alarmed has its final zone: passes over it again (a robot
            # held beside it keeps sweeping it) must not pile provisional zones, twice its
            # size, around it — they held the robot that kept the cluster open (issue 13).
            if self._near_alarm(x, y):
                continue
            c.zones_at.append((float(x), float(y)))
            out.append(ForbiddenZone(x=float(x), y=float(y), radius=rad,
                                     safety_radius=rad + p.safety_margin_m, source="alarm"))
            c.zones.append(out[-1])
        return out

    def flush(self) -> MergeResult:
        """Close every open cluster (end of mission, or the robot stops scanning)."""
        closing = list(self._open)
        alarms = self._close(closing)
        # Objects still vague at the end: the best-located of each group, as they are.
        alarms += self._report_waiting(self._deferred)
        self._deferred = []
        # Objects seen only at pass ends and located by no later pass: an alarm all the
        # same, or the deminers' map would lack an object the robot kept its feet away from
        # (the 6 m × 5 m survey with mines where they hurt, seed 0, 12-24: a rated mine beside
        # a lane re-planned around its provisional zones, seen at three pass ends, reported
        # by nothing). Its position is biased inward (the response is truncated at the pass
        # end, the object up to a coil radius beyond it): a spread of coil / √12 is added.
        edge = self._report_waiting(self._edge_waiting,
                                    (self.params.coil_radius_m**2 / 12.0) * np.eye(2))
        self.edge_reported += len(edge)
        self._edge_waiting = []
        return MergeResult(tuple(alarms + edge), (), self._withdrawn(closing))

    def _report_waiting(self, waiting: list[tuple[_Cluster, int, np.ndarray, np.ndarray,
                                                   float]],
                        grow: np.ndarray | None = None) -> list[AlarmRecord]:
        """The alarms of the ``waiting`` objects (``_deferred``, ``_edge_waiting``) not yet
        located by an alarm, the best-located first (each one's alarm drops the others it
        repeats); ``grow`` (2, 2) [m²] added to each fit covariance."""
        out = []
        for c, i, pos, fit_cov, sig in sorted(waiting, key=lambda d: sigma_radius(d[3])):
            if not self._near_alarm(pos[0], pos[1]):
                out.append(self._record(c, i, pos, fit_cov if grow is None else fit_cov + grow,
                                        sig))
        return out

    def _quiet_near(self, c: _Cluster) -> tuple[np.ndarray, ...]:
        """The quiet samples (below the low threshold) within ``link_radius_m`` of the
        cluster's samples and its time span ± ``close_after_s``: (xy (m, 2), s, h, σ_pos)."""
        p = self.params
        if not self._quiet:
            return np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0)
        t, xy, s, h, sp = (np.concatenate([q[k] for q in self._quiet]) for k in range(5))
        xy = xy.reshape(-1, 2)
        cxy = np.asarray(c.xy)
        sel = (t >= c.t[0] - p.close_after_s) & (t <= c.t_last + p.close_after_s)
        lo, hi = cxy.min(axis=0) - p.link_radius_m, cxy.max(axis=0) + p.link_radius_m
        sel &= np.all((xy >= lo) & (xy <= hi), axis=1)
        idx = np.flatnonzero(sel)
        if len(idx):
            d2 = np.sum((xy[idx, None, :] - cxy[None, :, :]) ** 2, axis=-1)
            idx = idx[np.min(d2, axis=1) <= p.link_radius_m**2]
        return xy[idx], s[idx], h[idx], sp[idx]

    def _close(self, clusters: list[_Cluster]) -> list[AlarmRecord]:
        p = self.params
        out: list[AlarmRecord] = []
        for c in clusters:
            self._open.remove(c)
            if c.hits < p.min_hits:
                continue
            xy = np.asarray(c.xy)
            s = np.asarray(c.s)
            edge = np.asarray(c.edge)
            covs = np.asarray(c.cov)
            pos_sigma = np.sqrt(0.5 * np.trace(covs, axis1=1, axis2=2))
            qx, qs, qh, qp = self._quiet_near(c)
            peaks, resid = resolve_objects(
                np.vstack([xy, qx]), np.concatenate([c.h, qh]), np.concatenate([s, qs]),
                np.concatenate([pos_sigma, qp]), p, primary=len(s))
            resid = resid[:len(s)]
            # A located object whose fit is still vague (σ above max_fit_sigma_m: its
            # response only partly swept, e.g. the robot stood and the arm idled in front of
            # it) is pinpointed by the coming passes: like a pass-end peak, it keeps its
            # provisional zones and waits (``_deferred``), reported at ``flush`` if no later
            # cluster locates it better.
            vague = [sigma_radius(fc) > p.max_fit_sigma_m for _, _, fc in peaks]
            # Vague a second time (an earlier cluster left it waiting already): the passes it
            # waited for came and did not pinpoint it — the robot stands beside it, its arm
            # sweeping the same part of the response (the 10 m survey, seed 0: eleven
            # provisional zones piled round one waiting object and held the robot). It is
            # reported now, the better located of the two looks.
            again = [v and not edge[i] and self._waiting_near(pos) is not None
                     for (i, pos, _), v in zip(peaks, vague, strict=True)]
            vague = [v and not a for v, a in zip(vague, again, strict=True)]
            # A waiting peak on an object already alarmed (its arm swept it again from a
            # pass end) waits for nothing: that alarm's final zone holds it.
            wait = [(bool(edge[i]) or v) and not self._near_alarm(pos[0], pos[1])
                    for (i, pos, _), v in zip(peaks, vague, strict=True)]
            kept_at = [o[1] for o, w in zip(peaks, wait, strict=True) if w]
            located = [o[1] for o, w in zip(peaks, wait, strict=True) if not w]
            c.withdrawn = self._explained_zones(c, xy, s, resid, located, kept_at)
            for q in kept_at:
                self._kept.append((q, [z for z in c.zones if z not in c.withdrawn and np.hypot(
                    z.x - q[0], z.y - q[1]) < p.separation_m]))
            for (i, pos, fit_cov), v, w in zip(peaks, vague, wait, strict=True):
                if edge[i]:
                    self.edge_dropped += 1
                    if w:  # (not on an object already alarmed)
                        self._edge_waiting.append((c, i, pos, fit_cov, float(s[i])))
                    continue
                if self._near_alarm(pos[0], pos[1]):
                    self.repeats += 1
                    continue
                if v:
                    self._deferred.append((c, i, pos, fit_cov, float(s[i])))
                    continue
                look = (c, i, pos, fit_cov, float(s[i]))
                before = self._waiting_near(pos)
                if before is not None and sigma_radius(before[3]) < sigma_radius(fit_cov):
                    look = before
                out.append(self._record(*look))
        return out

    def _waiting_near(self, pos: np.ndarray
                      ) -> tuple[_Cluster, int, np.ndarray, np.ndarray, float] | None:
        """The object waiting to be pinpointed (``_deferred``) within ``duplicate_radius_m``
        of ``pos`` [m], if any."""
        r = self.params.duplicate_radius_m
        return next((d for d in self._deferred if np.hypot(*(d[2] - pos)) < r), None)

    def _record(self, c: _Cluster, i: int, pos: np.ndarray, fit_cov: np.ndarray,
                signal: float) -> AlarmRecord:
        """The alarm of an object located at ``pos`` (fit covariance ``fit_cov``) whose
        strongest sample is the cluster's ``i``-th; drops deferred objects it repeats."""
        p = self.params
        cov = c.cov[i] + pinpoint_covariance(fit_cov, p.pinpoint_sigma_m)
        sigma = sigma_radius(cov)
        fix, hdop = c.fix[i]
        self._alarm_xy.append((float(pos[0]), float(pos[1])))
        # Located at last: its final zone replaces the zones kept for it.
        same = [np.hypot(*(k[0] - pos)) < p.duplicate_radius_m for k in self._kept]
        self._released += [z for k, hit in zip(self._kept, same, strict=True) if hit
                           for z in k[1]]
        self._kept = [k for k, hit in zip(self._kept, same, strict=True) if not hit]
        self._deferred = [d for d in self._deferred
                          if np.hypot(*(d[2] - pos)) >= p.duplicate_radius_m]
        self._edge_waiting = [d for d in self._edge_waiting
                              if np.hypot(*(d[2] - pos)) >= p.duplicate_radius_m]
        radius = self._zone_radius(sigma, False)
        return AlarmRecord(
            t=c.t[i], x=float(pos[0]), y=float(pos[1]),
            sigma_m=sigma, cov=(float(cov[0, 0]), float(cov[0, 1]), float(cov[1, 1])),
            signal=signal, fix_quality=int(fix), hdop=hdop,
            radius_m=radius, hits=c.hits, safety_radius_m=radius + p.safety_margin_m,
        )
