"""On a non-loopback bind the learner admits only clients with an authorized CURVE key."""

import threading
import time

import numpy as np
import pytest
import zmq

from gcr.config import TrainConfig
from gcr.messaging import KeyRing, LogSender, PeerTimeout, Subscriber, Transport, encode, generate_keys
from gcr.runtime import RoleContext
from gcr.runtime.run import create_run, pick_base_port


def _transition(i: int) -> dict:
    obs = {"proprio": np.full(18, i, np.float32), "privileged": np.zeros(10, np.float32), "images": {}}
    return {
        "obs": obs,
        "next_obs": obs,
        "action": np.zeros(4, np.float32),
        "reward": 0.0,
        "success": False,
        "terminated": False,
        "truncated": False,
        "episode": 0,
        "t": i,
        "policy_version": 0,
        "random": True,
    }


def test_unauthenticated_clients_cannot_inject_transitions_or_read_weights(tmp_path, lan_ip):
    from gcr.runtime.roles.learner import Learner

    keys = generate_keys(tmp_path / "keys")
    other = generate_keys(tmp_path / "other", clients=["stranger"])
    cfg = TrainConfig.preset(
        "pick_cube",
        cpu=True,
        reward="sparse",
        agent="sac",
        budget={"env_steps": 1000},
        runtime={
            "host": lan_ip,
            "keys_dir": str(keys.directory),
            "nice": {},
            "base_port": pick_base_port(lan_ip, preferred=pick_base_port(lan_ip)),
        },
        learner={"start_after": 10_000},
    )
    run_dir = create_run(tmp_path / "run", cfg)
    ctx = RoleContext("learner", 0, 1)
    learner = Learner(ctx, run_dir)
    assert learner.rx.address.startswith(f"tcp://{lan_ip}:")
    thread = threading.Thread(target=learner.run, daemon=True)
    thread.start()
    address = learner.addresses.connect_address("transitions")
    good_t = Transport(keys.directory)
    stranger_t = Transport(
        KeyRing(other.directory, keys.server_public, None, "stranger", other.client_public, other.client_secret)
    )
    try:
        # A client with an unlisted key: the handshake is refused, nothing is delivered, no weights leak.
        bad = LogSender(address, tmp_path / "intruder_log", sender_id="intruder", transport=stranger_t)
        bad.send(_transition(99))
        with pytest.raises(PeerTimeout, match="refused this client's CURVE key|has not taken"):
            bad.flush(timeout=1.5)
        spy = Subscriber(learner.addresses.connect_address("actor_weights"), "actor_weights", transport=stranger_t)
        with pytest.raises(PeerTimeout):
            spy.wait(1.0)
        # A plain ZeroMQ client (no CURVE) cannot even complete the handshake.
        raw = good_t.context.socket(zmq.DEALER)
        raw.linger = 0
        raw.connect(address)
        raw.send_multipart(
            encode("log.item", None, {"s": "raw", "l": "x", "q": 1, "e": "e"}) + encode("transition", _transition(7))
        )
        time.sleep(0.5)
        raw.close()
        assert learner.buffer.total_added == 0
        # Without keys this process refuses to connect at all.
        with pytest.raises(Exception, match="refusing to connect"):
            LogSender(address, tmp_path / "nokeys_log", sender_id="nokeys", transport=Transport(None))
        # The authorized client gets in: its transition is stored, and it receives the weights.
        good = LogSender(address, tmp_path / "actor_log", sender_id="actor", transport=good_t)
        good.send(_transition(1))
        good.flush(timeout=10)
        sub = Subscriber(learner.addresses.connect_address("actor_weights"), "actor_weights", transport=good_t)
        assert "state" in sub.wait(10).body
        assert learner.buffer.total_added == 1
        for c in (bad, spy, good, sub):
            c.close()
    finally:
        ctx.stop_event.set()
        thread.join(30)
        good_t.close(timeout=2)
        stranger_t.close(timeout=2)
    assert not thread.is_alive()
