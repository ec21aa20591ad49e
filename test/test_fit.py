"""Fitting on the core: PSO + polish, the objective's definition, bounds, the bundled test.

Synthetic data come from test/kelvin_truth.py (solve_ivp, own constants: blind)."""
import warnings

import numpy as np
import pytest

from kelvin_truth import two_mass_barrier
from mkm_ros.config import default_config_path, load_settings
from mkm_ros.data.acd import AcdData
from mkm_ros.data.load import load_acd
from mkm_ros.errors import InputError
from mkm_ros.fitting.fit import BoundWarning, fit
from mkm_ros.fitting.problem import build_problem
from mkm_ros.model.result import total_force
from mkm_ros.signals.cfc import cfc_filter

# the truth's own constants (not the library's presets)
M_BODY, M_FRONT, K_TRUE, C_TRUE, V0 = 1240.0, 310.0, 7.5e5, 1.8e4, 12.4


def _small(settings_over=None, acd=None):
    over = {'pso.particles': 12, 'pso.iterations': 15}
    over.update(settings_over or {})
    return build_problem(load_settings(default_config_path(), over), acd or load_acd(None))


def _truth_acd(dt=1e-3, metadata=None, raw_accel=False):
    t, a, x, f = two_mass_barrier(M_BODY, M_FRONT, K_TRUE, C_TRUE, V0, 0.15, dt)
    return AcdData(t, a, x, V0, M_BODY + M_FRONT, dict(metadata or {}), 'two-mass truth', f)


def _truth_problem(acd, over=None):
    settings = {'model.preset': 'two_mass', 'model.masses_kg': [M_BODY, M_FRONT],
                'model.scale_to_test_mass': False, 'pso.particles': 16, 'pso.iterations': 20,
                'k1': 1.0e6, 'c1': 1.0e4}
    settings.update(over or {})
    return build_problem(load_settings(None, settings), acd)


def test_same_seed_same_result_and_other_seed_differs():
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', BoundWarning)
        a = fit(_small())
        b = fit(_small())
        c = fit(_small({'pso.seed': 7}))
    assert a.error == b.error and a.parameters == b.parameters
    assert np.array_equal(a.history, b.history)
    assert c.parameters != a.parameters
    assert np.all(np.diff(a.history) <= 0)


def test_pso_and_polished_results_are_both_reported_and_polish_never_loses():
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', BoundWarning)
        polished = fit(_small())
        paper = fit(_small(), polish='none')
    assert polished.pso_error == polished.history[-1] == paper.error == paper.pso_error
    assert polished.pso_parameters == paper.parameters
    assert polished.error < polished.pso_error  # the paper's swarm stops short of a minimum
    assert polished.polish.nfev > 0 and paper.polish is None
    assert polished.metrics['error'] == pytest.approx(polished.error, rel=1e-12)
    js = polished.to_json(_small())
    assert js['error'] == polished.error and js['pso_error'] == polished.pso_error
    assert js['polish']['starts'] == len(polished.polish.starts) >= 2
    assert js['identifiability']['count_undetermined'] == len(polished.identifiability
                                                              .undetermined)


def test_polish_reaches_a_known_chain_from_a_short_swarm():
    problem = _truth_problem(_truth_acd())
    res = fit(problem)
    peak = np.abs(problem.target.accel_mps2).max()
    assert res.pso_error > 10 * res.error  # 16 x 20 particles alone do not get there
    assert res.error < 1e-3 * peak
    assert res.parameters['k1'] == pytest.approx(K_TRUE, rel=1e-3)
    assert res.parameters['c1'] == pytest.approx(C_TRUE, rel=1e-3)
    assert res.metrics['iso18571']['overall'] > 0.99


