"""Blind verdicts: ``mkm diagnose`` on pulses from test/blind/ (written apart from mkm_ros).

One test per case at the CI seed (MKM_BLIND_SEED, default 1), run as a user runs it:
``mkm diagnose --acd case.csv --json out.json`` at the default budget. Each asserts the verdict,
the name and every fitted parameter with a tolerance (test/blind/score.py states the rules,
test/blind/cases.py the tolerances). A case the method gets wrong at the CI seed is a strict
xfail whose reason is the measured wrong verdict: the test fails on a regression and on an
improvement alike. At another seed no case is marked (benchmarks/bench_blind.py scores all).
"""
import json
import os

import pytest

from blind import acquire, cases, score
from mkm_ros.cli.main import main

CI_SEED = 1
SEED = int(os.environ.get('MKM_BLIND_SEED', CI_SEED))
# measured at seed 1 (benchmarks/bench_blind.py): what the method says where it is wrong
WRONG_AT_CI_SEED = {
    'plateau_5m': 'explained crush_force_plateau+rate_dependent_damping: a pair for one effect',
    'closing_gap_6m': 'none_needed: the chain absorbs the closing gap to the floor',
    'strain_rate_5m': 'unexplained: rate_dependent_damping ends on its exponent bound',
    'power_damper_6m': 'none_needed: the chain absorbs the power-law damper to the floor',
    'trigger_early_8m_g': 'none_needed: a soft chain element absorbs the trigger delay',
    'tearing_mount_5m': 'none_needed: the tear is absorbed to the floor (outside case)',
}


def _params():
    for case in cases.CASES:
        marks = ()
        if SEED == CI_SEED and case.name in WRONG_AT_CI_SEED:
            marks = (pytest.mark.xfail(strict=True, raises=AssertionError,
                                       reason=WRONG_AT_CI_SEED[case.name]),)
        yield pytest.param(case, id=case.name, marks=marks)


def diagnose(case, seed, folder):
    """(JSON or None, exit code, tolerances) of ``mkm diagnose`` on the case's CSV."""
    csv, out = folder / f'{case.name}.csv', folder / f'{case.name}.json'
    built = cases.generate(case, seed, csv)['built']
    code = main(['diagnose', '--acd', str(csv), '--json', str(out), '--quiet'])
    result = json.loads(out.read_text()) if out.exists() else None
    return result, code, built.tolerances


@pytest.mark.filterwarnings('ignore')
@pytest.mark.parametrize('case', list(_params()))
def test_blind_case_gets_its_verdict(case, tmp_path, capsys):
    result, code, tolerances = diagnose(case, SEED, tmp_path)
    capsys.readouterr()
    right, said = score.judge(case, tolerances, result, code)
    want = {'null': 'none_needed', 'short': 'insufficient_data and exit 2',
            'nofloor': 'unexplained (no floor: never none_needed)',
            'library': f'{case.expect} (explained or partially), parameters in tolerance',
            'outside': 'unexplained or partially_explained, or only ' + '/'.join(case.allowed)}
    assert right, f'{case.name} at seed {SEED}: said {said}; wanted {want[case.kind]}'
    if result is not None and case.kind != 'short':
        base, ext = result['baseline'], result['extended']
        assert base['error'] <= base['pso_error'] + 1e-9  # the "before" is the best linear
        assert ext['error'] <= base['error'] + 1e-9  # an extended model nests the chain


# issue 10: the verdict must not change with v0 +0.1 %, the mass -0.1 % or another PSO seed.
# Checked on six cases the method gets right at the CI seed: a null, three library effects, two
# outside cases (all 20 cost 4x the suite's blind time: benchmarks/bench_blind.py --perturb runs
# them); marked where a perturbation changes it at seed 1 (bench_blind --perturb: 15 of the 19
# before trigger_late_6m stay)
PERTURBED = ('null_6m_14ms_g', 'plastic_9m_g', 'trigger_early_5m', 'engine_wall_7m',
             'power_law_4m', 'floor_pan_mode_6m')
FRAGILE_AT_CI_SEED = {
    'power_law_4m': 'unexplained with v0 +0.1 %, the mass -0.1 % and PSO seed 2: from another '
                    'linear reference the progressive fit ends switched off',
    'floor_pan_mode_6m': 'explained detaching_mass with PSO seed 2',
}


def _perturbed_params():
    for name in PERTURBED:
        marks = ()
        if SEED == CI_SEED and name in FRAGILE_AT_CI_SEED:
            marks = (pytest.mark.xfail(strict=True, raises=AssertionError,
                                       reason=FRAGILE_AT_CI_SEED[name]),)
        yield pytest.param(name, id=name, marks=marks)


def _verdict(csv, out, extra=()):
    main(['diagnose', '--acd', str(csv), '--json', str(out), '--quiet', *extra])
    got = json.loads(out.read_text())
    return [got['status']] + list(got.get('identified_effects') or [])


@pytest.mark.filterwarnings('ignore')
@pytest.mark.parametrize('name', list(_perturbed_params()))
def test_blind_verdict_survives_small_perturbations(name, tmp_path, capsys):
    case = next(c for c in cases.CASES if c.name == name)
    csv = tmp_path / 'case.csv'
    cases.generate(case, SEED, csv)
    base = _verdict(csv, tmp_path / 'base.json')
    changed = {}
    for label, tag, path, extra in acquire.perturbations(csv, tmp_path):
        got = _verdict(path, tmp_path / f'{tag}.json', extra)
        if got != base:
            changed[label] = got
    capsys.readouterr()
    assert not changed, f'{name} at seed {SEED}: {base} changes: {changed}'


# with a load-cell wall (the record's barrier_force_N, CFC 60), which the diagnosis fits by
# default: a null stays a null, and three cases it gets wrong from the acceleration alone at
# seed 1 come right (bench_blind --load-cells: 83 of 120 against 68 at seeds 1-4, 23, 24)
WITH_LOAD_CELLS = ('null_4m_12ms', 'plateau_5m', 'trigger_early_8m_g', 'tearing_mount_5m')


@pytest.mark.filterwarnings('ignore')
@pytest.mark.parametrize('name', WITH_LOAD_CELLS)
def test_blind_case_with_load_cells_gets_its_verdict(name, tmp_path, capsys):
    import dataclasses
    case = dataclasses.replace(next(c for c in cases.CASES if c.name == name), with_force=True)
    result, code, tolerances = diagnose(case, SEED, tmp_path)
    capsys.readouterr()
    assert 'barrier_force' in result['error_definition']  # fitted, so not held out
    assert not result['baseline']['held_out'] and not any(c['held_out']
                                                          for c in result['candidates'])
    right, said = score.judge(case, tolerances, result, code)
    assert right, f'{name} with load cells at seed {SEED}: said {said}'


@pytest.mark.filterwarnings('ignore')
def test_a_single_that_fails_its_refit_leaves_no_model_and_the_diagnosis_goes_on(
        tmp_path, capsys):
    # seed 31 of the 7-mass fold with load cells: the plateau refitted with the pairs' effort
    # fails a rule there, so neither it nor a pair is accepted; the diagnosis crashed there
    # once (the residual of no model), and must finish with an honest verdict
    import dataclasses
    case = dataclasses.replace(next(c for c in cases.CASES if c.name == 'plateau_7m_g'),
                               with_force=True)
    result, code, _ = diagnose(case, 31, tmp_path)
    capsys.readouterr()
    assert code == 0 and result['status'] in ('unexplained', 'partially_explained',
                                              'explained', 'discovered', 'ambiguous')
    assert any(c['effect'] == 'crush_force_plateau' and not c['accepted']
               for c in result['candidates'])
