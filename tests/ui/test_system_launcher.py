"""``python -m sim.system``: robot server on the simulator + station, on the loopback."""

from __future__ import annotations

import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from sim.system import System, SystemParams

REPO = Path(__file__).resolve().parents[2]


def test_system_brings_up_a_robot_and_the_station(tmp_path: Path) -> None:
    system = System(SystemParams(robots=1, port=0, db_path=str(tmp_path / "station.db")))
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            view = system.station.fleet.robots.get("silo6-1")
            if view is not None and view.state is not None:
                break
            time.sleep(0.2)
        else:
            pytest.fail("the simulated robot never published telemetry to the station")
        assert system.station.params.host == "127.0.0.1"
        assert system.url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(system.url, timeout=10) as r:
            assert r.status == 200
        assert (tmp_path / "outbox-silo6-1.sqlite").exists()
    finally:
        system.close()
    assert all(p.poll() is not None for p in system.robots)


def test_bad_scenario_is_refused_with_its_name() -> None:
    out = subprocess.run([sys.executable, "-m", "sim.system", "--scenario", "no/such.json"],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "no/such.json" in out.stderr
