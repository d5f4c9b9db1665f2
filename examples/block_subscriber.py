#!/usr/bin/env python3
"""Minimal client of the crank_sim streams: blocks -> numpy arrays with absolute time.

Needs rclpy and std_msgs only (no crank_sim import): it reads the block layout
from the message itself, as any consumer should::

    layout.dim[0]: label "sample",            size N, stride N*C
    layout.dim[1]: label "t,phi_L,phi_P,...", size C, stride C
    data[i*C + j] = column j of row i

Column ``t`` is seconds since the stream epoch; the epoch (integer ns on the
publisher's clock) comes latched on ``<ns>/time_reference``, so the absolute
time of a sample is ``epoch_ns * 1e-9 + t`` (keep them apart for precision).

    python3 examples/block_subscriber.py --blocks 50 --out blocks.npz

subscribes to ``/crank/angular_displacement`` and ``/crank/transverse_displacement``,
collects ``--blocks`` blocks of each, prints one JSON summary line and (``--out``)
saves the arrays: ``<stream>_t`` (s since epoch), ``<stream>_<column>``, ``epoch_ns``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, Int64

STREAMS = ("angular_displacement", "transverse_displacement")


def unpack(msg: Float64MultiArray) -> tuple[list[str], np.ndarray]:
    """(column names, N x C array) of one block; ValueError if it breaks the layout."""
    dims = msg.layout.dim
    if len(dims) != 2 or dims[0].label != "sample":
        raise ValueError("not a crank_sim block (dims must be 'sample', '<columns>')")
    columns = dims[1].label.split(",")
    n, c = dims[0].size, dims[1].size
    if len(columns) != c or dims[1].stride != c or dims[0].stride != n * c:
        raise ValueError(f"layout mismatch: {columns} for {n} x {c}")
    data = np.frombuffer(memoryview(msg.data), dtype=np.float64)
    start = msg.layout.data_offset
    return columns, data[start:start + n * c].reshape(n, c)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ns", default="/crank", help="simulator namespace (default /crank)")
    ap.add_argument("--blocks", type=int, default=20, help="blocks to collect per stream")
    ap.add_argument("--timeout", type=float, default=30.0, help="give up after S seconds")
    ap.add_argument("--out", help="save the arrays to this .npz file")
    args = ap.parse_args()

    rclpy.init()
    node = rclpy.create_node("crank_block_subscriber")
    got: dict[str, list[tuple[list[str], np.ndarray]]] = {s: [] for s in STREAMS}
    epoch: list[int] = []
    for name in STREAMS:
        node.create_subscription(Float64MultiArray, f"{args.ns}/{name}",
                                 lambda m, k=name: got[k].append(unpack(m)),
                                 # reliable: every block (best effort works too, may drop some)
                                 QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE))
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(Int64, f"{args.ns}/time_reference",
                             lambda m: epoch.append(m.data), latched)
    end = time.monotonic() + args.timeout
    while time.monotonic() < end and (not epoch or min(len(v) for v in got.values())
                                      < args.blocks):
        rclpy.spin_once(node, timeout_sec=0.05)
    node.destroy_node()
    rclpy.try_shutdown()
    if not epoch or min(len(v) for v in got.values()) < args.blocks:
        print(json.dumps({"error": "timed out", "blocks": {k: len(v) for k, v in got.items()}}))
        return 1

    arrays: dict[str, np.ndarray] = {"epoch_ns": np.int64(epoch[-1])}
    summary: dict[str, object] = {"epoch_ns": epoch[-1]}
    for name, blocks in got.items():
        columns = blocks[-1][0]
        rows = np.vstack([b for cols, b in blocks[: args.blocks] if cols == columns])
        t = rows[:, 0]
        arrays[f"{name}_t"] = t
        for j, col in enumerate(columns[1:], start=1):
            arrays[f"{name}_{col}"] = rows[:, j]
        steps = np.diff(t)
        summary[name] = {
            "columns": columns, "samples": len(t),
            "fs_hz": float(1.0 / np.median(steps)),
            "continuous": bool(np.allclose(steps, np.median(steps), rtol=1e-6)),
            "t_first_abs": epoch[-1] * 1e-9 + float(t[0]),
            "rms": {c: float(np.std(rows[:, j])) for j, c in enumerate(columns[1:], start=1)},
        }
    if args.out:
        np.savez(args.out, **arrays)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
