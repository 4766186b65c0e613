"""Every Zenoh key expression of the system (DESIGN §3), as functions of the vehicle namespace.

No other module formats a key: services, tools and tests call these. `<v>` is the vehicle
namespace (default "ego"); service names and instance ids are single key chunks.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import StrEnum

ROOT = "fcp"
DEFAULT_NAMESPACE = "ego"

ALL_FCP = f"{ROOT}/**"
all_fcp = ALL_FCP  # the recorder's subscription: every message of every vehicle

# One key chunk: no '/', no wildcard or reserved characters ('*', '$', '#', '?', a leading '@').
_CHUNK = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._:\-]*")


class Channel(StrEnum):
    """The per-vehicle data channels, as their path below `fcp/<v>/`: the message each carries (the table
    `messages.CHANNEL_MESSAGES`), who publishes it → who listens."""

    REFERENCE = "route/reference"  # ReferencePath, bridge → all (also answered as a queryable)
    VEHICLE_STATE = "vehicle/state"  # VehicleState, bridge → all
    OBJECTS = "perception/objects"  # ObjectList, bridge → perception_proc
    FRENET_OBSTACLES = "frenet/obstacles"  # FrenetObstacles, perception_proc → decision, optimizer, tracker
    PARTITION = "decision/partition"  # Partition, decision → bounds
    CORRIDOR = "corridor"  # Corridor, bounds → optimizer
    LOCAL_PATH = "path/local"  # LocalPath, optimizer → tracker
    COMMAND = "control/command"  # Command, tracker → bridge

    def key(self, v: str = DEFAULT_NAMESPACE) -> str:
        """The channel's key in namespace `v`."""
        return channel(v, self)


def chunk(name: str, what: str = "name") -> str:
    """`name` unchanged if it is a valid single key chunk; ValueError naming `what` otherwise."""
    if not isinstance(name, str) or not _CHUNK.fullmatch(name):
        raise ValueError(f"{what} {name!r} is not a single key chunk (letters, digits, . _ : -)")
    return name


def sanitize_chunk(text: str) -> str:
    """`text` made into a valid key chunk (other characters become '-'), e.g. for a hostname."""
    out = re.sub(r"[^A-Za-z0-9._:\-]", "-", text).lstrip(".:-") or "x"
    return out


def _ns(v: str) -> str:
    return f"{ROOT}/{chunk(v, 'namespace')}"


def channel(v: str, ch: Channel) -> str:
    """Key of a data channel in namespace `v`."""
    return f"{_ns(v)}/{ch.value}"


# The key of each data channel, by the channel's name: `topics.corridor(v)` is `Channel.CORRIDOR.key(v)`.
reference = Channel.REFERENCE.key
vehicle_state = Channel.VEHICLE_STATE.key
objects = Channel.OBJECTS.key
frenet_obstacles = Channel.FRENET_OBSTACLES.key
partition = Channel.PARTITION.key
corridor = Channel.CORRIDOR.key
local_path = Channel.LOCAL_PATH.key
command = Channel.COMMAND.key


def diag(v: str, service: str) -> str:
    """Diagnostics of one service (every instance publishes here at 1 Hz)."""
    return f"{_ns(v)}/diag/{chunk(service, 'service')}"


def diag_all(v: str = DEFAULT_NAMESPACE) -> str:
    """Diagnostics of every service of namespace `v`."""
    return f"{_ns(v)}/diag/*"


def events(v: str, service: str) -> str:
    """AdminEvent messages of one service (policy switches, hand-overs)."""
    return f"{diag(v, service)}/events"


def bench_hop(v: str, leg: str) -> str:
    """The hop-floor measurement's keys (bench/hop.py), `leg` "ping" or "pong": bare payloads, no message."""
    return f"{_ns(v)}/bench/hop/{chunk(leg, 'leg')}"


def admin(v: str, service: str, what: str) -> str:
    """Queryable `what` (e.g. "status", "config", "policy") of a service."""
    return f"{_ns(v)}/admin/{chunk(service, 'service')}/{chunk(what, 'admin name')}"


def admin_any(v: str, what: str) -> str:
    """Queryable `what` of every service of namespace `v` (e.g. every "status")."""
    return f"{_ns(v)}/admin/*/{chunk(what, 'admin name')}"


def admin_all(v: str = DEFAULT_NAMESPACE, service: str = "*") -> str:
    """Every admin queryable of `service` ("*": of every service)."""
    svc = "*" if service == "*" else chunk(service, "service")
    return f"{_ns(v)}/admin/{svc}/**"


def alive(v: str, service: str, instance: str) -> str:
    """Liveliness token of one service instance."""
    return f"{_ns(v)}/alive/{chunk(service, 'service')}/{chunk(instance, 'instance')}"


def alive_all(v: str = DEFAULT_NAMESPACE) -> str:
    """Every liveliness token of namespace `v`."""
    return f"{_ns(v)}/alive/**"


@dataclass(frozen=True)
class AliveKey:
    namespace: str
    service: str
    instance: str


def parse_alive(key: str) -> AliveKey:
    """`fcp/<v>/alive/<service>/<instance>` → its parts; ValueError for any other key."""
    parts = str(key).split("/")
    if len(parts) != 5 or parts[0] != ROOT or parts[2] != "alive" or not all(map(_CHUNK.fullmatch, parts[1:])):
        raise ValueError(f"not a liveliness key: {key!r}")
    return AliveKey(namespace=parts[1], service=parts[3], instance=parts[4])


@dataclass(frozen=True)
class ChannelKey:
    namespace: str
    channel: Channel


def parse_channel(key: str) -> ChannelKey | None:
    """Namespace and channel of a data-channel key; None for diag/admin/alive or foreign keys."""
    parts = str(key).split("/", 2)
    if len(parts) != 3 or parts[0] != ROOT or not _CHUNK.fullmatch(parts[1]):
        return None
    try:
        return ChannelKey(namespace=parts[1], channel=Channel(parts[2]))
    except ValueError:
        return None


@dataclass(frozen=True)
class DiagKey:
    namespace: str
    service: str
    events: bool  # the service's AdminEvent key rather than its Diagnostics key


def parse_diag(key: str) -> DiagKey | None:
    """Parts of a `diag(v, service)` or `events(v, service)` key; None for any other key."""
    parts = str(key).split("/")
    if not (4 <= len(parts) <= 5) or parts[0] != ROOT or parts[2] != "diag":
        return None
    if not all(map(_CHUNK.fullmatch, parts[1:4])):
        return None
    if len(parts) == 5 and parts[4] != "events":
        return None
    return DiagKey(namespace=parts[1], service=parts[3], events=len(parts) == 5)
