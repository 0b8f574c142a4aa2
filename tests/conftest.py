import os

# Tests share two cores with whatever else runs: keep every library to one thread.
for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(var, "1")
# torch.compile costs 15-30 s per agent on two cores: off for the suite (roles started by tests
# inherit it); tests/agents/test_speed.py asks for the compiled path explicitly.
os.environ.setdefault("GCR_COMPILE", "0")
# pytest-xdist workers (gw0, gw1, ...) start runs side by side: each draws its runs' ports from a
# range of its own (gcr.runtime.run.pick_base_port), below the OS's ephemeral ports.
_worker = os.environ.get("PYTEST_XDIST_WORKER", "")
if _worker.startswith("gw"):
    _lo = 10000 + 4000 * (int(_worker[2:]) % 5)
    os.environ["GCR_PORT_RANGE"] = f"{_lo}-{_lo + 4000}"

# A harness that starts pytest in the background (`cmd &`, nohup) leaves SIGINT ignored, and an
# ignored signal stays ignored in every child: the Ctrl-C tests would then wait for nothing.
import signal  # noqa: E402

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


import ipaddress  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402

import pytest  # noqa: E402

from gcr.messaging import Transport  # noqa: E402


@pytest.fixture
def free_address():
    """A loopback address that nothing listens on, for a test that connects before it binds: its port is below
    the OS's ephemeral range (and in this xdist worker's range), so a connecting socket cannot take it as its
    own local port (a TCP self-connect), nor can another test's ``:0`` bind."""
    import random

    from gcr.runtime.run import pick_base_port

    return f"tcp://127.0.0.1:{pick_base_port('127.0.0.1', preferred=random.randrange(20000, 32000), n=1)}"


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
