"""The paper's PSO budget through the ROS graph, beside the in-process fit, in one run.

    .venv/bin/python benchmarks/bench_ros_fit.py [--runs swarm:1 swarm:2 particle:1]
        [--repeat 3] [--domain-id 92]

For each run MODE:N, starts N simulator processes (bundled NHTSA config, Np = 40, Ni = 80)
and runs the optimizer process in that mode --repeat times (final run as fast as possible;
particle mode once: it is the slow baseline). swarm: one SetParametersAtomically of the batch.*
arrays and one EVALUATE_BATCH per simulator and iteration; particle: one set and one EVALUATE
per candidate. Reports the PSO wall time through the graph (`pso_wall_time_s` of the result),
the whole fit (`wall_time_s`: the PSO, then the polish of `mkm fit`, in the optimizer), the time
per evaluation, the optimizer process wall time (start-up and final run included), and beside them
the in-process mkm_ros.fitting.fit.fit wall time measured in the same run, with the ratios;
medians over the repeats. Checks every ROS result against the in-process one (same
parameters, error within 1e-9). Target: swarm mode with one simulator <= 3 s.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
CONFIG = ROOT / 'config' / 'barrier_nhtsa.yaml'

from mkm_ros.config import load_settings  # noqa: E402
from mkm_ros.data.load import load_acd  # noqa: E402
from mkm_ros.fitting.fit import fit  # noqa: E402
from mkm_ros.fitting.problem import build_problem  # noqa: E402
from bench_rate import stop  # noqa: E402 - the same SIGINT-then-SIGKILL of a process group


def start(module: str, ros_args: list[str], env: dict, log: Path) -> subprocess.Popen:
    with open(log, 'w') as f:  # own process group: the venv bootstrap re-executes Python
        return subprocess.Popen([sys.executable, '-m', module, '--ros-args', *ros_args], env=env,
                                stdout=f, stderr=subprocess.STDOUT, start_new_session=True)


def in_process(repeat: int):
    problem = build_problem(load_settings(CONFIG), load_acd(None))
    walls, result = [], None
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')  # on-bound parameters: reported by the fit itself
        for _ in range(repeat):
            result = fit(problem)
            walls.append((result.pso_wall_time_s, result.wall_time_s))
    return problem, result, walls


def same(ros: dict, ref) -> bool:
    return (ros['parameters'].keys() == ref.parameters.keys()
            and all(abs(ros['parameters'][n] - v) <= 1e-9 * abs(v)
                    for n, v in ref.parameters.items())
            and abs(ros['error'] - ref.error) <= 1e-9 * ref.error
            and abs(ros['pso_error'] - ref.pso_error) <= 1e-9 * ref.pso_error)


def ros_fit(mode: str, n: int, repeat: int, env: dict, tmp: Path, ref) -> dict:
    """Medians of ``repeat`` optimizer runs in ``mode`` on ``n`` fresh simulator processes."""
    names = ['simulator'] + [f'simulator_{i}' for i in range(2, n + 1)]
    sims = [start('mkm_ros.nodes.simulator', [
        '--params-file', str(CONFIG), '-r', f'__node:={name}', '-p', 'real_time_factor:=0.0',
        '-p', f'publish_clock:={str(i == 0).lower()}'], env, tmp / f'{name}.log')
        for i, name in enumerate(names)]
    rows = []
    try:
        for k in range(repeat):
            out = tmp / f'result_{mode}_{n}_{k}.json'
            log = tmp / f'optimizer_{mode}_{n}_{k}.log'
            t0 = time.perf_counter()
            opt = start('mkm_ros.nodes.optimizer', [
                '--params-file', str(CONFIG), '-p', f'result_json:={out}', '-p', f'mode:={mode}',
                '-p', 'final_real_time_factor:=0.0',
                '-p', "simulators:=[" + ', '.join(f"'{s}'" for s in names) + ']'], env, log)
            code = opt.wait(900)
            total = time.perf_counter() - t0
            if code != 0:
                raise SystemExit(f'optimizer failed ({code}); see {log}')
            res = json.loads(out.read_text())
            rows.append((res['pso_wall_time_s'], res['ros']['time_per_evaluation_s'], total,
                         same(res, ref), res['wall_time_s']))
    finally:
        for s in sims:
            stop(s)
    fit_s, per_eval, total, ok, whole = (np.array([r[i] for r in rows]) for i in range(5))
    return {'fit_s': fit_s, 'per_eval_s': float(np.median(per_eval)),
            'process_s': float(np.median(total)), 'same': bool(ok.all()),
            'whole_s': float(np.median(whole))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--runs', nargs='+', default=['swarm:1', 'swarm:2', 'particle:1'],
                    metavar='MODE:N', help='optimizer mode and number of simulators')
    ap.add_argument('--repeat', type=int, default=3)
    ap.add_argument('--domain-id', type=int, default=92)
    args = ap.parse_args()
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain_id), PYTHONUNBUFFERED='1',
               ROS_AUTOMATIC_DISCOVERY_RANGE=os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE',
                                                            'LOCALHOST'))
    env['PYTHONPATH'] = os.pathsep.join([str(ROOT)] + [
        p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    tmp = Path(tempfile.mkdtemp(prefix='bench_ros_fit_'))
    problem, ref, ref_walls = in_process(args.repeat)
    p = problem.pso
    inproc = float(np.median([w[0] for w in ref_walls]))
    print(f'budget Np={p.particles} x Ni={p.iterations} ({p.particles * (p.iterations + 1)} '
          f'evaluations), bundled NHTSA 10146, {os.cpu_count()} CPUs')
    print(f'in-process fit: PSO median {inproc:.2f} s (runs '
          f'{", ".join(f"{w[0]:.2f}" for w in ref_walls)}), with the polish '
          f'{np.median([w[1] for w in ref_walls]):.2f} s; error {ref.pso_error:.6f} m/s² (PSO) '
          f'-> {ref.error:.6f} m/s² (polished)')
    results = {}
    for run in args.runs:
        mode, n = run.split(':')
        r = ros_fit(mode, int(n), 1 if mode == 'particle' else args.repeat, env, tmp, ref)
        results[run] = r
        fit_s = float(np.median(r['fit_s']))
        target = (f"; target <= 3 s: {'met' if fit_s <= 3 else 'NOT met'}"
                  if run == 'swarm:1' else '')
        print(f'{mode} mode, {n} simulator(s): PSO through the graph median {fit_s:.2f} s (runs '
              f'{", ".join(f"{w:.2f}" for w in r["fit_s"])}), {r["per_eval_s"] * 1e3:.3f} ms per '
              f'evaluation, with the polish {r["whole_s"]:.2f} s, optimizer process '
              f'{r["process_s"]:.2f} s; {fit_s / inproc:.1f}x the in-process PSO; same result '
              f"as in-process: {r['same']}{target}")
    if 'swarm:1' in results and 'particle:1' in results:
        ratio = (np.median(results['particle:1']['fit_s'])
                 / np.median(results['swarm:1']['fit_s']))
        print(f'swarm mode vs particle mode (1 simulator): {ratio:.1f}x faster')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
