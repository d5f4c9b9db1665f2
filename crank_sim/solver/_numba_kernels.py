"""The numba kernels behind :mod:`crank_sim.solver.kernels` (imported only when selected).

Every function is ``nopython``, ``nogil`` and cached. Arrays are float64, C-contiguous.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_JIT = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


@njit(**_JIT)
def modal_step(loads, s, nsteps, pp, gr, gi, polr, poli, z0r, z0i, dr, di, outm, out):
    """Modal block recursion, in place into ``out`` (nsteps, 2n).

    loads (rows, n): load grid; s: grid points per sample; pp (n, 2 nm): real and
    imaginary parts of (V^-1 B)^T side by side; gr, gi (nodes, nm): hold taps; polr, poli
    (nm,): poles exp(lambda h); z0r, z0i (nm,): modal state before the block; dr, di
    (nsteps or 0, nm): modal step-load increments; outm (2 nm, 2n): Re/Im -> state.
    The projection and the output are two matrix products (BLAS), the hold's FIR and the
    pole recursion one loop over the steps.
    """
    nm = polr.shape[0]
    nodes = gr.shape[0]
    u = np.dot(loads, pp)  # (rows, 2 nm): modal load of every grid row, Re | Im
    z = np.empty((nsteps, 2 * nm))
    zr = z0r.copy()
    zi = z0i.copy()
    has_direct = dr.shape[0] > 0
    for k in range(nsteps):
        base = k * s
        for m in range(nm):
            wr = 0.0
            wi = 0.0
            if has_direct:
                wr = dr[k, m]
                wi = di[k, m]
            for j in range(nodes):
                a = u[base + j, m]
                b = u[base + j, nm + m]
                wr += gr[j, m] * a - gi[j, m] * b
                wi += gr[j, m] * b + gi[j, m] * a
            a = zr[m]
            b = zi[m]
            zr[m] = polr[m] * a - poli[m] * b + wr
            zi[m] = polr[m] * b + poli[m] * a + wi
            z[k, m] = zr[m]
            z[k, nm + m] = zi[m]
    out[:, :] = np.dot(z, outm)


@njit(**_JIT)
def generalised_loads(theta, omega, omega_dot, load, coef, inv_h, offsets, scale, same_pin,
                      engine, boost, fmep, mr, idx, out):
    """Generalised load Q (N, ndof) into ``out``: engine map, pressure table, slider crank.

    engine = (lam, R, area, p_cc, m_osc, p_int0, p_wot, p_boost_full, p_exh0, dp_exh,
    q_full, unbalance, displacement); boost = (onset, full, fade_rpm, fade) rpm;
    fmep = (f0, f1, f2) Pa; idx = (u_n1, u_n2, u_t1, u_t2, phi_L); mr = M r (ndof,).
    """
    lam, big_r, area, p_cc, m_osc = engine[0], engine[1], engine[2], engine[3], engine[4]
    p_int0, p_wot, p_full, p_exh0, dp_exh = engine[5], engine[6], engine[7], engine[8], engine[9]
    q_full, unbalance, displacement = engine[10], engine[11], engine[12]
    onset, full, fade_rpm, fade = boost[0], boost[1], boost[2], boost[3]
    mask = coef.shape[1] - 1
    ndof = mr.shape[0]
    four_pi = 4.0 * np.pi
    n1, n2, t1, t2, phil = idx[0], idx[1], idx[2], idx[3], idx[4]
    tang = np.empty(2)
    rad = np.empty(2)
    for k in range(theta.shape[0]):
        th, om, omd, ld = theta[k], omega[k], omega_dot[k], load[k]
        # engine map (EngineExcitation.operating_point, boost_ratio)
        rpm = om * (30.0 / np.pi)
        x = min(max((rpm - onset) / (full - onset), 0.0), 1.0)
        rise = x * x * (3.0 - 2.0 * x)
        ratio = rise * min(max(1.0 - fade * max(rpm - fade_rpm, 0.0) / 1e3, 0.0), 1.0)
        rel = (p_wot + (p_full - p_wot) * ratio) / p_full
        p_int = p_int0 + ld * (rel * p_full - p_int0)
        heat = ld * q_full * rel
        p_exh = p_exh0 + ld * dp_exh * rel
        for cyl in range(2):
            pin = th - offsets[cyl]
            u = pin * inv_h
            uf = np.floor(u)
            u -= uf
            i = np.int64(uf) & mask
            wb = heat * scale[cyl]
            k3 = p_int * coef[0, i] + wb * coef[4, i] + p_exh * coef[8, i]
            k2 = p_int * coef[1, i] + wb * coef[5, i] + p_exh * coef[9, i]
            k1 = p_int * coef[2, i] + wb * coef[6, i] + p_exh * coef[10, i]
            k0 = p_int * coef[3, i] + wb * coef[7, i] + p_exh * coef[11, i]
            p = ((k3 * u + k2) * u + k1) * u + k0
            if cyl == 0 or not same_pin:  # both pins at theta for the 360 deg twin
                ang = th if same_pin else pin
                sn, cs = np.sin(ang), np.cos(ang)
                sb = lam * sn
                cb = np.sqrt(1.0 - sb * sb)
                tg = sn + cs * sb / cb
                rd = cs - sn * sb / cb
                ddx = cs + lam * (cs * cs - sn * sn + sb * sb * sn * sn) / (cb * cb * cb)
            acc = big_r * (ddx * (om * om) + tg * omd)
            force = (p - p_cc) * area - m_osc * acc
            tang[cyl] = force * tg
            rad[cyl] = -force * rd
        for d in range(ndof):
            out[k, d] = -(omd * mr[d])
        centrifugal = unbalance * om ** 2
        kk = om / (2.0 * np.pi / 60.0) / 1e3
        friction = (fmep[0] + fmep[1] * kk + fmep[2] * kk * kk) * (displacement / four_pi)
        out[k, n1] += rad[0] + centrifugal
        out[k, n2] += rad[1] + centrifugal
        out[k, t1] += tang[0]
        out[k, t2] += tang[1]
        out[k, phil] += big_r * (tang[0] + tang[1]) - friction


def warm_up() -> None:
    """Compile (or load from the cache) every kernel on tiny inputs."""
    f = np.float64
    nm, n, nodes = 2, 2, 3
    loads = np.zeros((4, n))
    out = np.empty((2, 2 * n))
    z = np.zeros(nm)
    modal_step(loads, 1, 2, np.zeros((n, 2 * nm)), np.zeros((nodes, nm)),
               np.zeros((nodes, nm)), z, z, z, z, np.zeros((0, nm)), np.zeros((0, nm)),
               np.zeros((2 * nm, 2 * n)), out)
    add_free_response(z, z, z, z, np.zeros((2 * nm, 2 * n)), out, 0.0)
    one = np.ones(2)
    q = np.empty((2, 5))
    generalised_loads(one, one, one, one, np.zeros((12, 4)), f(1.0), np.zeros(2), one, True,
                      np.ones(13), np.array([0.0, 1.0, 2.0, 0.0]), np.zeros(3), np.zeros(5),
                      np.arange(5, dtype=np.int64), q)


@njit(**_JIT)
def add_free_response(polr, poli, z0r, z0i, outm, out, tol):
    """Add the free response ``x_k = Re(V z_k)``, ``z_k = pole^(k+1) z0``, to ``out`` (N, 2n).

    The same recursion as :func:`modal_step` with no input. A mode below ``tol`` is set
    to zero (its contribution is below rounding, and it never reaches the slow subnormal
    range); the loop stops once every mode is zero.
    """
    nm = polr.shape[0]
    nx = outm.shape[1]
    zr = z0r.copy()
    zi = z0i.copy()
    for k in range(out.shape[0]):
        alive = 0
        for m in range(nm):
            a = zr[m]
            b = zi[m]
            zr[m] = polr[m] * a - poli[m] * b
            zi[m] = polr[m] * b + poli[m] * a
            if abs(zr[m]) + abs(zi[m]) < tol:
                zr[m] = 0.0
                zi[m] = 0.0
            else:
                alive += 1
        if alive == 0:
            return k
        for m in range(nm):
            a = zr[m]
            b = zi[m]
            for c in range(nx):
                out[k, c] += a * outm[m, c] + b * outm[nm + m, c]
    return out.shape[0]


#: The kernels (warm_up compiles each; their ``stats`` tell a compile from a cache load).
KERNELS = (modal_step, generalised_loads, add_free_response)
