"""Optimizer node: the PSO of `mkm fit`, with every candidate evaluated by simulator nodes.

    optimizer --ros-args --params-file config/barrier_nhtsa.yaml \
        -p simulators:="['simulator', 'simulator_2']" -p result_json:=result.json

Each iteration's swarm is evaluated on the simulators (remotes.py): in ``swarm`` mode (default)
one SetParametersAtomically of the batch.* array parameters and one EVALUATE_BATCH per
simulator and iteration, in ``particle`` mode one set and one EVALUATE per candidate. Both are
scored by the simulator with the objective of `mkm fit` on the problem built from the same
parameters (build_problem). The swarm's result is then polished in this process as `mkm fit`
polishes it (fitting.fit.polish_result, identify_fit), so both figures (PSO, polished) equal
`mkm fit` with the same seed, bit for bit.

Every parameter is read-only: a fit reads them once, so none may change (and lie) mid-fit. The
optimizer uses only the simulators named in ``simulators``, of its own ``bench_id``; with
``logger`` set it waits until that node subscribes to every topic it will record before it
publishes anything (nothing lost).

At the end the best parameters are set on the first simulator, which streams a final run
(kind 'final') at final_real_time_factor; RESULT (transient local) and result_json get the
JSON of `mkm fit --json` plus a 'ros' section. With diagnose:=true the fit is then diagnosed
(optimizer_diagnosis.py).
"""
from __future__ import annotations

import json
import time

import rclpy
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

from mkm_ros.config import SCHEMA, load_settings
from mkm_ros.data.load import input_files, load_acd
from mkm_ros.diagnosis import DEFAULT_SUBSTEPS, check_substeps
from mkm_ros.errors import InputError
from mkm_ros.fitting.fit import FitResult, evaluate, identify_fit, polish_result
from mkm_ros.fitting.problem import build_problem
from mkm_ros.fitting.pso import Swarm
from mkm_ros.nodes import interface as api
from mkm_ros.nodes import params as P
from mkm_ros.nodes.interface import RCLError
from mkm_ros.nodes.optimizer_diagnosis import diagnose
from mkm_ros.nodes.remotes import (MODES, Evaluator, FitFailed, Remote, Response, check_same,
                                   doubles)
from mkm_ros.nodes.simulator import schema_names
from mkm_ros.reporting.output import check_output, write_json
from mkm_ros.reporting.summary import fit_summary_lines


RESULT_GRACE_S = 0.3   # time RESULT has to reach subscribers before the node exits
DISCOVERY_SETTLE_S = 1.0  # after the simulators answered: discovery of the rest of the graph


def node_fqn(name: str, namespace: str) -> str:
    """Resolve a node name against a namespace ('/ns/logger')."""
    if name.startswith('/'):
        return name
    return namespace.rstrip('/') + '/' + name


