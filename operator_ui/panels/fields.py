"""Fields panel: create, edit and delete minefields (stored in SQLite through ``db``).

A field has a name, country, region, datum (UTM EPSG + origin easting/northing) and notes,
a boundary polygon and no-go polygons, all in local metres. Vertices are entered by typing
local (x, y) [m] or WGS84 lat/lon [deg] (converted with the field's datum,
``protocol.geo``), by clicking on the ground (while *Pick on ground* is ticked), or by
importing GeoJSON/KML (pasted or uploaded). A malformed import shows the parser's error and
changes nothing.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import viser

from protocol.geo import THESIS_EPSG, THESIS_ORIGIN, Datum

if TYPE_CHECKING:
    from operator_ui.app import Station

NEW_FIELD = "(new field)"


def ground_hit(origin: tuple[float, float, float], direction: tuple[float, float, float],
               z: float = 0.0) -> tuple[float, float] | None:
    """Where the ray ``origin + t·direction`` (t > 0) meets the plane z = ``z`` [m], or None
    when it points away from it or runs parallel to it."""
    o, d = np.asarray(origin, float), np.asarray(direction, float)
    if abs(d[2]) < 1e-9:
        return None
    t = (z - o[2]) / d[2]
    if t <= 0:
        return None
    p = o + t * d
    return float(p[0]), float(p[1])


@dataclass
class FieldDraft:
    """The field being edited (local metres)."""

    field_id: int | None = None
    boundary: list[tuple[float, float]] = field(default_factory=list)
    nogo: list[list[tuple[float, float]]] = field(default_factory=list)
    editing: str = "boundary"
    """``boundary`` or ``nogo`` (vertices go to the last no-go polygon)."""

    def target(self) -> list[tuple[float, float]]:
        if self.editing == "nogo":
            if not self.nogo:
                self.nogo.append([])
            return self.nogo[-1]
        return self.boundary


class FieldsPanel:
    def __init__(self, station: Station) -> None:
        self.station = station
        self.draft = FieldDraft()
        self._lock = threading.Lock()
        gui = station.server.gui
        self.select = gui.add_dropdown("Field", (NEW_FIELD,), initial_value=NEW_FIELD)
        self.name = gui.add_text("Name", "")
        self.country = gui.add_text("Country", "")
        self.region = gui.add_text("Region", "")
        self.epsg = gui.add_number("Datum EPSG", THESIS_EPSG, min=32601, max=32760, step=1,
                                   hint="UTM zone: 326zz north, 327zz south (WGS84)")
        self.easting = gui.add_number("Origin easting [m]", THESIS_ORIGIN[0], step=0.01)
        self.northing = gui.add_number("Origin northing [m]", THESIS_ORIGIN[1], step=0.01)
        self.notes = gui.add_text("Notes", "", multiline=True)

        with gui.add_folder("Vertices"):
            self.editing = gui.add_dropdown("Editing", ("boundary", "no-go polygon"),
                                            initial_value="boundary")
            self.coords = gui.add_dropdown("Coordinates", ("local x, y [m]", "lat, lon [deg]"),
                                           initial_value="local x, y [m]")
            self.vx = gui.add_number("X / lat", 0.0, step=0.001)
            self.vy = gui.add_number("Y / lon", 0.0, step=0.001)
            self.add_vertex = gui.add_button("Add vertex", icon=viser.Icon.PLUS)
            bg = gui.add_button_group("Edit", ("Undo", "Clear", "New no-go"))
            self.pick = gui.add_checkbox("Pick on ground", False,
                                         hint="Click the ground in the 3D view to add vertices")
            self.vertices = gui.add_markdown("Boundary: no vertices.")
        with gui.add_folder("Import GeoJSON / KML", expand_by_default=False):
            self.paste = gui.add_text("Paste", "", multiline=True)
            self.import_paste = gui.add_button("Import pasted text")
            self.upload = gui.add_upload_button("Upload file", icon=viser.Icon.UPLOAD,
                                                mime_type="*/*")
        row = gui.add_button_group("Field", ("Save field", "Delete field"))
        self.status = gui.add_markdown("")

        @self.select.on_update
        def _(_: viser.GuiEvent) -> None:
            self.load_selected()

        @self.editing.on_update
        def _(_: viser.GuiEvent) -> None:
            with self._lock:
                self.draft.editing = "nogo" if self.editing.value != "boundary" else "boundary"
            self._redraw()

        @self.add_vertex.on_click
        def _(_: viser.GuiEvent) -> None:
            self.add_typed_vertex()

        @bg.on_click
        def _(ev: viser.GuiEvent) -> None:
            with self._lock:
                tgt = self.draft.target()
                if ev.target.value == "Undo" and tgt:
                    tgt.pop()
                elif ev.target.value == "Clear":
                    tgt.clear()
                elif ev.target.value == "New no-go":
                    self.draft.nogo.append([])
                    self.draft.editing = "nogo"
            if ev.target.value == "New no-go":
                self.editing.value = "no-go polygon"
            self._redraw()

        @self.pick.on_update
        def _(_: viser.GuiEvent) -> None:
            self._set_picking(bool(self.pick.value))

        @self.import_paste.on_click
        def _(_: viser.GuiEvent) -> None:
            self.import_text(self.paste.value, "pasted text")

        @self.upload.on_upload
        def _(_: viser.GuiEvent) -> None:
            f = self.upload.value
            try:
                text = f.content.decode("utf-8")
            except UnicodeDecodeError:
                self.status.content = f"**Import failed:** {f.name} is not UTF-8 text."
                return
            self.import_text(text, f.name)

        @row.on_click
        def _(ev: viser.GuiEvent) -> None:
            if ev.target.value == "Save field":
                self.save()
            else:
                self.delete()

        self.reload_list()

    # ------------------------------------------------------------------ geometry access
    def datum(self) -> Datum:
        """The datum typed in the form (``ValueError`` naming the bad part)."""
        return Datum(int(self.epsg.value), float(self.easting.value), float(self.northing.value))

    def current_geometry(self) -> tuple[np.ndarray | None, list[np.ndarray]]:
        """(boundary (N, 2) or None, no-go polygons [(M, 2)]) of the draft [m]."""
        with self._lock:
            b = np.array(self.draft.boundary, float) if len(self.draft.boundary) >= 3 else None
            nogo = [np.array(p, float) for p in self.draft.nogo if len(p) >= 3]
        return b, nogo

    # ------------------------------------------------------------------ vertex entry
    def add_typed_vertex(self) -> None:
        a, b = float(self.vx.value), float(self.vy.value)
        if self.coords.value.startswith("lat"):
            try:
                if not (-90 <= a <= 90 and -180 <= b <= 180):
                    raise ValueError(f"lat {a} / lon {b} out of range")
                x, y = self.datum().latlon_to_local(a, b)
            except ValueError as e:
                self.status.content = f"**Vertex refused:** {e}"
                return
        else:
            x, y = a, b
        self.add_point(float(x), float(y))

    def add_point(self, x: float, y: float) -> None:
        with self._lock:
            self.draft.target().append((round(x, 4), round(y, 4)))
        self._redraw()

    def _set_picking(self, on: bool) -> None:
        scene = self.station.server.scene
        if on:
            @scene.on_click
            def _(ev: viser.SceneClickEvent) -> None:
                hit = ground_hit(ev.ray_origin, ev.ray_direction)
                if hit is not None:
                    self.add_point(*hit)
            self._click_cb = _
        elif getattr(self, "_click_cb", None) is not None:
            scene.remove_click_callback(self._click_cb)
            self._click_cb = None

    def _redraw(self) -> None:
        with self._lock:
            b = list(self.draft.boundary)
            nogo = [list(p) for p in self.draft.nogo]
            tgt = list(self.draft.target())
        scene = self.station.scene
        scene.draw_field(np.array(b) if len(b) >= 2 else None,
                         [np.array(p) for p in nogo if len(p) >= 2])
        scene.draw_vertices(np.array(tgt) if tgt else np.zeros((0, 2)))
        pts = ", ".join(f"({x:.2f}, {y:.2f})" for x, y in b) or "no vertices"
        lines = [f"Boundary ({len(b)}): {pts}"]
        for i, p in enumerate(nogo):
            lines.append(f"No-go {i + 1} ({len(p)}): " +
                         ", ".join(f"({x:.2f}, {y:.2f})" for x, y in p))
        self.vertices.content = "  \n".join(lines)

    # ------------------------------------------------------------------ import
    def import_text(self, text: str, source: str) -> bool:
        """Parse GeoJSON or KML into the draft; on error show it and change nothing."""
        from db.imports import parse_geojson_field, parse_kml_field

        try:
            datum = self.datum()
            stripped = text.lstrip()
            if stripped.startswith("<"):
                parsed = parse_kml_field(text, datum)
            else:
                parsed = parse_geojson_field(text, datum)
        except ValueError as e:
            self.status.content = f"**Import failed ({source}):** {e}  \nNothing was changed."
            return False
        with self._lock:
            self.draft.boundary = [tuple(map(float, p)) for p in parsed.boundary]
            self.draft.nogo = [[tuple(map(float, p)) for p in poly] for poly in parsed.nogo]
            self.draft.editing = "boundary"
        if getattr(parsed, "name", None) and not self.name.value:
            self.name.value = parsed.name
        self.editing.value = "boundary"
        self._redraw()
        self.status.content = (f"Imported {len(parsed.boundary)} boundary vertices and "
                               f"{len(parsed.nogo)} no-go polygons from {source}; "
                               "press **Save field** to store it.")
        return True

    # ------------------------------------------------------------------ database
    def reload_list(self) -> None:
        fields = self.station.db.list_fields()
        self._ids = {f"{f.name} (#{f.id})": f.id for f in fields}
        self.select.options = (NEW_FIELD, *self._ids)

    def load_selected(self) -> None:
        fid = self._ids.get(self.select.value)
        if fid is None:
            with self._lock:
                self.draft = FieldDraft()
            for h in (self.name, self.country, self.region, self.notes):
                h.value = ""
            self._redraw()
            return
        f = self.station.db.get_field(fid)
        with self._lock:
            self.draft = FieldDraft(fid, [tuple(p) for p in f.boundary],
                                    [[tuple(p) for p in poly] for poly in f.nogo])
        self.name.value, self.country.value = f.name, f.country
        self.region.value, self.notes.value = f.region, f.notes
        self.epsg.value = f.datum.epsg
        self.easting.value, self.northing.value = f.datum.easting, f.datum.northing
        self.editing.value = "boundary"
        self._redraw()
        self.station.scene.reset_swept(np.array(f.boundary))

    def save(self) -> int | None:
        from db.store import FieldRecord

        with self._lock:
            d = self.draft
            boundary, nogo = list(d.boundary), [list(p) for p in d.nogo if len(p) >= 3]
            fid = d.field_id
        try:
            rec = FieldRecord(
                id=fid, name=self.name.value.strip(), country=self.country.value.strip(),
                region=self.region.value.strip(), datum=self.datum(), notes=self.notes.value,
                boundary=boundary, nogo=nogo,
            )
            new_id = self.station.db.save_field(rec)
        except ValueError as e:
            self.status.content = f"**Not saved:** {e}"
            return None
        with self._lock:
            self.draft.field_id = new_id
        self.reload_list()
        label = next(k for k, v in self._ids.items() if v == new_id)
        self.select.value = label
        self.status.content = f"Saved field **{rec.name}** (#{new_id})."
        self.station.scene.reset_swept(np.array(boundary) if len(boundary) >= 3 else None)
        return new_id

    def delete(self) -> None:
        fid = self._ids.get(self.select.value)
        if fid is None:
            self.status.content = "Nothing to delete: select a saved field."
            return
        self.station.db.delete_field(fid)
        self.reload_list()
        self.select.value = NEW_FIELD
        self.status.content = f"Deleted field #{fid}."

    def record_mission(self, mission_id: str, robot_id: str, swath: float, plan: object) -> None:
        with self._lock:
            fid = self.draft.field_id
        self.station.db.add_mission(mission_id, field_id=fid, robot_id=robot_id,
                                    swath_m=swath)

    def on_client_connect(self, client: viser.ClientHandle) -> None:
        b, _ = self.current_geometry()
        if b is not None:
            c = b.mean(axis=0)
            client.camera.look_at = (float(c[0]), float(c[1]), 0.0)
