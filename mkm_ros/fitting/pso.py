"""Global-best particle swarm optimisation (PSO) inside a box, with log-space dimensions.

Update rule (inertia form), per particle and dimension, in the *search space*:

    v <- w*v + c1*r1*(pbest - z) + c2*r2*(gbest - z),   r1, r2 ~ U[0, 1)
    v <- clip(v, -vmax, vmax);   z <- z + v

The search space is log10(x) for dimensions flagged in ``PsoOptions.log_space`` (stiffnesses and
damping coefficients spanning decades) and x itself otherwise (``fitting.space.SearchSpace``, the
one mapping shared with the polish); the objective always sees x in the original space, in
whatever units the caller uses (SI for the crash model).

``Swarm`` is the stepwise form (``ask`` the candidates, evaluate them anywhere, ``tell`` the
errors), so remote simulators can evaluate a swarm asynchronously; ``pso_minimize`` is a loop
over it.
"""
from __future__ import annotations

import dataclasses
import numbers
from typing import Callable, Sequence

import numpy as np

from mkm_ros.errors import InputError
from mkm_ros.fitting.space import ON_BOUND_FRACTION, SearchSpace

# Clerc & Kennedy (2002) constriction chi = 0.7298 for phi = 4.1, written in inertia form.
CONSTRICTION_INERTIA = 0.7298
CONSTRICTION_C = 1.49618
BOUNDARIES = ('clip', 'reflect')


def _show(value) -> str:
    return repr(value) if isinstance(value, str) else str(value)


