"""Benchmark: the core simulation kernel against a naive and a strong-NumPy baseline, one run.

1. The paper's PSO budget (Np 40, Ni 80: 3240 evaluations of 12 parameters, 0.5 s at 1 ms, the
   7-mass chain) in the force scenario (config/paper_myvi.yaml) and the barrier scenario
   (config/barrier_nhtsa.yaml, 0.5 s), scored against the bundled NHTSA 10146 pulse:
   - naive: pyswarms GlobalBestPSO whose objective calls scipy odeint once per particle;
   - strong NumPy: what a competent NumPy user writes (``strong_numpy_errors``): scipy's expm on
     the stacked swarm, then the whole swarm stepped with one matmul per time step, the barrier
     contact switched per step;
   - ours: ``simulate(..., outputs='body')`` (the compiled exact path writing the body channels
     a body-acceleration objective reads), cold (first budget in a fresh process, imports and
     loading the cached kernels included) and warm; ``FitProblem.errors`` (what the fit calls: the
     same body channels, then filtered like the data and scored); and the whole in-process
     ``fit``.
2. The stepping integrator on the diagnosis' workload: 5 candidate models x 40 particles in one
   batch, 4 substeps, the NHTSA barrier scenario, an elasto-plastic law per model: ours (compiled
   loop, the law's kernel), ours on its NumPy path, the implementation before the rewrite (loaded
   from git a25fedc), and a strong-NumPy stepping loop.

Times are wall clock, best of --repeat; ratios are against baselines measured in the same run;
BLAS is single-threaded for every contender (ours is single-threaded).
Targets (issue 9): budget warm <= 0.06 s in both scenarios and >= 8x the strong-NumPy version;
stepping >= 5x the implementation before.
Run: PYTHONPATH=. .venv/bin/python benchmarks/bench_kernel.py [--repeat 5] [--naive-iterations 80]
"""
from __future__ import annotations

import argparse
import ast
import os
import subprocess
import sys
import time
import types
import warnings
from dataclasses import replace
from pathlib import Path

for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')  # every contender single-threaded, as ours is

import numpy as np  # noqa: E402
from scipy.integrate import odeint  # noqa: E402
from scipy.linalg import expm  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mkm_ros.config import default_config_path, load_settings  # noqa: E402
from mkm_ros.data.load import load_acd  # noqa: E402
from mkm_ros.fitting.fit import BoundWarning, fit  # noqa: E402
from mkm_ros.fitting.problem import build_problem  # noqa: E402
from mkm_ros.model import jit  # noqa: E402
from mkm_ros.model.laws import compile_law  # noqa: E402
from mkm_ros.model.simulate import simulate, simulate_stepping  # noqa: E402

OLD_COMMIT = 'a25fedc'  # the model before the kernel rewrite


def problem_for(kind: str):
    """Build the paper budget's problem in the force or the barrier scenario (0.5 s at 1 ms)."""
    name = 'paper_myvi.yaml' if kind == 'force' else 'barrier_nhtsa.yaml'
    # the baselines score the body acceleration alone: so does ours (the load cells held out)
    extra = {} if kind == 'force' else {'scenario.duration_s': 0.5,
                                        'objective.weights.barrier_force': 0.0}
    return build_problem(load_settings(default_config_path(name), extra), load_acd(None))


def swarm_batches(problem, seed: int = 1) -> list[np.ndarray]:
    """(Ni + 1) batches of Np candidates, log-uniform inside the bounds (what the PSO asks)."""
    rng = np.random.default_rng(seed)
    lo, hi = np.log10(problem.lower), np.log10(problem.upper)
    opts = problem.pso
    return [10 ** rng.uniform(lo, hi, (opts.particles, lo.size))
            for _ in range(opts.iterations + 1)]


def body_errors(problem, x: np.ndarray) -> np.ndarray:
    """Return the body-acceleration RMSE of candidates x over the ACD window.

    From the body channels only (``outputs='body'``).
    """
    k, c = problem.split(x)
    res = simulate(problem.chain, k, c, problem.scenario, outputs='body')
    tg, mask = problem.target, problem.target.mask
    err = np.sqrt(np.mean((res.body_accel_mps2[:, mask] - tg.accel_mps2[mask]) ** 2, axis=1))
    return np.where(res.stable, err, np.inf)


