"""The whole bench in one command: simulator(s), logger and optimizer as separate processes.

    bench [--config CFG] [--acd FILE] [--simulators N] [--out DIR] [--domain-id ID]
          [--namespace NS] [--bench-id ID] [--mode swarm|particle]
          [--particles N] [--iterations N] [--seed N] [--set NAME=VALUE] [--real-time-factor R]
          [--stream-priority P] [--timeout S] [--diagnose]

Checks the config and crash data first (one error line, exit 1), starts the graph of
mkm_ros.nodes.graph.bench_graph (the launch file's) as processes: the logger and N simulators,
waits until they are in the ROS graph, runs the optimizer (the fit, then the final 1 kHz run of
the best parameters), stops the others with SIGINT to their process groups, and leaves in one
folder (default results/<time>/): the MCAP recording, result.json (as `mkm fit --json`), PNG
plots of the final run against the crash data and of the convergence, the parameter files used
(params.yaml, overrides.yaml, nodes.yaml), and one log per node.

Isolation by default: unless ROS_DOMAIN_ID is set (or --domain-id given) the bench runs on a
domain of its own (50 + pid % 50), and discovery stays on this machine unless
ROS_AUTOMATIC_DISCOVERY_RANGE is set.

--diagnose: the optimizer also diagnoses the fit (as `mkm diagnose`, same PSO budget) and
streams a 'baseline' and an 'extended' run of the outcome; the folder then holds
diagnosis.json, diagnosis.md with its PNGs, and compare.json (+ compare_*.png, compare.log):
`mkm compare` of the recording, i.e. the before/after errors as read back from the MCAP.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import yaml

import mkm_ros
from mkm_ros.config import default_config_path, load_settings, parse_overrides
from mkm_ros.data.load import load_acd
from mkm_ros.errors import InputError
from mkm_ros.fitting.problem import build_problem
from mkm_ros.nodes.graph import bench_graph, fqn, new_bench_id, node_params_yaml
from mkm_ros.nodes.interface import check_bench_id
from mkm_ros.reporting.output import write_text

START_TIMEOUT_S = 60.0  # nodes must be in the graph by then (Python + rclpy start-up included)
STOP_TIMEOUT_S = 15.0   # after SIGINT; then SIGKILL


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog='bench', description=__doc__.split('\n\n')[0])
    p.add_argument('--config', metavar='CFG', help='ROS 2 parameter YAML (default: the '
                   'package config barrier_nhtsa.yaml)')
    p.add_argument('--acd', metavar='FILE', help='crash data, ACD CSV or NHTSA .EV5 (default: '
                   'the config, else the bundled NHTSA test 10146)')
    p.add_argument('--simulators', type=int, default=1, metavar='N', help='simulator processes '
                   'sharing the evaluations (default 1)')
    p.add_argument('--out', metavar='DIR', help='results folder (default results/<time>/)')
    p.add_argument('--domain-id', type=int, metavar='ID', help='ROS_DOMAIN_ID of the bench '
                   '(default: the environment, else a domain of its own, 50 + pid %% 50)')
    p.add_argument('--namespace', default='', metavar='NS', help='ROS namespace of every node '
                   'of the bench (default none)')
    p.add_argument('--bench-id', default='', metavar='ID', help='id shared by the nodes of the '
                   'bench (default bench_<time>_<hex>)')
    p.add_argument('--mode', choices=('swarm', 'particle'), default='swarm',
                   help='swarm: one batch call per simulator and iteration (default); '
                        'particle: one set and evaluate per candidate')
    p.add_argument('--particles', type=int, help='PSO swarm size Np')
    p.add_argument('--iterations', type=int, help='PSO iterations Ni')
    p.add_argument('--seed', type=int, help='PSO random seed')
    p.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                   help='override a parameter, SI units (e.g. --set scenario.dt_s=0.0005)')
    p.add_argument('--real-time-factor', type=float, default=1.0, metavar='R',
                   help='pace of the final run: 1 = live 1 kHz stream, 0 = as fast as possible')
    p.add_argument('--stream-priority', type=int, default=0, metavar='P',
                   help='SCHED_FIFO priority (1-99) of the streaming thread of the simulators '
                        '(steadier 1 kHz on a busy machine, needs the right to); 0 = normal')
    p.add_argument('--timeout', type=float, default=1800.0, metavar='S',
                   help='give up on the optimizer after this long (default 1800 s)')
    p.add_argument('--diagnose', action='store_true',
                   help="diagnose the fit's residual and stream baseline and extended runs; "
                        'writes diagnosis.json, diagnosis.md and compare.json (from the MCAP)')
    return p.parse_args(argv)


def bench_overrides(args) -> dict:
    """Return the config overrides of the command line.

    --set NAME=VALUE as `mkm` reads them and the PSO flags, with the crash-data path made
    absolute.
    """
    out = parse_overrides(args.set)
    for opt, name in (('particles', 'pso.particles'), ('iterations', 'pso.iterations'),
                      ('seed', 'pso.seed')):
        if getattr(args, opt) is not None:
            out[name] = getattr(args, opt)
    if args.acd:
        out['acd'] = str(Path(args.acd).resolve())
    return out


def params_yaml(values: dict) -> str:
    """Write a '/**' ROS 2 parameter file of dotted names (nested, as ROS flattens them)."""
    tree: dict = {}
    for name, value in values.items():
        *groups, leaf = name.split('.')
        node = tree
        for g in groups:
            node = node.setdefault(g, {})
        node[leaf] = value
    return yaml.safe_dump({'/**': {'ros__parameters': tree}}, sort_keys=False)


def node_command(name: str) -> list[str]:
    """Return the command of an executable.

    The installed one (install/mkm_ros/lib/mkm_ros/<name>), else python -m of the node's
    module (mkm_ros for `mkm`).
    """
    try:
        from ament_index_python.packages import get_package_prefix
        exe = Path(get_package_prefix('mkm_ros')) / 'lib' / 'mkm_ros' / name
        if exe.is_file() and os.access(exe, os.X_OK):
            return [str(exe)]
    except Exception:  # noqa: BLE001 - no ament index or package not installed: run from source
        pass
    return [sys.executable, '-m', 'mkm_ros' if name == 'mkm' else f'mkm_ros.nodes.{name}']


class Proc:
    """A node process in its own session; output to a log file (and the console if echo)."""

    def __init__(self, name: str, cmd: list[str], env: dict, log: Path, echo: bool = False):
        self.name, self.log = name, log
        self._file = open(log, 'w')
        self.popen = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL,
                                      stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                      bufsize=1, start_new_session=True)
        self._reader = threading.Thread(target=self._copy, args=(echo,), daemon=True)
        self._reader.start()

    def _copy(self, echo: bool):
        for line in self.popen.stdout:
            self._file.write(line)
            self._file.flush()
            if echo:
                sys.stdout.write(line)
                sys.stdout.flush()

    def alive(self) -> bool:
        return self.popen.poll() is None

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> int:
        """SIGINT to the process group (the venv re-execs Python), wait, SIGKILL if needed."""
        if self.alive():
            with_signal(self.popen.pid, signal.SIGINT)
            try:
                self.popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                with_signal(self.popen.pid, signal.SIGKILL)
                self.popen.wait()
        self._reader.join(timeout=5)
        self._file.close()
        return self.popen.returncode

    def tail(self, n: int = 5) -> str:
        lines = self.log.read_text(errors='replace').splitlines()
        return '\n'.join('    ' + s for s in lines[-n:])


def with_signal(pid: int, sig) -> None:
    try:
        os.killpg(pid, sig)
    except ProcessLookupError:
        pass


def wait_for_graph(sim_names: list[str], procs: list[Proc], domain_id: int, timeout_s: float):
    """Block until the simulators and a logger are in the graph.

    Every simulator (full names) serves EVALUATE and a logger subscribes to the first one's
    mass states.
    """
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        node = rclpy.create_node('bench', context=ctx)
        want_srv = {f'{n}/evaluate' for n in sim_names}
        end = time.monotonic() + timeout_s
        while True:
            dead = [p for p in procs if not p.alive()]
            if dead:
                p = dead[0]
                raise InputError(f'{p.name} exited with status {p.popen.returncode} at start-up '
                                 f'(log {p.log}):\n{p.tail()}')
            services = {n for n, _ in node.get_service_names_and_types()}
            logger_ready = node.count_subscribers(f'{sim_names[0]}/mass_states') > 0
            if want_srv <= services and logger_ready:
                time.sleep(0.5)  # the nodes see each other about when the bench sees them
                return
            if time.monotonic() > end:
                missing = sorted(want_srv - services) + ([] if logger_ready else ['logger'])
                raise InputError(f'nodes not in the ROS graph after {timeout_s:g} s: '
                                 f"{', '.join(missing)}")
            time.sleep(0.1)
    finally:
        rclpy.try_shutdown(context=ctx)


def plot_results(out: Path, problem, result: dict, mcap: Path | None,
                 simulator: str = '/simulator') -> list[str]:
    """Plot the final run (from the recording, else the core) against the ACD; convergence."""
    import numpy as np

    from mkm_ros.reporting.plots import convergence_plot, response_plots
    curves = []
    if mcap is not None:
        from mkm_ros.logging.runs import read_runs
        from mkm_ros.model.simulate import crush_m
        final = [r for r in read_runs(mcap, simulator.strip('/')) if r.kind == 'final']
        if final:
            r = final[-1]
            curves.append(('MKM fit (final run, MCAP)', r.t_s, r.a[:, 0],
                           crush_m(r.x, problem.scenario.kind)))
    if not curves:
        sim = problem.simulate(problem.vector(result['parameters']))
        curves.append(('MKM fit', sim.t_s, sim.body_accel_mps2[0], sim.deformation_m[0]))
    acd = problem.acd
    files = response_plots(out / 'fit', acd.t_s, acd.accel_mps2, acd.deformation_m, curves,
                           title=f"{problem.chain.preset} {problem.scenario.kind} fit, error "
                                 f"{result['error']:.2f} m/s²")
    files.append(convergence_plot(out / 'fit_convergence.png',
                                  {'best error': np.asarray(result['history'])}))
    return files


def compare_recording(out: Path, mcap: Path, config: Path, overrides: dict) -> dict:
    """Run `mkm compare` of the recording into out/compare.json; return that JSON.

    Its output goes to out/compare.log.
    """
    argv = node_command('mkm') + ['compare', str(mcap), '--config', str(config),
                                  '--json', str(out / 'compare.json')]
    for name, value in overrides.items():  # JSON is YAML: --set parses it back
        argv += ['--set', f'{name}={json.dumps(value)}']
    log = out / 'compare.log'
    env = source_env()
    with open(log, 'w') as fh:  # a process of its own, as the nodes: a front calls no front
        status = subprocess.run(argv, stdout=fh, stderr=subprocess.STDOUT, env=env,
                                stdin=subprocess.DEVNULL).returncode
    if status != 0:
        tail = log.read_text(errors='replace').strip().splitlines()[-1:]
        raise InputError(f"mkm compare {mcap.name} failed ({' '.join(tail)}; log {log})")
    return json.loads((out / 'compare.json').read_text())


def print_diagnosis(out: Path, compared: dict) -> None:
    """Verdict, and the before/after errors of the recorded baseline and extended runs."""
    diag = json.loads((out / 'diagnosis.json').read_text())
    effects = ', '.join(diag['identified_effects']) or 'no effect identified'
    print(f"  diagnosis: {diag['status']} ({effects})")
    errors = {r['kind']: r['metrics']['error'] for r in compared['runs']}
    cfc = diag['ros']['filter_cfc']
    how = f'CFC {cfc} filtered model' if cfc else 'unfiltered model'
    if 'baseline' in errors and 'extended' in errors:
        before, after = errors['baseline'], errors['extended']
        print(f'  from the MCAP ({how}): baseline {before:.4f} m/s² -> extended {after:.4f} '
              f'm/s² ({100 * (after / before - 1):+.1f} %)')
        ref = diag['linear_reference']['error']
        print(f'  the diagnosis judged the extended model against the refitted linear chain: '
              f'{ref:.4f} m/s² ({100 * (after / ref - 1):+.1f} %)')
    else:
        print(f"  from the MCAP: runs {', '.join(errors)} only (see logger.log)")
    print(f"  diagnosis: {out / 'diagnosis.json'}, {out / 'diagnosis.md'}")
    print(f"  compare: {out / 'compare.json'}")


def bench_env(domain_id: int | None) -> dict:
    """Return the nodes' environment.

    The chosen domain (--domain-id, else ROS_DOMAIN_ID, else one of the bench's own), discovery
    on this machine unless the user chose a range.
    """
    env = source_env()
    if domain_id is None:
        domain_id = int(env.get('ROS_DOMAIN_ID') or 50 + os.getpid() % 50)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.pop('ROS_LOCALHOST_ONLY', None)  # deprecated, conflicts with the range
    return env


def source_env() -> dict:
    """Return this environment with the package's source importable first, output unbuffered."""
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    src = str(Path(mkm_ros.__file__).resolve().parent.parent)
    env['PYTHONPATH'] = src + (os.pathsep + env['PYTHONPATH'] if env.get('PYTHONPATH') else '')
    return env


def prepare(args):
    """Check everything the nodes would refuse: one error line here, not in four processes.

    Returns (config path, overrides, problem, results folder).
    """
    config = Path(args.config) if args.config else default_config_path()
    overrides = bench_overrides(args)
    if args.simulators < 1:
        raise InputError(f'--simulators: need at least 1 (got {args.simulators})')
    if not 0 <= args.stream_priority <= 99:
        raise InputError(f'--stream-priority: must be 0..99 (got {args.stream_priority})')
    if args.real_time_factor < 0:
        raise InputError(f'--real-time-factor: must be >= 0 (got {args.real_time_factor})')
    check_bench_id(args.bench_id)
    settings = load_settings(config, overrides)
    problem = build_problem(settings, load_acd(settings['acd'] or None))
    out = Path(args.out) if args.out else Path('results') / time.strftime('%Y%m%d_%H%M%S')
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f'--out {out}: cannot create ({exc.strerror})') from None
    return config, overrides, problem, out.resolve()


