"""rmw_zenoh's conventions, so that a plain Zenoh session is a ROS 2 node to `ros2` tools:
data keys, liveliness tokens (the ROS graph), QoS strings and the attachment every sample
carries (../shared/notes/ros2-rmw-zenoh.md, from rmw_zenoh's liveliness_utils.cpp,
qos.cpp and attachment_helpers.cpp)."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Literal

import xxhash

ADMIN_SPACE = "@ros2_lv"
EntityKind = Literal["MP", "MS", "SS", "SC"]  # publisher, subscription, service server, client
ATTACHMENT_BYTES = 33
_ATTACHMENT = struct.Struct("<qqB")
_GID_LEN_BYTE = 16  # the attachment's GID is 16 bytes, and says so


class AttachmentError(ValueError):
    """A sample whose attachment is missing or not rmw_zenoh's 33-byte layout."""


def mangle(name: str) -> str:
    """A name as it appears in a token: every `/` becomes `%`; empty or `/` is `%`."""
    return "%" if name in ("", "/") else name.replace("/", "%")


def fully_qualified(namespace: str, topic: str) -> str:
    """`/ns/topic` of a relative topic in a namespace (an absolute topic stays as it is)."""
    if topic.startswith("/"):
        return topic
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return f"{ns}/{topic}"


def data_key(domain: int, topic: str, dds_type: str, type_hash: str) -> str:
    """`<domain>/<topic without leading or trailing slash>/<dds type>/<type hash>`."""
    return f"{int(domain)}/{topic.strip('/')}/{dds_type}/{type_hash}"


@dataclass(frozen=True)
class QoS:
    """The QoS of an endpoint as rmw_zenoh writes it in a token:
    `rel:dur:hist,depth:dl_s,dl_ns:ls_s,ls_ns:lv,lv_s,lv_ns`, each field empty where it is
    rmw_zenoh's default (reliable, volatile, keep last, depth 42, infinite deadline and
    lifespan, automatic liveliness); codes: reliable 1 / best effort 2, transient local 1 /
    volatile 2, keep last 1 / keep all 2."""

    reliable: bool = True
    transient_local: bool = False
    keep_all: bool = False
    depth: int = 10

    def key(self) -> str:
        rel = "" if self.reliable else "2"
        dur = "1" if self.transient_local else ""
        hist = "2" if self.keep_all else ""
        depth = "" if self.depth == 42 else str(int(self.depth))
        return f"{rel}:{dur}:{hist},{depth}:,:,:,,"


def node_token(
    domain: int, zid: str, node_id: int, namespace: str, node: str, enclave: str = ""
) -> str:
    """`@ros2_lv/<domain>/<zid>/<node_id>/<node_id>/NN/<enclave>/<namespace>/<node>`."""
    return (
        f"{ADMIN_SPACE}/{int(domain)}/{zid}/{node_id}/{node_id}/NN/"
        f"{mangle(enclave)}/{mangle(namespace)}/{node}"
    )


def endpoint_token(
    kind: EntityKind,
    domain: int,
    zid: str,
    node_id: int,
    entity_id: int,
    namespace: str,
    node: str,
    topic: str,
    dds_type: str,
    type_hash: str,
    qos: QoS,
    enclave: str = "",
) -> str:
    """`@ros2_lv/<domain>/<zid>/<node_id>/<entity_id>/<kind>/<enclave>/<namespace>/<node>/
    <topic>/<dds type>/<type hash>/<qos>`, names mangled (`topic` fully qualified)."""
    if kind not in ("MP", "MS", "SS", "SC"):
        raise ValueError(f"entity kind must be MP, MS, SS or SC, got {kind!r}")
    return (
        f"{ADMIN_SPACE}/{int(domain)}/{zid}/{node_id}/{entity_id}/{kind}/"
        f"{mangle(enclave)}/{mangle(namespace)}/{node}/{mangle(topic)}/{dds_type}/{type_hash}/"
        f"{qos.key()}"
    )


def gid_of(token: str) -> bytes:
    """An entity's 16-byte GID: XXH3-128 of its liveliness token, as rmw_zenoh derives it
    (the two 64-bit halves low first, little endian). Subscribers do not check it."""
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")


@dataclass(frozen=True)
class Attachment:
    """rmw_zenoh's attachment: int64 sequence number (from 1), int64 source timestamp (ns
    since the Unix epoch), the byte 16, the 16-byte publisher GID."""

    seq: int
    timestamp_ns: int
    gid: bytes

    def pack(self) -> bytes:
        if len(self.gid) != 16:
            raise ValueError(f"a GID is 16 bytes, got {len(self.gid)}")
        return _ATTACHMENT.pack(self.seq, self.timestamp_ns, _GID_LEN_BYTE) + self.gid

    @classmethod
    def unpack(cls, data: bytes | None) -> Attachment:
        if data is None:
            raise AttachmentError("no attachment (rmw_zenoh puts one on every sample)")
        data = bytes(data)
        if len(data) != ATTACHMENT_BYTES:
            raise AttachmentError(f"attachment of {len(data)} bytes, not {ATTACHMENT_BYTES}")
        seq, ts, gid_len = _ATTACHMENT.unpack_from(data)
        if gid_len != _GID_LEN_BYTE:
            raise AttachmentError(f"attachment byte 16 is {gid_len}, not 16")
        if seq < 1 or ts < 0:
            raise AttachmentError(f"attachment sequence {seq} or timestamp {ts} out of range")
        return cls(seq, ts, data[_ATTACHMENT.size :])
