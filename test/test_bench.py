"""The bench (`bench`, the processes of nodes/graph.py) end to end, on a private domain."""
import json
import subprocess
import sys
import warnings

import numpy as np
import pytest

import rosutil
from mkm_ros import diagnosis as fx
from mkm_ros.diagnosis import DEFAULT_SUBSTEPS, run_diagnosis
from mkm_ros.fitting.fit import evaluate
from nodeutil import REL, assert_same_fit, in_process_fit, ros_env


def test_bench_end_to_end(tmp_path, monkeypatch):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from mkm_ros.logging.reader import read_metadata
    domain, env = ros_env(4, monkeypatch)
    out = tmp_path / 'run'
    proc = subprocess.run(
        [sys.executable, '-m', 'mkm_ros.nodes.bench', '--particles', '4', '--iterations', '3',
         '--out', str(out), '--domain-id', str(domain), '--real-time-factor', '1'],
        env=env, cwd=rosutil.REPO, capture_output=True, text=True, timeout=150,
        start_new_session=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = json.loads((out / 'result.json').read_text())
    assert 'bench summary' in proc.stdout and f"{result['error']:.4f}" in proc.stdout
    for png in ('fit_acceleration.png', 'fit_deformation.png', 'fit_convergence.png'):
        assert (out / png).stat().st_size > 0
    mcap, = out.glob('*.mcap')
    assert str(mcap) in proc.stdout
    problem, reference = in_process_fit(4, 3)
    assert_same_fit(result, reference)
    n = problem.scenario.n_samples
    store = get_typestore(Stores.ROS2_KILTED)
    with Reader(mcap) as bag:
        conns = {c.topic: c for c in bag.connections}
        assert conns['/simulator/mass_states'].msgtype == 'sensor_msgs/msg/JointState'
        assert conns['/clock'].msgtype == 'rosgraph_msgs/msg/Clock'
        assert conns['/simulator/run_event'].msgtype == 'std_msgs/msg/String'
        assert conns['/optimizer/result'].msgtype == 'std_msgs/msg/String'
        assert conns['/simulator/mass_states'].msgcount == n  # the final run's samples only
        assert conns['/clock'].msgcount == n
        assert conns['/optimizer/progress'].msgcount == 4  # iterations 0..3
        states = [(t, store.deserialize_cdr(raw, c.msgtype)) for c, t, raw in
                  bag.messages(connections=[conns['/simulator/mass_states']])]
        events = [json.loads(store.deserialize_cdr(raw, c.msgtype).data) for c, _, raw in
                  bag.messages(connections=[conns['/simulator/run_event']])]
    assert [e['event'] for e in events] == ['start', 'end']
    assert events[0]['kind'] == 'final' and events[0]['run_id'] == result['ros']['final_run_id']
    # one bench id on every payload; one naming of the masses, m1 (body) .. m7 (front)
    assert result['bench_id'].startswith('bench_')
    assert {e['bench_id'] for e in events} == {result['bench_id']}
    assert events[0]['mass_names'] == list(states[0][1].name) == [f'm{i}' for i in range(1, 8)]
    assert events[0]['parameters'] == result['parameters']
    # the recorded final run is the core's response of the best parameters
    best = problem.simulate(problem.vector(result['parameters']))
    body = np.array([m.effort[0] for _, m in states])  # JointState effort: force, N
    assert events[0]['effort_unit'] == 'N'
    np.testing.assert_array_equal(body, best.body_accel_mps2[0] * events[0]['masses_kg'][0])
    stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for _, m in states])
    np.testing.assert_allclose(np.diff(stamps), problem.scenario.dt_s, atol=1e-9)
    span = (states[-1][0] - states[0][0]) * 1e-9  # receive times: paced at real time
    assert 0.9 * problem.scenario.duration_s <= span < 3 * problem.scenario.duration_s
    meta = read_metadata(mcap)
    assert f"mkm_ros.run.{events[0]['run_id']}" in meta and 'rosbag2' in meta


