"""CURVE on the network: no keys, no bind; strangers and unknown keys are refused; known clients get in."""

import time

import numpy as np
import pytest
import zmq

from gcr.messaging import (
    KeyRing,
    LogReceiver,
    LogSender,
    PeerTimeout,
    Publisher,
    ReplyServer,
    RequestClient,
    SecurityError,
    Subscriber,
    Transport,
    encode,
    generate_keys,
    is_local_address,
)


@pytest.mark.parametrize(
    "address, local",
    [
        ("tcp://127.0.0.1:5555", True),
        ("tcp://127.3.4.5:1", True),
        ("tcp://localhost:5555", True),
        ("tcp://[::1]:5555", True),
        ("ipc:///tmp/gcr.sock", True),
        ("inproc://x", True),
        ("tcp://0.0.0.0:5555", False),
        ("tcp://*:5555", False),
        ("tcp://192.168.1.20:5555", False),
        ("tcp://eth0:5555", False),
        ("tcp://[fd00::2]:5555", False),
    ],
)
def test_which_addresses_are_local(address, local):
    assert is_local_address(address) is local


def test_refuses_network_bind_and_connect_without_keys(lan_ip, monkeypatch):
    monkeypatch.delenv("GCR_KEYS_DIR", raising=False)
    with Transport() as t:
        with pytest.raises(SecurityError, match=r"refusing to bind tcp://.*without CURVE keys.*generate_keys"):
            ReplyServer(f"tcp://{lan_ip}:0", lambda m: None, transport=t)
        with pytest.raises(SecurityError, match="refusing to bind"):
            Publisher("tcp://*:0", "weights", transport=t)
        with pytest.raises(SecurityError, match="refusing to connect"):
            RequestClient(f"tcp://{lan_ip}:9", transport=t)
        with ReplyServer("tcp://127.0.0.1:0", lambda m: "ok", transport=t) as srv:  # loopback needs no keys
            assert RequestClient(srv.address, transport=t, timeout=5).request("ping").body == "ok"


@pytest.fixture
def keyrings(tmp_path):
    ours = generate_keys(tmp_path / "keys", clients=["robot"])
    other = generate_keys(tmp_path / "other", clients=["stranger"])
    # The stranger knows our server's public key (it is not secret) but has an unlisted client key.
    stranger = KeyRing(other.directory, ours.server_public, None, "stranger", other.client_public, other.client_secret)
    return ours, stranger


def test_curve_admits_known_clients_only(lan_ip, keyrings):
    ours, stranger_keys = keyrings
    server_t, client_t, stranger_t = (
        Transport(ours),
        Transport(ours.directory, client="robot"),
        Transport(stranger_keys),
    )
    calls = []
    srv = ReplyServer(f"tcp://{lan_ip}:0", lambda m: calls.append(m.body) or "welcome", transport=server_t)
    try:
        assert srv.address.startswith(f"tcp://{lan_ip}:")
        with RequestClient(srv.address, peer="learner", transport=client_t, timeout=5) as ok:
            assert ok.request("hello", {"x": np.ones(3)}).body == "welcome"

        with RequestClient(srv.address, peer="learner", transport=stranger_t, timeout=0.7) as bad:
            with pytest.raises(PeerTimeout, match="refused this client's CURVE key"):
                bad.request("inject", "fake weights")

        # A plain ZeroMQ client (no CURVE at all) cannot even complete the handshake.
        raw = client_t.context.socket(zmq.DEALER)
        raw.linger = 0
        raw.connect(srv.address)
        raw.send_multipart(encode("inject", "fake transitions", {"rid": "x"}))
        assert raw.poll(700) == 0
        raw.close()
        assert len(calls) == 1 and srv.counters["requests"] == 1  # only the authenticated request got through
    finally:
        srv.close()
        for t in (server_t, client_t, stranger_t):
            t.close(timeout=2)


def test_streams_and_broadcasts_work_over_curve(lan_ip, keyrings, tmp_path):
    ours, _ = keyrings
    server_t, client_t = Transport(ours), Transport(ours.directory, client="robot")
    rx = LogReceiver(f"tcp://{lan_ip}:0", transport=server_t)
    pub = Publisher(f"tcp://{lan_ip}:0", "weights", transport=server_t)
    tx = LogSender(rx.address, tmp_path / "actor_log", sender_id="actor", transport=client_t)
    sub = Subscriber(pub.address, "weights", transport=client_t)
    try:
        for i in range(20):
            tx.send({"i": i})
        got = []
        deadline = time.monotonic() + 5
        while len(got) < 20 and time.monotonic() < deadline:
            got += [d.body["i"] for d in rx.recv_many(20, timeout=0.2)]
        assert got == list(range(20))
        tx.flush(5)  # the receiver said it holds every item
        pub.publish({"w": np.arange(4)}, version=7)
        assert sub.wait(5).version == 7
    finally:
        for c in (tx, sub, rx, pub):
            c.close()
        server_t.close(timeout=2)
        client_t.close(timeout=2)


def test_a_watch_on_a_socket_that_keeps_retrying_a_dead_peer_closes_at_once():
    """A client left connecting to a dead server for a while: every reconnect try is a monitor event, and a
    monitor queue full of unread ones made libzmq's disable_monitor (in close) block for good."""
    import socket
    import threading

    from gcr.messaging.transport import SocketWatch

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ctx = zmq.Context()
    sock = ctx.socket(zmq.DEALER)
    sock.setsockopt(zmq.RECONNECT_IVL, 1)  # a try every millisecond: the queue fills in well under a second
    sock.setsockopt(zmq.LINGER, 0)
    watch = SocketWatch(sock, f"tcp://127.0.0.1:{port}")
    sock.connect(f"tcp://127.0.0.1:{port}")
    time.sleep(2.0)
    closer = threading.Thread(target=watch.close, daemon=True)
    closer.start()
    closer.join(10)
    assert not closer.is_alive(), "SocketWatch.close blocked"
    sock.close()
    ctx.term()
