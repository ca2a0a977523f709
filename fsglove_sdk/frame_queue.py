"""The hand-off between a producer thread (a source's reader, a pipeline stage) and its consumer.

Bounded: when the consumer falls behind, the oldest items go and are counted, so a
slow consumer never stalls the producer and always gets the newest data. Every wait
has a deadline: a consumer that sees nothing for ``idle_timeout_s`` gets a
``SourceIdleError`` naming the queue instead of waiting forever.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from typing import Generic, TypeVar

T = TypeVar("T")


class SourceIdleError(TimeoutError):
    """Nothing arrived for longer than the idle limit; the message names the source and the limit."""


class QueueClosed(Exception):
    """``FrameQueue.get`` on a queue that is closed and drained."""


class FrameQueue(Generic[T]):
    """A bounded, closable, drop-oldest queue; iterate it (or ``get``) to consume.

    Args:
        maxlen: Items held at most; beyond it the oldest are dropped (``dropped`` counts them).
        idle_timeout_s: Longest wait for the next item before iteration raises
            ``SourceIdleError``, s; ``math.inf`` only where the caller has its own deadline.
        name: What the queue carries, for error messages (e.g. ``"grpc://pi:50051"``).
        merge_dropped: ``(dropped, successor) -> successor'``: called for each dropped item with
            the item that is oldest after it, which it replaces in the queue; what must not be
            lost with a dropped item (the tracker samples a recorder keeps) moves on to the next.
    """

    def __init__(self, maxlen: int, idle_timeout_s: float = math.inf, name: str = "frame queue",
                 merge_dropped: Callable[[T, T], T] | None = None) -> None:  # fmt: skip
        if maxlen < 1:
            raise ValueError(f"FrameQueue: maxlen must be >= 1, got {maxlen}")
        if not idle_timeout_s > 0:
            raise ValueError(f"FrameQueue: idle_timeout_s must be > 0, got {idle_timeout_s}")
        self._items: deque[T] = deque()
        self._maxlen = maxlen
        self._cond = threading.Condition()
        self._closed = False
        self._error: BaseException | None = None
        self.idle_timeout_s = idle_timeout_s
        self.name = name
        self.merge_dropped = merge_dropped
        self.dropped = 0

    def put_many(self, items: Iterable[T]) -> None:
        """Append items (dropping the oldest beyond ``maxlen``) and wake the consumer."""
        with self._cond:
            self._items.extend(items)
            excess = len(self._items) - self._maxlen
            for _ in range(max(excess, 0)):
                dropped = self._items.popleft()
                if self.merge_dropped is not None:  # len > maxlen >= 1 before the drop: a successor exists
                    self._items[0] = self.merge_dropped(dropped, self._items[0])
            self.dropped += max(excess, 0)
            self._cond.notify()

    def put(self, item: T) -> None:
        self.put_many((item,))

    def close(self, error: BaseException | None = None) -> None:
        """End the iteration after the queued items; with ``error``, iteration raises it instead of ending."""
        with self._cond:
            self._closed = True
            self._error = self._error or error
            self._cond.notify_all()

    def get(self, timeout_s: float) -> T | None:
        """The oldest item, waiting at most ``timeout_s``; ``None`` on timeout.

        Raises ``QueueClosed`` once closed and drained (the close error instead, if one was given).
        """
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not self._items and not self._closed:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(None if math.isinf(left) else left)
            if self._items:
                return self._items.popleft()
            if self._error is not None:
                raise self._error
            raise QueueClosed(self.name)

    def __iter__(self) -> Iterator[T]:
        while True:
            try:
                item = self.get(self.idle_timeout_s)
            except QueueClosed:
                return
            if item is None:
                raise SourceIdleError(f"{self.name}: nothing received for {self.idle_timeout_s:g} s")
            yield item


def read_in_background(items: Iterable[T], maxlen: int, name: str) -> FrameQueue[T]:
    """A queue filled from ``items`` by a daemon thread: the caller can wait on it with its own deadline.

    The queue closes when ``items`` ends, with the error that ended it, if any.
    """
    q: FrameQueue[T] = FrameQueue(maxlen, name=name)

    def pump() -> None:
        try:
            for item in items:
                q.put(item)
        except BaseException as exc:  # handed to the consumer through the queue
            q.close(exc)
        finally:
            q.close()

    threading.Thread(target=pump, name=f"fsglove-read-{name}", daemon=True).start()
    return q
