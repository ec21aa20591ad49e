"""The paper's PSO parameter study (appendices A-C: Ni, Np, iw) over seeds, and campaigns.

Campaigns are sets of independent fits. No ROS, no Dask: tasks are small picklable values that
``run_fit_task`` turns into a fit wherever it runs (``mkm_ros.fitting.engine`` distributes them).
The significance tests are scipy.stats'; the tables and the report are in
``mkm_ros.reporting.study``.

error: RMSE of vehicle-body acceleration, model vs ACD, m/s² (``mkm_ros.fitting.problem.score``).
"""
from __future__ import annotations

import dataclasses
import functools
import glob
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy import stats

from mkm_ros.config import Settings, load_settings
from mkm_ros.data.load import load_acd
from mkm_ros.errors import InputError
from mkm_ros.fitting.fit import fit
from mkm_ros.fitting.problem import FitProblem, build_problem

ALPHA = 0.05  # two-sided significance level of the Welch t-test between two settings
MOST_RUNS = 0.5  # a parameter on its bound in more than this fraction of runs is reported


@dataclass(frozen=True)
class Setting:
    """One PSO setting of the study: iterations Ni, particles Np, inertia weight iw."""

    iterations: int
    particles: int
    inertia: float

    @property
    def label(self) -> str:
        return f'Ni={self.iterations} Np={self.particles} iw={self.inertia:g}'

    def overrides(self) -> dict[str, Any]:
        return {'pso.iterations': self.iterations, 'pso.particles': self.particles,
                'pso.inertia': self.inertia}


@dataclass(frozen=True)
class Sweep:
    """One appendix of the paper: ``field`` of the base Setting takes each of ``values``."""

    name: str  # 'Ni', 'Np', 'iw'
    field: str  # Setting field it varies
    values: tuple

    def settings(self, base: Setting) -> list[Setting]:
        return [dataclasses.replace(base, **{self.field: v}) for v in self.values]


PAPER_BASE = Setting(iterations=80, particles=40, inertia=0.9)
# the paper's procedure: PSO only, no polish (its tables compare PSO settings), on the body
# acceleration alone; a study's own overrides come after these
PAPER_PROCEDURE = (('polish.method', 'none'), ('objective.weights.barrier_force', 0.0))
PAPER_SWEEPS = (Sweep('Ni', 'iterations', (40, 60, 80, 100)),
                Sweep('Np', 'particles', (20, 30, 40, 50)),
                Sweep('iw', 'inertia', (0.9, 1.0, 1.1, 1.2)))
# The paper's single-run errors (appendices A-C; its "error" is undefined, no seeds or repeats).
PAPER_ERRORS = {'Ni': {40: 12.41, 60: 12.22, 80: 12.15, 100: 12.19},
                'Np': {20: 12.24, 30: 12.26, 40: 12.19, 50: 12.34},
                'iw': {0.9: 12.15, 1.0: 12.21, 1.1: 12.18, 1.2: 12.20}}
PAPER_TABLE2_ERROR = 12.10  # Table 2: the same Ni=80, Np=40, iw=0.9 once more
# Table 3, MKM row against the paper's own (unpublished) ACD: model peak, % error
PAPER_TABLE3_MKM = {'peak_accel_mps2': (332.75, 1.08), 'dynamic_crush_m': (0.75, 0.37)}


# -- one fit task ----------------------------------------------------------------------------
@dataclass(frozen=True)
class FitTask:
    """Inputs of one fit, small enough to ship to a worker: the fit is built there.

    config: ROS 2 parameter YAML path; acd: crash-data path (None = the config's, else the
    bundled NHTSA test); overrides: (name, value) pairs applied over the config (SI units).
    """

    config: str
    acd: str | None = None
    overrides: tuple[tuple[str, Any], ...] = ()
    name: str = ''

    def settings(self) -> Settings:
        return load_settings(self.config, dict(self.overrides))

    def problem(self) -> FitProblem:
        settings = self.settings()
        return build_problem(settings, load_acd(self.acd or settings['acd'] or None))


