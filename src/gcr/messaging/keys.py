"""CURVE key files: one server key pair, one key pair per client, and the list of allowed clients.

Layout of a keys directory (ZeroMQ's certificate format)::

    server.key, server.key_secret        every binding socket; connecting peers need server.key
    <client>.key, <client>.key_secret    the identity a connecting socket presents
    authorized_clients/<client>.key      public keys a binding socket accepts; nothing else gets in

For a robot PC + GPU server, generate once and copy the directory to both hosts (or copy only
``server.key``, the host's own client pair and, on binding hosts, ``authorized_clients``).
Secret files are created mode 0600 in a 0700 directory.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
import stat
from collections.abc import Iterable
from pathlib import Path

import zmq
import zmq.auth

from gcr.messaging.errors import SecurityError

__all__ = ["AUTHORIZED_DIR", "KeyRing", "generate_keys", "load_keys"]

log = logging.getLogger(__name__)

AUTHORIZED_DIR = "authorized_clients"
_SERVER = "server"


@dataclasses.dataclass(frozen=True)
class KeyRing:
    """The CURVE keys of one host, as loaded from a keys directory (Z85-encoded bytes)."""

    directory: Path
    server_public: bytes
    server_secret: bytes | None
    client_name: str
    client_public: bytes | None
    client_secret: bytes | None

    @property
    def authorized_dir(self) -> Path:
        return self.directory / AUTHORIZED_DIR

    def require_server(self) -> tuple[bytes, bytes]:
        """(public, secret) for a binding socket, or a :class:`SecurityError` naming the missing file."""
        if self.server_secret is None:
            raise SecurityError(
                f"{self.directory / 'server.key_secret'} is missing: this host cannot bind a "
                "network address without the server secret key. Copy it from the host where "
                "the keys were generated, or run generate_keys() there."
            )
        if not self.authorized_dir.is_dir() or not any(self.authorized_dir.glob("*.key")):
            raise SecurityError(
                f"{self.authorized_dir} holds no client public keys (*.key), so every client would "
                "be refused. Run generate_keys(dir, clients=[...]) or copy the clients' .key files there."
            )
        return self.server_public, self.server_secret

    def require_client(self) -> tuple[bytes, bytes]:
        """(public, secret) for a connecting socket, or a :class:`SecurityError` naming the missing file."""
        if self.client_public is None or self.client_secret is None:
            raise SecurityError(
                f"{self.directory / (self.client_name + '.key_secret')} is missing: this host "
                f"cannot connect to a network address as client {self.client_name!r}. Run "
                f"generate_keys({str(self.directory)!r}, clients=[{self.client_name!r}]) and copy "
                "the new authorized_clients/*.key to the binding hosts."
            )
        return self.client_public, self.client_secret


def _check_name(name: str) -> None:
    if (
        not name
        or name == _SERVER
        or os.sep in name
        or name.startswith(".")
        or not name.replace("-", "").replace("_", "").isalnum()
    ):
        raise SecurityError(f"bad client key name {name!r}: use letters, digits, '-' and '_', and not 'server'")


def generate_keys(
    directory: str | os.PathLike, clients: Iterable[str] = ("client",), *, overwrite: bool = False
) -> KeyRing:
    """Create the server key pair and one key pair per client name in ``directory``; return its ring.

    Existing key pairs are kept (so adding a client never invalidates the others) unless
    ``overwrite``, which replaces them all: every host then needs the new files. Each client's
    public key is also placed in ``authorized_clients/``.
    """
    if not zmq.has("curve"):
        raise SecurityError("this libzmq was built without CURVE support; install pyzmq from its wheels")
    clients = list(clients)
    for name in clients:
        _check_name(name)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    directory.chmod(0o700)
    authorized = directory / AUTHORIZED_DIR
    authorized.mkdir(exist_ok=True)
    for name in [_SERVER, *clients]:
        public, secret = directory / f"{name}.key", directory / f"{name}.key_secret"
        if overwrite or not (public.exists() and secret.exists()):
            zmq.auth.create_certificates(str(directory), name)
            secret.chmod(0o600)
            log.info("created CURVE key pair %s", public)
        if name != _SERVER:
            shutil.copyfile(public, authorized / public.name)
    return load_keys(directory, client=clients[0] if clients else "client")


def _load(path: Path) -> tuple[bytes | None, bytes | None]:
    if not path.exists():
        return None, None
    try:
        return zmq.auth.load_certificate(str(path))
    except (ValueError, OSError) as e:
        raise SecurityError(
            f"cannot read the CURVE key file {path}: {e}. Regenerate it with generate_keys()."
        ) from None


def load_keys(directory: str | os.PathLike, client: str = "client") -> KeyRing:
    """The keys in ``directory``, presenting ``client``'s key pair when connecting.

    Only ``server.key`` is required here; a missing secret is reported when a socket needs it.
    """
    directory = Path(directory)
    server_public_path = directory / "server.key"
    if not server_public_path.exists():
        raise SecurityError(
            f"no CURVE keys in {directory} ({server_public_path.name} is missing). Create them "
            f"with gcr.messaging.generate_keys({str(directory)!r}) and copy the directory to every host."
        )
    _check_name(client)
    server_public, _ = _load(server_public_path)
    _, server_secret = _load(directory / "server.key_secret")
    client_public, _ = _load(directory / f"{client}.key")
    _, client_secret = _load(directory / f"{client}.key_secret")
    for path in (directory / "server.key_secret", directory / f"{client}.key_secret"):
        if path.exists() and path.stat().st_mode & (stat.S_IRWXG | stat.S_IRWXO):
            log.warning("%s is readable by other users; run: chmod 600 %s", path, path)
    return KeyRing(directory, server_public, server_secret, client, client_public, client_secret)