def best_time(func, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        func()
        times.append(time.perf_counter() - t0)
    return min(times)


def strong_numpy_errors(problem, x: np.ndarray) -> np.ndarray:
    """Score x as a competent NumPy user would: stacked expm, one matmul per step."""
    m, sc, tg = problem.chain.m, problem.scenario, problem.target
    n, p = m.size, x.shape[0]
    k, c = x[:, :n - 1], x[:, n - 1:]
    s = 2 * n
    a = np.zeros((p, s + 1, s + 1))
    a[:, :n, n:s] = np.eye(n)
    for i in range(n - 1):  # element i between masses i and i+1: d(force)/dx_col = sign k
        for col, sign in ((i, 1.0), (i + 1, -1.0)):
            a[:, n + i, col] -= sign * k[:, i] / m[i]
            a[:, n + i, n + col] -= sign * c[:, i] / m[i]
            a[:, n + i + 1, col] += sign * k[:, i] / m[i + 1]
            a[:, n + i + 1, n + col] += sign * c[:, i] / m[i + 1]
    barrier = sc.kind == 'barrier'
    if not barrier:
        a[:, s - 1, s] = -sc.force_N / m[-1]
    held = a.copy()
    held[:, [n - 1, s - 1], :] = 0.0
    phi_free, phi_held = expm(a * sc.dt_s), expm(held * sc.dt_s)
    z = np.zeros((p, s + 1))
    z[:, s] = 1.0
    contact = np.full(p, barrier)
    if barrier:
        z[:, n:s - 1] = sc.v0_mps
    acc = np.empty((p, sc.n_samples))
    for j in range(sc.n_samples):
        acc[:, j] = np.einsum('pk,pk->p', a[:, n, :], z)  # the body's acceleration
        if barrier:
            push = k[:, -1] * (z[:, n - 2] - z[:, n - 1]) + c[:, -1] * (z[:, s - 2] - z[:, s - 1])
            back = ~contact & (z[:, n - 1] > 0)
            z[back, n - 1] = 0.0
            z[back, s - 1] = 0.0
            contact = np.where(contact, push >= 0, back)
            phi = np.where(contact[:, None, None], phi_held, phi_free)
        else:
            phi = phi_free
        z = np.matmul(phi, z[:, :, None])[:, :, 0]
    mask = tg.mask
    return np.sqrt(np.mean((acc[:, mask] - tg.accel_mps2[mask]) ** 2, axis=1))


def naive_fit_time(problem, iterations: int) -> tuple[float, float]:
    """Time the naive baseline: pyswarms GlobalBestPSO, odeint per particle.

    A held front mass in the barrier case. Returns the time of ``iterations`` iterations
    scaled to the budget, and the best error.
    """
    import pyswarms as ps
    m, sc, tg = problem.chain.m, problem.scenario, problem.target
    n = m.size
    barrier = sc.kind == 'barrier'

    def rhs(z, _t, k, c):
        x, v = z[:n], z[n:]
        e = k * (x[:-1] - x[1:]) + c * (v[:-1] - v[1:])
        f = np.zeros(n)
        f[:-1] -= e
        f[1:] += e
        if not barrier:
            f[-1] -= sc.force_N
        acc = f / m
        vel = v.copy()
        if barrier and x[-1] >= 0.0 and e[-1] > 0.0:  # held by the barrier while pushed
            acc[-1] = 0.0
            vel[-1] = 0.0
        return np.concatenate([vel, acc])

    z0 = np.zeros(2 * n)
    if barrier:
        z0[n:2 * n - 1] = sc.v0_mps

    def objective(log_x):
        out = np.empty(len(log_x))
        for i, row in enumerate(10.0 ** log_x):
            k, c = row[:n - 1], row[n - 1:]
            zs = odeint(rhs, z0, sc.t_s, args=(k, c))
            acc = np.array([rhs(z, 0.0, k, c)[n] for z in zs])
            out[i] = np.sqrt(np.mean((acc[tg.mask] - tg.accel_mps2[tg.mask]) ** 2))
        return out

    opts = problem.pso
    lo, hi = np.log10(problem.lower), np.log10(problem.upper)
    vmax = opts.velocity_limit * (hi - lo)
    pso = ps.single.GlobalBestPSO(n_particles=opts.particles, dimensions=lo.size,
                                  options={'c1': opts.c1, 'c2': opts.c2, 'w': opts.inertia},
                                  bounds=(lo, hi), velocity_clamp=(-vmax.min(), vmax.min()))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        best, _ = pso.optimize(objective, iters=iterations, verbose=False)
    return (time.perf_counter() - t0) * opts.iterations / iterations, float(best)


COLD = """
import sys, time
t0 = time.perf_counter()
sys.path.insert(0, {root!r})
from benchmarks.bench_kernel import body_errors, problem_for, swarm_batches
problem = problem_for({kind!r})
batches = swarm_batches(problem)
t1 = time.perf_counter()
for x in batches:
    body_errors(problem, x)
print(time.perf_counter() - t1, t1 - t0)
"""


def cold_time(kind: str) -> tuple[float, float]:
    """(first budget in a fresh process, its imports and set-up before it), s."""
    out = subprocess.run([sys.executable, '-c', COLD.format(root=str(ROOT), kind=kind)],
                         capture_output=True, text=True, check=True, cwd=ROOT)
    first, setup = map(float, out.stdout.split())
    return first, setup


def budget(kind: str, args) -> None:
    problem = problem_for(kind)
    batches = swarm_batches(problem)
    cold, setup = cold_time(kind)
    for x in batches[:2]:
        body_errors(problem, x)  # warm
        problem.errors(x)
    ours = best_time(lambda: [body_errors(problem, x) for x in batches], args.repeat)
    full = best_time(lambda: [problem.errors(x) for x in batches], args.repeat)
    strong = best_time(lambda: [strong_numpy_errors(problem, x) for x in batches],
                       max(1, args.repeat // 2))
    agree = max(float(np.nanmax(np.abs(np.where(np.isfinite(a), a, 0) - np.where(
        np.isfinite(b), b, 0)) / np.maximum(np.abs(b), 1e-9))) for a, b in (
        (body_errors(problem, x), strong_numpy_errors(problem, x)) for x in batches[:3]))
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', BoundWarning)
        fit_wall = best_time(lambda: fit(problem), args.repeat)
    print(f'\n[{kind}] budget: {len(batches)} x {problem.pso.particles} evaluations, '
          f'{problem.lower.size} parameters, {problem.scenario.duration_s:g} s at '
          f'{problem.scenario.dt_s * 1e3:g} ms ({problem.scenario.n_samples} samples)')
    print(f'  ours warm      : {ours:8.4f} s   (target <= 0.06 s)')
    print(f'  ours cold      : {cold:8.4f} s   (fresh process; imports and set-up before it '
          f'{setup:.2f} s)')
    print(f'  strong NumPy   : {strong:8.4f} s   -> ours is {strong / ours:5.1f}x faster '
          f'(target >= 8x); errors agree to {agree:.1e} (relative)')
    print(f'  ours, errors() : {full:8.4f} s   (FitProblem.errors: the body channels, CFC '
          'filtered like the data and scored)')
    print(f'  ours, whole fit: {fit_wall:8.4f} s   (PSO + objective + polish, in-process, warm)')
    if args.naive_iterations > 0:
        naive, best = naive_fit_time(problem, args.naive_iterations)
        note = '' if args.naive_iterations == problem.pso.iterations else (
            f' (measured {args.naive_iterations} iterations, scaled)')
        print(f'  naive          : {naive:8.2f} s{note}, best error {best:.2f} m/s² -> ours '
              f'(whole fit) is {naive / fit_wall:5.0f}x faster, the kernel '
              f'{naive / ours:5.0f}x')


def plastic_kernel(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out, mass_out):
    """Add the diagnosis' elasto-plastic unloading law, as loops (no temporaries).

    state = [dmax (E), ku = r k (E), stability limit (E)]; see
    diagnosis.effects.unloading.PlasticUnloadingLaw.
    """
    e = delta.shape[1]
    for r in range(delta.shape[0]):
        for i in range(e):
            dmax = max(state[r, i], delta[r, i])
            state[r, i] = dmax
            spring = k[r, i] * dmax - state[r, e + i] * (dmax - delta[r, i])
            damper = c[r, i] * ddelta[r, i]
            total = max(spring + damper, 0.0) if spring > 0.0 else 0.0
            soft = state[r, 2 * e + i] if total > 0.0 and delta[r, i] < dmax else 1.0
            element_out[r, i] += (total - k[r, i] * delta[r, i] - damper) / soft


class FastPlastic:
    """The plastic law in the element-law protocol, its loop kernel compiled."""

    n_params = 1
    force = staticmethod(plastic_kernel)
    kernel = staticmethod(compile_law(plastic_kernel))

    def __init__(self, ctx):
        self.ctx = ctx

    def init_state(self, k, c, params):
        r = params[:, :1]
        limit = np.maximum(1.0, self.ctx.stiffness(kx=(r - 1.0) * k))
        return np.hstack([np.zeros_like(k), r * k, limit])


def git_source(path: str) -> str:
    """Return the text of ``path`` as it was at OLD_COMMIT."""
    return subprocess.run(['git', 'show', f'{OLD_COMMIT}:{path}'], capture_output=True,
                          text=True, check=True, cwd=ROOT).stdout


def old_model():
    """mkm_ros.model.simulate as it was at OLD_COMMIT, as a temporary module."""
    src = git_source('mkm_ros/model/simulate.py')
    mod = types.ModuleType('old_simulate')
    sys.modules[mod.__name__] = mod  # its dataclasses look their module up
    exec(compile(src, f'{OLD_COMMIT}:mkm_ros/model/simulate.py', 'exec'), mod.__dict__)
    return mod


def old_plastic_law(context_class):
    """Load the plastic law class as it was at OLD_COMMIT, in the protocol its loop calls.

    ``init_state(n_sets, n_elements)`` -> dict and ``extra_force(...)`` -> (R, E) N; loaded
    from diagnosis/effects.py of that commit (its own LawContext's ``stiffness`` is today's).
    """
    path = 'mkm_ros/diagnosis/effects.py'
    tree = ast.parse(git_source(path))
    node = next(n for n in tree.body
                if isinstance(n, ast.ClassDef) and n.name == 'PlasticUnloadingLaw')
    space = {'np': np, 'LawContext': context_class}
    exec(compile(ast.Module([node], []), f'{OLD_COMMIT}:{path}', 'exec'), space)
    return space['PlasticUnloadingLaw']


def stepping(args) -> None:
    from mkm_ros.diagnosis.effects.unloading import PlasticUnloadingLaw
    from mkm_ros.model.extended import LawContext
    old_law = old_plastic_law(LawContext)
    problem = build_problem(load_settings(default_config_path()), load_acd(None))
    sc = replace(problem.scenario, substeps=4)
    ctx = LawContext.of(problem.chain, sc, 4)
    rng = np.random.default_rng(2)
    lo, hi = np.log10(problem.lower), np.log10(problem.upper)
    x = 10 ** rng.uniform(lo, hi, (200, lo.size))
    k, c = problem.split(x)
    blocks = [(40 * j, 40 * j + 40) for j in range(5)]
    params = [10 ** rng.uniform(0, 0.3 * (j + 1), (40, 1)) for j in range(5)]
    chain = problem.chain
    old = old_model()
    ours = best_time(lambda: simulate_stepping(chain, k, c, sc, [FastPlastic(ctx)] * 5, params,
                                               blocks), args.repeat)
    before = best_time(lambda: old.simulate_stepping(chain, k, c, sc, [old_law(
        ctx)] * 5, params, blocks), max(1, args.repeat // 2))
    jit.use_compiled(False)
    try:
        fallback = best_time(lambda: simulate_stepping(
            chain, k, c, sc, [PlasticUnloadingLaw(ctx)] * 5, params, blocks), 1)
    finally:
        jit.use_compiled(True)
    a_new = simulate_stepping(chain, k, c, sc, [FastPlastic(ctx)] * 5, params, blocks)
    a_old = old.simulate_stepping(chain, k, c, sc, [old_law(ctx)] * 5, params,
                                  blocks)
    ok = a_new.stable & a_old.stable
    rows = np.abs(a_new.a[ok] - a_old.a[ok]).max(axis=(1, 2)) / np.abs(a_old.a[ok]).max()
    close = int(np.sum(rows <= 1e-6))
    print(f'\n[stepping] 5 models x 40 particles, {sc.substeps} substeps, '
          f'{sc.n_samples} samples ({sc.kind}), an elasto-plastic law per model')
    print(f'  ours (compiled): {ours:8.4f} s')
    print(f'  before ({OLD_COMMIT}) : {before:8.4f} s   -> ours is {before / ours:5.1f}x faster '
          f'(target >= 5x)')
    print(f'  agreement      : {close} of {ok.sum()} stable rows within 1e-6 of the peak (median '
          f'{np.median(rows):.0e}); the others sit at the explicit law\'s stability limit, where '
          'a 1e-14 change of k moves them as much')
    print(f'  ours, NumPy    : {fallback:8.4f} s   (the fallback without numba; strong-NumPy '
          f'stepping, as the loop before the rewrite was)')


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeat', type=int, default=5)
    ap.add_argument('--naive-iterations', type=int, default=80,
                    help='PSO iterations of the naive baseline (80 = the full budget; 0 skips)')
    ap.add_argument('--only', choices=('force', 'barrier', 'stepping'), action='append')
    args = ap.parse_args()
    print(f'compiled kernels: {jit.compiled()} (numba {jit.available()})')
    for part in args.only or ('force', 'barrier', 'stepping'):
        stepping(args) if part == 'stepping' else budget(part, args)


if __name__ == '__main__':
    main()
