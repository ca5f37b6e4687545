"""The short soak (``bench/soak.py`` at 10 simulated minutes): the robot server's RSS and
open file descriptors stay flat after the warm-up while missions loop and drill alarms go
through the outbox. The 8-hour version: ``scripts/long-tests.sh`` (numbers in
docs/faults.md)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

import soak  # noqa: E402

pytestmark = pytest.mark.faults


def test_short_soak_memory_and_descriptors_stay_flat(tmp_path):
    res = soak.run(sim_hours=10 / 60, rate=50.0, sample_s=1.0, workdir=tmp_path)
    print({k: v for k, v in res.items() if k != "series"})
    assert res["sim_hours"] >= 0.9 * 10 / 60  # (the last sample precedes the end)
    assert res["missions"] >= 4  # the loop really ran missions
    # No descriptor leak (sockets, SQLite files): at most a transient one or two (a WAL
    # checkpoint, a Zenoh link) over the whole run.
    assert res["fds_max"] - res["fds_min"] <= 2, res
    assert res["series"][-1]["fds"] <= res["fds_min"] + 1
    assert abs(res["rss_growth_second_half_mib"]) <= 5.0, res
