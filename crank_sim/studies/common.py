"""Helpers shared by the studies: plotting backend, spectra, coordinate selectors, JSON."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from scipy import signal

#: Derived torsional channel: shaft twist between the stations, rad.
TWIST = "twist"
LABELS = {
    "phi_L": "flywheel-side angle phi_L",
    "phi_P": "pulley angle phi_P",
    "phi_TVD": "damper ring angle phi_TVD",
    TWIST: "shaft twist phi_L - phi_P",
    "u_n1": "radial bending u_n1",
    "u_n2": "radial bending u_n2",
    "u_t1": "tangential bending u_t1",
    "u_t2": "tangential bending u_t2",
}


def pyplot():
    """matplotlib.pyplot on the Agg backend (files only, no display)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, dpi: int = 80) -> Path:
    """Write ``fig`` as PNG (small: modest dpi, optimised palette-free) and close it."""
    path = Path(path)
    fig.savefig(path, dpi=dpi, bbox_inches="tight", metadata={"Software": None})
    pyplot().close(fig)
    return path


def unit(name: str) -> str:
    """Unit of a coordinate or derived channel: 'rad' or 'm'."""
    return "m" if name.startswith("u_") else "rad"


def selector(dofs: tuple[str, ...], name: str) -> np.ndarray:
    """Vector s with ``s @ q`` = channel ``name`` (a DOF or ``twist``)."""
    s = np.zeros(len(dofs))
    if name == TWIST:
        s[dofs.index("phi_L")], s[dofs.index("phi_P")] = 1.0, -1.0
    else:
        s[dofs.index(name)] = 1.0
    return s


def channel(q: np.ndarray, dofs: tuple[str, ...], name: str) -> np.ndarray:
    """Time history of a channel from displacements q (N, ndof)."""
    return q @ selector(dofs, name)


def amplitude_spectrum(
    x: np.ndarray, fs: float, nperseg: int = 4096
) -> tuple[np.ndarray, np.ndarray]:
    """Welch single-sided peak-amplitude spectrum (Hann, 50 % overlap, mean removed).

    A sine of amplitude A reads A at its bin (within the Hann scalloping); units of x.
    """
    nperseg = min(nperseg, len(x))
    f, p = signal.welch(x, fs, window="hann", nperseg=nperseg, scaling="spectrum",
                        detrend="constant")
    return f, np.sqrt(2.0 * p)


def band_peak(f: np.ndarray, a: np.ndarray, lo: float, hi: float) -> tuple[float, float]:
    """(amplitude, frequency) of the largest value of ``a`` with lo <= f <= hi."""
    band = (f >= lo) & (f <= hi)
    if not band.any():
        return 0.0, float("nan")
    i = int(np.argmax(np.where(band, a, -np.inf)))
    return float(a[i]), float(f[i])


def resonance_peaks(
    f: np.ndarray, a: np.ndarray, lo: float, hi: float
) -> list[tuple[float, float]]:
    """Local maxima (frequency, amplitude) of ``a`` strictly inside [lo, hi], largest first."""
    idx, _ = signal.find_peaks(a)
    idx = idx[(f[idx] >= lo) & (f[idx] <= hi)]
    return sorted(((float(f[i]), float(a[i])) for i in idx), key=lambda p: -p[1])


def local_minima(f: np.ndarray, a: np.ndarray, lo: float, hi: float) -> list[float]:
    """Frequencies of the local minima of ``a`` inside [lo, hi] (anti-resonances)."""
    idx, _ = signal.find_peaks(-a)
    return [float(f[i]) for i in idx if lo <= f[i] <= hi]


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented JSON (numpy scalars and arrays converted)."""
    path = Path(path)
    path.write_text(json.dumps(data, indent=2, default=_to_json) + "\n")
    return path


def _to_json(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