def test_the_model_is_filtered_like_the_data_channel():
    """Data at 10 kHz filtered CFC 60 (as a crash lab does); the model at the true k, c scores
    far better when it is filtered the same way than unfiltered."""
    t, a, x, f = two_mass_barrier(M_BODY, M_FRONT, K_TRUE, C_TRUE, V0, 0.15, 1e-4)
    pre = np.arange(-200, 0) * 1e-4
    t_all = np.concatenate([pre, t])
    a_all = np.concatenate([np.zeros(pre.size), a])
    a60 = cfc_filter(a_all, 1e-4, 60)
    truth = np.array([K_TRUE, C_TRUE])
    errors = {}
    for meta in ({'accel_cfc': '60'}, {}):
        acd = AcdData(t_all, a60, None, V0, M_BODY + M_FRONT, meta, 'filtered truth')
        problem = _truth_problem(acd)
        errors[bool(meta)] = float(problem.errors(truth[None])[0])
        assert problem.objective.signals[0].cfc == (60 if meta else None)
    assert errors[True] < 0.4 * errors[False]


def test_multi_signal_error_is_the_normalised_sum_of_squares():
    acd = _truth_acd()
    over = {'objective.weights.barrier_force': 2.0}
    problem = _truth_problem(acd, over)
    x = np.array([[K_TRUE, C_TRUE], [1.3 * K_TRUE, 0.6 * C_TRUE]])
    sim = problem.simulate(x)
    err = problem.score(sim)
    assert err[0] < 1e-6 * np.abs(acd.accel_mps2).max()  # the model's barrier force is the truth's
    mask = problem.target.mask
    body, force = problem.target.accel_mps2[mask], np.interp(problem.scenario.t_s, acd.t_s,
                                                             acd.barrier_force_N)[mask]
    model_body = sim.a[1, mask, 0]
    model_force = sim.a[1, mask] @ np.array([M_BODY, M_FRONT])  # sum of m·a = barrier force

    def rms(v):
        return np.sqrt(np.mean(v ** 2))
    expected = np.sqrt(rms(model_body - body) ** 2
                       + 2.0 * (rms(body) / rms(force) * rms(model_force - force)) ** 2)
    assert err[1] == pytest.approx(expected, rel=1e-9)
    assert np.linalg.norm(problem.objective.residuals(sim)[1]) == pytest.approx(err[1], rel=1e-12)
    signals = fit(problem).metrics['signals']
    assert signals['barrier_force']['weight'] == 2.0 and signals['barrier_force']['unit'] == 'N'
    assert signals['barrier_force']['rmse'] < 1e-3 * rms(force)


def test_signals_the_record_or_scenario_lacks_are_fitted_without_with_a_note():
    import dataclasses
    force = _truth_acd()  # body acceleration, crush and the wall force
    acd = AcdData(force.t_s, force.accel_mps2, force.deformation_m, V0, force.test_mass_kg, {},
                  'no load cells')
    p = _truth_problem(acd, {'objective.weights.engine_accel': 1.0,
                             'objective.weights.barrier_force': 2.0})
    assert p.objective.names == ['body_accel']
    assert sum('has no engine_accel signal; fitted without it' in n for n in p.notes) == 1
    assert sum('has no barrier_force signal; fitted without it' in n for n in p.notes) == 1
    p = _truth_problem(force, {'scenario.kind': 'force'})  # weighted 1 by default
    assert p.objective.names == ['body_accel']
    assert any('the force scenario has no barrier force; fitted without it' in n
               for n in p.notes)
    assert _truth_problem(force, {}).objective.names == ['body_accel', 'barrier_force']
    assert _truth_problem(force, {'objective.weights.barrier_force': 0.0}).objective.names \
        == ['body_accel']
    notes = _truth_problem(force, {}).notes
    assert not any('fitted without' in n for n in notes)
    assert any(n.startswith('barrier_force_cfc: ') and 'compared unfiltered' in n for n in notes)
    stated = dataclasses.replace(force, metadata={'barrier_force_cfc': '60'})
    assert not any('barrier_force_cfc' in n for n in _truth_problem(stated, {}).notes)


