"""Geodesy: WGS84 ↔ UTM ↔ local round trips and datum validation (DESIGN "Frames")."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.geo import Datum


def test_thesis_origin_is_in_madrid(datum: Datum) -> None:
    # Table 6.2's static point (UTM 30N E 459059.70 N 4462629.82) is at the IAI-CSIC, Arganda.
    lat, lon = datum.utm_to_latlon(459059.70, 4462629.82)
    assert 40.30 < lat < 40.33 and -3.50 < lon < -3.46
    assert datum.latlon_to_local(lat, lon) == pytest.approx((0.0, 0.0), abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(st.floats(-5000, 5000), st.floats(-5000, 5000))
def test_local_latlon_round_trip_below_1mm(x: float, y: float) -> None:
    d = Datum()
    lat, lon = d.local_to_latlon(x, y)
    x2, y2 = d.latlon_to_local(lat, lon)
    assert abs(x2 - x) < 1e-3 and abs(y2 - y) < 1e-3


def test_vectorized_round_trip_southern_zone() -> None:
    d = Datum(32733, 500000.0, 8000000.0)  # UTM 33S
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-2000, 2000, (2, 500))
    lat, lon = d.local_to_latlon(x, y)
    assert lat.shape == (500,) and np.all(lat < 0)
    x2, y2 = d.latlon_to_local(lat, lon)
    assert np.max(np.abs(x2 - x)) < 1e-3 and np.max(np.abs(y2 - y)) < 1e-3


def test_utm_local_offsets(datum: Datum) -> None:
    assert datum.utm_to_local(459060.70, 4462631.82) == pytest.approx((1.0, 2.0))
    assert datum.local_to_utm(1.0, 2.0) == pytest.approx((459060.70, 4462631.82))


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"epsg": 4326}, "epsg"),
        ({"epsg": 32661}, "epsg"),
        ({"epsg": 32700}, "epsg"),
        ({"epsg": True}, "epsg"),
        ({"easting": 50.0}, "easting"),
        ({"northing": -1.0}, "northing"),
    ],
)
def test_bad_datum_names_the_parameter(kwargs: dict, word: str) -> None:
    with pytest.raises(ValueError, match=word):
        Datum(**kwargs)


def test_datum_from_dict() -> None:
    d = Datum.from_dict({"epsg": 32630, "easting": 459059.70, "northing": 4462629.82})
    assert d == Datum()
    with pytest.raises(ValueError, match="unknown"):
        Datum.from_dict({"epsg": 32630, "zone": 30})
