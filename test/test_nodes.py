"""Simulator and optimizer as real processes, each test on its own local ROS 2 domain."""
import json
import math
import os
import signal
import time

import pytest
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
from std_msgs.msg import String
from std_srvs.srv import Trigger

import rosutil
from mkm_ros.config import load_settings
from mkm_ros.data.load import load_acd
from mkm_ros import diagnosis as fx
from mkm_ros.diagnosis import DEFAULT_SUBSTEPS
from mkm_ros.fitting.problem import build_problem
from nodeutil import (CONFIG, REL, assert_same_fit, burst_of_evaluations, call, doubles,
                      in_process_fit, optimizer, param, processes, ros_env, ros_node,
                      simulator, strings)


def test_fit_through_the_graph_equals_in_process_fit(tmp_path, monkeypatch):
    _, env = ros_env(0, monkeypatch)
    out = tmp_path / 'result.json'
    with processes() as procs:
        sims = [simulator(env, tmp_path / 'sim1.log'),
                simulator(env, tmp_path / 'sim2.log', 'simulator_2')]
        procs += sims
        opt = optimizer(env, tmp_path / 'opt.log', (6, 4), ['simulator', 'simulator_2'],
                        ['-p', f'result_json:={out}'])
        procs.append(opt)
        assert opt.wait(90) == 0, (tmp_path / 'opt.log').read_text()
        assert [rosutil.stop(s) for s in sims] == [0, 0]  # SIGINT: a clean exit
        sim_log = (tmp_path / 'sim1.log').read_text()
    result = json.loads(out.read_text())
    _, reference = in_process_fit(6, 4)
    assert_same_fit(result, reference)
    ros = result['ros']
    assert sum(ros['evaluations'].values()) == 30
    assert all(n > 0 for n in ros['evaluations'].values()), ros  # the swarm was shared
    assert ros['final_simulator'] == 'simulator'
    assert f"run {ros['final_run_id']} (final): 300 samples" in sim_log
    assert result['metrics']['error'] == pytest.approx(result['error'], rel=REL)
    for key in ('error', 'parameters', 'pso', 'history', 'metrics', 'wall_time_s'):
        assert key in result  # the shape of `mkm fit --json`


def optimizers_against_it(env, tmp_path, procs):
    """Optimizers against /simulator: candidates it rejects (k above its range) count as an
    infinite error; a different scenario is refused before any evaluation."""
    rejected = optimizer(env, tmp_path / 'rejected.log', (2, 1), ['simulator'], [
        '-p', 'bounds.k_min:=[2.0e12]', '-p', 'bounds.k_max:=[3.0e12]'])
    mismatch = optimizer(env, tmp_path / 'mismatch.log', (2, 1), ['simulator'],
                         ['-p', 'scenario.v0_mps:=10.0'])
    procs += [rejected, mismatch]
    assert rejected.wait(60) == 1 and mismatch.wait(60) == 1
    text = (tmp_path / 'rejected.log').read_text()
    assert "[WARN]" in text and 'rejected candidate' in text and 'infinite error' in text
    assert '[ERROR]' in text and 'no candidate gave a finite error' in text
    text = (tmp_path / 'mismatch.log').read_text()
    assert '[ERROR]' in text and 'scenario.v0_mps' in text and 'same params file' in text


