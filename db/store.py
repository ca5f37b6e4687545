"""The station database (SPEC §5 "alarm database"; DESIGN "Alarms are never lost").

SQLite in WAL mode with ``synchronous=FULL``: when ``insert_alarm`` returns, the alarm is on
disk and survives the station process being killed. Alarms are stored idempotently by id
(``"<robot_id>-<seq>"``): replaying a robot's outbox stores each alarm exactly once. The
schema is versioned with ``PRAGMA user_version``; ``schema.sql`` is version 1 and every
``migrate_NNN_*.sql`` takes the file to version NNN, each in one transaction.

Positions are local metres of the field's datum (x east, y north); times POSIX seconds (UTC).
"""

from __future__ import annotations

import json
import math
import re
import sqlite3
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, fields
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
from shapely.geometry import Polygon

from protocol.geo import Datum

_DIR = Path(__file__).resolve().parent


def migrations() -> list[tuple[int, str, str]]:
    """(version, file name, SQL) of every schema version, in order: 1 = ``schema.sql``."""
    out = [(1, "schema.sql", (_DIR / "schema.sql").read_text())]
    for path in sorted(_DIR.glob("migrate_*.sql")):
        m = re.match(r"migrate_(\d+)_", path.name)
        if not m:
            continue
        out.append((int(m.group(1)), path.name, path.read_text()))
    versions = [v for v, _, _ in out]
    if versions != list(range(1, len(out) + 1)):
        raise RuntimeError(f"db migrations must be numbered 1..N without gaps, got {versions}")
    return out


SCHEMA_VERSION = len(migrations())
"""The schema version this code writes."""


class AlarmStatus(StrEnum):
    """Where an alarm stands with the deminer team."""

    UNCONFIRMED = "unconfirmed"
    """Reported by a robot, not yet checked (every alarm starts here)."""
    CONFIRMED = "confirmed"
    """A deminer found an object there."""
    FALSE_ALARM = "false_alarm"
    """Checked: no hazard (clutter, noise)."""
    CLEARED = "cleared"
    """The object was removed or destroyed."""


ALLOWED_TRANSITIONS: dict[AlarmStatus, frozenset[AlarmStatus]] = {
    AlarmStatus.UNCONFIRMED: frozenset({AlarmStatus.CONFIRMED, AlarmStatus.FALSE_ALARM}),
    AlarmStatus.CONFIRMED: frozenset({AlarmStatus.CLEARED, AlarmStatus.FALSE_ALARM}),
    AlarmStatus.FALSE_ALARM: frozenset({AlarmStatus.UNCONFIRMED}),
    AlarmStatus.CLEARED: frozenset(),
}
"""Status changes a deminer may record; a reopened false alarm goes back to unconfirmed."""


@dataclass(frozen=True)
class Country:
    id: int
    name: str
    iso2: str | None


@dataclass(frozen=True)
class Region:
    id: int
    country_id: int
    name: str


@dataclass(frozen=True)
class Field:
    """A minefield: ``boundary`` [(x, y), ...] and ``no_go`` polygons in local metres of
    ``datum`` (UTM zone EPSG + origin easting/northing)."""

    id: int
    name: str
    country: str | None
    region: str | None
    datum: Datum
    boundary: tuple[tuple[float, float], ...]
    no_go: tuple[tuple[tuple[float, float], ...], ...]
    notes: str
    created_t: float


@dataclass(frozen=True)
class Mission:
    id: str
    field_id: int | None
    robot_id: str
    kind: str
    state: str
    started_t: float | None
    ended_t: float | None
    params: dict[str, Any]


