"""The paper's PSO parameter study (appendices A-C: Ni, Np, iw), repeated over seeds, and
campaigns of independent fits. No ROS, no Dask: tasks are small picklable values that
``run_fit_task`` turns into a fit wherever it runs (``mkm_ros.fitting.engine`` distributes them).

error: RMSE of vehicle-body acceleration, model vs ACD, m/s² (``mkm_ros.fitting.problem.score``).
Parameters in the tables are in kN/m and kN·s/m like the paper's; everything else is SI.
"""
from __future__ import annotations

import csv
import dataclasses
import glob
import io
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
from mkm_ros.units import KN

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
        warnings.simplefilter('always')  # BoundWarnings are collected here, not printed on a worker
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
        """The study's problem (PSO options aside), to re-simulate the best runs locally."""
        return FitTask(self.config, self.acd, self.overrides).problem()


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
    plan.problem()  # a bad config or crash-data file fails here, once, before any work
    for setting in plan.settings:
        for seed in seeds:
            # the paper's procedure: PSO only, no polish (its tables compare PSO settings)
            over = ((('polish.method', 'none'),) + extra + tuple(setting.overrides().items())
                    + (('pso.seed', seed),))
            plan.runs.append((setting, seed))
            plan.tasks.append(FitTask(plan.config, plan.acd, over,
                                      f'{plan.scenario} {setting.label} seed {seed}'))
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
    """Group the outcomes (engine.TaskOutcome or anything with .ok/.result/.error, in the order
    of plan.tasks) by setting. Failed runs are listed, not averaged."""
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


def _t_test(a, b, test, diff, se, df) -> Comparison:
    if se == 0.0:  # identical errors on every seed: any difference is exact
        return Comparison(a.setting, b.setting, test, diff, 0.0,
                          math.copysign(math.inf, diff) if diff else 0.0, df, 0.0 if diff else 1.0)
    t = diff / se
    p = float(2 * stats.t.sf(abs(t), df))
    return Comparison(a.setting, b.setting, test, diff, se, t, df, p)


def welch(a: SettingStats, b: SettingStats) -> Comparison | None:
    """Welch's two-sided t-test of independent runs; None with fewer than 2 runs on a side."""
    if a.n < 2 or b.n < 2:
        return None
    va, vb = a.std ** 2 / a.n, b.std ** 2 / b.n
    df = (va + vb) ** 2 / (va ** 2 / (a.n - 1) + vb ** 2 / (b.n - 1)) if va + vb > 0 else math.nan
    return _t_test(a, b, 'Welch', b.mean - a.mean, math.sqrt(va + vb), df)


def paired(a: SettingStats, b: SettingStats) -> Comparison | None:
    """Two-sided t-test of the per-seed differences b - a (same seeds); None with n < 2."""
    if a.seeds != b.seeds or a.n < 2:
        return None
    d = b.errors - a.errors
    return _t_test(a, b, 'paired', float(d.mean()), float(d.std(ddof=1) / math.sqrt(a.n)), a.n - 1)


def nested(a: SettingStats, b: SettingStats) -> bool:
    """True when, for every seed, the shorter run's best-error history is the start of the longer
    one's: the same swarm run for fewer iterations (the Ni sweep with equal seeds). Such runs
    are paired, not independent: with one seed more iterations can never do worse."""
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
    """The setting the others of a sweep are tested against: the base (the paper's choice)
    if the sweep holds it, else the sweep's lowest mean error."""
    settings = sweep.settings(result.plan.base)
    if result.plan.base in settings:
        return result.plan.base
    return min(settings, key=lambda s: _mean_or_inf(result.stats[s]))


def _mean_or_inf(st: SettingStats) -> float:
    return st.mean if st.n else math.inf


# -- tables ------------------------------------------------------------------------------------
def _f(x, digits=2) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return '-'
    return f'{x:.{digits}f}'


def _value(v) -> str:
    return f'{v:g}'


def markdown(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '|'.join('---' for _ in header) + '|']
    lines += ['| ' + ' | '.join(str(c) for c in row) + ' |' for row in rows]
    return '\n'.join(lines) + '\n'


