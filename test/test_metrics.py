"""Crash-pulse metrics and ISO/TS 18571 rating against hand-derived values."""
import dataclasses
import time

import numpy as np
import pytest

from mkm_ros.errors import InputError
from mkm_ros.metrics.iso18571 import dtw_path, grade, iso18571
from mkm_ros.metrics.pulse import PulseMetrics, compare_metrics, peak_errors, pulse_metrics
from mkm_ros.units import G0

N = 500


def half_sine(n=N, start=0, width=N):
    """Zero curve with one positive half-sine lobe of `width` samples from `start`."""
    y = np.zeros(n)
    k = np.arange(width)
    y[start:start + width] = np.sin(np.pi * k / (width - 1))
    return y


def naive_dtw_cost(x, y, w):
    """Textbook O(n²) DTW, squared cost, steps (1,0), (0,1), (1,1), band |i-j| <= w."""
    n = len(x)
    d = np.full((n, n), np.inf)
    for i in range(n):
        for j in range(max(0, i - w), min(n, i + w + 1)):
            prev = 0.0 if i == j == 0 else min(
                d[i - 1, j] if i else np.inf, d[i, j - 1] if j else np.inf,
                d[i - 1, j - 1] if i and j else np.inf)
            d[i, j] = (x[i] - y[j]) ** 2 + prev
    return d[-1, -1]


def naive_dtw_magnitude_error(x, y, w):
    """Relative L1 error of y against x along a textbook DTW path (backtracked by argmin)."""
    n = len(x)
    d = np.full((n + 1, n + 1), np.inf)
    d[0, 0] = 0.0
    for i in range(n):
        for j in range(max(0, i - w), min(n, i + w + 1)):
            d[i + 1, j + 1] = (x[i] - y[j]) ** 2 + min(d[i, j + 1], d[i + 1, j], d[i, j])
    i = j = n
    num, den = 0.0, 0.0
    while True:
        num += abs(y[j - 1] - x[i - 1])
        den += abs(x[i - 1])
        if i == j == 1:
            return num / den
        step = np.argmin([d[i - 1, j - 1], d[i - 1, j], d[i, j - 1]])  # diagonal first on ties
        i, j = (i - 1, j - 1) if step == 0 else (i - 1, j) if step == 1 else (i, j - 1)


# ---------------------------------------------------------------- ISO/TS 18571

def test_identical_curves_score_one():
    t = half_sine()
    r = iso18571(t, t.copy())
    assert (r.corridor, r.phase, r.magnitude, r.slope, r.overall) == (1.0, 1.0, 1.0, 1.0, 1.0)
    assert r.grade == 'excellent' and r.shift_samples == 0


def test_scaled_half_sine():
    t = half_sine()
    r = iso18571(t, 1.1 * t)
    # corridor: |T - C| = 0.1 T, inner 0.05 tn, outer 0.5 tn: 1 while T < 0.5 tn
    tn = t.max()  # just below 1: the samples straddle the crest
    z = np.mean([1.0 if s < 0.5 * tn else ((0.5 * tn - 0.1 * s) / (0.45 * tn)) ** 2 for s in t])
    assert r.corridor == pytest.approx(z, rel=1e-12)
    assert r.phase == 1.0
    # slope: derivatives scale by 1.1 exactly, relative error 0.1
    assert r.slope == pytest.approx((2 - 0.1) / 2, rel=1e-12)
    # magnitude: the warping path lowers the error below the unwarped 0.1 (EM above 0.8)
    eps = naive_dtw_magnitude_error(t, 1.1 * t, int(np.ceil(0.1 * N)) - 1)
    assert r.magnitude == pytest.approx((0.5 - eps) / 0.5, rel=1e-9)
    assert 0.8 < r.magnitude < 1.0
    assert r.overall == pytest.approx(0.4 * z + 0.2 * 1 + 0.2 * r.magnitude + 0.2 * 0.95)


def test_constant_offset_magnitude_cannot_be_warped_away():
    t = np.full(50, 2.0)
    r = iso18571(t, 1.1 * t)
    # every DTW pair differs by 0.2 on 2.0: eps = 0.1, EM = 0.8; flat slopes agree
    assert r.magnitude == pytest.approx(0.8, rel=1e-12)
    assert r.corridor == pytest.approx(((0.5 - 0.1) / 0.45) ** 2, rel=1e-12)
    assert (r.phase, r.slope) == (1.0, 1.0)


