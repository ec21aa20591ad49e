"""From a fit residual to a missing physical effect: ``run_diagnosis`` and its report.

1. Baseline: the linear chain fitted with PSO as ``mkm fit`` does (``fitting.fit.fit``). The
   chain is then refitted LINEAR_SWARMS more times, warm-started from it; the best linear
   chain found anywhere is the *reference* every effect is judged against, so no effect is
   credited with what more fitting effort alone gives (the k and c of every candidate's fit
   are refitted as a linear chain too, and may lower the reference further).
2. Residual (mkm_ros.diagnosis.residual) of the reference: phases, whiteness, cross-
   correlation with model signals, spectrum; noise level and N_eff from the pre-trigger record.
3. Evidence and refits: each library effect is ranked by the share of the residual energy its
   response direction explains beyond re-tuning k and c (finite differences at the
   reference), then the chain extended by it is refitted: PSO with the problem's options from
   a swarm around the reference (warm rows: the effect switched off and at its probes), all
   candidates in one batch simulation per iteration, then Levenberg-Marquardt from the
   swarm's best and from every warm row (an effect switched off has no gradient).
4. Acceptance, when an effect clearly explains the residual: acceleration RMSE at least
   MIN_GAIN below the reference, BIC (N_eff ln(RSS/N) + p ln N_eff, p the extra parameters)
   lower by at least 10, and the held-out crush (model body travel against the measured
   deformation, never fitted) no worse. Two effects that explain it within MIN_GAIN of each
   other are 'ambiguous': neither is accepted. If the accepted effect leaves a structured
   residual, pairs with the runners-up are fitted, next to the single refitted with the same
   effort; a pair is kept only if it beats both singles and, with either effect switched off
   at its optimum and the rest refitted, still by the same rules.

Model responses are CFC filtered like the data channel (ACD metadata 'accel_cfc') before
they are compared with it. ``error`` is the project's: RMSE of the body acceleration (m/s²)
over the ACD window. Same ``problem.pso.seed``, same answer.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from mkm_ros.diagnosis import residual as res
from mkm_ros.diagnosis.effects import (Effect, ExtendedModel, filter_body, library,
                                       simulate_models, simulate_stepping)
from mkm_ros.errors import InputError
from mkm_ros.fitting.fit import FitResult, evaluate, fit
from mkm_ros.fitting.problem import FitProblem
from mkm_ros.fitting.pso import PsoResult, Swarm
from mkm_ros.model.simulate import SimResult
from mkm_ros.signals.cfc import CFC_CLASSES, MIN_RATE_PER_3DB, MINUS_3DB_RATIO

MIN_GAIN = 0.10  # accepted effects lower the acceleration RMSE by at least 10 %
MAX_DELTA_BIC = -10.0  # ... and the BIC by at least 10 ("very strong" evidence)
CRUSH_TOLERANCE = 0.10  # held-out crush RMSE may not grow by more than 10 % ...
CRUSH_TOLERANCE_M = 0.002  # ... plus 2 mm
PAIRS = 2  # the best accepted effect is paired with this many runners-up
LINEAR_SWARMS = 3  # independent PSO refits of the linear chain (exact and cheap to simulate)
DEFAULT_SUBSTEPS = 4  # stepping substeps: converged to ~0.5 m/s² for the library's laws
SENSITIVITY_STEP = 0.02  # relative step of k and c for the first-order evidence
PAIR_ITERATION_FRACTION = 0.5  # pairs start from a fitted single: half the PSO iterations
SWARM_SPREAD = 0.5  # decades of k and c around the warm start in the initial swarm
SWARM_SEED_OFFSET = 7919  # the initial swarm's draws differ from the swarm's own
LM_ITERATIONS = 30  # Levenberg-Marquardt polish of every PSO result ...
LM_PRUNE = ((5, 2), (10, 1))  # ... from several starts: the best 2 per model after 5, 1 after 10
LM_MAX_DAMPING = 1e6  # an LM start whose damping grows beyond this has converged
LM_LAMBDAS = (1e-2, 1e-1, 1.0, 10.0)  # trial dampings per iteration, times the current one


@dataclass
class Evidence:
    """First-order evidence for one effect at the linear reference.

    explained: share of the residual energy its response direction explains beyond re-tuning
    k and c (0..1; ``chance`` = 1/N_eff is what any one direction takes from noise); probe:
    the effect parameters of that direction; signal: the model signal the effect's signature
    follows, with its cross-correlation with the residual and whether that is outside the
    bounds. The rank orders by score = max(explained, signal_r² if outside the bounds).
    """

    effect: str
    explained: float
    probe: dict
    signal: str
    signal_r: float
    signal_outside: bool
    chance: float = 0.0
    rank: int = 0

    @property
    def score(self) -> float:
        return max(self.explained, self.signal_r ** 2 if self.signal_outside else 0.0)

    def to_json(self) -> dict:
        return dict(vars(self), score=self.score)


@dataclass(eq=False)  # candidates are compared by identity
class Candidate:
    """One fitted model: the linear chain plus ``model.effects``."""

    model: ExtendedModel
    x: np.ndarray
    metrics: dict
    response: SimResult
    pso: PsoResult | None = None
    crush_rmse_m: float | None = None  # held-out: body travel vs measured deformation
    gain: float = 0.0  # 1 - error / reference error
    delta_bic: float = 0.0
    qualified: bool = False
    accepted: bool = False
    reasons: list[str] = field(default_factory=list)
    evidence: Evidence | None = None

    @property
    def name(self) -> str:
        return self.model.name

    @property
    def error(self) -> float:
        return float(self.metrics['error'])

    @property
    def effects(self) -> tuple[Effect, ...]:
        return self.model.effects

    @property
    def n_extra(self) -> int:
        return self.model.n_params - self.model.n_base

    def effect_params(self) -> dict:
        """{effect: {param: {value, unit, meaning}}}."""
        _, eff = self.model.split(self.x)
        return {e.name: e.describe(eff[e.name][0]) for e in self.effects}

    def to_json(self) -> dict:
        out = {'effect': self.name, 'effects': [e.name for e in self.effects],
               'error': self.error, 'gain_pct': 100.0 * self.gain, 'delta_bic': self.delta_bic,
               'crush_rmse_m': self.crush_rmse_m, 'qualified': self.qualified,
               'accepted': self.accepted, 'reasons': self.reasons,
               'parameters': self.model.parameters(self.x),
               'effect_parameters': self.effect_params(), 'metrics': self.metrics}
        if self.pso is not None:
            out['pso'] = {'nit': self.pso.nit, 'nfev': self.pso.nfev,
                          'history': [float(h) for h in self.pso.history],
                          'on_bound': [str(n) for n in self.pso.on_bound]}
        if self.evidence is not None:
            out['evidence'] = self.evidence.to_json()
        return out


@dataclass
class DiagnosisResult:
    """What ``run_diagnosis`` found. status: 'none_needed', 'explained', 'partially_explained',
    'ambiguous' (several effects explain it equally well; none accepted) or 'unexplained';
    message says it in words. cfc: the filter class applied to the model responses (None:
    unfiltered)."""

    problem: FitProblem
    baseline: FitResult
    baseline_x: np.ndarray
    reference: Candidate
    before: res.ResidualAnalysis
    after: res.ResidualAnalysis | None
    evidence: list[Evidence]
    candidates: list[Candidate]
    extended: Candidate | None
    status: str
    message: str
    substeps: int
    timings: dict
    ambiguous: list[str] = field(default_factory=list)
    cfc: int | None = None

    @property
    def identified_effects(self) -> list[str]:
        return [e.name for e in self.extended.effects] if self.extended else []

    @property
    def effects(self) -> tuple[Effect, ...]:
        return self.extended.effects if self.extended else ()

    @property
    def extended_x(self) -> np.ndarray:
        """The accepted model's parameter vector (the reference's k, c when none is accepted)."""
        return self.extended.x if self.extended else self.reference.x

    @property
    def extended_model(self) -> ExtendedModel:
        return self.extended.model if self.extended else self.reference.model

    def effect_params(self) -> dict:
        return self.extended.effect_params() if self.extended else {}

    def best_candidate(self) -> Candidate | None:
        singles = [c for c in self.candidates if len(c.effects) == 1]
        return min(singles, key=lambda c: c.error) if singles else None

    def to_json(self) -> dict:
        base = dict(self.baseline.metrics)
        base.update({'error': self.baseline.error, 'parameters': self.baseline.parameters,
                     'on_bound': self.baseline.on_bound,
                     'wall_time_s': self.baseline.wall_time_s})
        final = self.extended or self.reference
        ext = dict(final.metrics)
        ext.update({'error': final.error, 'effects': self.identified_effects,
                    'parameters': final.model.parameters(final.x),
                    'effect_parameters': final.effect_params(),
                    'error_change_pct': 100.0 * (final.error / self.baseline.error - 1.0)})
        return {
            'status': self.status,
            'message': self.message,
            'error_definition': 'RMSE of vehicle-body acceleration, model vs ACD, m/s², over the '
                                'ACD window on the model grid',
            'baseline': base,
            'linear_reference': {'error': self.reference.error,
                                 'parameters': self.reference.model.parameters(self.reference.x),
                                 'note': 'best linear chain found with the candidates\' budget'},
            'extended': ext,
            'identified_effects': self.identified_effects,
            'ambiguous_between': self.ambiguous,
            'model_filter_cfc': self.cfc,
            'residual_before': self.before.to_json(),
            'residual_after': self.after.to_json() if self.after else None,
            'evidence': [e.to_json() for e in self.evidence],
            'candidates': [c.to_json() for c in self.candidates],
            'acceptance': {'min_gain_pct': 100 * MIN_GAIN, 'max_delta_bic': MAX_DELTA_BIC,
                           'crush_tolerance': CRUSH_TOLERANCE,
                           'crush_tolerance_m': CRUSH_TOLERANCE_M,
                           'n_eff': self.before.noise.n_eff,
                           'n_eff_method': self.before.noise.method},
            'library': [{'effect': e.name, 'meaning': e.meaning, 'kind': e.kind,
                         'parameters': [vars(p) for p in e.params]} for e in library()],
            'pso': {'particles': self.problem.pso.particles,
                    'iterations': self.problem.pso.iterations, 'seed': self.problem.pso.seed},
            'substeps': self.substeps,
            'timings_s': self.timings,
            'acd': {'source': self.problem.acd.source,
                    'impact_speed_mps': self.problem.acd.impact_speed_mps,
                    'test_mass_kg': self.problem.acd.test_mass_kg},
        }


# ------------------------------------------------------------------------------ the steps

def _seed(problem: FitProblem, offset: int) -> int | None:
    return None if problem.pso.seed is None else problem.pso.seed + offset


def _initial_swarm(model: ExtendedModel, warm: np.ndarray, particles: int, seed) -> np.ndarray:
    """A swarm around a fitted chain: the warm rows first, then k and c of warm[0] scattered by
    SWARM_SPREAD decades (log-normal), effect parameters uniform over their search ranges."""
    warm = np.atleast_2d(warm)[:particles]
    n = particles - warm.shape[0]
    if n <= 0:
        return warm
    rng = np.random.default_rng(None if seed is None else seed + SWARM_SEED_OFFSET)
    lo, hi = _to_search(model, model.lower), _to_search(model, model.upper)
    z = lo + (hi - lo) * rng.random((n, lo.size))
    base = _to_search(model, warm[0])
    nb = model.n_base
    z[:, :nb] = base[None, :nb] + SWARM_SPREAD * rng.standard_normal((n, nb))
    return np.vstack([warm, _to_original(model, np.clip(z, lo, hi))])


def _fit_many(models: list[ExtendedModel], starts: list[np.ndarray], seeds: list,
              progress: Callable | None, label: str,
              iterations: int | None = None) -> list[tuple[np.ndarray, PsoResult]]:
    """PSO of every model in lockstep (one batch simulation of all swarms per iteration), then
    Levenberg-Marquardt from each swarm's best. starts: warm-start rows (M, D) per model."""
    opts = models[0].problem.pso
    if iterations is not None:
        opts = replace(opts, iterations=iterations)
    swarms = [Swarm(m.lower, m.upper, replace(opts, log_space=m.log_space, seed=s),
                    names=m.names, x0=_initial_swarm(m, x0, opts.particles, s))
              for m, x0, s in zip(models, starts, seeds)]
    while not swarms[0].done:
        sims = simulate_models(models, [sw.ask() for sw in swarms])
        for sw, m, sim in zip(swarms, models, sims):
            sw.tell(m.problem.score(sim))
        if progress is not None:
            progress(label, swarms[0].iteration, opts.iterations)
    # LM from the swarm's best and from every warm start: where an effect is switched off its
    # gradient is zero, so only a start with the effect active can adapt k and c to it
    multi, owner, xs = [], [], []
    for i, (m, sw, x0) in enumerate(zip(models, swarms, starts)):
        for row in np.vstack([sw.best_x[None], np.atleast_2d(x0)]):
            multi.append(m)
            owner.append(i)
            xs.append(row)
    polished, costs = _polish(multi, xs, LM_ITERATIONS, progress, label + ' (polish)', owner)
    best = {}
    for i, x, cst in zip(owner, polished, costs):
        if i not in best or cst < best[i][1]:
            best[i] = (x, cst)
    return [(best[i][0], sw.result()) for i, sw in enumerate(swarms)]