class Optimizer(Node):
    """The optimizer node: see the module docstring."""

    def __init__(self):
        super().__init__('optimizer')
        values = P.declare_schema(self, list(SCHEMA), read_only=set(SCHEMA))
        self._declare_own()
        if not self.sim_names or any(not n.strip('/') for n in self.sim_names):
            raise InputError(f'simulators: need one or more node names (got {self.sim_names})')
        if self.mode not in MODES:
            raise InputError(f"mode: must be one of {', '.join(MODES)} (got {self.mode!r})")
        self.inputs = [('acd', f) for f in input_files(values['acd'] or None)]
        self._check_diagnosis_outputs()
        self.settings = load_settings(None, values)
        self.problem = build_problem(self.settings, load_acd(values['acd'] or None))
        if self.diagnose:  # before the fit: a diagnosis it could not run is known now
            check_substeps(self.problem, self.diagnosis_substeps, 'diagnosis_substeps')
        shared = {n: values[n] for n in schema_names()}  # must match on every simulator
        self.loop = SingleThreadedExecutor(context=self.context)
        self.loop.add_node(self)
        self.evaluator = Evaluator(self, self.problem, self.sim_names, self.mode, shared,
                                   self.bench_id, self.call_timeout_s, self.max_wait_s)
        self.remotes = self.evaluator.remotes
        self.progress_pub = self.create_publisher(String, api.PROGRESS, api.PROGRESS_QOS)
        self.best_pub = self.create_publisher(Float64, api.BEST_ERROR, api.PROGRESS_QOS)
        self.result_pub = self.create_publisher(String, api.RESULT, api.RESULT_QOS)
        for note in self.problem.notes:
            self.get_logger().info(note)

    def _declare_own(self):
        def own(name, default, description, ptype, low=None):
            return P.declare(self, name, default, P.descriptor(
                description, ptype, read_only=True, low=low, high=1.0e6 if low is not None
                else None))
        T = P.T
        self.sim_names = own('simulators', ['simulator'], 'simulator nodes to evaluate '
                             'candidates on (names, optionally with namespace); the first '
                             'streams the final run', T.STRING_ARRAY)
        self.mode = own('mode', 'swarm', "'swarm': one batch call per simulator and iteration; "
                        "'particle': one set and evaluate per candidate", T.STRING)
        self.call_timeout_s = own('call_timeout_s', 5.0, 'a simulator call not answered within '
                                  'this is given to another simulator [s]', T.DOUBLE, 0.01)
        self.max_wait_s = own('max_wait_s', 30.0, 'longest wait for any simulator (and the '
                              'logger) to answer before giving up [s]', T.DOUBLE, 0.0)
        self.result_json = own('result_json', '', 'write the result JSON here (empty = no '
                               'file)', T.STRING)
        self.final_run = own('final_run', True, "stream a final run (kind 'final') of the best "
                             'parameters on the first simulator', T.BOOL)
        self.final_rtf = own('final_real_time_factor', 1.0, 'real_time_factor of the final run '
                             '(1.0 = live 1 kHz stream, 0 = as fast as possible)', T.DOUBLE, 0.0)
        self.logger_name = own('logger', '', "node name of the logger recording this bench "
                               "('' = none): wait until it subscribes to every topic it "
                               'records before publishing', T.STRING)
        self.bench_id = api.check_bench_id(own('bench_id', '', "this bench's id ('' = none): "
                                               'only simulators of this id are used',
                                               T.STRING))
        self.diagnose = own('diagnose', False, 'after the fit, diagnose its residual (as mkm '
                            "diagnose) and stream kind 'baseline' and 'extended' runs of the "
                            'result on the first simulator', T.BOOL)
        self.diagnosis_substeps = own('diagnosis_substeps', DEFAULT_SUBSTEPS, 'integrator '
                                      "substeps per output step for the effects' force laws "
                                      '(diagnosis and its runs)', T.INTEGER)
        self.diagnosis_json = own('diagnosis_json', '', 'write the diagnosis JSON here (empty = '
                                  'no file)', T.STRING)
        self.diagnosis_report = own('diagnosis_report', '', 'write diagnosis.md and its PNG '
                                    'plots into this folder, created if missing (empty = no '
                                    'report)', T.STRING)

    def _check_diagnosis_outputs(self):
        """Fail before the fit when an output cannot be written."""
        if self.result_json:
            check_output(self.result_json, self.inputs, 'result_json')
        if not self.diagnose:
            return
        if self.diagnosis_json:
            check_output(self.diagnosis_json, self.inputs, 'diagnosis_json')
        if self.diagnosis_report:
            from pathlib import Path
            try:
                Path(self.diagnosis_report).mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise InputError(f'diagnosis_report: cannot create {self.diagnosis_report} '
                                 f'({exc.strerror})') from None

    # -- the event loop ----------------------------------------------------------------------
    def spin_a_little(self):
        self.loop.spin_once(timeout_sec=0.002)

    def wait(self, future, r: Remote, what: str):
        """Return the result of a call outside the swarm loop; wait up to max_wait_s."""
        limit = max(self.max_wait_s, self.call_timeout_s)
        end = time.monotonic() + limit
        while not future.done():
            if time.monotonic() > end:
                future.cancel()
                raise FitFailed(f"simulator '{r.name}' did not answer {what} within {limit:g} s")
            self.spin_a_little()
        return future.result()

    def wait_ready(self):
        """Wait up to max_wait_s for every simulator, then for the logger.

        The fit starts with the simulators that answered.
        """
        ev = self.evaluator
        end = time.monotonic() + self.max_wait_s
        while any(r.state == 'unknown' for r in self.remotes) and time.monotonic() < end:
            for r in self.remotes:
                if r.state == 'unknown':
                    ev.probe(r, time.monotonic())
            self.spin_a_little()
        end = time.monotonic() + DISCOVERY_SETTLE_S  # a twin of a simulator shows up late
        while time.monotonic() < end:
            self.spin_a_little()
        for r in self.remotes:
            ev.check_unique(r)
        silent = [r.name for r in self.remotes if r.state == 'unknown']
        if len(silent) == len(self.remotes):
            raise FitFailed(f"no simulator answered within max_wait_s={self.max_wait_s:g} s "
                            f"({', '.join(silent)}): are they running, with the same "
                            'ROS_DOMAIN_ID?')
        if silent:
            self.get_logger().warning(f"simulator(s) {', '.join(silent)} silent after "
                                      f'{self.max_wait_s:g} s; fitting without them for now')
        self.wait_for_logger()

    def wait_for_logger(self):
        """Block until the logger (when ``logger`` is set) subscribes to what it records.

        That is progress, best_error, result and the first simulator's run_event and
        mass_states (the runs it streams).
        """
        if not self.logger_name:
            return
        fqn = node_fqn(self.logger_name, self.get_namespace())
        topics = [self.progress_pub.topic_name, self.best_pub.topic_name,
                  self.result_pub.topic_name, self.remotes[0].event_topic,
                  self.remotes[0].state_topic]
        end = time.monotonic() + self.max_wait_s

        def missing():
            return [t for t in topics if not any(
                node_fqn(i.node_name, i.node_namespace) == fqn
                for i in self.get_subscriptions_info_by_topic(t))]
        own = (self.progress_pub, self.best_pub, self.result_pub)
        while (left := missing()) or any(p.get_subscription_count() == 0 for p in own):
            if time.monotonic() > end:
                what = ', '.join(left) or 'the optimizer topics'
                raise FitFailed(f"logger '{fqn}' did not subscribe to {what} within "
                                f'max_wait_s={self.max_wait_s:g} s; is it running, with the '
                                'same ROS_DOMAIN_ID?')
            self.spin_a_little()
        self.get_logger().info(f"logger '{fqn}' subscribed; publishing")

    # -- the fit -----------------------------------------------------------------------------
    def fit(self) -> tuple[FitResult, dict]:
        p, ev = self.problem, self.evaluator
        self.wait_ready()
        swarm = Swarm(p.lower, p.upper, p.pso, names=p.names)
        self.get_logger().info(f'PSO {p.pso.particles} particles x {p.pso.iterations} '
                               f"iterations on {', '.join(self.sim_names)} ({self.mode} mode)")
        start = time.perf_counter()
        while not swarm.done:
            swarm.tell(ev.evaluate_swarm(swarm.ask()))
            self._progress(swarm)
        wall = time.perf_counter() - start
        self.get_logger().info(
            f'fit done in {wall:.2f} s, {wall / max(ev.evaluations, 1) * 1e3:.3f} ms per '
            'evaluation; evaluations ' + ', '.join(
                f'{r.name} {r.evaluations}' + (f' ({r.timeouts} timeouts)' if r.timeouts else '')
                for r in self.remotes))
        result = swarm.result()
        if not result.success:
            raise FitFailed('no candidate gave a finite error (all unstable or rejected)')
        x, err, pol, ident = result.x, float(result.fun), None, None
        if p.polish.method == 'lsq':  # as `mkm fit`: least squares from the swarm's best
            pol = polish_result(p, result)
            x, err = pol.x, pol.fun
            ident = identify_fit(p, pol)
            self.get_logger().info(f'polish: {result.fun:.4f} -> {err:.4f} m/s²')
        total = time.perf_counter() - start
        best = p.simulate(x)  # the core's response, as `mkm fit` reports it
        final = self._finish(p.parameters(x), best)
        metrics = evaluate(p, best)
        on_bound = [n for n, b in zip(p.names, p.space.on_bound(x)) if b]
        for name in on_bound:
            self.get_logger().warning(f'{name} ended on its search bound '
                                      f'({p.parameters(x)[name]:.6g}); widen bounds or '
                                      'treat it as not identified by the data')
        fr = FitResult(err, p.parameters(x), result, metrics, total, best, on_bound,
                       list(p.notes), float(result.fun), p.parameters(result.x), pol, wall,
                       ident)
        ros = {'bench_id': self.bench_id, 'mode': self.mode, 'simulators': self.sim_names,
               'evaluations': {r.name: r.evaluations for r in self.remotes},
               'timeouts': {r.name: r.timeouts for r in self.remotes},
               'time_per_evaluation_s': wall / max(ev.evaluations, 1),
               'final_simulator': final['simulator'], 'final_run_id': final['run_id']}
        return fr, ros

    def _progress(self, swarm: Swarm):
        it, p = swarm.iteration, self.problem
        body = {'bench_id': self.bench_id, 'iteration': it, 'iterations': p.pso.iterations,
                'best_error': swarm.best_fun, 'best_parameters': p.parameters(swarm.best_x),
                'evaluations': self.evaluator.evaluations}
        self.progress_pub.publish(String(data=json.dumps(body)))
        self.best_pub.publish(Float64(data=swarm.best_fun))
        if it % 10 == 0 or it == p.pso.iterations:
            self.get_logger().info(f'iteration {it}/{p.pso.iterations}: best error '
                                   f'{swarm.best_fun:.4f} m/s² ({self.evaluator.evaluations} '
                                   'evaluations)')

    def first_live(self, what: str) -> Remote:
        live = [r for r in self.remotes if r.state != 'unknown']
        if not live:
            raise FitFailed(f'no simulator left to run the {what}')
        r = live[0]
        if r is not self.remotes[0]:
            self.get_logger().warning(f"first simulator '{self.remotes[0].name}' is silent; "
                                      f"{what} on '{r.name}'")
        return r

    def _finish(self, best: dict, core) -> dict:
        """Set the best parameters on the first answering simulator; evaluate; final run.

        The simulator's response must be the core's (``core``, a SimResult).
        """
        r = self.first_live('final run')
        extra = [Parameter('run_kind', Parameter.Type.STRING, 'final'),
                 Parameter('real_time_factor', Parameter.Type.DOUBLE, float(self.final_rtf))]
        response = self.set_and_evaluate(r, doubles(best) + extra, 'the best parameters')
        check_same(r, response, core, 'the best parameters', self.get_logger())
        out = {'simulator': r.name, 'response': response, 'run_id': None}
        if self.final_run:
            out['run_id'] = self.stream_run(r, response.t_s, 'final')
        return out

    def set_parameters(self, r: Remote, parameters: list, what: str):
        """Set ``parameters`` on r atomically; FitFailed if refused."""
        reply = self.wait(r.params.set_parameters_atomically(parameters), r,
                          'set_parameters_atomically')
        if not reply.result.successful:
            raise FitFailed(f"simulator '{r.name}' rejected {what} ({reply.result.reason})")

    def set_and_evaluate(self, r: Remote, parameters: list, what: str) -> Response:
        """Set ``parameters`` on r atomically, then evaluate them there; FitFailed if refused."""
        self.set_parameters(r, parameters, what)
        reply = self.wait(r.evaluate.call_async(Trigger.Request()), r, 'evaluate')
        if not reply.success:
            raise FitFailed(f"simulator '{r.name}' could not evaluate {what} ({reply.message})")
        return Response.from_json(reply.message)

    def stream_run(self, r: Remote, t_s, kind: str) -> str:
        """RUN on r (its run_kind already set to kind); returns the run_id once it has ended."""
        ended = []
        sub = self.create_subscription(String, r.event_topic, lambda m: ended.append(m.data),
                                       api.EVENT_QOS)
        reply = self.wait(r.run.call_async(Trigger.Request()), r, 'run')
        if not reply.success:
            raise FitFailed(f"simulator '{r.name}' refused the {kind} run ({reply.message})")
        run_id = json.loads(reply.message)['run_id']
        self.get_logger().info(f"{kind} run {run_id} on '{r.name}' (real_time_factor "
                               f'{self.final_rtf:g})')
        span = float(t_s[-1] - t_s[0]) / self.final_rtf if self.final_rtf > 0 else 0.0
        end = time.monotonic() + span + max(self.max_wait_s, self.call_timeout_s)
        while not any(e.get('run_id') == run_id and e.get('event') == 'end'
                      for e in map(json.loads, ended)):
            if time.monotonic() > end:
                raise FitFailed(f"simulator '{r.name}': no end event of {kind} run {run_id} "
                                f'on {r.event_topic}')
            self.spin_a_little()
        self.destroy_subscription(sub)
        return run_id

    def publish_result(self, body: dict):
        self.result_pub.publish(String(data=json.dumps(body)))
        # stay a moment for reliable retransmission; Fast DDS acknowledges only with its
        # heartbeat (seconds), so waiting for all acks would hold every run for that long
        end = time.monotonic() + RESULT_GRACE_S
        while (time.monotonic() < end
               and not self.result_pub.wait_for_all_acked(Duration(seconds=0))):
            self.spin_a_little()