def test_bench_diagnose_end_to_end(tmp_path, monkeypatch):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from mkm_ros.logging.runs import read_runs
    domain, env = ros_env(6, monkeypatch)
    out = tmp_path / 'run'
    proc = subprocess.run(
        [sys.executable, '-m', 'mkm_ros.nodes.bench', '--particles', '6', '--iterations', '4',
         '--out', str(out), '--domain-id', str(domain), '--real-time-factor', '1',
         '--diagnose'],
        env=env, cwd=rosutil.REPO, capture_output=True, text=True, timeout=240,
        start_new_session=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = json.loads((out / 'result.json').read_text())
    diag = json.loads((out / 'diagnosis.json').read_text())
    compared = json.loads((out / 'compare.json').read_text())
    assert result['diagnosis'] == diag
    for name in ('diagnosis.md', 'diagnosis_residual.png', 'diagnosis_candidates.png',
                 'compare_acceleration.png'):
        assert (out / name).stat().st_size > 0, name
    # the same fit and diagnosis in this process
    problem, reference = in_process_fit(6, 4)
    assert_same_fit(result, reference)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        here = run_diagnosis(problem, baseline=reference)
    cfc = None  # the objective filters the model like the data: runs stream unfiltered
    linear = fx.ExtendedModel(problem, (), DEFAULT_SUBSTEPS, cfc)
    before = evaluate(problem, linear.simulate(here.baseline_x))['error']
    after = here.to_json()['extended']['error']
    assert diag['identified_effects'] == here.identified_effects
    assert diag['extended']['error'] == pytest.approx(after, rel=REL)
    # the recording: final, baseline, extended, every sample
    n = problem.scenario.n_samples
    store = get_typestore(Stores.ROS2_KILTED)
    mcap, = out.glob('*.mcap')
    with Reader(mcap) as bag:
        conns = {c.topic: c for c in bag.connections}
        assert conns['/simulator/mass_states'].msgcount == 3 * n
        events = [json.loads(store.deserialize_cdr(raw, c.msgtype).data) for c, _, raw in
                  bag.messages(connections=[conns['/simulator/run_event']])]
        results = [json.loads(store.deserialize_cdr(raw, c.msgtype).data) for c, _, raw in
                   bag.messages(connections=[conns['/optimizer/result']])]
    assert [(e['kind'], e['event']) for e in events] == [
        (k, w) for k in ('final', 'baseline', 'extended') for w in ('start', 'end')]
    assert all(e['filter_cfc'] == (cfc or 0) for e in events[2:])
    start = {e['kind']: e for e in events if e['event'] == 'start'}
    assert start['baseline']['effects'] == [] and start['final']['filter_cfc'] == 0
    assert start['extended']['effects'] == here.identified_effects
    for name, values in here.effect_params().items():
        for p, v in values.items():
            assert start['extended']['parameters'][f'{name}.{p}'] == pytest.approx(v, rel=REL)
    assert results[-1]['diagnosis']['status'] == diag['status']
    runs = {r.kind: r for r in read_runs(mcap, 'simulator')}
    assert sorted(runs) == ['baseline', 'extended', 'final']
    for kind in ('baseline', 'extended'):
        r = runs[kind]
        assert r.run_id == diag['ros']['runs'][kind]['run_id']
        assert len(r.t_s) == n and r.end['complete'] and r.end['samples_sent'] == n
    # the streamed extended run is the diagnosis model of the parameters it was given
    ros_ext = diag['ros']['runs']['extended']
    model = fx.ExtendedModel(problem, tuple(fx.get(e) for e in ros_ext['effects']),
                             DEFAULT_SUBSTEPS, cfc)
    kc = problem.vector({k: v for k, v in ros_ext['parameters'].items() if '.' not in k})
    split = dict(zip(ros_ext['effects'], np.split(np.array(ros_ext['effect_params']), np.cumsum(
        [fx.get(e).n_params for e in ros_ext['effects']])[:-1]))) if ros_ext['effects'] else {}
    sim = model.simulate(model.vector(kc, split))
    # recorded as the force m·a (JointState effort) and read back over the mass: to an ulp
    np.testing.assert_array_max_ulp(runs['extended'].a[:, 0], sim.body_accel_mps2[0], maxulp=1)
    # mkm compare of the MCAP: before and after, as the diagnosis scored them
    errors = {r['kind']: r['metrics']['error'] for r in compared['runs']}
    assert errors['baseline'] == pytest.approx(before, rel=REL)
    assert errors['extended'] == pytest.approx(after, rel=REL)
    assert errors['final'] == pytest.approx(result['error'], rel=REL)
    assert diag['ros']['runs']['baseline']['error'] == pytest.approx(before, rel=REL)
    assert f"baseline {errors['baseline']:.4f} m/s² -> extended {errors['extended']:.4f}" \
        in proc.stdout
    assert f"diagnosis: {diag['status']}" in proc.stdout