def _to_search(model: ExtendedModel, x: np.ndarray) -> np.ndarray:
    z = np.array(x, float)
    log = np.array(model.log_space, bool)
    z[..., log] = np.log10(z[..., log])
    return z


def _to_original(model: ExtendedModel, z: np.ndarray) -> np.ndarray:
    x = np.array(z, float)
    log = np.array(model.log_space, bool)
    x[..., log] = 10.0 ** x[..., log]
    return np.clip(x, model.lower, model.upper)


def _polish(models: list[ExtendedModel], xs: list[np.ndarray], iterations: int,
            progress: Callable | None, label: str,
            groups: list | None = None) -> tuple[list[np.ndarray], list[float]]:
    """Levenberg-Marquardt from each start xs[i] of models[i], in the PSO's search space (log10
    for k and c); returns the end points and their objectives.

    Jacobians by forward differences and LM_LAMBDAS trial steps per iteration, the rows of all
    starts in one batch simulation; a step is kept only if the model's objective
    (problem.score) improves, so no start gets worse. Bounds are respected by clipping.
    groups: an id per start (the model it belongs to): after LM_PRUNE[j][0] iterations only the
    LM_PRUNE[j][1] best starts of each group go on (successive halving). A start whose damping
    reaches its ceiling has converged and stops.
    """
    prob = models[0].problem
    tg = prob.target
    mask = tg.mask
    groups = list(range(len(models))) if groups is None else list(groups)
    z = [_to_search(m, x) for m, x in zip(models, xs)]
    lo = [_to_search(m, m.lower) for m in models]
    hi = [_to_search(m, m.upper) for m in models]
    sims = simulate_models(models, [x[None] for x in xs])
    cost = [float(m.problem.score(sm)[0]) for m, sm in zip(models, sims)]
    resid = [sm.body_accel_mps2[0, mask] - tg.accel_mps2[mask] for sm in sims]
    damping = [1e-2] * len(models)
    active = list(range(len(models)))
    for it in range(iterations):
        for at, keep in LM_PRUNE:
            if it == at:
                active = [i for i in active
                          if sorted(cost[j] for j in active if groups[j] == groups[i]).index(cost[i])
                          < keep]
        active = [i for i in active if damping[i] < LM_MAX_DAMPING]
        if not active:
            break
        steps = {i: np.where(z[i] + 1e-3 * (hi[i] - lo[i]) <= hi[i], 1e-3, -1e-3)
                 * (hi[i] - lo[i]) for i in active}
        jac_sims = simulate_models([models[i] for i in active],
                                   [_to_original(models[i], z[i][None] + np.diag(steps[i]))
                                    for i in active])
        trials = {}
        for i, sm in zip(active, jac_sims):
            jac = (sm.body_accel_mps2[:, mask] - tg.accel_mps2[mask] - resid[i]).T / steps[i]
            jac = np.where(sm.stable[None, :], jac, 0.0)
            jtj = jac.T @ jac
            g = jac.T @ resid[i]
            scale = np.diag(np.diag(jtj) + 1e-12 * max(np.trace(jtj), 1e-300))
            rows = []
            for lam in damping[i] * np.array(LM_LAMBDAS):
                try:
                    dz = -np.linalg.solve(jtj + lam * scale, g)
                except np.linalg.LinAlgError:
                    dz = np.zeros_like(g)
                rows.append(np.clip(z[i] + dz, lo[i], hi[i]))
            trials[i] = np.array(rows)
        trial_sims = simulate_models([models[i] for i in active],
                                     [_to_original(models[i], trials[i]) for i in active])
        for i, sm in zip(active, trial_sims):
            sc = models[i].problem.score(sm)
            j = int(np.argmin(sc))
            if sc[j] < cost[i]:
                z[i], cost[i] = trials[i][j], float(sc[j])
                resid[i] = sm.body_accel_mps2[j, mask] - tg.accel_mps2[mask]
                damping[i] = max(damping[i] * LM_LAMBDAS[j] / 10.0, 1e-6)
            else:
                damping[i] *= 100.0
        if progress is not None:
            progress(label, it + 1, iterations)
    return [_to_original(m, zz) for m, zz in zip(models, z)], cost


