"""One ZeroMQ context per process, with the CURVE policy: no network-reachable socket without keys.

Every socket of the runtime is bound and connected through :meth:`Transport.bind` and
:meth:`Transport.connect`. The policy depends on the address only, so both ends agree without
negotiation:

* loopback (``127.0.0.0/8``, ``::1``, ``localhost``), ``ipc://`` and ``inproc://``: plain
  ZeroMQ unless ``curve="always"``; only local users can reach these.
* anything else (a LAN address, ``*``, ``0.0.0.0``, a host name): CURVE encryption and
  authentication. A binding socket is a CURVE server whose ZAP handler
  (:class:`zmq.auth.thread.ThreadAuthenticator`) admits only the public keys in
  ``authorized_clients/``; a connecting socket presents its client key pair. Without keys,
  binding or connecting raises :class:`SecurityError` instead of opening the port to anyone who
  could inject transitions or weights.
"""

from __future__ import annotations

import ipaddress
import logging
import os
import socket as pysocket
import threading
import time
import uuid
from pathlib import Path

import zmq
from zmq.auth.thread import ThreadAuthenticator
from zmq.utils.monitor import recv_monitor_message

from gcr.errors import GcrError
from gcr.messaging.errors import SecurityError
from gcr.messaging.keys import KeyRing, load_keys

__all__ = ["SocketWatch", "Transport", "host_of", "is_local_address"]

log = logging.getLogger(__name__)

KEYS_ENV = "GCR_KEYS_DIR"
BIND_RETRY_S = 1.0


def host_of(address: str) -> str | None:
    """The host part of a ``tcp://host:port`` address (brackets stripped), None for other schemes."""
    scheme, sep, rest = address.partition("://")
    if not sep or scheme != "tcp":
        return None
    rest = rest.split(";")[-1]  # "tcp://source;host:port" connects from a given source
    host = rest.rsplit(":", 1)[0] if ":" in rest else rest
    return host[1:-1] if host.startswith("[") and host.endswith("]") else host


def is_local_address(address: str) -> bool:
    """True when only this machine can reach ``address`` (loopback tcp, ipc, inproc)."""
    scheme = address.partition("://")[0]
    if scheme in ("inproc", "ipc"):
        return True
    host = host_of(address)
    if host is None or host in ("*", ""):
        return False
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:  # a host name: local only if every address it resolves to is loopback
        infos = pysocket.getaddrinfo(host, None)
    except OSError:
        return False  # an interface name ("eth0") or an unknown host: treat as network-reachable
    return bool(infos) and all(ipaddress.ip_address(info[4][0].split("%")[0]).is_loopback for info in infos)


def _normalize(address: str, bind: bool = False) -> str:
    if "://" not in address:
        raise GcrError(f"bad ZeroMQ address {address!r}: expected e.g. tcp://127.0.0.1:5555")
    if bind and address.startswith("tcp://") and address.endswith(":0"):
        return address[:-2] + ":*"  # ZeroMQ spells "any free port" as *
    return address


