"""Condition-monitoring KPIs from the simulated streams (no rclpy).

- **Bearing vibration velocity** (:func:`band_velocity_rms`): broadband RMS velocity in
  10-1000 Hz from the bearing accelerometer (``sensors/accelerometer``), the quantity
  ISO 10816 / 20816 zones are defined on. The acceleration over the window is
  Hann-windowed, its one-sided PSD divided by ``(2 pi f)^2`` and summed over the band
  (Parseval), so no time integration drifts.
- **ISO 10816-1 zone** (:func:`iso10816_zone`) for the machine class
  (:data:`ISO10816_1_ZONES_MM_S`, the typical zone boundaries of ISO 10816-1:1995
  Annex B, Table B.1, RMS velocity in mm/s): class I small machines (up to 15 kW),
  II medium (15-75 kW; the TwinAir's 63 kW), III large on rigid, IV large on soft
  foundations; A <= A/B boundary < B <= B/C < C <= C/D < D. ISO 10816-6
  (reciprocating machines above 100 kW) excludes torsional vibration, and the
  accelerometer model is idealised (the housing follows the shaft deflection), so the
  zone is a model-based indicator, not an acceptance test.
- **Torsional order amplitudes** (:func:`order_amplitudes`) at the damper hub (pulley,
  ``phi_P``) and the flywheel (``phi_L``): single-sided peak amplitudes (rad) of the
  chosen engine orders from the order spectrum, a separate figure because ISO 10816
  does not cover torsion.
- **Damper ring relative twist** (:func:`ring_twist`): ring minus hub
  (``phi_TVD - phi_P``, and ``phi_TVD2``): RMS and peak about the mean (rad) and the
  RMS relative rate (rad/s, spectral derivative); the rubber's heat load is
  ``c_TVD x rate_rms^2`` (W).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
from scipy.signal import get_window

#: ISO 10816 measuring band, Hz.
VELOCITY_BAND_HZ = (10.0, 1000.0)
#: ISO 10816-1:1995 Annex B, Table B.1: zone boundaries A/B, B/C, C/D (RMS velocity, mm/s).
ISO10816_1_ZONES_MM_S = {
    "I": (0.71, 1.8, 4.5),
    "II": (1.12, 2.8, 7.1),
    "III": (1.8, 4.5, 11.2),
    "IV": (2.8, 7.1, 18.0),
}
ZONE_MEANING = {"A": "newly commissioned", "B": "unrestricted long-term operation",
                "C": "restricted operation, plan maintenance", "D": "damage possible"}
STANDARD = "ISO 10816-1:1995 Annex B, Table B.1"


def _psd(x: np.ndarray, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided PSD (unit^2/Hz) of ``x`` (mean removed, Hann window) and its frequencies."""
    x = np.asarray(x, dtype=float)
    x = x - x.mean()
    n = x.size
    w = get_window("hann", n, fftbins=True)
    spec = np.fft.rfft(x * w)
    psd = np.abs(spec) ** 2 / (fs * np.sum(w * w))
    psd[1:] *= 2.0
    if n % 2 == 0:
        psd[-1] /= 2.0  # the Nyquist bin has no mirror
    return np.fft.rfftfreq(n, 1.0 / fs), psd


def band_velocity_rms(acc: np.ndarray, fs: float, band: tuple[float, float] = VELOCITY_BAND_HZ
                      ) -> tuple[float, tuple[float, float]]:
    """RMS velocity (m/s) in ``band`` from acceleration samples ``acc`` (m/s^2) at ``fs`` Hz.

    Returns ``(v_rms, (lo, hi))`` with the band actually covered (``hi`` is limited to
    the Nyquist frequency). Needs at least 2 / lo s of samples for the lower edge.
    """
    lo, hi = float(band[0]), min(float(band[1]), 0.5 * fs)
    acc = np.asarray(acc, dtype=float)
    if acc.size < 4:
        return float("nan"), (lo, hi)
    f, psd = _psd(acc, fs)
    sel = (f >= lo) & (f <= hi) & (f > 0)
    df = fs / acc.size
    v2 = np.sum(psd[sel] / (2.0 * np.pi * f[sel]) ** 2) * df
    return float(np.sqrt(v2)), (lo, hi)


def iso10816_zone(v_rms_mm_s: float, machine_class: str) -> str:
    """Zone ``A``-``D`` of an RMS velocity (mm/s) for ISO 10816-1 class I-IV."""
    ab, bc, cd = ISO10816_1_ZONES_MM_S[machine_class]
    if v_rms_mm_s <= ab:
        return "A"
    if v_rms_mm_s <= bc:
        return "B"
    if v_rms_mm_s <= cd:
        return "C"
    return "D"


