"""One console in a real browser (Debian's Chromium) on a station without robots (issue 17):
inputs that refuse nonsense next to the input, the stale-plan case, imports (datum from the
file, swapped coordinates, the name from the file, malformed files), operator text shown
literally, the safety header visible however a panel scrolls, the base map, the coordinate
readout, vertex handles and fit-to-field.

The tests share one page (loading a page is the slow part on software WebGL); each starts
from a new field. Screenshots as in test_browser_station.py.
"""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

import numpy as np
import pytest
from playwright.sync_api import TimeoutError as PlaywrightTimeoutError

from operator_ui.bounds import station_bounds
from protocol.geo import Datum

from .conftest import (
    FIELD,
    button_in_view,
    close_pages,
    console_of,
    fill,
    launch_page,
    new_field,
    project_page,
    save_shot,
    set_camera,
    type_field,
    wait_for,
)

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def console_page(bare_station, playwright_driver):
    """(station, page, console) shared by this module's tests."""
    contexts: list = []
    dirs: list = []
    page = launch_page(playwright_driver, bare_station.url, contexts, dirs)
    try:
        yield bare_station, page, console_of(bare_station, page)
    finally:
        close_pages(contexts, dirs)


def error_under(page: object, label: str) -> str:
    """The refusal shown under the input labelled ``label`` (the next error element below
    it in the panel, within 60 px)."""
    box = page.get_by_label(label, exact=True).bounding_box()  # type: ignore[attr-defined]
    for el in page.locator(".dylema-input-error").all():  # type: ignore[attr-defined]
        # An error cleared between the listing and this read is gone, not awaited: the
        # locator would wait the whole action timeout for an element that will not return.
        try:
            b = el.bounding_box(timeout=1000)
            text = el.inner_text(timeout=1000) if b else ""
        except PlaywrightTimeoutError:
            continue
        if b and 0 <= b["y"] - (box["y"] + box["height"]) < 60:
            return text
    return ""


def test_bad_inputs_are_refused_next_to_the_input(console_page, tmp_path: Path) -> None:
    st, page, con = console_page
    type_field(page, "Inputs field")
    page.get_by_role("tab", name="Mission").click()
    sw = station_bounds()["swath"]
    assert (sw.lo, sw.hi) == (0.15, 1.04)  # the robot's bound: planning.survey.max_swath_m
    for typed in ("-1", "0", "5"):
        fill(page, "Swath width [m]", typed)
        wait_for(lambda t=typed: f"Swath {float(t):g} m refused" in
                 error_under(page, "Swath width [m]"), 10, f"swath {typed} refused")
        assert float(con.mission.swath.value) == float(typed)  # kept as typed, not clamped
    assert "the arm sweeps ±0.655 m" in error_under(page, "Swath width [m]")
    fill(page, "Swath width [m]", "0.75")
    wait_for(lambda: error_under(page, "Swath width [m]") == "", 10, "the swath accepted")
    fill(page, "Mission speed [m/s]", "1000")
    wait_for(lambda: "Mission speed 1000 m/s refused" in
             error_under(page, "Mission speed [m/s]"), 10, "speed 1000 refused")
    fill(page, "Margin [m]", "-5")
    wait_for(lambda: "Margin -5 m refused: must be in [0, 0.375] m" in
             error_under(page, "Margin [m]"), 10, "margin -5 refused")
    page.get_by_role("button", name="Preview path").click()
    page.get_by_text("Cannot plan: fix the inputs marked in red.").wait_for()
    assert con.mission.plan is None
    save_shot(page, tmp_path, "ui_inputs.png")
    fill(page, "Mission speed [m/s]", "0.05")
    fill(page, "Margin [m]", "0.375")
    wait_for(lambda: error_under(page, "Margin [m]") == "", 10, "the margin accepted")

    # Vertices: absurd coordinates and swapped lat/lon are refused, nothing is added.
    page.get_by_role("tab", name="Fields").click()
    fill(page, "Vertex list", "0, 0\n1e12, 0\n1e12, 1e12")
    page.get_by_role("button", name="Add listed vertices").click()
    page.get_by_text(re.compile(r"Vertices refused: vertex 2 lies [\d,.]+ km from the "
                                r"datum origin")).wait_for()
    assert len(con.fields.draft.boundary) == 4
    page.get_by_text("Boundary (4)").wait_for()
    lat, lon = Datum().local_to_latlon(2.0, 1.0)
    from .conftest import choose

    choose(page, "Coordinates", "lat, lon [deg]")
    fill(page, "X / lat", f"{lon:.7f}")  # longitude typed first: swapped
    fill(page, "Y / lon", f"{lat:.7f}")
    page.get_by_role("button", name="Add vertex").click()
    page.get_by_text("type latitude first").wait_for()
    assert len(con.fields.draft.boundary) == 4
    choose(page, "Coordinates", "local x, y [m]")
    # A datum that is not a UTM zone is refused under the datum, and nothing saves with it.
    fill(page, "Datum EPSG", "12345")
    page.get_by_text("Datum refused: datum.epsg must be a WGS84 UTM zone").wait_for()
    page.get_by_role("button", name="Save field").click()
    page.get_by_text("Not saved: datum.epsg must be a WGS84 UTM zone").wait_for()
    assert "Inputs field" not in [f.name for f in st.db.run(lambda s: s.fields())]
    fill(page, "Datum EPSG", "32630")
    page.get_by_text("Datum refused").wait_for(state="detached")