@pytest.mark.parametrize('n', [1, 30, 99, -30])
def test_pure_shift_phase(n):
    t = half_sine(start=150, width=150)
    c = np.roll(t, n)  # the lobe stays inside the window: a pure shift by n samples
    r = iso18571(t, c, dt_s=1e-4)
    assert r.shift_samples == n and r.shift_s == pytest.approx(n * 1e-4)
    assert r.phase == (0.2 * N - abs(n)) / (0.2 * N)
    assert r.magnitude == 1.0 and r.slope == 1.0  # overlapping parts are identical


def test_shift_beyond_twenty_percent_scores_zero_phase():
    t = half_sine(start=50, width=200)
    r = iso18571(t, np.roll(t, 150))  # 30 % of the length
    assert abs(r.shift_samples) == 100 and r.phase == 0.0


def test_opposite_sign_scores_low():
    t = half_sine()
    r = iso18571(t, -t)
    assert r.magnitude == 0.0  # eps = 2 along any path
    assert r.corridor < 0.1 and r.slope < 0.1
    assert r.overall < 0.58 and r.grade == 'poor'


@pytest.mark.parametrize('k, es', [(1.5, 0.75), (0.8, 0.9), (3.5, 0.0)])
def test_slope_of_scaled_ramp(k, es):
    t = np.linspace(0.0, 1.0, 200)
    r = iso18571(t, k * t, dt_s=0.005)
    # derivatives are 1 and k everywhere: eps = |k - 1|, ES = (2 - eps)/2 clipped at 0
    assert r.phase == 1.0  # every shift correlates perfectly: the smallest wins
    assert r.slope == pytest.approx(es, abs=1e-12)


def test_slope_smoothing_of_a_spike():
    t = np.arange(100.0)  # derivative 1 everywhere, ||T'||1 = 100
    c = t.copy()
    c[50] += 9.0
    r = iso18571(t, c)
    # central differences give +4.5 at 49 and -4.5 at 51; a 9-point average cancels them
    # except in the 2 windows either side holding only one: 4 values of 4.5/9, L1 = 2
    assert r.phase == 1.0
    assert r.slope == pytest.approx((2 - 2 / 100) / 2, rel=1e-12)


def test_grade_limits_are_strict():
    assert [grade(x) for x in (0.95, 0.94, 0.81, 0.80, 0.59, 0.58, 0.0)] == [
        'excellent', 'good', 'good', 'fair', 'fair', 'poor', 'poor']


def test_dtw_compiled_rows_give_the_numpy_path():
    from mkm_ros.model import jit
    if not jit.compiled():
        pytest.skip('numba not in use')
    rng = np.random.default_rng(3)
    x = np.round(rng.normal(size=300), 1)  # rounded: ties between steps, decided by the bits
    for w, y in ((0, x[::-1].copy()), (29, np.round(rng.normal(size=300), 1)), (299, x + 0.5)):
        fast = dtw_path(x, y, w)
        before = jit.use_compiled(False)
        try:
            ref = dtw_path(x, y, w)
        finally:
            jit.use_compiled(before)
        assert all(np.array_equal(a, b) for a, b in zip(fast, ref))


def test_dtw_matches_textbook_and_is_fast():
    rng = np.random.default_rng(0)
    for w in (0, 3, 7, 59):
        x, y = rng.normal(size=60), rng.normal(size=60)
        i, j = dtw_path(x, y, w)
        assert np.sum((x[i] - y[j]) ** 2) == pytest.approx(naive_dtw_cost(x, y, w), rel=1e-12)
        assert np.all(np.abs(i - j) <= w) and (i[0], j[0], i[-1], j[-1]) == (0, 0, 59, 59)
        steps = np.stack([np.diff(i), np.diff(j)], axis=1)
        assert set(map(tuple, steps)) <= {(1, 0), (0, 1), (1, 1)}
    x, y = half_sine(), 1.2 * half_sine(start=20, width=400)
    best = min(_timed(lambda: iso18571(x, y)) for _ in range(3))
    assert best < 0.05


def _timed(f):
    t0 = time.perf_counter()
    f()
    return time.perf_counter() - t0


