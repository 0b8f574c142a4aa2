"""Reliable stream: kill the receiver mid-stream, restart it, and every item arrives exactly once."""

import time
from pathlib import Path

import numpy as np
import pytest
import zmq

from gcr.errors import GcrError
from gcr.messaging import PeerTimeout, ReliableReceiver, ReliableSender, encode
from gcr.runtime import RoleSpec, Supervisor

ROLES = Path(__file__).with_name("roles.py")


def _wait_for(pred, timeout=10.0, what="condition"):
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


def test_receiver_killed_mid_stream_loses_nothing_and_duplicates_nothing(tmp_path, transport):
    out, addr_file, hold = tmp_path / "stored.txt", tmp_path / "address", tmp_path / "hold"
    args = {"address": "tcp://127.0.0.1:0", "address_file": str(addr_file), "out": str(out), "hold": str(hold)}
    spec = RoleSpec("learner", f"{ROLES}:receive", {**args, "delay": 0.02})
    n = 3000

    def send(items):
        for i in items:
            tx.send({"obs": np.full((3, 16, 16), i % 251, np.uint8), "action": np.float32([i, -i]), "i": i})
            if i % 100 == 99:
                time.sleep(0.005)  # an actor produces at a finite rate

    with Supervisor([spec], log_dir=tmp_path / "logs", grace_s=2) as sup:
        sup.start()
        _wait_for(addr_file.exists, what="the receiver to bind")
        tx = ReliableSender(addr_file.read_text(), sender_id="actor-0", resend_after=1.0, transport=transport)
        try:
            send(range(2000))
            _wait_for(lambda: len(_lines(out)) >= 600, timeout=60, what="the receiver to store 600 items")
            # The receiver stops taking items; the next 500 are surely in flight when it dies.
            hold.touch()
            _wait_for(Path(f"{hold}.held").exists, timeout=30, what="the receiver to hold")
            send(range(2000, 2500))
            assert tx.unacked >= 500 and len(_lines(out)) < 2500
            sup.kill("learner")  # SIGKILL: no chance to flush or say goodbye
            [ex] = sup.poll()
            assert ex.returncode == -9 and not ex.expected
            hold.unlink()
            sup.rejoin("learner")
            send(range(2500, n))
            tx.flush(timeout=30)
            stats = tx.stats()
        finally:
            tx.close()
        sup.stop()
    seqs = [int(line.split()[2]) for line in _lines(out)]
    assert len(seqs) == n and sorted(seqs) == list(range(1, n + 1))  # each exactly once, none lost
    assert stats["go_backs"] >= 1 and stats["resent"] >= 1 and stats["dropped"] == 0
    assert "incarnation 1" in (tmp_path / "logs" / "learner.log").read_text()


def test_order_acks_and_dedup_in_process(transport):
    with (
        ReliableReceiver("tcp://127.0.0.1:0", transport=transport, auto_ack=False, ack_interval=0.1) as rx,
        ReliableSender(rx.address, sender_id="actor", transport=transport) as tx,
    ):
        seqs = [tx.send({"i": i}, meta={"episode": 3}) for i in range(200)]
        assert seqs == list(range(1, 201))
        got = []
        _wait_for(lambda: got.extend(rx.recv_many(64, timeout=0.05)) or len(got) >= 200)
        assert [d.seq for d in got] == seqs and [d.body["i"] for d in got] == list(range(200))
        assert got[0].sender == "actor" and got[0].epoch == tx.epoch and got[0].meta == {"episode": 3}
        assert tx.unacked == 200  # nothing acknowledged yet: all kept for re-sending
        # Re-sending everything (as after a reconnect) delivers nothing twice.
        tx.resend_unacked()
        tx.send({"i": 200})
        [last] = rx.recv_many(10, timeout=5)
        assert last.seq == 201 and rx.counters["duplicates"] >= 200  # the re-sends came first, all dropped
        rx.ack(last)  # cumulative: acknowledges 1..201
        tx.flush(5)
        assert rx.progress() == {"actor": (tx.epoch, 201)} and rx.recv(timeout=0.1) is None


