"""The scanning arm: its kinematics, the detector sweep ahead of the body, and the swept ground.

SPEC §1 / thesis B.4 and Table B.1: a 5-DOF manipulator at the front of the body — joint 1
yaw about a vertical axis (link 0.060 m), joints 2 and 3 pitch in the vertical plane (the two
main links, 0.341 m each, reach 0.682 m), joints 4 and 5 wrist pitch and roll (±45°, link
0.200 m) that keep the radially symmetric sensor head level at its working height. SPEC §5:
"the manipulator must sweep every future foothold before the foot lands on it".

The sweep is a raster of lateral passes (across the body, along its y axis) held fixed in the
world while the body walks on: each pass runs along a world line, the next line is laid one
pass spacing ahead of the previous one (or at the front of the reach when the body stands), so
passes are parallel with a constant spacing whatever the body speed, and a standing robot
builds up a lead. Everything in this module is pure except ``ArmSweep``, whose state is the
current pass line.

Frames: body frame (x forward, y left, z up, origin at the body centre on the hip plane);
world frame local east/north metres. Angles [rad].
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated, Protocol

import numpy as np
from msgspec import Meta
from shapely.geometry import LineString, Point

from protocol.messages import Alarm, ForbiddenZone
from robot_server import config
from robot_server.alarms import AlarmMerger, AlarmParams, AlarmRecord, MergeResult
from robot_server.gait.types import GaitCommand, GaitMode
from robot_server.model import SILO6
from robot_server.port import BodyPose


@dataclass(frozen=True)
class ArmGeometry:
    """Scanning manipulator geometry (thesis Table B.1). Lengths [m], body frame, angles [rad].

    - ``base_body`` joint-1 axis foot point: the front face of the body on the hip plane.
    - ``base_link_m`` 0.060 (joint 1 → shoulder, vertical); ``upper_arm_m``, ``forearm_m``
      0.341 each (reach 0.682 m); ``wrist_link_m`` 0.200 (wrist → head centre, hanging).
    - ``yaw_limits`` joint 1; ``wrist_limit`` ±45° on wrist pitch/roll (thesis B.4).
    - ``head_radius_m`` half the head's outer size; ``body_clearance_m`` kept between the
      head and the body's front face.
    """

    base_body: Annotated[tuple[float, float, float], Meta(description=
                         "joint-1 axis foot point, body frame [m]")] = (0.44, 0.0, 0.0)
    base_link_m: Annotated[float, Meta(gt=0.0, description=
                           "joint 1 → shoulder, vertical [m]")] = 0.060
    upper_arm_m: Annotated[float, Meta(gt=0.0, description="upper arm [m]")] = 0.341
    forearm_m: Annotated[float, Meta(gt=0.0, description="forearm [m]")] = 0.341
    wrist_link_m: Annotated[float, Meta(gt=0.0, description=
                            "wrist → head centre, hanging [m]")] = 0.200
    yaw_limits: Annotated[tuple[float, float], Meta(description=
                          "joint-1 limits (min < 0 < max) [rad]")] = (-1.75, 1.75)
    wrist_limit: Annotated[float, Meta(gt=0.0, le=np.pi / 2, description=
                           "± wrist pitch/roll limit (thesis B.4) [rad]")] = np.pi / 4
    head_radius_m: Annotated[float, Meta(gt=0.0, description=
                             "half the head's outer size [m]")] = 0.10
    body_clearance_m: Annotated[float, Meta(description=
                                "kept between the head and the body's front face [m]")] = 0.02

    @property
    def reach(self) -> float:
        """Shoulder-to-wrist reach [m]: 0.341 + 0.341 = 0.682 (SPEC §1)."""
        return self.upper_arm_m + self.forearm_m

    def validate(self) -> None:
        """Raise ValueError naming the first parameter out of bounds."""
        config.check(self)
        if not self.yaw_limits[0] < 0 < self.yaw_limits[1]:
            raise ValueError(f"ArmGeometry.yaw_limits must bracket 0, got {self.yaw_limits}")

    def forward_kinematics(self, q: np.ndarray) -> np.ndarray:
        """Head centre (..., 3) [m, body frame] from joint angles ``q`` (..., 5) [rad].

        q1 yaw of the arm plane (0 = straight ahead, CCW); q2 upper-arm elevation above the
        horizontal; q3 elbow relative to the upper arm (negative = folds down); q4 wrist pitch
        relative to the forearm; q5 wrist roll (does not move the head centre).
        """
        q = np.asarray(q, dtype=float)
        a2 = q[..., 1]
        a3 = a2 + q[..., 2]
        a4 = a3 + q[..., 3]
        r = self.upper_arm_m * np.cos(a2) + self.forearm_m * np.cos(a3) \
            + self.wrist_link_m * np.cos(a4)
        z = self.base_link_m + self.upper_arm_m * np.sin(a2) + self.forearm_m * np.sin(a3) \
            + self.wrist_link_m * np.sin(a4)
        bx, by, bz = self.base_body
        return np.stack([bx + r * np.cos(q[..., 0]), by + r * np.sin(q[..., 0]), bz + z],
                        axis=-1)

    def inverse_kinematics(
        self, head_body: np.ndarray, roll: float = 0.0, pitch: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles (..., 5) [rad] that put the level head at ``head_body`` (..., 3).

        Elbow-up solution; the wrist pitch makes the wrist link hang vertically in the world
        when the body is pitched by ``pitch`` and the roll joint cancels ``roll`` [rad]
        (both within ±``wrist_limit``). Returns ``(q, reachable)``; unreachable targets get
        the nearest stretched configuration, so angles are always finite.
        """
        h = np.asarray(head_body, dtype=float)
        bx, by, bz = self.base_body
        wrist_z = h[..., 2] + self.wrist_link_m
        dx, dy = h[..., 0] - bx, h[..., 1] - by
        q1 = np.arctan2(dy, dx)
        dr = np.hypot(dx, dy)
        dz = wrist_z - (bz + self.base_link_m)
        d2 = dr * dr + dz * dz
        l1, l2 = self.upper_arm_m, self.forearm_m
        c3 = (d2 - l1 * l1 - l2 * l2) / (2 * l1 * l2)
        q3 = -np.arccos(np.clip(c3, -1.0, 1.0))
        q2 = np.arctan2(dz, dr) - np.arctan2(l2 * np.sin(q3), l1 + l2 * np.cos(q3))
        q4 = -np.pi / 2 - q2 - q3 + pitch
        q5 = np.full_like(q1, -roll)
        q = np.stack([q1, q2, q3, q4, q5], axis=-1)
        ok = (np.abs(c3) <= 1.0) & (q1 >= self.yaw_limits[0]) & (q1 <= self.yaw_limits[1])
        ok &= (abs(roll) <= self.wrist_limit) & (abs(pitch) <= self.wrist_limit)
        ok &= h[..., 0] >= bx + self.head_radius_m + self.body_clearance_m
        return q, ok

    def lateral_reach(self, x_body: float, z_body: float) -> float:
        """Largest |y| [m] the head can reach on the body-frame line x = ``x_body`` at height
        ``z_body`` (0 when the line is out of reach)."""
        bx, by, bz = self.base_body
        dz = z_body + self.wrist_link_m - (bz + self.base_link_m)
        r2 = self.reach**2 - dz * dz - (x_body - bx) ** 2
        return float(np.sqrt(r2)) if r2 > 0 else 0.0


