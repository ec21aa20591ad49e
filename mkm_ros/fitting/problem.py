"""A fitting problem: chain, scenario, crash-data target, bounds, settings and the objective.

The settings are those of the PSO and of the polish.

The objective (``fitting.objective``) is the one definition of ``error`` every front uses
(``mkm fit``, the ROS optimizer, the diagnosis): the RMSE of the vehicle-body acceleration
(m/s²) between the model, CFC filtered like the data channel, and the ACD over the ACD window on
the model's output grid, joined by the summed load cells wherever the ACD has them (weight 1 by
default); ``objective.weights.*`` set those and add the engine acceleration and the
deformation, each normalised by its data's RMS.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mkm_ros.config import Settings, simulated_window_s
from mkm_ros.data.acd import AcdData
from mkm_ros.errors import InputError
from mkm_ros.fitting.objective import (CFC_KEYS, Objective, SignalTarget, build_objective,
                                       model_cfc)
from mkm_ros.fitting.polish import PolishOptions
from mkm_ros.fitting.pso import PsoOptions
from mkm_ros.fitting.space import SearchSpace
from mkm_ros.model.chain import Chain
from mkm_ros.model.simulate import Scenario, SimResult, simulate


@dataclass(frozen=True)
class Target:
    """ACD resampled on the model grid. mask: samples inside the scored window.

    accel_mps2 / deformation_m: body acceleration (m/s²) and crush (m) on ``t_s``;
    signals: every measured signal usable by the objective, {name: SignalTarget} (see
    ``fitting.objective``: body_accel always, barrier_force, engine_accel, deformation when the
    ACD has them), each with its own mask (window and the channel's valid record).
    """

    t_s: np.ndarray
    accel_mps2: np.ndarray
    deformation_m: np.ndarray | None
    mask: np.ndarray
    deformation_scale: float  # m/s² per m: peak |accel| / peak crush of the data
    signals: dict = field(default_factory=dict)
    source: str = '<acd>'

    @classmethod
    def from_acd(cls, acd: AcdData, t_s: np.ndarray, window_end_s: float = 0.0) -> 'Target':
        end = min(acd.t_s[-1], window_end_s) if window_end_s > 0 else acd.t_s[-1]
        mask = (t_s >= 0.0) & (t_s <= end + 1e-12)
        if mask.sum() < 10:
            raise InputError(f'{acd.source}: fewer than 10 model samples inside the ACD window')
        accel = np.interp(t_s, acd.t_s, acd.accel_mps2)
        deform = None
        scale = 0.0
        if acd.deformation_m is not None:
            deform = np.interp(t_s, acd.t_s, acd.deformation_m)
            peak_d = np.abs(deform[mask]).max()
            scale = float(np.abs(accel[mask]).max() / peak_d) if peak_d > 0 else 0.0
        dt = float(t_s[1] - t_s[0])
        signals = {}
        for name, values in (('body_accel', acd.accel_mps2),
                             ('barrier_force', acd.barrier_force_N),
                             ('engine_accel', acd.engine_accel_mps2),
                             ('deformation', acd.deformation_m)):
            sig = _signal_target(name, acd, values, t_s, mask, dt)
            if sig is not None:
                signals[name] = sig
        if 'body_accel' not in signals:
            raise InputError(f'{acd.source}: the body acceleration is zero over the window')
        return cls(t_s, accel, deform, mask, scale, signals, acd.source)


def _signal_target(name: str, acd: AcdData, values, t_s, mask, dt_s) -> SignalTarget | None:
    """Return one ACD signal on the model grid, or None.

    None when the signal is absent, has no valid samples in the window, or is identically
    zero there (no scale to normalise by).
    """
    if values is None:
        return None
    values = np.asarray(values, float)
    ok = np.isfinite(values)
    if not ok.any():
        return None
    t_ok = acd.t_s[ok]
    data = np.interp(t_s, t_ok, values[ok])
    # a channel that stops early (invalid tail) or starts late is scored where it is valid
    valid = mask & (t_s >= t_ok[0] - 1e-12) & (t_s <= t_ok[-1] + 1e-12)
    if valid.sum() < 10:
        return None
    rms = float(np.sqrt(np.mean(data[valid] ** 2)))
    if rms <= 0.0:
        return None
    cfc = None if name == 'deformation' else model_cfc(acd.metadata.get(CFC_KEYS[name]), dt_s)
    # the channel's record before t = 0: J211 data are zeroed on its mean, and so is a model
    # whose contact came before t = 0 (Objective._zero; in model steps; crush: none)
    zero = 0 if name == 'deformation' else max(0, int(round(-t_ok[0] / dt_s)))
    return SignalTarget(name, data, valid, rms, cfc, zero)


def score(body_accel: np.ndarray, deformation: np.ndarray, stable: np.ndarray, target: Target,
          deformation_weight: float = 0.0) -> np.ndarray:
    """Error per parameter set, m/s², from the body acceleration and deformation alone.

    For a response known only by those two curves: the objective with weights body_accel 1
    and deformation ``deformation_weight``, the model body acceleration filtered like the data
    (``fitting.objective``). body_accel, deformation: (P, T) on ``target.t_s``; stable: (P,).
    Unstable sets score +inf. A problem's own objective (``FitProblem.score``) may weight more
    signals.
    """
    weights = {'body_accel': 1.0}
    if deformation_weight > 0 and 'deformation' in target.signals:
        weights['deformation'] = deformation_weight
    body = target.signals['body_accel']
    sigs = [target.signals[n] for n in weights]
    obj = Objective(tuple(sigs), weights, np.ones(1), None, float(target.t_s[1] - target.t_s[0]),
                    body.scale)
    curves = {'body_accel': obj.model_signal('body_accel', np.asarray(body_accel)[..., None],
                                             cfc=body.cfc),
              'deformation': deformation}
    return obj.errors_of(curves, stable)


@dataclass
class FitProblem:
    """Everything a fit needs. Parameter vectors are [k1..kE, c1..cE] in N/m and N·s/m."""

    chain: Chain
    scenario: Scenario
    target: Target
    acd: AcdData
    lower: np.ndarray
    upper: np.ndarray
    x_init: np.ndarray
    pso: PsoOptions
    deformation_weight: float = 0.0
    notes: list[str] = field(default_factory=list)
    weights: dict | None = None  # {signal: w}; None = body_accel 1 (+ deformation_weight)
    engine_mass: int = 0  # 1-based engine mass for engine_accel, 0 = the preset's
    polish: PolishOptions = PolishOptions()
    objective: Objective = field(init=False, repr=False)

    def __post_init__(self):
        # derived here, so dataclasses.replace(problem, chain=..., target=...) stays consistent
        weights = dict(self.weights or {'body_accel': 1.0})
        if self.deformation_weight > 0:
            weights['deformation'] = self.deformation_weight
        self.objective = build_objective(self.target, weights, self.chain, self.scenario.kind,
                                         self.scenario.dt_s, self.engine_mass)

    @property
    def names(self) -> list[str]:
        return self.chain.parameter_names()

    @property
    def v0_mps(self) -> float:
        return self.acd.impact_speed_mps

    @property
    def space(self) -> SearchSpace:
        """Return the search space of the PSO and of the polish, log10 where ``pso.log_space``."""
        return SearchSpace.of(self.lower, self.upper, self.pso.log_space)

    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P, 2E) or (2E,) vectors → k (P, E), c (P, E)."""
        x = np.atleast_2d(x)
        e = self.chain.n_elements
        return x[:, :e], x[:, e:]

    def simulate(self, x: np.ndarray, **kw) -> SimResult:
        k, c = self.split(x)
        return simulate(self.chain, k, c, self.scenario, **kw)

    def errors(self, x: np.ndarray) -> np.ndarray:
        """Evaluate the PSO objective: (P, 2E) candidates → (P,) errors in m/s²."""
        return self.score(self.simulate(x, **self._outputs))

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Evaluate the polish's objective: (P, 2E) candidates → (P, N) residuals, |r| = error."""
        return self.objective.residuals(self.simulate(x, **self._outputs))

    @property
    def _outputs(self) -> dict:
        """What the objective reads: the body channels alone are several times cheaper."""
        if not self.objective.body_outputs:
            return {'outputs': 'all'}
        engine = self.objective.engine if 'engine_accel' in self.objective.names else None
        return {'outputs': 'body', 'engine': engine}

    def score(self, sim: SimResult) -> np.ndarray:
        """(P,) errors, m/s², of an unfiltered chain response (filtered here like the data)."""
        return self.objective.errors(sim)

    def parameters(self, x: np.ndarray) -> dict[str, float]:
        return {n: float(v) for n, v in zip(self.names, np.ravel(x))}

    def vector(self, params: dict[str, float]) -> np.ndarray:
        return np.array([float(params[n]) for n in self.names])


def _per_element(name: str, values: list[float], n: int) -> np.ndarray:
    if len(values) == 1:
        return np.full(n, values[0])
    if len(values) != n:
        raise InputError(f'{name}: give 1 or {n} values (got {len(values)})')
    return np.asarray(values, float)


def _weights(settings: Settings, target: Target, kind: str, source: str, notes: list) -> dict:
    """Return the objective's weights, a signal the record or scenario lacks dropped with a note.

    A weighted barrier force or engine acceleration the ACD does not have (or a barrier force
    in the force scenario) is fitted without, and ``notes`` says so: the load cells are
    weighted by default and fitted wherever a record has them.
    """
    weights = {name: settings[f'objective.weights.{name}']
               for name in ('body_accel', 'barrier_force', 'engine_accel')}
    for name in ('barrier_force', 'engine_accel'):
        if weights[name] <= 0.0:
            continue
        if name not in target.signals:
            why = f'{source} has no {name} signal'
        elif name == 'barrier_force' and kind != 'barrier':
            why = f'the {kind} scenario has no barrier force'
        else:
            continue
        weights[name] = 0.0
        notes.append(f'objective.weights.{name}: {why}; fitted without it')
    if weights['barrier_force'] > 0.0 and target.signals['barrier_force'].cfc is None:
        notes.append(f'barrier_force_cfc: {source} does not state the class its load cells '
                     'were filtered with (or the model grid is too coarse for it): the model '
                     'force is compared unfiltered')
    return weights


def build_problem(settings: Settings, acd: AcdData) -> FitProblem:
    """Resolve settings against the crash data: scaled masses, v0, window, bounds."""
    notes = []
    chain = settings.base_chain()
    if settings['model.scale_to_test_mass'] and acd.test_mass_kg:
        chain = chain.scaled_to(acd.test_mass_kg)
        notes.append(f'masses scaled to the ACD test mass {acd.test_mass_kg:g} kg '
                     f'(proportions of the {chain.preset} preset kept)')
    kind = settings['scenario.kind']
    v0 = settings['scenario.v0_mps'] or acd.impact_speed_mps
    if settings['scenario.v0_mps'] == 0.0 and kind == 'barrier':
        notes.append(f'impact speed v0 = {v0:g} m/s from the ACD')
    dt = settings['scenario.dt_s']
    window_end = settings['objective.window_end_s']
    duration = simulated_window_s(settings, float(acd.t_s[-1]), acd.source)
    scenario = Scenario(kind=kind, duration_s=duration, dt_s=dt, v0_mps=float(v0),
                        force_N=settings['scenario.force_N'],
                        substeps=settings['scenario.substeps'])
    target = Target.from_acd(acd, scenario.t_s, window_end)
    e = chain.n_elements
    lower = np.concatenate([_per_element('bounds.k_min', settings['bounds.k_min'], e),
                            _per_element('bounds.c_min', settings['bounds.c_min'], e)])
    upper = np.concatenate([_per_element('bounds.k_max', settings['bounds.k_max'], e),
                            _per_element('bounds.c_max', settings['bounds.c_max'], e)])
    names = chain.parameter_names()
    for i, name in enumerate(names):
        if lower[i] <= 0:
            raise InputError(f'bounds: lower bound of {name} must be > 0 (got {lower[i]:g})')
        if lower[i] > upper[i]:
            raise InputError(f'bounds: lower bound of {name} ({lower[i]:g}) is above its upper '
                             f'bound ({upper[i]:g})')
    k0, c0 = settings.initial_kc(e)
    x_init = np.concatenate([k0, c0])  # the config's current values (may lie outside the bounds)
    inertia_end = settings['pso.inertia_end']
    pso = PsoOptions(particles=settings['pso.particles'], iterations=settings['pso.iterations'],
                     inertia=settings['pso.inertia'], c1=settings['pso.c1'], c2=settings['pso.c2'],
                     velocity_limit=settings['pso.velocity_limit'],
                     constriction=settings['pso.constriction'], seed=settings['pso.seed'],
                     inertia_end=inertia_end if inertia_end > 0 else None,
                     log_space=(bool(settings['bounds.log_space']),) * (2 * e))
    weights = _weights(settings, target, kind, acd.source, notes)
    polish = PolishOptions(method=settings['polish.method'], starts=settings['polish.starts'],
                           max_iterations=settings['polish.max_iterations'])
    return FitProblem(chain, scenario, target, acd, lower, upper, x_init, pso,
                      settings['objective.deformation_weight'], notes, weights,
                      settings['model.engine_mass'], polish)
