"""The extended chain bound to a fitting problem: bounds, search space, data filter, score.

``ExtendedModel(problem, effects, substeps, cfc)`` is what the diagnosis fits and what the
simulator node streams: the physics is ``mkm_ros.model.extended.ExtendedChain`` (the problem's
chain and scenario plus the effects, one parameter vector ``[k1..kE, c1..cE, effect
parameters]``, SI); this adds the problem's k and c bounds and the effects' own, the log10
search flags, the CFC filter of the data channel applied to the model body acceleration, and
the problem's objective (``error``: RMSE of the body acceleration, m/s², or the multi-signal
objective of ``fitting.objective``). ``problem.score`` filters the model like the data itself,
so the diagnosis fits models with cfc None; a cfc is for fronts that stream filtered runs.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from mkm_ros.errors import InputError
from mkm_ros.model.extended import ExtendedChain, simulate_chains
from mkm_ros.model.simulate import SimResult
from mkm_ros.fitting.objective import model_cfc
from mkm_ros.signals.cfc import filter_model_pulse

DEFAULT_SUBSTEPS = 4  # stepping substeps: converged to ~0.5 m/s² for the library's laws
MAX_STEPS = 200_000  # integrator steps (samples x substeps) of one run, as the simulator node's


def check_substeps(problem, substeps: int, name: str = 'substeps') -> None:
    """Refuse substeps below 1 or beyond MAX_STEPS integrator steps a run (before any work)."""
    if substeps < 1 or problem.scenario.n_samples * substeps > MAX_STEPS:
        raise InputError(f'{name}: {substeps} substeps of {problem.scenario.n_samples} '
                         f'samples; need >= 1 and at most {MAX_STEPS} integrator steps a run '
                         f'(default {DEFAULT_SUBSTEPS})')


def data_cfc(problem) -> int | None:
    """Return the CFC class the ACD acceleration was filtered with, if usable.

    CFC class the ACD acceleration was filtered with (metadata 'accel_cfc'), if the model grid
    is fine enough to apply it to the model too; None otherwise (``fitting.objective``).
    """
    return model_cfc(problem.acd.metadata.get('accel_cfc'), problem.scenario.dt_s)


def body_curve(problem, sim) -> np.ndarray:
    """Return the model body accelerations of a response, filtered like the data.

    Model body accelerations (P, T) of a response, filtered as the objective filters them
    (like the data channel), m/s².
    """
    sig = problem.target.signals['body_accel']
    return problem.objective.model_signal('body_accel', sim.a, None, sig.cfc,
                                          getattr(sim, 'lead_a', None), sig.zero_samples)


class ExtendedModel:
    """The fitting problem's linear chain extended by ``effects`` (see the module docstring)."""

    def __init__(self, problem, effects=(), substeps: int = DEFAULT_SUBSTEPS,
                 cfc: int | None = None):
        self.problem = problem
        self.cfc = cfc
        self.chain_model = ExtendedChain(problem.chain, problem.scenario, effects, substeps)
        self.effects = self.chain_model.effects
        self.substeps = self.chain_model.substeps
        self.n_base = self.chain_model.n_base
        self.scenario = self.chain_model.scenario
        self.context = self.chain_model.context

    @property
    def name(self) -> str:
        return self.chain_model.name

    def with_effects(self, effects) -> 'ExtendedModel':
        return ExtendedModel(self.problem, effects, self.substeps, self.cfc)

    @property
    def law_effects(self):
        return self.chain_model.law_effects

    @property
    def names(self) -> list[str]:
        return list(self.problem.names) + self.chain_model.effect_names

    @property
    def n_params(self) -> int:
        return self.chain_model.n_params

    @property
    def n_extra(self) -> int:
        """Parameters fitted beyond k and c (a discovered law counts its coefficients too)."""
        return sum(getattr(e, 'n_fitted', e.n_params) for e in self.effects)

    @property
    def lower(self) -> np.ndarray:
        return np.concatenate([self.problem.lower] + [e.lower for e in self.effects])

    @property
    def upper(self) -> np.ndarray:
        return np.concatenate([self.problem.upper] + [e.upper for e in self.effects])

    @property
    def log_space(self) -> tuple[bool, ...]:
        base = self.problem.pso.log_space or (False,) * self.n_base
        return tuple(base) + tuple(f for e in self.effects for f in e.log_space)

    def to_search(self, x) -> np.ndarray:
        """Parameter sets (..., D) -> the search space (log10 where flagged)."""
        z = np.array(x, float)
        log = np.array(self.log_space, bool)
        z[..., log] = np.log10(z[..., log])
        return z

    def to_original(self, z) -> np.ndarray:
        """Search space (..., D) -> parameter sets, clipped into the bounds."""
        x = np.array(z, float)
        log = np.array(self.log_space, bool)
        x[..., log] = 10.0 ** x[..., log]
        return np.clip(x, self.lower, self.upper)

    def split(self, x):
        return self.chain_model.split(x)

    def effect_values(self, flat) -> dict[str, np.ndarray]:
        return self.chain_model.effect_values(flat)

    def vector(self, kc, effect_params: dict | None = None) -> np.ndarray:
        return self.chain_model.vector(kc, effect_params)

    def parameters(self, x) -> dict:
        """{'k1': .., 'c6': .., effect: {param: value}} of one vector."""
        kc, eff = self.split(x)
        out = self.problem.parameters(kc[0])
        for e in self.effects:
            out[e.name] = {p: float(v) for p, v in zip(e.param_names, eff[e.name][0])}
        return out

    def simulate(self, x) -> SimResult:
        return simulate_models([self], [x])[0]

    def errors(self, x) -> np.ndarray:
        """(P, D) candidates -> (P,) errors, m/s² (the problem's objective)."""
        return self.problem.score(self.simulate(x))


def simulate_models(models, xs) -> list[SimResult]:
    """Simulate several extended models of one problem in few batch runs.

    Responses of several extended models of one problem in as few batch runs as possible
    (``simulate_chains``), the body accelerations then CFC filtered in one call; a response
    whose contact came before t = 0 is filtered with its motion before t = 0 and zeroed like the
    data, as ``body_curve`` does it.
    """
    first = models[0]
    for mdl in models:
        if mdl.problem is not first.problem or mdl.cfc != first.cfc:
            raise InputError('simulate_models: models must share one problem and filter')
    out = simulate_chains([m.chain_model for m in models], xs)
    if first.cfc is None:
        return out
    dt = first.scenario.dt_s
    if any(o.lead_a is not None for o in out):  # a contact before t = 0: its own lead each,
        # filtered and zeroed as the objective does it (body_curve), at this model's class
        zero = first.problem.target.signals['body_accel'].zero_samples
        body = np.vstack([first.problem.objective.model_signal(
            'body_accel', o.a, None, first.cfc, o.lead_a, zero) for o in out])
    else:
        body = filter_model_pulse(np.vstack([o.a[..., 0] for o in out]), dt, first.cfc)
    row = 0
    for i, o in enumerate(out):
        a = o.a.copy()
        a[..., 0] = body[row:row + a.shape[0]]
        row += a.shape[0]
        out[i] = replace(o, a=a)
    return out
