"""From a fit residual to a missing physical effect: ``run_diagnosis``, top to bottom.

1. Before: the linear chain fitted as ``mkm fit`` does (``fitting.fit.fit``), then polished
   (diagnosis.refit) from that fit and from a uniform chain of the data's equivalent stiffness
   k = m (v0 / C)². The best linear chain found anywhere in the diagnosis is the *reference*:
   the candidates' k and c start linear polishes too, and every gain is stated against it.
2. Floor and residual: the floor the data allow (diagnosis.floor: redundant sensors, else the
   pre-trigger record, else none) and the reference residual's structure (diagnosis.residual).
   A record with fewer than scales.MIN_CORRELATIONS residual correlation lengths after the pulse is
   ``insufficient_data``. A reference at the floor with a white residual needs no effect
   unless one of the library's is accepted all the same (step 4): a floor measured on a few
   pre-trigger samples tests with little power, a named effect against the chain with more.
3. Candidates: every library effect is fitted in the chain from its starts (the reference with
   the effect off and at its probes, the uniform chain and the anchor's chain at its first
   probe, an effect's own chain at every probe: a load path's crumple zone ahead of the
   engine, a time offset's uniform chain, an LM track of its own), all at once. An extended
   model that nothing moves beyond the effect switched off *is* the reference: every
   extended model nests the linear chain and never ends worse than it.
4. Judge (diagnosis.judge): gain, BIC on N_eff, bounds, signatures, a contact before t = 0
   only where the record before it shows one (diagnosis.pretrigger: the body's, and the
   load cells' where they are fitted), held-out signals. Singles
   that contest the choice (BIC within CONTESTED x AMBIGUOUS_BIC of the best) are refitted once
   more each with the same effort; then the lowest BIC is chosen, ambiguous if another is within
   AMBIGUOUS_BIC. A second effect must beat the single refitted with the same effort
   (``pairs``).
5. Discovery (diagnosis.discovery): when no effect is accepted and the residual is above the
   floor, or the accepted one leaves it structured, a sparse force law fitted to the data's own
   force-crush curve, judged the same way; over a partial explanation it is chosen only with a
   BIC lower by AMBIGUOUS_BIC.
6. Verdict (diagnosis.judge.verdict), with the single-mass bilinear anchor beside it, and
   which parameters the data determine, before and after (refit.identifiability).
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from mkm_ros.diagnosis import residual as res
from mkm_ros.diagnosis.discovery import DiscoveredLaw, discover
from mkm_ros.diagnosis.effects import library
from mkm_ros.diagnosis.floor import measure_floor
from mkm_ros.diagnosis.judge import AMBIGUOUS_BIC, compare, judge, verdict
from mkm_ros.diagnosis.model import (DEFAULT_SUBSTEPS, ExtendedModel, body_curve,
                                     check_substeps, data_cfc, simulate_models)
from mkm_ros.diagnosis.refit import identifiability, refit, swarm_starts
from mkm_ros.diagnosis.result import Candidate, DiagnosisResult
from mkm_ros.diagnosis.scales import anchor_chain, probe_scales, too_short, uniform_chain
from mkm_ros.errors import InputError
from mkm_ros.fitting.anchor import fit_anchor
from mkm_ros.fitting.fit import evaluate, fit

CONTESTED = 2.0  # singles within this many AMBIGUOUS_BIC of the best are refitted (_settle)
PAIRS = 2  # the best accepted single is paired with this many runners-up


def run_diagnosis(problem, *, effects=None, substeps: int = DEFAULT_SUBSTEPS, baseline=None,
                  progress: Callable[[str, int, int], None] | None = None) -> DiagnosisResult:
    """Diagnose which effect the linear chain of ``problem`` lacks.

    Diagnose which effect of ``effects`` (default: the whole library) the linear chain of
    ``problem`` lacks. baseline: a FitResult of ``problem`` to reuse instead of fitting.
    progress(stage, iteration, iterations) is called as the stages go.
    """
    effects = _checked(problem, effects, substeps)
    clock, start = {}, time.perf_counter()
    if baseline is None:
        baseline = fit(problem, progress=None if progress is None else
                       (lambda it, best: progress('baseline', it, problem.pso.iterations)))
    clock['baseline_s'] = time.perf_counter() - start

    t0 = time.perf_counter()
    linear = ExtendedModel(problem, (), substeps)  # unfiltered: problem.score filters
    x_fit = problem.vector(baseline.parameters)
    reference = _linear_refit(linear, [x_fit, uniform_chain(problem)], progress)
    clock['linear_refit_s'] = time.perf_counter() - t0

    noise, floor, times, before = _measure(problem, reference)
    t0 = time.perf_counter()
    anchor = _anchor(problem)
    clock['anchor_s'] = time.perf_counter() - t0
    context = dict(problem=problem, baseline=baseline, floor=floor, substeps=substeps,
                   cfc=data_cfc(problem), timings=clock, warnings=list(floor.warnings),
                   anchor=anchor)
    short = too_short(problem, before)
    if short:
        clock['total_s'] = time.perf_counter() - start
        return DiagnosisResult(reference=reference, before=before, after=None, candidates=[],
                               extended=None, status='insufficient_data', message=short,
                               **context)
    t0 = time.perf_counter()
    scales = probe_scales(problem, reference, before)
    singles = _fit_singles(linear, reference, effects, scales, progress, anchor)
    better = _linear_refit(linear, [reference.x] + [c.x[:linear.n_base] for c in singles],
                           progress)
    if better.error < reference.error:
        reference = better
        before = _analysis(problem, reference, noise, times, floor)
    reference.held_anchor = _anchor_held(anchor, reference)
    n_eff = noise.n_eff
    for cand in singles:
        _nest(cand, reference)
        _judged(cand, reference, n_eff, before)
    _settle(singles, reference, n_eff, before, progress)
    clock['candidates_s'] = time.perf_counter() - t0

    t0 = time.perf_counter()
    chosen, ambiguous = _choose(singles)
    pairs = []
    left = _analysis(problem, chosen, noise, times, floor) if chosen is not None else None
    if left is not None and left.structured:
        single = chosen
        chosen, pairs = _pairs(chosen, singles, reference, n_eff, progress, (before, left))
        if chosen is not single:  # a pair, the single refitted, or none: what it leaves
            left = None if chosen is None else _analysis(problem, chosen, noise, times, floor)
    candidates = singles + pairs
    clock['pairs_s'] = time.perf_counter() - t0

    t0 = time.perf_counter()
    discovered = None
    # a white before at the floor needs no law (the library was tried: a loose floor tests less);
    # nor does a residual the accepted model leaves white
    partial = chosen is not None and left is not None and left.structured
    if not ambiguous and ((chosen is None and before.structured) or partial):
        chosen, discovered = _compete(chosen, candidates, linear, reference, n_eff, progress)
    clock['discovery_s'] = time.perf_counter() - t0

    after = _accept(chosen, singles, problem, noise, times, floor)
    _identify((reference, chosen), clock)
    status, message = verdict(before, after, chosen, singles, reference, ambiguous, floor,
                              anchor)
    clock['total_s'] = time.perf_counter() - start
    return DiagnosisResult(reference=reference, before=before, after=after,
                           candidates=candidates, extended=chosen, status=status,
                           message=message, ambiguous=[c.name for c in ambiguous],
                           discovered=discovered, **context)


def _checked(problem, effects, substeps: int) -> tuple:
    """Return the effects to try, after the checks that come before any work.

    InputError for no effects, or for substeps below 1 or beyond MAX_STEPS integrator steps a
    run.
    """
    effects = tuple(library() if effects is None else effects)
    if not effects:
        raise InputError('effects: the library to diagnose with is empty')
    check_substeps(problem, substeps)
    return effects


def _identify(cands, clock: dict) -> None:
    """Set which parameters the data determine on each candidate (None: skipped), timed."""
    t0 = time.perf_counter()
    for cand in cands:
        if cand is not None and cand.identifiability is None:
            cand.identifiability = identifiability(cand.model, cand.x)
    clock['identifiability_s'] = time.perf_counter() - t0


def _measure(problem, reference: Candidate):
    """(noise, floor, phase times, residual analysis of the reference)."""
    tg = problem.target
    m = tg.mask
    noise = res.estimate_noise(problem.acd, problem.scenario.dt_s, int(m.sum()))
    floor = measure_floor(problem.acd, float(tg.t_s[m][-1]), noise)
    times = res.phase_times(tg.t_s[m], tg.accel_mps2[m], problem.v0_mps,
                            None if tg.deformation_m is None else tg.deformation_m[m])
    return noise, floor, times, _analysis(problem, reference, noise, times, floor)


def _accept(chosen, singles, problem, noise, times, floor):
    """Mark the accepted model and the singles of its effects; the residual after it."""
    if chosen is None:
        return None
    chosen.accepted = True
    names = {e.name for e in chosen.effects}
    for c in singles:
        c.accepted = c.effects[0].name in names
    return _analysis(problem, chosen, noise, times, floor)


def _compete(chosen, candidates, linear, reference, n_eff, progress):
    """Return (the model chosen, the discovery's JSON) with the law from the data considered.

    Without an accepted library model the law is chosen if it qualifies; over a partial
    explanation (``chosen``, leaving a structured residual) only with a BIC lower by
    AMBIGUOUS_BIC (clearly better, not a tie). The law joins ``candidates``.
    """
    law, discovered = _discovery(linear, reference, n_eff, progress)
    library = chosen
    if law is not None:
        candidates.append(law)
        if law.qualified and (chosen is None
                              or law.delta_bic <= chosen.delta_bic - AMBIGUOUS_BIC):
            chosen = law
    if law is not None and library is not None:
        discovered['against'] = {
            'model': library.name, 'delta_bic': library.delta_bic,
            'replaced': chosen is not library,
            'rule': f'replaces the partial explanation with a BIC lower by {AMBIGUOUS_BIC:g}'}
    return chosen, discovered


def _discovery(linear, reference: Candidate, n_eff: float, progress):
    """Fit and judge the discovered law in the chain like a library effect.

    The discovered law (diagnosis.discovery) fitted in the chain and judged like a library
    effect; (candidate or None, its JSON or None).
    """
    found = discover(linear.problem)
    if found is None:
        return None, None
    if found['linear']:  # a spring and a damper: nothing the chain lacks
        return None, {'formula_text': found['formula_text'],
                      'formula_symbols': found['formula_symbols'], 'terms': found['terms_json'],
                      'source': found['source'], 'force_rmse_N': found['rmse_N'],
                      'error': None, 'accepted': False,
                      'note': 'the sparse law is linear in crush and crush rate: the chain '
                              'already has that'}
    effect = DiscoveredLaw(found)
    mdl = linear.with_effects((effect,))
    stiff = np.clip(uniform_chain(linear.problem) * np.r_[np.full(linear.n_base // 2, 10.0),
                                                          np.ones(linear.n_base // 2)],
                    linear.problem.lower, linear.problem.upper)
    starts = [np.array([mdl.vector(reference.x), mdl.vector(reference.x, {'discovered': [0.5]}),
                        mdl.vector(stiff, {'discovered': [1.0]})])]
    starts = swarm_starts([mdl], starts, linear.problem.pso.seed, progress, 'discovery (swarm)')
    (x, _), = refit([mdl], starts, progress=progress, label='discovery')
    cand = _make([mdl], [x])[0]
    _nest(cand, reference)
    if found['source'] == 'barrier_force':  # the law was read off it: not held out
        cand.held_out.pop('barrier_force_N', None)
    _judged(cand, reference, n_eff)
    out = {'formula_text': found['formula_text'], 'formula_symbols': found['formula_symbols'],
           'terms': found['terms_json'], 'source': found['source'],
           'force_rmse_N': found['rmse_N'], 'error': cand.error,
           'gain': float(cand.x[-1]), 'accepted': cand.qualified, 'delta_bic': cand.delta_bic}
    return cand, out


def _anchor(problem) -> dict | None:
    """Return the single-mass bilinear elasto-plastic model as JSON, or None.

    The single-mass bilinear elasto-plastic model (fitting.anchor) as JSON, or None where
    the scenario has no barrier (the anchor is a barrier model).
    """
    if problem.scenario.kind != 'barrier':
        return None
    return fit_anchor(problem).to_json()


# held-out check: the barrier force when the objective does not fit it, an independent sensor.
# The crush (the same accelerometer integrated twice) is reported, not judged: its RMSE swings
# by a factor of 3 between equally good optima of one candidate. The engine accelerometer is
# reported, not judged: which chain mass is "the engine" is a naming of the paper's lumps.
HELD_OUT = {'barrier_force': 'barrier_force_N'}


def _held(signals: dict, field: str) -> dict:
    """{held-out name: signals[n][field]} of the HELD_OUT signals the objective does not weight."""
    return {HELD_OUT[n]: v[field] for n, v in signals.items()
            if n in HELD_OUT and not v.get('weight')}


def _anchor_held(anchor: dict | None, reference: Candidate) -> dict:
    """{held-out signal: RMSE} of the anchor, for the signals the reference holds out."""
    held = _held((anchor or {}).get('signals', {}), 'rmse')
    return {n: v for n, v in held.items() if n in reference.held_out and v is not None}


def _make(models, xs) -> list[Candidate]:
    """Candidates of models[i] at xs[i] (one batch simulation), with every figure.

    The signals the objective does not weight are held out.
    """
    sims = simulate_models(models, [np.atleast_2d(x) for x in xs])
    out = []
    for mdl, x, sim in zip(models, xs, sims):
        try:
            metrics = evaluate(mdl.problem, sim)
        except InputError as exc:  # a record too short for some pulse metric: error only
            err = float(mdl.problem.score(sim)[0])
            metrics = {'error': err, 'note': str(exc), 'signals': {}}
        sigs = metrics.get('signals', {})
        signals = {n: {'rmse': v['rmse'], 'iso18571': (v.get('iso18571') or {}).get('overall')}
                   for n, v in sigs.items()}
        out.append(Candidate(mdl, np.asarray(x, float), metrics, sim, signals,
                             _held(sigs, 'rmse'), held_scale=_held(sigs, 'data_rms')))
    return out


def _linear_refit(linear, starts, progress) -> Candidate:
    """Return the best linear chain from the starts (each polished)."""
    (x, _), = refit([linear], [np.array(starts)], progress=progress, label='linear refit')
    return _make([linear], [x])[0]


def _analysis(problem, cand: Candidate, noise, times, floor) -> res.ResidualAnalysis:
    tg = problem.target
    m = tg.mask
    r = tg.accel_mps2[m] - body_curve(problem, cand.response)[0][m]
    return res.analyse(tg.t_s[m], r, res.model_signals(cand.response, 0, m), noise, times,
                       floor.value_mps2, floor.limit_mps2(noise.n_eff))


def _fit_singles(linear, reference: Candidate, effects, scales, progress,
                 anchor: dict | None = None) -> list[Candidate]:
    """Every effect in the chain from its starts.

    The reference (effect off and at its probes), the uniform chain and the anchor's chain (at the
    first probe; an unloading ratio at the anchor's), the effect's own chain (``start_chain``, at
    every probe), each model's short swarm, then all models refitted in one batch LM. The own
    chain's starts are an LM track of their own, pruned apart from the others (``refit``'s
    successive halving keeps the best few of each track): a start far from the reference's
    basin may begin worse than the reference's rows and still end far below them (the bundled
    test's load path with the barrier force fitted as well: 77-94 against 58.6, ending at 45.9).
    """
    uniform = uniform_chain(linear.problem)
    from_anchor = anchor_chain(linear.problem, anchor)
    models, starts, owns = [], [], []
    for e in effects:
        mdl = linear.with_effects((e,))
        probes = e.probes(scales)
        rows = [mdl.vector(reference.x)] + [mdl.vector(reference.x, {e.name: p})
                                            for p in probes]
        rows.append(mdl.vector(uniform, {e.name: probes[0]}))
        own = e.start_chain(linear.problem.chain, uniform)
        if own is not None:  # the effect's own chain, at every probe
            own = np.clip(own, linear.problem.lower, linear.problem.upper)
            owns.append((len(rows) + 1, len(probes)))  # its rows behind the swarm's best
            rows += [mdl.vector(own, {e.name: p}) for p in probes]
        else:
            owns.append((0, 0))
        if from_anchor is not None:
            first = np.array(probes[0], float)
            if 'unload_ratio' in e.param_names:
                first[e.param_names.index('unload_ratio')] = \
                    anchor['parameters']['unloading_ratio']
            rows.append(mdl.vector(from_anchor, {e.name: first}))
        models.append(mdl)
        starts.append(np.array(rows))
    starts = swarm_starts(models, starts, linear.problem.pso.seed, progress, 'candidates (swarm)')
    own_rows = {i: np.arange(at, at + n) for i, (at, n) in enumerate(owns) if n}
    tracks = sorted(own_rows)
    common = [np.delete(rows, own_rows[i], axis=0) if i in own_rows else rows
              for i, rows in enumerate(starts)]
    fits = refit(models + [models[i] for i in tracks],
                 common + [starts[i][own_rows[i]] for i in tracks], progress=progress,
                 label='candidates')
    best = fits[:len(models)]
    for j, i in enumerate(tracks):  # the better end of the two tracks
        if fits[len(models) + j][1] < best[i][1]:
            best[i] = fits[len(models) + j]
    return _make(models, [x for x, _ in best])


def _nest(cand: Candidate, reference: Candidate) -> None:
    """Keep the reference where the extended fit ended above it (nesting).

    If its fit ended above the reference, the effect switched off (= the reference) is what it is.
    """
    if cand.error > reference.error:
        cand.switched_off = True
        x = cand.model.vector(reference.x)
        better = _make([cand.model], [x])[0]
        if better.error <= reference.error * (1.0 + 1e-9):
            cand.x, cand.metrics, cand.response = better.x, better.metrics, better.response
            cand.signals, cand.held_out = better.signals, better.held_out
            cand.held_scale = better.held_scale
        else:  # the effect's null is not exactly linear (e.g. no tension): the reference itself
            cand.metrics, cand.signals = reference.metrics, reference.signals
            cand.held_out, cand.response = reference.held_out, reference.response
            cand.held_scale = reference.held_scale


def _judged(cand: Candidate, reference: Candidate, n_eff: float, before=None) -> None:
    """Set ``cand``'s gain, BIC change, verdict and reasons against ``reference``."""
    cand.gain, cand.delta_bic = compare(cand, reference, n_eff)
    cand.qualified, cand.reasons = judge(cand, reference, n_eff, before)


