"""The logger's durability at 1 kHz: what flushing costs, what a SIGKILL loses, nothing lost.

    .venv/bin/python benchmarks/bench_logger.py [--kills 10] [--races 20] [--seconds 5]
        [--parts recorder,node,kill,race]

recorder: McapRecorder alone, 10 s of a 1 kHz JointState stream (7 masses) written with each
    chunk policy: a chunk ended every 1 s of stream (the old logger, the baseline), 0.1, 0.05,
    0.02, 0.01 s, after every message, or only when 16 KiB / 768 KiB (rosbag2's size) are full.
    CPU per message, share of one core at 1 kHz, file size; ratios to the 1 s baseline.
node: the logger node recording a 1 kHz stream from this process for --seconds, per flush
    period: the logger's CPU (from /proc), messages recorded / published, publish rate kept.
kill: --kills SIGKILLs of a logger 2-3 s into a 1 kHz stream (test/loggerutil.py), at the
    default flush period and at 1 s: messages recovered by `mkm recover`, data lost per kill.
race: --races benches that publish the moment their logger's subscriptions match
    (loggerutil.race_round): MCAP message count equal to the count published?

Timings on a shared machine are noisy: read the ratios, measured in the same run.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / 'test')]

import numpy as np  # noqa: E402

PERIODS_S = (1.0, 0.1, 0.05, 0.02, 0.01, 0.001)
STREAM_HZ = 1000


def stream_messages(n: int) -> list[bytes]:
    """Return n serialized JointStates like the simulator's (7 masses, smooth values)."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    t = np.arange(n) / STREAM_HZ
    out = []
    for k in range(n):
        msg = JointState(name=[f'm{i}' for i in range(1, 8)],
                         position=(0.5 * np.sin(40 * t[k] + np.arange(7))).tolist(),
                         velocity=(20 * np.cos(40 * t[k] + np.arange(7))).tolist(),
                         effort=(-300 * np.sin(40 * t[k] + np.arange(7))).tolist())
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 1_000_000, 10**9)
        out.append(serialize_message(msg))
    return out


def recorder_cost(folder: Path, messages: list[bytes], every: int | None,
                  chunk_size: int) -> tuple[float, int]:
    """(CPU seconds, file bytes) to record messages, ending a chunk every `every` messages."""
    from mkm_ros.logging.recorder import McapRecorder
    path = folder / f'r_{every}_{chunk_size}.mcap'
    path.unlink(missing_ok=True)
    start = time.process_time()
    with McapRecorder(path, chunk_size=chunk_size) as rec:
        for k, data in enumerate(messages):
            rec.write('/simulator/mass_states', 'sensor_msgs/msg/JointState', data,
                      k * 1_000_000, k * 1_000_000)
            if every and (k + 1) % every == 0:
                rec.flush()
    return time.process_time() - start, path.stat().st_size


def part_recorder(folder: Path):
    messages = stream_messages(10 * STREAM_HZ)
    policies = [(f'every {p:g} s', int(round(p * STREAM_HZ)), 768 * 1024) for p in PERIODS_S]
    policies += [('size 16 KiB', None, 16 * 1024), ('size 768 KiB', None, 768 * 1024)]
    print(f'\n== recorder: {len(messages)} JointStates (10 s at 1 kHz), best of 3')
    print(f'{"chunk ended":>14} {"us/msg":>8} {"core@1kHz":>10} {"file KiB":>9} '
          f'{"cpu/base":>9} {"size/base":>10}')
    base = None
    for name, every, chunk in policies:
        cpu, size = min(recorder_cost(folder, messages, every, chunk) for _ in range(3))
        base = base or (cpu, size)
        print(f'{name:>14} {cpu / len(messages) * 1e6:8.1f} {cpu / 10 * 100:9.2f}% '
              f'{size / 1024:9.0f} {cpu / base[0]:9.2f} {size / base[1]:10.2f}')


