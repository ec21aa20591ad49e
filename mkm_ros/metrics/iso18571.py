"""ISO/TS 18571 objective rating of a model (CAE) curve against a test curve.

Both curves are sampled on one uniform grid. The rating is
``R = 0.4 Z + 0.2 EP + 0.2 EM + 0.2 ES``, each score in [0, 1]:

- corridor Z: pointwise score inside corridors around the test curve, averaged;
- phase EP: the shift (up to 20 % of the length) with the best Pearson correlation;
- magnitude EM: relative L1 error of the phase-shifted curves after dynamic time warping;
- slope ES: relative L1 error of the smoothed derivatives of the phase-shifted curves.

Shifting truncates both curves to their overlap, so magnitude and slope work on
``N - |shift|`` samples, as in the standard.
"""
from dataclasses import dataclass

import numpy as np

from mkm_ros.errors import InputError
from mkm_ros.model import jit
from mkm_ros.model.jit import njit

A0, B0, KZ = 0.05, 0.5, 2  # corridor: inner / outer relative half-width, exponent
EPS_P, KP = 0.2, 1  # phase: largest shift as a fraction of the length, exponent
EPS_M, KM = 0.5, 1  # magnitude: error at which EM reaches 0, exponent
EPS_S = 2.0  # slope: error at which ES reaches 0
DTW_WINDOW = 0.1  # Sakoe-Chiba band, fraction of the (shifted) length
SLOPE_AVG = 9  # points in the moving average of the derivatives
WEIGHTS = (0.4, 0.2, 0.2, 0.2)  # corridor, phase, magnitude, slope
GRADES = ((0.94, 'excellent'), (0.80, 'good'), (0.58, 'fair'))
MIN_SAMPLES = 10
_TIE = 1e-9  # correlations this close count as equal; the smaller shift wins


@dataclass(frozen=True)
class Iso18571Result:
    """Scores in [0, 1] and the grade; ``shift_samples`` > 0 means the CAE curve lags the test."""

    corridor: float
    phase: float
    magnitude: float
    slope: float
    overall: float
    grade: str
    shift_samples: int = 0
    shift_s: float | None = None  # shift in seconds, when dt_s was given


def iso18571(test, cae, *, dt_s=None):
    """Rate ``cae`` against ``test`` (1-D arrays on one uniform grid, any one unit).

    ``dt_s`` (s) is the sample period; it scales the derivatives (the slope error is
    relative, so it does not change the score) and gives ``shift_s``.
    Raises InputError for mismatched lengths, too few samples, non-finite values or an
    all-zero test curve.
    """
    t = _as_curve(test, 'test')
    c = _as_curve(cae, 'cae')
    if t.size != c.size:
        raise InputError(f'cae: {c.size} samples, test has {t.size}; they must share one grid')
    if not np.any(t):
        raise InputError('test: curve is all zero; the rating is relative to it')
    if dt_s is not None and not (np.isfinite(dt_s) and dt_s > 0):
        raise InputError(f'dt_s: must be a positive finite sample period, got {dt_s}')

    z = corridor_score(t, c)
    shift = best_shift(t, c)
    ep = phase_score(shift, t.size)
    ts, cs = _overlap(t, c, shift)
    em = magnitude_score(ts, cs)
    es = slope_score(ts, cs, 1.0 if dt_s is None else dt_s)
    overall = float(np.dot(WEIGHTS, (z, ep, em, es)))
    return Iso18571Result(
        corridor=z, phase=ep, magnitude=em, slope=es, overall=overall, grade=grade(overall),
        shift_samples=shift, shift_s=None if dt_s is None else shift * dt_s)


def grade(overall):
    """ISO/TS 18571 grade of an overall rating: excellent, good, fair or poor."""
    for limit, name in GRADES:
        if overall > limit:
            return name
    return 'poor'


def corridor_score(t, c):
    """Mean pointwise corridor score: 1 within a0·max|T|, 0 beyond b0·max|T|, power kz between."""
    tnorm = np.max(np.abs(t))
    inner, outer = A0 * tnorm, B0 * tnorm
    d = np.abs(t - c)
    s = np.clip((outer - d) / (outer - inner), 0.0, 1.0) ** KZ
    return float(np.mean(s))


def best_shift(t, c):
    """Shift n (samples, |n| <= floor(0.2 N)) maximising the Pearson correlation of the overlap.

    n > 0 compares c[n:] with t[:N-n] (the CAE curve lags). Undefined correlations
    (a constant segment) never win; with none defined the shift is 0.
    """
    m = int(np.floor(EPS_P * t.size))
    shifts = np.arange(-m, m + 1)
    rho = np.array([_pearson(*_overlap(t, c, n)) for n in shifts])
    if not np.any(np.isfinite(rho)):
        return 0
    best = np.nanmax(rho)
    ties = shifts[rho >= best - _TIE]
    return int(ties[np.argmin(np.abs(ties))])


def phase_score(shift, n):
    """((eps_p·N - |shift|) / (eps_p·N))^kp, 0 at or beyond eps_p·N."""
    lim = EPS_P * n
    return float(max(0.0, (lim - abs(shift)) / lim) ** KP)


