"""Key files: generated once, kept on re-run, readable by load_keys, secrets private."""

import stat

import pytest

from gcr.messaging import SecurityError, generate_keys, load_keys


def test_generate_and_load(tmp_path):
    ring = generate_keys(tmp_path / "keys", clients=["robot", "gpu"])
    d = tmp_path / "keys"
    assert {p.name for p in d.iterdir()} >= {
        "server.key",
        "server.key_secret",
        "robot.key",
        "robot.key_secret",
        "gpu.key",
        "gpu.key_secret",
        "authorized_clients",
    }
    assert {p.name for p in (d / "authorized_clients").iterdir()} == {"robot.key", "gpu.key"}
    assert stat.S_IMODE((d / "server.key_secret").stat().st_mode) == 0o600
    assert ring.client_name == "robot" and len(ring.server_public) == 40 and ring.server_secret
    again = generate_keys(d, clients=["robot", "arm2"])  # adding a client keeps the existing keys
    assert again.server_public == ring.server_public and again.client_public == ring.client_public
    assert load_keys(d, client="gpu").client_public != ring.client_public


def test_missing_keys_are_clear_errors(tmp_path):
    with pytest.raises(SecurityError, match="generate_keys"):
        load_keys(tmp_path / "nope")
    generate_keys(tmp_path, clients=["robot"])
    ring = load_keys(tmp_path, client="absent")
    with pytest.raises(SecurityError, match="absent.key_secret"):
        ring.require_client()
    (tmp_path / "server.key_secret").unlink()
    with pytest.raises(SecurityError, match="server.key_secret"):
        load_keys(tmp_path).require_server()
    with pytest.raises(SecurityError, match="bad client key name"):
        generate_keys(tmp_path, clients=["server"])