def test_a_stale_plan_is_never_drawn_nor_sent(console_page) -> None:
    st, page, con = console_page
    type_field(page, "Stale field")
    page.get_by_role("tab", name="Mission").click()
    fill(page, "Swath width [m]", "0.75")
    fill(page, "Margin [m]", "0.375")
    send = page.get_by_role("button", name="Send to robot")
    page.get_by_role("button", name="Preview path").click()
    page.get_by_text("sweeping").wait_for()
    wait_for(lambda: send.is_enabled(), 10, "Send enabled after a good preview")
    assert len(con.scene.path_nodes[0].points) > 0

    # An input changes: the plan is discarded, not drawn, not sendable.
    fill(page, "Margin [m]", "0.2")
    page.get_by_text("Plan discarded: an input changed. Preview again.").wait_for()
    wait_for(lambda: send.is_disabled(), 10, "Send disabled")
    assert con.mission.plan is None and len(con.scene.path_nodes[0].points) == 0
    page.get_by_role("button", name="Preview path").click()
    page.get_by_text("sweeping").wait_for()
    wait_for(lambda: send.is_enabled(), 10, "Send enabled again")

    # A failed preview after a good one: the old plan is gone and Send is disabled.
    fill(page, "Swath width [m]", "5")
    page.get_by_role("button", name="Preview path").click()
    page.get_by_text("Cannot plan: fix the inputs marked in red.").wait_for()
    wait_for(lambda: send.is_disabled(), 10, "Send disabled after the failed preview")
    assert con.mission.plan is None and len(con.scene.path_nodes[0].points) == 0
    fill(page, "Swath width [m]", "0.75")

    # The field changes (one vertex more): the plan is discarded too.
    page.get_by_role("button", name="Preview path").click()
    page.get_by_text("sweeping").wait_for()
    page.get_by_role("tab", name="Fields").click()
    fill(page, "Vertex list", "-0.5, 1.5")
    page.get_by_role("button", name="Add listed vertices").click()
    page.get_by_text("Boundary (5)").wait_for()
    assert con.mission.plan is None and con.mission.send_btn.disabled


def geojson_feature(ring_lonlat: list[tuple[float, float]], name: str) -> str:
    ring = [list(p) for p in ring_lonlat] + [list(ring_lonlat[0])]
    return json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"name": name},
         "geometry": {"type": "Polygon", "coordinates": [ring]}}]})