def test_simulator_rejects_bad_parameters_and_keeps_its_values(tmp_path, monkeypatch):
    domain, env = ros_env(1, monkeypatch)
    problem = build_problem(load_settings(CONFIG), load_acd(None))
    zero_mass = '[' + ', '.join(['1000.0', '0.0'] + ['10.0'] * 5) + ']'
    with processes() as procs:
        sim = simulator(env, tmp_path / 'sim.log')
        bad_mass = simulator(env, tmp_path / 'mass.log', 'bad_mass',
                             ['-p', f'model.masses_kg:={zero_mass}'])
        bad_acd = simulator(env, tmp_path / 'acd.log', 'bad_acd', ['-p', 'acd:=/no/such.csv'])
        procs += [sim, bad_mass, bad_acd]
        with ros_node(domain) as (node, ex):
            set_one = node.create_client(SetParameters, '/simulator/set_parameters')
            set_all = node.create_client(SetParametersAtomically,
                                         '/simulator/set_parameters_atomically')
            get = node.create_client(GetParameters, '/simulator/get_parameters')
            evaluate = node.create_client(Trigger, '/simulator/evaluate')
            cases = {'k1': -5.0, 'k2': math.nan, 'c3': 0.0, 'k4': 'stiff', 'scenario.dt_s': 1.0,
                     'model.masses_kg': [1000.0, 0.0, 50.0, 180.0, 40.0, 45.0, 5.0],
                     'acd': '/etc/passwd', 'stream_priority': 5, 'filter_cfc': 60.0}
            reply = call(ex, set_one, SetParameters.Request(
                parameters=[param(n, v) for n, v in cases.items()]))
            for (name, _), res in zip(cases.items(), reply.results):
                assert not res.successful, name
                assert res.reason and '\n' not in res.reason, name
            reasons = {n: r.reason for n, r in zip(cases, reply.results)}
            assert 'k1' in reasons['k1'] and 'c3' in reasons['c3'] and 'k2' in reasons['k2']
            # ROS's own messages: wrong type, range, read-only (acd: no remote file reads)
            assert reasons['k4'].startswith('Wrong parameter type')
            assert reasons['filter_cfc'].startswith('Wrong parameter type')
            assert 'out of range' in reasons['scenario.dt_s']
            for name in ('model.masses_kg', 'acd', 'stream_priority'):
                assert reasons[name] == f'Trying to set a read-only parameter: {name}.'
            # the documented limits: samples per run
            reply = call(ex, set_all, SetParametersAtomically.Request(parameters=[
                param('scenario.dt_s', 1e-5), param('scenario.duration_s', 1.0)]))
            assert not reply.result.successful
            assert 'exceed the limit of 20000' in reply.result.reason
            # an integer or a number in scientific notation on a double: stored as a double
            reply = call(ex, set_one, SetParameters.Request(parameters=[
                param('c5', 80000), param('c6', '7e4')]))
            assert all(r.successful for r in reply.results), reply.results
            reply = call(ex, get, GetParameters.Request(names=['c5', 'c6']))
            assert [(v.type, v.double_value) for v in reply.values] == [(3, 80e3), (3, 70e3)]
            # atomic: one bad value rejects the whole change
            reply = call(ex, set_all, SetParametersAtomically.Request(
                parameters=[param('k1', 33270.0), param('c1', -1.0)]))
            assert not reply.result.successful and 'c1' in reply.result.reason
            names = ['k1', 'k2', 'c3', 'k4', 'c1', 'scenario.dt_s']
            reply = call(ex, get, GetParameters.Request(names=names))
            values = [v.double_value for v in reply.values]
            assert values == [30e3, 600e3, 6e3, 100e3, 70e3, 1e-3]  # the config's, unchanged
            # a good value is taken, and EVALUATE is the core's FitProblem.simulate, bit for bit
            reply = call(ex, set_all, SetParametersAtomically.Request(
                parameters=[param('k1', 33270.0)]))
            assert reply.result.successful, reply.result.reason
            reply = call(ex, evaluate, Trigger.Request())
            burst = burst_of_evaluations(node, ex, 1000)
            optimizers_against_it(env, tmp_path, procs)
        assert reply.success
        # a burst of 1000 calls: every call answered, the excess with a clear "busy"
        assert len(burst) == 1000, len(burst)
        busy = [json.loads(r.message) for r in burst if not r.success]
        assert busy and all(b.get('busy') and b['error'].startswith('busy:') for b in busy)
        assert sum(r.success for r in burst) >= 1
        got = json.loads(reply.message)
        x = problem.x_init.copy()
        x[0] = 33270.0
        sim_ref = problem.simulate(x[None, :])
        assert got['parameters']['k1'] == 33270.0 and got['stable'] is True
        assert got['body_accel_mps2'] == sim_ref.body_accel_mps2[0].tolist()
        assert got['deformation_m'] == sim_ref.deformation_m[0].tolist()
        # user errors at start-up: one error line, exit status 1
        for proc, log, text in ((bad_mass, 'mass.log', 'model.masses_kg'),
                                (bad_acd, 'acd.log', '/no/such.csv')):
            assert proc.wait(30) == 1
            lines = (tmp_path / log).read_text().strip().splitlines()
            assert len(lines) == 1 and '[ERROR]' in lines[0] and text in lines[0], lines


