"""Field boundaries imported from GeoJSON (RFC 7946) or KML files, validated before use.

The station imports the boundary (and no-go zones) of a minefield surveyed by someone else.
Every problem raises ``ValueError`` naming it (what, where) before anything is stored, so a
malformed file changes nothing.

Which polygon is which:
- GeoJSON: the Feature whose ``properties.kind`` is ``"field_boundary"`` (what
  ``db.export`` writes), else the only Polygon; features with ``kind = "no_go"`` and the
  boundary's holes are no-go zones.
- KML: the Placemark named ``field boundary`` (what ``db.export`` writes), else the only
  Polygon; Placemarks whose name starts with ``no-go`` and inner boundaries are no-go zones.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Any

from shapely.geometry import Polygon

from db.store import Field, Store
from protocol.geo import Datum

LonLat = tuple[float, float]


@dataclass(frozen=True)
class FieldGeometry:
    """An imported field: ``boundary`` and ``no_go`` rings of (lon, lat) [deg] (open rings,
    WGS84) and the ``name`` found in the file, if any."""

    boundary: tuple[LonLat, ...]
    no_go: tuple[tuple[LonLat, ...], ...]
    name: str | None = None


def _ring(coords: Any, where: str) -> tuple[LonLat, ...]:
    if not isinstance(coords, list) or len(coords) < 4:
        raise ValueError(f"{where}: a linear ring needs >= 4 positions (RFC 7946 §3.1.6), got "
                         f"{len(coords) if isinstance(coords, list) else type(coords).__name__}")
    pts: list[LonLat] = []
    for k, p in enumerate(coords):
        if (not isinstance(p, list | tuple) or len(p) not in (2, 3)
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in p)):
            raise ValueError(f"{where}[{k}]: a position is [lon, lat] or [lon, lat, alt] "
                             f"numbers, got {p!r}")
        lon, lat = float(p[0]), float(p[1])
        if not (math.isfinite(lon) and math.isfinite(lat)):
            raise ValueError(f"{where}[{k}]: non-finite coordinate {p!r}")
        if not -180.0 <= lon <= 180.0:
            raise ValueError(f"{where}[{k}]: longitude {lon} outside [-180, 180]")
        if not -90.0 <= lat <= 90.0:
            raise ValueError(f"{where}[{k}]: latitude {lat} outside [-90, 90] (lon/lat "
                             "swapped?)")
        pts.append((lon, lat))
    if pts[0] != pts[-1]:
        raise ValueError(f"{where}: ring is not closed (first position != last, RFC 7946 "
                         "§3.1.6)")
    ring = tuple(pts[:-1])
    if not Polygon(ring).is_valid or Polygon(ring).area <= 0:
        raise ValueError(f"{where}: ring is self-intersecting or has no area")
    return ring


def _polygon(geom: Any, where: str) -> list[tuple[LonLat, ...]]:
    if not isinstance(geom, dict) or geom.get("type") != "Polygon":
        raise ValueError(f"{where}: expected a Polygon geometry, got "
                         f"{geom.get('type') if isinstance(geom, dict) else type(geom).__name__}")
    rings = geom.get("coordinates")
    if not isinstance(rings, list) or not rings:
        raise ValueError(f"{where}.coordinates must be a non-empty list of rings")
    return [_ring(r, f"{where}.coordinates[{i}]") for i, r in enumerate(rings)]


def parse_geojson_field(text: str) -> FieldGeometry:
    """The field in a GeoJSON text (FeatureCollection, Feature or bare Polygon)."""
    try:
        doc = json.loads(text)
    except (json.JSONDecodeError, TypeError) as exc:
        raise ValueError(f"GeoJSON: not valid JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise ValueError(f"GeoJSON: top level must be an object, got {type(doc).__name__}")
    crs = doc.get("crs")
    if crs is not None and "CRS84" not in json.dumps(crs) and "4326" not in json.dumps(crs):
        raise ValueError(f"GeoJSON: crs member {json.dumps(crs)} is not WGS84; RFC 7946 "
                         "positions are WGS84 lon/lat")
    kind = doc.get("type")
    if kind == "FeatureCollection":
        feats = doc.get("features")
        if not isinstance(feats, list):
            raise ValueError("GeoJSON: FeatureCollection.features must be a list")
    elif kind == "Feature":
        feats = [doc]
    elif kind == "Polygon":
        feats = [{"type": "Feature", "geometry": doc, "properties": {}}]
    else:
        raise ValueError(f"GeoJSON: type must be FeatureCollection, Feature or Polygon, got "
                         f"{kind!r}")
    boundary: list[tuple[LonLat, ...]] | None = None
    unmarked: list[tuple[str, list[tuple[LonLat, ...]]]] = []
    no_go: list[tuple[LonLat, ...]] = []
    name = None
    for i, f in enumerate(feats):
        where = f"GeoJSON: features[{i}]"
        if not isinstance(f, dict) or f.get("type") != "Feature":
            raise ValueError(f"{where}: not a Feature")
        props = f.get("properties") or {}
        if not isinstance(props, dict):
            raise ValueError(f"{where}.properties must be an object or null")
        geom = f.get("geometry")
        if not isinstance(geom, dict) or geom.get("type") != "Polygon":
            continue
        rings = _polygon(geom, f"{where}.geometry")
        k = props.get("kind")
        if k == "field_boundary":
            if boundary is not None:
                raise ValueError(f"{where}: a second feature with kind field_boundary")
            boundary, name = rings, props.get("name")
        elif k == "no_go":
            no_go.extend(rings[:1])
        else:
            unmarked.append((where, rings))
    if boundary is None:
        if len(unmarked) != 1:
            raise ValueError(f"GeoJSON: {len(unmarked)} unmarked Polygons and none with "
                             "properties.kind = field_boundary; mark the boundary")
        boundary = unmarked[0][1]
    return FieldGeometry(boundary[0], tuple(boundary[1:]) + tuple(no_go),
                         name if isinstance(name, str) else None)


_KML = "{http://www.opengis.net/kml/2.2}"


def _kml_ring(elem: ET.Element | None, where: str) -> tuple[LonLat, ...]:
    c = elem.find(f".//{_KML}coordinates") if elem is not None else None
    if c is None or not (c.text or "").strip():
        raise ValueError(f"{where}: LinearRing without coordinates")
    pos: list[list[float]] = []
    for k, tok in enumerate(c.text.split()):
        parts = tok.split(",")
        try:
            vals = [float(v) for v in parts]
        except ValueError:
            raise ValueError(f"{where}: coordinate {k} {tok!r} is not lon,lat[,alt]") from None
        if len(vals) not in (2, 3):
            raise ValueError(f"{where}: coordinate {k} {tok!r} is not lon,lat[,alt]")
        pos.append(vals)
    return _ring(pos, where)


def parse_kml_field(text: str) -> FieldGeometry:
    """The field in a KML 2.2 text (see the module docstring for which Placemark)."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ValueError(f"KML: not well-formed XML: {exc}") from None
    if root.tag != f"{_KML}kml":
        raise ValueError(f"KML: root element must be {{http://www.opengis.net/kml/2.2}}kml, "
                         f"got {root.tag}")
    boundary: list[tuple[LonLat, ...]] | None = None
    unmarked: list[list[tuple[LonLat, ...]]] = []
    no_go: list[tuple[LonLat, ...]] = []
    doc_name = root.findtext(f"{_KML}Document/{_KML}name")
    for i, pm in enumerate(root.iter(f"{_KML}Placemark")):
        name = (pm.findtext(f"{_KML}name") or "").strip()
        polys = pm.findall(f".//{_KML}Polygon")
        if not polys or name == "swept area":
            continue
        where = f"KML: Placemark {i} ({name or 'unnamed'})"
        for poly in polys:
            outer = _kml_ring(poly.find(f"{_KML}outerBoundaryIs"), f"{where} outer ring")
            inner = [_kml_ring(ib, f"{where} inner ring {j}")
                     for j, ib in enumerate(poly.findall(f"{_KML}innerBoundaryIs"))]
            rings = [outer, *inner]
            if name == "field boundary":
                if boundary is not None:
                    raise ValueError(f"{where}: a second 'field boundary' Placemark")
                boundary = rings
            elif name.startswith("no-go"):
                no_go.append(outer)
            else:
                unmarked.append(rings)
    if boundary is None:
        if len(unmarked) != 1:
            raise ValueError(f"KML: {len(unmarked)} unnamed Polygons and no Placemark named "
                             "'field boundary'")
        boundary = unmarked[0]
    return FieldGeometry(boundary[0], tuple(boundary[1:]) + tuple(no_go), doc_name)


