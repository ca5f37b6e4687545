"""An operator station as its own process (for tests that cannot share a session with the
test process, e.g. a station in another network namespace). Declares a ``Station`` and
takes JSON commands on stdin, one per line, answering one JSON line on stdout each:

- ``{"op": "call", "verb": "mission.load", "req": {...}}`` → the reply (as JSON);
- ``{"op": "wait", "state": "paused", "timeout": 30}`` → the first telemetry (received
  from now on) whose ``safety.state`` is ``state``: ``{"ok": true, "state": {...}}``, or
  ``{"ok": false, "error": "timeout"}``; ``"reason"`` and ``"min_segment"`` narrow it.

    python tests/multihost/operator_proc.py --robot silo6 --sid op2 [session flags]
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import msgspec  # noqa: E402

from protocol.client import Station  # noqa: E402
from protocol.session import add_session_arguments, open_session, options_from_args  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--robot", required=True)
    p.add_argument("--sid", default="op2")
    add_session_arguments(p)
    ns = p.parse_args()
    cond = threading.Condition()
    states: list = []
    with open_session(options_from_args(ns)) as session:
        station = Station(session, ns.sid)
        robot = station.robot(ns.robot, timeout_s=5)

        def on_state(s) -> None:
            with cond:
                states.append(s)
                del states[:-50]
                cond.notify_all()

        robot.on_state(on_state)
        print(json.dumps({"ok": True, "up": ns.sid}), flush=True)
        for line in sys.stdin:
            cmd = json.loads(line)
            if cmd["op"] == "call":
                try:
                    reply = robot.call(cmd["verb"], cmd.get("req"))
                    out = json.loads(msgspec.json.encode(reply))
                except Exception as e:  # noqa: BLE001 - reported to the test
                    out = {"ok": False, "error": f"{type(e).__name__}: {e}"}
            else:
                out = wait(cond, states, cmd)
            print(json.dumps(out), flush=True)
    return 0


def wait(cond: threading.Condition, states: list, cmd: dict) -> dict:
    deadline = time.monotonic() + float(cmd.get("timeout", 30))
    with cond:
        seen = len(states) and states[-1].seq
        while time.monotonic() < deadline:
            for s in states:
                if s.seq <= seen and cmd.get("fresh", True):
                    continue
                if s.safety.state != cmd["state"]:
                    continue
                if "reason" in cmd and s.safety.reason != cmd["reason"]:
                    continue
                seg = cmd.get("min_segment")
                if seg is not None and (s.mission is None or s.mission.segment < seg):
                    continue
                return {"ok": True, "state": json.loads(msgspec.json.encode(s))}
            cond.wait(0.2)
        last = states[-1] if states else None
    return {"ok": False, "error": "timeout",
            "last": None if last is None else json.loads(msgspec.json.encode(last.safety))}


if __name__ == "__main__":
    raise SystemExit(main())
