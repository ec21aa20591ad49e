"""The exact linear path: the Kelvin chain integrated without discretisation error.

Algorithm (``exact_kernel`` has the compiled version, this module its NumPy twin and the
front): reduced coordinates y = [delta, ddelta, 1] per parameter set, the centre of mass in
closed form, Phi(h / 2**j) of each contact mode, contact changes located by bisection on the
exact flow to 2**-10 of a step (see ``exact_kernel``'s docstring). The twin steps all sets at
once with NumPy and takes the rare contact changes one set at a time.
"""
from __future__ import annotations

import numpy as np

from mkm_ros.model import jit
from mkm_ros.model.chain import Chain
from mkm_ros.model.linalg import expm_batch
from mkm_ros.model.result import BodyResponse, SimResult
from mkm_ros.model.scenario import Scenario

BLOWUP_M = 1.0e3  # a displacement beyond this (m) means the integration went unstable
FRACTION_BITS = 10  # contact changes are located to 1/1024 of a step


def reduced_matrix(m: np.ndarray, k: np.ndarray, c: np.ndarray, force_n: float,
                   held: bool) -> np.ndarray:
    """Return A (P, S, S) of dy/dt = A y, y = [delta, ddelta, 1] (S = 2E + 1).

    ddelta' = G (k delta + c ddelta) + force_n / m_N on the last element, G = D M^-1 S
    tridiagonal. held: the front mass is held by the barrier (its inverse mass drops out).
    """
    p, e = k.shape
    inv = 1.0 / m
    inv_next = inv[1:].copy()
    if held:
        inv_next[-1] = 0.0
    g = np.zeros((e, e))
    idx = np.arange(e)
    g[idx, idx] = -(inv[:e] + inv_next)
    g[idx[1:], idx[:-1]] = inv[1:e]
    g[idx[:-1], idx[1:]] = inv_next[:-1]
    a = np.zeros((p, 2 * e + 1, 2 * e + 1))
    a[:, idx, e + idx] = 1.0
    a[:, e:2 * e, :e] = g * k[:, None, :]
    a[:, e:2 * e, e:2 * e] = g * c[:, None, :]
    if not held:
        a[:, 2 * e - 1, 2 * e] = force_n * inv[e]
    return a


def _powers(a: np.ndarray, h: float, levels: int) -> list[np.ndarray]:
    """[Phi(h / 2**j) for j = 0..levels] of the stack a (P, S, S), by squaring."""
    out = [expm_batch(a * (h / 2.0 ** levels))]
    for _ in range(levels):
        out.append(out[-1] @ out[-1])
    return out[::-1]


class _Lanes:
    """The per-set state of the NumPy twin: y, mode, centre-of-mass motion."""

    def __init__(self, chain: Chain, k, c, sc: Scenario):
        self.m, self.k, self.c = chain.m, k, c
        p, e = k.shape
        self.e, self.barrier = e, sc.kind == 'barrier'
        self.force_n = 0.0 if self.barrier else float(sc.force_N)
        self.h = sc.dt_s / int(sc.substeps)
        self.levels = FRACTION_BITS if self.barrier else 0
        modes = (False, True) if self.barrier else (False,)
        self.powers = {held: _powers(reduced_matrix(self.m, k, c, self.force_n, held), self.h,
                                     self.levels) for held in modes}
        self.w = np.cumsum(self.m[:e]) / self.m.sum()  # x_N = X_com - w . delta
        self.com = np.zeros((p, 4))  # [X at t0, V at t0, acceleration, t0] while free
        self.com[:, 2] = -self.force_n / self.m.sum()
        self.held = np.full(p, self.barrier)
        self.y = np.zeros((p, 2 * e + 1))
        self.y[:, -1] = 1.0
        if self.barrier:
            self.y[:, 2 * e - 1] = sc.v0_mps  # the front mass is stopped by the impact
        self.phi = self.powers[self.barrier][0].copy()  # Phi of each set's current mode

    def front(self, y, com, t):
        """Front mass position and velocity (free motion) of states y (P, S) at time t."""
        e = self.e
        dt = t - com[:, 3]
        x = com[:, 0] + com[:, 1] * dt + 0.5 * com[:, 2] * dt * dt - y[:, :e] @ self.w
        v = com[:, 1] + com[:, 2] * dt - y[:, e:2 * e] @ self.w
        return x, v

    def switching(self, y, rows, t):
        """Switching function of sets ``rows`` (negative once their mode must change)."""
        e = self.e
        push = self.k[rows, -1] * y[:, e - 1] + self.c[rows, -1] * y[:, 2 * e - 1]
        return np.where(self.held[rows], push, -self.front(y, self.com[rows], t)[0])

    def event(self, r: int, y0: np.ndarray, t0: float) -> np.ndarray:
        """Set r changes mode within the step from y0 (at t0): its state at t0 + h."""
        rows = np.array([r])
        mode = bool(self.held[r])
        unit = self.h / 2.0 ** self.levels
        y_try, q = y0[None, :], 0
        for j in range(1, self.levels + 1):
            y_new = y_try @ self.powers[mode][j][r].T
            if self.switching(y_new, rows, t0 + (q + 2 ** (self.levels - j)) * unit)[0] >= 0:
                y_try, q = y_new, q + 2 ** (self.levels - j)
        y_new = (y_try @ self.powers[mode][self.levels][r].T)[0]
        q += 1
        t = t0 + q * unit
        e = self.e
        if mode:  # released: the centre of mass moves on freely from here
            x = np.cumsum(y_new[:e][::-1])[::-1]
            v = np.cumsum(y_new[e:2 * e][::-1])[::-1]
            total = self.m.sum()
            self.com[r, :2] = (self.m[:e] @ x / total, self.m[:e] @ v / total)
            self.com[r, 3] = t
        else:  # back at the barrier: the front mass is stopped where it is
            x_front, v_front = self.front(y_new[None, :], self.com[rows], t)
            y_new[e - 1] += x_front[0]
            y_new[2 * e - 1] += v_front[0]
        self.held[r] = not mode
        self.phi[r] = self.powers[not mode][0][r]
        rest = 2 ** self.levels - q  # the rest of the step in the new mode, bit by bit
        for j in range(1, self.levels + 1):
            if (rest >> (self.levels - j)) & 1:
                y_new = self.powers[not mode][j][r] @ y_new
        return y_new


