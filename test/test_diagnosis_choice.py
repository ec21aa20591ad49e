"""The diagnosis' rules and choice: held-out signals, lowest BIC, ambiguity, contested refits."""
from types import SimpleNamespace

import numpy as np


def test_the_choice_is_the_lowest_bic_and_ambiguous_only_within_ambiguous_bic():
    from mkm_ros.diagnosis.flow import _choose
    from mkm_ros.diagnosis.judge import AMBIGUOUS_BIC

    def single(name, dbic, error, qualified=True):
        return SimpleNamespace(name=name, delta_bic=dbic, error=error, qualified=qualified,
                               reasons=[])

    # a lower error with two more parameters can lose on BIC: the BIC decides
    a, b = single('a', -40.0, 10.0), single('b', -40.0 + AMBIGUOUS_BIC + 0.5, 9.5)
    assert _choose([b, a]) == (a, [])
    close = single('c', -40.0 + AMBIGUOUS_BIC - 0.5, 9.0)
    chosen, group = _choose([a, close, single('x', -80.0, 1.0, qualified=False)])
    assert chosen is None and {c.name for c in group} == {'a', 'c'}
    assert 'as well as c (BIC within' in a.reasons[-1] and 'as well as a (' in close.reasons[-1]
    assert _choose([single('x', -80.0, 1.0, qualified=False)]) == (None, [])
    edge = single('e', -40.0 + AMBIGUOUS_BIC, 9.0)  # exactly AMBIGUOUS_BIC behind: told apart
    assert _choose([edge, single('a', -40.0, 10.0)])[0].name == 'a'


def test_contested_singles_are_refitted_and_only_a_better_refit_replaces_one(monkeypatch):
    from mkm_ros.diagnosis import flow

    def single(name, dbic, error, qualified=True):
        return SimpleNamespace(name=name, delta_bic=dbic, error=error, qualified=qualified,
                               reasons=[], model=name, x=np.zeros(2))

    a, b = single('a', -40.0, 10.0), single('b', -35.0, 10.5)
    far, off = single('far', -40.0 + 2 * flow.AMBIGUOUS_BIC * flow.CONTESTED, 12.0), \
        single('off', -80.0, 1.0, qualified=False)
    singles = [a, b, far, off]
    refitted = {'a': single('a', 0.0, 11.0, qualified=False),
                'b': single('b', 0.0, 9.0, qualified=False)}
    seen = []
    verdicts = {'b': (True, ['judged again'])}
    monkeypatch.setattr(flow, 'swarm_starts', lambda models, starts, *_, **__: starts)
    monkeypatch.setattr(flow, 'refit', lambda models, starts, **_: (
        seen.append(list(models)) or [(s[0], 0.0) for s in starts]))
    monkeypatch.setattr(flow, '_make', lambda models, xs: [refitted[m] for m in models])
    monkeypatch.setattr(flow, 'compare', lambda cand, ref, n: (0.5, -50.0))
    monkeypatch.setattr(flow, 'judge', lambda cand, ref, n, before=None: verdicts[cand.name])
    ref = SimpleNamespace(model=SimpleNamespace(problem=SimpleNamespace(
        pso=SimpleNamespace(seed=1))))
    flow._settle(singles, ref, 55.0, None, None)
    assert seen == [['a', 'b']]  # the far one and the unqualified one are not refitted
    assert singles[0] is a and singles[2] is far and singles[3] is off  # a's refit was worse
    assert singles[1] is refitted['b'] and singles[1].delta_bic == -50.0
    assert singles[1].qualified and singles[1].reasons == [
        'judged again', 'refitted further: it contested the choice']
    # a better refit that fails a rule there replaces its single, unqualified
    refitted['b'] = single('b', 0.0, 8.0)
    verdicts['b'] = (False, ['a parameter on its bound'])
    again = [a, single('b', -36.0, 10.4)]
    flow._settle(again, ref, 55.0, None, None)
    assert again[1] is refitted['b'] and not again[1].qualified
    seen.clear()
    flow._settle([a, far], ref, 55.0, None, None)  # nobody contests a: nothing refitted
    assert seen == []


