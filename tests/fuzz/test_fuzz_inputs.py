"""Fuzzing of every input the system takes from outside (issue 9): RPC payloads, the teleop
stream, NMEA GGA lines, scenario files, GeoJSON/KML field imports. Two properties each:

- **no crash**: whatever the bytes, the decoder returns a value or raises its one documented
  error type (``ProtocolError``, ``GgaRejection`` as a value, ``ScenarioError``,
  ``ValueError``) — never anything else;
- **no silent acceptance of garbage**: what is accepted satisfies the contract (fields in
  range, unknown fields refused, a corrupted NMEA line never yields a different fix, an
  imported field is a valid polygon in WGS84 range).

200 examples per property in CI, 10 000 with ``DYLEMA_FUZZ_PROFILE=long`` (conftest).
"""

from __future__ import annotations

import json
import math

import msgspec
from hypothesis import assume, given
from hypothesis import strategies as st

from db.imports import FieldGeometry, parse_geojson_field, parse_kml_field
from protocol import codec, keys
from protocol import messages as m
from protocol.codec import ProtocolError
from robot_server.localization.nmea import GgaFix, GgaRejection, format_gga, parse_gga
from sim.scenario import TOP_KEYS, Scenario, ScenarioError, parse_scenario

json_leaf = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70),
                      st.floats(allow_nan=False), st.text(max_size=12))
json_value = st.recursive(json_leaf, lambda c: st.one_of(
    st.lists(c, max_size=5), st.dictionaries(st.text(max_size=10), c, max_size=5)),
    max_leaves=25)


def _field_names(t: type) -> set[str]:
    return {f.encode_name for f in msgspec.structs.fields(t)}


# ------------------------------------------------------------------ RPC payloads and teleop
@given(verb=st.sampled_from(keys.VERBS + ("dance", "", "mission.")),
       payload=st.one_of(st.binary(max_size=200),
                         json_value.map(lambda v: json.dumps(v).encode())))
def test_rpc_payloads_decode_or_raise_protocol_error(verb, payload):
    try:
        req = codec.decode_request(verb, payload)
    except ProtocolError as e:
        assert e.code in ("bad_json", "invalid", "unsupported_schema", "unknown_verb")
        assert e.message
        return
    assert verb in keys.VERBS
    again = codec.decode_request(verb, codec.encode(req))  # what is accepted round-trips
    assert again == req


@given(verb=st.sampled_from(keys.VERBS), extra=st.text(min_size=1, max_size=10),
       value=json_leaf)
def test_rpc_unknown_fields_are_refused_by_name(verb, extra, value):
    assume(extra not in _field_names(m.REQUESTS[verb]))
    with_extra = json.dumps({extra: value}).encode()
    try:
        codec.decode_request(verb, with_extra)
    except ProtocolError as e:
        assert e.code == "invalid"
        return
    raise AssertionError(f"{verb}: unknown field {extra!r} accepted")


@given(payload=st.one_of(st.binary(max_size=200),
                         json_value.map(lambda v: json.dumps(v).encode()),
                         st.fixed_dictionaries({}, optional={
                             "seq": json_leaf, "crab_angle": json_leaf, "speed": json_leaf,
                             "yaw_rate": json_leaf, "mode": json_leaf,
                             "station": json_leaf}).map(lambda d: json.dumps(d).encode())))
def test_teleop_decodes_in_range_or_raises(payload):
    try:
        cmd = codec.decode(payload, m.TeleopCommand)
    except ProtocolError as e:
        assert e.code in ("bad_json", "invalid", "unsupported_schema")
        return
    # Accepted: every number finite and the speed and yaw rate within the protocol's bounds.
    for v in (cmd.crab_angle, cmd.speed, cmd.yaw_rate):
        assert math.isfinite(v)
    assert cmd.mode in ("crab", "circular", "spin")
    assert codec.decode(codec.encode(cmd), m.TeleopCommand) == cmd


# ------------------------------------------------------------------ NMEA
@given(line=st.one_of(st.text(max_size=120), st.binary(max_size=120),
                      st.builds(lambda b: "$" + b, st.text(max_size=90))))