@dataclass(frozen=True)
class SweepParams:
    """The detector sweep (all [m], [m/s], [Hz], body frame where a position).

    - ``footprint_radius_m`` radius of ground a pass sweeps on either side of the head track
      (the detector's rated footprint, see ``sim.detector.detectable``).
    - ``overlap`` in [0, 0.9]: fraction of the footprint diameter consecutive passes share;
      pass spacing g = 2 r (1 − overlap).
    - ``half_width_m`` lateral half extent of a pass (middle feet land up to |y| = 0.585).
    - ``line_x_min_m``/``line_x_max_m`` body-frame x band the pass line must lie in.
    - ``head_speed_mps`` speed of the head along a pass; ``sample_rate_hz`` detector samples.
    - ``head_height_m`` working height of the head above the ground; ``standing_height_m``
      hip plane above the ground (SILO6 H_m, eq. 3.18).
    - ``min_lead_m`` swept ground wanted ahead of the farthest front touchdown: the terrain
      map's conservative rasterization (half a 0.01 m cell diagonal, 0.007), the scallops
      between the per-tick capsules of a pass (0.075 − √(0.075² − 0.025²) = 0.004) and one
      tick of walking (0.005): 0.016, rounded up to 0.02 m.
    - ``edge_m`` samples this close to a pass end are flagged (alarms peaking there are left
      to the neighbouring lane).
    - ``swept_margin_m`` + ``swept_margin_sigmas`` · σ_head: a foot lands only where the
      ground this far around it is swept (``TerrainMap.swept_margin``, set every tick by
      ``detection.DetectionPipeline``). The base is ``min_lead_m``'s budget (raster,
      scallops, a tick of walking: 0.02 m); σ_head is the standard deviation of the head's
      estimated world position at a pass's far corners (largest axis of
      ``head_world_covariance`` at (``line_x_max_m``, ±``half_width_m``); at most 0.2 m in
      all, NaN included: no swept ground for a pose that uncertain): the swept map was
      drawn through the pose estimate, whose error there reaches the yaw error times a
      0.97 m lever (MuJoCo rough ground, the 6 m × 5 m field, seed 5: head error p95
      2.8 cm, max 4.0 cm with the EKF's position error p95 1.9 cm and yaw error p95 1.3°; a
      foot landed on ground the head had truly missed by a centimetre with the old fixed
      0.02 m). One σ, not fit to a run: with RTK it adds ~1.4 cm.
    """

    footprint_radius_m: Annotated[float, Meta(gt=0.0, description=
                                  "ground a pass sweeps either side of the head track "
                                  "[m]")] = 0.075
    overlap: Annotated[float, Meta(ge=0.0, le=0.9, description=
                       "footprint fraction consecutive passes share [-]")] = 0.2
    half_width_m: Annotated[float, Meta(gt=0.0, description=
                            "lateral half extent of a pass [m]")] = 0.58
    line_x_min_m: Annotated[float, Meta(description=
                            "body-frame x band of the pass line: min [m]")] = 0.60
    line_x_max_m: Annotated[float, Meta(description="… max, > line_x_min_m [m]")] = 0.78
    head_speed_mps: Annotated[float, Meta(gt=0.0, description=
                              "head speed along a pass [m/s]")] = 0.5
    sample_rate_hz: Annotated[float, Meta(gt=0.0, description="detector samples [Hz]")] = 50.0
    head_height_m: Annotated[float, Meta(gt=0.0, description=
                             "working height of the head above the ground [m]")] = 0.05
    standing_height_m: Annotated[float, Meta(gt=0.0, description=
                                 "hip plane above the ground (H_m, eq. 3.18) [m]")] = 0.30
    min_lead_m: Annotated[float, Meta(ge=0.0, description=
                          "swept ground wanted ahead of the front touchdown [m]")] = 0.02
    edge_m: Annotated[float, Meta(description=
                      "samples this close to a pass end are flagged [m]")] = 0.03
    swept_margin_m: Annotated[float, Meta(ge=0.0, le=0.2, description=
                              "swept ground a foot needs around it, before the pose's "
                              "share [m]")] = 0.02
    swept_margin_sigmas: Annotated[float, Meta(ge=0.0, le=5.0, description=
                                   "… plus this many σ of the head's estimated world "
                                   "position at a pass's far corners [-]")] = 1.0

    @property
    def pass_spacing_m(self) -> float:
        """g = 2 r (1 − overlap) [m]."""
        return 2.0 * self.footprint_radius_m * (1.0 - self.overlap)

    @property
    def head_z_body(self) -> float:
        """Head centre height in the body frame on level ground [m]."""
        return self.head_height_m - self.standing_height_m

    def pass_time_s(self) -> float:
        """Duration of one lateral pass [s] at the full width."""
        return 2.0 * self.half_width_m / self.head_speed_mps

    def advance_rate_mps(self) -> float:
        """How fast the raster of passes advances over the ground [m/s]: one pass spacing per
        pass time, g / T = 0.12 / 2.32 = 0.0517 m/s by default (the body may go no faster
        ahead, ``sweep_lead``)."""
        return self.pass_spacing_m / self.pass_time_s()

    def line_end_radius_m(self) -> float:
        """Distance [m] from the body centre to the far end of a pass line at the far edge of
        the band, hypot(line_x_max, half_width) = 0.97 m: the fastest point of the raster
        when the body turns (``sweep_lead``)."""
        return float(np.hypot(self.line_x_max_m, self.half_width_m))

    def validate(self, arm: ArmGeometry | None = None) -> None:
        """Raise ValueError naming the first bad parameter; with ``arm``, also check that
        both ends of every pass line in the band are within reach."""
        config.check(self)
        if not self.line_x_min_m < self.line_x_max_m:
            raise ValueError(f"SweepParams.line_x_min_m must be < line_x_max_m, got "
                             f"{self.line_x_min_m} >= {self.line_x_max_m}")
        if arm is not None:
            for x in (self.line_x_min_m, self.line_x_max_m):
                pts = np.array([[x, self.half_width_m, self.head_z_body],
                                [x, -self.half_width_m, self.head_z_body]])
                _, ok = arm.inverse_kinematics(pts)
                if not np.all(ok):
                    raise ValueError(
                        f"half_width_m {self.half_width_m} at line x {x} m is out of the "
                        f"arm's reach ({arm.reach} m)"
                    )


