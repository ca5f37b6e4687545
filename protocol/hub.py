"""A Zenoh hub for several robots and stations on one machine or network.

``python -m protocol.hub [--listen tcp/127.0.0.1:7447]`` runs a Zenoh router on the given
endpoint (loopback by default) until interrupted; robots and stations then use ``--connect
tcp/127.0.0.1:7447``. See ``protocol.session`` for the patterns.
"""

from __future__ import annotations

import argparse
import signal
import threading

from protocol.session import add_session_arguments, open_session, options_from_args


def main(argv: list[str] | None = None) -> int:
    """Run the hub until SIGINT/SIGTERM."""
    parser = argparse.ArgumentParser(prog="python -m protocol.hub", description=__doc__)
    add_session_arguments(parser)
    ns = parser.parse_args(argv)
    if ns.listen is None and ns.config_file is None:
        ns.listen = ["tcp/127.0.0.1:7447"]
    if ns.mode == "peer":
        ns.mode = "router"
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with open_session(options_from_args(ns)):
        print(f"hub listening on {', '.join(ns.listen or ['(config file)'])}", flush=True)
        stop.wait()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
