"""Station database: migrations, idempotent alarms, status history, fields (real SQLite)."""

import sqlite3
from pathlib import Path

import pytest

from db.store import SCHEMA_VERSION, AlarmIn, AlarmStatus, Store
from protocol.geo import Datum

DATUM = Datum(32630, 459059.70, 4462629.82)
SQUARE = [[0, 0], [40, 0], [40, 30], [0, 30]]


def alarm(seq: int, robot: str = "R1", x: float = 1.0, mission: str | None = "M1") -> AlarmIn:
    return AlarmIn(f"{robot}-{seq}", seq, 1.7e9 + seq, robot, mission, x, 2.0, 0.012, 3.5, 4,
                   0.9, 32630, 459059.70, 4462629.82)


@pytest.fixture
def store(tmp_path: Path) -> Store:
    s = Store(tmp_path / "station.db")
    s.add_field("F1", datum=DATUM, boundary=SQUARE, country="Spain", region="Madrid")
    s.add_mission("M1", robot_id="R1", kind="coverage", field="F1")
    return s


def test_fresh_file_is_at_the_latest_version_in_wal(tmp_path: Path) -> None:
    s = Store(tmp_path / "a.db")
    assert s.schema_version == SCHEMA_VERSION == 2
    con = sqlite3.connect(tmp_path / "a.db")
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert con.execute("PRAGMA user_version").fetchone()[0] == 2


def test_migration_from_version_1_keeps_the_data(tmp_path: Path) -> None:
    path = tmp_path / "old.db"
    s = Store.__new__(Store)  # open a version-1 file as an older release would have left it
    s.path = str(path)
    s._db = sqlite3.connect(path, isolation_level=None)
    assert s.migrate(target=1) == 1
    assert s._db.execute("SELECT name FROM sqlite_master WHERE name = 'swept_areas'"
                         ).fetchone() is None
    s.add_field("Old", datum=DATUM, boundary=SQUARE)
    s.add_mission("M0", robot_id="R9", kind="coverage", field="Old")
    s.insert_alarm(alarm(1, "R9", mission="M0"))
    s.close()
    s2 = Store(path)
    assert s2.schema_version == 2
    assert [a.id for a in s2.alarms(field="Old")] == ["R9-1"]
    s2.add_swept_area("M0", [[0, 0], [1, 0], [1, 1]], t=5.0)
    assert len(s2.swept_areas("Old")) == 1


def test_a_newer_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "new.db"
    Store(path).close()
    con = sqlite3.connect(path)
    con.execute("PRAGMA user_version = 99")
    con.commit()
    con.close()
    with pytest.raises(RuntimeError, match="newer than this program"):
        Store(path)


def test_alarm_insert_is_idempotent(store: Store) -> None:
    assert store.insert_alarm(alarm(1)) is True
    assert store.insert_alarm(alarm(1)) is False
    assert store.insert_alarms([alarm(1), alarm(2), alarm(2)]) == 1
    assert [a.id for a in store.alarms()] == ["R1-1", "R1-2"]
    assert len(store.status_history("R1-1")) == 1
    row = store.alarm("R1-1")
    assert row.status is AlarmStatus.UNCONFIRMED and row.field_id == store.field("F1").id


def test_same_id_other_content_is_refused_and_changes_nothing(store: Store) -> None:
    store.insert_alarm(alarm(1))
    before = store.dump()
    with pytest.raises(ValueError, match=r"R1-1 already stored with different \['x'\]"):
        store.insert_alarms([alarm(2), alarm(1, x=9.0)])
    assert store.dump() == before  # the batch is all or nothing: R1-2 not stored either


@pytest.mark.parametrize(
    ("bad", "message"),
    [(AlarmIn("R1-7", 8, 0.0, "R1", None, 0, 0, 0.01, 1, 4), "id must be"),
     (AlarmIn("R1-0", 0, 0.0, "R1", None, 0, 0, 0.01, 1, 4), "seq must be"),
     (AlarmIn("R1-3", 3, 0.0, "R1", None, float("nan"), 0, 0.01, 1, 4),
      "x must be a finite number"),
     (AlarmIn("R1-3", 3, 0.0, "R1", None, 0, 0, -1.0, 1, 4), "sigma_m"),
     (AlarmIn("R1-3", 3, 0.0, "R1", None, 0, 0, 0.01, 1, 12), "fix_quality"),
     (AlarmIn("R1-3", 3, 0.0, "R1", None, 0, 0, 0.01, 1, 4, None, 4326, 0.0, 0.0),
      "datum.epsg")],
)
def test_bad_alarms_are_refused(store: Store, bad: AlarmIn, message: str) -> None:
    before = store.dump()
    with pytest.raises(ValueError, match=message):
        store.insert_alarm(bad)
    assert store.dump() == before


