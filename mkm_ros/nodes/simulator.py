"""Simulator node: the Kelvin chain as a ROS 2 node, parameters in, mass states out.

    simulator --ros-args --params-file config/barrier_nhtsa.yaml [-p k1:=33270.0] [-p acd:=FILE]

Every model and scenario quantity (mkm_ros.config.SCHEMA: acd, model.*, scenario.*,
objective.*) and k1..kE [N/m], c1..cE [N·s/m] is a statically typed parameter (params.py). The
ACD is read once at start (``acd`` is read-only) to resolve the impact speed, the masses scaled
to the test mass and the duration, through mkm_ros.fitting.problem.build_problem, so the
response is exactly the one `mkm fit` computes: FitProblem.simulate on the current parameter
set. A change is validated as a whole in the on-set callback (sim_state.build_state: a rejected
change names the parameter and leaves every value as it was) and committed in the post-set
callback; the limits of sim_state bound the work and the reply of one call.

The chain can be extended by effects of the diagnosis library (mkm_ros.diagnosis.effects), so
the before/after runs of a diagnosis are streamed by the same node:
- effects (string[], default [] = the linear chain): effect names, e.g. ['plastic_unloading'];
- effect_params (double[], SI): the effects' parameters in effect order, each effect's
  param_names order (plastic_unloading: [unload_ratio]); length and bounds are checked;
- filter_cfc (int, 0 = none): CFC class (60, 180, 600, 1000) applied to the model body
  acceleration (m1's acceleration in the reply and the stream is then the filtered one);
- diagnosis_substeps (int >= 1): integrator substeps per output step for the effects' laws.
Change effects and effect_params together (SetParametersAtomically): each is checked against
the other.

Services (interface.py): EVALUATE simulates the current set at once and replies with the body
acceleration and deformation on the output grid; EVALUATE_BATCH simulates the sets of the
batch.k1 .. batch.cE array parameters as one batch and replies with their fit errors (the
optimizer's swarm mode: one call per iteration); RUN streams the mass states paced by
real_time_factor from a background thread (streaming.py), with /clock (publish_clock, the
bench's first simulator only) and start/end events on RUN_EVENT. EVALUATE and EVALUATE_BATCH
answer "busy" beyond interface.MAX_WAITING waiting calls (bounded_service.py).
"""
from __future__ import annotations

import itertools
import json
import math
import signal
import uuid

import numpy as np
import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from mkm_ros import __version__
from mkm_ros.config import SCHEMA, c_name, k_name, load_settings
from mkm_ros.data.load import load_acd
from mkm_ros.diagnosis import DEFAULT_SUBSTEPS
from mkm_ros.errors import InputError
from mkm_ros.nodes import interface as api
from mkm_ros.nodes import params as P
from mkm_ros.nodes.bounded_service import BoundedService
from mkm_ros.nodes.sim_state import KC_MAX, SimState, build_state, ext_state
from mkm_ros.nodes.streaming import Run, Streamer
from mkm_ros.units import EFFORT_UNIT

SIM_GROUPS = ('model.', 'scenario.', 'objective.')  # with 'acd': the SCHEMA part a simulator uses
RUN_KINDS = ('baseline', 'final', 'extended')
OWN = ('real_time_factor', 'run_kind', 'stream_evaluations')  # plain settings, no rebuild


def schema_names() -> list[str]:
    return [n for n in SCHEMA if n == 'acd' or n.startswith(SIM_GROUPS)]


def check_own(name, value):
    """Raise InputError for a bad real_time_factor or run_kind (ROS checks the rest)."""
    if name == 'real_time_factor' and not (math.isfinite(value) and value >= 0):
        raise InputError(f'real_time_factor: must be a finite number >= 0 (got {value})')
    if name == 'run_kind' and value not in RUN_KINDS:
        raise InputError(f"run_kind: must be one of {', '.join(RUN_KINDS)} (got '{value}')")


