"""The station's Zenoh side: discover robots, receive their telemetry, call their RPCs.

Everything on the wire goes through ``protocol`` (keys, messages, codec, session). Callbacks
(``on_state``, ``on_alarm``, ``on_event``, ``on_presence``) run on Zenoh's threads: they must
be quick and must not raise (exceptions are caught and counted in ``errors``).
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import msgspec
import zenoh

from protocol import codec, keys
from protocol import messages as m
from protocol.client import StationHeartbeat
from protocol.session import SessionOptions, open_session


class LinkError(RuntimeError):
    """An RPC that got no usable reply (timeout, no such robot, undecodable reply)."""


@dataclass
class LinkCallbacks:
    """What the station does with what arrives (all optional; run on Zenoh threads)."""

    on_state: Callable[[str, m.RobotState, float], None] | None = None
    """(robot id, state, station monotonic receive time [s])."""
    on_alarm: Callable[[str, m.Alarm], None] | None = None
    on_event: Callable[[str, m.Event], None] | None = None
    on_presence: Callable[[str, bool], None] | None = None
    """(robot id, alive) when a robot's liveliness token appears or disappears."""
    on_zones: Callable[[str, m.ForbiddenZones], None] | None = None
    """(robot id, every forbidden zone of its terrain map)."""


@dataclass
class LinkStats:
    """Counters for the telemetry panel and the benchmark."""

    states: int = 0
    alarms: int = 0
    events: int = 0
    errors: int = 0
    last_error: str = ""
    rpc_ms: dict[str, float] = field(default_factory=dict)


class StationLink:
    """One Zenoh session for the whole station.

    ``station_id`` names this station in requests, in its liveliness token
    ``dylema/station/<sid>/alive`` and its heartbeat ``dylema/station/<sid>/heartbeat``
    (robots apply their link-loss policy when the token goes or the heartbeat stops).
    """

    def __init__(
        self, opts: SessionOptions, station_id: str, callbacks: LinkCallbacks
    ) -> None:
        keys.check_id("station id", station_id)
        self.station_id = station_id
        self.cb = callbacks
        self.stats = LinkStats()
        self._seq = itertools.count(1)
        self._lock = threading.Lock()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self.session = open_session(opts)
        self._token = self.session.liveliness().declare_token(keys.station_alive(station_id))
        # Robots also need the heartbeat: over TLS a silent link keeps the token alive.
        self._heartbeat = StationHeartbeat(self.session, station_id)
        self._subs = [
            self.session.declare_subscriber(keys.ALL_ROBOTS_STATE, self._on_state),
            self.session.declare_subscriber(keys.ALL_ROBOTS_ALARMS, self._on_alarm),
            self.session.declare_subscriber(keys.ALL_ROBOTS_EVENTS, self._on_event),
            self.session.declare_subscriber(keys.ALL_ROBOTS_ZONES, self._on_zones),
            self.session.liveliness().declare_subscriber(
                keys.ALL_ROBOTS_ALIVE, self._on_alive, history=True
            ),
        ]

    # ------------------------------------------------------------------ incoming
    def _fail(self, where: str, e: Exception) -> None:
        self.stats.errors += 1
        self.stats.last_error = f"{where}: {e}"

    def _on_state(self, sample: zenoh.Sample) -> None:
        t_rx = time.monotonic()
        try:
            rid = keys.robot_id_of(str(sample.key_expr))
            st = codec.decode(sample.payload, m.RobotState)
            self.stats.states += 1
            if rid and self.cb.on_state:
                self.cb.on_state(rid, st, t_rx)
        except Exception as e:  # noqa: BLE001 - a bad sample must not kill the subscriber
            self._fail("state", e)

    def _on_alarm(self, sample: zenoh.Sample) -> None:
        try:
            rid = keys.robot_id_of(str(sample.key_expr))
            a = codec.decode(sample.payload, m.Alarm)
            self.stats.alarms += 1
            if rid and self.cb.on_alarm:
                self.cb.on_alarm(rid, a)
        except Exception as e:  # noqa: BLE001
            self._fail("alarm", e)

    def _on_event(self, sample: zenoh.Sample) -> None:
        try:
            rid = keys.robot_id_of(str(sample.key_expr))
            ev = codec.decode(sample.payload, m.Event)
            self.stats.events += 1
            if rid and self.cb.on_event:
                self.cb.on_event(rid, ev)
        except Exception as e:  # noqa: BLE001
            self._fail("event", e)

    def _on_zones(self, sample: zenoh.Sample) -> None:
        try:
            rid = keys.robot_id_of(str(sample.key_expr))
            zs = codec.decode(sample.payload, m.ForbiddenZones)
            if rid and self.cb.on_zones:
                self.cb.on_zones(rid, zs)
        except Exception as e:  # noqa: BLE001
            self._fail("zones", e)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        try:
            rid = keys.robot_id_of(str(sample.key_expr))
            if rid and self.cb.on_presence:
                self.cb.on_presence(rid, sample.kind == zenoh.SampleKind.PUT)
        except Exception as e:  # noqa: BLE001
            self._fail("alive", e)

    # ------------------------------------------------------------------ outgoing
    def call(
        self, rid: str, verb: str, request: msgspec.Struct | None = None, timeout: float = 3.0
    ) -> m.Reply:
        """Send RPC ``verb`` to robot ``rid`` and return its decoded reply (``ok`` may be
        False with ``error``). Raises ``LinkError`` when no robot answers in ``timeout`` [s]."""
        payload = codec.encode(request) if request is not None else b""
        t0 = time.perf_counter()
        replies = self.session.get(keys.rpc(rid, verb), payload=payload, timeout=timeout)
        for reply in replies:
            ok = reply.ok
            if ok is None:
                err = reply.err
                detail = err.payload.to_string() if err is not None else "error reply"
                raise LinkError(f"{verb} to {rid}: {detail}")
            try:
                out = codec.decode_reply(verb, ok.payload)
            except codec.ProtocolError as e:
                raise LinkError(f"{verb} to {rid}: unreadable reply ({e})") from None
            self.stats.rpc_ms[verb] = (time.perf_counter() - t0) * 1e3
            return out
        raise LinkError(f"{verb} to {rid}: no reply within {timeout:.1f} s (robot offline?)")

    def send_teleop(
        self, rid: str, crab_angle: float, speed: float, yaw_rate: float, mode: str
    ) -> None:
        """Publish one ``TeleopCommand`` to robot ``rid`` (the caller repeats it)."""
        cmd = m.TeleopCommand(
            seq=next(self._seq), station=self.station_id, crab_angle=crab_angle,
            speed=speed, yaw_rate=yaw_rate, mode=mode,  # type: ignore[arg-type]
        )
        with self._lock:
            pub = self._publishers.get(rid)
            if pub is None:
                pub = self._publishers[rid] = self.session.declare_publisher(
                    keys.teleop(rid), congestion_control=zenoh.CongestionControl.DROP,
                    express=True,
                )
        pub.put(codec.encode(cmd))

    def close(self) -> None:
        """Undeclare everything and close the session (robots see the station leave)."""
        self._heartbeat.close()
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # noqa: BLE001 - best effort on shutdown
                pass
        try:
            self._token.undeclare()
        except Exception:  # noqa: BLE001
            pass
        self.session.close()
