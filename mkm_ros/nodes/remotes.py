"""The optimizer's simulators: clients, checks, and a swarm's evaluations spread over them.

A job is a tuple of candidate indices of one swarm. In ``particle`` mode a job is one candidate:
its k and c are set with one SetParametersAtomically (rclpy's AsyncParameterClient), simulated
and scored by EVALUATE. In ``swarm`` mode a job is a chunk of
the swarm (one per simulator): its sets go in one SetParametersAtomically of the batch.* array
parameters, and one EVALUATE_BATCH returns every set's error. Both are scored on the simulator
by the objective of `mkm fit` (FitProblem.score of the simulated sets, as `mkm fit` scores its
swarm): one code path, whatever the objective weighs. A simulator that does not
answer within call_timeout_s gives its job back to the others and is probed until it answers
again; with none answering for max_wait_s the fit fails with one error line.
"""
from __future__ import annotations

import json
import math
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from std_srvs.srv import Trigger

from mkm_ros.config import SCHEMA
from mkm_ros.nodes import interface as api

PROBE_PERIOD_S = 0.5   # how often a silent simulator is asked whether it is back
MAX_RETRIES = 5        # times one job may be handed to another simulator
LINEAR = {'effects': [], 'filter_cfc': 0}  # simulator parameters of the plain chain (the fit's)
MODES = ('swarm', 'particle')


class FitFailed(Exception):
    """The fit cannot go on (no simulator, mismatched simulator); one-line message."""


@dataclass
class Response:
    """A simulator's EVALUATE reply.

    Body acceleration and deformation as arrays, the fit objective it computed (m/s², inf when
    unstable; None for an extended chain).
    """

    t_s: np.ndarray
    body_accel_mps2: np.ndarray  # (T,) m/s²
    deformation_m: np.ndarray    # (T,) m
    stable: bool
    error: float | None
    parameters: dict
    run_id: str

    @classmethod
    def from_json(cls, text: str) -> 'Response':
        d = json.loads(text)
        err = d.get('error')
        error = (math.inf if err is None else float(err)) if not d.get('effects') else None
        return cls(np.asarray(d['t_s'], float), np.asarray(d['body_accel_mps2'], float),
                   np.asarray(d['deformation_m'], float), bool(d['stable']), error,
                   dict(d['parameters']), str(d['run_id']))


def doubles(values: dict) -> list[Parameter]:
    """DOUBLE parameters {name: value}."""
    return [Parameter(n, Parameter.Type.DOUBLE, float(v)) for n, v in values.items()]


def check_same(r, response: Response, core, what: str, log) -> None:
    """Warn when a simulator's response differs from the core's SimResult ``core``."""
    if not np.array_equal(response.body_accel_mps2, core.body_accel_mps2[0]):
        log.warning(f"simulator '{r.name}': its response of {what} differs from this "
                    "process's (another version of the package there?)")


class Remote:
    """One simulator as the optimizer sees it: its clients and where its current call is.

    state: 'unknown' (not checked yet, or silent: probed every PROBE_PERIOD_S), 'idle', 'busy'.
    """

    def __init__(self, node, name: str):
        self.name = name
        base = name.rstrip('/')
        self.fqn = node.resolve_service_name(base)
        self.params = AsyncParameterClient(node, base)
        self.evaluate = node.create_client(Trigger, f'{base}/{api.EVALUATE[2:]}')
        self.evaluate_batch = node.create_client(Trigger, f'{base}/{api.EVALUATE_BATCH[2:]}')
        self.run = node.create_client(Trigger, f'{base}/{api.RUN[2:]}')
        self.event_topic = node.resolve_topic_name(f'{base}/{api.RUN_EVENT[2:]}')
        self.state_topic = node.resolve_topic_name(f'{base}/{api.MASS_STATES[2:]}')
        self.state, self.seen = 'unknown', False
        self.job = self.phase = self.future = None
        self.deadline = self.next_probe = 0.0
        self.grid_checked = False
        self.evaluations = self.timeouts = 0

    def send(self, future, phase: str, timeout_s: float):
        self.future, self.phase = future, phase
        self.deadline = time.monotonic() + timeout_s

    def drop_call(self):
        if self.future is not None and not self.future.done():
            self.future.cancel()  # also removes it from the client's pending requests
        self.future = self.phase = None


