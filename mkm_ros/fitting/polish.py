"""Local polish after the PSO: bounded least squares in the PSO's search space.

The paper's PSO settings (w 0.9, c1 = c2 = 2) lie outside the swarm's stability region, so
its best particle is near, not at, a minimum. ``least_squares_polish`` runs
scipy.optimize.least_squares (method 'trf', bounds = the search box) on the objective's
residual vector (|r| = error, ``fitting.objective``) from the swarm's best and a few other good,
distinct particles, in z = log10 for k and c (``fitting.space``). Its Jacobian is by forward
finite differences, all D perturbed parameter sets in ONE batch call of ``residuals`` (the
kernel simulates many sets per call; no Python loop over parameter sets). The steps are
accepted only where the cost falls, so the result is never worse than the swarm's best.
"""
from __future__ import annotations

import numbers
from dataclasses import dataclass
from typing import Callable

import numpy as np

from mkm_ros.errors import InputError
from mkm_ros.fitting.space import SearchSpace

METHODS = ('lsq', 'none')


@dataclass(frozen=True)
class PolishOptions:
    """Settings of the polish; validated on construction (``InputError`` on bad values).

    method: 'lsq' (bounded least squares) or 'none' (the paper-faithful PSO result as is).
    starts: start points, the swarm's best first, then the best personal bests that are
        ``min_distance`` (max-norm, as a fraction of each search range) from every start taken.
    max_iterations: residual evaluations per start (scipy's max_nfev; one Jacobian batch per
        accepted step on top).
    diff_step: finite-difference step, as a fraction of each search range (log10 decades for
        k and c): 1e-4 of 4 decades is a 0.09 % change. It moves a contact change by several
        times the kernel's event quantisation (1/1024 of a step), so the differences see the
        response move, and is far below the curvature scale (1e-3 and 1e-5 end within 1e-4
        m/s² of it on the bundled test).
    """

    method: str = 'lsq'
    starts: int = 4
    max_iterations: int = 60
    diff_step: float = 1e-4
    min_distance: float = 0.05

    def __post_init__(self):
        if self.method not in METHODS:
            raise InputError(f"polish.method: must be 'lsq' or 'none' (got {self.method!r})")
        for name in ('starts', 'max_iterations'):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, numbers.Integral) or val < 1:
                raise InputError(f'polish.{name}: must be an integer >= 1 (got {val!r})')
        for name in ('diff_step', 'min_distance'):
            val = getattr(self, name)
            if not (isinstance(val, numbers.Real) and 0.0 < val < 1.0):
                raise InputError(f'polish.{name}: must be in (0, 1) (got {val!r})')


@dataclass
class PolishResult:
    """Outcome of a polish (original space unless said otherwise).

    x, fun: best end point (D,) and its error (= |residual|, the objective's unit).
    residual: (N,) residual vector at x; jac: (N, D) its Jacobian with respect to the search
        space z (log10 for log dimensions; zero columns for fixed dimensions) at x.
    starts, start_funs: the start points (M, D) and their errors; ends, funs: where each start
        ended and its error. nfev: parameter sets evaluated in all; batches: calls of the
        residual function. message: scipy's message for the best start.
    """

    x: np.ndarray
    fun: float
    residual: np.ndarray
    jac: np.ndarray
    starts: np.ndarray
    start_funs: np.ndarray
    ends: np.ndarray
    funs: np.ndarray
    nfev: int
    batches: int
    message: str

    @property
    def gain(self) -> float:
        """Error of the best start minus the polished error (>= 0)."""
        return float(np.min(self.start_funs) - self.fun)


def pick_starts(population_x, population_fun, space: SearchSpace, count: int,
                min_distance: float = 0.05) -> np.ndarray:
    """Pick up to ``count`` start points (M, D) for the polish from a population.

    The best finite point comes first, then the next best that are at least ``min_distance``
    (fraction of each search range, max-norm) from all points taken.
    """
    x = np.atleast_2d(np.asarray(population_x, float))
    f = np.asarray(population_fun, float)
    order = [i for i in np.argsort(f, kind='stable') if np.isfinite(f[i])]
    if not order:
        raise InputError('polish: no start point with a finite error')
    rng = np.where(space.hi - space.lo > 0, space.hi - space.lo, 1.0)
    z = space.to_search(x) / rng
    chosen = [order[0]]
    for i in order[1:]:
        if len(chosen) == count:
            break
        if np.min(np.abs(z[chosen] - z[i]).max(axis=1)) >= min_distance:
            chosen.append(i)
    return x[chosen]


