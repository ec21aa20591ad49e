"""Live 1 kHz stream: does an independent subscriber get every mass state, on time.

    .venv/bin/python benchmarks/bench_rate.py [--duration 10] [--repeat 3] [--domain-id 91]

Starts a simulator process (real_time_factor 1, scenario.duration_s = --duration, so
duration/dt + 1 messages) and, per repeat, a separate subscriber process that triggers RUN and
records the receive time and header stamp of every /simulator/mass_states message (reliable
QoS of interface.py) until the run's end event. Prints received count, rate, p50/p99/max gap
between messages, lost messages and the ratio to the nominal 1000 messages/s; medians over the
repeats at the end. Target: >= 99.9 % of nominal, p99 gap <= 1.2 ms, none lost. --priority N
runs the streaming thread and the subscriber with SCHED_FIFO (steadier on a busy machine).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config' / 'barrier_nhtsa.yaml'
SERVICE_WAIT_S = 150.0  # how long the subscriber waits for the simulator's /simulator/run


def subscribe(out: str, timeout_s: float, priority: int) -> None:
    """Run the subscriber process: RUN, then record every sample until the end event."""
    if priority > 0:  # before rclpy.init: the DDS threads inherit the policy
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from mkm_ros.nodes import interface as api

    rclpy.init()
    node = rclpy.create_node('rate_subscriber')
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    recv, stamps, events = [], [], []

    def on_state(msg):
        recv.append(time.perf_counter_ns())
        stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)

    node.create_subscription(JointState, '/simulator/mass_states', on_state, api.STATE_QOS)
    node.create_subscription(String, '/simulator/run_event',
                             lambda m: events.append(json.loads(m.data)), api.EVENT_QOS)
    run = node.create_client(Trigger, '/simulator/run')
    # the simulator may compile its kernels first (numba, after a source change: ~60 s)
    if not run.wait_for_service(timeout_sec=SERVICE_WAIT_S):
        raise SystemExit(f'subscriber: /simulator/run not available after {SERVICE_WAIT_S:.0f} s')
    end = time.monotonic() + timeout_s
    while node.count_publishers('/simulator/mass_states') == 0 and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    time.sleep(0.5)  # let the publisher match this subscription too
    future = run.call_async(Trigger.Request())
    ex.spin_until_future_complete(future, timeout_sec=10)
    run_id = json.loads(future.result().message)['run_id']

    def done():
        return any(e.get('run_id') == run_id and e['event'] == 'end' for e in events)

    while not done() and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    grace = time.monotonic() + 0.5  # samples still in flight behind the end event
    while time.monotonic() < grace:
        ex.spin_once(timeout_sec=0.05)
    start = next(e for e in events if e.get('run_id') == run_id and e['event'] == 'start')
    Path(out).write_text(json.dumps({'recv_ns': recv, 'stamp_ns': stamps,
                                     'n_samples': start['n_samples'], 'dt_s': start['dt_s'],
                                     'start_stamp_s': start['stamp_s'], 'ended': done()}))
    node.destroy_node()
    rclpy.try_shutdown()


def stats(d: dict) -> dict:
    recv = np.asarray(d['recv_ns'], dtype=np.int64)
    stamps = np.asarray(d['stamp_ns'], dtype=np.int64)
    n_nominal, dt = d['n_samples'], d['dt_s']
    first_ns = int(round(d['start_stamp_s'] * 1e9))
    ours = stamps[(stamps >= first_ns) & (stamps <= first_ns + round((n_nominal - 1) * dt * 1e9))]
    received = int(np.unique(ours).size)
    span = (recv[-1] - recv[0]) * 1e-9 if recv.size > 1 else float('nan')
    rate = (recv.size - 1) / span if recv.size > 1 else 0.0
    gaps_ms = np.diff(recv) * 1e-6
    return {'received': received, 'nominal': n_nominal, 'lost': n_nominal - received,
            'span_s': span, 'rate_hz': rate, 'ratio': rate * dt,
            'gap_p50_ms': float(np.percentile(gaps_ms, 50)),
            'gap_p99_ms': float(np.percentile(gaps_ms, 99)), 'gap_max_ms': float(gaps_ms.max())}


def start(cmd: list[str], env: dict, log) -> subprocess.Popen:
    # own process group: the venv bootstrap re-executes Python, the group gets the signal
    return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)


def stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGINT)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--duration', type=float, default=10.0, help='simulated time per run [s]')
    ap.add_argument('--repeat', type=int, default=3)
    ap.add_argument('--domain-id', type=int, default=91)
    ap.add_argument('--priority', type=int, default=0, help='SCHED_FIFO priority of the '
                    "simulator's streaming thread (stream_priority) and of the subscriber; "
                    '0 = normal scheduling')
    ap.add_argument('--subscribe', metavar='OUT', help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.subscribe:
        subscribe(args.subscribe, args.duration * 3 + 60, args.priority)
        return 0
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain_id), PYTHONUNBUFFERED='1',
               ROS_AUTOMATIC_DISCOVERY_RANGE=os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE',
                                                            'LOCALHOST'))
    env['PYTHONPATH'] = os.pathsep.join([str(ROOT)] + [
        p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    tmp = Path(tempfile.mkdtemp(prefix='bench_rate_'))
    rows = []
    with open(tmp / 'simulator.log', 'w') as log:
        sim = start([sys.executable, '-m', 'mkm_ros.nodes.simulator', '--ros-args',
                     '--params-file', str(CONFIG), '-p', f'scenario.duration_s:={args.duration}',
                     '-p', f'scenario.max_duration_s:={max(2.0, args.duration)}',
                     '-p', 'real_time_factor:=1.0', '-p', f'stream_priority:={args.priority}'],
                    env, log)
        try:
            for i in range(args.repeat):
                out = tmp / f'sub{i}.json'
                with open(tmp / f'sub{i}.log', 'w') as slog:
                    sub = start([sys.executable, __file__, '--duration', str(args.duration),
                                 '--priority', str(args.priority), '--subscribe', str(out)],
                                env, slog)
                    code = sub.wait(args.duration * 3 + 90 + SERVICE_WAIT_S)
                if code != 0 or not out.exists():
                    print(f'subscriber failed ({code}); see {tmp}/sub{i}.log', file=sys.stderr)
                    return 1
                row = stats(json.loads(out.read_text()))
                rows.append(row)
                print(f"run {i + 1}: received {row['received']}/{row['nominal']}, "
                      f"rate {row['rate_hz']:.1f} Hz ({100 * row['ratio']:.2f} % of nominal), "
                      f"gap p50 {row['gap_p50_ms']:.3f} ms, p99 {row['gap_p99_ms']:.3f} ms, "
                      f"max {row['gap_max_ms']:.2f} ms, lost {row['lost']}")
        finally:
            stop(sim)
    med = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
    print(f"median of {len(rows)}: received {med['received']:.0f}/{med['nominal']:.0f}, rate "
          f"{med['rate_hz']:.1f} Hz ({100 * med['ratio']:.2f} %), gap p50 "
          f"{med['gap_p50_ms']:.3f} ms, p99 {med['gap_p99_ms']:.3f} ms, max "
          f"{med['gap_max_ms']:.2f} ms, lost {med['lost']:.0f}")
    ok = med['ratio'] >= 0.999 and med['gap_p99_ms'] <= 1.2 and med['lost'] == 0
    print('target (>= 99.9 % of nominal, p99 gap <= 1.2 ms, none lost): '
          + ('met' if ok else 'NOT met'))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