def test_a_held_out_signal_worse_than_none_of_it_fails_whatever_the_reference():
    # and below that, the looser of the linear chain's and the anchor's figures binds
    from mkm_ros.diagnosis.judge import HELD_OUT_TOLERANCE, judge

    def cand(name, error, held, rms=216e3, extra=0, anchor=None):
        return SimpleNamespace(name=name, error=error, n_extra=extra, effects=(),
                               model=SimpleNamespace(split=lambda x: (x, {})), x=None,
                               held_out={'barrier_force_N': held},
                               held_scale={'barrier_force_N': rms},
                               held_anchor={} if anchor is None else {'barrier_force_N': anchor})

    good_ref, bad_ref = cand('linear', 47.5, 118e3), cand('linear', 49.9, 347e3)
    worse = cand('e', 28.0, 297e3, extra=2)  # worse than no force (216 kN RMS)
    for ref in (good_ref, bad_ref):
        ok, why = judge(worse, ref, 55.0)
        assert not ok and 'worse than predicting none of it' in why[-1]
    fine = cand('e', 26.0, 94e3, extra=2)
    assert judge(fine, good_ref, 55.0)[0] and judge(fine, bad_ref, 55.0)[0]
    # below the data's RMS the reference's own figure plus the tolerance still binds
    edge = 118e3 + HELD_OUT_TOLERANCE * 216e3
    assert judge(cand('e', 26.0, edge * 0.999, extra=2), good_ref, 55.0)[0]
    ok, why = judge(cand('e', 26.0, edge * 1.001, extra=2), good_ref, 55.0)
    assert not ok and 'worse than 1.18e+05 of linear' in why[-1]
    # just above the data's RMS fails even against a reference worse than that; NaN fails
    bad = judge(cand('e', 26.0, 216e3 * 1.01, extra=2), bad_ref, 55.0)
    assert not bad[0] and 'worse than predicting none of it' in bad[1][-1]
    assert not judge(cand('e', 26.0, float('nan'), extra=2), good_ref, 55.0)[0]
    # the single-mass anchor's figure is a second yardstick: the looser of the two binds
    path = cand('e', 26.1, 80e3, extra=2)
    assert not judge(path, cand('linear', 49.3, 55e3), 55.0)[0]  # 80 > 55 + 21.6 kN
    assert judge(path, cand('linear', 49.3, 55e3, anchor=68e3), 55.0)[0]  # 80 < 68 + 21.6
    assert not judge(path, cand('linear', 49.3, 55e3, anchor=40e3), 55.0)[0]  # never tighter
    ok, why = judge(cand('e', 26.1, 95e3, extra=2), cand('linear', 49.3, 55e3, anchor=68e3),
                    55.0)
    assert not ok and 'worse than 6.8e+04 of the single-mass anchor' in why[-1]
    # above the data's RMS still fails whatever the anchor
    assert not judge(cand('e', 26.0, 230e3, extra=2), cand('linear', 49.9, 347e3, anchor=250e3),
                     55.0)[0]