@pytest.mark.parametrize('test, cae, kw, where', [
    (np.ones(20), np.ones(21), {}, 'cae'),
    (np.ones(5), np.ones(5), {}, 'test'),
    (np.zeros(20), np.ones(20), {}, 'test'),
    (np.r_[np.ones(19), np.nan], np.ones(20), {}, 'test'),
    (np.ones(20), np.r_[np.inf, np.ones(19)], {}, 'cae'),
    (np.ones(20), np.ones(20), {'dt_s': 0.0}, 'dt_s'),
])
def test_iso_bad_inputs(test, cae, kw, where):
    with pytest.raises(InputError, match=f'^{where}:'):
        iso18571(test, cae, **kw)


# ---------------------------------------------------------------- crash pulse

DT = 1e-5


def grid(t_end, t_pre=0.0):
    """Time grid with t = 0 on a sample."""
    return np.arange(-round(t_pre / DT), round(t_end / DT) + 1) * DT


def test_half_sine_pulse():
    v0, T, e = 15.0, 0.08, 0.2
    amp = np.pi * v0 * (1 + e) / (2 * T)  # delta-v = 2 A T / pi = v0 (1 + e)
    t = grid(0.3, t_pre=0.01)  # at rest after T; long enough for the occupant (OLC)
    a = np.where(t <= T, -amp * np.sin(np.pi * np.clip(t, 0, T) / T), 0.0)
    a[t < 0] = 50.0  # junk before contact must be ignored
    m = pulse_metrics(t, a, v0)
    # v = v0 - (A T/pi)(1 - cos(pi t/T)); stops at tm; crush = integral of v up to tm
    tm = T / np.pi * np.arccos(1 - np.pi * v0 / (amp * T))
    crush = v0 * tm - amp * T / np.pi * (tm - T / np.pi * np.sin(np.pi * tm / T))
    assert m.peak_accel_mps2 == pytest.approx(amp, rel=1e-9)
    assert m.t_peak_s == pytest.approx(T / 2, abs=DT)
    assert m.delta_v_mps == pytest.approx(2 * amp * T / np.pi, rel=1e-6)
    assert m.restitution == pytest.approx(e, rel=1e-5)
    assert m.dynamic_crush_m == pytest.approx(crush, rel=1e-6)
    assert m.t_dynamic_crush_s == pytest.approx(tm, abs=DT)
    assert m.esw_mps2 == pytest.approx(v0 ** 2 / (2 * crush), rel=1e-6)


def test_single_mass_spring_impact():
    mass, k, v0 = 1320.0, 6.0e5, 16.1
    w = np.sqrt(k / mass)
    t = grid(np.pi / w)  # the whole contact: elastic rebound at -v0
    m = pulse_metrics(t, -v0 * w * np.sin(w * t), v0)
    assert m.dynamic_crush_m == pytest.approx(v0 / w, rel=1e-6)
    assert m.t_dynamic_crush_s == pytest.approx(np.pi / (2 * w), abs=DT)
    assert m.peak_accel_mps2 == pytest.approx(v0 * w, rel=1e-6)
    assert m.t_peak_s == pytest.approx(np.pi / (2 * w), abs=DT)
    assert mass * (v0 / m.dynamic_crush_m) ** 2 == pytest.approx(k, rel=1e-5)
    assert m.rebound_velocity_mps == pytest.approx(-v0, rel=1e-6)
    assert m.rebound_speed_mps == pytest.approx(v0, rel=1e-6)
    assert m.restitution == pytest.approx(1.0, rel=1e-6)
    assert m.delta_v_mps == pytest.approx(2 * v0, rel=1e-6)


def test_elasto_plastic_rebound_restitution():
    v0, w, e = 16.1, 20.0, 0.3
    wu = w / e  # unloading stiffness ku = k / e², e = sqrt(k/ku)
    tm = np.pi / (2 * w)
    t = grid(tm + np.pi / (2 * wu) + 0.02)
    a = np.where(t <= tm, -v0 * w * np.sin(w * t),
                 np.where(t <= tm + np.pi / (2 * wu), -v0 * w * np.cos(wu * (t - tm)), 0.0))
    m = pulse_metrics(t, a, v0)
    assert m.restitution == pytest.approx(e, rel=1e-4)
    assert m.rebound_velocity_mps == pytest.approx(-e * v0, rel=1e-4)
    assert m.delta_v_mps == pytest.approx(v0 * (1 + e), rel=1e-4)
    assert m.dynamic_crush_m == pytest.approx(v0 / w, rel=1e-6)