@dataclass(frozen=True)
class AlarmIn:
    """An alarm as a robot reports it (the fields of ``protocol.messages.Alarm``; the datum
    flattened). ``t`` [s] POSIX; ``x``, ``y`` [m] local; ``sigma_m`` [m]."""

    id: str
    seq: int
    t: float
    robot_id: str
    mission_id: str | None
    x: float
    y: float
    sigma_m: float
    signal: float
    fix_quality: int
    hdop: float | None = None
    datum_epsg: int | None = None
    datum_easting: float | None = None
    datum_northing: float | None = None

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        if not isinstance(self.id, str) or self.id != f"{self.robot_id}-{self.seq}":
            raise ValueError(f"alarm id must be '<robot_id>-<seq>' = "
                             f"'{self.robot_id}-{self.seq}', got {self.id!r}")
        if not isinstance(self.seq, int) or self.seq < 1:
            raise ValueError(f"alarm {self.id}: seq must be an integer >= 1, got {self.seq!r}")
        for name in ("t", "x", "y", "sigma_m", "signal"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"alarm {self.id}: {name} must be a finite number, got {v!r}")
        if self.sigma_m < 0:
            raise ValueError(f"alarm {self.id}: sigma_m must be >= 0, got {self.sigma_m}")
        if not isinstance(self.fix_quality, int) or not 0 <= self.fix_quality <= 9:
            raise ValueError(f"alarm {self.id}: fix_quality must be 0..9, got "
                             f"{self.fix_quality!r}")
        if self.datum_epsg is not None:
            Datum(int(self.datum_epsg), float(self.datum_easting or 0.0),
                  float(self.datum_northing or 0.0))

    @classmethod
    def from_message(cls, msg: Any) -> AlarmIn:
        """From a ``protocol.messages.Alarm`` (or any object / dict with its fields)."""
        get = msg.get if isinstance(msg, dict) else (lambda k, d=None: getattr(msg, k, d))
        datum = get("datum", None)
        dget = (datum.get if isinstance(datum, dict)
                else (lambda k, d=None: getattr(datum, k, d)))
        try:
            return cls(
                id=get("id"), seq=get("seq"), t=get("t"), robot_id=get("robot_id"),
                mission_id=get("mission_id", None), x=get("x"), y=get("y"),
                sigma_m=get("sigma_m"), signal=get("signal"),
                fix_quality=get("fix_quality"), hdop=get("hdop", None),
                datum_epsg=dget("epsg") if datum is not None else None,
                datum_easting=dget("easting") if datum is not None else None,
                datum_northing=dget("northing") if datum is not None else None,
            )
        except TypeError as exc:
            raise ValueError(f"alarm: {exc}") from None


@dataclass(frozen=True)
class AlarmRow(AlarmIn):
    """A stored alarm: the reported fields plus the station's."""

    field_id: int | None = None
    status: AlarmStatus = AlarmStatus.UNCONFIRMED
    received_t: float = 0.0


@dataclass(frozen=True)
class StatusChange:
    alarm_id: str
    t: float
    status: AlarmStatus
    note: str
    author: str


@dataclass(frozen=True)
class Event:
    id: int
    t: float
    robot_id: str | None
    mission_id: str | None
    level: str
    code: str
    text: str


_ALARM_IN_COLS = [f.name for f in fields(AlarmIn)]
_ALARM_COLS = _ALARM_IN_COLS + ["field_id", "status", "received_t"]


def _polygon_xy(coords: Any, what: str) -> tuple[tuple[float, float], ...]:
    """Validated polygon vertices (open ring, CCW) from [[x, y], ...]."""
    try:
        arr = np.asarray(coords, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a list of [x, y] numbers") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{what} must be a list of [x, y] pairs, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} has non-finite coordinates")
    if len(arr) > 1 and np.allclose(arr[0], arr[-1]):
        arr = arr[:-1]
    if len(arr) < 3:
        raise ValueError(f"{what} needs at least 3 distinct vertices, got {len(arr)}")
    poly = Polygon(arr)
    if not poly.is_valid or poly.area <= 0:
        raise ValueError(f"{what} is not a simple polygon (self-intersecting or zero area)")
    if not poly.exterior.is_ccw:
        arr = arr[::-1]
    return tuple((float(x), float(y)) for x, y in arr)


