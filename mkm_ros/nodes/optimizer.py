"""Optimizer node: the PSO of `mkm fit`, with every candidate evaluated by simulator nodes.

    optimizer --ros-args --params-file config/barrier_nhtsa.yaml \
        -p simulators:="['simulator', 'simulator_2']" -p result_json:=result.json

Each candidate [k1..kE, c1..cE] is set on a simulator through its parameter service
(rcl_interfaces/SetParametersAtomically on <simulator>/set_parameters_atomically), simulated by
its EVALUATE service, and scored here with mkm_ros.fitting.problem.score against the Target
built from the same parameters (build_problem), so the result equals `mkm fit` with the same
seed. Every iteration's swarm is spread over the simulators: each takes the next waiting
candidate when it is free (set, then evaluate). A simulator that does not answer within
call_timeout_s gives its candidate back to the others and is probed until it answers again;
with none answering for max_wait_s the fit fails with one error line and exit status 1.

At the end the best parameters are set on the first simulator, which streams a final run
(kind 'final') at final_real_time_factor; RESULT (transient local) and result_json get the
JSON of `mkm fit --json` plus a 'ros' section.

With diagnose:=true the fit is then diagnosed in this process (mkm_ros.diagnosis.
run_diagnosis with the fit as its baseline, the budget of pso.*, diagnosis_substeps; its
thousands of candidate evaluations use the core's batch simulation, not the graph), the
verdict is logged, and the first simulator streams two more runs at final_real_time_factor:
kind 'baseline' (the fitted k and c, linear chain) and kind 'extended' (the diagnosis'
extended model: its k, c and identified effects through the simulator's effects /
effect_params; with none identified, the linear reference it judged the effects against).
Both stream unfiltered (simulator filter_cfc 0): the objective filters the model like the data
channel, so they are the responses the diagnosis scored, and `mkm compare` on the recording
shows before and after on the same footing. The simulator is then left with the
fitted k and c and no effects. RESULT carries the diagnosis JSON (`mkm diagnose --json`) under
'diagnosis', with a 'ros' section naming the runs and their errors; diagnosis_json gets the same
JSON, diagnosis_report (a folder, created if missing) the Markdown report and its plots.
A simulator must simulate the plain chain for the fit (effects [], filter_cfc 0): one that
does not is refused with one error line.
"""
from __future__ import annotations

import json
import math
import time
from collections import deque
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import rclpy
from rcl_interfaces.msg import (FloatingPointRange, Parameter, ParameterDescriptor,
                                ParameterType, ParameterValue)
from rcl_interfaces.srv import GetParameters, SetParametersAtomically
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

from mkm_ros import diagnosis as fx
from mkm_ros.config import SCHEMA, load_settings
from mkm_ros.data.load import input_files, load_acd
from mkm_ros.diagnosis import DEFAULT_SUBSTEPS, DiagnosisResult, run_diagnosis
from mkm_ros.errors import InputError
from mkm_ros.fitting.fit import FitResult, evaluate
from mkm_ros.fitting.problem import build_problem, score
from mkm_ros.fitting.pso import Swarm
from mkm_ros.nodes import interface as api
from mkm_ros.nodes.simulator import schema_names
from mkm_ros.reporting.diagnosis import summary_lines, write_report
from mkm_ros.reporting.output import check_output, write_json
from mkm_ros.reporting.summary import fit_summary_lines

PROBE_PERIOD_S = 0.5   # how often a silent simulator is asked whether it is back
RESULT_GRACE_S = 0.3   # time RESULT has to reach subscribers before the node exits
MAX_RETRIES = 5        # times one candidate may be handed to another simulator
LINEAR = {'effects': [], 'filter_cfc': 0}  # simulator parameters of the plain chain (the fit's)
SAME_RUN_REL = 1e-6  # a streamed diagnosis run whose error differs more is warned about


class FitFailed(Exception):
    """The fit cannot go on (no simulator, mismatched simulator); one-line message."""


