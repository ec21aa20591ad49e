"""Checks of the blind generator itself (test/blind): its physics balances, its acquisition
delivers what a case asks for, and it shares nothing with mkm_ros."""
import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from blind import acquire, cases, truth

BLIND = Path(__file__).resolve().parent / 'blind'


def by_name(name):
    return next(c for c in cases.CASES if c.name == name)


def read_csv(path):
    """(metadata, header, columns) of an ACD CSV, parsed here and not by mkm_ros."""
    meta, rows, header = {}, [], None
    for line in Path(path).read_text().splitlines():
        if line.startswith('#'):
            if ':' in line:
                key, value = line[1:].split(':', 1)
                meta[key.strip()] = value.strip()
        elif header is None:
            header = line.split(',')
        else:
            rows.append([float(v) for v in line.split(',')])
    return meta, header, np.array(rows).T


def test_the_generator_imports_nothing_from_mkm_ros():
    for f in BLIND.glob('*.py'):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                assert not any(a.name.startswith('mkm_ros') for a in node.names), f
            elif isinstance(node, ast.ImportFrom):
                assert not (node.module or '').startswith('mkm_ros'), f


def test_the_case_list_covers_what_the_suite_needs():
    kinds = [c.kind for c in cases.CASES]
    assert len(cases.CASES) >= 17 and kinds.count('null') >= 3 and 'short' in kinds
    assert kinds.count('outside') >= 4
    assert {c.rate_hz for c in cases.CASES} == {10000.0, 12500.0, 20000.0}
    assert all(3 <= c.n_masses <= 9 and 1000 <= c.mass_kg <= 2500 and 11 <= c.v0_mps <= 16
               and 0.010 <= c.pre_s <= 0.050 and 0.01 <= c.noise_share <= 0.05
               for c in cases.CASES)
    assert any(c.accel_in_g for c in cases.CASES)
    assert len({c.name for c in cases.CASES}) == len(cases.CASES)


@pytest.mark.parametrize('name', ['plastic_9m_g', 'engine_wall_7m', 'tearing_mount_5m'])
def test_momentum_lost_is_the_wall_impulse(name):
    built = cases.build(by_name(name), 1)
    veh, v0 = built.vehicle, by_name(name).v0_mps
    dt = 2e-5
    run = truth.crash(veh, v0, 0.25, dt)
    sides = np.array([s.mass_kg for s in veh.sides])
    p = veh.m @ run['w_mps'] + (sides @ run['side_w_mps'] if len(sides) else 0.0)
    impulse = np.concatenate([[0.0], np.cumsum(0.5 * (run['wall_N'][1:] + run['wall_N'][:-1])
                                               * dt)])
    assert np.max(np.abs(p - (veh.total_kg * v0 - impulse))) < 2e-3 * veh.total_kg * v0
    assert p[-1] < 0.0  # the car has rebounded


def test_an_undamped_elastic_chain_keeps_its_energy_and_a_plastic_one_loses_it():
    m, k = np.array([40.0, 300.0, 900.0]), np.array([4e6, 2e6, 1e6])
    veh = truth.Vehicle(m, k, np.zeros(3))
    run = truth.crash(veh, 12.0, 0.2, 1e-5)
    u = run['u_m']
    d = np.vstack([np.maximum(u[0], 0.0), np.diff(u, axis=0)])
    energy = 0.5 * m @ run['w_mps'] ** 2 + 0.5 * k @ d ** 2
    assert np.max(np.abs(energy / energy[0] - 1.0)) < 2e-3
    plastic = truth.Vehicle(m, k, np.zeros(3), truth.Laws(3, plastic_ratio=[10.0] * 3,
                                                          elastic_share=[0.05] * 3))
    end = truth.crash(plastic, 12.0, 0.3, 1e-5)['w_mps'][:, -1]
    assert 0.5 * m @ end ** 2 < 0.3 * energy[0]


def test_element_laws_do_what_their_docstring_says():
    veh = truth.Vehicle([1.0, 1.0], [1e6, 1e6], [0.0, 0.0],
                        truth.Laws(2, fold_N=[5e4, 0.0], plastic_ratio=[0.0, 20.0],
                                   elastic_share=[0.0, 0.1]))
    zero, d, top = np.zeros(2), np.array([0.1, 0.1]), np.array([0.1, 0.1])
    f = truth.element_forces(veh, d, np.ones(2), top)  # loading: the fold adds its force
    assert f[0] == pytest.approx(1e5 + 5e4, rel=1e-3) and f[1] == pytest.approx(1e5)
    back = truth.element_forces(veh, d, -np.ones(2), top)  # unloading: the fold gives nothing
    assert back[0] == pytest.approx(1e5, rel=1e-3)
    back = truth.element_forces(veh, np.array([0.1, 0.099]), zero, np.array([0.1, 0.1]))[1]
    assert 1e5 - back == pytest.approx(0.9 * 20 * 1e6 * 0.001 + 0.1 * 1e6 * 0.001, rel=1e-6)


