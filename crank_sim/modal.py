"""Modal analysis of an assembled :class:`~crank_sim.model.CrankModel`.

Undamped natural frequencies come from the symmetric problem ``K phi = w^2 M phi``;
damped modes (frequency, damping ratio, shape) from the eigenvalues of the
first-order system, so they include the damper and driveline damping.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg

from crank_sim.model import CrankModel


def natural_frequencies(model: CrankModel) -> np.ndarray:
    """Undamped natural frequencies in Hz, ascending (rigid modes give 0)."""
    w2 = linalg.eigh(model.K, model.M, eigvals_only=True)
    return np.sqrt(np.clip(w2, 0.0, None)) / (2.0 * np.pi)


@dataclass(frozen=True)
class Mode:
    """One damped mode.

    Attributes:
        frequency_hz: undamped natural frequency |lambda| / 2 pi of the mode, Hz.
        damped_frequency_hz: Im(lambda) / 2 pi, Hz.
        damping_ratio: -Re(lambda) / |lambda| (1 for overdamped real modes).
        shape: complex displacement shape, normalised to 1 at the largest
            kinetic-energy coordinate.
        energy_fraction: share of the mode's kinetic energy in each coordinate.
    """

    frequency_hz: float
    damped_frequency_hz: float
    damping_ratio: float
    shape: np.ndarray
    energy_fraction: np.ndarray

    def dominant(self, dofs: tuple[str, ...]) -> str:
        return dofs[int(np.argmax(self.energy_fraction))]


def damped_modes(model: CrankModel, include_static: bool = False) -> list[Mode]:
    """Modes of ``M q'' + C q' + K q = 0``, sorted by frequency.

    One entry per oscillatory conjugate pair and per real (overdamped) root.
    Zero roots (rigid rotation, free ring of a viscous damper) are dropped
    unless ``include_static``.
    """
    n, m, c, k = model.ndof, model.M, model.C, model.K
    minv = linalg.inv(m)
    a = np.block([[np.zeros((n, n)), np.eye(n)], [-minv @ k, -minv @ c]])
    lam, vec = linalg.eig(a)
    scale = max(1.0, np.abs(lam).max())
    modes = []
    for i in np.argsort(np.abs(lam)):
        li = lam[i]
        if li.imag < -1e-9 * scale:
            continue  # the conjugate of a pair already taken
        if abs(li) < 1e-6 * scale and not include_static:
            continue
        shape = vec[:n, i]
        energy = np.real(np.conj(shape) * (m @ shape))
        energy = np.clip(energy, 0.0, None)
        energy = energy / energy.sum() if energy.sum() > 0 else energy
        ref = shape[int(np.argmax(energy))]
        shape = shape / ref if abs(ref) > 0 else shape
        w = abs(li)
        modes.append(Mode(w / (2 * np.pi), abs(li.imag) / (2 * np.pi),
                          float(-li.real / w) if w > 0 else 1.0, shape, energy))
    return modes


def frequency_response(
    M: np.ndarray, C: np.ndarray, K: np.ndarray, f_hz: np.ndarray, load_dof: int,
    response_dof: int,
) -> np.ndarray:
    """Receptance H(f) = q[response_dof] / Q[load_dof] of ``M q'' + C q' + K q = Q``.

    ``f_hz`` in Hz; the result is complex, in (m or rad) per (N or N m).
    """
    f_hz = np.atleast_1d(np.asarray(f_hz, dtype=float))
    out = np.empty(f_hz.shape, dtype=complex)
    rhs = np.zeros(M.shape[0])
    rhs[load_dof] = 1.0
    for i, f in enumerate(f_hz):
        w = 2.0 * np.pi * f
        out[i] = np.linalg.solve(K - w * w * M + 1j * w * C, rhs)[response_dof]
    return out
