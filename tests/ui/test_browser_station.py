"""The operator station in a real browser (Debian's Chromium) against real robot servers on
the simulator over real Zenoh (loopback) and a real SQLite file (issues 7 and 17): the
operator's journey, two tabs with one control owner, the robot's ETA, closing the page while
driving, two robots, alarm review and export. The forms, imports and page layout, which
need no robot, are in test_browser_console.py (the other pytest-xdist worker takes it).

Screenshots are written to the test's tmp dir; with ``DYLEMA_UPDATE_SCREENSHOTS=1`` they are
also copied to ``docs/img/ui_*.png`` (the ones the docs show).
"""

from __future__ import annotations

import io
import json
import math
import re
import time
from pathlib import Path

import numpy as np
import pytest

from operator_ui.panels.mission import format_duration, parse_duration

from .conftest import (
    FIELD,
    SCENARIO,
    choose,
    console_of,
    fill,
    gui_input,
    new_field,
    project,
    project_page,
    run_coverage_mission,
    save_shot,
    set_camera,
    start_robot,
    take_control,
    type_field,
    wait_for,
)

pytestmark = pytest.mark.browser

ESTOP_WATCH_JS = """() => {
  window.__estop = {click: null, ack: null};
  document.addEventListener('pointerdown', (e) => {
    if (e.target.closest('button') && e.target.closest('button').innerText.includes('E-STOP'))
      window.__estop.click = performance.now();
  }, true);
  new MutationObserver(() => {
    const b = document.getElementById('safety-banner');
    if (window.__estop.click !== null && window.__estop.ack === null && b &&
        b.innerText.includes('ESTOPPED')) window.__estop.ack = performance.now();
  }).observe(document.body, {subtree: true, childList: true, characterData: true});
}"""
"""Times, in the page's own clock, the E-STOP press and the banner first showing ESTOPPED."""


def png_array(png: bytes) -> np.ndarray:
    import matplotlib.image as mpimg

    return mpimg.imread(io.BytesIO(png), format="png")[..., :3]


