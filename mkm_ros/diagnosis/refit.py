"""Refits of many extended models at once: Levenberg-Marquardt in batch, from many starts.

Every model (the linear chain, each candidate effect, pairs) is refitted from a few starts
chosen from physics and the data (the linear reference with the effect off and at its probes,
a uniform chain of the data's equivalent stiffness, the anchor's chain, an effect's own chain).
The forward-difference Jacobians of ALL
starts that need one are simulated in one batch run, then LM_LAMBDAS trial steps of every
active start in a second; a step is kept only if the objective (``problem.score``) falls, so
no start ends worse than it began. Between fresh Jacobians (every REFRESH iterations, and after
a rejected step) an accepted step updates the Jacobian by Broyden's rank-one formula, which
costs no simulation. After PRUNE[j][0] iterations only the PRUNE[j][1] best starts of each
model go on (successive halving); a start whose damping has grown beyond MAX_DAMPING has
converged. This is the diagnosis' own batched form of ``fitting``'s polish:
scipy's least_squares runs one start at a time, which here would be one stepping run per
Jacobian per start instead of one per iteration for all of them.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Callable

import numpy as np

from mkm_ros.diagnosis.model import simulate_models
from mkm_ros.fitting.identify import Identifiability, identify, signal_blocks
from mkm_ros.fitting.pso import PsoOptions, Swarm
from mkm_ros.fitting.space import SearchSpace

ITERATIONS = 24
PRUNE = ((2, 3), (5, 1))
REFRESH = 4  # iterations between finite-difference Jacobians (Broyden updates in between)
MAX_DAMPING = 1e6
LAMBDAS = (1e-2, 1e-1, 1.0, 10.0)  # trial dampings per iteration, times the current one
DIFF_STEP = 1e-3  # forward-difference step, fraction of each search range
SWARM = 16  # particles of the local swarm of each model before its LM ...
SWARM_ITERATIONS = 12  # ... and its moves (Clerc-Kennedy constriction: a swarm that settles)
SPREAD = 0.3  # decades (k, c) or fraction of the range (others) of the scatter around a start


@dataclass
class Start:
    """One LM start: model index, search-space point z, objective, residual, damping."""

    model: int
    z: np.ndarray
    cost: float
    resid: np.ndarray
    damping: float = 1e-2
    jac: np.ndarray | None = None
    age: int = 0  # iterations since the last finite-difference Jacobian


def _residuals(sim, problem) -> np.ndarray:
    """(P, N) residual vectors of the objective (|r| = error; unstable rows large)."""
    return problem.objective.residuals(sim)


def _init(models, starts) -> list[Start]:
    problem = models[0].problem
    xs = [np.atleast_2d(s) for s in starts]
    sims = simulate_models(models, xs)
    out = []
    for i, (m, x, sim) in enumerate(zip(models, xs, sims)):
        cost = problem.score(sim)
        resid = _residuals(sim, problem)
        for j in range(x.shape[0]):
            out.append(Start(i, m.to_search(x[j]), float(cost[j]), resid[j]))
    return out


def _prune(active: list[Start], keep: int) -> list[Start]:
    out = []
    for i in sorted({s.model for s in active}):
        mine = sorted((s for s in active if s.model == i), key=lambda s: s.cost)
        out += mine[:keep]
    return out


def _jacobians(models, active: list[Start]) -> None:
    """Return forward-difference Jacobians of the starts in the search space.

    Forward-difference Jacobians (search space, inwards at the upper bound) of the starts
    that need one, in one batch run.
    """
    need = [s for s in active if s.jac is None or s.age >= REFRESH]
    if not need:
        return
    problem = models[0].problem
    steps = []
    for s in need:
        m = models[s.model]
        lo, hi = m.to_search(m.lower), m.to_search(m.upper)
        h = DIFF_STEP * (hi - lo)
        steps.append(np.where(s.z + h <= hi, h, -h))
    sims = simulate_models([models[s.model] for s in need],
                           [models[s.model].to_original(s.z[None] + np.diag(h))
                            for s, h in zip(need, steps)])
    for s, h, sim in zip(need, steps, sims):
        rows = _residuals(sim, problem)
        s.jac = np.where(sim.stable[:, None], rows - s.resid[None], 0.0).T / h
        s.age = 0


def _trials(models, active) -> list[np.ndarray]:
    """LM trial points (len(LAMBDAS), D) of every active start."""
    out = []
    for s in active:
        m = models[s.model]
        lo, hi = m.to_search(m.lower), m.to_search(m.upper)
        jtj = s.jac.T @ s.jac
        g = s.jac.T @ s.resid
        scale = np.diag(np.diag(jtj) + 1e-12 * max(np.trace(jtj), 1e-300))
        pts = []
        for lam in s.damping * np.array(LAMBDAS):
            try:
                dz = -np.linalg.solve(jtj + lam * scale, g)
            except np.linalg.LinAlgError:
                dz = np.zeros_like(g)
            pts.append(np.clip(s.z + dz, lo, hi))
        out.append(np.array(pts))
    return out


def _accept(models, active, trials) -> None:
    problem = models[0].problem
    sims = simulate_models([models[s.model] for s in active],
                           [models[s.model].to_original(t) for s, t in zip(active, trials)])
    for s, t, sim in zip(active, trials, sims):
        resid_all = _residuals(sim, problem)
        cost = problem.score(sim)
        j = int(np.argmin(cost))
        s.age += 1
        if cost[j] < s.cost:
            resid = resid_all[j]
            dz = t[j] - s.z
            nn = float(dz @ dz)
            if nn > 0:  # Broyden: the Jacobian now maps dz to the residual change seen
                s.jac = s.jac + np.outer(resid - s.resid - s.jac @ dz, dz) / nn
            s.z, s.cost, s.resid = t[j], float(cost[j]), resid
            s.damping = max(s.damping * LAMBDAS[j] / 10.0, 1e-6)
        elif s.age > 1:  # a stale Jacobian may be why: refresh it before damping harder
            s.age = REFRESH
        else:
            s.damping *= 100.0


def _scatter(model, rows: np.ndarray, count: int, rng) -> np.ndarray:
    """``count`` particles.

    The rows first, then points scattered around them in turn (SPREAD decades for log dimensions,
    SPREAD of the range for the others), inside the bounds.
    """
    lo, hi = model.to_search(model.lower), model.to_search(model.upper)
    z = model.to_search(rows[:count])
    log = np.array(model.log_space, bool)
    width = np.where(log, SPREAD, SPREAD * (hi - lo))
    extra = count - z.shape[0]
    if extra > 0:
        around = z[np.arange(extra) % z.shape[0]]
        z = np.vstack([z, np.clip(around + width * rng.standard_normal(around.shape), lo, hi)])
    return model.to_original(z)


def swarm_starts(models, starts, seed: int | None, progress: Callable | None = None,
                 label: str = 'swarm') -> list[np.ndarray]:
    """Run a short local PSO of every model around its starts.

    A short local PSO of every model around its starts, all swarms in one batch per move. Each
    model draws from a stream of its own, keyed by its effects' names, so adding a model or start
    rows for one leaves the others' searches as they were.

    returns per model the LM starts: the swarm's best first, then the starts themselves (a swarm
    this short does not always reach the basin a start's own descent finds).
    """
    problem = models[0].problem
    swarms = []
    for m, rows in zip(models, starts):
        key = zlib.crc32('+'.join(e.name for e in m.effects).encode())  # its own stream
        rng = np.random.default_rng(None if seed is None else [seed + 7919, key])
        opts = PsoOptions(particles=SWARM, iterations=SWARM_ITERATIONS, constriction=True,
                          seed=None if seed is None else (seed + key) % 2 ** 31,
                          log_space=m.log_space)
        swarms.append(Swarm(m.lower, m.upper, opts, names=m.names,
                            x0=_scatter(m, np.atleast_2d(rows), SWARM, rng)))
    while not swarms[0].done:
        sims = simulate_models(models, [sw.ask() for sw in swarms])
        for sw, sim in zip(swarms, sims):
            sw.tell(problem.score(sim))
        if progress is not None:
            progress(label, swarms[0].iteration, SWARM_ITERATIONS)
    return [np.vstack([sw.best_x[None], np.atleast_2d(rows)]) for sw, rows in zip(swarms, starts)]


def refit(models, starts, *, iterations: int = ITERATIONS, prune=PRUNE,
          progress: Callable | None = None,
          label: str = 'refit') -> list[tuple[np.ndarray, float]]:
    """LM of every model from its starts (starts[i]: (M_i, D_i) parameter sets of models[i]).

    Returns the best (x, error) of each model. progress(label, iteration, iterations).
    """
    every = _init(models, starts)
    active = list(every)
    for it in range(iterations):
        for at, keep in prune:
            if it == at:
                active = _prune(active, keep)
        active = [s for s in active if s.damping < MAX_DAMPING]
        if not active:
            break
        _jacobians(models, active)
        _accept(models, active, _trials(models, active))
        if progress is not None:
            progress(label, it + 1, iterations)
    out = []
    for i, m in enumerate(models):
        best = min((s for s in every if s.model == i), key=lambda s: s.cost)
        out.append((m.to_original(best.z), best.cost))
    return out


def identifiability(model, x) -> Identifiability:
    """Which parameters of ``model`` the data determine at its fitted ``x`` (SI, (D,)).

    The forward-difference Jacobian of the refit (one batch run of D perturbed sets) into
    ``fitting.identify``, the rule ``mkm fit`` reports with: each objective signal counts with
    its residual's N_eff, a parameter is undetermined when its 95 % interval spans more than a
    decade or it sits on a bound. Effect parameters are named ``effect.param``.
    """
    start = _init([model], [np.atleast_2d(x)])[0]
    _jacobians([model], [start])
    return identify(start.jac, start.resid, model.to_original(start.z),
                    SearchSpace.of(model.lower, model.upper, model.log_space), model.names,
                    signal_blocks(model.problem.objective))
