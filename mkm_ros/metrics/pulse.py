"""Crash-pulse metrics of a frontal impact (Huang, "Vehicle Crash Mechanics").

Sign convention: SAE X forward, so the body acceleration is negative while the car
decelerates; velocity is positive while it moves towards the barrier, negative once it
rebounds; crush is positive. Time t = 0 at first contact; samples with t < 0 are ignored.
"""
from dataclasses import asdict, dataclass

import numpy as np

from mkm_ros.errors import InputError
from mkm_ros.units import G0

OLC_FREE_M = 0.065  # free flight of the occupant relative to the vehicle, m
OLC_RESTRAINT_M = 0.235  # further relative travel while the restraint stops it, m


@dataclass(frozen=True)
class PulseMetrics:
    """Metrics of one crash pulse, SI units."""

    peak_accel_mps2: float  # largest deceleration, as a positive magnitude
    t_peak_s: float
    dynamic_crush_m: float  # largest crush after contact
    t_dynamic_crush_s: float
    rebound_velocity_mps: float  # signed velocity at the end of the record (< 0: moving back)
    rebound_speed_mps: float  # max(0, -rebound_velocity): how fast it moves back
    restitution: float  # rebound_speed / v0, 0 if the car has not reversed
    delta_v_mps: float  # v0 - final velocity, = v0 (1 + e) after a rebound
    esw_mps2: float  # equivalent square wave v0² / (2 C)
    olc_g: float  # occupant load criterion, g

    def as_dict(self):
        return asdict(self)


def pulse_metrics(t_s, accel_mps2, v0_mps, deformation_m=None):
    """Metrics of a frontal crash pulse against a rigid barrier.

    t_s: time, s (strictly increasing); accel_mps2: body acceleration, m/s², SAE sign;
    v0_mps: impact speed, m/s, > 0; deformation_m: optional measured crush, m (positive).
    Velocity v = v0 + ∫a dt and crush = ∫v dt (trapezoid rule) start at the first sample
    with t >= 0; the measured deformation, if given, replaces the integrated crush for the
    dynamic crush and its time (velocity, rebound and OLC still come from the acceleration).
    A car that comes to rest without rebounding leaves a crush plateau: t_dynamic_crush_s is
    then wherever round-off or noise puts the maximum on it. OLC: see ``olc_mps2``; the
    record must last until the occupant has matched the vehicle's speed (InputError if not).
    """
    from scipy.integrate import cumulative_trapezoid  # at the first use: start-up stays short
    t, a, v0, dfm = _checked(t_s, accel_mps2, v0_mps, deformation_m)
    with np.errstate(over='ignore', invalid='ignore'):
        v = v0 + cumulative_trapezoid(a, t, initial=0.0)
        x = cumulative_trapezoid(v, t, initial=0.0)
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(x))):
        raise InputError(f'accel_mps2: too large to integrate (|a| up to '
                         f'{np.max(np.abs(a)):.3g} m/s², v0 {v0:.3g} m/s)')
    crush = x if dfm is None else dfm
    k_peak, k_crush = int(np.argmax(-a)), int(np.argmax(crush))
    c = float(crush[k_crush])
    if c <= 0:
        raise InputError('deformation_m: never positive after contact' if dfm is not None
                         else 'accel_mps2: integrated crush never positive after contact')
    v_end = float(v[-1])
    speed_back = max(0.0, -v_end)
    metrics = PulseMetrics(
        peak_accel_mps2=float(-a[k_peak]), t_peak_s=float(t[k_peak]),
        dynamic_crush_m=c, t_dynamic_crush_s=float(t[k_crush]),
        rebound_velocity_mps=v_end, rebound_speed_mps=speed_back, restitution=speed_back / v0,
        delta_v_mps=v0 - v_end, esw_mps2=float(np.float64(v0) ** 2 / (2.0 * c)),
        olc_g=olc_mps2(t, v, x, v0) / G0)
    bad = [k for k, val in metrics.as_dict().items() if not np.isfinite(val)]
    if bad:
        raise InputError(f'accel_mps2: pulse metrics out of range ({", ".join(bad)} not finite; '
                         f'v0 {v0:.3g} m/s, crush {c:.3g} m)')
    return metrics