@pytest.mark.slow
def test_new_user_path_end_to_end(system, open_page, tmp_path: Path) -> None:
    st, rid = system.station, "silo6-1"
    page = open_page(st.url)
    con = console_of(st, page)
    page.get_by_text(f"{rid}: IDLE").wait_for()
    assert con.selected == rid

    # 1. A field typed in by hand, stored in SQLite.
    type_field(page, "Practice field")
    # What was typed has reached this console's form on the station (viser sends a text
    # input's value after the keystrokes: Save must not race it).
    wait_for(lambda: (con.fields.name.value, con.fields.country.value,
                      con.fields.region.value) == ("Practice field", "Spain", "Madrid"), 10,
             "the typed name, country and region at the station")
    page.get_by_role("button", name="Save field").click()
    page.get_by_text("Saved field").wait_for()
    stored = st.db.run(lambda s: s.field("Practice field"))
    assert sorted(stored.boundary) == sorted(FIELD)
    assert (stored.country, stored.region) == ("Spain", "Madrid")
    # The robot's terrain belief over the field (+1 m) is drawn as a mesh: the demo's flat
    # ground stays flat.
    wait_for(lambda: con.scene.terrain_node is not None, 15, "the terrain mesh")
    ter = st.terrain(rid, (-1.0, -1.0, 5.0, 4.0))
    assert ter.nx * ter.ny <= 4096 and ter.nx * ter.ny > 1000
    assert math.isclose(ter.x0 + (ter.nx - 1) * ter.dx, 5.0)
    assert math.isclose(ter.y0 + (ter.ny - 1) * ter.dy, 4.0)
    assert max(map(abs, ter.heights)) == 0.0
    # The forbidden zone the robot knows (scenario: 2.5 cm disc at (3.2, 2.4)) is drawn.
    zs = wait_for(lambda: st.fleet.robots[rid].zones, 10, "the robot's forbidden zones")
    assert [(z.x, z.y, z.radius, z.source) for z in zs.zones] == [(3.2, 2.4, 0.025, "known")]
    outline = np.asarray(st.scene.zone_nodes[rid].points).reshape(-1, 3)
    r_drawn = np.hypot(outline[:, 0] - 3.2, outline[:, 1] - 2.4)
    assert np.isclose(r_drawn.min(), 0.025, atol=1e-4)
    assert np.isclose(r_drawn.max(), zs.zones[0].safety_radius, atol=1e-4)
    save_shot(page, tmp_path, "ui_fields.png")

    # 2. Plan: the page shows the planner's length and time estimate.
    page.get_by_role("tab", name="Mission").click()
    fill(page, "Mission speed [m/s]", "0.05")
    page.get_by_role("button", name="Preview path").click()
    page.get_by_text("sweeping").wait_for()
    plan = con.mission.plan
    assert plan is not None and plan.sweep_length > 0 and plan.transit_length > 0
    assert page.get_by_text(f"{plan.length:.1f} m").count() >= 1
    # Sending needs the robot's control: refused, with why, until this console takes it.
    page.get_by_role("button", name="Send to robot").click()
    page.get_by_text(f"take control of {rid} first").wait_for()
    take_control(page, rid)
    page.get_by_role("button", name="Send to robot").click()
    page.get_by_text(f"loaded on {rid}").wait_for()
    mission_id = st.missions[rid].mission_id
    assert st.db.run(lambda s: s.mission(mission_id)).field_id == stored.id

    # 3. Start: the robot walks; the scene changes where the robot is, nowhere else.
    client = con.client
    set_camera(client, (2.0, -0.5, 6.5), (2.0, 1.5, 0.0))
    p0 = system.state(rid).pose
    before = png_array(save_shot(page, tmp_path, "before.png"))
    page.get_by_role("button", name="Start").click()
    wait_for(lambda: system.safety(rid) == "mission", 10, "the mission to start")
    wait_for(lambda: np.hypot(system.state(rid).pose.x - p0.x,
                              system.state(rid).pose.y - p0.y) > 0.3, 40,
             "the robot to walk 0.3 m")
    # Progress and ETA move while the robot walks: on the robot, in the panel and the page.
    mp = wait_for(lambda: (system.state(rid).mission
                           if system.state(rid).mission.progress > 0.01 else None), 20,
                  "mission progress to rise")
    assert mp.eta_s is not None and mp.eta_s > 0
    bar = page.get_by_role("progressbar")
    wait_for(lambda: float(bar.get_attribute("aria-valuenow") or 0) > 1.0, 10,
             "the page's progress bar to move")
    page.get_by_text(re.compile(r"ETA \d+:\d\d")).wait_for()
    p1 = system.state(rid).pose
    after = png_array(save_shot(page, tmp_path, "ui_mission.png"))
    panel_left = page.get_by_role("tab", name="Fields").bounding_box()["x"] - 30
    header = page.get_by_role("button", name="E-STOP", exact=True).bounding_box()
    changed = np.abs(after - before).max(axis=2) > 0.15
    changed[:, int(panel_left):] = False  # the control panel's text changes too
    changed[:int(header["y"] + 190), :int(header["x"] + header["width"] + 30)] = False  # header
    ys, xs = np.nonzero(changed)
    assert len(xs) > 200, "the scene did not change"
    # Convention check of the projection: the look-at point is the image centre.
    c = project(client.camera, np.array([[2.0, 1.5, 0.0]]))[0]
    assert np.allclose(c, [client.camera.image_width / 2, client.camera.image_height / 2],
                       atol=2)
    a, b = project_page(page, client.camera, np.array([[p0.x, p0.y, 0.0],
                                                      [p1.x, p1.y, 0.0]]))
    scale = np.linalg.norm(project_page(page, client.camera,
                                        np.array([[p0.x + 1.0, p0.y, 0.0]]))[0] - a)
    px = np.column_stack([xs, ys])
    # Distance of each changed pixel to the walking robot's track (start → end) ...
    ab = b - a
    tpar = np.clip(((px - a) @ ab) / max(ab @ ab, 1e-9), 0, 1)
    dist = np.linalg.norm(px - (a + tpar[:, None] * ab), axis=1)
    # ... or to the other robot, standing still (its estimate and ellipse jitter a little).
    q = system.state("silo6-2").pose
    other = project_page(page, client.camera, np.array([[q.x, q.y, 0.0]]))[0]
    dist = np.minimum(dist, np.linalg.norm(px - other, axis=1))
    # Changes are mostly where the robots are (body, legs, 2-σ ellipse, footholds, swept
    # shading behind it: within ~1 m); the running mission's path and field outline are
    # redrawn thin when it starts, and a half-pixel camera settle can shift the grid lines
    # (measured 71–83 % of the changed pixels within 1 m, median 0.55–0.6 m) ...
    assert np.median(dist) < 1.0 * scale, (
        f"changed pixels away from the robots: median distance {np.median(dist):.0f} px, "
        f"robot scale {scale:.0f} px/m")
    # ... and the walking robot's new place has changed a lot.
    assert np.sum(np.linalg.norm(px - b, axis=1) < 0.5 * scale) > 200

    # 4. Pause: the banner says so and why; the ETA is shown paused, not counting.
    page.get_by_role("button", name="Pause").click()
    wait_for(lambda: system.safety(rid) == "paused", 10, "the mission to pause")
    page.get_by_text(f"{rid}: PAUSED").wait_for()
    page.get_by_text("paused by an operator").first.wait_for()
    page.get_by_text("ETA paused").wait_for()

    # 5. Teleoperate a few seconds: the robot follows the stream; the page says DRIVING
    # only once the robot really moves.
    page.get_by_role("tab", name="Drive").click()
    page.get_by_label("Hold to drive").check()
    wait_for(lambda: system.safety(rid) == "teleop", 10, "teleop to take control")
    q0 = system.state(rid).pose
    wait_for(lambda: np.hypot(system.state(rid).pose.x - q0.x,
                              system.state(rid).pose.y - q0.y) > 0.05, 20,
             "the robot to move under teleoperation")
    page.get_by_text(f"{rid}: TELEOP").wait_for()
    page.get_by_text(f"DRIVING {rid} at").wait_for()
    save_shot(page, tmp_path, "ui_drive.png")

    # 6. E-STOP: latched on the robot, the stop reason shown on the page at once (from the
    # robot's reply, not the next telemetry sample).
    page.evaluate(ESTOP_WATCH_JS)
    page.get_by_role("button", name="E-STOP", exact=True).click()
    wait_for(lambda: system.safety(rid) == "estopped", 10, "the e-stop")
    assert system.state(rid).safety.reason == "estop_station"
    page.get_by_text(f"{rid}: ESTOPPED").wait_for()
    page.locator("#safety-banner", has_text="E-STOP pressed at a station").wait_for()
    t = page.evaluate("() => window.__estop")
    print(f"\nE-STOP press → ESTOPPED in the page: {t['ack'] - t['click']:.0f} ms "
          f"(page clock; station RPC {1e3 * (st.estop_log[-1][2] - st.estop_log[-1][1]):.0f}"
          " ms)")
    assert not page.get_by_label("Hold to drive").is_checked()
    # With the hold released the robot is no longer driven (and the status says why not).
    page.get_by_text("Not driving.").wait_for()
    page.get_by_role("tab", name="Telemetry").click()
    page.get_by_text("Stability margin").wait_for()
    save_shot(page, tmp_path, "ui_telemetry.png")

    # 7. The field has a mission now: deleting it is refused and changes nothing.
    before_db = st.db.run(lambda s: _quiet_dump(s))
    page.get_by_role("tab", name="Fields").click()
    page.get_by_role("button", name="Delete field").click()
    page.get_by_text("Not deleted").wait_for()
    page.get_by_text(re.compile(r"1 mission\(s\) and \d+ alarm\(s\) refer to it")).wait_for()
    assert st.db.run(lambda s: _quiet_dump(s)) == before_db


