"""The robot server: the control loop and its Zenoh I/O (DESIGN "robot_server", SPEC §5).

One ``RobotServer`` runs one robot: every control period ``period_s`` it reads the hardware
port, localizes, asks the mission's path tracker or the teleop stream for a gait command,
gates it through the safety state machine, runs the gait and commands the joints
(``robot_server.controller.Controller``). Around the loop it

- declares the liveliness token ``dylema/robot/<rid>/alive``;
- publishes ``state`` (``RobotState``) at ``state_rate_hz`` and ``event``s;
- serves the RPC queryable ``dylema/robot/<rid>/rpc/*`` (validated; precise error replies);
- subscribes to the teleop stream, the stations' liveliness and their heartbeats (link-loss
  policy: a station is lost when its token goes or its heartbeat is silent for
  ``SafetyParams.link_timeout_s``, so a silent link is noticed whatever the transport);
- records every alarm in the SQLite outbox before publishing it (``record_alarm``);
- takes the local e-stop from SIGUSR1 or from a file appearing (``estop_file``);
- keeps the loaded mission and its progress in a ``MissionFile`` (when given) so that a
  restarted server restores it (``restore_mission``: resume or wait for the operator);
- when the outbox cannot be written (disk full, read-only file), holds the alarm in memory,
  freezes the robot (``estopped``/``fault``, reset refused until the outbox takes the held
  alarms) and says so in ``event``s: an alarm is never dropped.

Threads: Zenoh runs the callbacks on its own threads; they and the control loop share the
robot's state under one lock, so an RPC acts between two ticks and its reply reports the state
it left. The control loop runs in the caller's thread (``run``).
"""

from __future__ import annotations

import math
import sqlite3
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from protocol import codec, keys
from protocol import messages as m
from protocol.codec import ProtocolError
from protocol.session import SessionOptions, open_session
from robot_server.gait.types import GaitCommand, GaitMode, StopReason
from robot_server.localization.nmea import GgaFix, parse_gga
from robot_server.localization.odometry import PoseEstimate
from robot_server.mission import Mission, MissionFile, mission_from_record, mission_record
from robot_server.model import LEG_NAMES
from robot_server.outbox import AlarmOutbox
from robot_server.port import HardwarePort, SensorFrame
from robot_server.safety import Reason, Rejected, SafetyMachine, SafetyParams, SafetyState

ZERO = GaitCommand()


