"""The seed-repeated PSO study and fit campaigns on a Dask LocalCluster (2 workers, tiny PSO)."""
import argparse
import csv
import math
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import stats

from mkm_ros.cli import campaign as campaign_verb, study as study_verb
from mkm_ros.config import default_config_path
from mkm_ros.data.acd import write_acd_csv
from mkm_ros.data.load import load_acd
from mkm_ros.errors import InputError
from mkm_ros.fitting.engine import Engine
from mkm_ros.fitting.fit import fit
from mkm_ros.fitting.study import (PAPER_BASE, PAPER_SWEEPS, FitTask, Setting, SettingStats,
                                   Sweep, collect, compare, expand_acd, nested, paired, plan_study,
                                   run_fit_task, welch)
from mkm_ros.reporting.study import (_paper_error, comparison_table, conclusion, on_bound_table,
                                     sweep_table)

BARRIER = str(default_config_path('barrier_nhtsa.yaml'))
TINY_SWEEPS = (Sweep('Ni', 'iterations', (3, 5)), Sweep('Np', 'particles', (4, 6)),
               Sweep('iw', 'inertia', (0.9, 1.1)))
TINY_BASE = Setting(5, 6, 0.9)


@pytest.fixture(scope='module')
def engine():
    with Engine(n_workers=2) as eng:
        yield eng


def _in_process(task: FitTask):
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        return fit(task.problem())


def _cli(verb, argv):
    """Run one `mkm` verb the way cli.main does, without importing the other verbs."""
    parser = argparse.ArgumentParser()
    verb.add_arguments(parser)
    return verb.run(parser.parse_args(argv))


def _row(table, label):
    header, rows = table
    return next(r for r in rows if r[0] == label)


def test_paper_study_fits_a_shared_setting_once():
    plan = plan_study(BARRIER, None, range(1, 11))
    assert len(plan.settings) == 10  # 12 cells, Ni=80 Np=40 iw=0.9 appears in all three sweeps
    assert len(plan.tasks) == 100
    assert plan.settings.count(PAPER_BASE) == 1
    with pytest.raises(InputError, match='pso.seed'):
        plan_study(BARRIER, None, [1], overrides={'pso.seed': 3})


def test_tiny_study_on_dask_matches_in_process_fits(engine):
    assert engine.n_workers == 2
    plan = plan_study(BARRIER, None, (1, 2, 3), TINY_SWEEPS, TINY_BASE)
    assert len(plan.tasks) == 4 * 3
    result = collect(plan, engine.map(run_fit_task, plan.tasks))
    assert not result.failures()
    for setting, st in result.stats.items():
        local = {seed: _in_process(task) for (s, seed), task in zip(plan.runs, plan.tasks)
                 if s == setting}
        errors = [local[seed].error for seed in st.seeds]
        assert st.seeds == [1, 2, 3]
        assert list(st.errors) == errors  # the same seed gives the same fit on a worker
        assert st.mean == pytest.approx(np.mean(errors), rel=1e-15)
        assert st.std == pytest.approx(np.std(errors, ddof=1), rel=1e-12)
        assert st.best['parameters'] == local[st.seeds[int(np.argmin(errors))]].parameters
    # one seed, more iterations: the same swarm run longer (the PSO's fixed draw order)
    assert nested(result.stats[Setting(3, 6, 0.9)], result.stats[TINY_BASE])
    tests = {(r[0], r[1]): r[3] for r in comparison_table(result)[1]}
    assert tests == {('Ni', '3'): 'paired', ('Np', '4'): 'Welch', ('iw', '1.1'): 'Welch'}
    for sweep in TINY_SWEEPS:
        table = sweep_table(result, sweep)
        for col, value in enumerate(sweep.values, start=1):
            st = result.stats[sweep.settings(TINY_BASE)[col - 1]]
            assert _row(table, 'error mean [m/s²]')[col] == f'{np.mean(st.errors):.3f}'
            assert _row(table, 'error best')[col] == f'{st.errors.min():.3f}'
            assert _row(table, 'error worst')[col] == f'{st.errors.max():.3f}'
            assert _row(table, 'paper error (1 run)')[col] == '-'  # not the paper's setting