@pytest.mark.slow
def test_two_tabs_have_their_own_forms_and_one_control_owner(system, open_page,
                                                            tmp_path: Path) -> None:
    st, rid = system.station, "silo6-1"
    page1 = open_page(st.url)
    c1 = console_of(st, page1)
    page2 = open_page(st.url)
    c2 = console_of(st, page2)
    assert c1 is not c2

    # Tab 1 types notes and a field, saves it and runs a mission on silo6-1.
    type_field(page1, "Shared field")
    fill(page1, "Notes", "tab one's notes")
    wait_for(lambda: c1.fields.notes.value.strip() == "tab one's notes", 5, "tab 1's notes")
    assert c2.fields.notes.value == "" and gui_input(page2, "Notes").input_value() == ""
    page1.get_by_role("button", name="Save field").click()
    page1.get_by_text("Saved field").wait_for()
    page1.get_by_role("tab", name="Mission").click()
    page1.get_by_role("button", name="Preview path").click()
    page1.get_by_text("sweeping").wait_for()
    take_control(page1, rid)
    page1.get_by_role("button", name="Send to robot").click()
    page1.get_by_text(f"loaded on {rid}").wait_for()
    page1.get_by_role("button", name="Start").click()
    wait_for(lambda: system.safety(rid) == "mission", 10, "the mission to start")
    wait_for(lambda: st.scene.swept_fraction(rid) > 0.0, 30, "swept shading")
    # Every tab shows who holds the control.
    page1.get_by_text("control: you").wait_for()
    page2.get_by_text(f"control: {c1.label}").wait_for()

    # Tab 2: "New field" leaves tab 1's draft and scene alone; the saved field appears in
    # its list; selecting it does not wipe the robot's swept shading.
    draft1 = list(c1.fields.draft.boundary)
    new_field(page2)
    assert c1.fields.draft.boundary == draft1 and c1.fields.name.value == "Shared field"
    assert c1.fields.notes.value.strip() == "tab one's notes"
    swept = st.scene.swept_fraction(rid)
    choose(page2, "Field", "Shared field")
    page2.get_by_text("Boundary (4)").wait_for()
    assert st.scene.swept_fraction(rid) >= swept > 0.0
    assert rid in st.scene.swept_nodes
    assert c1.mission.plan is not None  # tab 2's field selection did not touch tab 1's plan

    # Tab 2 cannot drive or abort the robot tab 1 controls; it says so and nothing moves.
    page2.get_by_role("tab", name="Drive").click()
    page2.get_by_label("Hold to drive").click()  # ticked, and unticked by the station
    page2.get_by_text(f"take control of {rid} first (held by {c1.label})").wait_for()
    assert not page2.get_by_label("Hold to drive").is_checked()
    assert not st.driving(rid) and system.safety(rid) == "mission"
    page2.get_by_text(f"{rid} is controlled by {c1.label}").wait_for()
    assert page2.get_by_text(re.compile(r"\bDRIVING\b")).count() == 0
    save_shot(page2, tmp_path, "ui_two_tabs.png")

    # Tab 1 pauses and drives; tab 2 unticking (its own, unticked) hold stops nothing.
    page1.get_by_role("button", name="Pause").click()
    wait_for(lambda: system.safety(rid) == "paused", 10, "the pause")
    page1.get_by_role("tab", name="Drive").click()
    page1.get_by_label("Hold to drive").check()
    wait_for(lambda: system.safety(rid) == "teleop", 10, "tab 1 driving")
    page2.get_by_label("Hold to drive").click()  # tab 2 ticks and unticks: refused again
    page2.get_by_text(f"take control of {rid} first").wait_for()
    seq = system.state(rid).seq
    wait_for(lambda: system.state(rid).seq >= seq + 5, 10, "five more samples")
    assert system.safety(rid) == "teleop" and st.driving(rid)

    # Tab 2 takes over deliberately: tab 1's stream stops, and tab 1 is told.
    page2.get_by_role("button", name="Take over control").click()
    page2.get_by_text(f"You control {rid}.").wait_for()
    assert st.owners.holds(rid, c2.id) and not st.driving(rid)
    page1.get_by_text(f"{c2.label} took over control of {rid}").wait_for()
    wait_for(lambda: not page1.get_by_label("Hold to drive").is_checked(), 10,
             "tab 1's hold to be released")
    wait_for(lambda: system.safety(rid) != "teleop", 5, "the robot to stop (deadman)")

    # Closing tab 2 releases its control; tab 1 sees it free.
    page2.context.close()
    wait_for(lambda: st.owners.owner(rid) is None, 10, "control released on disconnect")
    page1.get_by_text("control: free").wait_for()


