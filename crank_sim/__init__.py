"""crank_sim: real-time coupled bending-torsional crankshaft vibration simulator.

The core modules (parameters, model, excitation, integrator, simulation,
spectrum, orders, bag) never import rclpy; ``crank_sim.nodes`` holds the thin
ROS 2 adapters and ``crank_sim.cli`` the command line.
"""

__version__ = "0.1.0"
