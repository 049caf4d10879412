"""The rmw_zenoh wire layout, in one place: key expressions, liveliness tokens, QoS, attachments, CDR.

It follows ros2/rmw_zenoh ``docs/design.md`` at commit 2feea92b (:data:`RMW_ZENOH_DESIGN`), the
layout of rmw_zenoh_cpp on ROS 2 Jazzy and later (Kilted, Rolling). What a ROS 2 node running
``RMW_IMPLEMENTATION=rmw_zenoh_cpp`` on the same Zenoh router matches on:

- a topic's **data key** ``<domain>/<topic without its leading and trailing />/<dds type>/<type hash>``,
  e.g. ``0/robot0/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_3cc9…``: the DDS type name
  ``pkg::msg::dds_::Type_`` and the REP-2016 RIHS01 hash of the type description. A subscriber of the
  same topic with another type or another hash never matches;
- **liveliness tokens** that make the entities appear in the ROS graph (``ros2 node list``, ``ros2
  topic list -t``): a node ``@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<name>``
  and, per publisher or subscription, ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/MP|MS/<enclave>/
  <namespace>/<node name>/<mangled topic>/<dds type>/<type hash>/<qos>`` (mangled: every ``/``
  replaced by ``%``; an empty enclave or the root namespace is ``%``; ``zid`` is the Zenoh session id
  in lowercase hex);
- the **QoS** of a token as ``rmw_zenoh_cpp``'s ``qos_to_keyexpr`` writes it: ``reliability:durability:
  history,depth:deadline_s,deadline_ns:lifespan_s,lifespan_ns:liveliness,lease_s,lease_ns``, each
  number left empty where it equals rmw_zenoh's default (reliable, volatile, keep last, depth 42,
  infinite durations, automatic liveliness), e.g. ``::,7:,:,:,,`` for keep last 7;
- every sample's **attachment**, 33 bytes: the sequence number (int64 little-endian, per publisher,
  from 1), the source timestamp (int64 little-endian, ns since the UNIX epoch), one byte 16, and the
  publisher's 16-byte GID, XXH3-128 of its liveliness token as rmw_zenoh_cpp computes it (:func:`gid_of`);
- **TRANSIENT_LOCAL** publishers (durability 1 in the token's QoS) as rmw_zenoh_cpp declares them: a
  zenoh-ext AdvancedPublisher with a cache of ``depth`` samples, publisher detection, and (reliable)
  sporadic heartbeats every 500 ms for sample-miss detection; a late subscriber with history
  (an AdvancedSubscriber, as rmw_zenoh_cpp's TRANSIENT_LOCAL subscription is) queries that cache;
- the **payload**: the message in CDR with its 4-byte encapsulation header (``00 01 00 00``: CDR,
  little-endian), as rosbags' ``serialize_cdr`` writes it.

The type hashes are pinned here (:data:`TYPE_HASHES`, the values ``rosidl`` generates for Jazzy);
tests/test_ros2_wire.py checks them against rosbags' ``hash_rihs01`` and the keys and tokens against
the examples of the design document.
"""

from __future__ import annotations

import dataclasses
import struct
from typing import Any

import xxhash

RMW_ZENOH_DESIGN = "ros2/rmw_zenoh docs/design.md @ 2feea92b2e423b74ae2a4c0171c56ac851db45af"
ROS_DISTROS = ("jazzy", "kilted", "rolling")
ADMIN_SPACE = "@ros2_lv"

# REP-2016 type hashes of every type the bridge and the MCAP export write (rosidl, Jazzy)
TYPE_HASHES: dict[str, str] = {
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "rosgraph_msgs/msg/Clock": "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564",
    "tf2_msgs/msg/TFMessage": "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    "nav_msgs/msg/Odometry": "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "sensor_msgs/msg/LaserScan": "RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828",
    "geometry_msgs/msg/PoseStamped": "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "visualization_msgs/msg/MarkerArray":
        "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf",
    "geometry_msgs/msg/Twist": "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    "nav_msgs/msg/OccupancyGrid": "RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7",
    "rcl_interfaces/msg/Log": "RIHS01_e28ce254ca8abc06abf92773b74602cdbf116ed34fbaf294fb9f81da9f318eac",
}

# rmw/types.h enum values
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
AUTOMATIC = 1
_INFINITE = (9223372036, 854775807)  # RMW_DURATION_INFINITE as (s, ns)


