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


def parse_vertex_text(text: str) -> list[tuple[float, float]]:
    """Vertices typed one per line as ``a, b`` (or ``a b``; ``;`` also separates lines).
    Blank lines are skipped; ``ValueError`` names the first line that is not two finite
    numbers."""
    out: list[tuple[float, float]] = []
    for i, line in enumerate(text.replace(";", "\n").splitlines(), start=1):
        parts = line.replace(",", " ").split()
        if not parts:
            continue
        try:
            if len(parts) != 2:
                raise ValueError
            a, b = float(parts[0]), float(parts[1])
            if not (np.isfinite(a) and np.isfinite(b)):
                raise ValueError
        except ValueError:
            raise ValueError(f"line {i} {line.strip()!r} is not two numbers 'a, b'") from None
        out.append((a, b))
    return out


@dataclass
class FieldDraft:
    """The field being edited (local metres)."""

    field_id: int | None = None
    boundary: list[tuple[float, float]] = field(default_factory=list)
    nogo: list[list[tuple[float, float]]] = field(default_factory=list)
    editing: str = "boundary"
    """``boundary`` or ``nogo`` (vertices go to the last no-go polygon)."""
    name: str | None = None
    """Name of the stored field this draft was loaded from (None = not saved yet)."""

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
            self.vertex_text = gui.add_text("Vertex list", "", multiline=True,
                                            hint="One vertex per line: x, y (or lat, lon)")
            self.add_list = gui.add_button("Add listed vertices")
            bg = gui.add_button_group("Edit", ("Undo", "Clear", "New no-go"))
            self.pick = gui.add_checkbox("Pick on ground", False,
                                         hint="Click the ground in the 3D view to add vertices")
            self.vertices = gui.add_markdown("Boundary: no vertices.")
        with gui.add_folder("Import GeoJSON / KML", expand_by_default=False):
            self.paste = gui.add_text("Paste", "", multiline=True)
            self.import_paste = gui.add_button("Import pasted text")
            self.upload = gui.add_upload_button("Upload file", icon=viser.Icon.UPLOAD,
                                                mime_type="*/*")
        row = gui.add_button_group("Field", ("New field", "Save field", "Delete field"))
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

        @self.add_list.on_click
        def _(_: viser.GuiEvent) -> None:
            self.add_typed_list(self.vertex_text.value)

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
            elif ev.target.value == "New field":
                self.new_field()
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
        try:
            x, y = self._to_local(float(self.vx.value), float(self.vy.value))
        except ValueError as e:
            self.status.content = f"**Vertex refused:** {e}"
            return
        self.add_point(x, y)

    def _to_local(self, a: float, b: float) -> tuple[float, float]:
        """Typed coordinates → local metres (lat/lon converted with the form's datum)."""
        if not self.coords.value.startswith("lat"):
            return a, b
        if not (-90 <= a <= 90 and -180 <= b <= 180):
            raise ValueError(f"lat {a} / lon {b} out of range")
        x, y = self.datum().latlon_to_local(a, b)
        return float(x), float(y)

    def add_typed_list(self, text: str) -> bool:
        """Append every vertex of the typed list (all or none: a bad line adds nothing)."""
        try:
            pts = [self._to_local(a, b) for a, b in parse_vertex_text(text)]
        except ValueError as e:
            self.status.content = f"**Vertices refused:** {e}"
            return False
        with self._lock:
            self.draft.target().extend((round(x, 4), round(y, 4)) for x, y in pts)
        self._redraw()
        self.status.content = f"Added {len(pts)} vertices."
        return True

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
        """Parse GeoJSON or KML (WGS84) into the draft, in local metres of the form's datum.
        On any error show it and change nothing (neither the draft nor the database)."""
        from db.imports import parse_geojson_field, parse_kml_field

        try:
            datum = self.datum()
            if not text.strip():
                raise ValueError("the text is empty")
            parse = parse_kml_field if text.lstrip().startswith("<") else parse_geojson_field
            geo = parse(text)

            def local(ring: tuple[tuple[float, float], ...]) -> list[tuple[float, float]]:
                lon, lat = zip(*ring, strict=True)
                x, y = datum.latlon_to_local(list(lat), list(lon))
                return [(round(float(a), 4), round(float(b), 4)) for a, b in zip(x, y,
                                                                               strict=True)]

            boundary = local(geo.boundary)
            nogo = [local(r) for r in geo.no_go]
        except ValueError as e:
            self.status.content = f"**Import failed ({source}):** {e}  \nNothing was changed."
            return False
        with self._lock:
            self.draft.boundary = boundary
            self.draft.nogo = nogo
            self.draft.editing = "boundary"
        if geo.name and not self.name.value:
            self.name.value = geo.name
        self.editing.value = "boundary"
        self._redraw()
        self.status.content = (f"Imported {len(boundary)} boundary vertices and "
                               f"{len(nogo)} no-go polygons from {source}; "
                               "press **Save field** to store it.")
        return True

    # ------------------------------------------------------------------ database
    def reload_list(self) -> None:
        fields = self.station.db.run(lambda s: s.fields())
        self._names = [f.name for f in fields]
        self.select.options = (NEW_FIELD, *self._names)

    @property
    def field_name(self) -> str | None:
        """Name of the saved field being shown, or None for a new, unsaved one."""
        with self._lock:
            return self.draft.name

    def new_field(self) -> None:
        """Clear the form for a new field (nothing stored is changed)."""
        with self._lock:
            self.draft = FieldDraft()
        for h in (self.name, self.country, self.region, self.notes, self.vertex_text):
            h.value = ""
        self.editing.value = "boundary"
        self.select.value = NEW_FIELD
        self.status.content = ""
        self._redraw()

    def load_selected(self) -> None:
        name = self.select.value
        if name == NEW_FIELD or name not in self._names:
            with self._lock:
                if self.draft.name is not None:  # leaving a stored field: start afresh
                    self.draft = FieldDraft()
            self._redraw()
            return
        f = self.station.db.run(lambda s: s.field(name))
        with self._lock:
            self.draft = FieldDraft(f.id, [tuple(p) for p in f.boundary],
                                    [[tuple(p) for p in poly] for poly in f.no_go], name=f.name)
        self.name.value, self.country.value = f.name, f.country or ""
        self.region.value, self.notes.value = f.region or "", f.notes
        self.epsg.value = f.datum.epsg
        self.easting.value, self.northing.value = f.datum.easting, f.datum.northing
        self.editing.value = "boundary"
        self._redraw()
        self.station.scene.reset_swept(np.array(f.boundary))

    def save(self) -> str | None:
        """Store the draft: a new field, or the edit of the stored field it was loaded from
        (``db`` validates everything first; a refused field or edit changes nothing).
        Returns its name, or None with the reason shown."""
        with self._lock:
            d = self.draft
            boundary, nogo = list(d.boundary), [list(p) for p in d.nogo if len(p) >= 3]
            existing = d.name
        name = self.name.value.strip()
        country = self.country.value.strip() or None
        region = self.region.value.strip() or None
        notes = self.notes.value
        try:
            datum = self.datum()
            if existing is not None:
                f = self.station.db.run(
                    lambda s: s.update_field(existing, new_name=name, datum=datum,
                                             boundary=boundary, no_go=nogo, country=country,
                                             region=region, notes=notes))
            else:
                f = self.station.db.run(
                    lambda s: s.add_field(name, datum=datum, boundary=boundary, no_go=nogo,
                                          country=country, region=region, notes=notes))
        except (ValueError, KeyError) as e:
            self.status.content = f"**Not saved:** {e}"
            return None
        with self._lock:
            self.draft.field_id, self.draft.name = f.id, f.name
        self.reload_list()
        self.select.value = f.name
        verb = "Updated" if existing is not None else "Saved"
        self.status.content = f"{verb} field **{f.name}** (#{f.id}, {len(f.boundary)} vertices)."
        self.station.scene.reset_swept(np.array(boundary))
        return f.name

    def delete(self) -> None:
        name = self.field_name
        if name is None:
            self.status.content = "Nothing to delete: select a saved field."
            return
        try:
            self.station.db.run(lambda s: s.delete_field(name))
        except (ValueError, KeyError) as e:
            self.status.content = f"**Not deleted:** {e}"
            return
        self.reload_list()
        self.new_field()
        self.status.content = f"Deleted field {name}."

    def record_mission(self, mission_id: str, robot_id: str, kind: str, params: dict) -> None:
        """Log a mission sent to a robot, linked to the field shown (alarms then get it)."""
        name = self.field_name
        self.station.db.run(lambda s: s.add_mission(mission_id, robot_id=robot_id, kind=kind,
                                                    field=name, params=params))

    def on_client_connect(self, client: viser.ClientHandle) -> None:
        b, _ = self.current_geometry()
        if b is not None:
            c = b.mean(axis=0)
            client.camera.look_at = (float(c[0]), float(c[1]), 0.0)
