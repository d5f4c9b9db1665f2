"""Bags that Humble, Jazzy and Kilted rosbag2 open, and ``crank_sim run`` on the running distro.

The decoders in ``rosbag2_decode.py`` transcribe each distro's metadata and QoS
decode paths from the rosbag2 sources (file and line cited there and below). A
default batch bag (``crank_sim simulate --out DIR``) and a live bag (``crank_sim
run --record``) must pass all three; the old version-9 layout must fail Humble's, so
the check can fail. The ``run`` tests run under whatever ROS the venv has: Kilted in
``make test``, Jazzy in ``make test-jazzy``.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from rosbag2_decode import (
    DECODERS,
    HUMBLE_ENUMS,
    JAZZY_ENUMS,
    DecodeError,
    humble_metadata,
    humble_qos_profiles,
    jazzy_mcap,
    jazzy_metadata,
)
from rosbags.highlevel import AnyReader

from crank_sim.bag import metadata as bagmeta
from crank_sim.bag.metadata import (
    INFINITE,
    LATCHED_QOS,
    QOS_ENUMS,
    STREAM_QOS,
    UNKNOWN_DISTRO,
    detect_ros_distro,
    qos_from_yaml,
    qos_to_yaml,
)
from crank_sim.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
DISTROS = ("humble", "jazzy", "kilted")
INF_NS = INFINITE["sec"] * 1_000_000_000 + INFINITE["nsec"]
REF = "/crank/time_reference"


def _mcap_parts(bag: Path) -> tuple[dict[str, dict[str, str]], str]:
    """(channel metadata per topic, serialized_metadata of the ``rosbag2`` record)."""
    with open(next(bag.glob("*.mcap")), "rb") as fh:
        reader = make_reader(fh)
        channels = {c.topic: dict(c.metadata) for c in reader.get_summary().channels.values()}
        records = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
    assert len(records) == 1
    return channels, records[0].metadata["serialized_metadata"]


def _intended(bag: Path) -> dict[str, tuple[str, str, str]]:
    """Per topic, (reliability, durability, liveliness) as rosbags reads them back."""
    with AnyReader([bag]) as reader:
        out = {}
        for c in reader.connections:
            q = c.ext.offered_qos_profiles[0]
            out[c.topic] = (q.reliability.name.lower(), q.durability.name.lower(),
                            q.liveliness.name.lower())
    return out


def check_bag_on_every_distro(bag: Path) -> dict[str, dict]:
    """Decode metadata.yaml and the MCAP channels as each distro does; return the results."""
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    channels, serialized = _mcap_parts(bag)
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    intended = _intended(bag)
    # rosbags reports the real policies, not UNKNOWN
    assert all("unknown" not in q for q in intended.values()), intended
    decoded = {}
    for distro in DISTROS:
        decode_metadata, decode_channel = DECODERS[distro]
        meta = decode_metadata(info)
        assert meta["storage_identifier"] == "mcap"
        assert {t["name"]: t["message_count"] for t in meta["topics"]} == counts, distro
        assert [f["path"] for f in meta["files"]] == meta["relative_file_paths"]
        assert sum(f["message_count"] for f in meta["files"]) == meta["message_count"]
        for t in meta["topics"]:
            qos = t["qos"] if "qos" in t else humble_qos_profiles(t["offered_qos_profiles"])
            assert qos, (distro, t["name"])
            got = (qos[0]["reliability"], qos[0]["durability"], qos[0]["liveliness"])
            assert got == intended[t["name"]], (distro, t["name"])
            assert qos[0]["deadline"] in (0, INF_NS)  # unspecified (rclpy default) or infinite
            ch = decode_channel(channels[t["name"]])
            assert [(q["reliability"], q["durability"]) for q in ch] == [got[:2]] * len(ch)
        decoded[distro] = meta
    # Jazzy/Kilted also decode the rosbag2 metadata record of the MCAP file (mcap_storage.cpp:
    # 440-447) and decode the channel QoS with its version (483-488).
    rec_meta, ref_qos = jazzy_mcap(serialized, channels[REF])
    assert rec_meta["version"] == info["version"]
    assert ref_qos[0]["durability"] == "transient_local"
    return decoded


# ----------------------------------------------------------------- batch bag


def test_default_batch_bag_opens_on_humble_jazzy_kilted(tmp_path, capsys):
    bag = tmp_path / "batch"
    assert cli_main(["simulate", "--duration", "0.3", "--rpm", "3000", "--out", str(bag)]) == 0
    capsys.readouterr()
    decoded = check_bag_on_every_distro(bag)
    assert decoded["jazzy"]["ros_distro"] == detect_ros_distro()
    assert decoded["kilted"]["custom_data"] == decoded["jazzy"]["custom_data"]
    topics = {t["name"]: t for t in decoded["jazzy"]["topics"]}
    assert all(t["type_description_hash"].startswith("RIHS01_") for t in topics.values())
    assert topics[REF]["qos"][0]["durability"] == "transient_local"
    assert topics["/crank/angular_displacement"]["qos"][0]["depth"] == STREAM_QOS["depth"]


def test_batch_bag_without_ros_says_unknown_distro(tmp_path):
    code = (
        "import sys; sys.modules['rclpy'] = None\n"
        "import crank_sim.bag.metadata as m\n"
        "m._rclpy_distro = lambda: None  # as if no rclpy were installed\n"
        "from crank_sim.cli import main\n"
        f"sys.exit(main(['simulate', '--duration', '0.1', '--out', {str(tmp_path / 'b')!r}]))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "ROS_DISTRO"}
    env["PYTHONPATH"] = str(ROOT)
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    info = yaml.safe_load((tmp_path / "b" / "metadata.yaml").read_text())
    assert info["rosbag2_bagfile_information"]["ros_distro"] == UNKNOWN_DISTRO
    assert jazzy_metadata(info["rosbag2_bagfile_information"])["ros_distro"] == UNKNOWN_DISTRO


def test_ros_distro_from_env_then_rclpy(monkeypatch):
    monkeypatch.setenv("ROS_DISTRO", "humble")
    assert detect_ros_distro() == "humble"
    monkeypatch.delenv("ROS_DISTRO")
    from importlib.metadata import version

    major = int(version("rclpy").split(".")[0])  # the ros-* wheels carry rclpy's dist-info
    assert detect_ros_distro() == bagmeta.RCLPY_MAJOR_DISTRO[major]
    monkeypatch.setattr(bagmeta, "_rclpy_distro", lambda: None)
    assert detect_ros_distro() == UNKNOWN_DISTRO


def test_old_v9_layout_fails_humble():
    """The layout crank_sim wrote before (version 9, QoS as a YAML list, string enums):
    Humble's metadata_io.cpp:71 reads the list with as<std::string>() and throws; its
    player (qos.cpp:85) cannot read string enums with as<int>()."""
    profile = dict(STREAM_QOS)
    info = {
        "version": 9, "storage_identifier": "mcap", "duration": {"nanoseconds": 1},
        "starting_time": {"nanoseconds_since_epoch": 1}, "message_count": 1,
        "topics_with_message_count": [{"message_count": 1, "topic_metadata": {
            "name": "/a", "type": "std_msgs/msg/Float64", "serialization_format": "cdr",
            "offered_qos_profiles": [profile], "type_description_hash": ""}}],
        "compression_format": "", "compression_mode": "", "relative_file_paths": ["a_0.mcap"],
        "files": [{"path": "a_0.mcap", "starting_time": {"nanoseconds_since_epoch": 1},
                   "duration": {"nanoseconds": 1}, "message_count": 1}],
        "custom_data": None, "ros_distro": "kilted",
    }
    with pytest.raises(DecodeError, match="as<std::string>"):
        humble_metadata(info)
    assert jazzy_metadata(info)["topics"][0]["qos"][0]["reliability"] == "reliable"
    with pytest.raises(DecodeError, match="as<int>"):
        humble_qos_profiles(yaml.safe_dump([profile]))


# ----------------------------------------------------------------- QoS encoding


def test_qos_string_has_integer_enums_and_round_trips():
    text = qos_to_yaml([STREAM_QOS, LATCHED_QOS])
    raw = yaml.safe_load(text)
    assert isinstance(text, str) and isinstance(raw, list)
    assert [q["reliability"] for q in raw] == [1, 1]  # RMW_QOS_POLICY_RELIABILITY_RELIABLE
    assert [q["durability"] for q in raw] == [2, 1]  # VOLATILE, TRANSIENT_LOCAL
    assert [q["history"] for q in raw] == [1, 1] and raw[0]["liveliness"] == 1
    assert qos_from_yaml(text) == [STREAM_QOS, LATCHED_QOS]
    assert qos_from_yaml(yaml.safe_dump([STREAM_QOS])) == [STREAM_QOS]  # name enums (v9)
    assert qos_to_yaml([]) == "" and qos_from_yaml("") == [] and qos_from_yaml("{a") == []
    with pytest.raises(ValueError, match="reliability 'sometimes'"):
        qos_to_yaml([dict(STREAM_QOS, reliability="sometimes")])


def test_enum_numbers_agree_with_rmw_rclpy_and_rosbags():
    """Our table against rmw/types.h (transcribed in rosbag2_decode), rclpy and rosbags."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, ReliabilityPolicy
    from rosbags.interfaces import QosDurability, QosHistory, QosLiveliness, QosReliability

    rclpy_enums = {"history": HistoryPolicy, "reliability": ReliabilityPolicy,
                   "durability": DurabilityPolicy, "liveliness": LivelinessPolicy}
    rosbags_enums = {"history": QosHistory, "reliability": QosReliability,
                     "durability": QosDurability, "liveliness": QosLiveliness}
    for key, table in QOS_ENUMS.items():
        assert list(table) == JAZZY_ENUMS[key] and list(table.values()) == list(range(len(table)))
        assert HUMBLE_ENUMS[key] == JAZZY_ENUMS[key][: len(HUMBLE_ENUMS[key])]
        for member in rclpy_enums[key]:
            assert table[member.name.lower()] == member.value, (key, member)
        for member in rosbags_enums[key]:
            if member.name.lower() in table:
                assert table[member.name.lower()] == member.value, (key, member)


