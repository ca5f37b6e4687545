"""From detector samples to alarms: merging repeated detections and the forbidden zones.

Each detector sample is (time, estimated head position in the world, signal). Samples at or
above the alarm threshold τ open or join a *cluster* (single linkage within
``link_radius_m`` over samples ≥ the low threshold, so one object seen on several passes is
one cluster). A cluster *closes* when no sample of it has come for ``close_after_s`` (longer
than the time between two passes over the same spot, 2 × pass time for the raster in
``robot_server.scanning``). On closing, its objects are the signal peaks (local maxima over
``peak_radius_m``, suppressed within ``separation_m`` of a stronger one), each located by
the signal-weighted centroid of the samples above half its peak value (the half-maximum
disc of a point target, ≈ 0.08 m across with the default coil): one alarm per peak.

Alarm uncertainty (SPEC §1: ±0.02 m required): the head position covariance at the peak
sample (EKF pose covariance through the arm kinematics, ``scanning.head_world_covariance``)
plus the pinpointing spread σ_pin² I; ``sigma_m`` = √λ_max of that 2 × 2 covariance, the
1-σ radius of the circle that contains the ellipse.

Closing the loop (SPEC §5): the moment a cluster is confirmed (``min_hits`` samples ≥ τ) the
merger issues a *provisional* forbidden zone around its strongest sample, and again whenever
the strongest sample moves, with radius object radius + pass spacing + k σ (the object lies
within about half a pass spacing of the strongest sample once a pass has crossed it, and no
foot reaches ground the current pass has not crossed). The final alarm adds a zone of
radius object radius + k σ at the estimated position.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class AlarmParams:
    """Alarm extraction parameters. Signals in detector units (τ = 1), lengths [m], times [s].

    - ``threshold`` τ > 0: a sample at or above it is a hit; ``low_threshold`` in (0, τ]:
      samples above it still join an open cluster (hysteresis) and refine its position.
    - ``link_radius_m``: a sample within this of a cluster sample joins it.
    - ``close_after_s``: a cluster with no new sample for this long closes.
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
    """

    threshold: float = 1.0
    low_threshold: float = 0.6
    link_radius_m: float = 0.15
    close_after_s: float = 5.5
    min_hits: int = 2
    peak_radius_m: float = 0.15
    separation_m: float = 0.15
    duplicate_radius_m: float = 0.10
    object_radius_m: float = 0.06
    k_sigma: float = 3.0
    safety_margin_m: float = 0.035
    provisional_margin_m: float = 0.13
    pinpoint_sigma_m: float = 0.008
    arm_sigma_m: float = 0.002

    def validate(self) -> None:
        """Raise ValueError naming the first parameter out of bounds."""
        if not self.threshold > 0:
            raise ValueError(f"threshold must be > 0, got {self.threshold}")
        if not 0 < self.low_threshold <= self.threshold:
            raise ValueError(f"low_threshold must be in (0, threshold], got "
                             f"{self.low_threshold}")
        for name in ("link_radius_m", "close_after_s", "peak_radius_m", "separation_m",
                     "object_radius_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("duplicate_radius_m", "k_sigma", "safety_margin_m",
                     "provisional_margin_m", "pinpoint_sigma_m", "arm_sigma_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.min_hits < 1:
            raise ValueError(f"min_hits must be >= 1, got {self.min_hits}")


@dataclass(frozen=True)
class AlarmRecord:
    """One alarm as the robot reports it (fields of ``protocol.messages.Alarm`` plus the
    covariance and the forbidden radius).

    ``id`` = "<robot_id>-<seq>"; ``t`` [s] time of the strongest sample; ``x``, ``y`` [m]
    local frame; ``cov`` (xx, xy, yy) [m²]; ``sigma_m`` √λ_max [m]; ``signal`` peak signal;
    ``fix_quality`` NMEA GGA quality (4 = RTK fixed) and ``hdop`` at the peak sample;
    ``radius_m`` forbidden radius (object + k σ); ``hits`` samples ≥ τ in the cluster.
    """

    id: str
    seq: int
    t: float
    robot_id: str
    mission_id: str | None
    x: float
    y: float
    sigma_m: float
    cov: tuple[float, float, float]
    signal: float
    fix_quality: int
    hdop: float | None
    radius_m: float
    hits: int


@dataclass(frozen=True)
class ForbiddenZone:
    """A disc the feet must not land in: centre x, y [m, world], ``radius_m`` [m] (object +
    k σ), ``safety_radius_m`` [m] the disc foot centres stay out of (radius + safety margin;
    ``TerrainMap.add_forbidden``'s ``safety_radius``); ``alarm_id`` None when provisional."""

    x: float
    y: float
    radius_m: float
    safety_radius_m: float
    alarm_id: str | None = None


@dataclass
class _Cluster:
    t: list[float] = field(default_factory=list)
    xy: list[tuple[float, float]] = field(default_factory=list)
    s: list[float] = field(default_factory=list)
    cov: list[np.ndarray] = field(default_factory=list)
    fix: list[tuple[int, float | None]] = field(default_factory=list)
    hits: int = 0
    t_last: float = 0.0
    zone_at: tuple[float, float] | None = None
    peak: float = 0.0


@dataclass(frozen=True)
class MergeResult:
    """What one ``AlarmMerger.feed`` produced: new ``alarms`` (closed clusters) and new
    ``zones`` (provisional and final) to add to the terrain map at once."""

    alarms: tuple[AlarmRecord, ...] = ()
    zones: tuple[ForbiddenZone, ...] = ()


def sigma_radius(cov_xy: np.ndarray) -> float:
    """√λ_max [m] of a (2, 2) covariance [m²]: the 1-σ radius that encloses the ellipse."""
    a, b, d = float(cov_xy[0, 0]), float(cov_xy[0, 1]), float(cov_xy[1, 1])
    lam = 0.5 * (a + d) + np.sqrt(0.25 * (a - d) ** 2 + b * b)
    return float(np.sqrt(max(lam, 0.0)))


def dipole_fit(xy: np.ndarray, s: np.ndarray) -> np.ndarray | None:
    """Position (2,) [m] of a point target from samples ``xy`` (n, 2) [m], signals ``s`` (n,).

    The detector response s = A / (1 + (d_z² + ρ²)/R_c²)³ (docs/alarms.md, eq. D-1) makes
    s^(−1/3) = b |p − p₀|² + a exactly quadratic in the head position p, i.e. linear in
    (|p|², x, y, 1): s^(−1/3) = c₁|p|² + c₂x + c₃y + c₄ with p₀ = −(c₂, c₃) / (2 c₁). Solved by
    weighted least squares, rows weighted by s^(4/3) (the noise of s^(−1/3) for a constant
    noise on s). None when the fit is degenerate (c₁ ≤ 0 or fewer than 4 samples)."""
    if len(s) < 4 or np.any(s <= 0):
        return None
    c = xy.mean(axis=0)  # centred for conditioning
    p = xy - c
    A = np.column_stack([np.einsum("ni,ni->n", p, p), p[:, 0], p[:, 1], np.ones(len(p))])
    y = s ** (-1.0 / 3.0)
    w = s ** (4.0 / 3.0)
    coef, *_ = np.linalg.lstsq(A * w[:, None], y * w, rcond=None)
    if not coef[0] > 1e-9:
        return None
    return c - coef[1:3] / (2.0 * coef[0])


def locate_peaks(
    xy: np.ndarray, s: np.ndarray, params: AlarmParams
) -> list[tuple[int, np.ndarray]]:
    """Objects in a closed cluster: (index of the peak sample, estimated position (2,)) for
    each local maximum ≥ τ, strongest first, after non-maximum suppression.

    ``xy`` (n, 2) [m], ``s`` (n,) signals. Position: ``dipole_fit`` over the samples within
    ``peak_radius_m`` of the peak with s ≥ s_peak / 5, when the fit lands within
    ``peak_radius_m`` of the peak sample; otherwise the half-maximum centroid (weighted
    centroid of the samples with s ≥ s_peak / 2, weights s − s_peak / 2)."""
    d = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)
    stronger_near = (d <= params.peak_radius_m) & (s[None, :] > s[:, None])
    is_peak = (s >= params.threshold) & ~np.any(stronger_near, axis=1)
    out: list[tuple[int, np.ndarray]] = []
    for i in np.argsort(-s):
        if not is_peak[i]:
            continue
        if any(np.hypot(*(xy[i] - xy[j])) < params.separation_m for j, _ in out):
            continue
        sel = (d[i] <= params.peak_radius_m) & (s >= 0.2 * s[i])
        pos = dipole_fit(xy[sel], s[sel])
        if pos is None or np.hypot(*(pos - xy[i])) > params.peak_radius_m:
            half = 0.5 * s[i]
            sel = (d[i] <= params.peak_radius_m) & (s >= half)
            w = s[sel] - half
            pos = (w[:, None] * xy[sel]).sum(axis=0) / w.sum() if w.sum() > 0 else xy[i].copy()
        out.append((int(i), pos))
    return out