def _integer(name: str, value, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InputError(f'pso.{name}: must be an integer (got {_show(value)})')
    if value < minimum:
        raise InputError(f'pso.{name}: must be >= {minimum} (got {value})')


def _nonnegative(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(value) \
            or value < 0:
        raise InputError(f'pso.{name}: must be a finite number >= 0 (got {_show(value)})')


@dataclasses.dataclass(frozen=True)
class PsoOptions:
    """Settings of the global-best PSO; validated on construction (``InputError`` on bad values).

    Defaults and why:
      particles=40, iterations=80, inertia=0.9 -- the paper's Np, Ni and iw.
      c1=c2=2.0 -- the paper gives none; 2.0/2.0 is the classic Kennedy-Eberhart choice. Together
        with w=0.9 this lies outside the PSO stability region (c1+c2 = 4 > 2(1+w) = 3.8), so the
        swarm does not contract on its own: velocity clamping keeps it bounded and it keeps
        exploring around the best point rather than converging tightly. Use ``constriction=True``
        or ``inertia_end`` (e.g. 0.4, Shi-Eberhart) for a swarm that settles.
      velocity_limit=0.5 -- max |v| per dimension as a fraction of that dimension's search range;
        a particle can cross half the box in one step.
      seed=1 -- every random draw comes from ``np.random.default_rng(seed)``; None = fresh entropy.
      constriction=False -- True replaces inertia, c1, c2 with w=0.7298, c1=c2=1.49618.
      inertia_end=None -- a number makes w fall linearly from ``inertia`` (first move) to
        ``inertia_end`` (last move).
      boundary='clip' -- a particle leaving the box is put on the bound and that velocity
        component is zeroed, so the next step is driven by pbest/gbest instead of pushing it out
        again (particles do not stick to the walls). 'reflect' mirrors the position back into the
        box and reverses the velocity component; its particles rarely land exactly on a wall, so
        a minimum on a bound is approached more slowly and ``on_bound`` may miss it.
      log_space=None -- per-dimension flags for log10 search (None: all linear). Callers fitting
        the chain pass True for stiffnesses k and damping coefficients c.
    """

    particles: int = 40
    iterations: int = 80
    inertia: float = 0.9
    c1: float = 2.0
    c2: float = 2.0
    velocity_limit: float = 0.5
    seed: int | None = 1
    constriction: bool = False
    inertia_end: float | None = None
    boundary: str = 'clip'
    log_space: Sequence[bool] | None = None

    def __post_init__(self):
        _integer('particles', self.particles, 1)
        _integer('iterations', self.iterations, 1)
        for name in ('inertia', 'c1', 'c2'):
            _nonnegative(name, getattr(self, name))
        if self.inertia_end is not None:
            _nonnegative('inertia_end', self.inertia_end)
        v = self.velocity_limit
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not 0 < v <= 1:
            raise InputError(f'pso.velocity_limit: must be in (0, 1] (got {_show(v)})')
        if self.seed is not None:
            _integer('seed', self.seed, 0)
        if not isinstance(self.constriction, (bool, np.bool_)):
            raise InputError('pso.constriction: must be true or false '
                             f'(got {_show(self.constriction)})')
        if self.constriction and self.inertia_end is not None:
            raise InputError('pso.inertia_end: cannot be combined with constriction '
                             f'(constriction fixes w = {CONSTRICTION_INERTIA})')
        if self.boundary not in BOUNDARIES:
            raise InputError("pso.boundary: must be 'clip' or 'reflect' "
                             f'(got {_show(self.boundary)})')
        if self.log_space is not None:
            mask = np.asarray(self.log_space)
            if mask.ndim != 1 or not (mask.dtype == bool or (mask.dtype.kind in 'iu'
                                                             and np.isin(mask, (0, 1)).all())):
                raise InputError(f'pso.log_space: must be a list of true/false flags '
                                 f'(got {_show(self.log_space)})')
            object.__setattr__(self, 'log_space', tuple(bool(b) for b in mask))

    def coefficients(self, move: int) -> tuple[float, float, float]:
        """(w, c1, c2) used for move ``move`` (0 = the move after the initial swarm)."""
        if self.constriction:
            return CONSTRICTION_INERTIA, CONSTRICTION_C, CONSTRICTION_C
        if self.inertia_end is None:
            return self.inertia, self.c1, self.c2
        frac = move / (self.iterations - 1) if self.iterations > 1 else 0.0
        return self.inertia + (self.inertia_end - self.inertia) * frac, self.c1, self.c2

    def inertia_schedule(self) -> np.ndarray:
        """Effective inertia w of each of the ``iterations`` moves, shape (iterations,)."""
        return np.array([self.coefficients(t)[0] for t in range(self.iterations)])


@dataclasses.dataclass
class PsoResult:
    """Outcome of a PSO run, shaped like scipy's ``OptimizeResult``.

    x: best candidate (original space, exactly as it was evaluated), shape (D,).
    fun: its error (+inf if no candidate was finite).
    nit: moves performed (the initial swarm is iteration 0).
    nfev: candidates evaluated, particles * (nit + 1).
    history: best error after each iteration, shape (nit + 1,); non-increasing.
    history_x: best x after each iteration, shape (nit + 1, D).
    message: why the run ended.
    on_bound: names (or indices, without names) of dimensions whose best x is within 0.1 % of the
        search range from a bound -- the box may be cutting off the optimum.
    success: True when a finite error was found.
    population_x, population_fun: every particle's personal best (P, D) and its error (P,), the
        other good points the polish may start from.
    """

    x: np.ndarray
    fun: float
    nit: int
    nfev: int
    history: np.ndarray
    history_x: np.ndarray
    message: str
    on_bound: list
    success: bool
    population_x: np.ndarray | None = None
    population_fun: np.ndarray | None = None


def _check_bounds(lower, upper, names, log_space):
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    if lower.ndim != 1 or lower.size == 0:
        raise InputError(f'pso.lower: must be a non-empty 1-D array (got shape {lower.shape})')
    if upper.shape != lower.shape:
        raise InputError(f'pso.upper: shape {upper.shape} does not match pso.lower {lower.shape}')
    dim = lower.size
    if names is not None:
        names = [str(n) for n in names]
        if len(names) != dim:
            raise InputError(f'pso.names: expected {dim} names (got {len(names)})')
    labels = names if names is not None else [f'x[{i}]' for i in range(dim)]
    if log_space is None:
        log = np.zeros(dim, dtype=bool)
    elif len(log_space) != dim:
        raise InputError(f'pso.log_space: expected {dim} flags (got {len(log_space)})')
    else:
        log = np.array(log_space, dtype=bool)
    for i in range(dim):
        lo, hi = lower[i], upper[i]
        if not (np.isfinite(lo) and np.isfinite(hi)):
            raise InputError(f'{labels[i]}: bounds must be finite (got [{lo:g}, {hi:g}])')
        if lo > hi:
            raise InputError(f'{labels[i]}: lower bound {lo:g} > upper bound {hi:g}')
        if log[i] and lo <= 0:
            raise InputError(f'{labels[i]}: log-space search needs lower bound > 0 (got {lo:g})')
    return lower, upper, names, labels, log


class Swarm:
    """Stepwise global-best PSO.

    ``ask()`` the swarm, evaluate it, ``tell(errors)``; repeat until ``done`` (initial swarm +
    ``options.iterations`` moves), then ``result()``.

    lower, upper: box bounds per dimension, original space (any units; SI for the crash model).
    names: optional labels for messages and ``on_bound``.
    x0: optional (M, D) warm-start points (original space, inside the box, M <= particles) that
        replace the first M particles of the initial swarm; the random draws are unchanged, so
        the other particles are the same as without x0.
    Random draw order (fixed, for reproducibility): initial positions (P, D), initial
    velocities (P, D), then r1 (P, D) and r2 (P, D) per move.
    """

    def __init__(self, lower, upper, options: PsoOptions = PsoOptions(), *,
                 names: Sequence[str] | None = None, x0=None):
        self.options = options
        self._lower, self._upper, self._names, self._labels, log = _check_bounds(
            lower, upper, names, options.log_space)
        self.space = SearchSpace(self._lower, self._upper, log)
        self._lo = self.space.lo
        self._hi = self.space.hi
        self._range = self._hi - self._lo
        self._vmax = options.velocity_limit * self._range
        n, dim = options.particles, self._lower.size
        self._rng = np.random.default_rng(options.seed)
        self._z = self._lo + self._range * self._rng.random((n, dim))
        self._v = self._vmax * (2.0 * self._rng.random((n, dim)) - 1.0)
        self._x = self.space.to_original(self._z)
        if x0 is not None:
            x0 = self._check_x0(x0)
            self._x[:len(x0)] = x0  # evaluate the warm start exactly, not a log round trip of it
            self._z[:len(x0)] = self.space.to_search(x0)
        self._evaluated = 0  # swarms evaluated so far (iteration 0 is the initial swarm)
        self._errors = None
        self._history = np.empty(options.iterations + 1)
        self._history_x = np.empty((options.iterations + 1, dim))

    def _check_x0(self, x0) -> np.ndarray:
        x0 = np.array(x0, dtype=float, ndmin=2)
        n, dim = self.options.particles, self._lower.size
        if x0.ndim != 2 or x0.shape[1] != dim or not 1 <= x0.shape[0] <= n:
            raise InputError(f'pso.x0: expected shape (M, {dim}) with 1 <= M <= {n} '
                             f'(got {x0.shape})')
        bad = ~np.isfinite(x0) | (x0 < self._lower) | (x0 > self._upper)
        if bad.any():
            r, i = np.argwhere(bad)[0]
            raise InputError(f'pso.x0[{r}] {self._labels[i]}: {x0[r, i]:g} is outside bounds '
                             f'[{self._lower[i]:g}, {self._upper[i]:g}]')
        return x0

    # -- ask / tell ------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self._evaluated == self.options.iterations + 1

    @property
    def iteration(self) -> int:
        """Index of the last evaluated iteration, 0 = initial swarm; -1 before the first tell."""
        return self._evaluated - 1

    def ask(self) -> np.ndarray:
        """Candidates to evaluate now, (particles, D), original space (a copy)."""
        if self.done:
            raise RuntimeError('Swarm.ask: all iterations have been evaluated')
        return self._x.copy()

    def tell(self, errors) -> None:
        """Record the errors of the candidates from ``ask()`` (+inf/nan = rejected), then move."""
        if self.done:
            raise RuntimeError('Swarm.tell: all iterations have been evaluated')
        e = np.asarray(errors, dtype=float)
        if e.shape != (self.options.particles,):
            raise ValueError(f'pso objective: expected {self.options.particles} errors, '
                             f'got shape {e.shape}')
        # any non-finite error (nan, -inf too) is a rejection and can never beat a finite one
        e = np.where(np.isfinite(e), e, np.inf)
        if self._evaluated == 0:
            self._pz, self._px, self._pf = self._z.copy(), self._x.copy(), e.copy()
            g = int(np.argmin(e))
            self._gz, self._gx, self._gf = self._z[g].copy(), self._x[g].copy(), e[g]
        else:
            better = e < self._pf
            self._pz[better], self._px[better], self._pf[better] = \
                self._z[better], self._x[better], e[better]
            i = int(np.argmin(self._pf))
            if self._pf[i] < self._gf:  # strict: ties keep the earlier best
                self._gz, self._gx, self._gf = self._pz[i].copy(), self._px[i].copy(), self._pf[i]
        self._errors = e
        self._history[self._evaluated] = self._gf
        self._history_x[self._evaluated] = self._gx
        self._evaluated += 1
        if not self.done:
            self._move(self._evaluated - 1)

    def _move(self, move: int) -> None:
        w, c1, c2 = self.options.coefficients(move)
        shape = self._z.shape
        r1 = self._rng.random(shape)
        r2 = self._rng.random(shape)
        v = w * self._v + c1 * r1 * (self._pz - self._z) + c2 * r2 * (self._gz - self._z)
        np.clip(v, -self._vmax, self._vmax, out=v)
        z = self._z + v
        low, high = z <= self._lo, z >= self._hi  # on a wall counts: no velocity into it
        out = low | high
        if self.options.boundary == 'reflect':
            z = np.where(low, 2.0 * self._lo - z, np.where(high, 2.0 * self._hi - z, z))
            v[out] = -v[out]
        else:
            v[out] = 0.0
        # |v| <= range, so one mirror lands inside; the clip only absorbs rounding
        self._z = np.clip(z, self._lo, self._hi)
        self._v = v
        self._x = self.space.to_original(self._z)

    # -- state -----------------------------------------------------------------------------
    @property
    def best_x(self) -> np.ndarray:
        return self._gx.copy()

    @property
    def best_fun(self) -> float:
        return float(self._gf)

    @property
    def last_errors(self) -> np.ndarray:
        """Errors of the last told swarm after sanitising (non-finite -> +inf)."""
        return self._errors.copy()

    @property
    def positions(self) -> np.ndarray:
        """Current particle positions in the search space (log10 for log dims), (P, D)."""
        return self._z.copy()

    @property
    def velocities(self) -> np.ndarray:
        """Current particle velocities in the search space, (P, D)."""
        return self._v.copy()

    def result(self, message: str | None = None) -> PsoResult:
        """Summary of the iterations evaluated so far."""
        k = self._evaluated
        if k == 0:
            raise RuntimeError('Swarm.result: no swarm has been evaluated yet')
        if message is None:
            message = ('maximum number of iterations reached' if self.done
                       else f'stopped after iteration {k - 1} of {self.options.iterations}')
        finite = bool(np.isfinite(self._gf))
        if not finite:
            message += '; no candidate had a finite error'
        tol = ON_BOUND_FRACTION * self._range
        near = (self._range > 0) & ((self._gz - self._lo <= tol) | (self._hi - self._gz <= tol))
        idx = np.flatnonzero(near)
        pop_x = self._px.copy()
        pop_f = self._pf.copy()
        on_bound = [self._names[i] if self._names is not None else int(i) for i in idx]
        return PsoResult(x=self._gx.copy(), fun=float(self._gf), nit=k - 1,
                         nfev=k * self.options.particles, history=self._history[:k].copy(),
                         history_x=self._history_x[:k].copy(), message=message,
                         on_bound=on_bound, success=finite, population_x=pop_x,
                         population_fun=pop_f)


def pso_minimize(objective: Callable[[np.ndarray], np.ndarray], lower, upper,
                 options: PsoOptions = PsoOptions(), *, names: Sequence[str] | None = None,
                 x0=None, callback: Callable | None = None) -> PsoResult:
    """Minimise ``objective`` over the box [lower, upper] with global-best PSO.

    objective(X): X is (particles, D) candidates in the original space; returns (particles,)
        errors, +inf or nan for rejected/unstable candidates. Called once per iteration.
    callback(iteration, best_x, best_fun, positions, errors): after every iteration, including
        the initial swarm (iteration 0); positions are the candidates just evaluated (original
        space), errors their sanitised errors. Returning True stops the run.
    See ``Swarm`` for lower, upper, names, x0 and ``PsoOptions`` for the settings.
    """
    swarm = Swarm(lower, upper, options, names=names, x0=x0)
    while not swarm.done:
        candidates = swarm.ask()
        swarm.tell(objective(candidates))
        if callback is not None and callback(swarm.iteration, swarm.best_x, swarm.best_fun,
                                             candidates, swarm.last_errors):
            return swarm.result(f'stopped by callback at iteration {swarm.iteration}')
    return swarm.result()
