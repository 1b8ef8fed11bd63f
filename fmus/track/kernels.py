"""Compiled micro-step loops of the slab-track model (numba, ``cache=True``).

Kept in a module of its own (FMI_NOTES.md: ``@njit(cache=True)`` inside an FMU's slave
script crashed the host). Everything here is plain arrays and scalars; the model
(``model.py``) owns the meaning.

Degrees of freedom (all mass-normalised modal coordinates, vertical, positive down):
``u[:N]`` the rail's simply supported modes, ``u[N:]`` the slabs' free-free modes
(``nsm`` per slab, slab after slab). The state array is ``state[0] = u``,
``state[1] = du/dt``, ``state[2] = d2u/dt2`` (current), ``state[3]`` the previous
acceleration (Zhai's two-step method needs it).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, fastmath=False)
def rail_shapes(x, x0, length, n, scale, s_out, c_out):
    """``s_out[k-1] = scale sin(k pi (x-x0)/L)``, ``c_out[k-1] = scale cos(...)`` for k=1..n.

    By rotation (angle addition): the first 8 one by one, then in blocks of 8 rotated by
    8 theta (independent lanes, so it vectorises); the error grows only linearly with k.
    """
    th = math.pi * (x - x0) / length
    st = math.sin(th)
    ct = math.cos(th)
    s = st
    c = ct
    m = min(n, 8)
    for k in range(m):
        s_out[k] = s
        c_out[k] = c
        s, c = s * ct + c * st, c * ct - s * st
    s8 = math.sin(8.0 * th)
    c8 = math.cos(8.0 * th)
    for k in range(8, n):
        s_out[k] = s_out[k - 8] * c8 + c_out[k - 8] * s8
        c_out[k] = c_out[k - 8] * c8 - s_out[k - 8] * s8
    for k in range(n):
        s_out[k] *= scale
        c_out[k] *= scale


@njit(cache=True, fastmath=True)
def accelerations(u, v, a, w, diag, phif, psif, fslab, n_rail, nsm, kf, tau,
                  xw, p, x0, length, scale, s_buf, c_buf):
    """Modal accelerations ``a = F(u, v)`` (unit modal masses) with wheel loads ``p`` at ``xw``.

    ``diag[0]`` holds the uncoupled modal stiffnesses omega^2 (rail, then slabs with their
    foundation), ``diag[1]`` the uncoupled modal damping (slab foundation). ``w`` is a
    scratch vector of length D. Fastener force (positive = compressing the pad, rail pushed
    up, slab pushed down): F_j = K_f [(z_r - z_s) + tau (v_r - v_s)], tau = C_f / K_f (the
    same ratio at every fastener).
    """
    d = u.shape[0]
    for k in range(d):
        a[k] = -diag[0, k] * u[k] - diag[1, k] * v[k]
        w[k] = u[k] + tau * v[k]
    nf = phif.shape[0]
    for j in range(nf):
        r = 0.0
        for k in range(n_rail):
            r += phif[j, k] * w[k]
        base = n_rail + fslab[j] * nsm
        for m in range(nsm):
            r -= psif[j, m] * w[base + m]
        f = kf * r
        for k in range(n_rail):
            a[k] -= phif[j, k] * f
        for m in range(nsm):
            a[base + m] += psif[j, m] * f
    for i in range(xw.shape[0]):
        if p[i] != 0.0:
            rail_shapes(xw[i], x0, length, n_rail, scale * p[i], s_buf, c_buf)
            for k in range(n_rail):
                a[k] += s_buf[k]


@njit(cache=True, fastmath=True)
def advance(state, nsub, h, restart, xprev, xend, p, diag, phif, psif, fslab, n_rail, nsm,
            kf, tau, x0, length, scale, psi, phi):
    """Zhai's explicit two-step method over ``nsub`` steps of ``h``.

    Wheel positions are interpolated linearly from ``xprev`` (start) to ``xend``; loads
    ``p`` are held. ``restart`` = 1: the first step uses psi = phi = 0 (start, or after
    a change of step size). ``state`` (u, v, a, a_previous) is updated in place.
    """
    d = state.shape[1]
    buf = np.empty((4, d))
    w = np.empty(d)
    s_buf = np.empty(n_rail)
    c_buf = np.empty(n_rail)
    nw = xprev.shape[0]
    xw = np.empty(nw)
    # rotate six buffers instead of copying: cur (u, v, a), previous a, new (u, v, a)
    u = state[0].copy()
    v = state[1].copy()
    a = state[2].copy()
    ap = state[3].copy()
    un = buf[0]
    vn = buf[1]
    an = buf[2]
    for step in range(nsub):
        if restart == 1 and step == 0:
            ps = 0.0
            ph = 0.0
        else:
            ps = psi
            ph = phi
        c1 = (0.5 + ps) * h * h
        c2 = ps * h * h
        c3 = (1.0 + ph) * h
        c4 = ph * h
        for k in range(d):
            un[k] = u[k] + h * v[k] + c1 * a[k] - c2 * ap[k]
            vn[k] = v[k] + c3 * a[k] - c4 * ap[k]
        frac = (step + 1.0) / nsub
        for i in range(nw):
            xw[i] = xprev[i] + (xend[i] - xprev[i]) * frac
        accelerations(un, vn, an, w, diag, phif, psif, fslab, n_rail, nsm, kf, tau,
                      xw, p, x0, length, scale, s_buf, c_buf)
        # (u, v, a, ap) <- (un, vn, an, a); the old u, v, ap become the next scratch
        u, un = un, u
        v, vn = vn, v
        ap, a, an = a, an, ap
    state[0, :] = u
    state[1, :] = v
    state[2, :] = a
    state[3, :] = ap


@njit(cache=True, fastmath=True)
def rail_at(state, n_rail, xw, x0, length, scale, z_out, vz_out, slope_out):
    """Rail deflection, its time derivative at fixed x and its slope dz/dx at ``xw``."""
    u = state[0]
    v = state[1]
    s_buf = np.empty(n_rail)
    c_buf = np.empty(n_rail)
    kfac = math.pi / length
    for i in range(xw.shape[0]):
        rail_shapes(xw[i], x0, length, n_rail, scale, s_buf, c_buf)
        z = 0.0
        vz = 0.0
        sl = 0.0
        for k in range(n_rail):
            z += s_buf[k] * u[k]
            vz += s_buf[k] * v[k]
            sl += c_buf[k] * (k + 1) * kfac * u[k]
        z_out[i] = z
        vz_out[i] = vz
        slope_out[i] = sl


@njit(cache=True)
def hermite(grid_x0, grid_dx, z, dz, x, mod_period):
    """Cubic Hermite interpolation of a tabulated profile ``z`` (slope ``dz``) at ``x``.

    The grid starts at ``grid_x0`` with spacing ``grid_dx``; ``mod_period`` > 0 wraps
    ``x`` (periodic profile), otherwise ``x`` is clamped to the grid. Returns
    (value, slope).
    """
    n = z.shape[0]
    s = (x - grid_x0) / grid_dx
    if mod_period > 0.0:
        ncell = n - 1
        s = s % ncell
    if s <= 0.0:
        return z[0], dz[0]
    if s >= n - 1:
        return z[n - 1], dz[n - 1]
    i = int(s)
    if i >= n - 1:
        i = n - 2
    t = s - i
    t2 = t * t
    t3 = t2 * t
    h00 = 2 * t3 - 3 * t2 + 1
    h10 = t3 - 2 * t2 + t
    h01 = -2 * t3 + 3 * t2
    h11 = t3 - t2
    val = h00 * z[i] + h10 * grid_dx * dz[i] + h01 * z[i + 1] + h11 * grid_dx * dz[i + 1]
    d00 = 6 * t2 - 6 * t
    d10 = 3 * t2 - 4 * t + 1
    d01 = -6 * t2 + 6 * t
    d11 = 3 * t2 - 2 * t
    slope = (d00 * z[i] + d01 * z[i + 1]) / grid_dx + d10 * dz[i] + d11 * dz[i + 1]
    return val, slope


@njit(cache=True)
def periodic_linear(table, x_ref, period, x):
    """Linear interpolation in ``table`` sampled at x_ref + i period/n, i = 0..n-1 (periodic)."""
    n = table.shape[0]
    s = ((x - x_ref) / period) % 1.0 * n
    i = int(s)
    if i >= n:
        i = n - 1
    t = s - i
    j = i + 1
    if j == n:
        j = 0
    return table[i] * (1.0 - t) + table[j] * t


@njit(cache=True)
def check_inputs(xend, p, lo, hi):
    """Index (0-based) of the first bad input and a code: 0 ok, 1 position not finite,
    2 force not finite, 3 position outside [lo, hi]."""
    for i in range(xend.shape[0]):
        if not math.isfinite(xend[i]):
            return i, 1
        if not math.isfinite(p[i]):
            return i, 2
    for i in range(xend.shape[0]):
        if xend[i] < lo or xend[i] > hi:
            return i, 3
    return -1, 0


@njit(cache=True)
def sdof_response(m, k, c, z, v, f, dt):
    """Exact response over ``dt`` of m z'' + c z' + k z = f (f held) from (z, v).

    Returns (z, v) at the end. Under-, critically and over-damped cases; m, k > 0."""
    wn2 = k / m
    sig = -0.5 * c / m
    wd2 = wn2 - sig * sig
    r = math.sqrt(abs(wd2))
    rt = r * dt
    if wd2 > 0.0:
        cc = math.cos(rt)
        ss = math.sin(rt) / r if rt > 1e-8 else dt
    else:
        cc = math.cosh(rt)
        ss = math.sinh(rt) / r if rt > 1e-8 else dt
    e = math.exp(sig * dt)
    y = z - f / k
    return (e * (cc * y + ss * (v - sig * y)) + f / k,
            e * (cc * v + ss * (sig * v - wn2 * y)))


@njit(cache=True)
def exchange(state, xio, out, fpar, ipar, diag, phif, psif, fslab, irr, loc, split):
    """One exchange: ``advance`` then every output at the wheels at the end of the step.

    Packed arguments (few, so the call from Python is cheap):
    ``xio`` rows: positions at the start, positions at the end, loads;
    ``out`` rows: rail_z, rail_vz (total derivative along the wheel's path), Z_0,
    dZ_0/dt, local m, k, c, rail slope dz/dx;
    ``fpar``: h, dt, K_f, tau, x0, l, rail scale, psi, phi, irregularity grid x0, dx, period,
    local-model reference x, period; ``ipar``: nsub, restart, N_r, modes per slab;
    ``irr`` rows: Z_0 and slope on the grid; ``loc`` rows: m, k, c over one period.
    ``dt`` <= 0 or ``nsub`` = 0 only evaluates the outputs (wheel speed taken as zero).
    The inputs are checked first (``fpar[14]``, ``fpar[15]``: allowed wheel range); the
    return value is (wheel index, code) as :func:`check_inputs`, and nothing is changed
    unless the code is 0.

    Frequency split (``fpar[16]`` = cut-off f_s [Hz], 0 = off; docs/coupling.md): the beam
    is loaded with the loads through two first-order low passes (``split`` rows 0, 1,
    updated once per exchange), and the rest, p - low pass, drives the local model sent at
    the previous exchange (``split`` rows 4-6: m, k, c), integrated exactly (rows 2, 3:
    its displacement and velocity), whose motion is added to rail_z and rail_vz.
    """
    bad, code = check_inputs(xio[1], xio[2], fpar[14], fpar[15])
    if code != 0:
        return bad, code
    h = fpar[0]
    dt = fpar[1]
    kf = fpar[2]
    tau = fpar[3]
    x0 = fpar[4]
    length = fpar[5]
    scale = fpar[6]
    nsub = ipar[0]
    n_rail = ipar[2]
    xprev = xio[0]
    xend = xio[1]
    fsplit = fpar[16]
    load = xio[2]
    nw = xend.shape[0]
    if nsub > 0 and fsplit > 0.0:
        alpha = 1.0 - math.exp(-2.0 * math.pi * fsplit * dt)
        load = np.empty(nw)
        for i in range(nw):
            split[0, i] += alpha * (xio[2, i] - split[0, i])
            split[1, i] += alpha * (split[0, i] - split[1, i])
            load[i] = split[1, i]
            split[2, i], split[3, i] = sdof_response(split[4, i], split[5, i], split[6, i],
                                                     split[2, i], split[3, i],
                                                     xio[2, i] - load[i], dt)
    if nsub > 0:
        advance(state, nsub, h, ipar[1], xprev, xend, load, diag, phif, psif, fslab, n_rail,
                ipar[3], kf, tau, x0, length, scale, fpar[7], fpar[8])
    rail_z = out[0]
    rail_vz = out[1]
    slope = out[7]
    rail_at(state, n_rail, xend, x0, length, scale, rail_z, rail_vz, slope)
    irr_z = irr[0]
    irr_dz = irr[1]
    for i in range(xend.shape[0]):
        speed = (xend[i] - xprev[i]) / dt if dt > 0.0 else 0.0
        zi, si = hermite(fpar[9], fpar[10], irr_z, irr_dz, xend[i], fpar[11])
        out[2, i] = zi
        out[3, i] = si * speed
        # total derivative of the rail deflection seen by the moving wheel
        rail_vz[i] = rail_vz[i] + slope[i] * speed
        out[4, i] = periodic_linear(loc[0], fpar[12], fpar[13], xend[i])
        out[5, i] = periodic_linear(loc[1], fpar[12], fpar[13], xend[i])
        out[6, i] = periodic_linear(loc[2], fpar[12], fpar[13], xend[i])
        if fsplit > 0.0:
            rail_z[i] += split[2, i]
            rail_vz[i] += split[3, i]
            split[4, i] = out[4, i]
            split[5, i] = out[5, i]
            split[6, i] = out[6, i]
    return -1, 0


@njit(cache=True)
def exchange_flat(values, x_index, load_index, out_index, xprev, state, xio, out, fpar, ipar,
                  diag, phif, psif, fslab, irr, loc, split):
    """:func:`exchange` reading the end positions and loads from ``values[x_index]``,
    ``values[load_index]`` (start positions: ``xprev``, updated to the end positions) and
    writing ``out`` rows 0-6 to ``values[out_index]`` (row after row). ``xio`` is scratch.
    Nothing is written unless the inputs pass (same return value as :func:`exchange`)."""
    n = xprev.shape[0]
    for i in range(n):
        xio[0, i] = xprev[i]
        xio[1, i] = values[x_index[i]]
        xio[2, i] = values[load_index[i]]
    bad, code = exchange(state, xio, out, fpar, ipar, diag, phif, psif, fslab, irr, loc, split)
    if code != 0:
        return bad, code
    for i in range(n):
        xprev[i] = xio[1, i]
    for r in range(7):
        for i in range(n):
            values[out_index[r * n + i]] = out[r, i]
    return -1, 0