def csv_text(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator='\n')
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def sweep_table(result: StudyResult, sweep: Sweep) -> tuple[list[str], list[list[str]]]:
    """Appendix-shaped: one column per value of the sweep; rows are the best run's k (kN/m) and
    c (kN·s/m), then error statistics over seeds (m/s²), then the paper's single-run error."""
    settings = sweep.settings(result.plan.base)
    cols = [result.stats[s] for s in settings]
    header = [f'{sweep.name} =', *(_value(v) for v in sweep.values)]
    names = next((list(st.best['parameters']) for st in cols if st.n), [])
    rows = []
    for name in names:
        unit = 'kN/m' if name[0] == 'k' else 'kN·s/m'
        rows.append([f'{name} [{unit}] (best run)',
                     *(f"{st.best['parameters'][name] / KN:.4g}" if st.n else '-' for st in cols)])
    rows += [['error mean [m/s²]', *(_f(st.mean, 3) for st in cols)],
             ['error sd over seeds', *(_f(st.std, 3) for st in cols)],
             ['error best', *(_f(float(st.errors.min()), 3) if st.n else '-' for st in cols)],
             ['error worst', *(_f(float(st.errors.max()), 3) if st.n else '-' for st in cols)],
             ['seed of best', *(str(st.seeds[st.best_index]) if st.n else '-' for st in cols)],
             ['runs (failed)', *(f'{st.n} ({len(st.failures)})' for st in cols)],
             ['paper error (1 run)',
              *(_f(_paper_error(result.plan, sweep, v)) for v in sweep.values)]]
    return header, rows


def _paper_error(plan: StudyPlan, sweep: Sweep, value) -> float | None:
    """The paper's single-run error of this cell, only where our setting is the paper's."""
    if plan.base != PAPER_BASE:
        return None
    return PAPER_ERRORS.get(sweep.name, {}).get(value)


def comparison_table(result: StudyResult) -> tuple[list[str], list[list[str]]]:
    header = ['sweep', 'setting', 'against', 'test', 'mean difference [m/s²]',
              'standard error', 't', 'df', 'p', f'real at {ALPHA:g}?']
    rows = []
    for sweep in result.plan.sweeps:
        ref = reference(result, sweep)
        for s in sweep.settings(result.plan.base):
            if s == ref:
                continue
            c = compare(result.stats[ref], result.stats[s])
            val, ref_val = getattr(s, sweep.field), getattr(ref, sweep.field)
            if c is None:
                rows.append([sweep.name, _value(val), _value(ref_val), '-', '-', '-', '-', '-',
                             '-', 'n < 2'])
                continue
            rows.append([sweep.name, _value(val), _value(ref_val), c.test, f'{c.diff:+.3f}',
                         _f(c.se, 3), _f(c.t), _f(c.df, 1), f'{c.p:.3g}',
                         'yes' if c.real else 'no'])
    return header, rows


def peak_table(result: StudyResult) -> tuple[list[str], list[list[str]]]:
    """Table 3 style: best run of each setting, model peaks vs ACD and % error; plus the mean
    % error over seeds, and the paper's MKM row (against its own ACD) for reference."""
    header = ['setting', 'model peak accel [m/s²]', 'ACD peak accel [m/s²]', 'error %',
              'model peak deformation [m]', 'ACD peak deformation [m]', 'error %',
              'mean error % over seeds (accel / deformation)']
    rows = []
    for s, st in result.stats.items():
        if not st.n:
            rows.append([s.label, *['-'] * 7])
            continue
        p = st.best['peaks']
        a, d = p.get('peak_accel_mps2'), p.get('dynamic_crush_m')
        mean_a = _mean_peak(st.runs, 'peak_accel_mps2')
        mean_d = _mean_peak(st.runs, 'dynamic_crush_m')
        rows.append([s.label,
                     _f(a and a['model']), _f(a and a['data']), _f(a and a['error_pct']),
                     _f(d and d['model'], 3), _f(d and d['data'], 3), _f(d and d['error_pct']),
                     f'{_f(mean_a)} / {_f(mean_d)}'])
    pa, pd = PAPER_TABLE3_MKM['peak_accel_mps2'], PAPER_TABLE3_MKM['dynamic_crush_m']
    rows.append(['paper MKM (its own ACD, unpublished; 1 run)', _f(pa[0]), '-', _f(pa[1]),
                 _f(pd[0], 3), '-', _f(pd[1]), '-'])
    return header, rows


def _mean_peak(runs: list[dict], key: str) -> float:
    vals = [r['peaks'][key]['error_pct'] for r in runs if key in r['peaks']]
    return float(np.mean(vals)) if vals else math.nan


