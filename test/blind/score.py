"""Is a diagnosis of a blind case right? Reads only the JSON ``mkm diagnose`` wrote.

A case is right when (see cases.py for the kinds):
- null: status none_needed;
- short: exit code 2 and status insufficient_data;
- nofloor: status unexplained (no floor measured: neither none_needed nor an effect);
- library: status explained or partially_explained, the identified effects exactly
  [expected name], and every fitted parameter with a tolerance inside it;
- outside: status unexplained or partially_explained, or explained / discovered with names
  all in the case's ``allowed`` (their parameters inside the tolerances); never another name
  explained, never none_needed or ambiguous.
"""
from __future__ import annotations

RIGHT_FOR_LIBRARY = ('explained', 'partially_explained')
HONEST_FOR_OUTSIDE = ('unexplained', 'partially_explained')


def parameter_misses(found: dict, names, tolerances: dict) -> list[str]:
    """List the fitted parameters of the effects ``names`` outside their tolerances."""
    out = []
    for name in names:
        for param, value in (found.get(name) or {}).items():
            if param in tolerances:
                lo, hi = tolerances[param]
                if not lo <= value <= hi:
                    out.append(f'{name}.{param} = {value:.4g} outside [{lo:.4g}, {hi:.4g}]')
    return out


def judge(case, tolerances: dict, result: dict | None, code: int) -> tuple[bool, str]:
    """(right, what the diagnosis said) for one case's JSON ``result`` and exit ``code``."""
    if result is None:
        return False, f'no JSON (exit {code})'
    status = result.get('status')
    names = list(result.get('identified_effects') or [])
    said = status + (f' {"+".join(names)}' if names else '')
    params = (result.get('extended') or {}).get('effect_params') or {}
    if case.kind == 'null':
        return status == 'none_needed', said
    if case.kind == 'nofloor':
        return status == 'unexplained', said
    if case.kind == 'short':
        return code == 2 and status == 'insufficient_data', f'{said} (exit {code})'
    if case.kind == 'library':
        if status not in RIGHT_FOR_LIBRARY or names != [case.expect]:
            return False, said
        misses = parameter_misses(params, names, tolerances)
        return not misses, said + ('; ' + '; '.join(misses) if misses else '')
    if status in HONEST_FOR_OUTSIDE and status != 'partially_explained':
        return True, said
    if status in ('explained', 'discovered', 'partially_explained') and names and \
            all(n in case.allowed for n in names):
        misses = parameter_misses(params, names, tolerances)
        return not misses, said + ('; ' + '; '.join(misses) if misses else '')
    return status == 'partially_explained', said
