"""Telemetry panel: pose and σ, DGPS fix and HDOP, margins, gait timing diagram, events,
link status of every robot, and (in simulation) the true-pose toggle."""

from __future__ import annotations

import html
import math
import time
from typing import TYPE_CHECKING

import numpy as np

from operator_ui.fleet import RobotView, gait_diagram

if TYPE_CHECKING:
    from operator_ui.app import Station

FIX_NAMES = {0: "no fix", 1: "GPS", 2: "DGPS", 3: "PPS", 4: "RTK fixed", 5: "RTK float",
             6: "dead reckoning", 7: "manual", 8: "simulation"}
"""NMEA GGA fix quality codes."""
LEVEL_COLOURS = {"error": "#b00", "warning": "#a60", "info": "#333"}


def telemetry_markdown(view: RobotView) -> str:
    """The selected robot's numbers as a markdown table (operator units: m, deg, mm)."""
    st = view.state
    if st is None:
        return "No telemetry yet."
    c = np.asarray(st.cov, dtype=float)
    sig = np.sqrt(np.clip(np.diag(c.reshape(3, 3)), 0, None)) if c.size == 9 else np.zeros(3)
    fix = FIX_NAMES.get(st.fix_quality, str(st.fix_quality))
    hdop = "–" if st.hdop is None else f"{st.hdop:.1f}"
    rows = [
        ("Pose x, y", f"{st.pose.x:.3f} m, {st.pose.y:.3f} m"),
        ("Heading", f"{math.degrees(st.pose.yaw):.1f}°"),
        ("σ x, y, yaw", f"{sig[0] * 1e3:.1f} mm, {sig[1] * 1e3:.1f} mm, "
                        f"{math.degrees(sig[2]):.2f}°"),
        ("Localization", st.localization),
        ("DGPS", f"{fix} (quality {st.fix_quality}), HDOP {hdop}"),
        ("Gait", f"{st.gait}, α {math.degrees(st.crab_angle):.0f}°, "
                 f"{st.body_speed * 1e3:.0f} mm/s"),
        ("Stability margin", f"{st.stability_margin * 1e3:.0f} mm"),
        ("Kinematic margin", f"{st.kinematic_margin * 1e3:.0f} mm"),
        ("Gait stop", st.stop_reason),
        ("Safety", f"{st.safety.state} ({st.safety.reason})"),
    ]
    return "| | |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in rows)


def links_markdown(views: list[RobotView], selected: str | None, now: float) -> str:
    """One line per robot: link status, age of its last telemetry, safety state."""
    if not views:
        return "No robots discovered (waiting for liveliness tokens)."
    lines = ["| robot | link | last | state |", "|---|---|---|---|"]
    for v in views:
        age = "–" if v.state is None else f"{now - v.rx_time:.1f} s"
        state = v.state.safety.state if v.state else "–"
        name = f"**{v.robot_id}** ◀" if v.robot_id == selected else v.robot_id
        lines.append(f"| {name} | {v.link_status(now)} | {age} | {state} |")
    return "\n".join(lines)


class TelemetryPanel:
    def __init__(self, station: Station) -> None:
        self.station = station
        gui = station.server.gui
        self.links = gui.add_markdown("")
        self.table = gui.add_markdown("No telemetry yet.")
        self.gait = gui.add_image(gait_diagram([]), label="Gait (FL FR ML MR RL RR; dark = "
                                                          "support)", format="png")
        self.truth = gui.add_checkbox("Show true pose (simulation)", False,
                                      hint="Green wireframe = simulator truth")
        self.events = gui.add_html("")
        self._cache: dict[str, str] = {}
        self._gait_seq = -1

        @self.truth.on_update
        def _(_: object) -> None:
            station.scene.show_truth = bool(self.truth.value)

    def _set(self, key: str, handle: object, text: str) -> None:
        if self._cache.get(key) != text:
            handle.content = text  # type: ignore[attr-defined]
            self._cache[key] = text

    def refresh(self) -> None:
        st = self.station
        now = time.monotonic()
        views = [st.fleet.robots[r] for r in st.fleet.ids()]
        stats = st.link.stats
        errors = (f"  \nInput refused: {stats.errors} (last: {html.escape(stats.last_error)})"
                  if stats.errors else "")
        self._set("links", self.links, links_markdown(views, st.selected, now) + errors)
        view = st.fleet.robots.get(st.selected or "")
        if view is None:
            return
        self._set("table", self.table, telemetry_markdown(view))
        if view.state is not None and view.state.seq != self._gait_seq:
            self.gait.image = gait_diagram(list(view.gait_history))
            self._gait_seq = view.state.seq
        evs = list(view.events)[:12]
        items = "".join(
            f'<div style="color:{LEVEL_COLOURS.get(e.level, "#333")}">'
            f"t={e.t:.1f}s <b>{html.escape(e.code)}</b> {html.escape(e.text)}</div>"
            for e in evs
        )
        self._set("events", self.events,
                  f'<div style="font-size:0.85em"><b>Events</b>{items or " (none)"}</div>')
