"""Tests of the global-best PSO (mkm_ros.fitting.pso), its search space (fitting.space) and
the least-squares polish (fitting.polish) on analytic objectives."""
import dataclasses

import numpy as np
import pytest

from mkm_ros.errors import InputError
from mkm_ros.fitting.polish import least_squares_polish, pick_starts
from mkm_ros.fitting.pso import (CONSTRICTION_C, CONSTRICTION_INERTIA, PsoOptions, Swarm,
                                 pso_minimize)
from mkm_ros.fitting.space import SearchSpace

SHIFT = np.array([1.3, -0.7, 2.1, 0.4, -2.2])  # optimum off-centre so the box centre does not win


def sphere(X):
    return ((X - SHIFT[:X.shape[1]]) ** 2).sum(axis=1)


def rosenbrock(X):
    Y = X - SHIFT[:X.shape[1]] + 1.0  # minimum 0 at X = SHIFT
    return (100.0 * (Y[:, 1:] - Y[:, :-1] ** 2) ** 2 + (1.0 - Y[:, :-1]) ** 2).sum(axis=1)


def rastrigin(X):
    Y = X - SHIFT[:X.shape[1]]
    return 10.0 * Y.shape[1] + (Y ** 2 - 10.0 * np.cos(2.0 * np.pi * Y)).sum(axis=1)


def box(dim, half=5.0):
    return -half * np.ones(dim), half * np.ones(dim)


@pytest.mark.parametrize('options', [PsoOptions(constriction=True), PsoOptions(inertia_end=0.4)])
def test_converges_on_sphere(options):
    r = pso_minimize(sphere, *box(5), options)
    assert r.success and r.fun < 1e-3
    np.testing.assert_allclose(r.x, SHIFT, atol=0.05)
    assert r.nit == 80 and r.nfev == 40 * 81
    assert r.history.shape == (81,) and r.history_x.shape == (81, 5)
    assert np.all(np.diff(r.history) <= 0)
    assert r.history[-1] == r.fun and np.array_equal(r.history_x[-1], r.x)
    assert r.message == 'maximum number of iterations reached' and r.on_bound == []


def test_paper_settings_improve_on_sphere_but_only_loosely():
    # w = 0.9 with c1 = c2 = 2 is outside the stability region: the swarm keeps exploring
    r = pso_minimize(sphere, *box(5))
    assert r.fun < 1.0 and r.fun < r.history[0] / 5


def test_converges_on_shifted_rosenbrock_and_rastrigin():
    r = pso_minimize(rosenbrock, *box(2), PsoOptions(constriction=True))
    assert r.fun < 1e-2
    np.testing.assert_allclose(r.x, SHIFT[:2], atol=0.2)
    r = pso_minimize(rastrigin, *box(2), PsoOptions(constriction=True))
    assert r.fun < 1e-3  # the global minimum, not one of the ~100 local ones in the box
    np.testing.assert_allclose(r.x, SHIFT[:2], atol=0.01)


def test_same_seed_is_bit_identical_and_other_seed_differs():
    a = pso_minimize(rastrigin, *box(3), PsoOptions(seed=7))
    b = pso_minimize(rastrigin, *box(3), PsoOptions(seed=7))
    c = pso_minimize(rastrigin, *box(3), PsoOptions(seed=8))
    assert np.array_equal(a.history_x, b.history_x) and np.array_equal(a.history, b.history)
    assert a.fun == b.fun and np.array_equal(a.x, b.x)
    assert not np.array_equal(a.history_x, c.history_x)


@pytest.mark.parametrize('target', [1e6, 3.7e6])  # 1e6 = 10**(3 + vmax): a clamped hop hits it
def test_log_space_finds_a_minimum_decades_away_efficiently(target):
    def relative(X):
        return ((X[:, 0] - target) / target) ** 2

    logs = [pso_minimize(relative, [1e3], [1e9], PsoOptions(seed=s, log_space=[True]))
            for s in range(10)]
    assert max(r.history[40] for r in logs) < 1e-4  # every seed within 1 % by iteration 40
    # linear search: the target holds 0.1 % of the range and some seeds stay on the lower wall
    lins = [pso_minimize(relative, [1e3], [1e9], PsoOptions(seed=s)) for s in range(10)]
    assert max(r.fun for r in lins) > 0.5


def test_log_space_candidates_stay_in_the_box_and_spread_over_decades():
    seen = []
    opts = PsoOptions(particles=30, iterations=10, log_space=[True, False])
    pso_minimize(lambda X: seen.append(X) or np.zeros(len(X)), [1e3, -1.0], [1e9, 1.0], opts)
    X = np.concatenate(seen)
    assert X[:, 0].min() >= 1e3 and X[:, 0].max() <= 1e9
    assert np.abs(X[:, 1]).max() <= 1.0
    assert np.mean(X[:30, 0] < 1e6) > 0.3  # uniform in log10: about half below the mid-decade