def test_optimizer_without_simulators_fails_clearly(tmp_path, monkeypatch):
    _, env = ros_env(2, monkeypatch)
    with processes() as procs:
        start = time.monotonic()
        opt = optimizer(env, tmp_path / 'opt.log', (4, 2), ['nobody'],
                        ['-p', 'max_wait_s:=1.0'])
        procs.append(opt)
        assert opt.wait(30) == 1
    assert time.monotonic() - start < 20
    text = (tmp_path / 'opt.log').read_text()
    assert '[ERROR]' in text and 'nobody' in text and 'max_wait_s' in text
    # Ctrl-C (SIGINT) or SIGTERM while it waits: a clean stop, exit 0, as ROS 2 nodes end
    for sig in (signal.SIGINT, signal.SIGTERM):
        log = tmp_path / f'stopped_{sig.name}.log'
        with processes() as procs:
            opt = optimizer(env, log, (4, 2), ['nobody'], ['-p', 'max_wait_s:=60.0'])
            procs.append(opt)
            end = time.monotonic() + 30
            while 'masses scaled' not in log.read_text() and time.monotonic() < end:
                time.sleep(0.1)  # up: the node has logged its set-up
            time.sleep(1.0)  # and waiting for its simulator
            code = rosutil.stop(opt, sig)
            assert code == 0, (code, log.read_text())
        text = log.read_text()
        assert 'interrupted: the fit did not finish' in text, text
        assert '[ERROR]' not in text and 'Traceback' not in text, text


def test_optimizer_uses_only_its_benchs_simulators(tmp_path, monkeypatch):
    """A simulator of another bench is refused; so is a name two nodes answer to."""
    domain, env = ros_env(7, monkeypatch)
    with processes() as procs:
        procs += [simulator(env, tmp_path / 'other.log', 'sim_other', ['-p', 'bench_id:=other']),
                  simulator(env, tmp_path / 'twin1.log', 'twin', ['-p', 'bench_id:=mine']),
                  simulator(env, tmp_path / 'twin2.log', 'twin', ['-p', 'bench_id:=mine'])]
        with ros_node(domain) as (node, ex):  # both twins discovered: the graph as it is
            assert rosutil.spin_until(ex, lambda: node.count_services('/twin/evaluate') == 2, 60)
        # the twin's fit runs long: a fresh optimizer may discover the second twin only after
        # its first check (late discovery under load), and it checks again before every swarm
        opts = [optimizer(env, tmp_path / f'{n}.log', size, [n],
                          ['-p', 'bench_id:=mine', '-p', 'max_wait_s:=20.0'])
                for n, size in (('sim_other', (4, 20)), ('twin', (4, 1000)))]
        procs += opts
        assert [o.wait(60) for o in opts] == [1, 1]
    text = (tmp_path / 'sim_other.log').read_text()
    assert "[ERROR]" in text and "belongs to bench 'other'" in text and 'not used' in text
    text = (tmp_path / 'twin.log').read_text()
    assert '[ERROR]' in text and "2 nodes answer as simulator '/twin'" in text


def test_fit_survives_a_killed_simulator(tmp_path, monkeypatch):
    domain, env = ros_env(3, monkeypatch)
    out = tmp_path / 'result.json'
    budget = (20, 40)
    with processes() as procs:
        sim2 = simulator(env, tmp_path / 'sim2.log', 'simulator_2')
        procs += [simulator(env, tmp_path / 'sim1.log'), sim2]
        with ros_node(domain) as (node, ex):
            progress = []
            node.create_subscription(String, '/optimizer/progress',
                                     lambda m: progress.append(json.loads(m.data)), 10)
            opt = optimizer(env, tmp_path / 'opt.log', budget, ['simulator', 'simulator_2'],
                            ['-p', f'result_json:={out}', '-p', 'call_timeout_s:=1.0'],
                            mode='particle')
            procs.append(opt)
            killed = rosutil.spin_until(ex, lambda: any(p['iteration'] >= 2 for p in progress)
                                        or opt.poll() is not None, 60)
            assert killed and opt.poll() is None, 'the fit ended before the kill'
            os.killpg(sim2.pid, signal.SIGKILL)
            start = time.monotonic()
            while opt.poll() is None and time.monotonic() - start < 60:
                ex.spin_once(timeout_sec=0.05)
        assert opt.wait(5) == 0, (tmp_path / 'opt.log').read_text()
    log = (tmp_path / 'opt.log').read_text()
    assert "[WARN]" in log and "simulator 'simulator_2' did not answer" in log
    result = json.loads(out.read_text())
    assert result['ros']['timeouts']['simulator_2'] >= 1
    _, reference = in_process_fit(*budget)
    assert_same_fit(result, reference)  # which simulator evaluated a candidate does not matter


