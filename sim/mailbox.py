"""A bounded queue between the vehicle's threads that counts what it drops.

The physics thread posts events (STATUSTEXT, mission progress, ground-truth samples) that the io
thread sends; if the io thread falls behind, the oldest entries go, and :attr:`Mailbox.dropped`
says how many (``Autopilot.stats()["dropped"]``), instead of vanishing unseen.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from typing import Generic, TypeVar

T = TypeVar("T")


class Mailbox(Generic[T]):
    """A ``deque(maxlen=...)`` whose overflow is counted (appends from one thread at a time)."""

    __slots__ = ("_items", "dropped")

    def __init__(self, maxlen: int) -> None:
        self._items: deque[T] = deque(maxlen=maxlen)
        #: Entries pushed out unsent because the queue was full.
        self.dropped = 0

    def append(self, item: T) -> None:
        """Queue ``item``; the oldest entry goes (and is counted) when full."""
        if len(self._items) == self._items.maxlen:
            self.dropped += 1
        self._items.append(item)

    def popleft(self) -> T:
        """The oldest entry (IndexError when empty)."""
        return self._items.popleft()

    def drain(self) -> list[T]:
        """Every entry, oldest first, leaving the queue empty."""
        out: list[T] = []
        while self._items:
            out.append(self._items.popleft())
        return out

    def __len__(self) -> int:
        return len(self._items)

    def __bool__(self) -> bool:
        return bool(self._items)

    def __iter__(self) -> Iterator[T]:
        return iter(list(self._items))
