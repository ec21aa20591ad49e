"""What a diagnosis hands back: fitted candidates and one ``DiagnosisResult`` (its JSON)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mkm_ros.diagnosis.effects import library
from mkm_ros.diagnosis.model import ExtendedModel
from mkm_ros.fitting.fit import objective_definition
from mkm_ros.model.simulate import SimResult


@dataclass(eq=False)  # candidates are compared by identity
class Candidate:
    """One fitted model: the linear chain plus ``model.effects`` at parameters ``x``.

    metrics: every reported figure (fitting.fit.evaluate); signals: {signal: {rmse, iso18571}}
    of the measured signals (body_accel, barrier_force, engine_accel when present);
    held_out: {signal: RMSE} of the signals never fitted (crush, barrier force), SI;
    gain: 1 - error / error of the linear reference; delta_bic: BIC change on N_eff against it.
    """

    model: ExtendedModel
    x: np.ndarray
    metrics: dict
    response: SimResult
    signals: dict = field(default_factory=dict)
    held_out: dict = field(default_factory=dict)
    held_scale: dict = field(default_factory=dict)  # data RMS of each held-out signal, SI
    # the single-mass anchor's RMSE of each held-out signal: a second yardstick (reference only)
    held_anchor: dict = field(default_factory=dict)
    gain: float = 0.0
    delta_bic: float = 0.0
    qualified: bool = False
    accepted: bool = False
    switched_off: bool = False  # nothing beat the effect switched off: it is the reference
    reasons: list[str] = field(default_factory=list)
    # which parameters the data determine at x (fitting.identify); the reference and the chosen
    identifiability: object | None = None

    @property
    def name(self) -> str:
        return self.model.name

    @property
    def error(self) -> float:
        return float(self.metrics['error'])

    @property
    def effects(self):
        return self.model.effects

    @property
    def n_extra(self) -> int:
        return self.model.n_extra

    def effect_params(self) -> dict:
        """{effect: {param: value_SI}}."""
        _, eff = self.model.split(self.x)
        return {e.name: {p: float(v) for p, v in zip(e.param_names, eff[e.name][0])}
                for e in self.effects}

    def effect_details(self) -> dict:
        """{effect: {param: {value, unit, meaning}}}."""
        _, eff = self.model.split(self.x)
        return {e.name: e.describe(eff[e.name][0]) for e in self.effects}

    def to_json(self) -> dict:
        return {'effect': self.name, 'effects': [e.name for e in self.effects],
                'error': self.error, 'gain_pct': 100.0 * self.gain, 'delta_bic': self.delta_bic,
                'held_out': self.held_out, 'qualified': self.qualified,
                'accepted': self.accepted, 'switched_off': self.switched_off,
                'reasons': self.reasons, 'parameters': self.model.parameters(self.x),
                'effect_params': self.effect_params(), 'signals': self.signals}


@dataclass
class DiagnosisResult:
    """What ``run_diagnosis`` found (see mkm_ros.diagnosis.flow).

    status: 'none_needed', 'explained', 'partially_explained', 'ambiguous', 'unexplained',
    'discovered' or 'insufficient_data'; message says it in words. baseline: the PSO fit
    (fitting.fit.FitResult); reference: the best linear chain found anywhere (the "before");
    extended: the accepted model (None: none); floor: diagnosis.floor.Floor; anchor: the
    single-mass bilinear model (dict: error, parameters, iso18571) or None; discovered: the
    sparse law (dict) when discovery ran and found one.
    """

    problem: object
    baseline: object
    reference: Candidate
    floor: object
    before: object
    after: object | None
    candidates: list[Candidate]
    extended: Candidate | None
    status: str
    message: str
    substeps: int
    timings: dict
    cfc: int | None = None
    anchor: dict | None = None
    discovered: dict | None = None
    ambiguous: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def final(self) -> Candidate:
        return self.extended or self.reference

    @property
    def identified_effects(self) -> list[str]:
        return [e.name for e in self.extended.effects] if self.extended else []

    @property
    def effects(self):
        return self.extended.effects if self.extended else ()

    @property
    def baseline_x(self) -> np.ndarray:
        """K and c of the "before" (the linear reference), SI."""
        return self.reference.x

    @property
    def extended_x(self) -> np.ndarray:
        """The accepted model's parameter vector (the reference's k, c when none is)."""
        return self.final.x

    @property
    def extended_model(self) -> ExtendedModel:
        return self.final.model

    def effect_params(self) -> dict:
        return self.extended.effect_params() if self.extended else {}

    def to_json(self) -> dict:
        ref, fin = self.reference, self.final
        pso = float(getattr(self.baseline, 'pso_error', self.baseline.error))
        base = dict(ref.metrics, error=ref.error, pso_error=pso,
                    parameters=ref.model.parameters(ref.x),
                    pso_parameters=getattr(self.baseline, 'pso_parameters',
                                           self.baseline.parameters), signals=ref.signals,
                    held_out=ref.held_out, held_out_anchor=ref.held_anchor,
                    identifiability=_ident(ref),
                    note='best linear chain found anywhere in the diagnosis, polished; '
                         'pso_error: the PSO fit alone; held_out_anchor: the single-mass '
                         "anchor's held-out RMSE, the looser of it and held_out is the "
                         "candidates' yardstick")
        ext = dict(fin.metrics, error=fin.error, effects=self.identified_effects,
                   effect_params=fin.effect_params(), parameters=fin.model.parameters(fin.x),
                   signals=fin.signals, held_out=fin.held_out, identifiability=_ident(fin),
                   error_change_pct=100.0 * (fin.error / ref.error - 1.0))
        return {
            'status': self.status, 'message': self.message,
            'error_definition': objective_definition(self.problem),
            'baseline': base, 'extended': ext,
            'linear_reference': {'error': ref.error, 'parameters': ref.model.parameters(ref.x),
                                 'note': 'the same chain as baseline: the best linear chain'},
            'identified_effects': self.identified_effects,
            'floor': self.floor.to_json(), 'anchor': self.anchor,
            'candidates': [c.to_json() for c in self.candidates],
            'signals': {name: {'baseline': ref.signals.get(name), 'extended': val}
                        for name, val in fin.signals.items()},
            'discovered': self.discovered,
            'ambiguous_between': self.ambiguous,
            'residual_before': self.before.to_json() if self.before else None,
            'residual_after': self.after.to_json() if self.after else None,
            'model_filter_cfc': self.cfc, 'substeps': self.substeps,
            'warnings': self.warnings, 'timings_s': self.timings,
            'library': [{'effect': e.name, 'meaning': e.meaning, 'kind': e.kind,
                         'reference': e.reference,
                         'parameters': [vars(p) for p in e.params]} for e in library()],
            'acd': {'source': self.problem.acd.source,
                    'impact_speed_mps': self.problem.acd.impact_speed_mps,
                    'test_mass_kg': self.problem.acd.test_mass_kg},
            'pso': {'particles': self.problem.pso.particles,
                    'iterations': self.problem.pso.iterations, 'seed': self.problem.pso.seed},
        }


def _ident(cand: Candidate) -> dict | None:
    return None if cand.identifiability is None else cand.identifiability.to_json()