def main(args=None):
    if (code := P.early_exit('optimizer', __doc__, args)) is not None:
        return code
    log = rclpy.logging.get_logger('optimizer')
    published = False
    try:
        with P.ros_init('optimizer', args):
            node = None
            try:
                node = Optimizer()
                result, ros = node.fit()
                body = dict(result.to_json(node.problem), bench_id=node.bench_id, ros=ros)
                if node.diagnose:
                    _, body['diagnosis'] = diagnose(node, result)
                if node.diagnose and node.diagnosis_json:
                    write_json(node.diagnosis_json, body['diagnosis'], node.inputs,
                               'diagnosis_json')
                if node.result_json:  # last: a result file says the run completed
                    write_json(node.result_json, body, node.inputs, 'result_json')
                node.publish_result(body)
                published = True
                print('\n'.join(fit_summary_lines(node.problem, result)))
                for path in (node.result_json, node.diagnose and node.diagnosis_json):
                    if path:
                        log.info(f'wrote {path}')
            except (InputError, ParameterException, FitFailed) as exc:
                log.error(str(exc))
                return 1
            except RCLError:
                if rclpy.ok():
                    raise
                # a signal shut the context down while the node was being built
                raise KeyboardInterrupt from None
            finally:
                if node is not None:
                    node.destroy_node()
    except (KeyboardInterrupt, ExternalShutdownException):
        # Ctrl-C (SIGINT) or a shutdown from launch: a clean stop, as every ROS 2 node ends
        log.info('interrupted after the result was published' if published else
                 'interrupted: the fit did not finish, no result published')
        return 0
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
