"""The station's database access: one ``db.store.Store`` owned by one worker thread.

``db.store.Store`` is not thread-safe (one connection per thread), while the station calls
it from viser callbacks, Zenoh callbacks and its refresh thread. ``StationDb.run(fn, ...)``
runs ``fn(store, ...)`` on the worker and returns its result (exceptions are re-raised in
the caller), so every database access is serialised on one connection.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

from db.store import Store

T = TypeVar("T")


class StationDb:
    """The station's SQLite file at ``path`` (created and migrated on open)."""

    def __init__(self, path: str) -> None:
        self.path = path
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="station-db")
        self._store: Store = self._pool.submit(Store, path).result()

    def run(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """``fn(store, *args, **kwargs)`` on the database thread."""
        return self._pool.submit(fn, self._store, *args, **kwargs).result()

    def close(self) -> None:
        self._pool.submit(self._store.close).result()
        self._pool.shutdown(wait=True)