def _crush_rmse(problem: FitProblem, sim: SimResult) -> float | None:
    """Held-out check: model body travel x1 vs the measured deformation (double integral of the
    pulse for barrier tests), m. None without measured deformation."""
    tg = problem.target
    if tg.deformation_m is None:
        return None
    m = tg.mask
    return float(np.sqrt(np.mean((sim.x[0, m, 0] - tg.deformation_m[m]) ** 2)))


def _candidate(model: ExtendedModel, x, sim: SimResult, pso=None) -> Candidate:
    return Candidate(model, np.asarray(x, float), evaluate(model.problem, sim), sim, pso,
                     _crush_rmse(model.problem, sim))


def _finish(models, fits) -> list[Candidate]:
    sims = simulate_models(models, [x for x, _ in fits])
    return [_candidate(m, x, s, r) for m, (x, r), s in zip(models, fits, sims)]


def _analysis(problem: FitProblem, cand: Candidate, noise: res.Noise,
              times: tuple[float, float]) -> res.ResidualAnalysis:
    tg = problem.target
    m = tg.mask
    r = tg.accel_mps2[m] - cand.response.body_accel_mps2[0][m]
    return res.analyse(tg.t_s[m], r, res.model_signals(cand.response, 0, m), noise, times)


def _probes(effect: Effect, problem: FitProblem, reference: Candidate) -> np.ndarray:
    """The effect's probe parameter sets, scaled to the reference response."""
    comp = reference.response.compression_m()[0]
    k = reference.x[:problem.chain.n_elements]
    scales = {'max_compression_m': float(comp.max()),
              'max_spring_force_N': float(np.abs(comp * k[None, :]).max())}
    return np.array([effect.clip(p) for p in effect.probes(scales)])


