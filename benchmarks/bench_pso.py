"""Benchmark: the paper's PSO budget in-process against the baseline a Python user would write.

Budget: Np = 40 particles, Ni = 80 iterations, 12 parameters (k1..k6, c1..c6), 0.5 s simulated
at a 1 ms step (the paper's force set-up, config/paper_myvi.yaml), scored against the bundled
NHTSA crash pulse with the same objective (RMSE of body acceleration over the ACD window).

- ours: mkm_ros.fitting.fit.fit — one vectorised, exactly discretised batch simulation of the
  whole swarm per iteration.
- baseline: pyswarms GlobalBestPSO (same Np, Ni, w, c1, c2, log10 search space, same bounds)
  whose objective calls scipy.integrate.odeint once per particle on the same equations.

Prints both wall times (median of --repeat runs for ours) and the ratio. Targets on the 2-core
machine: ours < 1 s, and >= 20x faster than the baseline.
Run: .venv/bin/python benchmarks/bench_pso.py [--repeat 5] [--baseline-iterations 80]
"""
from __future__ import annotations

import argparse
import statistics
import time
import warnings

import numpy as np
from scipy.integrate import odeint

from mkm_ros.config import default_config_path, load_settings
from mkm_ros.data.load import load_acd
from mkm_ros.fitting.fit import BoundWarning, fit
from mkm_ros.fitting.problem import build_problem


def baseline_objective(problem):
    """Per-particle odeint objective, as a user would write it around the paper's equations."""
    m = problem.chain.m
    n = m.size
    t = problem.scenario.t_s
    f_front = -problem.scenario.force_N
    tg = problem.target

    def rhs(z, _t, k, c):
        x, v = z[:n], z[n:]
        e = k * (x[:-1] - x[1:]) + c * (v[:-1] - v[1:])
        f = np.zeros(n)
        f[:-1] -= e
        f[1:] += e
        f[-1] += f_front
        return np.concatenate([v, f / m])

    def objective(log_x):
        out = np.empty(len(log_x))
        for i, row in enumerate(10.0 ** log_x):
            k, c = row[:n - 1], row[n - 1:]
            z = odeint(rhs, np.zeros(2 * n), t, args=(k, c))
            acc = np.array([rhs(zi, 0.0, k, c)[n] for zi in z])
            out[i] = np.sqrt(np.mean((acc[tg.mask] - tg.accel_mps2[tg.mask]) ** 2))
        return out

    return objective


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeat', type=int, default=5)
    ap.add_argument('--baseline-iterations', type=int, default=80,
                    help='iterations for the baseline (80 = the full paper budget)')
    args = ap.parse_args()
    warnings.simplefilter('ignore', BoundWarning)
    settings = load_settings(default_config_path('paper_myvi.yaml'))
    problem = build_problem(settings, load_acd(None))
    opts = problem.pso
    print(f'budget: Np={opts.particles}, Ni={opts.iterations}, {problem.lower.size} parameters, '
          f'{problem.scenario.duration_s} s at {problem.scenario.dt_s * 1e3:g} ms')

    times, res = [], None
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        res = fit(problem)
        times.append(time.perf_counter() - t0)
    ours = statistics.median(times)
    print(f'ours     : {ours:8.3f} s wall (median of {args.repeat}; min {min(times):.3f}), '
          f'error {res.error:.3f} m/s²')

    import pyswarms as ps
    lo, hi = np.log10(problem.lower), np.log10(problem.upper)
    vmax = opts.velocity_limit * (hi - lo)
    optimizer = ps.single.GlobalBestPSO(
        n_particles=opts.particles, dimensions=lo.size,
        options={'c1': opts.c1, 'c2': opts.c2, 'w': opts.inertia}, bounds=(lo, hi),
        velocity_clamp=(-vmax.min(), vmax.min()))
    t0 = time.perf_counter()
    best_cost, _ = optimizer.optimize(baseline_objective(problem), iters=args.baseline_iterations,
                                      verbose=False)
    base = time.perf_counter() - t0
    scale = opts.iterations / args.baseline_iterations
    base_full = base * scale
    note = '' if scale == 1 else f' (measured {base:.2f} s for {args.baseline_iterations} iterations, scaled)'
    print(f'baseline : {base_full:8.3f} s wall{note}, error {best_cost:.3f} m/s² '
          '(pyswarms GlobalBestPSO + odeint per particle)')
    print(f'speed-up : {base_full / ours:8.1f}x   (targets: ours < 1 s, speed-up >= 20x)')


if __name__ == '__main__':
    main()
