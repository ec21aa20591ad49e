"""The simulator's streaming thread: computed runs published sample by sample, paced in time.

A Run is a trajectory already computed by the core; the Streamer publishes it on mass_states
(sensor_msgs/JointState: position x [m], velocity v [m/s], effort = m·a [N], the mass times
the streamed acceleration, as JointState defines effort for a prismatic joint; the run
event's masses_kg give a back),
optionally /clock, with start and end events on run_event, from one background thread so the
node's executor keeps answering services while a live 1 kHz run streams.
"""
from __future__ import annotations

import array
import json
import os
import queue
import threading
import time
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

SPIN_S = 3.0e-4  # sleep until this long before a deadline, then spin: sleep wakes up late


def time_msg(ns: int) -> Time:
    """builtin_interfaces/Time from integer nanoseconds."""
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


@dataclass
class Run:
    """A computed trajectory waiting to be streamed.

    x, v, a: (T, N) in m, m/s, m/s²; rtf: real-time factor (0 = as fast as possible); event:
    the run_event fields.
    """

    run_id: str
    kind: str
    rtf: float
    t_s: np.ndarray
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    event: dict


class Streamer:
    """Publishes queued Runs in order from its own thread; /clock never goes back."""

    def __init__(self, logger, states, events, clock=None, priority: int = 0):
        self._log, self._states, self._events, self._clock = logger, states, events, clock
        self._priority = priority
        self._queue: queue.Queue[Run | None] = queue.Queue()
        self._stop = threading.Event()
        self._sim_clock_ns = 0  # each run starts where the last ended
        self._worker = threading.Thread(target=self._loop, name='stream', daemon=True)
        self._worker.start()

    def put(self, run: Run) -> None:
        self._queue.put(run)

    def stop(self) -> None:
        """Finish the run being streamed early (its end event says so) and end the thread."""
        self._stop.set()
        self._queue.put(None)
        self._worker.join(timeout=2.0)

    def _loop(self):
        if self._priority > 0:
            try:  # pid 0 = this thread on Linux: only the pacing thread becomes real-time
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self._priority))
            except (AttributeError, OSError) as exc:
                self._log.warning(f'stream_priority {self._priority}: SCHED_FIFO not granted '
                                  f'({exc}); streaming with normal scheduling')
        while not self._stop.is_set():
            run = self._queue.get()
            if run is None:
                return
            self._stream(run)

    def _publish_event(self, run: Run, what: str, stamp_ns: int, **extra):
        body = dict(run.event, event=what, stamp_s=stamp_ns * 1e-9, **extra)
        self._events.publish(String(data=json.dumps(body)))

    def _stream(self, run: Run):
        """Publish every sample at its absolute deadline t0 + n*dt/rtf (rtf 0: no waiting)."""
        base_ns = self._sim_clock_ns
        stamps = base_ns + np.rint(run.t_s * 1e9).astype(np.int64)
        msg = JointState(name=list(run.event['mass_names']))
        force = run.a * np.asarray(run.event['masses_kg'], float)  # N: JointState's effort
        clock = Clock()
        self._publish_event(run, 'start', int(stamps[0]))
        period = run.event['dt_s'] / run.rtf if run.rtf > 0 else 0.0
        t0 = time.perf_counter()
        sent = 0
        for n in range(run.t_s.size):
            if self._stop.is_set():
                break
            stamp = time_msg(int(stamps[n]))
            msg.header.stamp = stamp
            msg.position = array.array('d', run.x[n].tobytes())
            msg.velocity = array.array('d', run.v[n].tobytes())
            msg.effort = array.array('d', force[n].tobytes())
            if period:
                deadline = t0 + n * period
                while (left := deadline - time.perf_counter()) > 0:
                    if left > SPIN_S:
                        time.sleep(left - SPIN_S)
            self._states.publish(msg)
            if self._clock is not None:
                clock.clock = stamp
                self._clock.publish(clock)
            sent += 1
        wall = time.perf_counter() - t0
        self._sim_clock_ns = int(stamps[-1]) + int(round(run.event['dt_s'] * 1e9))
        self._publish_event(run, 'end', int(stamps[sent - 1]) if sent else base_ns,
                            samples_sent=sent, complete=sent == run.t_s.size,
                            wall_time_s=wall)
        self._log.info(f'run {run.run_id} ({run.kind}): {sent} samples in {wall:.3f} s')
