"""Fixtures for the station's browser tests: a real station (viser + Zenoh + SQLite) in this
process, real robot servers on the simulator in subprocesses, and Debian's Chromium driven
by playwright (ENVIRONMENT.md: never ``playwright install``)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from operator_ui.app import Station, StationParams
from protocol import messages as m
from protocol.session import SessionOptions
from sim.system import ROBOT_SPACING_M, offset_start

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "scenarios" / "station_demo.json"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--enable-unsafe-swiftshader",
]
VIEWPORT = {"width": 1100, "height": 720}
BROWSER_TIMEOUT_MS = int(float(os.environ.get("DYLEMA_BROWSER_TIMEOUT_S", "90")) * 1000)
"""Longest wait for one browser action or condition: sized for a 2-core machine whose cores
are both busy (SwiftShader renders the scene at a frame or two per second then)."""
HIDE_NOTIFICATIONS = ".mantine-Notifications-root { display: none !important; }"
"""viser's "Software WebGL rendering detected" notification covers the top-left corner of
the scene; hidden by a style rule rather than clicked away, so no test depends on its close
animation (issue 18: the click waited for "scheduled navigations" and timed out under load)."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


TIMEOUT_SCALE = float(os.environ.get("DYLEMA_TIMEOUT_SCALE", "4"))
"""Every ``wait_for`` timeout is multiplied by this: the numbers in the tests are what an
idle machine needs; a loaded 2-core CI machine may need several times more. A condition
that holds returns at once, so a generous bound costs nothing when the test passes."""


def wait_for(cond: Callable[[], object], timeout: float, what: str, poll: float = 0.05):
    """Poll ``cond`` until it returns a truthy value (returned) or fail naming ``what``
    (after ``timeout`` × ``TIMEOUT_SCALE`` seconds)."""
    timeout *= TIMEOUT_SCALE
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


@dataclass
class RobotProcess:
    robot_id: str
    proc: subprocess.Popen
    log: Path

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@dataclass
class System:
    """A station and its robots, all on the loopback."""

    station: Station
    robots: dict[str, RobotProcess]
    endpoint: str
    workdir: Path

    def state(self, rid: str) -> m.RobotState | None:
        v = self.station.fleet.robots.get(rid)
        return v.state if v else None

    def safety(self, rid: str) -> str | None:
        st = self.state(rid)
        return st.safety.state if st else None


