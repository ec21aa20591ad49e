"""`mkm compare` on a recording: the same metrics as the in-process evaluation of that run."""
import json

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from mkm_ros.cli.main import main
from mkm_ros.config import default_config_path, load_settings
from mkm_ros.diagnosis.effects import get as get_effect
from mkm_ros.data.load import load_acd
from mkm_ros.fitting.fit import evaluate
from mkm_ros.fitting.problem import build_problem
from mkm_ros.logging.recorder import McapRecorder


def _record(path, problem, runs, bench_ids=None, extensions=None, effort_unit='N',
            masses_in_event=None, effort_units=None):
    """Write runs as the simulator publishes them: start event, one JointState a sample, end.

    extensions: per run, the start event's effects and effect_params (None: the plain chain);
    effort_unit: 'N' (effort = m·a, the event gives masses_kg), None (a recording from before
    the effort was a force: it carries the acceleration), or another event value; per run in
    effort_units; masses_in_event: the event's masses_kg in place of the chain's.
    """
    masses = np.asarray(problem.chain.masses_kg, float)
    t_ns = 1_000_000_000
    with McapRecorder(path) as rec:
        for k, (run_id, kind, x) in enumerate(runs):
            effort_unit = effort_units[k] if effort_units else effort_unit
            sim = problem.simulate(x)
            params = problem.parameters(x)
            start = {'run_id': run_id, 'event': 'start', 'kind': kind, 'stamp_s': 0.0,
                     'parameters': params, 'n_samples': int(sim.t_s.size),
                     'dt_s': problem.scenario.dt_s}
            if effort_unit is not None:
                start['effort_unit'] = effort_unit
                start['masses_kg'] = masses.tolist() if masses_in_event is None \
                    else masses_in_event
            if bench_ids:
                start['bench_id'] = bench_ids[k]
            if extensions and extensions[k]:
                start['effects'], start['effect_params'] = extensions[k]
            rec.write('/simulator/run_event', 'std_msgs/msg/String',
                      serialize_message(String(data=json.dumps(start))), t_ns, t_ns)
            for i, t in enumerate(sim.t_s):
                t_ns += 1_000_000
                msg = JointState(name=list(problem.chain.names), position=sim.x[0, i].tolist(),
                                 velocity=sim.v[0, i].tolist(),
                                 effort=(sim.a[0, i] * (1.0 if effort_unit is None else masses)
                                         ).tolist())
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(round(t * 1e9)),
                                                                        10 ** 9)
                rec.write('/simulator/mass_states', 'sensor_msgs/msg/JointState',
                          serialize_message(msg), t_ns, t_ns)
            t_ns += 1_000_000
            end = dict(start, event='end', complete=True)
            rec.write('/simulator/run_event', 'std_msgs/msg/String',
                      serialize_message(String(data=json.dumps(end))), t_ns, t_ns)
            t_ns += 10_000_000


def test_compare_reports_the_recorded_runs_like_fit(tmp_path, capsys):
    problem = build_problem(load_settings(default_config_path()), load_acd(None))
    before = problem.x_init
    after = before * np.r_[np.full(6, 3.0), np.full(6, 0.5)]
    mcap = tmp_path / 'run.mcap'
    _record(mcap, problem, [('r-base', 'baseline', before), ('r-eval', 'evaluation', after),
                            ('r-ext', 'extended', after)])
    out = tmp_path / 'cmp.json'
    assert main(['compare', str(mcap), '--json', str(out)]) == 0
    res = json.loads(out.read_text())
    assert [r['kind'] for r in res['runs']] == ['baseline', 'extended']  # evaluations skipped
    for rec, x in zip(res['runs'], (before, after)):
        ref = evaluate(problem, problem.simulate(x))
        # the recording's float time stamps and the model filter differ in the last bits only
        assert rec['metrics']['error'] == pytest.approx(ref['error'], rel=1e-12)
        for score in ('corridor', 'phase', 'magnitude', 'slope', 'overall'):
            assert rec['metrics']['iso18571'][score] == pytest.approx(ref['iso18571'][score],
                                                                      rel=1e-12)
        assert rec['samples'] == problem.scenario.n_samples
    assert (tmp_path / 'cmp_acceleration.png').exists()