def test_resume_skips_what_a_previous_incarnation_stored(transport):
    with ReliableReceiver("tcp://127.0.0.1:0", transport=transport, auto_ack=False) as rx:
        address = rx.address
        tx = ReliableSender(address, sender_id="actor", transport=transport, resend_after=0.5)
        for i in range(1, 11):
            tx.send(i)
        got = []
        _wait_for(lambda: got.extend(rx.recv_many(10, timeout=0.05)) or len(got) >= 10)
        rx.ack(got[5])  # acknowledged 1..6; then it stored 7 and 8 and crashed before acknowledging them
        _wait_for(lambda: tx.unacked == 4, what="the ack of 1..6")
    with ReliableReceiver(address, transport=transport, resume={"actor": (tx.epoch, 8)}) as rx2:
        got = []
        _wait_for(lambda: got.extend(rx2.recv_many(10, timeout=0.05)) or tx.unacked == 0, what="re-delivery")
        assert [d.body for d in got] == [9, 10] and rx2.counters["duplicates"] >= 2
    tx.close()


def test_full_outbox_drops_oldest_counted_and_receiver_reports_the_gap(transport, caplog):
    probe = ReliableReceiver("tcp://127.0.0.1:0", transport=transport)
    address = probe.address
    probe.close()
    tx = ReliableSender(address, sender_id="actor", outbox_size=5, transport=transport)
    t0 = time.monotonic()
    for i in range(12):
        tx.send(i)  # receiver absent: the actor must not stall
    assert time.monotonic() - t0 < 1.0
    assert tx.counters["dropped"] == 7 and tx.unacked == 5
    assert any("outbox full" in r.getMessage() for r in caplog.records)
    with ReliableReceiver(address, transport=transport) as rx:
        got = []
        _wait_for(lambda: got.extend(rx.recv_many(10, timeout=0.05)) or len(got) >= 5, what="the kept items")
        assert [d.body for d in got] == [7, 8, 9, 10, 11]
        tx.flush(5)
    tx.close()


def test_outbox_is_bounded_in_bytes_too(transport):
    with ReliableSender("tcp://127.0.0.1:9", sender_id="actor", outbox_bytes=50_000, transport=transport) as tx:
        for _ in range(10):
            tx.send({"img": np.zeros(20_000, np.uint8)})
        stats = tx.stats()
        assert stats["unacked"] == 2 and stats["unacked_bytes"] <= 50_000 and stats["dropped"] == 8
    with pytest.raises(GcrError, match="closed"):
        tx.send(1)


def test_flush_raises_a_clear_timeout(transport):
    with ReliableSender(
        "tcp://127.0.0.1:9", sender_id="actor", outbox_size=2, transport=transport, peer="RL learner"
    ) as tx:
        tx.send(1), tx.send(2)
        with pytest.raises(PeerTimeout, match=r"RL learner at tcp://127.0.0.1:9 did not acknowledge 2 items"):
            tx.flush(0.1)


def test_malformed_items_are_rejected_without_stalling_the_stream(transport):
    with ReliableReceiver("tcp://127.0.0.1:0", transport=transport) as rx:
        raw = transport.socket(zmq.DEALER)
        raw.connect(rx.address)
        raw.send(b"not msgpack at all \xc1")
        control = encode("rel.data", None, {"s": "raw", "e": "e1", "q": 1, "b": 1})
        raw.send_multipart(control + [b"\x81\xa1v\x63"])  # seq 1 with an undecodable payload
        raw.send_multipart(encode("rel.data", None, {"s": "raw", "e": "e1", "q": 2, "b": 1}) + encode("t", "ok"))
        d = rx.recv(timeout=5)
        assert d is not None and d.seq == 2 and d.body == "ok"
        assert rx.counters["rejected"] == 2
        _wait_for(lambda: rx.progress()["raw"] == ("e1", 2), what="the skip to be acknowledged")
        raw.close()
