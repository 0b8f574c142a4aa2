"""Where every runtime channel lives: one host and port per channel, loopback by default.

Each channel is bound by exactly one role (the server side) and connected to by the others.
For a robot PC + GPU server, move the channels whose server runs on the GPU box to its
address with :meth:`RuntimeAddresses.with_host`; non-loopback channels then need CURVE keys
(``keys_dir``), which :meth:`RuntimeAddresses.transport` loads.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from gcr.errors import GcrError

__all__ = ["CHANNELS", "Endpoint", "RuntimeAddresses"]


@dataclasses.dataclass(frozen=True)
class Endpoint:
    """A channel's server: connect to ``host:port``; bind ``bind_host`` (default ``host``) there.

    ``bind_host="0.0.0.0"`` or ``"*"`` listens on every interface while peers connect to
    ``host``, e.g. a host name.
    """

    host: str
    port: int
    bind_host: str | None = None

    @staticmethod
    def _fmt(host: str, port: int) -> str:
        return f"tcp://[{host}]:{port}" if ":" in host else f"tcp://{host}:{port}"

    @property
    def connect_address(self) -> str:
        return self._fmt(self.host, self.port)

    @property
    def bind_address(self) -> str:
        return self._fmt(self.bind_host or self.host, self.port)


#: channel → (default port, which role binds it, what flows). Ports 5555–5562 on 127.0.0.1.
CHANNELS: dict[str, tuple[int, str, str]] = {
    "transitions": (5555, "rl_learner", "actor → learner transitions (pulled from the actor's log)"),
    "actor_weights": (5556, "rl_learner", "learner → actor policy weights (latest-value broadcast)"),
    "reward_frames": (5557, "reward_predictor", "frames whose Φ is wanted (at most once; asked again)"),
    "reward_values": (5558, "rl_learner", "predictor → learner Φ values (at most once)"),
    "reward_checkpoints": (5559, "reward_learner", "reward learner → predictor checkpoints (latest-value broadcast)"),
    "negatives": (5560, "reward_learner", "final frames of failed episodes (pulled from the actor's log)"),
    "goal_classifier": (5561, "goal_classifier", "success queries (request/reply)"),
    "heartbeats": (5562, "supervisor", "role heartbeats"),
}


def _endpoint_field(channel: str):
    port = CHANNELS[channel][0]
    return dataclasses.field(default_factory=lambda: Endpoint("127.0.0.1", port))


@dataclasses.dataclass(frozen=True)
class RuntimeAddresses:
    """Every channel's endpoint plus the CURVE keys directory; JSON round-trips for role kwargs."""

    transitions: Endpoint = _endpoint_field("transitions")
    actor_weights: Endpoint = _endpoint_field("actor_weights")
    reward_frames: Endpoint = _endpoint_field("reward_frames")
    reward_values: Endpoint = _endpoint_field("reward_values")
    reward_checkpoints: Endpoint = _endpoint_field("reward_checkpoints")
    negatives: Endpoint = _endpoint_field("negatives")
    goal_classifier: Endpoint = _endpoint_field("goal_classifier")
    heartbeats: Endpoint = _endpoint_field("heartbeats")
    keys_dir: str | None = None

    def __post_init__(self):
        seen: dict[tuple[str, int], str] = {}
        for name in CHANNELS:
            ep = getattr(self, name)
            if not isinstance(ep, Endpoint):
                raise GcrError(f"RuntimeAddresses.{name} must be an Endpoint, got {type(ep).__name__}")
            if not 0 <= ep.port <= 65535:
                raise GcrError(f"RuntimeAddresses.{name}: port {ep.port} is out of range")
            key = (ep.bind_host or ep.host, ep.port)
            if ep.port and key in seen:
                raise GcrError(
                    f"RuntimeAddresses: {name} and {seen[key]} both use {ep.bind_address}; give each "
                    "channel its own port"
                )
            seen[key] = name

    def endpoint(self, channel: str) -> Endpoint:
        if channel not in CHANNELS:
            raise GcrError(f"unknown channel {channel!r}; channels: {', '.join(CHANNELS)}")
        return getattr(self, channel)

    def bind_address(self, channel: str) -> str:
        return self.endpoint(channel).bind_address

    def connect_address(self, channel: str) -> str:
        return self.endpoint(channel).connect_address

    @classmethod
    def local(cls, base_port: int = 5555, host: str = "127.0.0.1") -> RuntimeAddresses:
        """All channels on ``host`` at consecutive ports from ``base_port`` (two runs side by side)."""
        return cls(**{name: Endpoint(host, base_port + i) for i, name in enumerate(CHANNELS)})

    def with_host(
        self,
        host: str,
        channels: Iterable[str] | None = None,
        *,
        bind_host: str | None = None,
        keys_dir: str | os.PathLike | None = None,
    ) -> RuntimeAddresses:
        """A copy with ``channels`` (default: all) served from ``host`` (e.g. the GPU server)."""
        changes: dict[str, Any] = {}
        for name in CHANNELS if channels is None else channels:
            ep = self.endpoint(name)
            changes[name] = Endpoint(host, ep.port, bind_host)
        if keys_dir is not None:
            changes["keys_dir"] = str(keys_dir)
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return {**{n: dataclasses.asdict(getattr(self, n)) for n in CHANNELS}, "keys_dir": self.keys_dir}

    @classmethod
    def from_dict(cls, data: Mapping) -> RuntimeAddresses:
        unknown = set(data) - set(CHANNELS) - {"keys_dir"}
        if unknown:
            raise GcrError(
                f"RuntimeAddresses: unknown fields {sorted(unknown)}; known: {', '.join(CHANNELS)}, keys_dir"
            )
        kwargs: dict[str, Any] = {n: Endpoint(**data[n]) for n in CHANNELS if n in data}
        return cls(**kwargs, keys_dir=data.get("keys_dir"))

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def from_json(cls, text: str) -> RuntimeAddresses:
        return cls.from_dict(json.loads(text))

    def transport(self, client: str = "client"):
        """A :class:`~gcr.messaging.transport.Transport` with this config's keys (None: loopback only)."""
        from gcr.messaging.transport import Transport

        return Transport(Path(self.keys_dir) if self.keys_dir else None, client=client)
