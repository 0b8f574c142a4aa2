"""The at-most-once pipe of the Φ requests and answers: queued until the receiver is up, never blocking,
full queues and bad messages counted."""

import time

import numpy as np
import zmq

from gcr.messaging import encode
from gcr.messaging.pipe import PipeReceiver, PipeSender


def _recv_all(rx, n, timeout=10.0):
    got, deadline = [], time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        got += rx.recv_many(64, timeout=0.1)
    return got


def test_messages_sent_before_the_receiver_binds_arrive_in_order_once_it_does(transport, free_address):
    address = free_address
    tx = PipeSender(address, transport=transport, peer="reward predictor")
    try:
        frames = np.arange(2 * 4 * 4 * 3, dtype=np.uint8).reshape(2, 4, 4, 3)
        assert all(tx.send({"i": i, "frames": frames + i}, kind="frames") for i in range(3))
        rx = PipeReceiver(address, transport=transport, name="reward-frames")
        try:
            got = _recv_all(rx, 3)
        finally:
            rx.close()
    finally:
        tx.close()
    assert [m.body["i"] for m in got] == [0, 1, 2] and all(m.kind == "frames" for m in got)
    np.testing.assert_array_equal(got[2].body["frames"], frames + 2)
    assert tx.stats() == {"sent": 3, "dropped": 0} and rx.stats()["received"] == 3


def test_a_full_queue_drops_at_once_and_says_so(transport):
    rx = PipeReceiver("tcp://127.0.0.1:0", transport=transport, hwm=2)
    tx = PipeSender(rx.address, transport=transport, hwm=2)
    try:
        big = np.zeros(1 << 20, np.uint8)  # nobody reads: the queues on both ends fill up
        t0 = time.monotonic()
        sent = [tx.send({"x": big}, kind="frames") for _ in range(200)]
        assert time.monotonic() - t0 < 10.0  # never blocks
        assert sent[0] and not all(sent) and tx.counters["dropped"] == sent.count(False) > 0
        assert len(_recv_all(rx, sent.count(True), timeout=60.0)) == sent.count(True)  # each one sent arrives
        assert rx.recv_many(10, timeout=0.3) == []  # and only those
    finally:
        tx.close()
        rx.close()


def test_a_malformed_message_is_counted_and_skipped(transport):
    rx = PipeReceiver("tcp://127.0.0.1:0", transport=transport, name="reward-values")
    raw = transport.socket(zmq.PUSH)
    transport.connect(raw, rx.address)
    try:
        raw.send_multipart([b"not a message"])
        raw.send_multipart(encode("phi", {"ids": [1, 2]}))
        got = _recv_all(rx, 1)
        assert [m.body["ids"] for m in got] == [[1, 2]] and rx.stats() == {"received": 1, "rejected": 1}
    finally:
        raw.close()
        rx.close()
