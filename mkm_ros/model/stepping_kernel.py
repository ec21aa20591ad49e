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

import os
import warnings
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from mkm_ros.errors import InputError
from mkm_ros.model import jit
from mkm_ros.model.jit import njit
from mkm_ros.model.lanes import LANES, expm_levels, mat_vec, padded
from mkm_ros.model.linalg import input_matrix
from mkm_ros.model.laws import LAW_SIGNATURE, compile_law, kernel_of


def _no_force(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out, mass_out):
    """Add nothing: the law that stands in for 'no laws' (the loop always gets a tuple)."""


_NO_LAW = compile_law(_no_force)


def run(run):
    """Integrate a prepared ``stepping.Run``.

    Returns row-first x, v (P, T, N), element forces (P, T, E), mass forces of the laws
    (P, T, N), contact (P, T) and alive (P,). With ``threads()`` > 1 the groups of rows are
    split into as many chunks, each integrated by its own call of the loop (which releases the
    GIL); rows never mix, so every row gets the bits of a serial run.
    """
    p, e = run.k.shape
    n = e + 1
    pad = -(-p // LANES) * LANES
    k = np.ones((pad, e))
    c = np.ones((pad, e))
    k[:p], c[:p] = run.k, run.c
    t_n = run.scenario.n_samples
    outs = (np.empty((p, t_n, n)), np.empty((p, t_n, n)), np.empty((p, t_n, e)),
            np.empty((p, t_n, n)), np.empty((p, t_n), dtype=np.bool_))
    alive = run.valid.copy()
    groups = pad // LANES
    chunks = min(threads(), groups)
    cuts = [LANES * (groups * i // chunks) for i in range(chunks + 1)]
    with warnings.catch_warnings():  # first-class functions are still labelled experimental
        warnings.filterwarnings('ignore', message='First-class function type feature')
        if chunks == 1:
            _chunk(run, k, c, outs, alive, 0, pad)
        else:
            futures = [_pool().submit(_chunk, run, k, c, outs, alive, a, b)
                       for a, b in zip(cuts[1:-1], cuts[2:])]
            _chunk(run, k, c, outs, alive, cuts[0], cuts[1])
            for f in futures:
                f.result()
    return outs + (alive,)


def threads() -> int:
    """Threads a stepping run may use: MKM_THREADS (default 1).

    Opt-in: on the 2-vCPU VM this was built on two independent compiled loops run together
    take 1.8x the time of one (the vCPUs share a core), so chunks cost more than they gain
    there (a diagnosis 3.9 s serial, 4.4 s on two threads, 2026-12-21).
    """
    wanted = os.environ.get('MKM_THREADS', '').strip()
    if not wanted:
        return 1
    if not wanted.isdigit() or int(wanted) < 1:
        raise InputError(f'MKM_THREADS: {wanted!r} is not a whole number of threads >= 1 '
                         '(unset it for one thread)')
    return int(wanted)


_POOL = []


def _pool() -> ThreadPoolExecutor:
    """Return the worker threads of the chunked runs (started on first use)."""
    if not _POOL:
        _POOL.append(ThreadPoolExecutor(max(1, threads() - 1), thread_name_prefix='stepping'))
    return _POOL[0]


def _chunk(run, k, c, outs, alive, r0, r1):
    """Integrate the padded rows r0..r1 (whole groups); writes their rows of outs and alive."""
    p, e = run.k.shape
    n = e + 1
    s = 2 * n
    q1 = min(r1, p)
    kc, cc = k[r0:r1], c[r0:r1]
    groups = (r1 - r0) // LANES
    # (mode, group, input q, output i, lane): [Phi | Gamma]^T in the layout mat_vec reads,
    # from expm of the transposed generators (expm(A^T) = expm(A)^T), group by group
    gen = np.zeros((2, groups, s + n, padded(s + n), LANES))
    for held in (False, True):
        a = input_matrix(run.m, kc, cc, held).reshape(groups, LANES, s + n, s + n)
        gen[int(held), :, :, :s + n, :] = a.transpose(0, 3, 2, 1)
    mats_t = _step_matrices(gen, run.h, padded(s))
    laws, blocks, params, states = [], [], [], []
    for law, (a, b), prm, st in zip(run.laws, run.blocks, run.params, run.states):
        lo, hi = max(a, r0), min(b, q1)
        if lo < hi:  # the law's rows in this chunk
            laws.append(_first_class(kernel_of(law)))
            blocks.append((lo - r0, hi - r0))
            params.append(prm[lo - a:hi - a])
            states.append(st[lo - a:hi - a])
    # padded with no-op laws to a multiple of 8, so that few loop specialisations (each a
    # compilation of its own) serve any number of laws
    spare = -len(laws) % 8 or (8 if not laws else 0)
    laws = tuple(laws) + (_first_class(_NO_LAW),) * spare
    blocks = np.array(blocks + [(0, 0)] * spare, dtype=np.int64)
    params = tuple(params) + (np.zeros((0, 0)),) * spare
    states = tuple(states) + (np.zeros((0, 0)),) * spare
    v0 = float(run.scenario.v0_mps) if run.barrier else 0.0
    _call_loop(mats_t, run.front, kc, cc, laws, blocks, params, states, bool(run.barrier), v0,
               int(run.sub), float(run.h), int(run.steps), *(o[r0:q1] for o in outs),
               alive[r0:q1])


_FIRST_CLASS: dict = {}


def _first_class(kernel):
    """Return a law kernel as a first-class function of LAW_SIGNATURE, made once per kernel."""
    out = _FIRST_CLASS.get(kernel)
    if out is None:
        out = _FIRST_CLASS[kernel] = jit.first_class(kernel, LAW_SIGNATURE)
    return out


_ENTRIES: dict = {}


def _call_loop(*args):
    """Call ``_loop``: its compiled entry point straight, once the loop is typed for such args.

    numba types a tuple of first-class functions in Python at every call (about a millisecond,
    with the GIL held); the key here (the law kernels themselves, every array's dtype, rank and
    C order, the scalars' types) decides the same signature in microseconds.
    """
    key = tuple(_kind(a) for a in args)
    entry = _ENTRIES.get(key)
    if entry is None:
        _loop(*args)
        compiled = _loop.overloads.get(tuple(jit.typeof(a) for a in args))
        if compiled is not None:
            _ENTRIES[key] = compiled.entry_point
        return
    entry(*args)


def _kind(arg):
    """Return what decides the numba type of an argument of ``_loop`` (kernels by identity)."""
    if isinstance(arg, np.ndarray):
        return arg.dtype.char, arg.ndim, arg.flags.c_contiguous
    if isinstance(arg, tuple):
        return tuple(_kind(a) if isinstance(a, np.ndarray) else id(a) for a in arg)
    return type(arg)


@njit(error_model='numpy', nogil=True)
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


@njit(nogil=True)
def _loop(mats_t, front, k, c, laws, blocks, params, states, barrier, v0, sub, h, steps,
          x_out, v_out, f_out, u_out, c_out, alive):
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
    # flat views of each group, made once: a reshape in the loop is a helper call each time
    cur_f, zu_f, zn_f = cur.reshape(groups, -1), zu.reshape(groups, -1), zn.reshape(groups, -1)
    for step in range(steps):
        _unpack(zu, x, v, delta, ddelta, extra, mass)
        for j in range(len(laws)):
            a = blocks[j, 0]
            b = blocks[j, 1]
            if a == b:  # the no-op laws that pad the tuple
                continue
            laws[j](step * h, h, x[a:b], v[a:b], delta[a:b], ddelta[a:b], k[a:b], c[a:b],
                    params[j], states[j], extra[a:b], mass[a:b])
        _rows(mats_t, cur, zu, front, k, c, barrier, step, step % sub == 0, step // sub, x, v,
              delta, ddelta, extra, mass, contact, x_out, v_out, f_out, u_out, c_out, alive)
        if step == steps - 1:
            break
        for g in range(groups):
            mat_vec(cur_f[g], zu_f[g], zn_f[g], rows, cols)
            for q in range(s * LANES):  # the new state; the mass forces follow in _rows
                zu_f[g, q] = zn_f[g, q]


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
          extra, mass, contact, x_out, v_out, f_out, u_out, c_out, alive):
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
        for r in range(x_out.shape[0]):  # the real rows (the last group may be padded)
            for i in range(n):
                x_out[r, col, i] = x[r, i]
                v_out[r, col, i] = v[r, i]
                u_out[r, col, i] = mass[r, i]
            for i in range(e):
                f_out[r, col, i] = k[r, i] * delta[r, i] + c[r, i] * ddelta[r, i] + extra[r, i]
            c_out[r, col] = contact[r]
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
