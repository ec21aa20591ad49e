"""Logger node: records its bench's topics into rosbag2-compatible MCAP files.

Subscribes raw (the CDR bytes are stored as received, never re-serialised) to the simulator's
mass_states and run_event, /clock, and the optimizer's progress, best_error and result, each
with interface.py's QoS for it (transient local where the publishers offer it, so what was
published before the match still arrives) and a queue of at least RECORD_DEPTH. Every
subscription exists once the constructor returns, before the node spins: an optimizer that
waits for the logger's subscriptions (its ``logger`` parameter) publishes nothing unrecorded.
Each file gets metadata records 'mkm_ros.logger' (package version, parameters) and
'mkm_ros.run.<run_id>' for each recorded run (the start RunEvent: kind, parameters, ...).

Parameters (read-only): output_dir ('results'), split ('session': one file per logger session
| 'run': one file per simulator run, the rest in a '<prefix>..._session' file),
record_evaluations (False: drop mass_states and run_events of 'evaluation' runs), file_prefix
('mkm_'), simulator_ns ('simulator'), optimizer_ns ('optimizer'), bench_id ('': records only
the messages of this bench, mkm_ros.logging.routing), flush_period_s (0.05: a message reaches
the OS at most this long after it arrived, so a SIGKILL loses at most that much; see
``mkm recover``).

A sample whose run is not yet certain waits for run events (routing.Router), at most
MAX_HOLD_S. SIGINT/SIGTERM: messages already received are written, then the files are
finalised. An unwritable output_dir or a failing write ends the node with one error line and
exit status 1; on a full disk the file is finalised with what fits and the line says so (or,
if even that failed, gives the recovery command).
"""
import os
import signal
import time
from collections import deque
from typing import NamedTuple

import rclpy
from rclpy.clock import Clock as RosClock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSCompatibility, QoSProfile, qos_check_compatible
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

from mkm_ros import __version__
from mkm_ros.errors import InputError
from mkm_ros.logging.decode import JOINT_STATE, STRING, Decoder, message_stamp_ns
from mkm_ros.logging.recorder import McapRecorder, timestamp_name
from mkm_ros.logging.routing import Decision, Role, Route, Router, parse_json
from mkm_ros.nodes import interface as api
from mkm_ros.nodes import params as P
from mkm_ros.nodes.interface import RCLError


SPLITS = ('session', 'run')
RECORD_DEPTH = 10_000  # subscription queue: /clock's 100 overflows when the CPU is shared
MAX_HOLD_S = 10.0  # a message whose run is uncertain waits at most this long for run events
RUN_FILE_GRACE_S = 2.0  # a run's file stays open this long after its end event, for late states
FLUSH_PERIOD_S = 0.05  # default flush_period_s: see benchmarks/bench_logger.py
DRAIN_MAX = 100  # queued messages one callback takes (then timers get their turn)
WATCH_S = 1.0  # matched publishers and their QoS are looked at this often
TICK_S = 0.02  # held messages, due flushes and finished run files are looked at this often
# DDS GUIDs: the first 12 bytes (GUID prefix) name the participant, one per process context
DDS_RMWS = ('rmw_fastrtps_cpp', 'rmw_fastrtps_dynamic_cpp', 'rmw_cyclonedds_cpp',
            'rmw_connextdds')


class _Held(NamedTuple):
    received: float  # monotonic time of arrival
    topic: str
    role: Role
    namespace: str
    source: bytes
    type_name: str
    qos: object
    data: bytes
    log_ns: int
    publish_ns: int
    sim_stamp_ns: int | None
    sequence: int


def source_of(info: dict) -> bytes:
    """Return the publishing process of a message: its DDS participant.

    b'' on other RMWs, where sources are told apart by topic namespace alone.
    """
    gid = info.get('publisher_gid') or {}
    if gid.get('implementation_identifier') in DDS_RMWS:
        return bytes(gid.get('data', b''))[:12]
    return b''


def _deep(qos: QoSProfile) -> QoSProfile:
    """interface.py's profile with a queue that rides out a busy executor (1 kHz x 10 s)."""
    return QoSProfile(history=qos.history, depth=max(qos.depth, RECORD_DEPTH),
                      reliability=qos.reliability, durability=qos.durability)


def _type_name(msg_type) -> str:
    return f'{msg_type.__module__.split(".")[0]}/msg/{msg_type.__name__}'


def _topic(namespace: str, name: str) -> str:
    """interface.py name ('~/x' private to the node at namespace, or absolute) -> topic.

    A relative namespace gives a relative topic: the logger's node resolves it against its own
    namespace and remappings (``Node.resolve_topic_name``), as every ROS 2 name is.
    """
    return f'{namespace.rstrip("/")}/{name[2:]}' if name.startswith('~/') else name


