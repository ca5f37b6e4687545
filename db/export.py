"""Exports for deminer teams: GeoJSON, KML, CSV and GPX of a field's alarms (issue 8).

Every format carries each alarm's id, WGS84 lat/lon, UTM zone/easting/northing, σ, time
(ISO 8601 UTC), status, robot and mission, plus the field boundary, its no-go zones and the
ground the detector swept.

- GeoJSON follows RFC 7946: WGS84 positions in [longitude, latitude] order, no ``crs``
  member, polygon exterior rings counter-clockwise and holes clockwise (right-hand rule),
  rings closed. Coordinates keep 9 decimals (≈ 0.1 mm), not RFC 7946's suggested 6
  (≈ 0.1 m): a deminer needs centimetres.
- KML 2.2 (Google Earth, many field tablets); GPX 1.1 waypoints for handheld GPS units, the
  boundary as a track; CSV for spreadsheets and GIS import.

Geodesy through ``protocol.geo.Datum`` (local ↔ UTM ↔ WGS84 with pyproj).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable
from dataclasses import dataclass
from xml.sax.saxutils import escape, quoteattr

import msgspec
import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from db.store import Field, Store
from protocol.geo import Datum

Progress = Callable[[int, int], None]
"""progress(done, total) callback for long exports."""

FORMATS = ("geojson", "kml", "csv", "gpx", "png", "pdf")
COORD_DECIMALS = 9

CSV_COLUMNS = ("id", "lat", "lon", "utm_zone", "easting", "northing", "sigma_m", "time_utc",
               "status", "robot_id", "mission_id", "seq", "signal", "fix_quality", "hdop",
               "x_local", "y_local")


def utm_zone_label(datum: Datum) -> str:
    """UTM zone as deminers write it: number + hemisphere, e.g. ``"30N"`` for EPSG 32630."""
    return f"{datum.zone}{'S' if datum.south else 'N'}"


def iso_times(t: np.ndarray) -> np.ndarray:
    """ISO 8601 UTC strings (millisecond resolution, ``Z`` suffix) of POSIX times [s]."""
    ms = np.round(np.asarray(t, dtype=float) * 1000.0).astype("int64").astype("datetime64[ms]")
    return np.char.add(np.datetime_as_string(ms, unit="ms"), "Z")


@dataclass(frozen=True)
class ExportData:
    """Everything an export writes, already converted. Alarm arrays are (N,): ``lat``,
    ``lon`` [deg], ``easting``, ``northing`` [m] in the field's UTM zone; ``columns`` the
    stored alarm columns (``Store.alarm_table``). Polygons as lists of (lon, lat) rings,
    exterior counter-clockwise: ``boundary``, ``no_go``, ``swept`` (list of polygons, each a
    list of rings: exterior then holes)."""

    field: Field
    zone: str
    columns: dict[str, np.ndarray]
    lat: np.ndarray
    lon: np.ndarray
    easting: np.ndarray
    northing: np.ndarray
    times: np.ndarray
    boundary: list[tuple[float, float]]
    no_go: list[list[tuple[float, float]]]
    swept: list[list[list[tuple[float, float]]]]
    swept_local: shapely.Geometry | None

    @property
    def n(self) -> int:
        return len(self.lat)


def _ring_lonlat(datum: Datum, ring: np.ndarray, ccw: bool) -> list[tuple[float, float]]:
    """A closed ring of local points (M, 2) → [(lon, lat), ...] with the wanted orientation."""
    ring = np.asarray(ring, dtype=float)
    if not np.allclose(ring[0], ring[-1]):
        ring = np.vstack([ring, ring[:1]])
    lat, lon = datum.local_to_latlon(ring[:, 0], ring[:, 1])
    lon, lat = np.round(lon, COORD_DECIMALS), np.round(lat, COORD_DECIMALS)
    # Shoelace in lon/lat: orientation is decided in the output coordinates themselves.
    area2 = float(np.dot(lon[:-1], lat[1:]) - np.dot(lon[1:], lat[:-1]))
    if (area2 > 0) != ccw:
        lon, lat = lon[::-1], lat[::-1]
    return list(zip(lon.tolist(), lat.tolist(), strict=True))


def collect(store: Store, field_name: str) -> ExportData:
    """Read and convert everything ``field_name``'s exports need."""
    f = store.field(field_name)
    cols = store.alarm_table(field_name)
    n = len(cols["id"])
    lat = np.empty(n)
    lon = np.empty(n)
    if n:
        # Each alarm is converted with the datum the robot reported it in (normally the
        # field's); alarms without one use the field's datum.
        key = np.stack([np.nan_to_num(cols["datum_epsg"], nan=-1.0),
                        np.nan_to_num(cols["datum_easting"]),
                        np.nan_to_num(cols["datum_northing"])], axis=1)
        uniq, inv = np.unique(key, axis=0, return_inverse=True)
        for k, (epsg, e, nn) in enumerate(uniq):
            d = f.datum if epsg < 0 else Datum(int(epsg), float(e), float(nn))
            sel = inv.reshape(-1) == k
            la, lo = d.local_to_latlon(cols["x"][sel], cols["y"][sel])
            lat[sel], lon[sel] = la, lo
    lat = np.round(lat, COORD_DECIMALS)
    lon = np.round(lon, COORD_DECIMALS)
    if n:
        east, north = f.datum.latlon_to_utm(lat, lon)
    else:
        east, north = np.empty(0), np.empty(0)
    swept_polys = [Polygon(p) for p in store.swept_areas(field_name)]
    swept_local = shapely.union_all(swept_polys) if swept_polys else None
    swept: list[list[list[tuple[float, float]]]] = []
    if swept_local is not None and not swept_local.is_empty:
        geoms = getattr(swept_local, "geoms", [swept_local])
        for g in geoms:
            if g.geom_type != "Polygon" or g.area <= 0:
                continue
            g = orient(g, 1.0)
            rings = [_ring_lonlat(f.datum, np.asarray(g.exterior.coords), True)]
            rings += [_ring_lonlat(f.datum, np.asarray(r.coords), False) for r in g.interiors]
            swept.append(rings)
    return ExportData(
        field=f, zone=utm_zone_label(f.datum), columns=cols, lat=lat, lon=lon,
        easting=np.asarray(east, dtype=float), northing=np.asarray(north, dtype=float),
        times=iso_times(cols["t"]) if n else np.empty(0, dtype=str),
        boundary=_ring_lonlat(f.datum, np.asarray(f.boundary), True),
        no_go=[_ring_lonlat(f.datum, np.asarray(p), True) for p in f.no_go],
        swept=swept, swept_local=swept_local,
    )


