"""Transits inside the region the body may walk in: straight when possible, else the shortest
path through the region's visibility graph (its vertices plus the two end points)."""

from __future__ import annotations

import numpy as np
import shapely
from scipy.sparse import csr_array
from scipy.sparse.csgraph import dijkstra
from shapely.geometry import LineString, Point
from shapely.geometry.base import BaseGeometry


class TrackRegion:
    """The body's walkable region (field minus obstacles, eroded by the headland), lane frame.

    Holds the prepared geometry, its connected components and a lazily built visibility graph.
    """

    def __init__(self, region: BaseGeometry, tol: float = 1e-6) -> None:
        self.region = region
        self.loose = region.buffer(tol, quad_segs=2)
        shapely.prepare(self.loose)
        self.components = list(shapely.get_parts(region))
        for c in self.components:
            shapely.prepare(c)
        self._vertices: np.ndarray | None = None
        self._graph: csr_array | None = None

    def component_of(self, p: tuple[float, float]) -> int:
        """Index of the component containing (or nearest to) point p [m]."""
        pt = Point(p)
        d = [c.distance(pt) for c in self.components]
        return int(np.argmin(d))

    def straight_ok(self, p: tuple[float, float], q: tuple[float, float]) -> bool:
        """True if the straight segment p → q stays inside the region."""
        if p == q:
            return bool(self.loose.covers(Point(p)))
        return bool(self.loose.covers(LineString([p, q])))

    def _build(self) -> None:
        pts = []
        for c in self.components:
            for ring in [c.exterior, *c.interiors]:
                pts.append(np.asarray(ring.coords)[:-1])
        self._vertices = np.concatenate(pts) if pts else np.zeros((0, 2))
        self._graph = self._visibility(self._vertices, self._vertices)

    def _visibility(self, a: np.ndarray, b: np.ndarray) -> csr_array:
        ia, ib = np.triu_indices(len(a), k=1) if a is b else np.indices((len(a), len(b))).reshape(
            2, -1
        )
        if len(ia) == 0:
            return csr_array((len(a), len(b)))
        segs = shapely.linestrings(np.stack([a[ia], b[ib]], axis=1))
        ok = shapely.covers(self.loose, segs)
        d = np.hypot(*(a[ia[ok]] - b[ib[ok]]).T)
        return csr_array((d, (ia[ok], ib[ok])), shape=(len(a), len(b)))

    def route(self, p: tuple[float, float], q: tuple[float, float]) -> list[tuple[float, float]]:
        """Points p, …, q of the shortest path inside the region [m]; ValueError if none."""
        if self.straight_ok(p, q):
            return [p, q]
        if self._graph is None:
            self._build()
        assert self._vertices is not None and self._graph is not None
        v = self._vertices
        n = len(v)
        ends = np.array([p, q], dtype=float)
        to_ends = self._visibility(v, ends).toarray()  # (n, 2)
        g = np.zeros((n + 2, n + 2))
        base = self._graph.toarray()
        g[:n, :n] = base + base.T
        g[:n, n:] = to_ends
        g[n:, :n] = to_ends.T
        dist, pred = dijkstra(csr_array(g), directed=False, indices=n, return_predecessors=True)
        if not np.isfinite(dist[n + 1]):
            raise ValueError(
                f"unreachable cell: no path inside the field from ({p[0]:.2f}, {p[1]:.2f}) "
                f"to ({q[0]:.2f}, {q[1]:.2f}) (lane frame) that keeps the headland clearance"
            )
        allp = np.concatenate([v, ends])
        chain = [n + 1]
        while chain[-1] != n:
            chain.append(int(pred[chain[-1]]))
        return [tuple(map(float, allp[i])) for i in reversed(chain)]
