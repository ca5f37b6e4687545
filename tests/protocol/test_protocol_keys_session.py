"""Key builders, session configuration and the generated reference."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from protocol import keys, reference
from protocol.session import (
    SessionOptions,
    add_session_arguments,
    build_config,
    open_session,
    options_from_args,
)

ROOT = Path(__file__).resolve().parents[2]


def test_keys_follow_the_design_key_space():
    assert keys.alive("silo6") == "dylema/robot/silo6/alive"
    assert keys.state("silo6") == "dylema/robot/silo6/state"
    assert keys.alarm("silo6", "silo6-12") == "dylema/robot/silo6/alarm/silo6-12"
    assert keys.event("r2") == "dylema/robot/r2/event"
    assert keys.teleop("r2") == "dylema/robot/r2/cmd/teleop"
    assert keys.rpc("r2", "mission.load") == "dylema/robot/r2/rpc/mission.load"
    assert keys.robot_id_of("dylema/robot/r2/rpc/estop") == "r2"
    assert keys.verb_of("dylema/robot/r2/rpc/estop") == "estop"
    assert keys.station_id_of(keys.station_alive("op-1")) == "op-1"
    documented = {k.expr for k in keys.KEYS}
    for expr in ("alive", "state", "alarm/<id>", "event", "cmd/teleop", "rpc/<verb>"):
        assert f"dylema/robot/<rid>/{expr}" in documented


@pytest.mark.parametrize("bad", ["", "a/b", "r*", "x" * 65, "a b", "$r"])
def test_ids_that_would_break_the_key_space_are_refused(bad):
    with pytest.raises(ValueError, match="robot id"):
        keys.state(bad)


def test_default_session_is_loopback_peer_without_multicast():
    conf = build_config(SessionOptions())
    assert conf.get_json("mode") == '"peer"'
    assert conf.get_json("listen/endpoints") == '["tcp/127.0.0.1:0"]'
    assert conf.get_json("scouting/multicast/enabled") == "false"
    assert conf.get_json("scouting/gossip/enabled") == "true"


def test_flags_then_cfg_overrides(tmp_path):
    parser = argparse.ArgumentParser()
    add_session_arguments(parser)
    pem = tmp_path / "ca.pem"
    pem.write_text("x")
    ns = parser.parse_args(["--mode", "client", "-e", "tcp/127.0.0.1:7447",
                            "--cfg", 'connect/endpoints:["tcp/127.0.0.1:7500"]',
                            "--tls-root-ca", str(pem), "--user", "op", "--password", "pw"])
    conf = build_config(options_from_args(ns))
    assert conf.get_json("mode") == '"client"'
    assert conf.get_json("connect/endpoints") == '["tcp/127.0.0.1:7500"]'
    assert str(pem) in conf.get_json("transport/link/tls/root_ca_certificate")
    assert conf.get_json("transport/auth/usrpwd/user") == '"op"'


@pytest.mark.parametrize(
    ("opts", "names"),
    [(SessionOptions(mode="client"), "connect"), (SessionOptions(mode="hub"), "mode"),
     (SessionOptions(user="u"), "password"), (SessionOptions(tls_root_ca="/nonexistent"),
                                              "tls_root_ca"),
     (SessionOptions(overrides=("nocolon",)), "--cfg")],
)
def test_bad_session_options_are_named(opts, names):
    with pytest.raises(ValueError, match=names):
        build_config(opts)


def test_docs_protocol_md_is_up_to_date():
    out = subprocess.run([sys.executable, "-m", "protocol.reference"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    assert out == reference.render()
    assert (ROOT / "docs" / "protocol.md").read_text() == out, (
        "docs/protocol.md is stale: run `python -m protocol.reference > docs/protocol.md`")
    for verb in keys.VERBS:
        assert f"`{verb}`" in out


def test_user_password_authentication_admits_only_known_users(tmp_path):
    """Real sessions: a robot with a user:password dictionary answers an operator with the
    right password and is unreachable with a wrong one."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    users = tmp_path / "users.txt"
    users.write_text("op:secret\n")
    with open_session(SessionOptions(listen=(ep,), auth_dictionary=str(users), user="robot",
                                     password="robot-pw")) as robot:
        robot.declare_queryable("dylema/robot/r1/rpc/config",
                                lambda q: q.reply(q.key_expr, b"pong"))
        answers = {}
        for pw in ("secret", "wrong"):
            with open_session(SessionOptions(connect=(ep,), listen=(), user="op", password=pw,
                                             overrides=("connect/timeout_ms:2000",))) as op:
                answers[pw] = [r.ok.payload.to_string()
                               for r in op.get("dylema/robot/r1/rpc/config", timeout=2) if r.ok]
    assert answers == {"secret": ["pong"], "wrong": []}
