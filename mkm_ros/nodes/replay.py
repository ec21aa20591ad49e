"""Replay node: republishes a recorded MCAP file with its original topics, types and timing.

    replay FILE.mcap [--wait-for-subscribers]
        [--ros-args -p rate:=1.0 -p loop:=false -p topics:="['/clock']"
                    -p wait_for_subscribers:=false -p wait_timeout_s:=30.0 -p delay_s:=0.0]

The recorded CDR bytes are published as they are. Messages keep their recorded log-time
spacing divided by ``rate`` (0 = as fast as possible); ``loop`` starts over at the end;
``topics`` limits the replay (default: all). ``--wait-for-subscribers`` (or the parameter
``wait_for_subscribers:=true``), as in ROS 1's ``rosbag play``: before the first message, wait
until every replayed topic has at least one matched subscription (at most ``wait_timeout_s``,
then play anyway with one warning naming the topics without), so volatile subscribers lose
nothing; ``delay_s``: wait that much more. Publishers offer the recorded reliability and
durability, history keep-last at least REPLAY_DEPTH deep. Exits 0 at the end (after
subscribers have acknowledged, at most ACK_TIMEOUT_S) or on SIGINT; a bad file or type: one
line, exit 1.
"""
import importlib
import math
import sys
import time

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args

from mkm_ros.errors import InputError
from mkm_ros.logging.definitions import split_type
from mkm_ros.logging.reader import iter_recorded, read_topics
from mkm_ros.nodes import params as P
from mkm_ros.nodes.interface import RCLError

REPLAY_DEPTH = 2000  # keep-last depth: a burst at rate 0 must not overwrite unacknowledged data
ACK_TIMEOUT_S = 5.0
MAX_WAIT_S = 86400.0  # wait_timeout_s, delay_s: at most a day
WAIT_FLAG = '--wait-for-subscribers'
USAGE = (f'usage: replay FILE.mcap [{WAIT_FLAG}] [--ros-args -p rate:=1.0 -p loop:=false '
         f'-p topics:=[...]]')


def message_class(type_name: str):
    """'pkg/msg/Type' -> the generated Python class (InputError if not installed)."""
    package, name = split_type(type_name)
    try:
        return getattr(importlib.import_module(f'{package}.msg'), name)
    except (ImportError, AttributeError) as err:
        raise InputError(f"message type '{type_name}': not installed ({err})") from err


def replay_qos(profiles: list[dict]) -> QoSProfile:
    """Return the publisher QoS of the recorded offered profiles (the first; reliable)."""
    first = profiles[0] if profiles else {}
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=max(REPLAY_DEPTH, int(first.get('depth') or 0)),
        reliability=ReliabilityPolicy.BEST_EFFORT if first.get('reliability') == 'best_effort'
        else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL
        if first.get('durability') == 'transient_local' else DurabilityPolicy.VOLATILE)