def test_infinite_or_nan_errors_never_win():
    def rejecting(X):
        e = sphere(X)
        e[X[:, 0] > 0] = np.inf  # the true optimum (x0 = 1.3) is rejected
        e[X[:, 1] > 0] = np.nan
        e[X[:, 2] < 0] = -np.inf  # a broken simulator's -inf is a rejection too
        return e

    r = pso_minimize(rejecting, *box(3))
    assert r.success and np.isfinite(r.fun)
    assert r.x[0] <= 0 and r.x[1] <= 0 and r.x[2] >= 0
    assert np.all(np.isfinite(r.history[np.argmax(np.isfinite(r.history)):]))


def test_a_single_finite_candidate_beats_all_rejected_ones():
    def one_finite(X):
        e = np.full(len(X), np.inf)
        e[3] = 1e12
        return e

    r = pso_minimize(one_finite, *box(2), PsoOptions(iterations=1))
    assert r.fun == 1e12 and r.success


def test_all_rejected_is_reported():
    r = pso_minimize(lambda X: np.full(len(X), np.nan), *box(2), PsoOptions(iterations=3))
    assert not r.success and r.fun == np.inf
    assert 'no candidate had a finite error' in r.message


def test_warm_start_at_optimum_is_best_from_iteration_zero():
    x_opt = np.array([2.5e5, 1.3, 7.0e3])
    lower, upper = [1e3, -5.0, 1.0], [1e9, 5.0, 1e5]

    def err(X):
        return ((np.log10(X[:, 0]) - np.log10(x_opt[0])) ** 2 + (X[:, 1] - x_opt[1]) ** 2
                + (X[:, 2] / x_opt[2] - 1) ** 2)

    opts = PsoOptions(iterations=10, log_space=[True, False, True])
    r = pso_minimize(err, lower, upper, opts, x0=[x_opt, [1e4, 0.0, 10.0]])
    assert r.history[0] == 0.0 and np.array_equal(r.history_x[0], x_opt)
    assert np.array_equal(r.x, x_opt)  # exactly as given, not a log10 round trip
    cold = pso_minimize(err, lower, upper, opts)
    assert cold.history[0] > 0


def test_on_bound_flags_a_minimum_outside_the_box():
    target = np.array([7.0, 0.5, -9.0])  # dims 0 and 2 outside [-5, 5]
    r = pso_minimize(lambda X: ((X - target) ** 2).sum(1), *box(3), PsoOptions(constriction=True),
                     names=['k1', 'c1', 'm1'])
    assert r.on_bound == ['k1', 'm1']
    assert r.x[0] == 5.0 and r.x[2] == -5.0
    r = pso_minimize(lambda X: ((X - target) ** 2).sum(1), *box(3), PsoOptions(constriction=True))
    assert r.on_bound == [0, 2]


@pytest.mark.parametrize('kwargs, message', [
    (dict(particles=0), 'pso.particles: must be >= 1 (got 0)'),
    (dict(iterations=0), 'pso.iterations: must be >= 1 (got 0)'),
    (dict(particles=2.5), 'pso.particles: must be an integer (got 2.5)'),
    (dict(c1=-1.0), 'pso.c1: must be a finite number >= 0 (got -1.0)'),
    (dict(inertia=float('nan')), 'pso.inertia: must be a finite number >= 0 (got nan)'),
    (dict(velocity_limit=0.0), 'pso.velocity_limit: must be in (0, 1] (got 0.0)'),
    (dict(seed=-3), 'pso.seed: must be >= 0 (got -3)'),
    (dict(boundary='wrap'), "pso.boundary: must be 'clip' or 'reflect' (got 'wrap')"),
    (dict(constriction=True, inertia_end=0.4),
     'pso.inertia_end: cannot be combined with constriction (constriction fixes w = 0.7298)'),
    (dict(log_space=['k']), "pso.log_space: must be a list of true/false flags (got ['k'])"),
])
def test_bad_options_raise_one_line_input_errors(kwargs, message):
    with pytest.raises(InputError) as info:
        PsoOptions(**kwargs)
    assert str(info.value) == message