def test_failed_task_is_reported_and_retried_once(engine, tmp_path):
    marker = str(tmp_path / 'failed-once')

    def flaky(task):
        if not Path(marker).exists():
            Path(marker).touch()
            raise RuntimeError('worker lost its scratch disk')
        return run_fit_task(task)

    def always_fails(task):
        raise RuntimeError(f'broken {task.name}')

    task = FitTask(BARRIER, None, (('pso.iterations', 2), ('pso.particles', 3)), 'tiny')
    lines = []
    [out] = engine.map(flaky, [task], report=lines.append)
    assert out.ok and out.attempts == 2
    assert out.result['error'] == _in_process(task).error
    assert len(lines) == 1 and 'worker lost its scratch disk' in lines[0]
    assert 'retrying' in lines[0]

    lines.clear()
    outs = engine.map(always_fails, [task, task], report=lines.append)
    assert [o.attempts for o in outs] == [2, 2]
    assert all(o.error == 'RuntimeError: broken tiny' for o in outs)
    assert len(lines) == 4


def test_input_error_is_not_retried_and_the_rest_complete(engine, tmp_path):
    good = FitTask(BARRIER, None, (('pso.iterations', 2), ('pso.particles', 3)), 'good')
    bad = FitTask(BARRIER, str(tmp_path / 'missing.csv'), good.overrides, 'bad')
    lines = []
    outs = engine.map(run_fit_task, [bad, good], report=lines.append)
    assert not outs[0].ok and outs[0].attempts == 1 and 'missing.csv' in outs[0].error
    assert outs[1].ok and outs[1].result['error'] == _in_process(good).error
    assert len(lines) == 1 and 'retrying' not in lines[0]


def test_campaign_cli_reports_a_bad_file_in_its_row(engine, tmp_path, capsys):
    write_acd_csv(tmp_path / 'a_nhtsa.csv', load_acd(None))
    (tmp_path / 'b_bad.csv').write_text('time_s,accel_g\n0.0,not-a-number\n')
    out = tmp_path / 'summary'
    rc = _cli(campaign_verb, ['--acd', str(tmp_path / '*.csv'), '--config', BARRIER,
                              '--iterations', '3', '--particles', '4', '--out', str(out),
                              '--quiet', '--scheduler', engine.scheduler_address])
    assert rc == 1  # one fit failed, the table is still written
    rows = list(csv.DictReader(open(str(out) + '.csv')))
    assert [Path(r['file']).name for r in rows] == ['a_nhtsa.csv', 'b_bad.csv']
    good, bad = rows
    local = _in_process(FitTask(BARRIER, good['file'],
                                (('pso.iterations', 3), ('pso.particles', 4))))
    assert good['status'] == 'ok'
    assert float(good['error_mps2']) == pytest.approx(local.error, abs=1e-4)
    assert good['on_bound'] == ' '.join(local.on_bound)
    assert float(good['k1_N_per_m']) == pytest.approx(local.parameters['k1'], rel=1e-5)
    assert 'InputError' in bad['status'] and 'b_bad.csv' in bad['status']
    assert bad['error_mps2'] == '-'
    assert '| a_nhtsa.csv' in Path(str(out) + '.md').read_text().replace(str(tmp_path) + '/', '')
    assert 'b_bad.csv' in capsys.readouterr().out


def test_study_cli_writes_tables_and_plots(engine, tmp_path, capsys):
    rc = _cli(study_verb, ['--config', BARRIER, '--seeds', '2', '--ni', '2,3', '--np', '3,4',
                           '--iw', '0.9,1.2', '--base', '3,4,0.9', '--out', str(tmp_path),
                           '--quiet', '--scheduler', engine.scheduler_address])
    assert rc == 0
    folder = tmp_path / 'barrier_nhtsa'
    for name in ('study.md', 'sweep_Ni.csv', 'sweep_Np.csv', 'sweep_iw.csv', 'comparisons.csv',
                 'peaks.csv', 'runs.csv', 'on_bound.csv', 'sweep_Ni_acceleration.png',
                 'sweep_Np_deformation.png', 'sweep_iw_convergence.png'):
        assert (folder / name).stat().st_size > 0, name
    runs = list(csv.DictReader(open(folder / 'runs.csv')))
    assert len(runs) == 4 * 2  # 6 cells, the base (3, 4, 0.9) in all three sweeps fitted once
    text = capsys.readouterr().out
    assert '### Appendix A: iterations Ni' in text and 'Rule: two settings differ' in text