def _peaks(metrics: dict) -> dict:
    pulse = metrics.get('pulse') or {}
    return {k: dict(pulse[k]) for k in ('peak_accel_mps2', 'dynamic_crush_m') if k in pulse}


def run_fit_task(task: FitTask) -> dict:
    """Build the problem of ``task``, fit it, return a small dict (SI units, plain types).

    Keys: error (m/s²), parameters, history (best error per iteration), on_bound, bound_side
    ({name: 'lower' | 'upper'} of the on-bound ones), seed,
    wall_time_s (PSO only), deformation_rmse_m, iso18571 (overall, grade), peaks (model, data,
    error_pct of peak acceleration and peak crush), warnings (collected, not shown).
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')  # BoundWarnings collected here, not printed on a worker
        problem = task.problem()
        result = fit(problem)
    m = result.metrics
    x = problem.vector(result.parameters)
    side = {n: 'upper' if problem.upper[i] - x[i] < x[i] - problem.lower[i] else 'lower'
            for i, n in enumerate(problem.names) if n in result.on_bound}
    return {'error': result.error, 'parameters': result.parameters,
            'history': [float(h) for h in result.history], 'on_bound': list(result.on_bound),
            'bound_side': side,
            'seed': problem.pso.seed, 'wall_time_s': result.wall_time_s,
            'deformation_rmse_m': m.get('deformation_rmse_m'),
            'iso18571': {'overall': m['iso18571']['overall'], 'grade': m['iso18571']['grade']},
            'peaks': _peaks(m), 'warnings': [str(w.message) for w in caught]}


# -- the study ---------------------------------------------------------------------------------
@dataclass
class StudyPlan:
    """Every (setting, seed) of the sweeps once: a setting shared by sweeps is fitted once."""

    config: str
    acd: str | None
    seeds: tuple[int, ...]
    sweeps: tuple[Sweep, ...] = PAPER_SWEEPS
    base: Setting = PAPER_BASE
    overrides: tuple[tuple[str, Any], ...] = ()
    runs: list[tuple[Setting, int]] = field(default_factory=list)
    tasks: list[FitTask] = field(default_factory=list)

    @property
    def scenario(self) -> str:
        return Path(self.config).stem

    @property
    def settings(self) -> list[Setting]:
        return list(dict.fromkeys(s for sw in self.sweeps for s in sw.settings(self.base)))

    def problem(self) -> FitProblem:
        """Build the study's fit problem, PSO options aside, to re-simulate the best runs."""
        return FitTask(self.config, self.acd, PAPER_PROCEDURE + self.overrides).problem()

    @functools.cached_property
    def objective_names(self) -> tuple[str, ...]:
        """The signals the study's error scores: ('body_accel',) unless --set weights others."""
        return tuple(self.problem().objective.names)


def plan_study(config, acd=None, seeds: Sequence[int] = range(1, 11),
               sweeps: Sequence[Sweep] = PAPER_SWEEPS, base: Setting = PAPER_BASE,
               overrides: dict | None = None) -> StudyPlan:
    """Tasks for every distinct setting of ``sweeps`` around ``base`` x ``seeds``.

    config, acd: paths (made absolute: workers may not share the caller's folder); acd None =
    the config's, else the bundled NHTSA test. overrides: config parameters other than the
    PSO Ni, Np, iw and seed, which the study sets. Config and crash data are checked here.
    """
    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise InputError('--seeds: need at least one seed')
    extra = tuple((overrides or {}).items())
    for name, _ in extra:
        if name in ('pso.iterations', 'pso.particles', 'pso.inertia', 'pso.seed'):
            raise InputError(f'{name}: set by the study itself; change the sweeps instead')
    plan = StudyPlan(_absolute(config), None if acd is None else _absolute(acd), seeds,
                     tuple(sweeps), base, extra)
    # builds the problem: a bad config or crash-data file fails here, once, before any work;
    # the report's error names then come without building it again
    plan.objective_names
    for setting in plan.settings:
        for seed in seeds:
            over = (PAPER_PROCEDURE + extra + tuple(setting.overrides().items())
                    + (('pso.seed', seed),))
            plan.runs.append((setting, seed))
            plan.tasks.append(FitTask(plan.config, plan.acd, over,
                                      f'{plan.scenario} {setting.label} seed {seed}'))
    for task in (plan.tasks[i] for i in range(0, len(plan.tasks), len(seeds))):
        task.settings()  # each setting's values (and the first seed) in range, before any work
    plan.tasks[-1].settings()  # the last seed too
    return plan