class AlarmMerger:
    """Turns detector samples into alarms, one ``feed`` per control tick; no I/O.

    ``robot_id``/``mission_id`` go into every record; ``next_seq`` is the sequence number of
    the next alarm (resume from the outbox's last seq + 1 after a restart).
    """

    def __init__(self, robot_id: str, mission_id: str | None = None,
                 params: AlarmParams | None = None, next_seq: int = 1) -> None:
        self.params = params or AlarmParams()
        self.params.validate()
        self.robot_id = robot_id
        self.mission_id = mission_id
        self.next_seq = next_seq
        self._open: list[_Cluster] = []
        self._alarm_xy: list[tuple[float, float]] = []
        self.repeats = 0
        """Closed peaks dropped as repeat detections of an earlier alarm."""

    @property
    def open_clusters(self) -> int:
        return len(self._open)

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
    ) -> MergeResult:
        """Process one tick's samples: ``t`` (K,) [s], ``head_xy`` (K, 2) [m, world frame,
        estimated], ``signal`` (K,), ``head_cov`` (2, 2) [m²] head position covariance this
        tick (``scanning.head_world_covariance``); DGPS ``fix_quality``/``hdop`` now."""
        p = self.params
        t = np.asarray(t, dtype=float).reshape(-1)
        xy = np.asarray(head_xy, dtype=float).reshape(-1, 2)
        s = np.asarray(signal, dtype=float).reshape(-1)
        zones: list[ForbiddenZone] = []
        cov = np.asarray(head_cov, dtype=float)
        for i in np.flatnonzero(s >= p.low_threshold):
            pt = xy[i]
            joined = None
            for c in self._open:
                cxy = np.asarray(c.xy)
                if np.min(np.sum((cxy - pt) ** 2, axis=1)) <= p.link_radius_m**2:
                    joined = c
                    break
            if joined is None:
                if s[i] < p.threshold:
                    continue
                joined = _Cluster()
                self._open.append(joined)
            joined.t.append(float(t[i]))
            joined.xy.append((float(pt[0]), float(pt[1])))
            joined.s.append(float(s[i]))
            joined.cov.append(cov)
            joined.fix.append((fix_quality, hdop))
            joined.t_last = float(t[i])
            if s[i] >= p.threshold:
                joined.hits += 1
            if joined.hits >= p.min_hits and s[i] > joined.peak:
                joined.peak = float(s[i])
                if joined.zone_at is None or np.hypot(pt[0] - joined.zone_at[0],
                                                      pt[1] - joined.zone_at[1]) > 0.02:
                    joined.zone_at = (float(pt[0]), float(pt[1]))
                    sig = np.sqrt(p.pinpoint_sigma_m**2 + np.trace(cov) / 2)
                    rad = self._zone_radius(sig, True)
                    zones.append(ForbiddenZone(float(pt[0]), float(pt[1]), rad,
                                               rad + p.safety_margin_m))
            elif s[i] > joined.peak and joined.hits < p.min_hits:
                joined.peak = float(s[i])
        now = float(t[-1]) if len(t) else -np.inf
        alarms = self._close([c for c in self._open if now - c.t_last > p.close_after_s])
        zones.extend(self._final_zone(a) for a in alarms)
        return MergeResult(tuple(alarms), tuple(zones))

    def flush(self) -> MergeResult:
        """Close every open cluster (end of mission, or the robot stops scanning)."""
        alarms = self._close(list(self._open))
        return MergeResult(tuple(alarms), tuple(self._final_zone(a) for a in alarms))

    def _final_zone(self, a: AlarmRecord) -> ForbiddenZone:
        return ForbiddenZone(a.x, a.y, a.radius_m, a.radius_m + self.params.safety_margin_m,
                             a.id)

    def _close(self, clusters: list[_Cluster]) -> list[AlarmRecord]:
        p = self.params
        out: list[AlarmRecord] = []
        for c in clusters:
            self._open.remove(c)
            if c.hits < p.min_hits:
                continue
            xy = np.asarray(c.xy)
            s = np.asarray(c.s)
            for i, pos in locate_peaks(xy, s, p):
                if any(np.hypot(pos[0] - ax, pos[1] - ay) < p.duplicate_radius_m
                       for ax, ay in self._alarm_xy):
                    self.repeats += 1
                    continue
                cov = c.cov[i] + p.pinpoint_sigma_m**2 * np.eye(2)
                sigma = sigma_radius(cov)
                seq = self.next_seq
                self.next_seq += 1
                fix, hdop = c.fix[i]
                out.append(AlarmRecord(
                    id=f"{self.robot_id}-{seq}", seq=seq, t=c.t[i], robot_id=self.robot_id,
                    mission_id=self.mission_id, x=float(pos[0]), y=float(pos[1]),
                    sigma_m=sigma, cov=(float(cov[0, 0]), float(cov[0, 1]), float(cov[1, 1])),
                    signal=float(s[i]), fix_quality=int(fix), hdop=hdop,
                    radius_m=self._zone_radius(sigma, False), hits=c.hits,
                ))
                self._alarm_xy.append((float(pos[0]), float(pos[1])))
        return out
