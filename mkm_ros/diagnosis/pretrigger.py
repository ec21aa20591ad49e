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
from mkm_ros.model.result import total_force
from mkm_ros.signals.cfc import MINUS_3DB_RATIO, filter_model_pulse

OFFSET = 'time_offset.offset_s'
MIN_SAMPLES = 10  # data samples a window (and the noise before the contact) needs


def contact_misfit(cand, noise) -> dict | None:
    """How much worse the record before t = 0 fits with the candidate's early contact.

    ``cand``: a diagnosis Candidate; ``noise``: residual.Noise of the data (its rate of
    independent samples, and its level where the record before the claimed contact is too
    short to measure one). Returns None without a time offset below 0; else {'offset_s',
    'delta_chi2', 'n_eff', 'window_s', 'sigma_mps2', 'why', 'channels'}, delta_chi2 None where
    nothing can show the contact (``why`` says what is missing). σ is measured on the record
    before the claimed contact (and its filter's smear, PRE_TRIGGER_GUARD_END / CFC), robustly
    (1.4826 MAD), so a pulse under way does not raise the noise it is judged against; each
    prediction is compared up to a constant (a bias the data's zero removal left).

    Where the objective fits the summed barrier load cells, their record before t = 0 is
    evidence too, and the more direct one: the wall feels the contact at once, the body
    accelerometer only through the chain. Its Δχ² (on its own noise, measured the same way)
    is added to the body's; ``channels`` gives each one's {'delta_chi2', 'n_eff', 'sigma'}.
    """
    if not any(e.name == 'time_offset' for e in cand.effects):
        return None
    model = cand.model
    i = model.names.index(OFFSET)
    tau = float(cand.x[i])
    if tau >= 0.0:
        return None
    problem = model.problem
    out = {'offset_s': tau, 'delta_chi2': None, 'n_eff': 0.0, 'window_s': 0.0,
           'sigma_mps2': None, 'why': '', 'channels': {}}
    x0 = np.array(cand.x, float)
    x0[i] = 0.0
    sim = model.simulate(np.vstack([cand.x, x0]))  # the transform's lead_a: motion before 0
    channels = {'body_accel': (problem.acd.accel_mps2, sim.a[..., 0], sim.lead_a[..., 0])}
    force = problem.acd.barrier_force_N
    if 'barrier_force' in problem.objective.names and force is not None:
        m = np.asarray(problem.chain.m, float)
        channels['barrier_force'] = (force, total_force(sim.a, m), total_force(sim.lead_a, m))
    dt = problem.scenario.dt_s
    for name, (data, body, lead) in channels.items():
        # independent samples a second: the body channel's as the residual counts them, the
        # load cells' from their own CFC class the same way
        cfc = problem.target.signals[name].cfc
        per_second = (noise.n_eff / (noise.n * dt) if name == 'body_accel' else
                      min(1.0 / dt, 2.0 * MINUS_3DB_RATIO * cfc) if cfc else 1.0 / dt)
        found = _channel(problem, name, np.asarray(data, float), body, lead, tau, per_second,
                         noise.rms_mps2 if name == 'body_accel' else None)
        if isinstance(found, str):
            if name == 'body_accel':
                return dict(out, why=found)
            continue  # the load cells cannot say: the body's evidence alone
        out['channels'][name] = found
    body = out['channels']['body_accel']
    total = sum(c['delta_chi2'] for c in out['channels'].values())
    return dict(out, delta_chi2=float(total),
                n_eff=sum(c['n_eff'] for c in out['channels'].values()),
                window_s=body['window_s'], sigma_mps2=body['sigma'])


def _channel(problem, name, data, pred, lead, tau, per_second, fallback_sigma):
    """Return one channel's Δχ² of the early contact against contact at t = 0, or why not.

    pred, lead: the model's (2, T) and (2, L) unfiltered signal after and before t = 0, the
    candidate's row first, contact at t = 0 second. Returns {'delta_chi2', 'n_eff', 'sigma',
    'window_s'} or a string saying what is missing.
    """
    t_d = np.asarray(problem.acd.t_s, float)
    cfc = problem.target.signals[name].cfc
    dt = problem.scenario.dt_s
    pad = int(np.ceil(2.0 / (cfc * dt))) if cfc else 0  # filter_model_pulse's zeros
    # ... then a zero step and the claimed contact's steps before t = 0 (the window begins a
    # step before the claim)
    keep = pad + 1 + int(np.ceil(-tau / dt))
    ok = (t_d < 0.0) & np.isfinite(data)
    if cfc and ok.any():  # the data filter's start-up, from the channel's first sample
        ok &= t_d > t_d[np.flatnonzero(np.isfinite(data))[0]] + PRE_TRIGGER_GUARD_START / cfc
    pre = ok & (t_d >= -keep * dt)
    quiet = ok & (t_d < tau - (PRE_TRIGGER_GUARD_END / cfc if cfc else dt))
    if pre.sum() < MIN_SAMPLES:
        return 'no record before t = 0 to show it'
    sigma = fallback_sigma
    if quiet.sum() >= MIN_SAMPLES:
        rest = data[quiet] - np.median(data[quiet])
        sigma = 1.4826 * float(np.median(np.abs(rest)))
    if not sigma:
        return (f'the record before the contact ({1e3 * (tau - t_d[0]):.1f} ms) is too short '
                'to measure its noise')
    lead = np.concatenate([np.zeros((2, 1)), lead], axis=1)
    preds = (filter_model_pulse(pred, dt, cfc, lead, keep) if cfc
             else np.concatenate([lead, pred], axis=1))
    grid = dt * np.arange(-keep, pred.shape[1])
    y_tau, y_0 = (np.interp(t_d[pre], grid, p, left=0.0) for p in preds)
    window = float(-t_d[pre][0])
    n_eff = max(1.0, min(float(pre.sum()), window * per_second))
    a = data[pre]
    change = np.var(a - y_tau) - np.var(a - y_0)
    return {'delta_chi2': float(n_eff * change / sigma ** 2), 'n_eff': n_eff, 'sigma': sigma,
            'window_s': window}