def test_the_blind_bench_calls_a_run_undetectable_exactly_where_no_effect_can_pass():
    import importlib.util
    from pathlib import Path

    from mkm_ros.diagnosis.judge import MAX_DELTA_BIC, MIN_GAIN, compare
    path = Path(__file__).resolve().parent.parent / 'benchmarks' / 'bench_blind.py'
    spec = importlib.util.spec_from_file_location('bench_blind', path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    noise, n_eff = 5.0, 60.0
    for ratio in np.linspace(0.8, 1.6, 81):  # before / noise
        ref = SimpleNamespace(error=ratio * noise, n_extra=0)
        best = SimpleNamespace(error=noise, n_extra=1)  # one parameter, down to the noise
        gain, dbic = compare(best, ref, n_eff)
        can = gain >= MIN_GAIN and dbic <= MAX_DELTA_BIC
        assert bench.detectable(ratio * noise, noise, n_eff) == can, ratio
    assert not bench.detectable(1.05 * noise, noise, n_eff)
    assert bench.detectable(1.5 * noise, noise, n_eff)
    assert bench.detectable(None, noise, n_eff)  # no JSON: judged as it is


def test_an_effect_with_a_start_chain_of_its_own_is_started_there_at_every_probe(monkeypatch):
    import pytest

    from mkm_ros.config import default_config_path, load_settings
    from mkm_ros.data.load import load_acd
    from mkm_ros.diagnosis import flow, get
    from mkm_ros.diagnosis.model import ExtendedModel
    from mkm_ros.diagnosis.scales import uniform_chain
    from mkm_ros.fitting.problem import build_problem

    class Captured(Exception):
        pass

    def capture(models, starts, *args, **kwargs):
        raise Captured(models, starts)

    monkeypatch.setattr(flow, 'swarm_starts', capture)
    problem = build_problem(load_settings(default_config_path()), load_acd())
    linear, path = ExtendedModel(problem, (), 4), get('second_load_path')
    scales = {'crush_m': 0.6, 'mean_force_N': 3.0e5}
    with pytest.raises(Captured) as got:
        flow._fit_singles(linear, SimpleNamespace(x=problem.x_init), (path,), scales, None)
    (mdl,), (rows,) = got.value.args
    own = np.clip(path.start_chain(problem.chain, uniform_chain(problem)), problem.lower,
                  problem.upper)
    probes = path.probes(scales)
    want = np.array([mdl.vector(own, {path.name: p}) for p in probes])
    assert np.allclose(rows[-len(probes):], want)  # no anchor given: the own starts come last


def test_the_anchor_yardstick_holds_the_signals_the_reference_holds_out():
    from mkm_ros.diagnosis.flow import _anchor_held
    anchor = {'signals': {'barrier_force': {'rmse': 68e3, 'weight': 0.0},
                          'body_accel': {'rmse': 33.0, 'weight': 1.0}}}
    held = SimpleNamespace(held_out={'barrier_force_N': 348e3})
    assert _anchor_held(anchor, held) == {'barrier_force_N': 68e3}
    assert _anchor_held(anchor, SimpleNamespace(held_out={})) == {}  # fitted, not held out
    assert _anchor_held(None, held) == {}  # no anchor (the force scenario)
    anchor['signals']['barrier_force']['rmse'] = None
    assert _anchor_held(anchor, held) == {}


def test_each_local_swarm_draws_from_its_own_stream():
    # adding a model, or more start rows for one, leaves every other model's search alone
    from mkm_ros.config import default_config_path, load_settings
    from mkm_ros.data.load import load_acd
    from mkm_ros.diagnosis import get
    from mkm_ros.diagnosis.model import ExtendedModel
    from mkm_ros.diagnosis.refit import swarm_starts
    from mkm_ros.diagnosis.scales import uniform_chain
    from mkm_ros.fitting.problem import build_problem

    problem = build_problem(load_settings(default_config_path(), {'pso.seed': 3}), load_acd())
    linear = ExtendedModel(problem, (), 4)
    a, b = (linear.with_effects((get(n),)) for n in ('time_offset', 'plastic_unloading'))
    start = uniform_chain(problem)
    rows_a = np.array([a.vector(start, {'time_offset': [t]}) for t in (0.0, 0.002, 0.004)])
    rows_b = np.array([b.vector(start, {'plastic_unloading': [5.0]})])
    alone = swarm_starts([b], [rows_b], 3)[0]
    beside = swarm_starts([a, b], [rows_a, rows_b], 3)
    assert np.array_equal(alone, beside[1])
    assert not np.array_equal(swarm_starts([b], [rows_b], 4)[0], alone)  # the seed still counts


def test_the_own_chain_is_an_lm_track_of_its_own(monkeypatch):
    # pruned apart from the common starts: a start far from the reference's basin may begin
    # worse than its rows and end far below them
    import pytest

    from mkm_ros.config import default_config_path, load_settings
    from mkm_ros.data.load import load_acd
    from mkm_ros.diagnosis import flow, get
    from mkm_ros.diagnosis.model import ExtendedModel
    from mkm_ros.diagnosis.scales import uniform_chain
    from mkm_ros.fitting.problem import build_problem

    class Captured(Exception):
        pass

    def capture(models, starts, **kwargs):
        raise Captured(models, starts)

    best = 7.0  # a sentinel for the swarm's best, which swarm_starts puts first
    monkeypatch.setattr(flow, 'swarm_starts',
                        lambda models, starts, *a: [np.vstack([np.full_like(s[:1], best), s])
                                                    for s in starts])
    monkeypatch.setattr(flow, 'refit', capture)
    problem = build_problem(load_settings(default_config_path()), load_acd())
    linear = ExtendedModel(problem, (), 4)
    path, plastic = get('second_load_path'), get('plastic_unloading')
    scales = {'crush_m': 0.6, 'mean_force_N': 3.0e5, 'restitution': 0.2}
    anchor = {'parameters': {'k_N_per_m': 8e5, 'c_Ns_per_m': 2e3, 'unloading_ratio': 20.0}}
    with pytest.raises(Captured) as got:
        flow._fit_singles(linear, SimpleNamespace(x=problem.x_init), (path, plastic), scales,
                          None, anchor)
    models, starts = got.value.args
    assert [m.name for m in models] == ['second_load_path', 'plastic_unloading',
                                        'second_load_path']
    own = np.clip(path.start_chain(problem.chain, uniform_chain(problem)), problem.lower,
                  problem.upper)
    want = np.array([models[0].vector(own, {path.name: p}) for p in path.probes(scales)])
    assert np.allclose(starts[2], want)
    assert not any(np.allclose(row, w) for row in starts[0] for w in want)
    # the swarm's best, off, probes, uniform, anchor: the common track keeps all but the own
    assert len(starts[0]) == 1 + 1 + len(want) + 1 + 1 and np.all(starts[0][0] == best)
    assert len(starts[1]) == 1 + 1 + len(plastic.probes(scales)) + 1 + 1
    anchor_row = starts[0][-1]
    assert np.allclose(anchor_row[:6], np.clip(6 * 8e5, problem.lower[:6], problem.upper[:6]))


def test_the_load_path_is_found_with_the_load_cells_fitted_too():
    # the bundled test, barrier force in the objective: the own chain's starts begin at 77-94
    # against the reference rows' 58.6 and end at 45.9; pruned with them they were lost
    from mkm_ros.config import default_config_path, load_settings
    from mkm_ros.data.load import load_acd
    from mkm_ros.diagnosis import run_diagnosis
    from mkm_ros.fitting.problem import build_problem
    problem = build_problem(load_settings(default_config_path(),
                                          {'objective.weights.barrier_force': 1.0}), load_acd())
    d = run_diagnosis(problem)
    path = next(c for c in d.candidates if c.name == 'second_load_path')
    assert path.error < 0.85 * d.reference.error and not path.switched_off


def test_a_discovered_law_replaces_a_partial_explanation_only_when_clearly_better(monkeypatch):
    # flow._compete: over an accepted library model that leaves a structured residual the law
    # from the data wins only with a BIC lower by AMBIGUOUS_BIC; without an accepted model a
    # qualified law is chosen; an unqualified one never; the JSON says against what
    from mkm_ros.diagnosis import flow
    from mkm_ros.diagnosis.judge import AMBIGUOUS_BIC

    def compete(law_bic, qualified=True, library_bic=-40.0):
        law = SimpleNamespace(name='discovered', delta_bic=law_bic, qualified=qualified)
        monkeypatch.setattr(flow, '_discovery', lambda *a: (law, {'formula_symbols': 'F'}))
        library = (None if library_bic is None else
                   SimpleNamespace(name='second_load_path', delta_bic=library_bic))
        candidates = []
        chosen, found = flow._compete(library, candidates, None, None, 50.0, None)
        assert candidates == [law]
        return chosen, found, law, library

    chosen, found, law, library = compete(-40.0 - AMBIGUOUS_BIC + 0.5)
    assert chosen is library and found['against'] == {
        'model': 'second_load_path', 'delta_bic': -40.0, 'replaced': False,
        'rule': f'replaces the partial explanation with a BIC lower by {AMBIGUOUS_BIC:g}'}
    chosen, found, law, _ = compete(-40.0 - AMBIGUOUS_BIC - 0.5)
    assert chosen is law and found['against']['replaced']
    chosen, found, law, library = compete(-90.0, qualified=False)
    assert chosen is library and not found['against']['replaced']
    chosen, found, law, _ = compete(-12.0, library_bic=None)
    assert chosen is law and 'against' not in found
    chosen, _, _, _ = compete(-12.0, qualified=False, library_bic=None)
    assert chosen is None
    from mkm_ros.reporting.diagnosis import _against
    kept = _against({'against': {'model': 'second_load_path', 'delta_bic': -40.0,
                                 'replaced': False}, 'delta_bic': -45.5})
    assert kept == ('against second_load_path (a partial explanation, BIC -40.0): kept, the law '
                    'is not clearly better (the law: BIC -45.5)')
