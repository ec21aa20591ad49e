"""MCAP recording and reading, checked against rosbags as an independent rosbag2 reader."""
import errno
import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

import rosutil
from mkm_ros.errors import InputError
from mkm_ros.logging import definitions, durable, reader as mcap_reader
from mkm_ros.logging.decode import Decoder, message_stamp_ns
from mkm_ros.logging.recorder import McapRecorder
from mkm_ros.logging.recover import recover
from mkm_ros.logging.runs import read_runs
from mkm_ros.logging.timeline import RunTimeline
from mkm_ros.nodes.interface import CLOCK_QOS, EVENT_QOS, STATE_QOS

NAMES = [f'm{i}' for i in range(1, 8)]
JS, STR, CLK = 'sensor_msgs/msg/JointState', 'std_msgs/msg/String', 'rosgraph_msgs/msg/Clock'
T0 = 1_700_000_000_000_000_000  # ns, an arbitrary wall-clock epoch


def joint_state(k: int, stamp_ns: int, n: int = 7) -> JointState:
    msg = JointState(name=NAMES[:n], position=[k + 0.1 * i for i in range(n)],
                     velocity=[-k - 0.01 * i for i in range(n)],
                     effort=[-9.81 * k * (i + 1) for i in range(n)])
    msg.header.stamp = Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    msg.header.frame_id = 'chain'
    return msg


def event(run_id, what, kind, stamp_s=0.0, **extra) -> bytes:
    payload = {'run_id': run_id, 'event': what, 'kind': kind, 'stamp_s': stamp_s,
               'parameters': {'k1': 1.5e6, 'c1': 2.0e3}, 'n_samples': 5, 'dt_s': 1e-4,
               'acd_source': 'nhtsa_v10146', 'package_version': '0.1.0', **extra}
    return serialize_message(String(data=json.dumps(payload)))


def write_sample_file(path: Path, n_states=50, n_clock=20, **kwargs) -> list[bytes]:
    """JointState, String and Clock messages; returns the JointState payloads written."""
    states = []
    with McapRecorder(path, metadata={'test': {'purpose': 'roundtrip', 'n': 3}},
                      **kwargs) as rec:
        rec.add_topic('/simulator/mass_states', JS, [STATE_QOS])
        rec.add_topic('/simulator/run_event', STR, [EVENT_QOS])
        rec.add_topic('/clock', CLK, [CLOCK_QOS])
        for k in range(n_states):
            data = serialize_message(joint_state(k, k * 100_000))
            states.append(data)
            rec.write('/simulator/mass_states', JS, data, T0 + k * 1000, T0 + k * 1000 - 10)
        for k in range(n_clock):
            clock = Clock(clock=Time(sec=k, nanosec=500))
            rec.write('/clock', CLK, serialize_message(clock), T0 + k * 2500 + 1, T0 + k * 2500)
        for k, text in enumerate(['start', 'héllo', 'end']):
            rec.write('/simulator/run_event', STR, serialize_message(String(data=text)),
                      T0 + k, T0 + k)
    return states


def test_schema_text_has_every_nested_definition_once_in_rosbag2_layout():
    text = definitions.message_definition(JS)
    share = Path(definitions.share_directory('sensor_msgs'))
    own = (share / 'msg' / 'JointState.msg').read_text()
    assert text.startswith(own)
    sections = text[len(own):].split('\n' + '=' * 80 + '\n')
    assert sections[0] == ''
    assert [s.splitlines()[0] for s in sections[1:]] == \
        ['MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time']
    header = Path(definitions.share_directory('std_msgs')) / 'msg' / 'Header.msg'
    assert sections[1] == 'MSG: std_msgs/Header\n' + header.read_text()
    clock = definitions.message_definition(CLK)
    assert clock.count('MSG: ') == 1 and 'MSG: builtin_interfaces/Time\n' in clock
    assert definitions.message_definition(STR).count('=' * 80) == 0
    text = 'Foo a\n# Bar b\nint32[3] c\npkg2/Baz[<=4] d\n'
    assert definitions.msg_dependencies(text, 'pkg') == \
        ['pkg/Foo', 'pkg2/Baz']
    with pytest.raises(InputError, match='expected'):
        definitions.message_definition('JointState')