def _evidence(problem: FitProblem, reference: Candidate, analysis: res.ResidualAnalysis,
              effects: tuple[Effect, ...]) -> list[Evidence]:
    """First-order evidence of each effect at the reference (see the module docstring)."""
    tg = problem.target
    m = tg.mask
    r = analysis.residual_mps2
    x_ref = reference.x[:reference.model.n_base]
    linear = reference.model.with_effects(())
    steps = np.repeat(x_ref[None], x_ref.size + 1, axis=0)
    steps[1:] *= 1.0 + SENSITIVITY_STEP * np.eye(x_ref.size)
    sims = simulate_models([linear], [steps])[0].body_accel_mps2[:, m]
    lin = (sims[1:] - sims[0]).T  # (N, 2E): response to a 2 % change of each k and c
    basis, _ = np.linalg.qr(lin / np.maximum(np.linalg.norm(lin, axis=0), 1e-300))
    r_perp = r - basis @ (basis.T @ r)
    energy = float(r @ r) or 1.0
    probes = {e.name: _probes(e, problem, reference) for e in effects}
    # law probes against the law-free row of the same stepping run, transforms against their
    # zero shift; both filtered like the data
    laws = [e for e in effects if e.kind == 'law']
    rows, blocks = [x_ref], []
    for e in laws:
        blocks.append((len(rows), len(rows) + len(probes[e.name])))
        rows += [x_ref] * len(probes[e.name])
    k, c = problem.split(np.array(rows))
    step = simulate_stepping(problem.chain, k, c, linear.scenario,
                             [e.law(linear.context) for e in laws],
                             [probes[e.name] for e in laws], blocks)
    step_acc = step.body_accel_mps2
    if linear.cfc is not None:
        step_acc = filter_body(step_acc, problem.scenario.dt_s, linear.cfc)
    out = []
    for e in effects:
        if e.kind == 'law':
            a, b = blocks[laws.index(e)]
            null, resp, stable = step_acc[0, m], step_acc[a:b, m], step.stable[a:b]
        else:
            mdl = linear.with_effects((e,))
            sim = mdl.simulate(np.array([mdl.vector(x_ref)] +
                                        [mdl.vector(x_ref, {e.name: p}) for p in probes[e.name]]))
            acc = sim.body_accel_mps2[:, m]
            null, resp, stable = acc[0], acc[1:], sim.stable[1:]
        best, best_probe = 0.0, probes[e.name][0]
        for j in range(resp.shape[0]):
            d = resp[j] - null
            if not stable[j] or not np.any(d):
                continue
            d_perp = d - basis @ (basis.T @ d)
            proj = float(r_perp @ d_perp)
            nn = float(d_perp @ d_perp)
            share = proj * proj / (nn * energy) if nn > 0 and proj > 0 else 0.0
            if share > best:
                best, best_probe = share, probes[e.name][j]
        xc = analysis.xcorr.get(e.signal, {'r': 0.0, 'outside': False})
        out.append(Evidence(e.name, float(best), dict(zip(e.param_names, map(float, best_probe))),
                            e.signal, float(xc['r']), bool(xc['outside']),
                            chance=1.0 / analysis.noise.n_eff))
    for rank, ev in enumerate(sorted(out, key=lambda ev: -ev.score), start=1):
        ev.rank = rank
    return sorted(out, key=lambda ev: ev.rank)


def _compare(cand: Candidate, ref: Candidate, n_eff: float) -> tuple[float, float]:
    """(gain 1 - error/ref error, BIC change on N_eff for the extra parameters) of cand vs ref."""
    extra = cand.n_extra - ref.n_extra
    ratio = max(cand.error / ref.error, 1e-12) if ref.error > 0 else 1.0
    return 1.0 - ratio, float(2.0 * n_eff * np.log(ratio) + extra * np.log(n_eff))


def _judge(cand: Candidate, ref: Candidate, n_eff: float) -> tuple[bool, list[str]]:
    """Does ``cand`` clearly improve on ``ref``? (gain, BIC on N_eff, held-out crush)."""
    gain, dbic = _compare(cand, ref, n_eff)
    extra = cand.n_extra - ref.n_extra
    reasons, ok = [], True
    if gain < MIN_GAIN:
        ok = False
        reasons.append(f'error {cand.error:.2f} vs {ref.error:.2f} m/s² of {ref.name}: '
                       f'{-100 * gain:+.1f} %, needs {-100 * MIN_GAIN:.0f} % or better')
    if dbic > MAX_DELTA_BIC:
        ok = False
        reasons.append(f'BIC {dbic:+.1f} against {ref.name} on N_eff = {n_eff:.0f} for {extra} '
                       f'extra parameter(s), needs {MAX_DELTA_BIC:+.0f} or less')
    if cand.crush_rmse_m is not None and ref.crush_rmse_m is not None:
        limit = ref.crush_rmse_m * (1.0 + CRUSH_TOLERANCE) + CRUSH_TOLERANCE_M
        if cand.crush_rmse_m > limit:
            ok = False
            reasons.append(f'held-out crush RMSE {1e3 * cand.crush_rmse_m:.1f} mm, worse than '
                           f'{1e3 * ref.crush_rmse_m:.1f} mm of {ref.name}')
    if ok:
        crush = ('' if cand.crush_rmse_m is None else
                 f', held-out crush RMSE {1e3 * cand.crush_rmse_m:.1f} mm (was '
                 f'{1e3 * ref.crush_rmse_m:.1f})')
        reasons.append(f'{-100 * gain:+.1f} % error and BIC {dbic:+.1f} against {ref.name}{crush}')
    return ok, reasons


