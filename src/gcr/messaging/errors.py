"""Runtime errors: all are :class:`~gcr.errors.GcrError`, so the CLI prints them without a traceback."""

from __future__ import annotations

from gcr.errors import GcrError

__all__ = ["MessageError", "PeerTimeout", "RemoteError", "SecurityError"]


class MessageError(GcrError):
    """A message that cannot be decoded (malformed, or another schema version).

    Receivers catch it, count it and go on: a bad message from one peer must not take down the
    process that serves the others.
    """


class PeerTimeout(GcrError):
    """A peer did not answer in time; the message names the peer, the address and the timeout."""


class RemoteError(GcrError):
    """The peer received the request but its handler failed; the message carries the peer's error."""


class SecurityError(GcrError):
    """A socket would be reachable from the network without CURVE keys, or the keys are unusable."""
