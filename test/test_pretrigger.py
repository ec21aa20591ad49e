"""A contact before t = 0 must show in the record before t = 0 (diagnosis.pretrigger, judge).

Data from test/kelvin_truth.py (blind): a two-mass car whose body feels the barrier at once
(its damper), recorded from 30 ms before contact, with the data's clock set so that contact
falls at t = 0 (a quiet record before it) or 6 ms before t = 0 (a trigger that fires late).
"""
import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.signal import butter, filtfilt

from kelvin_truth import ar1_noise, two_mass_barrier
from mkm_ros.config import load_settings
from mkm_ros.data.acd import AcdData
from mkm_ros.diagnosis.effects.timing import TimeOffset
from mkm_ros.diagnosis.judge import MAX_DELTA_BIC, contact_misses
from mkm_ros.diagnosis.model import ExtendedModel
from mkm_ros.diagnosis.pretrigger import contact_misfit
from mkm_ros.diagnosis.residual import estimate_noise
from mkm_ros.fitting.problem import build_problem

M_BODY, M_FRONT, K, C, V0, DT = 1420.0, 240.0, 8.7e5, 2.2e4, 13.2, 1e-4
PRE = 300  # samples before contact: 30 ms


def _record(contact_s: float, pre: int = PRE, filtered: bool = False,
            zero: str = 'pretrigger', noise: float = 0.01, force: bool = False):
    """(model, noise) of the truth on a clock where first contact is at contact_s.

    filtered: the channel through a phaseless 2-pole Butterworth at 100 Hz (scipy's, run
    forward and back: this file's own stand-in for a CFC 60 channel), stated as CFC 60.
    zero: the lab's zero, 'none', 'pretrigger' (the mean of the record before t = 0 taken
    off, as J211 asks) or 'offset' (a constant 4.1 m/s² left in). noise: the body channel's,
    a share of its peak. force: a load-cell wall too (its own 1 % noise, zeroed alike).
    """
    t, a, x, wall = two_mass_barrier(M_BODY, M_FRONT, K, C, V0, 0.15, DT)
    t = np.concatenate([DT * np.arange(-pre, 0), t]) + contact_s
    a = np.concatenate([np.zeros(pre), a])
    a = a + ar1_noise(np.random.default_rng(5), a.size, noise * np.abs(a).max(), 0.5)
    wall = np.concatenate([np.zeros(pre), wall])
    wall = wall + ar1_noise(np.random.default_rng(6), a.size, 0.01 * np.abs(wall).max(), 0.5)
    if zero == 'pretrigger' and pre:
        a, wall = a - a[t < 0.0].mean(), wall - wall[t < 0.0].mean()
    elif zero == 'offset':
        a = a + 4.1
    meta = {}
    if filtered:
        b, den = butter(2, 100.0, fs=1.0 / DT)
        a, wall = filtfilt(b, den, a), filtfilt(b, den, wall)
        meta = {'accel_cfc': '60', 'barrier_force_cfc': '60'}
    x = np.concatenate([np.zeros(pre), x])
    acd = AcdData(t, a, x, V0, M_BODY + M_FRONT, meta, 'two-mass truth',
                  barrier_force_N=wall if force else None)
    problem = build_problem(load_settings(None, {
        'model.preset': 'two_mass', 'model.masses_kg': [M_BODY, M_FRONT],
        'model.scale_to_test_mass': False, 'k1': K, 'c1': C}), acd)
    n = int(problem.target.mask.sum())
    return ExtendedModel(problem, (TimeOffset(),)), estimate_noise(acd, problem.scenario.dt_s, n)


def _cand(model, offset_s):
    return SimpleNamespace(model=model, effects=model.effects,
                           x=model.vector([K, C], {'time_offset': [offset_s]}))


def test_a_late_trigger_shows_in_the_record_before_t0_and_a_quiet_record_refutes_it():
    late, noise = _record(-0.006)
    found = contact_misfit(_cand(late, -0.006), noise)
    assert found['delta_chi2'] < MAX_DELTA_BIC and found['offset_s'] == pytest.approx(-0.006)
    assert contact_misses(_cand(late, -0.006), SimpleNamespace(noise=noise)) == []
    quiet, noise = _record(0.0)
    found = contact_misfit(_cand(quiet, -0.006), noise)
    assert found['delta_chi2'] > -MAX_DELTA_BIC  # the pulse it puts there is not in the data
    why = contact_misses(_cand(quiet, -0.006), SimpleNamespace(noise=noise))
    assert len(why) == 1 and 'does not show it' in why[0] and '-6.00 ms' in why[0]
    assert contact_misfit(_cand(quiet, 0.003), noise) is None  # contact after t = 0: no claim


