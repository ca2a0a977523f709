import threading

import pytest

from fsglove_sdk.frame_queue import FrameQueue


def test_bounded_queue_drops_the_oldest_and_counts():
    q = FrameQueue(3)
    q.put_many(range(5))
    q.close()
    assert list(q) == [2, 3, 4] and q.dropped == 2


def test_consumer_waits_for_the_producer_and_ends_on_close():
    q = FrameQueue(100)
    got = []
    consumer = threading.Thread(target=lambda: got.extend(q))
    consumer.start()
    for i in range(10):
        q.put(i)
    q.close()
    consumer.join(2.0)
    assert not consumer.is_alive() and got == list(range(10))


def test_close_with_error_raises_after_the_queued_frames():
    q = FrameQueue(10)
    q.put("a")
    q.close(RuntimeError("refused"))
    it = iter(q)
    assert next(it) == "a"
    with pytest.raises(RuntimeError, match="refused"):
        next(it)
