"""The DYLEMA operator station: a viser web console over Zenoh and SQLite.

``python -m operator_ui [--host 127.0.0.1 --port 8080 --db FILE --connect ENDPOINT]``

One ``Station`` owns what is shared: the viser server and its shared scene (robots, zones,
alarms, each robot's mission and swept area), the Zenoh link, the database, the fleet, the
control owner of each robot and one teleop stream per robot. Each browser tab gets its own
``Console`` (``operator_ui.console``: its own forms, selection, camera, drafts, built with
viser's per-client GUI and scene when the tab connects, dropped when it closes).

Zenoh callbacks update the fleet and draw the robots at once (the scene is the operator's
eyes: it must not lag); a refresh thread (5 Hz) redraws the text of every console when it
changed and the shared layers when they changed; E-STOP and control changes are pushed to
every console at once, not at the next refresh.
"""

from __future__ import annotations

import argparse
import secrets
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
import viser

from operator_ui.alarmbook import AlarmBook
from operator_ui.basemap import BaseMap
from operator_ui.console import Console, warm_icons
from operator_ui.control import ControlOwners, Owner
from operator_ui.fleet import Fleet, RobotMission, RobotView
from operator_ui.link import LinkCallbacks, LinkError, StationLink
from operator_ui.scene import RobotDrawing, SharedScene, terrain_mesh
from operator_ui.storage import StationDb
from operator_ui.teleop import TeleopParams, TeleopSetpoint, TeleopStreamer
from protocol import messages as m
from protocol.paths import data_dir
from protocol.session import SessionOptions, add_session_arguments, options_from_args
from robot_server.port import BodyPose


