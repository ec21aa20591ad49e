"""The compiled loop of the stepping integrator (numba); ``stepping._run_numpy`` is its twin.

Same substep as the NumPy reference: derive masses and elements from the state, let every law
add its forces for the rows of its block (law kernels are first-class compiled functions of
``laws.LAW_SIGNATURE``, so one cached loop serves any set of laws), switch barrier contact, record
the output sample, advance [x, v] exactly with [Phi | Gamma] of each row's contact mode. Rows
never mix, so a parameter set gets the same bits alone as inside any batch.
"""
from __future__ import annotations

import warnings

import numpy as np

from mkm_ros.model.jit import njit
from mkm_ros.model.laws import compile_law, kernel_of


def _no_force(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out, mass_out):
    """A law that adds nothing (stands in for 'no laws': the loop always gets a tuple)."""


_NO_LAW = compile_law(_no_force)


def run(run):
    """Integrate a prepared ``stepping.Run``; outputs as ``stepping._run_numpy``."""
    p, e = run.k.shape
    n = e + 1
    t_n = run.scenario.n_samples
    laws = tuple(kernel_of(law) for law in run.laws) or (_NO_LAW,)
    blocks = run.blocks if len(run.laws) else np.zeros((1, 2), np.int64)
    params = tuple(run.params) or (np.zeros((0, 0)),)
    states = tuple(run.states) or (np.zeros((0, 0)),)
    mats_t = np.ascontiguousarray(np.swapaxes(run.mats, -1, -2))  # (2, P, 3N, 2N)
    z_out = np.empty((t_n, p, 2 * n))
    f_out = np.empty((t_n, p, e))
    u_out = np.empty((t_n, p, n))
    c_out = np.empty((t_n, p), dtype=np.bool_)
    alive = run.valid.copy()
    v0 = run.scenario.v0_mps if run.barrier else 0.0
    with warnings.catch_warnings():  # first-class functions are still labelled experimental
        warnings.filterwarnings('ignore', message='First-class function type feature')
        _loop(mats_t, run.front, run.k, run.c, laws, blocks, params, states, run.barrier, v0,
              run.sub, run.h, run.steps, z_out, f_out, u_out, c_out, alive)
    return z_out, f_out, u_out, c_out, alive


@njit
def _loop(mats_t, front, k, c, laws, blocks, params, states, barrier, v0, sub, h, steps,
          z_out, f_out, u_out, c_out, alive):
    p, e = k.shape
    n = e + 1
    s = 2 * n
    x = np.zeros((p, n))
    v = np.zeros((p, n))
    delta = np.zeros((p, e))
    ddelta = np.zeros((p, e))
    extra = np.zeros((p, e))
    mass = np.zeros((p, n))
    zu = np.zeros(s + n)
    znew = np.zeros(s)
    contact = np.zeros(p, dtype=np.bool_)
    for r in range(p):
        contact[r] = barrier
        if barrier:
            v[r, :n - 1] = v0  # the front mass is stopped by the impact
    for step in range(steps):
        for r in range(p):
            for i in range(e):
                delta[r, i] = x[r, i] - x[r, i + 1]
                ddelta[r, i] = v[r, i] - v[r, i + 1]
                extra[r, i] = 0.0
            for i in range(n):
                mass[r, i] = 0.0
        for j in range(len(laws)):
            a = blocks[j, 0]
            b = blocks[j, 1]
            laws[j](step * h, h, x[a:b], v[a:b], delta[a:b], ddelta[a:b], k[a:b], c[a:b],
                    params[j], states[j], extra[a:b], mass[a:b])
        record = step % sub == 0
        col = step // sub
        for r in range(p):
            _row_step(r, mats_t, front, k, c, barrier, step, steps, record, col, x, v, delta,
                      ddelta, extra, mass, zu, znew, contact, z_out, f_out, u_out, c_out, alive)


@njit
def _row_step(r, mats_t, front, k, c, barrier, step, steps, record, col, x, v, delta, ddelta,
              extra, mass, zu, znew, contact, z_out, f_out, u_out, c_out, alive):
    """One substep of row r after the laws ran: contact switch, output sample, exact update."""
    e = k.shape[1]
    n = e + 1
    s = 2 * n
    if barrier:
        if contact[r]:
            push = k[r, e - 1] * delta[r, e - 1] + c[r, e - 1] * ddelta[r, e - 1] + extra[r, e - 1]
            if push + mass[r, n - 1] < 0:
                contact[r] = False
        elif x[r, n - 1] > 0:  # back at the barrier: stopped again
            x[r, n - 1] = 0.0
            v[r, n - 1] = 0.0
            contact[r] = True
    if record:
        for i in range(n):
            z_out[col, r, i] = x[r, i]
            z_out[col, r, n + i] = v[r, i]
            u_out[col, r, i] = mass[r, i]
        for i in range(e):
            f_out[col, r, i] = k[r, i] * delta[r, i] + c[r, i] * ddelta[r, i] + extra[r, i]
        c_out[col, r] = contact[r]
        if col % 20 == 0:
            bad = False
            for i in range(n):
                if not (np.isfinite(x[r, i]) and np.isfinite(v[r, i])) or abs(x[r, i]) > 1.0e3:
                    bad = True
            if bad:
                alive[r] = False
                for i in range(n):
                    x[r, i] = 0.0
                    v[r, i] = 0.0
                    mass[r, i] = 0.0
                for i in range(e):
                    extra[r, i] = 0.0
    if step == steps - 1:
        return
    for i in range(n):
        zu[i] = x[r, i]
        zu[n + i] = v[r, i]
        zu[s + i] = mass[r, i]
    for i in range(e):
        zu[s + i] -= extra[r, i]
        zu[s + i + 1] += extra[r, i]
    zu[s + n - 1] += front[step]
    mode = 1 if contact[r] else 0
    for i in range(s):
        znew[i] = 0.0
    for j in range(s + n):
        zj = zu[j]
        for i in range(s):
            znew[i] += mats_t[mode, r, j, i] * zj
    for i in range(n):
        x[r, i] = znew[i]
        v[r, i] = znew[n + i]