def _pairs(problem, chosen: Candidate, singles: list[Candidate], reference: Candidate,
           noise: res.Noise, progress) -> tuple[Candidate, list[Candidate]]:
    """Fit ``chosen`` paired with the best other singles, and ``chosen`` alone once more with
    the same effort (so a pair is not credited with what more fitting alone gives). Returns the
    (possibly improved) chosen single and the judged pairs."""
    # a second effect must pay MIN_GAIN on top of the first: one that gains less than half of
    # that on its own is not tried
    others = sorted((c for c in singles if c is not chosen and c.gain >= 0.5 * MIN_GAIN),
                    key=lambda c: c.error)[:PAIRS]
    if not others:
        return chosen, []
    first = chosen.effects[0].name
    kc, eff_a = chosen.model.split(chosen.x)
    models = [chosen.model]
    starts = [np.array([chosen.x, chosen.model.vector(reference.x, {first: eff_a[first][0]})])]
    for other in others:
        second = other.effects[0].name
        mdl = chosen.model.with_effects(chosen.effects + other.effects)
        _, eff_b = other.model.split(other.x)
        models.append(mdl)
        starts.append(np.array([mdl.vector(kc[0], {first: eff_a[first][0]}),
                                mdl.vector(kc[0], {first: eff_a[first][0],
                                                   second: eff_b[second][0]})]))
    iterations = max(1, int(round(PAIR_ITERATION_FRACTION * problem.pso.iterations)))
    fitted = _finish(models, _fit_many(models, starts,
                                       [_seed(problem, 20 + i) for i in range(len(models))],
                                       progress, 'pairs', iterations))
    again, pairs = fitted[0], fitted[1:]
    if again.error < chosen.error:  # the same single, fitted further: it replaces the first fit
        again.evidence = chosen.evidence
        again.gain, again.delta_bic = _compare(again, reference, noise.n_eff)
        again.qualified, again.reasons = _judge(again, reference, noise.n_eff)
        singles[singles.index(chosen)] = again
        chosen = again
    for pair, other in zip(pairs, others):  # each effect must pay for itself
        ok_a, why_a = _judge(pair, chosen, noise.n_eff)
        ok_b, why_b = _judge(pair, other, noise.n_eff)
        pair.gain, pair.delta_bic = _compare(pair, reference, noise.n_eff)
        pair.qualified, pair.reasons = ok_a and ok_b, why_a + why_b
    # ablation: each effect of a pair switched off at the pair's optimum and the rest refitted;
    # a second effect may only have opened a way out of the single's local minimum
    passed = [p for p in pairs if p.qualified]
    if passed:
        singles_of = [(p, i) for p in passed for i in range(2)]
        models = [p.model.with_effects((p.effects[i],)) for p, i in singles_of]
        starts = []
        for (p, i), mdl in zip(singles_of, models):
            kc, eff = p.model.split(p.x)
            name = p.effects[i].name
            starts.append(mdl.vector(kc[0], {name: eff[name][0]}))
        xs, _ = _polish(models, starts, LM_ITERATIONS, progress, 'pairs (ablation)')
        ablated = _finish(models, [(x, None) for x in xs])
        for (p, i), single in zip(singles_of, ablated):
            ok, why = _judge(p, single, noise.n_eff)
            p.reasons += [f'{p.effects[1 - i].name} switched off and refitted: ' + w for w in why]
            p.qualified &= ok
            if single.effects[0].name == first and single.error < chosen.error:
                single.evidence = chosen.evidence
                single.gain, single.delta_bic = _compare(single, reference, noise.n_eff)
                single.qualified, single.reasons = _judge(single, reference, noise.n_eff)
                single.reasons.append('refitted from a pair with the other effect switched off')
                singles[singles.index(chosen)] = single
                chosen = single
    return chosen, pairs


def data_cfc(problem: FitProblem) -> int | None:
    """CFC class the ACD acceleration was filtered with (metadata 'accel_cfc'), if the model grid
    is fine enough to apply it to the model too; None otherwise (the model stays unfiltered)."""
    text = problem.acd.metadata.get('accel_cfc')
    try:
        cfc = int(float(text)) if text else None
    except ValueError:
        return None
    if cfc not in CFC_CLASSES:
        return None
    if 1.0 / problem.scenario.dt_s < MIN_RATE_PER_3DB * MINUS_3DB_RATIO * cfc:
        return None
    return cfc


