"""Suite-wide collection rules."""

from __future__ import annotations

import os
import tempfile

import pytest

# Robot servers and stations started by the tests (in process or as subprocesses) keep their
# default files (logs, outboxes) out of the user's data directory.
os.environ.setdefault("DYLEMA_DATA_DIR", tempfile.mkdtemp(prefix="dylema-test-data-"))


HEAVY_FIRST = (
    "ui/test_browser_station.py", "multihost/test_multihost.py", "faults/test_faults.py",
    "localization/test_integrity_acceptance.py", "planning/test_feet_closed_loop.py",
    "gait/test_closed_loop.py", "runtime/test_stuck_ways_out.py", "faults/test_soak_short.py",
    "ui/test_browser_stuck.py",
)
"""The files that take longest (``--durations``; minutes on a 2-core machine), started first:
``./test.sh`` hands whole files to its two workers in collection order, and a long file
handed out last keeps one worker busy while the other has finished."""


def _heavy_rank(item: pytest.Item) -> int:
    path = item.path.as_posix()
    return next((i for i, f in enumerate(HEAVY_FIRST) if path.endswith(f)), len(HEAVY_FIRST))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Heavy files first (``HEAVY_FIRST``; the order within a file is kept). Tests marked
    ``long`` run only with ``DYLEMA_LONG=1`` (``scripts/long-tests.sh``) or when selected
    with ``-m long``: CI runs the short versions."""
    items.sort(key=_heavy_rank)
    if os.environ.get("DYLEMA_LONG") == "1" or "long" in (config.getoption("-m") or ""):
        return
    skip = pytest.mark.skip(reason="long version: scripts/long-tests.sh (DYLEMA_LONG=1)")
    for item in items:
        if "long" in item.keywords:
            item.add_marker(skip)
