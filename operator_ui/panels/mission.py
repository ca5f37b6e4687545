"""Mission panel: plan a coverage path over the current field, preview it, send it, run it.

The preview is planned here with the robot's own planner (``robot_server.planning``, a pure
library) and sent as a ``PathMission`` of exactly the previewed points, so the robot follows
what the operator saw (margin and angle included), sweeping and transit segments alike.
"""

from __future__ import annotations

import math
import secrets
from typing import TYPE_CHECKING

import numpy as np
import viser

from operator_ui.link import LinkError
from protocol import messages as m
from robot_server.planning import CoverageParams, CoveragePath, SegmentKind, plan_coverage
from robot_server.tracking import TrackingParams

if TYPE_CHECKING:
    from operator_ui.app import Station

SENSOR_HEAD_SWATH_M = 0.75
"""Width the sensor head sweeps [m]: the thesis's swath spacing (EXP-4, 0.75 m passes)."""


def split_by_kind(path: CoveragePath) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Runs of consecutive segments of the same kind as polylines (sweep runs, transit runs)."""
    sweep: list[np.ndarray] = []
    transit: list[np.ndarray] = []
    run: list[tuple[float, float]] = []
    kind = None
    for s in path.segments:
        if s.kind is not kind and run:
            (sweep if kind is SegmentKind.SWEEP else transit).append(np.array(run))
            run = []
        if not run:
            run = [s.start]
        run.append(s.end)
        kind = s.kind
    if run:
        (sweep if kind is SegmentKind.SWEEP else transit).append(np.array(run))
    return sweep, transit


def path_points(path: CoveragePath, tol: float = 1e-6) -> list[tuple[float, float]]:
    """The path's vertices [m] without consecutive repeats closer than ``tol`` [m] (the
    protocol refuses a zero-length segment)."""
    out: list[tuple[float, float]] = []
    for x, y in path.points:
        if not out or math.hypot(x - out[-1][0], y - out[-1][1]) >= tol:
            out.append((float(x), float(y)))
    return out


def format_duration(seconds: float) -> str:
    """``h:mm:ss`` (or ``m:ss`` under an hour)."""
    s = int(round(max(seconds, 0.0)))
    h, rem = divmod(s, 3600)
    mi, se = divmod(rem, 60)
    return f"{h}:{mi:02d}:{se:02d}" if h else f"{mi}:{se:02d}"


class MissionPanel:
    def __init__(self, station: Station) -> None:
        self.station = station
        gui = station.server.gui
        self.swath = gui.add_number("Swath width [m]", SENSOR_HEAD_SWATH_M, min=0.1, max=5.0,
                                    step=0.05, hint="Default: the sensor head's sweep width")
        self.angle_mode = gui.add_dropdown("Swath angle", ("auto", "set"), initial_value="auto")
        self.angle = gui.add_number("Angle [deg from east]", 0.0, min=-180.0, max=180.0,
                                    step=1.0, disabled=True)
        self.margin = gui.add_number("Margin [m]", round(SENSOR_HEAD_SWATH_M / 2, 3), min=0.0,
                                     max=2.5, step=0.025,
                                     hint="Clearance between the body track and the edges")
        self.speed = gui.add_number("Mission speed [m/s]", 0.05, min=0.005, max=m.MAX_SPEED_MPS,
                                    step=0.005)
        self.preview_btn = gui.add_button("Preview path", icon=viser.Icon.ROUTE)
        self.summary = gui.add_markdown("No path planned.")
        self.send_btn = gui.add_button("Send to robot", disabled=True)
        bg = gui.add_button_group("Control", ("Start", "Pause", "Resume", "Abort"))
        self.progress = gui.add_progress_bar(0.0)
        self.eta = gui.add_markdown("")
        self.plan: CoveragePath | None = None
        self.mission_id: str | None = None
        self._last_eta = ""
        self._swept_n = 0

        @self.angle_mode.on_update
        def _(_: viser.GuiEvent) -> None:
            self.angle.disabled = self.angle_mode.value == "auto"

        @self.preview_btn.on_click
        def _(_: viser.GuiEvent) -> None:
            self.preview()

        @self.send_btn.on_click
        def _(_: viser.GuiEvent) -> None:
            self.send()

        @bg.on_click
        def _(ev: viser.GuiEvent) -> None:
            verb = {"Start": "mission.start", "Pause": "mission.pause",
                    "Resume": "mission.resume", "Abort": "mission.abort"}[ev.target.value]
            self.control(verb)

    # ------------------------------------------------------------------ actions
    def preview(self) -> CoveragePath | None:
        """Plan over the current field; draw it; show length and time estimate."""
        fields = self.station.panels.fields
        boundary, nogo = fields.current_geometry()
        if boundary is None or len(boundary) < 3:
            self.summary.content = "**Cannot plan:** the field needs at least 3 vertices."
            return None
        try:
            swath = float(self.swath.value)
            params = CoverageParams(
                swath_m=swath,
                headland_m=min(float(self.margin.value), swath / 2),
                angle_deg=float(self.angle.value) if self.angle_mode.value == "set" else None,
            )
            start = self._robot_start(boundary)
            path = plan_coverage(boundary, params, obstacles=nogo, start=start)
        except ValueError as e:
            self.summary.content = f"**Cannot plan:** {e}"
            return None
        self.plan = path
        sweep, transit = split_by_kind(path)
        self.station.scene.draw_path(sweep, transit)
        walk = path.time_estimate(float(self.speed.value))
        # The robot spins in place at each corner (thesis 7.3.4) at the tracker's yaw rate:
        # the same estimate the robot's ETA makes.
        t = path.time_estimate(float(self.speed.value), TrackingParams().max_yaw_rate)
        self.summary.content = (
            f"**{path.length:.1f} m** ({path.sweep_length:.1f} m sweeping, "
            f"{path.transit_length:.1f} m transit), {len(path)} segments, swath angle "
            f"{math.degrees(path.angle):.0f}°; about **{format_duration(t)}** at "
            f"{float(self.speed.value):.3f} m/s ({format_duration(walk)} walking, "
            f"{format_duration(t - walk)} turning).  \nBlue = sweep, orange = transit."
        )
        self.send_btn.disabled = False
        return path

    def _robot_start(self, boundary: np.ndarray) -> tuple[float, float] | None:
        """The selected robot's position if it stands inside the field (the path starts
        there), else None."""
        from shapely.geometry import Point, Polygon

        st = self.station.fleet.robots.get(self.station.selected or "")
        if st is None or st.state is None:
            return None
        p = (st.state.pose.x, st.state.pose.y)
        return p if Polygon(boundary).contains(Point(p)) else None

    def send(self) -> bool:
        if self.plan is None:
            self.summary.content = "**Preview a path first.**"
            return False
        self.mission_id = f"m-{secrets.token_hex(4)}"
        try:
            req = m.MissionLoadRequest(
                mission=m.PathMission(points=path_points(self.plan)),
                speed_mps=float(self.speed.value), mission_id=self.mission_id,
                station=self.station.station_id,
            )
        except ValueError as e:
            self.station.panels.say(f"**Cannot send:** {e}")
            return False
        # Recorded first: alarms of this mission find their field through it.
        self._record_mission()
        try:
            rep = self.station.call("mission.load", req)
        except LinkError as e:
            self.station.panels.say(f"**Send failed:** {e}")
            return False
        if not rep.ok:
            self.station.panels.say(f"**Robot refused the mission:** "
                                    f"{rep.error.message if rep.error else '?'}")
            return False
        self.station.panels.say(f"Mission {self.mission_id} loaded on {self.station.selected} "
                                f"({rep.length_m:.1f} m).")
        fields = self.station.panels.fields
        self.station.scene.reset_swept(fields.current_geometry()[0])
        view = self.station.fleet.robots.get(self.station.selected or "")
        if view is not None:
            view.swept_xy.clear()
        self._swept_n = 0
        return True

    def _record_mission(self) -> None:
        fields = self.station.panels.fields
        try:
            fields.record_mission(
                self.mission_id or "", self.station.selected or "", "path",
                {"swath_m": float(self.swath.value), "margin_m": float(self.margin.value),
                 "angle_deg": math.degrees(self.plan.angle) if self.plan else None,
                 "speed_mps": float(self.speed.value),
                 "length_m": self.plan.length if self.plan else None})
        except Exception as e:  # noqa: BLE001 - the mission runs even if the log fails
            self.station.panels.say(f"Mission not recorded in the database: {e}")

    def control(self, verb: str) -> bool:
        try:
            rep = self.station.call(verb, m.MissionControlRequest(station=self.station.station_id))
        except LinkError as e:
            self.station.panels.say(f"**{verb} failed:** {e}")
            return False
        if not rep.ok:
            self.station.panels.say(f"**{verb} refused:** "
                                    f"{rep.error.message if rep.error else '?'}")
            return False
        self.station.panels.say(f"{verb} sent to {self.station.selected}.")
        return True

    # ------------------------------------------------------------------ refresh
    def refresh(self) -> None:
        st = self.station
        view = st.fleet.robots.get(st.selected or "")
        if view is None or view.state is None or view.state.mission is None:
            return
        mp = view.state.mission
        self.progress.value = float(np.clip(mp.progress * 100.0, 0.0, 100.0))
        if mp.eta_s is not None:
            remaining = mp.eta_s  # the robot's: its path, its speed, its spins still ahead
        else:  # an older robot: estimate from the previewed plan
            speed = max(float(self.speed.value), 1e-3)
            length = self.plan.length if self.plan is not None else 0.0
            remaining = (1.0 - mp.progress) * length / speed
        text = (f"Mission `{mp.mission_id}`: segment {mp.segment + 1}/{mp.segments}, "
                f"{mp.progress * 100:.1f} %" +
                (" — **done**" if mp.done else f", ETA {format_duration(remaining)}"))
        if text != self._last_eta:
            self.eta.content = text
            self._last_eta = text
        n = len(view.swept_xy)
        if n > self._swept_n:
            # Mark from the last marked point on, so the swath between samples is closed.
            pts = np.array(view.swept_xy[max(self._swept_n - 1, 0):n])
            st.scene.mark_swept(pts, float(self.swath.value))
            self._swept_n = n