def _chunks(n: int, progress: Progress | None, size: int = 10_000):
    for i in range(0, max(n, 1), size):
        yield i, min(n, i + size)
        if progress is not None:
            progress(min(n, i + size), n)


def _rounded(a: np.ndarray, nd: int) -> list[float | None]:
    """``a`` rounded to ``nd`` decimals as a list, NaN (SQL NULL) as None."""
    vals = np.round(a, nd).tolist()
    if np.isnan(a).any():
        return [None if v != v else v for v in vals]
    return vals


_PROPERTY_KEYS = ("kind", "id", "robot_id", "mission_id", "seq", "time", "status", "sigma_m",
                  "signal", "fix_quality", "hdop", "utm_zone", "easting", "northing", "lat",
                  "lon")


def _alarm_properties(d: ExportData, i0: int, i1: int) -> list[dict]:
    """The properties of alarms i0..i1 (same keys in every format), built column-wise."""
    c = d.columns
    n = i1 - i0
    cols = (
        ["alarm"] * n, c["id"][i0:i1].tolist(), c["robot_id"][i0:i1].tolist(),
        c["mission_id"][i0:i1].tolist(), c["seq"][i0:i1].astype(int).tolist(),
        d.times[i0:i1].tolist(), c["status"][i0:i1].tolist(),
        _rounded(c["sigma_m"][i0:i1], 4), _rounded(c["signal"][i0:i1], 3),
        c["fix_quality"][i0:i1].astype(int).tolist(), _rounded(c["hdop"][i0:i1], 2),
        [d.zone] * n, _rounded(d.easting[i0:i1], 4), _rounded(d.northing[i0:i1], 4),
        d.lat[i0:i1].tolist(), d.lon[i0:i1].tolist(),
    )
    return [dict(zip(_PROPERTY_KEYS, row, strict=True)) for row in zip(*cols, strict=True)]