# 70 s on an idle machine, a whole demo mission at 20× real time: the long suite. Measured
# 12-23 (twice): ETA at the start 499–502 s, real 580–588 s (−13.9 %, −14.7 %), with one
# stop on the way it recovers from (localization integrity at 86 %: an RTK-float episode of
# the demo world takes the protection level over the alert limit).
@pytest.mark.long
def test_eta_is_within_15_percent_of_the_real_mission_time(system, open_page,
                                                          tmp_path: Path) -> None:
    """The demo field's mission, planned and started in the page, on a robot simulating 20×
    faster than real time: the robot's ETA at the start (shown in the page) against the
    mission's real duration, both on the robot's clock. The page must show the robot's ETA,
    and show it paused while the robot stops."""
    st, rid = system.station, "silo6-fast"
    robot = start_robot(rid, system.endpoint, system.workdir, SCENARIO, ("--rate", "20"))
    try:
        wait_for(lambda: system.state(rid) is not None, 60, f"telemetry of {rid}")
        page = open_page(st.url)
        con = console_of(st, page)
        choose(page, "Robot", rid)
        wait_for(lambda: con.selected == rid, 5, f"{rid} selected")
        run_coverage_mission(page, rid, "ETA field")
        start = wait_for(lambda: (s := system.state(rid)) is not None and s.safety.state ==
                         "mission" and s.mission is not None and s.mission.eta_s is not None
                         and s, 10, "the mission to start")
        eta0, t0 = start.mission.eta_s, start.t
        shown = page.get_by_text(re.compile(r"ETA \d+:\d\d")).first
        shown.wait_for()
        eta_page = parse_duration(re.search(r"ETA (\d+:\d\d(?::\d\d)?)",
                                            shown.inner_text()).group(1))
        assert eta_page <= eta0 + 1.0  # the page shows the robot's ETA (counting down)
        # The robot may stop on the way and go on by itself (an RTK-float episode of the
        # DGPS model takes the protection level over the alert limit: "stops safely on
        # doubt"); that time is part of the mission's. The page greys the ETA meanwhile.
        stops: list[str] = []
        half: list[tuple[float, float]] = []  # (robot t, ETA) once half the path is walked
        stood = {"s": 0.0, "t": None}  # robot time stopped since then (not in the ETA)

        def ended():
            s = system.state(rid)
            if s is None:
                return None
            if half and stood["t"] is not None and s.safety.state != "mission":
                stood["s"] += max(s.t - stood["t"], 0.0)
            stood["t"] = s.t
            if (not half and s.safety.state == "mission" and s.mission is not None
                    and s.mission.progress >= 0.5 and s.mission.eta_s is not None):
                half.append((s.t, s.mission.eta_s))
            if s.safety.state == "mission" or s.safety.reason == "mission_done":
                return s if s.safety.reason == "mission_done" else None
            why = f"{s.safety.reason} at {100 * s.mission.progress:.0f} %"
            if not stops or stops[-1] != why:
                stops.append(why)
            stuck = s.safety.state in ("stuck", "estopped", "idle", "paused") or (
                s.safety.state == "stopped" and s.safety.reason not in (
                    "localization_integrity", "localization_budget_exceeded", "no_valid_foothold",
                    "sweep_blocked", "stability_margin_at_floor"))
            if stuck:
                page.get_by_text("ETA paused").wait_for()
                pytest.fail(f"the robot stopped before the end: {s.safety.state} "
                            f"({s.safety.reason}: {s.safety.detail}) at "
                            f"{100 * s.mission.progress:.0f} %, robot t {s.t - t0:.0f} s "
                            f"after the start (ETA at start {eta0:.0f} s)")
            return None

        done = wait_for(ended, 400, "the mission to end", poll=0.2)
        actual = done.t - t0
        print(f"\nETA at start {format_duration(eta0)} ({eta0:.0f} s), real mission "
              f"{format_duration(actual)} ({actual:.0f} s): error "
              f"{100 * (eta0 - actual) / actual:+.1f} %; stops on the way: {stops or 'none'}")
        assert abs(eta0 - actual) <= 0.15 * actual, (
            f"robot ETA {eta0:.0f} s vs real {actual:.0f} s (robot side: MissionProgress.eta_s)")
        # Half-way, the ETA has learnt the robot's pace (planning.survey.paced_eta_s).
        assert half, "no mission telemetry past half the path"
        rest = done.t - half[0][0] - stood["s"]  # the time it walked the rest
        print(f"ETA at half the path {half[0][1]:.0f} s, real rest {rest:.0f} s (and "
              f"{stood['s']:.0f} s stopped): error {100 * (half[0][1] - rest) / rest:+.1f} %")
        assert abs(half[0][1] - rest) <= 0.15 * rest, (half[0][1], rest)
    finally:
        robot.stop()


