"""The paper's Fig. 7-10: coupling off/on x damper off/on, torsional and bending spectra.

Chilinski et al. (2016) compare displacement spectra of the crankshaft model
without and with the bending-torsional coupling, each without and with the
rubber damper. This study runs the four cases in the time domain (a run-up
sweep by default, so every order passes every resonance; or one constant
speed) and adds, as the "spectrum of natural displacements", the receptance
per N m of crank torque (equal tangential pin forces), which is independent of
the speed. Findings, measured (``summary.json``):

* coupling off: the bending spectra with and without damper are identical
  (relative difference at round-off level), the model's bending equations do
  not see the torsion at all;
* coupling on: the damper changes the tangential bending spectra (radial
  bending u_n has no coupling term in the paper's equations and stays equal);
* the damper lowers the torsional resonance peak: the receptance peak of the
  shaft twist in both coupling states, and the run-up spectrum peak in the
  torsional band with coupling. Without coupling the shaft is stiffer (735
  instead of 667 Hz), the damper tuned to the coupled shaft is off tune and
  its own mode (~450 Hz) is driven by stronger low orders, so the run-up
  spectrum peak there can rise although the resonance peak falls.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from crank_sim.modal import damped_modes
from crank_sim.model import assemble
from crank_sim.parameters import Parameters
from crank_sim.simulation import simulate
from crank_sim.studies.common import (
    LABELS,
    TWIST,
    amplitude_spectrum,
    band_peak,
    channel,
    pyplot,
    resonance_peaks,
    save_figure,
    selector,
    unit,
    write_json,
)
from crank_sim.studies.response import crank_torque_pattern, receptance

TORSIONAL = ("phi_P", TWIST)
BENDING = ("u_t1", "u_t2", "u_n1", "u_n2")
#: Channels the crank torque loads (radial bending u_n has no torque path).
RECEPTANCE = (*TORSIONAL, "u_t1", "u_t2")
#: Frequency axis of the receptance ("natural displacement" spectrum), Hz.
FRF_HZ = np.linspace(5.0, 3000.0, 3000)
#: Relative difference below which two spectra count as identical.
IDENTICAL = 1e-6


def case_name(coupling: bool, damper: str) -> str:
    """Case key, e.g. ``coupled_damper`` or ``uncoupled_no_damper``."""
    state = "coupled" if coupling else "uncoupled"
    return f"{state}_{'no_damper' if damper == 'none' else 'damper'}"


def _case(params: Parameters, coupling: bool, damper: str, duration: float,
          sweep: tuple[float, float] | None, settle: float) -> dict[str, Any]:
    p = params.updated({"coupling": coupling, "damper": damper})
    result = simulate(p, duration, sweep=sweep)
    keep = result.t >= result.t[0] + settle
    spectra = {}
    for name in (*TORSIONAL, *BENDING):
        f, a = amplitude_spectrum(channel(result.q[keep], result.dofs, name), result.fs)
        spectra[name] = a
    model = assemble(p)
    x = receptance(model, FRF_HZ, crank_torque_pattern(model, p["R"]))
    frf = {name: np.abs(x @ selector(model.dofs, name)) for name in RECEPTANCE}
    modes = [{"f_hz": m.frequency_hz, "zeta": m.damping_ratio, "dominant": m.dominant(model.dofs)}
             for m in damped_modes(model)]
    return {"params": p, "f": f, "spectra": spectra, "frf": frf, "modes": modes}


def _torsional_frequency(params: Parameters, coupling: bool) -> float:
    """First torsional natural frequency of the bare shaft (no damper), Hz."""
    model = assemble(params.updated({"coupling": coupling, "damper": "none"}))
    modes = damped_modes(model)
    return max(modes, key=lambda m: m.energy_fraction[model.index("phi_P")]).frequency_hz


def _rel_diff(a: dict[str, np.ndarray], b: dict[str, np.ndarray], names) -> float:
    return max(float(np.max(np.abs(a[n] - b[n])) / np.max(np.abs(a[n]))) for n in names)


def run(
    params: Parameters, out_dir: str | Path, *, rpm: float | None = None,
    sweep: tuple[float, float] = (1000.0, 6000.0), load: float = 1.0,
    duration: float | None = None, fs: float = 10000.0, plot: bool = True,
) -> dict[str, Any]:
    """Run the four cases; write ``paper_uncoupled.png``, ``paper_coupled.png``, ``summary.json``.

    ``rpm`` given: constant speed (``duration`` default 4 s, the first 1 s
    discarded); else the run-up ``sweep`` (default 1000-6000 rpm over 10 s).
    The "damper on" cases use ``params['damper']`` (rubber if it is 'none').
    Returns the summary dict.
    """
    out_dir = Path(out_dir)
    damper = params["damper"] if params["damper"] != "none" else "rubber"
    base = params.updated({"fs": fs, "load": load, **({"speed_rpm": rpm} if rpm else {})})
    if rpm:
        duration, settle, run_sweep = duration or 4.0, 1.0, None
    else:
        duration, settle, run_sweep = duration or 10.0, 0.0, tuple(sweep)
    cases: dict[str, dict[str, Any]] = {}
    for coupling in (False, True):
        for d in ("none", damper):
            cases[case_name(coupling, d)] = _case(base, coupling, d, duration, run_sweep, settle)

    summary_cases: dict[str, Any] = {}
    findings: dict[str, Any] = {"torsional_resonance_peak_ratio": {},
                                "torsional_spectrum_peak_ratio": {}}
    for coupling in (False, True):
        state = "coupled" if coupling else "uncoupled"
        f_t = _torsional_frequency(base, coupling)
        lo, hi = 0.6 * f_t, 1.6 * f_t
        pair = [cases[case_name(coupling, d)] for d in ("none", damper)]
        for d, c in zip(("none", damper), pair):
            entry: dict[str, Any] = {"coupling": coupling, "damper": d,
                                     "torsional_band_hz": [lo, hi], "spectrum_peaks": {},
                                     "torsional_band_peaks": {}, "resonance": {},
                                     "modes": c["modes"]}
            for name in (*TORSIONAL, *BENDING):
                for key, band in (("spectrum_peaks", (FRF_HZ[0], FRF_HZ[-1])),
                                  ("torsional_band_peaks", (lo, hi))):
                    amp, f_pk = band_peak(c["f"], c["spectra"][name], *band)
                    entry[key][name] = {"amplitude": amp, "f_hz": f_pk, "unit": unit(name)}
                if name in RECEPTANCE:
                    band = (lo, hi) if name in TORSIONAL else (FRF_HZ[0], FRF_HZ[-1])
                    peaks = resonance_peaks(FRF_HZ, c["frf"][name], *band)
                    f_r, h_r = peaks[0] if peaks else (None, 0.0)
                    entry["resonance"][name] = {"f_hz": f_r, "receptance": h_r,
                                                "unit": f"{unit(name)}/(N m)"}
            summary_cases[case_name(coupling, d)] = entry
        off, on = (summary_cases[case_name(coupling, d)] for d in ("none", damper))
        findings["torsional_resonance_peak_ratio"][state] = (
            on["resonance"][TWIST]["receptance"] / off["resonance"][TWIST]["receptance"])
        findings["torsional_spectrum_peak_ratio"][state] = (
            on["torsional_band_peaks"][TWIST]["amplitude"]
            / off["torsional_band_peaks"][TWIST]["amplitude"])
        diff = _rel_diff(pair[0]["spectra"], pair[1]["spectra"], BENDING)
        findings[f"{state}_bending_spectra_max_rel_diff"] = diff
        findings[f"{state}_tangential_bending_spectra_max_rel_diff"] = _rel_diff(
            pair[0]["spectra"], pair[1]["spectra"], ("u_t1", "u_t2"))
        findings[f"{state}_radial_bending_spectra_max_rel_diff"] = _rel_diff(
            pair[0]["spectra"], pair[1]["spectra"], ("u_n1", "u_n2"))
        if plot:
            run_text = (f"{rpm:g} rpm" if rpm else f"run-up {sweep[0]:g}-{sweep[1]:g} rpm") \
                + f", load {load:g}"
            _plot(pair, damper, state, lo, hi, out_dir / f"paper_{state}.png", run_text)
    findings["uncoupled_bending_identical"] = (
        findings["uncoupled_bending_spectra_max_rel_diff"] < IDENTICAL)
    findings["coupled_damper_changes_bending"] = (
        findings["coupled_tangential_bending_spectra_max_rel_diff"] > 1e-2)
    findings["damper_lowers_torsional_resonance"] = all(
        r < 1.0 for r in findings["torsional_resonance_peak_ratio"].values())
    summary = {
        "settings": {"rpm": rpm, "sweep_rpm": None if rpm else list(sweep), "load": load,
                     "duration_s": duration, "fs_hz": fs, "damper": damper},
        "cases": summary_cases,
        "findings": findings,
    }
    write_json(out_dir / "summary.json", summary)
    return summary


def _plot(pair: list[dict[str, Any]], damper: str, state: str, lo: float, hi: float,
          path: Path, run_text: str) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.4), sharex=True)
    styles = ({"color": "0.35", "lw": 1.0, "label": "no damper"},
              {"color": "tab:red", "lw": 1.0, "label": f"{damper} damper"})
    for col, name in enumerate((TWIST, "u_t1")):
        for c, st in zip(pair, styles):
            axes[0, col].semilogy(c["f"], c["spectra"][name], **st)
            axes[1, col].semilogy(FRF_HZ, c["frf"][name], **st)
        top = max(float(np.max(c["spectra"][name])) for c in pair)
        axes[0, col].set_ylim(top * 1e-5, top * 3)
        axes[0, col].set_title(f"{LABELS[name]}, {run_text} [{unit(name)}]", fontsize=10)
        axes[1, col].set_title(f"receptance per N m crank torque [{unit(name)}/(N m)]",
                               fontsize=10)
        axes[1, col].set_xlabel("frequency [Hz]")
    for ax in axes[:, 0]:
        ax.axvspan(lo, hi, color="0.9", zorder=0)
    for ax in axes.flat:
        ax.grid(True, which="major", alpha=0.3)
        ax.set_xlim(0, 3000)
    axes[0, 0].legend(loc="upper right", fontsize=9)
    kind = "with" if state == "coupled" else "without"
    fig.suptitle(f"Torsional (left) and bending (right) displacement, {kind} bending-torsional "
                 "coupling (grey band: torsional band)", fontsize=11)
    fig.tight_layout()
    save_figure(fig, path)