def test_signals_the_model_or_data_cannot_give_are_one_line_errors():
    import dataclasses
    acd = _truth_acd()
    p = _truth_problem(acd, {})  # the weights given to a problem directly are checked
    with pytest.raises(InputError, match='objective.weights.engine_accel: .*has no engine_accel'):
        dataclasses.replace(p, weights={'body_accel': 1.0, 'engine_accel': 1.0})
    engine = AcdData(acd.t_s, acd.accel_mps2, acd.deformation_m, V0, acd.test_mass_kg, {}, 'e',
                     engine_accel_mps2=acd.accel_mps2)
    with pytest.raises(InputError, match='the single_kelvin chain has no engine mass'):
        _truth_problem(engine, {'model.preset': 'single_kelvin', 'model.masses_kg': [],
                                'objective.weights.engine_accel': 1.0})
    with pytest.raises(InputError, match='only the barrier scenario has a barrier force'):
        dataclasses.replace(_truth_problem(acd, {'scenario.kind': 'force'}),
                            weights={'body_accel': 1.0, 'barrier_force': 1.0})
    with pytest.raises(InputError, match='polish.method'):
        _truth_problem(acd, {'polish.method': 'newton'})


def test_parameters_on_bounds_are_warned():
    with pytest.warns(BoundWarning, match='ended on its search bound'):
        res = fit(_small({'bounds.k_max': [2.0e4]}))
    assert res.on_bound


def test_bundled_test_masses_scaled_and_v0_taken():
    p = _small()
    assert p.chain.total_mass_kg == pytest.approx(1719.0)
    assert p.scenario.v0_mps == pytest.approx(15.86, abs=0.01)
    assert any('scaled' in n for n in p.notes)
    assert p.scenario.t_s[-1] <= p.acd.t_s[-1]
    assert p.objective.engine == 3  # mkm7: m4, engine and mount
    # the load cells are fitted by default, filtered with their class
    assert {s.name: s.cfc for s in p.objective.signals} == {'body_accel': 60, 'barrier_force': 60}
    assert set(p.target.signals) == {'body_accel', 'barrier_force', 'engine_accel', 'deformation'}
    # the bottom engine accelerometer ends at 66.9 ms: the engine signal is scored until then
    eng = p.target.signals['engine_accel']
    assert p.target.t_s[eng.mask][-1] == pytest.approx(0.066)


@pytest.mark.parametrize('kind', ['barrier', 'force'])
def test_the_fit_scores_the_body_channels_alone_with_the_same_bits(kind):
    """FitProblem.errors/residuals simulate only the body channels (body acceleration, crush,
    total force) when nothing else is scored: the errors and residuals are bit for bit those of
    a full SimResult (what a simulator node scores), with the load cells fitted too."""
    problem = build_problem(load_settings(default_config_path(),
                                          {'scenario.kind': kind,
                                           'objective.weights.barrier_force': 0.0}),
                            load_acd(None))
    rng = np.random.default_rng(4)
    x = np.exp(rng.uniform(np.log(problem.lower), np.log(problem.upper), (16, problem.lower.size)))
    full = problem.simulate(x)
    assert problem.objective.body_outputs
    assert np.array_equal(problem.errors(x), problem.score(full))
    assert np.array_equal(problem.residuals(x), problem.objective.residuals(full))
    if kind == 'barrier':
        both = build_problem(load_settings(default_config_path()), load_acd(None))
        assert both.objective.body_outputs  # the load cells: the total force, same bits
        assert problem._outputs['outputs'] == both._outputs['outputs'] == 'body'
        full = both.simulate(x)
        assert np.array_equal(both.errors(x), both.score(full))
        assert np.array_equal(both.residuals(x), both.objective.residuals(full))
        crush = build_problem(load_settings(default_config_path(),
                                            {'objective.deformation_weight': 1.0}), load_acd(None))
        assert not crush.objective.body_outputs  # the crush is summed otherwise on that path
        assert np.array_equal(crush.errors(x), crush.score(crush.simulate(x)))
        body = both.simulate(x, outputs='body')
        assert np.array_equal(body.total_force_N, total_force(full.a, full.chain.m))
        assert np.array_equal(body.body_accel_mps2, full.body_accel_mps2)
        # the multi-signal fit: the engine mass' acceleration on the body path too
        multi = build_problem(load_settings(default_config_path(),
                                            {'objective.weights.engine_accel': 1.0}),
                              load_acd(None))
        assert multi.objective.body_outputs and multi._outputs['engine'] == 3
        full = multi.simulate(x)
        assert np.array_equal(multi.errors(x), multi.score(full))
        assert np.array_equal(multi.residuals(x), multi.objective.residuals(full))
