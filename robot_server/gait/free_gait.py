"""The free gait (SPEC §2, thesis chapter 3): ``FreeGait.step(command, sensed, dt)``.

One call per control period. It runs, in order:

1. the transfer of the tripod in the air (3.6): phase 1 lift by H_1 (world-vertical), the
   foothold search at the end of phase 1 (3.9), phase 2 to H_3/2 above the chosen ground point,
   phase 3 world-vertical descent until the contact sensor reports touchdown, for at most H_3.
   The legs of a tripod start each phase together (3.6.2). A leg that finds no ground declares
   a forbidden zone there and a new search runs for it (3.9.3);
2. the lift-off planner (3.7) while both tripods support (``crab.plan_lift``);
3. the body motion planner (3.8): commanded crab angle, speed and yaw rate, gated to zero when
   ME would fall to ME_min, when the kinematic travel C is used up, or while a touchdown has
   failed; vertical speed (eq. 3.18) and levelling (eq. 3.19);
4. the feet: supporting feet move by −(v + ω × p)·dt in the body frame.

Phase 2 follows the landing ground point itself (it is carried with the ground like a support
foot), so the foot lands on the point the search checked even when the body is slowed or
stopped on the way; with the body at the planned speed this is the thesis's F' = F + a·R_T2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from robot_server.gait.crab import (
    all_inside_volumes,
    feet_velocity,
    levelling_rates,
    moves_inside_volumes,
    plan_lift,
    vertical_speed,
    volume_bounds_list,
)
from robot_server.gait.footholds import FootholdChoice, SearchInput, search_footholds
from robot_server.gait.params import GaitParams
from robot_server.gait.stability import stability_margin, support_margins
from robot_server.gait.terrain import TerrainMap
from robot_server.gait.transfer import TIME_CAP, kinematic_time, work_volume_bounds
from robot_server.gait.turning import commanded_twist, leg_motion_directions, uses_spin_rules
from robot_server.gait.types import (
    Foothold,
    GaitCommand,
    GaitMode,
    GaitOutput,
    LegPhase,
    SensedState,
    StopReason,
)
from robot_server.model import LEG_NAMES, SILO6, TRIPODS, candidate_footholds
from robot_server.port import BodyPose

_Z_MARGIN = 1e-3
"""[m] keep lifted feet this far inside the work volume's top plane."""

_PRESS = 2e-3
"""[m] how far below its measured touchdown point a landed foot stays commanded."""

_HOVER_TICKS = 3
"""Ticks a supporting foot's contact sensor must read nothing, in a row, before the gait
believes it hovers (``FreeGait.step``: it is pressed down before the other tripod lifts).
A single tick's dropout is a flickering sensor (MuJoCo's contacts on rough ground), not a
foot in the air."""

_RETRACT_SPEED_MPS = 0.02
"""[m/s] how fast the body steps back to where a tripod lifted off (``_Transfer.retracting``)."""

_SWING_SAMPLES = 9
"""Points along a swinging foot's straight way to its target checked against the safety
discs (``FreeGait._mark_over_zone``); 9 over a stride of at most ~0.3 m: 4 cm apart, less
than the smallest safety radius."""

_STUMBLE_LAND_M = 0.02
"""[m] a foot in phase 2 that meets the ground this close to its target (horizontally), on
ground the search allows, has landed (``FreeGait._advance_transfer``); farther away it
has struck a bump on its way and is lifted clear."""

_LAND_GRID_M = 0.01
"""[m] grid over a work volume on which ``_return_to_liftoff`` looks for a landing point."""


@dataclass
class _Transfer:
    """State of the tripod in transfer."""

    tripod: int
    legs: tuple[int, int, int]
    stage: str = "lift"  # lift | search | move | descend
    lift_z: np.ndarray = field(default_factory=lambda: np.zeros(3))
    target: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    descent_start: np.ndarray = field(default_factory=lambda: np.zeros(3))
    descended: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """[m] phase-3 descent so far, relative to the ground (body-frame z also moves with the
    height and levelling control, which must not count as searching for ground)."""
    reached: np.ndarray = field(default_factory=lambda: np.zeros(3, bool))
    stumbled: np.ndarray = field(default_factory=lambda: np.zeros(3, bool))
    """Legs in phase 2 whose contact sensor reads the ground short of their target: a bump
    on the way (``FreeGait._advance_transfer``); they rise with the ground under them
    instead of pushing on."""
    struck: np.ndarray = field(default_factory=lambda: np.zeros(3, bool))
    """Legs that have stumbled in this transfer: the ground on their way is higher than the
    map says, so they keep their height until the last ticks of phase 2 (as ``over_zone``)."""
    over_zone: np.ndarray = field(default_factory=lambda: np.zeros(3, bool))
    """Legs whose way to their target passes over a safety disc (``FreeGait._mark_over_zone``):
    they keep their lift height until the last ticks of phase 2."""
    landed: np.ndarray = field(default_factory=lambda: np.zeros(3, bool))
    failed: bool = False
    static: bool = False  # search as if the body stood still (it was stopped mid-phase 2)
    choice: FootholdChoice | None = None
    started: float = 0.0
    liftoff_world: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    """[m] world points the three feet lifted off from (known-good footholds)."""
    search_failed_t: float | None = None
    """[s] since when no foothold has been valid (None: the last search found one)."""
    liftoff_pose: BodyPose | None = None
    """The estimated body pose at lift-off."""
    retracting: bool = False
    """No foothold, and the lift-off footholds out of reach (the body walked on in phase 1)
    with the ground within reach forbidden: the body walks back towards ``liftoff_pose``
    until they are in reach again."""
    returning: bool = False
    """No valid foothold for ``GaitParams.search_patience_s``: the tripod goes back down on
    the footholds it lifted off from, with the body held, so that the robot stands on six
    feet and can be commanded elsewhere."""
    zones_version: int = -1
    """``TerrainMap.version`` the targets were last checked against (``_recheck_targets``)."""
    doubt: bool = False
    """The pose is in doubt (``SensedState.pose_doubt``): the legs still in the air stand
    still; once it is trusted their targets are checked again (``FreeGait._hold_in_air``)."""


