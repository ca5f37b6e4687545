"""Soak: a long simulated mission with the robot server's memory (RSS) and open file
descriptors sampled — both must stay flat after the warm-up (issue 9).

    python bench/soak.py [--sim-hours 8] [--rate 100] [--out bench/results/soak.json]

Runs ``python -m robot_server`` (kinematic simulator, drill alarms every 30 s of robot time
so the outbox and the alarm path work all along) and, as the station, loops path missions
(there and back, 2 m each way) until the robot clock reaches ``--sim-hours``. Samples
``/proc/<pid>/status`` VmRSS and ``/proc/<pid>/fd`` every ``--sample-s`` wall seconds.
Prints a table; writes JSON. The baseline is the same run's warm-up: growth is measured from
the end of the warm-up (first 10 % of robot time) to the end, and its first half is compared
with its second half (a leak grows in both; a cache that fills settles in the first).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from protocol import messages as m  # noqa: E402
from protocol.client import Station  # noqa: E402
from protocol.session import SessionOptions, open_session  # noqa: E402

SCENARIO = {"seed": 11, "field": [[0, 0], [4, 0], [4, 2], [0, 2]],
            "start": {"x": 0.5, "y": 1.0, "yaw_deg": 0}, "localization": "truth",
            "mission": {"type": "path", "points": [[0.5, 1.0], [2.5, 1.0]]}}
LEGS = ([(0.5, 1.0), (2.5, 1.0)], [(2.5, 1.0), (0.5, 1.0)])


def proc_sample(pid: int) -> tuple[float, int]:
    """(RSS [MiB], open file descriptors) of process ``pid``."""
    rss_kb = 0
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            rss_kb = int(line.split()[1])
    return rss_kb / 1024.0, len(os.listdir(f"/proc/{pid}/fd"))


def run(sim_hours: float, rate: float, sample_s: float, workdir: Path) -> dict:
    """Run the soak; returns the samples and the verdict."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    sc = workdir / "soak.json"
    sc.write_text(json.dumps(SCENARIO))
    log = open(workdir / "robot.log", "w")  # noqa: SIM115
    robot = subprocess.Popen(
        [sys.executable, "-m", "robot_server", "--sim", str(sc), "--robot-id", "soak",
         "--listen", ep, "--outbox", str(workdir / "outbox.sqlite"), "--rate", str(rate),
         "--drill-alarms-every", "30"], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    samples: list[dict] = []
    last: list[m.RobotState] = []
    lock = threading.Lock()
    try:
        with open_session(SessionOptions(connect=(ep,))) as session:
            c = Station(session, "soak-station").robot("soak", timeout_s=10)

            def on_state(st: m.RobotState) -> None:
                with lock:
                    last[:] = [st]
            c.on_state(on_state)
            end = time.monotonic() + 120
            while time.monotonic() < end:
                try:
                    if c.call("config").ok:
                        break
                except Exception:  # noqa: BLE001 - starting
                    time.sleep(0.2)
            missions, n, t_sim, next_sample = 0, 0, 0.0, 0.0
            while t_sim < sim_hours * 3600.0:
                assert robot.poll() is None, (workdir / "robot.log").read_text()[-2000:]
                with lock:
                    st = last[0] if last else None
                t_sim = st.t if st else 0.0
                if st is not None and st.safety.state == "idle":
                    pts = LEGS[n % 2]
                    n += 1
                    if c.call("mission.load", m.MissionLoadRequest(
                            mission=m.PathMission(points=pts), speed_mps=0.05)).ok:
                        c.call("mission.start")
                        missions += 1
                if time.monotonic() >= next_sample:
                    rss, fds = proc_sample(robot.pid)
                    samples.append({"wall_s": time.monotonic(), "sim_s": t_sim,
                                    "rss_mib": rss, "fds": fds, "missions": missions})
                    next_sample = time.monotonic() + sample_s
                time.sleep(0.2)
            rss, fds = proc_sample(robot.pid)  # the end of the run
            samples.append({"wall_s": time.monotonic(), "sim_s": t_sim, "rss_mib": rss,
                            "fds": fds, "missions": missions})
    finally:
        robot.send_signal(signal.SIGTERM)
        robot.wait(30)
        log.close()
    return summarize(samples, sim_hours)


def summarize(samples: list[dict], sim_hours: float) -> dict:
    """Growth after warm-up (first 10 % of robot time), first vs second half."""
    total = samples[-1]["sim_s"]
    warm = [s for s in samples if s["sim_s"] >= 0.1 * total]
    mid = [s for s in warm if s["sim_s"] >= 0.55 * total] or warm
    rss0, rss_mid, rss1 = warm[0]["rss_mib"], mid[0]["rss_mib"], warm[-1]["rss_mib"]
    fds = [s["fds"] for s in warm]
    wall = samples[-1]["wall_s"] - samples[0]["wall_s"]
    out = {
        "sim_hours": total / 3600.0, "wall_s": wall, "rate_achieved": total / max(wall, 1e-9),
        "missions": samples[-1]["missions"], "samples": len(samples),
        "rss_after_warmup_mib": rss0, "rss_end_mib": rss1, "rss_max_mib":
            max(s["rss_mib"] for s in warm),
        "rss_growth_first_half_mib": rss_mid - rss0, "rss_growth_second_half_mib": rss1 - rss_mid,
        "fds_min": min(fds), "fds_max": max(fds),
    }
    out["flat"] = (abs(out["rss_growth_second_half_mib"]) <= 5.0
                   and out["fds_max"] - out["fds_min"] <= 2)
    out["series"] = samples
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sim-hours", type=float, default=8.0)
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--sample-s", type=float, default=5.0, help="wall seconds between samples")
    p.add_argument("--out", default=str(ROOT / "bench/results/soak.json"))
    ns = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="soak-") as d:
        res = run(ns.sim_hours, ns.rate, ns.sample_s, Path(d))
    print(f"{'quantity':34s} value")
    for k, v in res.items():
        if k != "series":
            print(f"{k:34s} {v:.2f}" if isinstance(v, float) else f"{k:34s} {v}")
    Path(ns.out).parent.mkdir(parents=True, exist_ok=True)
    Path(ns.out).write_text(json.dumps(res, indent=1))
    return 0 if res["flat"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
