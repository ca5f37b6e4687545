"""SILO6 in MuJoCo behind the hardware port (DESIGN "sim", issue 3).

The robot is the generated model ``sim/assets/silo6/silo6.xml`` (``sim.mjcf``); the world is
built from the same ``sim.world.World`` the kinematic backend uses:

- terrain: a plane for ``flat`` and ``slope`` (exact), a MuJoCo height field sampled from
  ``World.height`` for ``rough``, on the coarsest grid whose bilinear cells stay within
  ``hfield_tolerance_m`` of the surface (at most ``hfield_resolution_m``);
- obstacles: one convex prism (mesh) per polygon, ``obstacle_height_m`` tall.

``command(q)`` sets the position-servo targets, ``step(dt)`` runs ``round(dt / timestep)``
physics steps, ``read()`` returns joint angles from ``qpos`` (through a ``SensorSuite`` when
given), contact from the feet's touch sensors (touchdown is *detected*, SPEC §2 phase 3, not
inferred from the planned height), the true pose and the true foot points.

Imperfections (``effects``), each named, seeded and configurable:

- ``sim.effects.Backlash`` (helper B's parameters), applied physically: when a tripod has just
  lifted (its feet's contacts open and ``lift_clearance_m`` above the ground), the body and
  its supporting feet slide sideways by ``slide()`` over ``slide_ramp_s`` (the supporting
  feet slip with it; the encoders see nothing), and while that
  tripod is in transfer the supporting tripod's middle leg (3 or 4, the most loaded, thesis
  Fig. 6.6) yields vertically by the gear play that tilts the body by ``roll_offset()``: the
  inclinometer sees the roll, the encoders (motor side) do not.
- ``sim.effects.FootSlip``: at the physics step a foot's contact closes (before it takes
  load) the foot is displaced by ``offset()`` along the ground and stays there for the rest of
  its support phase (the leg's targets carry the offset, the encoders see it). Lowering the
  foot's friction instead was tried and rejected: the internal forces of a six-legged stance
  then relax through the slippery foot and the robot veers systematically (y −0.25 m over
  7 m whatever the seed), which is not what a zero-mean slip model says.
- ``LegCompliance`` (here): servo stiffness scale per leg (worn gearboxes, flexible links).
- ``MujocoParams.friction`` / ``ground_solref``: slippery or soft ground (slip on slopes).

``read().extras``: ``touchdowns`` (tuple of (leg, x, y, z) true world touchdowns since the
previous read), ``gait_state`` ("support" | "tripod1" | "tripod2"), ``backlash_slides``
(tuple of (t, slide_m)), ``contact_force`` (6,) [N] normal foot forces, ``com`` (3,) [m, world]
whole-robot centre of mass, ``foot_slips`` (tuple of (t, leg, dx, dy)), and with a sensor
suite ``dgps_truth`` (as the kinematic backend); with a ``detector`` (``sim.detector.DetectorSim``)
``detector``: the ``robot_server.port.DetectorSamples`` along the head path sent with
``command_arm`` before the last ``step`` (the scanning arm is not in the MJCF: the head
follows the commanded path exactly from the body's true pose at the start of the step) and
``head_truth_xy`` (K, 2) [m]: where those head samples truly were in the world.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Annotated, Any

import mujoco
import numpy as np
from msgspec import Meta
from shapely.geometry import Polygon

from robot_server import config
from robot_server.model import LEG_NAMES, SILO6, TRIPODS
from robot_server.port import BodyPose, SensorFrame, checked_joint_targets
from sim import mjcf
from sim.detector import DetectorHead
from sim.effects import Backlash, FootSlip, gait_state
from sim.world import World

_Scale = Annotated[float, Meta(gt=0.0, le=2.0)]


@dataclass(frozen=True)
class LegCompliance:
    """Leg compliance: each leg's servo stiffness (kp) and damping (kv) scaled by
    ``stiffness_scale[leg]`` (6,) in (0, 2] (1 = nominal, SPEC §1 leg order FL FR ML MR RL RR).
    Softer legs sag more under load: they tilt the body towards them and shorten the stride."""

    stiffness_scale: Annotated[tuple[_Scale, _Scale, _Scale, _Scale, _Scale, _Scale], Meta(
        description="servo kp/kv scale per leg, FL FR ML MR RL RR")] = (1.0,) * 6

    def validate(self) -> None:
        config.check(self, "leg_compliance")


EXP1_EFFECTS: tuple[Backlash | FootSlip | LegCompliance, ...] = (
    Backlash(shift_m=0.0035, jitter_m=0.001, bias=1.0),
    FootSlip(sigma_m=0.002, max_m=0.01),
    LegCompliance(stiffness_scale=(1.0, 0.7, 1.0, 0.7, 1.0, 0.7)),
)
"""Imperfections calibrated so that an open-loop straight walk drifts like the thesis's EXP-1
(7 m: odometry 0.51 m = 7.3 %, dead reckoning 0.30 m = 4.3 %, veering to one side):

