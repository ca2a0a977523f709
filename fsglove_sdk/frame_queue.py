"""The hand-off between a source's reader threads and its consumer.

Bounded: when the consumer falls behind, the oldest frames go and are counted,
so a slow consumer never stalls the reader (and never sees frames from long ago).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Iterable, Iterator
from typing import Generic, TypeVar

T = TypeVar("T")


class FrameQueue(Generic[T]):
    """A bounded, closable queue; iterate it to consume.

    Args:
        maxlen: Frames held at most; beyond it the oldest are dropped (``dropped`` counts them).
    """

    def __init__(self, maxlen: int) -> None:
        if maxlen < 1:
            raise ValueError(f"FrameQueue: maxlen must be >= 1, got {maxlen}")
        self._items: deque[T] = deque()
        self._maxlen = maxlen
        self._cond = threading.Condition()
        self._closed = False
        self._error: BaseException | None = None
        self.dropped = 0

    def put_many(self, items: Iterable[T]) -> None:
        """Append frames (dropping the oldest beyond ``maxlen``) and wake the consumer."""
        with self._cond:
            self._items.extend(items)
            excess = len(self._items) - self._maxlen
            for _ in range(max(excess, 0)):
                self._items.popleft()
            self.dropped += max(excess, 0)
            self._cond.notify()

    def put(self, item: T) -> None:
        self.put_many((item,))

    def close(self, error: BaseException | None = None) -> None:
        """End the iteration after the queued frames; with ``error``, iteration raises it instead of ending."""
        with self._cond:
            self._closed = True
            self._error = self._error or error
            self._cond.notify_all()

    def __iter__(self) -> Iterator[T]:
        while True:
            with self._cond:
                while not self._items and not self._closed:
                    self._cond.wait()
                if not self._items:
                    if self._error is not None:
                        raise self._error
                    return
                batch = list(self._items)
                self._items.clear()
            yield from batch
