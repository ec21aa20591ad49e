"""Fit a chain to crash data: PSO (the paper's procedure), then a least-squares polish.

``fit`` returns both results, labelled: ``pso_error`` / ``pso_parameters`` (the swarm's best,
paper-faithful) and ``error`` / ``parameters`` (polished; equal to the PSO's with
``polish='none'``). Figures of a response: ``fitting.evaluate`` (re-exported here).
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from mkm_ros.fitting.evaluate import evaluate, response_metrics  # noqa: F401 (re-exported)
from mkm_ros.fitting.identify import Identifiability, identify_fit
from mkm_ros.fitting.polish import PolishResult, least_squares_polish, pick_starts
from mkm_ros.fitting.problem import FitProblem
from mkm_ros.fitting.pso import PsoResult, Swarm
from mkm_ros.model.simulate import SimResult


class BoundWarning(UserWarning):
    """A fitted parameter ended on its search bound: the data may want it beyond the box."""


@dataclass
class FitResult:
    """Outcome of a fit. error: the objective (m/s², ``fitting.objective``) of ``parameters``.

    error / parameters: the final (polished) result; pso_error / pso_parameters: the swarm's
    best before the polish (the same when polish is 'none'); polish: the PolishResult or None.
    on_bound: parameters of the final result on their search bound.
    """

    error: float
    parameters: dict[str, float]
    pso: PsoResult
    metrics: dict
    wall_time_s: float
    response: SimResult
    on_bound: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    pso_error: float | None = None
    pso_parameters: dict[str, float] | None = None
    polish: PolishResult | None = None
    pso_wall_time_s: float | None = None
    identifiability: Identifiability | None = None

    def __post_init__(self):
        if self.pso_error is None:
            self.pso_error = float(self.pso.fun)
        if self.pso_parameters is None:
            self.pso_parameters = dict(self.parameters)

    @property
    def history(self) -> np.ndarray:
        return self.pso.history

    def to_json(self, problem: FitProblem) -> dict:
        opts = problem.pso
        pol = self.polish
        return {
            'error': self.error,
            'error_definition': objective_definition(problem),
            'parameters': self.parameters,
            'parameter_units': {n: ('N/m' if n[0] == 'k' else 'N*s/m') for n in self.parameters},
            'on_bound': self.on_bound,
            'pso_error': self.pso_error,
            'pso_parameters': self.pso_parameters,
            'polish': None if pol is None else {
                'method': 'scipy.optimize.least_squares trf, log10 space for k and c',
                'starts': len(pol.starts), 'start_errors': [float(f) for f in pol.start_funs],
                'end_errors': [float(f) for f in pol.funs], 'nfev': pol.nfev,
                'batches': pol.batches, 'message': pol.message},
            'identifiability': (None if self.identifiability is None
                                else self.identifiability.to_json()),
            'objective': {'weights': dict(problem.objective.weights),
                          'signals': {s.name: {'unit': s.unit, 'data_rms': s.scale,
                                               'cfc': s.cfc, 'samples': int(s.mask.sum())}
                                      for s in problem.objective.signals}},
            'pso': {'particles': opts.particles, 'iterations': opts.iterations,
                    'inertia': opts.inertia, 'inertia_end': opts.inertia_end, 'c1': opts.c1,
                    'c2': opts.c2, 'velocity_limit': opts.velocity_limit,
                    'constriction': opts.constriction, 'seed': opts.seed,
                    'log_space': bool(all(opts.log_space or ())), 'nit': self.pso.nit,
                    'nfev': self.pso.nfev, 'message': self.pso.message},
            'history': [float(h) for h in self.pso.history],
            'metrics': self.metrics,
            'wall_time_s': self.wall_time_s,
            'pso_wall_time_s': self.pso_wall_time_s,
            'model': {'preset': problem.chain.preset, 'masses_kg': list(problem.chain.masses_kg),
                      'mass_names': list(problem.chain.names),
                      'engine_mass': (None if problem.objective.engine is None
                                      else f'm{problem.objective.engine + 1}')},
            'scenario': {'kind': problem.scenario.kind, 'v0_mps': problem.scenario.v0_mps,
                         'duration_s': problem.scenario.duration_s, 'dt_s': problem.scenario.dt_s,
                         'force_N': problem.scenario.force_N},
            'acd': {'source': problem.acd.source, 'impact_speed_mps': problem.acd.impact_speed_mps,
                    'test_mass_kg': problem.acd.test_mass_kg},
            'notes': self.notes,
        }


def objective_definition(problem: FitProblem) -> str:
    """Return the error's definition in words, for JSON and reports."""
    body = problem.objective.signals[0]
    filt = f'CFC {body.cfc} filtered like the data' if body.cfc else 'unfiltered'
    text = (f'RMSE of vehicle-body acceleration, model ({filt}) vs ACD, m/s², over the ACD '
            'window on the model grid')
    if len(problem.objective.signals) > 1:
        text = ('RMS_body x sqrt(sum_s w_s (RMSE_s / RMS_s)^2) over the signals '
                f'{", ".join(problem.objective.names)} (weights {problem.objective.weights}), '
                'each model signal filtered like its data, m/s²; with body_accel alone: the '
                + text)
    return text