def datum_for(lon: float, lat: float) -> Datum:
    """A datum for a new field: the UTM zone containing (lon, lat), origin at that point
    (rounded down to the centimetre)."""
    zone = min(60, int((lon + 180.0) // 6.0) + 1)
    epsg = (32700 if lat < 0 else 32600) + zone
    e, n = Datum(epsg, 500_000.0, 0.0 if lat >= 0 else 10_000_000.0).latlon_to_utm(lat, lon)
    return Datum(epsg, math.floor(e * 100) / 100, math.floor(n * 100) / 100)


def import_field(store: Store, name: str, text: str, fmt: str, *, datum: Datum | None = None,
                 country: str | None = None, region: str | None = None,
                 notes: str = "") -> Field:
    """Parse ``text`` (``fmt`` "geojson" or "kml") and store it as field ``name`` in local
    metres of ``datum`` (default: ``datum_for`` the first boundary vertex). Nothing is stored
    unless the whole file is valid."""
    if fmt == "geojson":
        geo = parse_geojson_field(text)
    elif fmt == "kml":
        geo = parse_kml_field(text)
    else:
        raise ValueError(f"import format must be geojson or kml, got {fmt!r}")
    d = datum or datum_for(*geo.boundary[0])

    def local(ring: tuple[LonLat, ...]) -> list[tuple[float, float]]:
        lon, lat = zip(*ring, strict=True)
        x, y = d.latlon_to_local(list(lat), list(lon))
        return list(zip(map(float, x), map(float, y), strict=True))

    return store.add_field(name, datum=d, boundary=local(geo.boundary),
                           no_go=[local(r) for r in geo.no_go], country=country,
                           region=region, notes=notes)
