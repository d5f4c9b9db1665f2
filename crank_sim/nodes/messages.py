"""Message and QoS helpers shared by the nodes (the only rclpy-facing glue).

Conversions follow the block layout defined in :mod:`crank_sim.streams`.
QoS per REP 2003: streams are published reliable; consumers may subscribe
with sensor-data QoS (best effort), which a reliable publisher matches.
"""

from __future__ import annotations

from array import array

import numpy as np
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from crank_sim.streams import BlockLayout, parse_block

#: Sample-block streams: reliable (REP 2003), 1 s of blocks of history so that a
#: reliable consumer (a recorder) rides out a stall without losing blocks.
STREAM_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE
)
#: Commands: reliable so that a single command is not lost.
COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE
)
#: Once-per-run facts (time reference): late joiners still receive the last one.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
#: What consumers (spectrum node, bench tools) should use for the streams.
SENSOR_QOS = qos_profile_sensor_data


def block_to_msg(columns: tuple[str, ...], block: np.ndarray) -> Float64MultiArray:
    """Pack an N x C float64 array (column order ``columns``) into a Float64MultiArray."""
    n, c = block.shape
    if c != len(columns):
        raise ValueError(f"block has {c} columns, labels name {len(columns)}")
    msg = Float64MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(label=label, size=size, stride=stride)
        for label, size, stride in BlockLayout(tuple(columns), n).dims
    ]
    msg.layout.data_offset = 0
    # array.array is the fastest path into the rclpy sequence<double> field.
    msg.data = array("d", np.ascontiguousarray(block, dtype=np.float64).tobytes())
    return msg


def msg_to_block(msg: Float64MultiArray) -> tuple[tuple[str, ...], np.ndarray]:
    """Unpack a Float64MultiArray; raises streams.LayoutError if it breaks the layout."""
    dims = [(d.label, int(d.size), int(d.stride)) for d in msg.layout.dim]
    data = np.frombuffer(memoryview(msg.data), dtype=np.float64) if len(msg.data) else np.empty(0)
    return parse_block(dims, int(msg.layout.data_offset), data)