def fit(problem: FitProblem, *, polish: str | None = None,
        progress: Callable[[int, float], None] | None = None,
        x0: np.ndarray | None = None) -> FitResult:
    """Fit ``problem``: PSO over its [lower, upper], then the polish.

    PSO runs one vectorised batch simulation per iteration. ``polish``: 'lsq' or 'none';
    None = ``problem.polish.method``.

    progress(iteration, best_error) is called after every PSO iteration (0 = initial swarm).
    x0: optional warm-start candidates (M, 2E).
    """
    method = problem.polish.method if polish is None else polish
    if method not in ('lsq', 'none'):
        raise ValueError(f"fit: polish must be 'lsq' or 'none' (got {method!r})")
    start = time.perf_counter()
    swarm = Swarm(problem.lower, problem.upper, problem.pso, names=problem.names, x0=x0)
    while not swarm.done:
        swarm.tell(problem.errors(swarm.ask()))
        if progress is not None:
            progress(swarm.iteration, swarm.best_fun)
    result = swarm.result()
    pso_wall = time.perf_counter() - start
    x, err, pol, ident = result.x, float(result.fun), None, None
    if method == 'lsq' and result.success:
        pol = polish_result(problem, result)
        x, err = pol.x, pol.fun
        ident = identify_fit(problem, pol)
    wall = time.perf_counter() - start
    best = problem.simulate(x)
    metrics = evaluate(problem, best)
    on_bound = [n for n, b in zip(problem.names, problem.space.on_bound(x)) if b]
    for name in on_bound:
        warnings.warn(f'{name} ended on its search bound ({problem.parameters(x)[name]:.6g}); '
                      'widen bounds or treat it as not identified by the data', BoundWarning,
                      stacklevel=2)
    return FitResult(err, problem.parameters(x), result, metrics, wall, best, on_bound,
                     list(problem.notes), float(result.fun), problem.parameters(result.x), pol,
                     pso_wall, ident)


def polish_result(problem: FitProblem, result: PsoResult) -> PolishResult:
    """Polish ``problem`` by least squares from the best particles of ``result``.

    The starts are the swarm's best and other good distinct particles (``problem.polish``
    settings).
    """
    opts = problem.polish
    space = problem.space
    pop_x = np.vstack([result.x[None], result.population_x])
    pop_f = np.concatenate([[result.fun], result.population_fun])
    starts = pick_starts(pop_x, pop_f, space, opts.starts, opts.min_distance)
    return least_squares_polish(problem.residuals, space, starts, opts)
