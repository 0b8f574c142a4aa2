"""Request/reply: every call has a deadline, a timeout names the peer, and the client never wedges."""

import time

import numpy as np
import pytest
import zmq

from gcr.messaging import Message, PeerTimeout, RemoteError, ReplyServer, RequestClient


def test_timeout_on_unreachable_peer_names_it_and_the_client_recovers(transport, free_address):
    address = free_address
    client = RequestClient(address, peer="goal classifier", timeout=0.3, transport=transport)
    t0 = time.monotonic()
    with pytest.raises(PeerTimeout) as e:
        client.request("classify", {"frame": np.zeros((8, 8, 3), np.uint8)})
    assert 0.25 < time.monotonic() - t0 < 2.0
    text = str(e.value)
    assert "goal classifier" in text and address in text and "0.3 s" in text and "classify" in text
    # The peer comes up on the same address: the same client works (a REQ socket would be stuck).
    with ReplyServer(address, lambda m: {"success": bool(m.body["frame"].sum() == 0)}, transport=transport):
        assert client.request("classify", {"frame": np.zeros((8, 8, 3), np.uint8)}, timeout=5).body == {"success": True}
    assert client.counters["timeouts"] == 1
    client.close()


def test_late_reply_to_a_timed_out_request_is_not_mistaken_for_the_next(transport):
    def handler(m):
        if m.body == "slow":
            time.sleep(0.4)
        return m.body

    with (
        ReplyServer("tcp://127.0.0.1:0", handler, transport=transport) as srv,
        RequestClient(srv.address, peer="echo", transport=transport) as client,
    ):
        with pytest.raises(PeerTimeout, match="connected, but no reply"):
            client.request("echo", "slow", timeout=0.15)
        assert client.request("echo", "fast", timeout=5).body == "fast"


def test_handler_errors_reach_the_client_and_the_server_goes_on(transport):
    def handler(m):
        if m.kind == "boom":
            raise ValueError("no goal image configured")
        return Message("pong", {"n": m.body + 1})

    with (
        ReplyServer("tcp://127.0.0.1:0", handler, transport=transport) as srv,
        RequestClient(srv.address, peer="goal classifier", transport=transport) as client,
    ):
        with pytest.raises(RemoteError, match="goal classifier.*ValueError: no goal image configured"):
            client.request("boom")
        reply = client.request("ping", 1)
        assert reply.kind == "pong" and reply.body == {"n": 2}


def test_malformed_requests_are_counted_not_fatal(transport):
    with ReplyServer("tcp://127.0.0.1:0", lambda m: "ok", transport=transport) as srv:
        raw = transport.socket(zmq.DEALER)
        raw.connect(srv.address)
        raw.send_multipart([b"\x93garbage"])
        raw.send(b"")
        deadline = time.monotonic() + 5
        while srv.counters["rejected"] < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        raw.close()
        assert srv.counters["rejected"] == 2 and srv.running
        with RequestClient(srv.address, transport=transport) as client:
            assert client.request("ping").body == "ok"


def test_a_long_request_gives_up_soon_after_its_server_is_gone(transport):
    """A robot's reset may take minutes, but a server that died while it ran is not waited out: once the
    connection has been down for ``lost_after`` s the request fails and says why."""
    import threading

    server = transport.context.socket(zmq.ROUTER)
    server.setsockopt(zmq.LINGER, 0)
    port = server.bind_to_random_port("tcp://127.0.0.1")
    got = threading.Event()

    def take_and_die():  # receive the request, never answer, and go away (as a killed process's socket does)
        if server.poll(10_000):
            server.recv_multipart()
            got.set()
        server.close(linger=0)

    threading.Thread(target=take_and_die, daemon=True).start()
    client = RequestClient(f"tcp://127.0.0.1:{port}", peer="robot server", transport=transport, lost_after=1.0)
    t0 = time.monotonic()
    with pytest.raises(PeerTimeout, match="the connection dropped and did not come back within 1 s"):
        client.request("reset", timeout=60.0)
    assert got.is_set() and time.monotonic() - t0 < 15.0  # not the 60 s deadline
    client.close()