TURN_RESTART_RAD = float(np.radians(2.0))
"""A heading change [rad] since the last pass beyond which the next pass restarts at the near
edge of the band (``ArmSweep``): a turn, not the tracker's heading corrections."""

BAND_SLACK_M = 0.03
"""[m] a pass line counts as left behind (a new pass starts) once it lies this far behind the
near edge of the band: a line laid at the near edge (the first after a turn) is not given up
at the first degree the body turns under it (0.6 cos 1° < 0.6), which would restart the pass
every tick of a spin and sweep nothing; 0.03 m lets the body turn 18° under it, and the head
stays clear of the body (0.57 > 0.56 m, ``ArmGeometry.inverse_kinematics``)."""

REACH_MARGIN_M = 0.01
"""[m] passes end this far inside the arm's lateral reach (``pass_half_width``)."""


def pass_half_width(params: SweepParams, arm: ArmGeometry, x_line: float) -> float:
    """Half length [m] of a pass on the body-frame line x = ``x_line`` [m]: the sweep's
    ``half_width_m``, or less where the arm's lateral reach at the head height
    (``ArmGeometry.lateral_reach``) minus ``REACH_MARGIN_M`` is shorter (0.571 m at the far
    edge of the default band, 0.78 m)."""
    return min(params.half_width_m,
               arm.lateral_reach(x_line, params.head_z_body) - REACH_MARGIN_M)