def cpu_seconds(pid: int) -> float:
    """Return utime + stime of a process [s]."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def node_run(node, folder: Path, period: float, seconds: float, tag: str) -> dict:
    """Run the logger node recording a 1 kHz run published from here; its figures."""
    import json
    import signal

    from rclpy.duration import Duration
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    import rosutil
    from mkm_ros.logging.reader import read_topics
    from mkm_ros.nodes.interface import EVENT_QOS, STATE_QOS
    ns = f'bench{os.getpid()}_{tag}'
    out = folder / tag
    log = folder / f'{tag}.log'
    proc = rosutil.start_node('mkm_ros.nodes.logger', [
        '-p', f'output_dir:={out}', '-p', f'simulator_ns:={ns}',
        '-p', f'flush_period_s:={period}'], rosutil.ros_env(), log)
    states = node.create_publisher(JointState, f'/{ns}/mass_states', STATE_QOS)
    events = node.create_publisher(String, f'/{ns}/run_event', EVENT_QOS)
    n = int(seconds * STREAM_HZ)
    try:
        for t in (f'/{ns}/mass_states', f'/{ns}/run_event'):
            assert rosutil.wait_for_text(log, f'{t}: matched', proc, 60), log.read_text()
        events.publish(String(data=json.dumps({'run_id': tag, 'event': 'start', 'kind': 'final',
                                               'stamp_s': 0.0, 'n_samples': n,
                                               'dt_s': 1 / STREAM_HZ})))
        msg = JointState(name=[f'm{i}' for i in range(1, 8)], velocity=[0.0] * 7,
                         effort=[0.0] * 7)
        time.sleep(0.5)
        cpu0, t0 = cpu_seconds(proc.pid), time.perf_counter()
        for k in range(n):
            while time.perf_counter() < t0 + k / STREAM_HZ:
                pass
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 1_000_000, 10**9)
            msg.position = [float(k)] * 7
            states.publish(msg)
        wall = time.perf_counter() - t0
        states.wait_for_all_acked(Duration(seconds=10))
        time.sleep(0.5)
        cpu = cpu_seconds(proc.pid) - cpu0
    finally:
        rosutil.stop(proc, signal.SIGINT)
        node.destroy_publisher(states)
        node.destroy_publisher(events)
    files = list(out.glob('*.mcap'))
    recorded = sum(i.message_count for i in read_topics(files[0]).values()) - 1 if files else 0
    return {'cpu_core': cpu / (wall + 0.5), 'recorded': recorded, 'published': n,
            'rate_hz': n / wall, 'bytes': files[0].stat().st_size if files else 0}


def part_node(node, folder: Path, seconds: float):
    print(f'\n== logger node: a {seconds:g} s run at 1 kHz published from here')
    print(f'{"flush period":>13} {"logger core":>12} {"recorded":>10} {"publish Hz":>11} '
          f'{"cpu/base":>9}')
    base = None
    for period in (1.0, 0.1, 0.05, 0.02):
        r = node_run(node, folder, period, seconds, f'node{period:g}'.replace('.', 'p'))
        base = base or r['cpu_core']
        print(f'{period:13g} {r["cpu_core"] * 100:11.1f}% {r["recorded"]:>5}/{r["published"]:<4} '
              f'{r["rate_hz"]:11.1f} {r["cpu_core"] / base:9.2f}')


def part_kill(node, folder: Path, kills: int):
    from loggerutil import kill_once

    from mkm_ros.nodes.logger import FLUSH_PERIOD_S as default
    rng = np.random.default_rng(3)
    print(f'\n== SIGKILL: {kills} kills 2-3 s into a 1 kHz stream, then mkm recover')
    for period in (default, 1.0):
        results = []
        for k in range(kills):
            tag = f'kill{period:g}_{k}'.replace('.', 'p')
            results.append(kill_once(node, folder / tag, f'bench{os.getpid()}_{tag}',
                                     2.0 + float(rng.random()), period))
        lost_ms = sorted(r.lost_s * 1e3 for r in results)
        print(f'flush period {period:g} s: recovered {sum(r.recovered for r in results)} of '
              f'{sum(r.published for r in results)} messages published before the kills; '
              f'exact prefixes {sum(r.prefix for r in results)}/{kills}, none invented '
              f'{sum(r.valid for r in results)}/{kills}')
        print(f'  data lost per kill: median {statistics.median(lost_ms):.0f} ms, '
              f'p90 {lost_ms[int(0.9 * (kills - 1))]:.0f} ms, max {lost_ms[-1]:.0f} ms '
              f'(messages: median {statistics.median(r.lost for r in results):.0f}, max '
              f'{max(r.lost for r in results)})')


def part_race(node, folder: Path, races: int):
    from loggerutil import race_round
    per_round = 4
    results = []
    for k in range(0, races, per_round):
        results += race_round(node, folder / f'race{k}', min(per_round, races - k),
                              tag=f'b{k}')
    equal = sum(p == r for p, r in results)
    print(f'\n== race: {equal} of {len(results)} recordings hold every message published '
          f'(published {[p for p, _ in results][:1]} each, recorded '
          f'{sorted({r for _, r in results})})')


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--kills', type=int, default=10)
    parser.add_argument('--races', type=int, default=20)
    parser.add_argument('--seconds', type=float, default=5.0)
    parser.add_argument('--parts', default='recorder,node,kill,race')
    args = parser.parse_args(argv)
    parts = set(args.parts.split(','))
    folder = Path(tempfile.mkdtemp(prefix='bench_logger_'))
    if 'recorder' in parts:
        part_recorder(folder)
    if parts & {'node', 'kill', 'race'}:
        import rclpy

        import rosutil
        with rosutil.private_domain():
            rclpy.init()
        node = rclpy.create_node('bench_logger')
        if 'node' in parts:
            part_node(node, folder, args.seconds)
        if 'kill' in parts:
            part_kill(node, folder, args.kills)
        if 'race' in parts:
            part_race(node, folder, args.races)
        node.destroy_node()
        rclpy.shutdown()
    print(f'\n(files in {folder}; machine load {os.getloadavg()[0]:.1f} on {os.cpu_count()} '
          f'cores: timings measured under that load)')


if __name__ == '__main__':
    main()
