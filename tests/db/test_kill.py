"""Kill the station's writer with SIGKILL in the middle of a burst of alarms, restart and
replay: every alarm is stored exactly once (DESIGN "Alarms are never lost")."""

import json
import os
import signal
import sqlite3
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

from db.store import AlarmIn, Store

ROOT = Path(__file__).resolve().parents[2]
N = 1500


def burst(seed: int = 5) -> list[dict]:
    """A robot's outbox: N alarms with seeded positions (protocol Alarm fields)."""
    rng = np.random.default_rng(seed)
    return [{"id": f"R2-{k}", "seq": k, "t": 1.7e9 + 0.1 * k, "robot_id": "R2",
             "mission_id": "M1", "x": float(rng.uniform(0, 40)), "y": float(rng.uniform(0, 30)),
             "sigma_m": 0.011, "signal": float(rng.uniform(1, 50)), "fix_quality": 4,
             "hdop": 0.8, "datum": {"epsg": 32630, "easting": 459059.7,
                                    "northing": 4462629.82}} for k in range(1, N + 1)]


def ingest(db: Path, lines: list[str], kill_after: int | None) -> list[str]:
    """Run ``python -m db ingest --ack`` on ``lines``; SIGKILL it after ``kill_after`` acks.
    Returns the ids it acknowledged (committed)."""
    proc = subprocess.Popen([sys.executable, "-m", "db", "ingest", "--db", str(db), "--ack"],
                            cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)

    def feed() -> None:
        try:
            for line in lines:
                proc.stdin.write(line + "\n")
            proc.stdin.close()
        except (BrokenPipeError, ValueError):
            pass  # killed

    writer = threading.Thread(target=feed, daemon=True)
    writer.start()
    acked: list[str] = []
    for out in proc.stdout:
        acked.append(out.split()[1])
        if kill_after is not None and len(acked) >= kill_after:
            os.kill(proc.pid, signal.SIGKILL)
            break
    proc.wait(timeout=60)
    writer.join(timeout=10)
    if kill_after is not None:
        assert proc.returncode == -signal.SIGKILL
    else:
        assert proc.returncode == 0, proc.stderr.read()
    return acked


def test_killed_writer_loses_nothing_and_duplicates_nothing(tmp_path: Path) -> None:
    db = tmp_path / "station.db"
    with Store(db) as s:
        from protocol.geo import Datum
        s.add_field("F1", datum=Datum(32630, 459059.7, 4462629.82),
                    boundary=[[0, 0], [40, 0], [40, 30], [0, 30]])
        s.add_mission("M1", robot_id="R2", kind="coverage", field="F1")
    alarms = burst()
    lines = [json.dumps(a) for a in alarms]
    acked = ingest(db, lines, kill_after=400)
    with Store(db) as s:
        stored = {a.id for a in s.alarms(robot="R2")}
        # Every acknowledged alarm survived the kill (it was committed before the ack).
        assert set(acked) <= stored
        assert len(stored) < N  # the kill really came mid-burst
        since = s.last_seq("R2")
        assert since >= len(acked)
    # Restart; the robot replays everything after the station's last contiguous seq — and,
    # to prove idempotence, also an overlap of 100 alarms the station already holds.
    replay = lines[max(0, since - 100):]
    ingest(db, replay, kill_after=None)
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    rows = con.execute("SELECT id, seq, x, y, signal FROM alarms ORDER BY seq").fetchall()
    assert [r[1] for r in rows] == list(range(1, N + 1))   # none lost, none duplicated
    assert len({r[0] for r in rows}) == N
    for r, a in zip(rows, alarms, strict=True):
        assert (r[0], r[2], r[3], r[4]) == (a["id"], a["x"], a["y"], a["signal"])
    # One status row per alarm: replays did not add history either.
    assert con.execute("SELECT COUNT(*) FROM alarm_status").fetchone()[0] == N
    with Store(db) as s:
        assert s.last_seq("R2") == N
        assert isinstance(s.alarm("R2-1"), AlarmIn)
