"""The vehicle's counters, shared by its threads and incremented under one lock."""

from __future__ import annotations

import threading


class Counters:
    """Named integer counters; ``inc`` from any thread, ``as_dict`` a consistent copy.

    ``counters["name"]`` reads one (0 if never counted).
    """

    def __init__(self, names: tuple[str, ...] = ()) -> None:
        self._lock = threading.Lock()
        self._values: dict[str, int] = dict.fromkeys(names, 0)

    def inc(self, name: str, n: int = 1) -> None:
        """Add ``n`` to counter ``name``."""
        with self._lock:
            self._values[name] = self._values.get(name, 0) + n

    def __getitem__(self, name: str) -> int:
        with self._lock:
            return self._values.get(name, 0)

    def as_dict(self) -> dict[str, int]:
        """A copy of every counter."""
        with self._lock:
            return dict(self._values)