class Logger(Node):
    """Records the bench's topics (module docstring): subscriptions, routing, files."""

    def __init__(self):
        super().__init__('logger')
        self.output_dir = self._param('output_dir', 'results', 'directory for the .mcap files')
        self.split = self._param('split', 'session', "'session' or 'run': one file per logger "
                                 "session or per simulator run",
                                 constraints='one of: ' + ', '.join(SPLITS))
        self.record_evaluations = self._param('record_evaluations', False,
                                              "also record runs of kind 'evaluation'")
        self.file_prefix = self._param('file_prefix', 'mkm_', 'file name prefix')
        sim = self._param('simulator_ns', 'simulator', 'namespace+name of the simulator node '
                          "(relative to this logger's namespace unless it starts with '/')")
        opt = self._param('optimizer_ns', 'optimizer', 'namespace+name of the optimizer node '
                          "(relative to this logger's namespace unless it starts with '/')")
        self.bench_id = api.check_bench_id(self._param(
            'bench_id', '', 'record only the messages of this bench (run_event/progress/result '
            'bench_id; others by their publisher)'))
        self.flush_period_s = self._param('flush_period_s', FLUSH_PERIOD_S, 'a received '
                                          'message reaches the OS at most this long after [s]',
                                          low=0.0, high=60.0, constraints='> 0 and <= 60 s')
        self._check_parameters()
        self.topics = {  # fully qualified topic -> (message type, QoS, role)
            self._expand(name): spec for name, spec in (
                (_topic(sim, api.RUN_EVENT), (String, api.EVENT_QOS, Role.EVENT)),
                (_topic(sim, api.MASS_STATES), (JointState, api.STATE_QOS, Role.STATE)),
                (api.CLOCK, (Clock, api.CLOCK_QOS, Role.UNTAGGED)),
                (_topic(opt, api.PROGRESS), (String, api.PROGRESS_QOS, Role.TAGGED)),
                (_topic(opt, api.BEST_ERROR), (Float64, api.PROGRESS_QOS, Role.UNTAGGED)),
                (_topic(opt, api.RESULT), (String, api.RESULT_QOS, Role.TAGGED)))}
        self.router = Router(self.bench_id, self.record_evaluations)
        self.decoder = Decoder()
        self.session: McapRecorder | None = None
        self.run_files: dict[str, McapRecorder] = {}
        self.closing: dict[str, float] = {}  # run_id -> monotonic time its file is closed
        self.received = 0
        self.held: dict[tuple, deque[_Held]] = {}  # (role, namespace, source) -> in order
        self.warned: set[str] = set()
        self.logger_meta = {
            'package_version': __version__, 'node': self.get_fully_qualified_name(),
            'output_dir': os.path.abspath(self.output_dir), 'split': self.split,
            'record_evaluations': self.record_evaluations, 'file_prefix': self.file_prefix,
            'simulator_ns': sim, 'optimizer_ns': opt, 'bench_id': self.bench_id,
            'flush_period_s': self.flush_period_s, 'topics': list(self.topics),
            'started_utc': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}
        if self.split == 'session':
            self.session = self._open_file('')
        self.subscriptions_by_topic = {}
        for topic, (msg_type, qos, role) in self.topics.items():  # run_event first
            self.subscriptions_by_topic[topic] = self.create_subscription(
                msg_type, topic, self._callback(topic, role, msg_type, qos), _deep(qos),
                raw=True)
        self.matched: dict[str, int] = {}
        self.incompatible: set = set()
        # steady clock: flushing must go on when /clock (use_sim_time) stalls
        steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(TICK_S, self._tick, clock=steady)
        self.create_timer(WATCH_S, self._watch_matches, clock=steady)
        self.get_logger().info(f'recording {len(self.topics)} topics to {self.output_dir}/ '
                               f'(split={self.split}, record_evaluations='
                               f'{self.record_evaluations}, bench_id={self.bench_id!r})')

    def _param(self, name, default, description, **limits):
        """Declare a read-only, statically typed parameter.

        ``limits`` (low, high, constraints) become ROS's range and constraints text, as
        ``ros2 param describe`` shows them.
        """
        descriptor = P.descriptor(description, P.ros_type(default), read_only=True, **limits)
        return P.declare(self, name, default, descriptor)  # an integer for a double: a double

    def _expand(self, name: str) -> str:
        """Return the fully qualified name of a topic (namespace and ~ expanded).

        Remapping rules are left to rcl, which applies them to the subscription: the topic is
        recorded and routed under this name, as the bench's readers (logging.runs) expect.
        """
        try:
            return self.resolve_topic_name(name, only_expand=True)
        except RCLError as err:
            raise InputError(f"parameters simulator_ns / optimizer_ns: '{name}' is not a valid "
                             f'ROS name ({str(err).splitlines()[0]})') from None

    def _check_parameters(self):
        if self.split not in SPLITS:
            raise InputError(f"parameter split '{self.split}': expected one of {SPLITS}")
        if not 0 < self.flush_period_s <= 60:
            raise InputError(f'parameter flush_period_s {self.flush_period_s}: must be in '
                             f'(0, 60] s')
        try:
            os.makedirs(self.output_dir, exist_ok=True)
        except OSError as err:
            raise InputError(f"parameter output_dir '{self.output_dir}': cannot create "
                             f'({err.strerror})') from err
        if not os.access(self.output_dir, os.W_OK | os.X_OK):
            raise InputError(f"parameter output_dir '{self.output_dir}': not writable")

    def _watch_matches(self):
        """Log when a topic's publishers match or leave, and a QoS that cannot match ours.

        A publisher with such a QoS would silently not be recorded. Polled (1 Hz): event
        handlers would be 12 more entities in every wait of the executor.
        """
        for topic, sub in self.subscriptions_by_topic.items():
            count = sub.get_publisher_count()
            if count != self.matched.get(topic, 0):
                self.get_logger().info(f'{topic}: matched {count} publisher(s)')
                self.matched[topic] = count
            for info in self.get_publishers_info_by_topic(topic):
                verdict, why = qos_check_compatible(info.qos_profile, self.topics[topic][1])
                key = (topic, bytes(info.endpoint_gid))
                if verdict == QoSCompatibility.ERROR and key not in self.incompatible:
                    self.incompatible.add(key)
                    self.get_logger().warning(
                        f'{topic}: publisher {info.node_namespace.rstrip("/")}/'
                        f'{info.node_name} offers a QoS this logger cannot match ({why}); '
                        f'its messages are not recorded')

    def _callback(self, topic, role, msg_type, qos):
        type_name = _type_name(msg_type)

        def on_message(data, info):
            self._record(topic, role, type_name, qos, data, info)
            self._drain(topic, role, type_name, qos)
        return on_message

    def _drain(self, topic, role, type_name, qos):
        """Take the messages already queued on the topic, at most DRAIN_MAX, in this callback.

        Hand-written for speed: rclpy's executor rebuilds its wait set for every message (two
        thirds of the logger's CPU at 1 kHz); a logger that fell behind (a busy CPU) catches up
        here without that cost. It takes the way the executor does (Subscription.handle).
        """
        sub = self.subscriptions_by_topic[topic]
        for _ in range(DRAIN_MAX):
            with sub.handle:
                taken = sub.handle.take_message(sub.msg_type, True)
            if taken is None:
                return
            self._record(topic, role, type_name, qos, *taken)

    def _open_file(self, suffix: str) -> McapRecorder:
        path = timestamp_name(self.file_prefix, suffix, self.output_dir)
        recorder = McapRecorder(path, metadata={'mkm_ros.logger': self.logger_meta},
                                max_delay_s=self.flush_period_s)
        self.get_logger().info(f'writing {path}')
        return recorder

    def _file_for(self, run_id: str | None) -> McapRecorder:
        if run_id in self.run_files:
            return self.run_files[run_id]
        if self.session is None:
            self.session = self._open_file('session')
        return self.session

    # -- receiving ---------------------------------------------------------------------------

    def _record(self, topic, role, type_name, qos, data, info):
        self.received += 1
        log_ns = info['received_timestamp'] or time.time_ns()
        publish_ns = info['source_timestamp'] or log_ns
        m = _Held(time.monotonic(), topic, role, topic.rsplit('/', 1)[0], source_of(info),
                  type_name, qos, data, log_ns, publish_ns, self._sim_stamp(topic, role, data),
                  info.get('publication_sequence_number') or 0)
        if role is Role.EVENT:  # events never wait: they settle the others
            self._on_event(m)
            self._release()
        else:
            key = (role, m.namespace, m.source)
            queue = self.held.get(key)
            if queue or not self._try_write(m, settle=False):
                # behind the others of its source already held: their order is kept
                self.held.setdefault(key, deque()).append(m)

    def _sim_stamp(self, topic, role, data) -> int | None:
        if role is not Role.STATE:
            return None
        try:
            return message_stamp_ns(self.decoder, JOINT_STATE, data)
        except ValueError:
            self._warn_once(f'{topic}: undecodable sample, placed by publish time alone')
            return None

    def _payload(self, m: _Held) -> dict | None:
        try:
            return parse_json(self.decoder.decode(STRING, m.data).data)
        except ValueError:
            return None

    def _on_event(self, m: _Held):
        decision = self.router.route(Role.EVENT, m.namespace, m.source, m.publish_ns,
                                     payload=self._payload(m))
        event = decision.event
        if decision.route is Route.WRITE and event is not None:
            run_id, what = decision.run_id, event.get('event')
            if what == 'start':
                if self.split == 'run' and run_id not in self.run_files:
                    self.run_files[run_id] = self._open_file(run_id)
                meta = {k: v for k, v in event.items() if k != 'event'}
                self._file_for(run_id).add_metadata(f'mkm_ros.run.{run_id}', meta)
            elif what == 'end' and run_id in self.run_files:
                self.closing[run_id] = time.monotonic() + RUN_FILE_GRACE_S
        self._apply(m, decision)

    def _try_write(self, m: _Held, settle: bool) -> bool:
        """Write or drop m if its route is known (or settle); False if it must wait."""
        payload = self._payload(m) if m.role is Role.TAGGED else None
        decision = self.router.route(m.role, m.namespace, m.source, m.publish_ns,
                                     m.sim_stamp_ns, payload, settle)
        if decision.route is Route.WAIT:
            return False
        self._apply(m, decision)
        return True

    def _apply(self, m: _Held, decision: Decision):
        if decision.route is Route.DROP:
            if decision.why and decision.why != 'evaluation run':
                self._warn_once(f'{m.topic}: not recording messages: {decision.why}')
            return
        recorder = self._file_for(decision.run_id if m.role in (Role.EVENT, Role.STATE)
                                  else None)
        if not recorder.has_topic(m.topic):
            offered = [i.qos_profile for i in self.get_publishers_info_by_topic(m.topic)]
            recorder.add_topic(m.topic, m.type_name, offered or [m.qos])
        recorder.write(m.topic, m.type_name, m.data, m.log_ns, m.publish_ns, m.sequence)

    def _warn_once(self, text: str):
        if text not in self.warned:
            self.warned.add(text)
            self.get_logger().warning(text)

    def _release(self, everything: bool = False):
        """Write the held messages that can be decided now, in order per source.

        A source's first undecided message keeps the rest of its queue waiting, so a stray
        publisher's backlog costs one decision per pass, not one per message.
        """
        now = time.monotonic()
        for key, queue in list(self.held.items()):
            while queue and self._try_write(queue[0], settle=everything or
                                            now - queue[0].received >= MAX_HOLD_S):
                queue.popleft()
            if not queue:
                del self.held[key]

    def _tick(self):
        self._release()
        now = time.monotonic()
        for run_id in [r for r, t in self.closing.items() if t <= now]:
            self._close(self.run_files.pop(run_id))
            del self.closing[run_id]
        for recorder in [self.session, *self.run_files.values()]:
            if recorder is not None:
                recorder.flush_if_due()

    # -- stopping ----------------------------------------------------------------------------

    def _close(self, recorder: McapRecorder):
        recorder.close()
        self.get_logger().info(f'closed {recorder.path}: {recorder.message_count} messages')

    def drain(self, executor, quiet_s: float = 0.3, limit_s: float = 10.0):
        """Handle what was already received, so a stop signal does not drop the tail."""
        end = time.monotonic() + limit_s
        seen, quiet_since = self.received, time.monotonic()
        while time.monotonic() < end and time.monotonic() - quiet_since < quiet_s:
            executor.spin_once(timeout_sec=0.02)
            if self.received != seen:
                seen, quiet_since = self.received, time.monotonic()

    def close_files(self, report_errors: bool = True) -> bool:
        """Write what is held back, finalise every open file; False if something failed."""
        ok = True
        if report_errors:
            try:
                self._release(everything=True)
            except OSError as err:
                ok = report_errors = False
                self.get_logger().error(f'cannot write {err.filename}: {err.strerror}')
        for recorder in [self.session, *self.run_files.values()]:
            if recorder is None or recorder.closed:
                continue
            try:
                self._close(recorder)
            except OSError as err:
                ok = False
                if report_errors:
                    self.get_logger().error(f'cannot finalise {err.filename}: {err.strerror}')
        self.session, self.run_files, self.closing = None, {}, {}
        return ok


def main(args=None):
    """Run the logger until SIGINT/SIGTERM, then finalise its files (exit 1 on an error)."""
    if (code := P.early_exit('logger', __doc__, args)) is not None:
        return code
    # our own handlers only set a flag: the spin loop stops between callbacks, never inside a
    # file write, then drains what was received and finalises the files
    P.ros_init('logger', args, signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    log = rclpy.logging.get_logger('logger')
    node, failed = None, False
    try:
        node = Logger()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
        node.drain(executor)
    except ExternalShutdownException:
        pass
    except (InputError, ParameterException) as err:  # a bad value: one line, exit 1
        log.error(str(err))
        failed = True
    except OSError as err:
        log.error(f'cannot write {err.filename}: {err.strerror}')
        failed = True
    finally:
        if node is not None:
            failed = not node.close_files(report_errors=not failed) or failed
            node.destroy_node()
        rclpy.try_shutdown()
    if failed:
        raise SystemExit(1)


if __name__ == '__main__':
    raise SystemExit(main())
