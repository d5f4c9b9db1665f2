"""rosbag2 bag metadata (``metadata.yaml``, version 9) and offered-QoS records.

QoS profiles are plain dicts in the rosbag2 v9 form: string enums (``keep_last``,
``reliable``, ``transient_local``, ...) and ``{sec, nsec}`` durations, infinite =
``{sec: 9223372036, nsec: 854775807}`` (``RMW_DURATION_INFINITE``). In
``metadata.yaml`` they are a YAML list; in the MCAP channel metadata
(``offered_qos_profiles``) the same list serialised as a YAML string.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

METADATA_FILE = "metadata.yaml"
METADATA_VERSION = 9
STORAGE_ID = "mcap"
DEFAULT_ROS_DISTRO = "kilted"
#: RMW_DURATION_INFINITE as rosbag2 writes it.
INFINITE = {"sec": 9223372036, "nsec": 854775807}
_INFINITE_NS = 9223372036854775807


class _Dumper(yaml.SafeDumper):
    """Safe dumper without anchors/aliases (shared QoS dicts are written out in full)."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def _dump(data: Any) -> str:
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, default_flow_style=False)


def qos_profile(
    reliability: str = "reliable",
    durability: str = "volatile",
    history: str = "keep_last",
    depth: int = 10,
) -> dict[str, Any]:
    """One offered QoS profile in rosbag2 v9 form (infinite deadline/lifespan/lease)."""
    return {
        "history": history,
        "depth": int(depth),
        "reliability": reliability,
        "durability": durability,
        "deadline": dict(INFINITE),
        "lifespan": dict(INFINITE),
        "liveliness": "automatic",
        "liveliness_lease_duration": dict(INFINITE),
        "avoid_ros_namespace_conventions": False,
    }


#: What the live nodes offer (crank_sim.nodes.messages.STREAM_QOS / LATCHED_QOS); batch bags
#: take the live profiles themselves when rclpy imports, these copies otherwise.
STREAM_QOS = qos_profile("reliable", "volatile", "keep_last", 100)
LATCHED_QOS = qos_profile("reliable", "transient_local", "keep_last", 1)


def _duration(ns: int) -> dict[str, int]:
    """rosbag2 duration; 0 (RMW_DURATION_UNSPECIFIED, the DDS default) is infinite."""
    ns = int(ns)
    if ns >= _INFINITE_NS or ns <= 0:
        return dict(INFINITE)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_from_rclpy(profile: Any) -> dict[str, Any]:
    """rosbag2 v9 dict of an ``rclpy.qos.QoSProfile`` (e.g. from publisher endpoint info).

    Policies a declared profile leaves at the system default are recorded as the
    middleware offers them (what graph introspection reports for the publisher, and
    so what rosbag2 records): liveliness ``automatic``, unspecified durations infinite.
    """
    liveliness = profile.liveliness.name.lower()
    return {
        "history": profile.history.name.lower(),
        "depth": int(profile.depth),
        "reliability": profile.reliability.name.lower(),
        "durability": profile.durability.name.lower(),
        "deadline": _duration(profile.deadline.nanoseconds),
        "lifespan": _duration(profile.lifespan.nanoseconds),
        "liveliness": "automatic" if liveliness == "system_default" else liveliness,
        "liveliness_lease_duration": _duration(profile.liveliness_lease_duration.nanoseconds),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


def qos_to_yaml(profiles: list[dict[str, Any]]) -> str:
    """YAML string for the MCAP channel metadata ``offered_qos_profiles``."""
    if not profiles:
        return ""
    return _dump(list(profiles)).strip()


def qos_from_yaml(text: str) -> list[dict[str, Any]]:
    """Inverse of :func:`qos_to_yaml` (empty or invalid text -> ``[]``)."""
    if not text:
        return []
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError:
        return []
    return [dict(x) for x in data] if isinstance(data, list) else []


@dataclass
class TopicMeta:
    """``topic_metadata`` of one topic."""

    name: str
    type: str
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    type_description_hash: str = ""
    serialization_format: str = "cdr"

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "type": self.type,
            "serialization_format": self.serialization_format,
            "offered_qos_profiles": [dict(q) for q in self.offered_qos_profiles],
            "type_description_hash": self.type_description_hash,
        }


