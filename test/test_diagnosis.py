"""Diagnosis: the physics of the effect library, the floor, the residual tests and the flow's
rules. The blind suite (test/blind/, written apart from this code) judges the verdicts on
generated crash pulses; here every check is against a formula or a hand-made case."""
import json
from types import SimpleNamespace

import numpy as np
import pytest

from mkm_ros import diagnosis
from mkm_ros.config import default_config_path, load_settings
from mkm_ros.data.acd import AcdData
from mkm_ros.data.load import load_acd
from mkm_ros.diagnosis import residual as res
from mkm_ros.diagnosis.effects.detach import DetachingMassLaw
from mkm_ros.diagnosis.effects.load_path import SecondLoadPathLaw
from mkm_ros.diagnosis.effects.mode import oscillator_response
from mkm_ros.diagnosis.effects.stiffness import CrushForcePlateauLaw
from mkm_ros.diagnosis.effects.unloading import PlasticUnloadingLaw
from mkm_ros.diagnosis.floor import measure_floor
from mkm_ros.diagnosis.scales import too_short, uniform_chain
from mkm_ros.errors import InputError
from mkm_ros.fitting.problem import build_problem
from mkm_ros.model import jit
from mkm_ros.model.chain import Chain, single_kelvin
from mkm_ros.model.extended import ExtendedChain, LawContext
from mkm_ros.model.simulate import Scenario, simulate, simulate_stepping
from mkm_ros.signals.cfc import cfc_filter, filter_model_pulse

pytestmark = pytest.mark.filterwarnings('ignore:.*ended on its search bound')
LIBRARY_NAMES = ('plastic_unloading', 'progressive_stiffness', 'crush_force_plateau',
                 'rate_dependent_damping', 'time_offset', 'second_load_path', 'structural_mode',
                 'detaching_mass')
KC = np.concatenate([np.full(6, 3.0e6), np.full(6, 2.0e4)])  # a stiff, lightly damped chain


def bundled_problem(particles=8, iterations=4, **over):
    settings = load_settings(default_config_path(), dict({'pso.particles': particles,
                                                          'pso.iterations': iterations}, **over))
    return build_problem(settings, load_acd())


def ctx_of(chain, h=1e-5):
    m = chain.m
    return LawContext(10.0, h, m[:-1] * m[1:] / (m[:-1] + m[1:]), m, tuple(chain.names))


# ------------------------------------------------------------------------------ library

def test_library_has_the_named_effects_with_sane_parameters():
    assert tuple(e.name for e in diagnosis.library()) == LIBRARY_NAMES
    for e in diagnosis.library():
        assert e.meaning and e.reference and e.kind in ('law', 'transform')
        assert np.all(e.lower < e.upper)
        assert np.all((e.null >= e.lower) & (e.null <= e.upper))
        assert all(lo > 0 for lo, log in zip(e.lower, e.log_space) if log)
        assert set(e.describe(e.null)) == set(e.param_names)


def test_unknown_effect_is_an_input_error_naming_the_known_ones():
    with pytest.raises(InputError, match='plastic_unloading'):
        diagnosis.get('magic_damping')


def test_probes_come_from_the_scales_not_from_fixed_answers():
    scales = {'max_compression_m': 0.2, 'max_spring_force_N': 4e5, 'restitution': 0.2,
              'onset_s': 0.004, 'crush_m': 0.6, 'mean_force_N': 3e5, 'dominant_hz': 22.0,
              'peak_accel_mps2': 350.0, 'body_mass_kg': 1100.0}
    doubled = dict(scales, max_compression_m=0.4, restitution=0.1, onset_s=0.008, crush_m=1.2)
    for e in diagnosis.library():
        p1, p2 = e.probes(scales), e.probes(doubled)
        assert p1.shape[1] == e.n_params
        assert np.all((p1 >= e.lower) & (p1 <= e.upper)), e.name
        if e.name in ('plastic_unloading', 'progressive_stiffness', 'time_offset',
                      'second_load_path'):
            assert not np.allclose(p1, p2), e.name  # they follow the data


