"""Heartbeats: a killed role is reported dead after N missed beats, and alive again when it rejoins."""

import time
from pathlib import Path

import pytest
import zmq

from gcr.messaging import HeartbeatMonitor, HeartbeatSender, PeerTimeout, encode
from gcr.runtime import RoleSpec, Supervisor

ROLES = Path(__file__).with_name("roles.py")


def test_monitor_notices_death_and_rejoin_of_a_process(tmp_path, transport):
    # Five missed 0.2 s beats make a death: a beater starved for a second on a loaded machine is not dead yet.
    events = []
    with (
        HeartbeatMonitor("tcp://127.0.0.1:0", missed=5, transport=transport, on_event=events.append) as monitor,
        Supervisor(
            [RoleSpec("beater", f"{ROLES}:beat", {"address": monitor.address, "interval": 0.2})],
            log_dir=tmp_path,
            grace_s=2,
        ) as sup,
    ):
        sup.start()
        first = monitor.wait_for("beater", alive=True, timeout=10)
        assert first.pid == sup.pid("beater") and first.interval == 0.2
        sup.kill("beater")
        dead = monitor.wait_for("beater", alive=False, timeout=6)
        assert dead.deaths == 1 and 0.95 <= dead.silent_s < 6  # five missed 0.2 s beats, not sooner
        sup.rejoin("beater")
        back = monitor.wait_for("beater", alive=True, timeout=10)
        assert back.rejoins == 1 and back.restarts == 1 and back.pid == sup.pid("beater") != first.pid
        assert back.incarnation != first.incarnation
        assert monitor.peers()["beater"].status == {"incarnation": 1}  # the role's status rides on its beats
        # Taken before the supervisor stops the beater: the monitor rightly reports that death too, if it
        # outlives the beater by a second.
        seen = [e.event for e in events]
    assert seen == ["joined", "dead", "rejoined"]


def test_in_process_senders_and_quick_restart(transport):
    with HeartbeatMonitor("tcp://127.0.0.1:0", missed=2, transport=transport) as monitor:
        a = HeartbeatSender(monitor.address, "reward_predictor", interval=0.05, transport=transport)
        monitor.wait_for("reward_predictor", timeout=5)
        a.close()
        b = HeartbeatSender(monitor.address, "reward_predictor", interval=0.05, transport=transport)  # back at once
        try:
            deadline = time.monotonic() + 5
            while monitor.peers()["reward_predictor"].incarnation != b.incarnation and time.monotonic() < deadline:
                time.sleep(0.01)
            kinds = [e.event for e in monitor.events()]
            assert kinds[0] == "joined" and kinds[-1] in ("restarted", "rejoined")
        finally:
            b.close()
        monitor.wait_for("reward_predictor", alive=False, timeout=5)
        with pytest.raises(PeerTimeout, match="'goal_classifier' was not beating"):
            monitor.wait_for("goal_classifier", timeout=0.1)


def test_malformed_beats_are_counted_not_fatal(transport):
    with HeartbeatMonitor("tcp://127.0.0.1:0", transport=transport) as monitor:
        raw = transport.socket(zmq.PUSH)
        raw.connect(monitor.address)
        raw.send(b"\xc1junk")
        raw.send_multipart(encode("heartbeat", None, {"name": "actor"}))  # no pid, incarnation, interval
        raw.send_multipart(encode("heartbeat", None, {"name": "actor", "pid": 1, "incarnation": "i", "interval": 1.0}))
        assert monitor.wait_for("actor", timeout=5).pid == 1
        assert monitor.counters["rejected"] == 2
        raw.close()


def test_a_sender_tells_how_long_its_monitor_has_been_unreachable(transport):
    """What an actor started by hand uses to notice that its run ended (issue 25, fault 2): once the monitor's
    process is gone, no beat leaves, and unreachable_s grows from then."""
    monitor = HeartbeatMonitor("tcp://127.0.0.1:0", missed=3, transport=transport)
    with HeartbeatSender(monitor.address, "actor", interval=0.05, transport=transport) as sender:
        monitor.wait_for("actor", alive=True, timeout=10)
        assert sender.reached and sender.unreachable_s() < 1.0
        monitor.close()
        deadline = time.monotonic() + 10
        while sender.unreachable_s() < 0.5 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert sender.unreachable_s() >= 0.5  # beats stopped leaving once the monitor was gone
    nobody = HeartbeatSender("tcp://127.0.0.1:1", "actor", interval=0.05, transport=transport)
    try:
        time.sleep(0.3)
        assert not nobody.reached and nobody.unreachable_s() >= 0.3  # counted from its start
    finally:
        nobody.close()
