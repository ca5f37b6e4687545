"""Hypothesis profiles for the fuzz suite, chosen by ``DYLEMA_FUZZ_PROFILE``:
``ci`` (default, 200 examples per property) or ``long`` (10 000 per property;
``scripts/long-tests.sh``). Seeded (derandomized) so that a CI failure reproduces."""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

settings.register_profile("ci", max_examples=200, derandomize=True, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("long", max_examples=10_000, derandomize=True, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("DYLEMA_FUZZ_PROFILE", "ci"))