def run_graph(args, config: Path, overrides: dict, out: Path) -> str:
    """Start the bench's graph, wait for the optimizer, stop the rest.

    Writes the params files into out; returns the first simulator's full name.
    """
    inputs = [('--config', config)]
    write_text(out / 'params.yaml', config.read_text(), inputs, 'params.yaml')
    param_files = ['--params-file', str(out / 'params.yaml')]
    if overrides:
        write_text(out / 'overrides.yaml', params_yaml(overrides), inputs, 'overrides.yaml')
        param_files += ['--params-file', str(out / 'overrides.yaml')]
    namespace = args.namespace.strip('/')
    bench_id = args.bench_id or new_bench_id()
    specs = bench_graph(
        bench_id=bench_id, simulators=args.simulators, namespace=namespace,
        output_dir=str(out), result_json=str(out / 'result.json'),
        final_real_time_factor=args.real_time_factor, stream_priority=args.stream_priority,
        mode=args.mode, diagnose=args.diagnose, diagnosis_json=str(out / 'diagnosis.json'),
        diagnosis_report=str(out))
    write_text(out / 'nodes.yaml', node_params_yaml(specs, namespace), inputs, 'nodes.yaml')
    env = bench_env(args.domain_id)
    print(f"bench {bench_id}: {args.simulators} simulator(s), ROS_DOMAIN_ID "
          f"{env['ROS_DOMAIN_ID']}, results in {out}")

    def command(spec):
        ns = ['-r', f'__ns:=/{namespace}'] if namespace else []
        return node_command(spec.executable) + [
            '--ros-args', '-r', f'__node:={spec.name}', *ns,
            *(param_files if spec.shared else []), '--params-file', str(out / 'nodes.yaml')]

    *others, last = specs
    sims = [fqn(namespace, s.name) for s in others if s.executable == 'simulator']
    for stale in ('result.json', 'diagnosis.json'):  # an earlier run's, in a reused --out
        (out / stale).unlink(missing_ok=True)
    procs: list[Proc] = []
    status = None
    try:
        for spec in others:
            procs.append(Proc(spec.name, command(spec), env, out / f'{spec.name}.log'))
        wait_for_graph(sims, procs, int(env['ROS_DOMAIN_ID']), START_TIMEOUT_S)
        opt = Proc(last.name, command(last), env, out / 'optimizer.log', echo=True)
        procs.append(opt)
        try:
            status = opt.popen.wait(args.timeout)
        except subprocess.TimeoutExpired:
            opt.stop()
            raise InputError(f'--timeout: the optimizer did not finish within {args.timeout:g} s '
                             f'(log {opt.log})') from None
        opt.stop()
    finally:
        # the optimizer has ended; stop the rest (logger last, so it gets everything)
        for p in sorted(procs, key=lambda p: p.name == 'logger'):
            code = p.stop()
            if code not in (0, None, -signal.SIGINT) and p.name != 'optimizer':
                print(f'bench: warning: {p.name} ended with status {code} (log {p.log})',
                      file=sys.stderr)
    if status != 0:
        raise InputError(f'optimizer failed with status {status} (log {out / "optimizer.log"})')
    if not (out / 'result.json').is_file():  # stopped from outside (SIGINT): a clean exit
        raise InputError(f'the optimizer ended without a result (interrupted?) (log '
                         f'{out / "optimizer.log"})')
    return sims[0]


