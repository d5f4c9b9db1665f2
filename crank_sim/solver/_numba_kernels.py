"""The numba kernels behind :mod:`crank_sim.solver.kernels` (imported only when selected).

Every function is ``nopython``, ``nogil`` and cached. Arrays are float64, C-contiguous.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: ``contract`` only (fused multiply-add): results change at rounding, NaN/inf semantics kept.
_JIT = {"cache": True, "nogil": True, "fastmath": {"contract"}, "error_model": "numpy"}


#: Steps per chunk of the modal FIR and recursion (its phase rows, 2 x 2 nm x 130, and
#: modal inputs, 2 nm x 128, stay in the L1 cache) and per chunk of the two matrix products
#: (their rows stay in L2).
CHUNK, BLAS_CHUNK = 128, 512


@njit(**_JIT)
def _phases(u, r0, n, s, nodes, ut):
    """Grid rows of one chunk, mode-major by phase: ``ut[ph, c, i] = u[r0 + i s + ph, c]``."""
    rows = u.shape[0]
    for ph in range(s):
        count = min(n + (nodes - 1 - ph) // s, (rows - r0 - ph + s - 1) // s)
        for c in range(u.shape[1]):
            dst = ut[ph, c]
            for i in range(count):
                dst[i] = u[r0 + ph + i * s, c]


@njit(**_JIT)
def _fir(ut, s, n, gr, gi, m, nm, wr, wi):
    """Add the hold's FIR of mode m over one chunk to ``wr``, ``wi`` (n,), two taps a pass.

    Tap j of step k reads grid row ``k s + j``: phase ``j % s``, offset ``j // s`` in ``ut``,
    so each pass is a loop over contiguous steps (vectorised).
    """
    nodes = gr.shape[0]
    j = 0
    while j + 1 < nodes:
        o1 = j // s
        o2 = (j + 1) // s
        ar = ut[j - o1 * s, m, o1:o1 + n]
        ai = ut[j - o1 * s, nm + m, o1:o1 + n]
        br = ut[j + 1 - o2 * s, m, o2:o2 + n]
        bi = ut[j + 1 - o2 * s, nm + m, o2:o2 + n]
        c1, c2, c3, c4 = gr[j, m], gi[j, m], gr[j + 1, m], gi[j + 1, m]
        for k in range(n):
            wr[k] = wr[k] + c1 * ar[k] - c2 * ai[k] + c3 * br[k] - c4 * bi[k]
            wi[k] = wi[k] + c1 * ai[k] + c2 * ar[k] + c3 * bi[k] + c4 * br[k]
        j += 2
    if j < nodes:
        o1 = j // s
        ar = ut[j - o1 * s, m, o1:o1 + n]
        ai = ut[j - o1 * s, nm + m, o1:o1 + n]
        c1, c2 = gr[j, m], gi[j, m]
        for k in range(n):
            wr[k] = wr[k] + c1 * ar[k] - c2 * ai[k]
            wi[k] = wi[k] + c1 * ai[k] + c2 * ar[k]


@njit(**_JIT)
def _fir7(ut, n, gr, gi, m, nm, wr, wi):
    """:func:`_fir` for the default hold (s = 2, taps at grid rows -2..4 around the step):
    all seven taps in one pass, each input read once."""
    g0, g1, g2, g3, g4, g5, g6 = gr[0, m], gr[1, m], gr[2, m], gr[3, m], gr[4, m], gr[5, m], \
        gr[6, m]
    h0, h1, h2, h3, h4, h5, h6 = gi[0, m], gi[1, m], gi[2, m], gi[3, m], gi[4, m], gi[5, m], \
        gi[6, m]
    er, ei, odr, odi = ut[0, m], ut[0, nm + m], ut[1, m], ut[1, nm + m]
    for k in range(n):
        a0, a2, a4, a6 = er[k], er[k + 1], er[k + 2], er[k + 3]
        b0, b2, b4, b6 = ei[k], ei[k + 1], ei[k + 2], ei[k + 3]
        a1, a3, a5 = odr[k], odr[k + 1], odr[k + 2]
        b1, b3, b5 = odi[k], odi[k + 1], odi[k + 2]
        wr[k] = (wr[k] + g0 * a0 - h0 * b0 + g1 * a1 - h1 * b1 + g2 * a2 - h2 * b2
                 + g3 * a3 - h3 * b3 + g4 * a4 - h4 * b4 + g5 * a5 - h5 * b5 + g6 * a6 - h6 * b6)
        wi[k] = (wi[k] + g0 * b0 + h0 * a0 + g1 * b1 + h1 * a1 + g2 * b2 + h2 * a2
                 + g3 * b3 + h3 * a3 + g4 * b4 + h4 * a4 + g5 * b5 + h5 * a5 + g6 * b6 + h6 * a6)


@njit(**_JIT)
def _rec(w, n, polr, poli, zr, zi, z):
    """z[k, m] (Re), z[k, nm + m] (Im): the pole recursion over n steps of w, four modes at a
    time in registers; zr, zi (nm,) the state, updated."""
    nm = polr.shape[0]
    m = 0
    while m + 3 < nm:
        p0r, p1r, p2r, p3r = polr[m], polr[m + 1], polr[m + 2], polr[m + 3]
        p0i, p1i, p2i, p3i = poli[m], poli[m + 1], poli[m + 2], poli[m + 3]
        a0, a1, a2, a3 = zr[m], zr[m + 1], zr[m + 2], zr[m + 3]
        b0, b1, b2, b3 = zi[m], zi[m + 1], zi[m + 2], zi[m + 3]
        w0r, w1r, w2r, w3r = w[m], w[m + 1], w[m + 2], w[m + 3]
        w0i, w1i, w2i, w3i = w[nm + m], w[nm + m + 1], w[nm + m + 2], w[nm + m + 3]
        for k in range(n):
            a0, b0 = p0r * a0 - p0i * b0 + w0r[k], p0r * b0 + p0i * a0 + w0i[k]
            a1, b1 = p1r * a1 - p1i * b1 + w1r[k], p1r * b1 + p1i * a1 + w1i[k]
            a2, b2 = p2r * a2 - p2i * b2 + w2r[k], p2r * b2 + p2i * a2 + w2i[k]
            a3, b3 = p3r * a3 - p3i * b3 + w3r[k], p3r * b3 + p3i * a3 + w3i[k]
            row = z[k]
            row[m], row[m + 1], row[m + 2], row[m + 3] = a0, a1, a2, a3
            row[nm + m], row[nm + m + 1], row[nm + m + 2], row[nm + m + 3] = b0, b1, b2, b3
        zr[m], zr[m + 1], zr[m + 2], zr[m + 3] = a0, a1, a2, a3
        zi[m], zi[m + 1], zi[m + 2], zi[m + 3] = b0, b1, b2, b3
        m += 4
    while m < nm:
        pr, pi, a, b = polr[m], poli[m], zr[m], zi[m]
        wr, wi = w[m], w[nm + m]
        for k in range(n):
            a, b = pr * a - pi * b + wr[k], pr * b + pi * a + wi[k]
            z[k, m] = a
            z[k, nm + m] = b
        zr[m], zi[m] = a, b
        m += 1


@njit(**_JIT)
def modal_step(loads, s, nsteps, pp, gr, gi, polr, poli, z0r, z0i, dr, di, outm, out):
    """Modal block recursion, in place into ``out`` (nsteps, 2n).

    loads (rows, n): load grid; s: grid points per sample; pp (n, 2 nm): real and
    imaginary parts of (V^-1 B)^T side by side; gr, gi (nodes, nm): hold taps; polr, poli
    (nm,): poles exp(lambda h); z0r, z0i (nm,): modal state before the block; dr, di
    (nsteps or 0, nm): modal step-load increments; outm (2 nm, 2n): Re/Im -> state.
    Per :data:`BLAS_CHUNK` steps: the projection (a matrix product), then per
    :data:`CHUNK` steps the hold's FIR per mode (vectorised over the steps; the default
    hold's seven taps in one pass) and the pole recursion ``z <- pole z + w`` (four modes
    at a time), then the output product.
    """
    nm = polr.shape[0]
    nodes = gr.shape[0]
    rows = loads.shape[0]
    chunk = min(CHUNK, nsteps)
    z = np.empty((min(BLAS_CHUNK, nsteps), 2 * nm))
    ut = np.empty((s, 2 * nm, chunk + (nodes - 1) // s + 1))
    w = np.empty((2 * nm, chunk))
    zr = z0r.copy()
    zi = z0i.copy()
    has_direct = dr.shape[0] > 0
    for b0 in range(0, nsteps, BLAS_CHUNK):
        nb = min(BLAS_CHUNK, nsteps - b0)
        u = np.dot(loads[b0 * s:min(b0 * s + (nb - 1) * s + nodes, rows)], pp)  # Re | Im
        for k0 in range(0, nb, CHUNK):
            n = min(CHUNK, nb - k0)
            _phases(u, k0 * s, n, s, nodes, ut)
            for m in range(nm):
                wr = w[m]
                wi = w[nm + m]
                for k in range(n):
                    wr[k] = dr[b0 + k0 + k, m] if has_direct else 0.0
                    wi[k] = di[b0 + k0 + k, m] if has_direct else 0.0
                if s == 2 and nodes == 7:
                    _fir7(ut, n, gr, gi, m, nm, wr, wi)
                else:
                    _fir(ut, s, n, gr, gi, m, nm, wr, wi)
            _rec(w, n, polr, poli, zr, zi, z[k0:])
        out[b0:b0 + nb] = np.dot(z[:nb], outm)


@njit(**_JIT)
def generalised_loads(theta, omega, omega_dot, load, coef, inv_h, offsets, scale, same_pin,
                      engine, boost, fmep, bench, ff, mr, idx, out):
    """Generalised load Q (N, ndof) into ``out``: engine map, pressure table, slider crank.

    coef (segments, 12): spline coefficients of the unit traces per segment;
    engine = (lam, R, area, p_cc, m_osc, p_int0, p_wot, p_boost_full, p_exh0, dp_exh,
    q_full, unbalance, displacement); boost = (onset, full, fade_rpm, fade) rpm;
    fmep = (f0, f1, f2) Pa; idx = (u_n1, u_n2, u_t1, u_t2, phi_L); mr = M r (ndof,).
    bench = (tA, tB, tC, tcc, wind-up rad/(N m)) or empty: the mean brake torque T_b
    (:meth:`EngineExcitation.mean_brake_torque`) shifts the angle by ``T_b wind-up``, and
    coordinate ``ff`` (>= 0) gets the dyno's feed-forward ``-T_b``. The engine map is
    evaluated once per distinct (omega, load): once per block at constant speed.
    """
    lam, big_r, area, p_cc, m_osc = engine[0], engine[1], engine[2], engine[3], engine[4]
    p_int0, p_wot, p_full, p_exh0, dp_exh = engine[5], engine[6], engine[7], engine[8], engine[9]
    q_full, unbalance, displacement = engine[10], engine[11], engine[12]
    onset, full, fade_rpm, fade = boost[0], boost[1], boost[2], boost[3]
    mask = coef.shape[0] - 1
    ndof = mr.shape[0]
    n1, n2, t1, t2, phil = idx[0], idx[1], idx[2], idx[3], idx[4]
    has_bench = bench.shape[0] > 0
    prev_om = prev_ld = np.nan
    p_int = heat = p_exh = friction = centrifugal = brake = 0.0
    tang0 = tang1 = rad0 = rad1 = tg = rd = ddx = 0.0
    for k in range(theta.shape[0]):
        th, om, omd, ld = theta[k], omega[k], omega_dot[k], load[k]
        if om != prev_om or ld != prev_ld:  # EngineExcitation.operating_point, boost_ratio
            prev_om, prev_ld = om, ld
            rpm = om * (30.0 / np.pi)
            x = min(max((rpm - onset) / (full - onset), 0.0), 1.0)
            rise = x * x * (3.0 - 2.0 * x)
            ratio = rise * min(max(1.0 - fade * max(rpm - fade_rpm, 0.0) / 1e3, 0.0), 1.0)
            rel = (p_wot + (p_full - p_wot) * ratio) / p_full
            p_int = p_int0 + ld * (rel * p_full - p_int0)
            heat = ld * q_full * rel
            p_exh = p_exh0 + ld * dp_exh * rel
            kk = rpm / 1e3
            friction = (fmep[0] + fmep[1] * kk + fmep[2] * kk * kk) * (displacement
                                                                      / (4.0 * np.pi))
            centrifugal = unbalance * om ** 2
            if has_bench:
                brake = p_int * bench[0] + heat * bench[1] + p_exh * bench[2] - bench[3] - friction
        if has_bench:
            th = th + brake * bench[4]
        for cyl in range(2):
            pin = th - offsets[cyl]
            u = pin * inv_h
            uf = np.floor(u)
            u -= uf
            c = coef[np.int64(uf) & mask]
            wb = heat * scale[cyl]
            k3 = p_int * c[0] + wb * c[4] + p_exh * c[8]
            k2 = p_int * c[1] + wb * c[5] + p_exh * c[9]
            k1 = p_int * c[2] + wb * c[6] + p_exh * c[10]
            k0 = p_int * c[3] + wb * c[7] + p_exh * c[11]
            p = ((k3 * u + k2) * u + k1) * u + k0
            if cyl == 0 or not same_pin:  # both pins at theta for the 360 deg twin
                ang = th if same_pin else pin
                sn, cs = np.sin(ang), np.cos(ang)
                sb = lam * sn
                icb = 1.0 / np.sqrt(1.0 - sb * sb)
                tg = sn + cs * sb * icb
                rd = cs - sn * sb * icb
                ddx = cs + lam * (cs * cs - sn * sn + sb * sb * sn * sn) * (icb * icb * icb)
            acc = big_r * (ddx * (om * om) + tg * omd)
            force = (p - p_cc) * area - m_osc * acc
            if cyl == 0:
                tang0, rad0 = force * tg, -force * rd
            else:
                tang1, rad1 = force * tg, -force * rd
        row = out[k]
        for d in range(ndof):
            row[d] = -(omd * mr[d])
        row[n1] += rad0 + centrifugal
        row[n2] += rad1 + centrifugal
        row[t1] += tang0
        row[t2] += tang1
        row[phil] += big_r * (tang0 + tang1) - friction
        if ff >= 0:
            row[ff] -= brake


@njit(**_JIT)
def _interpolated(known, cols, rows, lb, s, h):
    """4-point Lagrange interpolation of columns ``cols`` of ``known`` (samples) at the
    grid rows' positions ``(r - lb) / s + h - 1``, clamped at both ends: (rows, len(cols))."""
    y = np.zeros((rows, cols.shape[0]))
    last = known.shape[0] - 4
    sixth = 1.0 / 6.0
    for r in range(rows):
        pos = (r - lb) / s + (h - 1)
        i = min(max(np.int64(np.floor(pos)) - 1, 0), last)
        x = pos - i
        x1, x2, x3 = x - 1.0, x - 2.0, x - 3.0
        w0 = -(x1 * x2 * x3) * sixth
        w1 = 0.5 * (x * x2 * x3)
        w2 = -0.5 * (x * x1 * x3)
        w3 = x * x1 * x2 * sixth
        for a in range(cols.shape[0]):
            c = cols[a]
            y[r, a] = (w0 * known[i, c] + w1 * known[i + 1, c] + w2 * known[i + 2, c]
                       + w3 * known[i + 3, c])
    return y


