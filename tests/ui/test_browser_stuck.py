"""A stuck robot in the station (issue 13, "the station journey"): real Chromium, a real robot
server on the kinematic simulator (faster than real time) over real loopback Zenoh, a real
station. The robot's coverage mission runs into a row of alarm zones across the field; the
page shows it STUCK with its reason and the blocking alarms, and the operator frees it from
the station by each of the three ways: driving it out by hand (back along its own swept
track, crab 180°), releasing the blocking zones (their alarms marked false in the alarm
review: zones synchronise station → robot) and *Re-plan from here*. A teleop from a console
without the control is refused and says why. However long the stuck banner, E-STOP, the
state and the reason stay in the header's view.

The row: alarms the robot found on an earlier run, in its alarm outbox when it starts (a
robot server restores their zones; the station gets the alarms by its replay on connect).
The robot server runs with its mission's own ways on (detours, re-plans, backing out) turned
off (``--set tracking.own_recoveries=0``, as an operator who wants to decide each time would
set it): the first stop at the row waits for the operator. With them on, a row across the
whole field used to keep the robot re-planning between its two ends; the zones that stopped it
now stay no-go (``TrackedMission._replan``) and the ground beyond the row becomes a remnant.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from operator_ui.app import Station, StationParams
from protocol import messages as m
from protocol.session import SessionOptions
from robot_server.outbox import AlarmOutbox

from .conftest import (
    BROWSER_TIMEOUT_MS,
    REPO,
    RobotProcess,
    System,
    button_in_view,
    choose,
    console_of,
    free_port,
    gui_input,
    run_coverage_mission,
    save_shot,
    take_control,
    wait_for,
)

pytestmark = pytest.mark.browser

RID = "silo6-stuck"
RATE = 20.0
"""Simulated time / wall time of the robot server (the journey is ~15 min of robot time)."""
WALL_X = 2.0
ROW_Y = [0.45 * k for k in range(7)]
"""The row of alarms across the demo field (4 m × 3 m): at x = 2 m, y = 0 … 2.7 m, 0.45 m
apart, each with a 0.1 m zone and a 0.35 m safety radius (the discs overlap: no foot gets
through). Stuck on the first lane, the robot names the four nearest as blocking; released,
the rest still blocks the second lane on the way back."""
SCENARIO = {
    "seed": 3, "backend": "kinematic", "duration_s": 3600,
    "datum": {"epsg": 32630, "easting": 459059.70, "northing": 4462629.82},
    "terrain": {"type": "flat"},
    "field": [[0, 0], [4, 0], [4, 3], [0, 3]],
    "start": {"x": -0.4, "y": 0.375, "yaw_deg": 0},
    "speed_mps": 0.05, "localization": "truth", "sensors": {"detector": {}},
    "mission": {"type": "coverage", "swath_m": 0.75},
}



def seed_outbox(path: Path) -> list[str]:
    """The robot's outbox with the row of alarms (an earlier run's); their ids."""
    box = AlarmOutbox(path, RID)
    datum = m.Datum(**SCENARIO["datum"])
    try:
        return [box.record_alarm(t=1.0 + i, x=WALL_X, y=y, sigma_m=0.02, signal=2.0,
                                 fix_quality=4, hdop=0.9, datum=datum, zone_radius_m=0.1,
                                 zone_safety_m=0.35).id for i, y in enumerate(ROW_Y)]
    finally:
        box.close()


@pytest.fixture
def stuck_system(tmp_path: Path) -> Iterator[tuple[System, list[str]]]:
    """A station and one simulated robot (``RATE`` × real time) whose outbox holds the row."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    station = Station(StationParams(port=free_port(), db_path=str(tmp_path / "station.db"),
                                    station_id="stuck-station"),
                      SessionOptions(listen=(endpoint,)))
    system = System(station, {}, endpoint, tmp_path)
    try:
        ids = seed_outbox(tmp_path / "outbox.sqlite")
        scenario = tmp_path / "scenario.json"
        scenario.write_text(json.dumps(SCENARIO))
        log = tmp_path / f"{RID}.log"
        args = ["--sim", str(scenario), "--robot-id", RID, "--outbox",
                str(tmp_path / "outbox.sqlite"), "--connect", endpoint, "--rate", str(RATE),
                "--state-rate", "2",
                # The robot's stop timeouts count wall seconds: at RATE × real time, 3 s
                # without a foothold (or 5 s held with retries) is a minute of robot time.
                "--set", "safety.stuck_timeout_s=3", "--set", "safety.stall_timeout_s=5",
                # Its own ways on off: stuck, it waits for the operator at once (module doc).
                "--set", "tracking.own_recoveries=0"]
        with log.open("w") as out:
            proc = subprocess.Popen([sys.executable, "-m", "robot_server", *args], cwd=REPO,
                                    stdout=out, stderr=subprocess.STDOUT,
                                    env={**os.environ, "PYTHONUNBUFFERED": "1"})
        system.robots[RID] = RobotProcess(RID, proc, log)
        wait_for(lambda: system.state(RID) is not None, 60,
                 f"telemetry of {RID} (log: {log.read_text()[-500:]})")
        yield system, ids
    finally:
        for r in system.robots.values():
            r.stop()
        station.close()


