"""The robot's whole per-period behaviour: ``RobotLoop.tick(frame) -> TickRecord``.

One control period (10 Hz in the thesis, SPEC §1)::

    frame   = port.read()
    record  = loop.tick(frame)     # command source → safety → localization → detection gate
                                   # → mission/tracker → gait → port
    port.step(dt)                  # (``loop.step()`` does all three)

Inside ``tick``, in order:

1. the DGPS fix quality and HDOP of the frame's GGA sentences (events when they change);
2. localization (odometry, dr1, dr2, EKF; or the simulator's truth) — SPEC §3;
3. the safety machine's automatic stops (localization budget, stability floor, no foothold,
   link loss, teleop deadman) — ``robot_server.safety``;
4. unless e-stopped: the command source — the loaded mission's kind (open loop, path or
   coverage tracking, ``robot_server.missions``) or the operator's teleop stream; the
   detection step (``robot_server.detection``: new alarms recorded in the outbox, their zones
   and the swept ground in the terrain map, the sweep-lead gate on the command); the free gait
   (SPEC §2) and the legs' inverse kinematics; the joint and arm targets to the port.
   E-stopped: the joints hold where they were.

The headless runner (``sim.run``), the robot server (``robot_server.server``) and every test
that walks the robot drive this one loop; the robot is built by ``robot_server.compose``.
The loop does no I/O but the port's and the outbox's, and owns no thread: the robot server
calls its operator actions (``start``, ``estop``, ``teleop`` …) from its control thread.
"""

from __future__ import annotations

import math
import sqlite3
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from protocol import messages as m
from robot_server.alarms import AlarmRecord
from robot_server.clock import RobotClock
from robot_server.detection import DetectionPipeline, DetectionTick
from robot_server.gait.terrain import TerrainMap
from robot_server.gait.types import GaitCommand, GaitOutput, SensedState, StopReason
from robot_server.localization import Localizer
from robot_server.localization.nmea import GgaFix, parse_gga
from robot_server.localization.odometry import PoseEstimate
from robot_server.missions import (
    Mission,
    MissionStep,
    TeleopSource,
    TrackedMission,
    mission_from_record,
)
from robot_server.model import SILO6
from robot_server.outbox import AlarmOutbox, alarm_fields
from robot_server.port import BodyPose, HardwarePort, SensorFrame
from robot_server.safety import Reason, Rejected, SafetyMachine, SafetyState, SafetyStatus
from robot_server.tracking import TrackingParams

ZERO = GaitCommand()


class Event(NamedTuple):
    """A human-readable event: ``level`` info/warning/error, machine ``code``, ``text``."""

    level: str
    code: str
    text: str


@dataclass(frozen=True)
class TickRecord:
    """What one control tick saw and did.

    - ``t`` [s] frame time; ``tick`` its number; ``frame`` the sensor frame.
    - ``estimate`` the pose the robot trusted; ``sensed`` what the gait was told (None while
      e-stopped).
    - ``requested`` the command source's command; ``command`` after the detection gate (what
      the gait got); ``mission`` the mission kind's step (None without a running mission).
    - ``gait`` the gait's answer (None while e-stopped); ``joint_targets`` (6, 3) [rad] sent
      to the port; ``reachable`` (6,) bool (IK within reach and limits).
    - ``detection`` the detection step (None without a scanning arm or while e-stopped).
    - ``safety`` the safety state after the tick; ``fix`` (GGA quality, HDOP).
    - ``alarms`` alarms recorded in the outbox this tick (ids assigned; publish them);
      ``swept`` polygons (M, 2) [m, world] of ground swept this tick; ``zones_version`` the
      terrain map's zone counter (changed = publish the zones); ``events`` of the tick.
    """

    t: float
    tick: int
    frame: SensorFrame
    estimate: PoseEstimate
    sensed: SensedState | None
    requested: GaitCommand
    command: GaitCommand
    mission: MissionStep | None
    gait: GaitOutput | None
    joint_targets: np.ndarray
    reachable: np.ndarray
    detection: DetectionTick | None
    safety: SafetyStatus
    fix: tuple[int, float | None]
    alarms: tuple[m.Alarm, ...]
    swept: tuple[np.ndarray, ...]
    zones_version: int
    events: tuple[Event, ...]


