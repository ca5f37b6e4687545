"""The safety header: robot, safety state and reason, link age, control owner and E-STOP,
in a panel of its own floating over the top-left of the 3D view — outside the scrolling
control panel, so no scrolling of any tab hides it.

The banner says what the robot does and, when it stopped or got stuck, why and what the
operator can do about it (``operator_actions``). E-STOP needs no control (any console, any
time); it is acknowledged in the page from the robot's reply, without waiting for the next
telemetry sample or refresh.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import viser

from operator_ui.text import esc, line

if TYPE_CHECKING:
    from operator_ui.console import Console
    from protocol import messages as m

STATE_COLOURS = {
    "idle": "#5a6b7d",
    "teleop": "#1f6fd1",
    "mission": "#1d8a3a",
    "paused": "#c98a00",
    "stopped": "#c25400",
    "stuck": "#a03c00",
    "estopped": "#c0001a",
}

REASON_TEXT = {
    "none": "",
    "operator": "paused by an operator",
    "teleop_deadman": "teleoperation stream stopped (deadman 0.5 s)",
    "station_link_lost": "link to the station lost",
    "localization_budget_exceeded": "position uncertainty above the budget",
    "stability_margin_at_floor": "stability margin at its floor",
    "no_valid_foothold": "no valid foothold for its feet",
    "sweep_blocked": "the ground ahead is not swept and the arm cannot reach it",
    "no_progress": "asked to move, the robot has not moved or turned for a while",
    "localization_integrity": "position integrity lost (protection level or fix disagreement)",
    "estop_station": "E-STOP pressed at a station",
    "estop_local": "E-STOP on the robot",
    "fault": "control loop fault",
    "mission_done": "mission complete",
    "mission_aborted": "mission aborted",
    "stuck": "stuck: no safe way forward",
}
"""Operator-facing text of the robot's stop reasons (``robot_server.safety.Reason``)."""

BLOCKING_NAMED = 6
"""Blocking zones named in the banner (a robot beside a band of alarms lists dozens)."""

HEADER_WIDTH_PX = 430
HEADER_HEIGHT_PX = 300
HEADER_TOP_PX = 12
"""The header floats this far from the 3D view's top-left corner [px]."""


def reason_text(reason: str, detail: str = "") -> str:
    """Plain-language reason, with the robot's detail text when it gives one."""
    text = REASON_TEXT.get(reason, reason.replace("_", " "))
    if detail:
        text = f"{text} ({detail})" if text else detail
    return text


def operator_actions(state: str, reason: str, blocking: list[str] | tuple[str, ...] = ()
                     ) -> list[str]:
    """What the operator can do about a robot in ``state`` for ``reason`` (one line each)."""
    if state == "estopped":
        if reason == "fault":
            return ["check the robot's events; Reset E-STOP (Drive tab) once it is fixed"]
        return ["Reset E-STOP (Drive tab) once the area is safe"]
    if state == "paused":
        return ["Resume or Abort (Mission tab)"]
    stuck = (state == "stuck" or reason in ("stuck", "no_valid_foothold", "sweep_blocked")
             or bool(blocking))
    if stuck:
        # Short lines, the blocking zones first: the header shows ~200 px of the banner
        # before it scrolls.
        first = "Resume (Mission tab) once the way is clear"
        if blocking:
            first = ("release a blocking zone by marking its alarm false (Alarms tab), then "
                     "Resume: " + ", ".join(blocking[:BLOCKING_NAMED])
                     + (f" and {len(blocking) - BLOCKING_NAMED} more"
                        if len(blocking) > BLOCKING_NAMED else ""))
        return [first, "re-plan from here (Mission tab), then Resume",
                "drive it out by hand: Take control, Hold to drive (Drive tab)"]
    if state == "stopped":
        if reason == "localization_integrity":
            return ["wait: it goes on by itself once the DGPS agrees with dead reckoning "
                    "again (Resume is refused meanwhile)",
                    "or check the robot's position by eye or a survey mark, then Accept "
                    "re-fix (Mission tab)"]
        if reason == "localization_budget_exceeded":
            return ["wait for the DGPS fix to return, or drive it by hand to open sky"]
        if reason == "stability_margin_at_floor":
            return ["Resume (Mission tab); if it stops again, re-plan or drive out by hand"]
        if reason == "station_link_lost":
            return ["Resume (Mission tab)"]
        if reason == "teleop_deadman":
            return []
        return ["Resume (Mission tab) or drive by hand"]
    return []


