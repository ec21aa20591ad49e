"""Simulator node: the Kelvin chain as a ROS 2 node, parameters in, mass states out.

    simulator --ros-args --params-file config/barrier_nhtsa.yaml [-p k1:=33270.0] [-p acd:=FILE]

Every model and scenario quantity (mkm_ros.config.SCHEMA: acd, model.*, scenario.*,
objective.*) and k1..kE [N/m], c1..cE [N·s/m] is a declared parameter. The ACD is read only to
resolve the impact speed, the masses scaled to the test mass and the duration, through
mkm_ros.fitting.problem.build_problem, so the response is exactly the one `mkm fit` computes:
FitProblem.simulate on the current parameter set. A rejected parameter change (non-finite,
k or c <= 0, wrong type, out of range, read-only) leaves every value as it was.

The chain can be extended by effects of the diagnosis library (mkm_ros.diagnosis.effects), so
the before/after runs of a diagnosis are streamed by the same node:
- effects (string[], default [] = the linear chain): effect names, e.g. ['plastic_unloading'];
- effect_params (double[], SI): the effects' parameters in effect order, each effect's
  param_names order (plastic_unloading: [unload_ratio]); length and bounds are checked;
- filter_cfc (int, 0 = none): CFC class (60, 180, 600, 1000) applied to the model body
  acceleration (m1's acceleration in the reply and the stream is then the filtered one), as the
  diagnosis filters its responses like the data channel;
- diagnosis_substeps (int >= 1, default DEFAULT_SUBSTEPS): integrator substeps per output step
  for the effects' force laws.
With effects or a filter the response is ExtendedModel(problem, effects, diagnosis_substeps,
filter_cfc).simulate(vector), the diagnosis' own code path; change effects and effect_params
together (SetParametersAtomically), since each is checked against the other.

Services (interface.py): EVALUATE simulates at once and replies with the body acceleration and
deformation on the output grid; RUN streams the mass states paced by real_time_factor from a
background thread (1.0 = live 1 kHz stream, 0 = as fast as possible), with /clock and start/end
events on RUN_EVENT.
"""
from __future__ import annotations

import array
import itertools
import json
import math
import os
import queue
import signal
import threading
import time
import uuid
from dataclasses import dataclass

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from mkm_ros import __version__
from mkm_ros import diagnosis as fx
from mkm_ros.config import SCHEMA, c_name, k_name, load_settings
from mkm_ros.data.load import load_acd
from mkm_ros.diagnosis import DEFAULT_SUBSTEPS
from mkm_ros.errors import InputError
from mkm_ros.fitting.problem import FitProblem, build_problem
from mkm_ros.nodes import interface as api
from mkm_ros.signals.cfc import CFC_CLASSES, cfc_filter

SIM_GROUPS = ('acd', 'model.', 'scenario.', 'objective.')  # the SCHEMA part a simulator uses
KC_MAX = 1.0e12  # descriptor range top for k [N/m] and c [N·s/m]: far beyond any structure
RUN_KINDS = ('baseline', 'final', 'extended')
SPIN_S = 3.0e-4  # sleep until this long before a deadline, then spin: sleep wakes up late


def schema_names() -> list[str]:
    return [n for n in SCHEMA if n == 'acd' or n.startswith(SIM_GROUPS[1:])]


def time_msg(ns: int) -> Time:
    """builtin_interfaces/Time from integer nanoseconds."""
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


@dataclass
class Extension:
    """The chain's extension by library effects. model None: the plain linear chain."""

    effects: tuple           # mkm_ros.diagnosis.get(name) objects
    params: np.ndarray       # (sum of n_params,) SI, effect order
    cfc: int                 # 0 = unfiltered
    substeps: int
    model: fx.ExtendedModel | None

    def parameters(self) -> dict[str, float]:
        """{'<effect>.<param>': value} in effect order."""
        names = [f'{e.name}.{n}' for e in self.effects for n in e.param_names]
        return {n: float(v) for n, v in zip(names, self.params)}

    def event(self) -> dict:
        return {'effects': [e.name for e in self.effects],
                'effect_params': [float(v) for v in self.params], 'filter_cfc': self.cfc,
                'diagnosis_substeps': self.substeps}


