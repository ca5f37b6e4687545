"""One operator's console: everything a browser tab owns, built with viser's per-client GUI
and scene when the tab connects (``Station._on_client_connect``) and gone when it closes.

A console has its own robot selection, forms (field draft, mission inputs, drive setpoint,
alarm filters and notes), previewed plan, camera and scene layers (``ConsoleScene``);
what it shares with the other consoles goes through the ``Station``: the database, the
fleet, the alarms, each robot's control owner and mission. Typing in one tab therefore never
changes another, and a new field in tab 2 leaves tab 1's scene alone.
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

import viser

from operator_ui.control import Owner
from operator_ui.panels.alarms import AlarmsPanel
from operator_ui.panels.drive import DrivePanel
from operator_ui.panels.fields import FieldsPanel
from operator_ui.panels.header import HeaderPanel
from operator_ui.panels.map import MapPanel
from operator_ui.panels.mission import MissionPanel
from operator_ui.panels.telemetry import TelemetryPanel
from operator_ui.scene import ConsoleScene
from operator_ui.text import esc, line

if TYPE_CHECKING:
    from operator_ui.app import Station


ICONS = (viser.Icon.MAP, viser.Icon.ROUTE, viser.Icon.STEERING_WHEEL, viser.Icon.WORLD,
         viser.Icon.ACTIVITY, viser.Icon.ALERT_TRIANGLE, viser.Icon.SHIELD, viser.Icon.HAND_STOP,
         viser.Icon.HAND_GRAB, viser.Icon.PLUS, viser.Icon.UPLOAD, viser.Icon.PHOTO,
         viser.Icon.ZOOM_IN, viser.Icon.CURRENT_LOCATION)
"""Every icon a console uses (``warm_icons``)."""


def warm_icons() -> None:
    """Read every icon once (viser caches them; the first read of each opens its icon
    archive, ~0.1 s): done when the station starts, so the first page is not kept waiting."""
    from viser._icons import svg_from_icon

    for icon in ICONS:
        svg_from_icon(icon)


class Console:
    """The console of viser client ``client`` (tab label "tab <client id>")."""

    def __init__(self, station: Station, client: viser.ClientHandle) -> None:
        self.station = station
        self.client = client
        self.id = client.client_id
        self.name = ""
        """The operator's name, if they typed one (Telemetry tab)."""
        self.selected: str | None = None
        # viser runs every `def` callback in one pool of 32 threads shared by all pages, so
        # two quick actions of one operator (New field, then Import) ran at once and the
        # slower finished last, undoing the other. One worker per console applies this
        # page's actions one at a time, in the order the page sent them; E-STOP alone does
        # not queue behind them (``urgent``).
        self._shared_pool = client.gui._thread_executor
        self.actions = ThreadPoolExecutor(max_workers=1,
                                          thread_name_prefix=f"console-{client.client_id}")
        client.gui._thread_executor = self.actions
        client.scene._thread_executor = self.actions
        self._refresh_queued = False
        self.gui = client.gui
        self.scene = ConsoleScene(client)
        with client.atomic():
            self.header = HeaderPanel(self)
            tabs = self.gui.add_tab_group()
            with tabs.add_tab("Fields", viser.Icon.MAP):
                self.fields = FieldsPanel(self)
            with tabs.add_tab("Mission", viser.Icon.ROUTE):
                self.mission = MissionPanel(self)
            with tabs.add_tab("Drive", viser.Icon.STEERING_WHEEL):
                self.drive = DrivePanel(self)
            with tabs.add_tab("Map", viser.Icon.WORLD):
                self.map = MapPanel(self)
            with tabs.add_tab("Telemetry", viser.Icon.ACTIVITY):
                self.telemetry = TelemetryPanel(self)
            with tabs.add_tab("Alarms", viser.Icon.ALERT_TRIANGLE):
                self.alarms = AlarmsPanel(self)
        self.tabs = tabs

    def urgent(self, fn: Callable[[viser.GuiEvent], None]
               ) -> Callable[[viser.GuiEvent], Coroutine[Any, Any, None]]:
        """An event handler running ``fn`` at once in viser's shared pool, ahead of this
        console's queued actions (viser awaits an ``async`` handler on its event loop, which
        only hands ``fn`` over)."""
        async def handler(ev: viser.GuiEvent) -> None:
            self._shared_pool.submit(fn, ev)
        return handler

    def close(self) -> None:
        """The page is gone: its queued actions still run, then the worker ends."""
        self.actions.shutdown(wait=False)

    def run_soon(self, fn: Callable[[], None], what: str) -> None:
        """Run ``fn`` among this page's actions, after those already queued: the station's
        threads change a console only this way (a 5 Hz refresh reading the field list while
        a Save rewrote it loaded the old field over the name being typed). A failure is
        counted in the link's stats as ``what``, it stops nothing else."""
        def guarded() -> None:
            try:
                fn()
            except Exception as e:  # noqa: BLE001 - a display bug must not stop the station
                self.station.link.stats.errors += 1
                self.station.link.stats.last_error = f"{what}: {e}"

        try:
            self.actions.submit(guarded)
        except RuntimeError:  # the page closed (its worker is shut down)
            pass

    def refresh_soon(self) -> None:
        """Queue one ``refresh`` unless one is waiting already (a page busy with a long
        action gets one refresh after it, not a backlog of them)."""
        if self._refresh_queued:
            return
        self._refresh_queued = True

        def once() -> None:
            self._refresh_queued = False
            self.refresh()

        self.run_soon(once, "refresh console")

    @property
    def label(self) -> str:
        """How the other consoles name this one."""
        return f"{self.name} (tab {self.id})" if self.name else f"tab {self.id}"

    def owner(self) -> Owner:
        return Owner(self.id, self.label)

    # ------------------------------------------------------------------ selection, control
    def select(self, rid: str | None) -> None:
        """Make ``rid`` the robot this console's commands go to; a drive of the previous
        robot by this console stops."""
        if rid == self.selected:
            return
        prev, self.selected = self.selected, rid
        if prev is not None and self.station.owners.holds(prev, self.id):
            self.station.teleop(prev).owner_gone(self.id)
            self.drive.release_ui("the selected robot changed")
        self.header.robot_selected(rid)
        self.fields.robot_selected()
        self.refresh(force=True)

    def holds_control(self, rid: str | None = None) -> bool:
        return self.station.owners.holds(rid or self.selected, self.id)

    def require_control(self, what: str) -> bool:
        """True if this console holds the selected robot's control; else say why not."""
        rid = self.selected
        if rid is None:
            self.say("error", f"{what}: no robot selected")
            return False
        if self.holds_control(rid):
            return True
        o = self.station.owners.owner(rid)
        held = f"held by {o.label}" if o else "nobody holds it"
        self.say("error", f"{what} refused: take control of {rid} first ({held})")
        return False

    # ------------------------------------------------------------------ messages
    def say(self, kind: str, text: str) -> None:
        """A one-line message under the E-STOP button (``kind`` ok/info/warn/error); the
        text is shown literally."""
        self.header.message.content = line(kind, esc(text))

    # ------------------------------------------------------------------ refresh
    def refresh(self, force: bool = False) -> None:
        """Redraw what changed (the station's refresh thread calls this at 5 Hz)."""
        if self.selected is None:
            ids = self.station.fleet.ids()
            if ids:
                self.select(ids[0])
                return
        self.header.refresh(force)
        self.fields.refresh()
        self.mission.refresh(force)
        self.drive.refresh(force)
        self.map.refresh()
        self.telemetry.refresh()
        self.alarms.refresh()
