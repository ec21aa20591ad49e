"""Every reported figure of a model response against the ACD, the same for every front.

The model curves are those the objective scores (``fitting.objective``: filtered like their
data channels), so ``error`` here is the objective and ``signals.body_accel.rmse`` the RMSE of
the body acceleration whatever else is weighted. Signals the data have but the objective does
not weight are reported too (weight 0), so a body-only fit shows its barrier-force misfit.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from mkm_ros.errors import InputError
from mkm_ros.fitting.objective import UNITS, Objective
from mkm_ros.metrics.iso18571 import iso18571
from mkm_ros.metrics.pulse import compare_metrics, peak_errors, pulse_metrics


def iso_dict(test: np.ndarray, model: np.ndarray, dt_s: float) -> dict | None:
    """ISO/TS 18571 scores of model against test as a dict (None if the rating is undefined)."""
    try:
        iso = iso18571(test, model, dt_s=dt_s)
    except InputError:
        return None
    return {'corridor': iso.corridor, 'phase': iso.phase, 'magnitude': iso.magnitude,
            'slope': iso.slope, 'overall': iso.overall, 'grade': iso.grade}


def reported_curves(objective: Objective, target, kind: str, a: np.ndarray,
                    deformation: np.ndarray, lead: np.ndarray | None = None) -> dict:
    """Return {signal: (T,)} model curves of one response, for the signals data and model share.

    Scored signals are filtered exactly as the objective filters them. a: (T, N) m/s².
    """
    curves = {}
    for name, sig in target.signals.items():
        if name == 'barrier_force' and kind != 'barrier':
            continue
        if name == 'engine_accel' and objective.engine is None:
            continue
        curves[name] = objective.model_signal(name, a[None], deformation[None], sig.cfc,
                                              None if lead is None else lead[None],
                                              sig.zero_samples)[0]
    return curves


def signal_metrics(objective: Objective, target, curves: dict, dt_s: float) -> dict:
    """{signal: {rmse, unit, weight, iso18571}} of model curves against the data."""
    out = {}
    for name, model in curves.items():
        sig = target.signals[name]
        m = sig.mask
        entry = {'rmse': float(np.sqrt(np.mean((model[m] - sig.data[m]) ** 2))),
                 'unit': UNITS[name], 'weight': float(objective.weights.get(name, 0.0)),
                 'data_rms': sig.scale, 'cfc': sig.cfc, 'samples': int(m.sum())}
        if name != 'deformation':
            entry['iso18571'] = iso_dict(sig.data[m], model[m], dt_s)
        out[name] = entry
    return out


def metrics_of(objective: Objective, target, kind: str, v0_mps: float, dt_s: float,
               a: np.ndarray, deformation: np.ndarray, stable: bool = True,
               lead: np.ndarray | None = None) -> dict:
    """Return every reported figure of one response.

    a: (T, N) accelerations (m/s², unfiltered), deformation: (T,) m. The figures: error
    (objective, m/s²), per-signal RMSE and ISO/TS 18571, Table 3 style peak % errors and
    crash-pulse metrics of the body acceleration, model and data.
    """
    curves = reported_curves(objective, target, kind, a, deformation, lead)
    scored = {n: curves[n][None] for n in objective.names}
    err = float(objective.errors_of(scored, np.array([stable]))[0])
    m = target.mask
    t = target.t_s[m]
    a_model = curves['body_accel'][m]
    d_model = np.asarray(deformation)[m]
    out = {'error': err, 'body_accel_rmse_mps2':
           float(np.sqrt(np.mean((a_model - target.accel_mps2[m]) ** 2)))}
    if target.deformation_m is not None:
        out['deformation_rmse_m'] = float(np.sqrt(np.mean((d_model - target.deformation_m[m])
                                                          ** 2)))
    data_pm = pulse_metrics(t, target.accel_mps2[m], v0_mps,
                            target.deformation_m[m] if target.deformation_m is not None else None)
    try:
        model_pm = pulse_metrics(t, a_model, v0_mps, d_model)
    except ValueError as exc:  # a response with no crush at all has no pulse metrics
        out['pulse'] = {'model': None, 'data': data_pm.as_dict(), 'note': str(exc)}
    else:
        out['peak_errors_pct'] = peak_errors(model_pm, data_pm)
        out['pulse'] = compare_metrics(model_pm, data_pm)
    out['iso18571'] = iso_dict(target.accel_mps2[m], a_model, dt_s)
    out['signals'] = signal_metrics(objective, target, curves, dt_s)
    return out


def evaluate(problem, sim, index: int = 0) -> dict:
    """Every reported figure for parameter set ``index`` of a chain response ``sim``.

    A response known only by its ``body_accel_mps2`` and ``deformation_m`` (P, T) (a ROS
    simulator's reply) gets the body-only figures of ``response_metrics``.
    """
    if getattr(sim, 'a', None) is None:
        return response_metrics(problem.target, problem.v0_mps, problem.scenario.dt_s,
                                sim.body_accel_mps2[index], sim.deformation_m[index])
    return metrics_of(problem.objective, problem.target, problem.scenario.kind, problem.v0_mps,
                      problem.scenario.dt_s, sim.a[index], sim.deformation_m[index],
                      bool(sim.stable[index]),
                      None if getattr(sim, 'lead_a', None) is None else sim.lead_a[index])


def response_metrics(target, v0_mps: float, dt_s: float, body_accel: np.ndarray,
                     deformation: np.ndarray) -> dict:
    """Return the figures of a response known only by its body acceleration and deformation.

    body_accel (T,) m/s² and deformation (T,) m on ``target.t_s`` (a recorded run); scored by
    the body-only objective, filtered like the data.
    """
    body = target.signals['body_accel']
    obj = Objective((body,), {'body_accel': 1.0}, np.ones(1), None, dt_s, body.scale)
    a = np.asarray(body_accel, float)[:, None]
    return metrics_of(obj, _only_body(target), 'force', v0_mps, dt_s, a,
                      np.asarray(deformation, float))


def recorded_metrics(target, kind: str, v0_mps: float, dt_s: float, a: np.ndarray,
                     deformation: np.ndarray, masses_kg, weights: dict) -> dict:
    """Return the figures of a recorded response: every mass' acceleration a (T, N), m/s².

    Scored like the fit: the body acceleration and, where ``weights`` {signal: w} weight them
    and the target has them, the barrier force (sum of m_i·a_i over ``masses_kg``, the barrier
    scenario only) and the deformation. The engine acceleration, which needs the chain's
    engine mass, is not scored here.
    """
    names = ['body_accel']
    if kind == 'barrier' and weights.get('barrier_force', 0.0) > 0:
        names.append('barrier_force')
    if weights.get('deformation', 0.0) > 0:
        names.append('deformation')
    names = [n for n in names if n in target.signals]
    body = target.signals['body_accel']
    obj = Objective(tuple(target.signals[n] for n in names),
                    {n: float(weights.get(n, 1.0)) for n in names},
                    np.asarray(masses_kg, float), None, dt_s, body.scale)
    keep = {n: s for n, s in target.signals.items() if n != 'engine_accel'}
    return metrics_of(obj, replace(target, signals=keep), kind, v0_mps, dt_s,
                      np.asarray(a, float), np.asarray(deformation, float))


def _only_body(target):
    """Return the target with its body acceleration and deformation signals only."""
    keep = {n: s for n, s in target.signals.items() if n in ('body_accel', 'deformation')}
    return replace(target, signals=keep)