def test_extended_chain_vector_layout_and_effect_values():
    chain = Chain((1000.0, 200.0, 50.0), ('vehicle_body', 'engine', 'bumper'))
    model = ExtendedChain(chain, Scenario('barrier', 0.1, 1e-3, 10.0),
                          (diagnosis.get('second_load_path'), diagnosis.get('time_offset')))
    x = model.vector(np.arange(1.0, 5.0), {'time_offset': [0.002]})
    assert x.shape == (4 + 2 + 1,)
    assert x[-1] == 0.002 and np.allclose(x[4:6], [1.0, 1.0e4])  # second_load_path at null
    values = model.effect_values([0.3, 2e6, -0.001])
    assert np.allclose(values['second_load_path'], [0.3, 2e6])
    assert np.allclose(values['time_offset'], [-0.001])
    with pytest.raises(InputError):
        model.split(np.zeros(5))


# ------------------------------------------------------------------------------ the laws

def test_plastic_unloading_rebounds_as_the_elasto_plastic_formula_says():
    # one mass, an almost undamped element: e = sqrt(k/ku) (Pawlus, Karimi, Robbersmyr)
    chain = single_kelvin(1000.0)
    sc = Scenario('barrier', 0.4, 1.0e-4, 10.0, substeps=2)
    k, c = np.array([[4.0e5]]), np.array([[10.0]])
    law = PlasticUnloadingLaw(ctx_of(chain, sc.dt_s / sc.substeps))
    linear = simulate(chain, k, c, sc)
    plastic = simulate_stepping(chain, k, c, sc, [law], [[[9.0]]])
    assert -linear.v[0, -1, 0] / 10.0 > 0.95
    assert abs(-plastic.v[0, -1, 0] / 10.0 - 1.0 / 3.0) < 0.03


def _force(law, k, c, params, delta, x=None):
    """One call of a law's NumPy reference: (element forces, mass forces)."""
    rows, e = delta.shape
    x = np.zeros((rows, e + 1)) if x is None else x
    state = law.init_state(k, c, params)
    el, ms = np.zeros_like(delta), np.zeros_like(x)
    law.force(0.0, 1e-5, x, np.zeros_like(x), delta, np.zeros_like(delta), k, c, params, state,
              el, ms)
    return el, ms, state


def test_plastic_law_loads_along_k_unloads_along_ku_and_never_pulls():
    law = PlasticUnloadingLaw(ctx_of(single_kelvin(1000.0), 1e-6))
    k, c, r = np.array([[1.0e5]]), np.array([[0.0]]), np.array([[4.0]])
    state = law.init_state(k, c, r)
    path = np.concatenate([np.linspace(0, 0.1, 11), np.linspace(0.1, -0.02, 13)])
    force = []
    for d in path:
        el, ms = np.zeros((1, 1)), np.zeros((1, 2))
        law.force(0.0, 1e-6, np.zeros((1, 2)), np.zeros((1, 2)), np.array([[d]]),
                  np.zeros((1, 1)), k, c, r, state, el, ms)
        force.append(float(k[0, 0] * d + el[0, 0]))
    force = np.array(force)
    assert np.allclose(force[:11], 1.0e5 * path[:11])
    assert np.allclose(force[11:], np.maximum(1.0e4 - 4.0e5 * (0.1 - path[11:]), 0.0))
    assert force.min() >= 0.0


def test_plateau_law_folds_at_f_unloads_along_k_and_keeps_only_the_elastic_part():
    # k = 1e6 N/m, F = 5e4 N, h = 0.25: elastic to 5 cm, then 2.5e5 N/m over the plateau; back
    # from 10 cm along k to the set dp = 5 cm, below it only h k (a folded rail does not pull),
    # in tension too down to -dp; before any fold it is the linear k (F out of reach: the chain)
    law = CrushForcePlateauLaw(ctx_of(single_kelvin(1000.0), 1e-6))
    k, c, p = np.array([[1.0e6]]), np.array([[0.0]]), np.array([[5.0e4, 0.25]])

    def walk(path):
        state, out = law.init_state(k, c, p), []
        for d in path:
            el, ms = np.zeros((1, 1)), np.zeros((1, 2))
            law.force(0.0, 1e-6, np.zeros((1, 2)), np.zeros((1, 2)), np.array([[d]]),
                      np.zeros((1, 1)), k, c, p, state, el, ms)
            out.append(float(k[0, 0] * d + el[0, 0]))
        return np.array(out)
    up, down = np.linspace(0.0, 0.1, 21), np.linspace(0.1, -0.07, 35)
    force = walk(np.concatenate([up, down]))
    assert np.allclose(force[:21], np.where(up <= 0.05, 1.0e6 * up, 5.0e4 + 2.5e5 * (up - 0.05)))
    peak = 5.0e4 + 2.5e5 * 0.05
    # stretched by more than the set dp, the folds are pulled straight: the whole k again
    want = np.where(down >= 0.05, peak - 1.0e6 * (0.1 - down),
                    np.where(down >= -0.05, 2.5e5 * down, 1.0e6 * down + 0.75e6 * 0.05))
    assert np.allclose(force[21:], want)
    tension = np.linspace(0.0, -0.05, 6)
    assert np.allclose(walk(tension), 1.0e6 * tension)