@pytest.mark.parametrize('lower, upper, kwargs, message', [
    ([0.0, 3.0], [1.0, 2.0], dict(names=['k1', 'c1']), 'c1: lower bound 3 > upper bound 2'),
    ([0.0, 3.0], [1.0, 2.0], {}, 'x[1]: lower bound 3 > upper bound 2'),
    ([0.0, 1.0], [1.0, 2.0], dict(names=['k1', 'c1'], options=PsoOptions(log_space=[True, False])),
     'k1: log-space search needs lower bound > 0 (got 0)'),
    ([0.0, 1.0], [1.0, 2.0], dict(names=['k1']), 'pso.names: expected 2 names (got 1)'),
    ([0.0, 1.0], [1.0, 2.0], dict(options=PsoOptions(log_space=[True])),
     'pso.log_space: expected 2 flags (got 1)'),
    ([0.0, 1.0], [1.0, np.inf], {}, 'x[1]: bounds must be finite (got [1, inf])'),
    ([0.0, 1.0], [1.0, 2.0, 3.0], {}, 'pso.upper: shape (3,) does not match pso.lower (2,)'),
    ([0.0, 1.0], [1.0, 2.0], dict(x0=[0.5, 2.5], names=['a', 'b']),
     'pso.x0[0] b: 2.5 is outside bounds [1, 2]'),
    ([0.0, 1.0], [1.0, 2.0], dict(x0=[[0.5, 1.5, 0.0]]),
     'pso.x0: expected shape (M, 2) with 1 <= M <= 40 (got (1, 3))'),
])
def test_bad_bounds_names_and_warm_starts_raise(lower, upper, kwargs, message):
    with pytest.raises(InputError) as info:
        pso_minimize(sphere, lower, upper, **kwargs)
    assert str(info.value) == message and '\n' not in message


def test_wrong_number_of_errors_is_a_bug_not_silently_broadcast():
    with pytest.raises(ValueError, match='expected 40 errors'):
        pso_minimize(lambda X: np.zeros(3), *box(2))


def test_ask_tell_equals_pso_minimize():
    opts = PsoOptions(particles=15, iterations=25, seed=3, log_space=[False, True])
    lower, upper = [-5.0, 1e-2], [5.0, 1e4]

    def err(X):
        return (X[:, 0] - 1.0) ** 2 + np.log10(X[:, 1] / 3.0) ** 2

    swarm = Swarm(lower, upper, opts)
    while not swarm.done:
        swarm.tell(err(swarm.ask()))
    a, b = swarm.result(), pso_minimize(err, lower, upper, opts)
    for field in dataclasses.fields(a):
        va, vb = getattr(a, field.name), getattr(b, field.name)
        assert np.array_equal(va, vb) if isinstance(va, np.ndarray) else va == vb, field.name
    with pytest.raises(RuntimeError):
        swarm.ask()


def test_ask_is_repeatable_until_tell():
    swarm = Swarm(*box(3), PsoOptions(particles=5))
    first = swarm.ask()
    first[:] = 99.0  # a caller scribbling on its copy does not move the swarm
    assert np.array_equal(swarm.ask(), swarm.ask()) and np.abs(swarm.ask()).max() <= 5
    swarm.tell(np.arange(5.0))
    assert swarm.iteration == 0 and swarm.best_fun == 0.0


def test_callback_sees_each_iteration_and_can_stop():
    calls = []

    def callback(iteration, best_x, best_fun, positions, errors):
        calls.append((iteration, best_fun, positions.shape, errors.shape))
        return iteration == 4

    r = pso_minimize(sphere, *box(2), PsoOptions(particles=6), callback=callback)
    assert [c[0] for c in calls] == [0, 1, 2, 3, 4]
    assert calls[-1][1] == r.fun and calls[0][2:] == ((6, 2), (6,))
    assert r.nit == 4 and r.history.shape == (5,) and r.nfev == 30
    assert r.message == 'stopped by callback at iteration 4'


def test_effective_inertia_schedules():
    assert np.all(PsoOptions().inertia_schedule() == 0.9)
    w = PsoOptions(inertia_end=0.4, iterations=11).inertia_schedule()
    np.testing.assert_allclose(w, np.linspace(0.9, 0.4, 11))
    constricted = PsoOptions(constriction=True, inertia=1.1, c1=3.0, c2=0.5)
    assert constricted.coefficients(0) == (CONSTRICTION_INERTIA, CONSTRICTION_C, CONSTRICTION_C)
    assert np.all(constricted.inertia_schedule() == 0.7298)


@pytest.mark.parametrize('options', [
    PsoOptions(), PsoOptions(constriction=True), PsoOptions(inertia_end=0.4),
    PsoOptions(inertia=1.2)])
def test_update_applies_the_effective_inertia_each_move(options):
    # one particle that improves every step has pbest = gbest = x, so the move is v <- w*v exactly
    opts = dataclasses.replace(options, particles=1, iterations=12, velocity_limit=0.01, seed=5)
    swarm = Swarm(*box(40), opts)
    observed = []
    for t in range(opts.iterations):
        v = swarm.velocities
        swarm.ask()
        swarm.tell([-float(t)])
        moved = swarm.velocities
        keep = (moved != 0) & (np.abs(v * opts.coefficients(t)[0]) < 0.01 * 10.0)  # not clamped
        assert keep.any()
        ratio = moved[keep] / v[keep]
        np.testing.assert_allclose(ratio, ratio[0], rtol=1e-12)
        observed.append(ratio[0])
    np.testing.assert_allclose(observed, opts.inertia_schedule(), rtol=1e-12)