def order_amplitudes(table: np.ndarray, columns: tuple[str, ...], orders: list[float],
                     channels: dict[str, str]) -> dict[str, list[float | None]]:
    """Amplitudes of ``orders`` from an order table.

    ``table`` (K, 1 + C): first column the order, then one column per channel named by
    ``columns[1:]``; ``channels`` maps a KPI name (e.g. ``flywheel``) to a column
    (``phi_L``). An order farther than half a bin from every row gives None.
    """
    order_axis = table[:, 0]
    step = float(np.median(np.diff(order_axis))) if len(order_axis) > 1 else 1.0
    out: dict[str, list[float | None]] = {}
    for key, col in channels.items():
        if col not in columns[1:]:
            continue
        j = columns.index(col)
        vals: list[float | None] = []
        for k in orders:
            i = int(np.argmin(np.abs(order_axis - k)))
            vals.append(float(table[i, j]) if abs(order_axis[i] - k) <= 0.5 * step else None)
        out[key] = vals
    return out


def ring_twist(columns: tuple[str, ...], rows: np.ndarray, fs: float) -> dict[str, dict]:
    """Relative twist of each damper ring against the hub (``phi_P``) over ``rows``.

    ``rows`` (N, C) with ``columns`` (``t`` first). Returns ``{ring: {"twist_rms_rad",
    "twist_peak_rad", "twist_rate_rms_rad_s"}}`` (about the mean; empty without rings).
    """
    if "phi_P" not in columns or len(rows) < 4:
        return {}
    hub = rows[:, columns.index("phi_P")]
    out = {}
    for ring in (c for c in columns if c.startswith("phi_TVD")):
        x = rows[:, columns.index(ring)] - hub
        x = x - x.mean()
        f, psd = _psd(x, fs)
        rate2 = np.sum(psd * (2.0 * np.pi * f) ** 2) * fs / x.size
        out[ring] = {"twist_rms_rad": float(np.sqrt(np.mean(x * x))),
                     "twist_peak_rad": float(np.max(np.abs(x))),
                     "twist_rate_rms_rad_s": float(np.sqrt(rate2))}
    return out


class RollingWindow:
    """The newest ``seconds`` of a sample stream (rows with ``t`` first), across blocks.

    A step back in ``t`` or a gap longer than ``gap_s`` starts the window again.
    """

    def __init__(self, seconds: float, gap_s: float = 0.1) -> None:
        self.seconds, self.gap_s = float(seconds), float(gap_s)
        self.columns: tuple[str, ...] | None = None
        self._blocks: deque[np.ndarray] = deque()

    def add(self, columns: tuple[str, ...], block: np.ndarray) -> None:
        if not len(block):
            return
        if columns != self.columns or (self._blocks and not (
                0 < block[0, 0] - self._blocks[-1][-1, 0] <= self.gap_s)):
            self._blocks.clear()
            self.columns = columns
        self._blocks.append(block)
        while len(self._blocks) > 1 and block[-1, 0] - self._blocks[1][0, 0] >= self.seconds:
            self._blocks.popleft()

    def rows(self) -> np.ndarray | None:
        """The window's rows (at most ``seconds`` long), or None if empty."""
        if not self._blocks:
            return None
        rows = np.vstack(self._blocks)
        return rows[rows[:, 0] > rows[-1, 0] - self.seconds]

    def span(self) -> float:
        rows = self.rows()
        return 0.0 if rows is None or len(rows) < 2 else float(rows[-1, 0] - rows[0, 0])


def _rate(rows: np.ndarray) -> float:
    return 1.0 / float(np.median(np.diff(rows[:, 0])))


def compute_kpis(accel: RollingWindow, angular: RollingWindow, order_table: np.ndarray | None,
                 order_columns: tuple[str, ...] | None, rpm: float | None, machine_class: str,
                 orders: list[float]) -> dict[str, Any]:
    """The KPI document (see README *Condition-monitoring KPIs*); parts without data are None."""
    doc: dict[str, Any] = {"bearing": None, "torsional_orders": None, "damper_rings": None}
    a = accel.rows()
    if a is not None and len(a) >= 8:
        fs = _rate(a)
        v, (lo, hi) = band_velocity_rms(a[:, 1], fs)
        mm_s = 1e3 * v
        doc["bearing"] = {
            "velocity_rms_mm_s": mm_s, "band_hz": [lo, hi], "window_s": accel.span(),
            "machine_class": machine_class, "zone": iso10816_zone(mm_s, machine_class),
            "zone_limits_mm_s": list(ISO10816_1_ZONES_MM_S[machine_class]),
            "standard": STANDARD}
    if order_table is not None and order_columns is not None:
        amps = order_amplitudes(order_table, order_columns, orders,
                                {"damper": "phi_P", "flywheel": "phi_L"})
        doc["torsional_orders"] = {"unit": "rad", "rpm": rpm, "orders": list(orders), **amps}
    r = angular.rows()
    if r is not None and len(r) >= 8 and angular.columns is not None:
        doc["damper_rings"] = ring_twist(angular.columns, r, _rate(r))
        doc["damper_rings_window_s"] = angular.span()
    return doc


def parse_orders(text: str) -> list[float]:
    """``"1,2,4.5"`` -> [1.0, 2.0, 4.5]; ValueError unless 1-32 positive finite numbers."""
    vals = [float(x) for x in text.split(",") if x.strip()]
    if not 1 <= len(vals) <= 32 or not all(np.isfinite(v) and v > 0 for v in vals):
        raise ValueError(text)
    return vals