def extension(problem: FitProblem, values: dict) -> Extension:
    """Check effects, effect_params, filter_cfc, diagnosis_substeps against each other and the
    problem (InputError naming the parameter); the ExtendedModel they define."""
    names = values['effects']
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise InputError(f'effects: must be a list of effect names (got {names!r})')
    effects = tuple(fx.get(n) for n in names)
    raw = values['effect_params']
    if (not isinstance(raw, list)
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in raw)):
        raise InputError(f'effect_params: must be a list of numbers (got {raw!r})')
    wanted = [f'{e.name}.{n}' for e in effects for n in e.param_names]
    if len(raw) != len(wanted):
        raise InputError(f'effect_params: {len(wanted)} value(s) needed for effects {names} '
                         f"([{', '.join(wanted)}]), got {len(raw)}")
    params = np.array(raw, dtype=float)
    lower = np.concatenate([e.lower for e in effects] + [np.zeros(0)])
    upper = np.concatenate([e.upper for e in effects] + [np.zeros(0)])
    for name, v, lo, hi in zip(wanted, raw, lower, upper):
        if not (math.isfinite(v) and lo <= v <= hi):
            raise InputError(f'effect_params: {name} = {v!r} is outside [{lo:g}, {hi:g}]')
    cfc = values['filter_cfc']
    if cfc != 0:
        if cfc not in CFC_CLASSES:
            raise InputError(f"filter_cfc: must be 0 (none) or one of "
                             f"{', '.join(map(str, CFC_CLASSES))} (got {cfc!r})")
        cfc_filter(np.zeros(3), problem.scenario.dt_s, cfc, name='filter_cfc')  # fine enough grid?
    substeps = values['diagnosis_substeps']
    if not isinstance(substeps, int) or substeps < 1:
        raise InputError(f'diagnosis_substeps: must be an integer >= 1 (got {substeps!r})')
    model = (fx.ExtendedModel(problem, effects, substeps, cfc or None) if effects or cfc
             else None)
    return Extension(effects, params, int(cfc), substeps, model)


@dataclass
class Run:
    """A computed trajectory waiting to be streamed. x, v, a: (T, N) in m, m/s, m/s²."""

    run_id: str
    kind: str
    rtf: float
    t_s: np.ndarray
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    event: dict


