"""What the simulator node simulates, built and checked from its parameter values (no ROS).

The simulator's on-set parameter callback builds a new SimState from the would-be values
(InputError naming the parameter when one is wrong), its post-set callback commits it. The
crash data are read once, at start (``acd`` is read-only), never in a parameter callback.

Limits (documented in the README, checked here so no remote participant can make one evaluate
take minutes or reply with megabytes): MAX_SAMPLES output samples per run, MAX_STEPS integrator
steps (samples x substeps) per parameter set, MAX_BATCH sets per batch and MAX_BATCH_STEPS
integrator steps per batch.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mkm_ros.config import load_settings
from mkm_ros import diagnosis as fx
from mkm_ros.errors import InputError
from mkm_ros.fitting.problem import FitProblem, build_problem
from mkm_ros.signals.cfc import CFC_CLASSES, cfc_filter

MAX_SAMPLES = 20_000        # per run: 20 s at 1 kHz, 2 s at 10 kHz (an EVALUATE reply < 1 MB)
MAX_STEPS = 200_000         # samples x substeps of one parameter set
MAX_BATCH = 1000            # parameter sets in one EVALUATE_BATCH
MAX_BATCH_STEPS = 4_000_000  # samples x substeps x sets of one EVALUATE_BATCH
KC_MAX = 1.0e12             # k [N/m] and c [N·s/m] above this are refused: no structure is near


@dataclass(frozen=True)
class Extension:
    """The chain's extension by library effects. model None: the plain linear chain."""

    names: tuple             # effect names, in order
    params: np.ndarray       # (sum of n_params,) SI, effect order
    cfc: int                 # 0 = unfiltered
    substeps: int
    model: fx.ExtendedModel | None

    def vector(self, kc: np.ndarray) -> np.ndarray:
        """Return the extended model's vector: k and c, then the effects' parameters."""
        return np.concatenate([kc, self.params])

    def parameters(self) -> dict[str, float]:
        """{'<effect>.<param>': value} in effect order ({} for the plain chain)."""
        if self.model is None:
            return {}
        names = self.model.names[self.model.n_base:]
        return {n: float(v) for n, v in zip(names, self.params)}

    def event(self) -> dict:
        return {'effects': list(self.names), 'effect_params': [float(v) for v in self.params],
                'filter_cfc': self.cfc, 'diagnosis_substeps': self.substeps}


def extension(problem: FitProblem, values: dict) -> Extension:
    """Check the chain's extension and build the ExtendedModel it defines.

    effects, effect_params, filter_cfc and diagnosis_substeps are checked against each other
    and the problem (InputError naming the parameter).
    """
    names = list(values['effects'])
    effects = tuple(fx.get(n) for n in names)
    raw = [float(v) for v in values['effect_params']]
    wanted = [f'{e.name}.{n}' for e in effects for n in e.param_names]
    if len(raw) != len(wanted):
        raise InputError(f'effect_params: {len(wanted)} value(s) needed for effects {names} '
                         f"([{', '.join(wanted)}]), got {len(raw)}")
    lower = np.concatenate([e.lower for e in effects] + [np.zeros(0)])
    upper = np.concatenate([e.upper for e in effects] + [np.zeros(0)])
    for name, v, lo, hi in zip(wanted, raw, lower, upper):
        if not (math.isfinite(v) and lo <= v <= hi):
            raise InputError(f'effect_params: {name} = {v!r} is outside [{lo:g}, {hi:g}]')
    cfc = int(values['filter_cfc'])
    if cfc != 0:
        if cfc not in CFC_CLASSES:
            raise InputError(f"filter_cfc: must be 0 (none) or one of "
                             f"{', '.join(map(str, CFC_CLASSES))} (got {cfc!r})")
        cfc_filter(np.zeros(3), problem.scenario.dt_s, cfc, name='filter_cfc')  # fine enough grid?
    substeps = int(values['diagnosis_substeps'])
    if effects and problem.scenario.n_samples * substeps > MAX_STEPS:
        raise InputError(f'diagnosis_substeps: {problem.scenario.n_samples} samples x {substeps} '
                         f'substeps exceed the limit of {MAX_STEPS} steps per run')
    model = (fx.ExtendedModel(problem, effects, substeps, cfc or None) if effects or cfc
             else None)
    return Extension(tuple(names), np.array(raw, dtype=float), cfc, substeps, model)