class _Batched:
    """The residual function of one start, counting evaluations and caching the last point.

    The cache lets scipy's jac call after an accepted step reuse its residual.
    """

    def __init__(self, residuals: Callable, space: SearchSpace, free: np.ndarray, z_full):
        self.residuals, self.space, self.free = residuals, space, free
        self.z_full = np.array(z_full, float)
        self.nfev = self.batches = 0
        self._last = (None, None)

    def full(self, zf: np.ndarray) -> np.ndarray:
        z = np.broadcast_to(self.z_full, zf.shape[:-1] + self.z_full.shape).copy()
        z[..., self.free] = zf
        return z

    def eval(self, zf: np.ndarray) -> np.ndarray:
        zf = np.atleast_2d(zf)
        r = np.asarray(self.residuals(self.space.to_original(self.full(zf))), float)
        self.nfev += zf.shape[0]
        self.batches += 1
        return r

    def fun(self, zf: np.ndarray) -> np.ndarray:
        if self._last[0] is not None and np.array_equal(self._last[0], zf):
            return self._last[1]
        r = self.eval(zf)[0]
        self._last = (zf.copy(), r)
        return r

    def jac(self, zf: np.ndarray, lo: np.ndarray, hi: np.ndarray, step: np.ndarray) -> np.ndarray:
        """Forward differences, stepping inwards at the upper bound; one batch of D sets."""
        r0 = self.fun(zf)
        h = np.where(zf + step <= hi, step, -step)
        rows = self.eval(zf[None, :] + np.diag(h))
        return (rows - r0[None, :]).T / h[None, :]


def least_squares_polish(residuals: Callable[[np.ndarray], np.ndarray], space: SearchSpace,
                         starts, options: PolishOptions = PolishOptions()) -> PolishResult:
    """Bounded least squares from each of ``starts`` (M, D), original space.

    residuals(X): X (P, D) parameter sets in the original space -> (P, N) finite residual
    vectors whose norm is the error (``Objective.residuals``; unstable sets must come back
    large and finite). Dimensions with lower == upper stay fixed.
    """
    from scipy.optimize import least_squares  # imported at the first polish: 0.7 s of start-up
    starts = np.atleast_2d(np.asarray(starts, float))
    lo_all, hi_all = space.lo, space.hi
    free = hi_all - lo_all > 0
    lo, hi = lo_all[free], hi_all[free]
    step = options.diff_step * (hi - lo)
    ends, funs, start_funs, results = [], [], [], []
    for x0 in starts:
        z0 = space.to_search(x0)
        f = _Batched(residuals, space, free, z0)
        start_funs.append(float(np.linalg.norm(f.fun(z0[free]))))
        if free.any():
            res = least_squares(f.fun, np.clip(z0[free], lo, hi),
                                jac=lambda zf: f.jac(zf, lo, hi, step), bounds=(lo, hi),
                                method='trf', x_scale='jac', max_nfev=options.max_iterations,
                                ftol=1e-10, xtol=1e-10, gtol=1e-10)
            zf, message = res.x, str(res.message)
        else:
            zf, message = z0[free], 'no free parameter'
        r = f.fun(zf)
        fun = float(np.linalg.norm(r))
        if fun > start_funs[-1]:  # trf never accepts a worse step; guard the bookkeeping anyway
            zf, r, fun = z0[free], f.fun(z0[free]), start_funs[-1]
        ends.append(space.to_original(f.full(zf[None])[0]))
        funs.append(fun)
        results.append((zf, r, message, f))
    best = int(np.argmin(funs))
    zf, r, message, f = results[best]
    jac = np.zeros((r.size, space.dim))
    if free.any():
        jac[:, free] = f.jac(zf, lo, hi, step)
    return PolishResult(x=ends[best], fun=funs[best], residual=r, jac=jac, starts=starts,
                        start_funs=np.array(start_funs), ends=np.array(ends),
                        funs=np.array(funs), nfev=sum(q[3].nfev for q in results),
                        batches=sum(q[3].batches for q in results), message=message)
