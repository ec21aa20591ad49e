"""The exact linear path: the Kelvin chain integrated without discretisation error.

The state-transition matrix of each contact mode is a matrix exponential; whole trajectories are
built by repeated squaring, and contact changes are located between samples by interpolating the
switching function.
"""
from __future__ import annotations

import numpy as np

from mkm_ros.model import jit
from mkm_ros.model.chain import Chain
from mkm_ros.model.linalg import expm_batch, hold_front, system_matrices
from mkm_ros.model.result import BodyResponse, SimResult
from mkm_ros.model.scenario import Scenario

BLOWUP_M = 1.0e3  # a displacement beyond this (m) means the integration went unstable
_MAX_EVENTS = 16   # contact changes followed per run; real pulses have one or two
_FRACTION_BITS = 10  # contact changes are located to 1/1024 of a step


def _augment_constant(a: np.ndarray, m: np.ndarray, front_force: float, held: bool) -> np.ndarray:
    """Append a constant-1 state so a constant front force is part of an autonomous system."""
    p, s, _ = a.shape
    n = s // 2
    aug = np.zeros((p, s + 1, s + 1))
    aug[:, :s, :s] = a
    if not held:
        aug[:, 2 * n - 1, s] = front_force / m[-1]
    return aug


def _binary_powers(a_small: np.ndarray) -> list[np.ndarray]:
    """[expm(a_small) ** (2 ** j) for j = 0.._FRACTION_BITS], by repeated squaring."""
    out = [expm_batch(a_small)]
    for _ in range(_FRACTION_BITS):
        out.append(out[-1] @ out[-1])
    return out