def banner(page):
    return page.locator("#safety-banner")


def wait_stuck(page, system: System) -> tuple[float, float]:
    """Until the page shows the robot STUCK with its reason and where it stands; where."""
    # A walk of minutes of robot time first: longer than one page action may take.
    banner(page).filter(has_text=f"{RID}: STUCK at (").wait_for(timeout=3 * BROWSER_TIMEOUT_MS)
    banner(page).filter(has_text="no valid foothold for its feet").wait_for()
    s = system.state(RID).safety
    assert s.state == "stuck" and s.position is not None, s
    banner(page).filter(
        has_text=f"{RID}: STUCK at ({s.position[0]:.2f}, {s.position[1]:.2f}) m").wait_for()
    return s.position


IN_HEADER_VIEW_JS = """([text, whole]) => {
  const b = document.getElementById('safety-banner');
  const view = b.closest('.mantine-ScrollArea-viewport').getBoundingClientRect();
  const line = [...b.querySelectorAll('div')].find((d) => d.innerText.includes(text));
  const r = line.getBoundingClientRect();
  return b.getBoundingClientRect().top >= view.top && r.top >= view.top
    && (whole ? r.bottom <= view.bottom + 0.5 : r.top + 10 <= view.bottom);
}"""
"""Whether the banner line holding ``text`` lies in the header's visible area (``whole``: all
of it; else it begins there), the banner's title above it too."""


def moved(system: System, p: tuple[float, float], d: float) -> bool:
    q = system.state(RID).pose
    return math.hypot(q.x - p[0], q.y - p[1]) > d


def slider(page, label: str):
    """The thumb of the viser slider labelled ``label``."""
    return page.locator(
        f'xpath=//label[normalize-space(.)="{label}"]/ancestor::div'
        '[contains(@class,"mantine-Flex-root")][1]//*[@role="slider"]').first