def run_diagnosis(problem: FitProblem, *, effects: tuple[Effect, ...] | None = None,
                  substeps: int = DEFAULT_SUBSTEPS, baseline: FitResult | None = None,
                  progress: Callable[[str, int, int], None] | None = None) -> DiagnosisResult:
    """Diagnose which effect of ``effects`` (default: the whole library) the linear chain of
    ``problem`` lacks. baseline: a FitResult of ``problem`` to reuse instead of fitting.
    progress(stage, iteration, iterations) is called after every PSO iteration.

    Returns the baseline and extended parameter vectors (``baseline_x``, ``extended_x``), the
    accepted effect objects (``effects``) with their fitted parameters (``effect_params()``),
    and the evidence, candidates, residual analyses and a verdict (``status``, ``message``).
    """
    effects = tuple(library() if effects is None else effects)
    if not effects:
        raise InputError('effects: the library to diagnose with is empty')
    clock = {}
    start = time.perf_counter()
    if baseline is None:
        baseline = fit(problem, progress=None if progress is None else
                       (lambda it, best: progress('baseline', it, problem.pso.iterations)))
    x_b = problem.vector(baseline.parameters)
    clock['baseline_s'] = time.perf_counter() - start

    t0 = time.perf_counter()
    cfc = data_cfc(problem)
    linear = ExtendedModel(problem, (), substeps, cfc)
    base_cand = _candidate(linear, x_b, linear.simulate(x_b))  # filtered like the data
    # the linear chain is cheap to simulate: it gets LINEAR_SWARMS independent refits
    controls = _finish([linear] * LINEAR_SWARMS,
                       _fit_many([linear] * LINEAR_SWARMS, [x_b[None]] * LINEAR_SWARMS,
                                 [_seed(problem, 100 + i) for i in range(LINEAR_SWARMS)],
                                 progress, 'linear refit'))
    reference = min([base_cand] + controls, key=lambda c: c.error)
    clock['linear_refit_s'] = time.perf_counter() - t0

    tg = problem.target
    m = tg.mask
    noise = res.estimate_noise(problem.acd, problem.scenario.dt_s, int(m.sum()))
    times = res.phase_times(tg.t_s[m], tg.accel_mps2[m], problem.v0_mps,
                            None if tg.deformation_m is None else tg.deformation_m[m])
    t0 = time.perf_counter()
    before = _analysis(problem, reference, noise, times)
    evidence = _evidence(problem, reference, before, effects)
    by_name = {ev.effect: ev for ev in evidence}
    clock['evidence_s'] = time.perf_counter() - t0

    t0 = time.perf_counter()
    x_ref = reference.x[:linear.n_base]
    # warm starts: the reference with the effect off and at each probe, and the other linear
    # fits (other local optima) with the effect at its best probe
    others = [c.x for c in [base_cand] + controls if c is not reference]
    models = [linear.with_effects((e,)) for e in effects]
    starts = [np.array([mdl.vector(x_ref)]
                       + [mdl.vector(x_ref, {e.name: p}) for p in _probes(e, problem, reference)]
                       + [mdl.vector(x, {e.name: list(by_name[e.name].probe.values())})
                          for x in others])
              for mdl, e in zip(models, effects)]
    singles = _finish(models, _fit_many(models, starts, [_seed(problem, 2 + i) for i in
                                                          range(len(models))],
                                        progress, 'candidates'))
    for cand in singles:
        cand.evidence = by_name[cand.effects[0].name]
    # the k and c of every candidate start a linear fit too, so the linear chain gets at least
    # the starts any candidate got: the reference is the best linear chain found anywhere
    lin_x, _ = _polish([linear] * len(singles), [c.x[:linear.n_base] for c in singles],
                       LM_ITERATIONS, progress, 'linear refit (polish)')
    lin_parts = _finish([linear] * len(singles), [(x, None) for x in lin_x])
    best_linear = min([reference] + lin_parts, key=lambda c: c.error)
    if best_linear is not reference:
        best_linear.reasons.append('linear chain refitted from the k and c of a candidate')
        reference = best_linear
        before = _analysis(problem, reference, noise, times)
    for cand in singles:
        cand.gain, cand.delta_bic = _compare(cand, reference, noise.n_eff)
        cand.qualified, cand.reasons = _judge(cand, reference, noise.n_eff)
    clock['candidates_s'] = time.perf_counter() - t0

    t0 = time.perf_counter()
    candidates = list(singles)
    qualified = sorted((c for c in singles if c.qualified), key=lambda c: c.error)
    chosen = qualified[0] if qualified else None
    rivals = [c for c in qualified[1:] if c.error * (1.0 - MIN_GAIN) <= chosen.error]
    ambiguous = [chosen] + rivals if rivals else []
    for c in ambiguous:  # the data cannot tell them apart: accept none of them
        c.reasons.append('explains the residual about as well as ' + ', '.join(
            o.name for o in ambiguous if o is not c) + f' (errors within {100 * MIN_GAIN:.0f} %): '
            'the data cannot tell them apart')
    if ambiguous:
        chosen = None
    if chosen is not None and _analysis(problem, chosen, noise, times).structured:
        chosen, pairs = _pairs(problem, chosen, singles, reference, noise, progress)
        candidates = list(singles) + pairs
        best_pair = min((p for p in pairs if p.qualified), key=lambda c: c.error, default=None)
        if best_pair is not None:
            chosen = best_pair
    clock['pairs_s'] = time.perf_counter() - t0

    extended = chosen
    after = None
    if extended is not None:
        extended.accepted = True
        names = {e.name for e in extended.effects}
        for c in singles:
            c.accepted = c.effects[0].name in names
        after = _analysis(problem, extended, noise, times)
    status, message = _verdict(before, after, extended, singles, reference, ambiguous)
    clock['total_s'] = time.perf_counter() - start
    return DiagnosisResult(problem, baseline, x_b, reference, before, after, evidence,
                           candidates, extended, status, message, substeps, clock,
                           [c.name for c in ambiguous], cfc)


def _verdict(before, after, extended, singles, reference, ambiguous) -> tuple[str, str]:
    best = min(singles, key=lambda c: c.error)
    gain = f'{-100 * best.gain:+.1f} %'
    if ambiguous:
        return 'ambiguous', (
            'The residual is explained, but not uniquely: ' + ', '.join(
                f'{c.name} ({c.error:.2f} m/s², {-100 * c.gain:+.1f} %)' for c in ambiguous) +
            f' against {reference.error:.2f} m/s² of the linear chain fit the data about equally '
            f'well (within {100 * MIN_GAIN:.0f} %), so none is accepted.')
    if extended is None:
        if not before.structured:
            return 'none_needed', (
                f'No effect needed: the linear chain leaves a residual at the noise level '
                f'({before.summary()}); no candidate pays for its parameters (best: '
                f'{best.name}, {gain}).')
        return 'unexplained', (
            f'The residual is structured ({before.summary()}) but no effect in the library '
            f'explains it: the best candidate, {best.name}, would change the error by {gain} '
            f'({best.error:.2f} vs {reference.error:.2f} m/s²) and is not accepted: '
            f'{best.reasons[0]}.')
    names = ' + '.join(e.name for e in extended.effects)
    change = (f'error {reference.error:.2f} -> {extended.error:.2f} m/s² '
              f'({-100 * (1 - extended.error / reference.error):+.1f} %)')
    if after is not None and not after.structured:
        return 'explained', (f'{names} explains the residual: {change}; what remains is at '
                             f'the noise level ({after.summary()}).')
    return 'partially_explained', (f'{names} explains part of the residual: {change}; what '
                                   f'remains is still structured ({after.summary()}).')


# ------------------------------------------------------------------------------ the report