def runs_table(result: StudyResult) -> tuple[list[str], list[list[str]]]:
    """Every run: setting, seed, error (m/s²), wall time (s), parameters (SI), on-bound names."""
    names = next((list(st.runs[0]['parameters']) for st in result.stats.values() if st.n), [])
    header = ['Ni', 'Np', 'iw', 'seed', 'error_mps2', 'wall_time_s',
              *_parameter_columns(names), 'on_bound']
    rows = []
    for s, st in result.stats.items():
        for seed, r in zip(st.seeds, st.runs):
            rows.append([s.iterations, s.particles, _value(s.inertia), seed, repr(r['error']),
                         f"{r['wall_time_s']:.3f}", *(repr(r['parameters'][n]) for n in names),
                         ' '.join(r['on_bound'])])
    return header, rows


def on_bound_table(result: StudyResult) -> tuple[list[str], list[list[str]]]:
    """Per parameter: share of all successful runs that ended on a bound, and on which."""
    runs = [r for st in result.stats.values() for r in st.runs]
    header = ['parameter', 'on a bound %', 'on the lower %', 'on the upper %']
    rows = []
    for name, frac in on_bound_fractions(result).items():
        sides = [r['bound_side'].get(name) for r in runs]
        rows.append([name, f'{100 * frac:.0f}', f'{100 * sides.count("lower") / len(runs):.0f}',
                     f'{100 * sides.count("upper") / len(runs):.0f}'])
    return header, rows


def on_bound_fractions(result: StudyResult) -> dict[str, float]:
    """Fraction of all successful runs in which each parameter ended on its search bound."""
    runs = [r for st in result.stats.values() for r in st.runs]
    if not runs:
        return {}
    names = list(runs[0]['parameters'])
    return {n: sum(n in r['on_bound'] for r in runs) / len(runs) for n in names}


# -- conclusion --------------------------------------------------------------------------------
def conclusion(result: StudyResult) -> str:
    """A few paragraphs, every number computed from ``result`` (and the paper's constants)."""
    plan = result.plan
    who = "the paper's choice" if plan.base == PAPER_BASE else 'the base setting'
    out = [f'Rule: two settings differ for real when a two-sided t-test on their errors over '
           f'seeds gives p < {ALPHA:g} (no correction for the several comparisons per sweep): '
           f"Welch's test for independent runs; a paired test on the per-seed differences where "
           f'the runs are nested (the Ni sweep: with one seed a shorter run is the start of the '
           f'longer one, so more iterations never do worse). Each setting is tested against '
           f'{plan.base.label} ({who}) where the sweep holds it, else against the sweep\'s lowest '
           f'mean. error = RMSE of body acceleration, m/s²; {len(plan.seeds)} seeds per setting.']
    base = result.stats.get(plan.base)
    for sweep in plan.sweeps:
        settings = sweep.settings(plan.base)
        ran = [s for s in settings if result.stats[s].n]
        if not ran:
            out.append(f'{sweep.name}: no successful runs.')
            continue
        low = min(result.stats[s].mean for s in ran)
        best = [s for s in ran if result.stats[s].mean == low]  # the same mean: tied
        st = result.stats[best[0]]
        ref = reference(result, sweep)
        real, noise = [], []

        def cell(s, sweep=sweep):
            return f'{sweep.name}={_value(getattr(s, sweep.field))}'

        for s in settings:
            c = compare(result.stats[ref], result.stats[s]) if s != ref else None
            if c is not None:
                (real if c.real else noise).append(f'{cell(s)} ({c.diff:+.3f}, p={c.p:.2g})')
        text = (f'{sweep.name}: lowest mean error {"(tied) " if len(best) > 1 else ""}at '
                f'{", ".join(cell(b) for b in best)}: {st.mean:.3f} ± {_f(st.std, 3)} m/s² '
                f'(sd over {st.n} seeds). Against '
                f'{cell(ref)}: ')
        text += ('differences beyond the seed spread: ' + ', '.join(real) if real
                 else 'no difference beyond the seed spread')
        if noise:
            text += '; within it: ' + ', '.join(noise)
        paper = [_paper_error(plan, sweep, v) for v in sweep.values]
        if paper and all(p is not None for p in paper):
            span = max(paper) - min(paper)
            text += (f'. The paper\'s single runs of this sweep span {span:.2f} '
                     f'({100 * span / min(paper):.1f} % of its lowest error)')
            if base is not None and base.n > 1 and plan.base in settings:
                text += (f'; our seed-to-seed sd of one run at {plan.base.label} is '
                         f'{100 * base.std / base.mean:.2g} % of its mean')
        out.append(text + '.')
    repeats = [PAPER_ERRORS[sw.name][getattr(PAPER_BASE, sw.field)] for sw in PAPER_SWEEPS]
    repeats.append(PAPER_TABLE2_ERROR)
    if plan.base == PAPER_BASE:
        out.append(f'The paper itself reports {PAPER_BASE.label} four times (appendices A-C '
                   f'and Table 2, each with different parameters, so four runs): errors '
                   f'{", ".join(f"{e:.2f}" for e in repeats)}, a spread of '
                   f'{max(repeats) - min(repeats):.2f} between runs of one setting, larger than '
                   f'the {abs(PAPER_ERRORS["Ni"][100] - PAPER_ERRORS["Ni"][80]):.2f} between its '
                   f'Ni=80 and Ni=100 on which it chose Ni=80.')
    most = [f'{n} ({_bound_text(result, n, f)})' for n, f in on_bound_fractions(result).items()
            if f > MOST_RUNS]
    out.append('Parameters on their search bound in most runs (share of runs, which bound): '
               + (', '.join(most) + ' - the data do not identify them inside the box'
                  if most else 'none') + '.')
    counts = [len(r['on_bound']) for st in result.stats.values() for r in st.runs]
    if counts:
        n_par = len(on_bound_fractions(result))
        out[-1] += (f' A run ends with {np.mean(counts):.1f} of its {n_par} parameters on a bound '
                    f'on average (fewest {min(counts)}, most {max(counts)}).')
    failures = result.failures()
    if failures:
        out.append(f'{len(failures)} run(s) failed and are left out: ' + '; '.join(failures) + '.')
    return '\n\n'.join(out) + '\n'