def _take_if_better(singles, old: Candidate, new: Candidate, reference: Candidate, n_eff: float,
                    before, why: str) -> Candidate:
    """Put ``new`` (``old`` refitted further) in ``old``'s place if it ends lower, judged.

    Returns the one that stands; ``why`` is added to the new one's reasons.
    """
    if new.error >= old.error:
        return old
    _judged(new, reference, n_eff, before)
    new.reasons.append(why)
    singles[singles.index(old)] = new
    return new


def _settle(singles, reference, n_eff: float, before, progress) -> None:
    """Refit the contested qualified singles further before one is chosen between them.

    Qualified singles whose BIC lies within CONTESTED x AMBIGUOUS_BIC of the best one's are
    each refitted once more with the same effort (a local swarm around each, then the LM), so
    the choice and the ambiguity compare optima and not how far each search happened to get;
    a refit that ends better replaces its single and is judged again: at its better fit it may
    fail a rule (a parameter on a bound, the held-out signal worse) and drop out of the choice,
    as every candidate is judged at the best fit found.
    """
    qualified = [c for c in singles if c.qualified]
    if len(qualified) < 2:
        return
    best = min(c.delta_bic for c in qualified)
    contested = [c for c in qualified if c.delta_bic - best < CONTESTED * AMBIGUOUS_BIC]
    if len(contested) < 2:
        return
    models = [c.model for c in contested]
    starts = swarm_starts(models, [np.array([c.x]) for c in contested],
                          reference.model.problem.pso.seed, progress, 'contested (swarm)')
    fitted = _make(models, [x for x, _ in refit(models, starts, progress=progress,
                                                label='contested')])
    for old, new in zip(contested, fitted):
        _take_if_better(singles, old, new, reference, n_eff, before,
                        'refitted further: it contested the choice')