def _figures(result: DiagnosisResult) -> list[tuple[str, float | None, float | None]]:
    """(label, baseline, extended) rows of the before/after table."""
    base = result.baseline.metrics
    ext = (result.extended or result.reference).metrics

    def get(m, *keys):
        for k in keys:
            m = m.get(k) if isinstance(m, dict) else None
        return m

    rows = [('error: RMSE body acceleration (m/s²)', result.baseline.error, ext['error']),
            ('deformation RMSE (m)', base.get('deformation_rmse_m'), ext.get('deformation_rmse_m')),
            ('peak acceleration error (%)', get(base, 'peak_errors_pct', 'peak_accel_mps2'),
             get(ext, 'peak_errors_pct', 'peak_accel_mps2')),
            ('dynamic crush error (%)', get(base, 'peak_errors_pct', 'dynamic_crush_m'),
             get(ext, 'peak_errors_pct', 'dynamic_crush_m')),
            ('ISO/TS 18571 rating', get(base, 'iso18571', 'overall'), get(ext, 'iso18571', 'overall')),
            ('rebound velocity (m/s)', get(base, 'pulse', 'rebound_velocity_mps', 'model'),
             get(ext, 'pulse', 'rebound_velocity_mps', 'model')),
            ('restitution', get(base, 'pulse', 'restitution', 'model'),
             get(ext, 'pulse', 'restitution', 'model'))]
    return rows


def _data_value(result: DiagnosisResult, key: str):
    pulse = result.baseline.metrics.get('pulse', {})
    row = pulse.get(key)
    return row.get('data') if isinstance(row, dict) else None


def _num(v, fmt='.3g') -> str:
    return '-' if v is None else format(v, fmt)


def summary_lines(result: DiagnosisResult) -> list[str]:
    """The verdict, the evidence, the candidates and the before/after figures, for a terminal."""
    final = result.extended or result.reference
    out = [f'diagnosis: {result.status}', f'  {result.message}', '',
           f'residual of the linear chain: {result.before.summary()}',
           'evidence (first-order share of the residual | signature signal r | score):']
    for ev in result.evidence:
        out.append(f'  {ev.rank}. {ev.effect:<24} {ev.explained:6.3f} | {ev.signal} '
                   f'r = {ev.signal_r:+.2f}{" (outside bounds)" if ev.signal_outside else ""} '
                   f'| {ev.score:.3f}')
    out.append(f'candidates (refit; linear reference {result.reference.error:.3f} m/s²):')
    for c in result.candidates:
        mark = 'ACCEPTED' if c.accepted and c is result.extended else (
            'accepted' if c.accepted else 'rejected')
        out.append(f'  {c.name:<42} {c.error:8.3f} m/s² {-100 * c.gain:+7.1f} %  '
                   f'BIC {c.delta_bic:+7.1f}  {mark}')
    if result.extended is not None:
        out.append('fitted effect parameters:')
        for eff, params in result.effect_params().items():
            for name, p in params.items():
                out.append(f'  {eff}.{name} = {p["value"]:.4g} {p["unit"]}  ({p["meaning"]})')
    out.append(f"{'':<40}{'baseline':>12}{'extended':>12}{'data':>10}")
    for label, b, e in _figures(result):
        key = {'rebound velocity (m/s)': 'rebound_velocity_mps',
               'restitution': 'restitution'}.get(label)
        data = _data_value(result, key) if key else None
        out.append(f'{label:<40}{_num(b, ".4g"):>12}{_num(e, ".4g"):>12}{_num(data, ".4g"):>10}')
    out.append(f'extended model: {final.name}; {result.timings["total_s"]:.1f} s '
               f'({result.problem.pso.particles} particles x {result.problem.pso.iterations} '
               f'iterations per fit, seed {result.problem.pso.seed}, {result.substeps} substeps)')
    return out


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')  # files only, no display
    import matplotlib.pyplot as plt
    return plt


def _residual_plot(path: Path, result: DiagnosisResult) -> str:
    plt = _pyplot()
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8, 7))
    before, after = result.before, result.after
    noise = before.noise.rms_mps2
    t = before.t_s * 1e3
    ax.plot(t, before.residual_mps2, lw=1.0, label=f'linear chain (RMS {before.rms_mps2:.2f})')
    if after is not None:
        ax.plot(t, after.residual_mps2, lw=1.0,
                label=f'{result.extended.name} (RMS {after.rms_mps2:.2f})')
    if noise:
        ax.fill_between(t, -res.Z99 * noise, res.Z99 * noise, color='0.8',
                        label=f'noise ±2.58σ (σ = {noise:.2f})')
    ax.axhline(0.0, color='k', lw=0.5)
    ax.set(xlabel='time after contact [ms]', ylabel='residual data - model [m/s²]',
           title='Residual before and after')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    lag_ms = before.decimation * result.problem.scenario.dt_s * 1e3
    for analysis, label in ((before, 'linear chain'), (after, 'extended')):
        if analysis is None:
            continue
        lags = np.arange(1, analysis.acf.size + 1) * lag_ms
        ax2.plot(lags, analysis.acf, 'o-', ms=3, label=label)
    ax2.axhline(before.bound, color='r', ls='--', lw=0.8, label=f'±2.58/√N ({before.bound:.2f})')
    ax2.axhline(-before.bound, color='r', ls='--', lw=0.8)
    ax2.axhline(0.0, color='k', lw=0.5)
    ax2.set(xlabel=f'lag [ms] (residual decimated to every {lag_ms:g} ms)',
            ylabel='autocorrelation', title='Whiteness')
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def _candidate_plot(path: Path, result: DiagnosisResult) -> str:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 1.2 + 0.45 * len(result.candidates)))
    names = [c.name for c in result.candidates]
    errs = [c.error for c in result.candidates]
    colors = ['tab:green' if c.accepted else 'tab:gray' for c in result.candidates]
    ax.barh(names, errs, color=colors)
    ax.axvline(result.reference.error, color='k', lw=1.0, label='linear chain')
    ax.axvline(result.reference.error * (1 - MIN_GAIN), color='r', ls='--', lw=0.8,
               label=f'-{100 * MIN_GAIN:.0f} %')
    if result.before.noise.rms_mps2:
        ax.axvline(result.before.noise.rms_mps2, color='0.5', ls=':', label='noise RMS')
    ax.invert_yaxis()
    ax.set(xlabel='error: RMSE body acceleration [m/s²]', title='Candidate effects (green: accepted)')
    ax.legend(fontsize=8, loc='upper left', bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.3, axis='x')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def write_report(result: DiagnosisResult, folder) -> list[str]:
    """diagnosis.md and its PNG plots in ``folder`` (which must exist); returns the paths."""
    from mkm_ros.reporting.plots import response_plots

    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f'--report: {folder} is not a folder')
    prob = result.problem
    tg = prob.target
    curves = [('baseline (linear chain)', result.baseline.response)]
    if result.reference.error < result.baseline.error * 0.999:
        curves.append(('linear chain, refitted', result.reference.response))
    if result.extended is not None:
        curves.append((f'extended: {result.extended.name}', result.extended.response))
    # body travel x1: what the measured deformation (the pulse integrated twice) is
    files = response_plots(folder / 'diagnosis', tg.t_s, tg.accel_mps2, tg.deformation_m,
                           [(label, sim.t_s, sim.body_accel_mps2[0], sim.x[0, :, 0])
                            for label, sim in curves],
                           title=f'{Path(prob.acd.source).name}: {result.status}')
    files.append(_residual_plot(folder / 'diagnosis_residual.png', result))
    files.append(_candidate_plot(folder / 'diagnosis_candidates.png', result))
    md = folder / 'diagnosis.md'
    md.write_text(_markdown(result, [Path(f).name for f in files]), encoding='utf-8')
    return [str(md)] + files


