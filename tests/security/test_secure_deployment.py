"""The field security configuration (``deploy/``): Zenoh over TLS with a private CA,
user/password authentication at the router and access control (default deny) so that only
the "stations" users may publish ``cmd/*`` or query ``rpc/*``.

Real processes on the loopback: the router (``protocol.hub --config deploy/router.json5``),
a robot server (``--config deploy/robot.json5``), sessions opened with
``deploy/station.json5``; certificates made by ``deploy/make-certs.sh`` (openssl).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from protocol import messages as m
from protocol.client import RobotClient, RpcTimeout, Station
from protocol.session import SessionOptions, open_session

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
USERS = {"silo6": "robot-Secret-1", "station1": "station-Secret-1", "viewer": "viewer-Secret-1"}
SCENARIO = {"seed": 1, "field": [[0, 0], [3, 0], [3, 2], [0, 2]],
            "start": {"x": 0.5, "y": 0.5, "yaw_deg": 0}, "localization": "truth",
            "mission": {"type": "path", "points": [[0.5, 0.5], [1.0, 0.5]]}}


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait(pred, timeout: float, what: str):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture(scope="module")
def field_net(tmp_path_factory):
    """Router + robot with the deploy/ configs; yields (endpoint, certs dir)."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl not installed (apt-get install -y openssl)")
    tmp = tmp_path_factory.mktemp("secure")
    certs = tmp / "certs"
    subprocess.run([str(DEPLOY / "make-certs.sh"), str(certs), "IP:127.0.0.1"], check=True,
                   capture_output=True)
    users = tmp / "users.txt"
    users.write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    users.chmod(0o600)
    ep = f"tls/127.0.0.1:{_port()}"
    scenario = tmp / "scenario.json"
    scenario.write_text(json.dumps(SCENARIO))
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    hub_log, robot_log = open(tmp / "hub.log", "w"), open(tmp / "robot.log", "w")  # noqa: SIM115
    hub = subprocess.Popen(
        [sys.executable, "-m", "protocol.hub", "--config", str(DEPLOY / "router.json5"),
         "--listen", ep, "--tls-cert", str(certs / "router.pem"), "--tls-key",
         str(certs / "router-key.pem"), "--tls-root-ca", str(certs / "ca.pem"),
         "--auth-dictionary", str(users)], cwd=ROOT, stdout=hub_log, stderr=subprocess.STDOUT,
        env=env)
    robot = subprocess.Popen(
        [sys.executable, "-m", "robot_server", "--sim", str(scenario), "--robot-id", "silo6",
         "--config", str(DEPLOY / "robot.json5"), "--mode", "client", "--connect", ep,
         "--tls-root-ca", str(certs / "ca.pem"), "--user", "silo6", "--password",
         USERS["silo6"], "--outbox", str(tmp / "outbox.sqlite"), "--rate", "5",
         "--drill-alarms-every", "1"], cwd=ROOT, stdout=robot_log, stderr=subprocess.STDOUT,
        env=env)
    try:
        _wait(lambda: "up:" in (tmp / "robot.log").read_text() or robot.poll() is not None,
              90, "the robot")
        assert robot.poll() is None, (tmp / "robot.log").read_text()
        yield ep, certs
    finally:
        for p in (robot, hub):
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        hub_log.close()
        robot_log.close()


def _session(ep: str, certs: Path, user: str | None = None, password: str | None = None,
             *, tls_ca: bool = True):
    return open_session(SessionOptions(
        mode="client", connect=(ep,), config_file=str(DEPLOY / "station.json5"),
        tls_root_ca=str(certs / "ca.pem") if tls_ca else None, user=user, password=password))


class Watch:
    """What a session hears from the robot: states and alarms."""

    def __init__(self, client: RobotClient) -> None:
        self.states: list[m.RobotState] = []
        self.alarms: list[m.Alarm] = []
        self._lock = threading.Lock()
        client.on_state(self._state)
        client.on_alarm(self._alarm)

    def _state(self, s: m.RobotState) -> None:
        with self._lock:
            self.states.append(s)

    def _alarm(self, a: m.Alarm) -> None:
        with self._lock:
            self.alarms.append(a)


