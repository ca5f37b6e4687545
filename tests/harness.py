"""The one test harness for real processes and Zenoh sessions (issue 12's hygiene item):
free ports, polling waits, subprocesses with logs (kill -9, SIGSTOP freeze), robot servers,
routers — ``python -m protocol.hub`` or the official ``zenohd`` (``$DYLEMA_ZENOHD``) — with
the field configuration of ``deploy/`` (certificates, password files, access control).

Imported as ``harness`` (``tests/`` is on ``sys.path`` through its conftest).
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
from collections.abc import Callable
from pathlib import Path

import zenoh

from protocol import messages as m
from protocol.client import RobotClient
from protocol.hub import SECURITY_LOG
from protocol.session import SessionOptions, open_session

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
PY = sys.executable
SCENARIO = {
    "seed": 1,
    "field": [[0, 0], [3, 0], [3, 2], [0, 2]],
    "start": {"x": 0.5, "y": 0.5, "yaw_deg": 0},
    "localization": "truth",
    "mission": {"type": "path", "points": [[0.5, 0.5], [1.0, 0.5]]},
}
"""A small simulated field: the robot servers' default scenario."""
ZENOHD_ENV = "DYLEMA_ZENOHD"
"""Path of an official ``zenohd`` binary (1.10.2, the wheel's version); tests that need it
skip without it."""


def free_port() -> int:
    """A TCP port free on the loopback now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for(pred: Callable[[], object], timeout: float, what: str, every: float = 0.05):
    """Poll ``pred`` until it returns a truthy value (returned) or fail naming ``what``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def quiet(pred: Callable[[], object], window: float, what: str, every: float = 0.05) -> None:
    """Fail if ``pred`` becomes truthy within ``window`` [s]: the observation window of a
    negative check (something that must *not* arrive), started after a positive control
    showed the path works."""
    deadline = time.monotonic() + window
    while time.monotonic() < deadline:
        v = pred()
        assert not v, f"{what}: {v!r}"
        time.sleep(every)


def zenohd_path() -> str | None:
    """The ``zenohd`` binary to use (``$DYLEMA_ZENOHD``), or None."""
    p = os.environ.get(ZENOHD_ENV)
    return p if p and os.access(p, os.X_OK) else None


class Proc:
    """A subprocess with its output in a log file: ``stop`` (SIGTERM), ``kill9``, and
    ``freeze`` / ``thaw`` (SIGSTOP / SIGCONT: a process that stops reading its sockets, e.g.
    a frozen router)."""

    def __init__(self, name: str, cmd: list[str], log: Path, ready: str | None = None,
                 timeout: float = 90.0, env: dict[str, str] | None = None) -> None:
        self.name, self.cmd, self.log = name, cmd, log
        self._out = open(log, "a")  # noqa: SIM115 - closed in stop()/kill9()
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=self._out, stderr=subprocess.STDOUT,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})})
        if ready is not None:
            wait_for(lambda: self._check(ready), timeout, f"{name}: {ready!r}", every=0.1)

    def _check(self, ready: str) -> bool:
        if self.proc.poll() is not None:
            raise AssertionError(f"{self.name} exited {self.proc.returncode}:\n{self.output()}")
        return ready in self.output()

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def freeze(self) -> None:
        self.proc.send_signal(signal.SIGSTOP)

    def thaw(self) -> None:
        self.proc.send_signal(signal.SIGCONT)

    def kill9(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait()
        self._out.close()

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)  # a frozen process cannot handle SIGTERM
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._out.close()
        return int(self.proc.returncode)


# ------------------------------------------------------------------------------------------
# The field configuration: certificates, password files, routers
# ------------------------------------------------------------------------------------------

def make_certs(out: Path, sans: list[str], clients: tuple[str, ...] = ()) -> Path:
    """CA, router certificate (``sans``) and client certificates (CN = name) in ``out``, with
    ``deploy/make-certs.sh``."""
    if shutil.which("openssl") is None:
        import pytest

        pytest.skip("openssl not installed (apt-get install -y openssl)")
    subprocess.run([str(DEPLOY / "make-certs.sh"), str(out), *sans], check=True,
                   capture_output=True, env={**os.environ, "CLIENTS": " ".join(clients)})
    return out