def to_geojson(d: ExportData, progress: Progress | None = None) -> str:
    """RFC 7946 FeatureCollection: the field boundary (Polygon), its no-go zones (Polygon),
    the swept area (MultiPolygon) and one Point per alarm."""
    f = d.field
    feats: list[dict] = [{
        "type": "Feature",
        "geometry": {"type": "Polygon", "coordinates": [d.boundary]},
        "properties": {"kind": "field_boundary", "name": f.name, "country": f.country,
                       "region": f.region, "utm_zone": d.zone, "datum_epsg": f.datum.epsg,
                       "notes": f.notes},
    }]
    for i, ring in enumerate(d.no_go):
        feats.append({"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [ring]},
                      "properties": {"kind": "no_go", "index": i, "field": f.name}})
    if d.swept:
        feats.append({"type": "Feature",
                      "geometry": {"type": "MultiPolygon", "coordinates": d.swept},
                      "properties": {"kind": "swept_area", "field": f.name}})
    for i0, i1 in _chunks(d.n, progress):
        feats.extend(
            {"type": "Feature", "id": p["id"],
             "geometry": {"type": "Point", "coordinates": [p["lon"], p["lat"]]},
             "properties": p}
            for p in _alarm_properties(d, i0, i1)
        )
    return msgspec.json.encode({"type": "FeatureCollection", "features": feats}).decode()


