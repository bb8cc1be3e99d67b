"""The ROS 2 message types the adapter speaks, their RIHS01 type hashes and their CDR.

rosbags (pure Python) holds the standard definitions of a ROS 2 distribution, computes type
hashes (REP 2016's RIHS01) and serialises plain CDR (XCDR1, little endian, the 4-byte
encapsulation header 00 01 00 00) as rmw_zenoh puts it on the wire. The project's own
`fastslam_msgs` definitions are read from the `.msg` files that ship as a ROS package, so the
hash a robot's build computes and ours agree by construction.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

MSG_DIR = Path(__file__).parent / "fastslam_msgs" / "msg"
ODOMETRY = "nav_msgs/msg/Odometry"
RANGE_BEARING = "fastslam_msgs/msg/RangeBearing"
RANGE_BEARING_ARRAY = "fastslam_msgs/msg/RangeBearingArray"
POSE_WITH_COVARIANCE_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
CDR_HEADER_LE = b"\x00\x01\x00\x00"


class RosDecodeError(ValueError):
    """A sample that is not a valid CDR message of the expected type."""


def dds_type(name: str) -> str:
    """rmw_zenoh's DDS type name of `pkg/msg/Type`: `pkg::msg::dds_::Type_`."""
    parts = name.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"not a ROS type name (pkg/msg/Type): {name!r}")
    pkg, kind, typ = parts
    return f"{pkg}::{kind}::dds_::{typ}_"


@dataclass(frozen=True, eq=False)
class RosTypes:
    """A distribution's message types plus `fastslam_msgs`, built once per process."""

    store: Typestore

    @classmethod
    def load(cls, distro: Stores = Stores.ROS2_JAZZY, msg_dir: Path = MSG_DIR) -> RosTypes:
        store = get_typestore(distro)
        found: dict[str, Any] = {}
        for path in sorted(msg_dir.glob("*.msg")):
            found.update(get_types_from_msg(path.read_text(), f"fastslam_msgs/msg/{path.stem}"))
        if RANGE_BEARING_ARRAY not in found:
            raise FileNotFoundError(f"no RangeBearingArray.msg in {msg_dir}")
        store.register(found)
        return cls(store)

    def type_hash(self, name: str) -> str:
        """`RIHS01_` and 64 hex digits, computed from the definitions."""
        return self.store.hash_rihs01(name)

    def message(self, name: str, **fields: Any) -> Any:
        return self.store.types[name](**fields)

    def encode(self, msg: Any, name: str) -> bytes:
        return bytes(self.store.serialize_cdr(msg, name))

    def decode(self, data: bytes, name: str) -> Any:
        """The message in `data`; RosDecodeError naming the type if it is not one."""
        if len(data) < 4 or bytes(data[:4]) != CDR_HEADER_LE:
            raise RosDecodeError(
                f"{name}: not little-endian plain CDR (header {bytes(data[:4]).hex()})"
            )
        try:
            return self.store.deserialize_cdr(data, name)
        except (SerdeError, ValueError, IndexError) as exc:  # rosbags raises SerdeError
            raise RosDecodeError(f"{name}: {exc}") from None