def test_second_load_path_engages_after_its_gap_between_engine_and_front():
    chain = Chain((1000.0, 100.0, 200.0, 30.0), ('vehicle_body', 'firewall', 'engine', 'bumper'))
    law = SecondLoadPathLaw(ctx_of(chain))
    assert law.start == 2  # the engine reaches the front
    k = c = np.ones((2, 3))
    params = np.array([[0.1, 1.0e6], [0.1, 1.0e6]])
    x = np.array([[0.9, 0.5, 0.05, 0.0], [0.9, 0.5, 0.15, 0.0]])  # engine-front approach
    el, ms, _ = _force(law, k, c, params, np.zeros((2, 3)), x)
    assert np.allclose(ms[0], 0.0) and np.allclose(el, 0.0)  # the gap is still open
    assert np.allclose(ms[1], [0.0, 0.0, -5.0e4, 5.0e4])  # k2 (approach - gap), a force pair
    # its start: the crush ahead of the engine at the uniform series stiffness, the cell behind
    # 10x stiffer, damping kept (bottoming out starts there too); none without an engine mass
    uniform = np.r_[2.0e6, 3.0e6, 6.0e6, np.full(3, 4.0e3)]  # in series 1 MN/m
    own = diagnosis.get('second_load_path').start_chain(chain, uniform)
    assert np.allclose(own, [3.0e7, 3.0e7, 1.0e6, 4.0e3, 4.0e3, 4.0e3])
    assert diagnosis.get('second_load_path').start_chain(Chain((9.0, 1.0), ('body', 'engine')),
                                                         uniform[[0, 3]]) is None
    assert np.allclose(diagnosis.get('progressive_stiffness').start_chain(chain, uniform), own)


def test_compiled_laws_match_their_numpy_reference():
    from mkm_ros.model import jit
    if not jit.compiled():
        pytest.skip('numba not installed')
    # every probe of every law over 12 substeps of a random crush history, scaled so that each
    # law's nonlinear branch acts (the plateau folds, the load path closes, the mounts break);
    # the laws with a power (progressive stiffness, rate dependence) differ from NumPy's by up
    # to an ulp (1.3e-16 relative measured), the others are bit for bit the same
    rng = np.random.default_rng(4)
    problem = bundled_problem()
    idle = []
    for e in diagnosis.library():
        if e.kind != 'law':
            continue
        law = e.law(diagnosis.ExtendedModel(problem, (e,), 4).context)
        params = e.probes({'max_compression_m': 0.05, 'max_spring_force_N': 2e4,
                           'restitution': 0.2, 'crush_m': 0.2, 'mean_force_N': 3e4,
                           'body_mass_kg': 1000.0, 'peak_accel_mps2': 300.0})
        p = params.shape[0]
        k, c = 1e5 + 1e6 * rng.random((p, 6)), 1e3 + 1e4 * rng.random((p, 6))
        states = [law.init_state(k, c, params) for _ in range(2)]
        x = 0.1 * rng.random((p, 7))
        active = False
        for step in range(12):
            x = x + 0.03 * rng.standard_normal((p, 7))
            v = rng.standard_normal((p, 7))
            delta, ddelta = x[:, :-1] - x[:, 1:], v[:, :-1] - v[:, 1:]
            outs = []
            for fn, state in zip((law.force, law.kernel), states):
                el, ms = np.zeros_like(delta), np.zeros_like(x)
                fn(step * 2.5e-4, 2.5e-4, x, v, delta, ddelta, k, c, params, state, el, ms)
                outs.append((el, ms, state))
            for a, b in zip(*outs):  # the same operations; numba's pow may differ by an ulp
                assert np.allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(a).max()), e.name
            active = active or bool(np.any(outs[0][0]) or np.any(outs[0][1]))
        if not active:
            idle.append(e.name)
    assert not idle, f'laws that never acted on the test inputs: {idle}'


