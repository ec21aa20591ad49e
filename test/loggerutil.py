"""Helpers of the logger tests and benchmarks/bench_logger.py.

A bench's publishers in this process, the race of a bench against its logger, and a SIGKILL of
a logger mid-stream.

``kill_once``: the caller's node publishes a run at ``rate_hz`` (a start event, then
JointStates whose position[0] counts 0, 1, 2, ...) while a logger process records it; the
logger is killed with SIGKILL ``kill_after_s`` into the stream, its file recovered with
``recover``. What is measured: whether the recovered samples are exactly the first ones
published (``prefix``) and whether they are at least distinct samples that were published
(``valid``: nothing invented or duplicated), how many of those published before the kill are
missing, the time between the publication of the oldest missing sample and the kill (the
data lost: a sample still in flight at the kill, delivered late by DDS, counts as lost from
its publication on), and the longest delivery delay seen (log time - publish time).

Every stream uses topics of its own (``namespace``): a SIGKILLed logger's subscriptions stay in
DDS discovery until their lease runs out and would count as matched for the next stream. And
the stream warms up first, until samples reach the logger's file: right after a kill, a new
logger can get the first second or so of a stream late (DDS resends it once discovery has
sorted out the dead participant), or on a loaded machine not at all, which is not what the kill
measures. ``lost_s`` therefore counts from the samples published once the stream was warm;
samples missing from the warm-up are counted apart (``early_holes``).
"""
import json
import os
import signal
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import rclpy
from rclpy.duration import Duration
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

import rosutil
from mkm_ros.logging.reader import iter_recorded
from mkm_ros.logging.recover import recover
from mkm_ros.nodes.interface import CLOCK_QOS, EVENT_QOS, PROGRESS_QOS, RESULT_QOS, STATE_QOS

STATES, EVENTS = '/simulator/mass_states', '/simulator/run_event'
PROGRESS, RESULT = '/optimizer/progress', '/optimizer/result'
NAMES = [f'm{i}' for i in range(1, 8)]
WARM_BYTES = 16 * 1024  # the stream is live once the logger's file has grown this much


