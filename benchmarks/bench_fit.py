"""Benchmark: the fit of the bundled NHTSA test, PSO (body only vs multi-signal) and polish.

1. The paper budget (Np 40, Ni 80, 12 parameters, the bundled barrier config) in-process,
   PSO alone (``fit(problem, polish='none')``), with the body-only objective, the default one
   (body acceleration + the summed load cells) and the multi-signal one (+ the engine
   acceleration), each model signal CFC filtered like its data. Target: multi-signal < 1 s,
   and the ratios to body-only.
2. The polish from the same starts (the swarm's best and 3 other good distinct particles):
   - ours: scipy least_squares 'trf' in log space, the finite-difference Jacobian as ONE
     batch simulation of the 12 perturbed sets (``fitting.polish``);
   - competent scipy user: the same least_squares call with scipy's own '2-point' Jacobian,
     one simulation per perturbed set (12 calls per Jacobian);
   - naive: scipy.optimize.minimize(Nelder-Mead) on the scalar error from the swarm's best,
     one simulation per call, 2000 calls.
   Printed: wall time, error reached, simulations (calls), and the ratios.
Also printed: the time to load the bundled test (its 174 barrier load-cell files).
Run: .venv/bin/python benchmarks/bench_fit.py [--repeat 3]
"""
from __future__ import annotations

import argparse
import statistics
import time
import warnings

import numpy as np
from scipy.optimize import least_squares, minimize

from mkm_ros.config import default_config_path, load_settings
from mkm_ros.data.load import load_acd
from mkm_ros.fitting.fit import BoundWarning, fit
from mkm_ros.fitting.polish import least_squares_polish, pick_starts
from mkm_ros.fitting.problem import build_problem

BODY = {'objective.weights.barrier_force': 0.0}
MULTI = {'objective.weights.barrier_force': 1.0, 'objective.weights.engine_accel': 1.0}


def timed(func, repeat: int):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = func()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def scipy_polish(problem, starts):
    """Run the same least squares with scipy's own 2-point Jacobian (one set per call)."""
    space = problem.space
    calls = [0]

    def fun(z):
        calls[0] += 1
        return problem.residuals(space.to_original(z[None]))[0]
    best = None
    for x0 in starts:
        res = least_squares(fun, np.clip(space.to_search(x0), space.lo, space.hi),
                            bounds=(space.lo, space.hi), method='trf', x_scale='jac',
                            max_nfev=problem.polish.max_iterations, diff_step=None,
                            ftol=1e-10, xtol=1e-10, gtol=1e-10)
        err = float(np.linalg.norm(res.fun))
        best = err if best is None else min(best, err)
    return best, calls[0]


def naive_polish(problem, x0, maxfev=2000):
    """Nelder-Mead on the scalar error in log space from the swarm's best."""
    space = problem.space
    calls = [0]

    def err(z):
        calls[0] += 1
        return float(problem.errors(space.to_original(np.clip(z, space.lo, space.hi)[None]))[0])
    res = minimize(err, space.to_search(x0), method='Nelder-Mead',
                   options={'maxfev': maxfev, 'xatol': 1e-8, 'fatol': 1e-10})
    return float(res.fun), calls[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeat', type=int, default=3)
    args = ap.parse_args()
    warnings.simplefilter('ignore', BoundWarning)
    t_load, acd = timed(load_acd, args.repeat)
    print(f'bundled test loaded in {t_load:.3f} s (EV5 header, 4 body, 2 engine and '
          f'{acd.metadata.get("barrier_channels", 0)} barrier load-cell channels)')
    body = build_problem(load_settings(default_config_path(), BODY), acd)
    both = build_problem(load_settings(default_config_path()), acd)
    multi = build_problem(load_settings(default_config_path(), MULTI), acd)
    print(f'budget: Np={body.pso.particles}, Ni={body.pso.iterations}, {body.lower.size} '
          f'parameters, {body.scenario.n_samples} samples at {body.scenario.dt_s * 1e3:g} ms')
    t_body, r_body = timed(lambda: fit(body, polish='none'), args.repeat)
    t_both, r_both = timed(lambda: fit(both, polish='none'), args.repeat)
    t_multi, r_multi = timed(lambda: fit(multi, polish='none'), args.repeat)
    print(f'PSO body only    : {t_body:7.3f} s (median of {args.repeat}), error '
          f'{r_body.error:.3f} m/s²')
    print(f'PSO default      : {t_both:7.3f} s, error {r_both.error:.3f} m/s² '
          f'({", ".join(both.objective.names)}); ratio to body only {t_both / t_body:.2f}')
    print(f'PSO multi-signal : {t_multi:7.3f} s, error {r_multi.error:.3f} m/s² '
          f'({", ".join(multi.objective.names)}); ratio to body only {t_multi / t_body:.2f}; '
          f'target < 1 s: {"met" if t_multi < 1.0 else "NOT met"}')

    for label, problem, res in (('body only', body, r_body), ('default', both, r_both),
                                ('multi-signal', multi, r_multi)):
        pso = res.pso
        space = problem.space
        starts = pick_starts(np.vstack([pso.x[None], pso.population_x]),
                             np.r_[pso.fun, pso.population_fun], space,
                             problem.polish.starts, problem.polish.min_distance)
        t_ours, pol = timed(lambda: least_squares_polish(problem.residuals, space, starts,
                                                         problem.polish), args.repeat)
        t0 = time.perf_counter()
        err_scipy, calls_scipy = scipy_polish(problem, starts)
        t_scipy = time.perf_counter() - t0
        t0 = time.perf_counter()
        err_naive, calls_naive = naive_polish(problem, pso.x)
        t_naive = time.perf_counter() - t0
        print(f'polish, {label} (PSO error {pso.fun:.3f}, {len(starts)} starts):')
        print(f'  ours (batched Jacobian) : {t_ours:7.3f} s, error {pol.fun:.3f}, '
              f'{pol.batches} simulation calls ({pol.nfev} sets)')
        print(f'  scipy 2-point Jacobian  : {t_scipy:7.3f} s, error {err_scipy:.3f}, '
              f'{calls_scipy} calls; ours {t_scipy / t_ours:.1f}x faster')
        print(f'  naive Nelder-Mead       : {t_naive:7.3f} s, error {err_naive:.3f}, '
              f'{calls_naive} calls; ours {t_naive / t_ours:.1f}x faster')


if __name__ == '__main__':
    main()