def truth_estimate(frame: SensorFrame) -> PoseEstimate:
    """The simulator's true pose as a zero-covariance estimate (``localization: truth``)."""
    if frame.truth is None:
        raise ValueError("localization 'truth' needs a simulator frame with a true pose")
    p = frame.truth
    return PoseEstimate(frame.t, p.x, p.y, p.yaw, np.zeros((3, 3)),
                        support_feet=int(np.count_nonzero(frame.contact)))


def sensed_state(robot: SILO6, frame: SensorFrame, estimate: PoseEstimate,
                 terrain_height: Callable[[np.ndarray], np.ndarray] | None,
                 trust_truth: bool, pose_doubt: bool = False) -> SensedState:
    """What the gait is told: the estimated pose (x, y, yaw from localization; roll and pitch
    from the inclinometer; height from the terrain map under the supporting feet), the
    measured feet (FK of the encoders) and the contact switches. ``trust_truth``: the
    simulator's true pose instead (``localization: truth``). ``pose_doubt``: the pose is not
    to be trusted for a touchdown (``SensedState.pose_doubt``)."""
    feet_body = robot.forward_kinematics(frame.joint_angles)
    if trust_truth and frame.truth is not None:
        pose = frame.truth
        roll, pitch = pose.roll, pose.pitch
    else:
        if frame.inclinometer is not None:
            roll, pitch = frame.inclinometer
        elif frame.truth is not None:  # simulator without an inclinometer model
            roll, pitch = frame.truth.roll, frame.truth.pitch
        else:
            roll = pitch = 0.0
        z = _body_height(robot, feet_body, frame.contact, estimate, roll, pitch, terrain_height)
        pose = BodyPose(estimate.x, estimate.y, z, roll, pitch, estimate.yaw)
    return SensedState(t=frame.t, pose=pose, feet_body=feet_body,
                       contact=np.asarray(frame.contact, bool), roll=roll, pitch=pitch,
                       pose_doubt=pose_doubt)


def _body_height(robot: SILO6, feet_body: np.ndarray, contact: np.ndarray,
                 est: PoseEstimate, roll: float, pitch: float,
                 terrain_height: Callable[[np.ndarray], np.ndarray] | None) -> float:
    # z = mean over supporting feet of H_TM(foot) − (R p_body)_z: the body sits on its feet.
    c = np.asarray(contact, bool)
    if terrain_height is None or not c.any():
        return robot.standing_height
    rot = BodyPose(0.0, 0.0, 0.0, roll, pitch, est.yaw).rotation()
    off = feet_body[c] @ rot.T
    xy = off[:, :2] + np.array([est.x, est.y])
    return float(np.mean(np.asarray(terrain_height(xy)) - off[:, 2]))


