"""The exact linear path compiled (numba): groups of 8 parameter sets stepped in lockstep.

The chain is integrated in reduced coordinates y = [delta, ddelta, 1] (element compressions,
their rates, and a constant that carries the front force: S = 2E + 1 states); the motion of the
whole (the centre of mass, free or pushed by a constant force) is known in closed form, so the
masses' positions come from it and from y. Each contact mode has its exact step
Phi(h) = expm(A h) and with it the binary fractions Phi(h / 2**j), j <= 10
(``lanes.expm_levels``). A contact change is a root of the switching function (the last
element's push while held, the front mass position while free): it is located by bisection on
the exact flow to 2**-10 of a step, the mode is switched there and the rest of the step is taken
in the new mode. Matrices are kept transposed (Phi^T), the layout ``lanes.mat_vec`` reads.

Eight sets share every vector instruction (``lanes.LANES``); a set's arithmetic never depends
on its neighbours, so it gets the same bits alone as inside any batch. Outputs are written
(N, T, P): one contiguous row of sets per mass and sample. ``exact.simulate_exact_numpy`` is
the NumPy twin of the same algorithm.
"""
from __future__ import annotations

import numpy as np

from mkm_ros.model.jit import njit, uint64
from mkm_ros.model.lanes import LANES, expm_levels, mat_vec, padded

FRACTION_BITS = 10  # contact changes are located to 1/1024 of a step