def test_imports_take_the_datum_and_name_from_the_file(console_page) -> None:
    st, page, con = console_page
    page.get_by_role("tab", name="Fields").click()
    # New field, paste and import at once, without waiting for each answer: a page's actions
    # apply in the order they were made (they once ran at the same time in viser's thread
    # pool, and the New field finishing last wiped the import).
    page.get_by_role("button", name="New field").click()
    form = Datum()  # the form's default datum (the thesis's test point)
    # A 30 × 20 m field 20 km east of the form's datum, named in its properties.
    far = [form.local_to_latlon(20_000.0 + x, y) for x, y in
           [(0, 0), (30, 0), (30, 20), (0, 20)]]
    text = geojson_feature([(lon, lat) for lat, lon in far], "North paddock")
    page.get_by_text("Import GeoJSON / KML").click()
    fill(page, "Paste", text)
    page.get_by_role("button", name="Import pasted text").click()
    page.get_by_text(re.compile(r"Datum taken from the file: UTM 30N \(EPSG 32630\).*the "
                                r"form's datum was 20\.0 km away")).wait_for()
    page.get_by_text("as 'North paddock'").wait_for()
    wait_for(lambda: con.fields.name.value == "North paddock", 5, "the name from the file")
    b = np.array(con.fields.draft.boundary)
    # The field lands at the new datum's origin (its south-west corner, rounded down to the
    # metre), 30 × 20 m.
    assert np.all((b.min(axis=0) >= 0) & (b.min(axis=0) < 1.0))
    assert np.allclose(b.max(axis=0) - b.min(axis=0), (30, 20), atol=0.05)
    d = con.fields.datum()
    assert d.epsg == 32630 and abs(d.easting - (form.easting + 20_000)) < 1.0

    # Swapped [lat, lon] of a field near the form's datum: refused, nothing changes.
    new_field(page)
    fill(page, "Origin easting [m]", f"{form.easting}")  # (a new field keeps the datum)
    fill(page, "Origin northing [m]", f"{form.northing}")
    wait_for(lambda: con.fields.datum() == form, 10, "the form's datum back")
    near = [form.local_to_latlon(x, y) for x, y in FIELD]
    fill(page, "Paste", geojson_feature([(lat, lon) for lat, lon in near], "Swapped"))
    page.get_by_role("button", name="Import pasted text").click()
    page.get_by_text("the coordinates look swapped").wait_for()
    page.get_by_text("Nothing was changed").wait_for()
    assert con.fields.draft.boundary == [] and con.fields.name.value == ""
    # The right order near the form's datum keeps the form's datum.
    fill(page, "Paste", geojson_feature([(lon, lat) for lat, lon in near], "Near"))
    page.get_by_role("button", name="Import pasted text").click()
    page.get_by_text("Imported 4 boundary vertices").wait_for()
    assert np.allclose(sorted(con.fields.draft.boundary), sorted(FIELD), atol=1e-3)
    assert con.fields.datum() == form

    # Malformed files: the parser's error, and nothing changed (draft or database).
    before_db = st.db.run(lambda s: _quiet_dump(s))
    before_draft = list(con.fields.draft.boundary)
    bad = json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {},
         "geometry": {"type": "Polygon", "coordinates": [[[-3.7, 40.3], [-3.69, 40.3]]]}}]})
    fill(page, "Paste", bad)
    page.get_by_role("button", name="Import pasted text").click()
    page.get_by_text("Import failed (pasted text): GeoJSON").wait_for()
    assert con.fields.draft.boundary == before_draft
    fill(page, "Paste", "<kml><Document><Placemark>")  # truncated XML
    page.get_by_role("button", name="Import pasted text").click()
    page.get_by_text("Import failed (pasted text): KML").wait_for()
    assert st.db.run(lambda s: _quiet_dump(s)) == before_db

    # Save, edit (rename, notes, one vertex more) and delete the imported field.
    page.get_by_role("button", name="Save field").click()
    page.get_by_text("Saved field Near").wait_for()
    fid = st.db.run(lambda s: s.field("Near")).id
    fill(page, "Name", "Near (north)")
    fill(page, "Notes", "re-surveyed")
    wait_for(lambda: con.fields.notes.value.strip() == "re-surveyed", 10, "the notes typed")
    fill(page, "Vertex list", "-0.5, 1.5")
    page.get_by_role("button", name="Add listed vertices").click()
    page.get_by_text("Boundary (5)").wait_for()
    page.get_by_role("button", name="Save field").click()
    page.get_by_text("Updated field").wait_for()
    edited = st.db.run(lambda s: s.field("Near (north)"))
    assert edited.id == fid and edited.notes.strip() == "re-surveyed"
    assert len(edited.boundary) == 5
    page.get_by_role("button", name="Delete field").click()
    page.get_by_text("Deleted field Near (north)").wait_for()
    assert "Near (north)" not in [f.name for f in st.db.run(lambda s: s.fields())]


