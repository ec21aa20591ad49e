"""Logger and replay nodes as real processes on a private local ROS 2 domain."""
import importlib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from rclpy.duration import Duration
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

import rosutil
from loggerutil import (DT_NS, EVENTS, PROGRESS, RESULT, STATES, counts, event, logger_cmd,
                        ros_node, state)
from mkm_ros.logging.reader import read_metadata
from mkm_ros.logging.recorder import McapRecorder
from mkm_ros.logging.runs import read_runs
from mkm_ros.nodes.interface import CLOCK_QOS, EVENT_QOS, PROGRESS_QOS, RESULT_QOS, STATE_QOS

N_FINAL, N_EVAL = 1000, 50
LOGGERS = {  # name -> extra parameters
    'session': [],
    'all': ['-p', 'record_evaluations:=true'],
    'split': ['-p', 'split:=run'],
}


@pytest.fixture(scope='module')
def ros():
    with ros_node('bench_test') as pair:
        yield pair


def publish_bench_traffic(node):
    """/clock and progress, an evaluation run, a final run, then the result."""
    pubs = {STATES: node.create_publisher(JointState, STATES, STATE_QOS),
            EVENTS: node.create_publisher(String, EVENTS, EVENT_QOS),
            '/clock': node.create_publisher(Clock, '/clock', CLOCK_QOS),
            PROGRESS: node.create_publisher(String, PROGRESS, PROGRESS_QOS),
            RESULT: node.create_publisher(String, RESULT, RESULT_QOS)}
    end = time.monotonic() + 20
    while time.monotonic() < end and min(p.get_subscription_count()
                                         for p in pubs.values()) < len(LOGGERS):
        time.sleep(0.05)
    assert min(p.get_subscription_count() for p in pubs.values()) == len(LOGGERS)
    time.sleep(0.5)  # let the loggers' side of discovery settle too
    for k in range(10):
        clock = Clock()
        clock.clock.sec = k
        pubs['/clock'].publish(clock)
    pubs[PROGRESS].publish(String(data='{"iteration": 1}'))
    pubs[EVENTS].publish(event('eval1', 'start', 'evaluation', 0, N_EVAL))
    for k in range(N_EVAL):
        pubs[STATES].publish(state(100_000 + k, k))
    pubs[EVENTS].publish(event('eval1', 'end', 'evaluation', 0, N_EVAL))
    pubs[EVENTS].publish(event('final1', 'start', 'final', N_EVAL, N_FINAL))
    for k in range(N_FINAL):  # as fast as Python publishes: well above 10 kHz
        pubs[STATES].publish(state(k, N_EVAL + k))
    pubs[EVENTS].publish(event('final1', 'end', 'final', N_EVAL, N_FINAL))
    pubs[RESULT].publish(String(data='{"best_error": 1.0}'))
    for p in pubs.values():
        assert p.wait_for_all_acked(Duration(seconds=10))
    return pubs


@pytest.fixture(scope='module')
def recordings(ros, tmp_path_factory):
    """Three loggers record the same traffic; returns {name: (exit code, files, log text)}."""
    node, _ = ros
    base = tmp_path_factory.mktemp('logs')
    env = rosutil.ros_env()
    procs = {name: rosutil.start_node('mkm_ros.nodes.logger', logger_cmd(base / name, extra),
                                      env, base / f'{name}.log')
             for name, extra in LOGGERS.items()}
    try:
        pubs = publish_bench_traffic(node)
        time.sleep(0.5)
    finally:
        codes = {name: rosutil.stop(p, signal.SIGINT) for name, p in procs.items()}
    for p in pubs.values():
        node.destroy_publisher(p)
    return {name: (codes[name], sorted((base / name).glob('*.mcap')),
                   (base / f'{name}.log').read_text()) for name in LOGGERS}


def test_logger_records_every_message_of_kept_runs(recordings):
    code, files, log = recordings['session']
    assert code == 0, log
    assert len(files) == 1, log
    assert counts(files[0]) == {STATES: N_FINAL, EVENTS: 2, '/clock': 10, PROGRESS: 1,
                                RESULT: 1}
    with AnyReader(files) as reader:
        conns = [c for c in reader.connections if c.topic == STATES]
        positions = [reader.deserialize(raw, c.msgtype).position[0]
                     for c, _, raw in reader.messages(connections=conns)]
    assert sorted(positions) == list(range(N_FINAL))
    meta = read_metadata(files[0])
    assert meta['mkm_ros.logger']['package_version'] == '0.1.0'
    assert meta['mkm_ros.logger']['record_evaluations'] == 'false'
    run = meta['mkm_ros.run.final1']
    assert run['kind'] == 'final' and run['acd_source'] == 'nhtsa_v10146'
    assert json.loads(run['parameters']) == {'k1_Npm': 2.0e6}
    assert 'mkm_ros.run.eval1' not in meta
    runs = read_runs(files[0])
    assert [(r.run_id, r.kind, r.x.shape) for r in runs] == [('final1', 'final', (N_FINAL, 7))]
    assert np.allclose(runs[0].a[:, 0], -9.81 * np.arange(N_FINAL))
    assert np.allclose(runs[0].t_s, np.arange(N_FINAL) * DT_NS * 1e-9)


