"""The rules: when a candidate explains the residual, and the verdict in words.

A candidate is accepted against the linear reference (or, for a second effect, against the
single refitted with the same effort) only if all hold:
- its error (the objective: the body acceleration, and the load cells where they are fitted)
  is at least MIN_GAIN below (10 %: a gain a re-fit alone does not give);
- the BIC on the effective sample size, N_eff ln(RSS/N) + p ln N_eff, falls by at least
  -MAX_DELTA_BIC = 10 ("very strong" evidence on Kass and Raftery's scale);
- no effect parameter ends on a bound of its search range other than the one that switches
  the effect off (fitting.space's ON_BOUND_FRACTION): the law then wants to go beyond the
  physical range its bounds state, so it is not this effect that the data show (a structural
  mode pinned at its lowest frequency is a low-pass filter reshaping the pulse, not a mode);
- an effect with a signature in the residual finds it there (``signature``: a structural
  mode needs the residual it explains to peak at its frequency);
- a first contact before t = 0 (a time offset below 0) fits the record before t = 0 better
  than contact at t = 0, by a chi-square change of MAX_DELTA_BIC or less (``pretrigger``): the
  pulse it puts under way there must be in the data, or the offset may stand in for a chain
  whose body feels the barrier sooner;
- the held-out signal (the barrier force when the data have it and the objective does not fit
  it) gets no worse than HELD_OUT_TOLERANCE of its data RMS: the same normalisation as the
  multi-signal objective (fitting.objective), so the tolerance does not shrink or grow with how
  badly the linear chain happens to fit it; and its RMSE stays below the data's RMS (a model
  that predicts the load cells worse than no force at all is not the test's physics, whatever
  the reference: linear chains of equal acceleration error predict them with 55-424 kN RMSE over
  PSO seeds 1-7 on the bundled test, whose force is 216 kN RMS). Against the linear reference
  the yardstick is the looser of its figure and the single-mass anchor's (``held_anchor``), a
  fit the data determine (68 kN at every seed there): the candidate may be no worse than the
  looser of the two simpler models by more than the tolerance, so one seed's lucky chain does
  not set the limit (a seed's poor chain still loosens it). Set 2026-12-21 on the one test with
  load cells (the blind cases have none): a rule measured on a single test.
Of the accepted candidates the one with the lowest BIC is chosen; another within AMBIGUOUS_BIC
of it (6: less than "strong" evidence on the same scale, i.e. about 5 % of RMSE at N_eff 55
and equal parameter counts) makes the choice ambiguous, and neither is accepted.
A reference at the floor with a white residual is ``none_needed`` only when no effect is
accepted by these rules either (the floor's own test has little power on a short pre-trigger).
"""
from __future__ import annotations

import numpy as np

from mkm_ros.diagnosis.pretrigger import contact_misfit
from mkm_ros.fitting.space import ON_BOUND_FRACTION

MIN_GAIN = 0.10
MAX_DELTA_BIC = -10.0
AMBIGUOUS_BIC = 6.0
HELD_OUT_TOLERANCE = 0.10  # a held-out RMSE may grow by 10 % of the signal's data RMS


def compare(cand, ref, n_eff: float) -> tuple[float, float]:
    """(gain 1 - error/ref error, BIC change on N_eff for the extra parameters) vs ref."""
    extra = cand.n_extra - ref.n_extra
    ratio = max(cand.error / ref.error, 1e-12) if ref.error > 0 else 1.0
    return 1.0 - ratio, float(2.0 * n_eff * np.log(ratio) + extra * np.log(n_eff))


def bound_hits(cand) -> list[str]:
    """List the effect parameters of ``cand`` on a search bound that does not switch it off."""
    _, eff = cand.model.split(cand.x)
    out = []
    for e in cand.effects:
        for p, v in zip(e.params, eff[e.name][0]):
            scale = np.log10 if p.log else (lambda z: z)
            tol = ON_BOUND_FRACTION * (scale(p.upper) - scale(p.lower))
            for bound in (p.lower, p.upper):
                if abs(scale(v) - scale(bound)) <= tol and not np.isclose(bound, p.null):
                    out.append(f'{e.name}.{p.name} = {v:.4g} {p.unit} ended on its search bound')
    return out


def signature_misses(cand, before) -> list[str]:
    """List why the residual ``before`` lacks the signature of an effect of ``cand``.

    An effect that defines ``signature(values, before)`` (a structural mode: a residual peak
    at its frequency) must find it in the residual it claims to explain.
    """
    if before is None:
        return []
    _, eff = cand.model.split(cand.x)
    out = []
    for e in cand.effects:
        check = getattr(e, 'signature', None)
        why = check(eff[e.name][0], before) if check is not None else None
        if why:
            out.append(why)
    return out


def contact_misses(cand, before) -> list[str]:
    """Say why the record before t = 0 does not show the candidate's contact before it, if so.

    ``pretrigger.contact_misfit``: a time offset below 0 must fit the record before t = 0
    better than contact at t = 0 does, by a chi-square change of MAX_DELTA_BIC or less.
    """
    found = None if before is None else contact_misfit(cand, before.noise)
    if found is None:  # no claim before t = 0, or no data checks asked for (before None)
        return []
    head = f'time_offset.offset_s = {1e3 * found["offset_s"]:.2f} ms, a contact before t = 0'
    if found['delta_chi2'] is None:
        return [f'{head}: {found["why"]}']
    if found['delta_chi2'] <= MAX_DELTA_BIC:
        return []
    what = ' (body and load cells)' if len(found['channels']) > 1 else ''
    return [f'{head}: the record before t = 0 does not show it (chi-square '
            f'{found["delta_chi2"]:+.1f}{what} on N_eff {found["n_eff"]:.0f} against contact at '
            f't = 0, needs {MAX_DELTA_BIC:+.0f} or less)']


