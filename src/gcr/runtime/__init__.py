"""Transport layer of the asynchronous runtime: ZeroMQ + msgpack channels between the five roles.

Pieces (each module's docstring says why it is built the way it is):

* :mod:`~gcr.runtime.messages` – msgpack + raw array frames, schema-versioned, no pickle.
* :mod:`~gcr.runtime.transport` / :mod:`~gcr.runtime.keys` – one context per process; CURVE
  keys required on any non-loopback address.
* :mod:`~gcr.runtime.reliable` – transitions with sequence numbers, acks, re-sends, dedup.
* :mod:`~gcr.runtime.pubsub` – latest-value broadcast of weights / reward checkpoints.
* :mod:`~gcr.runtime.reqrep` – request/reply with a deadline on every call.
* :mod:`~gcr.runtime.heartbeat` – liveness of every role, death and rejoin events.
* :mod:`~gcr.runtime.queues` – bounded queues and counters: every drop is counted and logged.
* :mod:`~gcr.runtime.supervisor` – roles as subprocesses with a thread budget, restart on request.
* :mod:`~gcr.runtime.config` – :class:`RuntimeAddresses`, loopback defaults, multi-host overrides.
"""

from gcr.runtime.config import CHANNELS, Endpoint, RuntimeAddresses
from gcr.runtime.errors import MessageError, PeerTimeout, RemoteError, SecurityError
from gcr.runtime.heartbeat import HeartbeatMonitor, HeartbeatSender, PeerEvent, PeerState
from gcr.runtime.keys import KeyRing, generate_keys, load_keys
from gcr.runtime.messages import SCHEMA_VERSION, Message, decode, encode
from gcr.runtime.pubsub import Publisher, Subscriber, Update
from gcr.runtime.queues import BoundedQueue, Counters
from gcr.runtime.reliable import Delivery, ReliableReceiver, ReliableSender
from gcr.runtime.reqrep import ReplyServer, RequestClient
from gcr.runtime.supervisor import RoleContext, RoleExit, RoleSpec, Supervisor, thread_env
from gcr.runtime.transport import Transport, is_local_address

__all__ = [
    "CHANNELS", "SCHEMA_VERSION", "BoundedQueue", "Counters", "Delivery", "Endpoint", "HeartbeatMonitor",
    "HeartbeatSender", "KeyRing", "Message", "MessageError", "PeerEvent", "PeerState", "PeerTimeout", "Publisher",
    "ReliableReceiver", "ReliableSender", "RemoteError", "ReplyServer", "RequestClient", "RoleContext", "RoleExit",
    "RoleSpec", "RuntimeAddresses", "SecurityError", "Subscriber", "Supervisor", "Transport", "Update", "decode",
    "encode", "generate_keys", "is_local_address", "load_keys", "thread_env",
]
