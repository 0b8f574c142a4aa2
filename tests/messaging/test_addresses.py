"""Addresses: loopback defaults on distinct ports, multi-host overrides, JSON round trip."""

import pytest

from gcr.errors import GcrError
from gcr.messaging import CHANNELS, Endpoint, RuntimeAddresses, Transport


def test_defaults_are_loopback_on_distinct_ports():
    a = RuntimeAddresses()
    ports = [a.endpoint(c).port for c in CHANNELS]
    assert len(set(ports)) == len(ports)
    assert all(a.connect_address(c).startswith("tcp://127.0.0.1:") for c in CHANNELS)
    assert a.bind_address("transitions") == "tcp://127.0.0.1:5555"


def test_multi_host_override():
    a = RuntimeAddresses().with_host(
        "gpu-box.lan", ["transitions", "actor_weights"], bind_host="0.0.0.0", keys_dir="/etc/gcr/keys"
    )
    assert a.connect_address("transitions") == "tcp://gpu-box.lan:5555"
    assert a.bind_address("transitions") == "tcp://0.0.0.0:5555"
    assert a.connect_address("heartbeats") == "tcp://127.0.0.1:5562"
    assert a.keys_dir == "/etc/gcr/keys"
    assert RuntimeAddresses.from_json(a.to_json()) == a
    assert Endpoint("fd00::2", 7).connect_address == "tcp://[fd00::2]:7"


def test_local_base_port_and_validation():
    a = RuntimeAddresses.local(base_port=6000)
    assert sorted(a.endpoint(c).port for c in CHANNELS) == list(range(6000, 6000 + len(CHANNELS)))
    with pytest.raises(GcrError, match="both use"):
        RuntimeAddresses(transitions=Endpoint("127.0.0.1", 5556))
    with pytest.raises(GcrError, match="unknown channel"):
        a.endpoint("weights")
    with pytest.raises(GcrError, match="unknown fields"):
        RuntimeAddresses.from_dict({"weights": {}})


def test_transport_from_config_without_keys(monkeypatch):
    monkeypatch.delenv("GCR_KEYS_DIR", raising=False)
    t = RuntimeAddresses().transport()
    assert isinstance(t, Transport) and t.keys is None
    t.close()
