"""The package driven as a ROS user drives it: the real ros2 command line.

`ros2 run`, `ros2 param set/get/dump` -> `--params-file`, `ros2 topic hz` on a 10 s live run,
and `ros2 launch mkm_ros bench.launch.py` with one and two simulators (two benches at once on
one ROS domain, in two namespaces: each recording holds its own bench only). The ros2 CLI comes
from the wheels of ../shared/wheels/ros2cli (scripts/setup.sh installs them when that folder
exists); without them these tests skip.
"""
import importlib.util
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

import rosutil
from mkm_ros.config import default_config_path
from nodeutil import assert_same_fit, in_process_fit

ROS2 = Path(sys.executable).parent / 'ros2'
INSTALL = rosutil.REPO / 'install' / 'mkm_ros'
pytestmark = pytest.mark.skipif(
    not ROS2.exists() or importlib.util.find_spec('ros2cli') is None
    or importlib.util.find_spec('launch_ros') is None or not INSTALL.is_dir(),
    reason='the ros2 CLI is not installed here (scripts/setup.sh installs it into .venv from '
           '../shared/wheels/ros2cli when that folder exists) or the package is not built')
CONFIG = str(default_config_path())


def cli_env() -> dict:
    """Our private local domain, the venv as the ament prefix, the package's install on it."""
    env = rosutil.ros_env()
    env['AMENT_PREFIX_PATH'] = os.pathsep.join([str(INSTALL), sys.prefix])
    env['PATH'] = os.pathsep.join([str(ROS2.parent), env.get('PATH', '')])
    return env


def ros2(*args, timeout=60.0) -> str:
    """``ros2 ARGS``: its stdout and stderr."""
    proc = subprocess.run([str(ROS2), *args], env=cli_env(), cwd=rosutil.REPO, timeout=timeout,
                          capture_output=True, text=True, stdin=subprocess.DEVNULL,
                          start_new_session=True)
    return proc.stdout + proc.stderr


def ros2_param(verb, *args) -> str:
    """``ros2 param VERB --no-daemon ARGS`` (no daemon left running), again while discovery
    has not found the node yet."""
    for _ in range(10):
        out = ros2('param', verb, '--no-daemon', '--spin-time', '2', *args)
        if 'Node not found' not in out:
            return out
    return out


def start(args, log: Path) -> subprocess.Popen:
    return rosutil.start_command([str(ROS2), *args], cli_env(), log)


def wait_param(node: str, name: str, timeout=60.0) -> str:
    """`ros2 param get` once the node answers."""
    end = time.monotonic() + timeout
    while True:
        out = ros2_param('get', node, name)
        if 'value is' in out or 'values are' in out or time.monotonic() > end:
            return out
        time.sleep(0.5)


def stop_all(procs):
    for p in procs:
        try:
            rosutil.stop(p, timeout=15)
        except subprocess.TimeoutExpired:
            pass


def test_run_param_dump_reload_optimizer_and_topic_hz(tmp_path):
    procs = []
    try:
        sim = start(['run', 'mkm_ros', 'simulator', '--ros-args', '--params-file', CONFIG],
                    tmp_path / 'sim.log')
        procs.append(sim)
        assert 'Double value is: 30000.0' in wait_param('/simulator', 'k1')

        def param_set(name, value):
            return ros2_param('set', '/simulator', name, value)
        assert 'Set parameter successful' in param_set('k1', '500000')  # integer: a double
        assert 'Double value is: 500000.0' in wait_param('/simulator', 'k1')
        assert 'Set parameter successful' in param_set('k1', '1e5')  # YAML reads a string
        assert 'Double value is: 100000.0' in wait_param('/simulator', 'k1')
        out = param_set('k2', 'stiff')
        assert 'Setting parameter failed: Wrong parameter type' in out, out
        assert 'out of range' in param_set('scenario.dt_s', '1.0')
        out = param_set('acd', '/etc/passwd')
        assert 'Trying to set a read-only parameter: acd' in out and 'root' not in out, out
        dump = ros2_param('dump', '/simulator')
        for line in ('effects: []', 'effect_params: []', 'masses_kg: []', 'k1: 100000.0',
                     'publish_clock: false'):
            assert line in dump, line
        (tmp_path / 'p.yaml').write_text(dump)
        rosutil.stop(sim)
        # the dump starts the same node again, with the values it had
        sim = start(['run', 'mkm_ros', 'simulator', '--ros-args', '--params-file',
                     str(tmp_path / 'p.yaml'), '-p', 'publish_clock:=true'],
                    tmp_path / 'sim2.log')
        procs.append(sim)
        assert 'Double value is: 100000.0' in wait_param('/simulator', 'k1')
        assert 'String values are: []' in wait_param('/simulator', 'effects')
        # ros2 run of the optimizer: the fit of `mkm fit` through this simulator
        out = tmp_path / 'result.json'
        opt = start(['run', 'mkm_ros', 'optimizer', '--ros-args', '--params-file', CONFIG,
                     '-p', 'pso.particles:=6', '-p', 'pso.iterations:=3',
                     '-p', f'result_json:={out}'], tmp_path / 'opt.log')
        procs.append(opt)
        assert opt.wait(90) == 0, (tmp_path / 'opt.log').read_text()
        assert_same_fit(json.loads(out.read_text()), in_process_fit(6, 3)[1])
        late_joiner_gets_the_latest_event()
        # ros2 topic hz on a 10 s live run
        assert 'Set parameter successful' in param_set('scenario.max_duration_s', '10.0')
        assert 'Set parameter successful' in param_set('scenario.duration_s', '10.0')
        hz = start(['topic', 'hz', '/simulator/mass_states'], tmp_path / 'hz.log')
        procs.append(hz)
        time.sleep(3.0)  # hz subscribes
        assert 'success=True' in ros2('service', 'call', '/simulator/run',
                                      'std_srvs/srv/Trigger')
        assert rosutil.wait_for_text(tmp_path / 'sim2.log', '10001 samples in', sim, 40)
        time.sleep(1.5)
        rosutil.stop(hz)
        rates = re.findall(r'average rate: ([0-9.]+)', (tmp_path / 'hz.log').read_text())
        assert rates, (tmp_path / 'hz.log').read_text()
        # hz (a Python subscriber, best effort) drops samples when the machine is loaded: the
        # kHz stream shows, the exact figures are benchmarks/bench_rate.py's
        assert 500 < float(rates[-1]) < 1100, rates
        wall = re.findall(r'10001 samples in ([0-9.]+) s', (tmp_path / 'sim2.log').read_text())
        assert 9.9 < float(wall[-1]) < 12.0, wall  # paced to the wall clock
    finally:
        stop_all(procs)


