"""Logger durability as real processes: full disk, SIGKILL, the start-up race, two benches."""
import json
import os
import re
import signal
import subprocess
import time

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from rclpy.duration import Duration
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

import rosutil
from loggerutil import (DT_NS, EVENTS, PROGRESS, RESULT, STATES, bench_publishers, counts, event,
                        kill_once, logger_cmd, process_like, race_round, ros_node, state,
                        wait_matched)
from mkm_ros.logging.decode import Decoder
from mkm_ros.logging.reader import iter_recorded
from mkm_ros.logging.runs import read_runs
from mkm_ros.nodes.interface import EVENT_QOS, STATE_QOS
from mkm_ros.nodes.logger import FLUSH_PERIOD_S


@pytest.fixture(scope='module')
def ros():
    with ros_node('durability_test') as pair:
        yield pair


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
    said = re.search(r'with the (\d+) messages that fit', errors[0])
    assert said, out
    assert 'Traceback' not in out, out
    files = list(tiny_disk.glob('*.mcap'))
    assert len(files) == 1 and not list(tiny_disk.glob('.*')), out
    with AnyReader(files) as reader:  # readable by any reader: summary and footer written
        conns = [c for c in reader.connections if c.topic == STATES]
        efforts = [reader.deserialize(raw, c.msgtype).effort[0]
                   for c, _, raw in reader.messages(connections=conns)]
    # what it holds was published, each once (a stream's first samples can come late, after
    # later ones: log time is receive time)
    # and it is no token: at ~6.8 kB a message (names and three arrays of 200 doubles), 70 of
    # them are 0.45 of the 1 MiB disk (about 100 fit on a quiet machine, 99 were seen under
    # load; the chunk that failed and the summary take the rest)
    assert len(efforts) >= 70 and len(set(efforts)) == len(efforts), out
    assert sum(counts(files[0]).values()) == int(said.group(1)), out  # what it said it kept
    assert set(efforts) <= set(range(4000)), out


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


def test_the_logger_records_every_message_published_once_it_has_matched(ros, tmp_path):
    """The 617-of-625 race: the bench publishes the moment the logger's subscriptions match
    (what the optimizer's `logger` parameter waits for). A few loggers side by side here;
    benchmarks/bench_logger.py repeats it 20 times."""
    node, _ = ros
    assert all(p == r for p, r in race_round(node, tmp_path, rounds=3)), 'messages lost'


def test_a_sigkilled_logger_loses_at_most_its_flush_period(ros, tmp_path):
    """SIGKILL in a loop, each time at another moment of a 1 kHz stream: `mkm recover` gets
    back samples that were published, each once (none invented), and every sample published
    after the stream's warm-up and more than the flush period (0.05 s) plus the logger's delay
    before the kill (samples of the warm-up are the start-up race's, tested above; a loaded
    machine was once seen to lose a few there, reported as early_holes): asserted here
    at 0.5 s, five times the 0.1 s goal, for loaded CI machines (a sample DDS still had in
    flight counts as lost from its publication on); benchmarks/bench_logger.py measures it."""
    node, _ = ros
    stalls = []
    for k, after_s in enumerate((1.2, 1.55, 1.9)):
        try:
            r = kill_once(node, tmp_path / f'kill{k}', f'kill{os.getpid()}_{k}', after_s,
                          FLUSH_PERIOD_S)
        except AssertionError as err:
            # a stream that never reaches a freshly matched logger (seen once in a quiet CI
            # run: both sides matched, nothing arrived for 60 s) is a start-up stall, not
            # what this test measures: once in the three kills it is run again on new topics
            if 'the stream never reached the file' not in str(err) or stalls:
                raise
            stalls.append(str(err))
            r = kill_once(node, tmp_path / f'kill{k}_again', f'kill{os.getpid()}_{k}_again',
                          after_s, FLUSH_PERIOD_S)
        assert r.valid and r.recovered > 0, r.log
        assert r.recovered <= r.published and r.lost_s < 0.5, (r, r.log)