def _bound_text(result: StudyResult, name: str, fraction: float) -> str:
    """'100 %, upper' or '100 %: 70 % upper, 30 % lower' (shares of all successful runs)."""
    runs = [r for st in result.stats.values() for r in st.runs]
    sides = [r['bound_side'][name] for r in runs if name in r['bound_side']]
    counts = {side: sides.count(side) for side in ('upper', 'lower') if side in sides}
    if len(counts) == 1:
        return f'{100 * fraction:.0f} %, {next(iter(counts))}'
    return f'{100 * fraction:.0f} %: ' + ', '.join(f'{100 * c / len(runs):.0f} % {side}'
                                                   for side, c in counts.items())


def report(result: StudyResult) -> str:
    """The whole study of one scenario as Markdown."""
    plan = result.plan
    parts = [f'## PSO parameter study: {plan.scenario}\n',
             f'config `{plan.config}`, crash data `{plan.acd or "bundled NHTSA 10146"}`, seeds '
             f'{plan.seeds[0]}..{plan.seeds[-1]} ({len(plan.seeds)}), '
             f'{len(plan.settings)} distinct settings, {len(plan.tasks)} fits.\n']
    titles = {'Ni': 'Appendix A: iterations Ni', 'Np': 'Appendix B: particles Np',
              'iw': 'Appendix C: inertia weight iw'}
    for sweep in plan.sweeps:
        fixed = ', '.join(f'{k}={_value(getattr(plan.base, f))}' for k, f in
                          (('Ni', 'iterations'), ('Np', 'particles'), ('iw', 'inertia'))
                          if f != sweep.field)
        parts.append(f'### {titles.get(sweep.name, sweep.name)} ({fixed})\n')
        parts.append(markdown(*sweep_table(result, sweep)))
    parts.append('### Differences against the seed spread\n')
    parts.append(markdown(*comparison_table(result)))
    parts.append('### Peaks (Table 3 style, best run of each setting)\n')
    parts.append(markdown(*peak_table(result)))
    parts.append('### Parameters on their search bounds (all runs)\n')
    parts.append(markdown(*on_bound_table(result)))
    parts.append('### Conclusion\n')
    parts.append(conclusion(result))
    parts.append('### Plots\n')
    parts.append('Best run of each setting against the ACD, and best error against iteration '
                 '(mean over seeds, band = range over seeds): '
                 + ', '.join(f'`sweep_{sw.name}_{kind}.png`' for sw in plan.sweeps
                             for kind in ('acceleration', 'deformation', 'convergence')) + '.\n')
    return '\n'.join(parts)


