"""Identifiability: predicted uncertainties against the spread of refits over noise seeds, and
the rule that names undetermined parameters. Data from test/kelvin_truth.py (blind)."""
import numpy as np
import pytest

from kelvin_truth import ar1_noise, two_mass_barrier
from mkm_ros.config import load_settings
from mkm_ros.data.acd import AcdData
from mkm_ros.fitting.identify import effective_n, identify, identify_fit
from mkm_ros.fitting.polish import PolishOptions, least_squares_polish
from mkm_ros.fitting.problem import build_problem
from mkm_ros.fitting.space import SearchSpace

M_BODY, M_FRONT, K_TRUE, C_TRUE, V0 = 1380.0, 260.0, 9.2e5, 2.6e4, 14.1
RHO, NOISE = 0.8, 0.04  # AR(1) noise: lag-1 correlation, std as a fraction of the peak


def _problem(accel, t, x):
    acd = AcdData(t, accel, x, V0, M_BODY + M_FRONT, {}, 'noisy two-mass truth')
    return build_problem(load_settings(None, {
        'model.preset': 'two_mass', 'model.masses_kg': [M_BODY, M_FRONT],
        'model.scale_to_test_mass': False, 'k1': K_TRUE, 'c1': C_TRUE}), acd)


def test_predicted_uncertainty_matches_the_spread_over_noise_seeds():
    t, a, x, _ = two_mass_barrier(M_BODY, M_FRONT, K_TRUE, C_TRUE, V0, 0.12, 1e-3)
    truth = np.array([[K_TRUE, C_TRUE]])
    estimates, sigmas, rhos = [], [], []
    for seed in range(14):
        noise = ar1_noise(np.random.default_rng(seed), t.size, NOISE * np.abs(a).max(), RHO)
        problem = _problem(a + noise, t, x)
        pol = least_squares_polish(problem.residuals, problem.space, truth,
                                   PolishOptions(max_iterations=40))
        ident = identify_fit(problem, pol)
        estimates.append(np.log10(pol.x))
        sigmas.append([p.sigma_z for p in ident.parameters])
        rhos.append(ident.rho1['body_accel'])
        assert ident.undetermined == []
    spread = np.std(estimates, axis=0, ddof=1)
    predicted = np.sqrt(np.mean(np.square(sigmas), axis=0))
    assert np.mean(rhos) == pytest.approx(RHO, abs=0.1)  # the residual is the noise
    assert np.all(spread / predicted > 0.55) and np.all(spread / predicted < 1.8), \
        (spread, predicted)
    # without the N_eff correction the prediction would be sqrt((1+rho)/(1-rho)) = 3x too small
    assert np.all(spread / (predicted / 3.0) > 1.8)


def test_unseen_and_bounded_parameters_are_named_undetermined():
    rng = np.random.default_rng(1)
    jac = np.column_stack([rng.normal(size=200), np.zeros(200), rng.normal(size=200)])
    residual = rng.normal(scale=0.01, size=200)
    space = SearchSpace.of([1e3, 1e3, 1.0], [1e7, 1e7, 5.0], [True, True, False])
    x = np.array([1e5, 1e5, 5.0])  # the third sits on its upper bound
    ident = identify(jac, residual, x, space, ['seen', 'unseen', 'linear'],
                     {'body_accel': slice(0, 200)})
    seen, unseen, linear = ident.parameters
    assert seen.determined and seen.width_decades < 0.01
    assert not unseen.determined and unseen.width_decades > 100
    assert not linear.determined and linear.on_bound and 'bound' in linear.reason
    assert ident.undetermined == ['unseen', 'linear']
    assert ident.to_json()['count_undetermined'] == 2


def test_effective_sample_size_of_white_and_correlated_residuals():
    rng = np.random.default_rng(3)
    n_white, rho_white = effective_n(rng.normal(size=4000))
    assert rho_white < 0.05 and n_white > 3600
    n_red, rho_red = effective_n(ar1_noise(rng, 4000, 1.0, 0.9))
    assert rho_red == pytest.approx(0.9, abs=0.03)
    assert n_red == pytest.approx(4000 * 0.1 / 1.9, rel=0.3)


def test_the_diagnosis_names_what_its_models_leave_undetermined():
    # the diagnosis' own batch Jacobian into the same rule gives the fit's intervals; a second
    # load path whose gap (1 m, its bound) the 0.5 m crush never closes determines nothing
    from mkm_ros.diagnosis.effects.load_path import SecondLoadPath
    from mkm_ros.diagnosis.model import ExtendedModel
    from mkm_ros.diagnosis.refit import identifiability
    t, a, x, _ = two_mass_barrier(M_BODY, M_FRONT, K_TRUE, C_TRUE, V0, 0.12, 1e-3)
    noise = ar1_noise(np.random.default_rng(3), t.size, NOISE * np.abs(a).max(), RHO)
    problem = _problem(a + noise, t, x)
    pol = least_squares_polish(problem.residuals, problem.space, np.array([[K_TRUE, C_TRUE]]),
                               PolishOptions(max_iterations=40))
    fitted = identify_fit(problem, pol)
    linear = identifiability(ExtendedModel(problem, ()), pol.x)
    assert linear.undetermined == [] and [p.name for p in linear.parameters] == ['k1', 'c1']
    for mine, theirs in zip(linear.parameters, fitted.parameters):
        assert mine.value == pytest.approx(theirs.value, rel=1e-9)
        assert mine.sigma_z == pytest.approx(theirs.sigma_z, rel=0.15)
    model = ExtendedModel(problem, (SecondLoadPath(),))
    ident = identifiability(model, model.vector(pol.x, {'second_load_path': [1.0, 1e6]}))
    assert ident.undetermined == ['second_load_path.gap_m', 'second_load_path.stiffness_N_per_m']
    gap, k2 = ident.parameters[2:]
    assert gap.on_bound and not k2.on_bound and k2.width_decades > 100  # unseen, not bounded


def test_a_signed_parameter_is_judged_by_the_size_of_its_ends():
    # a time offset of -6.0 ms known to +-0.6 ms is determined; one whose interval holds 0 is not
    rng = np.random.default_rng(2)
    jac = np.column_stack([rng.normal(size=400), rng.normal(size=400)])
    residual = rng.normal(scale=1.0, size=400)
    space = SearchSpace.of([-0.02, -0.02], [0.02, 0.02], [False, False])
    scale = np.array([0.3e-3, 3e-3]) * np.sqrt(np.sum(jac ** 2, axis=0))  # sigma 0.3, 3 ms
    ident = identify(jac / scale, residual, np.array([-0.006, -0.002]), space,
                     ['sharp', 'loose'], {'body_accel': slice(0, 400)})
    sharp, loose = ident.parameters
    assert sharp.low < sharp.value < sharp.high < 0.0 and sharp.determined
    assert sharp.width_decades == pytest.approx(np.log10(sharp.low / sharp.high))
    assert loose.low < 0.0 < loose.high and not loose.determined
    assert 'unbounded' in loose.reason