def test_closing_the_page_while_driving_stops_the_robot(system, open_page) -> None:
    st, rid = system.station, "silo6-1"
    page = open_page(st.url)
    page.get_by_role("tab", name="Drive").click()
    take_control(page, rid)
    page.get_by_label("Hold to drive").check()
    wait_for(lambda: system.safety(rid) == "teleop" and system.state(rid).body_speed > 0, 15,
             "the robot to drive")
    # Robot safety clock (``uptime``, wall seconds) ↔ station clock, from the latest sample.
    view = st.fleet.robots[rid]
    offset = view.rx_time - view.state.uptime
    page.context.close()
    t_closed_robot = time.monotonic() - offset
    wait_for(lambda: system.safety(rid) != "teleop", 5, "the robot to stop driving")
    s = system.state(rid)
    assert s.safety.reason == "teleop_deadman"
    assert not st.driving(rid) and st.owners.owner(rid) is None
    # Stopped within 1 s of the page closing (0.5 s deadman + one tick + link latency).
    assert s.safety.since - t_closed_robot < 1.0
    wait_for(lambda: system.state(rid).body_speed == 0.0, 5, "the body to come to rest")


def test_two_robots_commands_go_to_the_selected_one_only(system, open_page,
                                                         tmp_path: Path) -> None:
    st = system.station
    teleop_1 = system.state("silo6-1").last_teleop_t
    rest_1 = system.safety("silo6-1")
    page = open_page(st.url)
    con = console_of(st, page)
    page.get_by_role("tab", name="Telemetry").click()
    for rid in ("silo6-1", "silo6-2"):
        page.get_by_role("cell", name=rid, exact=False).first.wait_for()
    choose(page, "Robot", "silo6-2")
    wait_for(lambda: con.selected == "silo6-2", 5, "silo6-2 to be selected")
    page.get_by_text("silo6-2: ").first.wait_for()
    save_shot(page, tmp_path, "ui_two_robots.png")

    page.get_by_role("tab", name="Drive").click()
    take_control(page, "silo6-2")
    page.get_by_label("Hold to drive").check()
    wait_for(lambda: system.safety("silo6-2") == "teleop", 10, "silo6-2 to drive")
    assert system.safety("silo6-1") == rest_1
    page.get_by_label("Hold to drive").uncheck()
    page.get_by_role("button", name="E-STOP", exact=True).click()
    wait_for(lambda: system.safety("silo6-2") == "estopped", 10, "silo6-2 e-stopped")
    # Five more telemetry samples of silo6-1 (0.5 s at 10 Hz): it stays at rest.
    seq = system.state("silo6-1").seq
    wait_for(lambda: system.state("silo6-1").seq >= seq + 5, 10, "silo6-1 telemetry")
    assert system.safety("silo6-1") == rest_1
    # silo6-1 got no teleop command during the test.
    assert system.state("silo6-1").last_teleop_t == teleop_1


