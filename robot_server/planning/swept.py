"""Swept area and coverage fraction: what the detector actually covered.

The detector head sweeps a band of width ``sensor_width_m`` centred on the body track (SPEC §4:
swath spacing = swept width), so the swept area is the body track buffered by half that width.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from shapely.geometry import LineString, MultiLineString, Point
from shapely.geometry.base import BaseGeometry

from robot_server.planning.path import CoveragePath, SegmentKind

TRACK_TOLERANCE_M = 0.005
"""A body track is simplified by this much [m] (Douglas-Peucker) before it is buffered: a
survey's track is ~10 points per second of millimetre steps, and GEOS's buffer of the raw line
of a 10 m × 10 m field (10⁵ self-overlapping points) ran for minutes and took gigabytes. 5 mm
moves the band's edge by at most 5 mm against a swath of 0.5–1 m."""


def swept_area(
    track: CoveragePath | Sequence[tuple[float, float]] | np.ndarray,
    sensor_width_m: float,
    *,
    sweeping_only: bool = False,
    yaw: np.ndarray | None = None,
    ahead_m: float = 0.0,
) -> BaseGeometry:
    """Area [m²] swept by the detector along ``track``: the track buffered by sensor_width_m / 2.

    ``track`` is a planned path, or a body track as (N, 2) points [m] in the world frame.
    With a path and ``sweeping_only``, transit segments do not count. With a body track, its
    headings ``yaw`` (N,) [rad] and ``ahead_m`` [m] > 0: the detector's band lies up to that
    far ahead of the body (the scanning arm: ``SweepParams.line_x_max_m``), so the track
    shifted ahead by it sweeps too — the ground a lane's end leaves to the arm, which the
    feet planner stops the body short of (``planning.footprint``).
    """
    if not sensor_width_m > 0:
        raise ValueError(f"sensor_width_m: must be > 0 m, got {sensor_width_m}")
    half = sensor_width_m / 2.0
    if isinstance(track, CoveragePath):
        lines = [
            (s.start, s.end)
            for s in track.segments
            if not (sweeping_only and s.kind is SegmentKind.TRANSIT)
        ]
        if not lines:
            return shapely.Polygon()
        return MultiLineString(lines).buffer(half, quad_segs=8)
    pts = np.asarray(track, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"track: expected (N, 2) points, got shape {pts.shape}")
    if len(pts) == 0:
        return shapely.Polygon()
    if len(pts) == 1:
        return Point(pts[0]).buffer(half, quad_segs=8)
    body = _buffered(pts, half)
    if yaw is None or not ahead_m > 0:
        return body
    th = np.asarray(yaw, dtype=float)
    if th.shape != (len(pts),):
        raise ValueError(f"yaw: expected ({len(pts)},) headings, got shape {th.shape}")
    front = pts + ahead_m * np.c_[np.cos(th), np.sin(th)]
    return body.union(_buffered(front, half))


def _buffered(pts: np.ndarray, half: float) -> BaseGeometry:
    """The line through ``pts`` (N, 2), simplified by ``TRACK_TOLERANCE_M``, buffered by
    ``half`` [m]."""
    line = LineString(pts).simplify(TRACK_TOLERANCE_M, preserve_topology=False)
    return line.buffer(half, quad_segs=8)


def coverage_fraction(
    target: BaseGeometry, swept: BaseGeometry, *, cell_m: float = 0.05
) -> float:
    """Fraction of ``target``'s grid cells whose centre lies in ``swept`` (0…1).

    The grid has ``cell_m`` [m] cells aligned to the target's bounding box; a cell counts as
    part of the target when its centre is in the target (the 0.05 m check of issue 5).
    """
    if not cell_m > 0:
        raise ValueError(f"cell_m: must be > 0 m, got {cell_m}")
    if target.is_empty:
        raise ValueError("target: empty geometry, nothing to cover")
    minx, miny, maxx, maxy = target.bounds
    xs = np.arange(minx + cell_m / 2, maxx, cell_m)
    ys = np.arange(miny + cell_m / 2, maxy, cell_m)
    gx, gy = np.meshgrid(xs, ys)
    gx, gy = gx.ravel(), gy.ravel()
    shapely.prepare(target)
    inside = shapely.contains_xy(target, gx, gy)
    n = int(inside.sum())
    if n == 0:
        raise ValueError(f"target: smaller than one {cell_m} m grid cell")
    shapely.prepare(swept)
    covered = shapely.contains_xy(swept, gx[inside], gy[inside])
    return float(covered.sum()) / n