def footprint_extent(robot: SILO6) -> tuple[float, float, float]:
    """(x_front, x_rear, y_max) [m, body frame]: the farthest forward, rearmost and widest
    points a foot can touch, from the work volumes grown by the foot radius."""
    xs = [wv.x_range for wv in robot.work_volumes]
    ys = [max(abs(wv.y_range[0]), abs(wv.y_range[1])) for wv in robot.work_volumes]
    r = robot.foot_radius
    return (max(x[1] for x in xs) + r, min(x[0] for x in xs) - r, max(ys) + r)


START_MARGIN_M = 0.03
"""[m] the start footprint marked swept (``ScanningUnit.mark_start``) is grown by this: more
than the terrain raster's cell diagonal."""


def start_footprint(pose: BodyPose, robot: SILO6, margin_m: float = 0.0) -> np.ndarray:
    """(4, 2) [m, world frame, CCW] rectangle under the robot at start: every point a foot can
    touch without walking (the work volumes grown by the foot radius and ``margin_m``). The
    operator places the robot on cleared ground, so this counts as swept."""
    xf, xr, ym = footprint_extent(robot)
    xf, xr, ym = xf + margin_m, xr - margin_m, ym + margin_m
    corners = np.array([[xr, -ym, 0.0], [xf, -ym, 0.0], [xf, ym, 0.0], [xr, ym, 0.0]])
    return pose.to_world(corners)[:, :2]


@dataclass(frozen=True)
class SweepTick:
    """Where the head was during one control tick.

    ``t`` (K,) [s] sample times; ``head_body`` (K, 3) [m] head centre in the body frame (what
    the arm was commanded to; the simulator places the head from these and the true pose);
    ``head_world`` (K, 2) [m] the same points in the world frame through the *estimated* pose
    (what alarms and the swept map are built from); ``q`` (K, 5) [rad] arm joint targets;
    ``pass_id`` (K,) index of the raster pass each sample belongs to; ``at_edge`` (K,) bool
    samples within ``SweepParams.edge_m`` of a pass end. K = 0 while the arm idles (see
    ``ArmSweep``); ``t_tick`` [s] the tick's start time (None: ``t[0]``).
    """

    t: np.ndarray
    head_body: np.ndarray
    head_world: np.ndarray
    q: np.ndarray
    pass_id: np.ndarray
    at_edge: np.ndarray
    t_tick: float | None = None