def test_logger_keeps_evaluations_when_asked_and_splits_per_run(recordings):
    code, files, log = recordings['all']
    assert code == 0 and len(files) == 1, log
    assert counts(files[0])[STATES] == N_FINAL + N_EVAL and counts(files[0])[EVENTS] == 4
    runs = read_runs(files[0])
    assert [(r.run_id, r.x.shape[0]) for r in runs] == [('eval1', N_EVAL), ('final1', N_FINAL)]
    code, files, log = recordings['split']
    assert code == 0, log
    by_suffix = {f.stem.rsplit('_', 1)[-1]: f for f in files}
    assert sorted(by_suffix) == ['final1', 'session'], log
    assert counts(by_suffix['final1']) == {EVENTS: 2, STATES: N_FINAL}
    assert counts(by_suffix['session']) == {'/clock': 10, PROGRESS: 1, RESULT: 1}
    assert 'mkm_ros.run.final1' in read_metadata(by_suffix['final1'])


def received_on(node, executor, topics: dict, run) -> dict[str, list[float]]:
    """Subscribe, run run() (starts the publisher), collect arrival times per topic."""
    got = {t: [] for t in topics}
    subs = [node.create_subscription(msg_type, topic,
                                     lambda _m, t=topic: got[t].append(time.monotonic()), qos)
            for topic, (msg_type, qos) in topics.items()]
    try:
        run(got)
    finally:
        for sub in subs:
            node.destroy_subscription(sub)
    return got


def test_replay_republishes_every_recorded_message(ros, recordings, tmp_path):
    node, executor = ros
    recording = recordings['session'][1][0]
    env = rosutil.ros_env()

    def run(got):
        proc = rosutil.start_node('mkm_ros.nodes.replay',
                                  ['-p', 'rate:=0.0', '-p', f"topics:=['{STATES}', '{EVENTS}']"],
                                  env, tmp_path / 'replay.log',
                                  args=[str(recording), '--wait-for-subscribers'])
        try:
            rosutil.spin_until(executor, lambda: len(got[STATES]) >= N_FINAL and
                               proc.poll() is not None, 30)
            rosutil.spin_until(executor, lambda: False, 0.3)  # anything extra would show up
        finally:
            code = rosutil.stop(proc)
        assert code == 0, (tmp_path / 'replay.log').read_text()

    got = received_on(node, executor, {STATES: (JointState, STATE_QOS),
                                       EVENTS: (String, EVENT_QOS)}, run)
    assert len(got[STATES]) == N_FINAL and len(got[EVENTS]) == 2


def test_replay_keeps_timing_scaled_by_rate_and_filters_topics(ros, tmp_path):
    node, executor = ros
    path = tmp_path / 'timed.mcap'
    t0 = time.time_ns()
    with McapRecorder(path) as rec:
        for k in range(11):  # 1.0 s of recorded time
            rec.write('/timed', 'std_msgs/msg/String', serialize_message(String(data=str(k))),
                      t0 + k * 100_000_000, t0)
            rec.write('/other', 'std_msgs/msg/String', serialize_message(String()), t0 + k, t0)
    env = rosutil.ros_env()

    def run(got):
        proc = rosutil.start_node('mkm_ros.nodes.replay',
                                  ['-p', 'rate:=2.0', '-p', 'wait_for_subscribers:=true',
                                   '-p', "topics:=['/timed']"],
                                  env, tmp_path / 'replay.log', args=[str(path)])
        try:
            rosutil.spin_until(executor, lambda: proc.poll() is not None, 30)
            rosutil.spin_until(executor, lambda: False, 0.3)
        finally:
            assert rosutil.stop(proc) == 0, (tmp_path / 'replay.log').read_text()

    got = received_on(node, executor, {'/timed': (String, STATE_QOS),
                                       '/other': (String, STATE_QOS)}, run)
    assert len(got['/timed']) == 11 and got['/other'] == []
    span = got['/timed'][-1] - got['/timed'][0]
    assert 0.4 < span < 0.9  # 1.0 s recorded, played at rate 2