@dataclass(frozen=True)
class StationParams:
    """Station settings.

    - ``host``/``port``: where the web page is served (loopback by default; viser takes the
      next free port if ``port`` is busy: read ``Station.port``).
    - ``db_path``: the station's SQLite file.
    - ``station_id``: name in requests and in the liveliness token (random if None).
    - ``refresh_hz`` [Hz]: text panels and diagram refresh rate (1–20).
    - ``rpc_timeout_s`` [s]: how long a command waits for the robot's reply.
    """

    host: str = "127.0.0.1"
    port: int = 8080
    db_path: str = "station.db"
    station_id: str | None = None
    refresh_hz: float = 5.0
    rpc_timeout_s: float = 3.0

    def validate(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port must be in 0..65535, got {self.port}")
        if not 1.0 <= self.refresh_hz <= 20.0:
            raise ValueError(f"refresh_hz must be in [1, 20] Hz, got {self.refresh_hz}")
        if not 0.1 <= self.rpc_timeout_s <= 30.0:
            raise ValueError(f"rpc_timeout_s must be in [0.1, 30] s, got {self.rpc_timeout_s}")


TERRAIN_SAMPLES = 4096
"""Height samples asked of the robot for the terrain mesh (a few thousand: a 4 m field at
about 7 cm spacing, and a 1-MB-class reply at most)."""


@dataclass
class _TerrainCache:
    replies: dict[tuple, m.TerrainReply] = field(default_factory=dict)
    retry_t: dict[str, float] = field(default_factory=dict)


def _cov_xy(st: m.RobotState) -> np.ndarray:
    c = np.asarray(st.cov, dtype=float)
    if c.size != 9 or not np.all(np.isfinite(c)):
        return np.zeros((2, 2))
    return c.reshape(3, 3)[:2, :2]


def _pose(p: m.Pose) -> BodyPose:
    return BodyPose(p.x, p.y, p.z, p.roll, p.pitch, p.yaw)


class Station:
    """The operator station. ``start()`` serves the page; ``close()`` stops everything."""

    def __init__(self, params: StationParams, session: SessionOptions) -> None:
        params.validate()
        self.params = params
        self.station_id = params.station_id or f"station-{secrets.token_hex(3)}"
        self.fleet = Fleet()
        self.owners = ControlOwners()
        self.missions: dict[str, RobotMission] = {}
        self.reports: dict[str, m.MissionReport] = {}
        """The last mission report of each robot (swept area, remnants)."""
        self.basemaps: list[BaseMap] = []
        """Base maps loaded by any console (shared: each console draws them in its datum)."""
        self.fields_version = 0
        """Bumped whenever a console changes the stored fields (others reload their list)."""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._teleop: dict[str, TeleopStreamer] = {}
        self._terrain = _TerrainCache()
        self._footholds_n: dict[str, int] = {}
        self.draw_log: deque = deque(maxlen=5000)
        """(robot t [s], state seq, station monotonic receive [s], monotonic drawn [s])."""
        self.build_log: deque = deque(maxlen=100)
        """Seconds each console took to build (its GUI queued for the browser)."""
        self.estop_log: deque = deque(maxlen=100)
        """(robot id, monotonic click [s], monotonic reply [s], state in the reply)."""

        Path(params.db_path).parent.mkdir(parents=True, exist_ok=True)
        self.db = StationDb(params.db_path)
        self.server = viser.ViserServer(host=params.host, port=params.port, label="DYLEMA")
        self.server.gui.configure_theme(
            control_width="large", dark_mode=False, show_logo=False, show_share_button=False,
            brand_color=(40, 70, 140),
        )
        self.server.gui.main_panel.dock_right()
        self.scene = SharedScene(self.server)
        self.alarms = AlarmBook(self)
        self.consoles: dict[int, Console] = {}
        """Open consoles by viser client id (``operator_ui.console.Console``)."""
        self.server.on_client_connect(self._on_client_connect)
        self.server.on_client_disconnect(self._on_client_disconnect)

        self.link = StationLink(
            session, self.station_id,
            LinkCallbacks(
                on_state=self._on_state, on_alarm=self._on_alarm, on_event=self._on_event,
                on_presence=self._on_presence, on_zones=self._on_zones,
                on_swept=self._on_swept, on_report=self._on_report,
            ),
        )
        threading.Thread(target=warm_icons, daemon=True, name="station-icons").start()
        self._refresher = threading.Thread(target=self._refresh_loop, daemon=True,
                                           name="station-refresh")
        self._refresher.start()

    @property
    def port(self) -> int:
        """The port actually serving the page."""
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        return f"http://{self.params.host}:{self.port}/"

    # ------------------------------------------------------------------ consoles
    def _on_client_connect(self, client: viser.ClientHandle) -> None:
        t0 = time.perf_counter()
        console = Console(self, client)
        self.build_log.append(time.perf_counter() - t0)
        with self._lock:
            self.consoles[client.client_id] = console
        console.run_soon(lambda: console.refresh(force=True), "refresh console")

    def _on_client_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            console = self.consoles.pop(client.client_id, None)
        if console is not None:
            console.close()
        # A page that held control is gone: stop its streams at once (the robot's deadman
        # stops the robot, DESIGN cmd/teleop) and free its robots for the others.
        stopped = [rid for rid, s in list(self._teleop.items())
                   if s.owner_gone(client.client_id)]
        freed = self.owners.release_all(client.client_id)
        for rid in freed:
            self._control_changed(rid, None)
        if stopped or freed:
            self.broadcast(f"the console that held {', '.join(freed or stopped)} closed: "
                           "control released")

    def console_list(self) -> list:
        with self._lock:
            return list(self.consoles.values())

    def broadcast(self, text: str | None = None, *, author: int | None = None) -> None:
        """Refresh every console's header now (and show ``text`` in each but the console
        ``author`` whose action it tells: that one shows its own answer)."""
        for c in self.console_list():
            def show(c: Console = c) -> None:
                if text and c.id != author:
                    c.say("warn", text)
                c.header.refresh()
                c.drive.refresh()
                c.client.flush()  # now, not at the end of viser's send window

            c.run_soon(show, "broadcast")

    # ------------------------------------------------------------------ control owners
    def take_control(self, rid: str, owner: Owner, *, take_over: bool = False) -> str:
        """Give ``owner`` the control of ``rid`` (``PermissionError`` naming the holder);
        a console taken over stops streaming. Returns the message for the operator."""
        prev = self.owners.take(rid, owner, take_over=take_over)
        if prev is not None:
            self.teleop(rid).owner_gone(prev.client_id)
        self._control_changed(rid, owner)
        self.broadcast(f"{owner.label} took over control of {rid} from {prev.label}"
                       if prev else None, author=owner.client_id)
        return f"You control {rid}."

    def release_control(self, rid: str, client_id: int) -> bool:
        """Release ``rid`` if ``client_id`` holds it (its stream stops)."""
        self.teleop(rid).owner_gone(client_id)
        if not self.owners.release(rid, client_id):
            return False
        self._control_changed(rid, None)
        self.broadcast()
        return True

    def _control_changed(self, rid: str, owner: Owner | None) -> None:
        """The robot-side control lease follows the station's owner (issue 16: a station
        holds the teleop control explicitly): taken when a console takes control, released
        when none holds it. Off the caller's thread (it waits for the robot's reply)."""
        action = "take" if owner is not None else "release"

        def tell() -> None:
            try:
                self.link.call(rid, "control", m.ControlRequest(
                    action=action, epoch=self.link.clock.epoch, station=self.station_id))
            except LinkError as e:
                self.link.stats.errors += 1
                self.link.stats.last_error = f"control {action} on {rid}: {e}"

        threading.Thread(target=tell, daemon=True, name=f"control-{rid}").start()

    # ------------------------------------------------------------------ teleop
    def teleop(self, rid: str) -> TeleopStreamer:
        """The teleop stream to robot ``rid`` (one per robot, created on first use)."""
        with self._lock:
            s = self._teleop.get(rid)
            if s is None:
                s = self._teleop[rid] = TeleopStreamer(self._send_teleop, TeleopParams())
            return s

    def driving(self, rid: str | None) -> bool:
        """True while the station streams teleop to ``rid``."""
        with self._lock:
            s = self._teleop.get(rid or "")
        return s is not None and s.engaged_to == rid

    def release_all_drives(self) -> None:
        for s in list(self._teleop.values()):
            s.release()

    def _send_teleop(self, rid: str, sp: TeleopSetpoint) -> None:
        self.link.send_teleop(rid, sp.crab_angle, sp.speed, sp.yaw_rate, sp.mode)

    # ------------------------------------------------------------------ zenoh callbacks
    def _on_state(self, rid: str, st: m.RobotState, t_rx: float) -> None:
        view = self.fleet.update_state(rid, st, t_rx)
        self._draw_robot(view)
        self.draw_log.append((st.t, st.seq, t_rx, time.monotonic()))

    def _draw_robot(self, view: RobotView) -> None:
        st = view.state
        if st is None:
            return
        q = np.array([leg.joints for leg in st.legs], dtype=float).reshape(-1, 3)
        if q.shape != (6, 3):
            return
        truth = _pose(st.true_pose) if st.true_pose is not None else None
        self.scene.draw_robot(view.robot_id, RobotDrawing(_pose(st.pose), q, _cov_xy(st),
                                                          truth))

    def _on_alarm(self, rid: str, a: m.Alarm) -> None:
        self.alarms.ingest(rid, [a])

    def _on_event(self, rid: str, ev: m.Event) -> None:
        self.fleet.add_event(rid, ev)
        try:
            self.db.run(lambda s: s.add_event(t=time.time(), level=ev.level, code=ev.code,
                                              text=ev.text, robot_id=rid))
        except ValueError as e:
            self.link.stats.errors += 1
            self.link.stats.last_error = f"event from {rid}: {e}"

    def _on_zones(self, rid: str, zs: m.ForbiddenZones) -> None:
        if self.fleet.set_zones(rid, zs):
            self.scene.draw_zones(rid, [(z.x, z.y, z.radius, z.safety_radius, z.source)
                                        for z in zs.zones])

    def _on_swept(self, rid: str, sw: m.SweptArea) -> None:
        """The robot's swept-ground increment: stored per mission (``db``) and shaded."""
        rings = [np.asarray(r, float) for r in sw.polygons if len(r) >= 4]
        if not rings:
            return
        if sw.mission_id is not None:
            for k, ring in enumerate(rings):
                try:
                    self.db.run(lambda s, r=ring, k=k: s.add_swept(
                        sw.mission_id, [list(map(list, r))], t=time.time(),
                        piece_id=f"{rid}:{sw.seq}:{k}"))
                except (KeyError, ValueError) as e:  # an unknown mission: shown, not stored
                    self.link.stats.errors += 1
                    self.link.stats.last_error = f"swept area of {rid}: {e}"
                    break
        self.scene.mark_swept_polygons(rid, rings)

    def _on_report(self, rid: str, rep: m.MissionReport) -> None:
        """A mission ended: its remnants are stored (``db``) and drawn."""
        try:
            self.db.run(lambda s: s.set_remnants(rep.mission_id, [
                {"polygon": [list(p) for p in r.polygon], "reason": r.reason,
                 "zone_ids": list(r.zone_ids), "alarm_ids": list(r.alarm_ids)}
                for r in rep.remnants], t=time.time()))
        except (KeyError, ValueError) as e:
            self.link.stats.errors += 1
            self.link.stats.last_error = f"report of {rid}: {e}"
        self.scene.draw_remnants(rid, [np.asarray(r.polygon, float) for r in rep.remnants])
        with self._lock:
            self.reports[rid] = rep

    def _on_presence(self, rid: str, alive: bool) -> None:
        self.fleet.set_alive(rid, alive)
        if alive:
            # On (re)connect ask for every alarm after the last one stored (DESIGN "Alarms
            # are never lost"); off the Zenoh thread since it waits for a reply.
            threading.Thread(target=self.alarms.replay, args=(rid,), daemon=True).start()

    # ------------------------------------------------------------------ commands
    def call(self, rid: str | None, verb: str, request: object | None = None) -> m.Reply:
        """RPC to robot ``rid``; ``LinkError`` if none is given or it does not answer."""
        if rid is None:
            raise LinkError("no robot selected")
        return self.link.call(rid, verb, request, timeout=self.params.rpc_timeout_s)

    def estop(self, rid: str | None) -> tuple[str, str]:
        """Engage the e-stop on ``rid`` (and stop its teleop stream). Returns (kind, message)
        for the operator; on success every console's header shows ESTOPPED at once, from
        the robot's reply (not at the next telemetry sample)."""
        if rid is None:
            return "error", "E-STOP: no robot selected"
        t0 = time.monotonic()
        self.teleop(rid).release()
        try:
            rep = self.call(rid, "estop", m.EstopRequest(action="engage",
                                                         station=self.station_id))
        except LinkError as e:
            return "error", f"E-STOP NOT CONFIRMED by {rid}: {e}"
        if not rep.ok:
            return "error", f"E-STOP refused by {rid}: {rep.error.message if rep.error else '?'}"
        safety = getattr(rep, "safety", None)
        if isinstance(safety, m.SafetyInfo):
            self.fleet.acknowledge_safety(rid, safety)
        self.estop_log.append((rid, t0, time.monotonic(), safety.state if safety else None))
        self.broadcast()
        return "ok", f"E-STOP engaged on {rid}"

    def apply_status(self, rid: str, rep: m.Reply) -> None:
        """Show the safety state a mission-control reply carries in every console now."""
        safety = getattr(rep, "safety", None)
        if isinstance(safety, m.SafetyInfo):
            self.fleet.acknowledge_safety(rid, safety)
            self.broadcast()

    # ------------------------------------------------------------------ missions
    def set_mission(self, rid: str, mission: RobotMission) -> None:
        """Record (and draw for everyone) the mission just loaded on ``rid``; its swept
        area starts afresh."""
        with self._lock:
            self.missions[rid] = mission
        self.scene.draw_mission(rid, mission.boundary, mission.nogo, mission.sweep,
                                mission.transit)
        self.scene.reset_swept(rid, mission.boundary)

    # ------------------------------------------------------------------ terrain
    def terrain(self, rid: str | None, bounds: tuple[float, float, float, float] | None
                ) -> m.TerrainReply | None:
        """Robot ``rid``'s terrain belief over ``bounds`` [m] (the ``terrain`` RPC,
        ``TERRAIN_SAMPLES`` points), cached per (robot, bounds); None while the robot is not
        online or after a failure (retried after 10 s: the call blocks the caller)."""
        if rid is None:
            return None
        key = (rid, bounds)
        cache = self._terrain
        if key in cache.replies:
            return cache.replies[key]
        view = self.fleet.robots.get(rid)
        now = time.monotonic()
        if view is None or view.link_status() != "online" or now < cache.retry_t.get(rid, 0):
            return None
        try:
            rep = self.call(rid, "terrain", m.TerrainRequest(bounds=bounds,
                                                             max_samples=TERRAIN_SAMPLES))
        except (LinkError, ValueError, msgspec.ValidationError) as e:
            cache.retry_t[rid] = now + 10.0
            self.link.stats.last_error = f"terrain: {e}"
            return None
        if not rep.ok or not isinstance(rep, m.TerrainReply):
            cache.retry_t[rid] = now + 10.0
            self.link.stats.last_error = f"terrain: {rep.error.message if rep.error else '?'}"
            return None
        cache.replies[key] = rep
        return rep

    @staticmethod
    def terrain_mesh(rep: m.TerrainReply) -> tuple[np.ndarray, np.ndarray]:
        return terrain_mesh(rep.x0, rep.y0, rep.dx, rep.dy, rep.nx, rep.ny, rep.heights)

    # ------------------------------------------------------------------ refresh
    def _refresh_loop(self) -> None:
        period = 1.0 / self.params.refresh_hz
        while not self._stop.wait(period):
            try:
                self.refresh_shared()
            except Exception as e:  # noqa: BLE001 - a display bug must not stop the station
                self.link.stats.errors += 1
                self.link.stats.last_error = f"refresh: {e}"
            for c in self.console_list():
                c.refresh_soon()

    def refresh_shared(self) -> None:
        """Redraw the shared layers that changed: footholds, swept areas, alarms."""
        for rid in self.fleet.ids():
            view = self.fleet.robots.get(rid)
            if view is not None and view.touchdowns != self._footholds_n.get(rid, -1):
                self._footholds_n[rid] = view.touchdowns
                self.scene.draw_footholds(rid, np.array(list(view.footholds),
                                                        float).reshape(-1, 3))
        self.alarms.redraw_if_changed()

    def close(self) -> None:
        self._stop.set()
        for s in list(self._teleop.values()):
            s.close()
        self.link.close()
        self.server.stop()
        for c in self.console_list():
            c.close()
        self.db.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m operator_ui", description=__doc__)
    parser.add_argument("--host", default="127.0.0.1", help="address to serve the page on")
    parser.add_argument("--port", type=int, default=8080)
    parser.add_argument("--db", default=None,
                        help="station SQLite file (default: station.db in the data directory, "
                             "$DYLEMA_DATA_DIR or ~/.local/share/dylema)")
    parser.add_argument("--station-id", default=None,
                        help="this station's name in the key space (default: the --user name, "
                             "which the router's ACL requires; else a random station-xxxxxx)")
    add_session_arguments(parser)
    ns = parser.parse_args(argv)
    try:
        params = StationParams(
            host=ns.host, port=ns.port,
            db_path=ns.db or str(data_dir() / "station.db"),
            # The ACL lets a station declare only dylema/station/<its user>/alive.
            station_id=ns.station_id or ns.user)
        station = Station(params, options_from_args(ns))
    except ValueError as e:
        parser.error(str(e))
    print(f"DYLEMA station: open {station.url}", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        station.close()
    return 0