@dataclass
class Response:
    """A simulator's EVALUATE reply as arrays, shaped like SimResult for fitting.evaluate."""

    t_s: np.ndarray
    body_accel_mps2: np.ndarray  # (1, T) m/s²
    deformation_m: np.ndarray    # (1, T) m
    stable: np.ndarray           # (1,)
    parameters: dict
    run_id: str

    @classmethod
    def from_json(cls, text: str) -> 'Response':
        d = json.loads(text)
        return cls(np.asarray(d['t_s'], float), np.asarray([d['body_accel_mps2']], float),
                   np.asarray([d['deformation_m']], float), np.asarray([bool(d['stable'])]),
                   dict(d['parameters']), str(d['run_id']))


def double_params(values: dict) -> list[Parameter]:
    return [Parameter(name=n, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                   double_value=float(v)))
            for n, v in values.items()]


def param(name: str, value) -> Parameter:
    """A Parameter message of a str, int, float or list of numbers (DOUBLE_ARRAY)."""
    T = ParameterType
    if isinstance(value, str):
        v = ParameterValue(type=T.PARAMETER_STRING, string_value=value)
    elif isinstance(value, int):
        v = ParameterValue(type=T.PARAMETER_INTEGER, integer_value=value)
    elif isinstance(value, float):
        v = ParameterValue(type=T.PARAMETER_DOUBLE, double_value=value)
    else:
        v = ParameterValue(type=T.PARAMETER_DOUBLE_ARRAY,
                           double_array_value=[float(x) for x in value])
    return Parameter(name=name, value=v)


def names_param(name: str, values) -> Parameter:
    """A STRING_ARRAY Parameter message ([] included)."""
    return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_STRING_ARRAY,
                                                     string_array_value=list(values)))


class Remote:
    """One simulator as the optimizer sees it: its clients and where its current call is.

    state: 'unknown' (not checked yet, or silent: probed every PROBE_PERIOD_S), 'idle', 'busy'.
    """

    def __init__(self, node: Node, name: str):
        self.name = name
        base = name.rstrip('/')
        self.set = node.create_client(SetParametersAtomically, f'{base}/set_parameters_atomically')
        self.get = node.create_client(GetParameters, f'{base}/get_parameters')
        self.evaluate = node.create_client(Trigger, f'{base}/{api.EVALUATE[2:]}')
        self.run = node.create_client(Trigger, f'{base}/{api.RUN[2:]}')
        self.event_topic = f'{base}/{api.RUN_EVENT[2:]}'
        self.state, self.seen = 'unknown', False
        self.job = self.phase = self.future = self.client = None
        self.deadline = self.next_probe = 0.0
        self.grid_checked = False
        self.evaluations = self.timeouts = 0

    def send(self, client, request, phase: str, timeout_s: float):
        self.client, self.phase = client, phase
        self.future = client.call_async(request)
        self.deadline = time.monotonic() + timeout_s

    def drop_call(self):
        if self.future is not None and not self.future.done():
            self.client.remove_pending_request(self.future)
            self.future.cancel()
        self.future = self.client = self.phase = None