def write_users(tmp: Path, users: dict[str, str]) -> tuple[Path, dict[str, Path]]:
    """The router's ``user:password`` dictionary and one password file per user (mode 600:
    secrets never on the command line)."""
    d = tmp / "users.txt"
    d.write_text("".join(f"{u}:{p}\n" for u, p in users.items()))
    d.chmod(0o600)
    files = {}
    for u, p in users.items():
        f = tmp / f"{u}.password"
        f.write_text(p + "\n")
        f.chmod(0o600)
        files[u] = f
    return d, files


def export_config(src: Path, dst: Path, **over: object) -> Path:
    """Write router config ``src`` (JSON5, as zenoh reads it) to ``dst`` as plain JSON with
    the top-level sections replaced or merged by ``over`` (keys with ``/`` set nested
    values), so that ``zenohd -c dst`` and ``protocol.hub --config dst`` run the same
    configuration."""
    conf = zenoh.Config.from_file(str(src))
    for key, value in over.items():
        conf.insert_json5(key, json.dumps(value))
    out: dict[str, object] = {}
    for key in ("mode", "listen", "connect", "scouting", "transport", "access_control",
                "timestamping"):
        try:
            out[key] = json.loads(conf.get_json(key))
        except Exception:  # noqa: BLE001 - absent section
            continue
    dst.write_text(json.dumps(out, indent=1))
    return dst


class Router:
    """A router with a ``deploy/`` config, as ``kind`` "hub" (``python -m protocol.hub``) or
    "zenohd" (the official binary): same file, same flags' meaning."""

    def __init__(self, kind: str, tmp: Path, config: Path, listen: list[str],
                 certs: Path | None = None, users: Path | None = None,
                 netns: str | None = None) -> None:
        self.kind, self.listen = kind, listen
        over: dict[str, object] = {"listen/endpoints": listen}
        if certs is not None:
            tls = "transport/link/tls/"
            over |= {tls + "root_ca_certificate": str(certs / "ca.pem"),
                     tls + "listen_certificate": str(certs / "router.pem"),
                     tls + "listen_private_key": str(certs / "router-key.pem")}
        if users is not None:
            over["transport/auth/usrpwd/dictionary_file"] = str(users)
        cfg = export_config(config, tmp / f"router-{kind}.json", **over)
        prefix = ["ip", "netns", "exec", netns] if netns else []
        if kind == "zenohd":
            exe = zenohd_path()
            if exe is None:
                import pytest

                pytest.skip(f"no official router: set {ZENOHD_ENV}=/path/to/zenohd")
            cmd, ready = [exe, "-c", str(cfg)], "Zenoh can be reached at"
            log = SECURITY_LOG + ",zenohd=info,zenoh::net::runtime::orchestrator=info"
        else:
            cmd, ready = [PY, "-m", "protocol.hub", "--config", str(cfg)], "hub listening"
            log = SECURITY_LOG
        self.proc = Proc(f"router-{kind}", [*prefix, *cmd], tmp / f"router-{kind}.log",
                         ready=ready, env={"RUST_LOG": log})

    def stop(self) -> None:
        self.proc.stop()


# ------------------------------------------------------------------------------------------
# Robot servers and the clients that watch them
# ------------------------------------------------------------------------------------------

def write_scenario(tmp: Path, name: str = "scenario.json", **over: object) -> Path:
    """``SCENARIO`` with ``over`` replacing top-level keys, written to ``tmp/name``."""
    path = tmp / name
    path.write_text(json.dumps({**SCENARIO, **over}))
    return path


def sim_server(scenario: Path, outbox: Path, *, robot_id: str = "silo6", rate: float = 10.0,
               **kw: object):
    """An in-process robot server (``robot_server.server.RobotServer``) on a scenario's
    simulated hardware, built as ``python -m robot_server --sim`` builds it (map prior
    loaded)."""
    from robot_server.outbox import AlarmOutbox
    from robot_server.server import RobotServer, RuntimeParams
    from sim.hardware import simulated_robot

    loop = simulated_robot(scenario, AlarmOutbox(outbox, robot_id), robot_id=robot_id)
    return RobotServer(RuntimeParams(robot_id=robot_id, rate=rate), loop, **kw)  # type: ignore[arg-type]


