"""The metadata and QoS decode paths of Humble, Jazzy and Kilted rosbag2, transcribed.

Each function follows the C++ of ros2/rosbag2 line by line (cited as
``file:line``) with yaml-cpp's rules: ``node["key"]`` of a missing key, or
``as<T>()`` of a value of the wrong kind, throws (rosbag2 then reports
"Exception on parsing info file"); here both raise :class:`DecodeError`.
Sources read (``git show <ref>:<file>``):

- Humble: branch ``humble`` @ d256a5b (rosbag2 0.15.x):
  ``rosbag2_storage/src/rosbag2_storage/metadata_io.cpp`` (metadata.yaml),
  ``rosbag2_storage_mcap/src/mcap_storage.cpp`` (channel metadata),
  ``rosbag2_transport/src/rosbag2_transport/player.cpp`` and ``qos.cpp`` (QoS string).
- Jazzy: branch ``jazzy`` @ 64717ee (rosbag2 0.26.x):
  ``rosbag2_storage/include/rosbag2_storage/yaml.hpp`` (metadata.yaml),
  ``rosbag2_storage/src/rosbag2_storage/qos.cpp`` (QoS), ``rosbag2_storage_mcap/src/
  mcap_storage.cpp`` (``rosbag2`` metadata record and channel metadata).
- Kilted: the newest rosbag2 source available here is branch ``rolling`` @ 25304dd
  (rosbag2 0.29.0, October 2024, on the way to Kilted's 0.32); its four files above are
  identical to Jazzy's (``git diff jazzy rolling -- <files>`` is empty), so Kilted uses
  the Jazzy decoders. The Kilted branch itself (forked from rolling in 2025) was not
  available to read: a change there after 0.29 would not be seen by these tests.
- rmw enums: ros2/rmw ``rmw/include/rmw/types.h`` (humble: 373-446, jazzy: 370-484).
"""

from __future__ import annotations

from typing import Any

import yaml


class DecodeError(Exception):
    """What yaml-cpp's TypedBadConversion / InvalidNode would throw in rosbag2."""


# rmw/include/rmw/types.h (humble 373-446; jazzy 370-484 adds *_BEST_AVAILABLE).
HUMBLE_ENUMS = {
    "history": ["system_default", "keep_last", "keep_all", "unknown"],
    "reliability": ["system_default", "reliable", "best_effort", "unknown"],
    "durability": ["system_default", "transient_local", "volatile", "unknown"],
    "liveliness": ["system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown"],
}
JAZZY_ENUMS = {
    "history": ["system_default", "keep_last", "keep_all", "unknown"],
    "reliability": ["system_default", "reliable", "best_effort", "unknown", "best_available"],
    "durability": ["system_default", "transient_local", "volatile", "unknown", "best_available"],
    "liveliness": ["system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown",
                   "best_available"],
}


# ----------------------------------------------------------------- yaml-cpp semantics
def _get(node: Any, key: str) -> Any:
    if not isinstance(node, dict) or key not in node:
        raise DecodeError(f"missing key '{key}'")
    return node[key]


def _str(value: Any, what: str) -> str:
    """``as<std::string>()``: a scalar; a sequence or map throws."""
    if value is None or isinstance(value, list | dict):
        raise DecodeError(f"{what}: as<std::string>() of a {type(value).__name__}")
    return str(value)