class ArmSweep:
    """The raster of lateral passes; one ``step`` per control tick.

    State: the current pass line (world point at its centre, world unit vector along it) and
    the head's signed distance along it. The line is fixed in the world during a pass; a new
    line is laid ``pass_spacing_m`` ahead of the previous one, clamped into the reachable
    band ``[line_x_min_m, line_x_max_m]`` of the body frame. When the next line would lie
    less than a quarter pass spacing ahead of the last one (the band's front is reached and
    the body stands) at the same heading (within 2°), the arm idles at the end of its pass
    instead of sweeping the same ground again: a standing robot's clusters then close (the
    merger's ``close_after_s``) and become alarms, and no zone is issued twice. After a turn
    (heading changed by more than 2° since the last pass) the next line is laid at the near
    edge of the band again, like the first one.
    """

    def __init__(self, params: SweepParams | None = None, arm: ArmGeometry | None = None):
        self.params = params or SweepParams()
        self.arm = arm or ArmGeometry()
        self.arm.validate()
        self.params.validate(self.arm)
        self._centre: np.ndarray | None = None
        self._prev_centre: np.ndarray | None = None
        self._along = np.zeros(2)
        self._s = 0.0
        self._dir = 1.0
        self._half = self.params.half_width_m
        self._t_last: float | None = None
        self._pass = -1
        self.idle = False
        """True while the arm waits at the end of a completed pass (nothing new to sweep)."""

    def _line_x_body(self, pose: BodyPose, centre: np.ndarray | None = None) -> float:
        centre = self._centre if centre is None else centre
        assert centre is not None
        c, s = np.cos(pose.yaw), np.sin(pose.yaw)
        d = centre - np.array([pose.x, pose.y])
        return float(c * d[0] + s * d[1])

    def _turned(self, pose: BodyPose) -> bool:
        """Whether the heading changed by more than ``TURN_RESTART_RAD`` since the last pass."""
        along = np.array([-np.sin(pose.yaw), np.cos(pose.yaw)])
        cross = float(self._along[0] * along[1] - self._along[1] * along[0])
        dot = float(self._along @ along)
        return abs(np.arctan2(cross, dot)) > TURN_RESTART_RAD

    def _new_pass(self, pose: BodyPose) -> None:
        p = self.params
        if self._centre is None or self._turned(pose):
            # The first line, and the first after a turn, at the near edge of the band: it
            # overlaps the ground the feet stand on (the start footprint, the ground around a
            # spin), so no strip between it and the feet is left unswept. Laid further out
            # (the previous line's distance + the spacing, clamped to the far edge while the
            # body turns in place), the passes after a spin would leave a strip 0.09 m wide
            # (0.78 − 0.075 − 0.616) unswept right in front of the feet.
            x_line = p.line_x_min_m
        else:
            x_line = self._line_x_body(pose) + p.pass_spacing_m
        x_line = float(np.clip(x_line, p.line_x_min_m, p.line_x_max_m))
        c, s = np.cos(pose.yaw), np.sin(pose.yaw)
        self._prev_centre = self._centre
        self._centre = np.array([pose.x + c * x_line, pose.y + s * x_line])
        self._along = np.array([-s, c])
        self._half = pass_half_width(p, self.arm, x_line)
        self._dir = -self._dir if self._t_last is not None else 1.0
        self._pass += 1
        self._s = -self._dir * self._half

    def _repeats_last_line(self, pose: BodyPose) -> bool:
        """Whether a new pass now would sweep (nearly) the same line as the last one."""
        if self._centre is None:
            return False
        p = self.params
        x_prev = self._line_x_body(pose)
        advance = min(x_prev + p.pass_spacing_m, p.line_x_max_m) - x_prev
        return (x_prev >= p.line_x_min_m and advance < 0.25 * p.pass_spacing_m
                and not self._turned(pose))

    def lead_m(self, pose: BodyPose, robot: SILO6) -> float:
        """Swept lead [m]: how far the front edge of the last *completed* pass lies ahead of
        the farthest forward touchdown (body x of that line + footprint radius − the front of
        the work volumes grown by the foot radius). Negative: the feet could outrun the sweep.
        Before the first pass is complete: −inf (the robot waits for it)."""
        done = self._centre if self.idle else self._prev_centre
        if done is None:
            return -np.inf
        return self._line_x_body(pose, done) + self.params.footprint_radius_m \
            - footprint_extent(robot)[0]

    def step(self, t: float, dt: float, pose: BodyPose) -> SweepTick:
        """Head samples over the tick ``[t, t + dt)`` with the body at ``pose`` (estimated).

        Passes switch when the head reaches the end of the line or the line leaves the
        reachable band (the body walked past it)."""
        p = self.params
        n = max(1, int(round(dt * p.sample_rate_hz)))
        ts = t + np.arange(n) * (dt / n)
        if self._centre is None:
            self._new_pass(pose)
        c, s = np.cos(pose.yaw), np.sin(pose.yaw)
        world = np.empty((n, 2))
        pid = np.empty(n, dtype=int)
        edge = np.empty(n, dtype=bool)
        keep = np.ones(n, dtype=bool)
        ds = p.head_speed_mps * dt / n
        for i in range(n):
            x_line = self._line_x_body(pose)
            if abs(self._s) > self._half + 1e-9 or x_line < p.line_x_min_m - BAND_SLACK_M:
                self.idle = self._repeats_last_line(pose)
                if self.idle:
                    keep[i] = False
                    continue
                self._new_pass(pose)
            world[i] = self._centre + self._s * self._along
            pid[i] = self._pass
            edge[i] = abs(self._s) >= self._half - p.edge_m
            self._s += self._dir * ds
        self._t_last = t
        world, pid, edge, ts = world[keep], pid[keep], edge[keep], ts[keep]
        d = world - np.array([pose.x, pose.y])
        body = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1],
                                np.full(len(world), p.head_z_body)])
        q, _ = self.arm.inverse_kinematics(body, pose.roll, pose.pitch)
        return SweepTick(ts, body, world, q.reshape(-1, 5), pid, edge, t)


def head_world_covariance(
    pose_cov: np.ndarray, yaw: float, head_body_xy: np.ndarray, arm_sigma_m: float = 0.0
) -> np.ndarray:
    """(2, 2) [m²] covariance of the head's world position.

    Head p_w = p + R(ψ) h with the pose (x, y, ψ) ~ N(·, Σ) (3×3 EKF covariance, SPEC §3) and
    h the head in the body frame (arm forward kinematics, std ``arm_sigma_m`` per axis):
        J = ∂p_w/∂(x, y, ψ) = [[1, 0, −sinψ hx − cosψ hy], [0, 1, cosψ hx − sinψ hy]]
        Σ_w = J Σ Jᵀ + R (σ_arm² I) Rᵀ
    """
    hx, hy = float(head_body_xy[0]), float(head_body_xy[1])
    c, s = np.cos(yaw), np.sin(yaw)
    J = np.array([[1.0, 0.0, -s * hx - c * hy], [0.0, 1.0, c * hx - s * hy]])
    return J @ np.asarray(pose_cov, dtype=float) @ J.T + arm_sigma_m**2 * np.eye(2)


