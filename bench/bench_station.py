"""Benchmark: the operator station (issue 7).

1. **Station CPU** (``python -m operator_ui`` in its own process, /proc utime+stime over
   ``--cpu-s`` seconds, one headless Chromium page connected): idle with no robot (baseline,
   same run), with one robot server on the simulator publishing telemetry at 20 Hz, and with
   the same robot plus 10,000 alarms stored and drawn in the scene.
2. **Telemetry sample → scene update latency**: a publisher puts real ``RobotState``
   payloads at 20 Hz over Zenoh (loopback); the station, in this process, decodes each one,
   updates the fleet and the robot's scene nodes; latency = time the scene update was queued
   to the browser − time the sample was published (same monotonic clock), p50/p99. Baseline
   in the same run: a bare Zenoh subscriber on the same publisher (transport only).
3. **Page load time** in headless Chromium: ``goto`` → the station's E-STOP button
   shown, median of ``--loads`` fresh profiles.

``python bench/bench_station.py [--cpu-s 20] [--samples 400] [--loads 3]`` prints a table and
writes ``bench/results/bench_station.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from db.store import AlarmIn, Store  # noqa: E402
from operator_ui.app import Station, StationParams  # noqa: E402
from protocol import codec, keys  # noqa: E402
from protocol import messages as m  # noqa: E402
from protocol.session import SessionOptions, open_session  # noqa: E402
from robot_server.model import LEG_NAMES, SILO6  # noqa: E402

SCENARIO = ROOT / "scenarios" / "station_demo.json"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--enable-unsafe-swiftshader",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def pct(a: list[float] | np.ndarray, q: float) -> float:
    a = np.asarray(a, float)
    return float(np.percentile(a, q)) if len(a) else float("nan")


def cpu_seconds(pid: int) -> float:
    """utime + stime [s] of process ``pid`` (all its threads)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def synthetic_alarms(n: int, rid: str = "bench-robot", seed: int = 1) -> list[AlarmIn]:
    """``n`` alarms spread over a 40 m × 25 m field (seeded)."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform([0, 0], [40, 25], size=(n, 2))
    return [AlarmIn(id=f"{rid}-{i + 1}", seq=i + 1, t=1.7e9 + i, robot_id=rid,
                    mission_id=None, x=float(x), y=float(y), sigma_m=0.02, signal=1.0,
                    fix_quality=4) for i, (x, y) in enumerate(xy)]


class Browser:
    """One headless Chromium (playwright) for the whole run."""

    def __init__(self) -> None:
        from playwright.sync_api import sync_playwright

        self._pw = sync_playwright().start()
        self._dirs: list[str] = []

    def load(self, url: str) -> tuple[object, float]:
        """Open ``url`` in a fresh profile; returns (context, seconds to a usable page)."""
        d = tempfile.mkdtemp(prefix="bench-chromium-")
        self._dirs.append(d)
        ctx = self._pw.chromium.launch_persistent_context(
            d, executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True,
            viewport={"width": 1400, "height": 900})
        page = ctx.new_page()
        t0 = time.perf_counter()
        page.goto(url)
        # The station's own controls arrive over the websocket: seeing them = connected.
        page.get_by_role("button", name="E-STOP", exact=True).wait_for(timeout=120_000)
        return ctx, time.perf_counter() - t0

    def close(self) -> None:
        self._pw.stop()
        for d in self._dirs:
            shutil.rmtree(d, ignore_errors=True)


# ------------------------------------------------------------------ 1. CPU
def station_cpu(browser: Browser, cpu_s: float, robot: bool, alarms: int, tmp: Path) -> dict:
    db = tmp / f"cpu-{int(robot)}-{alarms}.db"
    if alarms:
        with Store(db) as s:
            s.insert_alarms(synthetic_alarms(alarms))
    zport, wport = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    st = subprocess.Popen([sys.executable, "-m", "operator_ui", "--port", str(wport),
                           "--db", str(db), "--listen", endpoint],
                          cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    procs = [st]
    ctx = None
    try:
        url = None
        for line in st.stdout:  # type: ignore[union-attr]
            if "open http" in line:
                url = line.split("open ", 1)[1].strip()
                break
        assert url, "station did not start"
        threading.Thread(target=lambda: [None for _ in st.stdout], daemon=True).start()  # type: ignore[union-attr]
        if robot:
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "robot_server", "--sim", str(SCENARIO), "--robot-id",
                 "bench-1", "--state-rate", "20", "--period", "0.05",
                 "--outbox", str(tmp / "outbox.sqlite"),
                 "--connect", endpoint], cwd=ROOT, stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL))
        ctx, _ = browser.load(url)
        time.sleep(8.0)  # robot up, alarms drawn, page settled
        # Count the telemetry actually arriving (the rate the station had to render).
        n = [0]
        z = open_session(SessionOptions(connect=(endpoint,)))
        sub = z.declare_subscriber(keys.ALL_ROBOTS_STATE, lambda _s: n.__setitem__(0, n[0] + 1))
        time.sleep(1.0)
        n[0] = 0
        c0, t0 = cpu_seconds(st.pid), time.perf_counter()
        time.sleep(cpu_s)
        c1, t1 = cpu_seconds(st.pid), time.perf_counter()
        rate = n[0] / (t1 - t0)
        sub.undeclare()
        z.close()
        return {"robot_20hz": robot, "alarms": alarms, "telemetry_hz": rate,
                "cpu_pct": 100 * (c1 - c0) / (t1 - t0)}
    finally:
        if ctx is not None:
            ctx.close()  # type: ignore[attr-defined]
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()


# ------------------------------------------------------------------ 2. latency
def robot_state(rid: str, seq: int, t: float) -> m.RobotState:
    robot = SILO6()
    q, _ = robot.inverse_kinematics(robot.nominal_feet())
    feet = robot.nominal_feet()
    x = 0.5 + 0.002 * seq
    legs = tuple(
        m.LegState(name=n, phase="support", support=bool(i % 2 == seq // 10 % 2),
                   foot=(float(x + feet[i, 0]), float(0.5 + feet[i, 1]), 0.0),
                   joints=tuple(float(v) for v in q[i]))
        for i, n in enumerate(LEG_NAMES))
    return m.RobotState(
        robot_id=rid, t=t, tick=seq, seq=seq, pose=m.Pose(x=x, y=0.5, z=0.3),
        cov=(1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 1e-4), localization="ekf", gait="crab",
        crab_angle=0.0, speed=0.05, yaw_rate=0.0, body_speed=0.05, stability_margin=0.1,
        kinematic_margin=0.05, stop_reason="none", legs=legs, fix_quality=4, hdop=0.9,
        mission=None, safety=m.SafetyInfo(state="teleop"))


def latency(samples: int, tmp: Path) -> dict:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    station = Station(StationParams(port=free_port(), db_path=str(tmp / "lat.db"),
                                    station_id="bench"), SessionOptions(listen=(endpoint,)))
    pub_s = open_session(SessionOptions(connect=(endpoint,)))
    raw_s = open_session(SessionOptions(connect=(endpoint,)))
    sent: dict[int, float] = {}
    raw: dict[int, float] = {}
    rid = "bench-lat"

    def on_raw(sample: object) -> None:
        st = codec.decode(sample.payload, m.RobotState)  # type: ignore[attr-defined]
        raw[st.seq] = time.monotonic()

    sub = raw_s.declare_subscriber(keys.state(rid), on_raw)
    pub = pub_s.declare_publisher(keys.state(rid))
    try:
        time.sleep(1.5)  # sessions meet
        payloads = [codec.encode(robot_state(rid, i, float(i) / 20)) for i in range(samples)]
        for i, data in enumerate(payloads):
            sent[i] = time.monotonic()
            pub.put(data)
            time.sleep(0.05)  # 20 Hz
        time.sleep(0.5)
        drawn = {seq: t_drawn for _, seq, _, t_drawn in station.draw_log}
        lat_scene = [1e3 * (drawn[s] - sent[s]) for s in sent if s in drawn]
        lat_raw = [1e3 * (raw[s] - sent[s]) for s in sent if s in raw]
        return {"samples": samples, "received_scene": len(lat_scene),
                "received_raw": len(lat_raw),
                "scene_p50_ms": pct(lat_scene, 50), "scene_p99_ms": pct(lat_scene, 99),
                "raw_p50_ms": pct(lat_raw, 50), "raw_p99_ms": pct(lat_raw, 99)}
    finally:
        sub.undeclare()
        pub.undeclare()
        pub_s.close()
        raw_s.close()
        station.close()


# ------------------------------------------------------------------ 3. page load
def page_load(browser: Browser, loads: int, tmp: Path) -> dict:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    station = Station(StationParams(port=free_port(), db_path=str(tmp / "load.db"),
                                    station_id="bench-load"), SessionOptions(listen=(endpoint,)))
    times = []
    try:
        for _ in range(loads):
            ctx, dt = browser.load(station.url)
            times.append(dt)
            ctx.close()  # type: ignore[attr-defined]
    finally:
        station.close()
    return {"loads": loads, "median_s": float(np.median(times)), "max_s": float(max(times)),
            "all_s": times}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cpu-s", type=float, default=20.0)
    ap.add_argument("--samples", type=int, default=400)
    ap.add_argument("--loads", type=int, default=3)
    ap.add_argument("--alarms", type=int, default=10_000)
    ns = ap.parse_args()
    out: dict = {"machine": {"cpus": os.cpu_count(), "load_avg_1m": os.getloadavg()[0]}}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        out["latency"] = latency(ns.samples, tmp)
        browser = Browser()
        try:
            out["page_load"] = page_load(browser, ns.loads, tmp)
            out["cpu"] = [station_cpu(browser, ns.cpu_s, False, 0, tmp),
                          station_cpu(browser, ns.cpu_s, True, 0, tmp),
                          station_cpu(browser, ns.cpu_s, True, ns.alarms, tmp)]
        finally:
            browser.close()
    lat, pl = out["latency"], out["page_load"]
    print("| measurement | value | baseline (same run) |")
    print("|---|---|---|")
    print(f"| sample → scene update p50 / p99 | {lat['scene_p50_ms']:.2f} / "
          f"{lat['scene_p99_ms']:.2f} ms | bare Zenoh subscriber {lat['raw_p50_ms']:.2f} / "
          f"{lat['raw_p99_ms']:.2f} ms |")
    print(f"| page load (goto → E-STOP shown) median / max | {pl['median_s']:.2f} / "
          f"{pl['max_s']:.2f} s | – |")
    base = out["cpu"][0]["cpu_pct"]
    for c in out["cpu"][1:]:
        print(f"| station CPU, robot at {c['telemetry_hz']:.1f} Hz, {c['alarms']} alarms | "
              f"{c['cpu_pct']:.1f} % | "
              f"idle station {base:.1f} % |")
    mach = out["machine"]
    print(f"(machine: {mach['cpus']} CPUs, 1-min load {mach['load_avg_1m']:.1f})")
    res = ROOT / "bench" / "results"
    res.mkdir(parents=True, exist_ok=True)
    (res / "bench_station.json").write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