def test_replay_loops_until_stopped(ros, tmp_path):
    node, executor = ros
    path = tmp_path / 'short.mcap'
    with McapRecorder(path) as rec:
        for k in range(5):
            rec.write('/looped', 'std_msgs/msg/String', serialize_message(String(data=str(k))),
                      k * 1_000_000, 0)
    env = rosutil.ros_env()

    def run(got):
        proc = rosutil.start_node('mkm_ros.nodes.replay',
                                  ['-p', 'loop:=true', '-p', 'rate:=1.0',
                                   '-p', 'wait_for_subscribers:=true'],
                                  env, tmp_path / 'loop.log',
                                  args=[str(path)])
        try:
            assert rosutil.spin_until(executor, lambda: len(got['/looped']) >= 50, 20)
        finally:
            assert rosutil.stop(proc, signal.SIGINT) == 0, (tmp_path / 'loop.log').read_text()

    got = received_on(node, executor, {'/looped': (String, STATE_QOS)}, run)
    assert len(got['/looped']) >= 50  # ten passes over a 5-message file


def run_to_exit(module, args, ros_args, log: Path, timeout=30) -> tuple[int, str]:
    proc = rosutil.start_node(module, ros_args, rosutil.ros_env(), log, args=args)
    try:
        code = proc.wait(timeout)
    except subprocess.TimeoutExpired:
        rosutil.stop(proc, signal.SIGKILL)
        raise
    return code, log.read_text()


def test_bad_inputs_end_in_one_error_line_and_exit_1(tmp_path):
    blocker = tmp_path / 'a_file'
    blocker.write_text('not a directory')
    code, out = run_to_exit('mkm_ros.nodes.logger', [],
                            ['-p', f'output_dir:={blocker}/results'], tmp_path / 'l.log')
    assert code == 1 and 'output_dir' in out and 'Traceback' not in out, out
    assert len([line for line in out.splitlines() if 'ERROR' in line]) == 1, out
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'\x89MCAP0\r\n garbage')
    code, out = run_to_exit('mkm_ros.nodes.replay', [str(junk)], [], tmp_path / 'r.log')
    assert code == 1 and str(junk) in out and 'Traceback' not in out, out
    code, out = run_to_exit('mkm_ros.nodes.replay', [], ['-p', 'rate:=1.0'], tmp_path / 'u.log')
    assert code == 1 and 'usage' in out and 'Traceback' not in out, out
    # a value of the wrong type or outside its declared range: ROS's own message, one line
    for module, args, value, said in (
            ('logger', [], 'flush_period_s:=often', "expecting type 'DOUBLE'"),
            ('logger', [], 'flush_period_s:=90.0', 'out of range'),
            ('logger', [], 'split:=weekly', 'expected one of'),
            ('logger', [], 'simulator_ns:=sim-1', 'not a valid ROS name'),
            ('replay', [str(junk)], 'rate:=fast', "expecting type 'DOUBLE'"),
            ('replay', [str(junk)], 'delay_s:=-2.0', 'out of range'),
            ('replay', [str(junk)], 'delay_s:=.inf', 'out of range'),
            ('replay', [str(junk)], 'rate:=2', str(junk))):  # an integer for a double: taken
        code, out = run_to_exit(f'mkm_ros.nodes.{module}', args,
                                ['-p', value, '-p', f'output_dir:={tmp_path}/out'],
                                tmp_path / 'p.log')
        errors = [line for line in out.splitlines() if 'ERROR' in line]
        assert code == 1 and 'Traceback' not in out and len(errors) == 1, out
        assert said in errors[0], out
        assert value.split(':=')[0] in errors[0] or 'rate:=2' == value, out


def test_a_namespaced_logger_records_its_own_namespace(ros, tmp_path):
    # `-r __ns:=/bench_ns`: its default simulator_ns / optimizer_ns are relative names, so it
    # records /bench_ns/simulator/..., as the simulator under the same namespace publishes,
    # and not the same topics of another bench at the root
    node, _ = ros
    log = tmp_path / 'ns.log'
    proc = rosutil.start_node('mkm_ros.nodes.logger',
                              logger_cmd(tmp_path / 'out', ['-r', '__ns:=/bench_ns']),
                              rosutil.ros_env(), log)
    pubs = {where: (node.create_publisher(String, where + EVENTS, EVENT_QOS),
                    node.create_publisher(JointState, where + STATES, STATE_QOS))
            for where in ('/bench_ns', '')}
    try:
        ours = pubs['/bench_ns']
        end = time.monotonic() + 20
        while time.monotonic() < end and min(p.get_subscription_count() for p in ours) < 1:
            time.sleep(0.05)
        assert min(p.get_subscription_count() for p in ours) == 1, log.read_text()
        for where, n in (('/bench_ns', 30), ('', 12)):
            events, states = pubs[where]
            events.publish(event(f'run{n}', 'start', 'final', 0, n))
            for k in range(n):
                states.publish(state(k, k))
            events.publish(event(f'run{n}', 'end', 'final', 0, n))
        for p in ours:
            assert p.wait_for_all_acked(Duration(seconds=10))
        time.sleep(0.3)
    finally:
        code = rosutil.stop(proc, signal.SIGINT)
        for pair in pubs.values():
            for p in pair:
                node.destroy_publisher(p)
    out = log.read_text()
    assert code == 0, out
    files = list((tmp_path / 'out').glob('*.mcap'))
    assert len(files) == 1, out
    assert counts(files[0]) == {'/bench_ns' + STATES: 30, '/bench_ns' + EVENTS: 2}, out