def simulate_exact_numpy(chain: Chain, k, c, sc: Scenario) -> SimResult:
    """Run the NumPy twin of the compiled exact path (k, c checked (P, E) arrays)."""
    lanes = _Lanes(chain, k, c, sc)
    p, e = k.shape
    sub = int(sc.substeps)
    steps = (sc.n_samples - 1) * sub + 1
    ys = np.empty((sc.n_samples, p, 2 * e + 1))
    held = np.empty((sc.n_samples, p), dtype=bool)
    coms = np.empty((sc.n_samples, p, 4))
    ys[0], held[0], coms[0] = lanes.y, lanes.held, lanes.com
    every = np.arange(p)
    for step in range(1, steps):
        y_new = np.matvec(lanes.phi, lanes.y)
        if lanes.barrier:
            for r in np.flatnonzero(lanes.switching(y_new, every, step * lanes.h) < 0):
                y_new[r] = lanes.event(r, lanes.y[r], (step - 1) * lanes.h)
        lanes.y = y_new
        if step % sub == 0:
            col = step // sub
            ys[col], held[col], coms[col] = lanes.y, lanes.held, lanes.com
    return _outputs(chain, k, c, sc, lanes, ys, held, coms)


def _outputs(chain, k, c, sc, lanes: _Lanes, ys, held, coms) -> SimResult:
    """x, v, a (P, T, N) from the recorded reduced states (T, P, S)."""
    e = k.shape[1]
    t = sc.t_s[:, None]
    dt = t - coms[..., 3]
    free = ~held
    x_front = np.where(free, coms[..., 0] + coms[..., 1] * dt + 0.5 * coms[..., 2] * dt * dt
                       - ys[..., :e] @ lanes.w, 0.0)
    v_front = np.where(free, coms[..., 1] + coms[..., 2] * dt - ys[..., e:2 * e] @ lanes.w, 0.0)
    x = np.concatenate([np.cumsum(ys[..., e - 1::-1], axis=-1)[..., ::-1], np.zeros(
        held.shape + (1,))], axis=-1) + x_front[..., None]
    v = np.concatenate([np.cumsum(ys[..., 2 * e - 1:e - 1:-1], axis=-1)[..., ::-1], np.zeros(
        held.shape + (1,))], axis=-1) + v_front[..., None]
    f = k[None] * ys[..., :e] + c[None] * ys[..., e:2 * e]
    a = np.zeros_like(x)
    a[..., :-1] -= f
    a[..., 1:] += f
    a[..., -1] = np.where(free, a[..., -1] - lanes.force_n, 0.0)
    a /= chain.m
    x, v, a = (np.moveaxis(arr, 0, 1) for arr in (x, v, a))
    with np.errstate(invalid='ignore'):
        stable = np.isfinite(x).all(axis=(1, 2)) & (np.abs(x).max(axis=(1, 2)) < BLOWUP_M)
    return SimResult(sc.t_s, x, v, a, np.ascontiguousarray(held.T), stable, chain, sc)


def simulate_exact(chain: Chain, k, c, sc: Scenario, outputs: str = 'all',
                   engine: int | None = None):
    """Run the exact linear path for checked (P, E) k and c: compiled when numba is there.

    outputs: 'all' (SimResult) or 'body' (BodyResponse, with mass ``engine``'s acceleration).
    """
    if not jit.compiled():
        res = simulate_exact_numpy(chain, k, c, sc)
        return res if outputs == 'all' else res.body(engine)
    from mkm_ros.model import exact_kernel
    barrier = sc.kind == 'barrier'
    sub = int(sc.substeps)
    steps = (sc.n_samples - 1) * sub + 1
    args = (chain.m, k, c, 0.0 if barrier else float(sc.force_N), barrier, float(sc.v0_mps),
            sc.dt_s / sub, steps, sub, sc.n_samples)
    if outputs == 'body':
        body, crush, contact, force, eng = exact_kernel.run(
            *args, full=False, engine=-1 if engine is None else int(engine))
        with np.errstate(invalid='ignore'):
            stable = (np.isfinite(body).all(axis=1) & np.isfinite(crush).all(axis=1)
                      & (np.abs(crush).max(axis=1) < BLOWUP_M))
        return BodyResponse(sc.t_s, body, crush, contact, stable, chain, sc, force, eng)
    x, v, a, contact = exact_kernel.run(*args)
    with np.errstate(invalid='ignore'):
        stable = np.isfinite(x).all(axis=(1, 2)) & (np.abs(x).max(axis=(1, 2)) < BLOWUP_M)
    return SimResult(sc.t_s, x, v, a, contact, stable, chain, sc)