class Simulator(Node):
    """The simulator node: see the module docstring."""

    def __init__(self):
        super().__init__('simulator')
        self._declare()
        self._acd = load_acd(self._values['acd'] or None)  # once: acd is read-only
        self._state = build_state(self._values, self._ext_values, self._batch_values, self._acd)
        self._pending: SimState | None = None
        self.add_pre_set_parameters_callback(P.pre_set_coercion(self))
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)

        states = self.create_publisher(JointState, api.MASS_STATES, api.STATE_QOS)
        events = self.create_publisher(String, api.RUN_EVENT, api.EVENT_QOS)
        clock = (self.create_publisher(Clock, api.CLOCK, api.CLOCK_QOS) if self.publish_clock
                 else None)
        self._streamer = Streamer(self.get_logger(), states, events, clock, self.priority)
        self._evaluate_srv = BoundedService(self, Trigger, api.EVALUATE, self._evaluate,
                                            self._busy, api.MAX_WAITING, api.SERVICE_QOS)
        self._batch_srv = BoundedService(self, Trigger, api.EVALUATE_BATCH, self._evaluate_batch,
                                         self._busy, api.MAX_WAITING, api.SERVICE_QOS)
        self.create_service(Trigger, api.RUN, self._run)
        self._ids = itertools.count(1)
        self._tag = f'{self.get_name()}-{uuid.uuid4().hex[:6]}'
        p = self._state.problem
        self.get_logger().info(
            f'{p.chain.preset}, {p.chain.n_masses} masses ({p.chain.total_mass_kg:.1f} kg), '
            f'{p.scenario.kind} v0 {p.scenario.v0_mps:.3f} m/s, {p.scenario.n_samples} samples '
            f'at {1 / p.scenario.dt_s:g} Hz; acd {self._acd.source}'
            + (f'; bench {self.bench_id}' if self.bench_id else ''))

    # -- parameters --------------------------------------------------------------------------
    def _declare(self):
        """Declare every parameter, statically typed; the values as config.py reads them."""
        # acd read-only: the file is read once, by the user who starts the node, never on a
        # remote participant's request (issue 8)
        self._values = P.declare_schema(self, schema_names(), read_only={'acd'})
        defaults = load_settings(None, self._values)  # k, c: paper Table 1 values as defaults
        n_el = defaults.base_chain().n_elements
        self._kc_names = [k_name(i) for i in range(n_el)] + [c_name(i) for i in range(n_el)]
        for name in self._kc_names:
            what = 'stiffness [N/m]' if name[0] == 'k' else 'damping coefficient [N·s/m]'
            i = int(name[1:])
            self._values[name] = P.declare(self, name, float(defaults[name]), P.descriptor(
                f'{what} of element {i} (joins mass m{i} and m{i + 1}); > 0', P.T.DOUBLE,
                low=0.0, high=KC_MAX))
        self._batch_values = {f'batch.{n}': P.declare(self, f'batch.{n}', [], P.descriptor(
            f'swarm mode: {n} of every parameter set of the next evaluate_batch (one value per '
            'set; set batch.* together, atomically) [SI]', P.T.DOUBLE_ARRAY))
            for n in self._kc_names}
        d = P.descriptor
        self.rtf = P.declare(self, 'real_time_factor', 1.0, d(
            'pace of streamed runs: 1.0 = wall clock (live 1 kHz stream), 0 = as fast as '
            'possible', P.T.DOUBLE, low=0.0, high=1000.0))
        self.stream_evaluations = P.declare(self, 'stream_evaluations', False, d(
            'also stream the mass states of EVALUATE calls (kind evaluation, as fast as '
            'possible)', P.T.BOOL))
        self.run_kind = P.declare(self, 'run_kind', 'baseline', d(
            'kind label of the next RUN in its events', P.T.STRING,
            constraints='one of: ' + ', '.join(RUN_KINDS)))
        self.publish_clock = P.declare(self, 'publish_clock', False, d(
            'publish /clock during streamed runs (the first simulator of a bench only)',
            P.T.BOOL, read_only=True))
        self.priority = P.declare(self, 'stream_priority', 0, d(
            '0 = normal scheduling; 1..99 = the streaming thread asks for SCHED_FIFO at this '
            'priority (steadier 1 kHz on a busy machine; needs the right to)', P.T.INTEGER,
            low=0, high=99, read_only=True))
        self.bench_id = api.check_bench_id(P.declare(self, 'bench_id', '', d(
            "the bench this simulator belongs to ('' = none); in every event and reply",
            P.T.STRING, read_only=True)))
        self._ext_values = {
            'effects': P.declare(self, 'effects', [], d(
                "effects of the diagnosis library extending the linear chain ([] = none), e.g. "
                "['plastic_unloading']", P.T.STRING_ARRAY)),
            'effect_params': P.declare(self, 'effect_params', [], d(
                "the effects' parameters in effect order, each effect's param_names order (SI "
                'units; checked against their bounds)', P.T.DOUBLE_ARRAY)),
            'filter_cfc': P.declare(self, 'filter_cfc', 0, d(
                'CFC class applied to the model body acceleration (0 = none; 60, 180, 600, '
                '1000)', P.T.INTEGER, low=0, high=1000)),
            'diagnosis_substeps': P.declare(self, 'diagnosis_substeps', DEFAULT_SUBSTEPS, d(
                "integrator substeps per output step for the effects' force laws",
                P.T.INTEGER, low=1, high=1000))}
        check_own('real_time_factor', self.rtf)
        check_own('run_kind', self.run_kind)

    def _on_set(self, params) -> SetParametersResult:
        """Validate a change as a whole (types and ranges: ROS has checked them already)."""
        values, ext_values = dict(self._state.values), ext_state(self._state)
        batch_values = {n: self._state.batch[:, j].tolist() for j, n in
                        enumerate(f'batch.{n}' for n in self._state.problem.names)}
        try:
            for p in params:
                value = P.plain(p.value)
                if p.name in values:
                    values[p.name] = value
                elif p.name in ext_values:
                    ext_values[p.name] = value
                elif p.name in batch_values:
                    batch_values[p.name] = value
                elif p.name in OWN:
                    check_own(p.name, value)
            self._pending = build_state(values, ext_values, batch_values, self._acd,
                                        self._state)
        except InputError as exc:
            self._pending = None
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _post_set(self, params) -> None:
        """Commit the change validated by _on_set."""
        if self._pending is not None:
            self._state, self._pending = self._pending, None
        for p in params:
            if p.name == 'real_time_factor':
                self.rtf = float(p.value)
            elif p.name == 'run_kind':
                self.run_kind = p.value
            elif p.name == 'stream_evaluations':
                self.stream_evaluations = bool(p.value)

    # -- services ----------------------------------------------------------------------------
    def _new_id(self) -> str:
        return f'{self._tag}-{next(self._ids):04d}'

    def _simulate(self, state: SimState):
        """Simulate the current set through the core.

        FitProblem.simulate of one set, or with effects or a filter the diagnosis'
        ExtendedModel.simulate of its one vector.
        """
        model = state.ext.model
        if model is None:
            return state.problem.simulate(state.x[None, :])
        return model.simulate(state.ext.vector(state.x))

    @staticmethod
    def _busy(response, waiting: int):
        response.success = False
        response.message = json.dumps({'error': f'busy: {waiting} calls already waiting (limit '
                                                f'{api.MAX_WAITING}); call again later',
                                       'busy': True})
        return response

    def _try_simulate(self, state, response):
        """Return the state's response, or None with the reason put in the Trigger response."""
        try:
            return self._simulate(state)
        except (InputError, ValueError, np.linalg.LinAlgError) as exc:
            response.success, response.message = False, json.dumps({'error': str(exc)})
            return None

    def _evaluate(self, request, response):
        run_id, state = self._new_id(), self._state
        sim = self._try_simulate(state, response)
        if sim is None:
            return response
        error = None
        if state.ext.model is None:  # the fit's objective, as the optimizer's particle mode uses
            error = float(state.problem.score(sim)[0])
        response.success = True
        response.message = json.dumps({
            'run_id': run_id, 'bench_id': self.bench_id, 'stable': bool(sim.stable[0]),
            'error': error if error is not None and math.isfinite(error) else None,
            'parameters': self._set_values(state), **state.ext.event(),
            't_s': sim.t_s.tolist(), 'body_accel_mps2': sim.body_accel_mps2[0].tolist(),
            'deformation_m': sim.deformation_m[0].tolist()})
        if self.stream_evaluations:
            self._streamer.put(self._prepare(state, run_id, 'evaluation', 0.0, sim))
        return response

    def _evaluate_batch(self, request, response):
        """Errors (m/s², null = unstable) of the batch.* sets, as `mkm fit` scores a swarm."""
        run_id, state = self._new_id(), self._state
        if state.ext.model is not None:
            response.success = False
            response.message = json.dumps({'error': 'evaluate_batch scores the linear chain: '
                                                    'set effects [] and filter_cfc 0 first'})
            return response
        if not len(state.batch):
            response.success = False
            response.message = json.dumps({'error': 'evaluate_batch: no parameter sets '
                                                    '(batch.k1 .. are empty)'})
            return response
        errors = state.problem.errors(state.batch)
        response.success = True
        response.message = json.dumps({
            'run_id': run_id, 'bench_id': self.bench_id, 'n': int(len(errors)),
            'digest': api.batch_digest(state.batch),
            'errors': [float(e) if math.isfinite(e) else None for e in errors]})
        return response

    def _run(self, request, response):
        run_id, state = self._new_id(), self._state
        sim = self._try_simulate(state, response)
        if sim is None:
            return response
        if not sim.stable[0]:
            response.success = False
            response.message = json.dumps({'error': 'the current parameters give an unstable '
                                                    'response; nothing streamed'})
            return response
        self._streamer.put(self._prepare(state, run_id, self.run_kind, self.rtf, sim))
        response.success, response.message = True, json.dumps({'run_id': run_id})
        self.get_logger().info(f'run {run_id} ({self.run_kind}, real_time_factor {self.rtf:g}) '
                               'queued')
        return response

    def _set_values(self, state: SimState) -> dict:
        """k1.., c1.. and '<effect>.<param>' values of the state's current set (SI)."""
        return dict(state.problem.parameters(state.x), **state.ext.parameters())

    def _prepare(self, state: SimState, run_id, kind, rtf, sim) -> Run:
        p = state.problem
        kc = set(p.names)
        event = {'bench_id': self.bench_id, 'run_id': run_id, 'kind': kind,
                 'parameters': self._set_values(state), **state.ext.event(),
                 'n_samples': int(sim.t_s.size), 'dt_s': p.scenario.dt_s,
                 'acd_source': p.acd.source, 'package_version': __version__,
                 'node': self.get_fully_qualified_name(), 'real_time_factor': rtf,
                 'stable': bool(sim.stable[0]), 'mass_names': api.mass_names(p.chain.n_masses),
                 'mass_labels': list(p.chain.names), 'masses_kg': list(p.chain.masses_kg),
                 'effort_unit': EFFORT_UNIT,
                 'v0_mps': p.scenario.v0_mps, 'scenario_kind': p.scenario.kind,
                 'duration_s': p.scenario.duration_s,
                 'settings': {n: v for n, v in state.values.items() if n not in kc}}
        return Run(run_id, kind, rtf, sim.t_s, np.ascontiguousarray(sim.x[0]),
                   np.ascontiguousarray(sim.v[0]), np.ascontiguousarray(sim.a[0]), event)

    def stop(self):
        self._streamer.stop()


def main(args=None):
    if (code := P.early_exit('simulator', __doc__, args)) is not None:
        return code
    # own signal handling: a stop ends the spin, then the streaming thread finishes its run
    # (end event included) while the context is still valid, then rclpy shuts down
    stop = []
    with P.ros_init('simulator', args, signal_handler_options=SignalHandlerOptions.NO):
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
