"""The record before t = 0 as evidence on first contact.

A time offset tau < 0 says the car touched the barrier |tau| before the data's t = 0 (SAE J211
time zero is first contact). The pulse would then be under way in the record before t = 0. A
model with such an offset predicts that record: its own pulse from contact (the offset's
``SimResult.lead_a``), zero before it, smeared by the data channel's phaseless filter
(``signals.cfc.filter_model_pulse``, keeping the samples before t = 0). ``contact_misfit``
compares that prediction with the same model at tau = 0, whose record before t = 0 holds
only the filter's smear of its onset, as a chi-square on the
record's effective samples: Δχ² = N_eff · (var (a - y_tau) - var (a - y_0)) / σ² (each up to
a constant: a bias the zero removal left), with σ the noise of the record before the claimed
contact and N_eff the window's length times the channel's 2 f_3dB independent samples a
second. The judge (``judge.contact_misses``)
accepts an early contact only where the record supports it, Δχ² at most MAX_DELTA_BIC (-10):
a chain whose body feels the barrier only milliseconds after its front touches it puts almost
nothing there, so an offset below 0 can stand in for a faster front of the chain (a slow
onset fitted by an earlier clock) and is no trigger error the data show.
"""
from __future__ import annotations

import numpy as np

from mkm_ros.diagnosis.residual import PRE_TRIGGER_GUARD_END, PRE_TRIGGER_GUARD_START
from mkm_ros.signals.cfc import filter_model_pulse

OFFSET = 'time_offset.offset_s'
MIN_SAMPLES = 10  # data samples a window (and the noise before the contact) needs


def contact_misfit(cand, noise) -> dict | None:
    """How much worse the record before t = 0 fits with the candidate's early contact.

    ``cand``: a diagnosis Candidate; ``noise``: residual.Noise of the data (its rate of
    independent samples, and its level where the record before the claimed contact is too
    short to measure one). Returns None without a time offset below 0; else {'offset_s',
    'delta_chi2', 'n_eff', 'window_s', 'sigma_mps2', 'why'}, delta_chi2 None where nothing can
    show the contact (``why`` says what is missing). σ is measured on the record before the
    claimed contact (and its filter's smear, PRE_TRIGGER_GUARD_END / CFC), robustly (1.4826
    MAD), so a pulse under way does not raise the noise it is judged against; each prediction
    is compared up to a constant (a bias the data's zero removal left).
    """
    if not any(e.name == 'time_offset' for e in cand.effects):
        return None
    model = cand.model
    i = model.names.index(OFFSET)
    tau = float(cand.x[i])
    if tau >= 0.0:
        return None
    problem = model.problem
    t_d, a_d = np.asarray(problem.acd.t_s, float), np.asarray(problem.acd.accel_mps2, float)
    cfc = problem.target.signals['body_accel'].cfc
    dt = problem.scenario.dt_s
    pad = int(np.ceil(2.0 / (cfc * dt))) if cfc else 0  # filter_model_pulse's zeros
    # ... then a zero step and the claimed contact's steps before t = 0 (the window begins a
    # step before the claim)
    keep = pad + 1 + int(np.ceil(-tau / dt))
    ok = (t_d < 0.0) & np.isfinite(a_d)
    if cfc:
        ok &= t_d > t_d[0] + PRE_TRIGGER_GUARD_START / cfc  # the data filter's start-up
    pre = ok & (t_d >= -keep * dt)
    quiet = ok & (t_d < tau - (PRE_TRIGGER_GUARD_END / cfc if cfc else dt))
    out = {'offset_s': tau, 'delta_chi2': None, 'n_eff': 0.0, 'window_s': 0.0,
           'sigma_mps2': None, 'why': ''}
    if pre.sum() < MIN_SAMPLES:
        return dict(out, why='no record before t = 0 to show it')
    if quiet.sum() >= MIN_SAMPLES:
        rest = a_d[quiet] - np.median(a_d[quiet])
        sigma = 1.4826 * float(np.median(np.abs(rest)))
    else:
        sigma = noise.rms_mps2 if noise is not None else None
    if not sigma:
        return dict(out, why=f'the record before the contact ({1e3 * (tau - t_d[0]):.1f} ms) '
                             'is too short to measure its noise')
    x0 = np.array(cand.x, float)
    x0[i] = 0.0
    sim = model.simulate(np.vstack([cand.x, x0]))  # the transform's lead_a: motion before 0
    body = sim.a[..., 0]
    lead = np.concatenate([np.zeros((2, 1)), sim.lead_a[..., 0]], axis=1)
    preds = (filter_model_pulse(body, dt, cfc, lead, keep) if cfc
             else np.concatenate([lead, body], axis=1))
    grid = dt * np.arange(-keep, sim.t_s.size)
    y_tau, y_0 = (np.interp(t_d[pre], grid, p, left=0.0) for p in preds)
    window = float(-t_d[pre][0])
    per_second = noise.n_eff / (noise.n * dt)  # independent samples per second of the channel
    n_eff = max(1.0, min(float(pre.sum()), window * per_second))
    a = a_d[pre]
    change = np.var(a - y_tau) - np.var(a - y_0)
    return dict(out, delta_chi2=float(n_eff * change / sigma ** 2), n_eff=n_eff,
                window_s=window, sigma_mps2=sigma)
