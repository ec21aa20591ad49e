"""Shared helpers of the node tests: private domains, processes, calls, reference fits."""
import os
import subprocess
import warnings
from contextlib import contextmanager

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

import rosutil
from mkm_ros.config import default_config_path, load_settings
from mkm_ros.data.load import load_acd
from mkm_ros.fitting.fit import fit
from mkm_ros.fitting.problem import build_problem

CONFIG = str(default_config_path())
DOMAIN_BASE = 11 + (os.getpid() % 4) * 8  # 11..42: one domain per test, below the ephemeral ports
REL = 1e-9


def ros_env(offset: int, monkeypatch) -> tuple[int, dict]:
    """Give this test a private domain, in our env (before rclpy.init) and the children's."""
    domain = DOMAIN_BASE + offset
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.delenv('ROS_LOCALHOST_ONLY', raising=False)
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    env['PYTHONPATH'] = os.pathsep.join([str(rosutil.REPO)] + [
        p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    return domain, env


@contextmanager
def processes():
    """Stop every started process (SIGINT to its group, then SIGKILL), whatever happens."""
    procs = []
    try:
        yield procs
    finally:
        for p in procs:
            try:
                rosutil.stop(p, timeout=10)
            except subprocess.TimeoutExpired:
                pass


@contextmanager
def ros_node(domain: int):
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('test_nodes', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        yield node, ex
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def call(ex, client, request, timeout=10.0):
    assert client.wait_for_service(timeout), f'{client.srv_name} not available'
    future = client.call_async(request)
    ex.spin_until_future_complete(future, timeout_sec=timeout)
    assert future.done(), f'{client.srv_name}: no answer'
    return future.result()


def param(name, value):
    """Build a Parameter message of a typed value with rclpy's builder ([]: see strings)."""
    return Parameter(name, value=value).to_parameter_msg()


def strings(name, values):
    """Build a STRING_ARRAY Parameter message ([] included)."""
    return Parameter(name, Parameter.Type.STRING_ARRAY, list(values)).to_parameter_msg()


def doubles(name, values):
    """Build a DOUBLE_ARRAY Parameter message ([] included)."""
    return Parameter(name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in values]
                     ).to_parameter_msg()


def burst_of_evaluations(node, ex, n: int, timeout=60.0) -> list:
    """Send n EVALUATE calls at once (client QoS deep enough for every reply); the replies."""
    from rclpy.qos import QoSProfile
    client = node.create_client(Trigger, '/simulator/evaluate', qos_profile=QoSProfile(depth=n))
    assert client.wait_for_service(10)
    futures = [client.call_async(Trigger.Request()) for _ in range(n)]
    rosutil.spin_until(ex, lambda: all(f.done() for f in futures), timeout)
    return [f.result() for f in futures if f.done()]


def simulator(env, log, name='simulator', extra=()):
    return rosutil.start_node('mkm_ros.nodes.simulator', [
        '--params-file', CONFIG, '-r', f'__node:={name}', '-p', 'real_time_factor:=0.0',
        '-p', f"publish_clock:={'true' if name == 'simulator' else 'false'}", *extra], env, log)


def optimizer(env, log, budget, sims, extra=(), mode='swarm'):
    p, i = budget
    return rosutil.start_node('mkm_ros.nodes.optimizer', [
        '--params-file', CONFIG, '-p', f'pso.particles:={p}', '-p', f'pso.iterations:={i}',
        '-p', f"simulators:=[{', '.join(repr(s) for s in sims)}]", '-p', f'mode:={mode}',
        '-p', 'final_real_time_factor:=0.0', *extra], env, log)


def in_process_fit(particles, iterations):
    settings = load_settings(CONFIG, {'pso.particles': particles, 'pso.iterations': iterations})
    problem = build_problem(settings, load_acd(None))
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')  # parameters on their bounds: expected at tiny budgets
        return problem, fit(problem)


def assert_same_fit(result: dict, reference):
    """Assert ROS fit == in-process fit: same best parameters, error within 1e-9.

    A single-set and a batch simulation may differ only in rounding.
    """
    assert result['parameters'].keys() == reference.parameters.keys()
    for name, value in reference.parameters.items():
        assert result['parameters'][name] == pytest.approx(value, rel=REL), name
    assert result['error'] == pytest.approx(reference.error, rel=REL)
    np.testing.assert_allclose(result['history'], reference.history, rtol=REL)
    assert result['pso_error'] == pytest.approx(reference.pso_error, rel=REL)
    for name, value in reference.pso_parameters.items():
        assert result['pso_parameters'][name] == pytest.approx(value, rel=REL), name
    assert result['pso']['nfev'] == reference.pso.nfev