def _fake(errors_by_setting, on_bound=(), base=Setting(20, 5, 0.9), overrides=None):
    """A collected study from given errors (no fitting): tests the statistics and the text."""
    sweeps = (Sweep('Ni', 'iterations', (10, 20, 30)),)
    plan = plan_study(BARRIER, None, range(1, 1 + len(errors_by_setting[10])), sweeps,
                      base, overrides)
    outs = []
    for setting, seed in plan.runs:
        e = errors_by_setting[setting.iterations][seed - 1]
        if e is None:
            outs.append(SimpleNamespace(ok=False, result=None, error='RuntimeError: boom'))
            continue
        outs.append(SimpleNamespace(ok=True, error=None, result={
            'error': e, 'parameters': {'k1': 1.0, 'c1': 2.0}, 'history': [e + 1, e],
            'on_bound': list(on_bound), 'bound_side': {n: 'upper' for n in on_bound},
            'peaks': {}, 'wall_time_s': 0.1}))
    return collect(plan, outs)


def test_welch_matches_scipy_and_the_conclusion_states_the_rule():
    errs = {10: [5.0, 5.2, 4.9, 5.1], 20: [3.0, 3.1, 2.9, 3.05], 30: [3.1, 2.8, 3.2, None]}
    result = _fake(errs, on_bound=['k1'])
    a, b = result.stats[Setting(20, 5, 0.9)], result.stats[Setting(10, 5, 0.9)]
    c = welch(a, b)
    ref = stats.ttest_ind(errs[10], errs[20], equal_var=False)
    assert c.t == pytest.approx(ref.statistic) and c.p == pytest.approx(ref.pvalue)
    assert c.real and not welch(a, result.stats[Setting(30, 5, 0.9)]).real
    assert result.stats[Setting(30, 5, 0.9)].n == 3
    text = conclusion(result)
    assert 'p < 0.05' in text
    assert 'lowest mean error at Ni=20' in text
    assert 'beyond the seed spread: Ni=10' in text and 'within it: Ni=30' in text
    assert 'k1 (100 %, upper)' in text and 'c1' not in text.split('which bound):')[1]
    assert '1 run(s) failed' in text
    assert on_bound_table(result)[1] == [['k1', '100', '0', '100'], ['c1', '0', '0', '0']]
    verdicts = {r[1]: r[-1] for r in comparison_table(result)[1]}
    assert verdicts == {'10': 'yes', '30': 'no'}


def test_the_conclusion_names_the_error_the_study_fitted():
    """The paper's procedure fits the body acceleration alone; a study told to fit the load cells
    too says so and leaves the paper's body RMSEs out of its comparisons."""
    errs = {10: [5.0, 5.2], 20: [3.0, 3.1], 30: [3.1, 2.8]}
    paper = _fake(errs, base=PAPER_BASE)
    assert paper.plan.objective_names == ('body_accel',)
    assert 'error = RMSE of body acceleration' in conclusion(paper)
    assert _paper_error(paper.plan, paper.plan.sweeps[0], 80) is not None
    both = _fake(errs, base=PAPER_BASE, overrides={'objective.weights.barrier_force': 1.0})
    assert both.plan.objective_names == ('body_accel', 'barrier_force')
    text = conclusion(both)
    assert "the fit's objective over body_accel, barrier_force" in text
    assert 'RMSE of body acceleration, m/s²;' not in text
    assert 'The paper itself reports' in conclusion(paper) and 'The paper itself' not in text
    assert _paper_error(both.plan, both.plan.sweeps[0], 80) is None


def test_welch_needs_two_runs_and_handles_identical_errors():
    one = _fake({10: [1.0], 20: [2.0], 30: [3.0]})
    assert welch(one.stats[Setting(10, 5, 0.9)], one.stats[Setting(20, 5, 0.9)]) is None
    flat = _fake({10: [1.0, 1.0], 20: [1.0, 1.0], 30: [2.0, 2.0]})
    same = welch(flat.stats[Setting(10, 5, 0.9)], flat.stats[Setting(20, 5, 0.9)])
    differ = welch(flat.stats[Setting(20, 5, 0.9)], flat.stats[Setting(30, 5, 0.9)])
    assert not same.real and differ.real and math.isinf(differ.t)