@pytest.mark.parametrize('module', ['simulator', 'logger', 'optimizer', 'replay'])
def test_help_prints_usage_and_starts_no_node(module, tmp_path):
    # `ros2 run mkm_ros <exe> --help`: the usage and the node's documentation, exit 0; the
    # node is not started (a logger would open a recording in the working directory)
    done = subprocess.run([sys.executable, '-m', f'mkm_ros.nodes.{module}', '--help'],
                          env=rosutil.ros_env(), cwd=tmp_path, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith('usage:') and module in lines[0], done.stdout
    doc = importlib.import_module(f'mkm_ros.nodes.{module}').__doc__
    assert doc.splitlines()[0] in lines and doc.strip().splitlines()[-1] in lines, done.stdout
    assert '[INFO]' not in done.stdout + done.stderr and not list(tmp_path.rglob('*.mcap'))


@pytest.mark.parametrize('module', ['simulator', 'logger', 'optimizer', 'replay'])
@pytest.mark.parametrize('ros_args', [['-p'], ['-p', 'k1'], ['--params-file'], ['-r', 'a'],
                                      ['--bogus'], ['-p', 'k1:=1.0', '--help'],
                                      ['--params-file', 'bad.yaml']])
def test_unparsable_ros_arguments_are_one_error_line_and_exit_2(module, ros_args, tmp_path):
    (tmp_path / 'bad.yaml').write_text('a: [\n')  # rcl's parser: an error of several lines
    done = subprocess.run([sys.executable, '-m', f'mkm_ros.nodes.{module}', '--ros-args',
                           *ros_args], env=rosutil.ros_env(), cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    err = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(err) == 1, done.stdout + done.stderr
    assert err[0].startswith(f'{module}: invalid ROS arguments:') and '/project/' not in err[0]
    assert not done.stdout and not list(tmp_path.rglob('*.mcap'))


@pytest.mark.parametrize('module', ['simulator', 'logger', 'optimizer', 'replay'])
def test_a_ros_start_up_error_is_one_line_and_exit_1(module, tmp_path):
    env = dict(rosutil.ros_env(), ROS_DOMAIN_ID='banana')  # rcl_init refuses it
    done = subprocess.run([sys.executable, '-m', f'mkm_ros.nodes.{module}', 'x.mcap'], env=env,
                          cwd=tmp_path, capture_output=True, text=True, timeout=60)
    err = done.stderr.strip().splitlines()
    assert done.returncode == 1 and len(err) == 1, done.stdout + done.stderr
    assert err[0].startswith(f'{module}: cannot start ROS:') and 'ROS_DOMAIN_ID' in err[0]


def test_a_remapped_topic_is_recorded_and_routed_under_its_own_name(ros, tmp_path):
    # -r /simulator/mass_states:=/rig/states: rcl remaps the subscription; the samples are
    # recorded under the logger's name for them, beside their run's events, as readers expect
    node, _ = ros
    log = tmp_path / 'remap.log'
    proc = rosutil.start_node('mkm_ros.nodes.logger', logger_cmd(
        tmp_path / 'out', ['-r', f'{STATES}:=/rig/states']), rosutil.ros_env(), log)
    events = node.create_publisher(String, EVENTS, EVENT_QOS)
    states = node.create_publisher(JointState, '/rig/states', STATE_QOS)
    try:
        end = time.monotonic() + 20
        while time.monotonic() < end and min(p.get_subscription_count()
                                             for p in (events, states)) < 1:
            time.sleep(0.05)
        events.publish(event('rig1', 'start', 'final', 0, 25))
        for k in range(25):
            states.publish(state(k, k))
        events.publish(event('rig1', 'end', 'final', 0, 25))
        for p in (events, states):
            assert p.wait_for_all_acked(Duration(seconds=10))
        time.sleep(0.3)
    finally:
        code = rosutil.stop(proc, signal.SIGINT)
        node.destroy_publisher(events)
        node.destroy_publisher(states)
    out = log.read_text()
    assert code == 0, out
    files = list((tmp_path / 'out').glob('*.mcap'))
    assert len(files) == 1 and counts(files[0]) == {STATES: 25, EVENTS: 2}, out
    assert [r.run_id for r in read_runs(files[0])] == ['rig1'], out