@dataclass(frozen=True)
class SweepLead:
    """Whether the sweep keeps ahead of the feet: ``ok``; ``speed_factor`` in [0, 1] to apply
    to both the body speed and the yaw rate; ``reason`` empty when nothing limits."""

    ok: bool
    speed_factor: float
    reason: str


def sweep_lead(
    command: GaitCommand,
    lead_m: float,
    params: SweepParams,
    robot: SILO6,
) -> SweepLead:
    """Speed gating that keeps the detector sweep ahead of the feet (SPEC §5).

    - The sweep lays a pass of spacing g every pass time T, so ground ahead is swept at the
      rate g / T [m/s]; the body must not advance faster, counting the fastest point of the
      pass line when turning: |V cos α| + |ω| ρ_line ≤ g / T, ρ_line the distance from the
      body centre to the end of a pass line. The factor scales V and ω together.
    - Walking away from the swept side (V cos α < 0, backwards or sideways beyond the
      sector) cannot be swept ahead: stop.
    - Crabbing drifts footholds sideways by (x_line − x_foot) tan α before they land; beyond
      the sweep's half width the outer footholds leave swept ground: stop.
    - ``lead_m`` (from ``ArmSweep.lead_m``) below ``min_lead_m``: stop until the arm has
      rebuilt the lead (the arm keeps sweeping while the body stands).
    """
    v, alpha, w = command.speed, command.crab_angle, command.yaw_rate
    if command.mode is GaitMode.SPIN:
        v = 0.0
    if v <= 1e-9 and abs(w) <= 1e-9:
        return SweepLead(True, 1.0, "")
    if lead_m < params.min_lead_m - 1e-9:
        return SweepLead(False, 0.0, f"sweep lead {lead_m:.3f} m below "
                                     f"{params.min_lead_m:.3f} m: waiting for the arm")
    v_fwd = v * np.cos(alpha)
    if v > 1e-9 and v_fwd < -1e-9:
        return SweepLead(False, 0.0, f"crab angle {np.degrees(alpha):.1f}° walks away from "
                                     "the swept ground ahead")
    x_front, x_rear, y_max = footprint_extent(robot)
    y_swept = params.half_width_m + params.footprint_radius_m
    x_line = 0.5 * (params.line_x_min_m + params.line_x_max_m)
    if v > 1e-9:
        # The nominal footholds (work-volume centres) must stay inside the swept strip.
        t_alpha = abs(np.tan(alpha)) if v_fwd > 1e-9 else np.inf
        for wv in robot.work_volumes:
            cx, cy = wv.center_xy
            if abs(cy) + (x_line - cx) * t_alpha > y_swept:
                return SweepLead(False, 0.0, f"crab angle {np.degrees(alpha):.1f}° drifts "
                                             "footholds out of the swept strip")
    rate = params.advance_rate_mps()
    rho_line = params.line_end_radius_m()
    demand = abs(v_fwd) + abs(w) * rho_line
    if demand <= rate:
        return SweepLead(True, 1.0, "")
    factor = rate / demand
    return SweepLead(True, float(factor),
                     f"sweep rate {rate:.4f} m/s limits the body to {100 * factor:.0f} %")


SPIN_MIN_SWEPT = 0.99
"""Fraction of the spin disc's probe points (``walks_on_swept_ground``, 960 on a 0.57 m disc)
that must be swept for a turn in place to go at the tracker's rate. All of them held the
10 m survey's turns at the sweep's 0.053 rad/s instead of 0.08 for one unswept probe at the
disc's rim (a 1 cm raster cell beside the lane just walked, after 1–2 cm of tracking error):
a third of every lane-start spin. A few cells at the rim cannot hold a turn: the foothold
search keeps each foot on swept ground anyway."""