def study_files(sweeps: Sequence[Sweep]) -> list[str]:
    """The names write_study stages in a scenario's folder."""
    names = ['study.md'] + [f'sweep_{sw.name}.csv' for sw in sweeps]
    names += ['comparisons.csv', 'peaks.csv', 'runs.csv', 'on_bound.csv']
    return names + [f'sweep_{sw.name}_{kind}.png' for sw in sweeps
                    for kind in ('acceleration', 'deformation', 'convergence')]


def write_study(result: StudyResult, out_dir, out) -> list[Path]:
    """Stage the Markdown report, CSV tables and PNG plots of one scenario for out_dir in
    out (a mkm_ros.reporting.output.Outputs; the caller commits). Returns the staged paths."""
    from mkm_ros.reporting.plots import convergence_figure, response_figures

    folder = Path(out_dir)
    files = []

    def put(name, text):
        out.add_text(folder / name, text)
        files.append(folder / name)

    put('study.md', report(result))
    for sweep in result.plan.sweeps:
        put(f'sweep_{sweep.name}.csv', csv_text(*sweep_table(result, sweep)))
    put('comparisons.csv', csv_text(*comparison_table(result)))
    put('peaks.csv', csv_text(*peak_table(result)))
    put('runs.csv', csv_text(*runs_table(result)))
    put('on_bound.csv', csv_text(*on_bound_table(result)))
    problem = result.plan.problem()
    acd = problem.acd
    for sweep in result.plan.sweeps:
        curves, means, bands = [], {}, {}
        for s in sweep.settings(result.plan.base):
            st = result.stats[s]
            if not st.n:
                continue
            label = f'{sweep.name}={_value(getattr(s, sweep.field))}'
            sim = problem.simulate(problem.vector(st.best['parameters']))
            curves.append((f'{label} (best of {st.n})', sim.t_s, sim.body_accel_mps2[0],
                           sim.deformation_m[0]))
            h = np.array([r['history'] for r in st.runs])
            means[f'{label} mean'] = h.mean(axis=0)
            bands[label] = (h.min(axis=0), h.max(axis=0))
        if not curves:
            continue
        figs = response_figures(acd.t_s, acd.accel_mps2, acd.deformation_m, curves,
                                title=f'{result.plan.scenario}: best run per {sweep.name}')
        figs['convergence'] = convergence_figure(means, band=bands)
        for kind, fig in figs.items():
            path = folder / f'sweep_{sweep.name}_{kind}.png'
            out.add_figure(path, fig)
            files.append(path)
    return files


# -- campaigns ---------------------------------------------------------------------------------
CRASH_DATA_SUFFIXES = ('.csv', '.ev5')


def expand_acd(patterns: Sequence[str]) -> list[str]:
    """Crash-data files from globs and folders (.csv and .EV5) and plain paths, sorted within
    each pattern, no repeats. A plain path is kept even if unreadable: its fit reports why."""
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


def campaign_table(keys: Sequence[tuple[str, Any]],
                   outcomes: Sequence) -> tuple[list[str], list[list[str]]]:
    """One row per fit: file, seed, status (ok or the error message), error (m/s²),
    deformation RMSE (m), ISO/TS 18571 rating, peak % errors, parameters (SI), on-bound names."""
    names = next((list(o.result['parameters']) for o in outcomes if o.ok), [])
    header = ['file', 'seed', 'status', 'error_mps2', 'deformation_rmse_m', 'iso18571',
              'iso_grade', 'peak_accel_error_pct', 'peak_deformation_error_pct',
              *_parameter_columns(names), 'on_bound']
    rows = []
    for (f, seed), out in zip(keys, outcomes):
        if not out.ok:
            rows.append([f, '-' if seed is None else str(seed), out.error.replace('|', '/'),
                         *['-'] * (len(header) - 3)])
            continue
        r = out.result
        rows.append([f, str(r['seed']), 'ok', _f(r['error'], 4), _f(r['deformation_rmse_m'], 4),
                     _f(r['iso18571']['overall'], 3), r['iso18571']['grade'],
                     _f(r['peaks'].get('peak_accel_mps2', {}).get('error_pct')),
                     _f(r['peaks'].get('dynamic_crush_m', {}).get('error_pct')),
                     *(f"{r['parameters'][n]:.6g}" for n in names), ' '.join(r['on_bound'])])
    return header, rows


def _parameter_columns(names: Sequence[str]) -> list[str]:
    return [f'{n}_{"N_per_m" if n[0] == "k" else "Ns_per_m"}' for n in names]
