import ipaddress
import socket
import subprocess
from pathlib import Path

import pytest

from gcr.runtime import Transport

ROLES = Path(__file__).with_name("roles.py")


@pytest.fixture
def transport():
    """A private ZeroMQ context per test, so a failing test's sockets cannot disturb the next."""
    t = Transport()
    yield t
    t.close(timeout=2.0)


def _bindable(ip: str) -> bool:
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind((ip, 0))
        return True
    except OSError:
        return False


def find_lan_ip() -> str | None:
    """A non-loopback IPv4 address of this machine (`hostname -I`, else the default route's)."""
    candidates = []
    try:
        candidates += subprocess.run(["hostname", "-I"], capture_output=True, text=True, timeout=5).stdout.split()
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))  # no packet is sent; this only picks the outgoing interface
            candidates.append(s.getsockname()[0])
    except OSError:
        pass
    for c in candidates:
        try:
            ip = ipaddress.ip_address(c)
        except ValueError:
            continue
        if ip.version == 4 and not ip.is_loopback and not ip.is_unspecified and _bindable(c):
            return c
    return None


@pytest.fixture(scope="session")
def lan_ip():
    ip = find_lan_ip()
    if ip is None:
        pytest.skip("this machine has no bindable non-loopback IPv4 address (hostname -I found none)")
    return ip