def walks_on_swept_ground(command: GaitCommand, pose: BodyPose, robot: SILO6,
                          swept: Callable[[np.ndarray], np.ndarray],
                          distance_m: float = 0.3, grid_m: float = 0.03,
                          spin_radius_m: float | None = None,
                          min_swept: float = 0.5) -> bool:
    """Whether the feet keep swept ground to land on while the body moves ``distance_m``
    [m] as ``command`` asks (or, spinning, turns by ``distance_m`` / 0.6 m rad): the robot may
    then go there without waiting for the arm — back along its own track, sideways onto a
    lane already swept, on along ground the arm swept ahead. Checked at every third of the
    motion over each leg's work volume grown by the foot radius: at least ``min_swept`` of
    each leg's is swept (all of it for a turn in place) — or, walking, no less than is swept
    where the body stands now (a leg whose reach is short of swept ground where it stands
    loses none: it stands there already). The foothold search keeps each foot
    on the swept part (the terrain map forbids the rest), so this only decides whether the
    body need wait. Asking the whole reach to be swept held the body whenever the arm's lead
    fell a few millimetres short, often with a tripod in phase 2, whose footholds were then
    searched again for a standing body and not found; and a robot backing out with its body
    turned reaches beyond its own track with its outer feet (the 10 m survey, seed 0: stuck
    beside one object for good at 776 s with it; without, no stuck event in 3,660 s). And a
    robot stopped with its front feet's reach two-thirds unswept (the arm had not led it
    there) could not back out along its own track though every step back gained swept
    ground (the 8 m × 6 m L, kinematic, seed 5: six back-outs held at one spot).
    ``swept`` answers for world points (..., 2).

    ``spin_radius_m`` [m]: for a turn in place, the ground its feet need is the disc of that
    radius instead, ``SPIN_MIN_SWEPT`` of it swept (``planning.footprint``: the gait spins
    with its feet within 0.55 m of the centre; the planner turns only where that disc, plus
    its margin, is swept)."""
    spinning = command.mode is GaitMode.SPIN or command.speed <= 1e-9
    if spinning and spin_radius_m is not None:
        rr, aa = np.meshgrid(np.arange(0.0, spin_radius_m + 1e-9, grid_m),
                             np.linspace(0.0, 2 * np.pi, 48, endpoint=False))
        disc = np.column_stack([pose.x + (rr * np.cos(aa)).ravel(),
                                pose.y + (rr * np.sin(aa)).ravel()])
        return bool(np.mean(swept(disc)) >= SPIN_MIN_SWEPT - 1e-12)
    if spinning:
        min_swept = 1.0
    r = robot.foot_radius
    legs = []
    for wv in robot.work_volumes:
        (x0, x1), (y0, y1) = wv.x_range, wv.y_range
        gx, gy = np.meshgrid(np.arange(x0 - r, x1 + r + 1e-9, grid_m),
                             np.arange(y0 - r, y1 + r + 1e-9, grid_m))
        legs.append(np.column_stack([gx.ravel(), gy.ravel()]))
    sizes = [len(p) for p in legs]
    pts = np.vstack(legs)
    c, s = np.cos(pose.yaw), np.sin(pose.yaw)
    need = np.full(len(sizes), min_swept)
    for f in np.linspace(0.0, 1.0, 4):
        if spinning:
            dyaw = np.sign(command.yaw_rate) * f * distance_m / 0.6
            cy, sy = np.cos(pose.yaw + dyaw), np.sin(pose.yaw + dyaw)
            ox, oy = pose.x, pose.y
        else:
            a = pose.yaw + command.crab_angle
            ox, oy = pose.x + f * distance_m * np.cos(a), pose.y + f * distance_m * np.sin(a)
            cy, sy = c, s
        ok = swept(np.column_stack([ox + cy * pts[:, 0] - sy * pts[:, 1],
                                    oy + sy * pts[:, 0] + cy * pts[:, 1]]))
        frac = np.array([part.mean() for part in np.split(ok, np.cumsum(sizes)[:-1])])
        if f == 0.0 and not spinning:
            need = np.minimum(need, frac)  # where it stands: its feet are there already
        if np.any(frac < need - 1e-12):
            return False
    return True


class SweptGround(Protocol):
    """What the scanning unit needs of the gait's terrain map (``gait.terrain.TerrainMap``,
    built with ``require_swept=True`` so unswept ground is forbidden to the feet)."""

    def add_zone(self, zone: ForbiddenZone) -> ForbiddenZone:
        ...

    def swept(self, xy: np.ndarray) -> np.ndarray:
        ...

    def mark_swept_polygon(self, coords: np.ndarray) -> None:
        ...

    def remove_forbidden(self, x: float, y: float, radius: float | None = None) -> int:
        ...

    swept_margin: float
    """[m] swept ground a foot needs around it (``SweepParams.swept_margin_m``)."""


RecordAlarm = Callable[[AlarmRecord], Alarm | None]
"""Records a located object as an alarm (the robot's outbox: it assigns the alarm's id) and
returns the alarm, or None when it could not be recorded (held for later)."""


@dataclass(frozen=True)
class ScanResult:
    """What ``ScanningUnit.process`` did with one tick's readings: the merger's ``merge``
    result, the ``alarms`` recorded (one per ``merge.alarms`` entry; None where recording
    failed) and the ``swept`` polygons (M, 2) [m, world] marked."""

    merge: MergeResult = field(default_factory=MergeResult)
    alarms: tuple[Alarm | None, ...] = ()
    swept: tuple[np.ndarray, ...] = ()