@pytest.mark.parametrize('unit', ['N', None])
def test_compare_reads_the_effort_as_a_force_and_older_recordings_as_accelerations(
        tmp_path, unit):
    problem = build_problem(load_settings(default_config_path()), load_acd(None))
    mcap, out = tmp_path / 'run.mcap', tmp_path / 'cmp.json'
    _record(mcap, problem, [('r-base', 'baseline', problem.x_init)], effort_unit=unit)
    assert main(['compare', str(mcap), '--json', str(out)]) == 0
    body = build_problem(load_settings(default_config_path(),
                                       {'objective.weights.barrier_force': 0.0}), load_acd(None))
    both = evaluate(problem, problem.simulate(problem.x_init))  # the default: + load cells
    alone = evaluate(body, body.simulate(body.x_init))
    assert abs(both['error'] - alone['error']) > 1.0  # the two scorings are told apart
    ref = both if unit == 'N' else alone  # no masses in the event: the body alone
    got = json.loads(out.read_text())['runs'][0]['metrics']
    assert got['error'] == pytest.approx(ref['error'], rel=1e-12)
    if unit == 'N':  # the load cells scored against sum m_i a_i of the recorded masses
        assert got['signals']['barrier_force']['weight'] == 1.0
        assert got['signals']['barrier_force']['rmse'] == pytest.approx(
            ref['signals']['barrier_force']['rmse'], rel=1e-12)
    else:
        assert 'barrier_force' not in got['signals']


@pytest.mark.parametrize('unit, masses, shown', [
    ('lbf', None, "effort_unit 'lbf'"), ('N', [1000.0, 50.0], 'masses_kg [1000.0, 50.0]'),
    ('N', 'abc', "masses_kg 'abc'"), ('N', {'m1': 1.0}, "masses_kg {'m1'"),
    ('N', [float('inf')] * 7, 'masses_kg [inf'), ('N', [-1.0] * 7, 'masses_kg [-1.0')])