def test_olc_square_wave_occupant_stops_while_car_decelerates():
    v0, dec = 30.0, 10 * G0
    t = grid(0.45)
    m = pulse_metrics(t, np.where(t < v0 / dec, -dec, 0.0), v0)
    # free flight: relative travel dec t²/2 = 0.065 at t1; relative speed there dec t1;
    # restraint phase: relative deceleration (A - dec) over 0.235 m
    t1 = np.sqrt(2 * 0.065 / dec)
    olc = dec + (dec * t1) ** 2 / (2 * 0.235)
    t2 = t1 + dec * t1 / (olc - dec)
    assert t2 < v0 / dec  # the hand derivation assumed the car still decelerates at t2
    assert m.olc_g == pytest.approx(olc / G0, rel=1e-4)
    assert m.esw_mps2 == pytest.approx(dec, rel=1e-3)


def test_olc_square_wave_car_stops_first():
    v0, dec = 15.0, 20 * G0
    t = grid(0.3)
    m = pulse_metrics(t, np.where(t < v0 / dec, -dec, 0.0), v0)
    # car at rest after crush C; occupant flies v0 t1, then stops from v0 at A:
    # v0 t1 + v0²/(2A) = C + 0.3
    crush, t1 = v0 ** 2 / (2 * dec), np.sqrt(2 * 0.065 / dec)
    olc = v0 ** 2 / (2 * (crush + 0.3 - v0 * t1))
    assert v0 - olc * (v0 / dec - t1) > 0  # occupant still moving when the car stops
    assert m.olc_g == pytest.approx(olc / G0, rel=1e-4)


def test_measured_deformation_replaces_integrated_crush():
    v0, w = 10.0, 25.0
    t = grid(np.pi / w)
    dfm = 0.3 * np.sin(w * t)
    m = pulse_metrics(t, -v0 * w * np.sin(w * t), v0, deformation_m=dfm)
    assert m.dynamic_crush_m == np.max(dfm)
    assert m.esw_mps2 == v0 ** 2 / (2 * np.max(dfm))


def _metrics(**over):
    base = dict(peak_accel_mps2=336.0, t_peak_s=0.05, dynamic_crush_m=0.75,
                t_dynamic_crush_s=0.08, rebound_velocity_mps=-1.0, rebound_speed_mps=1.0,
                restitution=0.0621, delta_v_mps=17.1, esw_mps2=172.8, olc_g=25.0)
    return PulseMetrics(**{**base, **over})


def test_peak_errors_and_comparison():
    data = _metrics()
    model = dataclasses.replace(data, peak_accel_mps2=332.75, dynamic_crush_m=0.7472)
    err = peak_errors(model, data)
    assert err == {'peak_accel_mps2': pytest.approx(100 * 3.25 / 336),
                   'dynamic_crush_m': pytest.approx(100 * 0.0028 / 0.75)}
    table = compare_metrics(model, data)
    assert set(table) == set(data.as_dict())
    assert table['peak_accel_mps2'] == {'model': 332.75, 'data': 336.0,
                                        'error_pct': pytest.approx(100 * 3.25 / 336)}
    assert table['olc_g']['error_pct'] == 0.0


@pytest.mark.parametrize('kw, where', [
    (dict(t_s=np.arange(10) * 0.01, accel_mps2=-np.ones(9), v0_mps=10.0), 'accel_mps2'),
    (dict(t_s=np.arange(10) * 0.01, accel_mps2=-np.ones(10), v0_mps=0.0), 'v0_mps'),
    (dict(t_s=np.arange(10) * 0.01, accel_mps2=-np.ones(10), v0_mps=-5.0), 'v0_mps'),
    (dict(t_s=np.arange(10) * 0.01, accel_mps2=np.r_[-np.ones(9), np.nan], v0_mps=5.0),
     'accel_mps2'),
    (dict(t_s=np.r_[0.0, 0.02, 0.01, 0.03], accel_mps2=-np.ones(4), v0_mps=5.0), 't_s'),
    (dict(t_s=np.arange(10) * 0.01, accel_mps2=np.ones(10), v0_mps=5.0), 'accel_mps2'),
    (dict(t_s=np.arange(10) * 0.001, accel_mps2=-np.ones(10), v0_mps=5.0), 't_s'),
    (dict(t_s=np.arange(10) * 0.01, accel_mps2=-np.ones(10), v0_mps=5.0,
          deformation_m=np.ones(3)), 'deformation_m'),
])
def test_pulse_bad_inputs(kw, where):
    with pytest.raises(InputError, match=f'^{where}:'):
        pulse_metrics(**kw)