def test_operator_text_is_shown_as_text(console_page) -> None:
    st, page, con = console_page
    name = '<img src=x onerror="window.__pwned=1">[link](http://x) <b>bold</b>'
    type_field(page, name)
    fill(page, "Notes", "<b>bold</b> [link](http://x)")
    page.get_by_role("button", name="Save field").click()
    page.get_by_text(f"Saved field {name}").wait_for()
    assert st.db.run(lambda s: s.field(name)).name == name
    assert page.locator('img[src="x"]').count() == 0
    assert page.locator('a[href="http://x"]').count() == 0
    assert page.locator("b", has_text="bold").count() == 0
    assert page.evaluate("() => window.__pwned") is None
    # In the alarm filter too (another console's list of fields).
    page.get_by_role("tab", name="Alarms").click()
    from .conftest import gui_input

    gui_input(page, "Filter: field").click()
    page.get_by_role("option", name=name, exact=True).wait_for()
    page.keyboard.press("Escape")
    assert page.locator('img[src="x"]').count() == 0


def test_the_header_stays_visible_when_any_panel_scrolls(console_page) -> None:
    st, page, con = console_page
    scrolled = 0
    for tab in ("Fields", "Mission", "Drive", "Map", "Telemetry", "Alarms"):
        page.get_by_role("tab", name=tab).click()
        # Scroll every scrollable box of the page to its end (the control panel's tab).
        scrolled += page.evaluate("""() => {
            let n = 0;
            for (const el of document.querySelectorAll('*')) {
              const s = getComputedStyle(el);
              if ((s.overflowY === 'auto' || s.overflowY === 'scroll') &&
                  el.scrollHeight > el.clientHeight + 4) {
                el.scrollTop = el.scrollHeight; if (el.scrollTop > 0) n += 1; }
            }
            return n; }""")
        # On screen, and nothing covers it: the element at its centre is the button.
        assert button_in_view(page), f"E-STOP off screen or covered in the {tab} tab"
        vh = page.viewport_size["height"]
        banner = page.locator("#safety-banner").bounding_box()
        assert banner and 0 <= banner["y"] and banner["y"] + banner["height"] <= vh
    assert scrolled >= 1, "no panel was long enough to scroll: the test proves nothing"