class Transport:
    """A ZeroMQ context plus the keys and the CURVE policy of this process.

    ``keys``: a :class:`KeyRing`, a keys directory, or None (then ``$GCR_KEYS_DIR`` if set);
    ``client`` picks the client key pair when a directory is given. ``curve="always"`` uses CURVE
    on loopback too. Thread-safe; sockets themselves are not (one thread per socket).
    """

    def __init__(
        self,
        keys: KeyRing | str | os.PathLike | None = None,
        *,
        client: str = "client",
        curve: str = "auto",
        context: zmq.Context | None = None,
    ):
        if curve not in ("auto", "always"):
            raise ValueError(f"curve must be 'auto' or 'always', got {curve!r}")
        if keys is None and os.environ.get(KEYS_ENV):
            keys = os.environ[KEYS_ENV]
        if keys is not None and not isinstance(keys, KeyRing):
            keys = load_keys(Path(keys), client=client)
        self.keys: KeyRing | None = keys
        self.curve = curve
        self._own_context = context is None
        self.context = context if context is not None else zmq.Context()
        self._auth: ThreadAuthenticator | None = None
        self._lock = threading.Lock()
        self._closed = False

    _default: Transport | None = None
    _default_lock = threading.Lock()

    @classmethod
    def default(cls) -> Transport:
        """The process-wide transport (keys from ``$GCR_KEYS_DIR``), created on first use."""
        with cls._default_lock:
            if cls._default is None or cls._default._closed:
                cls._default = cls()
            return cls._default

    def uses_curve(self, address: str) -> bool:
        return address.startswith("tcp://") and (self.curve == "always" or not is_local_address(address))

    def socket(self, socket_type: int) -> zmq.Socket:
        """A new socket that drops unsent messages on close (a dead peer must not block shutdown)."""
        sock = self.context.socket(socket_type)
        sock.linger = 0
        return sock

    def bind(self, sock: zmq.Socket, address: str) -> str:
        """Bind ``sock`` (as CURVE server where the policy says so); return the actual endpoint.

        Port 0 (or ``*``) picks a free port; the returned endpoint names it.
        """
        address = _normalize(address, bind=True)
        if self.uses_curve(address):
            if self.keys is None:
                raise SecurityError(
                    f"refusing to bind {address} without CURVE keys: anyone who can reach this port could inject "
                    "transitions or weights. Create keys with gcr.messaging.generate_keys(DIR), copy DIR to every "
                    f"host and pass keys=DIR (or set ${KEYS_ENV}); or bind 127.0.0.1 for a one-machine run."
                )
            public, secret = self.keys.require_server()
            self._start_auth()
            sock.curve_secretkey = secret
            sock.curve_publickey = public
            sock.curve_server = True
        self._ipv6(sock, address)
        deadline = time.monotonic() + BIND_RETRY_S
        while True:
            try:
                sock.bind(address)
                break
            except zmq.ZMQError as e:
                # A socket closed a moment ago releases its port asynchronously: retry briefly.
                if e.errno == zmq.EADDRINUSE and time.monotonic() < deadline:
                    time.sleep(0.05)
                    continue
                raise GcrError(
                    f"cannot bind {address}: {e}. Is another process (an earlier run?) using the "
                    "port, or is the address not one of this host's interfaces?"
                ) from None
        return sock.getsockopt_string(zmq.LAST_ENDPOINT)

    def connect(self, sock: zmq.Socket, address: str, *, watch: bool = False) -> SocketWatch | None:
        """Connect ``sock`` (presenting the client key pair where the policy says so).

        ``watch=True`` attaches a :class:`SocketWatch` first (so no early event is missed) and returns it.
        """
        address = _normalize(address)
        if self.uses_curve(address):
            if self.keys is None:
                raise SecurityError(
                    f"refusing to connect to {address} without CURVE keys: the peer requires them, and traffic "
                    "would be unauthenticated. Copy the keys directory from the peer's host and pass keys=DIR "
                    f"(or set ${KEYS_ENV})."
                )
            public, secret = self.keys.require_client()
            sock.curve_secretkey = secret
            sock.curve_publickey = public
            sock.curve_serverkey = self.keys.server_public
        self._ipv6(sock, address)
        watcher = SocketWatch(sock, address) if watch else None
        try:
            sock.connect(address)
        except zmq.ZMQError as e:
            if watcher is not None:
                watcher.close()
            raise GcrError(f"cannot connect to {address}: {e}") from None
        return watcher

    @staticmethod
    def _ipv6(sock: zmq.Socket, address: str) -> None:
        host = host_of(address)
        if host and ":" in host:
            sock.ipv6 = True

    def _start_auth(self) -> None:
        with self._lock:
            if self._auth is None:
                auth = ThreadAuthenticator(self.context, log=logging.getLogger("gcr.messaging.auth"))
                auth.start()
                auth.configure_curve(domain="*", location=str(self.keys.authorized_dir))
                self._auth = auth

    def close(self, timeout: float = 5.0) -> None:
        """Stop the authenticator and, if this transport created it, the context.

        Close every component first: a context does not end while its sockets live, so after
        ``timeout`` s this gives up on the context (logged) rather than hang the process.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._auth is not None:
                self._auth.stop()
                self._auth = None
        if self._own_context:
            t = threading.Thread(target=self.context.term, name="gcr-context-term", daemon=True)
            t.start()
            t.join(timeout)
            if t.is_alive():
                log.warning(
                    "ZeroMQ context still has open sockets after %.1f s; close every component before the transport",
                    timeout,
                )

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


#: The connection events a :class:`SocketWatch` reads.
WATCHED = (
    zmq.EVENT_HANDSHAKE_SUCCEEDED
    | zmq.EVENT_DISCONNECTED
    | zmq.EVENT_HANDSHAKE_FAILED_AUTH
    | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
)


class SocketWatch:
    """The connection events of one connecting socket, to say *why* a peer is silent.

    ZeroMQ reconnects silently; a refused CURVE handshake looks like a dead peer unless someone
    reads the monitor. :meth:`poll` must be called from the thread that owns the socket.
    """

    def __init__(self, sock: zmq.Socket, address: str):
        self.address = address
        self.connected = False
        self.handshakes = 0
        self.failure: str | None = None
        self._sock = sock
        # A unique endpoint: pyzmq's default reuses the fd number, which collides after a socket is recycled.
        # Only the events read below: a dead peer's reconnect tries (several a second) would fill the monitor's
        # queue, and libzmq's disable_monitor then blocks for good on a full queue (a client's close hung).
        self.monitor = sock.get_monitor_socket(addr=f"inproc://gcr-monitor-{uuid.uuid4().hex}", events=WATCHED)

    def poll(self) -> list[int]:
        """Consume pending events; return the event codes (zmq.EVENT_*) seen."""
        seen = []
        while True:
            try:
                event = recv_monitor_message(self.monitor, zmq.NOBLOCK)
            except zmq.Again:
                return seen
            code = event["event"]
            seen.append(code)
            if code == zmq.EVENT_HANDSHAKE_SUCCEEDED:
                self.connected, self.failure = True, None
                self.handshakes += 1
            elif code == zmq.EVENT_DISCONNECTED:
                self.connected = False
            elif code == zmq.EVENT_HANDSHAKE_FAILED_AUTH:
                self.failure = (
                    f"{self.address} refused this client's CURVE key (status {event['value']}): copy this "
                    "client's .key into the server's authorized_clients/ and restart the server"
                )
                log.warning("%s", self.failure)
            elif code == zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL:
                self.failure = (
                    f"handshake with {self.address} failed (protocol error {event['value']}): most likely "
                    "one side uses CURVE and the other does not, or the server key does not match"
                )
                log.warning("%s", self.failure)

    def close(self) -> None:
        self.poll()  # room in the monitor's queue for the stop event that disable_monitor sends
        try:
            self._sock.disable_monitor()
        except zmq.ZMQError:
            pass
        self.monitor.close(linger=0)
