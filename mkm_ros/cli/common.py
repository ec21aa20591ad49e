"""Options and helpers shared by the `mkm` verbs: config, crash data, inputs and outputs."""
from __future__ import annotations

from pathlib import Path

from mkm_ros.config import Settings, default_config_path, load_settings, parse_overrides
from mkm_ros.data.acd import AcdData
from mkm_ros.data.load import input_files, load_acd
from mkm_ros.fitting.problem import FitProblem, build_problem
from mkm_ros.reporting.output import Outputs
from mkm_ros.reporting.progress import Progress, info


def add_config_arguments(p, acd: bool = True, pso: bool = False) -> None:
    """--config, --scenario, --set (and --acd; the PSO flags when pso)."""
    p.add_argument('--config', metavar='CFG', help='ROS 2 parameter YAML (default: the barrier '
                   'config of the bundled NHTSA test)')
    p.add_argument('--scenario', choices=('force', 'barrier'), help='override scenario.kind')
    p.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                   help='override a parameter, SI units (e.g. --set k1=33270)')
    if acd:
        p.add_argument('--acd', metavar='FILE', help='crash data: ACD CSV or NHTSA .EV5 '
                       '(default: the config, else the bundled NHTSA test 10146)')
    if pso:
        p.add_argument('--particles', type=int, help='PSO swarm size Np')
        p.add_argument('--iterations', type=int, help='PSO iterations Ni')
        p.add_argument('--inertia', type=float, help='PSO inertia weight iw')
        p.add_argument('--seed', type=int, help='PSO random seed')


def overrides_from_args(args) -> dict:
    """--set NAME=VALUE pairs, --scenario and the PSO flags as config overrides (SI units)."""
    overrides = parse_overrides(args.set)
    if getattr(args, 'scenario', None):
        overrides['scenario.kind'] = args.scenario
    for opt, name in (('particles', 'pso.particles'), ('iterations', 'pso.iterations'),
                      ('inertia', 'pso.inertia'), ('seed', 'pso.seed')):
        if getattr(args, opt, None) is not None:
            overrides[name] = getattr(args, opt)
    return overrides


def config_path_from_args(args) -> Path:
    """--config, else the packaged barrier config."""
    return Path(args.config) if getattr(args, 'config', None) else default_config_path()


def settings_from_args(args) -> Settings:
    """Load and validate the settings of --config, --set and the PSO flags."""
    return load_settings(config_path_from_args(args), overrides_from_args(args))


def acd_path_from_args(args, settings: Settings) -> str | None:
    """--acd, else the config's acd, else None (the bundled NHTSA test)."""
    return getattr(args, 'acd', None) or settings['acd'] or None


def acd_from_args(args, settings: Settings) -> AcdData:
    """Load the crash data the verb works on."""
    return load_acd(acd_path_from_args(args, settings))


def outputs_from_args(args, settings: Settings, extra=()) -> Outputs:
    """Start the verb's Outputs, protecting the config, the crash data and extra.

    extra: more (label, path) inputs; no output of the verb may replace any of them.
    """
    inputs = [('--config', config_path_from_args(args))]
    inputs += [('--acd', f) for f in input_files(acd_path_from_args(args, settings))]
    return Outputs(inputs + list(extra))


def problem_from_args(args, settings: Settings | None = None) -> FitProblem:
    """Build the verb's fit problem; its notes are printed as `mkm:` lines."""
    settings = settings or settings_from_args(args)
    problem = build_problem(settings, acd_from_args(args, settings))
    for note in problem.notes:
        info(note)
    return problem


def progress_bar(label: str, total: int, quiet: bool = False) -> Progress:
    """Make a progress bar on stderr (off with --quiet or when stderr is no terminal)."""
    return Progress(label, total, enabled=False if quiet else None)


def plot_stem(out: Outputs, args, json_path: Path | None, default: str) -> Path | None:
    """Return the STEM of the plots, or None when neither --plots nor --json is given.

    In --plots DIR (claimed as a folder) or beside --json, named after --json (else default).
    """
    if getattr(args, 'plots', None):
        folder = out.claim_folder(args.plots, '--plots')
    elif json_path is not None:
        folder = json_path.parent
    else:
        return None
    return folder / (json_path.stem if json_path is not None else default)
