"""The pulled log across processes: kill -9 the receiver mid-stream, restart it, and every item arrives once."""

import time
from pathlib import Path

import numpy as np

from gcr.messaging.stream_log import LogSender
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
        tx = LogSender(addr_file.read_text(), tmp_path / "actor_log", sender_id="actor-0", transport=transport)
        try:
            send(range(2000))
            _wait_for(lambda: len(_lines(out)) >= 600, timeout=60, what="the receiver to store 600 items")
            # The receiver stops storing; what it was sent meanwhile is in its queue when it dies.
            hold.touch()
            _wait_for(Path(f"{hold}.held").exists, timeout=30, what="the receiver to hold")
            send(range(2000, 2500))
            _wait_for(lambda: tx.stats()["sent"] > len(_lines(out)), timeout=30, what="items sent but not stored")
            assert tx.unacked >= 500 and len(_lines(out)) < 2500
            sup.kill("learner")  # SIGKILL: no chance to flush or say goodbye
            [ex] = sup.poll()
            assert ex.returncode == -9 and not ex.expected
            hold.unlink()
            sup.rejoin("learner")
            send(range(2500, n))
            tx.flush(timeout=60)
            stats = tx.stats()
        finally:
            tx.close()
        sup.stop()
    seqs = [int(line.split()[2]) for line in _lines(out)]
    assert len(seqs) == n and sorted(seqs) == list(range(1, n + 1))  # each exactly once, none lost
    assert stats["resent"] >= 1 and stats["dropped"] == 0  # the new incarnation asked again for what died unstored
    assert "incarnation 1" in (tmp_path / "logs" / "learner.log").read_text()
