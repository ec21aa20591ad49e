"""Measured signals of an EV5 test beyond the body pulse, each a ``Signal`` on the body grid.

The signals: every body accelerometer, the engine accelerometers and the summed barrier force.

Works on an ``ev5.Ev5Test`` (duck-typed here so that ev5.py can import this module): its
``channels`` rows (curve, vehicle, sensor, location, axis, unit, status, data_status,
description, exists, record_s) and ``load(curve) -> (t_s, values in SI)``.

Channel selection (NHTSA Test Reference Guide codes, checked on test 10146):
- body: vehicle 1, AC, X axis, attachment FLLR/FLRR or 'REAR SEAT CROSSMEMBER' (093, 094
  primary; 099, 100 redundant at the same places);
- engine: vehicle 1, AC, X axis, attachment ENGN or 'ENGINE' in the description (095 top,
  096 bottom: "No valid data after 67ms", its file and header record end at 66.9 ms);
- barrier: vehicle 0, LC, description ending in 'Fx' (174 load cells on 10146).
A channel's valid record is the header's first..last point (fields 14-16) intersected with its
file; outside it the Signal holds NaN. Each signal is bias-free (pre-trigger mean removed) and
CFC filtered over its valid record only.
"""
from __future__ import annotations

import warnings

import numpy as np

from mkm_ros.data.signal import Signal
from mkm_ros.errors import InputError
from mkm_ros.signals.cfc import cfc_filter, remove_bias

ACCEL_CFC, BARRIER_CFC = 60, 60  # J211 practice for structural accelerations and barrier force
ENGINE_LOCATION = 'ENGN'
GRID_TOL_S = 1e-9


class DataWarning(UserWarning):
    """Part of a test's data is unusable and left out (named in the message)."""


def _x_accels(test, vehicle: int = 1):
    return [ch for ch in test.channels
            if ch.vehicle == vehicle and ch.sensor == 'AC' and ch.axis.startswith('X')
            and ch.data_status != 'NO']


def engine_channels(test) -> list:
    """Engine X accelerometers of the test vehicle whose files exist, by curve number."""
    found = [ch for ch in _x_accels(test)
             if (ch.location == ENGINE_LOCATION or 'ENGINE' in ch.description.upper())
             and ch.exists]
    return sorted(found, key=lambda ch: ch.curve)


def on_grid(test, ch, t_grid: np.ndarray, cfc: int, kind: str) -> Signal:
    """Return channel ``ch`` of ``test`` as a Signal on ``t_grid`` (s).

    Bias removed, CFC ``cfc`` over its valid record, NaN outside it. Its samples must sit on
    grid points.
    """
    t, y = test.load(ch.curve)
    keep = np.ones(t.size, bool)
    if ch.record_s is not None:  # the header's own valid record (first..last point)
        keep = (t >= ch.record_s[0] - GRID_TOL_S) & (t <= ch.record_s[1] + GRID_TOL_S)
    t, y = t[keep], y[keep]
    if t.size < 3:
        raise InputError(f'{ch.path}: fewer than 3 samples inside the valid record')
    idx = np.searchsorted(t_grid, t - GRID_TOL_S)
    idx = np.minimum(idx, t_grid.size - 1)
    if not np.allclose(t_grid[idx], t, rtol=0.0, atol=1e-7):
        raise InputError(f'{ch.path}: time grid differs from the body channels, cannot '
                         'combine them')
    dt = float(np.median(np.diff(t)))
    y = cfc_filter(remove_bias(t, y), dt, cfc, name=f'{ch.path}')
    values = np.full(t_grid.size, np.nan)
    values[idx] = y
    unit = 'N' if kind == 'barrier_force' else 'm/s²'
    return Signal(kind, t_grid, values, unit, cfc, (ch.curve,), ch.location, ch.status or 'P',
                  ch.description)


def body_signals(test, body: list, t_grid: np.ndarray) -> list[Signal]:
    """Every body accelerometer (primary and redundant) as a CFC 60 Signal."""
    return [on_grid(test, ch, t_grid, ACCEL_CFC, 'body_accel') for ch in body]


def engine_signals(test, t_grid: np.ndarray) -> list[Signal]:
    """Every engine X accelerometer as a CFC 60 Signal (NaN after an early end)."""
    return [on_grid(test, ch, t_grid, ACCEL_CFC, 'engine_accel') for ch in engine_channels(test)]


def engine_mean(signals: list[Signal]) -> np.ndarray | None:
    """Average the engine accelerometers, m/s², where all of them are valid (NaN elsewhere).

    Top and bottom of the engine bracket its centre of mass: their mean cancels its pitch.
    None when there are no engine signals.
    """
    if not signals:
        return None
    return np.mean([s.values for s in signals], axis=0)


def barrier_fx(test) -> list:
    """Return the barrier Fx load-cell rows listed in the header (not 'not installed')."""
    return [ch for ch in test.channels
            if ch.vehicle == 0 and ch.sensor == 'LC' and ch.description.endswith('Fx')
            and ch.data_status != 'NO']


def barrier_signal(test, t_grid: np.ndarray) -> Signal | None:
    """Sum all barrier Fx load cells into one Signal: N, CFC 60, SAE X of the car.

    The sum is negative while the barrier pushes the car rearwards: the load cells read
    compression as negative Fx.

    Return None (with a DataWarning naming them) when some listed cells are missing on disk
    or are in another unit than newtons: a partial sum would look like a valid but too small
    force.
    Return None without a warning when the test has no Fx load cells at all.
    """
    fx = barrier_fx(test)
    if not fx:
        return None
    missing = [ch.curve for ch in fx if not ch.exists]
    other = [ch for ch in fx if ch.unit != 'NWT']
    if missing or other:
        why = []
        if missing:
            why.append(f'{len(missing)} of {len(fx)} barrier Fx channel files are missing '
                       f'(curves {_curves(missing)})')
        if other:
            why.append(f'{len(other)} barrier Fx channels are not in newtons (curves '
                       f"{_curves([ch.curve for ch in other])}: unit '{other[0].unit}')")
        warnings.warn(f'{test.path}: ' + '; '.join(why) + ': no barrier force used',
                      DataWarning, stacklevel=3)
        return None
    total = None
    for ch in fx:
        t, y = test.load(ch.curve)
        if total is None:
            t_ref, total = t, np.zeros_like(y)
        elif t.shape != t_ref.shape or not np.allclose(t, t_ref, rtol=0.0, atol=1e-9):
            raise InputError(f'{ch.path}: time grid differs from curve {fx[0].curve:03d}, '
                             'cannot sum the barrier load cells')
        total += remove_bias(t, y)
    dt = float(np.median(np.diff(t_ref)))
    force = cfc_filter(total, dt, BARRIER_CFC, name=f'{test.path} barrier Fx')
    values = np.interp(t_grid, t_ref, force, left=np.nan, right=np.nan)
    return Signal('barrier_force', t_grid, values, 'N', BARRIER_CFC,
                  tuple(ch.curve for ch in fx),
                  'BARRIER', 'P', f'sum of {len(fx)} barrier load cells Fx')


def _curves(curves: list[int]) -> str:
    shown = ', '.join(f'{c:03d}' for c in curves[:5])
    return shown + (f' and {len(curves) - 5} more' if len(curves) > 5 else '')