@njit(**_JIT)
def speed_residual(known_q, known_qd, omega, omega_s, s, lb, h, g, gcols, kc, kcols, out):
    """The frozen-speed residual ``-(Omega - Omega_s) G q' + (Omega^2 - Omega_s^2) Kc q``
    on the load grid, into ``out`` (rows, ndof).

    known_q, known_qd (H + N, ndof): the H samples before the segment, then its first
    pass; omega (rows,) rad/s; grid row r sits at sample ``(r - lb) / s`` of the segment,
    where q and q' come from 4-point Lagrange interpolation (clamped at both ends) of the
    known samples; gcols, kcols: the nonzero columns of g, kc (ndof, ndof).
    """
    rows, ndof = out.shape
    yd = _interpolated(known_qd, gcols, rows, lb, s, h)
    y = _interpolated(known_q, kcols, rows, lb, s, h)
    for r in range(rows):
        om = omega[r]
        f1 = -(om - omega_s)
        f2 = om * om - omega_s * omega_s
        for d in range(ndof):
            acc = 0.0
            for a in range(gcols.shape[0]):
                acc += g[d, gcols[a]] * yd[r, a]
            acc2 = 0.0
            for a in range(kcols.shape[0]):
                acc2 += kc[d, kcols[a]] * y[r, a]
            out[r, d] = f1 * acc + f2 * acc2