def test_rosbags_reads_topics_types_counts_qos_and_values(tmp_path):
    path = tmp_path / 'sample.mcap'
    states = write_sample_file(path)
    with Reader(path) as reader:
        topics = reader.topics
        assert {t: (i.msgtype, i.msgcount) for t, i in topics.items()} == {
            '/simulator/mass_states': (JS, 50), '/clock': (CLK, 20),
            '/simulator/run_event': (STR, 3)}
        assert reader.message_count == 73
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in reader.connections}
        assert qos['/simulator/mass_states'].depth == 2000
        assert qos['/simulator/mass_states'].reliability.name == 'RELIABLE'
        assert qos['/simulator/run_event'].durability.name == 'TRANSIENT_LOCAL'
    # AnyReader builds its types only from the schemas in the file (empty typestore)
    with AnyReader([path]) as reader:
        by_topic = {}
        for conn, stamp, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            by_topic.setdefault(conn.topic, []).append((stamp, msg))
        for t in (JS, STR, CLK):
            assert reader.typestore.hash_rihs01(t) == definitions.type_hash(t)
    js = by_topic['/simulator/mass_states']
    assert [stamp for stamp, _ in js] == [T0 + k * 1000 for k in range(50)]
    for k, (_, msg) in enumerate(js):
        ref = deserialize_message(states[k], JointState)
        assert list(msg.name) == NAMES and msg.header.frame_id == 'chain'
        assert np.array_equal(msg.position, ref.position)
        assert np.array_equal(msg.effort, ref.effort)
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == k * 100_000
    assert [m.data for _, m in by_topic['/simulator/run_event']] == ['start', 'héllo', 'end']
    assert [m.clock.sec for _, m in by_topic['/clock']] == list(range(20))


def test_own_reader_returns_bytes_as_written_and_metadata(tmp_path):
    path = tmp_path / 'sample.mcap'
    states = write_sample_file(path)
    got = [m for m in mcap_reader.read_messages(path, topics=['/simulator/mass_states'])]
    assert [m[3] for m in got] == states and {m[1] for m in got} == {JS}
    logs = [m[2] for m in mcap_reader.read_messages(path)]
    assert logs == sorted(logs) and len(logs) == 73
    info = mcap_reader.read_topics(path)
    assert info['/clock'].type_name == CLK and info['/clock'].message_count == 20
    meta = mcap_reader.read_metadata(path)
    assert meta['test'] == {'purpose': 'roundtrip', 'n': '3'}
    bag = yaml.safe_load(meta['rosbag2']['serialized_metadata'])
    assert bag['version'] == 9 and bag['storage_identifier'] == 'mcap'
    assert bag['message_count'] == 73 and bag['relative_file_paths'] == ['sample.mcap']
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in bag['topics_with_message_count']}
    assert counts == {'/simulator/mass_states': 50, '/clock': 20, '/simulator/run_event': 3}
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
        assert all(c.metadata['topic_type_hash'].startswith('RIHS01_')
                   for c in summary.channels.values())
        assert summary.chunk_indexes and all(c.compression == 'zstd'
                                             for c in summary.chunk_indexes)