@dataclasses.dataclass(frozen=True)
class Qos:
    """The QoS a publisher declares in its token (rmw_zenoh's defaults unless set)."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 42
    deadline: tuple[int, int] = _INFINITE
    lifespan: tuple[int, int] = _INFINITE
    liveliness: int = AUTOMATIC
    lease: tuple[int, int] = _INFINITE

    def keyexpr(self) -> str:
        """``qos_to_keyexpr``: every value equal to the default left empty."""
        d = Qos()

        def f(value: Any, default: Any) -> str:
            return "" if value == default else str(value)

        return ":".join([
            f(self.reliability, d.reliability), f(self.durability, d.durability),
            f"{f(self.history, d.history)},{f(self.depth, d.depth)}",
            f"{f(self.deadline[0], d.deadline[0])},{f(self.deadline[1], d.deadline[1])}",
            f"{f(self.lifespan[0], d.lifespan[0])},{f(self.lifespan[1], d.lifespan[1])}",
            f"{f(self.liveliness, d.liveliness)},{f(self.lease[0], d.lease[0])},{f(self.lease[1], d.lease[1])}",
        ])


def dds_type(typename: str) -> str:
    """``nav_msgs/msg/Odometry`` → ``nav_msgs::msg::dds_::Odometry_`` (the CDR type name)."""
    pkg, kind, name = typename.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def type_hash(typename: str) -> str:
    try:
        return TYPE_HASHES[typename]
    except KeyError:
        raise ValueError(f"{typename}: not a type the bridge knows (bridge/wire.py TYPE_HASHES)") from None


def mangle(name: str) -> str:
    """Every ``/`` replaced by ``%``; an empty name (no enclave, the root namespace) is ``%``."""
    return name.replace("/", "%") if name not in ("", "/") else "%"


def data_key(domain: int, topic: str, typename: str) -> str:
    """The key a publisher of ``topic`` puts on (the topic's fully qualified name, one slash stripped
    at each end, its inner slashes kept)."""
    name = topic[1:] if topic.startswith("/") else topic
    name = name[:-1] if name.endswith("/") else name
    return f"{int(domain)}/{name}/{dds_type(typename)}/{type_hash(typename)}"


def node_token(domain: int, zid: str, nid: int, name: str, namespace: str = "/", enclave: str = "") -> str:
    return f"{ADMIN_SPACE}/{int(domain)}/{zid}/{nid}/{nid}/NN/{mangle(enclave)}/{mangle(namespace)}/{name}"


def entity_token(kind: str, domain: int, zid: str, nid: int, eid: int, node: str, topic: str, typename: str,
                 qos: Qos, namespace: str = "/", enclave: str = "") -> str:
    """The token of a publisher (``MP``) or a subscription (``MS``) of ``topic`` in node ``node``."""
    if kind not in ("MP", "MS"):
        raise ValueError(f"entity kind {kind!r}: expected MP or MS")
    return (f"{ADMIN_SPACE}/{int(domain)}/{zid}/{nid}/{eid}/{kind}/{mangle(enclave)}/{mangle(namespace)}/{node}/"
            f"{mangle(topic)}/{dds_type(typename)}/{type_hash(typename)}/{qos.keyexpr()}")


def gid_of(token: str) -> bytes:
    """A ROS entity's 16-byte GID as rmw_zenoh_cpp makes it (``liveliness::Entity``'s constructor,
    rmw_zenoh_cpp/src/detail/liveliness_utils.cpp): XXH3-128 (seed 0, the default secret) of the
    liveliness token's characters, then the 128-bit value copied into the GID as two native uint64,
    the low half first: on the little-endian machines ROS 2 runs on, bytes 0..7 are the low 64 bits
    and bytes 8..15 the high 64 bits, each little-endian. That is the 128-bit integer little-endian,
    i.e. the reverse of xxHash's canonical (big-endian) digest."""
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")


_ATT = struct.Struct("<qqB16s")
ATTACHMENT_SIZE = _ATT.size  # 33


def attachment(seq: int, timestamp_ns: int, gid: bytes) -> bytes:
    if len(gid) != 16:
        raise ValueError(f"a GID has 16 bytes, not {len(gid)}")
    return _ATT.pack(int(seq), int(timestamp_ns), 16, gid)


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp in ns, GID) of a sample's attachment; ValueError if malformed."""
    if len(data) != ATTACHMENT_SIZE:
        raise ValueError(f"attachment of {len(data)} bytes, expected {ATTACHMENT_SIZE}")
    seq, ts, n, gid = _ATT.unpack(data)
    if n != 16:
        raise ValueError(f"attachment GID length {n}, expected 16")
    return seq, ts, gid


# ---------------------------------------------------------------- CDR through rosbags' Jazzy type store

_STORE: Any = None


def typestore() -> Any:
    """rosbags' type store of ROS 2 Jazzy (message classes, CDR, definitions), made once."""
    global _STORE
    if _STORE is None:
        from rosbags.typesys import Stores, get_typestore

        _STORE = get_typestore(Stores.ROS2_JAZZY)
    return _STORE


def types() -> Any:
    """The message classes by type name (``types()['nav_msgs/msg/Odometry']``)."""
    return typestore().types


def to_cdr(msg: Any, typename: str) -> bytes:
    """``msg`` (a rosbags message object) as CDR, little-endian, with the encapsulation header."""
    return bytes(typestore().serialize_cdr(msg, typename))


def from_cdr(data: bytes, typename: str) -> Any:
    return typestore().deserialize_cdr(data, typename)


def msgdef(typename: str) -> str:
    """The ``ros2msg`` text of ``typename`` with its dependencies, as an MCAP schema carries it."""
    return typestore().generate_msgdef(typename, ros_version=2)[0]