def geotiff(centre_local: tuple[float, float], size_m: float, px: int, datum: Datum
            ) -> bytes:
    """A north-up GeoTIFF (UTM, the datum's zone) ``size_m`` wide around a local point:
    magenta, with a black west half-border."""
    import tifffile

    img = np.zeros((px, px, 3), np.uint8)
    img[...] = (230, 0, 230)
    img[:, : px // 20] = 0
    s = size_m / px
    e0 = datum.easting + centre_local[0] - size_m / 2
    n0 = datum.northing + centre_local[1] + size_m / 2
    tags = [(33550, "d", 3, (s, s, 0.0), False), (33922, "d", 6, (0, 0, 0, e0, n0, 0), False),
            (34735, "H", 16, (1, 1, 0, 3, 1024, 0, 1, 1, 1025, 0, 1, 1, 3072, 0, 1,
                              datum.epsg), False)]
    buf = io.BytesIO()
    tifffile.imwrite(buf, img, photometric="rgb", extratags=tags)
    return buf.getvalue()


def test_base_map_readout_handles_and_fit(console_page, tmp_path: Path) -> None:
    st, page, con = console_page
    type_field(page, "Map field")
    # Fit to field: the whole field is in the part of the view the panels leave free.
    page.get_by_role("tab", name="Map").click()
    page.get_by_role("button", name="Fit to field").click()
    cam = con.client.camera
    wait_for(lambda: abs(cam.look_at[0] - 2.0) < 1e-3 and cam.look_at[1] > 1.5, 10,
             "the camera to fit the field")
    # The 3D view ends where the docked control panel starts; the header covers its top.
    header = page.get_by_text("console tab").bounding_box()
    canvas = page.locator("canvas").first.bounding_box()
    corners = project_page(page, cam, np.array([[x, y, 0.0] for x, y in FIELD]))
    assert np.all(corners[:, 0] > canvas["x"])
    assert np.all(corners[:, 0] < canvas["x"] + canvas["width"]), corners
    assert np.all(corners[:, 1] < canvas["y"] + canvas["height"]), corners
    assert np.all(corners[:, 1] > header["y"] + header["height"]), corners

    # A GeoTIFF orthophoto of the field, uploaded through the page.
    path = tmp_path / "ortho.tif"
    path.write_bytes(geotiff((2.0, 1.5), 8.0, 160, con.fields.datum()))
    with page.expect_file_chooser() as fc:
        page.get_by_role("button", name="Load GeoTIFF or image").click()
    fc.value.set_files(str(path))
    page.get_by_text(re.compile(r"Base map ortho\.tif \(EPSG 32630, 160×160 px, 8\.0 × "
                                r"8\.0 m\) centred at \(2\.0, 1\.5\) m")).wait_for()
    node = wait_for(lambda: con.scene.basemap_node, 10, "the base map node")
    assert np.allclose(node.position[:2], (2.0, 1.5), atol=1e-6)
    set_camera(con.client, (2.0, 1.5, 9.0), (2.0, 1.5001, 0.0))
    png = save_shot(page, tmp_path, "ui_map.png")
    import matplotlib.image as mpimg

    img = mpimg.imread(io.BytesIO(png), format="png")[..., :3]
    u, v = project_page(page, cam, np.array([[3.25, 2.25, 0.0]]))[0].round().astype(int)
    r, g, b = img[v, u]
    assert r > 0.6 and b > 0.6 and g < 0.35, f"no orthophoto under the field: {img[v, u]}"

    # Coordinate readout of a click on the ground: local, UTM and lat/lon of that point.
    page.get_by_label("Readout on click").check()
    target = np.array([[1.0, 2.0, 0.0]])
    u, v = project_page(page, cam, target)[0]
    readout = page.get_by_text(re.compile(r"^local x "))

    def clicked() -> bool:
        # Clicks before the page has switched scene clicks on are not reported: click again.
        page.mouse.click(u, v)
        return readout.count() > 0
    wait_for(clicked, 20, "a readout of the click", poll=0.5)
    text = readout.inner_text()
    x, y = (float(t) for t in re.search(r"x (-?[\d.]+) m, y (-?[\d.]+) m", text).groups())
    assert abs(x - 1.0) < 0.05 and abs(y - 2.0) < 0.05, text
    e = float(re.search(r"E ([\d.]+)", text).group(1))
    assert abs(e - (con.fields.datum().easting + x)) < 0.01
    assert "lat 40." in text and "lon -3." in text
    page.get_by_label("Readout on click").uncheck()

    # Vertex handles: one per boundary vertex; moving one moves the vertex and stales the
    # plan.
    page.get_by_role("tab", name="Fields").click()
    page.get_by_label("Drag vertices").check()
    wait_for(lambda: len(con.scene.vertex_handles) == 4, 10, "four vertex handles")
    assert sorted(tuple(np.round(h.position[:2], 4)) for h in con.scene.vertex_handles) == \
        sorted(FIELD)
    con.fields.move_vertex(1, 4.5, 0.0)
    page.get_by_text("(4.50, 0.00)").wait_for()
    page.get_by_label("Drag vertices").uncheck()
    wait_for(lambda: not con.scene.vertex_handles, 10, "the handles removed")


def _quiet_dump(store) -> list[tuple]:
    """Every database row but the robots' events, which keep arriving on their own (DGPS
    quality changes of the realistic sensor model, issue 14)."""
    return [r for r in store.dump() if r[0] != "events"]