@dataclass(frozen=True)
class RuntimeParams:
    """Robot server parameters.

    - ``robot_id``: the ``<rid>`` of the keys (letters, digits, ``_``, ``-``).
    - ``period_s`` [s] (0.01–1, default 0.1 = the thesis's 10 Hz): control period (robot time).
    - ``rate`` (0.1–100, default 1): robot time / wall time; > 1 runs a simulator faster than
      real time (tests, batch); 1 on a real robot.
    - ``state_rate_hz`` [Hz] (1–20, default 10): telemetry rate, robot time.
    - ``dgps_timeout_s`` [s] (default 2): no valid GGA for this long = fix lost (quality 0).
    - ``safety``: ``SafetyParams`` (deadman, localization budget, stall timeout, link policy).
    """

    robot_id: str = "silo6"
    period_s: float = 0.1
    rate: float = 1.0
    state_rate_hz: float = 10.0
    dgps_timeout_s: float = 2.0
    safety: SafetyParams = field(default_factory=SafetyParams)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first parameter out of bounds."""
        keys.check_id("robot_id", self.robot_id)
        if not 0.01 <= self.period_s <= 1.0:
            raise ValueError(f"period_s must be in [0.01, 1] s, got {self.period_s}")
        if not 0.1 <= self.rate <= 100.0:
            raise ValueError(f"rate must be in [0.1, 100], got {self.rate}")
        if not 1.0 <= self.state_rate_hz <= 20.0:
            raise ValueError(f"state_rate_hz must be in [1, 20] Hz, got {self.state_rate_hz}")
        if not self.dgps_timeout_s > 0:
            raise ValueError(f"dgps_timeout_s must be > 0 s, got {self.dgps_timeout_s}")
        self.safety.validate()


class RobotServer:
    """One robot on the Zenoh network.

    ``port`` the hardware (a simulator backend or a driver); ``controller`` the per-tick
    pipeline (``robot_server.controller.Controller``); ``outbox`` the alarm outbox;
    ``datum`` the field datum copied into alarms; ``localization`` the name of the estimator
    the controller trusts (telemetry). Call ``open(session_options)``, then ``run()``.
    """

    def __init__(self, params: RuntimeParams, port: HardwarePort, controller: Any,
                 outbox: AlarmOutbox, *, datum: m.Datum | None = None,
                 localization: str = "ekf", estop_file: str | Path | None = None,
                 tick_hooks: tuple[Callable[[RobotServer, SensorFrame, Any], None], ...] = (),
                 mission_file: MissionFile | None = None) -> None:
        params.validate()
        self.params = params
        self.rid = params.robot_id
        self.port = port
        self.controller = controller
        self.outbox = outbox
        self.datum = datum
        self.localization = localization
        self.estop_file = Path(estop_file) if estop_file else None
        self.tick_hooks = tick_hooks
        self.safety = SafetyMachine(params.safety)
        self.state_rate_hz = params.state_rate_hz
        self.mission: Mission | None = None
        self.tick_count = 0
        self._lock = threading.RLock()
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._local_estop = threading.Event()
        self._teleop: m.TeleopCommand | None = None
        self._teleop_seq: dict[str, int] = {}
        self._stations: set[str] = set()  # stations whose liveliness token is present
        self._heard: dict[str, float] = {}  # station -> uptime [s] of its last heartbeat
        self._live: set[str] = set()  # stations counted alive (``_live_stations``)
        self._stations_before = 0
        self._hold_q: np.ndarray | None = None
        self._last_q: np.ndarray | None = None
        self._estimate: Any = None
        self._result: Any = None
        self._frame: SensorFrame | None = None
        self._command = ZERO
        self._fix_quality = 0
        self._hdop: float | None = None
        self._last_fix_t: float | None = None
        self._state_seq = 0
        self._event_seq = 0
        self._session: zenoh.Session | None = None
        self._pub_state: Any = None
        self._pub_event: Any = None
        self._decls: list[Any] = []
        self._bad_input_note = 0.0
        self._pending_events: list[tuple[str, str, str]] = []
        self.mission_file = mission_file
        self._saved_key: tuple | None = None
        self._saved_t = -math.inf
        self._save_failed = False
        self._held_alarms: list[dict[str, Any]] = []
        self._held_retry_t = -math.inf
        self._detected: list[Any] = []  # alarms of this tick's detection step, to record
        self._pub_zones: Any = None
        self._zone_arr: np.ndarray | None = None  # the terrain map's zones last seen
        self._zone_src: dict[tuple[float, ...], str] = {}
        self._zones_seq = 0
        self._zones_pub_t = -math.inf
        self._zones_dirty = False

    # ------------------------------------------------------------------ clock
    def uptime(self) -> float:
        """Wall-clock seconds since the server started: the safety machine's clock."""
        return time.monotonic() - self._t0

    # ------------------------------------------------------------------ Zenoh
    def open(self, opts: SessionOptions) -> None:
        """Open the session and declare everything (token, publishers, queryable,
        subscribers)."""
        s = self._session = open_session(opts)
        self._pub_state = s.declare_publisher(
            keys.state(self.rid), congestion_control=zenoh.CongestionControl.DROP)
        # Never BLOCK: these puts run on the control-loop thread, and on a dead radio link a
        # blocking put stalls the loop (and so the link-loss pause) until the link returns.
        self._pub_event = s.declare_publisher(
            keys.event(self.rid), congestion_control=zenoh.CongestionControl.DROP)
        self._pub_zones = s.declare_publisher(
            keys.zones(self.rid), congestion_control=zenoh.CongestionControl.DROP)
        self._decls += [
            s.declare_queryable(keys.rpc_all(self.rid), self._on_query),
            s.declare_subscriber(keys.teleop(self.rid), self._on_teleop),
            s.liveliness().declare_subscriber(keys.ALL_STATIONS_ALIVE, self._on_station,
                                              history=True),
            s.declare_subscriber(keys.ALL_STATIONS_HEARTBEAT, self._on_heartbeat),
        ]
        self._token = s.liveliness().declare_token(keys.alive(self.rid))
        self.event("info", "online", f"robot {self.rid} online")


    def close(self) -> None:
        """Undeclare and close the session, the port and the outbox."""
        self._stop.set()
        if self._session is not None:
            try:
                self._token.undeclare()
                for d in self._decls:
                    d.undeclare()
            finally:
                self._session.close()
                self._session = None
        self.port.close()
        self.outbox.close()

    def request_local_estop(self) -> None:
        """Local e-stop (signal handler safe: only sets a flag read by the next tick)."""
        self._local_estop.set()

    def stop(self) -> None:
        """Make ``run`` return after the current tick."""
        self._stop.set()

    # ------------------------------------------------------------------ publishing
    def event(self, level: str, code: str, text: str) -> None:
        """Publish an ``Event``."""
        with self._lock:
            self._event_seq += 1
            ev = m.Event(robot_id=self.rid, t=self._robot_t(), seq=self._event_seq,
                         level=level, code=code, text=text)  # type: ignore[arg-type]
        if self._pub_event is not None:
            self._pub_event.put(codec.encode(ev))

    def record_alarm(self, *, t: float, x: float, y: float, sigma_m: float, signal: float,
                     fix_quality: int | None = None, hdop: float | None = None
                     ) -> m.Alarm | None:
        """Record an alarm durably in the outbox, then publish it on
        ``dylema/robot/<rid>/alarm/<id>``; returns it. ``t`` [s] robot time; ``x``, ``y`` [m]
        local frame; ``sigma_m`` [m]; ``signal`` detector signal; DGPS fix quality and HDOP
        default to the robot's current ones. The detector calls this (e.g. from a tick hook).

        If the outbox cannot take it (``sqlite3.Error``: disk full, read-only, I/O error) the
        alarm is held in memory, the robot freezes (``estopped``, reason ``fault``) and an
        ``outbox_failed`` event says why; the held alarms are written (and published, with
        their sequence numbers) as soon as the outbox accepts writes again. Returns None then.
        """
        fields = dict(t=t, x=x, y=y, sigma_m=sigma_m, signal=signal,
                      fix_quality=self._fix_quality if fix_quality is None else fix_quality,
                      hdop=self._hdop if hdop is None else hdop,
                      mission_id=self.mission.mission_id if self.mission else None,
                      datum=self.datum)
        with self._lock:
            if self._held_alarms:  # keep the order: older held alarms get the lower seq
                self._held_alarms.append(fields)
                return None
            try:
                alarm = self.outbox.record_alarm(**fields)
            except sqlite3.Error as e:
                self._held_alarms.append(fields)
                self._outbox_failed(e)
                return None
        self._publish_alarm(alarm)
        return alarm

    def _outbox_failed(self, e: Exception) -> None:
        text = (f"alarm outbox {self.outbox.path} not writable ({type(e).__name__}: {e}); "
                f"{len(self._held_alarms)} alarm(s) held in memory, robot frozen until it is "
                "writable again")
        with self._lock:
            if self._hold_q is None and self._last_q is not None:
                self._hold_q = self._last_q.copy()
            self.safety.fault(self.uptime(), self.tick_count, text)
            self._teleop = None
        self._pending_events.append(("error", "outbox_failed", text))

    def _retry_held_alarms(self) -> None:
        """Write the held alarms (oldest first) once the outbox accepts them again."""
        now = self.uptime()
        if not self._held_alarms or now - self._held_retry_t < 1.0:
            return
        self._held_retry_t = now
        written: list[m.Alarm] = []
        with self._lock:
            try:
                while self._held_alarms:
                    written.append(self.outbox.record_alarm(**self._held_alarms[0]))
                    self._held_alarms.pop(0)
            except sqlite3.Error:
                pass
            left = len(self._held_alarms)
        for alarm in written:
            self._publish_alarm(alarm)
        if written:
            self.event("info" if not left else "warning", "outbox_recovered",
                       f"alarm outbox writable again: {len(written)} held alarm(s) recorded, "
                       f"{left} still held" + ("; reset the e-stop to continue" if not left
                                               else ""))

    def _publish_alarm(self, alarm: m.Alarm) -> None:
        if self._session is not None:
            # Drop rather than block under congestion: this runs on the control loop, and the
            # outbox replays a dropped alarm (the station asks for it on reconnect or on the
            # gap the next alarm reveals).
            self._session.put(keys.alarm(self.rid, alarm.id), codec.encode(alarm),
                              congestion_control=zenoh.CongestionControl.DROP,
                              priority=zenoh.Priority.INTERACTIVE_HIGH)
        return alarm

    # ------------------------------------------------------------------ callbacks
    def _on_station(self, sample: zenoh.Sample) -> None:
        sid = keys.station_id_of(str(sample.key_expr))
        if sid is None:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._stations.add(sid)
            else:
                self._stations.discard(sid)
                self._heard.pop(sid, None)  # a withdrawn token counts at once
            changes = self._update_stations(self.uptime())
        for level, code, text in changes:
            self.event(level, code, text)

    def _on_heartbeat(self, sample: zenoh.Sample) -> None:
        sid = keys.station_id_of(str(sample.key_expr))
        if sid is None:
            return
        with self._lock:
            now = self.uptime()
            self._heard[sid] = now
            changes = self._update_stations(now) if sid not in self._live else []
        for level, code, text in changes:
            self.event(level, code, text)

    def _live_stations(self, now: float) -> set[str]:
        """The stations counted alive at uptime ``now`` [s]: those heard (heartbeat) within
        ``link_timeout_s``, and those with a token that never sent a heartbeat (judged by the
        token alone). A token whose heartbeats stopped does not count: over TLS a silent link
        is not closed by Zenoh's lease and the token would stay for the whole outage."""
        timeout = self.safety.params.link_timeout_s
        fresh = {sid for sid, t in self._heard.items() if now - t <= timeout}
        return fresh | {sid for sid in self._stations if sid not in self._heard}

    def _update_stations(self, now: float) -> list[tuple[str, str, str]]:
        """Recompute the live stations (caller holds the lock); the ``station_up`` /
        ``station_down`` events of the changes. A station that (re)connects learns at once why
        the robot is where it is: the events of a link outage were published while nobody
        could hear them."""
        live = self._live_stations(now)
        lost, found = sorted(self._live - live), sorted(live - self._live)
        self._live = live
        n, st, out = len(live), self.safety.status, []
        for sid in lost:
            why = ("liveliness token withdrawn" if sid not in self._stations
                   else f"no heartbeat for {now - self._heard[sid]:.1f} s")
            out.append(("info", "station_down", f"station {sid} lost ({n} alive): {why}"))
        robot = f"; robot {st.state.value}" + (
            f" ({st.reason.value}" + (f": {st.detail})" if st.detail else ")")
            if st.reason is not Reason.NONE else "")
        for sid in found:
            out.append(("info", "station_up", f"station {sid} connected ({n} alive){robot}"))
        return out

    def _on_teleop(self, sample: zenoh.Sample) -> None:
        try:
            cmd = codec.decode(sample.payload, m.TeleopCommand)
        except ProtocolError as e:
            self._note_bad_input(f"teleop command refused: {e.message}")
            return
        with self._lock:
            sid = cmd.station or ""
            if cmd.seq <= self._teleop_seq.get(sid, -1):
                return  # late or repeated: the newer command already acts
            try:
                self.safety.teleop(self.uptime(), self.tick_count)
            except Rejected as e:
                self._note_bad_input(str(e))
                return
            self._teleop_seq[sid] = cmd.seq
            self._teleop = cmd
        self._flush_safety_events()

    def _note_bad_input(self, text: str) -> None:
        # Rate-limited: a station streaming bad commands at 20 Hz must not flood the events.
        now = self.uptime()
        if now - self._bad_input_note >= 1.0:
            self._bad_input_note = now
            self.event("warning", "bad_input", text)

    def _on_query(self, query: zenoh.Query) -> None:
        verb = keys.verb_of(str(query.key_expr))
        try:
            req = codec.decode_request(verb or "", query.payload if query.payload else b"")
            reply = self.handle(verb or "", req)
        except ProtocolError as e:
            payload = codec.error_reply(verb, e)
        except Exception as e:  # noqa: BLE001 - a bug must not kill the robot: report it
            payload = codec.error_reply(verb, ProtocolError("internal", f"{type(e).__name__}: {e}"))
        else:
            payload = codec.encode(reply)
        query.reply(query.key_expr, payload)
        self._flush_safety_events()

    # ------------------------------------------------------------------ RPC logic
    def handle(self, verb: str, req: Any) -> m.Reply:
        """Carry out a validated request; ``ProtocolError`` (``rejected``/``invalid``) if it
        cannot be. Public so that tests and local tools can drive a robot without Zenoh."""
        try:
            if verb == "mission.load":
                return self._load(req)
            with self._lock:
                now, tick = self.uptime(), self.tick_count
                if verb.startswith("mission.") and req.mission_id is not None and (
                        self.mission is None or req.mission_id != self.mission.mission_id):
                    raise ProtocolError("rejected", f"mission_id {req.mission_id!r} is not the "
                                        "loaded mission")
                if verb == "mission.start":
                    self.safety.start(now, tick)
                    self._teleop = None
                elif verb == "mission.pause":
                    self.safety.pause(now, tick)
                elif verb == "mission.resume":
                    self.safety.resume(now, tick)
                    self._teleop = None
                elif verb == "mission.abort":
                    self.safety.abort(now, tick)
                    self.mission = None
                elif verb == "estop":
                    if req.action == "engage":
                        self._engage_estop(local=False, by=req.station)
                    else:
                        if self._held_alarms:
                            raise Rejected(f"{len(self._held_alarms)} alarm(s) held in memory: "
                                           "the alarm outbox is not writable; free the disk "
                                           "first")
                        self.safety.reset_estop(now, tick)
                        self._hold_q = None
                elif verb == "mode":
                    if req.link_policy is not None:
                        self.safety.set_link_policy(req.link_policy)
                    return m.ModeReply(ok=True, link_policy=self.safety.params.link_policy)
                elif verb == "config":
                    return self._config(req)
                elif verb == "terrain":
                    return self._terrain(req)
                elif verb == "alarms":
                    alarms, more = self.outbox.since(req.since_seq, req.limit)
                    return m.AlarmsReply(ok=True, alarms=alarms, more=more,
                                         last_seq=self.outbox.last_seq)
                else:  # decode_request already refused unknown verbs
                    raise ProtocolError("unknown_verb", f"unknown verb {verb!r}")
                return m.StatusReply(ok=True, safety=self._safety_info(),
                                     mission=self.mission.progress() if self.mission else None)
        except Rejected as e:
            raise ProtocolError("rejected", str(e)) from None

    def _engage_estop(self, *, local: bool, by: str | None = None) -> None:
        with self._lock:
            if self.safety.status.state is not SafetyState.ESTOPPED:
                # Freeze the joints where they were last commanded: nothing moves from the
                # next command on (≤ 1 control period after the request).
                self._hold_q = None if self._last_q is None else self._last_q.copy()
            detail = "local signal" if local else f"requested by station {by or '(anonymous)'}"
            self.safety.estop(self.uptime(), self.tick_count, local=local, detail=detail)
            self._teleop = None

    def _load(self, req: m.MissionLoadRequest) -> m.MissionLoadReply:
        with self._lock:
            st = self.safety.status.state
            if st in (SafetyState.MISSION, SafetyState.PAUSED):
                raise Rejected(f"a mission is {st.value}: abort it first")
            if st is SafetyState.ESTOPPED:
                raise Rejected("e-stop engaged: reset it first")
            pose = self._pose()
        try:  # planning may take a while: outside the lock, the loop keeps running
            mission = Mission.load(req, (pose[0], pose[1]))
        except ValueError as e:
            raise ProtocolError("invalid", f"mission: {e}") from None
        with self._lock:
            self.safety.load_mission(self.uptime(), self.tick_count)
            self.mission = mission
        self.event("info", "mission_loaded",
                   f"mission {mission.mission_id} loaded: {len(mission.path)} segments, "
                   f"{mission.path.length:.2f} m")
        return m.MissionLoadReply(ok=True, mission_id=mission.mission_id,
                                  segments=len(mission.path), length_m=mission.path.length,
                                  path=[(float(x), float(y)) for x, y in mission.path.points])

    def _config(self, req: m.ConfigRequest) -> m.ConfigReply:
        p = self.safety.params
        changes = {k: getattr(req, k) for k in ("deadman_s", "localization_budget_m",
                                                "stall_timeout_s", "link_timeout_s")
                   if getattr(req, k, None) is not None}
        if changes:
            try:
                self.safety.set_params(replace(p, **changes))
            except ValueError as e:
                raise ProtocolError("invalid", str(e)) from None
        if req.state_rate_hz is not None:
            self.state_rate_hz = req.state_rate_hz
        p = self.safety.params
        return m.ConfigReply(ok=True, deadman_s=p.deadman_s,
                             localization_budget_m=p.localization_budget_m,
                             stall_timeout_s=p.stall_timeout_s, state_rate_hz=self.state_rate_hz,
                             control_period_s=self.params.period_s,
                             link_timeout_s=p.link_timeout_s)

    # ------------------------------------------------------------------ terrain and zones
    def _terrain_map(self) -> Any:
        """The gait's ``TerrainMap`` (the robot's belief of the ground), or None."""
        return getattr(getattr(self.controller, "gait", None), "terrain", None)

    def _track_zones(self, gait_events: Any) -> None:
        """Follow the terrain map's forbidden zones and tell where each came from: in the map
        at the first tick = ``known``; declared by the gait's touchdown-failed event at its
        position = ``touchdown_failed``; any other (detection) = ``alarm``."""
        tmap = self._terrain_map()
        if tmap is None:
            return
        z = tmap.forbidden_zones
        prev = self._zone_arr
        if prev is not None and prev.shape == z.shape and np.array_equal(prev, z):
            return
        failed = " ".join(e for e in gait_events if str(e).startswith("touchdown failed"))
        src: dict[tuple[float, ...], str] = {}
        for row in z:
            k = tuple(float(v) for v in row)
            if k in self._zone_src:
                src[k] = self._zone_src[k]
            elif prev is None:
                src[k] = "known"
            elif f"({k[0]:.3f}, {k[1]:.3f})" in failed:
                src[k] = "touchdown_failed"
            else:
                src[k] = "alarm"
        self._zone_arr, self._zone_src = z, src
        self._zones_seq += 1
        self._zones_dirty = True

    def _zones_list(self) -> list[m.ForbiddenZone]:
        return [m.ForbiddenZone(x=k[0], y=k[1], radius=k[2], safety_radius=k[3], source=s)
                for k, s in self._zone_src.items()]

    def _publish_zones(self) -> None:
        """Publish ``ForbiddenZones`` when they changed, and every 2 s for late stations."""
        now = self.uptime()
        if self._pub_zones is None or not (self._zones_dirty or now - self._zones_pub_t >= 2.0):
            return
        with self._lock:
            msg = m.ForbiddenZones(robot_id=self.rid, t=self._robot_t(), seq=self._zones_seq,
                                   zones=self._zones_list())
            self._zones_dirty, self._zones_pub_t = False, now
        self._pub_zones.put(codec.encode(msg))

    def _terrain(self, req: m.TerrainRequest) -> m.TerrainReply:
        """Heights [m] of the robot's terrain map on a grid of at most ``req.max_samples``
        points over ``req.bounds`` (10 m × 10 m about the robot when None), cells as square
        as the bounds allow."""
        if req.bounds is None:
            x, y, _ = self._pose()
            x0, y0, x1, y1 = x - 5.0, y - 5.0, x + 5.0, y + 5.0
        else:
            x0, y0, x1, y1 = req.bounds
        w, h, n = x1 - x0, y1 - y0, req.max_samples
        nx = int(min(max(2, math.floor(math.sqrt(n * w / h))), n // 2))
        ny = max(2, n // nx)
        xs, ys = np.linspace(x0, x1, nx), np.linspace(y0, y1, ny)
        grid = np.stack(np.meshgrid(xs, ys), axis=-1)  # (ny, nx, 2), row-major by y
        tmap = self._terrain_map()
        height = tmap.height if tmap is not None else getattr(
            self.controller, "terrain_height", None)
        z = np.zeros((ny, nx)) if height is None else np.asarray(height(grid), float)
        z = np.broadcast_to(z, (ny, nx))
        if not np.isfinite(z).all():
            raise ProtocolError("internal", "terrain map returned non-finite heights")
        return m.TerrainReply(ok=True, x0=float(x0), y0=float(y0), dx=float(xs[1] - xs[0]),
                              dy=float(ys[1] - ys[0]), nx=nx, ny=ny,
                              heights=[float(v) for v in z.ravel()],
                              uncertainty=float(getattr(tmap, "uncertainty", 0.0)),
                              zones=self._zones_list())

    # ------------------------------------------------------------------ mission persistence
    def _save_mission(self) -> None:
        """Keep the mission record on disk: at once when the mission, its segment or the safety
        state changes, otherwise every 2 s of robot time (the pose). A disk that refuses is
        reported once (``mission_save_failed``); the mission goes on."""
        if self.mission_file is None:
            return
        with self._lock:
            st = self.safety.status
            mis = self.mission
            alive = mis is not None and not mis.done and st.reason not in (
                Reason.MISSION_DONE, Reason.MISSION_ABORTED)
            key = (mis.mission_id, mis.segment, st.state, st.reason) if alive else None
            t = self._robot_t()
            if key == self._saved_key and (key is None or t - self._saved_t < 2.0):
                return
            rec = None
            if alive:
                est, truth = self._estimate, getattr(self._frame, "truth", None)
                pose = (0.0, 0.0, 0.0) if est is None else (
                    float(est.x), float(est.y), float(est.yaw))
                tp = None if truth is None else (float(truth.x), float(truth.y),
                                                 float(truth.yaw))
                rec = mission_record(mis, state=st.state.value, reason=st.reason.value,
                                     pose=pose, truth=tp)
        try:
            self.mission_file.save(rec)
        except OSError as e:
            if not self._save_failed:
                self._save_failed = True
                self.event("warning", "mission_save_failed",
                           f"mission record {self.mission_file.path} not written ({e}); a "
                           "restart would not restore the mission")
            return
        self._save_failed = False
        self._saved_key, self._saved_t = key, t

    def restore_mission(self, rec: dict, policy: str = "wait") -> None:
        """Restore the mission of a record left by a previous run of this robot server (see
        ``MissionFile``). ``policy`` "wait" (default): the mission is loaded and paused until
        an operator's ``mission.resume``; "resume": a mission that was running goes on at
        once (one that was paused or stopped stays paused). A latched e-stop stays latched.
        Every outcome is told in an ``event`` (``mission_restored``)."""
        if policy not in ("wait", "resume"):
            raise ValueError(f"restart_policy must be wait or resume, got {policy!r}")
        mission = mission_from_record(rec)
        was, why = str(rec.get("state")), str(rec.get("reason"))
        with self._lock:
            now, tick = self.uptime(), self.tick_count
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
        self._flush_safety_events()
        self.event("warning", "mission_restored",
                   f"robot server restarted: mission {mission.mission_id} restored at segment "
                   f"{mission.segment}/{len(mission.path)} (was {was}"
                   f"{'' if why in ('none', 'None') else ': ' + why}); {action}")

    # ------------------------------------------------------------------ control loop
    def run(self, max_ticks: int | None = None) -> None:
        """Run the control loop at ``period_s / rate`` wall seconds per tick until ``stop``
        (or ``max_ticks``). Deadlines are absolute, so jitter does not accumulate."""
        wall_period = self.params.period_s / self.params.rate
        next_t = time.monotonic()
        n = 0
        while not self._stop.is_set() and (max_ticks is None or n < max_ticks):
            try:
                self.tick()
            except Exception as e:  # noqa: BLE001 - freeze the robot, keep answering stations
                self._fault(e)
            n += 1
            next_t += wall_period
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()  # overran: restart the schedule, do not burst

    def tick(self) -> None:
        """One control period: sense, localize, decide, act, publish."""
        dt = self.params.period_s
        frame = self.port.read()
        with self._lock:
            self.tick_count += 1
            now, tick = self.uptime(), self.tick_count
            self._frame = frame
            self._update_fix(frame)
            if self._local_estop.is_set() or (self.estop_file and self.estop_file.exists()):
                self._local_estop.clear()
                self._engage_estop(local=True)
            estimate = self.controller.estimate(frame)
            self._estimate = estimate
            self._pending_events.extend(self._update_stations(now))
            stations = len(self._live)
            self.safety.tick(now, tick, position_sigma_m=float(estimate.sigma_xy),
                             budget_exceeded=bool(estimate.budget_exceeded),
                             stability_stop=self._gait_stop(StopReason.STABILITY),
                             no_foothold=self._gait_stop(StopReason.NO_FOOTHOLD),
                             stations=stations, stations_before=self._stations_before)
            self._stations_before = stations
            if self.safety.status.state is SafetyState.ESTOPPED:
                if self._hold_q is None:
                    self._hold_q = np.array(frame.joint_angles, float)
                self.port.command(self._hold_q)
                self._command = ZERO
            else:
                cmd = self._decide(estimate, dt)
                scan = self._scan(frame, estimate, cmd, dt)
                if scan is not None:
                    cmd = scan.command  # gated: the sweep must stay ahead of the feet
                result = self.controller.act(frame, estimate, cmd, dt)
                self._result = result
                self._command = cmd
                self._last_q = np.array(result.joint_targets, float)
                self.port.command(self._last_q)
                if scan is not None:
                    self.port.command_arm(scan.arm_t, scan.arm_head_body)
                for text in result.gait.events:
                    self._pending_events.append(("info", "gait", text))
                self._track_zones(result.gait.events)
            self.port.step(dt)
        detected, self._detected = self._detected, []
        for a in detected:  # the outbox first, then the publication (record_alarm)
            self.record_alarm(t=a.t, x=a.x, y=a.y, sigma_m=a.sigma_m, signal=a.signal,
                              fix_quality=a.fix_quality, hdop=a.hdop)
        for hook in self.tick_hooks:
            hook(self, frame, estimate)
        self._retry_held_alarms()
        self._save_mission()
        self._flush_safety_events()
        if self._pending_events:
            events, self._pending_events = self._pending_events, []
            for level, code, text in events:
                self.event(level, code, text)
        k = max(1, round(1.0 / (self.state_rate_hz * dt)))
        if tick % k == 0:
            self.publish_state()
        self._publish_zones()

    def _scan(self, frame: SensorFrame, estimate: Any, cmd: GaitCommand, dt: float) -> Any:
        """The detection step (``robot_server.detection``) when the controller has one: its
        alarms are recorded after the tick, a change of the sweep-lead gate is an event."""
        det = getattr(self.controller, "detection", None)
        if det is None:
            return None
        scan = det.step(frame, estimate, cmd, dt, self._fix_quality, self._hdop)
        self._detected.extend(scan.alarms)
        if scan.event:
            level = "warning" if scan.event.startswith("stopped") else "info"
            self._pending_events.append((level, "sweep_lead", scan.event))
        return scan

    def _fault(self, e: Exception) -> None:
        """A tick raised: hold the joints (latched like an e-stop) and tell the stations."""
        text = f"{type(e).__name__}: {e}"
        with self._lock:
            first = self.safety.status.reason is not Reason.FAULT
            if self._hold_q is None and self._last_q is not None:
                self._hold_q = self._last_q.copy()
            self.safety.fault(self.uptime(), self.tick_count, text)
            self._teleop = None
            try:
                if self._hold_q is not None:
                    self.port.command(self._hold_q)
                self.port.step(self.params.period_s)
            except Exception:  # noqa: BLE001 - the port itself failed: nothing more to do
                pass
        self._flush_safety_events()
        if first:
            self.event("error", "fault", f"control loop fault, robot frozen: {text}")
        self.publish_state()  # the stations keep seeing the robot (frozen, reason "fault")

    def _decide(self, estimate: Any, dt: float) -> GaitCommand:
        source = self.safety.moving_source
        if source == "teleop" and self._teleop is not None:
            c = self._teleop
            return GaitCommand(crab_angle=c.crab_angle, speed=c.speed, yaw_rate=c.yaw_rate,
                               mode=GaitMode(c.mode))
        if source == "mission" and self.mission is not None:
            x, y, yaw = self._pose()
            cmd = self.mission.step(x, y, yaw, dt)
            if self.mission.done:
                self.safety.mission_done(self.uptime(), self.tick_count)
                return ZERO
            return cmd
        return ZERO

    def _gait_stop(self, reason: StopReason) -> bool:
        g = getattr(self._result, "gait", None)
        return g is not None and g.stop_reason is reason

    def _update_fix(self, frame: SensorFrame) -> None:
        before = self._fix_quality
        for line in frame.nmea:
            fix = parse_gga(line)
            if isinstance(fix, GgaFix):
                self._fix_quality, self._hdop, self._last_fix_t = fix.quality, fix.hdop, frame.t
        lost = self._last_fix_t is None or frame.t - self._last_fix_t > self.params.dgps_timeout_s
        if lost:
            self._fix_quality, self._hdop = 0, None
        if self._fix_quality != before:
            if self._fix_quality == 0:
                self._pending_events.append(("warning", "dgps_lost", "DGPS fix lost"))
            else:
                self._pending_events.append(
                    ("info", "dgps_fix", f"DGPS fix quality {self._fix_quality}"))

    def _robot_t(self) -> float:
        return float(self._frame.t) if self._frame is not None else 0.0

    def _pose(self) -> tuple[float, float, float]:
        """The estimated (x [m], y [m], yaw [rad]) of the last tick."""
        est = self._estimate
        if est is None:
            raise Rejected("the control loop has not run yet: try again")
        return (float(est.x), float(est.y), float(est.yaw))

    def _safety_info(self) -> m.SafetyInfo:
        s = self.safety.status
        return m.SafetyInfo(state=s.state.value, reason=s.reason.value, since=s.since,
                            tick=s.tick, detail=s.detail,
                            link_policy=self.safety.params.link_policy,
                            stations=len(self._live))

    def _flush_safety_events(self) -> None:
        with self._lock:
            changes = self.safety.take_changes()
        for st in changes:
            alarming = st.state in (SafetyState.STOPPED, SafetyState.ESTOPPED)
            level = "warning" if alarming or st.reason is Reason.LINK_LOST else "info"
            code, text = st.state.value, st.state.value
            if st.reason is not Reason.NONE:
                code, text = f"{code}:{st.reason.value}", f"{text} ({st.reason.value})"
            self.event(level, code, text + (f": {st.detail}" if st.detail else ""))

    def state_message(self) -> m.RobotState:
        """The current telemetry."""
        with self._lock:
            return self._state_message()

    def _state_message(self) -> m.RobotState:
        frame, res, est = self._frame, self._result, self._estimate
        sensed = getattr(res, "sensed", None)
        pose = None if sensed is None else sensed.pose
        if pose is not None:
            pose_msg = _pose_msg(pose)
        elif est is not None:
            pose_msg = m.Pose(x=float(est.x), y=float(est.y), yaw=float(est.yaw))
        else:
            pose_msg = m.Pose(x=0.0, y=0.0)
        gait = getattr(res, "gait", None)
        q = np.zeros((6, 3)) if frame is None else np.asarray(frame.joint_angles, float)
        legs: list[m.LegState] = []
        if gait is not None and pose is not None:
            feet_w = pose.to_world(np.asarray(gait.feet_body, float))
            for i, name in enumerate(LEG_NAMES):
                legs.append(m.LegState(name=name, phase=gait.phases[i].value,
                                       support=bool(gait.support[i]),
                                       foot=tuple(map(float, feet_w[i])),  # type: ignore[arg-type]
                                       joints=tuple(map(float, q[i]))))  # type: ignore[arg-type]
        cmd = self._command
        estopped = self.safety.status.state is SafetyState.ESTOPPED
        bv = gait.body_velocity if gait is not None and not estopped else (0.0,) * 6
        self._state_seq += 1
        truth = None if frame is None or frame.truth is None else _pose_msg(frame.truth)
        teleop_t = self.safety.last_teleop
        return m.RobotState(
            robot_id=self.rid, t=self._robot_t(), tick=self.tick_count, seq=self._state_seq,
            pose=pose_msg, cov=_cov_of(est), localization=self.localization,
            gait=cmd.mode.value, crab_angle=cmd.crab_angle, speed=cmd.speed,
            yaw_rate=cmd.yaw_rate, body_speed=float(math.hypot(bv[0], bv[1])),
            stability_margin=float(getattr(gait, "stability_margin", 0.0)),
            kinematic_margin=float(getattr(gait, "kinematic_margin", 0.0)),
            stop_reason=gait.stop_reason.value if gait is not None else "none",
            legs=tuple(legs), fix_quality=self._fix_quality, hdop=self._hdop,
            mission=self.mission.progress() if self.mission else None,
            safety=self._safety_info(), true_pose=truth, last_teleop_t=teleop_t,
            uptime=self.uptime(),
        )

    def publish_state(self) -> None:
        """Publish ``RobotState`` once."""
        msg = self.state_message()
        if self._pub_state is not None:
            self._pub_state.put(codec.encode(msg))


def _pose_msg(p: Any) -> m.Pose:
    return m.Pose(x=float(p.x), y=float(p.y), z=float(p.z), roll=float(p.roll),
                  pitch=float(p.pitch), yaw=float(p.yaw))


def _cov_of(estimate: PoseEstimate | None) -> tuple[float, ...]:
    if estimate is None:
        return (0.0,) * 9
    return tuple(float(v) for v in np.asarray(estimate.P, float)[:3, :3].ravel())


def build_simulated_robot(scenario_path: str | Path, *,
                          start: tuple[float, float, float] | None = None,
                          robot_id: str = "silo6", next_seq: int = 1
                          ) -> tuple[HardwarePort, Any, m.Datum, str]:
    """The simulated robot of a scenario file: ``(port, controller, datum, localization)``.

    Built by the headless runner's builder (``sim.run.build_simulation``): the world, the
    backend with its sensor suite, the robot's terrain map, the free gait, the localizer and,
    when the scenario has buried objects or a detector, the detector behind the port and the
    ``controller.detection`` pipeline (``robot_id``, alarm ``next_seq``). The scenario's
    ``mission`` is ignored: missions come over Zenoh. ``start`` (x [m], y [m], yaw [rad])
    replaces the scenario's start pose: a restarted robot server puts the simulated robot back
    where it stood (a real robot does not move when its computer restarts). Raises
    ``ValueError`` (``sim.scenario.ScenarioError``) naming a bad key.
    """
    from sim.run import build_simulation
    from sim.scenario import load_scenario

    sc = load_scenario(scenario_path)
    if start is not None:
        sc = replace(sc, start=replace(sc.start, x=float(start[0]), y=float(start[1]),
                                       yaw_deg=math.degrees(float(start[2]))))
    sim = build_simulation(sc, robot_id=robot_id, next_seq=next_seq)
    datum = m.Datum(epsg=sc.datum.epsg, easting=sc.datum.easting, northing=sc.datum.northing)
    return sim.port, sim.controller, datum, sc.localization


def drill_alarm_hook(every_s: float) -> Callable[[RobotServer, SensorFrame, Any], None]:
    """A tick hook that records a *drill* alarm every ``every_s`` [s] of robot time at the
    robot's estimated position, with ``signal`` 0 (a real detection is ≥ the threshold τ = 1,
    so drill alarms are told apart in the station's map). For operators' drills of the alarm
    chain (robot outbox → link → station database) and for the fault tests; ``python -m
    robot_server --drill-alarms-every S``."""
    if not every_s > 0:
        raise ValueError(f"drill alarm period must be > 0 s, got {every_s}")
    last: list[float] = []

    def hook(server: RobotServer, frame: SensorFrame, estimate: Any) -> None:
        if not last:
            last.append(frame.t)
            return
        if frame.t - last[0] >= every_s:
            last[0] = frame.t
            server.record_alarm(t=frame.t, x=float(estimate.x), y=float(estimate.y),
                                sigma_m=float(getattr(estimate, "sigma_xy", 0.0)), signal=0.0)

    return hook
