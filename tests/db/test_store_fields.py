"""Editing and deleting fields (real SQLite): edits are validated before anything is written,
and a field that missions or alarms refer to cannot be deleted (alarms are never lost)."""

from pathlib import Path

import pytest

from db.store import AlarmIn, Store
from protocol.geo import Datum

DATUM = Datum(32630, 459059.70, 4462629.82)
SQUARE = [[0, 0], [40, 0], [40, 30], [0, 30]]


@pytest.fixture
def store(tmp_path: Path) -> Store:
    s = Store(tmp_path / "station.db")
    s.add_field("F1", datum=DATUM, boundary=SQUARE, country="Spain", region="Madrid",
                notes="surveyed 2004")
    return s


def test_update_changes_only_what_is_given(store: Store) -> None:
    before = store.field("F1")
    tri = [[0, 0], [10, 0], [0, 10]]
    after = store.update_field("F1", new_name="F1 north", boundary=tri,
                               no_go=[[[1, 1], [2, 1], [2, 2]]], notes="re-surveyed")
    assert after.id == before.id and after.name == "F1 north"
    assert sorted(after.boundary) == sorted(map(tuple, tri))
    assert len(after.no_go) == 1 and after.notes == "re-surveyed"
    assert (after.country, after.region, after.datum) == ("Spain", "Madrid", DATUM)
    assert after.created_t == before.created_t
    with pytest.raises(KeyError, match="F1"):
        store.field("F1")
    moved = store.update_field("F1 north", country="Colombia",
                               datum=Datum(32618, 500000.0, 500000.0))
    assert (moved.country, moved.region) == ("Colombia", None)
    assert moved.datum.epsg == 32618


@pytest.mark.parametrize("changes, message", [
    ({"boundary": [[0, 0], [1, 1], [1, 0], [0, 1]]}, "not a simple polygon"),
    ({"new_name": "  "}, "must not be empty"),
    ({"new_name": "F2"}, "already exists"),
    ({"region": "Bogotá", "country": None}, "region needs its country"),
    ({"no_go": [[[0, 0], [1, 0]]]}, r"no_go\[0\] needs at least 3"),
    ({"colour": "red"}, "unknown change"),
])
def test_bad_edits_change_nothing(store: Store, changes: dict, message: str) -> None:
    store.add_field("F2", datum=DATUM, boundary=SQUARE)
    before = store.dump()
    with pytest.raises(ValueError, match=message):
        store.update_field("F1", **changes)
    assert store.dump() == before


def test_update_of_a_missing_field_names_it(store: Store) -> None:
    with pytest.raises(KeyError, match="Nowhere"):
        store.update_field("Nowhere", notes="x")


def _alarm(seq: int) -> AlarmIn:
    return AlarmIn(f"R1-{seq}", seq, 1.7e9 + seq, "R1", "M1", 1.0, 2.0, 0.012, 3.5, 4, 0.9,
                   32630, 459059.70, 4462629.82)


def test_delete_is_refused_while_missions_or_alarms_refer_to_the_field(store: Store) -> None:
    store.add_mission("M1", robot_id="R1", kind="coverage", field="F1")
    store.insert_alarm(_alarm(1))
    before = store.dump()
    with pytest.raises(ValueError, match=r"1 mission\(s\) and 1 alarm\(s\)"):
        store.delete_field("F1")
    assert store.dump() == before
    assert store.alarm("R1-1").field_id == store.field("F1").id
    # The datum the alarms' local positions are in cannot change under them either.
    with pytest.raises(ValueError, match="alarm"):
        store.update_field("F1", datum=Datum(32630, 459000.0, 4462000.0))
    assert store.dump() == before
    # A rename keeps every reference.
    store.update_field("F1", new_name="F1 (done)")
    assert store.alarm("R1-1").field_id == store.field("F1 (done)").id


def test_delete_removes_an_unused_field(store: Store) -> None:
    store.add_field("Scratch", datum=DATUM, boundary=SQUARE)
    store.delete_field("Scratch")
    assert [f.name for f in store.fields()] == ["F1"]
    with pytest.raises(KeyError, match="Scratch"):
        store.delete_field("Scratch")
