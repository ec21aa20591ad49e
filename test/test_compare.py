"""`mkm compare` on a recording: the same metrics as the in-process evaluation of that run."""
import json

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from mkm_ros.cli.main import main
from mkm_ros.config import default_config_path, load_settings
from mkm_ros.data.load import load_acd
from mkm_ros.fitting.fit import evaluate
from mkm_ros.fitting.problem import build_problem
from mkm_ros.logging.mcap_io import McapRecorder


def _record(path, problem, runs):
    """Write runs the way the simulator publishes them: start event, one JointState a sample, end."""
    t_ns = 1_000_000_000
    with McapRecorder(path) as rec:
        for run_id, kind, x in runs:
            sim = problem.simulate(x)
            params = problem.parameters(x)
            start = {'run_id': run_id, 'event': 'start', 'kind': kind, 'stamp_s': 0.0,
                     'parameters': params, 'n_samples': int(sim.t_s.size), 'dt_s': problem.scenario.dt_s}
            rec.write('/simulator/run_event', 'std_msgs/msg/String',
                      serialize_message(String(data=json.dumps(start))), t_ns, t_ns)
            for i, t in enumerate(sim.t_s):
                t_ns += 1_000_000
                msg = JointState(name=list(problem.chain.names), position=sim.x[0, i].tolist(),
                                 velocity=sim.v[0, i].tolist(), effort=sim.a[0, i].tolist())
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(round(t * 1e9)), 10 ** 9)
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


def test_compare_bad_inputs(tmp_path, capsys):
    assert main(['compare', str(tmp_path / 'none.mcap')]) == 2
    assert 'none.mcap: file not found' in capsys.readouterr().err
    problem = build_problem(load_settings(default_config_path()), load_acd(None))
    mcap = tmp_path / 'evals.mcap'
    _record(mcap, problem, [('r1', 'evaluation', problem.x_init)])
    assert main(['compare', str(mcap)]) == 2
    assert 'no recorded final/baseline/extended run' in capsys.readouterr().err
    assert main(['compare', str(mcap), '--run', 'zzz']) == 2
    assert 'no run zzz' in capsys.readouterr().err
