"""The station's panels: an always-visible header (robot, safety banner, E-STOP) above tabs
(Fields, Mission, Drive, Telemetry, Alarms). Each panel is a class built in the current
viser GUI container that keeps its handles and has a ``refresh()`` run at the station's
refresh rate (from the refresh thread)."""

from __future__ import annotations

import html
from typing import TYPE_CHECKING

import numpy as np
import viser

from operator_ui.panels.alarms import AlarmsPanel
from operator_ui.panels.drive import DrivePanel
from operator_ui.panels.fields import FieldsPanel
from operator_ui.panels.mission import MissionPanel
from operator_ui.panels.telemetry import TelemetryPanel

if TYPE_CHECKING:
    from operator_ui.app import Station

STATE_COLOURS = {
    "idle": "#5a6b7d",
    "teleop": "#1f6fd1",
    "mission": "#1d8a3a",
    "paused": "#c98a00",
    "stopped": "#c25400",
    "estopped": "#c0001a",
}

REASON_TEXT = {
    "none": "",
    "operator": "paused by an operator",
    "teleop_deadman": "teleoperation stream stopped (deadman 0.5 s)",
    "station_link_lost": "link to the station lost",
    "localization_budget_exceeded": "position uncertainty above the budget",
    "stability_margin_at_floor": "stability margin at its floor",
    "no_valid_foothold": "no valid foothold (touchdown failed)",
    "estop_station": "E-STOP pressed at a station",
    "estop_local": "E-STOP on the robot",
    "mission_done": "mission complete",
    "mission_aborted": "mission aborted",
}
"""Operator-facing text of the robot's stop reasons (``robot_server.safety.Reason``)."""


def reason_text(reason: str, detail: str = "") -> str:
    """Plain-language reason, with the robot's detail text when it gives one."""
    text = REASON_TEXT.get(reason, reason.replace("_", " "))
    if detail:
        text = f"{text} ({detail})" if text else detail
    return text


def safety_banner_html(rid: str | None, state: str | None, reason: str, detail: str,
                       link: str) -> str:
    """The header banner: robot, safety state in a colour that cannot be missed, reason."""
    if rid is None:
        return ('<div style="padding:8px;border-radius:6px;background:#777;color:#fff;'
                'font-weight:600">No robot discovered yet</div>')
    if link != "online" or state is None:
        bg, title = "#444", f"{html.escape(rid)}: LINK {link.upper()}"
        sub = "no fresh telemetry: what is shown may be out of date"
    else:
        bg = STATE_COLOURS.get(state, "#444")
        title = f"{html.escape(rid)}: {state.upper()}"
        sub = reason_text(reason, detail)
    sub_html = f'<div style="font-weight:400">{html.escape(sub)}</div>' if sub else ""
    return (f'<div id="safety-banner" style="padding:8px;border-radius:6px;background:{bg};'
            f'color:#fff;font-weight:700;font-size:1.05em">{title}{sub_html}</div>')


class Panels:
    """All panels; the station calls these hooks."""

    def __init__(self, station: Station) -> None:
        self.station = station
        gui = station.server.gui
        self.robot = gui.add_dropdown("Robot", ("(none)",), hint="Commands go to this robot only")
        self.banner = gui.add_html(safety_banner_html(None, None, "none", "", "offline"))
        self.estop_button = gui.add_button(
            "E-STOP", color="red", icon=viser.Icon.HAND_STOP,
            hint="Emergency stop of the selected robot (latched until reset)",
        )
        self.message = gui.add_markdown("")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Fields", viser.Icon.MAP):
            self.fields = FieldsPanel(station)
        with tabs.add_tab("Mission", viser.Icon.ROUTE):
            self.mission = MissionPanel(station)
        with tabs.add_tab("Drive", viser.Icon.STEERING_WHEEL):
            self.drive = DrivePanel(station)
        with tabs.add_tab("Telemetry", viser.Icon.ACTIVITY):
            self.telemetry = TelemetryPanel(station)
        with tabs.add_tab("Alarms", viser.Icon.ALERT_TRIANGLE):
            self.alarms = AlarmsPanel(station)
        self._banner_html = ""
        self._footholds_n = -1

        @self.robot.on_update
        def _(_: viser.GuiEvent) -> None:
            if self.robot.value in station.fleet.ids():
                station.select(self.robot.value)

        @self.estop_button.on_click
        def _(_: viser.GuiEvent) -> None:
            self.drive.release_ui()
            self.say(station.estop())

    def say(self, text: str) -> None:
        """Show a one-line message under the E-STOP button."""
        self.message.content = text

    def on_client_connect(self, client: viser.ClientHandle) -> None:
        self.fields.on_client_connect(client)

    def drive_released(self, why: str) -> None:
        self.drive.release_ui()
        self.say(f"Drive released: {why}.")

    def robot_selected(self, rid: str | None) -> None:
        ids = self.station.fleet.ids()
        if ids:
            self.robot.options = ids
            if rid is not None:
                self.robot.value = rid

    def refresh(self) -> None:
        st = self.station
        ids = st.fleet.ids()
        if ids and tuple(ids) != tuple(self.robot.options):
            self.robot.options = ids
            if st.selected in ids:
                self.robot.value = st.selected
        view = st.fleet.robots.get(st.selected) if st.selected else None
        state = view.state if view else None
        banner = safety_banner_html(
            st.selected,
            state.safety.state if state else None,
            state.safety.reason if state else "none",
            state.safety.detail if state else "",
            view.link_status() if view else "offline",
        )
        if banner != self._banner_html:
            self.banner.content = banner
            self._banner_html = banner
        if view is not None and view.touchdowns != self._footholds_n:
            self._footholds_n = view.touchdowns
            st.scene.draw_footholds(np.array(list(view.footholds), float).reshape(-1, 3))
        self.mission.refresh()
        self.drive.refresh()
        self.telemetry.refresh()
        self.alarms.refresh()


def build_panels(station: Station) -> Panels:
    return Panels(station)
