"""A fast kinematic simulator of SILO6 behind the hardware port (DESIGN "sim").

No dynamics: the joints reach their targets at once, and the body goes where its supporting
feet put it.

- Feet in contact are fixed points of the world.
- Each step the body pose is the rigid transform that best maps the supporting feet's
  commanded body-frame positions (FK of the commanded joints) onto their world positions
  (least squares, Kabsch). With three non-collinear feet that agree with the commands the fit
  is exact.
- A supporting foot whose commanded position rises above its world point (by more than
  ``lift_tol_m``) leaves contact; the fit is redone without it.
- A foot in the air follows the body; it touches down (contact = True) where its path
  crosses the terrain, at the terrain height.
- Effects (``sim.effects``) add the imperfections of the real machine: backlash slides and roll
  kicks at tripod lifts, foot slip at touchdown.

``read()`` returns the true joint angles and contacts, the true pose and feet, and — when a
sensor suite is given — its compass, inclinometer, DGPS NMEA and quantized encoders. Extras:
``touchdowns`` (tuple of (leg, x, y, z) true world touchdowns since the previous read),
``gait_state`` ("support" | "tripod1" | "tripod2"), ``backlash_slides`` (tuple of (t, slide_m)
since the previous read), with sensors ``dgps_truth`` (``SensorReadings.dgps_truth``) and, with
a ``detector`` (``sim.detector.DetectorSim``), ``detector``: the ``robot_server.port.
DetectorSamples`` along the head path sent with ``command_arm`` before the last ``step``
(the head follows the commanded path exactly from the body's true pose at the step's start)
and ``head_truth_xy`` (K, 2) [m]: where those head samples truly were in the world.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from robot_server.model import SILO6
from robot_server.port import BodyPose, SensorFrame, checked_joint_targets
from sim.detector import DetectorHead
from sim.effects import Backlash, Effect, FootSlip, gait_state
from sim.world import World


def fit_rigid(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation R (3, 3) and translation p (3,) minimising Σ |R a_i + p − b_i|² for point
    sets ``a``, ``b`` (n, 3), n >= 3 (Kabsch / Umeyama without scale; det R = +1)."""
    n = len(a)
    # = a.mean(axis=0), b.mean(axis=0) (the same sum and division) without mean's overhead.
    ca, cb = np.add.reduce(a, axis=0) / n, np.add.reduce(b, axis=0) / n
    h = (a - ca).T @ (b - cb)
    u, _, vt = np.linalg.svd(h)
    r = vt.T @ u.T
    if _det3(r) < 0:  # a reflection: flip the weakest axis
        vt[2] *= -1.0
        r = vt.T @ u.T
    return r, cb - r @ ca


