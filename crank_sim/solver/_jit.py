"""Options shared by the numba kernels (:mod:`crank_sim.solver._numba_kernels`)."""

#: nopython, cached, GIL released; ``fastmath`` ``contract`` only (fused multiply-add):
#: results change at rounding, NaN and inf semantics are kept.
JIT = {"cache": True, "nogil": True, "fastmath": {"contract"}, "error_model": "numpy"}
#: No contraction: kernels that must round exactly as the numpy code (the speed and load
#: ramps land exactly on their targets, which the simulator compares with ``==``).
EXACT = {**JIT, "fastmath": False}