def run(args) -> int:
    config, overrides, problem, out = prepare(args)
    simulator = run_graph(args, config, overrides, out)
    result = json.loads((out / 'result.json').read_text())
    mcaps = sorted(out.glob('*.mcap'), key=lambda f: f.stat().st_mtime)
    mcap = mcaps[-1] if mcaps else None
    plots = plot_results(out, problem, result, mcap, simulator)
    compared = None
    if args.diagnose:
        if mcap is None:
            raise InputError(f'--diagnose: no MCAP recording to compare (log '
                             f'{out / "logger.log"})')
        compared = compare_recording(out, mcap, config, overrides)
    print('\nbench summary')
    body = result.get('metrics', {}).get('body_accel_rmse_mps2', result['error'])
    what = ('RMSE body acceleration' if len(result['objective']['signals']) == 1 else
            f"objective: {', '.join(result['objective']['signals'])}; body acceleration RMSE "
            f'{body:.4f} m/s²')
    print(f"  error ({what}): {result['error']:.4f} m/s²  "
          f"[{result['pso']['particles']} x {result['pso']['iterations']}, "
          f"fit {result['wall_time_s']:.2f} s, "
          f"{result['ros']['time_per_evaluation_s'] * 1e3:.3f} ms/evaluation, "
          f"{result['ros']['mode']} mode]")
    print('  parameters: ' + ', '.join(f'{n}={v:.5g}' for n, v in result['parameters'].items()))
    print(f'  MCAP:    {mcap if mcap else "none (see logger.log)"}')
    print(f"  result:  {out / 'result.json'}")
    print(f"  plots:   {', '.join(Path(f).name for f in plots)}")
    if compared is not None:
        print_diagnosis(out, compared)
    return 0


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        return run(args)
    except InputError as exc:
        print(f'bench: error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('bench: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    raise SystemExit(main())