def integrity_text(integrity: m.Integrity | None, *, alarm: bool = True) -> str:
    """The protection level against the alert limit, in mm ("PL 34 mm / AL 63 mm"), a
    pending re-fix and (``alarm``) the estimator's integrity alarm when it raised one; ""
    without integrity (a robot that trusts the simulator's truth, or an older robot)."""
    if integrity is None:
        return ""

    def mm(v: float | None) -> str:
        return "–" if v is None else f"{v * 1e3:.0f} mm"

    pl, al = integrity.protection_level_m, integrity.alert_limit_m
    text = f"PL {mm(pl)} / AL {mm(al)}"
    if pl is not None and al is not None and pl > al:
        text += " (PL above AL)"
    if integrity.refix_pending:
        text += "; re-fix pending (next DGPS fix)"
    if alarm and integrity.integrity_alarm:
        text += f"; integrity alarm: {integrity.integrity_alarm}"
    return text


def link_age_text(link: str, age_s: float | None) -> str:
    """Link freshness in steps that do not change at every refresh (so an idle page is not
    redrawn 5 times a second): "< 1 s" while online, whole seconds when stale."""
    if age_s is None:
        return f"link {link}: no telemetry"
    if link == "online":
        return "link OK (< 1 s)"
    return f"link {link.upper()}: last telemetry {age_s:.0f} s ago"


def safety_banner_html(rid: str | None, safety: m.SafetyInfo | None, link: str,
                       age_s: float | None, control: str,
                       integrity: m.Integrity | None = None) -> str:
    """The header banner: robot, safety state in a colour that cannot be missed, reason,
    what to do, the integrity alarm (unless the reason's detail already says it), link age,
    who controls the robot and the protection level against the alert limit
    (``integrity_text``), all operator text escaped."""
    if rid is None:
        return ('<div id="safety-banner" style="padding:8px;border-radius:6px;'
                'background:#777;color:#fff;font-weight:600">No robot discovered yet</div>')
    if link != "online" or safety is None:
        bg, title = "#444", f"{esc(rid)}: LINK {esc(link.upper())}"
        subs = ["no fresh telemetry: what is shown may be out of date"]
        actions: list[str] = []
    else:
        bg = STATE_COLOURS.get(safety.state, "#444")
        title = f"{esc(rid)}: {esc(safety.state.upper())}"
        if safety.position is not None:  # on the title line: the header's height is short
            title += f" at ({safety.position[0]:.2f}, {safety.position[1]:.2f}) m"
        subs = [reason_text(safety.reason, safety.detail)]
        actions = operator_actions(safety.state, safety.reason, safety.blocking_zones)
        alarm = integrity.integrity_alarm if integrity is not None else None
        if alarm and alarm not in safety.detail:
            subs.append(f"integrity alarm: {alarm}")
    sub = "".join(f'<div style="font-weight:400">{esc(s)}</div>' for s in subs if s)
    todo = "".join(f'<div style="font-weight:400;font-size:0.9em">→ {esc(a)}</div>'
                   for a in actions)
    pl = integrity_text(integrity, alarm=False) if link == "online" else ""
    foot = (f'<div style="font-weight:400;font-size:0.85em;opacity:0.9">'
            f'{esc(link_age_text(link, age_s))} · {esc(control)}'
            f'{" · " + esc(pl) if pl else ""}</div>')
    return (f'<div id="safety-banner" style="padding:6px 8px;border-radius:6px;'
            f'background:{bg};color:#fff;font-weight:700;font-size:1.05em">'
            f'{title}{sub}{todo}{foot}</div>')


