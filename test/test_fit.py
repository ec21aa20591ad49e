"""Fitting on the core: reproducibility, recovery of a known chain, bounds, the bundled test."""
import warnings

import numpy as np
import pytest

from mkm_ros.config import default_config_path, load_settings
from mkm_ros.data.acd import AcdData
from mkm_ros.data.load import load_acd
from mkm_ros.fitting.fit import BoundWarning, fit
from mkm_ros.fitting.problem import build_problem
from mkm_ros.model.chain import two_mass
from mkm_ros.model.simulate import Scenario, simulate


def _small(settings_over=None, acd=None):
    over = {'pso.particles': 12, 'pso.iterations': 15}
    over.update(settings_over or {})
    return build_problem(load_settings(default_config_path(), over), acd or load_acd(None))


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


def test_recovers_a_known_two_mass_chain():
    chain = two_mass(1500.0)
    k_true, c_true = np.array([8.0e5]), np.array([2.0e4])
    sc = Scenario(kind='barrier', duration_s=0.2, dt_s=1e-4, v0_mps=15.0)
    sim = simulate(chain, k_true, c_true, sc)
    acd = AcdData(sc.t_s, sim.body_accel_mps2[0], sim.deformation_m[0], 15.0, 1500.0, {}, 'synthetic')
    over = {'model.preset': 'two_mass', 'pso.particles': 20, 'pso.iterations': 40, 'pso.constriction': True,
            'k1': 1e6, 'c1': 1e4}
    problem = build_problem(load_settings(None, over), acd)
    res = fit(problem)
    assert res.error < 0.01 * np.abs(acd.accel_mps2).max()
    assert res.parameters['k1'] == pytest.approx(k_true[0], rel=0.02)
    assert res.metrics['iso18571']['overall'] > 0.95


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