def _absolute(path) -> str:
    return str(Path(path).expanduser().resolve())


@dataclass
class SettingStats:
    """Errors over the seeds of one setting (m/s²) and its best run."""

    setting: Setting
    seeds: list[int]
    errors: np.ndarray
    runs: list[dict]
    failures: list[str]

    @property
    def n(self) -> int:
        return len(self.errors)

    @property
    def mean(self) -> float:
        return float(np.mean(self.errors)) if self.n else math.nan

    @property
    def std(self) -> float:
        return float(np.std(self.errors, ddof=1)) if self.n > 1 else math.nan

    @property
    def best_index(self) -> int:
        return int(np.argmin(self.errors))

    @property
    def best(self) -> dict:
        return self.runs[self.best_index]


@dataclass
class StudyResult:
    plan: StudyPlan
    stats: dict[Setting, SettingStats]

    def failures(self) -> list[str]:
        return [f for st in self.stats.values() for f in st.failures]


def collect(plan: StudyPlan, outcomes: Sequence) -> StudyResult:
    """Group the outcomes by setting; failed runs are listed, not averaged.

    outcomes: engine.TaskOutcome or anything with .ok/.result/.error, in the order of
    plan.tasks.
    """
    if len(outcomes) != len(plan.runs):
        raise ValueError(f'{len(outcomes)} outcomes for {len(plan.runs)} runs')
    groups: dict[Setting, dict] = {s: {'seeds': [], 'runs': [], 'failures': []}
                                   for s in plan.settings}
    for (setting, seed), out in zip(plan.runs, outcomes):
        g = groups[setting]
        if out.ok:
            g['seeds'].append(seed)
            g['runs'].append(out.result)
        else:
            g['failures'].append(f'{setting.label} seed {seed}: {out.error}')
    return StudyResult(plan, {s: SettingStats(s, g['seeds'],
                                              np.array([r['error'] for r in g['runs']]),
                                              g['runs'], g['failures'])
                              for s, g in groups.items()})


# -- significance ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Comparison:
    """A t-test of mean(b) - mean(a), m/s²; test is 'Welch' or 'paired'."""

    a: Setting
    b: Setting
    test: str
    diff: float
    se: float
    t: float
    df: float
    p: float

    @property
    def real(self) -> bool:
        return self.p < ALPHA


def _exact(a: SettingStats, b: SettingStats, test: str, diff: float, df: float) -> Comparison:
    """Identical errors on every seed (no spread): any difference is exact."""
    return Comparison(a.setting, b.setting, test, diff, 0.0,
                      math.copysign(math.inf, diff) if diff else 0.0, df, 0.0 if diff else 1.0)


def _from_scipy(a: SettingStats, b: SettingStats, test: str, diff: float, res) -> Comparison:
    """Make a Comparison from a scipy.stats TtestResult of b against a.

    The standard error comes from its 95 % confidence interval (half-width t_0.975(df) x se).
    """
    ci = res.confidence_interval(0.95)
    se = float((ci.high - ci.low) / (2.0 * stats.t.ppf(0.975, res.df)))
    return Comparison(a.setting, b.setting, test, diff, se, float(res.statistic),
                      float(res.df), float(res.pvalue))


def welch(a: SettingStats, b: SettingStats) -> Comparison | None:
    """Test independent runs with Welch's two-sided t-test (scipy.stats.ttest_ind).

    equal_var=False; None with fewer than 2 runs on a side.
    """
    if a.n < 2 or b.n < 2:
        return None
    diff = b.mean - a.mean
    if a.std == 0.0 and b.std == 0.0:
        return _exact(a, b, 'Welch', diff, math.nan)
    return _from_scipy(a, b, 'Welch', diff, stats.ttest_ind(b.errors, a.errors, equal_var=False))


