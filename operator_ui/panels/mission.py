"""Mission panel: plan a coverage path over this console's field, preview it, send it, run it.

The preview is planned here with the robot's own planner (``robot_server.planning``, a pure
library) and sent as a ``CoverageMission`` with exactly the previewed parameters (field,
no-go areas, swath, margin and the angle the preview chose), which the robot plans the same
way from where it stands: it follows what the operator saw, sweeping and transit segments
alike, and, knowing its field, re-plans the rest around alarms and reports remnants
(issue 13; a ``PathMission`` of the points could do neither).

Inputs are checked against ``operator_ui.bounds`` (refused next to the input, never
clamped); any change of an input or of the field makes the previewed plan stale: it is
removed from the scene and *Send to robot* is disabled until a new preview succeeds.
Loading, starting, resuming, aborting and accepting a re-fix (*Accept re-fix*, shown while
the robot is stopped for ``localization_integrity``) need this console to hold the robot's
control; pausing does not (it only makes the robot safer). The ETA is the robot's own
(``MissionProgress.eta_s``) and is shown paused, greyed, while the robot does not move.
"""

from __future__ import annotations

import math
import secrets
from typing import TYPE_CHECKING

import msgspec
import numpy as np
import viser

from operator_ui.bounds import margin_bound, station_bounds
from operator_ui.fleet import RobotMission
from operator_ui.link import LinkError
from operator_ui.text import error_html, esc, line
from protocol import messages as m
from robot_server.planning import (
    CoverageParams,
    CoveragePath,
    SegmentKind,
    plan_coverage,
    survey,
)

if TYPE_CHECKING:
    from operator_ui.console import Console

SENSOR_HEAD_SWATH_M = 0.75
"""Default lane spacing [m]: the thesis's swath spacing (EXP-4, 0.75 m passes)."""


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


def format_duration(seconds: float) -> str:
    """``h:mm:ss`` (or ``m:ss`` under an hour)."""
    s = int(round(max(seconds, 0.0)))
    h, rem = divmod(s, 3600)
    mi, se = divmod(rem, 60)
    return f"{h}:{mi:02d}:{se:02d}" if h else f"{mi}:{se:02d}"


def parse_duration(text: str) -> float:
    """Seconds of ``m:ss`` or ``h:mm:ss`` (the inverse of ``format_duration``)."""
    parts = [int(p) for p in text.strip().split(":")]
    s = 0
    for p in parts:
        s = 60 * s + p
    return float(s)


def eta_html(mp: m.MissionProgress, state: str, reason_text: str) -> str:
    """The mission line: segment, progress and the robot's ETA; while the robot does not
    walk the mission (paused, stopped, stuck, estopped…) the ETA is shown paused and grey,
    with why."""
    head = (f"Mission {esc(mp.mission_id)}: segment {mp.segment + 1}/{mp.segments}, "
            f"{mp.progress * 100:.1f} %")
    if mp.done:
        return line("ok", head, " — done")
    eta = format_duration(mp.eta_s) if mp.eta_s is not None else "unknown (older robot)"
    if state == "mission":
        return line("info", head, f", ETA {esc(eta)}")
    why = f"robot {state.upper()}" + (f": {reason_text}" if reason_text else "")
    return ('<div class="dylema-status" style="color:#888;font-size:0.9em">'
            f"{head}, ETA paused ({esc(why)}); {esc(eta)} left when it goes on</div>")


def refix_offered(state: m.RobotState | None) -> bool:
    """Whether to offer *Accept re-fix*: the robot stopped its mission for
    ``localization_integrity`` and its estimator can re-fix onto the DGPS
    (``Integrity.refix_supported``: the EKF; dead reckoning and truth cannot)."""
    return (state is not None and state.integrity is not None
            and state.integrity.refix_supported and state.safety.state == "stopped"
            and state.safety.reason == "localization_integrity")


def replan_offered(state: m.RobotState | None) -> bool:
    """Whether to offer *Re-plan from here*: the robot is stuck on a coverage mission (only
    a mission that knows its field can be re-planned, ``mission.replan``)."""
    return (state is not None and state.mission is not None
            and state.mission.kind == "coverage" and not state.mission.done
            and state.safety.state == "stuck")