def test_detaching_mass_makes_the_body_lighter_after_its_mounts_break():
    # a rigid car: a body on one stiff element; after the mounts break a share mu is gone, so
    # the same element force decelerates the body 1 / (1 - mu) times as much
    chain = single_kelvin(1000.0)
    sc = Scenario('barrier', 0.06, 1e-4, 10.0, substeps=4)
    k, c = np.array([[1.0e6]]), np.array([[1.0e3]])
    law = DetachingMassLaw(ctx_of(chain, sc.dt_s / sc.substeps))
    on = simulate_stepping(chain, k, c, sc, [law], [[[0.2, 1.0e3]]])  # breaks at once
    off = simulate_stepping(chain, k, c, sc, [law], [[[0.2, 1.0e9]]])  # never breaks
    ratio = on.body_accel_mps2[0, 5] / off.body_accel_mps2[0, 5]
    assert abs(ratio - 1.0 / 0.8) < 0.02
    assert np.allclose(off.body_accel_mps2, simulate(chain, k, c, sc).body_accel_mps2,
                       atol=1e-6 * np.abs(off.body_accel_mps2).max())


def test_structural_mode_is_a_base_excited_oscillator():
    dt = 1e-4
    t = np.arange(20000) * dt
    step = np.ones((1, t.size))
    y = oscillator_response(step, dt, [25.0], [0.05])[0]
    # a step in base acceleration: overshoot 1 + exp(-pi zeta / sqrt(1 - zeta^2)) near the
    # damped half period, and it settles at 1 (the mass moves with the base)
    half = 1.0 / (2 * 25.0 * np.sqrt(1 - 0.05 ** 2))
    assert abs(y[int(half / dt)] - (1 + np.exp(-np.pi * 0.05 / np.sqrt(1 - 0.05 ** 2)))) < 0.03
    assert abs(y[-1] - 1.0) < 1e-3
    sine = np.sin(2 * np.pi * 25.0 * t)[None]
    gain = np.abs(oscillator_response(sine, dt, [25.0], [0.05])[0][-5000:]).max()
    assert abs(gain - np.sqrt(1 + (2 * 0.05) ** 2) / (2 * 0.05)) < 0.2  # resonance 1/(2 zeta)


def test_structural_mode_kernel_gives_the_numpy_bits():
    rng = np.random.default_rng(2)
    accel = rng.standard_normal((5, 3000)) * 300.0
    freq, zeta = rng.uniform(15.0, 40.0, 5), rng.uniform(0.02, 0.7, 5)
    fast = oscillator_response(accel, 1e-4, freq, zeta)
    before = jit.use_compiled(False)
    try:
        ref = oscillator_response(accel, 1e-4, freq, zeta)
    finally:
        jit.use_compiled(before)
    assert np.array_equal(fast, ref)


def test_laws_stay_bounded_on_stiff_light_elements():
    problem = bundled_problem()
    x = np.concatenate([np.full(6, 1.0e8), np.full(6, 1.0e6)])  # the bounds' stiff corner
    for e in diagnosis.library():
        model = diagnosis.ExtendedModel(problem, (e,), 4)
        sim = model.simulate(model.vector(x, {e.name: e.upper}))
        assert sim.stable[0] and np.isfinite(sim.body_accel_mps2).all(), e.name


def test_effects_switched_off_reproduce_the_linear_chain():
    problem = bundled_problem()
    linear = diagnosis.ExtendedModel(problem, (), 4).simulate(KC)
    for e in diagnosis.library():
        if e.name == 'plastic_unloading':  # its null carries no tension: not exactly linear
            continue
        model = diagnosis.ExtendedModel(problem, (e,), 4)
        sim = model.simulate(model.vector(KC))
        rms = np.sqrt(np.mean((sim.body_accel_mps2 - linear.body_accel_mps2) ** 2))
        assert rms < 0.5, e.name


def test_cfc_from_rest_is_the_cfc_filter_of_the_zero_padded_pulse():
    rng = np.random.default_rng(3)
    accel = np.cumsum(rng.standard_normal((3, 250)), axis=1)
    lead = int(np.ceil(2.0 / (60 * 1e-3)))
    ref = np.array([cfc_filter(np.concatenate([np.zeros(lead), a]), 1e-3, 60)[lead:]
                    for a in accel])
    assert np.abs(filter_model_pulse(accel, 1e-3, 60) - ref).max() < 1e-10