# ----------------------------------------------------------------- live runs


def _run(args: list[str], domain: int, timeout: float = 120.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return subprocess.run([sys.executable, "-m", "crank_sim", "run", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL)


def _blocks(stdout: str) -> int:
    m = re.search(r"crank_sim run: (\d+) blocks", stdout)
    assert m, stdout
    return int(m.group(1))


def test_run_duration_5_on_this_distro(ros_domain):
    """``crank_sim run --duration 5`` (simulator + spectrum node) exits 0 (Jazzy: issue 11)."""
    res = _run(["--duration", "5"], ros_domain)
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr
    assert _blocks(res.stdout) >= 400  # 5 s at 100 blocks/s, allowing a loaded machine


def test_run_record_bag_opens_on_every_distro(tmp_path, ros_domain):
    bag = tmp_path / "live"
    res = _run(["--duration", "5", "--record", str(bag)], ros_domain)
    assert res.returncode == 0, res.stderr
    published = _blocks(res.stdout)
    decoded = check_bag_on_every_distro(bag)
    angular = next(t for t in decoded["humble"]["topics"]
                   if t["name"] == "/crank/angular_displacement")
    assert angular["message_count"] == published
    running = detect_ros_distro()
    assert running in ("jazzy", "kilted") or os.environ.get("ROS_DISTRO")
    assert decoded["jazzy"]["ros_distro"] == decoded["kilted"]["ros_distro"] == running