def late_joiner_gets_the_latest_event():
    """A subscriber that joins after the final run gets its events, the latest last."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    from mkm_ros.nodes import interface as api
    with rosutil.private_domain():
        ctx = rclpy.Context()
        rclpy.init(context=ctx)
        try:
            node = rclpy.create_node('late_joiner', context=ctx)
            ex = SingleThreadedExecutor(context=ctx)
            ex.add_node(node)
            got = []
            node.create_subscription(String, '/simulator/run_event',
                                     lambda m: got.append(json.loads(m.data)), api.EVENT_QOS)
            rosutil.spin_until(ex, lambda: len(got) >= 2, 20)
        finally:
            rclpy.try_shutdown(context=ctx)
    assert [(e['kind'], e['event']) for e in got[-2:]] == [('final', 'start'), ('final', 'end')]


def test_launch_two_benches_on_one_domain(tmp_path):
    """`ros2 launch` with 1 and 2 simulators at once, namespaces a and b: the paper budget,
    each result equal to the in-process fit, each recording its own bench's only."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    benches = {'a': 1, 'b': 2}
    procs = {}
    try:
        for ns, sims in benches.items():
            out = tmp_path / ns
            out.mkdir()
            procs[ns] = start(['launch', 'mkm_ros', 'bench.launch.py', f'simulators:={sims}',
                               f'namespace:={ns}', f'bench_id:=bench_{ns}',
                               f'output_dir:={out}', f'result_json:={out / "result.json"}'],
                              tmp_path / f'{ns}.log')
        for ns, p in procs.items():
            assert p.wait(180) == 0, (tmp_path / f'{ns}.log').read_text()[-3000:]
    finally:
        stop_all(procs.values())
    _, reference = in_process_fit(40, 80)
    store = get_typestore(Stores.ROS2_KILTED)
    for ns, sims in benches.items():
        result = json.loads((tmp_path / ns / 'result.json').read_text())
        assert_same_fit(result, reference)
        assert result['bench_id'] == f'bench_{ns}' and len(result['ros']['simulators']) == sims
        assert all(n > 0 for n in result['ros']['evaluations'].values())
        mcap, = (tmp_path / ns).glob('*.mcap')
        with Reader(mcap) as bag:
            conns = {c.topic: c for c in bag.connections}
            assert {t for t in conns if t != '/clock'} <= {
                f'/{ns}/simulator/mass_states', f'/{ns}/simulator/run_event',
                f'/{ns}/optimizer/progress', f'/{ns}/optimizer/best_error',
                f'/{ns}/optimizer/result'}
            assert conns[f'/{ns}/simulator/mass_states'].msgcount == 300
            assert conns['/clock'].msgcount == 300  # its own first simulator's clock only
            assert conns[f'/{ns}/optimizer/progress'].msgcount == 81
            payloads = [json.loads(store.deserialize_cdr(raw, c.msgtype).data)
                        for c, _, raw in bag.messages(connections=[
                            conns[f'/{ns}/simulator/run_event'],
                            conns[f'/{ns}/optimizer/progress'],
                            conns[f'/{ns}/optimizer/result']])]
        assert {p['bench_id'] for p in payloads} == {f'bench_{ns}'}
        events = [p for p in payloads if 'event' in p]
        assert [(e['kind'], e['event']) for e in events] == [('final', 'start'), ('final', 'end')]
        assert events[0]['mass_names'] == [f'm{i}' for i in range(1, 8)]
