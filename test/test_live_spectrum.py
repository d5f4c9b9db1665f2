"""Simulator node and spectrum node together: engine orders at constant speed."""

import json
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from std_msgs.msg import String

from crank_sim.nodes.messages import STREAM_QOS
from crank_sim.nodes.simulator_node import SimulatorNode
from crank_sim.nodes.spectrum_node import SpectrumNode


def test_dominant_angular_peaks_sit_at_engine_orders(ros_domain):
    rpm = 3000.0
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    try:
        sim = SimulatorNode(context=ctx, parameter_overrides=[
            Parameter("speed_rpm", value=rpm), Parameter("load", value=1.0)])
        # average the last 2 frames only: the start-up transient must not count
        spec = SpectrumNode(context=ctx, parameter_overrides=[
            Parameter("n_peaks", value=4), Parameter("averaging", value="last_n"),
            Parameter("averages", value=2)])
        probe = rclpy.create_node("probe", context=ctx)
        peaks = []
        probe.create_subscription(String, "/crank/spectrum/peaks",
                                  lambda m: peaks.append(json.loads(m.data)), STREAM_QOS)
        ex = SingleThreadedExecutor(context=ctx)
        for n in (sim, spec, probe):
            ex.add_node(n)
        end = time.monotonic() + 30
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
            if peaks and peaks[-1]["streams"]["angular"]["frames"] >= 6:
                break
        doc = peaks[-1]["streams"]["angular"]
        assert doc["frames"] >= 6 and abs(doc["rpm"] - rpm) < 1e-6
        for channel in ("phi_L", "phi_P"):
            found = doc["channels"][channel]["peaks"]
            assert len(found) >= 3
            for peak in found[:3]:  # the three largest lines
                order = peak["f_hz"] * 60.0 / rpm
                assert abs(order - round(order)) < 0.05, (channel, peak)
            # order 1 (one firing per revolution in the 360 deg twin) dominates the angle
            assert round(found[0]["f_hz"] * 60.0 / rpm) == 1
        ex.shutdown()
        for n in (sim, spec, probe):
            n.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