def start_robot(rid: str, endpoint: str, workdir: Path, scenario: Path = SCENARIO,
                extra: tuple[str, ...] = ()) -> RobotProcess:
    log = workdir / f"{rid}.log"
    proc = subprocess.Popen(
        [sys.executable, "-m", "robot_server", "--sim", str(scenario), "--robot-id", rid,
         "--outbox", str(workdir / f"outbox-{rid}.sqlite"), "--connect", endpoint, *extra],
        cwd=REPO, stdout=log.open("w"), stderr=subprocess.STDOUT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    return RobotProcess(rid, proc, log)


ROBOTS = ("silo6-1", "silo6-2")


@pytest.fixture(scope="module")
def shared_system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    """One station and two simulated robots for the whole module (starting robot servers is
    the slow part of these tests); ``system`` resets them between tests."""
    workdir = tmp_path_factory.mktemp("station")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    station = Station(
        StationParams(port=free_port(), db_path=str(workdir / "station.db"),
                      station_id="test-station"),
        SessionOptions(listen=(endpoint,)),
    )
    system = System(station, {}, endpoint, workdir)
    try:
        base = json.loads(SCENARIO.read_text())
        for i, rid in enumerate(ROBOTS):
            scenario = workdir / f"scenario-{rid}.json"
            scenario.write_text(json.dumps(offset_start(base, ROBOT_SPACING_M * i)))
            system.robots[rid] = start_robot(rid, endpoint, workdir, scenario)
        for rid in ROBOTS:
            wait_for(lambda r=rid: system.state(r) is not None, 60,
                     f"telemetry of {rid} (log: {(workdir / f'{rid}.log').read_text()[-500:]})")
        yield system
    finally:
        for r in system.robots.values():
            r.stop()
        station.close()


def reset_robot(st: Station, rid: str, safety: Callable[[], str | None]) -> None:
    """Bring robot ``rid`` to rest: e-stop reset, mission aborted, control free."""
    st.teleop(rid).release()
    o = st.owners.owner(rid)
    if o is not None:
        st.release_control(rid, o.client_id)
    state = safety()
    if state == "estopped":
        rep = st.call(rid, "estop", m.EstopRequest(action="reset"))
        state = rep.safety.state if rep.safety else state
    if state in ("mission", "paused"):
        st.call(rid, "mission.abort", m.MissionControlRequest())
    # "stopped" (e.g. by the teleop deadman) is at rest too: the next command source
    # takes over from it.
    wait_for(lambda: safety() in ("idle", "stopped"), 10, f"{rid} at rest")


@pytest.fixture
def system(shared_system: System) -> System:
    """The shared system with every robot at rest (e-stop reset, mission aborted, control
    free)."""
    for rid in ROBOTS:
        reset_robot(shared_system.station, rid, lambda r=rid: shared_system.safety(r))
    return shared_system


@pytest.fixture(scope="module")
def bare_station(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Station]:
    """A station without robots (forms, imports, maps and the page layout need none)."""
    workdir = tmp_path_factory.mktemp("bare-station")
    station = Station(
        StationParams(port=free_port(), db_path=str(workdir / "station.db"),
                      station_id="bare-station"),
        SessionOptions(listen=(f"tcp/127.0.0.1:{free_port()}",)),
    )
    try:
        yield station
    finally:
        station.close()


@pytest.fixture(scope="session")
def playwright_driver() -> Iterator[object]:
    if not Path(CHROMIUM).exists():
        pytest.skip("Debian's chromium is not installed (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        yield p


def launch_page(playwright_driver: object, url: str, contexts: list, dirs: list) -> object:
    """A playwright Page in a fresh Chromium profile, connected to the station at ``url``
    (its E-STOP button shown, software-WebGL notice hidden)."""
    d = tempfile.mkdtemp(prefix="chromium-")
    dirs.append(d)
    ctx = playwright_driver.chromium.launch_persistent_context(  # type: ignore[attr-defined]
        d, executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True, viewport=VIEWPORT,
        accept_downloads=True,
    )
    contexts.append(ctx)
    ctx.add_init_script(
        "document.addEventListener('DOMContentLoaded', () => {"
        " const s = document.createElement('style');"
        f" s.textContent = {json.dumps(HIDE_NOTIFICATIONS)};"
        " document.head.appendChild(s); });")
    page = ctx.new_page()
    page.set_default_timeout(BROWSER_TIMEOUT_MS)
    # viser's fixedDpr: the 3D canvas at half resolution (a quarter of the pixels). CI's
    # Chromium renders WebGL in software on the same two cores as the tests, and every page
    # action waits for the renderer's main thread: this halved the browser tests' time. The
    # tests check what the station shows, not the rendering's sharpness (pixel checks scale by
    # the canvas's reported size).
    page.goto(url + ("&" if "?" in url else "?") + "fixedDpr=0.5")
    # The panel's own controls arrive over the websocket: seeing them means connected
    # (viser shows "Connected" only while the server label is empty; ours is "DYLEMA").
    page.get_by_role("button", name="E-STOP", exact=True).wait_for()
    return page


def close_pages(contexts: list, dirs: list) -> None:
    for ctx in contexts:
        try:
            ctx.close()  # type: ignore[attr-defined]
        except Exception:  # noqa: BLE001 - a test may have closed it already
            pass
    for d in dirs:
        shutil.rmtree(d, ignore_errors=True)


@pytest.fixture
def open_page(playwright_driver: object) -> Iterator[Callable[[str], object]]:
    """``open_page(url)`` → a connected page (``launch_page``), closed after the test."""
    contexts: list[object] = []
    dirs: list[str] = []
    yield lambda url: launch_page(playwright_driver, url, contexts, dirs)
    close_pages(contexts, dirs)


def console_of(station: Station, page: object, timeout: float = 10.0) -> object:
    """The station's console of ``page`` (matched by the console's id shown in its page)."""
    def find() -> object | None:
        for c in station.console_list():
            if page.get_by_text(f"console tab {c.id}", exact=True).count():  # type: ignore[attr-defined]
                return c
        return None
    return wait_for(find, timeout, "the page's console")


def set_camera(client: object, position: tuple[float, float, float],
               look_at: tuple[float, float, float], timeout: float = 30.0) -> None:
    """Move ``client``'s camera and wait until its browser reports the new pose back (the
    view has been applied; the next screenshot shows it), however slowly the page renders."""
    seen: list[tuple[np.ndarray, np.ndarray]] = []
    cam = client.camera  # type: ignore[attr-defined]
    cam.on_update(lambda c: seen.append((np.asarray(c.position, float).copy(),
                                         np.asarray(c.look_at, float).copy())))
    cam.position = position
    cam.look_at = look_at
    # Both halves of the pose: the browser may report the new position with the old look-at
    # first (a screenshot then shows the scene half-turned).
    wait_for(lambda: any(np.allclose(p, position, atol=1e-3) and np.allclose(q, look_at,
                                                                             atol=1e-3)
                         for p, q in seen), timeout, "the browser to apply the camera pose")


def gui_input(page: object, label: str) -> object:
    """The input (or textarea) of the viser control labelled ``label`` (viser's text inputs
    are not linked to their label for get_by_label)."""
    return page.locator(  # type: ignore[attr-defined]
        f'xpath=//label[normalize-space(.)="{label}"]/ancestor::div'
        '[contains(@class,"mantine-Flex-root")][1]'
        '//*[self::input[not(@type="hidden")] or self::textarea]'
    ).first


def fill(page: object, label: str, value: str) -> None:
    box = gui_input(page, label)
    # force: skip playwright's "stable for two animation frames" wait, which costs seconds
    # per action while SwiftShader renders the 3D scene at a few frames per second.
    box.fill(value, force=True)  # type: ignore[attr-defined]
    box.press("Enter")  # type: ignore[attr-defined]
    # viser's page sends every input's updates through one sender throttled to one message
    # per 50 ms that keeps only the latest: a value typed inside another's window and
    # followed by a third within it never leaves the page (X / lat stayed 0 with Y / lon
    # typed next; the country of a new field was lost). A 60 ms timer in the page fires
    # after the throttle's own (timers run in deadline order however loaded the machine),
    # so this value has been sent before the next action.
    page.evaluate("() => new Promise((r) => setTimeout(r, 60))")  # type: ignore[attr-defined]


def choose(page: object, label: str, option: str) -> None:
    """Pick ``option`` in the viser dropdown labelled ``label``."""
    gui_input(page, label).click()  # type: ignore[attr-defined]
    page.get_by_role("option", name=option, exact=True).click()  # type: ignore[attr-defined]


def project(camera: object, pts: np.ndarray) -> np.ndarray:
    """Pixel coordinates (N, 2) of world points ``pts`` (N, 3) in a client's view (viser's
    camera pose: wxyz/position camera → world, OpenCV axes: +z forward, +y down)."""
    w, x, y, z = np.asarray(camera.wxyz, float)  # type: ignore[attr-defined]
    r = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    p_cam = (np.asarray(pts, float) - np.asarray(camera.position, float)) @ r  # type: ignore[attr-defined]
    h = float(camera.image_height)  # type: ignore[attr-defined]
    wid = float(camera.image_width)  # type: ignore[attr-defined]
    f = (h / 2) / np.tan(camera.fov / 2)  # type: ignore[attr-defined]
    return np.column_stack([wid / 2 + f * p_cam[:, 0] / p_cam[:, 2],
                            h / 2 + f * p_cam[:, 1] / p_cam[:, 2]])


FIELD = [(0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (0.0, 3.0)]
"""The demo field (scenarios/station_demo.json) [m]."""


def save_shot(page: object, tmp_path: Path, name: str) -> bytes:
    """Screenshot to the test's tmp dir; ``ui_*`` ones also to docs/img with
    ``DYLEMA_UPDATE_SCREENSHOTS=1``."""
    png = page.screenshot()  # type: ignore[attr-defined]
    (tmp_path / name).write_bytes(png)
    if name.startswith("ui_") and os.environ.get("DYLEMA_UPDATE_SCREENSHOTS") == "1":
        shutil.copy(tmp_path / name, REPO / "docs" / "img" / name)
    return png


def new_field(page: object) -> None:
    """Press *New field* and wait until the station has cleared the form (its status line
    says so): text typed before that would be cleared with it."""
    page.get_by_role("button", name="New field").click()  # type: ignore[attr-defined]
    page.get_by_text("New field: type its name").wait_for()  # type: ignore[attr-defined]


def button_in_view(page: object, name: str = "E-STOP") -> bool:
    """The button ``name`` on screen and on top (the element at its centre is the button),
    without scrolling anything."""
    box = page.get_by_role("button", name=name, exact=True).bounding_box()  # type: ignore[attr-defined]
    vw, vh = page.viewport_size["width"], page.viewport_size["height"]  # type: ignore[attr-defined]
    if not (box and 0 <= box["x"] and box["x"] + box["width"] <= vw and 0 <= box["y"]
            and box["y"] + box["height"] <= vh):
        return False
    return page.evaluate(  # type: ignore[attr-defined]
        "([x, y, name]) => { const e = document.elementFromPoint(x, y);"
        " return !!(e && e.closest('button') && "
        "e.closest('button').innerText.includes(name)); }",
        [box["x"] + box["width"] / 2, box["y"] + box["height"] / 2, name])


def take_control(page: object, rid: str) -> None:
    """Press *Take control* and wait until the header says this console controls ``rid``."""
    page.get_by_role("button", name="Take control").click()  # type: ignore[attr-defined]
    page.get_by_text(f"You control {rid}.").wait_for()  # type: ignore[attr-defined]


def run_coverage_mission(page: object, rid: str, name: str) -> None:
    """As an operator: type field ``name`` (``type_field``), preview its coverage path, take
    control of ``rid``, send the mission and start it."""
    type_field(page, name)
    page.get_by_role("tab", name="Mission").click()  # type: ignore[attr-defined]
    page.get_by_role("button", name="Preview path").click()  # type: ignore[attr-defined]
    page.get_by_text("sweeping").wait_for()  # type: ignore[attr-defined]
    take_control(page, rid)
    page.get_by_role("button", name="Send to robot").click()  # type: ignore[attr-defined]
    page.get_by_text(f"loaded on {rid}").wait_for()  # type: ignore[attr-defined]
    page.get_by_role("button", name="Start").click()  # type: ignore[attr-defined]


def type_field(page: object, name: str, field: list = FIELD) -> None:
    """New field, its name, country, region and vertices typed as a list."""
    page.get_by_role("tab", name="Fields").click()  # type: ignore[attr-defined]
    new_field(page)
    fill(page, "Name", name)
    fill(page, "Country", "Spain")
    fill(page, "Region", "Madrid")
    # Typed as a list (one vertex per line), the quick way for a surveyed field.
    fill(page, "Vertex list", "\n".join(f"{x}, {y}" for x, y in field))
    page.get_by_role("button", name="Add listed vertices").click()  # type: ignore[attr-defined]
    page.get_by_text(f"Boundary ({len(field)})").wait_for()  # type: ignore[attr-defined]


def project_page(page: object, camera: object, pts: np.ndarray) -> np.ndarray:
    """Page pixel coordinates (N, 2) of world points ``pts`` (N, 3): ``project`` in the
    camera's image, scaled to the 3D canvas's box in the page (viser may render the canvas
    at a reduced resolution on software WebGL) and offset by it."""
    box = page.locator("canvas").first.bounding_box()  # type: ignore[attr-defined]
    uv = project(camera, pts)
    sx = box["width"] / float(camera.image_width)  # type: ignore[attr-defined]
    sy = box["height"] / float(camera.image_height)  # type: ignore[attr-defined]
    return np.column_stack([box["x"] + sx * uv[:, 0], box["y"] + sy * uv[:, 1]])
