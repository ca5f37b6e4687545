"""The metal detector on the scanning arm: what the sensor head reads over the minefield.

Model (our own; the thesis uses a commercial Schiebel AN-19/2 and gives no response curve,
SPEC §1 and thesis B.3.1). A small metal object acts as a dipole excited by the search coil;
the induced signal falls with the sixth power of distance far from the coil and is finite
under it:

    s = k_s · m / (1 + (d_z² + ρ²) / R_c²)³            (detector model, eq. D-1 of docs/alarms.md)

with m the metal mass [g], d_z = head height above ground + object depth [m], ρ the
horizontal distance head centre → object [m], R_c the coil radius [m] and k_s [signal units/g].
Signals of all objects add; every sample gets Gaussian noise σ_n (ground mineralization,
electronics). The detector reports an alarm-level reading when s + noise ≥ τ. Clutter
(shrapnel, cartridges) is metal too: it produces the false alarms a deminer team must check.

The probability that one sample reads above threshold is P = Φ((s − τ)/σ_n). An object is
*detectable* when a head passing at working height within the swept footprint radius of it
reads at least τ + 3σ_n (P ≥ 0.9987 per sample): this is the "detection threshold" of the
acceptance test.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import numpy as np
import shapely
from msgspec import Meta
from scipy.special import ndtr

from robot_server import config
from robot_server.gait.terrain import cells_inside
from robot_server.port import BodyPose, DetectorSamples
from sim.minefield import Minefield


@dataclass(frozen=True)
class DetectorParams:
    """Detector and head-height servo parameters.

    - ``gain_per_g`` k_s [signal units / g] > 0; ``coil_radius_m`` R_c [m] in (0, 0.5].
    - ``threshold`` τ [signal units] > 0: alarm level. ``noise_sigma`` σ_n [signal units] >= 0.
    - ``head_height_m`` working height of the head above the ground [m] in [0.01, 0.3]
      (kept by the head's IR distance sensors, thesis B.3.1); ``head_height_sigma_m`` [m]
      >= 0 servo error of that height over rough ground; ``head_height_band_m`` (min, max)
      [m] the band the IR sensor pairs keep the head in (errors are clipped to it).
    """

    gain_per_g: Annotated[float, Meta(gt=0.0, le=1e6, description=
                          "k_s [signal units / g]")] = 67.0
    coil_radius_m: Annotated[float, Meta(gt=0.0, le=0.5, description="R_c [m]")] = 0.08
    threshold: Annotated[float, Meta(gt=0.0, le=1e6, description=
                         "τ, alarm level [signal units]")] = 1.0
    noise_sigma: Annotated[float, Meta(ge=0.0, le=1e6, description=
                           "σ_n [signal units]")] = 0.15
    head_height_m: Annotated[float, Meta(ge=0.01, le=0.3, description=
                             "working height of the head above the ground [m]")] = 0.05
    head_height_sigma_m: Annotated[float, Meta(ge=0.0, le=1e6, description=
                                   "servo error of that height [m]")] = 0.01
    head_height_band_m: Annotated[tuple[Annotated[float, Meta(ge=0.0, le=1.0)],
                                        Annotated[float, Meta(ge=0.0, le=1.0)]], Meta(
        description="(min, max) band the IR sensors keep the head in [m]")] = (0.03, 0.08)

    def validate(self) -> None:
        """Raise ValueError naming the first parameter out of bounds."""
        config.check(self, "sensors.detector")
        lo, hi = self.head_height_band_m
        if not 0 < lo <= self.head_height_m <= hi:
            raise ValueError(
                f"head_height_band_m must bracket head_height_m, got ({lo}, {hi})"
            )


def signal_strength(
    metal_g: np.ndarray | float,
    depth_m: np.ndarray | float,
    head_height_m: np.ndarray | float,
    lateral_m: np.ndarray | float,
    params: DetectorParams,
) -> np.ndarray:
    """Noise-free signal s [signal units] of objects (eq. D-1); inputs broadcast together.

    metal_g [g], depth_m [m] below ground, head_height_m [m] above ground, lateral_m ρ [m].
    """
    dz = np.asarray(head_height_m, dtype=float) + np.asarray(depth_m, dtype=float)
    rho = np.asarray(lateral_m, dtype=float)
    q = 1.0 + (dz * dz + rho * rho) / params.coil_radius_m**2
    return params.gain_per_g * np.asarray(metal_g, dtype=float) / (q * q * q)


def detection_probability(
    metal_g: np.ndarray | float,
    depth_m: np.ndarray | float,
    head_height_m: np.ndarray | float,
    lateral_m: np.ndarray | float,
    params: DetectorParams,
) -> np.ndarray:
    """Probability that one sample reads at or above τ: Φ((s − τ)/σ_n) (broadcasts)."""
    s = signal_strength(metal_g, depth_m, head_height_m, lateral_m, params)
    if params.noise_sigma == 0:
        return (s >= params.threshold).astype(float)
    return ndtr((s - params.threshold) / params.noise_sigma)


def detectable(
    metal_g: np.ndarray | float,
    depth_m: np.ndarray | float,
    footprint_radius_m: float,
    params: DetectorParams,
) -> np.ndarray:
    """True where an object would read ≥ τ + 3σ_n with the head at its working height and
    ``footprint_radius_m`` [m] to the side: the objects the sweep is rated to find."""
    h_max = params.head_height_band_m[1]
    s = signal_strength(metal_g, depth_m, h_max, footprint_radius_m, params)
    return s >= params.threshold + 3.0 * params.noise_sigma


class DetectorSim:
    """The simulated detector over one minefield; deterministic given ``seed``.

    ``sense(head_xy)`` returns the readings of a batch of head positions. The head height
    is the working height plus the servo error (clipped to the IR band): the arm keeps it
    over rough ground, so the height above ground, not the ground shape, enters the model.
    """

    def __init__(self, minefield: Minefield, params: DetectorParams | None = None,
                 seed: int = 0) -> None:
        self.params = params or DetectorParams()
        self.params.validate()
        self.minefield = minefield
        self._rng = np.random.default_rng(seed)
        self._pos = minefield.positions
        self._metal = minefield.metal
        self._depth = minefield.depths

    def sense(self, head_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Readings for head positions ``head_xy`` (K, 2) [m, world frame, true].

        Returns ``(signal (K,), head_height (K,) [m])``. Objects farther than where their
        signal is below 1e-3 τ are skipped (vectorized over K × N within that range).
        """
        p = self.params
        xy = np.asarray(head_xy, dtype=float).reshape(-1, 2)
        k = len(xy)
        lo, hi = p.head_height_band_m
        h = np.clip(p.head_height_m + self._rng.normal(0.0, p.head_height_sigma_m, k), lo, hi)
        s = np.zeros(k)
        if len(self._pos):
            # Range beyond which an object of the largest mass contributes < 1e-3 τ.
            m_max = float(self._metal.max())
            q_cut = (p.gain_per_g * m_max / (1e-3 * p.threshold)) ** (1.0 / 3.0)
            r_cut = p.coil_radius_m * np.sqrt(max(q_cut - 1.0, 0.0))
            c = xy.mean(axis=0)
            span = float(np.max(np.linalg.norm(xy - c, axis=1))) if k else 0.0
            near = np.linalg.norm(self._pos - c, axis=1) <= r_cut + span
            if np.any(near):
                d = xy[:, None, :] - self._pos[near][None, :, :]
                rho2 = np.einsum("kni,kni->kn", d, d)
                dz = h[:, None] + self._depth[near][None, :]
                q = 1.0 + (dz * dz + rho2) / p.coil_radius_m**2
                s = (p.gain_per_g * self._metal[near][None, :] / (q * q * q)).sum(axis=1)
        noise = self._rng.normal(0.0, p.noise_sigma, k) if p.noise_sigma > 0 else 0.0
        return s + noise, h


class DetectorHead:
    """The simulated scanning arm's head behind a backend's ``ScanningPort.command_arm``.

    ``command(t, head_body)`` stores the head path the robot asked for the next period;
    ``sense(pose, end, t0, dt)`` reads the detector along it with the body at its *true*
    poses through the period (only the simulator knows where the head really is);
    ``take_extras()`` returns the readings and the true head positions once (the backend
    puts them in the next frame's ``extras``).
    """

    def __init__(self, detector: DetectorSim) -> None:
        self.detector = detector
        self._cmd: tuple[np.ndarray, np.ndarray] | None = None
        self._out: DetectorSamples | None = None
        self._truth: np.ndarray | None = None

    def command(self, t: np.ndarray, head_body: np.ndarray) -> None:
        """The head path: sample times ``t`` (K,) [s], centres ``head_body`` (K, 3) [m]."""
        tt = np.asarray(t, dtype=float).reshape(-1)
        hb = np.asarray(head_body, dtype=float).reshape(-1, 3)
        if len(tt) != len(hb) or not (np.isfinite(tt).all() and np.isfinite(hb).all()):
            raise ValueError(f"command_arm: need finite t (K,) and head_body (K, 3), got "
                             f"{tt.shape} and {hb.shape}")
        self._cmd = (tt, hb)

    def sense(self, pose: BodyPose, end: BodyPose, t0: float, dt: float) -> None:
        """Read the detector along the commanded path of the period of ``dt`` [s] > 0 that
        began at ``t0`` [s] with the body at true ``pose`` and ended with it at ``end``: each
        sample is placed with the body where it was at the sample's time (the two placements
        blended linearly: within a 0.1 s period the body turns under 0.01 rad) — the body
        walks on while the arm sweeps, and only the simulator knows by how much (the robot
        places every sample of a period with its pose at the period's start)."""
        if self._cmd is None:
            return
        t, hb = self._cmd
        self._cmd = None
        if not len(t):  # the arm idles this period
            self._out = DetectorSamples(t, hb, np.zeros(0), np.zeros(0))
            return
        f = np.clip((t - t0) / dt, 0.0, 1.0)[:, None]
        world = (1.0 - f) * pose.to_world(hb)[:, :2] + f * end.to_world(hb)[:, :2]
        sig, h = self.detector.sense(world)
        self._out = DetectorSamples(t, hb, sig, h)
        self._truth = world

    def take_extras(self) -> dict[str, object]:
        """A backend frame's detector extras, once: ``detector`` the readings of the last
        sensed period (``DetectorSamples``) and ``head_truth_xy`` (K, 2) [m] where their
        samples truly were (what the runner checks touchdowns against); {} if none since
        the last call."""
        out: dict[str, object] = {}
        if self._out is not None:
            out["detector"] = self._out
        if self._truth is not None:
            out["head_truth_xy"] = self._truth
        self._out = self._truth = None
        return out


class SweptTruth:
    """The ground the detector head truly swept (the simulator's truth, against which the
    runner checks every true touchdown): 0.01 m cells lying wholly within ``radius_m`` (the
    sweep's rated footprint radius) of a true head sample. Sparse (tiles of 128 × 128 cells,
    made where the head goes), so a field of any size or an open-loop walk costs only what
    is swept."""

    TILE = 128

    def __init__(self, radius_m: float, resolution_m: float = 0.01) -> None:
        if not (radius_m > resolution_m > 0):
            raise ValueError(f"SweptTruth: need radius_m > resolution_m > 0, got {radius_m}, "
                             f"{resolution_m}")
        self.radius_m, self.res = float(radius_m), float(resolution_m)
        n = int(np.ceil(radius_m / resolution_m)) + 1
        d = np.arange(-n, n + 1)
        di, dj = np.meshgrid(d, d, indexing="ij")
        self._di, self._dj = di.ravel(), dj.ravel()
        # A cell is wholly within r of a sample iff its centre is within r − half a diagonal.
        self._reach2 = (radius_m - resolution_m * np.sqrt(0.5)) ** 2
        self._tiles: dict[tuple[int, int], np.ndarray] = {}

    def mark(self, head_xy: np.ndarray) -> None:
        """Add the ground around true head samples ``head_xy`` (K, 2) [m, world]."""
        xy = np.asarray(head_xy, dtype=float).reshape(-1, 2)
        if not len(xy):
            return
        base = np.floor(xy / self.res).astype(np.int64)
        gi = base[:, :1] + self._di[None, :]
        gj = base[:, 1:] + self._dj[None, :]
        ok = (((gi + 0.5) * self.res - xy[:, :1]) ** 2
              + ((gj + 0.5) * self.res - xy[:, 1:]) ** 2) <= self._reach2
        self._set(gi[ok], gj[ok])

    def _set(self, gi: np.ndarray, gj: np.ndarray) -> None:
        if not len(gi):
            return
        t = self.TILE
        ti, tj = gi // t, gj // t
        if ti.min() == ti.max() and tj.min() == tj.max():  # one tile: most ticks
            keys = [(int(ti[0]), int(tj[0]))]
        else:
            keys = [(int(a), int(b)) for a, b in np.unique(np.column_stack([ti, tj]), axis=0)]
        for a, b in keys:
            sel = (ti == a) & (tj == b) if len(keys) > 1 else slice(None)
            tile = self._tiles.get((a, b))
            if tile is None:
                tile = self._tiles[(a, b)] = np.zeros((t, t), bool)
            tile[gi[sel] - a * t, gj[sel] - b * t] = True

    def mark_cleared(self, polygon: np.ndarray) -> None:
        """Add ground cleared by hand, the polygon (M, 2) [m, world] (where the operator put
        the robot down): the cells wholly inside it."""
        i0, j0, hit = cells_inside(shapely.polygons(np.asarray(polygon, dtype=float)), self.res)
        gi, gj = np.nonzero(hit)
        self._set(gi + i0, gj + j0)

    def swept(self, xy: np.ndarray) -> np.ndarray:
        """(...,) bool: ``xy`` (..., 2) [m, world] lies in a truly swept cell."""
        p = np.asarray(xy, dtype=float)
        g = np.floor(p.reshape(-1, 2) / self.res).astype(np.int64)
        t = self.TILE
        out = np.zeros(len(g), bool)
        for k, (i, j) in enumerate(g.tolist()):
            tile = self._tiles.get((i // t, j // t))
            out[k] = tile is not None and bool(tile[i % t, j % t])
        return out.reshape(p.shape[:-1])