class Evaluator:
    """Spreads a swarm's candidates over the simulators (see the module docstring)."""

    def __init__(self, node, problem, names: list[str], mode: str, shared: dict,
                 bench_id: str, call_timeout_s: float, max_wait_s: float):
        self.node, self.problem, self.mode = node, problem, mode
        self.shared, self.bench_id = shared, bench_id
        self.call_timeout_s, self.max_wait_s = call_timeout_s, max_wait_s
        self.remotes = [Remote(node, n) for n in names]
        self.log = node.get_logger()
        self.evaluations = 0
        self.retries: dict[tuple, int] = {}
        self._all_silent_since = time.monotonic()

    # -- checks ------------------------------------------------------------------------------
    def check_alive(self, now: float):
        if any(r.state != 'unknown' for r in self.remotes):
            self._all_silent_since = now
        elif now - self._all_silent_since > self.max_wait_s:
            names = ', '.join(r.name for r in self.remotes)
            raise FitFailed(f'no simulator answered for max_wait_s={self.max_wait_s:g} s '
                            f'({names}): are they running, with the same ROS_DOMAIN_ID?')

    def probe(self, r: Remote, now: float):
        """Ask a silent simulator for its parameters; an answer brings it (back) into service."""
        if r.future is None:
            if now >= r.next_probe and r.params.services_are_ready():
                names = list(self.shared) + list(LINEAR) + ['bench_id']
                r.send(r.params.get_parameters(names), 'get_parameters', self.call_timeout_s)
            return
        if r.future.done():
            reply = r.future.result()
            r.future = None
            self.compare(r, reply)
            r.state = 'idle'
            self.log.info(f"simulator '{r.name}' {'answers again' if r.seen else 'ready'}")
            r.seen = True
        elif now > r.deadline:
            r.drop_call()
            r.next_probe = now + PROBE_PERIOD_S

    def check_unique(self, r: Remote):
        """Raise FitFailed when more than one node serves the simulator's name.

        The graph as discovered so far: checked again before every swarm.
        """
        servers = self.node.count_services(f'{r.fqn}/{api.EVALUATE[2:]}')
        if servers > 1:
            raise FitFailed(f"{servers} nodes answer as simulator '{r.fqn}': another bench on "
                            'this ROS domain uses the same names; give this bench its own '
                            'namespace or ROS_DOMAIN_ID')

    def compare(self, r: Remote, reply):
        """Check a simulator's parameters (FitFailed when it does not fit this fit).

        It must be this bench's, alone under its name, have the model/scenario/objective
        parameters this fit scores, and simulate the plain chain.
        """
        self.check_unique(r)
        names = list(self.shared) + list(LINEAR) + ['bench_id']
        got = {n: parameter_value_to_python(v) for n, v in zip(names, reply.values)}
        theirs = got['bench_id'] if got['bench_id'] is not None else ''
        if theirs != self.bench_id:
            raise FitFailed(f"simulator '{r.name}' belongs to bench {theirs!r}, not to this "
                            f'bench ({self.bench_id!r}); it is not used')
        for name, want in LINEAR.items():
            value = got[name] if got[name] is not None else want
            if (list(value) if isinstance(want, list) else value) != want:
                raise FitFailed(f"simulator '{r.name}': {name} is {value!r}; the fit needs the "
                                f'linear chain there ({name}:={want!r})')
        for name, mine in self.shared.items():
            value = got[name]
            if value is None:
                value = SCHEMA[name].default
            if not isinstance(value, (str, bool, int, float)):
                value = list(value)
            if value != mine:
                raise FitFailed(f"simulator '{r.name}': {name} is {value!r} there but "
                                f'{mine!r} here; start both with the same params file')

    # -- one swarm ---------------------------------------------------------------------------
    def jobs(self, n: int) -> deque:
        """Split the swarm's candidates into jobs: one per candidate, or a chunk per simulator."""
        if self.mode == 'particle':
            return deque((i,) for i in range(n))
        live = max(1, sum(r.state != 'unknown' for r in self.remotes))
        return deque(tuple(int(i) for i in c) for c in np.array_split(np.arange(n), live)
                     if len(c))

    def evaluate_swarm(self, X: np.ndarray) -> np.ndarray:
        """Errors (m/s²) of candidates X (P, 2E), spread over the simulators."""
        for r in self.remotes:
            if r.state != 'unknown':
                self.check_unique(r)
        pending = self.jobs(len(X))
        errors = np.full(len(X), math.nan)
        self.retries = {}
        left = len(pending)
        while left:
            now = time.monotonic()
            for r in self.remotes:
                left -= self._step(r, X, pending, errors, now)
            self.check_alive(now)
            if left:
                self.node.spin_a_little()
        return errors

    def _went_silent(self, r: Remote, pending: deque, why: str):
        job = r.job
        r.drop_call()
        r.state, r.job, r.next_probe = 'unknown', None, time.monotonic() + PROBE_PERIOD_S
        r.timeouts += 1
        if job is not None:
            self._retry(job, pending)
        others = [o.name for o in self.remotes if o.state != 'unknown']
        where = f"moved to {', '.join(others)}" if others else \
            f'waiting up to max_wait_s={self.max_wait_s:g} s for a simulator to answer'
        self.log.warning(f"simulator '{r.name}' {why}; candidates {list(job or ())} {where}")

    def _retry(self, job: tuple, pending: deque):
        self.retries[job] = self.retries.get(job, 0) + 1
        if self.retries[job] > MAX_RETRIES:
            raise FitFailed(f'candidates {list(job)} failed on {MAX_RETRIES} simulator calls '
                            'in a row')
        pending.appendleft(job)

    def _set_request(self, r: Remote, X: np.ndarray, job: tuple):
        names = self.problem.names
        if self.mode == 'particle':
            params = doubles(self.problem.parameters(X[job[0]]))
        else:
            rows = list(job)
            params = [Parameter(f'batch.{n}', Parameter.Type.DOUBLE_ARRAY, X[rows, j].tolist())
                      for j, n in enumerate(names)]
        r.send(r.params.set_parameters_atomically(params), 'set_parameters_atomically',
               self.call_timeout_s)

    def _step(self, r: Remote, X: np.ndarray, pending: deque, errors: np.ndarray,
              now: float) -> int:
        """Advance one simulator's set -> evaluate sequence; returns jobs finished (0/1)."""
        if r.state == 'unknown':
            self.probe(r, now)
            return 0
        if r.state == 'idle':
            if not pending:
                return 0
            r.job, r.state = pending.popleft(), 'busy'
            self._set_request(r, X, r.job)
            return 0
        if not r.future.done():
            if now > r.deadline:
                self._went_silent(r, pending, f'did not answer {r.phase} within '
                                  f'call_timeout_s={self.call_timeout_s:g} s')
            return 0
        reply, job = r.future.result(), r.job
        if r.phase == 'set_parameters_atomically':
            if reply.result.successful:
                client = r.evaluate if self.mode == 'particle' else r.evaluate_batch
                r.send(client.call_async(Trigger.Request()), 'evaluate', self.call_timeout_s)
                return 0
            errors[list(job)] = math.inf
            self.log.warning(f"simulator '{r.name}' rejected candidates {list(job)} "
                             f'({reply.result.reason}): counted as infinite error')
        else:
            scored = self._score(r, reply, X, job)
            if scored is None:  # to be done again (busy, or parameters changed under us)
                r.future, r.state, r.job = None, 'idle', None
                self._retry(job, pending)
                return 0
            errors[list(job)] = scored
            r.evaluations += len(job)
            self.evaluations += len(job)
        r.future, r.state, r.job = None, 'idle', None
        return 1

    def _score(self, r: Remote, reply, X: np.ndarray, job: tuple):
        """Errors of the job from an evaluate reply; None = do it again."""
        try:
            body = json.loads(reply.message)
        except ValueError:
            body = {}
        if not reply.success:
            if body.get('busy'):
                self.log.warning(f"simulator '{r.name}' is busy (other clients); retrying")
                return None
            self.log.warning(f"simulator '{r.name}' could not evaluate candidates {list(job)} "
                             f'({reply.message}): counted as infinite error')
            return np.full(len(job), math.inf)
        try:
            if self.mode == 'particle':
                return self._score_particle(r, Response.from_json(reply.message), X[job[0]])
            if body['digest'] != api.batch_digest(X[list(job)]):
                self.log.warning(f"simulator '{r.name}' scored other sets than candidates "
                                 f'{list(job)} (changed by another client?); retrying')
                return None
            scored = np.array([math.inf if e is None else float(e) for e in body['errors']])
            if scored.shape != (len(job),):
                raise ValueError(f'{scored.size} errors for {len(job)} sets')
            return scored
        except (ValueError, KeyError, TypeError) as exc:
            self.log.warning(f"simulator '{r.name}' sent an unreadable reply for candidates "
                             f'{list(job)} ({exc}): counted as infinite error')
            return np.full(len(job), math.inf)

    def _score_particle(self, r: Remote, resp: Response, x: np.ndarray):
        if resp.parameters != self.problem.parameters(x):
            self.log.warning(f"simulator '{r.name}' evaluated other parameters than the "
                             'candidate (changed by another client?); retrying')
            return None
        if not r.grid_checked:
            tg = self.problem.target.t_s
            if resp.t_s.shape != tg.shape or not np.allclose(resp.t_s, tg, rtol=0, atol=1e-12):
                raise FitFailed(f"simulator '{r.name}': output grid of {resp.t_s.size} samples "
                                f'differs from the fit target ({tg.size}); same params file?')
            r.grid_checked = True
        return np.array([resp.error])
