"""Fit the single-mass bilinear elasto-plastic model (``model.bilinear``).

It is the anchor a 12-parameter chain should beat.

Same data, same objective as the chain (``problem.objective``: model signals filtered like the
data, normalised weights), minus the engine acceleration (one mass has no engine); so its
``error`` compares with a chain fit's whenever the engine is not weighted. The car's mass is
the chain's total mass, v0 the problem's.

Search: k, ku/k and c in log10, t0 linear (``fitting.space``); a seeded random sample of the
box in one batch, then the least-squares polish (``fitting.polish``) from its best distinct
points. Bounds (and why):
  k    [min k_min, max k_max] of the chain's config (the same span of structural stiffness);
  ku/k [1, 1000]: 1 = elastic unloading, 1000 = crush kept (plastic);
  c    [min c_min, max c_max] of the chain's config;
  t0   [0, onset]: onset = first time the measured body deceleration reaches 5 % of its
       peak; the structure is in contact by then.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mkm_ros.fitting.evaluate import metrics_of
from mkm_ros.fitting.objective import Objective
from mkm_ros.fitting.polish import PolishResult, least_squares_polish, pick_starts
from mkm_ros.fitting.space import SearchSpace
from mkm_ros.model.bilinear import BilinearResponse, simulate_bilinear

NAMES = ('k_N_per_m', 'unloading_ratio', 'c_Ns_per_m', 't0_s')
RATIO_BOUNDS = (1.0, 1000.0)
ONSET_FRACTION = 0.05
SAMPLES = 256


@dataclass
class AnchorResult:
    """The fitted anchor.

    error (the objective, m/s²), parameters {NAMES: SI}, metrics
    (``fitting.evaluate.metrics_of``), response (one set), on_bound (names), polish.
    """

    error: float
    parameters: dict
    metrics: dict
    response: BilinearResponse
    on_bound: list
    polish: PolishResult

    def to_json(self) -> dict:
        """Return the diagnosis JSON's ``anchor``: {error, parameters, iso18571, ...}."""
        return {'model': 'single-mass bilinear elasto-plastic (k, ku/k, c, t0)',
                'error': self.error, 'parameters': self.parameters,
                'parameter_units': {'k_N_per_m': 'N/m', 'unloading_ratio': '',
                                    'c_Ns_per_m': 'N*s/m', 't0_s': 's'},
                'iso18571': self.metrics['iso18571'], 'signals': self.metrics['signals'],
                'on_bound': self.on_bound}


def anchor_objective(problem) -> Objective:
    """Return the problem's objective without the engine acceleration, for one mass."""
    obj = problem.objective
    keep = tuple(s for s in obj.signals if s.name != 'engine_accel')
    return replace(obj, signals=keep, weights={s.name: obj.weights[s.name] for s in keep},
                   masses_kg=np.array([problem.chain.total_mass_kg]), engine=None)


def anchor_space(problem, contact_delay: bool = True) -> SearchSpace:
    """Return the search box (module docstring); t0 fixed at 0 without ``contact_delay``."""
    tg = problem.target
    a = np.abs(tg.accel_mps2) * tg.mask
    onset = float(tg.t_s[np.argmax(a >= ONSET_FRACTION * a.max())])
    t0_max = max(onset, problem.scenario.dt_s) if contact_delay else 0.0
    e = problem.chain.n_elements
    lower = [problem.lower[:e].min(), RATIO_BOUNDS[0], problem.lower[e:].min(), 0.0]
    upper = [problem.upper[:e].max(), RATIO_BOUNDS[1], problem.upper[e:].max(), t0_max]
    return SearchSpace.of(lower, upper, [True, True, True, False])


def simulate_anchor(problem, x) -> BilinearResponse:
    """Responses of parameter sets x (P, 4) on the problem's grid."""
    return simulate_bilinear(x, problem.chain.total_mass_kg, problem.v0_mps,
                             problem.scenario.t_s)


def fit_anchor(problem, *, contact_delay: bool = True, seed: int | None = None) -> AnchorResult:
    """Fit the anchor to ``problem``'s data (module docstring).

    seed: of the random sample (default: the problem's PSO seed).
    """
    obj = anchor_objective(problem)
    space = anchor_space(problem, contact_delay)

    def residuals(x):
        resp = simulate_anchor(problem, x)
        curves = obj.curves(resp.accel_mps2[..., None], resp.d_m)
        return obj.residuals_of(curves)

    rng = np.random.default_rng(problem.pso.seed if seed is None else seed)
    z = space.lo + (space.hi - space.lo) * rng.random((SAMPLES, space.dim))
    x = space.to_original(z)
    err = np.linalg.norm(residuals(x), axis=1)
    opts = problem.polish
    starts = pick_starts(x, err, space, opts.starts, opts.min_distance)
    pol = least_squares_polish(residuals, space, starts, replace(opts, method='lsq'))
    resp = simulate_anchor(problem, pol.x[None])
    metrics = metrics_of(obj, problem.target, problem.scenario.kind, problem.v0_mps,
                         problem.scenario.dt_s, resp.accel_mps2[0][:, None], resp.d_m[0])
    free = space.hi - space.lo > 0
    on_bound = [n for n, b, f in zip(NAMES, space.on_bound(pol.x), free) if b and f]
    return AnchorResult(float(pol.fun), dict(zip(NAMES, map(float, pol.x))), metrics,
                        resp, on_bound, pol)