def paired(a: SettingStats, b: SettingStats) -> Comparison | None:
    """Test the per-seed differences b - a, two-sided (scipy.stats.ttest_rel).

    Same seeds on both sides; None with n < 2.
    """
    if a.seeds != b.seeds or a.n < 2:
        return None
    d = b.errors - a.errors
    if np.all(d == d[0]):
        return _exact(a, b, 'paired', float(d.mean()), a.n - 1)
    return _from_scipy(a, b, 'paired', float(d.mean()), stats.ttest_rel(b.errors, a.errors))


def nested(a: SettingStats, b: SettingStats) -> bool:
    """Tell whether b's runs continue a's (or a's b's), seed by seed.

    True when, for every seed, the shorter run's best-error history is the start of the
    longer one's: the same swarm run for fewer iterations (the Ni sweep with equal seeds).
    Such runs are paired, not independent: with one seed more iterations can never do worse.
    """
    if a.seeds != b.seeds or not a.n:
        return False
    for ra, rb in zip(a.runs, b.runs):
        short, long = sorted((ra['history'], rb['history']), key=len)
        if len(short) == len(long) or long[:len(short)] != short:
            return False
    return True


def compare(a: SettingStats, b: SettingStats) -> Comparison | None:
    """Paired test for nested runs, Welch's test otherwise."""
    return paired(a, b) if nested(a, b) else welch(a, b)


def reference(result: StudyResult, sweep: Sweep) -> Setting:
    """Return the setting the others of a sweep are tested against.

    The base (the paper's choice) if the sweep holds it, else the sweep's lowest mean error.
    """
    settings = sweep.settings(result.plan.base)
    if result.plan.base in settings:
        return result.plan.base
    return min(settings, key=lambda s: _mean_or_inf(result.stats[s]))


def _mean_or_inf(st: SettingStats) -> float:
    return st.mean if st.n else math.inf


def on_bound_fractions(result: StudyResult) -> dict[str, float]:
    """Fraction of all successful runs in which each parameter ended on its search bound."""
    runs = [r for st in result.stats.values() for r in st.runs]
    if not runs:
        return {}
    names = list(runs[0]['parameters'])
    return {n: sum(n in r['on_bound'] for r in runs) / len(runs) for n in names}


# -- campaigns ---------------------------------------------------------------------------------
CRASH_DATA_SUFFIXES = ('.csv', '.ev5')


def expand_acd(patterns: Sequence[str]) -> list[str]:
    """List the crash-data files of globs, folders (.csv and .EV5) and plain paths.

    Sorted within each pattern, no repeats. A plain path is kept even if unreadable: its fit
    reports why.
    """
    files = []
    for pattern in patterns:
        p = Path(pattern)
        if p.is_dir():
            found = [str(f) for f in sorted(p.iterdir())
                     if f.suffix.lower() in CRASH_DATA_SUFFIXES]
        elif glob.has_magic(pattern):
            found = sorted(f for f in glob.glob(pattern, recursive=True)
                           if Path(f).suffix.lower() in CRASH_DATA_SUFFIXES)
        else:
            found = [pattern]
        if not found:
            raise InputError(f'--acd: {pattern} matches no .csv or .EV5 file')
        files += found
    return list(dict.fromkeys(files))


def plan_campaign(config, files: Sequence[str], seeds: Sequence[int | None] = (None,),
                  overrides: dict | None = None) -> tuple[list[FitTask], list[tuple[str, Any]]]:
    """One task per (file, seed); seed None keeps the config's pso.seed."""
    extra = tuple((overrides or {}).items())
    config = _absolute(config)
    FitTask(config, None, extra).settings()  # a bad config fails before any work
    tasks, keys = [], []
    for f in files:
        for seed in seeds:
            over = extra + ((('pso.seed', int(seed)),) if seed is not None else ())
            tasks.append(FitTask(config, _absolute(f), over, f'{Path(f).name}'
                                 + (f' seed {seed}' if seed is not None else '')))
            keys.append((str(f), seed))
    return tasks, keys
