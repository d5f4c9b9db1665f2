"""Engineering studies on the core model, one module per command.

* :mod:`~crank_sim.studies.response` - steady-state engine-order response in the
  frequency domain (shared by tuning and faults);
* :mod:`~crank_sim.studies.paper` - the four cases of the paper's Fig. 7-10;
* :mod:`~crank_sim.studies.campbell` - natural frequencies vs speed, order crossings;
* :mod:`~crank_sim.studies.waterfall` - order/rpm/amplitude maps of a run-up or a bag;
* :mod:`~crank_sim.studies.tuning` - Den Hartog start and numeric damper tuning;
* :mod:`~crank_sim.studies.faults_study` - each fault's signature against healthy.

Plots use matplotlib on the Agg backend (no display needed); no rclpy.
"""