class ScanningUnit:
    """The robot side of detection, once per control tick, in two halves around the sensor:

        tick = unit.sweep(t, dt, pose_est)              # head samples (arm targets)
        signals = <detector readings at tick.head_body> # hardware, or sim.detector
        result = unit.process(tick, signals, pose_cov, fix_quality, hdop, record=outbox)

    ``process`` records the located objects as alarms (``record``), then adds the forbidden
    zones, withdraws the provisional zones the final ones replace and marks the swept ground
    in ``terrain`` (if given) *before* returning, so the gait's next foothold search already
    respects them.
    """

    def __init__(self, *, sweep: SweepParams | None = None, arm: ArmGeometry | None = None,
                 alarm: AlarmParams | None = None,
                 terrain: SweptGround | None = None) -> None:
        self.arm_sweep = ArmSweep(sweep, arm)
        self.merger = AlarmMerger(alarm)
        self.terrain = terrain
        self._pose = BodyPose(0.0, 0.0)
        self._last: tuple[int, np.ndarray] | None = None  # (pass id, world xy) of last sample

    def mark_start(self, pose: BodyPose, robot: SILO6,
                   margin_m: float = START_MARGIN_M) -> np.ndarray:
        """Mark the start footprint (``start_footprint`` grown by ``margin_m`` [m], more than
        the terrain raster's cell diagonal) as swept; returns its polygon."""
        poly = start_footprint(pose, robot, margin_m)
        if self.terrain is not None:
            self.terrain.mark_swept_polygon(poly)
        return poly

    def sweep(self, t: float, dt: float, pose: BodyPose) -> SweepTick:
        """The head samples of this tick (``ArmSweep.step``)."""
        self._pose = pose
        return self.arm_sweep.step(t, dt, pose)

    def process(self, tick: SweepTick, signals: np.ndarray, pose_cov: np.ndarray,
                fix_quality: int = 0, hdop: float | None = None,
                head_height: np.ndarray | None = None,
                record: RecordAlarm | None = None) -> ScanResult:
        """Swept ground, alarms and forbidden zones from this tick's readings.

        ``signals`` (K,) detector readings at ``tick``'s samples; ``pose_cov`` (3, 3) EKF
        covariance of (x, y, yaw) [m², rad²]; ``head_height`` (K,) [m] the head's IR height
        readings (``DetectorSamples.head_height``; None: the nominal height); ``record``
        turns a located object into an alarm (None: no alarm is recorded, zones carry no
        alarm id)."""
        mid = tick.head_body[len(tick.head_body) // 2, :2] if len(tick.t) else np.zeros(2)
        cov = head_world_covariance(pose_cov, self._pose.yaw, mid,
                                    self.merger.params.arm_sigma_m)
        merged = self.merger.feed(tick.t, tick.head_world, signals, cov, fix_quality, hdop,
                                  tick.at_edge, now=tick.t_tick, head_height=head_height)
        return self._apply(merged, self.swept_polygons(tick), record)

    def flush(self, record: RecordAlarm | None = None) -> ScanResult:
        """Close every open cluster (end of the mission) and apply the result as ``process``
        does."""
        return self._apply(self.merger.flush(), [], record)

    def _apply(self, merged: MergeResult, polys: list[np.ndarray],
               record: RecordAlarm | None) -> ScanResult:
        alarms = tuple(record(a) if record is not None else None for a in merged.alarms)
        if self.terrain is not None:
            # Zones first: a foothold search between the two calls must not see the new
            # swept ground without the object found in it.
            for z in merged.zones:
                self.terrain.add_zone(z)
            for a, alarm in zip(merged.alarms, alarms, strict=True):
                self.terrain.add_zone(a.zone(alarm.id if alarm is not None else None))
            # The final zones are in: the provisional ones they replace can go.
            for z in merged.withdrawn:
                self.terrain.remove_forbidden(z.x, z.y, z.radius)
            for poly in polys:
                self.terrain.mark_swept_polygon(poly)
        return ScanResult(merged, alarms, tuple(polys))

    def swept_polygons(self, tick: SweepTick) -> list[np.ndarray]:
        """Polygons (M, 2) [m, world] of the ground this tick's samples swept: per pass, the
        head track (joined to the previous tick's last sample of the same pass) grown by the
        footprint radius. Pass changes are not swept (the head jumps between lines)."""
        r = self.arm_sweep.params.footprint_radius_m
        out: list[np.ndarray] = []
        if not len(tick.t):
            return out
        for pid in np.unique(tick.pass_id):
            pts = tick.head_world[tick.pass_id == pid]
            if self._last is not None and self._last[0] == pid:
                pts = np.vstack([self._last[1][None, :], pts])
            geom = LineString(pts).buffer(r, quad_segs=8) if len(pts) > 1 \
                else Point(pts[0]).buffer(r, quad_segs=8)
            out.append(np.asarray(geom.exterior.coords))
        self._last = (int(tick.pass_id[-1]), tick.head_world[-1].copy())
        return out