@pytest.mark.slow
def test_alarm_review_and_export(system, open_page, tmp_path: Path) -> None:
    """Alarms published by a robot over Zenoh are stored once, listed, reviewed with a note
    (history kept with time, the note shown literally) and exported through the browser as
    GeoJSON."""
    from protocol import codec, keys
    from protocol import messages as pm
    from protocol.geo import Datum
    from protocol.session import SessionOptions, open_session

    st, rid = system.station, "silo6-1"
    datum = Datum(32630, 459059.70, 4462629.82)
    st.db.run(lambda s: s.add_field("Alarm field", datum=datum, boundary=FIELD))
    st.db.run(lambda s: s.add_mission("m-alarm-test", robot_id=rid, kind="path",
                                      field="Alarm field"))
    base = st.db.run(lambda s: s.last_seq(rid)) + 1000
    t0 = time.time()
    alarms = [pm.Alarm(id=f"{rid}-{base + i}", seq=base + i, t=t0 + i, robot_id=rid,
                       mission_id="m-alarm-test", x=1.1 + i, y=0.45, sigma_m=0.02,
                       signal=2.0, fix_quality=4, hdop=0.9,
                       datum=pm.Datum(epsg=32630, easting=459059.70, northing=4462629.82))
              for i in range(3)]
    with open_session(SessionOptions(connect=(system.endpoint,))) as z:
        # Routed once this session sees the station's liveliness token.
        wait_for(lambda: list(z.liveliness().get(keys.ALL_STATIONS_ALIVE, timeout=2.0)), 10,
                 "the station's liveliness token")
        for a in alarms + alarms[:1]:  # the first one twice: stored once
            z.put(keys.alarm(rid, a.id), codec.encode(a))
        wait_for(lambda: all(st.alarms.get(a.id) for a in alarms), 10,
                 "the alarms to be stored")
    stored = st.db.run(lambda s: s.alarms(mission="m-alarm-test"))
    assert [a.id for a in stored] == [a.id for a in alarms]

    page = open_page(st.url)
    con = console_of(st, page)
    page.get_by_role("tab", name="Alarms").click()
    choose(page, "Filter: field", "Alarm field")
    page.get_by_text("3 match the filter").wait_for()
    target = alarms[1]
    choose(page, "Alarm", f"{target.id} · unconfirmed · ({target.x:.2f}, {target.y:.2f})")
    page.get_by_role("button", name="Fly to alarm").click()
    wait_for(lambda: np.allclose(con.client.camera.look_at, (target.x, target.y, 0.0),
                                 atol=1e-3), 10, "the camera to fly to the alarm")
    choose(page, "New status", "confirmed")
    note = "PMN-2 found by the deminer team <b>bold</b>"
    fill(page, "Note", note)
    page.get_by_role("button", name="Set status").click()
    page.get_by_text(note).wait_for()  # the note, tags and all, as text
    assert page.locator("b", has_text="bold").count() == 0
    hist = st.db.run(lambda s: s.status_history(target.id))
    assert [h.status.value for h in hist] == ["unconfirmed", "confirmed"]
    assert hist[-1].note == note and hist[-1].t > 1.6e9
    assert hist[-1].author == con.label
    save_shot(page, tmp_path, "ui_alarms.png")

    with page.expect_download() as dl:
        page.get_by_role("button", name="GeoJSON").click()
    path = tmp_path / "export.geojson"
    dl.value.save_as(path)
    doc = json.loads(path.read_text())
    ids = {f["properties"].get("id") for f in doc["features"]}
    assert {a.id for a in alarms} <= ids


def _quiet_dump(store) -> list[tuple]:
    """Every database row but the robots' events, which keep arriving on their own (DGPS
    quality changes of the realistic sensor model, issue 14)."""
    return [r for r in store.dump() if r[0] != "events"]