@dataclass
class FileMeta:
    """One ``files`` entry: storage file, its first message time, duration and count."""

    path: str
    starting_time: int = 0
    duration: int = 0
    message_count: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "starting_time": {"nanoseconds_since_epoch": int(self.starting_time)},
            "duration": {"nanoseconds": int(self.duration)},
            "message_count": int(self.message_count),
        }


def build_metadata(
    topics: list[tuple[TopicMeta, int]],
    files: list[FileMeta],
    custom_data: dict[str, str] | None = None,
    ros_distro: str | None = None,
) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping (bag-wide time span from ``files``)."""
    used = [f for f in files if f.message_count > 0]
    start = min((f.starting_time for f in used), default=0)
    end = max((f.starting_time + f.duration for f in used), default=0)
    return {
        "version": METADATA_VERSION,
        "storage_identifier": STORAGE_ID,
        "duration": {"nanoseconds": int(end - start)},
        "starting_time": {"nanoseconds_since_epoch": int(start)},
        "message_count": int(sum(f.message_count for f in files)),
        "topics_with_message_count": [
            {"topic_metadata": t.to_dict(), "message_count": int(n)} for t, n in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.path for f in files],
        "files": [f.to_dict() for f in files],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ros_distro or os.environ.get("ROS_DISTRO") or DEFAULT_ROS_DISTRO,
    }


def serialize_metadata(info: dict[str, Any]) -> str:
    """YAML text of the inner mapping, as stored in the MCAP ``rosbag2`` metadata record."""
    return _dump(info)


def write_metadata(bag_dir: Path, info: dict[str, Any]) -> None:
    """Write ``<bag_dir>/metadata.yaml`` atomically (temp file + rename).

    On any failure (disk full ...) the temp file is removed and the old metadata.yaml
    stays as it was; the error is raised.
    """
    text = _dump({"rosbag2_bagfile_information": info})
    tmp = Path(bag_dir) / (METADATA_FILE + ".tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, Path(bag_dir) / METADATA_FILE)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


#: metadata.yaml files larger than this (bytes) are not read (a real one is a few kB/file).
MAX_METADATA_BYTES = 64 << 20


def metadata_problem(bag_dir: Path) -> str | None:
    """Why ``<bag_dir>/metadata.yaml`` is unusable, or None (fine or absent)."""
    path = Path(bag_dir) / METADATA_FILE
    if not path.exists():
        return None
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_METADATA_BYTES + 1)
        if len(data) > MAX_METADATA_BYTES:
            return f"larger than {MAX_METADATA_BYTES >> 20} MiB"
        doc = yaml.safe_load(data.decode("utf-8"))
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    except UnicodeDecodeError:
        return "not UTF-8 text"
    except (yaml.YAMLError, RecursionError, ValueError):
        return "not valid YAML"
    if not isinstance(doc, dict) or not isinstance(doc.get("rosbag2_bagfile_information"),
                                                    dict):
        return "no 'rosbag2_bagfile_information' mapping"
    return None


def read_metadata(bag_dir: Path) -> dict[str, Any] | None:
    """The inner metadata mapping of a bag directory, or ``None`` if absent/unreadable."""
    if metadata_problem(bag_dir) is not None:
        return None
    try:
        with open(Path(bag_dir) / METADATA_FILE, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except (OSError, ValueError, yaml.YAMLError, RecursionError):
        return None
    if not isinstance(data, dict):
        return None
    info = data.get("rosbag2_bagfile_information")
    return info if isinstance(info, dict) else None