def test_rosbags_decoder_matches_rclpy_from_installed_or_file_schemas(tmp_path):
    installed = Decoder()
    path = tmp_path / 'sample.mcap'
    write_sample_file(path, n_states=1, n_clock=1)
    from_file = Decoder(mcap_reader.read_schemas(path))
    for decoder in (installed, from_file):
        for n in (0, 1, 7):
            msg = joint_state(3, 1_234_567_891, n)
            data = serialize_message(msg)
            got = decoder.decode(JS, data)
            assert message_stamp_ns(decoder, JS, data) == 1_234_567_891
            assert got.header.frame_id == 'chain' and list(got.name) == NAMES[:n]
            for name in ('position', 'velocity', 'effort'):
                assert np.array_equal(getattr(got, name), getattr(msg, name))
        mixed = JointState(name=['a'], position=[1.0], velocity=[], effort=[2.5])
        got = decoder.decode(JS, serialize_message(mixed))
        assert got.velocity.shape == (0,) and list(got.effort) == [2.5]
        text = 'Δv ≈ 15 m/s'
        assert decoder.decode(STR, serialize_message(String(data=text))).data == text
        clock = serialize_message(Clock(clock=Time(sec=2, nanosec=5)))
        assert message_stamp_ns(decoder, CLK, clock) == 2_000_000_005
        with pytest.raises(ValueError, match='not a valid'):
            decoder.decode(STR, b'\x01\x00')
    with pytest.raises(ValueError):
        installed.decode('nope_msgs/msg/Nothing', b'\x00\x01\x00\x00')


def test_read_runs_assigns_states_by_publish_time(tmp_path):
    """The end event of run A is logged before A's last state (topics arrive independently);
    publish times still put that state into A. Run B is an evaluation with its own states."""
    path = tmp_path / 'runs.mcap'
    ev, st = '/simulator/run_event', '/simulator/mass_states'
    with McapRecorder(path) as rec:
        rec.write(ev, STR, event('A', 'start', 'final', stamp_s=2.0, bench_id='b1'), T0 + 10,
                  T0)
        for k in range(4):
            rec.write(st, JS, serialize_message(joint_state(k, 2 * 10**9 + k * 10**6)),
                      T0 + 20 + k, T0 + 1 + k)
        rec.write(ev, STR, event('A', 'end', 'final', bench_id='b1'), T0 + 30, T0 + 10)
        rec.write(st, JS, serialize_message(joint_state(4, 2 * 10**9 + 4 * 10**6)),
                  T0 + 31, T0 + 9)
        rec.write(ev, STR, event('B', 'start', 'evaluation'), T0 + 40, T0 + 40)
        rec.write(st, JS, serialize_message(joint_state(9, 0, 3)), T0 + 41, T0 + 41)
        rec.write('/other/mass_states', JS, serialize_message(joint_state(1, 0)), T0 + 42,
                  T0 + 42)
    runs = read_runs(path)
    assert [(r.run_id, r.kind) for r in runs] == [('A', 'final'), ('B', 'evaluation')]
    a, b = runs
    assert a.x.shape == (5, 7) and a.v.shape == (5, 7) and a['a'].shape == (5, 7)
    assert a.names == NAMES and a.parameters == {'k1': 1.5e6, 'c1': 2.0e3}
    assert np.allclose(a.t_s, np.arange(5) * 1e-3)
    assert np.allclose(a.x[:, 0], np.arange(5))
    assert np.allclose(a.a[:, 1], -9.81 * 2 * np.arange(5))
    assert a.end['event'] == 'end' and a.start['acd_source'] == 'nhtsa_v10146'
    assert b.x.shape == (1, 3) and b.end is None
    assert (a.bench_id, b.bench_id, a.namespace) == ('b1', '', '/simulator')
    assert [r.run_id for r in read_runs(path, bench_id='b1')] == ['A']
    assert [r.run_id for r in read_runs(path, bench_id='')] == ['B']
    assert read_runs(path, simulator_ns='elsewhere') == []


def test_run_timeline_is_certain_only_when_no_earlier_event_can_be_missing():
    timeline = RunTimeline()
    ms = 1_000_000
    start = json.loads(deserialize_message(event('e', 'start', 'evaluation', stamp_s=0.0),
                                           String).data)  # n_samples 5, dt 0.1 ms
    timeline.add_event(start, 100)
    assert timeline.decide(150, sim_stamp_ns=int(0.3 * ms)) == (True, 'e')  # announced range
    assert timeline.decide(150, sim_stamp_ns=2 * ms) == (False, None)  # beyond it: wait
    assert timeline.decide(150) == (False, None)
    assert timeline.decide(90) == (True, None)  # published before the last known event
    timeline.add_event({**start, 'event': 'end'}, 200)
    assert timeline.decide(150) == (True, 'e')
    # the next run's start is late: its samples are not certain until it arrives
    assert timeline.decide(250, sim_stamp_ns=ms) == (False, None)
    timeline.add_event({**start, 'run_id': 'f', 'kind': 'final', 'stamp_s': 0.0005,
                        'n_samples': 10}, 210)
    assert timeline.decide(250, sim_stamp_ns=ms) == (True, 'f')
    assert timeline.kinds == {'e': 'evaluation', 'f': 'final'}
    assert timeline.run_at(205) is None and timeline.run_at(300) == 'f'