class Replay(Node):
    """Publishers for the recorded topics of one file, and the paced playing of it."""

    def __init__(self, path: str, wait_for_subscribers: bool = False):
        super().__init__('replay')
        self.path = path
        self.rate = self._param('rate', 1.0, 'speed factor on recorded times; 0 = flat out',
                                low=0.0)
        self.loop = self._param('loop', False, 'start over at the end')
        self._param('topics', Parameter.Type.STRING_ARRAY, 'topics to replay (default all)')
        self.wait = self._param('wait_for_subscribers', wait_for_subscribers,
                                'before playing, wait until every replayed topic has a '
                                'matched subscription')
        self.wait_timeout_s = self._param('wait_timeout_s', 30.0, 'longest wait for '
                                          'subscriptions [s], then play anyway', low=0.0,
                                          high=MAX_WAIT_S)
        self.delay_s = self._param('delay_s', 0.0, 'wait before playing [s]', low=0.0,
                                   high=MAX_WAIT_S)
        wanted = self.get_parameter_or(
            'topics', Parameter('topics', Parameter.Type.STRING_ARRAY, [])).value or []
        for name in ('rate', 'wait_timeout_s', 'delay_s'):
            if not 0 <= getattr(self, name) < math.inf:
                raise InputError(f'parameter {name} {getattr(self, name)}: must be >= 0 and '
                                 'finite')
        recorded = read_topics(path)
        missing = sorted(set(wanted) - set(recorded))
        if missing:
            raise InputError(f'parameter topics: {missing} not in {path}')
        self.topics = sorted(wanted or recorded)
        self.publishers_by_topic = {
            topic: self.create_publisher(message_class(recorded[topic].type_name), topic,
                                         replay_qos(recorded[topic].offered_qos_profiles))
            for topic in self.topics}
        self.published = 0
        self.get_logger().info(f'replaying {len(self.topics)} topics from {path} '
                               f'(rate={self.rate}, loop={self.loop})')

    def _param(self, name, default, description, **limits):
        """Declare a read-only parameter.

        With ``limits`` (low, high, constraints) it is statically typed with ROS's range, as
        ``ros2 param describe`` shows it.
        """
        if limits:  # an integer for a double: a double, as the other nodes take it
            descriptor = P.descriptor(description, P.ros_type(default), read_only=True,
                                      **limits)
            return P.declare(self, name, default, descriptor)
        descriptor = ParameterDescriptor(description=description, read_only=True)
        return self.declare_parameter(name, default, descriptor).value

    def play_once(self, running) -> int:
        """Publish the file once in recorded timing; messages sent, or -1 if stopped."""
        start_wall, first_log, sent = time.monotonic(), None, 0
        for m in iter_recorded(self.path, self.topics):
            if first_log is None:
                first_log = m.log_time_ns
            if self.rate > 0:
                due = start_wall + (m.log_time_ns - first_log) * 1e-9 / self.rate
                while running() and time.monotonic() < due:  # short naps: stop stays prompt
                    time.sleep(min(0.05, max(0.0, due - time.monotonic())))
            if not running():
                return -1
            self.publishers_by_topic[m.topic].publish(m.data)
            sent += 1
        self.published += sent
        return sent

    def unsubscribed(self) -> list[str]:
        """Replayed topics without a matched subscription."""
        return [t for t, p in self.publishers_by_topic.items() if p.get_subscription_count() < 1]

    def wait_for_subscribers(self, running) -> list[str]:
        """If asked to, wait until every topic has a subscription; the topics still without."""
        end = time.monotonic() + self.wait_timeout_s
        while self.wait and running() and self.unsubscribed() and time.monotonic() < end:
            time.sleep(0.02)
        return self.unsubscribed() if self.wait else []

    def wait_for_acks(self):
        for publisher in self.publishers_by_topic.values():
            publisher.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))


def main(args=None):
    usage = f'{USAGE} (ros2 run mkm_ros replay ...)'
    if (code := P.early_exit('replay', __doc__, args, usage)) is not None:
        return code
    P.ros_init('replay', args, usage)
    log = rclpy.logging.get_logger('replay')
    node, failed = None, False
    try:
        argv = remove_ros_args(args if args is not None else sys.argv)[1:]
        flag = WAIT_FLAG in argv
        files = [a for a in argv if a != WAIT_FLAG]
        if len(files) != 1 or any(a.startswith('--') for a in files):
            raise InputError(f'command line: expected one FILE.mcap, got {argv}; {USAGE}')
        node = Replay(files[0], flag)
        lonely = node.wait_for_subscribers(rclpy.ok)
        if lonely and rclpy.ok():
            log.warning(f'no subscription after {node.wait_timeout_s:g} s on '
                        f'{", ".join(lonely)}; playing anyway')
        time.sleep(node.delay_s)
        while node.play_once(rclpy.ok) > 0 and node.loop:  # an empty pass ends a loop too
            pass
        if rclpy.ok():
            node.wait_for_acks()
            log.info(f'published {node.published} messages')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        if rclpy.ok():
            raise  # a stop signal can invalidate the context between check and publish
    except (InputError, ParameterException) as err:  # a bad value: one line, exit 1
        log.error(str(err))
        failed = True
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if failed:
        raise SystemExit(1)


if __name__ == '__main__':
    raise SystemExit(main())