def test_nested_runs_of_the_ni_sweep_are_compared_paired():
    def stats_of(iters, histories):
        runs = [{'error': h[-1], 'history': h} for h in histories]
        return SettingStats(Setting(iters, 5, 0.9), [1, 2, 3],
                            np.array([h[-1] for h in histories]),
                            runs, [])

    short = stats_of(2, [[9.0, 8.0], [7.0, 7.0], [9.5, 9.0]])
    long = stats_of(4, [[9.0, 8.0, 7.9, 7.8], [7.0, 7.0, 6.8, 6.7], [9.5, 9.0, 8.9, 8.85]])
    other = stats_of(4, [[9.0, 8.5, 7.9, 7.8], [7.0, 7.0, 6.8, 6.7], [9.5, 9.0, 8.9, 8.85]])
    assert nested(short, long) and not nested(short, other) and not nested(long, long)
    c = compare(short, long)
    d = long.errors - short.errors
    ref = stats.ttest_rel(long.errors, short.errors)
    assert c.test == 'paired' and c.diff == pytest.approx(d.mean()) and c.df == 2
    assert c.p == pytest.approx(ref.pvalue) and c.real  # a small but consistent gain
    assert not welch(short, long).real  # the seed-to-seed spread hides it from an unpaired test
    assert compare(short, other).test == 'Welch'


def test_expand_acd(tmp_path):
    (tmp_path / 'x.csv').write_text('')
    (tmp_path / 'y.EV5').write_text('')
    (tmp_path / 'notes.txt').write_text('')
    assert [Path(f).name for f in expand_acd([str(tmp_path / '*')])] == ['x.csv', 'y.EV5']
    assert [Path(f).name for f in expand_acd([str(tmp_path)])] == ['x.csv', 'y.EV5']
    assert expand_acd([str(tmp_path / 'gone.csv')]) == [str(tmp_path / 'gone.csv')]
    with pytest.raises(InputError, match='matches no'):
        expand_acd([str(tmp_path / '*.bin')])


def test_paper_sweeps_are_the_papers():
    assert {s.name: s.values for s in PAPER_SWEEPS} == {
        'Ni': (40, 60, 80, 100), 'Np': (20, 30, 40, 50), 'iw': (0.9, 1.0, 1.1, 1.2)}
    assert PAPER_BASE == Setting(80, 40, 0.9)


def test_t_tests_from_scipy_give_the_hand_written_numbers():
    """Figures of the hand-written Welch and paired tests this replaced (same fixture)."""
    def st(iters, errs):
        return SettingStats(Setting(iters, 5, 0.9), list(range(1, len(errs) + 1)),
                            np.array(errs), [{'error': e, 'history': [e]} for e in errs], [])

    a, b = st(10, [5.0, 5.2, 4.9, 5.1, 5.3]), st(20, [3.0, 3.1, 2.9, 3.05, 3.4])
    for c, ref in ((welch(a, b), (-2.0099999999999993, 0.10999999999999995, -18.272727272727277,
                                  7.7660787693939755, 1.1628118401122515e-07)),
                   (paired(a, b), (-2.01, 0.033166247903554005, -60.60378026013047, 4,
                                   4.439811157814173e-07))):
        assert (c.diff, c.se, c.t, c.df, c.p) == pytest.approx(ref, rel=1e-9)
    errs = {10: [5.0, 5.2, 4.9, 5.1], 20: [3.0, 3.1, 2.9, 3.05], 30: [3.1, 2.8, 3.2, None]}
    assert comparison_table(_fake(errs))[1] == [
        ['Ni', '10', '20', 'Welch', '+2.037', '0.077', '26.33', '5.2', '9.74e-07', 'yes'],
        ['Ni', '30', '20', 'Welch', '+0.021', '0.128', '0.16', '2.5', '0.882', 'no']]
    flat = st(30, [5.0, 5.2, 4.9, 5.1, 5.3])
    flat.errors = a.errors + 0.5  # the same shift on every seed: exact
    assert paired(a, flat).p == 0.0 and math.isinf(paired(a, flat).t)