def test_truncated_file_is_refused_then_recovered(tmp_path):
    path, fixed = tmp_path / 'cut.mcap', tmp_path / 'fixed.mcap'
    write_sample_file(path, n_states=2000, n_clock=0, chunk_size=8 * 1024)
    size = path.stat().st_size
    with open(path, 'r+b') as f:
        f.truncate(int(size * 0.6))
    with pytest.raises(InputError, match='recover'):
        list(mcap_reader.read_messages(path))
    result = recover(path, fixed)
    assert not result.complete and 'unreadable' in result.message
    assert 500 < result.messages < 2000 and result.metadata == 1
    with AnyReader([fixed]) as reader:
        xs = [reader.deserialize(raw, c.msgtype).position[0] for c, _, raw in reader.messages()]
    assert xs == list(range(result.messages))  # a prefix, nothing invented or reordered
    assert mcap_reader.read_metadata(fixed)['test']['purpose'] == 'roundtrip'
    whole = recover(fixed, tmp_path / 'again.mcap')
    assert whole.complete and whole.messages == result.messages


WRITER = """
import sys, time
from rclpy.serialization import serialize_message
from std_msgs.msg import String
from mkm_ros.logging.recorder import McapRecorder
rec = McapRecorder(sys.argv[1], metadata={'run': {'id': 'killed'}}, chunk_size=1 << 20)
for k in range(10**6):
    rec.write('/simulator/run_event', 'std_msgs/msg/String',
              serialize_message(String(data=str(k))), k + 1, k + 1)
    if k == 499:
        rec.flush()
        print('flushed', flush=True)
    if k >= 500:
        time.sleep(0.001)
"""


def test_recover_after_sigkill_keeps_everything_flushed(tmp_path):
    path, fixed, log = tmp_path / 'killed.mcap', tmp_path / 'fixed.mcap', tmp_path / 'w.log'
    proc = rosutil.start_python(['-c', WRITER, str(path)], rosutil.ros_env(), log)
    try:
        assert rosutil.wait_for_text(log, 'flushed', proc, 20), log.read_text()
        time.sleep(0.2)
    finally:
        rosutil.stop(proc, signal.SIGKILL)
    result = recover(path, fixed)
    assert not result.complete and result.messages >= 500
    texts = [Decoder().decode(STR, m[3]).data for m in mcap_reader.read_messages(fixed)]
    assert texts == [str(k) for k in range(result.messages)]
    assert mcap_reader.read_metadata(fixed)['run'] == {'id': 'killed'}


def test_write_and_read_errors_name_the_file(tmp_path):
    with pytest.raises(InputError, match='cannot create'):
        McapRecorder(tmp_path / 'missing' / 'x.mcap')
    taken = tmp_path / 'taken.mcap'
    taken.write_bytes(b'precious')
    with pytest.raises(InputError, match='File exists'):
        McapRecorder(taken)  # never truncates an existing file, nor a device (/dev/null)
    assert taken.read_bytes() == b'precious'
    rec = McapRecorder(tmp_path / 'ok.mcap')
    rec.close()
    rec.close()
    with pytest.raises(ValueError, match='closed'):
        rec.write('/a', STR, serialize_message(String()), 1, 1)
    assert mcap_reader.read_topics(tmp_path / 'ok.mcap') == {}
    assert not list(tmp_path.glob('.mkm_reserve_*'))  # the reserve leaves nothing behind
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'not an mcap file at all')
    with pytest.raises(InputError, match='not an MCAP'):
        mcap_reader.read_metadata(junk)
    with pytest.raises(InputError, match='cannot open'):
        list(mcap_reader.read_messages(tmp_path / 'nope.mcap'))
    fifo = tmp_path / 'fifo.mcap'
    os.mkfifo(fifo)
    with pytest.raises(InputError, match='not a regular file'):  # refused, never blocks
        mcap_reader.read_topics(fifo)
    with pytest.raises(InputError, match='not a regular file'):
        recover(fifo, tmp_path / 'out.mcap')