@contextmanager
def ros_node(name: str):
    """(node, executor) on this process's private domain, in a context of their own."""
    from rclpy.executors import SingleThreadedExecutor
    with rosutil.private_domain():
        context = rclpy.Context()
        rclpy.init(context=context)
    node = rclpy.create_node(name, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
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
    """Yield a node in a context of its own: its own DDS participant, like a process."""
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
    """Create the publishers of one bench's graph, with interface.py's QoS."""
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


def counts(path: Path) -> dict[str, int]:
    with AnyReader([path]) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


def publish_burst(pubs: dict, run_id: str, n_states: int) -> int:
    """Publish what a bench publishes right after it saw the logger; messages sent."""
    pubs['progress'].publish(String(data=json.dumps({'iteration': 0})))
    pubs['best'].publish(Float64(data=1.0))
    pubs['event'].publish(event(run_id, 'start', 'final', 0, n_states))
    for k in range(n_states):
        pubs['state'].publish(state(k, k))
    pubs['event'].publish(event(run_id, 'end', 'final', 0, n_states))
    pubs['result'].publish(String(data='{"best_error": 1.0}'))
    return n_states + 5


def race_round(node, tmp_path: Path, rounds: int, n_states: int = 200,
               tag: str = 't') -> list[tuple[int, int]]:
    """Race benches against their loggers; (published, recorded) per logger.

    The loggers start side by side, each on namespaces of its own (tag: unique per call);
    each bench publishes as soon as its logger's subscriptions match.
    """
    tmp_path.mkdir(parents=True, exist_ok=True)
    names = [f'race{os.getpid()}_{tag}_{k}' for k in range(rounds)]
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


@dataclass
class KillResult:
    published: int       # samples published before the kill
    recovered: int       # samples in the recovered file
    prefix: bool         # recovered == the first `recovered` samples, in order
    valid: bool          # recovered: distinct samples, each one published (none invented)
    # kill time minus the publish time of the oldest sample missing among those published
    # once the stream was warm [s]
    lost_s: float
    early_holes: int     # samples missing among those published while it warmed up
    delay_s: float       # the longest log time minus publish time of a recovered sample [s]
    log: str

    @property
    def lost(self) -> int:
        return self.published - self.recovered


def _wait_matched(pubs, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if min(p.get_subscription_count() for p in pubs) >= 1:
            return True
        time.sleep(0.01)
    return False


def kill_once(node, out_dir: Path, namespace: str, kill_after_s: float, flush_period_s: float,
              rate_hz: float = 1000.0) -> KillResult:
    """Stream, SIGKILL the logger ``kill_after_s`` after samples reached its file, recover.

    See the module docstring.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    log = out_dir / 'logger.log'
    proc = rosutil.start_node('mkm_ros.nodes.logger',
                              ['-p', f'output_dir:={out_dir}',
                               '-p', f'simulator_ns:={namespace}',
                               '-p', f'flush_period_s:={flush_period_s}'],
                              rosutil.ros_env(), log)
    topic = f'/{namespace}/mass_states'
    states = node.create_publisher(JointState, topic, STATE_QOS)
    events = node.create_publisher(String, f'/{namespace}/run_event', EVENT_QOS)
    sent_ns = []
    try:
        assert _wait_matched([states, events], 30), log.read_text()
        for t in (topic, f'/{namespace}/run_event'):  # the logger's side matched too
            assert rosutil.wait_for_text(log, f'{t}: matched', proc, 30), log.read_text()
        n_run = int(rate_hz * (kill_after_s + 120))  # announced: samples are placed at once
        events.publish(String(data=json.dumps({
            'run_id': 'killed', 'event': 'start', 'kind': 'final', 'stamp_s': 0.0,
            'n_samples': n_run, 'dt_s': 1.0 / rate_hz})))
        msg = JointState(name=NAMES, velocity=[0.0] * 7, effort=[0.0] * 7)
        t0 = time.perf_counter()
        kill_at, next_look, k, warm, warm_k = t0 + 60, t0, 0, False, 0
        while (now := time.perf_counter()) < kill_at:
            if not warm and now >= next_look:  # warming up: look at the file
                files = list(out_dir.glob('*.mcap'))
                warm = bool(files) and files[0].stat().st_size >= WARM_BYTES
                kill_at, warm_k = (now + kill_after_s, k) if warm else (kill_at, warm_k)
                next_look = now + 0.05
            due = t0 + k / rate_hz
            if now < due:
                time.sleep(min(due - now, 0.0005))
                continue
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(k * 1e9 / rate_hz),
                                                                    10**9)
            msg.position = [float(k)] * 7
            sent_ns.append(time.time_ns())
            states.publish(msg)
            k += 1
        kill_ns = time.time_ns()
        rosutil.stop(proc, signal.SIGKILL)
        assert warm, f'the stream never reached the file\n{log.read_text()}'
    finally:
        rosutil.stop(proc, signal.SIGKILL)
        node.destroy_publisher(states)
        node.destroy_publisher(events)
    files = sorted(out_dir.glob('*.mcap'))
    assert len(files) == 1, log.read_text()
    fixed = out_dir / 'recovered.mcap'
    recover(files[0], fixed)
    recorded = list(iter_recorded(fixed, [topic]))
    # in publish order: the first samples of a stream can reach a new subscriber late (DDS
    # resends what went out before discovery settled), after later ones, so log time differs
    positions = sorted(deserialize_message(r.data, JointState).position[0] for r in recorded)
    m, n = len(positions), len(sent_ns)
    got = set(positions)
    first_missing = next((i for i in range(warm_k, n) if float(i) not in got), n)
    early_holes = sum(float(i) not in got for i in range(min(warm_k, n)))
    lost_from_ns = sent_ns[first_missing] if first_missing < n else kill_ns
    delay = max(((r.log_time_ns - r.publish_time_ns) * 1e-9 for r in recorded), default=0.0)
    return KillResult(published=n, recovered=m,
                      prefix=positions == [float(i) for i in range(m)],
                      valid=len(got) == m and got <= {float(i) for i in range(n)},
                      lost_s=(kill_ns - lost_from_ns) * 1e-9, early_holes=early_holes,
                      delay_s=delay,
                      log=log.read_text())