@njit(**_JIT)
def _ramp_at(x0, target, rate, tau):
    """(value, derivative, integral) at tau >= 0 of the rate-limited ramp from x0 toward
    target (:func:`crank_sim.simulation._ramp`)."""
    delta = target - x0
    if delta == 0.0:
        return x0, 0.0, x0 * tau
    t_end = abs(delta) / rate if rate > 0 else 0.0
    slope = np.sign(delta) * rate
    tc = min(tau, t_end)
    return (x0 + slope * tc, slope if tau < t_end else 0.0,
            x0 * tau + slope * (0.5 * tc * tc + tc * (tau - tc)))


@njit(**_JIT)
def _wrap(x, cycle):
    """``x % cycle`` (> 0): ``x - j cycle``, j = floor(x / cycle), then one correction (a
    multiple of ulp(cycle) below it: exact when the product-difference is fused, as fmod)."""
    r = x - np.floor(x / cycle) * cycle
    if r < 0.0:
        r += cycle
    elif r >= cycle:
        r -= cycle
    return r


@njit(**_JIT)
def kinematics(theta0, w0, target, rate, l0, load_target, load_rate, grid_rate, cycle, theta,
               omega, omega_dot, load):
    """Nominal kinematics at the next load-grid points ``tau = (i + 1) / grid_rate`` s,
    into theta (rad, mod ``cycle``), omega (rad/s), omega_dot (rad/s^2) and load (N,):
    speed and load ramp from w0, l0 toward their targets at their rate limits."""
    if w0 == target and l0 == load_target:  # holding: the common case, vectorised
        for i in range(theta.shape[0]):
            theta[i] = _wrap(theta0 + w0 * ((i + 1) / grid_rate), cycle)
            omega[i] = w0
            omega_dot[i] = 0.0
            load[i] = l0
        return
    for i in range(theta.shape[0]):
        tau = (i + 1) / grid_rate
        omega[i], omega_dot[i], angle = _ramp_at(w0, target, rate, tau)
        theta[i] = _wrap(theta0 + angle, cycle)
        load[i] = _ramp_at(l0, load_target, load_rate, tau)[0]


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
    kinematics(0.0, 1.0, 2.0, 1.0, 0.0, 1.0, 1.0, 10.0, 4.0 * np.pi, *np.empty((4, 3)))
    m = np.zeros((5, n))
    speed_residual(m, m, np.ones(3), 1.0, 2, 2, 3, np.zeros((n, n)), np.arange(1),
                   np.zeros((n, n)), np.arange(0), np.empty((3, n)))
    one = np.ones(2)
    q = np.empty((2, 5))
    for bench, ff in ((np.zeros(0), -1), (np.zeros(5), 4)):
        generalised_loads(one, one, one, one, np.zeros((4, 12)), f(1.0), np.zeros(2), one,
                          True, np.ones(13), np.array([0.0, 1.0, 2.0, 0.0]), np.zeros(3),
                          bench, ff, np.zeros(5), np.arange(5, dtype=np.int64), q)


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
KERNELS = (modal_step, generalised_loads, add_free_response, speed_residual, kinematics)