@pytest.mark.parametrize('filtered', [False, True])
def test_the_load_cells_before_t0_show_a_late_trigger_the_body_channel_hides_in_its_noise(
        filtered):
    # a raw body channel with 20 % noise says too little on 6 ms (filtered to CFC 60 it still
    # shows it); the load-cell wall (1 % noise) feels the contact from its first instant:
    # fitted, its record before t = 0 is evidence too, added to the body's; on a quiet record
    # it refutes a claimed early contact
    late, noise = _record(-0.006, noise=0.2, force=True, filtered=filtered)
    assert 'barrier_force' in late.problem.objective.names
    found = contact_misfit(_cand(late, -0.006), noise)
    body, cells = found['channels']['body_accel'], found['channels']['barrier_force']
    if not filtered:
        assert body['delta_chi2'] > MAX_DELTA_BIC, body  # alone it would not be accepted
    assert cells['delta_chi2'] < 10 * MAX_DELTA_BIC, cells
    assert found['delta_chi2'] == pytest.approx(body['delta_chi2'] + cells['delta_chi2'])
    assert contact_misses(_cand(late, -0.006), SimpleNamespace(noise=noise)) == []
    quiet, noise = _record(0.0, noise=0.2, force=True, filtered=filtered)
    found = contact_misfit(_cand(quiet, -0.006), noise)
    assert found['channels']['barrier_force']['delta_chi2'] > -MAX_DELTA_BIC
    why = contact_misses(_cand(quiet, -0.006), SimpleNamespace(noise=noise))
    assert len(why) == 1 and '(body and load cells)' in why[0]
    held = _record(-0.006, noise=0.2, force=True, filtered=filtered)[0]
    held.problem.objective = dataclasses.replace(  # held out: the body's evidence alone
        held.problem.objective, signals=held.problem.objective.signals[:1])
    assert list(contact_misfit(_cand(held, -0.006), noise)['channels']) == ['body_accel']


def test_without_a_record_before_t0_an_early_contact_has_no_support():
    model, noise = _record(0.0, pre=0)
    found = contact_misfit(_cand(model, -0.004), noise)
    assert found['delta_chi2'] is None
    why = contact_misses(_cand(model, -0.004), SimpleNamespace(noise=noise))
    assert len(why) == 1 and 'no record before t = 0' in why[0]


@pytest.mark.parametrize('contact_s, pre', [(-0.006, 300), (-0.012, 200)])
def test_through_the_channel_filter_a_late_trigger_is_supported_and_a_quiet_record_not(
        contact_s, pre):
    # the record's noise is measured before the claimed contact: a pulse under way 12 ms
    # before t = 0 on a 20 ms pre-trigger does not raise the noise it is judged against
    late, noise = _record(contact_s, pre, filtered=True)
    assert late.problem.target.signals['body_accel'].cfc == 60
    found = contact_misfit(_cand(late, contact_s), noise)
    assert found['delta_chi2'] < 10 * MAX_DELTA_BIC, found
    assert found['sigma_mps2'] < 0.2 * noise.rms_mps2  # the whole pre-trigger holds the pulse
    quiet, noise = _record(0.0, pre, filtered=True)
    assert contact_misfit(_cand(quiet, contact_s), noise)['delta_chi2'] > -MAX_DELTA_BIC


def test_a_contact_before_t0_is_filtered_with_its_own_pulse_before_t0():
    # the objective's filter gets the model's motion before t = 0 (SimResult.lead_a), not the
    # zeros of a car still at speed: the truth at its offset then scores at the noise (with
    # zeros the filter drew a false step at t = 0: about 7.8 m/s² here)
    late, _ = _record(-0.006, filtered=True)
    truth = late.vector([K, C], {'time_offset': [-0.006]})
    assert late.errors(truth[None])[0] < 1.5
    sim = late.simulate(truth[None])
    assert sim.lead_a.shape == (1, 6, 2) and np.all(sim.lead_a[0, :, 0] <= 0.0)


