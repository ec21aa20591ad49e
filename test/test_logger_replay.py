"""Logger and replay nodes as real processes on a private local ROS 2 domain."""
import json
import os
import signal
import subprocess
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

import rclpy
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

import rosutil
from logger_kill import kill_once
from mkm_ros.logging.reader import iter_recorded, read_metadata
from mkm_ros.logging.decode import Decoder
from mkm_ros.logging.recorder import McapRecorder
from mkm_ros.logging.runs import read_runs
from mkm_ros.nodes.logger import FLUSH_PERIOD_S
from mkm_ros.nodes.interface import CLOCK_QOS, EVENT_QOS, PROGRESS_QOS, RESULT_QOS, STATE_QOS

STATES, EVENTS = '/simulator/mass_states', '/simulator/run_event'
PROGRESS, RESULT = '/optimizer/progress', '/optimizer/result'
NAMES = [f'm{i}' for i in range(1, 8)]
N_FINAL, N_EVAL = 1000, 50
LOGGERS = {  # name -> extra parameters
    'session': [],
    'all': ['-p', 'record_evaluations:=true'],
    'split': ['-p', 'split:=run'],
}


@pytest.fixture(scope='module')
def ros():
    with rosutil.private_domain():
        context = rclpy.Context()
        rclpy.init(context=context)
    node = rclpy.create_node('bench_test', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    yield node, executor
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown(context=context)


def logger_cmd(out: Path, extra: list[str]) -> list[str]:
    return ['-p', f'output_dir:={out}', '-p', 'flush_period_s:=0.2', *extra]


def wait_matched(publishers, count: int, timeout: float) -> bool:
    """Until every publisher has count matched subscriptions (as the optimizer waits)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if min(p.get_subscription_count() for p in publishers) >= count:
            return True
        time.sleep(0.01)
    return False


@contextmanager
def process_like():
    """A node in a context of its own: its own DDS participant, as another process has."""
    with rosutil.private_domain():
        context = rclpy.Context()
        rclpy.init(context=context)
    node = rclpy.create_node(f'peer_{id(context)}', context=context)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)


def bench_publishers(node, sim='/simulator', opt='/optimizer') -> dict:
    """The publishers of one bench's graph, with interface.py's QoS."""
    return {'event': node.create_publisher(String, f'{sim}/run_event', EVENT_QOS),
            'state': node.create_publisher(JointState, f'{sim}/mass_states', STATE_QOS),
            'clock': node.create_publisher(Clock, '/clock', CLOCK_QOS),
            'progress': node.create_publisher(String, f'{opt}/progress', PROGRESS_QOS),
            'best': node.create_publisher(Float64, f'{opt}/best_error', PROGRESS_QOS),
            'result': node.create_publisher(String, f'{opt}/result', RESULT_QOS)}


DT_NS = 100_000  # 0.1 ms sim steps; the sim clock runs on from one run to the next


def event(run_id: str, what: str, kind: str, first_step: int, n: int, **extra) -> String:
    return String(data=json.dumps({
        'run_id': run_id, 'event': what, 'kind': kind, 'stamp_s': first_step * DT_NS * 1e-9,
        'parameters': {'k1_Npm': 2.0e6}, 'n_samples': n, 'dt_s': DT_NS * 1e-9,
        'acd_source': 'nhtsa_v10146', 'package_version': '0.1.0', **extra}))


def state(k: int, step: int, marker: float = 0.0) -> JointState:
    msg = JointState(name=NAMES, position=[float(k)] * 7, velocity=[marker] * 7,
                     effort=[-9.81 * k] * 7)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(step * DT_NS, 10**9)
    return msg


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


def counts(path: Path) -> dict[str, int]:
    with AnyReader([path]) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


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


@pytest.fixture
def tiny_disk(tmp_path):
    """A 1 MiB tmpfs (needs root and mount permission, else the test is skipped)."""
    mount = tmp_path / 'disk'
    mount.mkdir()
    done = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=1m', 'tmpfs', str(mount)],
                          capture_output=True)
    if done.returncode != 0:
        pytest.skip(f'cannot mount a tmpfs: {done.stderr.decode().strip()}')
    yield mount
    subprocess.run(['umount', str(mount)], check=False)


def test_logger_finalises_what_fits_on_a_full_disk_and_exits_1(ros, tiny_disk, tmp_path):
    node, _ = ros
    log = tmp_path / 'full.log'
    proc = rosutil.start_node('mkm_ros.nodes.logger', logger_cmd(tiny_disk, []),
                              rosutil.ros_env(), log)
    pubs = {STATES: node.create_publisher(JointState, STATES, STATE_QOS),
            EVENTS: node.create_publisher(String, EVENTS, EVENT_QOS)}
    names = [f'm{i}' for i in range(1, 201)]  # 200 random doubles x 3 do not compress
    try:
        assert wait_matched(pubs.values(), 1, 20), log.read_text()
        pubs[EVENTS].publish(event('big', 'start', 'final', 0, 100_000))
        rng = np.random.default_rng(0)
        for k in range(4000):  # ~19 MB for 1 MiB of disk
            if proc.poll() is not None:
                break
            msg = JointState(name=names, position=rng.random(200).tolist(),
                             velocity=rng.random(200).tolist(), effort=[float(k)] * 200)
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * DT_NS, 10**9)
            pubs[STATES].publish(msg)
            time.sleep(0.001)
        code = proc.wait(20)
    finally:
        rosutil.stop(proc)
        for p in pubs.values():
            node.destroy_publisher(p)
    out = log.read_text()
    assert code == 1, out
    errors = [line for line in out.splitlines() if 'ERROR' in line]
    assert len(errors) == 1 and 'No space left on device; finalised' in errors[0], out
    assert 'Traceback' not in out, out
    files = list(tiny_disk.glob('*.mcap'))
    assert len(files) == 1 and not list(tiny_disk.glob('.*')), out
    with AnyReader(files) as reader:  # readable by any reader: summary and footer written
        conns = [c for c in reader.connections if c.topic == STATES]
        efforts = [reader.deserialize(raw, c.msgtype).effort[0]
                   for c, _, raw in reader.messages(connections=conns)]
    assert len(efforts) > 100 and efforts == list(range(len(efforts))), out


def test_two_benches_and_a_stray_simulator_on_one_domain_record_apart(ros, tmp_path):
    """Three processes publish on the same topics at the same times: bench_a's logger keeps
    exactly bench_a's run, progress, best error, result and clock."""
    log = tmp_path / 'a.log'
    proc = rosutil.start_node('mkm_ros.nodes.logger',
                              logger_cmd(tmp_path / 'a', ['-p', 'bench_id:=bench_a']),
                              rosutil.ros_env(), log)
    n, n_clock = 300, 80
    try:
        with process_like() as a, process_like() as b, process_like() as stray:
            graphs = [(bench_publishers(a), 'bench_a', 1.0),
                      (bench_publishers(b), 'bench_b', 2.0),
                      (bench_publishers(stray), None, 3.0)]
            assert wait_matched([p for g, _, _ in graphs for p in g.values()], 1, 30), \
                log.read_text()
            for g, bench, marker in graphs:
                tag = {'bench_id': bench} if bench else {}
                g['progress'].publish(String(data=json.dumps({'iteration': marker, **tag})))
                g['best'].publish(Float64(data=marker))
                g['event'].publish(event(f'run{marker:g}', 'start', 'final', 0, n, **tag))
            for k in range(n):  # interleaved, same sim stamps
                for g, _, marker in graphs:
                    g['state'].publish(state(k, k, marker))
                    if k < n_clock:  # within CLOCK_QOS's depth: a burst cannot overwrite
                        clock = Clock()
                        clock.clock.sec, clock.clock.nanosec = int(marker), k
                        g['clock'].publish(clock)
            for g, bench, marker in graphs:
                tag = {'bench_id': bench} if bench else {}
                g['event'].publish(event(f'run{marker:g}', 'end', 'final', 0, n, **tag))
                g['result'].publish(String(data=json.dumps({'best_error': marker, **tag})))
            for g, _, _ in graphs:
                for p in g.values():
                    assert p.wait_for_all_acked(Duration(seconds=10))
            time.sleep(0.3)
    finally:
        code = rosutil.stop(proc, signal.SIGINT)
    out = log.read_text()
    assert code == 0, out
    files = sorted((tmp_path / 'a').glob('*.mcap'))
    assert len(files) == 1, out
    assert counts(files[0]) == {STATES: n, EVENTS: 2, '/clock': n_clock, PROGRESS: 1,
                                '/optimizer/best_error': 1, RESULT: 1}, out
    decoder, seen = Decoder(), {}
    for m in iter_recorded(files[0]):
        msg = decoder.decode(m.type_name, m.data)
        value = {STATES: lambda: msg.velocity[0], '/clock': lambda: msg.clock.sec,
                 '/optimizer/best_error': lambda: msg.data}.get(m.topic)
        seen.setdefault(m.topic, set()).add(value() if value else
                                            json.loads(msg.data).get('bench_id'))
    assert seen == {STATES: {1.0}, '/clock': {1}, '/optimizer/best_error': {1.0},
                    EVENTS: {'bench_a'}, PROGRESS: {'bench_a'}, RESULT: {'bench_a'}}
    runs = read_runs(files[0])
    assert [(r.run_id, r.bench_id, len(r.t_s)) for r in runs] == [('run1', 'bench_a', n)]
    assert "not recording messages: run event of bench 'bench_b'" in out


def publish_burst(pubs: dict, run_id: str, n_states: int) -> int:
    """What a bench publishes right after it saw the logger: messages sent."""
    pubs['progress'].publish(String(data=json.dumps({'iteration': 0})))
    pubs['best'].publish(Float64(data=1.0))
    pubs['event'].publish(event(run_id, 'start', 'final', 0, n_states))
    for k in range(n_states):
        pubs['state'].publish(state(k, k))
    pubs['event'].publish(event(run_id, 'end', 'final', 0, n_states))
    pubs['result'].publish(String(data='{"best_error": 1.0}'))
    return n_states + 5


def race_round(node, tmp_path: Path, rounds: int, n_states: int = 200) -> list[tuple[int, int]]:
    """Loggers started side by side, each on its own namespaces; each bench publishes as soon
    as its logger's subscriptions match. (published, recorded) per logger."""
    names = [f'race{os.getpid()}_{k}' for k in range(rounds)]
    procs = {name: rosutil.start_node(
        'mkm_ros.nodes.logger',
        logger_cmd(tmp_path / name, ['-p', f'simulator_ns:={name}/simulator',
                                     '-p', f'optimizer_ns:={name}/optimizer']),
        rosutil.ros_env(), tmp_path / f'{name}.log') for name in names}
    pubs = {name: bench_publishers(node, f'/{name}/simulator', f'/{name}/optimizer')
            for name in names}
    published = {}
    try:
        pending = set(names)
        end = time.monotonic() + 30
        while pending and time.monotonic() < end:
            for name in sorted(pending):
                if min(p.get_subscription_count() for p in pubs[name].values()) >= 1:
                    published[name] = publish_burst(pubs[name], f'{name}_run', n_states)
                    pending.discard(name)
            time.sleep(0.001)
        assert not pending, [(tmp_path / f'{n}.log').read_text() for n in pending]
        for g in pubs.values():
            for p in g.values():
                p.wait_for_all_acked(Duration(seconds=10))
    finally:
        codes = {name: rosutil.stop(p, signal.SIGINT) for name, p in procs.items()}
        for g in pubs.values():
            for p in g.values():
                node.destroy_publisher(p)
    out = []
    for name in names:
        log = (tmp_path / f'{name}.log').read_text()
        assert codes[name] == 0, log
        files = list((tmp_path / name).glob('*.mcap'))
        assert len(files) == 1, log
        out.append((published[name], sum(counts(files[0]).values())))
    return out


def test_the_logger_records_every_message_published_once_it_has_matched(ros, tmp_path):
    """The 617-of-625 race: the bench publishes the moment the logger's subscriptions match
    (what the optimizer's `logger` parameter waits for). A few loggers side by side here;
    benchmarks/bench_logger.py repeats it 20 times."""
    node, _ = ros
    assert all(p == r for p, r in race_round(node, tmp_path, rounds=3)), 'messages lost'


def test_a_sigkilled_logger_loses_at_most_its_flush_period(ros, tmp_path):
    """SIGKILL in a loop, each time at another moment of a 1 kHz stream: `mkm recover` gets
    back exactly the first samples published (none skipped, none invented) and what is lost
    spans the flush period (0.05 s) plus the logger's delay, asserted here at 0.5 s, five
    times the 0.1 s goal, for loaded CI machines; benchmarks/bench_logger.py measures it."""
    node, _ = ros
    for k, after_s in enumerate((1.2, 1.55, 1.9)):
        r = kill_once(node, tmp_path / f'kill{k}', f'kill{os.getpid()}_{k}', after_s,
                      FLUSH_PERIOD_S)
        assert r.prefix and r.recovered > 0, r.log
        assert r.recovered <= r.published and r.lost_s < 0.5, (r, r.log)
