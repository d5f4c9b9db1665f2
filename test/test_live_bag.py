"""A live `crank_sim run --record` bag, read back with readers this project did not write."""

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

ROOT = Path(__file__).resolve().parents[1]


def test_live_run_bag_is_complete_and_continuous(tmp_path, ros_domain):
    bag = tmp_path / "live"
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    res = subprocess.run([sys.executable, "-m", "crank_sim", "run", "--duration", "3",
                          "--no-spectrum", "--record", str(bag)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=90)
    assert res.returncode == 0, res.stderr
    published = int(re.search(r"crank_sim run: (\d+) blocks", res.stdout).group(1))
    assert published >= 250

    store = get_typestore(Stores.ROS2_KILTED)
    with AnyReader([bag], default_typestore=store) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        conns = [c for c in reader.connections if c.topic == "/crank/angular_displacement"]
        times = []
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            assert [d.label for d in msg.layout.dim] == ["sample", "t,phi_L,phi_P,phi_TVD,phi_D"]
            times.append(np.asarray(msg.data).reshape(-1, 5)[:, 0])
    # every block the simulator published was recorded
    assert counts["/crank/angular_displacement"] == published, (counts, published)
    assert counts["/crank/transverse_displacement"] == counts["/crank/angular_displacement"]
    assert counts["/crank/time_reference"] == 1 and counts["/diagnostics"] >= 2
    n = np.rint(np.concatenate(times) * 20000.0)
    assert np.all(np.diff(n) == 1)  # sample time continuous across every recorded block

    # and mcap's own reader sees the same channels and messages
    with open(next(bag.glob("*.mcap")), "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == sum(counts.values())
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
