"""Fields panel: create, edit and delete minefields (stored in SQLite through ``db``).

A field has a name, country, region, datum (UTM EPSG + origin easting/northing) and notes,
a boundary polygon and no-go polygons, all in local metres. Vertices are entered by typing
local (x, y) [m] or WGS84 lat/lon [deg] (converted with the field's datum,
``protocol.geo``), by clicking on the ground (while *Pick on ground* is ticked), by dragging
them (*Drag vertices*), or by importing GeoJSON/KML (pasted or uploaded). Every refusal is
shown next to what caused it and changes nothing (``operator_ui.fieldcheck``: absurd
coordinates, a datum far away, swapped lat/lon). The draft is this console's own: another
tab never sees it until it is saved.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import viser

from operator_ui.bounds import MAX_LOCAL_M
from operator_ui.fieldcheck import (
    check_local,
    file_field_name,
    import_datum,
    latlon_to_local_checked,
)
from operator_ui.text import error_html, esc, line
from protocol.geo import THESIS_EPSG, THESIS_ORIGIN, Datum

if TYPE_CHECKING:
    from operator_ui.console import Console

NEW_FIELD = "(new field)"
TERRAIN_PAD_M = 1.0
"""Ground drawn around the field's bounding box [m]."""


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
    for i, line_ in enumerate(text.replace(";", "\n").splitlines(), start=1):
        parts = line_.replace(",", " ").split()
        if not parts:
            continue
        try:
            if len(parts) != 2:
                raise ValueError
            a, b = float(parts[0]), float(parts[1])
            if not (np.isfinite(a) and np.isfinite(b)):
                raise ValueError
        except ValueError:
            raise ValueError(f"line {i} {line_.strip()!r} is not two numbers 'a, b'") from None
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


def terrain_bounds(boundary: np.ndarray | None) -> tuple[float, float, float, float] | None:
    """What the terrain mesh covers [m]: the field's bounding box plus ``TERRAIN_PAD_M``."""
    if boundary is None:
        return None
    lo, hi = boundary.min(axis=0) - TERRAIN_PAD_M, boundary.max(axis=0) + TERRAIN_PAD_M
    return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