def _int(value: Any, what: str, minimum: int | None = None) -> int:
    """``as<int>()`` / ``as<uint64_t>()`` (minimum 0): an integer scalar."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise DecodeError(f"{what}: as<int>() of {value!r}")
    if minimum is not None and value < minimum:
        raise DecodeError(f"{what}: as<uint64_t>() of {value}")
    return value


def _bool(value: Any, what: str) -> bool:
    if not isinstance(value, bool):
        raise DecodeError(f"{what}: as<bool>() of {value!r}")
    return value


def _seq(value: Any, what: str) -> list:
    if not isinstance(value, list):
        raise DecodeError(f"{what}: not a sequence")
    return value


def _nanoseconds(node: Any) -> int:
    # metadata_io.cpp:160-164 (humble), yaml.hpp:228-232 (jazzy)
    return _int(_get(node, "nanoseconds"), "nanoseconds", 0)


def _time_point(node: Any) -> int:
    # metadata_io.cpp:177-183 (humble), yaml.hpp:245-251 (jazzy)
    return _int(_get(node, "nanoseconds_since_epoch"), "nanoseconds_since_epoch", 0)


def _file_information(node: Any) -> dict[str, Any]:
    # metadata_io.cpp:139-147 (humble), yaml.hpp:207-215 (jazzy)
    return {
        "path": _str(_get(node, "path"), "files.path"),
        "starting_time": _time_point(_get(node, "starting_time")),
        "duration": _nanoseconds(_get(node, "duration")),
        "message_count": _int(_get(node, "message_count"), "files.message_count", 0),
    }


def _rmw_time(node: Any, what: str) -> int:
    # humble rosbag2_transport/src/rosbag2_transport/qos.cpp:52-64,
    # jazzy rosbag2_storage/src/rosbag2_storage/qos.cpp:137-149: sec, nsec as<uint64_t>
    sec = _int(_get(node, "sec"), f"{what}.sec", 0)
    nsec = _int(_get(node, "nsec"), f"{what}.nsec", 0)
    return sec * 1_000_000_000 + nsec


def _enum_name(table: list[str], value: int, what: str) -> str:
    if not 0 <= value < len(table):
        raise DecodeError(f"{what} {value} is no rmw enum value")
    return table[value]


# ----------------------------------------------------------------- Humble
def humble_qos_profiles(text: str) -> list[dict[str, Any]]:
    """player.cpp:78-84: "" -> default QoS; else YAML::Load, as<std::vector<Rosbag2QoS>>."""
    if text == "":
        return []
    profiles = _seq(yaml.safe_load(text), "offered_qos_profiles")
    out = []
    for node in profiles:
        # rosbag2_transport/src/rosbag2_transport/qos.cpp:82-101: the enums as<int>()
        q = {key: _enum_name(HUMBLE_ENUMS[key], _int(_get(node, key), key), key)
             for key in ("history", "reliability", "durability", "liveliness")}
        q["depth"] = _int(_get(node, "depth"), "depth")
        for key in ("deadline", "lifespan", "liveliness_lease_duration"):
            q[key] = _rmw_time(_get(node, key), key)
        q["avoid_ros_namespace_conventions"] = _bool(
            _get(node, "avoid_ros_namespace_conventions"), "avoid_ros_namespace_conventions")
        out.append(q)
    return out


def humble_metadata(info: Any) -> dict[str, Any]:
    """metadata_io.cpp:206-229 (BagMetadata decode); topics at 65-76 and 90-96."""
    version = _int(_get(info, "version"), "version")
    out: dict[str, Any] = {
        "version": version,
        "storage_identifier": _str(_get(info, "storage_identifier"), "storage_identifier"),
        "duration": _nanoseconds(_get(info, "duration")),
        "starting_time": _time_point(_get(info, "starting_time")),
        "message_count": _int(_get(info, "message_count"), "message_count", 0),
        "topics": [],
    }
    for entry in _seq(_get(info, "topics_with_message_count"), "topics_with_message_count"):
        tm = _get(entry, "topic_metadata")
        topic = {
            "name": _str(_get(tm, "name"), "name"),
            "type": _str(_get(tm, "type"), "type"),
            "serialization_format": _str(_get(tm, "serialization_format"),
                                         "serialization_format"),
            # metadata_io.cpp:70-71: version >= 4 -> as<std::string>()
            "offered_qos_profiles": (_str(_get(tm, "offered_qos_profiles"),
                                          "offered_qos_profiles") if version >= 4 else ""),
            "message_count": _int(_get(entry, "message_count"), "message_count", 0),
        }
        out["topics"].append(topic)
    out["relative_file_paths"] = [
        _str(p, "relative_file_paths")
        for p in _seq(_get(info, "relative_file_paths"), "relative_file_paths")]
    if version >= 3:  # metadata_io.cpp:220-223
        out["compression_format"] = _str(_get(info, "compression_format"), "compression_format")
        out["compression_mode"] = _str(_get(info, "compression_mode"), "compression_mode")
    if version >= 5:  # metadata_io.cpp:224-227
        out["files"] = [_file_information(f) for f in _seq(_get(info, "files"), "files")]
    return out


def humble_channel_qos(channel_metadata: dict[str, str]) -> list[dict[str, Any]]:
    """mcap_storage.cpp:407-411 copies the channel string; the player decodes it as above."""
    return humble_qos_profiles(channel_metadata.get("offered_qos_profiles", ""))


# ----------------------------------------------------------------- Jazzy (and Kilted)
def _jazzy_qos(node: Any) -> dict[str, Any]:
    """qos.cpp:167-213: integer history -> version-8 path (enums as<int>), else names."""
    history = _get(node, "history")
    q: dict[str, Any] = {}
    if isinstance(history, int) and not isinstance(history, bool) and 0 <= history <= 3:
        q["history"] = JAZZY_ENUMS["history"][history]  # qos.cpp:176-181
        for key in ("reliability", "durability", "liveliness"):  # qos.cpp:187-190
            q[key] = _enum_name(JAZZY_ENUMS[key], _int(_get(node, key), key), key)
    else:  # qos.cpp:182-185, 192-194: rmw_qos_*_from_str; an unknown name gives UNKNOWN
        for key in ("history", "reliability", "durability", "liveliness"):
            name = _str(_get(node, key), key)
            q[key] = name if name in JAZZY_ENUMS[key] else "unknown"
    if q["history"] == "keep_last":  # qos.cpp:197-201
        q["depth"] = _int(_get(node, "depth"), "depth")
    for key in ("deadline", "lifespan", "liveliness_lease_duration"):  # qos.cpp:206-209
        q[key] = _rmw_time(_get(node, key), key)
    q["avoid_ros_namespace_conventions"] = _bool(
        _get(node, "avoid_ros_namespace_conventions"), "avoid_ros_namespace_conventions")
    return q


def jazzy_qos_string(text: str) -> list[dict[str, Any]]:
    """qos.cpp:447-452 ``to_rclcpp_qos_vector``: "" -> []; YAML::Load; a sequence (260-275)."""
    if text == "":
        return []
    return [_jazzy_qos(n) for n in _seq(yaml.safe_load(text), "offered_qos_profiles")]


def jazzy_metadata(info: Any) -> dict[str, Any]:
    """yaml.hpp:277-307 (BagMetadata decode); topics at 125-143 and 158-164."""
    version = _int(_get(info, "version"), "version")
    out: dict[str, Any] = {
        "version": version,
        "storage_identifier": _str(_get(info, "storage_identifier"), "storage_identifier"),
        "duration": _nanoseconds(_get(info, "duration")),
        "starting_time": _time_point(_get(info, "starting_time")),
        "message_count": _int(_get(info, "message_count"), "message_count", 0),
        "topics": [],
    }
    for entry in _seq(_get(info, "topics_with_message_count"), "topics_with_message_count"):
        tm = _get(entry, "topic_metadata")
        topic = {
            "name": _str(_get(tm, "name"), "name"),
            "type": _str(_get(tm, "type"), "type"),
            "serialization_format": _str(_get(tm, "serialization_format"),
                                         "serialization_format"),
            "message_count": _int(_get(entry, "message_count"), "message_count", 0),
        }
        if version >= 9:  # yaml.hpp:130-132: a YAML list of QoS maps
            topic["qos"] = [_jazzy_qos(n) for n in _seq(_get(tm, "offered_qos_profiles"),
                                                        "offered_qos_profiles")]
        elif version >= 4:  # yaml.hpp:133-135: a YAML string
            topic["qos"] = jazzy_qos_string(_str(_get(tm, "offered_qos_profiles"),
                                                 "offered_qos_profiles"))
        if version >= 7:  # yaml.hpp:137-138
            topic["type_description_hash"] = _str(_get(tm, "type_description_hash"),
                                                  "type_description_hash")
        out["topics"].append(topic)
    out["relative_file_paths"] = [
        _str(p, "relative_file_paths")
        for p in _seq(_get(info, "relative_file_paths"), "relative_file_paths")]
    if version >= 3:  # yaml.hpp:291-294
        out["compression_format"] = _str(_get(info, "compression_format"), "compression_format")
        out["compression_mode"] = _str(_get(info, "compression_mode"), "compression_mode")
    if version >= 5:  # yaml.hpp:295-298
        out["files"] = [_file_information(f) for f in _seq(_get(info, "files"), "files")]
    if version >= 6:  # yaml.hpp:300-302 and 61-67: a map of strings (null = empty)
        custom = _get(info, "custom_data")
        if custom is not None and not isinstance(custom, dict):
            raise DecodeError("custom_data: not a map")
        out["custom_data"] = {_str(k, "custom_data"): _str(v, "custom_data")
                              for k, v in (custom or {}).items()}
    if version >= 8:  # yaml.hpp:303-305
        out["ros_distro"] = _str(_get(info, "ros_distro"), "ros_distro")
    return out


def jazzy_mcap(serialized_metadata: str, channel_metadata: dict[str, str]) -> tuple[dict, list]:
    """mcap_storage.cpp:440-447 decodes the ``rosbag2`` record (BagMetadata, as above);
    483-488 decode the channel QoS string with that metadata's version."""
    meta = jazzy_metadata(yaml.safe_load(serialized_metadata))
    return meta, jazzy_qos_string(channel_metadata.get("offered_qos_profiles", ""))


DECODERS = {
    "humble": (humble_metadata, humble_channel_qos),
    "jazzy": (jazzy_metadata, lambda md: jazzy_qos_string(md.get("offered_qos_profiles", ""))),
    "kilted": (jazzy_metadata, lambda md: jazzy_qos_string(md.get("offered_qos_profiles", ""))),
}
