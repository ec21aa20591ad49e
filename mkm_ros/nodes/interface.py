"""The ROS 2 graph of the bench: topic and service names, types, QoS and event payloads.

One place so the simulator, optimizer, logger, replay and tests agree. Names are relative to
each node's namespace (``~/`` = private, under the node name) unless they start with ``/``.
Only standard message types are used, so any ROS 2 tool decodes everything.
"""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from mkm_ros.errors import InputError

# simulator (node name 'simulator' by default)
MASS_STATES = '~/mass_states'  # sensor_msgs/msg/JointState: name=mass names, position x [m],
#                                velocity v [m/s], effort = acceleration a [m/s²] (JointState has
#                                no acceleration field); header.stamp = simulated time (/clock)
RUN_EVENT = '~/run_event'      # std_msgs/msg/String, JSON: see RunEvent fields below
CLOCK = '/clock'               # rosgraph_msgs/msg/Clock, simulated time
EVALUATE = '~/evaluate'        # std_srvs/srv/Trigger: simulate the current parameters as fast as
#                                possible; message = JSON {"run_id", "t_s", "body_accel_mps2",
#                                "deformation_m", "stable", "parameters": {k1..: value used,
#                                "<effect>.<param>": value}, "effects", "effect_params",
#                                "filter_cfc", "diagnosis_substeps"};
#                                success=False (message JSON {"error"}) on failure
RUN = '~/run'                  # std_srvs/srv/Trigger: start a streamed run paced by
#                                real_time_factor; returns at once with message = JSON {"run_id"}

# optimizer (node name 'optimizer' by default)
PROGRESS = '~/progress'        # std_msgs/msg/String, JSON {"iteration", "iterations", "best_error",
#                                "best_parameters": {name: SI value}, "evaluations"}
BEST_ERROR = '~/best_error'    # std_msgs/msg/Float64, best error so far [m/s²]
RESULT = '~/result'            # std_msgs/msg/String, JSON summary at the end (transient local):
#                                `mkm fit --json` + "ros"; with diagnose also "diagnosis"
#                                (`mkm diagnose --json` + "ros": its streamed runs and errors)

# RunEvent JSON (on RUN_EVENT): {"run_id": str, "event": "start"|"end", "kind": "evaluation"|
# "final"|"baseline"|"extended", "stamp_s": sim time, "parameters": {name: value}, "n_samples": int,
# "dt_s": float, "acd_source": str, "package_version": str}
# The simulator adds: "node", "real_time_factor", "stable", "mass_names", "masses_kg" (as
# simulated, kg), "v0_mps", "scenario_kind", "duration_s", "settings" (its other parameters),
# the chain's extension: "effects" (names, [] = linear chain), "effect_params" (SI, effect
# order; also in "parameters" as "<effect>.<param>"), "filter_cfc" (0 = unfiltered; else the
# body acceleration, effort of m1, is CFC filtered), "diagnosis_substeps";
# and on "end": "samples_sent", "complete" (false if stopped early), "wall_time_s".
# Evaluations publish no run events unless the simulator's stream_evaluations is true.

# QoS. Reliable everywhere. A late joiner gets, from the transient local publishers: the last
# EVENT_DEPTH run events (10 runs' start and end; every end event repeats the start event's
# fields, so the latest event alone describes the latest run), the current fit's progress (up
# to PROGRESS_DEPTH iterations) and the latest result.
EVENT_DEPTH = 20
PROGRESS_DEPTH = 200
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
EVENT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=EVENT_DEPTH,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
PROGRESS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=PROGRESS_DEPTH,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
RESULT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

BENCH_ID_CHARS = frozenset('abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_')


def check_bench_id(value: str) -> str:
    """'' or 1..64 of [A-Za-z0-9_] (usable as a ROS namespace too); InputError otherwise."""
    if value and (len(value) > 64 or not set(value) <= BENCH_ID_CHARS):
        raise InputError(f"bench_id: use 1..64 letters, digits or '_' (got {value!r})")
    return value


# ---- parameters: ROS declarations built from mkm_ros.config.SCHEMA (one source of truth) ----

def parameter_descriptor(name: str, spec):
    """ParameterDescriptor of a config.Param: description with units, range, read_only.

    Typing is dynamic so that every check, type included, is config.py's, with its one-line
    reasons (and 30000 is accepted for a double, as in the config files); the descriptor's type
    then follows the value.
    """
    import math

    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
    dflt = spec.default
    units = f' [{spec.units}]' if spec.units else ''
    d = ParameterDescriptor(name=name, description=spec.description + units,
                            read_only=spec.read_only, dynamic_typing=True)
    if isinstance(dflt, bool):
        pass
    elif isinstance(dflt, int):
        if spec.low is not None and spec.high is not None:
            d.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high))]
    elif isinstance(dflt, float):
        if spec.low is not None:
            high = spec.high if spec.high is not None else math.inf
            d.floating_point_range = [FloatingPointRange(from_value=float(spec.low),
                                                         to_value=float(high))]
    elif isinstance(dflt, str):
        if spec.choices:
            d.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    elif spec.low is not None:
        d.additional_constraints = f'each value >= {spec.low:g}'
    return d


def declare_schema(node, names) -> dict:
    """Declare SCHEMA parameters ``names`` on ``node``; returns {name: value} (lists as lists).

    An empty-list default (model.masses_kg) is declared unset, since ROS cannot type an empty
    list; unset reads back as the default. Values are checked by config.load_settings.
    """
    from mkm_ros.config import SCHEMA
    values = {}
    for name in names:
        spec = SCHEMA[name]
        empty_list = isinstance(spec.default, list) and not spec.default
        default = None if empty_list else spec.default
        param = node.declare_parameter(name, default, parameter_descriptor(name, spec))
        values[name] = plain_value(param.value, spec.default)
    return values


def plain_value(value, default=None):
    """A parameter value as config.py expects it: arrays as lists, unset as the default."""
    if value is None:
        return list(default) if isinstance(default, list) else default
    if not isinstance(value, (str, bytes)) and hasattr(value, '__len__'):
        return list(value)
    return value