def test_an_authenticated_station_drives_the_robot_and_reads_alarms(field_net):
    ep, certs = field_net
    with _session(ep, certs, "station1", USERS["station1"]) as s:
        station = Station(s, "op1")
        c = station.robot("silo6", timeout_s=10)
        w = Watch(c)
        assert _wait(lambda: _try(c.call, "config"), 60, "an RPC reply").ok
        _wait(lambda: len(w.alarms) >= 2, 30, "live alarms")
        replay = c.call("alarms", m.AlarmsRequest(since_seq=0))
        assert replay.ok and replay.last_seq >= 2
        first = _wait(lambda: w.states and w.states[-1], 10, "telemetry")
        for _ in range(20):
            c.teleop(speed=0.05)
            time.sleep(0.1)
        moved = _wait(lambda: w.states[-1].true_pose.x > first.true_pose.x + 0.01, 10,
                      "the robot to move")
        assert moved


def _try(fn, *args):
    try:
        return fn(*args)
    except Exception:  # noqa: BLE001 - not reachable yet
        return None


@pytest.mark.parametrize("who", ["no credentials", "wrong password", "no TLS CA"])
def test_unauthenticated_sessions_are_refused_by_the_router(field_net, who):
    ep, certs = field_net
    user, pw, ca = {"no credentials": (None, None, True),
                    "wrong password": ("station1", "guess", True),
                    "no TLS CA": ("station1", USERS["station1"], False)}[who]
    # Client mode gives up when it cannot open a session with its router: nothing gets in.
    with pytest.raises(Exception, match="Unable to connect"):
        _session(ep, certs, user, pw, tls_ca=ca).close()


def test_plain_tcp_to_the_router_gets_nowhere(field_net):
    ep, certs = field_net
    tcp = ep.replace("tls/", "tcp/")
    with pytest.raises(Exception, match="Unable to connect"):
        open_session(SessionOptions(mode="client", connect=(tcp,))).close()


def test_an_unprivileged_user_can_neither_drive_nor_read_alarms(field_net):
    """``viewer`` is authenticated but not a station: access control lets it read the
    telemetry only. Its teleop stream and RPCs never reach the robot; alarms never reach it."""
    ep, certs = field_net
    with _session(ep, certs, "station1", USERS["station1"]) as ops:
        ref = Watch(RobotClient(ops, "silo6"))  # a real station watches the robot
        with _session(ep, certs, "viewer", USERS["viewer"]) as s:
            c = RobotClient(s, "silo6", station="intruder", timeout_s=2)
            w = Watch(c)
            _wait(lambda: len(w.states) >= 5, 30, "telemetry for the viewer")  # reads state
            # (an earlier test's teleop stream has ended: wait for its deadman)
            start = _wait(lambda: w.states[-1].safety.state != "teleop" and w.states[-1], 10,
                          "the robot out of teleop")
            with pytest.raises(RpcTimeout):
                c.call("estop")
            with pytest.raises(RpcTimeout):
                c.call("alarms", m.AlarmsRequest(since_seq=0))
            for _ in range(30):  # 3 s of teleop at 10 Hz: the deadman would never fire
                c.teleop(speed=0.05)
                time.sleep(0.1)
            n_ref = len(ref.alarms)
            assert n_ref >= 2, "the robot produced no alarm meanwhile: the test proves nothing"
            assert w.alarms == []
            window = [st for st in w.states if st.seq >= start.seq]
            assert len(window) >= 10
            for st in window:  # no command of the viewer ever took effect
                assert st.safety.state in ("idle", "stopped"), st.safety  # not teleop/estopped
                assert st.last_teleop_t == start.last_teleop_t
                assert st.speed == 0.0
