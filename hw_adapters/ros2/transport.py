"""ROS 2 topics over a plain Zenoh session, in the two layouts a ROS 2 system puts on Zenoh.

``bridge`` (zenoh-bridge-ros2dds): the key is the topic name without its leading ``/``, under the
bridge's ``namespace`` when it has one; the payload is the CDR with its encapsulation header, no
attachment; a Zenoh subscriber matching the key makes the bridge create the DDS reader (so the
robot counts a subscriber). Latched (TRANSIENT_LOCAL) topics come from the bridge's
AdvancedPublisher cache (bridge >= 1.5.1), read with an AdvancedSubscriber's history.

``rmw_zenoh`` (ROS 2 on Zenoh natively, ros2/rmw_zenoh ``docs/design.md``): the key is
``<domain>/<topic>/<dds type>/<type hash>``; every sample carries the 33-byte attachment (int64
sequence number, int64 source timestamp [ns], the 16-byte GID with its length byte) and
subscribers drop samples without it; every entity announces itself with a liveliness token
``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<NN|MP|MS>/<enclave>/<namespace>/<node>/<topic>/<type>/
<hash>/<qos>`` (``/`` inside names replaced by ``%``), from which ROS counts matched
subscribers. Latched topics use an AdvancedPublisher with a cache and publisher detection.

The attachment is built with ``zenoh.ext.z_serialize`` (the serializer rmw_zenoh's zenoh-cpp
mirrors); the CDR is rosbags' (``hw_adapters.ros2.cdr``).
"""

from __future__ import annotations

import contextlib
import hashlib
import threading
from dataclasses import dataclass, field
from typing import Any, Literal

import zenoh
import zenoh.ext as zext

from hw_adapters.ros2.cdr import RosTypes, dds_type_name

Profile = Literal["bridge", "rmw_zenoh"]
PROFILES: tuple[str, ...] = ("bridge", "rmw_zenoh")
#: Bytes of the rmw_zenoh attachment: 8 (seq) + 8 (stamp) + 1 (GID length) + 16 (GID).
ATTACHMENT_LEN = 33
GID_LEN = 16
ADMIN_SPACE = "@ros2_lv"

# rmw/types.h enum values.
_RELIABLE, _BEST_EFFORT = 1, 2
_TRANSIENT_LOCAL, _VOLATILE = 1, 2
_KEEP_LAST = 1
#: rmw_zenoh's default QoS (``QoS::default_qos``); fields equal to it are left empty in tokens.
_DEFAULT = {"reliability": _RELIABLE, "durability": _VOLATILE, "history": _KEEP_LAST,
            "depth": 42}


class AttachmentError(ValueError):
    """An rmw_zenoh sample without a valid attachment (subscribers drop it)."""


@dataclass(frozen=True)
class Attachment:
    """The rmw_zenoh per-sample attachment."""

    seq: int
    stamp_ns: int
    gid: bytes


def encode_attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    """The 33 bytes rmw_zenoh attaches to every sample (``zenoh.ext`` serializer)."""
    if len(gid) != GID_LEN:
        raise ValueError(f"GID must be {GID_LEN} bytes, got {len(gid)}")
    return bytes(zext.z_serialize((zext.Int64(seq), zext.Int64(stamp_ns), bytes(gid))).to_bytes())


def decode_attachment(raw: bytes | None) -> Attachment:
    """The attachment of a sample; :class:`AttachmentError` when absent or malformed."""
    if raw is None:
        raise AttachmentError("no attachment")
    try:
        seq, stamp, gid = zext.z_deserialize(tuple[zext.Int64, zext.Int64, bytes],
                                             zenoh.ZBytes(bytes(raw)))
    except Exception as e:
        raise AttachmentError(f"malformed attachment ({len(raw)} bytes): {e}") from e
    if len(gid) != GID_LEN:
        raise AttachmentError(f"attachment GID has {len(gid)} bytes, not {GID_LEN}")
    return Attachment(int(seq), int(stamp), bytes(gid))


def mangle(name: str) -> str:
    """A ROS name inside a liveliness token: every ``/`` replaced by ``%``."""
    return name.replace("/", "%")


def demangle(name: str) -> str:
    """The inverse of :func:`mangle`."""
    return name.replace("%", "/")


@dataclass(frozen=True)
class QoS:
    """The QoS parts that matter here; ``latched`` = TRANSIENT_LOCAL."""

    reliable: bool = True
    latched: bool = False
    depth: int = 1

    def keyexpr(self) -> str:
        """rmw_zenoh's compact form (``qos_to_keyexpr``): ``rel:dur:hist,depth:deadline:
        lifespan:liveliness``, each field empty when it equals rmw_zenoh's default."""
        vals = {"reliability": _RELIABLE if self.reliable else _BEST_EFFORT,
                "durability": _TRANSIENT_LOCAL if self.latched else _VOLATILE,
                "history": _KEEP_LAST, "depth": self.depth}
        f = {k: "" if v == _DEFAULT[k] else str(v) for k, v in vals.items()}
        return f"{f['reliability']}:{f['durability']}:{f['history']},{f['depth']}:,:,:,,"


