"""Options shared by the numba kernels (:mod:`crank_sim.solver._numba_kernels`)."""

#: nopython, cached, GIL released; ``fastmath`` ``contract`` only (fused multiply-add):
#: results change at rounding, NaN and inf semantics are kept.
JIT = {"cache": True, "nogil": True, "fastmath": {"contract"}, "error_model": "numpy"}
