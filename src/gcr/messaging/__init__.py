"""The messaging layer: ZeroMQ + msgpack channels between gcr's processes, with no knowledge of RL.

Pieces (each module's docstring says why it is built the way it is):

* :mod:`~gcr.messaging.messages` – msgpack + raw array frames, schema-versioned, no pickle.
* :mod:`~gcr.messaging.transport` / :mod:`~gcr.messaging.keys` – one context per process; CURVE
  keys required on any non-loopback address.
* :mod:`~gcr.messaging.io_component` – one I/O thread per process that owns every socket.
* :mod:`~gcr.messaging.stream_log` – the one reliable stream: the receiver pulls the sender's own log
  on disk, in order, once; kill -9 of either end loses nothing.
* :mod:`~gcr.messaging.pubsub` – latest-value broadcast of weights / reward checkpoints.
* :mod:`~gcr.messaging.reqrep` – request/reply with a deadline on every call.
* :mod:`~gcr.messaging.heartbeat` – liveness of every process, death and rejoin events.
* :mod:`~gcr.messaging.queues` – bounded queues and counters: every drop is counted and logged.
* :mod:`~gcr.messaging.addresses` – :class:`RuntimeAddresses`, loopback defaults, multi-host overrides.

The roles that talk over it (actor, learner, reward learner, reward predictor, goal classifier)
and the supervisor that starts them are in :mod:`gcr.runtime`.
"""

from gcr.messaging.addresses import CHANNELS, Endpoint, RuntimeAddresses
from gcr.messaging.errors import MessageError, PeerTimeout, RemoteError, SecurityError
from gcr.messaging.heartbeat import HeartbeatMonitor, HeartbeatSender, PeerEvent, PeerState
from gcr.messaging.keys import KeyRing, generate_keys, load_keys
from gcr.messaging.messages import SCHEMA_VERSION, Message, decode, encode
from gcr.messaging.pubsub import Publisher, Subscriber, Update
from gcr.messaging.queues import BoundedQueue, Counters
from gcr.messaging.reqrep import ReplyServer, RequestClient
from gcr.messaging.stream_log import Delivery, ItemLog, LogReceiver, LogSender
from gcr.messaging.transport import Transport, is_local_address

__all__ = [
    "CHANNELS",
    "SCHEMA_VERSION",
    "BoundedQueue",
    "Counters",
    "Delivery",
    "Endpoint",
    "HeartbeatMonitor",
    "HeartbeatSender",
    "ItemLog",
    "KeyRing",
    "LogReceiver",
    "LogSender",
    "Message",
    "MessageError",
    "PeerEvent",
    "PeerState",
    "PeerTimeout",
    "Publisher",
    "RemoteError",
    "ReplyServer",
    "RequestClient",
    "RuntimeAddresses",
    "SecurityError",
    "Subscriber",
    "Transport",
    "Update",
    "decode",
    "encode",
    "generate_keys",
    "is_local_address",
    "load_keys",
]
