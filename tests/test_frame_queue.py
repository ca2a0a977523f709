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


def test_iteration_on_silence_raises_a_named_idle_error_instead_of_waiting_forever():
    from fsglove_sdk.frame_queue import SourceIdleError

    q = FrameQueue(4, idle_timeout_s=0.05, name="grpc://pi:50051")
    q.put(1)
    it = iter(q)
    assert next(it) == 1
    with pytest.raises(SourceIdleError, match=r"grpc://pi:50051: nothing received for 0.05 s"):
        next(it)


def test_get_times_out_with_none_and_reports_close():
    from fsglove_sdk.frame_queue import QueueClosed

    q = FrameQueue(2)
    assert q.get(0.01) is None
    q.put_many([1, 2, 3])
    assert q.dropped == 1 and q.get(0.01) == 2
    q.close()
    assert q.get(0.01) == 3
    with pytest.raises(QueueClosed):
        q.get(0.01)


def test_a_slow_consumer_takes_the_newest_items_one_at_a_time():
    q = FrameQueue(3)
    q.put_many(range(3))
    it = iter(q)
    assert next(it) == 0
    q.put_many(range(3, 8))  # the consumer was slow: only the newest 3 remain
    q.close()
    assert list(it) == [5, 6, 7] and q.dropped == 4  # 1..4 went