@pytest.mark.parametrize('name', ['null_4m_12ms', 'plateau_7m_g', 'trigger_early_5m',
                                  'trigger_late_6m'])
def test_the_record_is_sampled_triggered_and_noisy_as_asked(name, tmp_path):
    case = by_name(name)
    out = cases.generate(case, 1, tmp_path / 'c.csv')
    meta, header, cols = read_csv(tmp_path / 'c.csv')
    assert float(meta['impact_speed_mps']) == pytest.approx(case.v0_mps, abs=1e-3)
    assert float(meta['test_mass_kg']) == pytest.approx(case.mass_kg, abs=0.1)
    t = cols[0]
    assert np.allclose(np.diff(t), 1.0 / case.rate_hz, atol=2e-6)
    assert t[0] == pytest.approx(-case.pre_s, abs=1e-6)
    assert header[1] == ('accel_g' if case.accel_in_g else 'accel_mps2')
    accel = cols[1] * (acquire.STANDARD_GRAVITY if case.accel_in_g else 1.0)
    rec = out['record']
    assert np.allclose(accel, rec['accel_mps2'], atol=1e-3 * acquire.STANDARD_GRAVITY)
    peak = np.max(np.abs(rec['clean_mps2']))
    assert np.std(rec['noise_mps2']) / peak == pytest.approx(case.noise_share, rel=0.15)
    pre = t < 0
    assert abs(np.mean(accel[pre])) < 0.5 * case.noise_share * peak  # bias removed
    assert np.min(accel) < -10.0 * acquire.STANDARD_GRAVITY  # a crash pulse, SAE sign
    quiet = t < out['built'].acq.delay_s
    assert np.max(np.abs(rec['clean_mps2'][quiet])) < 0.02 * peak  # contact at the delay


def test_the_short_record_ends_with_its_pulse_and_the_tear_happens_mid_pulse(tmp_path):
    short = cases.generate(by_name('short_record_4m'), 1, tmp_path / 's.csv')
    full = cases.build(by_name('short_record_4m'), 1).acq.post_s
    assert short['built'].acq.post_s < 0.6 * full
    tear = cases.generate(by_name('tearing_mount_5m'), 1, tmp_path / 't.csv')
    when = tear['truth']['detached_s'][0]
    assert 0.010 < when < 2.0 * tear['built'].facts['quarter_s']


@pytest.mark.parametrize('name', ['plateau_5m', 'trigger_early_5m'])
def test_a_load_cell_wall_adds_its_force_and_leaves_the_acceleration_as_it_was(name, tmp_path):
    case = by_name(name)
    cases.generate(case, 2, tmp_path / 'a.csv')
    walled = cases.generate(dataclasses.replace(case, with_force=True), 2, tmp_path / 'b.csv')
    _, head_a, cols_a = read_csv(tmp_path / 'a.csv')
    meta_b, head_b, cols_b = read_csv(tmp_path / 'b.csv')
    assert head_b == head_a + ['barrier_force_N'] and np.array_equal(cols_a, cols_b[:-1])
    assert meta_b['barrier_force_cfc'] == '60'
    force, t = -cols_b[-1], cols_b[0]  # SAE X on the car: the wall pushes it rearwards
    truth_run = walled['truth']
    # the filters keep the impulse (the wall's impulse is the car's change of momentum) up to
    # the bias taken off on the noisy pre-trigger mean: 2.7 % at plateau_5m, seed 2
    delay = walled['built'].acq.delay_s
    impulse = np.sum(0.5 * (force[1:] + force[:-1]) * np.diff(t))
    within = truth_run['t_s'] <= t[-1] - delay  # the record's span
    assert impulse == pytest.approx(np.trapezoid(truth_run['wall_N'][within],
                                                 truth_run['t_s'][within]), rel=0.05)
    peak = force.max()
    # a wall only pushes: what goes below 0 is noise and the zero-phase channel filter's
    # ringing around the truth's contact spike (its wall damper meets the car at v0), which
    # the filter also smears a few ms before contact
    quiet = force[t < delay - 0.010]  # before contact: the channel's noise (1 % of its peak)
    assert force.min() > -0.08 * peak and np.sqrt(np.mean(quiet ** 2)) < 0.02 * peak
    # the sum rises with the body's deceleration (the wall carries what stops the car)
    rise = lambda x: t[np.argmax(x > 0.5 * x.max())]  # noqa: E731
    assert abs(rise(force) - rise(-cols_b[1])) < 0.02