class Optimizer(Node):

    def __init__(self):
        super().__init__('optimizer')
        values = api.declare_schema(self, list(SCHEMA))
        self.sim_names = list(self._own('simulators', ['simulator'], 'simulator nodes to '
                                        'evaluate candidates on (names, optionally with '
                                        'namespace); the first streams the final run'))
        self.call_timeout_s = self._own('call_timeout_s', 5.0, 'a simulator call not answered '
                                        'within this is given to another simulator [s]', 0.01)
        self.max_wait_s = self._own('max_wait_s', 30.0, 'longest wait for any simulator to '
                                    'answer (start-up and after failures) before giving up [s]',
                                    0.0)
        self.result_json = self._own('result_json', '', 'write the result JSON here (empty = '
                                     'no file)')
        self.final_run = self._own('final_run', True, "stream a final run (kind 'final') of the "
                                   'best parameters on the first simulator')
        self.final_rtf = self._own('final_real_time_factor', 1.0, 'real_time_factor of the '
                                   'final run (1.0 = live 1 kHz stream, 0 = as fast as '
                                   'possible)', 0.0)
        self.progress_wait_s = self._own('progress_wait_s', 0.0, 'before the fit, wait up to '
                                         'this long for a subscriber of progress (a logger), so '
                                         'none of its messages is lost [s]', 0.0)
        self.diagnose = self._own('diagnose', False, 'after the fit, diagnose its residual '
                                  "(as mkm diagnose) and stream kind 'baseline' and 'extended' "
                                  'runs of the result on the first simulator')
        self.diagnosis_substeps = self._own('diagnosis_substeps', DEFAULT_SUBSTEPS,
                                            "integrator substeps per output step for the "
                                            "effects' force laws (diagnosis and its runs)")
        self.diagnosis_json = self._own('diagnosis_json', '', 'write the diagnosis JSON here '
                                        '(empty = no file)')
        self.diagnosis_report = self._own('diagnosis_report', '', 'write diagnosis.md and its '
                                          'PNG plots into this folder, created if missing '
                                          '(empty = no report)')
        if not self.sim_names or any(not n.strip('/') for n in self.sim_names):
            raise InputError(f'simulators: need one or more node names (got {self.sim_names})')
        self.inputs = [('acd', f) for f in input_files(values['acd'] or None)]
        if self.result_json:
            check_output(self.result_json, self.inputs, 'result_json')
        self._check_diagnosis_outputs()
        self.settings = load_settings(None, values)
        self.problem = build_problem(self.settings, load_acd(values['acd'] or None))
        self.shared = {n: values[n] for n in schema_names()}  # must match on every simulator
        self.remotes = [Remote(self, n) for n in self.sim_names]
        self.progress_pub = self.create_publisher(String, api.PROGRESS, api.PROGRESS_QOS)
        self.best_pub = self.create_publisher(Float64, api.BEST_ERROR, api.PROGRESS_QOS)
        self.result_pub = self.create_publisher(String, api.RESULT, api.RESULT_QOS)
        self.loop = SingleThreadedExecutor(context=self.context)
        self.loop.add_node(self)
        self.evaluations = 0
        self.retries: dict[int, int] = {}
        self._all_silent_since = time.monotonic()
        for note in self.problem.notes:
            self.get_logger().info(note)

    def _own(self, name, default, description, low=None):
        desc = ParameterDescriptor(description=description, read_only=True)
        if low is not None:
            desc.floating_point_range = [FloatingPointRange(from_value=low, to_value=1.0e6)]
        return self.declare_parameter(name, default, desc).value

    def _check_diagnosis_outputs(self):
        """Fail before the fit when a diagnosis output cannot be written."""
        if not self.diagnose:
            return
        if self.diagnosis_substeps < 1:
            raise InputError(f'diagnosis_substeps: must be >= 1 (got {self.diagnosis_substeps})')
        if self.diagnosis_json:
            check_output(self.diagnosis_json, self.inputs, 'diagnosis_json')
        if self.diagnosis_report:
            folder = Path(self.diagnosis_report)
            try:
                folder.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise InputError(f'diagnosis_report: cannot create {folder} '
                                 f'({exc.strerror})') from None

    # -- the event loop ----------------------------------------------------------------------
    def _spin(self):
        self.loop.spin_once(timeout_sec=0.002)

    def _check_alive(self, now: float):
        if any(r.state != 'unknown' for r in self.remotes):
            self._all_silent_since = now
        elif now - self._all_silent_since > self.max_wait_s:
            names = ', '.join(r.name for r in self.remotes)
            raise FitFailed(f'no simulator answered for max_wait_s={self.max_wait_s:g} s '
                            f'({names}): are they running, with the same ROS_DOMAIN_ID?')

    def _probe(self, r: Remote, now: float):
        """Ask a silent simulator for its parameters; an answer brings it (back) into service."""
        if r.future is None:
            if now >= r.next_probe and r.get.service_is_ready():
                r.send(r.get, GetParameters.Request(names=list(self.shared) + list(LINEAR)),
                       'get_parameters', self.call_timeout_s)
            return
        if r.future.done():
            reply = r.future.result()
            r.future = None
            self._compare(r, reply)
            r.state = 'idle'
            self.get_logger().info(f"simulator '{r.name}' {'answers again' if r.seen else 'ready'}")
            r.seen = True
        elif now > r.deadline:
            r.drop_call()
            r.next_probe = now + PROBE_PERIOD_S

    def _compare(self, r: Remote, reply):
        """The simulator must have the model/scenario/objective parameters this fit scores, and
        simulate the plain chain (no effects, no filter)."""
        for name, value in zip(list(self.shared) + list(LINEAR), reply.values):
            if name in LINEAR:  # unset (a simulator without the parameter): the plain chain
                theirs = api.plain_value(parameter_value_to_python(value), LINEAR[name])
                if theirs != LINEAR[name]:
                    raise FitFailed(f"simulator '{r.name}': {name} is {theirs!r}; the fit needs "
                                    f'the linear chain there ({name}:={LINEAR[name]!r})')
                continue
            theirs = api.plain_value(parameter_value_to_python(value), SCHEMA[name].default)
            if theirs != self.shared[name]:
                raise FitFailed(f"simulator '{r.name}': {name} is {theirs!r} there but "
                                f'{self.shared[name]!r} here; start both with the same params file')

    def _went_silent(self, r: Remote, pending: deque, why: str):
        job = r.job
        r.drop_call()
        r.state, r.job, r.next_probe = 'unknown', None, time.monotonic() + PROBE_PERIOD_S
        r.timeouts += 1
        if job is not None:
            self.retries[job] = self.retries.get(job, 0) + 1
            if self.retries[job] > MAX_RETRIES:
                raise FitFailed(f'candidate {job} failed on {MAX_RETRIES} simulator calls in a row')
            pending.appendleft(job)
        others = [o.name for o in self.remotes if o.state != 'unknown']
        where = f"moved to {', '.join(others)}" if others else \
            f'waiting up to max_wait_s={self.max_wait_s:g} s for a simulator to answer'
        self.get_logger().warning(f"simulator '{r.name}' {why}; candidate {job} {where}")

    def _step(self, r: Remote, X: np.ndarray, pending: deque, errors: np.ndarray,
              now: float) -> int:
        """Advance one simulator's set -> evaluate sequence; returns candidates finished (0/1)."""
        if r.state == 'unknown':
            self._probe(r, now)
            return 0
        if r.state == 'idle':
            if not pending:
                return 0
            r.job, r.state = pending.popleft(), 'busy'
            r.send(r.set, SetParametersAtomically.Request(
                parameters=double_params(self.problem.parameters(X[r.job]))),
                'set_parameters_atomically',
                self.call_timeout_s)
            return 0
        if not r.future.done():
            if now > r.deadline:
                self._went_silent(r, pending, f'did not answer {r.phase} within '
                                  f'call_timeout_s={self.call_timeout_s:g} s')
            return 0
        reply, job = r.future.result(), r.job
        if r.phase == 'set_parameters_atomically':
            if reply.result.successful:
                r.send(r.evaluate, Trigger.Request(), 'evaluate', self.call_timeout_s)
                return 0
            errors[job] = math.inf
            self.get_logger().warning(f"simulator '{r.name}' rejected candidate {job} "
                                      f'({reply.result.reason}): counted as infinite error')
        else:
            errors[job] = self._score(r, reply, X[job], pending)
            if errors[job] != errors[job]:  # nan: to be retried, already queued again
                r.future, r.state, r.job = None, 'idle', None
                return 0
            r.evaluations += 1
            self.evaluations += 1
        r.future, r.state, r.job = None, 'idle', None
        return 1

    def _score(self, r: Remote, reply, x: np.ndarray, pending: deque) -> float:
        if not reply.success:
            self.get_logger().warning(f"simulator '{r.name}' could not evaluate candidate "
                                      f'{r.job} ({reply.message}): counted as infinite error')
            return math.inf
        try:
            resp = Response.from_json(reply.message)
        except (ValueError, KeyError, TypeError) as exc:
            self.get_logger().warning(f"simulator '{r.name}' sent an unreadable EVALUATE reply "
                                      f'for candidate {r.job} ({exc}): counted as infinite error')
            return math.inf
        if resp.parameters != self.problem.parameters(x):
            # someone else changed the parameters between our set and evaluate: do it again
            self.get_logger().warning(f"simulator '{r.name}' evaluated other parameters than "
                                      f'candidate {r.job} (changed by another client?); retrying')
            self.retries[r.job] = self.retries.get(r.job, 0) + 1
            if self.retries[r.job] > MAX_RETRIES:
                raise FitFailed(f"simulator '{r.name}': parameters keep changing under the fit")
            pending.appendleft(r.job)
            return math.nan
        if not r.grid_checked:
            tg = self.problem.target.t_s
            if resp.t_s.shape != tg.shape or not np.allclose(resp.t_s, tg, rtol=0, atol=1e-12):
                raise FitFailed(f"simulator '{r.name}': output grid of {resp.t_s.size} samples "
                                f'differs from the fit target ({tg.size}); same params file?')
            r.grid_checked = True
        return float(score(resp.body_accel_mps2, resp.deformation_m, resp.stable,
                           self.problem.target, self.problem.deformation_weight)[0])

    def evaluate_swarm(self, X: np.ndarray) -> np.ndarray:
        """Errors (m/s²) of candidates X (P, 2E), spread over the simulators."""
        pending = deque(range(len(X)))
        errors = np.full(len(X), math.nan)
        self.retries = {}  # per candidate of this swarm
        left = len(X)
        while left:
            now = time.monotonic()
            for r in self.remotes:
                left -= self._step(r, X, pending, errors, now)
            self._check_alive(now)
            if left:
                self._spin()
        return errors

    def wait_ready(self):
        """Wait up to max_wait_s for every simulator; start with those that answered."""
        end = time.monotonic() + self.max_wait_s
        while any(r.state == 'unknown' for r in self.remotes) and time.monotonic() < end:
            for r in self.remotes:
                if r.state == 'unknown':
                    self._probe(r, time.monotonic())
            self._spin()
        end = time.monotonic() + self.progress_wait_s
        while self.progress_pub.get_subscription_count() == 0 and time.monotonic() < end:
            self._spin()
        silent = [r.name for r in self.remotes if r.state == 'unknown']
        if len(silent) == len(self.remotes):
            raise FitFailed(f"no simulator answered within max_wait_s={self.max_wait_s:g} s "
                            f"({', '.join(silent)}): are they running, with the same "
                            'ROS_DOMAIN_ID?')
        if silent:
            self.get_logger().warning(f"simulator(s) {', '.join(silent)} silent after "
                                      f'{self.max_wait_s:g} s; fitting without them for now')

    # -- the fit -----------------------------------------------------------------------------
    def fit(self) -> tuple[FitResult, dict]:
        p = self.problem
        self.wait_ready()
        swarm = Swarm(p.lower, p.upper, p.pso, names=p.names)
        self.get_logger().info(f'PSO {p.pso.particles} particles x {p.pso.iterations} '
                               f"iterations on {', '.join(self.sim_names)}")
        start = time.perf_counter()
        while not swarm.done:
            swarm.tell(self.evaluate_swarm(swarm.ask()))
            self._progress(swarm)
        wall = time.perf_counter() - start
        self.get_logger().info(
            f'fit done in {wall:.2f} s, {wall / max(self.evaluations, 1) * 1e3:.2f} ms per '
            'evaluation; evaluations ' + ', '.join(
                f'{r.name} {r.evaluations}' + (f' ({r.timeouts} timeouts)' if r.timeouts else '')
                for r in self.remotes))
        result = swarm.result()
        if not result.success:
            raise FitFailed('no candidate gave a finite error (all unstable or rejected)')
        final = self._finish(p.parameters(result.x))
        metrics = evaluate(p, final['response'])
        on_bound = [str(n) for n in result.on_bound]
        for name in on_bound:
            self.get_logger().warning(f'{name} ended on its search bound '
                                      f'({p.parameters(result.x)[name]:.6g}); widen bounds or '
                                      'treat it as not identified by the data')
        fr = FitResult(float(result.fun), p.parameters(result.x), result, metrics, wall,
                       final['response'], on_bound, list(p.notes))
        ros = {'simulators': self.sim_names,
               'evaluations': {r.name: r.evaluations for r in self.remotes},
               'timeouts': {r.name: r.timeouts for r in self.remotes},
               'time_per_evaluation_s': wall / max(self.evaluations, 1),
               'final_simulator': final['simulator'], 'final_run_id': final['run_id']}
        return fr, ros

    def _progress(self, swarm: Swarm):
        it, p = swarm.iteration, self.problem
        body = {'iteration': it, 'iterations': p.pso.iterations, 'best_error': swarm.best_fun,
                'best_parameters': p.parameters(swarm.best_x), 'evaluations': self.evaluations}
        self.progress_pub.publish(String(data=json.dumps(body)))
        self.best_pub.publish(Float64(data=swarm.best_fun))
        if it % 10 == 0 or it == p.pso.iterations:
            self.get_logger().info(f'iteration {it}/{p.pso.iterations}: best error '
                                   f'{swarm.best_fun:.4f} m/s² ({self.evaluations} evaluations)')

    def _call(self, r: Remote, client, request, what: str):
        """One call outside the swarm loop; waits up to max_wait_s for the simulator."""
        end = time.monotonic() + max(self.max_wait_s, self.call_timeout_s)
        future = client.call_async(request)
        while not future.done():
            if time.monotonic() > end:
                client.remove_pending_request(future)
                raise FitFailed(f"simulator '{r.name}' did not answer {what} within "
                                f'{max(self.max_wait_s, self.call_timeout_s):g} s')
            self._spin()
        return future.result()

    def _first_live(self, what: str) -> Remote:
        live = [r for r in self.remotes if r.state != 'unknown']
        if not live:
            raise FitFailed(f'no simulator left to run the {what}')
        r = live[0]
        if r is not self.remotes[0]:
            self.get_logger().warning(f"first simulator '{self.remotes[0].name}' is silent; "
                                      f"{what} on '{r.name}'")
        return r

    def _finish(self, best: dict) -> dict:
        """Best parameters on the first answering simulator: evaluate, then the final run."""
        r = self._first_live('final run')
        extra = [param('run_kind', 'final'), param('real_time_factor', float(self.final_rtf))]
        response = self._set_and_evaluate(r, double_params(best) + extra, 'the best parameters')
        out = {'simulator': r.name, 'response': response, 'run_id': None}
        if self.final_run:
            out['run_id'] = self._stream_run(r, response.t_s, 'final')
        return out

    def _set_and_evaluate(self, r: Remote, parameters: list, what: str) -> 'Response':
        """Set ``parameters`` on r atomically, then evaluate them there; FitFailed if refused."""
        reply = self._call(r, r.set, SetParametersAtomically.Request(parameters=parameters),
                           'set_parameters_atomically')
        if not reply.result.successful:
            raise FitFailed(f"simulator '{r.name}' rejected {what} ({reply.result.reason})")
        reply = self._call(r, r.evaluate, Trigger.Request(), 'evaluate')
        if not reply.success:
            raise FitFailed(f"simulator '{r.name}' could not evaluate {what} ({reply.message})")
        return Response.from_json(reply.message)

    def _stream_run(self, r: Remote, t_s: np.ndarray, kind: str) -> str:
        """RUN on r (its run_kind already set to kind); returns the run_id once it has ended."""
        ended = []
        sub = self.create_subscription(String, r.event_topic, lambda m: ended.append(m.data),
                                       api.EVENT_QOS)
        reply = self._call(r, r.run, Trigger.Request(), 'run')
        if not reply.success:
            raise FitFailed(f"simulator '{r.name}' refused the {kind} run ({reply.message})")
        run_id = json.loads(reply.message)['run_id']
        self.get_logger().info(f"{kind} run {run_id} on '{r.name}' (real_time_factor "
                               f'{self.final_rtf:g})')
        span = float(t_s[-1] - t_s[0]) / self.final_rtf if self.final_rtf > 0 else 0.0
        end = time.monotonic() + span + max(self.max_wait_s, self.call_timeout_s)
        while True:
            events = [json.loads(e) for e in ended]
            if any(e.get('run_id') == run_id and e.get('event') == 'end' for e in events):
                break
            if time.monotonic() > end:
                raise FitFailed(f"simulator '{r.name}': no end event of {kind} run {run_id} "
                                f'on {r.event_topic}')
            self._spin()
        self.destroy_subscription(sub)
        return run_id

    # -- the diagnosis -----------------------------------------------------------------------
    def diagnosis(self, result: FitResult) -> tuple[DiagnosisResult, dict]:
        """Diagnose the fit in-process, stream its before/after runs; (result, its JSON)."""
        p = self.problem
        # the core's response of the fitted parameters (the graph's reply has no mass states)
        baseline = replace(result, response=p.simulate(p.vector(result.parameters)[None, :]))
        stages = []

        def progress(stage, it, total):
            if stage not in stages:
                stages.append(stage)
                self.get_logger().info(f'diagnosis: {stage} ({total} iterations)')

        self.get_logger().info(f'diagnosing the fit residual ({p.pso.particles} particles x '
                               f'{p.pso.iterations} iterations per fit, '
                               f'{self.diagnosis_substeps} substeps)')
        diag = run_diagnosis(p, baseline=baseline, substeps=self.diagnosis_substeps,
                             progress=progress)
        for line in summary_lines(diag):
            self.get_logger().info(line)
        if self.diagnosis_report:
            for f in write_report(diag, self.diagnosis_report):
                self.get_logger().info(f'wrote {f}')
        cfc = 0  # the objective filters the model like the data: stream unfiltered runs
        r = self._first_live('diagnosis runs')
        n_base = 2 * p.chain.n_elements
        ext_x = diag.extended_x
        runs = {'baseline': self._diagnosis_run(r, 'baseline', diag.baseline_x, (), [], cfc),
                'extended': self._diagnosis_run(r, 'extended', ext_x[:n_base],
                                                tuple(e.name for e in diag.effects),
                                                ext_x[n_base:], cfc)}
        body = diag.to_json()
        want = body['extended']['error']
        got = runs['extended']['error']
        if abs(got - want) > SAME_RUN_REL * abs(want):
            self.get_logger().warning(f"the streamed extended run's error {got:.6g} m/s² differs "
                                      f"from the diagnosis' {want:.6g} m/s²")
        # leave the simulator as after the fit: fitted k and c, the plain chain
        reply = self._call(r, r.set, SetParametersAtomically.Request(parameters=double_params(
            result.parameters) + [names_param('effects', []), param('effect_params', []),
                                  param('filter_cfc', 0), param('run_kind', 'final')]),
            'set_parameters_atomically')
        if not reply.result.successful:
            self.get_logger().warning(f"simulator '{r.name}' kept the extended model "
                                      f'({reply.result.reason})')
        filtered = f'CFC {cfc} filtered' if cfc else 'unfiltered'
        streamed = runs['baseline']['error']
        body['ros'] = {
            'simulator': r.name, 'filter_cfc': cfc, 'substeps': self.diagnosis_substeps,
            'runs': runs,
            'errors_note': (
                (f"baseline.error is the fit's (as `mkm fit`: unfiltered model); the streamed "
                 f'baseline run (same k and c, {filtered}) has runs.baseline.error = '
                 f'{streamed:.6g} m/s². ' if cfc else
                 "all model responses are unfiltered: runs.baseline.error is baseline.error "
                 "(the fit's). ") +
                f'linear_reference.error, extended.error and runs.*.error are {filtered} model '
                'responses against the data; runs.baseline -> runs.extended is the before/after '
                'that `mkm compare` reads from the recording, while the diagnosis judges the '
                'effects against linear_reference (the linear chain refitted with the '
                "candidates' budget)")}
        return diag, body

    def _diagnosis_run(self, r: Remote, kind: str, kc: np.ndarray, effects: tuple,
                       effect_params, cfc: int) -> dict:
        """Set k, c, effects and filter on r, evaluate (for the error), stream a run of kind."""
        p = self.problem
        values = p.parameters(kc)
        extra = [names_param('effects', effects),
                 param('effect_params', [float(v) for v in effect_params]),
                 param('filter_cfc', int(cfc)),
                 param('diagnosis_substeps', int(self.diagnosis_substeps)),
                 param('run_kind', kind), param('real_time_factor', float(self.final_rtf))]
        response = self._set_and_evaluate(r, double_params(values) + extra, f'the {kind} run')
        names = [f'{e}.{n}' for e in effects for n in fx.get(e).param_names]
        if response.parameters != dict(values, **dict(zip(names, map(float, effect_params)))):
            raise FitFailed(f"simulator '{r.name}' evaluated other parameters than the {kind} "
                            'run (changed by another client?)')
        metrics = evaluate(p, response)
        run_id = self._stream_run(r, response.t_s, kind)
        return {'run_id': run_id, 'effects': list(effects),
                'effect_params': [float(v) for v in effect_params], 'filter_cfc': int(cfc),
                'parameters': response.parameters, 'error': metrics['error'],
                'metrics': metrics}

    def publish_result(self, body: dict):
        self.result_pub.publish(String(data=json.dumps(body)))
        # stay a moment for reliable retransmission; Fast DDS acknowledges only with its
        # heartbeat (seconds), so waiting for all acks would hold every run for that long
        end = time.monotonic() + RESULT_GRACE_S
        while (time.monotonic() < end
               and not self.result_pub.wait_for_all_acked(Duration(seconds=0))):
            self._spin()


def main(args=None):
    log = rclpy.logging.get_logger('optimizer')
    try:
        with rclpy.init(args=args):
            node = None
            try:
                node = Optimizer()
                result, ros = node.fit()
                body = dict(result.to_json(node.problem), ros=ros)
                if node.diagnose:
                    _, body['diagnosis'] = node.diagnosis(result)
                if node.result_json:
                    write_json(node.result_json, body, node.inputs, 'result_json')
                if node.diagnose and node.diagnosis_json:
                    write_json(node.diagnosis_json, body['diagnosis'], node.inputs,
                               'diagnosis_json')
                node.publish_result(body)
                print('\n'.join(fit_summary_lines(node.problem, result)))
                for path in (node.result_json, node.diagnose and node.diagnosis_json):
                    if path:
                        log.info(f'wrote {path}')
            except (InputError, ParameterException, FitFailed) as exc:
                log.error(str(exc))
                return 1
            finally:
                if node is not None:
                    node.destroy_node()
    except (KeyboardInterrupt, ExternalShutdownException):
        log.error('interrupted')
        return 130
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