def test_last_seq_is_the_contiguous_prefix(store: Store) -> None:
    assert store.last_seq("R1") == 0
    store.insert_alarms([alarm(1), alarm(2), alarm(4)])
    assert store.last_seq("R1") == 2   # 3 is missing: replay from 3
    store.insert_alarm(alarm(3))
    assert store.last_seq("R1") == 4


def test_status_history(store: Store) -> None:
    store.insert_alarm(alarm(1))
    store.set_status("R1-1", "confirmed", t=10.0, note="PMA-2 found", author="team A")
    store.set_status("R1-1", AlarmStatus.CLEARED, t=20.0, note="destroyed in place")
    hist = store.status_history("R1-1")
    assert [(h.status.value, h.t) for h in hist] == [
        ("unconfirmed", 1.7e9 + 1), ("confirmed", 10.0), ("cleared", 20.0)]
    assert hist[1].note == "PMA-2 found" and hist[1].author == "team A"
    assert store.alarm("R1-1").status is AlarmStatus.CLEARED
    with pytest.raises(ValueError, match="cleared -> confirmed is not allowed"):
        store.set_status("R1-1", "confirmed", t=30.0)
    with pytest.raises(ValueError, match="unknown alarm status 'maybe'"):
        store.set_status("R1-1", "maybe", t=30.0)
    assert len(store.status_history("R1-1")) == 3


def test_fields_by_country_and_region(store: Store) -> None:
    store.add_field("F2", datum=DATUM, boundary=SQUARE, country="Spain", region="Toledo")
    store.add_field("F3", datum=Datum(32736, 500000.0, 8000000.0), boundary=SQUARE,
                    country="Angola", notes="north of Cuito")
    assert [f.name for f in store.fields(country="Spain")] == ["F1", "F2"]
    assert [f.name for f in store.fields(country="Spain", region="Madrid")] == ["F1"]
    f3 = store.field("F3")
    assert f3.datum.epsg == 32736 and f3.notes == "north of Cuito" and f3.region is None


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"boundary": [[0, 0], [1, 1]]}, "at least 3"),
     ({"boundary": [[0, 0], [1, 1], [1, 0], [0, 1]]}, "not a simple polygon"),
     ({"boundary": SQUARE, "no_go": [[[0, 0], [0, 0], [0, 0]]]}, "no_go\\[0\\]"),
     ({"boundary": [[0, 0], [1, "a"], [1, 1]]}, "numbers"),
     ({"boundary": SQUARE, "region": "Madrid"}, "needs its country")],
)
def test_bad_fields_change_nothing(store: Store, kwargs: dict, message: str) -> None:
    before = store.dump()
    with pytest.raises(ValueError, match=message):
        store.add_field("Bad", datum=DATUM, **kwargs)
    assert store.dump() == before


def test_boundary_is_stored_counter_clockwise(store: Store) -> None:
    f = store.add_field("CW", datum=DATUM, boundary=[[0, 0], [0, 3], [4, 3], [4, 0]])
    x = [p[0] for p in f.boundary]
    y = [p[1] for p in f.boundary]
    area2 = sum(x[i] * y[(i + 1) % 4] - x[(i + 1) % 4] * y[i] for i in range(4))
    assert area2 == pytest.approx(2 * 12.0)


def test_tracks_and_events(store: Store) -> None:
    n = store.add_track("M1", [[0.0, 1.0, 2.0, 0.1], [0.1, 1.005, 2.0, 0.1],
                               [0.1, 9.0, 9.0, 9.0]])
    assert n == 2
    assert store.track("M1")[:, :4].tolist() == [[0.0, 1.0, 2.0, 0.1], [0.1, 1.005, 2.0, 0.1]]
    store.add_event(t=5.0, level="warning", code="dgps_lost", text="DGPS lost", robot_id="R1")
    assert [e.code for e in store.events(robot_id="R1")] == ["dgps_lost"]
    with pytest.raises(ValueError, match="event level"):
        store.add_event(t=5.0, level="panic", code="x", text="x")
