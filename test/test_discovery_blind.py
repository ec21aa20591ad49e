"""Discovery recovers the form of a crush law that no library effect has (issue 11, item 5).

The truth is written here and shares nothing with the code under test: one rigid car of its
own mass and speed driven into a wall whose crush force is a quadratic spring with a
quadratic damper and no linear part, F = alpha D² + beta V|V| (compressive only: the wall
cannot pull), integrated with scipy's solve_ivp; the record gets its own acquisition (10 or
12.5 kHz, a pre-trigger, noise of 1-3 % of each channel's peak, a phaseless 2-pole
Butterworth of scipy stated as CFC 60). No library effect is that law: progressive stiffness
and rate-dependent damping add to a linear spring and damper, which this wall does not have.
``discovery.discover`` must name the two terms, with their coefficients, from the load cells
where the record has them and from the body acceleration times the mass where it does not.
"""
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.signal import butter, filtfilt

from mkm_ros.config import default_config_path, load_settings
from mkm_ros.data.acd import AcdData
from mkm_ros.diagnosis.discovery import BASIS, discover
from mkm_ros.fitting.problem import build_problem


def _wall_test(mass, v0, alpha, beta, rate_hz, pre_s, noise, seed):
    """(t, body acceleration m/s², barrier force on the car N) of the rigid car, acquired."""
    def force(d, v):
        return max(alpha * d * d + beta * v * abs(v), 0.0) if d > 0.0 else 0.0

    dt = 1.0 / rate_hz
    t = np.arange(0.0, 0.25, dt)
    sol = solve_ivp(lambda _, s: [s[1], -force(s[0], s[1]) / mass], (0.0, t[-1]), [0.0, v0],
                    t_eval=t, rtol=1e-10, atol=1e-12, max_step=dt)
    wall = np.array([force(d, v) for d, v in sol.y.T])
    pre = int(round(pre_s * rate_hz))
    t = np.concatenate([dt * np.arange(-pre, 0), t])
    accel = np.concatenate([np.zeros(pre), -wall / mass])
    wall = np.concatenate([np.zeros(pre), -wall])  # on the car, SAE X: negative
    rng = np.random.default_rng(seed)
    accel = accel + rng.normal(0.0, noise * np.abs(accel).max(), accel.size)
    wall = wall + rng.normal(0.0, noise * np.abs(wall).max(), wall.size)
    b, a = butter(2, 100.0, fs=rate_hz)
    return t, filtfilt(b, a, accel), filtfilt(b, a, wall)


@pytest.mark.parametrize('mass, v0, alpha, beta, rate_hz, pre_s, noise, load_cells', [
    (1500.0, 14.0, 1.3e6, 300.0, 10000.0, 0.02, 0.01, True),
    (2100.0, 11.5, 2.4e6, 650.0, 12500.0, 0.04, 0.03, True),
    (1150.0, 15.5, 0.8e6, 150.0, 10000.0, 0.03, 0.02, False),
])
def test_discovery_names_a_quadratic_spring_and_damper_with_no_linear_part(
        mass, v0, alpha, beta, rate_hz, pre_s, noise, load_cells):
    t, accel, wall = _wall_test(mass, v0, alpha, beta, rate_hz, pre_s, noise, seed=int(mass))
    meta = {'accel_cfc': '60', 'barrier_force_cfc': '60'}
    acd = AcdData(t, accel, None, v0, mass, meta, 'quadratic wall',
                  barrier_force_N=wall if load_cells else None)
    found = discover(build_problem(load_settings(default_config_path()), acd))
    assert found['source'] == ('barrier_force' if load_cells else 'body_accel x vehicle mass')
    assert not found['linear']
    law = {BASIS[i][0]: c for i, c in found['terms']}
    assert set(law) == {'D^2', 'V|V|'}, found['formula_symbols']
    assert law['D^2'] == pytest.approx(alpha, rel=0.1), found['formula_symbols']
    assert law['V|V|'] == pytest.approx(beta, rel=0.15), found['formula_symbols']
    assert 'D^2' in found['formula_symbols'] and 'crush squared' in found['formula_text']


def test_the_loop_ends_discovered_with_the_walls_law(tmp_path, capsys):
    """The whole diagnosis on the quadratic wall with load cells: the library's nearest laws
    (a second load path, progressive stiffness) explain only part of it; the law read off the
    data replaces them, clearly better in BIC, and the JSON carries its form."""
    import json

    from mkm_ros.cli.main import main
    from mkm_ros.data.acd import write_acd_csv
    t, accel, wall = _wall_test(1500.0, 14.0, 1.3e6, 300.0, 10000.0, 0.02, 0.01, seed=1500)
    acd = AcdData(t, accel, None, 14.0, 1500.0, {'accel_cfc': '60', 'barrier_force_cfc': '60'},
                  'quadratic wall', barrier_force_N=wall)
    write_acd_csv(tmp_path / 'wall.csv', acd)
    code = main(['diagnose', '--acd', str(tmp_path / 'wall.csv'), '--json',
                 str(tmp_path / 'out.json'), '--quiet'])
    capsys.readouterr()
    result = json.loads((tmp_path / 'out.json').read_text())
    assert code == 0 and result['status'] == 'discovered', result['message']
    terms = {t['term']: t['coefficient'] for t in result['discovered']['terms']}
    assert set(terms) == {'D^2', 'V|V|'}, result['discovered']['formula_symbols']
    library = [c for c in result['candidates'] if c['effect'] != 'discovered']
    law = next(c for c in result['candidates'] if c['effect'] == 'discovered')
    assert law['accepted'] and law['delta_bic'] < min(c['delta_bic'] for c in library) - 6.0
    against = result['discovered']['against']  # a library model was accepted, and replaced
    assert against['replaced'] and against['model'] in {c['effect'] for c in library}
    assert law['error'] < 0.5 * min(c['error'] for c in library)
