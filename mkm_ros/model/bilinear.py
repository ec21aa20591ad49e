"""Single-mass bilinear elasto-plastic barrier model: the simplest credible crash model.

The whole car (mass M, kg) hits a rigid barrier at v0 (m/s). After an optional contact delay
t0 (s; the data's t = 0 may be the trigger, not the first structural contact) one element
acts between the car and the barrier, with crush d (m, positive):

    loading   (d grows):         F = k d + c d'                 (Kelvin, stiffness k, N/m)
    unloading (from d_max):      F = ku (d - d_p) + c d',  ku = r k,  d_p = d_max (1 - 1/r)
    separated (F would pull):    F = 0, the car rebounds at constant speed

r = ku/k >= 1 is the unloading ratio: r = 1 is elastic (all crush recovered), large r is
nearly plastic (little recovered). This is the bilinear force-crush law of crash
reconstruction (Huang, "Vehicle Crash Mechanics", 2002, ch. 2-3: spring-mass models with
elasto-plastic unloading; Pawlus, Karimi, Robbersmyr 2011 on Kelvin-type single-mass models).
Each phase is a linear damped oscillator, solved in closed form (complex exponentials, any
damping); the phase changes (d' = 0, then F = 0) are found on the output grid and refined by
bisection, then safeguarded Newton steps (bisection where a step would leave the bracket).
Vectorised over P parameter sets; SAE X forward: the body acceleration -F/M is negative while
the barrier pushes the car back.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PARAMETERS = ('k', 'unloading_ratio', 'c', 't0')
UNITS = {'k': 'N/m', 'unloading_ratio': '', 'c': 'N*s/m', 't0': 's'}
_BISECTIONS = 10  # halvings of a root's grid bracket first (1 ms -> 1 us: one root left in it)
_NEWTON = 6  # then safeguarded Newton steps (quadratic: to rounding)


@dataclass
class BilinearResponse:
    """Responses of P parameter sets on t_s (T,).

    crush d_m (P, T) m (the body's travel since t = 0, as ACD deformation), velocity v_mps
    (P, T) of the car, force_N (P, T) of the element on the car (compressive positive),
    accel_mps2 = -force/M (P, T), and the phase times contact_s, max_crush_s, separation_s (P,)
    (inf when not reached).
    """

    t_s: np.ndarray
    d_m: np.ndarray
    v_mps: np.ndarray
    force_N: np.ndarray
    accel_mps2: np.ndarray
    contact_s: np.ndarray
    max_crush_s: np.ndarray
    separation_s: np.ndarray


class _Oscillator:
    """M y'' + c y' + kappa y = 0 from y(0) = y0, y'(0) = v0, closed form, per parameter set."""

    def __init__(self, mass: float, c, kappa, y0, v0):
        disc = c * c - 4.0 * mass * kappa
        # a critically damped set has a double root: nudge it, the response is continuous there
        tiny = 1e-9 * (c * c + 4.0 * mass * kappa)
        disc = np.where(np.abs(disc) < tiny, tiny, disc)
        root = np.sqrt(disc.astype(complex))
        self.l1 = (-c + root) / (2.0 * mass)
        self.l2 = (-c - root) / (2.0 * mass)
        self.a = (v0 - self.l2 * y0) / (self.l1 - self.l2)
        self.b = y0 - self.a

    def _terms(self, tau):
        """(l1, l2, a e^(l1 tau), b e^(l2 tau)) at times tau (P,) or (P, T) after the start."""
        tau = np.asarray(tau, float)
        shape = (-1,) + (1,) * (tau.ndim - 1)
        l1, l2 = self.l1.reshape(shape), self.l2.reshape(shape)
        a, b = self.a.reshape(shape), self.b.reshape(shape)
        return l1, l2, a * np.exp(l1 * tau), b * np.exp(l2 * tau)

    def state(self, tau):
        """(y, y') at times tau (P,) or (P, T) after the start."""
        l1, l2, e1, e2 = self._terms(tau)
        return (e1 + e2).real, (l1 * e1 + l2 * e2).real

    def derivatives(self, tau):
        """(y, y', y'') at times tau: a root's function and its slope."""
        l1, l2, e1, e2 = self._terms(tau)
        return (e1 + e2).real, (l1 * e1 + l2 * e2).real, (l1 * l1 * e1 + l2 * l2 * e2).real


def _first_root(func, slope, t_grid: np.ndarray) -> np.ndarray:
    """Return the first tau > 0 (P,) where func(tau) turns <= 0.

    func(tau (P, T)) -> (P, T); searched on the grid t_grid (T,), its bracket halved
    _BISECTIONS times (a stiff unloading can ring several times within one grid step: the
    halvings keep the sign change they follow, as bisection alone did), then refined by Newton
    steps with slope(tau (P, 1)) -> (func, its derivative), each kept inside the bracket (a
    halving where it would leave it); inf where func stays positive over the grid.
    """
    p = func(np.zeros((1, 1))).shape[0]
    grid = np.broadcast_to(t_grid[None, 1:], (p, t_grid.size - 1))
    vals = func(grid)
    hit = vals <= 0.0
    found = hit.any(axis=1)
    j = np.argmax(hit, axis=1)
    lo, hi = t_grid[j], t_grid[j + 1]  # vals[:, j] is at t_grid[j + 1]
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        neg = func(mid[:, None])[:, 0] <= 0.0
        hi = np.where(neg, mid, hi)
        lo = np.where(neg, lo, mid)
    x = hi.copy()
    for _ in range(_NEWTON):
        f, d = (arr[:, 0] for arr in slope(x[:, None]))
        neg = f <= 0.0
        hi = np.where(neg, x, hi)
        lo = np.where(neg, lo, x)
        with np.errstate(divide='ignore', invalid='ignore'):
            step = x - f / d
        x = np.where((step >= lo) & (step <= hi), step, 0.5 * (lo + hi))  # a root: stays
    return np.where(found, x, np.inf)


def simulate_bilinear(params, mass_kg: float, v0_mps: float, t_s) -> BilinearResponse:
    """Simulate P parameter sets (P, 4) = [k N/m, ku/k, c N*s/m, t0 s] (or (4,)) on t_s (T,)."""
    prm = np.atleast_2d(np.asarray(params, float))
    k, r, c, t0 = (prm[:, i] for i in range(4))
    t = np.asarray(t_s, float)
    horizon = t - t[0]
    m = float(mass_kg)
    load = _Oscillator(m, c, k, np.zeros_like(k), np.full_like(k, v0_mps))
    t1 = _first_root(lambda tau: load.state(tau)[1],  # d' = 0: the largest crush
                     lambda tau: load.derivatives(tau)[1:], horizon)
    d_max = load.state(np.where(np.isfinite(t1), t1, 0.0))[0]
    ku = r * k
    d_p = d_max * (1.0 - 1.0 / r)  # permanent crush
    unload = _Oscillator(m, c, ku, d_max - d_p, np.zeros_like(k))
    t2 = _first_root(lambda tau: _unload_force(unload, ku, c, tau),  # F = 0: separation
                     lambda tau: _unload_slope(unload, ku, c, tau), horizon)

    tau = t[None, :] - t0[:, None]
    unloads = np.isfinite(t1)
    sep = unloads & np.isfinite(t2)
    t1f = np.where(unloads, t1, 0.0)[:, None]  # finite stand-ins; the masks below decide
    t2f = np.where(sep, t2, 0.0)[:, None]
    in1 = (tau >= 0.0) & (tau < t1[:, None])
    tau2 = tau - t1f
    in2 = unloads[:, None] & (tau2 >= 0.0) & (tau2 < t2[:, None])
    in3 = sep[:, None] & (tau2 >= t2f)
    y1, v1 = load.state(np.clip(tau, 0.0, None))
    y2, v2 = unload.state(np.clip(tau2, 0.0, None))
    ys, vs = unload.state(t2f[:, 0])
    d = np.where(in1, y1, 0.0)
    d = np.where(in2, d_p[:, None] + y2, d)
    d = np.where(in3, (d_p + ys)[:, None] + vs[:, None] * (tau2 - t2f), d)
    vel = np.where(in1, v1, np.where(in2, v2, np.where(in3, vs[:, None], 0.0)))
    force = np.where(in1, k[:, None] * y1 + c[:, None] * v1, 0.0)
    force = np.where(in2, ku[:, None] * y2 + c[:, None] * v2, force)
    force = np.maximum(force, 0.0)
    before = tau < 0.0  # free flight at v0 until contact
    travel = np.where(before, v0_mps * (t[None, :] - t[0]), v0_mps * (t0 - t[0])[:, None] + d)
    v_car = np.where(before, v0_mps, vel)
    return BilinearResponse(t, travel, v_car, force, -force / m, t0,
                            t0 + t1, t0 + t1 + t2)


def _unload_force(osc: _Oscillator, ku, c, tau):
    y, v = osc.state(tau)
    shape = (-1,) + (1,) * (np.ndim(tau) - 1)
    return ku.reshape(shape) * y + c.reshape(shape) * v


def _unload_slope(osc: _Oscillator, ku, c, tau):
    """(F, F') of the unloading force at tau (P, 1)."""
    y, v, acc = osc.derivatives(tau)
    ku, c = ku[:, None], c[:, None]
    return ku * y + c * v, ku * v + c * acc