def to_csv(d: ExportData, progress: Progress | None = None) -> str:
    """One row per alarm, columns ``CSV_COLUMNS`` (lat/lon [deg], easting/northing [m])."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    c = d.columns
    for i0, i1 in _chunks(d.n, progress):
        lat = [f"{v:.9f}" for v in d.lat[i0:i1].tolist()]
        lon = [f"{v:.9f}" for v in d.lon[i0:i1].tolist()]
        east = [f"{v:.4f}" for v in d.easting[i0:i1].tolist()]
        north = [f"{v:.4f}" for v in d.northing[i0:i1].tolist()]
        for k, i in enumerate(range(i0, i1)):
            hdop = c["hdop"][i]
            w.writerow((
                c["id"][i], lat[k], lon[k], d.zone, east[k], north[k],
                f"{c['sigma_m'][i]:.4f}", d.times[i], c["status"][i], c["robot_id"][i],
                c["mission_id"][i] or "", int(c["seq"][i]), f"{c['signal'][i]:.3f}",
                int(c["fix_quality"][i]), "" if hdop != hdop else f"{hdop:.2f}",
                f"{c['x'][i]:.4f}", f"{c['y'][i]:.4f}",
            ))
    return buf.getvalue()


def _describe(d: ExportData, i: int) -> str:
    c = d.columns
    return (f"status {c['status'][i]}; sigma {c['sigma_m'][i]:.3f} m; UTM {d.zone} "
            f"E {d.easting[i]:.3f} N {d.northing[i]:.3f}; {d.times[i]}; robot "
            f"{c['robot_id'][i]}; mission {c['mission_id'][i] or '-'}")


def to_kml(d: ExportData, progress: Progress | None = None) -> str:
    """KML 2.2 document: boundary and no-go zones as Polygons, the swept area, one Point
    Placemark per alarm with the same fields as ExtendedData."""
    f = d.field

    def coords(ring: list[tuple[float, float]]) -> str:
        return " ".join(f"{lo:.9f},{la:.9f},0" for lo, la in ring)

    def polygon(rings: list[list[tuple[float, float]]]) -> str:
        s = (f"<Polygon><outerBoundaryIs><LinearRing><coordinates>{coords(rings[0])}"
             "</coordinates></LinearRing></outerBoundaryIs>")
        for r in rings[1:]:
            s += (f"<innerBoundaryIs><LinearRing><coordinates>{coords(r)}</coordinates>"
                  "</LinearRing></innerBoundaryIs>")
        return s + "</Polygon>"

    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           '<kml xmlns="http://www.opengis.net/kml/2.2"><Document>',
           f"<name>{escape(f.name)}</name>",
           '<Style id="alarm"><IconStyle><color>ff0000ff</color></IconStyle></Style>',
           '<Style id="boundary"><LineStyle><color>ff00ffff</color><width>2</width></LineStyle>'
           '<PolyStyle><fill>0</fill></PolyStyle></Style>',
           '<Style id="nogo"><PolyStyle><color>7f0000ff</color></PolyStyle></Style>',
           '<Style id="swept"><PolyStyle><color>4000ff00</color></PolyStyle></Style>',
           f"<Placemark><name>field boundary</name><styleUrl>#boundary</styleUrl>"
           f"{polygon([d.boundary])}</Placemark>"]
    for i, ring in enumerate(d.no_go):
        out.append(f"<Placemark><name>no-go {i}</name><styleUrl>#nogo</styleUrl>"
                   f"{polygon([ring])}</Placemark>")
    if d.swept:
        parts = "".join(polygon(rings) for rings in d.swept)
        out.append(f"<Placemark><name>swept area</name><styleUrl>#swept</styleUrl>"
                   f"<MultiGeometry>{parts}</MultiGeometry></Placemark>")
    out.append("<Folder><name>alarms</name>")
    for i0, i1 in _chunks(d.n, progress):
        for i, p in enumerate(_alarm_properties(d, i0, i1), start=i0):
            data = "".join(f'<Data name={quoteattr(k)}><value>{escape(str(v))}</value></Data>'
                           for k, v in p.items() if v is not None)
            out.append(
                f"<Placemark id={quoteattr(p['id'])}><name>{escape(p['id'])}</name>"
                f"<description>{escape(_describe(d, i))}</description>"
                f"<TimeStamp><when>{p['time']}</when></TimeStamp><styleUrl>#alarm</styleUrl>"
                f"<ExtendedData>{data}</ExtendedData>"
                f"<Point><coordinates>{p['lon']:.9f},{p['lat']:.9f},0</coordinates></Point>"
                "</Placemark>"
            )
    out.append("</Folder></Document></kml>")
    return "\n".join(out) + "\n"


def to_gpx(d: ExportData, progress: Progress | None = None) -> str:
    """GPX 1.1: one waypoint per alarm (name = id, symbol "Danger Area"), the boundary and
    no-go zones as tracks — what a handheld GPS unit loads."""
    f = d.field
    c = d.columns
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           '<gpx version="1.1" creator="DYLEMA" xmlns="http://www.topografix.com/GPX/1/1">',
           f"<metadata><name>{escape(f.name)}</name>"
           f"<desc>{escape(f'UTM {d.zone}, EPSG {f.datum.epsg}; {d.n} alarms')}</desc>"
           "</metadata>"]
    for i0, i1 in _chunks(d.n, progress):
        for i in range(i0, i1):
            out.append(
                f'<wpt lat="{d.lat[i]:.9f}" lon="{d.lon[i]:.9f}"><time>{d.times[i]}</time>'
                f"<name>{escape(c['id'][i])}</name>"
                f"<cmt>{escape(c['status'][i])}</cmt><desc>{escape(_describe(d, i))}</desc>"
                f"<sym>Danger Area</sym><type>alarm</type></wpt>"
            )
    for name, ring in [("field boundary", d.boundary)] + [
        (f"no-go {i}", r) for i, r in enumerate(d.no_go)
    ]:
        pts = "".join(f'<trkpt lat="{la:.9f}" lon="{lo:.9f}"/>' for lo, la in ring)
        out.append(f"<trk><name>{escape(name)}</name><trkseg>{pts}</trkseg></trk>")
    out.append("</gpx>")
    return "\n".join(out) + "\n"


TEXT_EXPORTERS: dict[str, Callable[[ExportData, Progress | None], str]] = {
    "geojson": to_geojson, "kml": to_kml, "csv": to_csv, "gpx": to_gpx,
}


def export_field(store: Store, field_name: str, fmt: str, out_path: str,
                 progress: Progress | None = None) -> int:
    """Write ``field_name``'s export in ``fmt`` (one of ``FORMATS``) to ``out_path``.
    Returns the number of alarms written. The file is written whole or not at all (written
    to a temporary name, then renamed)."""
    import os

    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
    data = collect(store, field_name)
    tmp = f"{out_path}.part"
    try:
        if fmt in TEXT_EXPORTERS:
            text = TEXT_EXPORTERS[fmt](data, progress)
            with open(tmp, "w", encoding="utf-8", newline="") as fh:
                fh.write(text)
        else:
            from db.printable import render_map

            render_map(data, tmp, fmt=fmt, progress=progress)
        os.replace(tmp, out_path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return data.n
