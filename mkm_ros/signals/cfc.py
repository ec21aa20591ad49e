"""SAE J211-1 channel frequency class (CFC) filters, pre-trigger bias removal, pulse integration.

Signals are sampled on one time grid t_s [s] with t = 0 at first contact. Accelerations follow
SAE sign: X forward, so a frontal impact gives a NEGATIVE body acceleration while the car slows.
"""
import functools
from typing import NamedTuple

import numpy as np

from mkm_ros.errors import InputError

CFC_CLASSES = (60, 180, 600, 1000)
# J211 places the 2-pole cutoff at 2.0775·CFC so that the forward+backward pair (4 poles,
# |H|² = 1/(1 + (f/fc)⁴)²) is -3 dB at fc·(√2 - 1)^¼ ≈ 1.667·CFC.
J211_CUTOFF_RATIO = 2.0775
MINUS_3DB_RATIO = J211_CUTOFF_RATIO * (np.sqrt(2.0) - 1.0) ** 0.25
MIN_RATE_PER_3DB = 6.0  # sample at least 6x the -3 dB frequency (J211 / domain notes)


def j211_coefficients(dt_s: float, cfc: int) -> tuple[np.ndarray, np.ndarray]:
    """Return (b, a) of the J211 2-pole recursive filter for sample period dt_s [s].

    y[i] = a0·x[i] + a1·x[i-1] + a2·x[i-2] + b1·y[i-1] + b2·y[i-2], written in scipy's
    lfilter form: b = [a0, a1, a2], a = [1, -b1, -b2].
    """
    wd = 2.0 * np.pi * cfc * J211_CUTOFF_RATIO
    wa = np.sin(wd * dt_s / 2.0) / np.cos(wd * dt_s / 2.0)
    d = 1.0 + np.sqrt(2.0) * wa + wa ** 2
    a0 = wa ** 2 / d
    b1 = -2.0 * (wa ** 2 - 1.0) / d
    b2 = (-1.0 + np.sqrt(2.0) * wa - wa ** 2) / d
    return np.array([a0, 2.0 * a0, a0]), np.array([1.0, -b1, -b2])


def cfc_filter(x, dt_s: float, cfc: int, *, name: str = 'signal') -> np.ndarray:
    """Filter x along its last axis with the phaseless 4-pole SAE J211-1 CFC filter.

    x: samples (any leading shape), dt_s: sample period [s], cfc: 60, 180, 600 or 1000.
    The 2-pole J211 recursion runs forward then backward, so there is no phase shift. Both ends
    get a point-mirrored margin (odd reflection, keeps value and slope) of 2/CFC seconds so the
    start-up transient (time constant about 0.11/CFC s) dies out before the returned samples.
    Units and sign are those of x.
    Raises InputError (naming `name`) for an unknown class, a bad dt, too low a sampling rate
    for the class, NaN/inf samples or fewer than 3 samples.
    """
    if cfc not in CFC_CLASSES:
        raise InputError(f'{name}: CFC {cfc!r} is not one of {", ".join(map(str, CFC_CLASSES))}')
    if not (np.isfinite(dt_s) and dt_s > 0.0):
        raise InputError(f'{name}: sample period {dt_s!r} s must be a positive number')
    rate_hz, f3db_hz = 1.0 / dt_s, MINUS_3DB_RATIO * cfc
    if rate_hz < MIN_RATE_PER_3DB * f3db_hz * (1.0 - 1e-6):  # tolerance: dt read from a file
        raise InputError(f'{name}: sampling rate {rate_hz:.0f} Hz is too low for CFC {cfc} '
                         f'(need at least {MIN_RATE_PER_3DB:g} x {f3db_hz:.0f} Hz)')
    x = np.asarray(x, dtype=float)
    if x.ndim == 0 or x.shape[-1] < 3:
        raise InputError(f'{name}: needs at least 3 samples to filter')
    if not np.all(np.isfinite(x)):
        raise InputError(f'{name}: contains NaN or inf samples')
    if x.size == 0:  # an empty batch of rows
        return x.copy()
    b, a, zi = _filter_constants(float(dt_s), cfc)
    n = x.shape[-1]
    m = min(n - 1, int(np.ceil(2.0 / (cfc * dt_s))))
    rows = x.reshape(-1, n)
    # point-mirrored margins: 2·x[0] - x[m..1] before, 2·x[-1] - x[-2..-m-1] after
    padded = np.concatenate((2.0 * rows[:, :1] - rows[:, m:0:-1], rows,
                             2.0 * rows[:, -1:] - rows[:, -2:-m - 2:-1]), axis=1)
    y = _two_pole(b, a, zi, _two_pole(b, a, zi, padded)[:, ::-1])[:, ::-1]
    return y[:, m:m + n].reshape(x.shape)


