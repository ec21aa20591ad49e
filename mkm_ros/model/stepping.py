"""The stepping integrator: a linear chain plus element force laws, one substep at a time.

Exponential integrator: the linear chain is integrated exactly over each substep h (a matrix
exponential per parameter set and contact mode); the forces of the laws (``mkm_ros.model.laws``)
are evaluated at the start of the substep and held over it. Barrier contact is released when
the push of the last element (with the laws' forces) on the front mass would turn into a pull,
and restored when the front mass comes back to the barrier. Candidates that blow up are flagged
``stable = False`` and zeroed, never returned as NaN.

Two implementations of the same loop: ``stepping_kernel.run`` (numba, used when every law has a
kernel) and ``_run_numpy`` here (the reference, and the path for laws without a kernel).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from mkm_ros.errors import InputError
from mkm_ros.model import jit
from mkm_ros.model.chain import Chain
from mkm_ros.model.laws import as_law, kernel_of
from mkm_ros.model.linalg import checked_batch, step_matrices
from mkm_ros.model.result import SimResult
from mkm_ros.model.scenario import Scenario

BLOWUP_M = 1.0e3  # a displacement beyond this (m) means the integration went unstable
CHECK_EVERY = 20  # output samples between blow-up checks


class Run:
    """Everything one stepping run needs, prepared once (SI units, rows = parameter sets)."""

    def __init__(self, chain: Chain, k, c, scenario: Scenario, laws, law_params, blocks):
        self.k, self.c, self.valid = checked_batch(k, c, chain.n_elements)
        p, e = self.k.shape
        self.laws = [as_law(law) for law in laws]
        self.blocks = np.array([(0, p)] * len(laws) if blocks is None else list(blocks),
                               dtype=np.int64).reshape(-1, 2)
        self.params = [np.ascontiguousarray(np.atleast_2d(np.asarray(q, dtype=float)))
                       for q in law_params]
        if len(self.params) != len(self.laws) or len(self.blocks) != len(self.laws):
            raise InputError(f'law_params: {len(self.params)} parameter arrays and '
                             f'{len(self.blocks)} row blocks for {len(self.laws)} laws')
        for (a, b), prm in zip(self.blocks, self.params):
            if not 0 <= a <= b <= p or prm.shape[0] != b - a:
                raise InputError(f'law_params: a block of rows {a}..{b} of {p} with '
                                 f'{prm.shape[0]} parameter rows')
        self.states = [np.ascontiguousarray(law.init_state(self.k[a:b], self.c[a:b], prm),
                                            dtype=float)
                       for law, (a, b), prm in zip(self.laws, self.blocks, self.params)]
        self.chain, self.scenario = chain, scenario
        self.m = chain.m
        self.sub = int(scenario.substeps)
        self.h = scenario.dt_s / self.sub
        self.steps = (scenario.n_samples - 1) * self.sub + 1
        self.barrier = scenario.kind == 'barrier'
        self.front = np.ascontiguousarray(scenario.front_force(np.arange(self.steps) * self.h))

    def step_matrices(self) -> np.ndarray:
        """[Phi | Gamma] of the free and the contact mode, (2, P, 2N, 3N)."""
        modes = (False, True) if self.barrier else (False,)
        mats = [step_matrices(self.m, self.k, self.c, self.h, held) for held in modes]
        return np.ascontiguousarray(np.stack(mats if self.barrier else mats * 2))

    @property
    def compiled(self) -> bool:
        return jit.compiled() and all(kernel_of(law) is not None for law in self.laws)


def simulate_stepping(chain: Chain, k, c, scenario: Scenario, laws: Sequence = (),
                      law_params: Sequence = (), blocks=None) -> SimResult:
    """Exponential integrator for chains with extra element laws (``simulate(laws=...)``).

    k: stiffness, N/m, (P, E) or (E,); c: damping, N·s/m, same shape. laws: element force laws
    (``mkm_ros.model.laws.ElementLaw``, or laws of the first protocol), law_params[j] their
    parameters. blocks: optional (start, stop) row range per law: law j acts on those rows only
    (the parameter sets of several candidate models in one batch); law_params[j] then has
    stop - start rows. Laws that add stiffness or damping must keep h·sqrt(extra stiffness / m)
    small (the diagnosis laws carry such a limit). Units and signs as in the core.
    """
    run = Run(chain, k, c, scenario, laws, law_params, blocks)
    if run.compiled:
        from mkm_ros.model import stepping_kernel
        outs = stepping_kernel.run(run)
    else:
        outs = _row_first(run, *_run_numpy(run))
    return _result(run, *outs)


def _run_numpy(run: Run):
    """Run the reference loop.

    Returns time-first z (T, P, 2N), element forces (T, P, E), mass forces of the laws
    (T, P, N), contact (T, P) and alive (P,).
    """
    k, c = run.k, run.c
    p, e = k.shape
    n = e + 1
    s = 2 * n
    t_n = run.scenario.n_samples
    zu = np.zeros((p, s + n))  # [state, mass forces held over the substep]
    z = zu[:, :s]
    contact = np.full(p, run.barrier)
    if run.barrier:
        z[:, n:s - 1] = run.scenario.v0_mps  # the front mass is stopped by the impact
    z_out = np.empty((t_n, p, s))
    f_out = np.empty((t_n, p, e))
    u_out = np.zeros((t_n, p, n))
    c_out = np.zeros((t_n, p), dtype=bool)
    alive = run.valid.copy()
    extra = np.zeros((p, e))
    mass = np.zeros((p, n))
    mats = run.step_matrices()
    current = mats[int(run.barrier)].copy()  # [Phi | Gamma] of each row's contact mode
    with np.errstate(all='ignore'):  # a blowing-up candidate is flagged below, not warned about
        for step in range(run.steps):
            delta = z[:, :n - 1] - z[:, 1:n]
            ddelta = z[:, n:s - 1] - z[:, n + 1:]
            extra[:] = 0.0
            mass[:] = 0.0
            for law, prm, st, (a, b) in zip(run.laws, run.params, run.states, run.blocks):
                law.force(step * run.h, run.h, z[a:b, :n], z[a:b, n:], delta[a:b], ddelta[a:b],
                          k[a:b], c[a:b], prm, st, extra[a:b], mass[a:b])
            if run.barrier:
                # in contact: released when the last element would pull the front mass;
                # free: stopped again when the front mass is back at the barrier
                push = k[:, -1] * delta[:, -1] + c[:, -1] * ddelta[:, -1] + extra[:, -1]
                flip = np.where(contact, push + mass[:, -1] < 0, z[:, n - 1] > 0)
                if flip.any():
                    back = flip & ~contact
                    z[back, n - 1] = 0.0
                    z[back, s - 1] = 0.0
                    contact ^= flip
                    current[flip] = mats[contact[flip].astype(np.intp), np.flatnonzero(flip)]
            if step % run.sub == 0:
                col = step // run.sub
                z_out[col] = z
                f_out[col] = k * delta + c * ddelta + extra
                u_out[col] = mass
                c_out[col] = contact
                if col % CHECK_EVERY == 0:
                    bad = ~np.isfinite(z).all(axis=1) | (np.abs(z[:, :n]).max(axis=1) > BLOWUP_M)
                    alive &= ~bad
                    zu[bad] = 0.0
            if step == run.steps - 1:
                break
            zu[:, s:] = mass
            zu[:, s:-1] -= extra
            zu[:, s + 1:] += extra
            zu[:, -1] += run.front[step]
            z[:] = np.matvec(current, zu)
    return z_out, f_out, u_out, c_out, alive


def _row_first(run: Run, z_out, f_out, u_out, c_out, alive):
    """Time-first outputs of the reference loop -> the kernel's row-first x, v, f, u, c, alive."""
    n = run.chain.n_masses
    z = np.moveaxis(z_out, 0, 1)  # (P, T, S)
    return (z[..., :n].copy(), z[..., n:].copy(), np.ascontiguousarray(np.moveaxis(f_out, 0, 1)),
            np.moveaxis(u_out, 0, 1).copy(), np.ascontiguousarray(c_out.T), alive)


def _result(run: Run, x, v, f_out, acc, c_out, alive) -> SimResult:
    """Row-first outputs of a loop -> SimResult (P, T, ...), accelerations from the forces.

    x, v (P, T, N), element forces f_out (P, T, E), contact c_out (P, T) as the loops record
    them; acc (P, T, N) the laws' mass forces, made the accelerations in place (from the forces,
    so the laws are included exactly).
    """
    # a set that went unstable holds inf / nan forces: it is marked dead below, not a warning
    with np.errstate(invalid='ignore', over='ignore'):
        acc[..., :-1] -= f_out
        acc[..., 1:] += f_out
        acc[..., -1] += run.scenario.front_force(run.scenario.t_s)[None, :]
        acc /= run.m
        if run.barrier:
            acc[..., -1] = np.where(c_out, 0.0, acc[..., -1])
        alive = alive & (np.isfinite(x).all(axis=(1, 2)) & np.isfinite(acc).all(axis=(1, 2))
                         & (np.abs(x).max(axis=(1, 2)) < BLOWUP_M))
    for arr in (x, v, acc):
        arr[~alive] = 0.0
    return SimResult(run.scenario.t_s, x, v, acc, c_out, alive, run.chain, run.scenario,
                     element_force=f_out)