class RobotLoop:
    """One robot's control loop (see the module docstring). Built by
    ``robot_server.compose.build_robot``.

    - ``robot`` geometry; ``port`` the hardware; ``gait`` the free gait on ``terrain`` (the
      robot's terrain map: heights, forbidden zones, swept ground); ``localizer`` None =
      trust the simulator's truth; ``detection`` the scanning arm's pipeline (None: no arm).
    - ``outbox`` the alarm outbox (the alarms' identity); ``safety`` the safety machine;
      ``tracking`` the tracker's parameters for path and coverage missions.
    - ``dt`` [s] control period; ``datum`` copied into alarms; ``localization`` the name of
      the trusted estimator (telemetry); ``dgps_timeout_s`` [s] no valid GGA for this long =
      fix lost.
    - ``clock`` the safety machine's clock [s] (the robot server's wall-clock uptime, so that
      the deadman and the link timeout count real seconds); None = the frame time (the
      headless runner: the run is a function of the scenario alone).
    - ``start`` (x [m], y [m], yaw [rad]) where the robot was placed (the estimators'
      initial pose): its pose before the first tick.
    - ``system_utc`` the onboard computer's UTC [s] (dates the GPS time of day when no
      station has synchronised the clock); None = no date but the station's (the runner).
    Alarms carry UTC from ``utc_clock`` (``robot_server.clock.RobotClock``: GPS time, else
    the station heartbeats' ``observe_station``).
    """

    def __init__(self, *, robot: SILO6, port: HardwarePort, gait: Any, terrain: TerrainMap,
                 localizer: Localizer | None, detection: DetectionPipeline | None,
                 outbox: AlarmOutbox, safety: SafetyMachine, tracking: TrackingParams,
                 dt: float, datum: m.Datum | None = None, localization: str = "ekf",
                 dgps_timeout_s: float = 2.0, clock: Callable[[], float] | None = None,
                 start: tuple[float, float, float] | None = None,
                 system_utc: Callable[[], float] | None = None) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be > 0 s, got {dt}")
        self.robot, self.port, self.gait, self.terrain = robot, port, gait, terrain
        self.localizer, self.detection, self.outbox = localizer, detection, outbox
        self.safety, self.tracking, self.dt = safety, tracking, dt
        self.datum, self.localization = datum, localization
        self.dgps_timeout_s = dgps_timeout_s
        self.clock = clock
        self.start_pose = start
        self.system_utc = system_utc
        self.utc_clock = RobotClock()
        self.mission: Mission | None = None
        self.teleop_source = TeleopSource()
        self.tick_count = 0
        self.fix_quality = 0
        self.hdop: float | None = None
        self._last_fix_t: float | None = None
        self.frame: SensorFrame | None = None
        self.estimate: PoseEstimate | None = None
        self.last: TickRecord | None = None
        self._hold_q: np.ndarray | None = None
        self._last_q: np.ndarray | None = None
        self._events: list[Event] = []
        self._held: list[dict[str, Any]] = []
        self._held_retry_t = -math.inf
        self._recorded: list[m.Alarm] = []
        self._report: m.MissionReport | None = None
        self._reports: list[m.MissionReport] = []
        self._mission_t0: float | None = None
        self.stuck_events = 0
        self._stuck_on: set[str] = set()
        """Provisional zones beside a robot waiting for its operator (``_stuck``)."""
        self._stuck_since = 0.0
        """[s] when it began waiting beside them (``PROVISIONAL_WAIT_S``)."""
        self._restore_alarm_zones()

    # ------------------------------------------------------------------ clock and state
    def now(self) -> float:
        """The safety machine's clock [s] (see ``clock``)."""
        if self.clock is not None:
            return float(self.clock())
        return float(self.frame.t) if self.frame is not None else 0.0

    @property
    def held_alarms(self) -> int:
        """Alarms held in memory because the outbox refused them (robot frozen meanwhile)."""
        return len(self._held)

    def pose(self) -> tuple[float, float, float]:
        """The estimated (x [m], y [m], yaw [rad]) of the last tick; before the first, where
        the robot was placed (``Rejected`` when that is unknown too)."""
        est = self.estimate
        if est is None:
            if self.start_pose is None:
                raise Rejected("the control loop has not run yet: try again")
            return tuple(map(float, self.start_pose))  # type: ignore[return-value]
        return (float(est.x), float(est.y), float(est.yaw))

    def take_events(self) -> list[Event]:
        """Events since the last call (or tick): safety-state changes, mission and operator
        actions, alarm-outbox trouble."""
        self._flush_safety()
        out, self._events = self._events, []
        return out

    def event(self, level: str, code: str, text: str) -> None:
        """Queue an event (published by the robot server, written by the runner)."""
        self._events.append(Event(level, code, text))

    # ------------------------------------------------------------------ the tick
    def step(self) -> TickRecord:
        """Read the port, ``tick``, advance the port by ``dt``."""
        rec = self.tick(self.port.read())
        self.port.step(self.dt)
        return rec

    def tick(self, frame: SensorFrame) -> TickRecord:
        """One control period on ``frame`` (module docstring); commands the port."""
        dt = self.dt
        self.frame = frame
        self.tick_count += 1
        now, tick = self.now(), self.tick_count
        self._update_fix(frame)
        est = truth_estimate(frame) if self.localizer is None else self.localizer.update(frame)
        self.estimate = est
        g_prev = None if self.last is None else self.last.gait
        d_prev = None if self.last is None else self.last.detection
        asked = (self.last is not None and self.last.mission is not None
                 and (self.last.requested.speed > 1e-9
                      or abs(self.last.requested.yaw_rate) > 1e-9))
        # The sweep gate held a motion the mission asked for (waiting for the arm is normal
        # for a pass time or two; lasting, it means the ground ahead cannot be swept).
        held = asked and d_prev is not None and not d_prev.gate.ok
        asked_cmd = self.last.requested if asked and self.last is not None else ZERO
        self.safety.tick(now, tick, position_sigma_m=float(est.sigma_xy),
                         budget_exceeded=bool(est.budget_exceeded),
                         stability_stop=g_prev is not None
                         and g_prev.stop_reason is StopReason.STABILITY,
                         no_foothold=g_prev is not None
                         and g_prev.stop_reason is StopReason.NO_FOOTHOLD,
                         sweep_blocked=d_prev.gate.reason if held and d_prev else None,
                         protection_level_m=float(est.protection_level_m),
                         integrity_alarm=est.integrity_alarm,
                         position=(float(est.x), float(est.y)), yaw=float(est.yaw),
                         asked_speed_mps=asked_cmd.speed, asked_yaw_rate=asked_cmd.yaw_rate)
        if self.safety.status.state is SafetyState.STUCK and self.safety.status.tick == tick:
            self._stuck(now)
        elif self.safety.status.state is SafetyState.STUCK and self._stuck_on:
            self._unstick_if_withdrawn(now)
        sensed = gait = det = mstep = None
        requested = command = ZERO
        reachable = np.ones(6, bool)
        if self.safety.status.state is SafetyState.ESTOPPED:
            if self._hold_q is None:
                self._hold_q = np.array(frame.joint_angles, float)
            q = self._hold_q
            self.port.command(q)
        else:
            requested, mstep = self._decide(est, dt, now)
            command = requested
            if self.detection is not None:
                det = self.detection.step(
                    frame, est, requested, dt, self.fix_quality, self.hdop,
                    record=self._record_alarm,
                    walk_m=None if mstep is None else mstep.remaining_m)
                command = det.command  # gated: the sweep must stay ahead of the feet
                if not det.gate.ok and mstep is not None and self.mission is not None:
                    self.mission.held()
                if det.event:
                    level = "warning" if det.event.startswith("stopped") else "info"
                    self.event(level, "sweep_lead", det.event)
            # With its localization over budget or its integrity bad, the robot sets no foot
            # down where its pose says (a tripod in the air waits), in any state — stopped,
            # paused, stuck; an operator driving by hand has taken that over.
            doubt = (self.safety.pose_in_doubt
                     and self.safety.status.state is not SafetyState.TELEOP)
            sensed = sensed_state(self.robot, frame, est, self.terrain.height,
                                  self.localizer is None, pose_doubt=doubt)
            gait = self.gait.step(command, sensed, dt)
            q, reachable = self.robot.inverse_kinematics(gait.feet_body)
            self._last_q = np.array(q, float)
            self.port.command(self._last_q)
            if det is not None:
                self.port.command_arm(det.arm_t, det.arm_head_body)  # type: ignore[attr-defined]
            for text in gait.events:
                self.event("info", "gait", text)
        self._retry_held(now)
        alarms = self.take_recorded()
        rec = TickRecord(
            t=frame.t, tick=tick, frame=frame, estimate=est, sensed=sensed,
            requested=requested, command=command, mission=mstep, gait=gait,
            joint_targets=np.array(q, float), reachable=np.asarray(reachable, bool),
            detection=det, safety=self.safety.status,
            fix=(self.fix_quality, self.hdop), alarms=alarms,
            swept=() if det is None else det.swept, zones_version=self.terrain.version,
            events=tuple(self.take_events()),
        )
        self.last = rec
        return rec

    def finish(self) -> tuple[m.Alarm, ...]:
        """End of a run: close every open detector cluster (their alarms recorded and
        returned, their zones in the terrain map)."""
        if self.detection is not None:
            self.detection.flush(record=self._record_alarm)
        return self.take_recorded()

    def take_recorded(self) -> tuple[m.Alarm, ...]:
        """The alarms recorded in the outbox since the last call (``tick`` takes them into
        its record): the ones to publish."""
        out, self._recorded = tuple(self._recorded), []
        return out

    def fault(self, error: Exception) -> None:
        """A tick raised: hold the joints (latched like an e-stop) and say why."""
        text = f"{type(error).__name__}: {error}"
        first = self.safety.status.reason is not Reason.FAULT
        if self._hold_q is None and self._last_q is not None:
            self._hold_q = self._last_q.copy()
        self.safety.fault(self.now(), self.tick_count, text)
        self.teleop_source.clear()
        if self._hold_q is not None:
            self.port.command(self._hold_q)
        if first:
            self.event("error", "fault", f"control loop fault, robot frozen: {text}")

    def _decide(self, est: PoseEstimate, dt: float,
                now: float) -> tuple[GaitCommand, MissionStep | None]:
        source = self.safety.moving_source
        if source == "teleop" and self.teleop_source.command is not None:
            return self.teleop_source.command, None
        if source == "mission" and self.mission is not None:
            step = self.mission.step(float(est.x), float(est.y), float(est.yaw), dt,
                                     budget_exceeded=bool(est.budget_exceeded))
            if step.done:
                self.safety.mission_done(now, self.tick_count)
                self._finish_mission("complete")
                return ZERO, step
            return step.command, step
        return ZERO, None

    def _update_fix(self, frame: SensorFrame) -> None:
        before = self.fix_quality
        for line in frame.nmea:
            fix = parse_gga(line)
            if isinstance(fix, GgaFix):
                self.fix_quality, self.hdop, self._last_fix_t = fix.quality, fix.hdop, frame.t
                if fix.quality > 0 and fix.utc_s is not None:
                    self.utc_clock.observe_gga(frame.t, fix.utc_s, system_utc=None if
                                               self.system_utc is None else self.system_utc())
        if self._last_fix_t is None or frame.t - self._last_fix_t > self.dgps_timeout_s:
            self.fix_quality, self.hdop = 0, None
        if self.fix_quality != before:
            if self.fix_quality == 0:
                self.event("warning", "dgps_lost", "DGPS fix lost")
            else:
                self.event("info", "dgps_fix", f"DGPS fix quality {self.fix_quality}")

    # ------------------------------------------------------------------ alarms
    def record_alarm(self, **fields: Any) -> m.Alarm | None:
        """Record an alarm in the outbox (its id assigned there) and queue it for
        publication (``TickRecord.alarms``). If the outbox cannot take it (``sqlite3.Error``:
        disk full, read-only, I/O error) the alarm is held in memory, the robot freezes
        (``estopped``, reason ``fault``; reset refused until the outbox takes the held alarms)
        and an ``outbox_failed`` event says why. Returns the alarm, or None when held."""
        fields.setdefault("mission_id", self.mission.mission_id if self.mission else None)
        fields.setdefault("datum", self.datum)
        fields.setdefault("stamp", self.utc_clock.stamp(float(fields["t"])))
        if self._held:  # keep the order: older held alarms get the lower seq
            self._held.append(fields)
            return None
        try:
            alarm = self.outbox.record_alarm(**fields)
        except sqlite3.Error as e:
            self._held.append(fields)
            self._outbox_failed(e)
            return None
        self._recorded.append(alarm)
        return alarm

    def _record_alarm(self, a: AlarmRecord) -> m.Alarm | None:
        return self.record_alarm(**alarm_fields(
            a, self.mission.mission_id if self.mission else None, self.datum))

    def _outbox_failed(self, e: Exception) -> None:
        text = (f"alarm outbox {self.outbox.path} not writable ({type(e).__name__}: {e}); "
                f"{len(self._held)} alarm(s) held in memory, robot frozen until it is "
                "writable again")
        if self._hold_q is None and self._last_q is not None:
            self._hold_q = self._last_q.copy()
        self.safety.fault(self.now(), self.tick_count, text)
        self.teleop_source.clear()
        self.event("error", "outbox_failed", text)

    def _retry_held(self, now: float) -> None:
        """Write the held alarms (oldest first) once the outbox accepts them again."""
        if not self._held or now - self._held_retry_t < 1.0:
            return
        self._held_retry_t = now
        written = 0
        try:
            while self._held:
                self._recorded.append(self.outbox.record_alarm(**self._held[0]))
                self._held.pop(0)
                written += 1
        except sqlite3.Error:
            pass
        left = len(self._held)
        if written:
            self.event("info" if not left else "warning", "outbox_recovered",
                       f"alarm outbox writable again: {written} held alarm(s) recorded, "
                       f"{left} still held" + ("; reset the e-stop to continue" if not left
                                               else ""))

    def _restore_alarm_zones(self) -> None:
        """The forbidden zones of the alarms already in the outbox (a restarted robot must
        not forget where the mines it found are)."""
        seq = 0
        while True:
            alarms, more = self.outbox.since(seq, 1000)
            for a in alarms:
                if a.zone_radius_m is not None and a.zone_radius_m > 0:
                    safety = max(a.zone_safety_m or a.zone_radius_m, a.zone_radius_m)
                    self.terrain.add_forbidden(a.x, a.y, a.zone_radius_m, safety,
                                               source="alarm", alarm_id=a.id)
                seq = max(seq, a.seq)
            if not more:
                return

    # ------------------------------------------------------------------ stuck, remnants
    BLOCKING_M = 1.0
    """[m] zones this close to the body centre are the ones that may block its feet."""

    def blocking_zones(self) -> list[m.ForbiddenZone]:
        """The forbidden zones around the feet (those that can block the gait)."""
        x, y, _ = self.pose()
        return [z for z in self.terrain.zones
                if math.hypot(z.x - x, z.y - y) <= self.BLOCKING_M + z.safety_radius]

    PROVISIONAL_WAIT_S = 60.0
    """[s] how long a robot whose ways on are spent waits beside provisional zones for the
    merger to withdraw them before its mission may end (``_unstick_if_withdrawn``; the
    merger closes a cluster 5.5 s after its last sample, yet on MuJoCo's rough ground, the
    8 m × 6 m L, seed 5, five provisional zones stood for good beside a robot that could not
    sweep their objects again)."""

    def _stuck(self, now: float, again: bool = False) -> None:
        """The safety machine says stuck: the mission's own way on (a detour, a re-plan
        around the blocking zones) resumes it, or — its ways on spent — ends it with the
        rest of its field as remnants (``TrackingParams.out_of_ways``); otherwise the robot
        waits for its operator. ``again``: the same stop, after ``PROVISIONAL_WAIT_S``
        beside provisional zones (they no longer hold the end back)."""
        self.stuck_events += 0 if again else 1
        x, y, _ = self.pose()
        blocking = self.blocking_zones()
        near = [z.id for z in blocking]
        ids = (", ".join(near[:8]) + (f" and {len(near) - 8} more" if len(near) > 8 else "")
               or "none")
        provisional = set() if again else {z.id for z in blocking
                                           if z.source == "alarm" and z.alarm_id is None}
        # Only a mission's own stop: stuck while an operator drives by hand, the robot
        # stays theirs (a way on would hand control back to the mission, or end it).
        was = None if self.last is None else self.last.safety.state
        if self.mission is not None and self.safety.mission_loaded \
                and (again or was is SafetyState.MISSION):
            # Beside zones still provisional (an object being located) it may not end: the
            # merger may withdraw them (``_unstick_if_withdrawn``).
            text = self.mission.recover(x, y, self.terrain.zones, self.robot,
                                        self.terrain.swept, may_end=not provisional)
            if self.mission.done:
                self.safety.resume(now, self.tick_count, text or "")
                self.safety.mission_done(now, self.tick_count)
                self._finish_mission("complete")
                self.event("warning", "stuck", f"stuck at ({x:.2f}, {y:.2f}): {text}")
                return
            if text:
                self.event("warning", "stuck", f"stuck at ({x:.2f}, {y:.2f}) beside zones "
                           f"{ids}: {text}; resuming")
                self.safety.resume(now, self.tick_count, text)
                return
        self.event("warning", "stuck",
                   f"stuck at ({x:.2f}, {y:.2f}) beside zones {ids}: release a zone (mark its "
                   "alarm false), re-plan from here, or drive the robot out")
        self._stuck_on, self._stuck_since = provisional, now

    def _unstick_if_withdrawn(self, now: float) -> None:
        """A robot waiting for its operator beside provisional zones (an object still being
        located) goes on by itself once the merger withdraws one: the final zone that
        replaces them is smaller, the way may be clear (the 1.5 m strip, seed 13: stuck for
        good beside eight provisional zones that were withdrawn 6 s later). If it is not,
        it stops again and its mission's ways on start afresh."""
        have = {z.id for z in self.terrain.zones}
        gone = sorted(self._stuck_on - have)
        if not gone and now - self._stuck_since > self.PROVISIONAL_WAIT_S:
            self._stuck_on = set()
            self._stuck(now, again=True)
            return
        if not gone or not self.safety.mission_loaded:
            return
        self._stuck_on = set()
        if self.mission is not None:
            self.mission.forget_recoveries()
        text = f"provisional zone(s) {', '.join(gone)} withdrawn: resuming"
        self.event("info", "stuck", text)
        self.safety.resume(now, self.tick_count, text)

    def _finish_mission(self, end: str) -> None:
        """The mission's report: swept area, remnants, stuck events (``take_report``)."""
        mis = self.mission
        if mis is None or self._report is not None and self._report.mission_id == \
                mis.mission_id:
            return
        rem = mis.remnants(self.terrain.zones, self.terrain.swept)
        poly = mis.area_polygon()
        area = 0.0 if poly is None else float(poly.area)
        swept = max(area - sum(r.area_m2 for r in rem), 0.0)
        t = float(self.frame.t) if self.frame is not None else 0.0
        self._report = m.MissionReport(
            robot_id=self.outbox.robot_id, mission_id=mis.mission_id, t=t, end=end,
            field_area_m2=area, swept_m2=swept,
            duration_s=t - (self._mission_t0 if self._mission_t0 is not None else t),
            remnants=rem, stuck_events=self.stuck_events,
            detours=getattr(mis, "detours", 0), replans=getattr(mis, "replans", 0))
        self._reports.append(self._report)
        if rem:
            self.event("info", "remnants",
                       f"mission {mis.mission_id}: {len(rem)} remnant(s), "
                       f"{sum(r.area_m2 for r in rem):.2f} m² not swept")

    def take_reports(self) -> list[m.MissionReport]:
        """Mission reports since the last call (publish them)."""
        out, self._reports = self._reports, []
        return out

    @property
    def report(self) -> m.MissionReport | None:
        """The last finished mission's report."""
        return self._report

    def release_zones(self, zone_ids: Sequence[str] = (), alarm_id: str | None = None
                      ) -> list[m.ForbiddenZone]:
        """Withdraw forbidden zones: an operator marked their alarm false (``alarm_id``) or
        released them by id. Known zones (``map.load``) are not released this way."""
        gone = self.terrain.remove_zones(ids=[i for i in zone_ids], alarm_id=alarm_id)
        kept = [z for z in gone if z.source == "known"]
        for z in kept:
            self.terrain.add_zone(z)
        gone = [z for z in gone if z.source != "known"]
        if gone:
            self.event("warning", "zones_released",
                       "zone(s) " + ", ".join(z.id for z in gone) + " released by an operator"
                       + (f" (alarm {alarm_id} marked false)" if alarm_id else ""))
        return gone

    def replan(self) -> str:
        """``mission.replan``: the rest of the mission re-planned from where the robot is,
        around the zones that block it (``Rejected`` when the mission cannot)."""
        mis = self.mission
        if mis is None or not self.safety.mission_loaded:
            raise Rejected("no mission loaded")
        if not isinstance(mis, TrackedMission) or mis.area is None:
            raise Rejected("only a coverage mission can be re-planned")
        x, y, yaw = self.pose()
        text = mis.replan(x, y, self.terrain.zones, self.terrain.swept, yaw)
        if text is None:
            raise Rejected("re-planning found no way from here")
        self.event("info", "replanned", text)
        return text

    # ------------------------------------------------------------------ operator actions
    # Each raises ``Rejected`` (state unchanged) when the current state refuses it.

    def accept_refix(self, by: str) -> bool:
        """``localization.accept_refix``: the operator ``by`` (a station id, or who else
        decided) checked the robot's position and accepts a re-fix onto the DGPS — the
        localizer's ``accept_refix`` (the EKF's: the next fix of a used quality
        re-initialises the position, the integrity monitor starts afresh). False, nothing
        done, when the trusted estimator has no re-fix (dead reckoning, truth)."""
        accept = getattr(self.localizer, "accept_refix", None)
        if accept is None:
            return False
        accept()
        self.event("warning", "refix_accepted",
                   f"re-fix accepted by {by}: the next DGPS fix re-initialises the position")
        return True

    def load_mission(self, mission: Mission) -> None:
        """Make ``mission`` (planned by ``missions.load_mission``) the loaded mission."""
        self.safety.load_mission(self.now(), self.tick_count)
        mission.sweep = None if self.detection is None else self.detection.sweep_params
        self.mission = mission
        self._mission_t0 = None
        self.stuck_events = 0
        self._stuck_on = set()
        length = "" if mission.path is None else (
            f": {len(mission.path)} segments, {mission.path.length:.2f} m")
        self.event("info", "mission_loaded", f"mission {mission.mission_id} loaded{length}")

    def check_mission(self, mission_id: str | None) -> None:
        if mission_id is not None and (self.mission is None
                                       or mission_id != self.mission.mission_id):
            raise Rejected(f"mission_id {mission_id!r} is not the loaded mission")

    def start(self, mission_id: str | None = None) -> None:
        """``mission.start``."""
        self.check_mission(mission_id)
        self.safety.start(self.now(), self.tick_count)
        self.teleop_source.clear()
        if self._mission_t0 is None:
            self._mission_t0 = float(self.frame.t) if self.frame is not None else 0.0

    def pause(self, mission_id: str | None = None) -> None:
        """``mission.pause``."""
        self.check_mission(mission_id)
        self.safety.pause(self.now(), self.tick_count)

    def resume(self, mission_id: str | None = None) -> None:
        """``mission.resume``: the operator's; the mission's own ways on start afresh."""
        self.check_mission(mission_id)
        self.safety.resume(self.now(), self.tick_count)
        self.teleop_source.clear()
        if self.mission is not None:
            self.mission.forget_recoveries()

    def abort(self, mission_id: str | None = None) -> None:
        """``mission.abort``: the mission is dropped (its report says so)."""
        self.check_mission(mission_id)
        self.safety.abort(self.now(), self.tick_count)
        self._finish_mission("aborted")
        self.mission = None

    def link_lost(self) -> None:
        """No station supervises the running mission (the robot server's link supervisor):
        the safety machine's link-loss policy applies."""
        self.safety.link_lost(self.now(), self.tick_count)

    def estop(self, *, local: bool, detail: str = "") -> None:
        """E-stop: the joints freeze where they were last commanded (≤ 1 control period)."""
        if self.safety.status.state is not SafetyState.ESTOPPED:
            self._hold_q = None if self._last_q is None else self._last_q.copy()
        self.safety.estop(self.now(), self.tick_count, local=local, detail=detail)
        self.teleop_source.clear()

    def reset_estop(self) -> None:
        """Leave the e-stop (refused while alarms are held in memory)."""
        if self._held:
            raise Rejected(f"{len(self._held)} alarm(s) held in memory: the alarm outbox is "
                           "not writable; free the disk first")
        self.safety.reset_estop(self.now(), self.tick_count)
        self._hold_q = None

    def teleop(self, cmd: GaitCommand) -> None:
        """Take an operator's command (a teleop command the robot server's command gate
        accepted, or a test's): the robot follows it while commands keep coming (the safety
        machine's deadman)."""
        self.safety.teleop(self.now(), self.tick_count)
        self.teleop_source.take(cmd)

    def load_map(self, req: m.MapLoadRequest) -> m.MapLoadReply:
        """``map.load``: the terrain prior and the known zones (refused while a mission
        runs: the feet's ground must not change under a walking robot)."""
        st = self.safety.status.state
        if st in (SafetyState.MISSION, SafetyState.TELEOP):
            raise Rejected(f"robot is in {st.value}: load the map while it stands")
        samples = 0
        if req.terrain is not None:
            self.terrain.load_grid(req.terrain)
            samples = len(req.terrain.heights)
        self.terrain.remove_zones(sources=("known", "operator"))
        for z in req.zones:
            self.terrain.add_zone(z)
        return m.MapLoadReply(ok=True, zones=len(self.terrain.zones),
                              terrain_samples=samples)

    def restore_mission(self, rec: dict, policy: str = "wait") -> None:
        """Restore the mission of a record left by a previous run (``Mission.record`` plus
        ``state``/``reason``). ``policy`` "wait": loaded and paused until an operator's
        ``mission.resume``; "resume": a mission that was running goes on at once (one that
        was paused or stopped stays paused). A latched e-stop stays latched. Told in a
        ``mission_restored`` event. ``ValueError`` on a damaged record."""
        if policy not in ("wait", "resume"):
            raise ValueError(f"restart_policy must be wait or resume, got {policy!r}")
        mission = mission_from_record(rec, self.tracking)
        mission.sweep = None if self.detection is None else self.detection.sweep_params
        was, why = str(rec.get("state")), str(rec.get("reason"))
        now, tick = self.now(), self.tick_count
        self.mission = mission
        self.safety.load_mission(now, tick)
        self.safety.start(now, tick)
        if was == "estopped":
            self.safety.estop(now, tick, local=(why == "estop_local"),
                              detail="e-stop latched before the restart")
            action = "e-stop kept latched (reset, then resume)"
        elif policy == "resume" and was == "mission":
            action = "mission resumed (restart policy resume)"
        else:
            self.safety.pause(now, tick)
            action = "waiting for an operator's mission.resume"
        where = "" if mission.path is None else f" at segment {mission.segment}/{len(mission.path)}"
        self.event("warning", "mission_restored",
                   f"robot server restarted: mission {mission.mission_id} restored{where} "
                   f"(was {was}{'' if why in ('none', 'None') else ': ' + why}); {action}")

    # ------------------------------------------------------------------ events
    def _flush_safety(self) -> None:
        for st in self.safety.take_changes():
            alarming = st.state in (SafetyState.STOPPED, SafetyState.ESTOPPED)
            level = "warning" if alarming or st.reason is Reason.LINK_LOST else "info"
            code, text = st.state.value, st.state.value
            if st.reason is not Reason.NONE:
                code, text = f"{code}:{st.reason.value}", f"{text} ({st.reason.value})"
            self._events.append(Event(level, code, text + (f": {st.detail}" if st.detail
                                                            else "")))