class RobotProcess:
    """``python -m robot_server`` in a subprocess: listening on its own loopback port, or a
    client of ``connect`` (a hub). ``args`` extra flags; the log is ``tmp/<rid>.log``."""

    def __init__(self, tmp: Path, rid: str = "silo6", *, rate: float = 1.0,
                 args: tuple[str, ...] = (), scenario: Path | None = None,
                 connect: str | None = None, outbox: Path | None = None,
                 ready: bool = False) -> None:
        self.rid = rid
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        scenario = scenario or write_scenario(tmp)
        self.log = tmp / f"{rid}.log"
        self.outbox = outbox or tmp / f"{rid}.sqlite"
        net = (["--mode", "client", "--connect", connect] if connect
               else ["--listen", self.endpoint])
        cmd = [PY, "-m", "robot_server", "--sim", str(scenario), "--robot-id", rid, *net,
               "--outbox", str(self.outbox), "--rate", str(rate), *args]
        self._proc = Proc(f"robot {rid}", cmd, self.log,
                          ready=f"robot {rid} up" if ready else None)
        self.proc = self._proc.proc

    def alive(self) -> bool:
        return self._proc.alive()

    def stop(self) -> int:
        return self._proc.stop()

    def kill9(self) -> None:
        self._proc.kill9()

    def output(self) -> str:
        return self._proc.output()


class Hub(Proc):
    """``python -m protocol.hub`` on a free loopback port (``endpoint``)."""

    def __init__(self, tmp: Path, name: str = "hub") -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        super().__init__(name, [PY, "-m", "protocol.hub", "--listen", self.endpoint],
                         tmp / f"{name}.log", ready="hub listening")


def client_session(*endpoints: str, mode: str = "peer"):
    """A session on the loopback connected to ``endpoints`` (peer, or client of a hub)."""
    if mode == "client":
        return open_session(SessionOptions(mode="client", connect=tuple(endpoints)))
    return open_session(SessionOptions(connect=tuple(endpoints)))


def wait_ready(client: RobotClient, robot: RobotProcess, timeout: float = 60.0) -> None:
    """Until the robot answers an RPC (it has built its simulator and opened its session)."""
    def ready() -> bool:
        assert robot.alive(), f"robot {robot.rid} exited:\n{robot.output()}"
        try:
            return client.call("config").ok
        except (TimeoutError, Exception):  # noqa: BLE001 - not up yet
            return False
    wait_for(ready, timeout, f"robot {robot.rid} to answer")


class StateLog:
    """Every ``RobotState``, ``Event`` and live ``Alarm`` of one robot received, in order,
    with the station's monotonic receive time of each state (thread-safe)."""

    def __init__(self, client: RobotClient, *, alarms: bool = False) -> None:
        self._lock = threading.Lock()
        self.states: list[m.RobotState] = []
        self.received: list[float] = []
        self.events: list[m.Event] = []
        self.alarms: list[m.Alarm] = []
        client.on_state(self._add)
        client.on_event(self._add_event)
        if alarms:
            client.on_alarm(self._add_alarm)

    def _add(self, s: m.RobotState) -> None:
        with self._lock:
            self.states.append(s)
            self.received.append(time.monotonic())

    def _add_event(self, e: m.Event) -> None:
        with self._lock:
            self.events.append(e)

    def _add_alarm(self, a: m.Alarm) -> None:
        with self._lock:
            self.alarms.append(a)

    def snapshot(self) -> list[m.RobotState]:
        with self._lock:
            return list(self.states)

    def timed(self) -> list[tuple[m.RobotState, float]]:
        """Every state with its station monotonic receive time [s]."""
        with self._lock:
            return list(zip(self.states, self.received, strict=True))

    def last(self) -> m.RobotState | None:
        with self._lock:
            return self.states[-1] if self.states else None

    def wait(self, pred: Callable[[m.RobotState], bool], timeout: float, what: str
             ) -> m.RobotState:
        def check():
            s = self.last()
            return s if s is not None and pred(s) else None
        try:
            return wait_for(check, timeout, what)
        except AssertionError as e:
            # Say where the robot stood: a timeout alone does not tell a slow robot from one
            # paused or stopped for good (and the last events, which say why).
            s = self.last()
            where = ("no state received" if s is None else
                     f"last state {s.safety.state}/{s.safety.reason} at tick {s.tick}")
            with self._lock:
                said = [ev.text for ev in self.events[-5:]]
            raise AssertionError(f"{e} ({where}; last events: {said})") from None