def _advance(powers: list[np.ndarray], rows: np.ndarray, q: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Advance states z (R, S) of particles ``rows`` by q / 2**_FRACTION_BITS grid steps each."""
    eye = np.eye(z.shape[1])
    for j in range(_FRACTION_BITS + 1):
        bit = ((q >> j) & 1).astype(bool)
        if bit.any():
            step = np.where(bit[:, None, None], powers[j][rows], eye)
            z = np.einsum('pij,pj->pi', step, z)
    return z


def _trajectory(phi: np.ndarray, z0: np.ndarray, length: int) -> np.ndarray:
    """States z_j = phi^j z0 for j < length, (P, S, length), by repeated squaring."""
    p, s = z0.shape
    out = np.empty((p, s, length))
    out[:, :, 0] = z0
    filled, power = 1, phi
    while filled < length:
        take = min(filled, length - filled)
        np.matmul(power, out[:, :, :take], out=out[:, :, filled:filled + take])
        filled += take
        if filled < length:
            power = power @ power
    return out


def _switch_value(z: np.ndarray, k_last, c_last, n: int, contact: bool) -> np.ndarray:
    """Switching function along a trajectory (P, S, L): leaving contact when it turns negative.

    In contact it is the push of the last element on the front mass (N); in free flight it is
    minus the front mass position (m), which turns negative when the front reaches the barrier.
    """
    if contact:
        return (k_last[:, None] * (z[:, n - 2] - z[:, n - 1])
                + c_last[:, None] * (z[:, 2 * n - 2] - z[:, 2 * n - 1]))
    return -z[:, n - 1]


def simulate_exact_numpy(chain: Chain, k, c, sc: Scenario) -> SimResult:
    """The exact linear path in NumPy (k, c checked (P, E) arrays)."""
    m = chain.m
    p, n = k.shape[0], chain.n_masses
    sub = int(sc.substeps)
    h = sc.dt_s / sub
    steps = (sc.n_samples - 1) * sub + 1
    a_free = system_matrices(m, k, c)
    barrier = sc.kind == 'barrier'
    f_front = 0.0 if barrier else -sc.force_N
    modes = {False: _augment_constant(a_free, m, f_front, held=False)}
    if barrier:
        modes[True] = _augment_constant(hold_front(a_free), m, 0.0, held=True)
    # powers[mode][j] = Phi(h * 2**(j - _FRACTION_BITS)): the grid step and its binary fractions
    powers = {mode: _binary_powers(mat * (h / 2 ** _FRACTION_BITS)) for mode, mat in modes.items()}
    phis = {mode: pw[-1] for mode, pw in powers.items()}

    s = 2 * n + 1
    z_all = np.empty((p, s, steps))
    in_contact = np.zeros((p, steps), dtype=bool)
    z_start = np.zeros((p, s))
    z_start[:, -1] = 1.0
    if barrier:
        z_start[:, n:2 * n - 1] = sc.v0_mps  # the front mass is stopped by the impact
    n_start = np.zeros(p, dtype=int)
    mode = np.full(p, barrier)
    active = np.ones(p, dtype=bool)
    k_last, c_last = k[:, -1], c[:, -1]

    for event in range(_MAX_EVENTS + 1):
        if not active.any():
            break
        for contact in (True, False):
            sel = np.flatnonzero(active & (mode == contact))
            if sel.size == 0:
                continue
            length = steps - int(n_start[sel].min())
            traj = _trajectory(phis[contact][sel], z_start[sel], length)
            remaining = steps - n_start[sel]
            j = np.arange(length)
            valid = j[None, :] < remaining[:, None]
            if barrier and event < _MAX_EVENTS:
                g = _switch_value(traj, k_last[sel], c_last[sel], n, contact)
                hit = (g < 0) & valid
                hit[:, 0] = False
                first = np.where(hit.any(axis=1), hit.argmax(axis=1), remaining)
            else:
                first = remaining
            # store each particle's segment up to (not including) its event sample
            qq, jj = np.nonzero(j[None, :] < first[:, None])
            rows, cols = sel[qq], n_start[sel[qq]] + jj
            z_all[rows, :, cols] = traj[qq, :, jj]
            in_contact[rows, cols] = contact
            ended = first >= remaining
            active[sel[ended]] = False
            go = np.flatnonzero(~ended)
            if go.size == 0:
                continue
            rows = sel[go]
            jj = first[go]
            z_prev = traj[go, :, jj - 1]
            g_prev = g[go, jj - 1]
            g_now = g[go, jj]
            theta = np.clip(g_prev / (g_prev - g_now), 0.0, 1.0)
            q = np.rint(theta * 2 ** _FRACTION_BITS).astype(np.int64)
            z_star = _advance(powers[contact], rows, q, z_prev)
            if contact is False:  # the front mass comes back to the barrier and is stopped again
                z_star[:, n - 1] = 0.0
                z_star[:, 2 * n - 1] = 0.0
            new_mode = not contact
            z_start[rows] = _advance(powers[new_mode], rows, 2 ** _FRACTION_BITS - q, z_star)
            n_start[rows] += jj
            mode[rows] = new_mode

    z_out = z_all[:, :, ::sub]
    contact_out = in_contact[:, ::sub]
    x = np.moveaxis(z_out[:, :n], 1, 2)
    v = np.moveaxis(z_out[:, n:2 * n], 1, 2)
    acc = np.moveaxis(np.matmul(modes[False][:, n:2 * n], z_out), 1, 2)
    if barrier:
        acc[..., -1] = np.where(contact_out, 0.0, acc[..., -1])
    stable = np.all(np.isfinite(z_out), axis=(1, 2)) & (np.abs(x).max(axis=(1, 2)) < BLOWUP_M)
    return SimResult(sc.t_s, x, v, acc, contact_out, stable, chain, sc)


def simulate_exact(chain: Chain, k, c, sc: Scenario, outputs: str = 'all'):
    """The exact linear path for checked (P, E) k and c: compiled when numba is there.
    outputs: 'all' (SimResult) or 'body' (BodyResponse)."""
    if not jit.compiled():
        res = simulate_exact_numpy(chain, k, c, sc)
        return res if outputs == 'all' else res.body()
    from mkm_ros.model import exact_kernel
    barrier = sc.kind == 'barrier'
    sub = int(sc.substeps)
    steps = (sc.n_samples - 1) * sub + 1
    args = (chain.m, k, c, 0.0 if barrier else float(sc.force_N), barrier, float(sc.v0_mps),
            sc.dt_s / sub, steps, sub, sc.n_samples)
    if outputs == 'body':
        body, crush, contact = exact_kernel.run(*args, full=False)
        with np.errstate(invalid='ignore'):
            stable = (np.isfinite(body).all(axis=1) & np.isfinite(crush).all(axis=1)
                      & (np.abs(crush).max(axis=1) < BLOWUP_M))
        return BodyResponse(sc.t_s, body, crush, contact, stable, chain, sc)
    x, v, a, contact = exact_kernel.run(*args)
    with np.errstate(invalid='ignore'):
        stable = np.isfinite(x).all(axis=(1, 2)) & (np.abs(x).max(axis=(1, 2)) < BLOWUP_M)
    return SimResult(sc.t_s, x, v, a, contact, stable, chain, sc)