def check_limits(problem: FitProblem) -> None:
    """Raise InputError when a run of the scenario exceeds MAX_SAMPLES or MAX_STEPS."""
    sc = problem.scenario
    if sc.n_samples > MAX_SAMPLES:
        raise InputError(f'scenario: {sc.n_samples} samples per run (duration_s / dt_s) exceed '
                         f'the limit of {MAX_SAMPLES}')
    if sc.n_samples * sc.substeps > MAX_STEPS:
        raise InputError(f'scenario.substeps: {sc.n_samples} samples x {sc.substeps} substeps '
                         f'exceed the limit of {MAX_STEPS} steps per run')


def batch_matrix(problem: FitProblem, values: dict[str, list]) -> np.ndarray:
    """Return the (P, 2E) candidates of batch.k1.. batch.cE (P = 0 when empty), checked."""
    names = problem.names
    columns = [np.asarray(values[f'batch.{n}'], dtype=float) for n in names]
    sizes = {c.size for c in columns}
    if len(sizes) != 1:
        raise InputError('batch: batch.k1 .. batch.' + names[-1] + ' must have one length '
                         f'(got {sorted(sizes)}); set them together (atomically)')
    size = sizes.pop()
    if size > MAX_BATCH:
        raise InputError(f'batch: {size} parameter sets exceed the limit of {MAX_BATCH}')
    steps = size * problem.scenario.n_samples * problem.scenario.substeps
    if steps > MAX_BATCH_STEPS:
        raise InputError(f'batch: {size} sets x {problem.scenario.n_samples} samples exceed the '
                         f'limit of {MAX_BATCH_STEPS} steps per batch')
    X = np.column_stack(columns) if size else np.zeros((0, len(names)))
    for j, name in enumerate(names):
        bad = ~(np.isfinite(X[:, j]) & (X[:, j] > 0) & (X[:, j] <= KC_MAX))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(f'batch.{name}: value {i} = {X[i, j]!r} must be in (0, {KC_MAX:g}]')
    return X


@dataclass(frozen=True)
class SimState:
    """What the simulator simulates.

    Checked values, the problem they define, the current set x = [k.., c..] (SI), the
    extension, and the batch candidates (P, 2E).
    """

    values: dict
    problem: FitProblem
    x: np.ndarray
    ext: Extension
    batch: np.ndarray


def build_state(values: dict, ext_values: dict, batch_values: dict, acd,
                previous: SimState | None = None) -> SimState:
    """Build the SimState of these parameter values (InputError naming the first wrong one).

    The problem is rebuilt only when a model, scenario or objective value changed; the extension
    and the batch only when theirs (or the problem) did.
    """
    settings = load_settings(None, values)
    values = {n: settings[n] for n in values}
    kc_names = set(previous.problem.names) if previous is not None else set()
    same = previous is not None and all(values[n] == previous.values[n] for n in values
                                        if n not in kc_names)
    problem = previous.problem if same else build_problem(settings, acd)
    if not same:
        check_limits(problem)
    x = problem.vector(values)
    ext = (previous.ext if same and ext_values == ext_state(previous)
           else extension(problem, ext_values))
    batch = batch_matrix(problem, batch_values)
    return SimState(values, problem, x, ext, batch)


def ext_state(state: SimState) -> dict:
    """Return the extension parameter values of a state (as the simulator declares them)."""
    e = state.ext
    return {'effects': list(e.names), 'effect_params': [float(v) for v in e.params],
            'filter_cfc': e.cfc, 'diagnosis_substeps': e.substeps}