def judge(cand, ref, n_eff: float, before=None) -> tuple[bool, list[str]]:
    """Return (accepted, reasons): whether ``cand`` clearly improves on ``ref``.

    By gain, BIC on N_eff, bounds, signature and held-out signals (the module docstring).
    """
    gain, dbic = compare(cand, ref, n_eff)
    extra = cand.n_extra - ref.n_extra
    reasons, ok, limits = [], True, []
    if gain < MIN_GAIN:
        ok = False
        reasons.append(f'error {cand.error:.2f} vs {ref.error:.2f} m/s² of {ref.name}: '
                       f'{-100 * gain:+.1f} %, needs {-100 * MIN_GAIN:.0f} % or better')
    if dbic > MAX_DELTA_BIC:
        ok = False
        reasons.append(f'BIC {dbic:+.1f} against {ref.name} on N_eff = {n_eff:.0f} for {extra} '
                       f'extra parameter(s), needs {MAX_DELTA_BIC:+.0f} or less')
    hits = bound_hits(cand) + signature_misses(cand, before) + contact_misses(cand, before)
    if hits:
        ok = False
        reasons.append('; '.join(hits) + ': the data do not show this effect')
    for name, value in cand.held_out.items():
        was, who = ref.held_out.get(name), ref.name
        if was is None:
            continue
        other = ref.held_anchor.get(name)
        if other is not None and other > was:  # the looser of the two simpler models
            was, who = other, 'the single-mass anchor'
        scale = cand.held_scale.get(name)
        limit = was + HELD_OUT_TOLERANCE * (was if scale is None else scale)
        limits.append(f'held-out {name} {value:.4g} (limit {limit:.4g}: {was:.4g} of {who} + '
                      f'{100 * HELD_OUT_TOLERANCE:.0f} %)')
        if not np.isfinite(value):
            ok = False
            reasons.append(f'held-out {name} RMSE {value}: the model does not predict it')
        elif scale and value > scale:  # worse than predicting none of the signal at all
            ok = False
            reasons.append(f'held-out {name} RMSE {value:.4g}, above the {scale:.4g} RMS of '
                           'the data: worse than predicting none of it')
        elif value > limit:
            ok = False
            reasons.append(f'held-out {name} RMSE {value:.4g}, worse than {was:.4g} of {who}')
    if ok:
        held = ', '.join(limits)
        reasons.append(f'{-100 * gain:+.1f} % error and BIC {dbic:+.1f} against {ref.name}'
                       + (f'; {held}' if held else ''))
    return ok, reasons


def anchor_note(reference, anchor: dict | None) -> str:
    """Return a sentence when the 12-parameter chain loses to the single-mass bilinear model."""
    if not anchor or anchor.get('error') is None or reference.error <= anchor['error']:
        return ''
    return (f' The linear chain ({reference.error:.2f} m/s², {reference.model.n_base} '
            f'parameters) loses to the single-mass bilinear model ({anchor["error"]:.2f} m/s², '
            f'{len(anchor.get("parameters", {}))} parameters): it is no "before" to be proud of.')


def verdict(before, after, extended, singles, reference, ambiguous, floor,
            anchor=None) -> tuple[str, str]:
    """(status, message) from the residual analyses and the accepted model."""
    note = anchor_note(reference, anchor)
    best = min(singles, key=lambda c: c.error) if singles else None
    if ambiguous:
        return 'ambiguous', (
            'The residual is explained, but not uniquely: ' + ', '.join(
                f'{c.name} ({c.error:.2f} m/s², {-100 * c.gain:+.1f} %, BIC {c.delta_bic:+.1f})'
                for c in ambiguous) +
            f' against {reference.error:.2f} m/s² of the linear chain fit the data about '
            f'equally well (BIC within {AMBIGUOUS_BIC:g}), so none is accepted.' + note)
    if extended is None:
        if floor.value_mps2 is not None and not before.structured:
            return 'none_needed', (
                f'No effect needed: the linear chain leaves a white residual at the floor '
                f'{floor.describe()} ({before.summary()}).' + note)
        why = ('no floor could be measured, so noise cannot be told from missing physics'
               if floor.value_mps2 is None else f'the floor is {floor.describe()}')
        gain = (f'; the best candidate, {best.name}, would change the error by '
                f'{-100 * best.gain:+.1f} % and is not accepted: {best.reasons[0]}'
                if best is not None and best.reasons else '')
        return 'unexplained', (f'The residual is not explained ({before.summary()}; {why})'
                               f'{gain}.' + note)
    names = ' + '.join(e.name for e in extended.effects)
    change = (f'error {reference.error:.2f} -> {extended.error:.2f} m/s² '
              f'({-100 * (1 - extended.error / reference.error):+.1f} %)')
    status = 'discovered' if any(e.name == 'discovered' for e in extended.effects) else None
    if after is not None and not after.structured:
        return status or 'explained', (
            f'{names} explains the residual: {change}; what remains is white and at the floor '
            f'{floor.describe()} ({after.summary()}).' + note)
    return status or 'partially_explained', (
        f'{names} explains part of the residual: {change}; what remains is above the floor '
        f'{floor.describe()} or structured ({after.summary()}).' + note)
