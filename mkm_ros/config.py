"""Bench configuration: one parameter schema for the ROS nodes and the offline commands.

Config files are ROS 2 parameter YAML (``node_name: ros__parameters: {...}``; ``/**`` applies to
every node). Nested keys flatten to dotted names (``pso.particles``), exactly as ROS 2 does, so a
file works for ``--params-file`` and for ``mkm --config``. Values are SI.

The fitted parameters are ``k1..kE`` (N/m) and ``c1..cE`` (N·s/m), one scalar each, so
``--set k1=33270``, ``-p k1:=33270.0`` and a ``SetParameters`` call all name the same thing.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mkm_ros.errors import InputError
from mkm_ros.files import CONFIG_LIMIT, read_text
from mkm_ros.model.chain import PAPER_C_INIT, PAPER_K_INIT, Chain, preset

PACKAGE_CONFIG_DIR = Path(__file__).resolve().parent.parent / 'config'


@dataclass(frozen=True)
class Param:
    """One parameter: default, meaning, units, range, and whether it may change mid-run."""

    default: Any
    description: str
    units: str = ''
    low: float | None = None
    high: float | None = None
    read_only: bool = False
    choices: tuple[str, ...] = ()


# Everything a run needs apart from k and c. Ranges are checked on load and by the nodes.
SCHEMA: dict[str, Param] = {
    'acd': Param('', 'crash data file (ACD CSV or NHTSA .EV5); empty = bundled NHTSA test 10146'),
    'model.preset': Param('mkm7', 'chain preset', choices=('mkm7', 'two_mass', 'single_kelvin'),
                          read_only=True),
    'model.masses_kg': Param([], 'masses rear (body) to front; empty = the preset masses', 'kg',
                             1.0e-3, 1.0e5, read_only=True),
    'model.scale_to_test_mass': Param(True, 'scale the masses to the ACD test_mass_kg, keeping '
                                      'their proportions', read_only=True),
    'scenario.kind': Param('barrier', "'barrier': vehicle at v0 into a rigid barrier; 'force': "
                           'force step on the front mass (the paper)',
                           choices=('barrier', 'force')),
    'scenario.v0_mps': Param(0.0, 'impact speed; 0 = from the ACD impact_speed_mps', 'm/s',
                             0.0, 100.0),
    'scenario.force_N': Param(50.0e3, 'force-scenario step magnitude (pushes the front rearwards)',
                              'N', 0.0, 1.0e8),
    'scenario.duration_s': Param(0.0, 'simulated time; 0 = to the end of the ACD window', 's',
                                 0.0, 10.0),
    'scenario.max_duration_s': Param(2.0, 'longest simulated window allowed (a crash pulse '
                                     'lasts < 0.3 s; a longer record is usually time in ms): '
                                     'raise it to fit a longer record on purpose', 's',
                                     0.01, 10.0),
    'scenario.dt_s': Param(1.0e-3, 'output step (1 kHz)', 's', 1.0e-5, 0.01),
    'scenario.substeps': Param(1, 'internal steps per output step', '', 1, 1000),
    'objective.window_end_s': Param(0.0, 'end of the ACD window scored; 0 = end of data/duration',
                                    's', 0.0, 10.0),
    'objective.deformation_weight': Param(0.0, 'weight of the deformation (crush) in the '
                                          'objective, normalised like every signal', '',
                                          0.0, 100.0),
    'objective.weights.body_accel': Param(1.0, 'weight of the body acceleration (m1); the error '
                                          'is expressed in it', '', 1.0e-6, 100.0),
    'objective.weights.barrier_force': Param(1.0, 'weight of the barrier force (barrier scenario: '
                                             'the force on the front mass), fitted where the '
                                             'record has it', '', 0.0, 100.0),
    'objective.weights.engine_accel': Param(0.0, 'weight of the engine acceleration (the engine '
                                            'mass, mkm7 m4)', '', 0.0, 100.0),
    'model.engine_mass': Param(0, 'engine mass number for the engine acceleration (1 = m1); '
                               '0 = the preset (mkm7 m4, two_mass m2)', '', 0, 1000,
                               read_only=True),
    'polish.method': Param('lsq', "after the PSO: 'lsq' bounded least squares from the best "
                           "particles, 'none' the PSO result as is (the paper)",
                           choices=('lsq', 'none')),
    'polish.starts': Param(4, 'polish starts: the swarm best and other good distinct particles',
                           '', 1, 1000),
    'polish.max_iterations': Param(60, 'residual evaluations per polish start', '', 1, 100000),
    'bounds.k_min': Param([1.0e4], 'lower bound of k1..kE (one value = all)', 'N/m', 0.0),
    'bounds.k_max': Param([1.0e8], 'upper bound of k1..kE (one value = all)', 'N/m', 0.0),
    'bounds.c_min': Param([1.0e2], 'lower bound of c1..cE (one value = all)', 'N·s/m', 0.0),
    'bounds.c_max': Param([1.0e6], 'upper bound of c1..cE (one value = all)', 'N·s/m', 0.0),
    'bounds.log_space': Param(True, 'search k and c in log10 space (they span decades)'),
    'pso.particles': Param(40, 'swarm size Np', '', 1, 100000),
    'pso.iterations': Param(80, 'iterations Ni', '', 1, 100000),
    'pso.inertia': Param(0.9, 'inertia weight iw (start value if inertia_end > 0)', '', 0.0, 2.0),
    'pso.inertia_end': Param(0.0, 'final inertia for a linearly decreasing schedule; 0 = constant',
                             '', 0.0, 2.0),
    'pso.c1': Param(2.0, 'cognitive coefficient', '', 0.0, 10.0),
    'pso.c2': Param(2.0, 'social coefficient', '', 0.0, 10.0),
    'pso.velocity_limit': Param(0.5, 'largest step per iteration, as a fraction of the search '
                                'range',
                                '', 0.0, 1.0),
    'pso.constriction': Param(False, 'Clerc-Kennedy constriction (w 0.7298, c1 = c2 1.49618)'),
    'pso.seed': Param(1, 'random seed: same seed, same result', '', 0, 2 ** 31 - 1),
}


def k_name(i: int) -> str:
    return f'k{i + 1}'


def c_name(i: int) -> str:
    return f'c{i + 1}'


MAX_ALIASES = 100  # YAML aliases (*name) in one file: enough to share a block, no bomb
MAX_NODES = 100_000  # values in one file once aliases are expanded
NUMBER = re.compile(r'[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?')


def as_number(value: Any) -> Any:
    """value, or the float it spells when it is a decimal or scientific-notation string.

    YAML 1.1 (PyYAML, and ROS 2's own parser) reads ``1e5`` (no dot) as a string: wherever
    a number is expected such a string is taken as the number it spells. 'nan', 'inf' and
    anything else stay strings (and are refused by the type checks).
    """
    if isinstance(value, str) and NUMBER.fullmatch(value.strip()):
        return float(value)
    return value


def flatten(tree: dict, prefix: str = '') -> dict[str, Any]:
    """Nested dict → dotted names, as ROS 2 flattens parameter YAML."""
    out: dict[str, Any] = {}
    for key, val in tree.items():
        name = f'{prefix}{key}'
        if isinstance(val, dict):
            out.update(flatten(val, name + '.'))
        else:
            out[name] = val
    return out


def _safe_yaml(text: str, name: str) -> Any:
    """yaml.safe_load with at most MAX_ALIASES aliases and MAX_NODES expanded values."""
    import yaml

    class Loader(yaml.SafeLoader):
        aliases = 0

        def compose_node(self, parent, index):
            if self.check_event(yaml.AliasEvent):
                Loader.aliases += 1
                if Loader.aliases > MAX_ALIASES:
                    raise InputError(f'{name}: more than {MAX_ALIASES} YAML aliases (*name)')
            return super().compose_node(parent, index)

        def compose_mapping_node(self, anchor):
            # a key given twice: PyYAML keeps the last one without a word. Checked as written,
            # before merges (<<) copy keys in: a key overriding a merged one is no repeat
            node = super().compose_mapping_node(anchor)
            seen = {}
            for key, _ in node.value:
                if isinstance(key, yaml.ScalarNode) and key.value != '<<':
                    line = key.start_mark.line + 1
                    if (key.tag, key.value) in seen:
                        raise InputError(f'{name}: line {line}: key {key.value!r} given again '
                                         f'(first on line {seen[key.tag, key.value]}): keep one')
                    seen[key.tag, key.value] = line
            return node

    try:
        doc = yaml.load(text, Loader=Loader)  # a SafeLoader: plain data types only
    except yaml.YAMLError as exc:
        raise InputError(f'{name}: not valid YAML ({str(exc).splitlines()[0]})') from None
    except RecursionError:
        raise InputError(f'{name}: YAML nested too deeply') from None
    stack, seen = [doc], 0
    while stack:  # the expanded size: shared (aliased) nodes count every time they appear
        node = stack.pop()
        seen += 1
        if seen > MAX_NODES:
            raise InputError(f'{name}: more than {MAX_NODES} values once its YAML aliases are '
                             'expanded')
        if isinstance(node, dict):
            stack.extend(node.values())
        elif isinstance(node, list):
            stack.extend(node)
    return doc


def _parameters_of(name: str, key: str, section: Any) -> dict[str, Any]:
    """Return the flat ros__parameters of one node section, type-checked."""
    if not isinstance(section, dict) or 'ros__parameters' not in section:
        raise InputError(f"{name}: section '{key}' has no ros__parameters")
    params = section['ros__parameters']
    if params is None:
        return {}
    if not isinstance(params, dict):
        raise InputError(f"{name}: '{key}: ros__parameters' must be a mapping of names to "
                         f'values (got a {type(params).__name__})')
    flat = flatten(params)
    for pname, val in flat.items():
        vals = val if isinstance(val, list) else [val]
        if any(isinstance(v, (dict, list)) for v in vals) or any(
                not isinstance(v, (bool, int, float, str)) for v in vals):
            raise InputError(f'{name}: parameter {pname} must be a number, string, boolean or '
                             'a list of them')
    return flat


def read_params_file(path: str | Path, node_name: str | None = None) -> dict[str, Any]:
    """Flat parameters from a ROS 2 parameter YAML: ``/**`` first, then ``node_name``'s own.

    The file must be a regular UTF-8 file of at most CONFIG_LIMIT bytes (files.read_text);
    aliases are limited (MAX_ALIASES, MAX_NODES) and every value is type-checked.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f'{p}: config file not found')
    doc = _safe_yaml(read_text(p, 'config', CONFIG_LIMIT), str(p))
    if not isinstance(doc, dict):
        raise InputError(f'{p}: expected ROS 2 parameter YAML (node_name: ros__parameters: ...)')
    params: dict[str, Any] = {}
    keys = ['/**'] + ([node_name, '/' + node_name] if node_name else [])
    if not any(k in doc for k in keys):
        keys = list(doc)  # a file for one named node is fine for the offline commands
    for key in keys:
        if doc.get(key) is not None:
            params.update(_parameters_of(str(p), str(key), doc[key]))
    return params


def default_config_path(name: str = 'barrier_nhtsa.yaml') -> Path:
    """Find a config shipped with the package: source tree, install share/, ament index."""
    here = Path(__file__).resolve().parent
    candidates = [PACKAGE_CONFIG_DIR / name]
    if len(here.parents) > 3:
        # install/mkm_ros/lib/pythonX.Y/site-packages/mkm_ros -> install/mkm_ros/share
        candidates.append(here.parents[3] / 'share' / 'mkm_ros' / 'config' / name)
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory('mkm_ros')) / 'config' / name)
    except Exception:  # noqa: BLE001 - no ament index for this package: the paths above decide
        pass
    for path in candidates:
        if path.is_file():
            return path
    raise InputError(f'{name}: packaged config not found (looked in '
                     f'{", ".join(str(p.parent) for p in candidates)})')


def parse_value(text: str) -> Any:
    """Parse a ``--set NAME=VALUE`` value: YAML scalar or list (``true``, ``[1, 2]``).

    Numbers in scientific notation without a dot (``1e5``) are strings to YAML 1.1; the type
    checks of load_settings take them as numbers (as_number).
    """
    if len(text) > 10_000:
        raise InputError(f'--set: value longer than 10000 characters ({len(text)})')
    try:
        value = _safe_yaml(text, '--set value')
    except InputError:
        return text
    return value if isinstance(value, (bool, int, float, str, list)) or value is None else text


def parse_overrides(items) -> dict[str, Any]:
    """NAME=VALUE strings (``--set``) as {name: value} overrides (values: parse_value)."""
    overrides = {}
    for item in items:
        if '=' not in item:
            raise InputError(f"--set: expected NAME=VALUE (got '{item}')")
        name, value = item.split('=', 1)
        overrides[name.strip()] = parse_value(value)
    return overrides


@dataclass
class Settings:
    """Validated flat parameters (SCHEMA names plus k1..kE, c1..cE)."""

    values: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, name):
        return self.values[name]

    def base_chain(self) -> Chain:
        ch = preset(str(self['model.preset']))
        masses = list(self['model.masses_kg'] or [])
        if masses:
            names = (ch.names if len(ch.names) == len(masses)
                     else tuple(f'm{i + 1}' for i in range(len(masses))))
            ch = Chain(tuple(float(m) for m in masses), names, ch.preset)
        return ch

    def initial_kc(self, n_elements: int) -> tuple[np.ndarray, np.ndarray]:
        k = np.array([float(self.values[k_name(i)]) for i in range(n_elements)])
        c = np.array([float(self.values[c_name(i)]) for i in range(n_elements)])
        return k, c


def _default_kc(n_elements: int, name: str) -> float:
    i = int(name[1:]) - 1
    table = PAPER_K_INIT if name[0] == 'k' else PAPER_C_INIT
    return float(table[i]) if n_elements == len(PAPER_K_INIT) else float(table[0])


def _check(name: str, val: Any, spec: Param) -> Any:
    dflt = spec.default
    if not isinstance(dflt, str):
        val = [as_number(v) for v in val] if isinstance(val, list) else as_number(val)
    if isinstance(dflt, bool):
        if not isinstance(val, bool):
            raise InputError(f'{name}: must be true or false (got {val!r})')
        return val
    if isinstance(dflt, list):
        vals = val if isinstance(val, (list, tuple)) else [val]
        out = []
        for v in vals:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise InputError(f'{name}: values must be finite numbers (got {v!r})')
            if spec.low is not None and v < spec.low:
                raise InputError(f'{name}: values must be >= {spec.low:g} (got {v:g})')
            if spec.high is not None and v > spec.high:
                raise InputError(f'{name}: values must be <= {spec.high:g} (got {v:g})')
            out.append(float(v))
        return out
    if isinstance(dflt, str):
        if not isinstance(val, str):
            raise InputError(f'{name}: must be a string (got {val!r})')
        if spec.choices and val not in spec.choices:
            raise InputError(f"{name}: must be one of {', '.join(spec.choices)} (got '{val}')")
        return val
    if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
        raise InputError(f'{name}: must be a finite number (got {val!r})')
    if isinstance(dflt, int) and float(val) != int(val):
        raise InputError(f'{name}: must be a whole number (got {val!r})')
    if spec.low is not None and val < spec.low:
        raise InputError(f'{name}: must be >= {spec.low:g} (got {val:g})')
    if spec.high is not None and val > spec.high:
        raise InputError(f'{name}: must be <= {spec.high:g} (got {val:g})')
    return int(val) if isinstance(dflt, int) else float(val)


def check_kc(name: str, val: Any) -> float:
    """Check a stiffness (N/m) or damping (N·s/m) value: finite and > 0."""
    val = as_number(val)
    if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
        raise InputError(f'{name}: must be a finite number (got {val!r})')
    if val <= 0:
        what = 'stiffness' if name.startswith('k') else 'damping'
        raise InputError(f'{name}: {what} must be > 0 (got {val:g})')
    return float(val)


def load_settings(path: str | Path | None = None, overrides: dict[str, Any] | None = None,
                  node_name: str | None = None) -> Settings:
    """Defaults ← config file ← overrides, validated. Unknown names are an error."""
    raw: dict[str, Any] = {}
    if path is not None:
        raw.update(read_params_file(path, node_name))
    raw.update(overrides or {})
    values = {name: spec.default for name, spec in SCHEMA.items()}
    kc = {}
    for name, val in raw.items():
        if name in SCHEMA:
            values[name] = _check(name, val, SCHEMA[name])
        elif len(name) > 1 and name[0] in 'kc' and name[1:].isdigit():
            kc[name] = check_kc(name, val)
        else:
            where = f' in {path}' if path is not None and name not in (overrides or {}) else ''
            raise InputError(f"{name}: unknown parameter{where}")
    settings = Settings(values)
    n_el = settings.base_chain().n_elements
    for name in kc:
        if int(name[1:]) > n_el or int(name[1:]) < 1:
            raise InputError(f'{name}: the chain has only {n_el} elements')
    for i in range(n_el):
        for name in (k_name(i), c_name(i)):
            values[name] = kc.get(name, _default_kc(n_el, name))
    if values['scenario.kind'] == 'force' and values['scenario.duration_s'] == 0.0:
        values['scenario.duration_s'] = 0.5
    return settings


def simulated_window_s(settings: Settings, record_end_s: float, source: str) -> float:
    """Return the simulated duration [s] on the scenario.dt_s grid.

    That is scenario.duration_s, else the scored window (objective.window_end_s, else the end
    of the record at record_end_s).

    InputError when it is longer than scenario.max_duration_s (default 2 s; a crash pulse
    lasts < 0.3 s, so a longer record is most often time written in ms), naming the options
    that allow it on purpose.
    """
    dt = settings['scenario.dt_s']
    duration = settings['scenario.duration_s']
    limit = settings['scenario.max_duration_s']
    allow = (f'to simulate longer on purpose, --set scenario.max_duration_s=<s> (at most '
             f"{SCHEMA['scenario.max_duration_s'].high:g} s)")
    if duration > limit:
        raise InputError(f'scenario.duration_s: {duration:g} s is longer than '
                         f'scenario.max_duration_s = {limit:g} s; {allow}')
    if duration == 0.0:
        window_end = settings['objective.window_end_s']
        end = window_end if window_end > 0 else float(record_end_s)
        if end > limit:
            hint = (f'time written in ms? ({end:g} ms = {end / 1e3:g} s)' if end / 1e3 <= limit
                    else 'a unit mistake in time_s?')
            raise InputError(f'{source}: the record runs to t = {end:g} s, longer than the '
                             f'{limit:g} s of scenario.max_duration_s (a crash pulse lasts < '
                             f'0.3 s): {hint}; to score only its start, --set '
                             f'objective.window_end_s=<s>; {allow}')
        duration = np.floor(end / dt + 1e-9) * dt
    return float(duration)