class Store:
    """The station database at ``path`` (created and migrated on open).

    Not thread-safe: one ``Store`` per thread (SQLite WAL allows one writer and many
    readers across processes)."""

    def __init__(self, path: str | Path, *, timeout_s: float = 10.0) -> None:
        self.path = str(path)
        self._db = sqlite3.connect(self.path, timeout=timeout_s, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute("PRAGMA foreign_keys=ON")
        self.migrate()

    # ------------------------------------------------------------------ schema
    @property
    def schema_version(self) -> int:
        return int(self._db.execute("PRAGMA user_version").fetchone()[0])

    def migrate(self, target: int | None = None) -> int:
        """Apply the pending migrations up to ``target`` (default: latest), each in its own
        transaction. Returns the resulting version. A file newer than this code is refused."""
        target = SCHEMA_VERSION if target is None else target
        have = self.schema_version
        if have > SCHEMA_VERSION:
            raise RuntimeError(f"{self.path}: schema version {have} is newer than this "
                               f"program's {SCHEMA_VERSION}; upgrade DYLEMA")
        for version, name, sql in migrations():
            if have < version <= target:
                try:
                    self._db.executescript(
                        f"BEGIN IMMEDIATE;\n{sql}\nPRAGMA user_version = {version};\nCOMMIT;"
                    )
                except sqlite3.Error as exc:
                    if self._db.in_transaction:
                        self._db.execute("ROLLBACK")
                    raise RuntimeError(f"{self.path}: migration {name} failed: {exc}") from exc
        return self.schema_version

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ places
    def add_country(self, name: str, iso2: str | None = None) -> Country:
        """The country ``name`` (created if new)."""
        if not name or not name.strip():
            raise ValueError("country name must not be empty")
        self._db.execute("INSERT OR IGNORE INTO countries (name, iso2) VALUES (?, ?)",
                         (name, iso2))
        row = self._db.execute("SELECT id, name, iso2 FROM countries WHERE name = ?",
                               (name,)).fetchone()
        return Country(*row)

    def add_region(self, country: str, name: str) -> Region:
        """The region ``name`` of ``country`` (both created if new)."""
        if not name or not name.strip():
            raise ValueError("region name must not be empty")
        c = self.add_country(country)
        self._db.execute("INSERT OR IGNORE INTO regions (country_id, name) VALUES (?, ?)",
                         (c.id, name))
        row = self._db.execute("SELECT id, country_id, name FROM regions WHERE country_id = ? "
                               "AND name = ?", (c.id, name)).fetchone()
        return Region(*row)

    def add_field(
        self,
        name: str,
        *,
        datum: Datum,
        boundary: Sequence[Sequence[float]],
        no_go: Sequence[Sequence[Sequence[float]]] = (),
        country: str | None = None,
        region: str | None = None,
        notes: str = "",
        t: float | None = None,
    ) -> Field:
        """Create field ``name``. ``boundary`` and each ``no_go`` polygon [[x, y], ...] in
        local metres of ``datum``; stored counter-clockwise. Everything is validated before
        anything is written: a bad field changes nothing."""
        if not name or not name.strip():
            raise ValueError("field name must not be empty")
        datum.validate()
        b = _polygon_xy(boundary, f"field {name!r} boundary")
        ng = tuple(_polygon_xy(p, f"field {name!r} no_go[{i}]") for i, p in enumerate(no_go))
        if region is not None and country is None:
            raise ValueError(f"field {name!r}: a region needs its country")
        if self._db.execute("SELECT 1 FROM fields WHERE name = ?", (name,)).fetchone():
            raise ValueError(f"field {name!r} already exists")
        self._db.execute("BEGIN IMMEDIATE")
        try:
            cid = self.add_country(country).id if country else None
            rid = self.add_region(country, region).id if (country and region) else None
            self._db.execute(
                "INSERT INTO fields (name, country_id, region_id, datum_epsg, origin_easting, "
                "origin_northing, boundary_json, nogo_json, notes, created_t) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (name, cid, rid, int(datum.epsg), float(datum.easting), float(datum.northing),
                 json.dumps(b), json.dumps(ng), notes, time.time() if t is None else t),
            )
            self._db.execute("COMMIT")
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        return self.field(name)

    _FIELD_SQL = (
        "SELECT f.id, f.name, c.name, r.name, f.datum_epsg, f.origin_easting, "
        "f.origin_northing, f.boundary_json, f.nogo_json, f.notes, f.created_t FROM fields f "
        "LEFT JOIN countries c ON c.id = f.country_id LEFT JOIN regions r ON r.id = f.region_id"
    )

    @staticmethod
    def _field(row: tuple) -> Field:
        fid, name, country, region, epsg, e, n, bj, nj, notes, ct = row
        return Field(
            fid, name, country, region, Datum(int(epsg), float(e), float(n)),
            tuple(tuple(p) for p in json.loads(bj)),
            tuple(tuple(tuple(p) for p in poly) for poly in json.loads(nj)), notes, ct,
        )

    def field(self, name: str) -> Field:
        """The field called ``name``; KeyError naming it if there is none."""
        row = self._db.execute(self._FIELD_SQL + " WHERE f.name = ?", (name,)).fetchone()
        if row is None:
            raise KeyError(f"no field named {name!r}")
        return self._field(row)

    def fields(self, country: str | None = None, region: str | None = None) -> list[Field]:
        """Fields, optionally of one country / region ("every field of a given country")."""
        sql, args = self._FIELD_SQL + " WHERE 1", []
        if country is not None:
            sql += " AND c.name = ?"
            args.append(country)
        if region is not None:
            sql += " AND r.name = ?"
            args.append(region)
        return [self._field(r) for r in self._db.execute(sql + " ORDER BY f.name", args)]

    _FIELD_CHANGES = ("new_name", "datum", "boundary", "no_go", "country", "region", "notes")

    def update_field(self, name: str, **changes: Any) -> Field:
        """Change field ``name``: any of ``new_name``, ``datum``, ``boundary``, ``no_go``,
        ``country``, ``region`` (None clears them), ``notes``; the others keep their values.
        Validated like ``add_field`` before anything is written (a bad edit changes nothing).
        A datum change is refused once alarms refer to the field: their local positions are
        in the old datum. ``KeyError`` if there is no such field, ``ValueError`` naming the
        problem otherwise."""
        unknown = sorted(set(changes) - set(self._FIELD_CHANGES))
        if unknown:
            raise ValueError(f"update_field: unknown change(s) {', '.join(unknown)} (known: "
                             f"{', '.join(self._FIELD_CHANGES)})")
        old = self.field(name)
        new_name = changes.get("new_name", old.name)
        if not isinstance(new_name, str) or not new_name.strip():
            raise ValueError("field name must not be empty")
        datum = changes.get("datum", old.datum)
        datum.validate()
        b = _polygon_xy(changes.get("boundary", old.boundary), f"field {new_name!r} boundary")
        ng = tuple(_polygon_xy(q, f"field {new_name!r} no_go[{i}]")
                   for i, q in enumerate(changes.get("no_go", old.no_go)))
        country = changes.get("country", old.country)
        region = changes.get("region", old.region if "country" not in changes else None)
        if region is not None and country is None:
            raise ValueError(f"field {new_name!r}: a region needs its country")
        notes = changes.get("notes", old.notes)
        if not isinstance(notes, str):
            raise ValueError(f"field {new_name!r}: notes must be text")
        if new_name != old.name and self._db.execute(
                "SELECT 1 FROM fields WHERE name = ?", (new_name,)).fetchone():
            raise ValueError(f"field {new_name!r} already exists")
        if datum != old.datum:
            n = self._db.execute("SELECT COUNT(*) FROM alarms WHERE field_id = ?",
                                 (old.id,)).fetchone()[0]
            if n:
                raise ValueError(f"field {old.name!r}: datum not changed, {n} alarm(s) refer "
                                 "to the field in its current datum")
        self._db.execute("BEGIN IMMEDIATE")
        try:
            cid = self.add_country(country).id if country else None
            rid = self.add_region(country, region).id if (country and region) else None
            self._db.execute(
                "UPDATE fields SET name = ?, country_id = ?, region_id = ?, datum_epsg = ?, "
                "origin_easting = ?, origin_northing = ?, boundary_json = ?, nogo_json = ?, "
                "notes = ? WHERE id = ?",
                (new_name, cid, rid, int(datum.epsg), float(datum.easting),
                 float(datum.northing), json.dumps(b), json.dumps(ng), notes, old.id),
            )
            self._db.execute("COMMIT")
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        return self.field(new_name)

    def delete_field(self, name: str) -> None:
        """Delete field ``name``. Refused (``ValueError`` saying how many) while missions or
        alarms refer to it: alarms are never lost, and a mission's field is its alarms' map.
        ``KeyError`` if there is no such field."""
        f = self.field(name)
        n_m = self._db.execute("SELECT COUNT(*) FROM missions WHERE field_id = ?",
                               (f.id,)).fetchone()[0]
        n_a = self._db.execute("SELECT COUNT(*) FROM alarms WHERE field_id = ?",
                               (f.id,)).fetchone()[0]
        if n_m or n_a:
            raise ValueError(f"field {name!r} not deleted: {n_m} mission(s) and {n_a} alarm(s) "
                             "refer to it (alarms are never deleted; rename the field instead)")
        self._db.execute("DELETE FROM fields WHERE id = ?", (f.id,))

    # ------------------------------------------------------------------ missions, tracks
    def add_mission(self, mission_id: str, *, robot_id: str, kind: str,
                    field: str | None = None, state: str = "planned",
                    started_t: float | None = None, params: dict | None = None) -> Mission:
        """Record a mission (idempotent by id: a repeat returns the stored one)."""
        fid = self.field(field).id if field is not None else None
        self._db.execute(
            "INSERT OR IGNORE INTO missions (id, field_id, robot_id, kind, state, started_t, "
            "params_json) VALUES (?, ?, ?, ?, ?, ?, ?)",
            (mission_id, fid, robot_id, kind, state, started_t, json.dumps(params or {})),
        )
        return self.mission(mission_id)

    def mission(self, mission_id: str) -> Mission:
        row = self._db.execute(
            "SELECT id, field_id, robot_id, kind, state, started_t, ended_t, params_json "
            "FROM missions WHERE id = ?", (mission_id,)).fetchone()
        if row is None:
            raise KeyError(f"no mission {mission_id!r}")
        return Mission(*row[:7], json.loads(row[7]))

    def set_mission_state(self, mission_id: str, state: str, *, t: float) -> None:
        """Update a mission's state; ``done``/``aborted`` also set ``ended_t``."""
        self.mission(mission_id)
        ended = t if state in ("done", "aborted") else None
        self._db.execute("UPDATE missions SET state = ?, ended_t = COALESCE(?, ended_t), "
                         "started_t = COALESCE(started_t, ?) WHERE id = ?",
                         (state, ended, t, mission_id))

    def add_track(self, mission_id: str, rows: np.ndarray | Sequence[Sequence[float]]) -> int:
        """Store track points ``rows`` (N, 4 or 7): t, x, y, yaw[, var_x, var_y, var_yaw]
        [s, m, rad, m², rad²]; repeated times are ignored. Returns the rows written."""
        arr = np.asarray(rows, dtype=float)
        if arr.ndim != 2 or arr.shape[1] not in (4, 7):
            raise ValueError(f"track rows must be (N, 4) or (N, 7), got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError("track rows must be finite")
        if arr.shape[1] == 4:
            arr = np.column_stack([arr, np.full((len(arr), 3), np.nan)])
        self.mission(mission_id)
        before = self._db.total_changes
        self._db.execute("BEGIN IMMEDIATE")
        self._db.executemany(
            "INSERT OR IGNORE INTO tracks VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            ((mission_id, *(None if math.isnan(v) else v for v in r)) for r in arr.tolist()),
        )
        self._db.execute("COMMIT")
        return self._db.total_changes - before

    def track(self, mission_id: str) -> np.ndarray:
        """(N, 7) t, x, y, yaw, var_x, var_y, var_yaw of a mission, by time (NaN = unknown)."""
        rows = self._db.execute("SELECT t, x, y, yaw, var_x, var_y, var_yaw FROM tracks "
                                "WHERE mission_id = ? ORDER BY t", (mission_id,)).fetchall()
        return np.array(rows, dtype=float).reshape(-1, 7)

    def add_swept_area(self, mission_id: str, polygon: Sequence[Sequence[float]], *,
                       t: float) -> None:
        """Store a polygon [[x, y], ...] [m, local] the detector swept during a mission."""
        self.mission(mission_id)
        b = _polygon_xy(polygon, f"mission {mission_id!r} swept area")
        self._db.execute("INSERT INTO swept_areas (mission_id, t, polygon_json) VALUES "
                         "(?, ?, ?)", (mission_id, t, json.dumps(b)))

    def swept_areas(self, field: str) -> list[tuple[tuple[float, float], ...]]:
        """The swept polygons of every mission in ``field``."""
        fid = self.field(field).id
        rows = self._db.execute(
            "SELECT s.polygon_json FROM swept_areas s JOIN missions m ON m.id = s.mission_id "
            "WHERE m.field_id = ? ORDER BY s.id", (fid,)).fetchall()
        return [tuple(tuple(p) for p in json.loads(r[0])) for r in rows]

    # ------------------------------------------------------------------ alarms
    def insert_alarm(self, alarm: AlarmIn, *, received_t: float | None = None) -> bool:
        """Store ``alarm`` durably; True if it was new, False if that id was already stored
        with the same content. The same id with different content is refused (ValueError)
        and changes nothing: a robot never rewrites an alarm."""
        return self.insert_alarms([alarm], received_t=received_t) == 1

    def insert_alarms(self, alarms: Iterable[AlarmIn], *,
                      received_t: float | None = None) -> int:
        """Store a batch in one transaction (all or nothing); returns how many were new."""
        batch = list(alarms)
        for a in batch:
            a.validate()
        now = time.time() if received_t is None else received_t
        new = 0
        self._db.execute("BEGIN IMMEDIATE")
        try:
            for a in batch:
                vals = [getattr(a, c) for c in _ALARM_IN_COLS]
                fid = None
                if a.mission_id is not None:
                    r = self._db.execute("SELECT field_id FROM missions WHERE id = ?",
                                         (a.mission_id,)).fetchone()
                    fid = r[0] if r else None
                cur = self._db.execute(
                    f"INSERT OR IGNORE INTO alarms ({', '.join(_ALARM_IN_COLS)}, field_id, "
                    f"status, received_t) VALUES ({', '.join('?' * len(_ALARM_IN_COLS))}, ?, "
                    "'unconfirmed', ?)", (*vals, fid, now))
                if cur.rowcount == 1:
                    new += 1
                    self._db.execute(
                        "INSERT INTO alarm_status (alarm_id, t, status, note, author) VALUES "
                        "(?, ?, 'unconfirmed', 'reported by robot', ?)", (a.id, a.t, a.robot_id))
                    continue
                old = self._db.execute(
                    f"SELECT {', '.join(_ALARM_IN_COLS)} FROM alarms WHERE id = ?", (a.id,)
                ).fetchone()
                if old is None:  # (robot_id, seq) taken by another id: impossible by id rule
                    raise ValueError(f"alarm {a.id}: robot {a.robot_id} seq {a.seq} conflicts")
                diff = [c for c, u, v in zip(_ALARM_IN_COLS, old, vals, strict=True) if u != v]
                if diff:
                    raise ValueError(f"alarm {a.id} already stored with different {diff}")
            self._db.execute("COMMIT")
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        return new

    def _alarm_rows(self, where: str, args: Sequence[Any]) -> list[AlarmRow]:
        rows = self._db.execute(
            f"SELECT {', '.join(_ALARM_COLS)} FROM alarms {where}", args).fetchall()
        n_in = len(_ALARM_IN_COLS)
        return [AlarmRow(*r[:n_in], field_id=r[n_in], status=AlarmStatus(r[n_in + 1]),
                         received_t=r[n_in + 2]) for r in rows]

    def alarm(self, alarm_id: str) -> AlarmRow:
        rows = self._alarm_rows("WHERE id = ?", (alarm_id,))
        if not rows:
            raise KeyError(f"no alarm {alarm_id!r}")
        return rows[0]

    def alarms(self, *, field: str | None = None, mission: str | None = None,
               robot: str | None = None) -> list[AlarmRow]:
        """Alarms, optionally of one field / mission / robot, by robot and seq."""
        where, args = "WHERE 1", []
        if field is not None:
            where += " AND field_id = ?"
            args.append(self.field(field).id)
        if mission is not None:
            where += " AND mission_id = ?"
            args.append(mission)
        if robot is not None:
            where += " AND robot_id = ?"
            args.append(robot)
        return self._alarm_rows(where + " ORDER BY robot_id, seq", args)

    def alarm_table(self, field: str) -> dict[str, np.ndarray]:
        """Column arrays of every alarm of ``field`` (fast path for exports): keys are the
        ``AlarmRow`` field names; numeric columns float arrays (NaN = NULL), text object."""
        fid = self.field(field).id
        cur = self._db.execute(
            f"SELECT {', '.join(_ALARM_COLS)} FROM alarms WHERE field_id = ? "
            "ORDER BY robot_id, seq", (fid,))
        rows = cur.fetchall()
        cols = list(zip(*rows, strict=True)) if rows else [()] * len(_ALARM_COLS)
        out: dict[str, np.ndarray] = {}
        text = {"id", "robot_id", "mission_id", "status"}
        for name, col in zip(_ALARM_COLS, cols, strict=True):
            # numpy turns None (SQL NULL) into NaN for float arrays.
            out[name] = np.array(col, dtype=object if name in text else float)
        return out

    def last_seq(self, robot_id: str) -> int:
        """Highest n such that alarms 1..n of ``robot_id`` are all stored: ask the robot to
        replay everything after it (a gap from a lost message is re-requested too)."""
        seqs = [r[0] for r in self._db.execute(
            "SELECT seq FROM alarms WHERE robot_id = ? ORDER BY seq", (robot_id,))]
        n = 0
        for s in seqs:
            if s != n + 1:
                break
            n = s
        return n

    def set_status(self, alarm_id: str, status: AlarmStatus | str, *, t: float,
                   note: str = "", author: str = "") -> StatusChange:
        """Record a status change (see ``ALLOWED_TRANSITIONS``); ValueError naming the
        transition if it is not allowed."""
        try:
            new = AlarmStatus(status)
        except ValueError:
            raise ValueError(f"unknown alarm status {status!r}; one of "
                             f"{[s.value for s in AlarmStatus]}") from None
        self._db.execute("BEGIN IMMEDIATE")
        try:
            row = self._db.execute("SELECT status FROM alarms WHERE id = ?",
                                   (alarm_id,)).fetchone()
            if row is None:
                raise KeyError(f"no alarm {alarm_id!r}")
            old = AlarmStatus(row[0])
            if new not in ALLOWED_TRANSITIONS[old]:
                raise ValueError(f"alarm {alarm_id}: status {old.value} -> {new.value} is not "
                                 "allowed")
            self._db.execute("INSERT INTO alarm_status (alarm_id, t, status, note, author) "
                             "VALUES (?, ?, ?, ?, ?)", (alarm_id, t, new.value, note, author))
            self._db.execute("UPDATE alarms SET status = ? WHERE id = ?", (new.value, alarm_id))
            self._db.execute("COMMIT")
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        return StatusChange(alarm_id, t, new, note, author)

    def status_history(self, alarm_id: str) -> list[StatusChange]:
        """Every status of an alarm, oldest first (the first is always 'unconfirmed')."""
        rows = self._db.execute("SELECT alarm_id, t, status, note, author FROM alarm_status "
                                "WHERE alarm_id = ? ORDER BY id", (alarm_id,)).fetchall()
        return [StatusChange(a, t, AlarmStatus(s), n, au) for a, t, s, n, au in rows]

    # ------------------------------------------------------------------ events
    def add_event(self, *, t: float, level: str, code: str, text: str,
                  robot_id: str | None = None, mission_id: str | None = None) -> None:
        if level not in ("info", "warning", "error"):
            raise ValueError(f"event level must be info, warning or error, got {level!r}")
        self._db.execute("INSERT INTO events (t, robot_id, mission_id, level, code, text) "
                         "VALUES (?, ?, ?, ?, ?, ?)", (t, robot_id, mission_id, level, code, text))

    def events(self, *, robot_id: str | None = None, since_t: float = -math.inf) -> list[Event]:
        sql, args = "SELECT * FROM events WHERE t >= ?", [since_t]
        if robot_id is not None:
            sql += " AND robot_id = ?"
            args.append(robot_id)
        return [Event(*r) for r in self._db.execute(sql + " ORDER BY id", args)]

    def dump(self) -> list[tuple]:
        """Every row of every table (for tests that prove a bad input changed nothing)."""
        out: list[tuple] = []
        for (name,) in self._db.execute("SELECT name FROM sqlite_master WHERE type='table' "
                                        "AND name NOT LIKE 'sqlite_%' ORDER BY name").fetchall():
            out.extend((name, *r) for r in self._db.execute(f"SELECT * FROM {name}"))
        return out