@pytest.mark.slow
def test_a_stuck_robot_is_shown_stuck_and_freed_from_the_station_three_ways(
        stuck_system, open_page, tmp_path: Path) -> None:
    from playwright.sync_api import expect

    system, row = stuck_system
    st = system.station
    page = open_page(st.url)
    page.get_by_text(f"{RID}: IDLE").wait_for()
    # The row's alarms reached the station (its replay when the robot appeared).
    wait_for(lambda: all(st.alarms.get(a) for a in row), 20, "the row's alarms at the station")

    # A coverage mission over the field, planned, sent and started from the page.
    run_coverage_mission(page, RID, "Stuck field")

    # 1. Stuck at the row on its first lane: state, reason, where, the blocking alarms and
    # what to do, in the banner; Re-plan from here offered.
    p = wait_stuck(page, system)
    assert p[0] < WALL_X - 0.35  # no foot crossed the row's safety discs
    blocking = system.state(RID).safety.blocking_zones
    assert blocking and set(blocking) <= set(row), blocking
    ids = ", ".join(blocking)
    banner(page).filter(has_text="release a blocking zone by marking its alarm false "
                                 f"(Alarms tab), then Resume: {ids}").wait_for()
    banner(page).filter(has_text="re-plan from here").wait_for()
    banner(page).filter(has_text="drive it out by hand").wait_for()
    page.get_by_role("button", name="Re-plan from here").wait_for()
    page.get_by_text(re.compile(r"ETA paused \(robot STUCK")).wait_for()
    save_shot(page, tmp_path, "ui_stuck.png")
    # However long the banner, E-STOP stays in view; so do the state, the reason and the
    # start of the blocking alarms' line (the rest of the banner scrolls in the header).
    assert button_in_view(page), "E-STOP out of view while the robot is stuck"
    # And the control buttons, without scrolling the header (they sat below the banner).
    assert button_in_view(page, "Release control"), "Release control below the banner"
    assert page.evaluate(IN_HEADER_VIEW_JS, ["no valid foothold for its feet", True])
    assert page.evaluate(IN_HEADER_VIEW_JS, ["release a blocking zone", False])

    # A teleop from a console without the control is refused, and says why.
    page.get_by_role("button", name="Release control").click()
    page.get_by_text("control: free").wait_for()
    page.get_by_role("tab", name="Drive").click()
    page.get_by_label("Hold to drive").click()
    page.get_by_text(f"Hold to drive refused: take control of {RID} first").wait_for()
    page.get_by_text(f"Not driving. Take control of {RID} to drive it.").wait_for()
    assert not page.get_by_label("Hold to drive").is_checked()
    assert system.safety(RID) == "stuck"

    # 2. Freed by driving it out by hand, back along its own swept track (crab 180°).
    take_control(page, RID)
    drive = console_of(st, page).drive
    # Crab 180° (the slider's end) at 0.01 m/s (two steps up from 0), with the keyboard; each
    # value seen at the station before the next (the page sends only its latest update).
    crab = slider(page, "Crab angle [deg]")
    crab.focus()
    crab.press("End")
    wait_for(lambda: drive.crab.value == 180, 10, "crab 180° at the station")
    speed = slider(page, "Drive speed [m/s]")
    speed.focus()
    speed.press("Home")
    speed.press("ArrowRight")
    speed.press("ArrowRight")
    wait_for(lambda: math.isclose(drive.speed.value, 0.01), 10, "0.01 m/s at the station")
    page.get_by_label("Hold to drive").check()
    banner(page).filter(has_text=f"{RID}: TELEOP").wait_for()
    page.get_by_text(re.compile(rf"DRIVING {RID} at \d+ mm/s")).wait_for()
    wait_for(lambda: system.state(RID).pose.x < p[0] - 0.15, 20, "the robot to back out 0.15 m")
    page.get_by_label("Hold to drive").uncheck()
    wait_for(lambda: system.safety(RID) == "stopped", 10, "the deadman stop")
    back = system.state(RID).pose
    # Straight back, and no farther than its track (which starts at the start, x = -0.4 m).
    assert abs(back.y - p[1]) < 0.05 and 0.15 < p[0] - back.x < p[0] + 0.4, (back, p)
    banner(page).filter(has_text=f"{RID}: STOPPED").wait_for()
    # It goes on with its mission, and stops at the row again.
    page.get_by_role("tab", name="Mission").click()
    page.get_by_role("button", name="Resume").click()
    banner(page).filter(has_text=f"{RID}: MISSION").wait_for()
    p = wait_stuck(page, system)
    blocking = system.state(RID).safety.blocking_zones
    assert blocking and set(blocking) <= set(row), blocking

    # 3. Freed by releasing the zones: the blocking alarms marked false alarms in the alarm
    # review, their zones released on the robot (the banner lists none); Resume walks on
    # through the row.
    page.get_by_role("tab", name="Alarms").click()
    for aid in blocking:
        y = ROW_Y[row.index(aid)]
        choose(page, "Alarm", f"{aid} · unconfirmed · ({WALL_X:.2f}, {y:.2f})")
        choose(page, "New status", "false_alarm")
        page.get_by_role("button", name="Set status").click()
        # The review stored and shown (the pick's label carries its status).
        expect(gui_input(page, "Alarm")).to_have_value(
            re.compile(rf"^{re.escape(aid)} · false_alarm"), timeout=BROWSER_TIMEOUT_MS)
    wait_for(lambda: not system.state(RID).safety.blocking_zones, 20,
             "the blocking zones released on the robot")
    # ... and gone from the robot's zones the station draws.
    wait_for(lambda: not {z.alarm_id for z in st.fleet.robots[RID].zones.zones} & set(blocking),
             10, "the released zones gone from the station's map")
    banner(page).filter(has_text="release a blocking zone").wait_for(state="detached")
    page.get_by_role("tab", name="Mission").click()
    page.get_by_role("button", name="Resume").click()
    banner(page).filter(has_text=f"{RID}: MISSION").wait_for()
    wait_for(lambda: system.state(RID).pose.x > WALL_X + 0.5, 60, "the robot past the row")

    # 4. Stuck at the rest of the row on the way back along the next lane: freed by
    # Re-plan from here (the rest of the field around the zones), then Resume.
    p = wait_stuck(page, system)
    rest = system.state(RID).safety.blocking_zones
    assert rest and not set(rest) & set(blocking), rest
    page.get_by_role("button", name="Re-plan from here").click()
    page.get_by_text(re.compile(rf"{RID} re-planned the rest of the field around zone\(s\) "
                                r".*Resume to go on\.")).wait_for()
    page.get_by_role("button", name="Resume").click()
    banner(page).filter(has_text=f"{RID}: MISSION").wait_for()
    page.get_by_role("button", name="Re-plan from here").wait_for(state="hidden")
    wait_for(lambda: moved(system, p, 0.3), 60, "the robot to walk on 0.3 m")
    assert system.safety(RID) == "mission"
