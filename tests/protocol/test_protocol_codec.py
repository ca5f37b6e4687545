"""The codec: round trips, precise errors naming the field, and fuzzing of every decoder."""

from __future__ import annotations

import json
import math

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol import codec, keys, messages
from protocol.codec import ProtocolError


def test_every_verb_has_request_and_reply_types():
    assert set(messages.REQUESTS) == set(keys.VERBS) == set(messages.REPLIES)


def test_round_trip_mission_load_is_plain_json():
    req = messages.MissionLoadRequest(
        mission=messages.PathMission(points=[(0.0, 0.0), (2.0, 0.0), (2.0, 1.5)]),
        speed_mps=0.04, station="op1")
    raw = codec.encode(req)
    as_json = json.loads(raw)  # any JSON reader can read it
    assert as_json["mission"]["type"] == "path"
    assert as_json["schema"] == messages.SCHEMA_VERSION
    assert codec.decode_request("mission.load", raw) == req


@pytest.mark.parametrize(
    ("verb", "payload", "code", "names"),
    [
        ("mission.load", {"mission": {"type": "path", "points": [[0, 0], [1, "a"]]}},
         "invalid", "$.mission.points[1][1]"),
        ("mission.load", {"speed_mps": 0.05}, "invalid", "mission"),
        ("mission.load", {"mission": {"type": "path", "points": [[0, 0], [1, 1]]},
                          "speed_mps": 0.5}, "invalid", "$.speed_mps"),
        ("mission.load", {"mission": {"type": "path", "points": [[0, 0], [1, 1]]},
                          "speed_mps": -0.01}, "invalid", "$.speed_mps"),
        ("mission.load", {"mission": {"type": "spiral"}}, "invalid", "$.mission.type"),
        ("mission.load", {"mission": {"type": "coverage", "field": [[0, 0], [1, 0]]}},
         "invalid", "$.mission.field"),
        ("mission.load", {"mission": {"type": "path", "points": [[0, 0], [0, 0]]}},
         "invalid", "points[1]"),
        ("estop", {"action": "explode"}, "invalid", "$.action"),
        ("estop", {"actoin": "reset"}, "invalid", "actoin"),
        ("config", {"deadman_s": 0.0}, "invalid", "$.deadman_s"),
        ("config", {"deadman_s": "fast"}, "invalid", "$.deadman_s"),
        ("alarms", {"since_seq": 1.5}, "invalid", "$.since_seq"),
        ("mode", {"link_policy": "panic"}, "invalid", "$.link_policy"),
        ("mission.start", {"mission_id": "a/b"}, "invalid", "$.mission_id"),
        ("mission.start", {"schema": 99}, "unsupported_schema", "schema"),
        ("mission.start", [1, 2], "invalid", "object"),
        ("teleop", {}, "unknown_verb", "teleop"),
    ],
)
def test_bad_requests_name_the_problem(verb, payload, code, names):
    with pytest.raises(ProtocolError) as e:
        codec.decode_request(verb, json.dumps(payload).encode())
    assert e.value.code == code
    assert names in e.value.message


def test_empty_payload_means_defaults_where_all_fields_have_them():
    assert codec.decode_request("estop", b"").action == "engage"
    assert codec.decode_request("alarms", b"").since_seq == 0
    with pytest.raises(ProtocolError, match="mission"):
        codec.decode_request("mission.load", b"")


def test_teleop_bounds_follow_the_protocol_limits():
    ok = codec.decode(b'{"seq": 3, "crab_angle": 1.5, "speed": 0.05}', messages.TeleopCommand)
    assert ok.speed == 0.05 and ok.mode == "crab"
    for field, value in (("speed", messages.MAX_SPEED_MPS * 1.01),
                         ("crab_angle", math.pi + 0.01),
                         ("yaw_rate", -messages.MAX_YAW_RATE - 0.01), ("seq", -1)):
        with pytest.raises(ProtocolError, match=rf"\$\.{field}"):
            codec.decode(json.dumps({"seq": 1, field: value}), messages.TeleopCommand)


def test_error_reply_has_ok_false_and_the_error():
    err = ProtocolError("invalid", "Expected `float` - at `$.speed_mps`")
    reply = codec.decode_reply("mission.load", codec.error_reply("mission.load", err))
    assert isinstance(reply, messages.MissionLoadReply)
    assert reply.ok is False and reply.error.code == "invalid"
    assert "$.speed_mps" in reply.error.message


# ---- fuzzing: whatever the bytes, decoders raise ProtocolError or return a valid message ----

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4)
    | st.dictionaries(st.text(max_size=10), children, max_size=5),
    max_leaves=20,
)
field_names = st.sampled_from(
    ["schema", "station", "mission", "type", "points", "field", "speed_mps", "mission_id",
     "action", "link_policy", "deadman_s", "since_seq", "limit", "seq", "speed", "crab_angle",
     "yaw_rate", "mode", "swath_m"])
objects = st.dictionaries(field_names, json_values, max_size=6)
DECODED = (*{t for t in messages.REQUESTS.values()}, messages.TeleopCommand,
           messages.RobotState, messages.Alarm, messages.Event, *messages.REPLIES.values())


def _check(data: bytes, type_) -> None:
    try:
        msg = codec.decode(data, type_)
    except ProtocolError as e:
        assert e.code in ("bad_json", "invalid", "unsupported_schema")
        assert e.message
    else:
        assert isinstance(msg, type_)
        assert codec.decode(codec.encode(msg), type_) == msg


@settings(max_examples=300, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=64), which=st.sampled_from(DECODED))
def test_fuzz_random_bytes(data, which):
    _check(data, which)


@settings(max_examples=600, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(obj=objects, which=st.sampled_from(DECODED))
def test_fuzz_json_objects(obj, which):
    _check(msgspec.json.encode(obj), which)


@settings(max_examples=200, derandomize=True)
@given(verb=st.text(max_size=20), obj=objects)
def test_fuzz_decode_request_any_verb(verb, obj):
    try:
        req = codec.decode_request(verb, msgspec.json.encode(obj))
    except ProtocolError as e:
        assert e.code in ("bad_json", "invalid", "unsupported_schema", "unknown_verb")
    else:
        assert verb in keys.VERBS and isinstance(req, messages.REQUESTS[verb])