def run(m, k, c, force_n, barrier, v0, h, steps, sub, n_out, full=True, engine=-1):
    """Integrate P sets (k, c (P, E) checked).

    full: returns x, v, a (P, T, N) and contact (P, T); else body acceleration (P, T), crush
    (P, T) (see ``result.crush_m``), contact, the total force sum_i m_i a_i (P, T), N, summed
    as ``result.total_force`` sums the accelerations of a full run (the same bits), and the
    acceleration (P, T) of mass ``engine`` (0-based; None when engine < 0), the same bits as a
    full run's.
    """
    p, e = k.shape
    pad = -(-p // LANES) * LANES
    kt = np.ones((e, pad))
    ct = np.ones((e, pad))
    kt[:, :p] = k.T
    ct[:, :p] = c.T
    if full:
        x, v, a = (np.empty((e + 1, n_out, pad)) for _ in range(3))
    else:  # crush into x, total force into v, body (and engine) acceleration into a
        x, v = (np.empty((1, n_out, pad)) for _ in range(2))
        a = np.empty((2 if engine >= 0 else 1, n_out, pad))
    contact = np.empty((n_out, pad), dtype=np.bool_)
    _batch(m, kt, ct, force_n, barrier, v0, h, steps, sub, x, v, a, contact, full, engine)
    # C order (P, T, N) like every SimResult: reductions downstream then give the same bits
    # whichever path produced the arrays
    if not full:
        return tuple(None if arr is None else np.ascontiguousarray(arr.T)
                     for arr in (a[0, :, :p], x[0, :, :p], contact[:, :p], v[0, :, :p],
                                 a[1, :, :p] if engine >= 0 else None))
    return tuple(np.ascontiguousarray(arr[..., :p].transpose(2, 1, 0)) for arr in (x, v, a)) + (
        np.ascontiguousarray(contact[:, :p].T),)


@njit(error_model='numpy')
def _batch(m, kt, ct, force_n, barrier, v0, h, steps, sub, x, v, a, contact, full, engine):
    e, pad = kt.shape
    s = 2 * e + 1
    cols = padded(s)
    levels = FRACTION_BITS if barrier else 0
    powers = np.zeros((2, levels + 1, s, cols, LANES))
    work = np.zeros((7, s, cols, LANES))
    kg = np.empty((e, LANES))
    cg = np.empty((e, LANES))
    for g0 in range(0, pad, LANES):
        kg[:, :] = kt[:, g0:g0 + LANES]
        cg[:, :] = ct[:, g0:g0 + LANES]
        for held in (False, True):
            if barrier or not held:
                mode_matrix(m, kg, cg, force_n, held, work[6])
                expm_levels(work[6], h, levels, powers[int(held)], work)
        _group(m, kg, cg, force_n, barrier, v0, h, steps, sub, levels, powers, x.reshape(-1),
               v.reshape(-1), a.reshape(-1), contact, g0, full, engine)


@njit(error_model='numpy')
def mode_matrix(m, k, c, force_n, held, out):
    """Write A^T (S, C, LANES) of dy/dt = A y, y = [delta, ddelta, 1].

    ddelta' = G (k delta + c ddelta) + force_n / m_N on the last element, G = D M^-1 S. held:
    the front mass is held by the barrier (its inverse mass drops out).
    """
    e = k.shape[0]
    out[:, :, :] = 0.0
    inv_front = 0.0 if held else 1.0 / m[e]
    for j in range(e):
        out[e + j, j, :] = 1.0
        inv_next = inv_front if j == e - 1 else 1.0 / m[j + 1]
        for col, g in ((j, -(1.0 / m[j] + inv_next)), (j - 1, 1.0 / m[j]), (j + 1, inv_next)):
            if 0 <= col < e:
                for lane in range(LANES):
                    out[col, e + j, lane] = g * k[col, lane]
                    out[e + col, e + j, lane] = g * c[col, lane]
    if not held:
        out[2 * e, 2 * e - 1, :] = force_n / m[e]


@njit(error_model='numpy')
def _group(m, k, c, force_n, barrier, v0, h, steps, sub, levels, powers, x, v, a, contact,
           g0, full, engine):
    """Step one group of LANES sets over the whole run, writing columns g0.. of the outputs.

    All masses when full, else body acceleration into a, crush into x, total force into v
    (and mass ``engine``'s acceleration into a's second row).
    """
    e = k.shape[0]
    s = 2 * e + 1
    cols = powers.shape[3]
    total = m.sum()
    m_inv = 1.0 / m
    w = np.cumsum(m[:e]) / total  # x_N = X_com - w . delta
    # com[:, lane] = [X at t0, V at t0, acceleration, t0] of the centre of mass while free
    com = np.zeros((4, LANES))
    com[2, :] = -force_n / total
    held = np.full(LANES, barrier)
    free = np.zeros(LANES) if barrier else np.ones(LANES)  # 1.0 where the front is free
    phi_t = powers[int(barrier), 0].copy()  # Phi^T of each lane's current mode
    pf = phi_t.reshape(-1)
    y = np.zeros((cols, LANES))
    yn = np.zeros((cols, LANES))
    y[s - 1, :] = 1.0
    if barrier:
        y[2 * e - 1, :] = v0  # the front mass is stopped by the impact, the rest moves on at v0
    yf = y.reshape(-1)
    ynf = yn.reshape(-1)
    g = np.zeros(LANES)
    scratch = np.zeros((3, LANES))
    _record(y, free, held, m, m_inv, k, c, force_n, com, w, 0.0, x, v, a, contact, g0, 0,
            scratch, full, barrier, engine)
    due = sub
    for step in range(1, steps):
        mat_vec(pf, yf, ynf, s, cols)
        if barrier and _switching(yn, held, k, c, com, w, step * h, g):
            for lane in range(LANES):
                if g[lane] < 0:
                    _event(y, yn, lane, held, free, com, k, c, m, w, powers, phi_t, levels,
                           (step - 1) * h, h)
        y, yn = yn, y  # the two state buffers trade places: no copy
        yf, ynf = ynf, yf
        if step == due:
            _record(y, free, held, m, m_inv, k, c, force_n, com, w, step * h, x, v, a, contact,
                    g0, step // sub, scratch, full, barrier, engine)
            due += sub


@njit(error_model='numpy')
def _event(y0, y1, lane, held, free, com, k, c, m, w, powers, phi_t, levels, t0, h):
    """Change the contact of ``lane`` within the step from y0 (at t0) to t0 + h.

    Bisection on the exact flow, the change, the rest of the step in the new mode; y1[:, lane]
    gets the state at t0 + h, the lane's mode arrays are switched.
    """
    s = powers.shape[2]
    mode = int(held[lane])
    unit = h / 2.0 ** levels
    y_try = np.empty((s, 1))
    y_new = np.empty((s, 1))
    y_try[:, 0] = y0[:s, lane]
    q = 0
    for j in range(1, levels + 1):
        _advance(powers[mode, j], lane, y_try, y_new)
        tq = t0 + (q + 2 ** (levels - j)) * unit
        if _switch(y_new, 0, held[lane], k[:, lane:lane + 1], c[:, lane:lane + 1],
                   com[:, lane:lane + 1], w, tq) >= 0:
            y_try[:, :] = y_new
            q += 2 ** (levels - j)
    _advance(powers[mode, levels], lane, y_try, y_new)  # the first point past the change
    q += 1
    _switch_mode(y_new[:, 0], held[lane], m, com[:, lane], w, t0 + q * unit)
    held[lane] = not held[lane]
    free[lane] = 0.0 if held[lane] else 1.0
    mode = 1 - mode
    phi_t[:, :, lane] = powers[mode, 0, :, :, lane]
    rest = 2 ** levels - q  # the rest of the step in the new mode, bit by bit
    for j in range(1, levels + 1):
        if (rest >> (levels - j)) & 1:
            y_try[:, :] = y_new
            _advance(powers[mode, j], lane, y_try, y_new)
    y1[:s, lane] = y_new[:, 0]


@njit(error_model='numpy')
def _advance(phi_t, lane, y, out):
    """out[:, 0] = Phi y[:, 0] of one lane, Phi^T = phi_t[:, :, lane] (S rows)."""
    s = y.shape[0]
    for i in range(s):
        acc = 0.0
        for q in range(s):
            acc += phi_t[q, i, lane] * y[q, 0]
        out[i, 0] = acc


# inlined into the step loop: as a call it cost more than its work (the array
# arguments of a call are reference-counted)
@njit(error_model='numpy', inline='always')
def _switching(y, held, k, c, com, w, t, g):
    """Write the switching function of every lane into g (see ``_switch``), in one pass.

    True when one of them is negative.
    """
    e = w.shape[0]
    for lane in range(LANES):
        dt = t - com[3, lane]
        g[lane] = com[0, lane] + com[1, lane] * dt + 0.5 * com[2, lane] * dt * dt
    for j in range(e):
        for lane in range(LANES):
            g[lane] -= w[j] * y[j, lane]
    hit = False
    for lane in range(LANES):
        push = k[e - 1, lane] * y[e - 1, lane] + c[e - 1, lane] * y[2 * e - 1, lane]
        g[lane] = push if held[lane] else -g[lane]
        hit |= g[lane] < 0
    return hit


@njit(error_model='numpy')
def _switch(y, lane, held, k, c, com, w, t):
    """Switching function of ``lane``, negative once the mode must change.

    held: the push of the last element on the front mass (N); free: minus the front mass
    position (m).
    """
    e = w.shape[0]
    if held:
        return k[e - 1, lane] * y[e - 1, lane] + c[e - 1, lane] * y[2 * e - 1, lane]
    dt = t - com[3, lane]
    x_front = com[0, lane] + com[1, lane] * dt + 0.5 * com[2, lane] * dt * dt
    for j in range(e):
        x_front -= w[j] * y[j, lane]
    return -x_front


@njit(error_model='numpy')
def _switch_mode(y, held, m, com, w, t):
    """Apply a contact change at time t to y (S,) in place.

    And to the centre-of-mass motion com (4,) of its lane.
    """
    e = w.shape[0]
    if held:  # released: the centre of mass moves on freely from here
        pos = 0.0
        vel = 0.0
        total_x = 0.0
        total_v = 0.0
        for i in range(e - 1, -1, -1):
            pos += y[i]
            vel += y[e + i]
            total_x += m[i] * pos
            total_v += m[i] * vel
        com[0] = total_x / m.sum()
        com[1] = total_v / m.sum()
        com[3] = t
    else:  # back at the barrier: the front mass is stopped where it is
        dt = t - com[3]
        x_front = com[0] + com[1] * dt + 0.5 * com[2] * dt * dt
        v_front = com[1] + com[2] * dt
        for j in range(e):
            x_front -= w[j] * y[j]
            v_front -= w[j] * y[e + j]
        y[e - 1] += x_front
        y[2 * e - 1] += v_front


# inlined into the step loop, like _switching
@njit(error_model='numpy', inline='always')
def _record(y, free, held, m, m_inv, k, c, force_n, com, w, t, x, v, a, contact, g0, col,
            scratch, full, barrier, engine):
    """Output sample col: every mass (``_sample``) or only what an objective reads.

    That is the body acceleration, the crush, the total force and, for engine >= 0, the
    acceleration of mass ``engine`` (a's second row).
    """
    if full:
        _sample(y, free, held, m_inv, k, c, force_n, com, w, t, x, v, a, contact, g0, col,
                scratch)
        return
    e = k.shape[0]
    n_t, pad = contact.shape
    base = uint64(col * pad + g0)
    second = base + uint64(n_t * pad)  # the engine's row of a
    for lane in range(LANES):
        crush = 0.0  # x_1 - x_N, the sum of the compressions
        x_front = 0.0
        for j in range(e):
            crush += y[j, lane]
            x_front -= w[j] * y[j, lane]
        if barrier:  # crush as the data measure it: the body's travel x_1 (result.crush_m)
            dt = t - com[3, lane]
            x_front += com[0, lane] + com[1, lane] * dt + 0.5 * com[2, lane] * dt * dt
            crush += free[lane] * x_front
        x[base + uint64(lane)] = crush
        # each mass' acceleration as _sample writes it, times its mass, summed from m1 on
        behind = 0.0
        total = 0.0
        for i in range(e):
            ahead = k[i, lane] * y[i, lane] + c[i, lane] * y[e + i, lane]
            acc = (behind - ahead) * m_inv[i]
            if i == 0:
                a[base + uint64(lane)] = acc
                total = acc * m[0]
            else:
                total = total + acc * m[i]
            if i == engine:
                a[second + uint64(lane)] = acc
            behind = ahead
        front = free[lane] * ((behind - force_n) * m_inv[e])
        if engine == e:
            a[second + uint64(lane)] = front
        total = total + front * m[e]
        v[base + uint64(lane)] = total
        contact[col, g0 + lane] = held[lane]


# inlined into the step loop, like _switching
@njit(error_model='numpy', inline='always')
def _sample(y, free, held, m_inv, k, c, force_n, com, w, t, x, v, a, contact, g0, col,
            scratch):
    """Write x, v, a of every mass and the contact flag of the group's lanes at time t.

    Displacements, velocities and accelerations go into sample col, columns g0.. of the (N, T,
    P) outputs (flat arrays: unsigned offsets and lane-innermost loops let the compiler
    vectorise the lanes).
    """
    e = k.shape[0]
    n_t, pad = contact.shape
    row = uint64(n_t * pad)  # the stride from one mass to the next
    base = uint64(col * pad + g0) + uint64(e) * row
    xf, vf, behind = scratch[0], scratch[1], scratch[2]
    for lane in range(LANES):
        dt = t - com[3, lane]
        xf[lane] = com[0, lane] + com[1, lane] * dt + 0.5 * com[2, lane] * dt * dt
        vf[lane] = com[1, lane] + com[2, lane] * dt
        contact[col, g0 + lane] = held[lane]
    for j in range(e):
        for lane in range(LANES):
            xf[lane] -= w[j] * y[j, lane]
            vf[lane] -= w[j] * y[e + j, lane]
    for lane in range(LANES):
        xf[lane] *= free[lane]
        vf[lane] *= free[lane]
        x[base + uint64(lane)] = xf[lane]
        v[base + uint64(lane)] = vf[lane]
    for i in range(e - 1, -1, -1):
        base -= row
        for lane in range(LANES):
            xf[lane] += y[i, lane]
            vf[lane] += y[e + i, lane]
            x[base + uint64(lane)] = xf[lane]
            v[base + uint64(lane)] = vf[lane]
    behind[:] = 0.0  # force of the element behind the mass (none behind the body)
    for i in range(e):
        for lane in range(LANES):
            ahead = k[i, lane] * y[i, lane] + c[i, lane] * y[e + i, lane]
            a[base + uint64(lane)] = (behind[lane] - ahead) * m_inv[i]
            behind[lane] = ahead
        base += row
    for lane in range(LANES):
        a[base + uint64(lane)] = free[lane] * ((behind[lane] - force_n) * m_inv[e])