def magnitude_score(t, c):
    """((eps_m - eps) / eps_m)^km, eps the relative L1 error along the DTW path, 0 beyond eps_m."""
    i, j = dtw_path(t, c, window=int(np.ceil(DTW_WINDOW * t.size)) - 1)
    eps = _rel_l1(c[j], t[i])
    return float(max(0.0, (EPS_M - eps) / EPS_M) ** KM)


def slope_score(t, c, dt_s=1.0):
    """Return (eps_s - eps) / eps_s clipped to [0, 1].

    eps: the relative L1 error of the smoothed derivatives.
    """
    eps = _rel_l1(_smooth(np.gradient(c, dt_s)), _smooth(np.gradient(t, dt_s)))
    return float(np.clip((EPS_S - eps) / EPS_S, 0.0, 1.0))


def dtw_path(x, y, window):
    """DTW alignment of x and y (same length n) with squared-difference cost.

    Steps (1,0), (0,1), (1,1), each adding the cost of the cell entered; cells with
    |i - j| > window are excluded (Sakoe-Chiba band). Returns index arrays (i, j) of the
    path from (0, 0) to (n-1, n-1).

    Rows are filled one at a time: the horizontal chain D[i,j] = d[i,j] + D[i,j-1] is
    a running minimum of (tmp - cumsum(d)) plus cumsum(d), so each row is a few numpy calls.
    """
    n = x.size
    w = max(int(window), 0)
    acc = np.full((n + 1, n + 1), np.inf)  # acc[i+1, j+1] = cost of the best path to (i, j)
    acc[0, 0] = 0.0
    if jit.compiled():  # the same rows element by element, compiled
        _dtw_rows(np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(y, dtype=float),
                  w, acc)
        return _backtrack(acc)
    for i in range(n):
        lo, hi = max(0, i - w), min(n, i + w + 1)
        d = (x[i] - y[lo:hi]) ** 2
        tmp = d + np.minimum(acc[i, lo + 1:hi + 1], acc[i, lo:hi])  # from above / diagonal
        s = np.cumsum(d)
        acc[i + 1, lo + 1:hi + 1] = s + np.minimum.accumulate(tmp - s)  # then from the left
    return _backtrack(acc)


@njit
def _dtw_rows(x, y, w, acc):
    """Fill acc as the NumPy rows of ``dtw_path`` do, element by element (the same bits)."""
    n = x.size
    for i in range(n):
        lo, hi = max(0, i - w), min(n, i + w + 1)
        s = m = 0.0
        for j in range(lo, hi):
            diff = x[i] - y[j]
            d = diff * diff
            tmp = d + np.minimum(acc[i, j + 1], acc[i, j])  # from above / diagonal
            s = d if j == lo else s + d  # cumsum(d)
            m = tmp - s if j == lo else np.minimum(m, tmp - s)  # minimum.accumulate(tmp - s)
            acc[i + 1, j + 1] = s + m


def _backtrack(acc):
    """Walk back from the end cell; ties prefer the diagonal step."""
    i = j = acc.shape[0] - 1
    path = [(i - 1, j - 1)]
    while i > 1 or j > 1:
        diag, up, left = acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1]
        if diag <= up and diag <= left:
            i, j = i - 1, j - 1
        elif up <= left:
            i -= 1
        else:
            j -= 1
        path.append((i - 1, j - 1))
    ij = np.array(path[::-1])
    return ij[:, 0], ij[:, 1]


def _smooth(d):
    """Centred moving average of SLOPE_AVG points, narrowing (1, 3, 5, 7) at the ends."""
    n, h = d.size, SLOPE_AVG // 2
    k = np.arange(n)
    half = np.minimum(h, np.minimum(k, n - 1 - k))
    cs = np.concatenate(([0.0], np.cumsum(d)))
    return (cs[k + half + 1] - cs[k - half]) / (2 * half + 1)


def _overlap(t, c, n):
    """Test and CAE curves truncated to their overlap when the CAE curve lags by n samples."""
    if n > 0:
        return t[:t.size - n], c[n:]
    if n < 0:
        return t[-n:], c[:c.size + n]
    return t, c


def _pearson(a, b):
    a, b = a - a.mean(), b - b.mean()
    den = np.sqrt(np.dot(a, a) * np.dot(b, b))
    return np.dot(a, b) / den if den > 0 else np.nan


def _rel_l1(c, t):
    """||c - t||1 / ||t||1; 0 when both vanish, inf when only the reference does."""
    num, den = np.sum(np.abs(c - t)), np.sum(np.abs(t))
    if den > 0:
        return num / den
    return 0.0 if num == 0 else np.inf


def _as_curve(x, name):
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise InputError(f'{name}: expected a 1-D curve, got shape {a.shape}')
    if a.size < MIN_SAMPLES:
        raise InputError(f'{name}: {a.size} samples, need at least {MIN_SAMPLES}')
    if not np.all(np.isfinite(a)):
        raise InputError(f'{name}: contains NaN or inf at sample {int(np.argmin(np.isfinite(a)))}')
    return a
