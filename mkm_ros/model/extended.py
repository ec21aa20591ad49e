"""The extended chain: a linear Kelvin chain plus effects, one parameter vector.

An *effect* names one physical mechanism the linear chain lacks. It has a one-line meaning, a
few parameters (``EffectParam``: name, unit, bounds, log-space flag, the value at which the
effect is switched off, a meaning) and either
- an element force law (``law(ctx)`` returns an ``ElementLaw`` for the stepping integrator of
  ``mkm_ros.model.simulate``): one parameter set per particle, shared by all elements as
  dimensionless ratios of each element's k or c, or as one absolute force or compression; or
- a signal transform (``transform(sim, params)``) applied to a simulated response (a time
  offset, the response of the structure the accelerometer sits on).

``ExtendedChain`` is the chain plus a tuple of effects. Its parameter vectors are
``[k1..kE, c1..cE, effect parameters in effect order]`` (SI). Without force laws the response
comes from the core's exact path; with them from the stepping integrator with ``substeps``
substeps per output step; transforms are applied last. ``simulate_chains`` runs several
extended chains of one chain and scenario in as few batch runs as possible.

Sign conventions are the core's: compression delta_i = x_i - x_(i+1) > 0, its rate ddelta > 0
while the element is crushed, element force compressive positive (N), SAE X forward.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mkm_ros.errors import InputError
from mkm_ros.model.chain import Chain
from mkm_ros.model.simulate import Scenario, SimResult, simulate, simulate_stepping

# an explicit force held over a substep h stays stable up to h²·kx/m + h·cx/m of about 4
# (h·omega < 2); laws that add stiffness or damping are limited there
STABLE_STEP = 4.0


@dataclass(frozen=True)
class EffectParam:
    """One effect parameter (SI units); ``null`` switches the effect off (or nearly)."""

    name: str
    unit: str
    lower: float
    upper: float
    log: bool
    null: float
    meaning: str


@dataclass(frozen=True)
class LawContext:
    """What a force law needs from the problem.

    Impact speed v0 (m/s), integrator substep h (s), the reduced mass of each element
    m_i m_(i+1) / (m_i + m_(i+1)) (kg, (E,)), the masses (kg, (N,)) and their names (rear to
    front).
    """

    v0_mps: float
    h_s: float
    reduced_mass_kg: np.ndarray
    masses_kg: np.ndarray
    mass_names: tuple[str, ...] = ()

    @classmethod
    def of(cls, chain: Chain, scenario: Scenario, substeps: int) -> 'LawContext':
        m = chain.m
        red = m[:-1] * m[1:] / (m[:-1] + m[1:])
        return cls(float(scenario.v0_mps), scenario.dt_s / substeps, red, m, tuple(chain.names))

    def stiffness(self, kx=None, cx=None) -> np.ndarray:
        """Return (h²|kx|/m + h|cx|/m) / STABLE_STEP per set and element.

        Of an explicit extra force with stiffness kx (N/m) and damping cx (N·s/m): above 1 the
        explicit substep would go unstable, and a law divides its force by it.
        """
        m = self.reduced_mass_kg
        stiff = 0.0
        if kx is not None:
            stiff = np.abs(kx) * (self.h_s ** 2 / m)
        if cx is not None:
            stiff = stiff + np.abs(cx) * (self.h_s / m)
        return stiff / STABLE_STEP


class Effect:
    """A candidate effect.

    Subclasses set name, meaning, params, signal, kind ('law' or 'transform'), implement
    ``law`` or ``transform``, and ``probes``.
    """

    name = ''
    meaning = ''
    reference = ''  # where the law comes from (crash-engineering literature)
    params: tuple[EffectParam, ...] = ()
    signal = ''  # the model-derived signal (diagnosis.residual.SIGNALS) its signature follows
    kind = 'law'

    @property
    def param_names(self) -> list[str]:
        return [p.name for p in self.params]

    @property
    def n_params(self) -> int:
        return len(self.params)

    @property
    def lower(self) -> np.ndarray:
        return np.array([p.lower for p in self.params], float)

    @property
    def upper(self) -> np.ndarray:
        return np.array([p.upper for p in self.params], float)

    @property
    def log_space(self) -> tuple[bool, ...]:
        return tuple(p.log for p in self.params)

    @property
    def null(self) -> np.ndarray:
        return np.array([p.null for p in self.params], float)

    def probes(self, scales: dict) -> np.ndarray:
        """Return starting parameter sets (M, n_params), from physics and the data's scales.

        Scales: 'max_compression_m' (largest element compression of the linear reference, m),
        'max_spring_force_N' (its largest element spring force k·delta, N), 'restitution'
        (of the data), 'onset_s' (time the measured pulse reaches 10 % of its peak, s),
        'crush_m' (dynamic crush of the data, m), 'mean_force_N' (m v0² / 2C, N).
        """
        raise NotImplementedError

    def start_chain(self, chain: Chain, uniform: np.ndarray) -> np.ndarray | None:
        """Return k and c of a chain this effect's physics starts from, or None.

        ``uniform``: k (N/m) and c (N·s/m) of the uniform chain of the data's equivalent
        stiffness (diagnosis.scales.uniform_chain), whose series stiffness a start keeps about. An
        effect that acts only where the chain's compression sits somewhere in particular (a
        load path ahead of the engine) builds that chain; the searches start from it at each
        of its probes. None (the default): the common starts suffice.
        """
        return None

    def law(self, ctx: LawContext):
        raise InputError(f'{self.name}: is a signal transform, not a force law')

    def transform(self, sim: SimResult, params: np.ndarray) -> SimResult:
        raise InputError(f'{self.name}: is a force law, not a signal transform')

    def clip(self, values) -> np.ndarray:
        return np.clip(np.asarray(values, float), self.lower, self.upper)

    def grid(self, index: int, count: int) -> np.ndarray:
        """Return ``count`` values of parameter ``index`` evenly spaced inside its bounds.

        In its search space, the ends left out: a neutral probe grid.
        """
        p = self.params[index]
        lo, hi = (np.log10(p.lower), np.log10(p.upper)) if p.log else (p.lower, p.upper)
        z = lo + (hi - lo) * (np.arange(count) + 1.0) / (count + 1.0)
        return 10.0 ** z if p.log else z

    def describe(self, values) -> dict:
        """{param: {value, unit, meaning}} for a report."""
        return {p.name: {'value': float(v), 'unit': p.unit, 'meaning': p.meaning}
                for p, v in zip(self.params, np.ravel(values))}

    def __repr__(self) -> str:
        return f'<effect {self.name}: {self.meaning}>'


class ExtendedChain:
    """A chain in a scenario plus ``effects``, one parameter vector per set.

    See the module docstring. substeps: stepping substeps per output step for the force laws.
    """

    def __init__(self, chain: Chain, scenario: Scenario, effects=(), substeps: int = 4):
        self.chain = chain
        self.effects = tuple(effects)
        self.substeps = int(substeps)
        if self.substeps < 1:
            raise InputError(f'diagnosis.substeps: must be >= 1 (got {substeps})')
        names = [e.name for e in self.effects]
        if len(set(names)) != len(names):
            raise InputError(f'effects: an effect is listed twice ({", ".join(names)})')
        self.n_base = 2 * chain.n_elements
        self.base_scenario = scenario
        self.scenario = replace(scenario, substeps=self.substeps)
        self.context = LawContext.of(chain, scenario, self.substeps)

    @property
    def name(self) -> str:
        return '+'.join(e.name for e in self.effects) or 'linear'

    @property
    def law_effects(self) -> tuple[Effect, ...]:
        return tuple(e for e in self.effects if e.kind == 'law')

    @property
    def n_params(self) -> int:
        return self.n_base + sum(e.n_params for e in self.effects)

    @property
    def effect_names(self) -> list[str]:
        return [f'{e.name}.{p}' for e in self.effects for p in e.param_names]

    def split(self, x) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(P, D) vectors -> ((P, 2E) k and c, {effect name: (P, n_params)})."""
        x = np.atleast_2d(np.asarray(x, float))
        if x.shape[1] != self.n_params:
            raise InputError(f'parameters: {self.name} needs {self.n_params} values per set '
                             f'(got {x.shape[1]})')
        out, j = {}, self.n_base
        for e in self.effects:
            out[e.name] = x[:, j:j + e.n_params]
            j += e.n_params
        return x[:, :self.n_base], out

    def effect_values(self, flat) -> dict[str, np.ndarray]:
        """Effect parameters in effect order (sum of n_params,) -> {effect: (n_params,)}."""
        flat = np.asarray(flat, float).reshape(-1)
        kc = np.zeros(self.n_base)
        _, eff = self.split(np.concatenate([kc, flat]))
        return {name: v[0] for name, v in eff.items()}

    def vector(self, kc, effect_params: dict | None = None) -> np.ndarray:
        """One parameter vector from k and c (2E,) and {effect: values} (nulls for the rest)."""
        parts = [np.asarray(kc, float).reshape(-1)[:self.n_base]]
        for e in self.effects:
            val = (effect_params or {}).get(e.name)
            parts.append(e.null if val is None else e.clip(np.asarray(val, float).reshape(-1)))
        return np.concatenate(parts)

    def simulate(self, x) -> SimResult:
        """Responses of the sets x (P, D) (unfiltered)."""
        return simulate_chains([self], [x])[0]


