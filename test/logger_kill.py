"""SIGKILL a logger mid-stream, recover its file, measure what was lost (tests and benchmark).

The caller's node publishes a run at ``rate_hz`` (a start event, then JointStates whose
position[0] counts 0, 1, 2, ...) while a logger process records it; the logger is killed with
SIGKILL ``kill_after_s`` into the stream, its file recovered with ``recover``. What is
measured: whether the recovered samples are exactly the first ones published (nothing
invented, reordered or skipped), how many of those published before the kill are missing, and
the time between the last recovered sample's publication and the kill (the data lost), and
the longest delivery delay seen (log time - publish time).

Every call uses topics of its own (``namespace``): a SIGKILLed logger's subscriptions stay in
DDS discovery until their lease runs out and would count as matched for the next stream. And
the stream warms up first, until samples reach the logger's file: right after a kill, a new
logger can get the first second or so of a stream late (DDS resends it once discovery has
sorted out the dead participant), which is not what the kill measures.
"""
import json
import signal
import time
from dataclasses import dataclass
from pathlib import Path

from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

import rosutil
from mkm_ros.logging.reader import iter_recorded
from mkm_ros.logging.recover import recover
from mkm_ros.nodes.interface import EVENT_QOS, STATE_QOS

NAMES = [f'm{i}' for i in range(1, 8)]


@dataclass
class KillResult:
    published: int       # samples published before the kill
    recovered: int       # samples in the recovered file
    prefix: bool         # recovered == the first `recovered` samples, in order
    lost_s: float        # kill time minus the last recovered sample's publish time [s]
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


WARM_BYTES = 16 * 1024  # the stream is live once the logger's file has grown this much


def kill_once(node, out_dir: Path, namespace: str, kill_after_s: float, flush_period_s: float,
              rate_hz: float = 1000.0) -> KillResult:
    """One stream, one SIGKILL ``kill_after_s`` after the samples reached the logger's file,
    one recovery (see the module docstring)."""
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
        kill_at, next_look, k, warm = t0 + 60, t0, 0, False
        while (now := time.perf_counter()) < kill_at:
            if not warm and now >= next_look:  # warming up: look at the file
                files = list(out_dir.glob('*.mcap'))
                warm = bool(files) and files[0].stat().st_size >= WARM_BYTES
                kill_at = now + kill_after_s if warm else kill_at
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
    m = len(positions)
    last_ns = sent_ns[m - 1] if m else sent_ns[0] if sent_ns else kill_ns
    delay = max(((r.log_time_ns - r.publish_time_ns) * 1e-9 for r in recorded), default=0.0)
    return KillResult(published=len(sent_ns), recovered=m,
                      prefix=positions == [float(i) for i in range(m)],
                      lost_s=(kill_ns - last_ns) * 1e-9, delay_s=delay, log=log.read_text())