def _det3(m: np.ndarray) -> float:
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()  # plain floats: far cheaper than np.linalg
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def euler_zyx(r: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of a rotation R = Rz(yaw) Ry(pitch) Rx(roll)."""
    pitch = float(-np.arcsin(min(max(float(r[2, 0]), -1.0), 1.0)))  # clip, in plain floats
    return float(np.arctan2(r[2, 1], r[2, 2])), pitch, float(np.arctan2(r[1, 0], r[0, 0]))


def _rx(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


class KinematicBackend:
    """SILO6 as a kinematic simulation; implements ``robot_server.port.HardwarePort``.

    - ``world``: the true world (terrain heights decide touchdowns).
    - ``robot``: geometry for FK/IK.
    - ``start``: x, y, yaw [m, rad] of the start; the body starts level, with the feet on the
      ground under ``robot.nominal_feet()`` and the hip plane ``robot.standing_height`` above
      the mean foot height (start.z/roll/pitch are ignored). Default: origin, yaw 0.
    - ``effects``: ``Backlash`` / ``FootSlip`` instances.
    - ``sensors``: a ``sim.sensors.SensorSuite`` (its ``measure(t, truth, q)`` is called at
      each ``read``), or None: no compass/inclinometer/DGPS, exact encoders.
    - ``seed``: seeds the effects' random draws.
    - ``lift_tol_m`` [m]: how far a supporting foot's command must rise above its world point
      before it leaves the ground.
    """

    def __init__(
        self,
        world: World,
        robot: SILO6 | None = None,
        start: BodyPose | None = None,
        effects: Iterable[Effect] = (),
        sensors: Any = None,
        seed: int = 0,
        lift_tol_m: float = 5e-4,
        detector: Any = None,
    ) -> None:
        self.world = world
        self.robot = robot or SILO6()
        self.effects = tuple(effects)
        for e in self.effects:
            e.validate()
        self._backlash = tuple(e for e in self.effects if isinstance(e, Backlash))
        self._slip = tuple(e for e in self.effects if isinstance(e, FootSlip))
        self.sensors = sensors
        self._head = None if detector is None else DetectorHead(detector)
        self._rng = np.random.default_rng(seed)
        self.lift_tol_m = float(lift_tol_m)
        start = start or BodyPose(0.0, 0.0)

        # Standing start: feet on the ground under the nominal footprint, body level.
        r0 = BodyPose(start.x, start.y, 0.0, 0.0, 0.0, start.yaw).rotation()
        nominal = self.robot.nominal_feet()
        feet_xy = nominal[:, :2] @ r0[:2, :2].T + np.array([start.x, start.y])
        feet_z = self.world.height(feet_xy)
        z_body = float(feet_z.mean()) + self.robot.standing_height
        self._p = np.array([start.x, start.y, z_body])
        self._r_leg = r0
        self._feet_w = np.column_stack([feet_xy, feet_z])
        feet_body = (self._feet_w - self._p) @ r0
        q, ok = self.robot.inverse_kinematics(feet_body)
        if not ok.all():
            raise ValueError("start pose: the standing footprint is out of the legs' reach")
        self._q = q
        self._feet_body_cmd = self.robot.forward_kinematics(q)
        self._contact = np.ones(6, bool)
        self._blocked = np.zeros((6, 3))
        self._roll_offset = 0.0
        self._state = "support"
        self._state_of: dict[bytes, str] = {}  # gait_state per contact pattern (64 at most)
        self._t = 0.0
        self._touchdowns: list[tuple[int, float, float, float]] = []
        self._slides: list[tuple[float, float]] = []
        self._closed = False

    # ------------------------------------------------------------------ HardwarePort
    def read(self) -> SensorFrame:
        """The current sensor frame (see the module docstring for ``extras``)."""
        pose = self.truth_pose()
        q = self.joint_angles()
        compass = incl = None
        nmea: tuple[str, ...] = ()
        extras: dict[str, Any] = {
            "touchdowns": tuple(self._touchdowns),
            "gait_state": self._state,
            "backlash_slides": tuple(self._slides),
        }
        if self.sensors is not None:
            s = self.sensors.measure(self._t, pose, q)
            compass, incl, nmea, q = s.compass_v, s.inclinometer, tuple(s.nmea), s.joint_angles
            extras["dgps_truth"] = s.dgps_truth
        if self._head is not None:
            extras.update(self._head.take_extras())
        self._touchdowns.clear()
        self._slides.clear()
        return SensorFrame(
            t=self._t,
            joint_angles=q,
            contact=self._contact.copy(),
            compass_v=compass,
            inclinometer=incl,
            nmea=nmea,
            truth=pose,
            truth_feet=self.truth_feet(),
            extras=extras,
        )

    def command(self, joint_targets: np.ndarray) -> None:
        """Set the joint targets (6, 3) [rad]; they are reached at the next ``step``."""
        self._q = checked_joint_targets(joint_targets)

    def command_arm(self, t: np.ndarray, head_body: np.ndarray) -> None:
        """``robot_server.port.ScanningPort``: the detector head's path for the next period,
        sample times ``t`` (K,) [s] and head centres ``head_body`` (K, 3) [m, body frame]; the
        readings (``DetectorSamples``) come in the next ``read().extras["detector"]``. No-op
        without a detector."""
        if self._head is not None:
            self._head.command(t, head_body)

    def step(self, dt: float) -> None:
        """Advance by ``dt`` [s]: joints reach their targets, lift-offs, body fit, touchdowns,
        effects."""
        if dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        start = (self.truth_pose(), self._t) if self._head is not None else None
        b_cmd = self.robot.forward_kinematics(self._q)
        # A foot that met the ground part-way through a step is blocked there: it sits
        # ``_blocked`` short of its command while it stays down. Raising the command first
        # takes up that overshoot (the servo stops pushing), then lifts the foot.
        raised = np.maximum(b_cmd[:, 2] - self._feet_body_cmd[:, 2], 0.0)
        self._blocked[:, 2] = np.minimum(self._blocked[:, 2] + raised, 0.0)
        self._feet_body_cmd = b_cmd
        contact = self._contact.copy()
        b = b_cmd - self._blocked

        # Fit the body on the supporting feet, dropping the ones commanded upwards.
        while True:
            idx = contact.nonzero()[0]
            b_i, w_i = b[idx], self._feet_w[idx]
            r, p = self._fit(b_i, w_i)
            if len(idx) <= 1:
                break
            rise = (p + b_i @ r.T - w_i)[:, 2]
            k = int(np.argmax(rise))
            if rise[k] <= self.lift_tol_m:
                break
            contact[idx[k]] = False
            self._blocked[idx[k]] = 0.0
            b[idx[k]] = b_cmd[idx[k]]
        self._r_leg, self._p = r, p

        # Feet in the air follow the body; touchdown where the path meets the terrain.
        air = (~contact).nonzero()[0]
        if len(air):
            new_w = p + b[air] @ r.T
            h_new = self.world.height(new_w)
            down = new_w[:, 2] <= h_new
            for j in np.flatnonzero(down):
                leg = int(air[j])
                w0 = self._feet_w[leg]  # where the foot was at the previous step
                w1 = new_w[j]
                g0 = w0[2] - float(self.world.height(w0))
                g1 = w1[2] - float(h_new[j])
                s = 1.0 if g0 <= 0 else g0 / (g0 - g1)
                xy = w0[:2] + s * (w1[:2] - w0[:2])
                met = np.array([xy[0], xy[1], float(self.world.height(xy))])
                self._blocked[leg] = b[leg] - (met - p) @ r
                # A slip moves the foot on the ground without the leg knowing it.
                for slip in self._slip:
                    xy = xy + slip.offset(self._rng)
                z = float(self.world.height(xy))
                self._feet_w[leg] = (xy[0], xy[1], z)
                contact[leg] = True
                self._touchdowns.append((leg, float(xy[0]), float(xy[1]), z))
            still_air = air[~down]
            self._feet_w[still_air] = new_w[~down]
        self._contact = contact
        self._t += dt

        key = contact.tobytes()
        state = self._state_of.get(key)
        if state is None:
            state = self._state_of[key] = gait_state(contact)
        if state != self._state:
            self._state = state
            self._apply_backlash(state)
        if start is not None:  # the head swept its path while the body moved
            self._head.sense(start[0], self.truth_pose(), start[1], dt)

    def close(self) -> None:
        """Nothing to release."""
        self._closed = True

    # ------------------------------------------------------------------ truth
    @property
    def t(self) -> float:
        """Simulation time [s]."""
        return self._t

    def truth_pose(self) -> BodyPose:
        """The true body pose: the legs' fitted frame, rolled by the backlash play."""
        r = self._r_leg @ _rx(self._roll_offset) if self._roll_offset else self._r_leg
        roll, pitch, yaw = euler_zyx(r)
        return BodyPose(float(self._p[0]), float(self._p[1]), float(self._p[2]),
                        roll, pitch, yaw)

    def truth_feet(self) -> np.ndarray:
        """(6, 3) true foot points [m, world]: fixed for feet in contact, following the body
        for feet in the air."""
        return self._feet_w.copy()

    def feet_body(self) -> np.ndarray:
        """(6, 3) the feet's true body-frame positions [m] (the commands, less the part of a
        step the ground blocked)."""
        return self._feet_body_cmd - self._blocked

    def joint_angles(self) -> np.ndarray:
        """(6, 3) true joint angles [rad]: the targets, except for legs the ground blocked
        short of their target (their angles put the foot where it met the ground)."""
        q = self._q.copy()
        rows = np.flatnonzero(np.abs(self._blocked).max(axis=1) > 0)
        if len(rows):
            qb, _ = self.robot.inverse_kinematics(self.feet_body())
            q[rows] = qb[rows]
        return q

    # ------------------------------------------------------------------ internals
    def _fit(self, a: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if len(a) >= 3:
            return fit_rigid(a, w)
        # Fewer than three feet down cannot fix the orientation: keep it, fit the position.
        r = self._r_leg
        if len(a) == 0:
            return r, self._p
        return r, np.add.reduce(w - a @ r.T, axis=0) / len(a)

    def _apply_backlash(self, state: str) -> None:
        roll = 0.0
        for bl in self._backlash:
            d = bl.slide(state, self._rng)  # type: ignore[arg-type]
            if d == 0.0:
                continue
            side = self._r_leg[:, 1].copy()
            side[2] = 0.0
            side /= np.linalg.norm(side)
            shift = d * side
            self._p = self._p + shift
            self._feet_w[self._contact] += shift
            turn = bl.yaw_turn(d)
            if turn:
                # The supporting feet turn with the body about its centre.
                c, s = np.cos(turn), np.sin(turn)
                rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
                rel = self._feet_w[self._contact] - self._p
                self._feet_w[self._contact] = self._p + rel @ rz.T
                self._r_leg = rz @ self._r_leg
            self._slides.append((self._t, d))
            roll += bl.roll_offset(d)
        self._roll_offset = roll