#: The dVRK's QoS: state topics best left reliable (the cisst-ros bridge's defaults), depth 1;
#: operating_state latched.
STREAM_QOS = QoS(reliable=True, latched=False, depth=1)
LATCHED_QOS = QoS(reliable=True, latched=True, depth=1)


def entity_token(domain_id: int, zid: str, node_id: int, entity_id: int, kind: str,
                 enclave: str, namespace: str, node: str, topic: str, dds_type: str,
                 type_hash: str, qos: QoS) -> str:
    """rmw_zenoh's liveliness token of a publisher (``MP``) or subscription (``MS``)."""
    return (f"{ADMIN_SPACE}/{domain_id}/{zid}/{node_id}/{entity_id}/{kind}/{mangle(enclave)}/"
            f"{mangle(namespace)}/{node}/{mangle(topic)}/{dds_type}/{type_hash}/{qos.keyexpr()}")


@dataclass(frozen=True)
class TopicLayout:
    """How topic names become Zenoh keys for one profile.

    ``namespace``: the zenoh-bridge-ros2dds ``namespace`` (bridge profile; "" for none).
    ``domain_id``: ``ROS_DOMAIN_ID`` (rmw_zenoh profile).
    """

    profile: Profile
    types: RosTypes
    namespace: str = ""
    domain_id: int = 0

    def key(self, topic: str, typename: str) -> str:
        """The Zenoh key of ``topic`` (fully qualified, ``/ECM/measured_js``)."""
        name = topic.strip("/")
        if self.profile == "bridge":
            ns = self.namespace.strip("/")
            return f"{ns}/{name}" if ns else name
        return (f"{self.domain_id}/{name}/{dds_type_name(typename)}/"
                f"{self.types.type_hash(typename)}")


class RosNode:
    """One ROS 2 node's worth of publishers and subscribers on a Zenoh ``session``.

    In the rmw_zenoh profile it declares the node's ``NN`` token and one ``MP`` / ``MS`` token
    per entity, and stamps every sample with the attachment; in the bridge profile it declares
    plain publishers and subscribers (the bridge does the ROS side).
    """

    def __init__(self, session: Any, layout: TopicLayout, node_name: str,
                 node_namespace: str = "/", enclave: str = "/", node_id: int = 0) -> None:
        self.session = session
        self.layout = layout
        self.types = layout.types
        self.node_name = node_name
        self.node_namespace = node_namespace
        self.enclave = enclave
        self.node_id = node_id
        self.zid = str(session.zid())
        self._next_eid = node_id + 10
        self._lock = threading.Lock()
        self._entities: list[Any] = []
        if layout.profile == "rmw_zenoh":
            nn = (f"{ADMIN_SPACE}/{layout.domain_id}/{self.zid}/{node_id}/{node_id}/NN/"
                  f"{mangle(enclave)}/{mangle(node_namespace)}/{node_name}")
            self._entities.append(session.liveliness().declare_token(nn))

    @property
    def rmw(self) -> bool:
        """True in the rmw_zenoh profile."""
        return self.layout.profile == "rmw_zenoh"

    def token_key(self, kind: str, eid: int, topic: str, typename: str, qos: QoS) -> str:
        """The liveliness token of one entity (``MP`` or ``MS``)."""
        return entity_token(self.layout.domain_id, self.zid, self.node_id, eid, kind,
                            self.enclave, self.node_namespace, self.node_name, topic,
                            dds_type_name(typename), self.types.type_hash(typename), qos)

    def _eid(self) -> int:
        with self._lock:
            self._next_eid += 1
            return self._next_eid

    def publisher(self, topic: str, typename: str, qos: QoS = STREAM_QOS) -> RosPublisher:
        """A publisher of ``topic`` (latched: an AdvancedPublisher with a cache)."""
        key = self.layout.key(topic, typename)
        eid = self._eid()
        token_key = self.token_key("MP", eid, topic, typename, qos)
        if qos.latched:
            pub = zext.declare_advanced_publisher(
                self.session, key, cache=zext.CacheConfig(max_samples=max(qos.depth, 1)),
                publisher_detection=True)
        else:
            pub = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.DATA_HIGH)
        token = self.session.liveliness().declare_token(token_key) if self.rmw else None
        # The GID: rmw_zenoh hashes the token's key (XXH3-128); any 16 bytes unique per
        # publisher serve the subscribers, which only report it.
        gid = hashlib.blake2b(token_key.encode(), digest_size=GID_LEN).digest()
        p = RosPublisher(self, topic, typename, key, pub, token, gid, qos)
        self._entities.append(p)
        return p

    def subscriber(self, topic: str, typename: str, qos: QoS = STREAM_QOS,
                   ring: int = 64) -> RosSubscriber:
        """A subscriber of ``topic`` on a ring of ``ring`` samples (latched: with history)."""
        key = self.layout.key(topic, typename)
        eid = self._eid()
        handler: Any = zenoh.handlers.RingChannel(ring)
        if qos.latched:
            sub = zext.declare_advanced_subscriber(
                self.session, key, handler,
                history=zext.HistoryConfig(detect_late_publishers=True))
        else:
            sub = self.session.declare_subscriber(key, handler)
        token = (self.session.liveliness().declare_token(
            self.token_key("MS", eid, topic, typename, qos)) if self.rmw else None)
        s = RosSubscriber(self, topic, typename, key, sub, token)
        self._entities.append(s)
        return s

    def close(self) -> None:
        """Undeclare every entity and token (never raises)."""
        ents, self._entities = self._entities, []
        for e in reversed(ents):
            with contextlib.suppress(Exception):
                e.undeclare()