def simulate_chains(models, xs) -> list[SimResult]:
    """Simulate several extended chains of one chain and scenario, in few batch runs.

    models[i] gets the sets xs[i] (P_i, D_i); a model may be listed several times. Models with
    force laws share one stepping run (each law acting on the rows of its own model), the
    others share one exact run.
    """
    xs = [np.atleast_2d(np.asarray(x, float)) for x in xs]
    first = models[0]
    for mdl in models:
        if mdl.chain != first.chain or mdl.scenario != first.scenario:
            raise InputError('simulate_chains: models must share one chain, scenario, substeps')
    out = [None] * len(models)
    for stepping in (True, False):
        group = [i for i, m in enumerate(models) if bool(m.law_effects) == stepping]
        if group:
            _simulate_group(models, xs, group, stepping, out)
    return out


def _simulate_group(models, xs, group, stepping, out) -> None:
    """One batch run of the models ``group`` (all with force laws, or none)."""
    first = models[group[0]]
    group = sorted(group, key=lambda i: id(models[i]))  # rows of one model side by side
    kc_rows, spans, laws, law_params, blocks = [], {}, [], [], []
    row = 0
    for pos, i in enumerate(group):
        kc, _ = models[i].split(xs[i])
        kc_rows.append(kc)
        spans[i] = (row, row + kc.shape[0])
        row += kc.shape[0]
        last = pos + 1 == len(group) or models[group[pos + 1]] is not models[i]
        if stepping and last:  # one block with all rows of this model
            mine = [j for j in group if models[j] is models[i]]
            start = spans[mine[0]][0]
            for e in models[i].law_effects:
                laws.append(e.law(models[i].context))
                law_params.append(np.vstack([models[i].split(xs[j])[1][e.name] for j in mine]))
                blocks.append((start, row))
    kc = np.vstack(kc_rows)
    e = first.chain.n_elements
    k, c = kc[:, :e], kc[:, e:]
    if stepping:
        sim = simulate_stepping(first.chain, k, c, first.scenario, laws, law_params, blocks)
    else:
        sim = simulate(first.chain, k, c, first.base_scenario)
    for i in group:
        part = rows_of(sim, *spans[i])
        _, eff = models[i].split(xs[i])
        for fx in models[i].effects:
            if fx.kind == 'transform':
                part = fx.transform(part, eff[fx.name])
        out[i] = part


def rows_of(sim: SimResult, a: int, b: int) -> SimResult:
    """Parameter sets a..b-1 of a batch response."""
    force = None if sim.element_force is None else sim.element_force[a:b]
    return replace(sim, x=sim.x[a:b], v=sim.v[a:b], a=sim.a[a:b], contact=sim.contact[a:b],
                   stable=sim.stable[a:b], element_force=force)