class HeaderPanel:
    def __init__(self, console: Console) -> None:
        self.console = console
        st = console.station
        gui = console.gui
        self.panel = gui.add_panel()
        with self.panel.add_tab("Safety", viser.Icon.SHIELD):
            self.robot = gui.add_dropdown("Robot", ("(none)",),
                                          hint="This console's commands go to this robot only")
            # E-STOP above the banner: however long the banner grows (a stuck robot's ways
            # out and blocking zones), it cannot push E-STOP out of the header's view.
            self.estop_button = gui.add_button(
                "E-STOP", color="red", icon=viser.Icon.HAND_STOP,
                hint="Emergency stop of the selected robot (latched until reset); needs no "
                     "control",
            )
            # Control and the reply line above the banner too: a stuck robot's banner (its
            # ways out, the zones that block it) ran them off the header's foot.
            self.take = gui.add_button("Take control", icon=viser.Icon.HAND_GRAB,
                                       hint="Only the console holding control may drive "
                                            "the robot or run its missions")
            self.take_over = gui.add_button("Take over control", color="orange",
                                            visible=False)
            self.release = gui.add_button("Release control", color="gray", visible=False)
            self.message = gui.add_html("")
            self.banner = gui.add_html(safety_banner_html(None, None, "offline", None, ""))
            self.identity = gui.add_html(self._identity_html())
        self.panel.float(x=HEADER_TOP_PX, y=HEADER_TOP_PX, width=HEADER_WIDTH_PX,
                         height=HEADER_HEIGHT_PX)
        self._banner = ""
        self._controls: tuple | None = None
        self._options: tuple = ()
        self._ident = ""

        @self.robot.on_update
        def _(_: viser.GuiEvent) -> None:
            if self.robot.value in st.fleet.ids():
                console.select(self.robot.value)

        def press_estop(_: viser.GuiEvent) -> None:
            rid = console.selected
            # Acknowledge the press in this page at once, then the robot's answer.
            self.banner.content = self._banner.replace(
                "</div>", '<div style="font-weight:700">E-STOP SENT…</div></div>', 1)
            console.client.flush()
            console.drive.release_ui(None)
            kind, text = st.estop(rid)
            console.say(kind, text)
            self.refresh(force=True)

        self.estop_button.on_click(console.urgent(press_estop))

        @self.take.on_click
        def _(_: viser.GuiEvent) -> None:
            self._take(take_over=False)

        @self.take_over.on_click
        def _(_: viser.GuiEvent) -> None:
            self._take(take_over=True)

        @self.release.on_click
        def _(_: viser.GuiEvent) -> None:
            rid = console.selected
            if rid is not None and st.release_control(rid, console.id):
                console.drive.release_ui(None)
                console.say("info", f"Control of {rid} released.")

    def _identity_html(self) -> str:
        return (f'<div style="font-size:0.8em;color:#666">console '
                f"{esc(self.console.label)}</div>")

    def _take(self, *, take_over: bool) -> None:
        c = self.console
        if c.selected is None:
            c.say("error", "Take control: no robot selected")
            return
        try:
            c.say("ok", c.station.take_control(c.selected, c.owner(), take_over=take_over))
        except PermissionError as e:
            c.say("error", str(e))
        self.refresh(force=True)

    def robot_selected(self, rid: str | None) -> None:
        ids = tuple(self.console.station.fleet.ids())
        if ids and ids != self._options:
            self._options = ids
            self.robot.options = ids
        if rid is not None and self.robot.value != rid:
            self.robot.value = rid

    def control_text(self) -> str:
        c = self.console
        o = c.station.owners.owner(c.selected)
        if o is None:
            return "control: free"
        return "control: you" if o.client_id == c.id else f"control: {o.label}"

    def refresh(self, force: bool = False) -> None:
        c = self.console
        st = c.station
        ids = tuple(st.fleet.ids())
        if ids != self._options:
            self._options = ids
            self.robot.options = ids or ("(none)",)
            if c.selected in ids:
                self.robot.value = c.selected
        view = st.fleet.robots.get(c.selected) if c.selected else None
        state = view.state if view else None
        age = (time.monotonic() - view.rx_time) if view and view.state else None
        banner = safety_banner_html(c.selected, state.safety if state else None,
                                    view.link_status() if view else "offline", age,
                                    self.control_text(), state.integrity if state else None)
        if force or banner != self._banner:
            self.banner.content = banner
            self._banner = banner
        o = st.owners.owner(c.selected)
        controls = (c.selected is not None and o is None,
                    o is not None and o.client_id != c.id,
                    o is not None and o.client_id == c.id)
        if force or controls != self._controls:
            self._controls = controls
            self.take.visible, self.take_over.visible, self.release.visible = controls
        ident = self._identity_html()
        if ident != self._ident:
            self.identity.content = self._ident = ident


def status_line(kind: str, text: str) -> str:
    """Re-exported for panels: a one-line literal status in HTML."""
    return line(kind, esc(text))