@pytest.mark.parametrize('boundary', ['clip', 'reflect'])
def test_boundary_handling_keeps_particles_in_the_box(boundary):
    # optimum at the upper corner: the swarm keeps running into the walls
    opts = PsoOptions(particles=10, iterations=40, boundary=boundary, log_space=[True, False])
    swarm = Swarm([1.0, -1.0], [1e4, 1.0], opts)
    while not swarm.done:
        X = swarm.ask()
        assert X[:, 0].min() >= 1.0 and X[:, 0].max() <= 1e4 and np.abs(X[:, 1]).max() <= 1.0
        z, v = swarm.positions, swarm.velocities
        if boundary == 'clip':  # particles on a wall have no velocity pushing them through it
            assert np.all(v[(z == [0.0, -1.0]) | (z == [4.0, 1.0])] == 0)
        swarm.tell(-np.log10(X[:, 0]) - X[:, 1])
    r = swarm.result()
    if boundary == 'clip':
        assert np.array_equal(r.x, [1e4, 1.0]) and r.on_bound == [0, 1]
    else:  # mirrored particles approach the wall but seldom land on it
        np.testing.assert_allclose([np.log10(r.x[0]) / 4, (r.x[1] + 1) / 2], 1.0, atol=0.05)
        assert r.x[0] < 1e4 and r.x[1] < 1.0


# --- the shared search space and the polish ------------------------------------------------

def test_search_space_round_trip_and_bounds():
    space = SearchSpace.of([1e2, -1.0], [1e6, 3.0], [True, False])
    x = np.array([[1e2, -1.0], [3.3e4, 0.25], [1e6, 3.0]])
    z = space.to_search(x)
    assert np.allclose(z[:, 0], [2.0, np.log10(3.3e4), 6.0]) and np.array_equal(z[:, 1], x[:, 1])
    back = space.to_original(z)
    assert np.all(back >= space.lower) and np.all(back <= space.upper)
    assert np.allclose(back, x, rtol=1e-14)
    assert space.on_bound(x[0]).all() and not space.on_bound(x[1]).any()
    swarm = Swarm(space.lower, space.upper, PsoOptions(particles=5, iterations=2,
                                                       log_space=(True, False)))
    assert np.array_equal(swarm.space.log, space.log)


def test_result_carries_every_personal_best():
    res = pso_minimize(sphere, -np.ones(3), np.ones(3), PsoOptions(particles=9, iterations=6))
    assert res.population_x.shape == (9, 3) and res.population_fun.shape == (9,)
    assert res.fun == res.population_fun.min()
    assert np.allclose(sphere(res.population_x), res.population_fun)


def test_polish_starts_are_the_best_distinct_points():
    space = SearchSpace.of([0.0, 0.0], [1.0, 1.0])
    x = np.array([[0.5, 0.5], [0.51, 0.5], [0.9, 0.1], [0.2, 0.2], [0.3, 0.8]])
    f = np.array([1.0, 1.1, 2.0, np.inf, 3.0])
    starts = pick_starts(x, f, space, 3, min_distance=0.05)
    assert np.array_equal(starts, x[[0, 2, 4]])  # 1 is too close to 0, 3 is not finite


def test_least_squares_polish_batches_the_jacobian_and_respects_bounds():
    calls = []
    target = np.array([2.0e4, 0.7])  # a least-squares minimum inside the box

    def residuals(X):
        calls.append(len(X))
        return np.column_stack([np.log10(X[:, 0] / target[0]), X[:, 1] - target[1],
                                0.1 * (X[:, 1] - target[1]) ** 2])
    space = SearchSpace.of([1e2, 0.0], [1e6, 0.6], [True, False])  # x2 minimum outside: bound
    res = least_squares_polish(residuals, space, [[1e5, 0.1], [3e2, 0.5]])
    assert res.x[0] == pytest.approx(target[0], rel=1e-6) and res.x[1] == pytest.approx(0.6)
    assert res.fun <= res.start_funs.min() and res.fun == pytest.approx(np.hypot(0.1, 1e-3))
    assert set(calls) == {1, 2}  # one set per trial point, the whole Jacobian in one batch
    assert res.nfev == sum(calls) and res.batches == len(calls)
    assert res.jac.shape == (3, 2) and res.jac[0, 0] == pytest.approx(1.0, rel=1e-3)
