"""The DYLEMA operator station: a viser web console over Zenoh and SQLite.

``python -m operator_ui [--host 127.0.0.1 --port 8080 --db station.db --connect ENDPOINT]``

One ``Station`` owns the viser server, the scene, the Zenoh link, the database and the
panels. Zenoh callbacks update the fleet and draw the robot at once (the scene is the
operator's eyes: it must not lag); a 5 Hz refresh thread redraws the text panels, the gait
diagram and the alarm layer when they changed.
"""

from __future__ import annotations

import argparse
import secrets
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser

from operator_ui.fleet import Fleet, RobotView
from operator_ui.link import LinkCallbacks, LinkError, StationLink
from operator_ui.scene import RobotDrawing, SceneView
from operator_ui.storage import StationDb
from operator_ui.teleop import TeleopParams, TeleopSetpoint, TeleopStreamer
from protocol import messages as m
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


TERRAIN_PAD_M = 1.0
"""Ground drawn around the field's bounding box [m]."""
TERRAIN_SAMPLES = 4096
"""Height samples asked of the robot for the terrain mesh (a few thousand: a 4 m field at
about 7 cm spacing, and a 1-MB-class reply at most)."""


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
        self.selected: str | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._terrain_key: tuple | None = None
        self._terrain_retry_t = 0.0
        self.terrain: m.TerrainReply | None = None
        """The last terrain grid drawn (the selected robot's belief)."""
        self.draw_log: deque = deque(maxlen=5000)
        """(robot t [s], state seq, station monotonic receive [s], monotonic drawn [s])."""

        Path(params.db_path).parent.mkdir(parents=True, exist_ok=True)
        self.db = StationDb(params.db_path)
        self.server = viser.ViserServer(host=params.host, port=params.port, label="DYLEMA")
        self.server.gui.configure_theme(
            control_width="large", dark_mode=False, show_logo=False,
            brand_color=(40, 70, 140),
        )
        self.scene = SceneView(self.server)
        self.teleop = TeleopStreamer(self._send_teleop, TeleopParams())

        from operator_ui.panels import build_panels

        self.panels = build_panels(self)
        self.server.on_client_connect(self._on_client_connect)
        self.server.on_client_disconnect(self._on_client_disconnect)

        self.link = StationLink(
            session, self.station_id,
            LinkCallbacks(
                on_state=self._on_state, on_alarm=self._on_alarm, on_event=self._on_event,
                on_presence=self._on_presence, on_zones=self._on_zones,
            ),
        )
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

    # ------------------------------------------------------------------ clients
    def _on_client_connect(self, client: viser.ClientHandle) -> None:
        self.panels.on_client_connect(client)

    def _on_client_disconnect(self, client: viser.ClientHandle) -> None:
        # A page that was holding the drive control is gone: stop streaming at once, so
        # the robot's deadman stops it (DESIGN cmd/teleop).
        if self.teleop.owner_gone(client.client_id):
            self.panels.drive_released("the page that was driving closed")

    # ------------------------------------------------------------------ zenoh callbacks
    def _on_state(self, rid: str, st: m.RobotState, t_rx: float) -> None:
        view = self.fleet.update_state(rid, st, t_rx)
        if self.selected is None:
            self.select(rid)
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
        self.scene.draw_robot(
            view.robot_id,
            RobotDrawing(_pose(st.pose), q, _cov_xy(st), truth),
            selected=view.robot_id == self.selected,
        )

    def _on_alarm(self, rid: str, a: m.Alarm) -> None:
        self.panels.alarms.ingest(rid, [a])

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

    def _on_presence(self, rid: str, alive: bool) -> None:
        self.fleet.set_alive(rid, alive)
        if alive:
            # On (re)connect ask for every alarm after the last one stored (DESIGN "Alarms
            # are never lost"); off the Zenoh thread since it waits for a reply.
            threading.Thread(target=self.panels.alarms.replay, args=(rid,), daemon=True).start()
        if self.selected is None and alive:
            self.select(rid)

    # ------------------------------------------------------------------ commands
    def select(self, rid: str | None) -> None:
        """Make ``rid`` the robot commands go to; stops any drive to the previous one."""
        with self._lock:
            if rid == self.selected:
                return
            prev, self.selected = self.selected, rid
        if prev is not None and self.teleop.engaged_to == prev:
            self.teleop.release()
            self.panels.drive_released("the selected robot changed")
        self.scene.set_selected(rid)
        self.panels.robot_selected(rid)

    def call(self, verb: str, request: object | None = None, rid: str | None = None) -> m.Reply:
        """RPC to the selected robot (or ``rid``); ``LinkError`` if none is selected/answers."""
        target = rid or self.selected
        if target is None:
            raise LinkError("no robot selected")
        return self.link.call(target, verb, request, timeout=self.params.rpc_timeout_s)

    def estop(self) -> str:
        """Engage the e-stop on the selected robot (and stop any drive). Returns a message."""
        self.teleop.release()
        if self.selected is None:
            return "E-STOP: no robot selected"
        try:
            rep = self.call("estop", m.EstopRequest(action="engage", station=self.station_id))
        except LinkError as e:
            return f"E-STOP NOT CONFIRMED: {e}"
        if not rep.ok:
            return f"E-STOP refused: {rep.error.message if rep.error else 'unknown'}"
        return f"E-STOP engaged on {self.selected}"

    def _send_teleop(self, rid: str, sp: TeleopSetpoint) -> None:
        self.link.send_teleop(rid, sp.crab_angle, sp.speed, sp.yaw_rate, sp.mode)

    # ------------------------------------------------------------------ refresh
    def _refresh_loop(self) -> None:
        period = 1.0 / self.params.refresh_hz
        while not self._stop.wait(period):
            try:
                self.panels.refresh()
                self.refresh_terrain()
            except Exception as e:  # noqa: BLE001 - a display bug must not stop the station
                self.link.stats.errors += 1
                self.link.stats.last_error = f"refresh: {e}"

    def terrain_bounds(self) -> tuple[float, float, float, float] | None:
        """What the terrain mesh covers [m]: the field's bounding box plus ``TERRAIN_PAD_M``
        (None without a field: the robot's default, 10 m about itself)."""
        b, _ = self.panels.fields.current_geometry()
        if b is None:
            return None
        lo, hi = b.min(axis=0) - TERRAIN_PAD_M, b.max(axis=0) + TERRAIN_PAD_M
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    def refresh_terrain(self, force: bool = False) -> bool:
        """Ask the selected robot for its terrain belief over ``terrain_bounds`` (the
        ``terrain`` RPC, ``TERRAIN_SAMPLES`` points) and draw it, when the robot or the bounds
        changed since the last time (or ``force``). True when a mesh was drawn."""
        key = (self.selected, self.terrain_bounds())
        if key[0] is None or (key == self._terrain_key and not force):
            return False
        view = self.fleet.robots.get(key[0])
        now = time.monotonic()
        # Only ask a robot that answers, and not more often than every 10 s after a failure:
        # the call blocks this refresh thread for up to the RPC timeout.
        if view is None or view.link_status() != "online" or now < self._terrain_retry_t:
            return False
        self._terrain_key = key
        try:
            rep = self.call("terrain", m.TerrainRequest(bounds=key[1],
                                                        max_samples=TERRAIN_SAMPLES))
        except LinkError as e:
            self._terrain_key, self._terrain_retry_t = None, now + 10.0
            self.link.stats.last_error = f"terrain: {e}"
            return False
        if not rep.ok or not isinstance(rep, m.TerrainReply):
            self.link.stats.last_error = f"terrain: {rep.error.message if rep.error else '?'}"
            return False
        from operator_ui.scene import terrain_mesh

        self.terrain = rep
        self.scene.draw_terrain(*terrain_mesh(rep.x0, rep.y0, rep.dx, rep.dy, rep.nx, rep.ny,
                                              rep.heights))
        return True

    def close(self) -> None:
        self._stop.set()
        self.teleop.close()
        self.link.close()
        self.server.stop()
        self.db.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m operator_ui", description=__doc__)
    parser.add_argument("--host", default="127.0.0.1", help="address to serve the page on")
    parser.add_argument("--port", type=int, default=8080)
    parser.add_argument("--db", default="station.db", help="station SQLite file")
    parser.add_argument("--station-id", default=None)
    add_session_arguments(parser)
    ns = parser.parse_args(argv)
    try:
        params = StationParams(host=ns.host, port=ns.port, db_path=ns.db,
                               station_id=ns.station_id)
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