# ------------------------------------------------------------------------------ floor

def _channel(kind, status, location, values, name):
    return SimpleNamespace(kind=kind, status=status, location=location, values=values, name=name)


def test_floor_from_redundant_sensors_and_a_broken_one_left_out():
    rng = np.random.default_rng(1)
    t = np.arange(-0.01, 0.2, 1e-4)
    pulse = -300.0 * np.sin(np.pi * np.clip(t, 0, 0.1) / 0.1)
    left, right = pulse + 2.0 * rng.standard_normal(t.size), pulse + 2.0 * rng.standard_normal(
        t.size)
    main = 0.5 * (left + right)
    twin_l, twin_r = pulse + 2.0 * rng.standard_normal(t.size), pulse + 2.0 * rng.standard_normal(
        t.size)
    chans = (_channel('body_accel', 'P', 'FLLR', left, 'body_accel_093'),
             _channel('body_accel', 'P', 'FLRR', right, 'body_accel_094'),
             _channel('body_accel', 'R', 'FLLR', twin_l, 'body_accel_099'),
             _channel('body_accel', 'R', 'FLRR', twin_r, 'body_accel_100'))
    acd = SimpleNamespace(t_s=t, accel_mps2=main, channels=chans)
    noise = res.Noise(None, 0.5, 100, 30.0, 'none')
    floor = measure_floor(acd, 0.2, noise)
    assert floor.source == 'redundant_sensors'
    assert abs(floor.value_mps2 - 2.0 / np.sqrt(2.0)) < 0.1  # the main channel's own error
    broken = chans[:3] + (_channel('body_accel', 'R', 'FLRR', 0.3 * twin_r, 'body_accel_100'),)
    floor = measure_floor(SimpleNamespace(t_s=t, accel_mps2=main, channels=broken), 0.2, noise)
    assert any('body_accel_100' in w for w in floor.warnings)
    assert floor.source == 'redundant_sensors' and len(floor.details['pairs']) == 1


def test_floor_falls_back_to_the_pre_trigger_record_then_to_none():
    acd = SimpleNamespace(t_s=np.arange(0, 0.1, 1e-4), accel_mps2=np.zeros(1000), channels=())
    pre = measure_floor(acd, 0.1, res.Noise(0.4, 0.5, 10, 5, 'pre', 20.0))
    assert pre.source == 'pretrigger'
    assert 1.3 < pre.upper_mps2 / 0.4 < 2.0  # chi-square 99 % limit on 20 samples
    short = measure_floor(acd, 0.1, res.Noise(0.4, 0.5, 10, 5, 'pre', 2.0))
    assert short.source == 'none'  # two effective samples measure no floor
    none = measure_floor(acd, 0.1, res.Noise(None, 0.5, 10, 5, 'CFC'))
    assert none.source == 'none' and none.value_mps2 is None


@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason='the 1/e lag counts 1.4-1.55 times the samples a variance has: 43 of '
                          '600 exceed the 99 % limit (README, step 2 of the diagnosis)')
def test_a_pre_trigger_floor_holds_its_99_percent_limit_on_filtered_noise():
    # noise through a filter of the CFC 60 band written apart from the library's J211 one:
    # scipy's 2-pole Butterworth forward and backward, its corner set so that the pair is 3 dB
    # down at 100 Hz; the post-trigger noise must exceed the floor's 99 % F-limit about as
    # rarely as that says (the pre-trigger record's 1/e lag count exceeded it in 4.7-10 %)
    from scipy import signal
    corner = 100.0 / (np.sqrt(2.0) - 1.0) ** 0.25  # 1 / (1 + (f / fc)^4)^2 = 1/2 at 100 Hz
    rng = np.random.default_rng(7)
    over = runs = 0
    for rate, pre_s in ((10000.0, 0.04), (10000.0, 0.05), (20000.0, 0.04), (20000.0, 0.05)):
        sos = signal.butter(2, corner, fs=rate, output='sos')
        for _ in range(150):
            n_pre = int(pre_s * rate)
            x = signal.sosfiltfilt(sos, rng.standard_normal(n_pre + int(0.3 * rate) + 4000))
            x = x[2000:-2000]
            t = (np.arange(x.size) - n_pre) / rate
            acd = SimpleNamespace(t_s=t, accel_mps2=x, metadata={'accel_cfc': '60'},
                                  dt_s=1.0 / rate, channels=())
            noise = res.estimate_noise(acd, 0.001, 300)
            floor = measure_floor(acd, 0.3, noise)
            post = x[n_pre:][::int(rate / 1000)]
            over += np.sqrt(np.mean(post ** 2)) > floor.limit_mps2(noise.n_eff)
            runs += 1
    assert over / runs < 0.03, f'{over} of {runs} exceed the 99 % limit'