@functools.lru_cache(maxsize=32)
def _filter_constants(dt_s: float, cfc: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (b, a, zi): the J211 coefficients and lfilter's unit-step steady state.

    Cached: a fit filters the same grid thousands of times.
    """
    b, a = j211_coefficients(dt_s, cfc)
    from scipy.signal import lfilter_zi  # imported when first filtering: 1.5 s of start-up
    return b, a, lfilter_zi(b, a)


def _two_pole(b, a, zi, rows: np.ndarray) -> np.ndarray:
    """Run the J211 recursion along axis 1 of rows, starting from the DC steady state.

    scipy's lfilter, the whole batch in one call; each row is filtered on its own, so a
    response gets the same bits alone or inside any batch.
    """
    # steady state for a constant input equal to the first sample: no start-up step
    from scipy.signal import lfilter
    return lfilter(b, a, rows, axis=1, zi=zi[None, :] * rows[:, :1])[0]


def filter_model_pulse(accel, dt_s: float, cfc: int, lead=None, keep: int = 0) -> np.ndarray:
    """Model responses (..., T) from t = 0, CFC filtered as a measured crash channel is.

    The car moves at constant speed before contact, so 2/CFC seconds of zeros are put before
    t = 0 first: the phaseless filter then smears the onset of the model pulse into t < 0
    exactly as it smears the measured one (whose pre-trigger record is filtered with it). A
    response whose contact came before t = 0 brings its samples before t = 0 as ``lead``
    (..., L), oldest first: they go between the zeros and t = 0. ``keep``: that many samples
    before t = 0 come back too, first (at most the zeros' and the lead's). The filter is
    ``cfc_filter``; units and sign are those of accel (also used for forces, N).
    """
    x = np.asarray(accel, dtype=float)
    pad = int(np.ceil(2.0 / (cfc * dt_s)))
    parts = [np.zeros(x.shape[:-1] + (pad,)), x]
    if lead is not None:
        lead = np.asarray(lead, dtype=float)
        parts.insert(1, np.broadcast_to(lead, x.shape[:-1] + lead.shape[-1:]))
    padded = np.concatenate(parts, axis=-1)
    start = padded.shape[-1] - x.shape[-1] - keep
    return cfc_filter(padded, dt_s, cfc, name='model response')[..., start:]


def remove_bias(t_s, x, t_end_s: float = 0.0) -> np.ndarray:
    """Subtract from x (last axis on grid t_s [s]) the mean of its samples with t < t_end_s.

    The pre-trigger mean is the transducer's zero offset. With no such samples x comes back
    unchanged (as a float array).
    """
    t_s, x = np.asarray(t_s, dtype=float), np.asarray(x, dtype=float)
    pre = t_s < t_end_s
    if not np.any(pre):
        return x.copy()
    return x - x[..., pre].mean(axis=-1, keepdims=True)


class PulseIntegral(NamedTuple):
    """Velocity [m/s] and crush [m] of the vehicle after contact (see integrate_pulse)."""

    velocity_mps: np.ndarray
    crush_m: np.ndarray


def integrate_pulse(t_s, accel_mps2, v0_mps: float) -> PulseIntegral:
    """Integrate a body acceleration into velocity and crush from first contact (t = 0).

    t_s: strictly increasing times [s]; accel_mps2: SAE sign (negative while decelerating),
    last axis on t_s; v0_mps: impact speed (> 0 forward). Cumulative trapezoid from t = 0:
    v(0) = v0, v(t) = v0 + ∫0^t a dt; crush(t) = ∫0^t v dt is the body's forward travel after
    contact, i.e. the dynamic crush against a rigid barrier (positive). Before contact
    (t < 0) velocity = v0 and crush = 0. If t = 0 is not a sample, a is interpolated there.
    """
    t_s = np.asarray(t_s, dtype=float)
    a = np.asarray(accel_mps2, dtype=float)
    i0 = int(np.searchsorted(t_s, 0.0, side='left'))  # first sample with t >= 0
    velocity = np.full(a.shape, float(v0_mps))
    crush = np.zeros(a.shape)
    if i0 == t_s.size:
        return PulseIntegral(velocity, crush)
    if i0 == 0 or t_s[i0] == 0.0:
        a_at_0 = a[..., i0]
    else:  # linear interpolation between the samples either side of t = 0
        w = -t_s[i0 - 1] / (t_s[i0] - t_s[i0 - 1])
        a_at_0 = (1.0 - w) * a[..., i0 - 1] + w * a[..., i0]
    tt = np.concatenate(([0.0], t_s[i0:]))
    aa = np.concatenate((a_at_0[..., None], a[..., i0:]), axis=-1)
    dt = np.diff(tt)
    v = v0_mps + np.concatenate((np.zeros(a.shape[:-1] + (1,)),
                                 np.cumsum(0.5 * (aa[..., 1:] + aa[..., :-1]) * dt, axis=-1)),
                                axis=-1)
    c = np.cumsum(0.5 * (v[..., 1:] + v[..., :-1]) * dt, axis=-1)
    velocity[..., i0:] = v[..., 1:]
    crush[..., i0:] = c
    return PulseIntegral(velocity, crush)
