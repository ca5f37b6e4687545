"""``python -m robot_server --sim SCENARIO.json [--robot-id R] [--connect/--listen …]``

Runs one robot server on the simulator described by a scenario file (DESIGN scenario
contract; its ``mission`` is not started: missions come over Zenoh). Without ``--connect``
or ``--listen`` it listens on ``tcp/127.0.0.1:7447``; a second robot on the same machine
takes ``--listen tcp/127.0.0.1:7448`` or connects to a hub (``protocol.session``).

A mission and its progress are kept in ``--mission-file`` (next to the outbox); after a
crash the restarted server restores it and, by ``--restart-policy``, waits for the
operator's ``mission.resume`` (default) or resumes a running mission at once.

Local e-stop: ``kill -USR1 <pid>`` or create the ``--estop-file``. SIGINT/SIGTERM stop the
server cleanly. Exit code 0 on a clean stop, 2 with a one-line reason on bad input.
"""

from __future__ import annotations

import argparse
import signal
import sqlite3
import sys
from dataclasses import replace
from pathlib import Path

from protocol.session import add_session_arguments, options_from_args
from robot_server.mission import MissionFile
from robot_server.outbox import AlarmOutbox
from robot_server.runtime import RobotServer, RuntimeParams
from robot_server.safety import SafetyParams

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m robot_server", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sim", required=True, metavar="SCENARIO.json",
                   help="run on the simulator built from this scenario file")
    p.add_argument("--robot-id", default="silo6")
    p.add_argument("--outbox", metavar="PATH",
                   help="alarm outbox SQLite file (default ./outbox-<robot-id>.sqlite)")
    p.add_argument("--period", type=float, default=0.1, help="control period [s] (0.1)")
    p.add_argument("--rate", type=float, default=1.0,
                   help="simulated time / wall time (1 = real time; > 1 faster)")
    p.add_argument("--state-rate", type=float, default=10.0, help="telemetry rate [Hz] (10)")
    p.add_argument("--link-policy", choices=("pause", "continue"), default="pause",
                   help="what a mission does when the last station disappears")
    p.add_argument("--deadman", type=float, default=0.5, help="teleop deadman [s] (0.5)")
    p.add_argument("--link-timeout", type=float, default=1.5,
                   help="a station whose heartbeat is silent this long is lost [s] (1.5)")
    p.add_argument("--estop-file", metavar="PATH", help="e-stop when this file appears")
    p.add_argument("--mission-file", metavar="PATH",
                   help="mission record kept for restarts (default <outbox>.mission.json)")
    p.add_argument("--restart-policy", choices=("wait", "resume"), default="wait",
                   help="a mission found after a restart: wait for the operator's resume "
                        "(default) or resume at once if it was running")
    p.add_argument("--drill-alarms-every", type=float, metavar="S", default=None,
                   help="drill: record an alarm (signal 0) every S s of robot time")
    p.add_argument("--max-ticks", type=int, default=None, help=argparse.SUPPRESS)
    add_session_arguments(p)
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run the robot server until SIGINT/SIGTERM."""
    ns = parse_args(argv)
    if ns.listen is None and not ns.connect:
        ns.listen = [DEFAULT_LISTEN]
    try:
        params = RuntimeParams(
            robot_id=ns.robot_id, period_s=ns.period, rate=ns.rate, state_rate_hz=ns.state_rate,
            safety=replace(SafetyParams(), link_policy=ns.link_policy, deadman_s=ns.deadman,
                           link_timeout_s=ns.link_timeout))
        params.validate()
        opts = options_from_args(ns)
        opts.validate()
        from robot_server.runtime import build_simulated_robot, drill_alarm_hook

        outbox_path = ns.outbox or f"outbox-{ns.robot_id}.sqlite"
        mission_file = MissionFile(ns.mission_file or f"{outbox_path}.mission.json")
        record = mission_file.load()
        # The simulated robot stands where the previous run left it.
        truth = None if record is None else (record.get("truth") or record.get("pose"))
        hooks = () if ns.drill_alarms_every is None else (
            drill_alarm_hook(ns.drill_alarms_every),)
        port, controller, datum, localization = build_simulated_robot(
            Path(ns.sim), start=None if truth is None else tuple(truth), robot_id=ns.robot_id)
        outbox = AlarmOutbox(outbox_path, ns.robot_id)
    except (ValueError, OSError, sqlite3.Error) as e:
        print(f"robot_server: {e}", file=sys.stderr)
        return 2
    server = RobotServer(params, port, controller, outbox, datum=datum,
                         localization=localization, estop_file=ns.estop_file,
                         tick_hooks=hooks, mission_file=mission_file)
    signal.signal(signal.SIGINT, lambda *_: server.stop())
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    signal.signal(signal.SIGUSR1, lambda *_: server.request_local_estop())
    try:
        server.open(opts)
        if record is not None:
            server.run(max_ticks=1)  # one estimate, so that the restored mission has a pose
            try:
                server.restore_mission(record, ns.restart_policy)
            except ValueError as e:  # a damaged record: say so, start without the mission
                server.event("error", "mission_restore_failed", str(e))
        print(f"robot {ns.robot_id} up: listen {opts.listen or '-'} connect "
              f"{list(opts.connect) or '-'}", flush=True)
        server.run(max_ticks=ns.max_ticks)
    finally:
        server.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