@dataclass
class RosPublisher:
    """One topic's publisher; :meth:`put` adds the rmw_zenoh attachment in that profile."""

    node: RosNode
    topic: str
    typename: str
    key: str
    pub: Any
    token: Any
    gid: bytes
    qos: QoS
    seq: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def put(self, cdr: bytes, stamp_ns: int) -> None:
        """Publish one CDR payload (``stamp_ns``: the attachment's source timestamp)."""
        with self._lock:
            self.seq += 1
            seq = self.seq
        if self.node.rmw:
            self.pub.put(cdr, attachment=encode_attachment(seq, stamp_ns, self.gid))
        else:
            self.pub.put(cdr)

    def matched(self) -> bool:
        """Whether a Zenoh subscriber matches the key (plain publishers only)."""
        try:
            return bool(self.pub.matching_status.matching)
        except Exception:
            return True

    def undeclare(self) -> None:
        for e in (self.token, self.pub):
            if e is not None:
                with contextlib.suppress(Exception):
                    e.undeclare()


@dataclass
class RosSubscriber:
    """One topic's subscriber, drained by its owner's thread (:meth:`drain`).

    In the rmw_zenoh profile a sample without a valid attachment is dropped, as rmw_zenoh's own
    subscribers do (counted in ``dropped_no_attachment``).
    """

    node: RosNode
    topic: str
    typename: str
    key: str
    sub: Any
    token: Any
    received: int = 0
    dropped_no_attachment: int = 0
    last_attachment: Attachment | None = None

    def drain(self, max_samples: int = 64) -> list[bytes]:
        """The payloads received since the last call, oldest first (at most ``max_samples``)."""
        out: list[bytes] = []
        while len(out) < max_samples:
            s = self.sub.try_recv()
            if s is None:
                break
            if s.kind != zenoh.SampleKind.PUT:
                continue
            if self.node.rmw:
                try:
                    att = s.attachment
                    self.last_attachment = decode_attachment(
                        None if att is None else att.to_bytes())
                except AttachmentError:
                    self.dropped_no_attachment += 1
                    continue
            self.received += 1
            out.append(s.payload.to_bytes())
        return out

    def undeclare(self) -> None:
        for e in (self.token, self.sub):
            if e is not None:
                with contextlib.suppress(Exception):
                    e.undeclare()


@dataclass(frozen=True)
class GraphEntity:
    """One entity announced by an rmw_zenoh liveliness token."""

    kind: str
    topic: str
    dds_type: str
    type_hash: str


def parse_token(key: str) -> GraphEntity | None:
    """The entity of a liveliness token key (None for a node token or a foreign key)."""
    parts = key.split("/")
    if len(parts) < 13 or parts[0] != ADMIN_SPACE or parts[5] not in ("MP", "MS", "SS", "SC"):
        return None
    return GraphEntity(parts[5], demangle(parts[9]), parts[10], parts[11])


class Graph:
    """The ROS graph of one domain as rmw_zenoh sees it: the live entity tokens (history
    included), read on the owner's thread (:meth:`poll`)."""

    def __init__(self, session: Any, domain_id: int) -> None:
        self._sub = session.liveliness().declare_subscriber(
            f"{ADMIN_SPACE}/{domain_id}/**", zenoh.handlers.RingChannel(1024), history=True)
        self.entities: dict[str, GraphEntity] = {}

    def poll(self) -> None:
        while (s := self._sub.try_recv()) is not None:
            key = str(s.key_expr)
            if s.kind == zenoh.SampleKind.PUT:
                ent = parse_token(key)
                if ent is not None:
                    self.entities[key] = ent
            else:
                self.entities.pop(key, None)

    def count(self, kind: str, topic: str, typename: str, types: RosTypes) -> int:
        """Entities of ``kind`` on ``topic`` with this type and hash."""
        self.poll()
        dds, h = dds_type_name(typename), types.type_hash(typename)
        return sum(1 for e in self.entities.values()
                   if e.kind == kind and e.topic == topic and e.dds_type == dds
                   and e.type_hash == h)

    def undeclare(self) -> None:
        with contextlib.suppress(Exception):
            self._sub.undeclare()


__all__ = [
    "ADMIN_SPACE", "ATTACHMENT_LEN", "LATCHED_QOS", "PROFILES", "STREAM_QOS", "Attachment",
    "AttachmentError", "Graph", "GraphEntity", "Profile", "QoS", "RosNode", "RosPublisher",
    "RosSubscriber", "TopicLayout", "decode_attachment", "demangle", "encode_attachment",
    "entity_token", "mangle", "parse_token",
]