def olc_mps2(t, v, x, v0):
    """Occupant load criterion, m/s², from the vehicle velocity v and displacement x.

    The occupant moves freely at v0 until it is OLC_FREE_M ahead of its seat (t1); then a
    constant deceleration A brings it to rest relative to the vehicle (v_occ = v) at t2,
    by which time it is OLC_FREE_M + OLC_RESTRAINT_M ahead. The relative travel at the
    first instant its velocity falls to the vehicle's decreases with A, so A is the root
    of ``travel(A) - 0.3 m`` (Brent), found on linear interpolation of the sampled v, x.
    """
    total = OLC_FREE_M + OLC_RESTRAINT_M
    rel = v0 * (t - t[0]) - x  # occupant ahead of the vehicle, free flight
    if rel[-1] < total:
        raise InputError(f't_s: record too short for OLC: the free occupant is only '
                         f'{rel[-1]:.3g} m ahead at the end, it must reach {total} m')
    k1 = int(np.argmax(rel >= OLC_FREE_M))  # >= 1, since rel[0] = 0
    t1 = np.interp(OLC_FREE_M, rel[k1 - 1:k1 + 1], t[k1 - 1:k1 + 1])
    x1 = v0 * (t1 - t[0]) - OLC_FREE_M  # vehicle displacement at t1
    tt = np.concatenate(([t1], t[k1:]))
    vv = np.concatenate(([np.interp(t1, t, v)], v[k1:]))
    xv = np.concatenate(([x1], x[k1:]))

    def travel(acc):
        """Relative travel when the occupant, decelerating at acc from t1, matches v.

        Returns (travel, matched); without a match in the record, the travel at its end.
        """
        dt = tt - t1
        dv = v0 - acc * dt - vv  # occupant minus vehicle velocity
        stop = np.flatnonzero(dv <= 0)
        if stop.size == 0:
            return v0 * (t1 - t[0]) + v0 * dt[-1] - 0.5 * acc * dt[-1] ** 2 - xv[-1], False
        k = int(stop[0])
        if k == 0:  # not faster than the vehicle at t1: stopped at once
            return OLC_FREE_M, True
        f = dv[k - 1] / (dv[k - 1] - dv[k])  # dv crosses 0 between samples k-1 and k
        tc = dt[k - 1] + f * (dt[k] - dt[k - 1])
        xc = xv[k - 1] + f * (xv[k] - xv[k - 1])
        return v0 * (t1 - t[0]) + v0 * tc - 0.5 * acc * tc ** 2 - xc, True

    from scipy.optimize import brentq  # at the first use: scipy.optimize takes 0.7 s to import
    hi = v0 / (tt[-1] - t1)  # first guess: occupant at rest by the end of the record
    with np.errstate(over='ignore', invalid='ignore'):
        for _ in range(200):  # stronger deceleration: less relative travel
            if travel(hi)[0] < total:
                break
            hi *= 2.0
        if not (np.isfinite(hi) and travel(hi)[0] < total and travel(0.0)[0] >= total):
            raise InputError(f'accel_mps2: no occupant deceleration brings the OLC travel to '
                             f'{total} m (v0 {v0:.3g} m/s): values out of range')
        acc = brentq(lambda a: travel(a)[0] - total, 0.0, hi, xtol=1e-9, rtol=1e-12)
    if not travel(acc)[1]:
        raise InputError('t_s: record too short for OLC: the occupant is still faster than '
                         'the vehicle at the end')
    return float(acc)


def peak_errors(model, data):
    """Percentage errors of the peaks, 100·|model - data|/|data| (the paper's Table 3)."""
    return {name: _pct(getattr(model, name), getattr(data, name))
            for name in ('peak_accel_mps2', 'dynamic_crush_m')}


def compare_metrics(model, data):
    """{metric: {'model', 'data', 'error_pct'}} for every metric, side by side."""
    m, d = model.as_dict(), data.as_dict()
    return {k: {'model': m[k], 'data': d[k], 'error_pct': _pct(m[k], d[k])} for k in m}


def _pct(model, data):
    """100·|model - data|/|data|; 0 when both are 0, inf when only the data is."""
    if data != 0:
        return 100.0 * abs(model - data) / abs(data)
    return 0.0 if model == data else float('inf')


def _checked(t_s, accel_mps2, v0_mps, deformation_m):
    t = np.asarray(t_s, dtype=float)
    a = np.asarray(accel_mps2, dtype=float)
    if t.ndim != 1 or a.shape != t.shape:
        raise InputError(f'accel_mps2: shape {a.shape} does not match t_s shape {t.shape}')
    if not (np.isfinite(v0_mps) and v0_mps > 0):
        raise InputError(f'v0_mps: impact speed must be positive and finite, got {v0_mps}')
    dfm = None
    if deformation_m is not None:
        dfm = np.asarray(deformation_m, dtype=float)
        if dfm.shape != t.shape:
            raise InputError(f'deformation_m: shape {dfm.shape} does not match t_s shape '
                             f'{t.shape}')
    for name, arr in (('t_s', t), ('accel_mps2', a), ('deformation_m', dfm)):
        if arr is not None and not np.all(np.isfinite(arr)):
            raise InputError(f'{name}: NaN or inf at sample {int(np.argmin(np.isfinite(arr)))}')
    if np.any(np.diff(t) <= 0):
        bad = int(np.argmax(np.diff(t) <= 0)) + 1
        raise InputError(f't_s: not strictly increasing at sample {bad}')
    keep = t >= 0
    if np.count_nonzero(keep) < 3:
        raise InputError('t_s: fewer than 3 samples at t >= 0 (t = 0 is first contact)')
    t, a = t[keep], a[keep]
    if np.max(-a) <= 0:
        raise InputError('accel_mps2: never negative after contact; SAE sign wants '
                         'deceleration < 0')
    return t, a, float(v0_mps), None if dfm is None else dfm[keep]