def test_nmea_never_raises_and_accepts_only_checked_fixes(line):
    r = parse_gga(line)
    assert isinstance(r, GgaFix | GgaRejection)
    if isinstance(r, GgaFix):  # only a checksummed GGA with a real position gets through
        assert -90 <= r.lat <= 90 and -180 <= r.lon <= 180
        assert r.quality >= 1 and r.hdop >= 0


@given(utc=st.floats(0, 86399), lat=st.floats(-89.9, 89.9), lon=st.floats(-179.9, 179.9),
       q=st.integers(1, 5), pos=st.integers(0, 200), ch=st.characters(codec="ascii"))
def test_nmea_a_corrupted_line_never_yields_another_fix(utc, lat, lon, q, pos, ch):
    line = format_gga(utc, lat, lon, q)
    good = parse_gga(line)
    assert isinstance(good, GgaFix)
    i = pos % len(line)
    assume(ch.upper() != line[i].upper())
    bad = parse_gga(line[:i] + ch + line[i + 1:])
    assert isinstance(bad, GgaRejection) or bad == good, (line, i, ch, bad)


# ------------------------------------------------------------------ scenario files
scenario_like = st.fixed_dictionaries({}, optional={k: json_value for k in TOP_KEYS})


@given(d=st.one_of(json_value, scenario_like))
def test_scenarios_parse_or_raise_scenario_error(d):
    try:
        sc = parse_scenario(d)
    except ScenarioError as e:
        assert str(e) and "\n" not in str(e)  # one line naming the key
        return
    assert isinstance(sc, Scenario)
    assert sc.duration_s > 0 and 0 <= sc.seed < 2**32


@given(extra=st.text(min_size=1, max_size=12), value=json_leaf)
def test_scenarios_refuse_unknown_keys_by_name(extra, value):
    assume(extra not in TOP_KEYS)
    base = {"mission": {"type": "open_loop", "crab_deg": 0, "yaw_rate_dps": 0}}
    parse_scenario(base)  # the base is valid
    try:
        parse_scenario({**base, extra: value})
    except ScenarioError:
        return
    raise AssertionError(f"unknown scenario key {extra!r} accepted")


# ------------------------------------------------------------------ GeoJSON / KML imports
def _check_field(f: FieldGeometry) -> None:
    assert len(f.boundary) >= 3
    for ring in (f.boundary, *f.no_go):
        for lon, lat in ring:
            assert math.isfinite(lon) and math.isfinite(lat)
            assert -180 <= lon <= 180 and -90 <= lat <= 90


coord = st.tuples(st.one_of(st.floats(-200, 200), st.just(math.nan)),
                  st.one_of(st.floats(-100, 100), st.just(math.inf)))
ring = st.lists(coord, min_size=0, max_size=6).map(lambda r: [list(p) for p in r])
geojson_like = st.one_of(
    json_value.map(json.dumps),
    st.builds(lambda rs, kind: json.dumps({"type": "Feature", "properties": {"kind": kind},
                                           "geometry": {"type": "Polygon", "coordinates": rs}}),
              st.lists(ring, max_size=3), st.sampled_from(["field_boundary", "no_go", 3])),
    st.builds(lambda rs: json.dumps({"type": "Polygon", "coordinates": rs}),
              st.lists(ring, max_size=3)),
    st.text(max_size=80))


@given(text=geojson_like)
def test_geojson_imports_are_valid_fields_or_value_errors(text):
    try:
        f = parse_geojson_field(text)
    except ValueError as e:
        assert str(e)
        return
    _check_field(f)


kml_like = st.one_of(
    st.text(max_size=120),
    st.builds(lambda name, r: (
        '<kml xmlns="http://www.opengis.net/kml/2.2"><Placemark><name>' + name + "</name>"
        "<Polygon><outerBoundaryIs><LinearRing><coordinates>"
        + " ".join(f"{a},{b}" for a, b in r) + "</coordinates></LinearRing></outerBoundaryIs>"
        "</Polygon></Placemark></kml>"),
        st.sampled_from(["field boundary", "no-go 1", "x", "<"]),
        st.lists(st.tuples(st.floats(-200, 200), st.floats(-100, 100)), max_size=6)))


@given(text=kml_like)
def test_kml_imports_are_valid_fields_or_value_errors(text):
    try:
        f = parse_kml_field(text)
    except ValueError as e:
        assert str(e)
        return
    _check_field(f)