class FreeGait:
    """SILO6's free gait: crab, circular and spinning (thesis chapter 3).

    - ``robot``: geometry and work volumes; ``params``: validated ``GaitParams``;
      ``terrain``: the terrain belief (world frame) with forbidden zones — failed touchdowns
      add zones to it.
    - ``initial_feet_body`` (6, 3) [m, body frame]: the feet at the first step; default: the
      measured feet of the first ``SensedState``.

    Deterministic, no I/O. ``step`` never returns NaN; when it holds the body still it says
    why in ``GaitOutput.stop_reason``.
    """

    def __init__(
        self,
        robot: SILO6,
        params: GaitParams,
        terrain: TerrainMap,
        initial_feet_body: np.ndarray | None = None,
    ) -> None:
        self.robot = robot
        self.params = params.validate()
        self.terrain = terrain
        self._lo, self._hi, self._z_lo, self._z_hi = work_volume_bounds(robot)
        self._height = (params.body_height if params.body_height is not None
                        else robot.standing_height)
        # Ground probes of the height look-ahead: each volume's centre and ±0.8 half length.
        c = np.array([wv.center_xy for wv in robot.work_volumes])
        hx = np.array([[wv.half_x, 0.0] for wv in robot.work_volumes])
        self._reach_pts = np.concatenate([c, c + 0.8 * hx, c - 0.8 * hx])
        self._z_lo_pts = np.tile(self._z_lo, 3)
        self._z_hi_pts = np.tile(self._z_hi, 3)
        self._bounds_cache: dict[bytes, tuple] = {}
        self._rows6 = volume_bounds_list(self._lo, self._hi, self._z_lo, self._z_hi)
        self._me_memo: dict[bytes, float] = {}
        self._cand_cache: dict[tuple[int, float], np.ndarray] = {}
        # Each work volume's horizontal grid (body frame), where a foot may be put down.
        self._land_grid = []
        for lo, hi in zip(self._lo + 1e-6, self._hi - 1e-6, strict=True):
            gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + 1e-9, _LAND_GRID_M),
                                 np.arange(lo[1], hi[1] + 1e-9, _LAND_GRID_M))
            self._land_grid.append(np.column_stack([gx.ravel(), gy.ravel()]))
        self.reset(initial_feet_body)

    # ------------------------------------------------------------------ public
    def reset(self, feet_body: np.ndarray | None = None) -> None:
        """Forget the gait's state: all six legs in support at ``feet_body`` (6, 3) [m, body
        frame], or at the measured feet of the next ``step`` when None."""
        self._feet: np.ndarray | None = None
        if feet_body is not None:
            f = np.asarray(feet_body, dtype=float)
            if f.shape != (6, 3) or not np.isfinite(f).all():
                raise ValueError(f"feet_body must be a finite (6, 3) array, got {f.shape}")
            self._feet = f.copy()
        self._phase = [LegPhase.SUPPORT] * 6
        self._hover = np.zeros(6, int)
        """Ticks in a row each supporting foot's contact sensor has read nothing."""
        self._pressed = np.zeros(6)
        """[m] how far each foot has been pressed down since it last landed."""
        self._tr: _Transfer | None = None
        self._failed_tripod: int | None = None
        """The tripod whose last transfer went back down on its lift-off footholds."""
        self._gated = False
        """The last tick's speed gating held the body for kinematic travel, six feet down."""
        self._boxed_said = False
        """The event of a tripod not lifted (``_boxed_in``) was given for this hold."""
        self._last_choice: FootholdChoice | None = None
        self._hip_band: tuple[float, float] | None = None
        self.transfers_started: list[tuple[float, int]] = []
        """(t, tripod) of every lift-off, for cycle statistics."""

    @property
    def phases(self) -> tuple[LegPhase, ...]:
        """Current phase of each leg."""
        return tuple(self._phase)

    def step(self, command: GaitCommand, sensed: SensedState, dt: float) -> GaitOutput:
        """Advance the gait by ``dt`` [s] and return the foot targets (see module docstring)."""
        self._check_inputs(command, sensed, dt)
        p = self.params
        if self._feet is None:
            self._feet = np.asarray(sensed.feet_body, dtype=float).copy()
        if self._hip_band is None:
            self._hip_band = self._reach_band(sensed.pose)
        feet = self._feet
        contact = np.asarray(sensed.contact, bool)
        v_cmd, w_cmd = commanded_twist(command)
        speed = float(np.hypot(*v_cmd))
        spin = uses_spin_rules(v_cmd, w_cmd, command.mode, p)
        moving = speed > 1e-9 or abs(w_cmd) > 1e-9
        events: list[str] = []
        touchdowns: list[Foothold] = []
        stop = StopReason.NONE

        # 1. transfer: touchdowns, failures, phase changes, foothold search
        tr = self._tr
        if tr is not None and sensed.pose_doubt and not tr.landed.all():
            stop = self._hold_in_air(tr, events)
            just_landed = False
        elif tr is not None:
            if tr.doubt:
                tr.doubt = False
                if tr.stage in ("move", "descend"):
                    self._recheck_targets(tr, sensed, events, "pose trusted again: a foothold "
                                          f"of tripod {tr.tripod + 1} is not valid at the "
                                          "pose now estimated")
            stop = self._advance_transfer(tr, contact, sensed, v_cmd, w_cmd, spin,
                                          events, touchdowns)
            if stop == StopReason.NONE and tr.stumbled.any():
                stop = StopReason.STUMBLE  # the body waits while a foot lifts clear
            just_landed = bool(tr.landed.all())
            if just_landed:
                self._failed_tripod = tr.tripod if tr.returning else None
                self._tr = tr = None
                for leg in range(6):
                    self._phase[leg] = LegPhase.SUPPORT
        else:
            just_landed = False
        in_support = np.array([ph == LegPhase.SUPPORT for ph in self._phase])
        self._hover = np.where(in_support & ~contact, self._hover + 1, 0)
        # 2. lift-off planner, both tripods supporting. Not on the tick the last foot came
        # down: the feet that just touched must take load before the other tripod goes.
        boxed: list[int] = []
        if tr is None and moving and not just_landed:
            last = self.transfers_started[-1][1] if self.transfers_started else None
            dec = plan_lift(feet, self._lo, self._hi, v_cmd, w_cmd, spin, p, last,
                            avoid=self._failed_tripod, exhausted=self._gated)
            boxed = ([] if dec.tripod is None
                     else self._boxed_in(dec.tripod, sensed.pose, v_cmd * p.t1))
            if boxed:
                # A leg with nowhere to land but where it stands: lifted, it would hang
                # there while the body walks on in phase 1 and its foothold goes out of
                # reach (a tripod in the air for good, and every back-out with it). The
                # robot stays on six feet — the body walks on while it has travel, which
                # may take the volume off the disc — and, once held, is stopped for the
                # foothold: it can be sent back.
                if not self._boxed_said:
                    events.append(f"tripod {dec.tripod + 1} not lifted: the whole work volume "
                                  f"of {', '.join(LEG_NAMES[leg] for leg in boxed)} lies in "
                                  "a zone's safety disc")
                self._boxed_said = True
            elif dec.tripod is not None:
                self._boxed_said = False
                # The tripod that stays presses its hovering feet down first.
                if not self._press_hovering(1 - dec.tripod, events):
                    self._lift(dec.tripod, sensed)
                    self._hip_band = self._reach_band(sensed.pose)
                    tr = self._tr
            elif dec.condition == -1:
                stop = StopReason.STABILITY
        support = self._support_mask()

        # 3. body motion planner
        twist = np.zeros(6)
        if not moving:
            stop = StopReason.COMMANDED if stop == StopReason.NONE else stop
        elif stop == StopReason.NONE:
            twist[0:2], twist[5] = v_cmd, w_cmd
            stop = self._gate(twist, support, dt)
            if stop != StopReason.NONE:
                twist[[0, 1, 5]] = 0.0
            if boxed and stop == StopReason.KINEMATIC:
                stop = StopReason.NO_FOOTHOLD
        self._gated = stop == StopReason.KINEMATIC and self._tr is None
        if tr is not None and tr.retracting and moving:
            back = self._retract_twist(tr, sensed.pose, _RETRACT_SPEED_MPS, dt)
            if self._gate(back, support, dt) == StopReason.NONE:
                twist = back
        if (tr is not None and tr.stage == "move" and not np.any(twist[[0, 1, 5]])
                and stop != StopReason.STUMBLE):  # (a tick or two: the body walks on)
            self._settle_targets(tr, sensed, events)
        self._vertical_and_level(twist, support, sensed, dt)

        # 4. feet
        self._move_feet(twist, support, dt)
        out_feet = self._feet.copy()
        # Last guard: a foot in the air never leaves its work volume (supporting feet are
        # kept inside by the gating above).
        air = ~support
        if air.any():
            lo_a, hi_a, zl_a, zh_a, _ = self._bounds(air)
            out_feet[air, :2] = np.clip(out_feet[air, :2], lo_a, hi_a)
            out_feet[air, 2] = np.clip(out_feet[air, 2], zl_a, zh_a)
            self._feet[air] = out_feet[air]

        sup_pts = out_feet[support]
        a = (v_cmd / speed) if speed > 1e-9 else np.array([np.cos(command.crab_angle),
                                                          np.sin(command.crab_angle)])
        me, mel = support_margins(sup_pts, a) if support.sum() >= 3 else (-np.inf, -np.inf)
        self._me_memo = {np.ascontiguousarray(sup_pts[:, :2]).tobytes(): me}
        lo_s, hi_s = self._bounds(support)[:2]
        kin = kinematic_time(out_feet[support, :2], lo_s, hi_s, v_cmd, w_cmd, p)
        rate = abs(w_cmd) if spin else speed
        c_robot = float(rate * min(float(kin.min(initial=TIME_CAP)), TIME_CAP))
        extras = {
            "transfer_tripod": None if tr is None else tr.tripod,
            "transfer_stage": None if tr is None else tr.stage,
            "search_level": None if self._last_choice is None else self._last_choice.level,
            "n_valid": None if self._last_choice is None else self._last_choice.n_valid,
            "spin_rules": spin,
        }
        return GaitOutput(
            feet_body=out_feet,
            phases=tuple(self._phase),
            support=support.copy(),
            body_velocity=tuple(float(x) for x in twist),  # type: ignore[arg-type]
            stability_margin=_finite(me),
            longitudinal_margin=_finite(mel),
            kinematic_margin=_finite(c_robot),
            stop_reason=stop,
            touchdowns=tuple(touchdowns),
            events=tuple(events),
            extras=extras,
        )

    # ------------------------------------------------------------------ internals
    def _check_inputs(self, command: GaitCommand, sensed: SensedState, dt: float) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a finite value > 0, got {dt}")
        vals = (command.crab_angle, command.speed, command.yaw_rate)
        if not all(math.isfinite(x) for x in vals):
            raise ValueError(f"GaitCommand has a non-finite field: {command}")
        if command.speed < 0:
            raise ValueError(f"GaitCommand.speed must be >= 0, got {command.speed}")
        fb = np.asarray(sensed.feet_body, dtype=float)
        if fb.shape != (6, 3) or not np.isfinite(fb).all():
            raise ValueError(f"SensedState.feet_body must be a finite (6, 3) array, got "
                             f"shape {fb.shape}")
        if np.asarray(sensed.contact).shape != (6,):
            raise ValueError("SensedState.contact must have shape (6,)")
        pose = sensed.pose
        if not all(math.isfinite(x) for x in (pose.x, pose.y, pose.z, pose.yaw, sensed.roll,
                                               sensed.pitch)):
            raise ValueError(f"SensedState has a non-finite pose or attitude: {pose}")

    def _support_mask(self) -> np.ndarray:
        m = [ph == LegPhase.SUPPORT for ph in self._phase]
        if self._tr is not None:
            for i, landed in enumerate(self._tr.landed.tolist()):
                m[self._tr.legs[i]] = landed
        return np.array(m, dtype=bool)

    def _candidates(self, leg: int, direction: float) -> np.ndarray:
        """``model.candidate_footholds`` (n, 2), remembered per leg and direction: walking
        straight, every transfer asks for the same pattern."""
        key = (leg, direction)
        xy = self._cand_cache.get(key)
        if xy is None:
            if len(self._cand_cache) > 256:
                self._cand_cache.clear()
            xy = candidate_footholds(self.robot, leg, direction, self.params.n_candidates)
            xy.flags.writeable = False
            self._cand_cache[key] = xy
        return xy

    def _margin(self, pts: np.ndarray) -> float:
        """``stability_margin(pts)``, remembered for the support polygon of the last tick's
        output (the speed gating asks again for the same feet at the next tick)."""
        key = np.ascontiguousarray(pts[:, :2]).tobytes()
        me = self._me_memo.get(key)
        if me is None:
            me = stability_margin(pts)
        return me

    def _bounds(self, mask: np.ndarray) -> tuple:
        """Work-volume walls of the legs in ``mask`` (6,): (lo (K, 2), hi (K, 2), z_lo (K,),
        z_hi (K,), the same as plain-float rows for ``all_inside_volumes``); cached per mask
        (at most 64), the gait asks for the same few every tick."""
        key = mask.tobytes()
        b = self._bounds_cache.get(key)
        if b is None:
            lo, hi, zl, zh = self._lo[mask], self._hi[mask], self._z_lo[mask], self._z_hi[mask]
            for a in (lo, hi, zl, zh):
                a.flags.writeable = False
            b = (lo, hi, zl, zh, volume_bounds_list(lo, hi, zl, zh))
            self._bounds_cache[key] = b
        return b

    def _press_hovering(self, staying: int, events: list[str]) -> bool:
        """Press down by ``_PRESS`` each foot of tripod ``staying`` whose contact has read
        nothing for ``_HOVER_TICKS`` ticks (up to H_3/2 since it landed); True if one was.

        The height and levelling control moves the supporting feet in the body frame; where
        the ground under a foot is lower than the body model has it, the foot ends a few
        millimetres above the ground, and the body rests on the others. If the other tripod
        lifted then, the robot would stand on two feet and slide (the 6 m × 5 m survey with
        mines where they hurt, seed 1: 6 cm in 0.6 s, unseen by the leg odometry, which
        trusts the gait's support set). The lift waits until the tripod that stays stands on
        all three feet (a real leg's contact switch, thesis 3.6.3)."""
        assert self._feet is not None
        limit = 0.5 * self.params.max_descent
        legs = [leg for leg in TRIPODS[staying]
                if self._hover[leg] >= _HOVER_TICKS and self._pressed[leg] < limit - 1e-12]
        first = [leg for leg in legs if self._pressed[leg] == 0.0]
        for leg in legs:
            self._feet[leg, 2] -= _PRESS
            self._pressed[leg] += _PRESS
        if first:
            events.append("support foot " + ", ".join(LEG_NAMES[leg] for leg in first)
                          + " reads no contact: pressed down before the other tripod lifts")
        return bool(legs)

    def _lift(self, tripod: int, sensed: SensedState) -> None:
        legs = TRIPODS[tripod]
        t = sensed.t
        assert self._feet is not None
        z = self._feet[list(legs), 2]
        tr = _Transfer(tripod=tripod, legs=legs, started=t)
        tr.liftoff_world = sensed.pose.to_world(self._feet[list(legs)])
        tr.liftoff_pose = sensed.pose
        tr.lift_z = np.minimum(z + self.params.lift_height,
                               self._z_hi[list(legs)] - _Z_MARGIN)
        self._pressed[list(legs)] = 0.0
        self._tr = tr
        for leg in legs:
            self._phase[leg] = LegPhase.LIFT
        self.transfers_started.append((t, tripod))

    def _ground(self, pose: BodyPose, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The estimated ground H_TM (eq. 3.8) along the body z axis through body-frame
        horizontal points ``pts`` (..., 2): its body-frame height z (...) [m] and the world xy
        (..., 2) [m] of that ground point. Uses the full attitude: on rough ground the body
        pitches by a few degrees, and a level-body model misplaces the ground under a front
        foot by ~0.5 m × 0.06 rad = 3 cm (more than H_3/2 − I_T) and its world xy by
        0.3 m × 0.06 rad = 2 cm (a third of a safety radius)."""
        r = pose.rotation()
        x, y = pts[..., 0], pts[..., 1]
        z = np.full(x.shape, -self._height)
        for _ in range(2):  # fixed point; the terrain's slope is small
            wx = pose.x + r[0, 0] * x + r[0, 1] * y + r[0, 2] * z
            wy = pose.y + r[1, 0] * x + r[1, 1] * y + r[1, 2] * z
            h = self.terrain.height(np.stack([wx, wy], axis=-1))
            z = (h - pose.z - r[2, 0] * x - r[2, 1] * y) / r[2, 2]
        wx = pose.x + r[0, 0] * x + r[0, 1] * y + r[0, 2] * z
        wy = pose.y + r[1, 0] * x + r[1, 1] * y + r[1, 2] * z
        return z, np.stack([wx, wy], axis=-1)

    def _reach_band(self, pose: BodyPose) -> tuple[float, float]:
        """World heights [m] (lo, hi) between which the hip plane keeps the estimated ground
        under every work volume (its centre and ±0.8 of its length) inside the volumes'
        vertical range, with I_T + 1 cm to spare: the look-ahead that bounds the height
        control (``crab.vertical_speed``). Recomputed at every lift-off (the ground the next
        footholds will be on). When the ground spans more than the volumes allow, the middle.
        """
        g, _ = self._ground(pose, self._reach_pts)
        m = max(self.terrain.uncertainty, 0.0) + 0.01
        lo = float(np.max(g - (self._z_hi_pts - m)))
        hi = float(np.min(g - (self._z_lo_pts + m)))
        if lo > hi:
            lo = hi = 0.5 * (lo + hi)
        return pose.z + lo, pose.z + hi

    def _forbidden_fn(self, pose: BodyPose):  # noqa: ANN202 - closure
        """Body-frame ground points -> True where a foot must not land: forbidden in the
        terrain map (safety discs grown by ``GaitParams.placement_margin``), or ground whose
        height band H_TM ± I_T (eq. 3.8) leaves the legs' vertical reach, with room above it
        for the phase-2 hover (3.4, last sentence)."""
        unc = max(self.terrain.uncertainty, 0.0)
        z_lo, z_hi = float(self._z_lo.max()), float(self._z_hi.min()) - 2 * _Z_MARGIN
        margin = self.params.placement_margin

        def forbidden(pts: np.ndarray) -> np.ndarray:
            h, w = self._ground(pose, np.asarray(pts, float))
            return (self.terrain.forbidden(w, margin) | (h - unc < z_lo)
                    | (h + unc > z_hi))

        return forbidden

    def _search(self, tr: _Transfer, sensed: SensedState, v: np.ndarray, w: float,
                spin: bool, events: list[str], drift: bool = True,
                stay: bool = False) -> bool:
        """Search footholds for the legs of ``tr`` still in the air (``search_footholds``)
        and set their targets; False when no triple is valid. With ``stay`` each leg may
        also land back on its lift-off foothold (clipped into its work volume): a zero
        stride, for a leg whose whole stride band lies in a zone (a middle foot beside an
        alarm on a sideways walk away from it) — it keeps its foothold while the other two
        step, and the next transfer finds it room."""
        assert self._feet is not None
        p = self.params
        legs = list(tr.legs)
        pose = sensed.pose
        support_legs = [i for i in range(6) if i not in legs]
        cands = []
        dirs = leg_motion_directions(np.array([self.robot.work_volumes[i].center_xy
                                               for i in legs]), v, w, 0.0)
        for k, leg in enumerate(legs):
            if tr.landed[k]:
                cands.append(self._feet[leg][None].copy())
                continue
            xy = self._candidates(leg, float(dirs[k]))
            if stay:
                xy = np.vstack([xy, self._liftoff_in_reach(tr, pose, [k])[1]])
            h, _ = self._ground(pose, xy)
            z = np.clip(h + p.max_descent / 2, self._z_lo[leg], self._z_hi[leg] - _Z_MARGIN)
            cands.append(np.column_stack([xy, z]))
        kin_s = kinematic_time(self._feet[support_legs, :2], self._lo[support_legs],
                               self._hi[support_legs], v, w, p)
        speed = float(np.hypot(*v))
        problem = SearchInput(
            candidates=(cands[0], cands[1], cands[2]),
            p1=self._feet[legs].copy(),
            fixed=tr.landed.copy(),
            lo=self._lo[legs], hi=self._hi[legs], v=v, omega=w,
            support_c=speed * float(kin_s.min()), spin=spin, drift=drift,
        )
        choice = search_footholds(problem, p, self._forbidden_fn(pose))
        if stay and choice.index is not None and (choice.level >= 2 or all(
                tr.landed[k] or choice.index[k] == len(cands[k]) - 1 for k in range(3))):
            # A triple that only puts the tripod back where it was, or one whose support
            # has no kinematic travel: the body would stand still, the tripod lifting again
            # and again, for good (never a stop: no search failed).
            return False
        self._last_choice = choice
        if choice.index is None:
            return False
        if choice.level > 0:
            events.append(f"foothold search: no triple meets all conditions; fallback level "
                          f"{choice.level}")
        assert choice.landing is not None
        for k in range(3):
            if tr.landed[k]:
                continue
            f = cands[k][choice.index[k]]
            tr.target[k] = (choice.landing[k][0], choice.landing[k][1], f[2])
            tr.reached[k] = False
        tr.choice = choice
        tr.stumbled[:] = False
        self._mark_over_zone(tr, pose)
        return True

    def _boxed_in(self, tripod: int, pose: BodyPose, ahead: np.ndarray) -> list[int]:
        """Legs of ``tripod`` whose whole work volume (``_land_grid``) lies in safety discs
        grown by the placement margin, with the body at ``pose`` moved on by ``ahead`` (2,)
        [m, body frame] (where phase 1 will have carried it: the search is made there).
        Lifted, such a leg can only come back down where it stood. Unswept ground does not
        count: the arm may sweep it yet."""
        out = []
        margin = self.params.placement_margin
        for leg in TRIPODS[tripod]:
            grid = self._land_grid[leg] + ahead
            # One free point frees the leg: the grid's middle first (a lift decision every
            # second or two, and every tick while held), the whole grid only if it is in.
            _, mid = self._ground(pose, grid[len(grid) // 2])
            if not self.terrain.in_safety_disc(mid, margin):
                continue
            _, world = self._ground(pose, grid)
            if self.terrain.in_safety_disc(world, margin).all():
                out.append(leg)
        return out

    def _mark_over_zone(self, tr: _Transfer, pose: BodyPose) -> None:
        """Which feet in the air pass over a safety disc (grown by the placement margin) on
        the straight way from where they are to their targets (``_Transfer.over_zone``).
        Phase 2 goes down to H_3/2 above the target's ground at once, and the gait does not
        know the ground it passes: on MuJoCo's rough ground a foot swinging past a mine at
        that height struck a 3 cm bump 3.6 cm from the mine's centre. Elsewhere a bump
        struck is a stumble on swept ground; over a zone the foot keeps its lift height."""
        assert self._feet is not None
        legs = list(tr.legs)
        a = pose.to_world(self._feet[legs])[:, :2]
        b = pose.to_world(tr.target)[:, :2]
        u = np.linspace(0.0, 1.0, _SWING_SAMPLES)[None, :, None]
        way = a[:, None, :] + u * (b - a)[:, None, :]
        tr.over_zone = self.terrain.in_safety_disc(way, self.params.placement_margin).any(
            axis=1)

    def _hold_in_air(self, tr: _Transfer, events: list[str]) -> StopReason:
        """The pose is in doubt with ``tr`` in the air: its targets were chosen, and ride
        on, in the body frame, so a body that slid unseen would set its feet down where the
        search never looked (MuJoCo's rough ground, the L field, seed 0: the support tripod
        slid 0.19 m and turned 12°, the robot stopped for its integrity 0.6 s in, and the
        tripod finished its transfer — a foot 3.5 cm from an alarmed mine's centre). The
        legs still in the air stand still where they are, the body held; when the pose is
        trusted again their targets are checked at the pose then estimated, and searched
        again if one is no longer valid (``_recheck_targets``), else the transfer goes on
        where it stopped — a doubt that flickers for a tick at a time does not undo it.
        The feet already down keep their footholds."""
        if not tr.doubt:
            tr.doubt = True
            events.append(f"pose in doubt: tripod {tr.tripod + 1} holds its feet in the air "
                          "until the pose is trusted again")
        return StopReason.POSE_DOUBT

    def _relift(self, tr: _Transfer, lift_z: np.ndarray) -> None:
        """The legs of ``tr`` still in the air go back to phase 1, rising world-vertically to
        ``lift_z`` (3,) [m, body frame; capped inside their work volumes], and search their
        footholds again when there (``_advance_transfer``)."""
        for k, leg in enumerate(tr.legs):
            if tr.landed[k]:
                continue
            self._phase[leg] = LegPhase.LIFT
            tr.lift_z[k] = min(float(lift_z[k]), self._z_hi[leg] - _Z_MARGIN)
        tr.stage = "lift"
        tr.reached[:] = False
        tr.stumbled[:] = False

    def _recheck_targets(self, tr: _Transfer, sensed: SensedState, events: list[str],
                         why: str) -> None:
        """``tr``'s targets checked again at ``sensed.pose`` against the terrain map: after
        a zone was laid or withdrawn (an alarm located while the tripod is in the air lays
        its zone at once), or a doubt about the pose ended. A target no longer valid is given
        up — the legs in the air rise back to their lift height and search again, and
        ``why`` is said. The landing itself checks nothing; without this a foot came down on
        a zone laid over its foothold in phase 2."""
        assert self._feet is not None
        tr.zones_version = self.terrain.version
        idx = [k for k in range(3) if not tr.landed[k]]
        if not idx or not self._forbidden_fn(sensed.pose)(tr.target[idx, :2]).any():
            return
        self._relift(tr, np.maximum(tr.lift_z, self._feet[list(tr.legs), 2]))
        tr.returning = tr.retracting = False
        events.append(f"{why}: its feet rise and search again")

    def _settle_targets(self, tr: _Transfer, sensed: SensedState, events: list[str]) -> None:
        """The body is held still in phase 2: landing points planned ahead of a work volume
        (F' = F + a·R_T2, eq. 3.20) will not come within reach. Move them to the nearest
        reachable ground if that is allowed, else search again for a standing body."""
        legs = [leg for k, leg in enumerate(tr.legs) if not tr.landed[k]]
        idx = [k for k in range(3) if not tr.landed[k]]
        tgt = tr.target[idx]
        clipped = np.clip(tgt[:, :2], self._lo[legs] + 1e-6, self._hi[legs] - 1e-6)
        moved = np.any(np.abs(clipped - tgt[:, :2]) > 1e-12, axis=-1)
        if not moved.any():
            return
        if self._forbidden_fn(sensed.pose)(clipped[moved]).any():
            tr.stage, tr.static = "search", True
            events.append("phase 2 with the body held: footholds searched again")
            return
        tr.target[idx, :2] = clipped
        self._mark_over_zone(tr, sensed.pose)

    def _advance_transfer(
        self, tr: _Transfer, contact: np.ndarray, sensed: SensedState, v: np.ndarray,
        w: float, spin: bool, events: list[str], touchdowns: list[Foothold],
    ) -> StopReason:
        assert self._feet is not None
        p = self.params
        legs = list(tr.legs)
        stop = StopReason.NONE
        if tr.stage == "lift":
            done = self._feet[legs, 2] >= tr.lift_z - 1e-9
            for k, leg in enumerate(legs):
                if done[k] and not tr.landed[k]:
                    self._phase[leg] = LegPhase.WAIT
            if (done | tr.landed).all():
                tr.stage = "search"
        if tr.stage == "search":
            # Body held mid-phase 2 (``static``): the ground stands still under the new
            # landing points, but the candidates and the kinematic travel still follow the
            # commanded motion — a search for a motionless body would rank every triple at
            # C = 0 and could put a foot against its wall.
            if (self._search(tr, sensed, v, w, spin, events, drift=not tr.static)
                    or self._search(tr, sensed, v, w, spin, events, drift=not tr.static,
                                    stay=True)):
                tr.stage = "move"
                tr.search_failed_t = None
                tr.retracting = False
                for k, leg in enumerate(legs):
                    if not tr.landed[k]:
                        self._phase[leg] = LegPhase.MOVE
            else:
                if tr.search_failed_t is None:
                    tr.search_failed_t = sensed.t
                if (sensed.t - tr.search_failed_t >= p.search_patience_s
                        and self._return_to_liftoff(tr, sensed, events)):
                    for k, leg in enumerate(legs):
                        if not tr.landed[k]:
                            self._phase[leg] = LegPhase.MOVE
                return StopReason.NO_FOOTHOLD
        if tr.stage == "move":
            if (tr.reached | tr.landed).all():
                tr.stage = "descend"
                for k, leg in enumerate(legs):
                    if not tr.landed[k]:
                        self._phase[leg] = LegPhase.DESCEND
                        tr.descent_start[k] = self._feet[leg, 2]
                        tr.descended[k] = 0.0
        if tr.stage in ("move", "descend") and tr.zones_version != self.terrain.version:
            self._recheck_targets(tr, sensed, events,
                                  f"a zone now covers a foothold of tripod {tr.tripod + 1}")
        blocked = []
        if tr.stage in ("move", "descend"):
            for k, leg in enumerate(legs):
                if tr.landed[k]:
                    continue
                early = contact[leg] and tr.stage == "move" and not tr.reached[k]
                near = early and self._lands_short(tr, k, sensed.pose)
                if early and not near:
                    # A bump on the way: pushed on at H_3/2, a position-controlled foot
                    # held by the ground drives the body instead — MuJoCo's rough ground,
                    # the L field, seed 0: RR struck a 3 cm bump in phase 2 and dragged
                    # the body and its three support feet 0.19 m, a 12° turn, unseen by
                    # odometry (its integrity stop came 0.6 s later).
                    if not tr.stumbled[k]:
                        d = np.hypot(*(tr.target[k, :2] - self._feet[leg, :2]))
                        events.append(f"{LEG_NAMES[leg]} struck the ground {d:.2f} m short "
                                      "of its foothold: lifted clear")
                    elif self._feet[leg, 2] >= self._z_hi[leg] - _Z_MARGIN - 1e-9:
                        blocked.append(k)  # as high as it goes, still on something
                    tr.stumbled[k] = tr.struck[k] = True
                    continue
                tr.stumbled[k] = False
                if contact[leg] and (tr.stage == "descend" or tr.reached[k] or near):
                    tr.landed[k] = True
                    self._phase[leg] = LegPhase.WAIT
                    # The foot stopped where it met the ground, up to V_3·dt short of its
                    # command. Carry its measured height (encoders + FK) on, pressed at most
                    # ``_PRESS`` into the ground: a servo needs a little to push with, but a
                    # whole tick of overshoot makes the commanded support feet disagree with
                    # the real ones by up to 1 cm, which tilts the body when a tripod lifts.
                    # (Not its horizontal position: footholds are planned at the walls, and a
                    # servo's millimetre would put the foot outside its volume, C = 0.)
                    meas = np.asarray(sensed.feet_body[leg], dtype=float)
                    if np.all(np.abs(meas - self._feet[leg]) < 0.05):
                        self._feet[leg, 2] = max(self._feet[leg, 2], meas[2] - _PRESS)
                    wp = sensed.pose.to_world(self._feet[leg])
                    touchdowns.append(Foothold(sensed.t, leg, tuple(float(x) for x in wp)))
        fail = []
        if tr.stage == "descend":
            for k, leg in enumerate(legs):
                if tr.landed[k]:
                    continue
                z = self._feet[leg, 2]
                if (tr.descended[k] >= p.max_descent - 1e-9
                        or z <= self._z_lo[leg] + 1e-9):
                    fail.append(k)
        if fail or blocked:
            # A foot that found no ground, or one lifted as high as it goes with its contact
            # still closed (an obstacle it cannot clear, or a switch stuck closed): a zone
            # where it is, and every leg not yet down re-plans (3.9.3); the ones down keep
            # their footholds.
            for k in fail + blocked:
                leg = legs[k]
                wxy = sensed.pose.to_world(self._feet[leg])
                self.terrain.add_forbidden(float(wxy[0]), float(wxy[1]),
                                           p.failed_zone_radius, p.failed_zone_safety,
                                           source="touchdown_failed")
                what = "found no ground" if k in fail else "met ground it cannot clear"
                events.append(f"touchdown failed: {LEG_NAMES[leg]} {what}; "
                              f"forbidden zone declared at ({wxy[0]:.3f}, {wxy[1]:.3f})")
            self._relift(tr, np.where(tr.stage == "descend", tr.descent_start, tr.lift_z))
            tr.failed = True
            stop = StopReason.TOUCHDOWN_FAILED
        if tr.failed and not tr.landed.all():
            stop = StopReason.TOUCHDOWN_FAILED if stop == StopReason.NONE else stop
        if tr.returning and stop == StopReason.NONE:
            stop = StopReason.NO_FOOTHOLD  # the body waits on the way back down
        return stop

    def _lands_short(self, tr: _Transfer, k: int, pose: BodyPose) -> bool:
        """Leg ``k`` of ``tr``, in phase 2 with its contact closed, has met the ground within
        ``_STUMBLE_LAND_M`` of its target on ground the foothold search allows (higher
        ground than the map's: it lands there rather than lifting off it again)."""
        assert self._feet is not None
        foot = self._feet[tr.legs[k]]
        if math.hypot(*(tr.target[k, :2] - foot[:2])) > _STUMBLE_LAND_M:
            return False
        return not bool(self._forbidden_fn(pose)(foot[None, :2])[0])

    def _return_to_liftoff(self, tr: _Transfer, sensed: SensedState,
                           events: list[str]) -> bool:
        """Send the legs still in the air back to their lift-off footholds (clipped into
        their work volumes: the body travelled during phase 1), or, where such a point now
        lies in a zone (laid over it while the leg was up), to the nearest point of its work
        volume that is not forbidden. False when a point is forbidden otherwise (unswept,
        out of reach) or a leg's whole volume is (the legs then keep searching). Putting the
        tripod down only adds support: the robot then stands on six feet and may walk back
        the way it came (the 6 m × 5 m survey, seed 0: a provisional zone laid over a lifted
        tripod's footholds held it in the air, and every back-out, for good)."""
        idx = [k for k in range(3) if not tr.landed[k]]
        legs = [tr.legs[k] for k in idx]
        unclipped, body = self._liftoff_in_reach(tr, sensed.pose, idx)
        forbidden = self._forbidden_fn(sensed.pose)
        bad = forbidden(body)
        out = np.any(np.abs(body - unclipped) > 1e-6, axis=1)
        if (bad & out).any() and tr.liftoff_pose is not None:
            # Its lift-off foothold out of reach and the ground it can reach forbidden: walk
            # the body back the way it came in phase 1 until the foothold is in reach.
            if not tr.retracting:
                events.append(f"no valid foothold for {self.params.search_patience_s:.0f} s: "
                              f"tripod {tr.tripod + 1} out of reach of its lift-off footholds; "
                              "the body steps back to them")
            tr.retracting = True
            return False
        tr.retracting = False
        _, world = self._ground(sensed.pose, body)
        if (bad & ~self.terrain.in_safety_disc(world, self.params.placement_margin)).any():
            # Forbidden for another reason (unswept, out of reach): keep searching — the arm
            # may sweep it yet. Landing elsewhere at the survey's start put a tripod where
            # the next one could not lift (the 6 m × 5 m survey, seed 1: stuck for good).
            return False
        for j in np.flatnonzero(bad):
            cand = self._land_grid[legs[j]]
            ok = ~forbidden(cand)
            if not ok.any():
                return False
            cand = cand[ok]
            body[j] = cand[np.argmin(np.hypot(*(cand - body[j]).T))]
        h, _ = self._ground(sensed.pose, body)
        z = np.clip(h + self.params.max_descent / 2, self._z_lo[legs],
                    self._z_hi[legs] - _Z_MARGIN)
        for j, k in enumerate(idx):
            tr.target[k] = (body[j, 0], body[j, 1], z[j])
            tr.reached[k] = False
        tr.stumbled[:] = False
        self._mark_over_zone(tr, sensed.pose)
        tr.stage, tr.returning = "move", True
        events.append(f"no valid foothold for {self.params.search_patience_s:.0f} s: tripod "
                      f"{tr.tripod + 1} returns to the footholds it lifted off from")
        return True

    def _liftoff_in_reach(self, tr: _Transfer, pose: BodyPose,
                          idx: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """The lift-off footholds of ``tr``'s legs ``idx`` (0–2) in the body frame at
        ``pose`` (k, 2) [m], and the same clipped into their work volumes (the body travels
        during phase 1)."""
        legs = [tr.legs[k] for k in idx]
        body = pose.to_body(tr.liftoff_world[idx])[:, :2]
        return body, np.clip(body, self._lo[legs] + 1e-6, self._hi[legs] - 1e-6)

    @staticmethod
    def _retract_twist(tr: _Transfer, pose: BodyPose, speed: float, dt: float) -> np.ndarray:
        """The body twist (6,) [body frame] that walks the body back towards its pose at
        lift-off (``tr.liftoff_pose``) at up to ``speed`` [m/s], turning back at up to
        ``speed`` / 0.5 m [rad/s]."""
        assert tr.liftoff_pose is not None
        q = tr.liftoff_pose
        d = pose.to_body(np.array([q.x, q.y, pose.z]))[:2]
        dist = float(np.hypot(*d))
        twist = np.zeros(6)
        if dist > 1e-6:
            twist[0:2] = d / dist * min(speed, dist / dt)
        yaw = math.remainder(q.yaw - pose.yaw, 2 * math.pi)
        twist[5] = math.copysign(min(speed / 0.5, abs(yaw) / dt), yaw)
        return twist

    def _gate(self, twist: np.ndarray, support: np.ndarray, dt: float) -> StopReason:
        """Speed gating of 3.8: NONE if the body may move with ``twist`` this period."""
        assert self._feet is not None
        p = self.params
        feet = self._feet
        nxt = feet + feet_velocity(feet, twist) * dt
        # Kinematic travel C of the robot (eq. 3.17) and the feet's next positions.
        lo_s, hi_s, _, _, rows = self._bounds(support)
        feet_s, nxt_s = feet[support], nxt[support]
        kin = kinematic_time(feet_s[:, :2], lo_s, hi_s, twist[:2], float(twist[5]), p)
        if kin.size and (kin.min() <= 0.0):
            return StopReason.KINEMATIC
        if not all_inside_volumes(nxt_s, rows, tol=1e-6):
            return StopReason.KINEMATIC
        tr = self._tr
        if tr is not None and tr.stage in ("move", "descend"):
            # Targets and descending feet ride with the ground: they must stay reachable.
            legs = [leg for k, leg in enumerate(tr.legs) if not tr.landed[k]]
            idx = [k for k in range(3) if not tr.landed[k]]
            pts = (tr.target[idx] if tr.stage == "move" else feet[legs])
            pts_n = pts + feet_velocity(pts, twist) * dt
            # A target still ahead of its volume comes in with the motion; one inside must not
            # be carried out of the far side.
            for leg, q0, q1 in zip(legs, pts.tolist(), pts_n.tolist(), strict=True):
                row = [self._rows6[leg]]
                if (all_inside_volumes([q0], row, z_pad=1.0)
                        and not all_inside_volumes([q1], row, z_pad=1.0)):
                    return StopReason.KINEMATIC
        if len(feet_s) >= 3:
            me_now = self._margin(feet_s)
            me_next = stability_margin(nxt_s)
            if me_next <= p.me_min and me_next < me_now + 1e-12:
                return StopReason.STABILITY
        return StopReason.NONE

    def _vertical_and_level(self, twist: np.ndarray, support: np.ndarray,
                            sensed: SensedState, dt: float) -> None:
        assert self._feet is not None
        p = self.params
        sup = self._feet[support]
        if not len(sup):
            return
        rows = self._bounds(support)[4]
        trial = twist.copy()
        band = None
        if self._hip_band is not None:
            band = (self._hip_band[0] - sensed.pose.z, self._hip_band[1] - sensed.pose.z)
        trial[2] = vertical_speed(sup, p, self._height, band)
        pts = sup.tolist()
        if moves_inside_volumes(pts, trial, dt, rows):
            twist[2] = trial[2]
        trial = twist.copy()
        trial[3], trial[4] = levelling_rates(sensed.roll, sensed.pitch, p)
        if moves_inside_volumes(pts, trial, dt, rows):
            twist[3], twist[4] = trial[3], trial[4]

    def _move_feet(self, twist: np.ndarray, support: np.ndarray, dt: float) -> None:
        assert self._feet is not None
        p = self.params
        feet = self._feet
        ground = feet_velocity(feet, twist) * dt
        new = feet.copy()
        new[support] += ground[support]
        tr = self._tr
        if tr is not None:
            riding = tr.stage in ("move", "descend")
            # Targets ride with the ground like supporting feet (one call for the three).
            tgt_step = feet_velocity(tr.target, twist) * dt if riding else None
            for k, leg in enumerate(tr.legs):
                if tr.landed[k]:
                    continue
                ph = self._phase[leg]
                if tr.doubt:
                    new[leg] = feet[leg]  # held where it is (``_hold_in_air``)
                    continue
                if ph == LegPhase.LIFT:
                    # Phase 1: world-vertical lift at V_1; stops horizontally at the walls.
                    q = feet[leg] + ground[leg]
                    q[2] = min(feet[leg, 2] + p.lift_speed * dt, tr.lift_z[k])
                    x0, y0, x1, y1 = self._rows6[leg][:4]
                    q[0] = min(max(float(q[0]), x0), x1)  # np.clip in plain floats
                    q[1] = min(max(float(q[1]), y0), y1)
                    new[leg] = q
                elif ph == LegPhase.WAIT and tr.stage in ("lift", "search"):
                    new[leg] = feet[leg]  # waits in the body frame for the tripod (3.6.2)
                elif riding and ph in (LegPhase.MOVE, LegPhase.WAIT, LegPhase.DESCEND):
                    assert tgt_step is not None
                    g = tr.target[k] + tgt_step[k]
                    tr.target[k] = g
                    if ph == LegPhase.DESCEND:
                        q = feet[leg] + ground[leg]
                        # Phase 3: world-vertical descent at V_3 relative to the ground.
                        q[2] -= p.descent_speed * dt
                        tr.descended[k] += p.descent_speed * dt
                        new[leg] = q
                        continue
                    if tr.stumbled[k]:
                        # On a bump: carried with the ground, rising at V_1 until clear.
                        q = feet[leg] + ground[leg]
                        q[2] = min(feet[leg, 2] + p.lift_speed * dt,
                                   self._z_hi[leg] - _Z_MARGIN)
                        new[leg] = q
                        continue
                    d = g - feet[leg]
                    dh = math.hypot(d[0], d[1])
                    step_h = min(dh, p.move_speed * dt)
                    q = feet[leg].copy()
                    if dh > 1e-12:
                        q[:2] += d[:2] * (step_h / dh)
                    dz = p.lift_speed * dt
                    # Over a zone (``_mark_over_zone``) down to the target's height only in
                    # the last ticks of the horizontal move, one early: the target rides
                    # with the height control, and both must end on the tick they did.
                    if (d[2] >= 0.0 or not (tr.over_zone[k] or tr.struck[k])
                            or math.ceil(-float(d[2]) / dz - 1e-9) + 1
                            >= math.ceil(dh / (p.move_speed * dt) - 1e-9)):
                        q[2] += min(max(float(d[2]), -dz), dz)
                    r = g - q
                    if math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]) < 1e-9:
                        tr.reached[k] = True
                        self._phase[leg] = LegPhase.WAIT
                    new[leg] = q
        self._feet = new


def _finite(x: float) -> float:
    """Margins as finite numbers: −inf (no support area) becomes −1 m, +inf becomes TIME_CAP."""
    x = float(x)
    if math.isnan(x) or x == -math.inf:
        return -1.0
    if x == math.inf:
        return TIME_CAP
    return x


__all__ = ["FreeGait", "GaitMode"]