def test_every_corruption_is_one_input_error_line(tmp_path):
    """Bytes flipped anywhere, or the file cut anywhere: each read ends in InputError (one
    line, naming the file) or succeeds; never another exception."""
    path = tmp_path / 'good.mcap'
    write_sample_file(path, n_states=300, n_clock=20, chunk_size=4096)
    good = path.read_bytes()
    rng = np.random.default_rng(7)
    bad = tmp_path / 'bad.mcap'
    outcomes = {'ok': 0, 'error': 0}
    assert len(list(mcap_reader.iter_recorded(path))) == 323
    for k in range(150):
        data = bytearray(good)
        if k % 3 == 0:
            data = data[:int(rng.integers(0, len(good)))]
        else:
            for pos in rng.integers(0, len(good), size=int(rng.integers(1, 6))):
                data[pos] ^= int(rng.integers(1, 256))
        bad.write_bytes(bytes(data))
        try:
            mcap_reader.read_topics(bad)
            mcap_reader.read_metadata(bad)
            list(mcap_reader.iter_recorded(bad))
            outcomes['ok'] += 1
        except InputError as err:
            assert '\n' not in str(err) and str(bad) in str(err), str(err)
            outcomes['error'] += 1
    assert outcomes['error'] > 100, outcomes  # chunk CRCs catch flipped bytes


def test_recover_writes_a_new_file_atomically_and_never_over_its_input(tmp_path):
    path = tmp_path / 'in.mcap'
    write_sample_file(path, n_states=10, n_clock=0)
    before = path.read_bytes()
    with pytest.raises(InputError, match='is the input file'):
        recover(path, path)
    os.link(path, tmp_path / 'hard.mcap')
    with pytest.raises(InputError, match='is the input file'):
        recover(path, tmp_path / 'hard.mcap')
    with pytest.raises(InputError, match='not a regular file'):
        recover(path, tmp_path)
    assert path.read_bytes() == before
    out = tmp_path / 'out.mcap'
    out.write_bytes(b'old output')
    result = recover(path, out)
    assert result.complete and result.messages == 13
    assert sorted(p.name for p in tmp_path.iterdir()) == ['hard.mcap', 'in.mcap', 'out.mcap']


@pytest.mark.parametrize('content', [b'', b'\x89MCA', b'time_s,accel_g\n0,1\n',
                                     bytes(range(256))])
def test_recover_refuses_a_file_that_is_not_mcap_and_writes_nothing(tmp_path, content):
    path = tmp_path / 'in.mcap'
    path.write_bytes(content)
    with pytest.raises(InputError, match='not an MCAP file'):
        recover(path, tmp_path / 'out.mcap')
    assert sorted(p.name for p in tmp_path.iterdir()) == ['in.mcap']


def test_a_chunk_reaches_the_os_once_its_oldest_message_is_max_delay_old(tmp_path):
    path = tmp_path / 'delay.mcap'
    rec = McapRecorder(path, max_delay_s=0.05)
    data = serialize_message(String(data='x'))
    rec.write('/a', STR, data, 1, 1)
    rec.write('/a', STR, data, 2, 2)
    assert recover(path, tmp_path / 'early.mcap').messages == 0  # still in memory
    time.sleep(0.1)
    rec.write('/a', STR, data, 3, 3)  # the first two are 0.1 s old: the chunk is ended
    assert recover(path, tmp_path / 'later.mcap').messages == 3
    rec.write('/a', STR, data, 4, 4)
    time.sleep(0.1)
    rec.flush_if_due()  # what the logger's timer calls when no message comes
    assert recover(path, tmp_path / 'idle.mcap').messages == 4
    rec.close()


