"""The chain simulation against scipy's solve_ivp at tight tolerance, and its presets."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mkm_ros.errors import InputError
from mkm_ros.model.chain import (PAPER_C_OPT, PAPER_K_OPT, Chain, mkm7, preset, single_kelvin,
                                 two_mass)
from mkm_ros.model.result import total_force
from mkm_ros.model.simulate import Scenario, expm_batch, simulate


def _reference(chain, k, c, sc):
    """Independent event-driven integration of the same equations (Radau, rtol 1e-10)."""
    m = chain.m
    n = chain.n_masses
    k, c = np.asarray(k, float), np.asarray(c, float)

    def elem(z):
        x, v = z[:n], z[n:]
        return k * (x[:-1] - x[1:]) + c * (v[:-1] - v[1:])

    def rhs(t, z, held):
        f = np.zeros(n)
        e = elem(z)
        f[:-1] -= e
        f[1:] += e
        if sc.kind == 'force':
            f[-1] -= sc.force_N
        acc = f / m
        if held:
            acc[-1] = 0.0
        return np.concatenate([z[n:] * ([1] * (n - 1) + [0 if held else 1]), acc])

    t_eval = sc.t_s
    z = np.zeros(2 * n)
    held = sc.kind == 'barrier'
    if held:
        z[n:2 * n - 1] = sc.v0_mps
    t0, out_t, out_a = 0.0, [], []
    while t0 < t_eval[-1] - 1e-12:
        def release(t, z, held=held):
            return elem(z)[-1] if held else -z[n - 1]
        release.terminal = True
        release.direction = -1
        te = t_eval[(t_eval >= t0) & (t_eval <= t_eval[-1])]
        sol = solve_ivp(rhs, (t0, t_eval[-1]), z, method='Radau', rtol=1e-10, atol=1e-12,
                        t_eval=te, args=(held,), events=release if sc.kind == 'barrier' else None)
        for ti, zi in zip(sol.t, sol.y.T):
            if not out_t or ti > out_t[-1] + 1e-12:
                out_t.append(ti)
                out_a.append(rhs(ti, zi, held)[n])
        if sol.status == 1:
            t0 = sol.t_events[0][0]
            z = sol.y_events[0][0].copy()
            if not held:
                z[n - 1] = 0.0
                z[2 * n - 1] = 0.0
            held = not held
            # skip past the event so it is not found again at its own start
            z_next = solve_ivp(rhs, (t0, t0 + 1e-9), z, args=(held,), rtol=1e-12,
                               atol=1e-14).y[:, -1]
            t0, z = t0 + 1e-9, z_next
        else:
            break
    return np.interp(t_eval, out_t, out_a)


@pytest.mark.parametrize('kind', ['force', 'barrier'])
def test_body_acceleration_matches_solve_ivp(kind):
    chain = mkm7()
    if kind == 'force':
        sc = Scenario(kind='force', duration_s=0.5, dt_s=1e-3, force_N=50e3)
        k, c = PAPER_K_OPT, PAPER_C_OPT
    else:
        chain = chain.scaled_to(1719.0)
        sc = Scenario(kind='barrier', duration_s=0.3, dt_s=1e-3, v0_mps=15.86)
        k = np.array([6e5, 3e6, 4e6, 1.5e6, 5e6, 2e6])
        c = np.array([8e3, 2e4, 1e4, 1.2e4, 3e4, 1e4])
    res = simulate(chain, k, c, sc)
    ref = _reference(chain, k, c, sc)
    a1 = res.body_accel_mps2[0]
    peak = np.abs(ref).max()
    assert np.abs(a1 - ref).max() <= 1e-3 * peak
    if kind == 'barrier':
        assert res.contact[0, 0] and not res.contact[0, -1]  # the front left the barrier


def test_paper_force_scenario_peak_body_acceleration():
    # paper-notes: Table 1 masses + Table 2 k, c under a 50 kN step give about 38.5 m/s² and a
    # largest crush of about 1.57 m, not Table 3's 332.75 m/s² and 0.75 m
    res = simulate(mkm7(), PAPER_K_OPT, PAPER_C_OPT, Scenario(kind='force', duration_s=0.5))
    assert abs(np.abs(res.body_accel_mps2).max() - 38.5) < 0.1
    assert abs(res.deformation_m.max() - 1.57) < 0.01


def test_batch_equals_single_runs_bitwise():
    chain = mkm7().scaled_to(1719.0)
    sc = Scenario(kind='barrier', duration_s=0.2, v0_mps=15.86)
    rng = np.random.default_rng(3)
    k = 10 ** rng.uniform(5, 7, (6, 6))
    c = 10 ** rng.uniform(3, 5, (6, 6))
    batch = simulate(chain, k, c, sc).body_accel_mps2
    for i in range(6):
        assert np.array_equal(simulate(chain, k[i], c[i], sc).body_accel_mps2[0], batch[i])


def test_stepping_integrator_agrees_with_exact_one():
    chain = mkm7().scaled_to(1500.0)
    k = np.array([6e5, 3e6, 4e6, 1.5e6, 5e6, 2e6])
    c = np.array([8e3, 2e4, 1e4, 1.2e4, 3e4, 1e4])
    exact = simulate(chain, k, c, Scenario(kind='force', duration_s=0.3, force_N=1e5))
    hist = Scenario(kind='force', duration_s=0.3, force_time_s=(0.0, 1.0),
                    force_values_N=(1e5, 1e5), substeps=4)
    step = simulate(chain, k, c, hist)
    peak = np.abs(exact.body_accel_mps2).max()
    assert np.abs(step.body_accel_mps2 - exact.body_accel_mps2).max() < 1e-6 * peak


def test_single_mass_kelvin_has_the_analytic_crush():
    # one mass on a spring against a wall: C = v0 / omega, peak = v0 * omega
    m, v0, k = 1500.0, 15.0, 6e5
    chain = single_kelvin(m)
    sc = Scenario(kind='barrier', duration_s=0.3, dt_s=1e-4, v0_mps=v0)
    res = simulate(chain, [k], [1e-9], sc)
    omega = np.sqrt(k / chain.m[0])
    assert res.deformation_m.max() == pytest.approx(v0 / omega, rel=1e-3)
    assert np.abs(res.body_accel_mps2).max() == pytest.approx(v0 * omega, rel=1e-3)


def test_presets_and_scaling():
    assert mkm7().n_masses == 7 and two_mass().n_masses == 2
    assert preset('single_kelvin').n_elements == 1
    assert mkm7().scaled_to(1719.0).total_mass_kg == pytest.approx(1719.0)
    assert np.allclose(mkm7().scaled_to(2640.0).m, 2 * mkm7().m)
    with pytest.raises(InputError, match='model.preset'):
        preset('nope')
    with pytest.raises(InputError, match='m2 must be > 0'):
        Chain((1.0, 0.0), ('a', 'b'))


def test_bad_parameters_are_flagged_not_nan():
    res = simulate(mkm7(), [[-1.0] * 6, list(PAPER_K_OPT)], [list(PAPER_C_OPT)] * 2,
                   Scenario(kind='force', duration_s=0.1))
    assert res.stable.tolist() == [False, True]
    assert np.isfinite(res.a).all()


def test_unstable_integration_is_flagged():
    class Softening:
        n_params = 1

        def init_state(self, p, e):
            return {}

        def extra_force(self, delta, ddelta, k, c, params, state):
            return -params[:, :1] * k * delta  # negative stiffness: the chain runs away

    res = simulate(mkm7(), PAPER_K_OPT, PAPER_C_OPT, Scenario(kind='force', duration_s=0.5),
                   laws=[Softening()], law_params=[np.array([[50.0]])])
    assert not res.stable[0] and np.isfinite(res.a).all()


def test_expm_batch_matches_scipy():
    from scipy.linalg import expm
    from mkm_ros.model.linalg import system_matrices as _system_matrices
    rng = np.random.default_rng(0)
    k = 10 ** rng.uniform(4, 8, (6, 6))
    c = 10 ** rng.uniform(2, 6, (6, 6))
    scale = np.array([1e-5, 1e-4, 1e-3, 1e-3, 1e-2, 1e-3])[:, None, None]
    a = _system_matrices(mkm7().m, k, c) * scale
    ours = expm_batch(a)
    for i in range(len(a)):
        ref = expm(a[i])
        assert np.allclose(ours[i], ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())


def test_scenario_validation():
    with pytest.raises(InputError, match='scenario.v0_mps'):
        Scenario(kind='barrier', v0_mps=0.0)
    with pytest.raises(InputError, match='scenario.kind'):
        Scenario(kind='wall')


def test_one_set_alone_equals_it_inside_a_wide_batch():
    # a stiff candidate beside a soft one must not change the soft one's arithmetic
    chain = mkm7().scaled_to(1719.0)
    sc = Scenario(kind='barrier', duration_s=0.2, v0_mps=15.86)
    k = np.array([[1e4] * 6, [1e8] * 6])
    c = np.array([[1e2] * 6, [1e6] * 6])
    batch = simulate(chain, k, c, sc).body_accel_mps2
    assert np.array_equal(simulate(chain, k[0], c[0], sc).body_accel_mps2[0], batch[0])


@pytest.mark.parametrize('kind', ['force', 'barrier'])
def test_body_outputs_are_the_full_ones(kind):
    chain = mkm7().scaled_to(1719.0)
    sc = Scenario(kind=kind, duration_s=0.2, v0_mps=15.86, force_N=1e5)
    rng = np.random.default_rng(11)
    k = 10 ** rng.uniform(5, 7, (10, 6))
    c = 10 ** rng.uniform(3, 5, (10, 6))
    k[3, 2] = -1.0  # an invalid set is zeroed in both
    full = simulate(chain, k, c, sc)
    body = simulate(chain, k, c, sc, outputs='body')
    assert body.engine_accel_mps2 is None
    assert np.array_equal(body.stable, full.stable) and not body.stable[3]
    assert np.array_equal(body.body_accel_mps2, full.body_accel_mps2)
    assert np.allclose(body.deformation_m, full.deformation_m, rtol=0, atol=1e-12)
    assert np.array_equal(body.contact, full.contact)
    # the total force sum m_i a_i (the barrier force), summed as total_force sums a full run
    assert np.array_equal(body.total_force_N, total_force(full.a, chain.m))
    assert not body.total_force_N[3].any() and np.abs(body.total_force_N).max() > 1e4
    for bad, outputs in ((7, 'body'), (-1, 'body'), (3, 'all')):
        with pytest.raises(InputError, match='engine: a mass index 0..6'):
            simulate(chain, k, c, sc, outputs=outputs, engine=bad)
    for mass in (3, 6):  # any one more mass, the front one included: a full run's bits
        extra = simulate(chain, k, c, sc, outputs='body', engine=mass)
        assert np.array_equal(extra.engine_accel_mps2, full.a[..., mass])
        assert np.array_equal(extra.body_accel_mps2, body.body_accel_mps2)
        assert np.array_equal(extra.total_force_N, body.total_force_N)


@pytest.mark.parametrize('kind', ['force', 'barrier'])
def test_numpy_twin_of_the_exact_path_matches_the_kernel(kind):
    from mkm_ros.model import jit
    if not jit.available():
        pytest.skip('numba not installed')
    chain = mkm7().scaled_to(1719.0)
    sc = Scenario(kind=kind, duration_s=0.3, v0_mps=15.86, force_N=1e5, substeps=2)
    rng = np.random.default_rng(12)
    k = 10 ** rng.uniform(5, 7, (9, 6))
    c = 10 ** rng.uniform(3, 5, (9, 6))
    fast = simulate(chain, k, c, sc)
    before = jit.use_compiled(False)
    try:
        ref = simulate(chain, k, c, sc)
    finally:
        jit.use_compiled(before)
    assert np.array_equal(fast.contact, ref.contact) and fast.stable.all()
    for q in ('x', 'v', 'a'):
        got, want = getattr(fast, q), getattr(ref, q)
        assert np.abs(got - want).max() <= 1e-9 * np.abs(want).max(), q
