"""Solver back ends: compiled (numba) kernels of the integrator and the excitation."""