def _choose(singles) -> tuple[Candidate | None, list[Candidate]]:
    """Return the qualified single of lowest BIC, unless it is ambiguous.

    The qualified single of lowest BIC on N_eff, unless another's BIC is within AMBIGUOUS_BIC
    of it: the data then cannot tell them apart (ambiguous).
    """
    qualified = sorted((c for c in singles if c.qualified), key=lambda c: c.delta_bic)
    if not qualified:
        return None, []
    chosen = qualified[0]
    rivals = [c for c in qualified[1:] if c.delta_bic - chosen.delta_bic < AMBIGUOUS_BIC]
    if not rivals:
        return chosen, []
    group = [chosen] + rivals
    for c in group:
        c.reasons.append('explains the residual about as well as ' + ', '.join(
            o.name for o in group if o is not c) + f' (BIC within {AMBIGUOUS_BIC:g}): '
            'the data cannot tell them apart')
    return None, group


def _pairs(chosen: Candidate, singles, reference, n_eff: float, progress,
           residuals=(None, None)):
    """Pair the chosen effect with its runners-up; keep a pair only if it earns its place.

    ``chosen`` with each of the PAIRS best other singles that gain anything on their own
    (an effect may matter only beside another), next to ``chosen`` alone refitted with the same
    effort; a pair is kept only if it beats both that single and the other effect's single by
    the same rules. residuals: the analyses of the reference's residual and of the one
    ``chosen`` leaves (where a second effect's signature must show). Returns the accepted
    model (the single, or the pair of lowest BIC that earns its place; None when the single,
    refitted further, fails a rule there) and the pairs.
    """
    others = sorted((c for c in singles if c is not chosen and not c.switched_off
                     and c.gain > 0.01), key=lambda c: c.error)[:PAIRS]
    if not others:
        return chosen, []
    first = chosen.effects[0].name
    eff_a = chosen.effect_params()[first]
    models = [chosen.model]
    starts = [np.array([chosen.x])]
    for other in others:
        second = other.effects[0].name
        mdl = chosen.model.with_effects(chosen.effects + other.effects)
        models.append(mdl)
        starts.append(np.array([
            mdl.vector(chosen.x, {first: list(eff_a.values())}),
            mdl.vector(chosen.x, {first: list(eff_a.values()),
                                  second: list(other.effect_params()[second].values())})]))
    starts = swarm_starts(models, starts, reference.model.problem.pso.seed, progress,
                          'pairs (swarm)')
    fitted = _make(models, [x for x, _ in refit(models, starts, progress=progress,
                                                label='pairs')])
    again, pairs = fitted[0], fitted[1:]  # the same single, fitted further
    chosen = _take_if_better(singles, chosen, again, reference, n_eff, residuals[0],
                             'refitted with the effort of the pairs')
    # judged at its best fit: a single that fails a rule there is not accepted, nor its pairs
    best = chosen if chosen.qualified else None
    for pair, other in zip(pairs, others):
        ok_a, why_a = judge(pair, chosen, n_eff, residuals[1])
        ok_b, why_b = judge(pair, other, n_eff, residuals[1])
        pair.gain, pair.delta_bic = compare(pair, reference, n_eff)
        pair.qualified, pair.reasons = ok_a and ok_b, why_a + why_b
        if best is not None and pair.qualified and pair.delta_bic < best.delta_bic:
            best = pair
    return best, pairs