@pytest.mark.parametrize('filtered', [False, True])
def test_the_model_is_zeroed_like_the_data_on_the_record_before_t0(filtered):
    # a lab zeroes the channel on its record before t = 0 (J211), which holds the first 6 ms
    # of the pulse here: the model at the true offset is zeroed on the same record and scores
    # at the noise; the same record not zeroed, or zeroed elsewhere, is off by the lift
    errors = {}
    for zero in ('pretrigger', 'none', 'offset'):
        late, noise = _record(-0.006, filtered=filtered, zero=zero)
        truth = late.vector([K, C], {'time_offset': [-0.006]})
        errors[zero] = late.errors(truth[None])[0]
        if zero == 'pretrigger':
            # at the noise (the filtered record's noise estimate holds the pulse's start)
            assert errors[zero] < (1.5 if filtered else 1.3 * noise.rms_mps2), noise.rms_mps2
    t, a, _, _ = two_mass_barrier(M_BODY, M_FRONT, K, C, V0, 0.15, DT)
    lift = -np.sum(a[t < 0.006]) / (PRE + 60)  # the mean J211 takes off
    assert lift > 10 * errors['pretrigger'], errors
    assert errors['none'] > 0.8 * lift and errors['offset'] > 0.8 * abs(lift - 4.1), errors


def test_the_zero_is_the_mean_of_the_last_steps_before_t0_over_the_data_record():
    # the record's W steps before t = 0 (here 36 of the 1 ms grid); the model is at rest
    # before its contact, so a lead shorter than W is summed over W, a longer one cut to W
    late, _ = _record(-0.006)
    obj, w = late.problem.objective, late.problem.target.signals['body_accel'].zero_samples
    assert w == 36
    rng = np.random.default_rng(0)
    for steps in (5, w, 50):
        lead = rng.normal(size=(3, steps, 2))
        want = lead[:, -w:, 0].sum(axis=1, keepdims=True) / w
        np.testing.assert_allclose(obj._zero('body_accel', lead), want, rtol=1e-12)
    assert obj._zero('body_accel', None) == 0.0
    assert obj._zero('body_accel', lead, 0) == 0.0  # no record before t = 0: no zero


def test_a_streamed_late_contact_is_filtered_and_zeroed_as_the_diagnosis_compares_it():
    # the simulator's filter_cfc stream (ExtendedModel with a cfc) of a contact before t = 0
    # is the body curve the diagnosis compares with the data, bit for bit
    from mkm_ros.diagnosis.model import body_curve
    late, _ = _record(-0.006, filtered=True)
    x = late.vector([K, C], {'time_offset': [-0.006]})[None]
    streamed = ExtendedModel(late.problem, late.effects, cfc=60).simulate(x).a[..., 0]
    compared = body_curve(late.problem, late.simulate(x))
    np.testing.assert_array_equal(streamed, compared)
    assert abs(compared[0, 0]) > 1.0  # the zero and the pulse before t = 0 are in both


def test_a_contact_between_grid_times_moves_the_response_continuously():
    # the front's damper steps the barrier force up at contact: shifted by tau across a grid
    # time, the response must not jump (it did with free flight right up to the grid time,
    # which left the fitted offsets of the blind trigger cases on whole milliseconds), and at
    # whole steps it is the model's own samples
    late, _ = _record(0.0)
    x = np.array([late.vector([K, C], {'time_offset': [tau]})
                  for tau in (0.003 - 1e-7, 0.003, 0.003 + 1e-7, 0.0035)])
    sim = late.simulate(x)
    force = sim.a[..., 0] * M_BODY + sim.a[..., 1] * M_FRONT
    jump = np.abs(np.diff(force[:3], axis=0)).max()
    assert jump < 1e-3 * np.abs(force).max(), jump  # 1e-7 s of shift moves it by ~nothing
    assert np.abs(force[3] - force[1]).max() > 100 * jump  # ... while half a step does
    plain = late.simulate(late.vector([K, C], {'time_offset': [0.0]})[None])
    np.testing.assert_allclose(sim.a[1, 3:], plain.a[0, :-3], rtol=0, atol=1e-9)
    assert not sim.a[1, :3].any()  # free flight before contact
    # positions: free flight at v0 before contact (the body at x = 0 at the data's t = 0), the
    # model's travel after it, and no jump either
    np.testing.assert_allclose(sim.x[1, :4, 0], V0 * (0.001 * np.arange(4)), rtol=1e-12)
    assert np.abs(np.diff(sim.x[:3, :, 0], axis=0)).max() < 1e-5