class MissionPanel:
    def __init__(self, console: Console) -> None:
        self.console = console
        self.station = console.station
        gui = console.gui
        b = station_bounds()
        sw = b["swath"]
        # No min/max on the inputs: viser clamps silently; ``inputs()`` refuses instead.
        self.swath = gui.add_number("Swath width [m]", SENSOR_HEAD_SWATH_M, step=0.05,
                                    hint=f"Lane spacing, {sw.lo:g}–{sw.hi:g} m ({sw.why})")
        self.swath_error = gui.add_html("")
        self.angle_mode = gui.add_dropdown("Swath angle", ("auto", "set"), initial_value="auto")
        self.angle = gui.add_number("Angle [deg from east]", 0.0, step=1.0, disabled=True)
        self.angle_error = gui.add_html("")
        self.margin = gui.add_number("Margin [m]", round(SENSOR_HEAD_SWATH_M / 2, 3),
                                     step=0.025,
                                     hint="Clearance between the body track and the edges")
        self.margin_error = gui.add_html("")
        sp = b["speed"]
        self.speed = gui.add_number("Mission speed [m/s]", 0.05, step=0.005,
                                    hint=f"{sp.lo:g}–{sp.hi:g} m/s")
        self.speed_error = gui.add_html("")
        self.preview_btn = gui.add_button("Preview path", icon=viser.Icon.ROUTE)
        self.summary = gui.add_html(line("info", "No path planned."))
        self.send_btn = gui.add_button("Send to robot", disabled=True)
        bg = gui.add_button_group("Control", ("Start", "Pause", "Resume", "Abort"))
        self.refix_btn = gui.add_button(
            "Accept re-fix", color="orange", icon=viser.Icon.CURRENT_LOCATION, visible=False,
            hint="The robot stopped because its DGPS fix disagrees with dead reckoning. "
                 "Check its position first (by eye, a survey mark): the next fix then "
                 "re-initialises the position and the mission goes on")
        self.replan_btn = gui.add_button(
            "Re-plan from here", color="orange", icon=viser.Icon.ROUTE, visible=False,
            hint="The robot is stuck: it plans the rest of its field from where it stands, "
                 "around the zones that block it (left as remnants if need be); Resume then "
                 "goes on")
        self.progress = gui.add_progress_bar(0.0, color="green")
        self.eta = gui.add_html("")
        self.plan: CoveragePath | None = None
        self.mission_id: str | None = None
        self._last_eta = ""
        self._running: bool | None = None

        @self.angle_mode.on_update
        def _(_: viser.GuiEvent) -> None:
            self.angle.disabled = self.angle_mode.value == "auto"
            self.inputs_changed()

        for h in (self.swath, self.angle, self.margin, self.speed):
            h.on_update(lambda _: self.inputs_changed())

        @self.preview_btn.on_click
        def _(_: viser.GuiEvent) -> None:
            self.preview()

        @self.send_btn.on_click
        def _(_: viser.GuiEvent) -> None:
            self.send()

        @self.refix_btn.on_click
        def _(_: viser.GuiEvent) -> None:
            self.accept_refix()

        @self.replan_btn.on_click
        def _(_: viser.GuiEvent) -> None:
            self.replan()

        @bg.on_click
        def _(ev: viser.GuiEvent) -> None:
            verb = {"Start": "mission.start", "Pause": "mission.pause",
                    "Resume": "mission.resume", "Abort": "mission.abort"}[ev.target.value]
            self.control(verb)

    # ------------------------------------------------------------------ inputs
    def inputs(self) -> CoverageParams | None:
        """The planner parameters of the inputs, or None with every refusal shown next to
        its input (nothing is clamped)."""
        b = station_bounds()
        swath, margin, speed = (float(self.swath.value), float(self.margin.value),
                                float(self.speed.value))
        errs = {"swath": b["swath"].check(swath), "speed": b["speed"].check(speed),
                "angle": b["angle"].check(float(self.angle.value))
                if self.angle_mode.value == "set" else None,
                "margin": margin_bound(swath).check(margin) if not b["swath"].check(swath)
                else None}
        for key, handle in (("swath", self.swath_error), ("speed", self.speed_error),
                            ("angle", self.angle_error), ("margin", self.margin_error)):
            handle.content = error_html(errs[key])
        if any(errs.values()):
            return None
        return CoverageParams(
            swath_m=swath, headland_m=margin,
            angle_deg=float(self.angle.value) if self.angle_mode.value == "set" else None)

    def inputs_changed(self) -> None:
        self.inputs()
        self.invalidate("an input changed")

    def invalidate(self, why: str) -> None:
        """The previewed plan no longer matches the inputs: remove it, disable sending."""
        had = self.plan is not None
        self.plan = None
        self.send_btn.disabled = True
        self.console.scene.draw_path([], [])
        if had:
            self.summary.content = line("warn", esc(f"Plan discarded: {why}. Preview again."))

    # ------------------------------------------------------------------ actions
    def _refuse(self, text: str) -> None:
        self.plan = None
        self.send_btn.disabled = True
        self.console.scene.draw_path([], [])
        self.summary.content = line("error", esc(text))

    def preview(self) -> CoveragePath | None:
        """Plan over the console's field; draw it; show length and time estimate. A failed
        preview leaves no plan drawn and nothing to send."""
        boundary, nogo = self.console.fields.current_geometry()
        if boundary is None or len(boundary) < 3:
            self._refuse("Cannot plan: the field needs at least 3 vertices.")
            return None
        params = self.inputs()
        if params is None:
            self._refuse("Cannot plan: fix the inputs marked in red.")
            return None
        try:
            path = plan_coverage(boundary, params, obstacles=nogo,
                                 start=self._robot_start(boundary))
        except ValueError as e:
            self._refuse(f"Cannot plan: {e}")
            return None
        self.plan = path
        sweep, transit = split_by_kind(path)
        self.console.scene.draw_path(sweep, transit)
        speed = float(self.speed.value)
        # The same estimate the robot's ETA makes: walks at the detection-limited speed,
        # spins in place at the corners (thesis 7.3.4), the arm's first pass after each spin.
        eta = survey.mission_time(path, speed)
        limit = survey.sweep_speed_limit_mps()
        v, walk, t = eta.speed_mps, eta.walk_s, eta.total_s
        # Not "the body walks at": on swept ground lanes go up to the raster's g/T (0.049
        # m/s measured at 0.05); the estimate's strict-lead speed balances the turns' and
        # stops' extra time (docs/coverage.md, "Mission time").
        capped = (" (counted slower than asked: the detector must sweep ahead of the feet)"
                  if speed > limit else "")
        self.summary.content = line(
            "ok", esc(f"{path.length:.1f} m ({path.sweep_length:.1f} m sweeping, "
                      f"{path.transit_length:.1f} m transit), {len(path)} segments, swath angle "
                      f"{math.degrees(path.angle):.0f}°; about {format_duration(t)} at "
                      f"{v:.3f} m/s{capped} ({format_duration(walk)} walking, "
                      f"{format_duration(t - walk)} turning and waiting for the arm). "
                      "Blue = sweep, orange = transit."))
        self.send_btn.disabled = False
        return path

    def _robot_start(self, boundary: np.ndarray) -> tuple[float, float] | None:
        """The selected robot's position if it stands inside the field (the path starts
        there), else None."""
        from shapely.geometry import Point, Polygon

        view = self.station.fleet.robots.get(self.console.selected or "")
        if view is None or view.state is None:
            return None
        p = (view.state.pose.x, view.state.pose.y)
        return p if Polygon(boundary).contains(Point(p)) else None

    def send(self) -> bool:
        c = self.console
        if self.plan is None:
            self.summary.content = line("error", "Preview a path first.")
            return False
        if not c.require_control("Send to robot"):
            return False
        rid = c.selected
        plan = self.plan
        mission_id = f"m-{secrets.token_hex(4)}"
        boundary, nogo = c.fields.current_geometry()
        try:
            req = m.MissionLoadRequest(
                mission=m.CoverageMission(
                    field=[(float(x), float(y)) for x, y in boundary],
                    swath_m=float(self.swath.value),
                    angle_deg=math.degrees(plan.angle),
                    obstacles=[[(float(x), float(y)) for x, y in o] for o in nogo],
                    headland_m=float(self.margin.value)),
                speed_mps=float(self.speed.value), mission_id=mission_id,
                station=self.station.station_id,
            )
        except ValueError as e:
            c.say("error", f"Cannot send: {e}")
            return False
        # Recorded first: alarms of this mission find their field through it.
        self._record_mission(mission_id, plan)
        try:
            rep = self.station.call(rid, "mission.load", req)
        except LinkError as e:
            c.say("error", f"Send failed: {e}")
            return False
        if not rep.ok:
            c.say("error", f"Robot refused the mission: "
                           f"{rep.error.message if rep.error else '?'}")
            return False
        self.mission_id = mission_id
        c.say("ok", f"Mission {mission_id} loaded on {rid} ({rep.length_m:.1f} m).")
        sweep, transit = split_by_kind(plan)
        self.station.set_mission(rid, RobotMission(
            mission_id, c.fields.field_name, boundary, nogo, sweep, transit,
            plan.swath_m, c.label))
        return True

    def _record_mission(self, mission_id: str, plan: CoveragePath) -> None:
        c = self.console
        try:
            c.fields.record_mission(
                mission_id, c.selected or "", "coverage",
                {"swath_m": float(self.swath.value), "margin_m": float(self.margin.value),
                 "angle_deg": math.degrees(plan.angle), "speed_mps": float(self.speed.value),
                 "length_m": plan.length})
        except Exception as e:  # noqa: BLE001 - the mission runs even if the log fails
            c.say("warn", f"Mission not recorded in the database: {e}")

    def _ask(self, action: str, verb: str, req: msgspec.Struct, *, control: bool = True
             ) -> m.Reply | None:
        """Call ``verb`` with ``req`` on the selected robot (first checking this console
        holds its control when ``control``); its reply when ok, else None with the failure
        said in this console as "``action`` failed / refused: …"."""
        c = self.console
        if control and not c.require_control(action):
            return None
        try:
            rep = self.station.call(c.selected, verb, req)
        except LinkError as e:
            c.say("error", f"{action} failed: {e}")
            return None
        if not rep.ok:
            c.say("error", f"{action} refused: {rep.error.message if rep.error else '?'}")
            return None
        return rep

    def control(self, verb: str) -> bool:
        c = self.console
        rep = self._ask(verb, verb, m.MissionControlRequest(station=self.station.station_id),
                        control=verb != "mission.pause")
        if rep is None:
            return False
        self.station.apply_status(c.selected, rep)
        c.say("ok", f"{verb} sent to {c.selected}.")
        return True

    def accept_refix(self) -> bool:
        """``localization.accept_refix`` on the selected robot (needs this console's
        control, like Resume)."""
        c = self.console
        if self._ask("Accept re-fix", "localization.accept_refix",
                     m.AcceptRefixRequest(station=self.station.station_id)) is None:
            return False
        c.say("ok", f"Re-fix accepted on {c.selected}: the next DGPS fix re-initialises its "
                    "position; the mission goes on by itself.")
        return True

    def replan(self) -> bool:
        """``mission.replan`` on the selected robot: the rest of its coverage mission planned
        from where it stands, around the zones that block it (needs this console's control,
        like Resume, which then sets it going)."""
        c = self.console
        rep = self._ask("Re-plan from here", "mission.replan",
                        m.MissionControlRequest(station=self.station.station_id))
        if rep is None:
            return False
        c.say("ok", f"{c.selected} {rep.text}. Resume to go on.")
        return True

    # ------------------------------------------------------------------ refresh
    def refresh(self, force: bool = False) -> None:
        from operator_ui.panels.header import reason_text

        view = self.station.fleet.robots.get(self.console.selected or "")
        offer = refix_offered(view.state if view is not None else None)
        if force or offer != self.refix_btn.visible:
            self.refix_btn.visible = offer
        offer = replan_offered(view.state if view is not None else None)
        if force or offer != self.replan_btn.visible:
            self.replan_btn.visible = offer
        if view is None or view.state is None or view.state.mission is None:
            if self._last_eta:
                self.eta.content = self._last_eta = ""
            return
        st = view.state
        mp = st.mission
        running = st.safety.state == "mission" and not mp.done
        if force or running != self._running:
            self._running = running
            self.progress.color = "green" if running else "gray"
            self.progress.animated = running
        value = float(np.clip(mp.progress * 100.0, 0.0, 100.0))
        if abs(self.progress.value - value) >= 0.1:
            self.progress.value = value
        text = eta_html(mp, st.safety.state, reason_text(st.safety.reason, st.safety.detail))
        if force or text != self._last_eta:
            self.eta.content = text
            self._last_eta = text