# ------------------------------------------------------------------------------ residuals

def _noise(n, rms=1.0, rho=0.0):
    return res.Noise(rms, rho, n, n * (1 - rho) / (1 + rho), 'test')


def test_white_noise_at_the_floor_is_unstructured_and_a_lobe_is_not():
    rng = np.random.default_rng(0)
    t = np.arange(300) * 1e-3
    sig = {'loading': (t < 0.07).astype(float)}
    from mkm_ros.diagnosis.floor import Floor
    limit = Floor(1.0, 'pretrigger', n_eff=30.0).limit_mps2(60.0)
    assert 1.3 < limit < 1.6  # F(60, 30) at 99 %: the floor measured on 30 samples
    white = res.analyse(t, rng.standard_normal(300), sig, _noise(300), (0.07, 0.12), 1.0, limit)
    assert white.white and white.at_floor and not white.structured
    assert not res.analyse(t, 1.7 * rng.standard_normal(300), sig, _noise(300), (0.07, 0.12),
                           1.0, limit).at_floor
    nofloor = res.analyse(t, rng.standard_normal(300), sig, _noise(300), (0.07, 0.12), None)
    assert nofloor.structured  # without a floor nothing is "at the noise level"
    lobe = 20.0 * np.exp(-((t - 0.09) / 0.01) ** 2) + rng.standard_normal(300)
    rich = res.analyse(t, lobe, sig, _noise(300), (0.07, 0.12), 1.0)
    assert rich.structured and not rich.white and rich.floor_ratio > 2
    assert rich.phases['unloading'].energy_share > 0.8


def test_correlation_length_of_filtered_noise_follows_its_bandwidth():
    rng = np.random.default_rng(2)
    x = cfc_filter(rng.standard_normal(20000), 1e-4, 60)
    tau = res.correlation_length_s(x, 1e-4)
    assert 0.5e-3 < tau < 5e-3  # CFC 60: -3 dB near 100 Hz


# ------------------------------------------------------------------------------ the flow

def test_a_record_ending_with_the_pulse_is_too_short_and_a_long_one_is_not():
    problem = bundled_problem()
    before = SimpleNamespace(correlation_s=0.01)
    assert too_short(problem, before) is None
    acd = load_acd()
    cut = AcdData(acd.t_s[acd.t_s <= 0.09], acd.accel_mps2[acd.t_s <= 0.09],
                  acd.deformation_m[acd.t_s <= 0.09], acd.impact_speed_mps, acd.test_mass_kg,
                  dict(acd.metadata), 'cut.csv')
    settings = load_settings(default_config_path(), {'pso.particles': 8, 'pso.iterations': 4})
    assert 'too short' in too_short(build_problem(settings, cut), before)


def test_uniform_chain_has_the_single_mass_equivalent_stiffness():
    problem = bundled_problem()
    x = uniform_chain(problem)
    k = x[:6]
    series = 1.0 / np.sum(1.0 / k)
    crush = problem.target.deformation_m[problem.target.mask].max()
    expected = problem.chain.total_mass_kg * (problem.v0_mps / crush) ** 2
    assert abs(series / expected - 1.0) < 1e-9


