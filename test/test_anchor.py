"""The single-mass bilinear elasto-plastic anchor: its closed-form simulation against an ODE
integration written here (own code, solve_ivp), its fit on data of known parameters, and its
place on the bundled test (a 12-parameter linear chain loses to it)."""
import warnings

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mkm_ros.config import default_config_path, load_settings
from mkm_ros.data.acd import AcdData
from mkm_ros.data.load import load_acd
from mkm_ros.fitting.anchor import fit_anchor
from mkm_ros.fitting.fit import fit
from mkm_ros.fitting.problem import build_problem
from mkm_ros.model.bilinear import simulate_bilinear

MASS, V0 = 1460.0, 13.7


def ode_bilinear(k, ratio, c, t0, t):
    """Crush (T,) and body acceleration (T,) by solve_ivp: load until d' = 0, unload along
    slope ratio·k until the force would pull, then fly free; contact starts at t0."""
    def loading(_, s):
        return [s[1], -(k * s[0] + c * s[1]) / MASS]

    def turns(_, s):
        return s[1]
    turns.terminal, turns.direction = True, -1
    a = solve_ivp(loading, (0.0, t[-1]), [0.0, V0], events=turns, dense_output=True,
                  rtol=1e-11, atol=1e-13)
    t1 = a.t_events[0][0]
    d_max = a.sol(t1)[0]
    set_ = d_max * (1 - 1 / ratio)

    def unloading(_, s):
        return [s[1], -(ratio * k * (s[0] - set_) + c * s[1]) / MASS]

    def lets_go(_, s):
        return ratio * k * (s[0] - set_) + c * s[1]
    lets_go.terminal, lets_go.direction = True, -1
    b = solve_ivp(unloading, (t1, t[-1] + t1), [d_max, 0.0], events=lets_go, dense_output=True,
                  rtol=1e-11, atol=1e-13)
    t2 = b.t_events[0][0]
    d_sep, v_sep = b.sol(t2)
    tau = t - t0
    d = np.zeros_like(t)
    acc = np.zeros_like(t)
    one = (tau >= 0) & (tau < t1)
    two = (tau >= t1) & (tau < t2)
    three = tau >= t2
    s1, s2 = a.sol(tau[one]), b.sol(tau[two])
    d[one], acc[one] = s1[0], -(k * s1[0] + c * s1[1]) / MASS
    d[two], acc[two] = s2[0], -(ratio * k * (s2[0] - set_) + c * s2[1]) / MASS
    d[three] = d_sep + v_sep * (tau[three] - t2)
    travel = np.where(tau < 0, V0 * t, V0 * t0 + d)
    return travel, acc


def test_closed_form_phases_match_an_ode_integration():
    t = np.arange(0.0, 0.2, 1e-4)
    cases = [(6.5e5, 8.0, 1.2e4, 0.0), (1.1e6, 1.5, 3.0e4, 0.004), (4.0e5, 40.0, 2.0e5, 0.0)]
    resp = simulate_bilinear(np.array(cases), MASS, V0, t)
    for i, case in enumerate(cases):
        travel, acc = ode_bilinear(*case, t)
        peak = np.abs(acc).max()
        assert np.abs(resp.accel_mps2[i] - acc).max() < 2e-3 * peak, case
        assert np.abs(resp.d_m[i] - travel).max() < 1e-5, case
    assert np.all(resp.separation_s > resp.max_crush_s)
    assert np.all(resp.max_crush_s > resp.contact_s)


def test_a_stiff_unloading_separates_at_its_first_force_zero_within_a_grid_step():
    # ku = 1e11 N/m rings faster than the 1 ms grid: the force crosses zero three times in
    # the first step after the largest crush; the car separates at the first (found by review)
    k, ratio, c, t0 = 1.0e8, 1000.0, 100.0, 0.01
    resp = simulate_bilinear(np.array([k, ratio, c, t0]), MASS, V0, np.arange(301) * 1e-3)
    t_max, t_sep = resp.max_crush_s[0], resp.separation_s[0]
    # by hand, underdamped both ways: loading from d = 0 at V0, its largest crush d_max, then the
    # unloading from d - d_p = d_max / r at rest, F = ku (d - d_p) + c d', d_p = d_max (1 - 1/r)

    def rates(kappa):
        wn, zeta = np.sqrt(kappa / MASS), c / (2.0 * np.sqrt(MASS * kappa))
        return zeta * wn, wn * np.sqrt(1.0 - zeta ** 2)

    s1, w1 = rates(k)
    t_load = np.linspace(0.0, 2.0 * np.pi / w1, 400_001)
    d_max = (V0 / w1 * np.exp(-s1 * t_load) * np.sin(w1 * t_load)).max()
    s2, w2 = rates(ratio * k)
    tau = np.linspace(0.0, 1e-3, 200_001)
    y = (d_max / ratio) * np.exp(-s2 * tau) * (np.cos(w2 * tau) + s2 / w2 * np.sin(w2 * tau))
    v = np.gradient(y, tau)
    first = tau[np.argmax(ratio * k * y + c * v <= 0.0)]
    assert 0.0 < first < 0.5e-3 and t_sep - t_max == pytest.approx(first, abs=1e-8)


def test_fit_recovers_known_bilinear_parameters():
    truth = (8.2e5, 6.0, 2.2e4, 0.003)
    t = np.arange(-0.01, 0.16, 1e-4)
    travel, acc = ode_bilinear(*truth, np.clip(t, 0, None))
    travel = np.where(t < 0, 0.0, travel)
    acd = AcdData(t, acc, travel, V0, MASS, {}, 'bilinear truth')
    problem = build_problem(load_settings(None, {'model.preset': 'single_kelvin'}), acd)
    res = fit_anchor(problem)
    assert res.error < 0.01 * np.abs(acc).max()
    got = res.parameters
    assert got['k_N_per_m'] == pytest.approx(truth[0], rel=0.02)
    assert got['unloading_ratio'] == pytest.approx(truth[1], rel=0.05)
    assert got['c_Ns_per_m'] == pytest.approx(truth[2], rel=0.05)
    assert got['t0_s'] == pytest.approx(truth[3], abs=2e-4)
    js = res.to_json()
    assert set(js) >= {'error', 'parameters', 'iso18571'} and js['iso18571']['overall'] > 0.95


def test_on_the_bundled_test_the_linear_chain_loses_to_the_anchor():
    problem = build_problem(load_settings(default_config_path()), load_acd())
    anchor = fit_anchor(problem)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        chain = fit(problem)
    assert anchor.error < chain.error  # body acceleration and load cells, as both were fitted
    body = [r.metrics['signals']['body_accel']['rmse'] for r in (anchor, chain)]
    assert body[0] < 0.8 * body[1]  # 34.9 against 48.3 m/s²
    assert anchor.metrics['signals']['barrier_force']['iso18571']['overall'] > 0.7