def _markdown(result: DiagnosisResult, images: list[str]) -> str:
    prob = result.problem
    before = result.before
    lines = [f'# Diagnosis of {Path(prob.acd.source).name}', '',
             f'**{result.status.replace("_", " ")}**: {result.message}', '',
             '## Before and after', '',
             '| figure | baseline (`mkm fit`) | extended | data |', '|---|---:|---:|---:|']
    for label, b, e in _figures(result):
        key = {'rebound velocity (m/s)': 'rebound_velocity_mps',
               'restitution': 'restitution'}.get(label)
        data = _data_value(result, key) if key else None
        lines.append(f'| {label} | {_num(b, ".4g")} | {_num(e, ".4g")} | {_num(data, ".4g")} |')
    final = result.extended or result.reference
    lines += ['', f'Extended model: `{final.name}`. The linear chain refitted with the '
                  f'candidates\' budget reaches {result.reference.error:.3f} m/s²; effects are '
                  'judged against that.' + (f' Model accelerations are CFC {result.cfc} filtered '
                                            'like the data.' if result.cfc else ''), '']
    if result.extended is not None:
        lines += ['## Identified effect' + ('s' if len(result.extended.effects) > 1 else ''), '']
        for e in result.extended.effects:
            lines += [f'**{e.name}**: {e.meaning}.', '', '| parameter | value | unit | meaning |',
                      '|---|---:|---|---|']
            for name, p in result.effect_params()[e.name].items():
                lines.append(f'| {name} | {p["value"]:.4g} | {p["unit"]} | {p["meaning"]} |')
            lines.append('')
    lines += ['## Evidence', '', f'Residual of the linear chain: {before.summary()}.', '',
              f'Noise {_num(before.noise.rms_mps2, ".3f")} m/s² ({before.noise.method}), '
              f'N = {before.noise.n}, N_eff = {before.noise.n_eff:.0f}.', '',
              '| phase | from (ms) | to (ms) | RMS (m/s²) | share of residual energy | mean (m/s²) |',
              '|---|---:|---:|---:|---:|---:|']
    for name, ph in before.phases.items():
        lines.append(f'| {name} | {1e3 * ph.start_s:.0f} | {1e3 * ph.end_s:.0f} | '
                     f'{ph.rms_mps2:.2f} | {100 * ph.energy_share:.0f} % | {ph.mean_mps2:+.2f} |')
    lines += ['', '| model signal | cross-correlation | lag (ms) | outside ±2.58/√N |',
              '|---|---:|---:|---|']
    for name, xc in before.xcorr.items():
        lines.append(f'| {name} | {xc["r"]:+.2f} | {1e3 * xc["lag_s"]:+.0f} | '
                     f'{"yes" if xc["outside"] else "no"} |')
    lines += ['', 'First-order evidence (share of the residual energy the effect\'s response '
              f'explains beyond re-tuning k and c; chance level 1/N_eff = '
              f'{1 / before.noise.n_eff:.3f}):', '',
              '| rank | effect | share | probe | signature signal (r) |', '|---:|---|---:|---|---|']
    for ev in result.evidence:
        probe = ', '.join(f'{k} = {v:.3g}' for k, v in ev.probe.items())
        lines.append(f'| {ev.rank} | {ev.effect} | {ev.explained:.3f} | {probe} | '
                     f'{ev.signal} ({ev.signal_r:+.2f}) |')
    lines += ['', '## Candidates', '',
              '| model | error (m/s²) | vs linear | ΔBIC | held-out crush RMSE (mm) | accepted | why |',
              '|---|---:|---:|---:|---:|---|---|']
    for c in result.candidates:
        crush = '-' if c.crush_rmse_m is None else f'{1e3 * c.crush_rmse_m:.1f}'
        lines.append(f'| {c.name} | {c.error:.3f} | {-100 * c.gain:+.1f} % | {c.delta_bic:+.1f} | '
                     f'{crush} | {"yes" if c.accepted else "no"} | {"; ".join(c.reasons)} |')
    lines += ['', f'Accepted only with an error at least {100 * MIN_GAIN:.0f} % below the linear '
              f'chain (or, for a second effect, below the single), a BIC at least '
              f'{-MAX_DELTA_BIC:.0f} lower on N_eff, and a held-out crush (body travel against the '
              'measured deformation, never fitted) no worse.', '', '## Plots', '']
    lines += [f'![{name}]({name})' for name in images]
    t = result.timings
    lines += ['', f'PSO {prob.pso.particles} particles x {prob.pso.iterations} iterations per fit '
              f'(seed {prob.pso.seed}), Levenberg-Marquardt polish, {result.substeps} substeps; '
              f'{t["total_s"]:.1f} s in all.', '']
    return '\n'.join(lines)