class TinyDisk:
    """Fault injection: the MCAP file and its reserve share `capacity` bytes of disk."""

    def __init__(self, monkeypatch, recorder, capacity, fail_retry=False, grow=True):
        self.rec, self.capacity, self.fail_retry, self.full_seen = recorder, capacity, \
            fail_retry, False
        self.grow = grow  # False: the reserve cannot grow at all (the data writes still fit)
        monkeypatch.setattr(durable, '_os_write', self.write)
        monkeypatch.setattr(durable, '_fallocate', self.fallocate)

    def free(self, fd) -> int:
        return self.capacity - os.fstat(fd).st_size - self.rec._file.reserved

    def write(self, fd, data):
        free = self.free(fd)
        if self.fail_retry and self.full_seen:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        if free <= 0:
            self.full_seen = True
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return os.write(fd, bytes(data[:free]))  # a short write, then ENOSPC: as a real disk

    def fallocate(self, fd, offset, length):
        if not self.grow or length > self.capacity - os.fstat(self.rec._file._fd).st_size - \
                self.rec._file.reserved:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        os.posix_fallocate(fd, offset, length)


def fill(rec, n=20000) -> int:
    """Write random (incompressible) JointStates until the recorder refuses; how many."""
    rng = np.random.default_rng(1)
    for k in range(n):
        msg = JointState(name=NAMES, position=rng.random(7).tolist(),
                         velocity=rng.random(7).tolist(), effort=[float(k)] * 7)
        try:
            rec.write('/simulator/mass_states', JS, serialize_message(msg), T0 + k, T0 + k)
        except OSError as err:
            return k, err
    raise AssertionError('the disk never filled')


@pytest.mark.parametrize('chunk_size,grow', [(4096, True), (64 * 1024, True), (64 * 1024, False)])
def test_full_disk_finalises_what_fits(tmp_path, monkeypatch, chunk_size, grow):
    """A write fails (the reserve is given back and the write retried), or the reserve cannot
    grow as the data held grows (the recorder stops before): then it finalises."""
    path = tmp_path / 'full.mcap'
    rec = McapRecorder(path, metadata={'run': {'id': 'full'}}, chunk_size=chunk_size)
    disk = TinyDisk(monkeypatch, rec, rec._file.reserved + 300_000, grow=grow)
    written, err = fill(rec)
    monkeypatch.undo()
    assert disk.full_seen == grow
    assert err.errno == errno.ENOSPC and err.filename == str(path)
    kept = rec.message_count  # the refused write's message is in when its chunk fitted
    assert 'finalised' in err.strerror and f'{kept} messages' in err.strerror, err
    assert rec.closed and written > 100 and kept in (written, written + 1)
    with AnyReader([path]) as reader:  # a finished file every reader accepts
        efforts = [reader.deserialize(raw, c.msgtype).effort[0] for c, _, raw in
                   reader.messages()]
    assert efforts == list(range(kept))
    assert mcap_reader.read_metadata(path)['run'] == {'id': 'full'}
    assert not list(tmp_path.glob('.mkm_reserve_*'))


def test_full_disk_without_room_to_finalise_names_the_recovery_command(tmp_path, monkeypatch):
    path = tmp_path / 'cut.mcap'
    rec = McapRecorder(path, chunk_size=4096)
    TinyDisk(monkeypatch, rec, capacity=rec._file.reserved + 200_000, fail_retry=True)
    written, err = fill(rec)
    monkeypatch.undo()
    assert f'recover it with: mkm recover {path} OUT.mcap' in err.strerror, err
    with pytest.raises(InputError, match='recover it with'):
        mcap_reader.read_topics(path)
    result = recover(path, tmp_path / 'rescued.mcap')
    assert 0 < result.messages <= written + 1 and result.complete is False
    with AnyReader([tmp_path / 'rescued.mcap']) as reader:
        efforts = [reader.deserialize(raw, c.msgtype).effort[0] for c, _, raw in
                   reader.messages()]
    assert efforts == list(range(result.messages))  # a prefix: the file ended on a record