def test_simulator_with_effects_is_the_diagnosis_model(tmp_path, monkeypatch):
    domain, env = ros_env(5, monkeypatch)
    problem = build_problem(load_settings(CONFIG), load_acd(None))
    model = fx.ExtendedModel(problem, (fx.get('plastic_unloading'),), DEFAULT_SUBSTEPS, 60)
    ref = model.simulate(model.vector(problem.x_init, {'plastic_unloading': [5.0]}))
    with processes() as procs:
        sim = simulator(env, tmp_path / 'sim.log', extra=[
            '-p', "effects:=['plastic_unloading']", '-p', 'effect_params:=[5.0]',
            '-p', 'filter_cfc:=60'])
        bad = simulator(env, tmp_path / 'bad.log', 'bad_effect',
                        ['-p', "effects:=['no_such_effect']", '-p', 'effect_params:=[1.0]'])
        procs += [sim, bad]
        with ros_node(domain) as (node, ex):
            set_one = node.create_client(SetParameters, '/simulator/set_parameters')
            set_all = node.create_client(SetParametersAtomically,
                                         '/simulator/set_parameters_atomically')
            get = node.create_client(GetParameters, '/simulator/get_parameters')
            evaluate_srv = node.create_client(Trigger, '/simulator/evaluate')
            top = float(fx.get('plastic_unloading').upper[0])  # the library's own bound
            cases = [('effects', ['no_such_effect'], "effects: unknown effect 'no_such_effect'"),
                     ('effect_params', [5.0, 2.0], 'plastic_unloading.unload_ratio'),
                     ('effect_params', [2 * top], f'outside [1, {top:g}]'),
                     ('filter_cfc', 61, 'filter_cfc'),
                     ('filter_cfc', 180, 'too low for CFC 180')]
            reply = call(ex, set_one, SetParameters.Request(
                parameters=[param(n, v) for n, v, _ in cases]))
            for (name, _, why), res in zip(cases, reply.results):
                assert not res.successful and why in res.reason, (name, res.reason)
                assert '\n' not in res.reason
            # a wrong length is refused atomically with the effect that needs it
            reply = call(ex, set_all, SetParametersAtomically.Request(parameters=[
                strings('effects', ['plastic_unloading', 'time_offset']),
                doubles('effect_params', [5.0])]))
            assert not reply.result.successful
            assert 'effect_params: 2 value(s) needed' in reply.result.reason
            names = ['effects', 'effect_params', 'filter_cfc']
            reply = call(ex, get, GetParameters.Request(names=names))
            assert [list(reply.values[0].string_array_value),
                    list(reply.values[1].double_array_value),
                    reply.values[2].integer_value] == [['plastic_unloading'], [5.0], 60]
            got = json.loads(call(ex, evaluate_srv, Trigger.Request()).message)
            # an optimizer does not fit on a simulator with effects
            opt = optimizer(env, tmp_path / 'opt.log', (2, 1), ['simulator'])
            procs.append(opt)
            assert opt.wait(60) == 1
            # back to the linear chain: the core's FitProblem.simulate again
            reply = call(ex, set_all, SetParametersAtomically.Request(parameters=[
                strings('effects', []), doubles('effect_params', []), param('filter_cfc', 0)]))
            assert reply.result.successful, reply.result.reason
            linear = json.loads(call(ex, evaluate_srv, Trigger.Request()).message)
        assert bad.wait(30) == 1
    assert got['body_accel_mps2'] == ref.body_accel_mps2[0].tolist()  # bit for bit
    assert got['deformation_m'] == ref.deformation_m[0].tolist()
    assert got['parameters']['plastic_unloading.unload_ratio'] == 5.0
    assert (got['effects'], got['effect_params'], got['filter_cfc']) == (
        ['plastic_unloading'], [5.0], 60)
    plain = problem.simulate(problem.x_init[None, :])
    assert linear['body_accel_mps2'] == plain.body_accel_mps2[0].tolist()
    assert linear['effects'] == [] and 'plastic_unloading.unload_ratio' not in linear['parameters']
    text = (tmp_path / 'opt.log').read_text()
    assert '[ERROR]' in text and 'effects is' in text and 'linear chain' in text
    lines = (tmp_path / 'bad.log').read_text().strip().splitlines()
    assert len(lines) == 1 and '[ERROR]' in lines[0] and 'no_such_effect' in lines[0], lines