def test_short_records_end_with_insufficient_data_and_exit_2(tmp_path, capsys):
    from mkm_ros.cli.main import main
    from mkm_ros.data.acd import write_acd_csv
    acd = load_acd()
    keep = acd.t_s <= 0.10  # the pulse ends near 88 ms
    csv = tmp_path / 'short.csv'
    meta = dict(acd.metadata)
    write_acd_csv(csv, AcdData(acd.t_s[keep], acd.accel_mps2[keep], acd.deformation_m[keep],
                               acd.impact_speed_mps, acd.test_mass_kg, meta, 'short'))
    out = tmp_path / 'd.json'
    assert main(['diagnose', '--acd', str(csv), '--json', str(out), '--particles', '8',
                 '--iterations', '4', '--quiet']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith('mkm: error:') and 'too short' in err[-1]
    assert json.loads(out.read_text())['status'] == 'insufficient_data'


def test_mkm_diagnose_input_errors_are_one_line(tmp_path, capsys):
    from mkm_ros.cli.main import main
    assert main(['diagnose', '--acd', str(tmp_path / 'missing.csv'), '--quiet']) == 2
    assert capsys.readouterr().err.strip().startswith('mkm: error:')
    assert main(['diagnose', '--substeps', '0', '--quiet']) == 2
    assert 'substeps' in capsys.readouterr().err
    assert main(['diagnose', '--json', str(tmp_path / 'no' / 'x.json'), '--quiet']) == 2


def test_verdict_claims_none_needed_only_at_a_measured_floor():
    from mkm_ros.diagnosis.floor import Floor
    from mkm_ros.diagnosis.judge import verdict
    quiet = SimpleNamespace(structured=False, summary=lambda: 'white, at the floor')
    loud = SimpleNamespace(structured=True, summary=lambda: '13x the floor')
    ref = SimpleNamespace(error=10.0, name='linear', model=SimpleNamespace(n_base=12))
    floor, none = Floor(9.0, 'pretrigger'), Floor(None, 'none')
    assert verdict(quiet, None, None, [], ref, [], floor)[0] == 'none_needed'
    assert verdict(quiet, None, None, [], ref, [], none)[0] == 'unexplained'
    assert verdict(loud, None, None, [], ref, [], floor)[0] == 'unexplained'
    anchor = {'error': 5.0, 'parameters': {'k': 1, 'r': 2, 'c': 3}}
    assert 'loses to the single-mass bilinear' in verdict(loud, None, None, [], ref, [], floor,
                                                          anchor)[1]


def test_the_bundled_verdict_is_stable_under_small_perturbations_and_seeds():
    import dataclasses
    settings = {'pso.particles': 40, 'pso.iterations': 80}
    acd = load_acd()
    runs = []
    for over, data in (({}, acd), ({'pso.seed': 2}, acd),
                       ({'scenario.v0_mps': acd.impact_speed_mps * 1.001}, acd),
                       ({}, dataclasses.replace(acd, test_mass_kg=acd.test_mass_kg * 0.999))):
        problem = build_problem(load_settings(default_config_path(), dict(settings, **over)),
                                data)
        d = diagnosis.run_diagnosis(problem)
        runs.append((d.status, d.identified_effects, sorted(d.ambiguous)))
        assert d.reference.error <= d.baseline.error + 1e-9  # the "before" is the best linear
        assert d.final.error <= d.reference.error + 1e-9  # extended models nest the chain
        assert d.floor.source == 'redundant_sensors' and d.anchor is not None
        assert problem.objective.names == ['body_accel', 'barrier_force']  # the default
        assert d.reference.held_out == d.reference.held_anchor == {}  # nothing held out
        ident = d.to_json()['extended']['identifiability']  # the after's own, not the before's
        assert len(ident['parameters']) == d.final.model.n_params
    assert len(set(map(str, runs))) == 1 and runs[0][0] != 'none_needed', runs  # 13x the floor


def test_discovered_law_kernel_gives_the_numpy_bits():
    from mkm_ros.diagnosis.discovery import DiscoveredLawKernel
    if not jit.compiled():
        pytest.skip('numba not in use')
    rng = np.random.default_rng(6)
    state = np.column_stack([np.zeros(5), np.full(5, 0.6), rng.standard_normal((5, 11)) * 1e4,
                             np.full(5, 1.3)])
    states, outs, params = [state, state.copy()], [np.zeros((5, 7)), np.zeros((5, 7))], \
        rng.uniform(0.0, 2.0, (5, 1))
    for _ in range(4):
        x, v = 0.5 * rng.standard_normal((5, 7)), 10.0 * rng.standard_normal((5, 7))
        for fn, st, out in zip((DiscoveredLawKernel.force, DiscoveredLawKernel.kernel), states,
                               outs):
            fn(0.0, 1e-4, x, v, x[:, :-1] - x[:, 1:], v[:, :-1] - v[:, 1:], np.ones((5, 6)),
               np.ones((5, 6)), params, st, np.zeros((5, 6)), out)
        assert np.array_equal(outs[0], outs[1]) and np.array_equal(states[0], states[1])
