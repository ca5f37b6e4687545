"""Where SILO6's feet may land and what its arm sweeps: the planning model of SPEC §5 ("the
manipulator must sweep every future foothold before the foot lands on it").

Pure geometry, world frame [m], yaw [rad] counter-clockwise from east. Built from the robot's
work volumes and the gait's candidate footholds (``robot_server.model``), the sweep and the
arm (``robot_server.scanning.SweepParams``/``ArmGeometry``), not from re-typed numbers:

- **Walking straight ahead** (crab angle within ±``crab_tol_rad``, the tracker's corrections)
  the feet land only on the gait's candidate footholds (``model.candidate_footholds``: the
  front part of each work volume), and the gait walks on with only those within
  ``walk_half_m`` of the body's axis swept (``WALK_HALF_M``, measured); the region
  ``Footprint.walk_legs`` is their hull per leg, grown by ``margin_m``. A walk from a to b
  needs that region swept along the whole segment.
- **Spinning in place** the feet land within ``spin_radius_m`` of the body centre: the gait
  spins freely (both ways, 0.053 and 0.08 rad/s) with only a disc of 0.50 m swept, and left
  alone it lands its spinning feet within 0.552 m (``tests/planning/test_footprint.py``
  measures both). A spin at p needs the disc of ``spin_radius_m`` + ``margin_m`` swept.
- **Crab connectors** (sideways while turning) put feet anywhere in the work volumes.
- **Standing at the start** (``scanning.start_footprint``): the operator's cleared ground.
- **The arm** sweeps lateral passes 0.60–0.78 m ahead of the body (``SweepParams``): walking
  from a to b it has swept, when the body reaches b, the strip from ``sweep_back_m`` ahead of
  a (the first pass after a turn lies at the near edge of the band, ``scanning.ArmSweep``) to
  ``sweep_front_m`` ahead of b (the sweep-lead gate's guarantee: front of the work volumes +
  ``min_lead_m``), ``sweep_half_m`` either side (the pass half length at the far edge of the
  band plus the footprint radius, minus the scallops between passes). Spins are not credited
  with any sweeping (conservative); crab connectors neither.

``margin_m`` (default 0.02 m, the tracking accuracy of SPEC §1) covers the path's tracking
error and the offset between the estimated frame in which the robot maps swept ground and the
one in which it places its feet. ``obstacle_clearance`` adds the foot's own radius: footprints
keep that far from obstacles and no-go areas.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import MultiPoint, Point, Polygon
from shapely.geometry.base import BaseGeometry

from robot_server.gait.turning import leg_motion_directions
from robot_server.model import SILO6, candidate_footholds
from robot_server.planning.survey import max_swath_m
from robot_server.port import BodyPose
from robot_server.scanning import (
    START_MARGIN_M,
    ArmGeometry,
    SweepParams,
    pass_half_width,
    start_footprint,
)

SPIN_RADIUS_M = 0.55
"""[m] spinning feet land within this of the body centre (see module docstring: measured)."""

WALK_HALF_M = 0.50
"""[m] walking straight ahead the feet land within this of the body's axis: the gait walks
with only |y| ≤ 0.48 m swept (its middle feet take the inner row of candidates, 0.452 m),
stalls at 0.46 m, and left alone lands them at 0.548 m (``tests/planning/test_footprint.py``)."""


@dataclass(frozen=True)
class Footprint:
    """Body-frame shapes of the planning model (x forward, y left, origin at the body centre).

    - ``walk_legs``: per leg, the convex region [m] of its landing points walking ahead,
      grown by ``margin_m``; ``stand``: every point a foot can touch (the work volumes grown
      by the foot radius), as the robot marks it swept at the start (``START_MARGIN_M``);
      ``spin_radius_m`` [m]: spinning feet land within it (contact points, no margin).
    - ``sweep_back_m``, ``sweep_front_m``, ``sweep_half_m`` [m]: the arm's swept strip along a
      walk (module docstring); ``rated_half_m`` [m]: the part of it where the detector is
      rated to raise alarms, with the tracking error off (``survey.max_swath_m`` / 2);
      ``foot_radius_m`` [m]; ``margin_m`` [m].
    """

    walk_legs: tuple[Polygon, ...]
    stand: Polygon
    spin_radius_m: float
    sweep_back_m: float
    sweep_front_m: float
    sweep_half_m: float
    rated_half_m: float
    foot_radius_m: float
    margin_m: float

    @classmethod
    def silo6(
        cls,
        robot: SILO6 | None = None,
        sweep: SweepParams | None = None,
        arm: ArmGeometry | None = None,
        *,
        margin_m: float = 0.02,
        crab_tol_rad: float = 0.15,
        spin_radius_m: float = SPIN_RADIUS_M,
        walk_half_m: float = WALK_HALF_M,
    ) -> Footprint:
        """The model for ``robot``, ``sweep`` and ``arm`` (defaults: SILO6, the default sweep
        and arm). ``crab_tol_rad`` [rad]: crab angles the tracker uses on a straight walk
        (its lateral law saturates at Kp_α·e = 0.1 rad for e = 0.02 m)."""
        robot = robot or SILO6()
        sweep = sweep or SweepParams()
        arm = arm or ArmGeometry()
        for name, v in (("margin_m", margin_m), ("crab_tol_rad", crab_tol_rad),
                        ("spin_radius_m", spin_radius_m), ("walk_half_m", walk_half_m)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: must be a finite value >= 0, got {v}")
        centres = np.array([wv.center_xy for wv in robot.work_volumes])
        legs = []
        for alpha in (-crab_tol_rad, 0.0, crab_tol_rad):
            v = np.array([math.cos(alpha), math.sin(alpha)])
            dirs = leg_motion_directions(centres, v, 0.0, alpha)
            legs.append([candidate_footholds(robot, i, float(dirs[i])) for i in range(6)])
        walk = []
        for i in range(6):
            pts = np.concatenate([legs[k][i] for k in range(3)])
            inner = pts[np.abs(pts[:, 1]) <= walk_half_m + 1e-9]
            if not len(inner):
                raise ValueError(f"walk_half_m: {walk_half_m} m leaves leg {i + 1} no "
                                 "candidate foothold")
            hull = MultiPoint(inner).convex_hull
            walk.append(hull.buffer(margin_m, join_style="mitre") if margin_m > 0 else hull)
        stand = Polygon(start_footprint(BodyPose(0.0, 0.0), robot, START_MARGIN_M))
        x_front = max(wv.x_range[1] for wv in robot.work_volumes) + robot.foot_radius
        r, g = sweep.footprint_radius_m, sweep.pass_spacing_m
        # Between two passes g apart the round ends of their footprints overlap out to
        # √(r² − (g/2)²) beyond the pass end: the band swept without gaps.
        scallop = math.sqrt(max(r * r - (g / 2) ** 2, 0.0))
        half = min(pass_half_width(sweep, arm, x) for x in (sweep.line_x_min_m,
                                                            sweep.line_x_max_m))
        return cls(
            walk_legs=tuple(walk),
            stand=stand,
            spin_radius_m=spin_radius_m,
            sweep_back_m=sweep.line_x_min_m - r,
            sweep_front_m=x_front + sweep.min_lead_m,
            sweep_half_m=half + scallop,
            rated_half_m=max_swath_m(sweep, arm) / 2.0,
            foot_radius_m=robot.foot_radius,
            margin_m=margin_m,
        )

    @property
    def walk_extent(self) -> tuple[float, float, float]:
        """(front, rear, half width) [m] of the walking feet region (margin included)."""
        x0, y0, x1, y1 = shapely.union_all(self.walk_legs).bounds
        return x1, -x0, max(abs(y0), abs(y1))

    @property
    def spin_disc_m(self) -> float:
        """Radius [m] of the ground a spin needs swept: ``spin_radius_m`` + ``margin_m``."""
        return self.spin_radius_m + self.margin_m

    @property
    def corner_clearance(self) -> float:
        """[m] the farthest a foot (its radius included) reaches from the body centre
        walking ahead: how far an obstacle must be in any direction the body may face."""
        far = max(float(np.max(np.hypot(*np.asarray(leg.exterior.coords).T)))
                  for leg in self.walk_legs)
        return max(far, self.spin_disc_m) + self.foot_radius_m

    @property
    def obstacle_clearance(self) -> tuple[float, float]:
        """(lateral, front) [m]: how far the body centre must stay from an obstacle or no-go
        edge beside it, and ahead of it, so no foot (its radius included) touches it."""
        front, rear, half = self.walk_extent
        lateral = max(half, self.spin_disc_m) + self.foot_radius_m
        return lateral, max(front, rear, self.spin_disc_m) + self.foot_radius_m


def _pose(g: BaseGeometry, x: float, y: float, yaw: float) -> BaseGeometry:
    return affinity.translate(affinity.rotate(g, yaw, origin=(0.0, 0.0), use_radians=True),
                              x, y)


def _unit(a: tuple[float, float], b: tuple[float, float]) -> tuple[np.ndarray, float]:
    d = np.asarray(b, float) - np.asarray(a, float)
    n = float(np.hypot(*d))
    if n < 1e-12:
        raise ValueError(f"segment: {a} → {b} has zero length")
    return d / n, n


def walk_feet(fp: Footprint, a: tuple[float, float], b: tuple[float, float]) -> BaseGeometry:
    """Ground [m, world] the feet may land on walking straight ahead from ``a`` to ``b``
    (body yaw = the segment's heading): per leg the hull of its region at both ends (the
    Minkowski sum of a convex region with the segment)."""
    u, _ = _unit(a, b)
    yaw = math.atan2(u[1], u[0])
    parts = []
    for leg in fp.walk_legs:
        pa = _pose(leg, a[0], a[1], yaw)
        pb = _pose(leg, b[0], b[1], yaw)
        parts.append(shapely.convex_hull(shapely.union(pa, pb)))
    return shapely.union_all(parts)


def spin_feet(fp: Footprint, p: tuple[float, float]) -> BaseGeometry:
    """Ground [m, world] the feet may land on spinning in place at ``p`` (any angle)."""
    return Point(p).buffer(fp.spin_disc_m, quad_segs=16)


def crab_feet(fp: Footprint, a: tuple[float, float], b: tuple[float, float], yaw_a: float,
              yaw_b: float, step_m: float = 0.05) -> BaseGeometry:
    """Ground [m, world] the feet may land on during a crab connector: the body moves from
    ``a`` to ``b`` while its yaw goes from ``yaw_a`` to ``yaw_b`` [rad] (the shortest way);
    the walking direction in the body frame changes, so every point of the work volumes
    (``Footprint.stand`` grown by the margin) counts, at poses ``step_m`` [m] apart."""
    _, n = _unit(a, b)
    dyaw = math.remainder(yaw_b - yaw_a, 2 * math.pi)
    k = max(2, int(math.ceil(max(n / step_m, abs(dyaw) / math.radians(5.0)))) + 1)
    shape = fp.stand.buffer(fp.margin_m, join_style="mitre") if fp.margin_m > 0 else fp.stand
    polys = []
    for s in np.linspace(0.0, 1.0, k):
        polys.append(_pose(shape, a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]),
                           yaw_a + s * dyaw))
    # Consecutive poses are close: the hull of each pair covers the ground swept between.
    return shapely.union_all([shapely.convex_hull(shapely.union(p, q))
                              for p, q in zip(polys[:-1], polys[1:], strict=True)])


def walk_swept(fp: Footprint, a: tuple[float, float], b: tuple[float, float],
               half_m: float | None = None) -> Polygon:
    """Ground [m, world] the arm has swept once the body walked straight ahead from ``a`` to
    ``b``: the strip from ``sweep_back_m`` ahead of a to ``sweep_front_m`` ahead of b,
    ``half_m`` (default ``sweep_half_m``; ``rated_half_m`` for where alarms are rated)
    either side."""
    u, _ = _unit(a, b)
    n = np.array([-u[1], u[0]])
    p0 = np.asarray(a, float) + fp.sweep_back_m * u
    p1 = np.asarray(b, float) + fp.sweep_front_m * u
    w = fp.sweep_half_m if half_m is None else half_m
    return Polygon([p0 - w * n, p1 - w * n, p1 + w * n, p0 + w * n])


def start_ground(fp: Footprint, x: float, y: float, yaw: float) -> BaseGeometry:
    """The start footprint [m, world] at pose (x, y, yaw): marked swept when the robot
    starts (``ScanningUnit.mark_start``)."""
    return _pose(fp.stand, x, y, yaw)


STEP_UNSWEPT_M = 0.03
"""[m² per m of step] unswept ground a step's feet corridor may add to what the start's disc
already has (``step_on_swept``): the raster's ragged rim of a lane's strip, 1.5 cm either
side (a step sideways off the strip adds ~0.8 m² per m)."""


def step_on_swept(fp: Footprint, a: tuple[float, float], b: tuple[float, float],
                  swept: BaseGeometry) -> bool:
    """Whether a straight step from ``a`` to ``b`` [m] at any body heading keeps the feet on
    ``swept`` ground: the corridor of the feet's reach (``obstacle_clearance``, either side)
    adds at most ``STEP_UNSWEPT_M`` per metre of unswept ground to what the disc at ``a``
    already has. A step the sweep gate would hold (sideways onto unswept ground: the arm
    sweeps ahead of the body, not beside it) fails."""
    reach = fp.obstacle_clearance[0]
    pa = Point(a)
    base = pa.buffer(reach).difference(swept).area
    corridor = shapely.LineString([a, b]).buffer(reach)
    return corridor.difference(swept).area - base <= STEP_UNSWEPT_M * pa.distance(Point(b))
