"""Collects the fault scenarios' timings into pytest's terminal summary."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from fault_harness import TIMINGS  # noqa: E402


def pytest_terminal_summary(terminalreporter, exitstatus, config):  # noqa: ARG001
    if not TIMINGS:
        return
    tr = terminalreporter
    tr.section("fault scenarios: timings (wall clock, s)")
    for row in TIMINGS:
        tr.write_line("  ".join(f"{k}={v}" for k, v in row.items()))


def pytest_collection_modifyitems(config, items):
    """Tests marked ``long`` run only with ``DYLEMA_LONG=1`` (``scripts/long-tests.sh``) or
    when selected with ``-m long``: CI runs the short versions."""
    import os

    import pytest

    if os.environ.get("DYLEMA_LONG") == "1" or "long" in (config.getoption("-m") or ""):
        return
    skip = pytest.mark.skip(reason="long version: scripts/long-tests.sh (DYLEMA_LONG=1)")
    for item in items:
        if "long" in item.keywords:
            item.add_marker(skip)
