"""The compiled loop of the stepping integrator (numba); ``stepping._run_numpy`` is its twin.

Same substep as the NumPy reference: derive masses and elements of every row from the state,
let every law add its forces for the rows of its block (law kernels are first-class compiled
functions of ``laws.LAW_SIGNATURE``, so one cached loop serves any set of laws), switch barrier
contact, record the output sample, advance [x, v] exactly with [Phi | Gamma] of each row's
contact mode. The exact advance runs on groups of ``lanes.LANES`` rows with the register-blocked
``lanes.mat_vec``; rows never mix, so a parameter set gets the same bits alone as inside any
batch.
"""
from __future__ import annotations

import warnings

import numpy as np

from mkm_ros.model.jit import njit
from mkm_ros.model.lanes import LANES, expm_levels, mat_vec, padded
from mkm_ros.model.linalg import input_matrix
from mkm_ros.model.laws import compile_law, kernel_of


def _no_force(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out, mass_out):
    """Add nothing: the law that stands in for 'no laws' (the loop always gets a tuple)."""


_NO_LAW = compile_law(_no_force)


def run(run):
    """Integrate a prepared ``stepping.Run``; outputs as ``stepping._run_numpy``."""
    p, e = run.k.shape
    n = e + 1
    s = 2 * n
    pad = -(-p // LANES) * LANES
    groups = pad // LANES
    k = np.ones((pad, e))
    c = np.ones((pad, e))
    k[:p], c[:p] = run.k, run.c
    # (mode, group, input q, output i, lane): [Phi | Gamma]^T in the layout mat_vec reads,
    # from expm of the transposed generators (expm(A^T) = expm(A)^T), group by group
    gen = np.zeros((2, groups, s + n, padded(s + n), LANES))
    for held in (False, True):
        a = input_matrix(run.m, k, c, held).reshape(groups, LANES, s + n, s + n)
        gen[int(held), :, :, :s + n, :] = a.transpose(0, 3, 2, 1)
    mats_t = _step_matrices(gen, run.h, padded(s))
    # padded with no-op laws to a multiple of 8, so that few loop specialisations (each a
    # compilation of its own) serve any number of laws
    spare = -len(run.laws) % 8 or (8 if not run.laws else 0)
    laws = tuple(kernel_of(law) for law in run.laws) + (_NO_LAW,) * spare
    blocks = np.concatenate([run.blocks.reshape(-1, 2), np.zeros((spare, 2), np.int64)])
    params = tuple(run.params) + (np.zeros((0, 0)),) * spare
    states = tuple(run.states) + (np.zeros((0, 0)),) * spare
    t_n = run.scenario.n_samples
    z_out = np.empty((t_n, p, s))
    f_out = np.empty((t_n, p, e))
    u_out = np.empty((t_n, p, n))
    c_out = np.empty((t_n, p), dtype=np.bool_)
    alive = run.valid.copy()
    v0 = run.scenario.v0_mps if run.barrier else 0.0
    with warnings.catch_warnings():  # first-class functions are still labelled experimental
        warnings.filterwarnings('ignore', message='First-class function type feature')
        _loop(mats_t, run.front, k, c, laws, blocks, params, states, run.barrier, v0, run.sub,
              run.h, run.steps, z_out, f_out, u_out, c_out, alive)
    return z_out, f_out, u_out, c_out, alive


@njit(error_model='numpy')
def _step_matrices(gen, h, cols):
    """[Phi | Gamma]^T of both modes for every group: expm(gen h), the first ``cols`` columns."""
    modes, groups, rows, width = gen.shape[:4]
    out = np.zeros((modes, groups, rows, cols, LANES))
    power = np.zeros((1, rows, width, LANES))
    work = np.zeros((6, rows, width, LANES))
    for mode in range(modes):
        for g in range(groups):
            expm_levels(gen[mode, g], h, 0, power, work)
            out[mode, g] = power[0, :, :cols, :]
    return out


@njit
def _loop(mats_t, front, k, c, laws, blocks, params, states, barrier, v0, sub, h, steps,
          z_out, f_out, u_out, c_out, alive):
    pad, e = k.shape
    n = e + 1
    s = 2 * n
    groups, rows, cols = mats_t.shape[1], mats_t.shape[2], mats_t.shape[3]
    x = np.zeros((pad, n))
    v = np.zeros((pad, n))
    delta = np.zeros((pad, e))
    ddelta = np.zeros((pad, e))
    extra = np.zeros((pad, e))
    mass = np.zeros((pad, n))
    zu = np.zeros((groups, rows, LANES))  # [state, mass forces] of each group, lane-innermost
    zn = np.zeros((groups, cols, LANES))
    contact = np.full(pad, barrier)
    cur = mats_t[1 if barrier else 0].copy()  # [Phi | Gamma]^T of each row's contact mode
    if barrier:
        zu[:, n:s - 1, :] = v0  # the front mass is stopped by the impact
    for step in range(steps):
        _unpack(zu, x, v, delta, ddelta, extra, mass)
        for j in range(len(laws)):
            a = blocks[j, 0]
            b = blocks[j, 1]
            laws[j](step * h, h, x[a:b], v[a:b], delta[a:b], ddelta[a:b], k[a:b], c[a:b],
                    params[j], states[j], extra[a:b], mass[a:b])
        _rows(mats_t, cur, zu, front, k, c, barrier, step, step % sub == 0, step // sub, x, v,
              delta, ddelta, extra, mass, contact, z_out, f_out, u_out, c_out, alive)
        if step == steps - 1:
            break
        for g in range(groups):
            mat_vec(cur[g].reshape(-1), zu[g].reshape(-1), zn[g].reshape(-1), rows, cols)
            zu[g, :s, :] = zn[g, :s, :]


@njit
def _unpack(zu, x, v, delta, ddelta, extra, mass):
    """Rows' masses and elements from the groups' states; the laws' outputs zeroed."""
    n = x.shape[1]
    for r in range(x.shape[0]):
        g, lane = r // LANES, r % LANES
        for i in range(n):
            x[r, i] = zu[g, i, lane]
            v[r, i] = zu[g, n + i, lane]
            mass[r, i] = 0.0
        for i in range(n - 1):
            delta[r, i] = x[r, i] - x[r, i + 1]
            ddelta[r, i] = v[r, i] - v[r, i + 1]
            extra[r, i] = 0.0


@njit
def _rows(mats_t, cur, zu, front, k, c, barrier, step, record, col, x, v, delta, ddelta,
          extra, mass, contact, z_out, f_out, u_out, c_out, alive):
    """Finish every row after the laws ran, lane-innermost.

    Contact switch, output sample, blow-up check, then the inputs of the exact advance (mass
    forces held over the substep).
    """
    e = k.shape[1]
    n = e + 1
    s = 2 * n
    if barrier:
        for r in range(k.shape[0]):
            if contact[r]:
                flip = (k[r, e - 1] * delta[r, e - 1] + c[r, e - 1] * ddelta[r, e - 1]
                        + extra[r, e - 1] + mass[r, n - 1] < 0)
            else:
                flip = x[r, n - 1] > 0
            if flip:
                _flip(r, mats_t, cur, zu, x, v, contact)
    if record:
        for r in range(z_out.shape[1]):
            for i in range(n):
                z_out[col, r, i] = x[r, i]
                z_out[col, r, n + i] = v[r, i]
                u_out[col, r, i] = mass[r, i]
            for i in range(e):
                f_out[col, r, i] = k[r, i] * delta[r, i] + c[r, i] * ddelta[r, i] + extra[r, i]
            c_out[col, r] = contact[r]
            if col % 20 == 0 and _blown_up(x[r], v[r]):
                # zeroed: it integrates harmlessly from here and is reported unstable
                alive[r] = False
                zu[r // LANES, :, r % LANES] = 0.0
                mass[r, :] = 0.0
                extra[r, :] = 0.0
    f = front[step]
    for g in range(zu.shape[0]):
        for i in range(n):
            for lane in range(LANES):
                r = g * LANES + lane
                u = mass[r, i]
                if i > 0:
                    u += extra[r, i - 1]
                if i < e:
                    u -= extra[r, i]
                else:
                    u += f
                zu[g, s + i, lane] = u


@njit
def _flip(r, mats_t, cur, zu, x, v, contact):
    """Switch the barrier contact of row r when it changes.

    Released when the last element (with the laws' forces) would pull the front mass, restored
    (the front mass stopped) when it is back.
    """
    n = x.shape[1]
    g, lane = r // LANES, r % LANES
    if not contact[r]:
        x[r, n - 1] = 0.0
        v[r, n - 1] = 0.0
        zu[g, n - 1, lane] = 0.0
        zu[g, 2 * n - 1, lane] = 0.0
    contact[r] = not contact[r]
    cur[g, :, :, lane] = mats_t[1 if contact[r] else 0, g, :, :, lane]


@njit
def _blown_up(x, v) -> bool:
    """Return True on a non-finite state or a displacement beyond stepping.BLOWUP_M (1 km)."""
    for i in range(x.shape[0]):
        if not (np.isfinite(x[i]) and np.isfinite(v[i])) or abs(x[i]) > 1.0e3:
            return True
    return False