class Simulator(Node):

    def __init__(self):
        super().__init__('simulator')
        self._values = api.declare_schema(self, schema_names())
        self._acd = load_acd(self._values['acd'] or None)
        defaults = load_settings(None, self._values)  # k, c: paper Table 1 values as defaults
        n_el = defaults.base_chain().n_elements
        self._kc_names = [k_name(i) for i in range(n_el)] + [c_name(i) for i in range(n_el)]
        for name in self._kc_names:
            what = 'stiffness [N/m]' if name[0] == 'k' else 'damping coefficient [N·s/m]'
            desc = ParameterDescriptor(
                description=f'{what} of element {name[1:]} (joins mass {name[1:]} and '
                            f'{int(name[1:]) + 1}); > 0',
                dynamic_typing=True,  # config.check_kc gives the reasons, ints accepted
                floating_point_range=[FloatingPointRange(from_value=0.0, to_value=KC_MAX)])
            self._values[name] = self.declare_parameter(name, defaults[name], desc).value
        self.rtf = self._own('real_time_factor', 1.0, 'pace of streamed runs: 1.0 = wall clock '
                             '(live 1 kHz stream), 0 = as fast as possible',
                             floating_point_range=[FloatingPointRange(from_value=0.0,
                                                                      to_value=1000.0)])
        self.stream_evaluations = self._own('stream_evaluations', False, 'also stream the mass '
                                            'states of EVALUATE calls (kind evaluation, as fast '
                                            'as possible)')
        self.run_kind = self._own('run_kind', 'baseline', 'kind label of the next RUN in its '
                                  'events',
                                  additional_constraints='one of: ' + ', '.join(RUN_KINDS))
        self.publish_clock = self._own('publish_clock', True, 'publish /clock during streamed '
                                       'runs (one simulator per graph should)', read_only=True)
        self.priority = self._own('stream_priority', 0, '0 = normal scheduling; 1..99 = the '
                                  'streaming thread asks for SCHED_FIFO at this priority '
                                  '(steadier 1 kHz on a busy machine; needs the right to)',
                                  integer_range=[IntegerRange(from_value=0, to_value=99)],
                                  read_only=True)
        self._ext_values = {
            'effects': self._list_param('effects', 'effects of the diagnosis library extending '
                                        'the linear chain ([] = none), e.g. '
                                        "['plastic_unloading']"),
            'effect_params': self._list_param('effect_params', "the effects' parameters in "
                                              "effect order, each effect's param_names order "
                                              '(SI units; checked against their bounds)'),
            'filter_cfc': self._own('filter_cfc', 0, 'CFC class applied to the model body '
                                    'acceleration (0 = none; 60, 180, 600, 1000)',
                                    integer_range=[IntegerRange(from_value=0, to_value=1000)]),
            'diagnosis_substeps': self._own('diagnosis_substeps', DEFAULT_SUBSTEPS,
                                            "integrator substeps per output step for the "
                                            "effects' force laws",
                                            integer_range=[IntegerRange(from_value=1,
                                                                        to_value=1000)])}
        self._check_own('real_time_factor', self.rtf)
        self._check_own('run_kind', self.run_kind)
        self._values, self._problem, self._x = self._build(self._values, self._acd)
        self._ext = extension(self._problem, self._ext_values)
        self.add_on_set_parameters_callback(self._on_set)

        self._states = self.create_publisher(JointState, api.MASS_STATES, api.STATE_QOS)
        self._events = self.create_publisher(String, api.RUN_EVENT, api.EVENT_QOS)
        self._clock_pub = (self.create_publisher(Clock, api.CLOCK, api.CLOCK_QOS)
                           if self.publish_clock else None)
        self.create_service(Trigger, api.EVALUATE, self._evaluate)
        self.create_service(Trigger, api.RUN, self._run)
        self._ids = itertools.count(1)
        self._tag = f'{self.get_name()}-{uuid.uuid4().hex[:6]}'
        self._sim_clock_ns = 0  # /clock never goes back: each run starts where the last ended
        self._queue: queue.Queue[Run | None] = queue.Queue()
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._stream_loop, name='stream', daemon=True)
        self._worker.start()
        p = self._problem
        self.get_logger().info(
            f'{p.chain.preset}, {p.chain.n_masses} masses ({p.chain.total_mass_kg:.1f} kg), '
            f'{p.scenario.kind} v0 {p.scenario.v0_mps:.3f} m/s, {p.scenario.n_samples} samples '
            f'at {1 / p.scenario.dt_s:g} Hz; acd {self._acd.source}')

    # -- parameters --------------------------------------------------------------------------
    def _own(self, name, default, description, **descriptor):
        desc = ParameterDescriptor(description=description, **descriptor)
        return self.declare_parameter(name, default, desc).value

    def _list_param(self, name, description) -> list:
        """An array parameter whose default is empty: declared unset (ROS cannot type []),
        dynamically typed; unset reads as []."""
        desc = ParameterDescriptor(description=description, dynamic_typing=True)
        return api.plain_value(self.declare_parameter(name, None, desc).value, [])

    @staticmethod
    def _build(values: dict, acd, problem: FitProblem | None = None):
        """Checked values (config.py), the problem they define and the vector [k.., c..]."""
        settings = load_settings(None, values)
        values = {n: settings[n] for n in values}
        if problem is None:
            problem = build_problem(settings, acd)
        return values, problem, problem.vector(values)

    @staticmethod
    def _check_own(name, value):
        if name == 'real_time_factor' and not (math.isfinite(value) and value >= 0):
            raise InputError(f'real_time_factor: must be a finite number >= 0 (got {value})')
        if name == 'run_kind' and value not in RUN_KINDS:
            raise InputError(f"run_kind: must be one of {', '.join(RUN_KINDS)} (got '{value}')")

    def _on_set(self, params) -> SetParametersResult:
        """Validate a change as a whole; commit it only if every value is acceptable."""
        values, own, acd = dict(self._values), {}, self._acd
        ext_values = dict(self._ext_values)
        try:
            for p in params:
                if p.name in values:
                    values[p.name] = api.plain_value(p.value)
                elif p.name in ext_values:
                    ext_values[p.name] = api.plain_value(p.value, [] if p.name.startswith(
                        'effect') else None)
                elif p.name in ('real_time_factor', 'run_kind', 'stream_evaluations'):
                    self._check_own(p.name, p.value)
                    own[p.name] = p.value
            if values['acd'] != self._values['acd']:
                acd = load_acd(values['acd'] or None)
            same = all(values[n] == self._values[n] for n in values if n not in self._kc_names)
            values, problem, x = self._build(values, acd, self._problem if same else None)
            ext = (self._ext if same and ext_values == self._ext_values
                   else extension(problem, ext_values))
        except InputError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self._values, self._acd, self._problem, self._x = values, acd, problem, x
        self._ext_values, self._ext = ext_values, ext
        self.rtf = float(own.get('real_time_factor', self.rtf))
        self.run_kind = own.get('run_kind', self.run_kind)
        self.stream_evaluations = bool(own.get('stream_evaluations', self.stream_evaluations))
        return SetParametersResult(successful=True)

    # -- services ----------------------------------------------------------------------------
    def _new_id(self) -> str:
        return f'{self._tag}-{next(self._ids):04d}'

    def _simulate(self):
        """The current parameter set through the core: FitProblem.simulate of one set, or with
        effects or a filter the diagnosis' ExtendedModel.simulate of its one vector."""
        model = self._ext.model
        if model is None:
            return self._problem.simulate(self._x[None, :])
        return model.simulate(model.vector(self._x, model.effect_values(self._ext.params)))

    def _current_parameters(self) -> dict:
        """k1.., c1.. and '<effect>.<param>' values of the current set (SI)."""
        return dict(self._problem.parameters(self._x), **self._ext.parameters())

    def _try_simulate(self, response):
        """The current set's response, or None with the reason put in the Trigger response."""
        try:
            return self._simulate()
        except (InputError, ValueError, np.linalg.LinAlgError) as exc:
            response.success, response.message = False, json.dumps({'error': str(exc)})
            return None

    def _evaluate(self, request, response):
        run_id = self._new_id()
        sim = self._try_simulate(response)
        if sim is None:
            return response
        stable = bool(sim.stable[0])
        response.success = True
        response.message = json.dumps({
            'run_id': run_id, 'stable': stable, 'parameters': self._current_parameters(),
            **self._ext.event(), 't_s': sim.t_s.tolist(),
            'body_accel_mps2': sim.body_accel_mps2[0].tolist(),
            'deformation_m': sim.deformation_m[0].tolist()})
        if self.stream_evaluations:
            self._queue.put(self._prepare(run_id, 'evaluation', 0.0, sim))
        return response

    def _run(self, request, response):
        run_id = self._new_id()
        sim = self._try_simulate(response)
        if sim is None:
            return response
        if not sim.stable[0]:
            response.success = False
            response.message = json.dumps({'error': 'the current parameters give an unstable '
                                                    'response; nothing streamed'})
            return response
        self._queue.put(self._prepare(run_id, self.run_kind, self.rtf, sim))
        response.success, response.message = True, json.dumps({'run_id': run_id})
        self.get_logger().info(f'run {run_id} ({self.run_kind}, real_time_factor {self.rtf:g}) '
                               f'queued')
        return response

    def _prepare(self, run_id, kind, rtf, sim) -> Run:
        p = self._problem
        event = {'run_id': run_id, 'kind': kind, 'parameters': self._current_parameters(),
                 **self._ext.event(), 'n_samples': int(sim.t_s.size), 'dt_s': p.scenario.dt_s,
                 'acd_source': p.acd.source, 'package_version': __version__,
                 'node': self.get_fully_qualified_name(), 'real_time_factor': rtf,
                 'stable': bool(sim.stable[0]), 'mass_names': list(p.chain.names),
                 'masses_kg': list(p.chain.masses_kg), 'v0_mps': p.scenario.v0_mps,
                 'scenario_kind': p.scenario.kind, 'duration_s': p.scenario.duration_s,
                 'settings': {n: v for n, v in self._values.items() if n not in self._kc_names}}
        return Run(run_id, kind, rtf, sim.t_s, np.ascontiguousarray(sim.x[0]),
                   np.ascontiguousarray(sim.v[0]), np.ascontiguousarray(sim.a[0]), event)

    # -- streaming ---------------------------------------------------------------------------
    def _publish_event(self, run: Run, what: str, stamp_ns: int, **extra):
        body = dict(run.event, event=what, stamp_s=stamp_ns * 1e-9, **extra)
        self._events.publish(String(data=json.dumps(body)))

    def _stream_loop(self):
        if self.priority > 0:
            try:  # pid 0 = this thread on Linux: only the pacing thread becomes real-time
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
            except (AttributeError, OSError) as exc:
                self.get_logger().warning(f'stream_priority {self.priority}: SCHED_FIFO not '
                                          f'granted ({exc}); streaming with normal scheduling')
        while not self._stop.is_set():
            run = self._queue.get()
            if run is None:
                return
            self._stream(run)

    def _stream(self, run: Run):
        """Publish every sample at its absolute deadline t0 + n*dt/rtf (rtf 0: no waiting)."""
        base_ns = self._sim_clock_ns
        stamps = base_ns + np.rint(run.t_s * 1e9).astype(np.int64)
        msg = JointState(name=list(run.event['mass_names']))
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
            msg.effort = array.array('d', run.a[n].tobytes())
            if period:
                deadline = t0 + n * period
                while (left := deadline - time.perf_counter()) > 0:
                    if left > SPIN_S:
                        time.sleep(left - SPIN_S)
            self._states.publish(msg)
            if self._clock_pub is not None:
                clock.clock = stamp
                self._clock_pub.publish(clock)
            sent += 1
        wall = time.perf_counter() - t0
        self._sim_clock_ns = int(stamps[-1]) + int(round(run.event['dt_s'] * 1e9))
        self._publish_event(run, 'end', int(stamps[sent - 1]) if sent else base_ns,
                            samples_sent=sent, complete=sent == run.t_s.size,
                            wall_time_s=wall)
        self.get_logger().info(f'run {run.run_id} ({run.kind}): {sent} samples in {wall:.3f} s')

    def stop(self):
        self._stop.set()
        self._queue.put(None)
        self._worker.join(timeout=2.0)


def main(args=None):
    # own signal handling: a stop ends the spin, then the streaming thread finishes its run
    # (end event included) while the context is still valid, then rclpy shuts down
    stop = []
    with rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO):
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.append(True))
        try:
            node = Simulator()
        except (InputError, ParameterException) as exc:
            rclpy.logging.get_logger('simulator').error(str(exc))
            return 1
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            while not stop and rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
        except ExternalShutdownException:
            pass
        finally:
            node.stop()
            node.destroy_node()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
