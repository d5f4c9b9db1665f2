"""crank_sim: real-time coupled bending-torsional crankshaft vibration simulator.

The core modules (parameters, model, excitation, integrator, simulation,
spectrum, orders, bag) never import rclpy; ``crank_sim.nodes`` holds the thin
ROS 2 adapters and ``crank_sim.cli`` the command line.
"""

import os

# The model's matrices are tiny (n <= 8): BLAS threads only add contention and
# would let a real-time node take every core. One thread unless the user says
# otherwise (effective when crank_sim is imported before numpy).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