class FieldsPanel:
    def __init__(self, console: Console) -> None:
        self.console = console
        self.station = console.station
        self.draft = FieldDraft()
        self._lock = threading.Lock()
        self._fields_version = -1
        self._terrain_key: tuple | None = None
        self._click_cb = None
        self._drag_on = False
        self._quiet = False
        gui = console.gui
        self.select = gui.add_dropdown("Field", (NEW_FIELD,), initial_value=NEW_FIELD)
        self.name = gui.add_text("Name", "")
        self.country = gui.add_text("Country", "")
        self.region = gui.add_text("Region", "")
        # No min/max on the numbers: viser would clamp silently; ``datum()`` refuses instead.
        self.epsg = gui.add_number("Datum EPSG", THESIS_EPSG, step=1,
                                   hint="UTM zone: 326zz north, 327zz south (WGS84)")
        self.easting = gui.add_number("Origin easting [m]", THESIS_ORIGIN[0], step=0.01)
        self.northing = gui.add_number("Origin northing [m]", THESIS_ORIGIN[1], step=0.01)
        self.datum_error = gui.add_html("")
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
            self.vertex_error = gui.add_html("")
            bg = gui.add_button_group("Edit", ("Undo", "Clear", "New no-go"))
            self.pick = gui.add_checkbox("Pick on ground", False,
                                         hint="Click the ground in the 3D view to add vertices")
            self.drag = gui.add_checkbox("Drag vertices", False,
                                         hint="Move the boundary's vertices with the handles")
            self.vertices = gui.add_html("")
        with gui.add_folder("Import GeoJSON / KML", expand_by_default=False):
            self.paste = gui.add_text("Paste", "", multiline=True)
            self.import_paste = gui.add_button("Import pasted text")
            self.upload = gui.add_upload_button("Upload file", icon=viser.Icon.UPLOAD,
                                                mime_type="*/*")
        row = gui.add_button_group("Field", ("New field", "Save field", "Delete field"))
        self.status = gui.add_html("")

        @self.select.on_update
        def _(_: viser.GuiEvent) -> None:
            # viser also runs this for the station's own assignments: only the operator's
            # choice loads a field.
            if not self._quiet:
                self.load_selected()

        @self.editing.on_update
        def _(_: viser.GuiEvent) -> None:
            with self._lock:
                self.draft.editing = "nogo" if self.editing.value != "boundary" else "boundary"
            self._redraw(changed=False)

        for h in (self.epsg, self.easting, self.northing):
            h.on_update(lambda _: self._check_datum())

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

        @self.drag.on_update
        def _(_: viser.GuiEvent) -> None:
            self._drag_on = bool(self.drag.value)
            self._draw_handles()

        @self.import_paste.on_click
        def _(_: viser.GuiEvent) -> None:
            self.import_text(self.paste.value, "pasted text")

        @self.upload.on_upload
        def _(_: viser.GuiEvent) -> None:
            f = self.upload.value
            try:
                text = f.content.decode("utf-8")
            except UnicodeDecodeError:
                self._status("error", f"Import failed: {f.name} is not UTF-8 text.")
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
        self._redraw(changed=False)

    # ------------------------------------------------------------------ helpers
    def _status(self, kind: str, text: str) -> None:
        self.status.content = line(kind, esc(text))

    def datum(self) -> Datum:
        """The datum typed in the form (``ValueError`` naming the bad part)."""
        epsg = float(self.epsg.value)
        if not epsg.is_integer():
            raise ValueError(f"datum.epsg must be an integer EPSG code, got {epsg:g}")
        return Datum(int(epsg), float(self.easting.value), float(self.northing.value))

    def _check_datum(self) -> Datum | None:
        """The form's datum, or None with the refusal shown under it."""
        try:
            d = self.datum()
        except ValueError as e:
            self.datum_error.content = error_html(f"Datum refused: {e}")
            return None
        self.datum_error.content = ""
        self.console.map.datum_changed()
        return d

    def current_geometry(self) -> tuple[np.ndarray | None, list[np.ndarray]]:
        """(boundary (N, 2) or None, no-go polygons [(M, 2)]) of the draft [m]."""
        with self._lock:
            b = np.array(self.draft.boundary, float) if len(self.draft.boundary) >= 3 else None
            nogo = [np.array(p, float) for p in self.draft.nogo if len(p) >= 3]
        return b, nogo

    # ------------------------------------------------------------------ vertex entry
    def add_typed_vertex(self) -> None:
        try:
            pts = self._to_local([(float(self.vx.value), float(self.vy.value))])
        except ValueError as e:
            self.vertex_error.content = error_html(f"Vertex refused: {e}")
            return
        self.vertex_error.content = ""
        self.add_point(*pts[0])

    def _to_local(self, typed: list[tuple[float, float]]) -> list[tuple[float, float]]:
        """Typed coordinates → local metres (lat/lon converted with the form's datum);
        ``ValueError`` for anything the station cannot accept (all or nothing)."""
        if self.coords.value.startswith("lat"):
            datum = self.datum()
            pts = [latlon_to_local_checked(a, b, datum) for a, b in typed]
        else:
            pts = typed
        check_local(pts)
        return pts

    def add_typed_list(self, text: str) -> bool:
        """Append every vertex of the typed list (all or none: a bad line adds nothing)."""
        try:
            pts = self._to_local(parse_vertex_text(text))
        except ValueError as e:
            self.vertex_error.content = error_html(f"Vertices refused: {e}")
            return False
        self.vertex_error.content = ""
        with self._lock:
            self.draft.target().extend((round(x, 4), round(y, 4)) for x, y in pts)
        self._redraw()
        self._status("info", f"Added {len(pts)} vertices.")
        return True

    def add_point(self, x: float, y: float) -> None:
        with self._lock:
            self.draft.target().append((round(x, 4), round(y, 4)))
        self._redraw()

    def _set_picking(self, on: bool) -> None:
        scene = self.console.client.scene
        if on and self._click_cb is None:
            @scene.on_click()
            def _(ev: viser.SceneClickEvent) -> None:
                hit = ground_hit(ev.ray_origin, ev.ray_direction)
                if hit is not None and max(map(abs, hit)) <= MAX_LOCAL_M:
                    self.add_point(*hit)
            self._click_cb = _
        elif not on and self._click_cb is not None:
            scene.remove_click_callback(self._click_cb)
            self._click_cb = None

    def _draw_handles(self) -> None:
        """Draggable handles on the boundary's vertices while *Drag vertices* is ticked."""
        cs = self.console.scene
        for h in cs.vertex_handles:
            h.remove()
        cs.vertex_handles = []
        if not self._drag_on:
            return
        with self._lock:
            pts = list(self.draft.boundary)
        lim = ((-MAX_LOCAL_M, MAX_LOCAL_M), (-MAX_LOCAL_M, MAX_LOCAL_M), (0.0, 0.0))
        for i, (x, y) in enumerate(pts):
            h = cs.scene.add_transform_controls(
                f"/console/vertex/{i}", scale=0.35, position=(x, y, 0.01),
                active_axes=(True, True, False), disable_rotations=True,
                translation_limits=lim, depth_test=False,
            )

            def moved(handle: viser.TransformControlsHandle, i: int = i) -> None:
                x_new, y_new = float(handle.position[0]), float(handle.position[1])
                with self._lock:
                    if i < len(self.draft.boundary):
                        self.draft.boundary[i] = (round(x_new, 4), round(y_new, 4))
                self._redraw(handles=False)

            # Only the release counts: thread-pool callbacks of the drag may run out of order.
            h.on_update(lambda ev, moved=moved: moved(ev.target) if ev.phase == "end" else None)
            cs.vertex_handles.append(h)

    def move_vertex(self, i: int, x: float, y: float) -> None:
        """Move boundary vertex ``i`` to (x, y) [m] (what dragging its handle does)."""
        check_local([(x, y)])
        with self._lock:
            self.draft.boundary[i] = (round(x, 4), round(y, 4))
        self._redraw()

    def _redraw(self, changed: bool = True, handles: bool = True) -> None:
        """Draw the draft in this console's scene; ``changed``: its geometry changed, so a
        previewed plan no longer matches it."""
        with self._lock:
            b = list(self.draft.boundary)
            nogo = [list(p) for p in self.draft.nogo]
            tgt = list(self.draft.target())
        cs = self.console.scene
        cs.draw_field(np.array(b) if len(b) >= 2 else None,
                      [np.array(p) for p in nogo if len(p) >= 2])
        cs.draw_vertices(np.array(tgt) if tgt else np.zeros((0, 2)))
        pts = ", ".join(f"({x:.2f}, {y:.2f})" for x, y in b) or "no vertices"
        lines = [f"Boundary ({len(b)}): {pts}"]
        for i, p in enumerate(nogo):
            lines.append(f"No-go {i + 1} ({len(p)}): " +
                         ", ".join(f"({x:.2f}, {y:.2f})" for x, y in p))
        self.vertices.content = ('<div style="font-size:0.85em">' +
                                 "<br>".join(esc(s) for s in lines) + "</div>")
        if handles and self._drag_on:
            self._draw_handles()
        if changed:
            self.console.mission.invalidate("the field changed")

    # ------------------------------------------------------------------ import
    def import_text(self, text: str, source: str) -> bool:
        """Parse GeoJSON or KML (WGS84) into the draft, in local metres of the datum chosen
        by ``fieldcheck.import_datum`` (the form's when the field is near it, else one taken
        from the file, with a warning). On any error show it and change nothing (neither the
        draft, the form nor the database)."""
        from db.imports import parse_geojson_field, parse_kml_field

        with self._lock:
            stored = self.draft.name is not None
        try:
            form = self.datum()
            if not text.strip():
                raise ValueError("the text is empty")
            parse = parse_kml_field if text.lstrip().startswith("<") else parse_geojson_field
            geo = parse(text)
            choice = import_datum(form, geo.boundary, keep=stored)
            datum = choice.datum

            def local(ring: tuple[tuple[float, float], ...]) -> list[tuple[float, float]]:
                lon, lat = zip(*ring, strict=True)
                x, y = datum.latlon_to_local(list(lat), list(lon))
                return [(round(float(a), 4), round(float(b), 4)) for a, b in zip(x, y,
                                                                               strict=True)]

            boundary = local(geo.boundary)
            nogo = [local(r) for r in geo.no_go]
            check_local(boundary, "boundary vertex")
            for r in nogo:
                check_local(r, "no-go vertex")
        except ValueError as e:
            self._status("error", f"Import failed ({source}): {e} Nothing was changed.")
            return False
        with self._lock:
            self.draft.boundary = boundary
            self.draft.nogo = nogo
            self.draft.editing = "boundary"
        name = file_field_name(text, geo.name)
        notes = []
        if datum != form:
            self.epsg.value = datum.epsg
            self.easting.value, self.northing.value = datum.easting, datum.northing
            self._check_datum()
        if name and not stored:
            self.name.value = name
        elif name:
            notes.append(f"the file names it {name!r}; the stored name is kept")
        self.editing.value = "boundary"
        self._redraw()
        msg = (f"Imported {len(boundary)} boundary vertices and {len(nogo)} no-go polygons "
               f"from {source}" + (f" as {name!r}" if name and not stored else "") +
               "; press Save field to store it." + (" " + "; ".join(notes) if notes else ""))
        if choice.warning:
            self.status.content = line("warn", esc(choice.warning)) + line("info", esc(msg))
        else:
            self._status("ok", msg)
        self.console.map.fit_field()
        return True

    # ------------------------------------------------------------------ database
    def reload_list(self) -> None:
        fields = self.station.db.run(lambda s: s.fields())
        self._names = [f.name for f in fields]
        self._fields_version = self.station.fields_version
        current = self.select.value
        self._quiet = True
        try:
            self.select.options = (NEW_FIELD, *self._names)
            self.select.value = current if current in self._names else NEW_FIELD
        finally:
            self._quiet = False

    def _show_selected(self, name: str) -> None:
        """Show ``name`` in the Field list without loading it (it is the draft already)."""
        self._quiet = True
        try:
            self.select.value = name
        finally:
            self._quiet = False

    def _fields_changed(self) -> None:
        """Tell every console the stored fields changed (each reloads its own list)."""
        self.station.fields_version += 1
        self.reload_list()

    @property
    def field_name(self) -> str | None:
        """Name of the saved field being shown, or None for a new, unsaved one."""
        with self._lock:
            return self.draft.name

    def new_field(self) -> None:
        """Clear this console's form for a new field (nothing stored is changed, no other
        console is touched)."""
        with self._lock:
            self.draft = FieldDraft()
        for h in (self.name, self.country, self.region, self.notes, self.vertex_text):
            h.value = ""
        self.editing.value = "boundary"
        self._show_selected(NEW_FIELD)
        # Said after the form is cleared: what the operator types from now on stays.
        self._status("info", "New field: type its name, then add its vertices.")
        self.vertex_error.content = ""
        self._redraw()

    def load_selected(self) -> None:
        name = self.select.value
        if name == NEW_FIELD or name not in self._names:
            with self._lock:
                leaving = self.draft.name is not None
                if leaving:  # leaving a stored field: start afresh
                    self.draft = FieldDraft()
            self._redraw(changed=leaving)
            return
        with self._lock:
            if self.draft.name == name:
                return
        try:
            f = self.station.db.run(lambda s: s.field(name))
        except KeyError:
            self._status("error", f"Field {name!r} is gone (deleted in another console).")
            self.reload_list()
            return
        with self._lock:
            self.draft = FieldDraft(f.id, [tuple(p) for p in f.boundary],
                                    [[tuple(p) for p in poly] for poly in f.no_go], name=f.name)
        self.name.value, self.country.value = f.name, f.country or ""
        self.region.value, self.notes.value = f.region or "", f.notes
        self.epsg.value = f.datum.epsg
        self.easting.value, self.northing.value = f.datum.easting, f.datum.northing
        self._check_datum()
        self.editing.value = "boundary"
        self._redraw()
        self.console.map.fit_field()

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
            check_local(boundary, "boundary vertex")
            for p in nogo:
                check_local(p, "no-go vertex")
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
            self._status("error", f"Not saved: {e}")
            return None
        with self._lock:
            self.draft.field_id, self.draft.name = f.id, f.name
        self._fields_changed()
        self._show_selected(f.name)
        verb = "Updated" if existing is not None else "Saved"
        self._status("ok", f"{verb} field {f.name} (#{f.id}, {len(f.boundary)} vertices).")
        return f.name

    def delete(self) -> None:
        name = self.field_name
        if name is None:
            self._status("info", "Nothing to delete: select a saved field.")
            return
        try:
            self.station.db.run(lambda s: s.delete_field(name))
        except (ValueError, KeyError) as e:
            self._status("error", f"Not deleted: {e}")
            return
        self._fields_changed()
        self.new_field()
        self._status("ok", f"Deleted field {name}.")

    def record_mission(self, mission_id: str, robot_id: str, kind: str, params: dict) -> None:
        """Log a mission sent to a robot, linked to the field shown (alarms then get it)."""
        name = self.field_name
        self.station.db.run(lambda s: s.add_mission(mission_id, robot_id=robot_id, kind=kind,
                                                    field=name, params=params))

    # ------------------------------------------------------------------ refresh
    def robot_selected(self) -> None:
        self._terrain_key = None

    def refresh(self) -> None:
        if self.station.fields_version != self._fields_version:
            self.reload_list()
        b, _ = self.current_geometry()
        key = (self.console.selected, terrain_bounds(b))
        if key[1] is not None and key != self._terrain_key:
            rep = self.station.terrain(*key)
            if rep is not None:
                self._terrain_key = key
                self.console.scene.draw_terrain(*self.station.terrain_mesh(rep))
