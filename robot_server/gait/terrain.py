"""The robot's belief of the ground (SPEC §2 terrain model, thesis 3.4), world frame.

- Heights H_TM(x, y) [m] from a height function (default flat z = 0) with uncertainty I_T:
  H_TM − I_T < H_true < H_TM + I_T (eq. 3.8).
- Forbidden zones: discs (a known hazard, a mine alarm, a failed touchdown, an operator's
  mark) with a safety disc around each; a foot centre may touch the safety circle but not
  enter it (thesis 3.11). The map stores them as ``protocol.messages.ForbiddenZone`` — the
  one zone type of the system — gives each an id when it is added, and counts its changes
  (``version``) so that the robot publishes them as they are.
- Optionally a swept-ground raster: with ``require_swept`` every cell the metal detector has
  not swept is forbidden too (feet land only on swept ground, ``swept_margin`` inside it).

Queries are vectorized over points (..., 2) and do no I/O.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import msgspec
import numpy as np
import shapely
from shapely.geometry import LineString

from protocol.messages import ForbiddenZone, TerrainGrid

HeightFn = Callable[[np.ndarray], np.ndarray]


class TerrainMap:
    """Terrain belief in the world frame [m].

    - ``height_fn``: maps points (..., 2) to heights (...) [m]; None = flat ground at z = 0.
    - ``uncertainty`` I_T [m] >= 0 (eq. 3.8).
    - ``require_swept``: forbid ground the detector has not swept (see ``mark_swept_*``).
    - ``swept_resolution`` [m] > 0: cell size of the swept raster. A cell counts as swept only
      when the whole cell lies inside a swept shape (conservative: never a false "swept").
    - ``swept_margin`` [m] >= 0: with ``require_swept`` a foot may land only where the ground
      within this distance is swept too. The swept map is built through the pose estimate at
      sweeping time and the foot placed through the estimate at landing time; their
      difference (a yaw error of 1° is 9 mm at a foot 0.53 m from the centre) must not put a
      foot on unswept ground. Default 0.02 m, the accuracy of SPEC §1 (and the margin the
      planner's footprint model keeps, ``planning.footprint``); with detection on, the
      robot's ``DetectionPipeline`` sets it every tick to ``SweepParams.swept_margin_m``
      plus a σ of the head's estimated position (the pose's share of that difference).
    """

    def __init__(
        self,
        height_fn: HeightFn | None = None,
        uncertainty: float = 0.01,
        *,
        require_swept: bool = False,
        swept_resolution: float = 0.01,
        swept_margin: float = 0.02,
    ) -> None:
        if not (uncertainty >= 0.0 and np.isfinite(uncertainty)):
            raise ValueError(f"TerrainMap.uncertainty must be a finite value >= 0, got "
                             f"{uncertainty}")
        if not (swept_resolution > 0.0 and np.isfinite(swept_resolution)):
            raise ValueError(f"TerrainMap.swept_resolution must be > 0, got {swept_resolution}")
        if height_fn is not None and not callable(height_fn):
            raise ValueError("TerrainMap.height_fn must be callable (points (..., 2) -> (...))")
        if not (swept_margin >= 0.0 and np.isfinite(swept_margin)):
            raise ValueError(f"TerrainMap.swept_margin must be a finite value >= 0, got "
                             f"{swept_margin}")
        self.swept_margin = float(swept_margin)
        self._height_fn = height_fn
        self.uncertainty = float(uncertainty)
        self.require_swept = bool(require_swept)
        self.swept_resolution = float(swept_resolution)
        self._zones = np.zeros((0, 4))  # x, y, radius, safety radius (vectorized queries)
        self._records: list[ForbiddenZone] = []  # the same zones, row for row, with ids
        self._next_id = 1
        self.version = 0
        """Counts every change of the zones (added, removed): the robot publishes them when
        it moves."""
        self._swept: np.ndarray = np.zeros((0, 0), bool)
        self._swept_origin = np.zeros(2)  # world xy of cell (0, 0)'s lower-left corner

    @classmethod
    def from_function(cls, height_fn: HeightFn, uncertainty: float = 0.01) -> TerrainMap:
        """A map whose heights come from ``height_fn`` (points (..., 2) -> (...)) [m]."""
        return cls(height_fn=height_fn, uncertainty=uncertainty)

    def load_grid(self, grid: TerrainGrid) -> None:
        """Take the terrain prior ``grid`` (heights on a regular grid, the ``map.load``
        message): heights interpolated bilinearly between grid points, held at the edge
        outside; the uncertainty I_T becomes the grid's."""
        self._height_fn = grid_height_fn(grid)
        self.uncertainty = float(grid.uncertainty)

    # ------------------------------------------------------------------ heights
    def height(self, xy: np.ndarray) -> np.ndarray:
        """Estimated ground height H_TM [m] at ``xy`` (..., >=2) [m, world]; shape (...)."""
        xy = np.asarray(xy, dtype=float)[..., :2]
        if self._height_fn is None:
            return np.zeros(xy.shape[:-1])
        h = np.asarray(self._height_fn(xy), dtype=float)
        if h.shape != xy.shape[:-1]:
            h = np.broadcast_to(h, xy.shape[:-1]).copy()
        return h

    # ------------------------------------------------------------------ forbidden zones
    def add_zone(self, zone: ForbiddenZone) -> ForbiddenZone:
        """Store ``zone`` (its ``id`` replaced by a new one, ``z<n>``); returns it as stored."""
        vals = np.array([zone.x, zone.y, zone.radius, zone.safety_radius], dtype=float)
        if not np.isfinite(vals).all():
            raise ValueError(f"add_zone: non-finite value in (x, y, radius, safety) = "
                             f"{tuple(vals)}")
        if zone.radius < 0 or zone.safety_radius < zone.radius:
            raise ValueError(f"add_zone: need 0 <= radius <= safety_radius, got radius "
                             f"{zone.radius}, safety_radius {zone.safety_radius}")
        stored = msgspec.structs.replace(zone, id=f"z{self._next_id}")
        self._next_id += 1
        self._zones = np.vstack([self._zones, vals])
        self._records.append(stored)
        self.version += 1
        return stored

    def add_forbidden(
        self, x: float, y: float, radius: float, safety_radius: float | None = None,
        source: str = "known", alarm_id: str | None = None,
    ) -> ForbiddenZone:
        """Forbid the disc of ``radius`` [m] at (``x``, ``y``) [m, world] and keep foot
        centres out of its safety disc of ``safety_radius`` [m] (default = ``radius``);
        ``source`` one of ``protocol.messages.ZONE_SOURCES``. Returns the stored zone."""
        safety = radius if safety_radius is None else safety_radius
        return self.add_zone(ForbiddenZone(x=float(x), y=float(y), radius=float(radius),
                                           safety_radius=float(safety), source=source,
                                           alarm_id=alarm_id))

    def _drop(self, hit: np.ndarray) -> list[ForbiddenZone]:
        gone = [z for z, h in zip(self._records, hit.tolist(), strict=True) if h]
        if gone:
            self._zones = self._zones[~hit]
            self._records = [z for z, h in zip(self._records, hit.tolist(), strict=True)
                             if not h]
            self.version += 1
        return gone

    def remove_forbidden(self, x: float, y: float, radius: float | None = None) -> int:
        """Withdraw the zones centred at (``x``, ``y``) [m] (and of ``radius`` [m] if given),
        e.g. a provisional mine zone its final alarm replaces; returns how many went."""
        z = self._zones
        hit = (np.abs(z[:, 0] - x) <= 1e-9) & (np.abs(z[:, 1] - y) <= 1e-9)
        if radius is not None:
            hit &= np.abs(z[:, 2] - radius) <= 1e-9
        return len(self._drop(hit))

    def remove_zones(self, *, ids: Sequence[str] = (), sources: Sequence[str] = (),
                     alarm_id: str | None = None) -> list[ForbiddenZone]:
        """Withdraw the zones with one of ``ids``, of one of ``sources``, or of ``alarm_id``
        (e.g. an alarm an operator marked false); returns the zones removed."""
        ids_, src = set(ids), set(sources)
        hit = np.array([z.id in ids_ or z.source in src
                        or (alarm_id is not None and z.alarm_id == alarm_id)
                        for z in self._records], bool)
        return self._drop(hit) if len(hit) else []

    @property
    def zones(self) -> list[ForbiddenZone]:
        """Every forbidden zone, with its id and source, in the order they were added."""
        return list(self._records)

    @property
    def forbidden_zones(self) -> np.ndarray:
        """(K, 4) forbidden zones: x, y, radius, safety radius [m, world] (a copy)."""
        return self._zones.copy()

    def in_safety_disc(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """True where ``xy`` (..., >=2) lies strictly inside a safety disc grown by
        ``margin`` [m] (>= 0); shape (...)."""
        xy = np.asarray(xy, dtype=float)[..., :2]
        out = np.zeros(xy.shape[:-1], bool)
        if not len(self._zones) or not xy.size:
            return out
        flat = xy.reshape(-1, 2)
        z = self._zones
        lo, hi = flat.min(axis=0), flat.max(axis=0)
        reach = z[:, 3] + margin
        near = ((z[:, 0] + reach >= lo[0]) & (z[:, 0] - reach <= hi[0])
                & (z[:, 1] + reach >= lo[1]) & (z[:, 1] - reach <= hi[1]))
        z = z[near]
        if not len(z):
            return out
        res = np.zeros(len(flat), bool)
        chunk = max(1, 2_000_000 // len(z))
        for i in range(0, len(flat), chunk):
            p = flat[i:i + chunk]
            d2 = (p[:, None, 0] - z[:, 0]) ** 2 + (p[:, None, 1] - z[:, 1]) ** 2
            res[i:i + chunk] = (d2 < (z[:, 3] + margin) ** 2).any(axis=1)
        return res.reshape(out.shape)

    def forbidden(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """True where a foot centre must not land at ``xy`` (..., >=2) [m, world]: inside a
        safety disc grown by ``margin`` [m] (the gait's placement margin), or (with
        ``require_swept``) on unswept ground. Shape (...)."""
        if not (margin >= 0.0 and np.isfinite(margin)):
            raise ValueError(f"TerrainMap.forbidden: margin must be a finite value >= 0, got "
                             f"{margin}")
        out = self.in_safety_disc(xy, margin)
        if self.require_swept:
            out |= ~self.swept_around(xy, self.swept_margin)
        return out

    def swept_around(self, xy: np.ndarray, margin: float) -> np.ndarray:
        """True where ``xy`` (..., >=2) [m] and the ground within ``margin`` [m] of it are
        swept; shape (...). Probed in eight directions at radii half a cell apart, so that a
        one-cell seam of unswept cells (two swept shapes that touch but neither holds the
        cell whole) within the margin is found too."""
        xy = np.asarray(xy, dtype=float)[..., :2]
        ok = self.swept(xy)
        if margin <= 0.0 or not ok.any():
            return ok
        n = max(1, int(np.ceil(margin / (0.5 * self.swept_resolution))))
        ang = np.arange(8) * (np.pi / 4)
        for r in np.linspace(margin / n, margin, n):
            for a in ang:
                ok &= self.swept(xy + r * np.array([np.cos(a), np.sin(a)]))
        return ok

    # ------------------------------------------------------------------ swept raster
    def swept(self, xy: np.ndarray) -> np.ndarray:
        """True where ``xy`` (..., >=2) [m, world] lies in a swept cell; shape (...)."""
        xy = np.asarray(xy, dtype=float)[..., :2]
        if not self._swept.size:
            return np.zeros(xy.shape[:-1], bool)
        ij = np.floor((xy - self._swept_origin) / self.swept_resolution)
        nx, ny = self._swept.shape
        inside = (ij[..., 0] >= 0) & (ij[..., 0] < nx) & (ij[..., 1] >= 0) & (ij[..., 1] < ny)
        i = np.where(inside, ij[..., 0], 0).astype(np.intp)
        j = np.where(inside, ij[..., 1], 0).astype(np.intp)
        return inside & self._swept[i, j]

    def mark_swept_disc(self, x: float, y: float, r: float) -> None:
        """Mark as swept the cells wholly inside the disc of radius ``r`` [m] at (x, y)."""
        if not (r > 0 and np.isfinite([x, y, r]).all()):
            raise ValueError(f"mark_swept_disc: need finite x, y and r > 0, got {(x, y, r)}")
        self._mark(shapely.Point(x, y).buffer(r, quad_segs=32))

    def mark_swept_polygon(self, coords: Sequence[Sequence[float]] | np.ndarray) -> None:
        """Mark as swept the cells wholly inside the polygon ``coords`` [[x, y], ...] [m]."""
        ring = np.asarray(coords, dtype=float)
        if ring.ndim != 2 or ring.shape[1] != 2 or len(ring) < 3:
            raise ValueError("mark_swept_polygon: coords must form a valid polygon with area")
        poly = shapely.polygons(ring)
        if not poly.is_valid or poly.area <= 0:
            raise ValueError("mark_swept_polygon: coords must form a valid polygon with area")
        self._mark(poly)

    def mark_swept_strip(
        self, p0: Sequence[float], p1: Sequence[float], half_width: float
    ) -> None:
        """Mark as swept a swath: the strip of ``half_width`` [m] either side of the segment
        p0–p1 [m, world] (flat ends), as the detector head sweeps it."""
        if not half_width > 0:
            raise ValueError(f"mark_swept_strip: half_width must be > 0, got {half_width}")
        line = LineString([tuple(map(float, p0[:2])), tuple(map(float, p1[:2]))])
        if line.length <= 0:
            raise ValueError("mark_swept_strip: p0 and p1 must differ")
        self._mark(line.buffer(half_width, cap_style="flat"))

    def _mark(self, shape: shapely.Geometry) -> None:
        x0, y0, x1, y1 = shape.bounds
        self._grow(np.array([x0, y0]), np.array([x1, y1]))
        i0, j0, hit = cells_inside(shape, self.swept_resolution, self._swept_origin)
        # The grid holds the bounds (``_grow``): clipping only drops a rounding cell.
        a0, b0 = max(i0, 0), max(j0, 0)
        a1 = min(i0 + hit.shape[0], self._swept.shape[0])
        b1 = min(j0 + hit.shape[1], self._swept.shape[1])
        self._swept[a0:a1, b0:b1] |= hit[a0 - i0:a1 - i0, b0 - j0:b1 - j0]

    def _grow(self, lo: np.ndarray, hi: np.ndarray) -> None:
        res = self.swept_resolution
        pad = 0.5  # grow by at least half a metre so strips along a path rarely reallocate
        if not self._swept.size:
            self._swept_origin = np.floor((lo - pad) / res) * res
            n = np.ceil((hi + pad - self._swept_origin) / res).astype(int)
            self._swept = np.zeros(tuple(n), bool)
            return
        o = self._swept_origin
        top = o + np.array(self._swept.shape) * res
        if (lo >= o).all() and (hi <= top).all():
            return
        new_o = np.where(lo < o, np.floor((lo - pad) / res) * res, o)
        new_top = np.where(hi > top, hi + pad, top)
        n = np.ceil((new_top - new_o) / res - 1e-9).astype(int)
        grid = np.zeros(tuple(n), bool)
        di, dj = np.round((o - new_o) / res).astype(int)
        grid[di:di + self._swept.shape[0], dj:dj + self._swept.shape[1]] = self._swept
        self._swept, self._swept_origin = grid, new_o


def cells_inside(shape: shapely.Geometry, res: float, origin: Sequence[float] = (0.0, 0.0)
                 ) -> tuple[int, int, np.ndarray]:
    """The cells of a raster (cell size ``res`` [m], cell (0, 0) with its lower corner at
    ``origin``) lying wholly inside ``shape``: ``(i0, j0, hit)``, ``hit`` (ni, nj) bool over
    the cells of the shape's bounding box from cell (i0, j0)."""
    x0, y0, x1, y1 = shape.bounds
    o = np.asarray(origin, dtype=float)
    i0, j0 = (int(k) for k in np.floor((np.array([x0, y0]) - o) / res))
    i1, j1 = (int(k) for k in np.ceil((np.array([x1, y1]) - o) / res))
    ni, nj = i1 - i0, j1 - j0
    # A cell lies wholly inside the shape iff its centre lies in the shape eroded by the
    # cell's half diagonal (conservative for any polygon).
    core = shape.buffer(-res * np.sqrt(0.5))
    if core.is_empty:
        return i0, j0, np.zeros((ni, nj), bool)
    cx = np.repeat(o[0] + (np.arange(i0, i1) + 0.5) * res, nj)
    cy = np.tile(o[1] + (np.arange(j0, j1) + 0.5) * res, ni)
    return i0, j0, shapely.contains_xy(core, cx, cy).reshape(ni, nj)


def grid_height_fn(grid: TerrainGrid) -> HeightFn:
    """Heights [m] at points (..., 2) from ``grid``: bilinear between grid points, the
    nearest edge value outside (``TerrainGrid``)."""
    h = np.asarray(grid.heights, dtype=float).reshape(grid.ny, grid.nx)
    x0, y0, dx, dy = float(grid.x0), float(grid.y0), float(grid.dx), float(grid.dy)

    def height(xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float)[..., :2]
        fx = np.clip((xy[..., 0] - x0) / dx, 0.0, grid.nx - 1)
        fy = np.clip((xy[..., 1] - y0) / dy, 0.0, grid.ny - 1)
        i = np.minimum(np.floor(fx).astype(np.intp), max(grid.nx - 2, 0))
        j = np.minimum(np.floor(fy).astype(np.intp), max(grid.ny - 2, 0))
        i1, j1 = np.minimum(i + 1, grid.nx - 1), np.minimum(j + 1, grid.ny - 1)
        u, v = fx - i, fy - j
        return ((1 - u) * (1 - v) * h[j, i] + u * (1 - v) * h[j, i1]
                + (1 - u) * v * h[j1, i] + u * v * h[j1, i1])

    return height
