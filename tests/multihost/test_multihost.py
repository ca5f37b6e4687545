"""A real distributed deployment on one machine: four hosts built with ``ip netns`` and veth
pairs — the robot, the router on the base vehicle and two operator stations — each process
in its own network namespace, talking only through the router, with the field configuration
of ``deploy/`` (TLS with a private CA, user/password, access control; docs/deployment.md).

The router is the project's ``protocol.hub`` or, with ``$DYLEMA_ZENOHD``, the official
``zenohd`` (same ``deploy/router.json5``). The test runs a mission through the router, lets an
impostor with another robot's credentials forge the robot's state, alarms, teleop and a
station token from a station's host (none of it arrives; the zones do), cuts a station's
link (the robot goes on: the other station is still there; the cut station replays the
alarms it missed), then cuts the robot's radio link (``ip link set … down``): the robot
pauses on link loss and resumes on the operator's command once the link is back. The pause
must come within ``PAUSE_BOUND_S`` of the cut, over TLS (the field configuration) as over
plain TCP. It ends with the fault suite's check: every alarm of the robot's outbox in the
station database exactly once, robot in a safe state.

Needs root and iproute2 (skipped otherwise). Namespaces are named ``dymh<pid>-…`` and removed
even when the test fails; addresses are private (10.213.0.0/16) and exist only inside them.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from contextlib import closing
from pathlib import Path

import pytest
from harness import Router, make_certs, write_users

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
PORT = 7447
USERS = {"silo6": "robot-pw-1", "silo6-b": "robot-pw-2", "station1": "station-pw-1",
         "station2": "station-pw-2"}
HOSTS = {"robot": 1, "st1": 2, "st2": 3}  # leaf -> subnet 10.213.<n>.0/24; router is .1
PATH = [(0.5, 0.5), (1.3, 0.5), (1.3, 0.9), (0.5, 0.9)]
SCENARIO = {"seed": 5, "field": [[0, 0], [3, 0], [3, 2], [0, 2]],
            "start": {"x": 0.5, "y": 0.5, "yaw_deg": 0}, "localization": "truth",
            "mission": {"type": "path", "points": [[0.5, 0.5], [1.0, 0.5]]}}
#: The robot must pause within this long [s] of its radio link going silent: the stations'
#: heartbeats stop reaching it, and it counts them lost after ``link_timeout_s`` (1.5 s by
#: default) whatever the transport does (a silent TLS link outlives Zenoh's lease).
PAUSE_BOUND_S = 3.0
CUT_S = 4.0

pytestmark = pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("ip") is None,
    reason="needs root and iproute2 (`ip netns`) to build the network namespaces")


def sh(*cmd: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, check=check, capture_output=True, text=True)


class Net:
    """The namespaces and veth pairs of one test run."""

    def __init__(self) -> None:
        self.tag = f"dymh{os.getpid() % 100000}"
        self.ns = {h: f"{self.tag}-{h}" for h in ("router", *HOSTS)}
        self.created: list[str] = []

    def router_ip(self, host: str) -> str:
        return f"10.213.{HOSTS[host]}.1"

    def veth(self, host: str) -> str:
        return f"{self.tag}{host[:2]}{HOSTS[host]}"[:15]  # the router's end, toward host

    def build(self) -> None:
        for ns in self.ns.values():
            sh("ip", "netns", "add", ns)
            self.created.append(ns)
            sh("ip", "-n", ns, "link", "set", "lo", "up")
        for host, n in HOSTS.items():
            a, b = self.veth(host), f"{self.veth(host)}x"[:15]
            sh("ip", "link", "add", a, "netns", self.ns["router"], "type", "veth", "peer",
               "name", b, "netns", self.ns[host])
            sh("ip", "-n", self.ns["router"], "addr", "add", f"10.213.{n}.1/24", "dev", a)
            sh("ip", "-n", self.ns[host], "addr", "add", f"10.213.{n}.2/24", "dev", b)
            sh("ip", "-n", self.ns["router"], "link", "set", a, "up")
            sh("ip", "-n", self.ns[host], "link", "set", b, "up")

    def link(self, host: str, up: bool) -> None:
        """Cut or restore ``host``'s link to the router (the router's end of the veth)."""
        sh("ip", "-n", self.ns["router"], "link", "set", self.veth(host),
           "up" if up else "down")

    def destroy(self) -> None:
        for ns in self.created:
            pids = sh("ip", "netns", "pids", ns, check=False).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (ProcessLookupError, ValueError):
                    pass
            sh("ip", "netns", "del", ns, check=False)
        self.created.clear()


class Host:
    """A process run in a namespace with ``ip netns exec``."""

    def __init__(self, net: Net, host: str, cmd: list[str], log: Path, *, stdin: bool = False):
        self.log = log
        self._out = open(log, "w")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            ["ip", "netns", "exec", net.ns[host], *cmd], cwd=ROOT,
            stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
            stdout=subprocess.PIPE if stdin else self._out, stderr=self._out, text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def wait_output(self, text: str, timeout: float) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            assert self.proc.poll() is None, self.log.read_text()
            if text in self.log.read_text():
                return
            time.sleep(0.1)
        raise AssertionError(f"{self.log.name}: no {text!r} in {timeout} s:\n"
                             f"{self.log.read_text()}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._out.close()


class Operator(Host):
    """``operator_proc.py``: one JSON command in, one JSON answer out."""

    def ask(self, **cmd) -> dict:
        self.proc.stdin.write(json.dumps(cmd) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        assert line, f"operator died:\n{self.log.read_text()}"
        return json.loads(line)

    def call(self, verb: str, req: dict | None = None, timeout: float = 60.0) -> dict:
        end = time.monotonic() + timeout
        while True:
            r = self.ask(op="call", verb=verb, req=req)
            if r.get("ok") or "Timeout" not in str(r.get("error")) or time.monotonic() > end:
                return r
            time.sleep(0.5)


@pytest.fixture
def net():
    n = Net()
    for ns in sh("ip", "netns", "list").stdout.split("\n"):  # leftovers of killed runs
        name = ns.split(" ")[0]
        if name.startswith("dymh") and name.split("-")[0] == n.tag:
            sh("ip", "netns", "del", name, check=False)
    try:
        n.build()
        yield n
    finally:
        n.destroy()
    assert not [ns for ns in sh("ip", "netns", "list").stdout.split("\n") if n.tag in ns]


def _alarms(db: Path, table: str, robot: str | None = None) -> list[tuple[int, str]]:
    if not db.exists():
        return []
    with closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True)) as c:
        q = f"SELECT seq, id FROM {table}" + (" WHERE robot_id = ?" if robot else "")
        try:
            return c.execute(q + " ORDER BY seq", (robot,) if robot else ()).fetchall()
        except sqlite3.OperationalError:  # the station has not created its tables yet
            return []


def _until(pred, timeout: float, what: str):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.mark.parametrize(("proto", "router_kind"), [
    # Plain TCP through the hub runs the same logic as TLS (24 s): the long suite.
    ("tls", "hub"), ("tls", "zenohd"),
    pytest.param("tcp", "hub", marks=[pytest.mark.slow, pytest.mark.long])])
def test_mission_through_the_router_survives_link_cuts(net, tmp_path, proto, router_kind):
    certs = tmp_path / "certs"
    sans = [f"IP:{net.router_ip(h)}" for h in HOSTS]
    make_certs(certs, sans)
    users, passwords = write_users(tmp_path, USERS)
    scenario = tmp_path / "scenario.json"
    scenario.write_text(json.dumps(SCENARIO))
    outbox, station_db = tmp_path / "outbox.sqlite", tmp_path / "station1.sqlite"
    py = sys.executable
    tls = ("--tls-root-ca", str(certs / "ca.pem"))

    def client(host: str, user: str) -> list[str]:
        return ["--config", str(DEPLOY / ("robot.json5" if host == "robot" else
                                          "station.json5")), "--mode", "client",
                "--connect", f"{proto}/{net.router_ip(host)}:{PORT}", *tls, "--user", user,
                "--password-file", str(passwords[user])]  # never a secret on argv

    procs: list = []
    try:
        # The project's hub or the official zenohd, with the same deploy/router.json5.
        router = Router(router_kind, tmp_path, DEPLOY / "router.json5",
                        [f"{proto}/{net.router_ip(h)}:{PORT}" for h in HOSTS], certs, users,
                        netns=net.ns["router"])
        procs.append(router)
        robot = Host(net, "robot", [
            py, "-m", "robot_server", "--sim", str(scenario), "--robot-id", "silo6",
            "--outbox", str(outbox), "--rate", "10", "--drill-alarms-every", "2",
            *client("robot", "silo6")], tmp_path / "robot.log")
        procs.append(robot)
        st1 = Host(net, "st1", [py, str(ROOT / "tests/faults/station_proc.py"), "--db",
                                str(station_db), "--robot", "silo6", "--sid", "station1",
                                *client("st1", "station1")], tmp_path / "st1.log")
        procs.append(st1)
        op = Operator(net, "st2", [py, str(ROOT / "tests/multihost/operator_proc.py"),
                                   "--robot", "silo6", "--sid", "station2",
                                   *client("st2", "station2")], tmp_path / "st2.log",
                      stdin=True)
        procs.append(op)
        robot.wait_output("robot silo6 up", 90)
        st1.wait_output("station up", 60)
        assert op.proc.stdout.readline().strip().startswith('{"ok": true')

        load = op.call("mission.load", {"mission": {"type": "path", "points": PATH},
                                        "speed_mps": 0.05, "mission_id": "mh1"})
        assert load["ok"], load
        assert op.call("mission.start", {"mission_id": "mh1"})["ok"]
        running = op.ask(op="wait", state="mission", min_segment=1, timeout=90)
        assert running["ok"], running
        assert running["state"]["safety"]["stations"] == 2

        # 0. An impostor on station 2's host with another robot's credentials forges the
        #    robot's state and alarms, drives it and declares a station token for 3 s: the
        #    router lets none of it through; the zones do reach the stations.
        forger = Operator(net, "st2", [py, str(ROOT / "tests/multihost/operator_proc.py"),
                                       "--robot", "silo6", "--sid", "ghost",
                                       *client("st2", "silo6-b")], tmp_path / "forger.log",
                          stdin=True)
        procs.append(forger)
        assert forger.proc.stdout.readline().strip().startswith('{"ok": true')
        assert forger.ask(op="forge", seconds=3)["sent"] >= 20
        after = op.ask(op="wait", state="mission", timeout=30)
        assert after["ok"] and after["state"]["safety"]["stations"] == 2, after
        seen = op.ask(op="seen")
        assert seen["forged"] == [] and seen["zones"] > 0, seen
        assert not [i for _, i in _alarms(station_db, "alarms") if "forged" in i]
        forger.stop()
        procs.remove(forger)

        # 1. Station 1's link goes: the robot carries on (station 2 is there); station 1
        #    misses alarms and replays them when its link is back.
        net.link("st1", up=False)
        one = op.ask(op="wait", state="mission", timeout=30)
        _until(lambda: len(_alarms(outbox, "alarm")) > len(_alarms(station_db, "alarms")) + 1,
               60, "alarms that station 1 misses")
        still = op.ask(op="wait", state="mission", timeout=10)
        assert still["ok"] and one["ok"]
        net.link("st1", up=True)
        _until(lambda: _alarms(station_db, "alarms", "silo6") == _alarms(outbox, "alarm"), 60,
               "station 1 to replay what it missed")

        # 2. The robot's radio link goes: it pauses (link lost) within PAUSE_BOUND_S, during
        #    the cut; when the link is back the operators see it paused, and it resumes only
        #    on their command.
        pre = op.ask(op="wait", state="mission", timeout=10)
        assert pre["ok"], pre
        t_cut = time.monotonic()
        net.link("robot", up=False)
        time.sleep(CUT_S)
        assert op.ask(op="wait", state="mission", timeout=2)["error"] == "timeout"  # cut off
        net.link("robot", up=True)
        t_restore = time.monotonic()
        paused = op.ask(op="wait", state="paused", fresh=False, timeout=60)
        t_seen = time.monotonic()
        assert paused["ok"], paused
        sp = paused["state"]
        assert sp["safety"]["reason"] == "station_link_lost"
        # The robot's uptime [s] from its last state heard before the cut to the pause: an
        # upper bound of cut -> pause. The cut lasted CUT_S + 2 s, so a pause within the bound
        # happened while the robot was cut off (not when the link came back).
        to_safe = sp["safety"]["since"] - pre["state"]["uptime"]
        assert 0.0 < to_safe <= PAUSE_BOUND_S, (
            f"paused {to_safe:.2f} s after the cut ({proto}), bound {PAUSE_BOUND_S} s")
        assert paused["state"]["mission"]["progress"] < 1.0  # the mission is not over
        # It stays paused after the link is back, and counts the station again (its token and
        # heartbeats through the restored link) before a resume is accepted.
        again = op.ask(op="wait", state="paused", min_stations=1, timeout=30)
        assert again["ok"], ("it must stay paused after the link is back", again)
        resumed = op.call("mission.resume", {"mission_id": "mh1"})
        assert resumed["ok"] and resumed["safety"]["state"] == "mission", resumed
        done = op.ask(op="wait", state="idle", reason="mission_done", timeout=240)
        assert done["ok"], done
        end = done["state"]["true_pose"]
        assert abs(end["x"] - PATH[-1][0]) < 0.1 and abs(end["y"] - PATH[-1][1]) < 0.1
        _until(lambda: _alarms(station_db, "alarms", "silo6") == _alarms(outbox, "alarm"), 60,
               "station 1 to hold every alarm")
        seqs = [s for s, _ in _alarms(outbox, "alarm")]
        assert seqs == list(range(1, len(seqs) + 1)) and len(seqs) >= 10
        print(f"multi-host ({proto}, {router_kind}): {len(seqs)} alarms; robot link cut "
              f"{t_restore - t_cut:.1f} s; paused {to_safe:.1f} s after the cut; seen "
              f"{t_seen - t_restore:.1f} s after the restore; mission done at t = "
              f"{done['state']['t']:.1f} s (robot)")
    finally:
        for p in reversed(procs):
            p.stop()
