"""The JointState monitor stream of the simulator node (``<ns>/joint_states``).

Viewers (Foxglove, PlotJuggler) plot ``sensor_msgs/JointState`` by joint name
out of the box, one point per message at its ``header.stamp``. This helper
decimates every published block with :class:`crank_sim.signal.decimate.Decimator`
(anti-alias FIR, passband 0.4 x ``monitor_rate``) and publishes one message per
output sample:

- ``header.stamp`` = the sample's absolute time on the node's clock: stream
  epoch + ``k / monitor_rate`` (integer nanoseconds, same grid as the blocks);
  ``header.frame_id`` = ``""``;
- ``name`` = the model's coordinate names in model order (``dofs``);
- ``position`` = displacement q (m, rad), ``velocity`` = q' (m/s, rad/s),
  ``effort`` = generalised load Q (N, N m), all filtered alike.

The filter is zero-phase (value *at* the stamp), so messages leave the node
``delay`` input samples (9 ms at the defaults) after their stamp.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from crank_sim import streams
from crank_sim.realtime import NS
from crank_sim.signal.decimate import Decimator
from crank_sim.simulation import Block

#: Reliable (REP 2003, like the blocks) with 1 s of history at the default 1 kHz.
MONITOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE)


class MonitorPublisher:
    """Decimate the blocks of a simulator node and publish them as JointState.

    Parameters
    ----------
    node : rclpy.node.Node
        The publishing node (topic ``joint_states`` in its namespace).
    fs : float
        Block stream sample rate, Hz.
    rate : float
        Requested monitor rate, Hz (> 0). The decimation factor is
        ``round(fs / rate)`` (>= 1); :attr:`rate` is the rate actually used.
    """

    def __init__(self, node: Any, fs: float, rate: float) -> None:
        self.factor = max(1, int(round(fs / rate)))
        self.decimator = Decimator(fs, self.factor)
        self.rate = self.decimator.fs_out
        self._fs_int = int(fs) if float(fs).is_integer() else None
        self._fs = float(fs)
        self.published = 0
        self._names: list[str] = []
        self._msg = JointState()  # reused: publish() serialises, so refilling it is safe
        self.pub = node.create_publisher(JointState, streams.TOPIC_JOINT_STATES, MONITOR_QOS)

    def _stamp_ns(self, index: int, epoch_ns: int) -> int:
        if self._fs_int is not None:  # exact integer arithmetic on the sample grid
            return epoch_ns + index * NS // self._fs_int
        return epoch_ns + int(round(index * NS / self._fs))

    def publish(self, block: Block, dofs: tuple[str, ...] | list[str], epoch_ns: int) -> int:
        """Feed one block; publish the monitor samples it completes; return how many."""
        n = len(dofs)
        x = np.hstack([block.q, block.qd, block.Q])
        msg, stamp = self._msg, self._msg.header.stamp
        if list(dofs) != self._names:  # a model with other coordinates: a new stream
            self._names = list(dofs)
            msg.name = self._names
            self.decimator.reset()
        indices, y = self.decimator.process(block.first_index, x)
        # plain lists and one reused message: ~3 us per sample instead of ~10
        for index, row in zip(indices.tolist(), y.tolist(), strict=True):
            ns = self._stamp_ns(index, epoch_ns)
            msg.position, msg.velocity, msg.effort = row[:n], row[n:2 * n], row[2 * n:]
            stamp.sec, stamp.nanosec = ns // NS, ns % NS
            self.pub.publish(msg)
        self.published += len(indices)
        return len(indices)