def test_compare_refuses_an_effort_it_cannot_turn_into_accelerations(tmp_path, capsys, unit,
                                                                     masses, shown):
    problem = build_problem(load_settings(default_config_path()), load_acd(None))
    mcap = tmp_path / 'run.mcap'
    _record(mcap, problem, [('r-base', 'baseline', problem.x_init)], effort_unit=unit,
            masses_in_event=masses)
    assert main(['compare', str(mcap)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and shown in err[0] and 'r-base' in err[0], err


def test_compare_of_one_run_is_not_blocked_by_another_runs_bad_event(tmp_path, capsys):
    problem = build_problem(load_settings(default_config_path()), load_acd(None))
    merged = tmp_path / 'both.mcap'  # the good run, then one whose event the reader refuses
    _record(merged, problem, [('r-good', 'baseline', problem.x_init),
                              ('r-bad', 'baseline', problem.x_init)],
            effort_units=['N', 'lbf'])
    out = tmp_path / 'cmp.json'
    assert main(['compare', str(merged), '--run', 'r-good', '--json', str(out)]) == 0
    assert [r['run_id'] for r in json.loads(out.read_text())['runs']] == ['r-good']


def test_compare_bad_inputs(tmp_path, capsys):
    assert main(['compare', str(tmp_path / 'none.mcap')]) == 2
    assert 'none.mcap: cannot open (No such file or directory)' in capsys.readouterr().err
    problem = build_problem(load_settings(default_config_path()), load_acd(None))
    mcap = tmp_path / 'evals.mcap'
    _record(mcap, problem, [('r1', 'evaluation', problem.x_init)])
    assert main(['compare', str(mcap)]) == 2
    assert 'no recorded final/baseline/extended run' in capsys.readouterr().err
    assert main(['compare', str(mcap), '--run', 'zzz']) == 2
    assert 'no run zzz' in capsys.readouterr().err


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith('mkm: error: ') and err.count('\n') == 1 and 'Traceback' not in err
    return err


def test_compare_on_a_corrupt_or_cut_recording_is_one_error_line(tmp_path, capsys):
    problem = build_problem(load_settings(default_config_path()), load_acd(None))
    good = tmp_path / 'good.mcap'
    _record(good, problem, [('r1', 'final', problem.x_init)])
    data = good.read_bytes()
    chunk = data.index(b'zstd') + 40  # inside the first compressed chunk
    broken = tmp_path / 'zstd.mcap'
    broken.write_bytes(data[:chunk] + bytes(b ^ 0x5A for b in data[chunk:chunk + 64]) +
                       data[chunk + 64:])
    assert main(['compare', str(broken)]) == 2
    assert 'corrupt MCAP data' in one_error_line(capsys)
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:len(data) // 2])
    assert main(['compare', str(cut)]) == 2
    assert f'mkm recover {cut} OUT.mcap' in one_error_line(capsys)
    fixed = tmp_path / 'fixed.mcap'
    assert main(['recover', str(cut), str(fixed)]) == 0
    assert 'recovered' in capsys.readouterr().out
    assert main(['recover', str(cut), str(cut)]) == 2
    assert 'is the input file' in one_error_line(capsys)


def test_compare_never_mixes_two_benches(tmp_path, capsys):
    problem = build_problem(load_settings(default_config_path()), load_acd(None))
    mcap = tmp_path / 'two.mcap'
    other = problem.x_init * 2.0
    _record(mcap, problem, [('a1', 'final', problem.x_init), ('b1', 'final', other)],
            bench_ids=['bench_a', 'bench_b'])
    assert main(['compare', str(mcap)]) == 2
    assert 'runs of 2 benches (bench_a, bench_b); choose one with --bench' in \
        one_error_line(capsys)
    out = tmp_path / 'b.json'
    assert main(['compare', str(mcap), '--bench', 'bench_b', '--json', str(out)]) == 0
    capsys.readouterr()
    res = json.loads(out.read_text())
    assert [(r['run_id'], r['bench_id']) for r in res['runs']] == [('b1', 'bench_b')]
    ref = evaluate(problem, problem.simulate(other))
    # to rounding: the kernel's compiled and NumPy paths agree to the last bits, and which one a
    # process takes depends on what it imported before (seen with test_bench.py first)
    assert res['runs'][0]['metrics']['error'] == pytest.approx(ref['error'], rel=1e-12)
    assert main(['compare', str(mcap), '--bench', 'bench_c']) == 2
    assert 'run of bench bench_c' in one_error_line(capsys)
    assert main(['compare', str(mcap), '--bench', 'bench_a', '--run', 'b1']) == 2
    assert 'no run b1 of bench bench_a' in one_error_line(capsys)


def test_compare_warns_that_a_run_with_contact_before_t0_is_not_the_diagnosis_figure(
        tmp_path, capsys):
    # the record starts at t = 0: a time offset below 0 lost the pulse before it (and the zero
    # the diagnosis takes on it); one after t = 0, or none, loses nothing
    problem = build_problem(load_settings(default_config_path()), load_acd(None))
    plastic = [0.5] * len(get_effect('plastic_unloading').params)
    mcap = tmp_path / 'late.mcap'
    x = problem.x_init
    _record(mcap, problem, [('r-late', 'extended', x), ('r-after', 'extended', x),
                            ('r-base', 'baseline', x)],
            extensions=[(['plastic_unloading', 'time_offset'], plastic + [-0.004]),
                        (['time_offset', 'plastic_unloading'], [0.003] + plastic), None])
    assert main(['compare', str(mcap)]) == 0
    warned = [line for line in capsys.readouterr().err.splitlines() if 'warning' in line]
    assert len(warned) == 1, warned
    assert warned[0].startswith('mkm: warning: run r-late: its contact is 4.00 ms before t = 0')