- backlash: 3.5 mm ± 1 mm sideways slide to the left at every tripod lift (38 lifts in 7 m
  with the free gait's 0.18 m per transfer, stroke 0.36 m) with the roll kick slide / K_d
  (K_d = 1.37 m/rad, eq. 6.8): 0.13 m of slides, 4.1 % of the distance with the yaw they cause;
- foot slip: σ = 2 mm at each touchdown (zero mean: a random walk of a few mm, no veer);
- leg compliance: the right legs' servos 30 % softer (a worn side): alone 1.6 % and a 1.8°
  turn to the left over 7 m.

Measured (``tests/mujoco/test_mujoco_walking.py``, docs/mujoco.md): after 7 m the body is
0.36–0.38 m (5.2–5.5 %, seeds 1–3) to the left of its line, turned left 3.5°."""


@dataclass(frozen=True)
class MujocoParams:
    """Settings of the MuJoCo world (the robot's own tuning is ``sim.mjcf.ModelParams``).

    - ``model``: the robot model parameters (servo gains, timestep, foot contact).
    - ``friction``: foot–ground sliding friction coefficient (0.9 dry soil; 0.3–0.5 wet clay or
      loose sand on a slope: feet slip).
    - ``ground_solref``: (time constant [s], damping ratio) of the foot–ground contact; a larger
      time constant = softer ground that the feet sink into.
    - ``contact_threshold_n`` [N]: normal force above which a foot switch reads contact.
    - ``hfield_resolution_m`` [m]: largest grid step of the rough-terrain height field;
      ``hfield_tolerance_m`` [m]: largest bilinear interpolation error allowed (the step is
      chosen from the surface's curvature, ``hfield_step``);
      ``terrain_margin_m`` [m]: how far the height field extends beyond the robot's reach
      from anything it may walk to (field polygon, start, planned path, zones, obstacles).
    - ``obstacle_height_m`` [m]: height of the obstacle prisms.
    - ``slide_ramp_s`` [s]: duration over which a backlash slide takes place.
    - ``settle_s`` [s]: physics time run before t = 0 so the robot starts at rest on its feet.
    - ``lift_clearance_m`` [m]: a foot counts as lifted (and its next contact as a new
      touchdown) once it is this far above the ground; contact flicker at impact is not a
      new touchdown, and a supporting foot that unloads by less (the over-constrained
      six-leg stance) is not a tripod lift for the backlash.
    - ``touchdown_hold``: the leg controller stops a descending leg at the physics step its
      contact switch closes and holds it there until the next command (SPEC §2 phase 3:
      descend *until* the sensor fires). Without it the servo keeps driving the foot towards
      the tick's target, up to one tick of descent (V_3 · 0.1 s = 1 cm) below the contact,
      and the stiff leg jacks the body up and tilts it off the other feet.
    - ``touchdown_preload_m`` [m]: the held foot is pressed this far below its touchdown point
      (as the gait presses landed feet, at most 2 mm): held exactly at first contact (5 N) the
      switch flickered open, the gait missed the touchdown and drove the foot a full tick
      down into the ground (on rough ground: the body on two diagonal feet).
    - ``touchdown_watch_m`` [m]: airborne feet closer than this to the ground are checked at
      every physics step for the hold (farther ones cannot land within one tick).
    """

    model: mjcf.ModelParams = mjcf.ModelParams()
    friction: Annotated[float, Meta(gt=0.0, description=
                        "foot–ground sliding friction coefficient")] = 0.9
    ground_solref: Annotated[tuple[float, float], Meta(description=
                             "(time constant >= 2·timestep [s], damping ratio) of the "
                             "foot–ground contact")] = (0.01, 1.0)
    contact_threshold_n: Annotated[float, Meta(gt=0.0, description=
                                   "normal force a foot switch reads as contact [N]")] = 5.0
    hfield_resolution_m: Annotated[float, Meta(ge=0.005, le=0.2, description=
                                   "largest height-field grid step [m]")] = 0.04
    hfield_tolerance_m: Annotated[float, Meta(gt=0.0, le=0.01, description=
                                  "largest interpolation error allowed [m]")] = 0.0005
    terrain_margin_m: Annotated[float, Meta(gt=0.0, description=
                                "height field beyond the robot's reach [m]")] = 1.0
    obstacle_height_m: Annotated[float, Meta(gt=0.0, description=
                                 "height of the obstacle prisms [m]")] = 0.4
    slide_ramp_s: Annotated[float, Meta(ge=0.0, description=
                            "duration of a backlash slide [s]")] = 0.04
    settle_s: Annotated[float, Meta(ge=0.0, description=
                        "physics time run before t = 0 [s]")] = 0.3
    lift_clearance_m: Annotated[float, Meta(ge=0.0, description=
                                "a foot this high counts as lifted [m]")] = 0.005
    touchdown_hold: Annotated[bool, Meta(description=
                              "stop a descending leg when its contact switch closes")] = True
    touchdown_watch_m: Annotated[float, Meta(ge=0.0, description=
                                 "airborne feet this close are checked every step [m]")] = 0.03
    touchdown_preload_m: Annotated[float, Meta(ge=0.0, description=
                                   "a held foot is pressed this far below touchdown [m]")] = \
        0.002

    def validate(self) -> None:
        self.model.validate()
        config.check(self, "mujoco")
        if not self.ground_solref[0] >= 2 * self.model.timestep:
            raise ValueError(
                f"ground_solref[0] must be >= 2*timestep = {2 * self.model.timestep} s, "
                f"got {self.ground_solref[0]}"
            )


def euler_zyx(r: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of a rotation R = Rz(yaw) Ry(pitch) Rx(roll)."""
    pitch = float(-np.arcsin(np.clip(r[2, 0], -1.0, 1.0)))
    return float(np.arctan2(r[2, 1], r[2, 2])), pitch, float(np.arctan2(r[1, 0], r[0, 0]))


def _quat_from_yaw(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def hfield_step(amplitude_m: float, wavelength_m: float, params: MujocoParams) -> float:
    """Grid step [m] of the rough-terrain height field: the bilinear error of a sum of waves of
    amplitude A whose shortest wavelength is 0.6 λ (``sim.world.Terrain``) is at most
    A k² h² / 8 with k = 2π / (0.6 λ); solve for the tolerance, cap at the largest step, never
    below 5 mm."""
    k = 2 * np.pi / (0.6 * wavelength_m)
    h = np.sqrt(8 * params.hfield_tolerance_m / max(amplitude_m, 1e-9)) / k
    return float(np.clip(h, 0.005, params.hfield_resolution_m))


def robot_reach(robot: SILO6) -> float:
    """Horizontal reach [m] of SILO6's feet from the body centre: the farthest work-volume
    corner (0.74 m with ``wv_half_x`` = 0.18 m) plus the foot radius."""
    r = max(
        float(np.hypot(abs(wv.center_xy[0]) + wv.half_x, abs(wv.center_xy[1]) + wv.half_y))
        for wv in robot.work_volumes
    )
    return r + robot.foot_radius


def terrain_bounds(
    world: World, robot: SILO6, start_xy: np.ndarray, margin: float,
    path_xy: np.ndarray | None = None,
) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) [m, world] of the rough-terrain height field: every place the body
    centre may go — the start, the field polygon, the planned path ``path_xy`` (K, 2) when
    known, the forbidden zones and obstacles — grown by the robot's reach (``robot_reach``)
    plus ``margin``, so no foot leaves the height field."""
    pts = [np.asarray(start_xy, float).reshape(1, 2)]
    if path_xy is not None:
        pts.append(np.asarray(path_xy, float).reshape(-1, 2))
    if world.field is not None:
        pts.append(np.asarray(world.field.exterior.coords))
    for z in world.forbidden:
        pts.append(np.array([[z.x, z.y]]))
    for o in world.obstacles:
        pts.append(np.asarray(o.exterior.coords))
    p = np.concatenate(pts)
    grow = robot_reach(robot) + margin
    lo, hi = p.min(0) - grow, p.max(0) + grow
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def scene_for_world(
    world: World, robot: SILO6, params: MujocoParams, start_xy: np.ndarray,
    path_xy: np.ndarray | None = None,
) -> tuple[str, np.ndarray | None]:
    """MJCF text of the robot in ``world`` and the height-field data (nrow, ncol) normalised
    to [0, 1] (None when the terrain is a plane) over ``terrain_bounds`` (``path_xy`` (K, 2)
    [m]: the planned path, if known). Row i of the data is y = y0 + i·res, column j is
    x = x0 + j·res (MuJoCo's hfield layout)."""
    root = ET.fromstring(mjcf.robot_xml(robot, params.model))
    vis = ET.Element("visual")
    ET.SubElement(vis, "headlight", diffuse="0.6 0.6 0.6", ambient="0.3 0.3 0.3",
                  specular="0 0 0")
    ET.SubElement(vis, "global", offwidth="1920", offheight="1080")
    root.insert(2, vis)
    asset = ET.SubElement(root, "asset")
    ET.SubElement(asset, "texture", type="skybox", builtin="gradient", rgb1="0.3 0.5 0.7",
                  rgb2="0 0 0", width="512", height="3072")
    ET.SubElement(asset, "texture", type="2d", name="ground", builtin="checker", mark="edge",
                  rgb1="0.45 0.4 0.3", rgb2="0.4 0.35 0.25", markrgb="0.8 0.8 0.8",
                  width="300", height="300")
    ET.SubElement(asset, "material", name="ground", texture="ground", texuniform="true",
                  texrepeat="4 4", reflectance="0.05")
    world_el = root.find("worldbody")
    assert world_el is not None
    ET.SubElement(world_el, "light", pos="0 0 4", dir="0 0 -1", directional="true")
    common = {
        "contype": str(mjcf.WORLD_CONTYPE),
        "conaffinity": str(mjcf.WORLD_CONAFFINITY),
        "material": "ground",
        "solref": mjcf._v(*params.ground_solref),
    }
    spec = world.terrain.spec
    data = None
    if spec.type == "rough" and spec.amplitude_m > 0:
        x0, y0, x1, y1 = terrain_bounds(world, robot, start_xy, params.terrain_margin_m,
                                        path_xy)
        res = hfield_step(spec.amplitude_m, spec.wavelength_m, params)
        ncol = int(np.ceil((x1 - x0) / res)) + 1
        nrow = int(np.ceil((y1 - y0) / res)) + 1
        xs = x0 + res * np.arange(ncol)
        ys = y0 + res * np.arange(nrow)
        gx, gy = np.meshgrid(xs, ys)
        h = world.height(np.stack([gx, gy], axis=-1))
        hmin, hmax = float(h.min()), float(h.max())
        span = max(hmax - hmin, 1e-6)
        data = (h - hmin) / span
        rx, ry = (xs[-1] - xs[0]) / 2, (ys[-1] - ys[0]) / 2
        ET.SubElement(asset, "hfield", name="terrain", nrow=str(nrow), ncol=str(ncol),
                      size=mjcf._v(rx, ry, span, 0.1))
        ET.SubElement(world_el, "geom", name="terrain", type="hfield", hfield="terrain",
                      pos=mjcf._v(xs[0] + rx, ys[0] + ry, hmin), **common)
    else:
        # A plane through (0, 0, base_z) with the slope's normal: exact for flat and slope.
        g = world.terrain.gradient(np.zeros(2))
        n = np.array([-g[0], -g[1], 1.0])
        n /= np.linalg.norm(n)
        axis = np.cross([0.0, 0.0, 1.0], n)
        s = float(np.linalg.norm(axis))
        angle = float(np.arcsin(min(s, 1.0)))
        quat = (
            np.array([np.cos(angle / 2), *(np.sin(angle / 2) * axis / s)]) if s > 1e-12
            else np.array([1.0, 0.0, 0.0, 0.0])
        )
        ET.SubElement(world_el, "geom", name="terrain", type="plane", size="0 0 0.05",
                      pos=mjcf._v(0, 0, spec.base_z), quat=mjcf._v(*quat), **common)
    for k, poly in enumerate(world.obstacles):
        _add_obstacle(asset, world_el, world, poly, k, params)
    return mjcf._serialize(root), data


def _add_obstacle(
    asset: ET.Element, world_el: ET.Element, world: World, poly: Polygon, k: int,
    params: MujocoParams,
) -> None:
    """A convex prism over the polygon's convex hull, from below the ground up to
    ``obstacle_height_m`` above its highest ground point (non-convex outlines are covered by
    their hull: conservative for a robot that must keep clear of them)."""
    hull = np.asarray(poly.convex_hull.exterior.coords)[:-1]
    ground = world.height(hull)
    z0, z1 = float(ground.min()) - 0.1, float(ground.max()) + params.obstacle_height_m
    verts = [(*p, z) for z in (z0, z1) for p in hull]
    ET.SubElement(asset, "mesh", name=f"obstacle_{k}",
                  vertex=" ".join(mjcf._v(*v) for v in verts))
    ET.SubElement(world_el, "geom", name=f"obstacle_{k}", type="mesh", mesh=f"obstacle_{k}",
                  contype=str(mjcf.WORLD_CONTYPE), conaffinity=str(mjcf.WORLD_CONAFFINITY),
                  rgba="0.5 0.45 0.4 1")


class MujocoBackend:
    """SILO6 simulated in MuJoCo; implements ``robot_server.port.HardwarePort``.

    Same constructor shape as ``sim.kinematic_backend.KinematicBackend``:

    - ``world``: the true world (terrain → plane or height field, obstacles → prisms).
    - ``robot``: geometry (the MJCF is generated from it).
    - ``start``: x, y, yaw [m, rad] of the start; the body starts level with its feet on the
      ground under ``robot.nominal_feet()`` and the hip plane ``robot.standing_height`` above
      the mean foot height, then settles for ``params.settle_s`` before t = 0.
    - ``effects``: ``Backlash``, ``FootSlip`` (``sim.effects``) and ``LegCompliance``.
    - ``sensors``: a ``sim.sensors.SensorSuite`` (``measure(t, pose, q)`` at every read) or
      None (exact encoders, inclinometer = true roll/pitch, no compass/DGPS).
    - ``seed``: seeds the effects' random draws (MuJoCo itself is deterministic).
    - ``params``: ``MujocoParams``.
    - ``detector``: a ``sim.detector.DetectorSim`` behind ``command_arm`` (None = no arm).
    - ``path_xy``: (K, 2) [m, world] the path the body is planned to walk, if known: the
      rough-terrain height field covers it (``terrain_bounds``); without it, walking farther
      than ``params.terrain_margin_m`` beyond the field polygon (or the start, without a
      field) takes the feet off the height field.
    """

    def __init__(
        self,
        world: World,
        robot: SILO6 | None = None,
        start: BodyPose | None = None,
        effects: Iterable[Any] = (),
        sensors: Any = None,
        seed: int = 0,
        params: MujocoParams | None = None,
        detector: Any = None,
        path_xy: np.ndarray | None = None,
    ) -> None:
        self.world = world
        self.robot = robot or SILO6()
        self.params = params or MujocoParams()
        self.params.validate()
        self.effects = tuple(effects)
        for e in self.effects:
            if not isinstance(e, Backlash | FootSlip | LegCompliance):
                raise ValueError(f"effects: unsupported effect {e!r}")
            e.validate()
        self._backlash = tuple(e for e in self.effects if isinstance(e, Backlash))
        self._slip = tuple(e for e in self.effects if isinstance(e, FootSlip))
        self.sensors = sensors
        self._head = None if detector is None else DetectorHead(detector)
        self._rng = np.random.default_rng(seed)
        start = start or BodyPose(0.0, 0.0)

        xml, hdata = scene_for_world(world, self.robot, self.params,
                                     np.array([start.x, start.y]), path_xy)
        self.model = mujoco.MjModel.from_xml_string(xml)
        if hdata is not None:
            self.model.hfield_data[:] = hdata.ravel()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.dt_physics = float(m.opt.timestep)
        name = mujoco.mj_name2id
        self._foot_geoms = np.array([name(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in LEG_NAMES])
        self._foot_sites = np.array([name(m, mujoco.mjtObj.mjOBJ_SITE, n) for n in LEG_NAMES])
        self._touch_adr = np.array(
            [m.sensor_adr[name(m, mujoco.mjtObj.mjOBJ_SENSOR, f"{n}_touch")] for n in LEG_NAMES]
        )
        self._root = name(m, mujoco.mjtObj.mjOBJ_BODY, mjcf.ROOT_BODY)
        jnames = [f"{n}_{j}_joint" for n in LEG_NAMES for j in mjcf.JOINTS]
        jids = [name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in jnames]
        self._qadr = np.array([m.jnt_qposadr[j] for j in jids])
        anames = [f"{n}_{j}" for n in LEG_NAMES for j in mjcf.JOINTS]
        self._act = np.array([name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in anames])
        if (self._foot_geoms < 0).any() or (self._act < 0).any() or min(jids) < 0:
            raise RuntimeError("generated SILO6 model lacks a named foot, joint or actuator")
        m.geom_friction[self._foot_geoms, 0] = self.params.friction
        for e in self.effects:
            if isinstance(e, LegCompliance):
                scale = np.repeat(np.asarray(e.stiffness_scale, float), 3)
                m.actuator_gainprm[self._act, 0] *= scale
                m.actuator_biasprm[self._act, 1] *= scale
                m.actuator_biasprm[self._act, 2] *= scale

        # Standing start (as the kinematic backend): feet on the ground, body level.
        r0 = BodyPose(start.x, start.y, 0.0, 0.0, 0.0, start.yaw).rotation()
        nominal = self.robot.nominal_feet()
        feet_xy = nominal[:, :2] @ r0[:2, :2].T + np.array([start.x, start.y])
        feet_z = world.height(feet_xy)
        z_body = float(feet_z.mean()) + self.robot.standing_height
        feet_body = (np.column_stack([feet_xy, feet_z]) - [start.x, start.y, z_body]) @ r0
        q, ok = self.robot.inverse_kinematics(feet_body)
        if not ok.all():
            raise ValueError("start pose: the standing footprint is out of the legs' reach")
        d = self.data
        d.qpos[:3] = (start.x, start.y, z_body + 0.002)
        d.qpos[3:7] = _quat_from_yaw(start.yaw)
        d.qpos[self._qadr] = q.ravel()
        self._q_cmd = q.copy()
        self._encoder_offset = np.zeros((6, 3))
        self._slip_body = np.zeros((6, 3))
        self._yield_leg = -1
        self._yield_dz = 0.0
        self._hold = np.full((6, 3), np.nan)
        self._apply_ctrl()
        mujoco.mj_forward(m, d)
        if self.params.settle_s > 0:
            mujoco.mj_step(m, d, nstep=int(round(self.params.settle_s / self.dt_physics)))
        self._t0 = float(d.time)
        self._contact = self._read_contact()
        self._airborne = np.zeros(6, bool)
        self._air_height = np.zeros(6)
        self._state = gait_state(~self._airborne)
        self._ramp_left = 0
        self._ramp_step = np.zeros(3)
        self._touchdowns: list[tuple[int, float, float, float]] = []
        self._slides: list[tuple[float, float]] = []
        self._slips: list[tuple[float, int, float, float]] = []

    # ------------------------------------------------------------------ HardwarePort
    def read(self) -> SensorFrame:
        """The current sensor frame (see the module docstring for ``extras``)."""
        pose = self.truth_pose()
        q = self.data.qpos[self._qadr].reshape(6, 3) - self._encoder_offset
        compass = None
        incl: tuple[float, float] | None = (pose.roll, pose.pitch)
        nmea: tuple[str, ...] = ()
        extras: dict[str, Any] = {
            "touchdowns": tuple(self._touchdowns),
            "gait_state": self._state,
            "backlash_slides": tuple(self._slides),
            "foot_slips": tuple(self._slips),
            "contact_force": self._touch_forces(),
            "com": self.data.subtree_com[self._root].copy(),
        }
        if self.sensors is not None:
            s = self.sensors.measure(self.t, pose, q)
            compass, incl, nmea, q = s.compass_v, s.inclinometer, tuple(s.nmea), s.joint_angles
            extras["dgps_truth"] = s.dgps_truth
        if self._head is not None:
            extras.update(self._head.take_extras())
        self._touchdowns.clear()
        self._slides.clear()
        self._slips.clear()
        return SensorFrame(
            t=self.t,
            joint_angles=np.array(q, dtype=float),
            contact=self._contact.copy(),
            compass_v=compass,
            inclinometer=incl,
            nmea=nmea,
            truth=pose,
            truth_feet=self.truth_feet(),
            extras=extras,
        )

    def command(self, joint_targets: np.ndarray) -> None:
        """Set the joint position targets (6, 3) [rad] of the servos (clamped to ctrlrange)."""
        self._q_cmd = checked_joint_targets(joint_targets)
        self._hold[:] = np.nan
        self._apply_ctrl()

    def command_arm(self, t: np.ndarray, head_body: np.ndarray) -> None:
        """``robot_server.port.ScanningPort``: the detector head's path for the next period,
        sample times ``t`` (K,) [s] and head centres ``head_body`` (K, 3) [m, body frame]; the
        readings (``DetectorSamples``) come in the next ``read().extras["detector"]``. No-op
        without a detector."""
        if self._head is not None:
            self._head.command(t, head_body)

    def step(self, dt: float) -> None:
        """Advance by ``dt`` [s]: ``round(dt / timestep)`` physics steps, then contact
        detection, touchdowns and effects."""
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        start = (self.truth_pose(), self.t) if self._head is not None else None
        n = max(1, int(round(dt / self.dt_physics)))
        m, d = self.model, self.data
        p = self.params
        if self._slip:
            # A slip happens at the first physics step of contact: watch every foot in the air.
            watched = [int(leg) for leg in np.flatnonzero(self._airborne)]
        elif p.touchdown_hold and self._airborne.any():
            # Only feet near the ground and commanded downwards can land within this tick
            # (the watch costs a Python loop over the physics steps: ~10 % on rough ground).
            below = self.robot.forward_kinematics(self._q_cmd)[:, 2] < self.feet_body()[:, 2]
            near = self._airborne & (self._air_height < p.touchdown_watch_m) & below
            watched = [int(leg) for leg in np.flatnonzero(near)]
        else:
            watched = []
        if self._ramp_left == 0 and not watched:
            mujoco.mj_step(m, d, nstep=n)
        else:
            # Step by step: a backlash slide is under way, or a foot in the air may touch down
            # (to slip at the first step of contact, and to be held there).
            thr = p.contact_threshold_n
            sensordata, adr = d.sensordata, self._touch_adr
            for _ in range(n):
                if self._ramp_left > 0:
                    d.qpos[:3] += self._ramp_step
                    self._ramp_left -= 1
                mujoco.mj_step(m, d)
                for leg in watched:
                    if sensordata[adr[leg]] > thr:
                        self._touch_down(leg, hold=p.touchdown_hold)
                        watched = [k for k in watched if k != leg]
        self._after_step()
        if start is not None:  # the head swept its path while the body moved
            self._head.sense(start[0], self.truth_pose(), start[1], dt)

    def close(self) -> None:
        """Nothing to release (the model and data are freed with the object)."""

    # ------------------------------------------------------------------ truth
    @property
    def t(self) -> float:
        """Simulation time [s] since the start (settling excluded)."""
        return float(self.data.time) - self._t0

    def truth_pose(self) -> BodyPose:
        """The true body pose (the free joint), ZYX Euler angles."""
        d = self.data
        r = d.xmat[self._root].reshape(3, 3)
        roll, pitch, yaw = euler_zyx(r)
        p = d.xpos[self._root]
        return BodyPose(float(p[0]), float(p[1]), float(p[2]), roll, pitch, yaw)

    def truth_feet(self) -> np.ndarray:
        """(6, 3) true foot points [m, world]: the lowest point of each foot sphere."""
        feet = self.data.site_xpos[self._foot_sites].copy()
        feet[:, 2] -= self.robot.foot_radius
        return feet

    def feet_body(self) -> np.ndarray:
        """(6, 3) true foot points in the body frame [m] (sphere centre − radius along body z,
        the convention of ``SILO6.forward_kinematics``)."""
        d = self.data
        r = d.xmat[self._root].reshape(3, 3)
        rel = (d.site_xpos[self._foot_sites] - d.xpos[self._root]) @ r
        rel[:, 2] -= self.robot.foot_radius
        return rel

    # ------------------------------------------------------------------ internals
    def _touch_forces(self) -> np.ndarray:
        return self.data.sensordata[self._touch_adr].copy()

    def _read_contact(self) -> np.ndarray:
        return self._touch_forces() > self.params.contact_threshold_n

    def _apply_ctrl(self) -> None:
        q = self._q_cmd
        targets = q.copy()
        offsets = np.zeros((6, 3))
        legs = np.flatnonzero(np.any(self._slip_body != 0.0, axis=1))
        if self._yield_leg >= 0 or len(legs):
            feet = self.robot.forward_kinematics(q)
            feet[legs] += self._slip_body[legs]
            if self._yield_leg >= 0:
                feet[self._yield_leg, 2] += self._yield_dz
            q2, _ = self.robot.inverse_kinematics(feet)
            changed = list(legs) + ([self._yield_leg] if self._yield_leg >= 0 else [])
            targets[changed] = q2[changed]
            if self._yield_leg >= 0:
                # The play is behind the motor: the encoder reads the motor, not the yield.
                offsets[self._yield_leg] = q2[self._yield_leg] - q[self._yield_leg]
        held = ~np.isnan(self._hold[:, 0])
        targets[held] = self._hold[held]
        self._encoder_offset = offsets
        self.data.ctrl[self._act] = targets.ravel()

    def _after_step(self) -> None:
        contact = self._read_contact()
        feet = self.truth_feet()
        self._air_height = feet[:, 2] - self.world.height(feet)
        clear = self._air_height > self.params.lift_clearance_m
        lifted = ~contact & clear & ~self._airborne
        self._airborne |= lifted
        self._slip_body[lifted] = 0.0
        for leg in np.flatnonzero(contact & self._airborne):
            self._touch_down(int(leg))
        self._contact = contact
        # The roll method's state from the feet that have *left* the ground: a supporting
        # foot that merely unloads (< lift_clearance_m, the six-leg stance's redundancy) is
        # not a tripod lift and triggers no backlash slide.
        state = gait_state(~self._airborne)
        if state != self._state:
            self._state = state
            self._apply_backlash(state)
        self._apply_ctrl()

    def _touch_down(self, leg: int, hold: bool = False) -> None:
        """Record the touchdown of ``leg`` at its true foot point, let it slip, and with
        ``hold`` keep its servos at the joint angles of the touchdown until the next
        command."""
        self._airborne[leg] = False
        foot = self.truth_feet()[leg]
        self._touchdowns.append((leg, *map(float, foot)))
        for slip in self._slip:
            self._slip_foot(leg, slip.offset(self._rng))
        if hold:
            feet = self.robot.forward_kinematics(self.data.qpos[self._qadr].reshape(6, 3))
            feet[leg, 2] -= self.params.touchdown_preload_m
            q_hold, _ = self.robot.inverse_kinematics(feet)
            self._hold[leg] = q_hold[leg]
            self._apply_ctrl()

    def _slip_foot(self, leg: int, offset_xy: np.ndarray) -> None:
        """Displace foot ``leg`` by ``offset_xy`` (2,) [m, world] along the ground: its joint
        angles jump to the IK of the displaced foot, and its targets keep the offset."""
        if not np.any(offset_xy):
            return
        d = self.data
        r = d.xmat[self._root].reshape(3, 3)
        off_body = np.array([offset_xy[0], offset_xy[1], 0.0]) @ r
        adr = self._qadr.reshape(6, 3)[leg]
        q = d.qpos[self._qadr].reshape(6, 3).copy()
        feet = self.robot.forward_kinematics(q)
        feet[leg] += off_body
        q_new, _ = self.robot.inverse_kinematics(feet)
        d.qpos[adr] = q_new[leg]
        self._slip_body[leg] += off_body
        self._slips.append((self.t, leg, float(offset_xy[0]), float(offset_xy[1])))
        self._apply_ctrl()

    def _apply_backlash(self, state: str) -> None:
        """A tripod just lifted (or all feet are down again): slide and yield (module doc)."""
        self._yield_leg, self._yield_dz = -1, 0.0
        total = 0.0
        for bl in self._backlash:
            s = bl.slide(state, self._rng)  # type: ignore[arg-type]
            if s == 0.0:
                continue
            total += s
            self._slides.append((self.t, s))
            roll = bl.roll_offset(s)
            support = TRIPODS[1] if state == "tripod1" else TRIPODS[0]
            mid = support[1]
            feet = self.robot.nominal_feet()
            y_pivot = 0.5 * (feet[support[0], 1] + feet[support[2], 1])
            # Rolling the body by `roll` about the line of the outer two feet moves the middle
            # foot by −(y_mid − y_pivot)·roll in the body frame.
            self._yield_leg = mid
            self._yield_dz += -(feet[mid, 1] - y_pivot) * roll
        if total != 0.0 and self.params.slide_ramp_s > 0:
            r = self.data.xmat[self._root].reshape(3, 3)
            side = r[:, 1].copy()
            side[2] = 0.0
            side /= np.linalg.norm(side)
            n = max(1, int(round(self.params.slide_ramp_s / self.dt_physics)))
            self._ramp_step = total * side / n
            self._ramp_left = n
        elif total != 0.0:
            r = self.data.xmat[self._root].reshape(3, 3)
            side = r[:, 1].copy()
            side[2] = 0.0
            self.data.qpos[:3] += total * side / np.linalg.norm(side)
