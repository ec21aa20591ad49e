"""The ROS 2 graph of the bench: topic and service names, types, QoS and event payloads.

One place so the simulator, optimizer, logger, replay and tests agree. Names are relative to
each node's namespace (``~/`` = private, under the node name) unless they start with ``/``.
Only standard message types are used, so any ROS 2 tool decodes everything.
"""
import hashlib

import numpy as np
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from mkm_ros.errors import InputError

# rcl's errors (an invalid ROS argument, a context shut down under a call): one base class
RCLError = _rclpy.RCLError
UnknownROSArgsError = _rclpy.UnknownROSArgsError  # an argument under --ros-args rcl lacks

# simulator (node name 'simulator' by default)
MASS_STATES = '~/mass_states'  # sensor_msgs/msg/JointState: name=mass names, position x [m],
#                                velocity v [m/s], effort = m·a [N], the mass times the
#                                streamed acceleration (JointState's effort of a prismatic
#                                joint; a = effort / the run event's masses_kg, units.py
#                                EFFORT_UNIT); header.stamp = simulated time (/clock)
RUN_EVENT = '~/run_event'      # std_msgs/msg/String, JSON: see RunEvent fields below
CLOCK = '/clock'               # rosgraph_msgs/msg/Clock, simulated time
EVALUATE = '~/evaluate'        # std_srvs/srv/Trigger: simulate the current parameters as fast as
#                                possible; message = JSON {"run_id", "bench_id", "t_s",
#                                "body_accel_mps2", "deformation_m", "stable", "error" (the
#                                fit objective, m/s²; null when unstable or extended),
#                                "parameters":
#                                {k1..: value used, "<effect>.<param>": value}, "effects",
#                                "effect_params",
#                                "filter_cfc", "diagnosis_substeps"};
#                                success=False (message JSON {"error"}) on failure, and
#                                {"error", "busy": true} when MAX_WAITING calls already wait
EVALUATE_BATCH = '~/evaluate_batch'  # std_srvs/srv/Trigger: simulate the candidates of the
#                                batch.k1.. batch.cE array parameters (one set per index) as one
#                                batch and score them with the fit objective; message = JSON
#                                {"run_id", "bench_id", "n", "errors" (m/s², null =
#                                unstable), "digest" (batch_digest of the sets scored)};
#                                busy as EVALUATE
RUN = '~/run'                  # std_srvs/srv/Trigger: start a streamed run paced by
#                                real_time_factor; returns at once with message = JSON {"run_id"}

# optimizer (node name 'optimizer' by default)
PROGRESS = '~/progress'        # std_msgs/msg/String, JSON {"bench_id", "iteration",
#                                "iterations", "best_error", "best_parameters": {name: SI
#                                value}, "evaluations"} (transient local, PROGRESS_DEPTH)
BEST_ERROR = '~/best_error'    # std_msgs/msg/Float64, best error so far [m/s²]
RESULT = '~/result'            # std_msgs/msg/String, JSON summary at the end (transient local):
#                                `mkm fit --json` + "ros"; with diagnose also "diagnosis"
#                                (`mkm diagnose --json` + "ros": its streamed runs and errors)

# RunEvent JSON (on RUN_EVENT): {"bench_id": str, "run_id": str, "event": "start"|"end",
# "kind": "evaluation"|"final"|"baseline"|"extended", "stamp_s": sim time, "parameters":
# {name: value}, "n_samples": int, "dt_s": float, "acd_source": str, "package_version": str}
# The simulator adds: "node", "real_time_factor", "stable", "mass_names" (m1..mN, as on
# MASS_STATES), "mass_labels" (the chain's descriptive names), "masses_kg" (as
# simulated, kg), "effort_unit" ("N": MASS_STATES' effort is m·a; recordings without it, from
# before 2026-12-21, carry the acceleration there), "v0_mps", "scenario_kind",
# "duration_s", "settings" (its other parameters),
# the chain's extension: "effects" (names, [] = linear chain), "effect_params" (SI, effect
# order; also in "parameters" as "<effect>.<param>"), "filter_cfc" (0 = unfiltered; else the
# body acceleration, effort of m1 over its mass, is CFC filtered), "diagnosis_substeps";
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
# EVALUATE/EVALUATE_BATCH requests: DDS keeps up to SERVICE_DEPTH waiting requests; the
# simulator takes them all at each step and answers "busy" beyond MAX_WAITING (never silence)
SERVICE_DEPTH = 1000
MAX_WAITING = 8
SERVICE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=SERVICE_DEPTH,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)

BENCH_ID_CHARS = frozenset('abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_')


def check_bench_id(value: str) -> str:
    """'' or 1..64 of [A-Za-z0-9_] (usable as a ROS namespace too); InputError otherwise."""
    if value and (len(value) > 64 or not set(value) <= BENCH_ID_CHARS):
        raise InputError(f"bench_id: use 1..64 letters, digits or '_' (got {value!r})")
    return value


def mass_names(n: int) -> list[str]:
    """Mass names on every topic: m1 (body, rear) .. mN (front)."""
    return [f'm{i}' for i in range(1, n + 1)]


def batch_digest(X) -> str:
    """Return the sha256 of a batch (P, 2E) as the simulator holds it (float64, C order).

    An EVALUATE_BATCH reply names the sets it scored with it.
    """
    return hashlib.sha256(np.ascontiguousarray(X, dtype=np.float64).tobytes()).hexdigest()
