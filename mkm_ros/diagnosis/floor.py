"""The floor: the residual a model of the body cannot be expected to beat, measured from data.

1. Redundant sensors (``source = 'redundant_sensors'``): where the test carries redundant body
   accelerometers (``acd.channels``, kind 'body_accel', status 'R') at the places of the
   primaries that make up the fitted channel, the RMS of (fitted channel - the same average of
   the redundant ones) over the scored window, divided by sqrt(2): two independent
   measurements of one quantity differ by sqrt(2) times the error of each. Where a location
   has no redundant twin the co-located pairs are pooled (RMS over pairs, / sqrt(2) for the
   pair, / sqrt(number of primaries averaged)). A redundant channel whose RMS difference from
   its primary exceeds MAX_DISAGREEMENT of the fitted channel's peak is named in a warning and
   left out: it measures a broken sensor, not the test.
2. Pre-trigger record (``'pretrigger'``): the standard deviation of the channel before t = 0
   (its electrical noise and quantisation, filtered like the pulse), from
   ``residual.estimate_noise``. A lower bound: it misses everything mounting and position add.
3. Neither (``'none'``): no floor; the diagnosis then never claims ``none_needed``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from mkm_ros.diagnosis.residual import correlation_length_s

MAX_DISAGREEMENT = 0.30  # of the peak |acceleration|: a redundant channel beyond it is broken
CONFIDENCE = 0.99  # the floor's upper confidence limit: chi-square on its effective samples
MIN_FLOOR_SAMPLES = 5.0  # fewer effective samples measure no floor (the limit would be > 3x)


@dataclass
class Floor:
    """The floor a model cannot be expected to beat, and how it was measured.

    value_mps2: the floor (None when it cannot be measured); source: 'redundant_sensors',
    'pretrigger' or 'none'; details: how it was found; warnings: one line each; n_eff: the
    effective samples it was measured on (record length over correlation length).
    """

    value_mps2: float | None
    source: str
    details: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    n_eff: float = 0.0

    @property
    def upper_mps2(self) -> float | None:
        """The floor's one-sided CONFIDENCE upper limit.

        A standard deviation measured on n_eff effective samples, sigma <= s sqrt(n_eff / chi2_(1 -
        CONFIDENCE)(n_eff)). A short pre-trigger record measures its noise loosely; a residual
        within this is at the floor.
        """
        if self.value_mps2 is None:
            return None
        n = max(self.n_eff, 1.0)
        return float(self.value_mps2 * np.sqrt(n / stats.chi2.ppf(1.0 - CONFIDENCE, n)))

    def limit_mps2(self, n_residual: float) -> float | None:
        """Return the largest residual RMS (m/s²) still at this floor, or None without one.

        An F-test at CONFIDENCE of the residual's variance against the floor's, each on its
        effective samples (n_residual, n_eff): a residual measured on many samples is held to
        the floor's own uncertainty, and no further allowance is stacked on it.
        """
        if self.value_mps2 is None:
            return None
        return float(self.value_mps2 * np.sqrt(stats.f.ppf(CONFIDENCE, max(n_residual, 1.0),
                                                           max(self.n_eff, 1.0))))

    def to_json(self) -> dict:
        return dict({'value_mps2': self.value_mps2, 'source': self.source,
                     'upper_mps2': self.upper_mps2, 'n_eff': self.n_eff}, **self.details,
                    warnings=list(self.warnings))

    def describe(self) -> str:
        if self.value_mps2 is None:
            return 'no floor: the data have neither redundant sensors nor a pre-trigger record'
        how = {'redundant_sensors': 'disagreement of the redundant body accelerometers',
               'pretrigger': 'pre-trigger noise of the channel'}[self.source]
        return f'{self.value_mps2:.2f} m/s² ({how})'


def _window(acd, t_end_s: float) -> np.ndarray:
    return (acd.t_s >= 0.0) & (acd.t_s <= t_end_s + 1e-12)


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x ** 2))) if x.size else float('nan')


def redundant_floor(acd, t_end_s: float) -> Floor | None:
    """Return the floor from redundant body accelerometers, or None when none is usable."""
    body = [ch for ch in getattr(acd, 'channels', ()) if ch.kind == 'body_accel']
    primaries = [ch for ch in body if ch.status != 'R']
    redundant = [ch for ch in body if ch.status == 'R']
    if not primaries or not redundant:
        return None
    win = _window(acd, t_end_s)
    peak = float(np.nanmax(np.abs(acd.accel_mps2[win])))
    warnings, pairs = [], []
    for r in redundant:
        twin = next((p for p in primaries if p.location and p.location == r.location), None)
        if twin is None:
            continue
        diff = _rms((twin.values - r.values)[win])
        if not np.isfinite(diff) or diff > MAX_DISAGREEMENT * peak:
            warnings.append(f'redundant channel {r.name} disagrees with {twin.name} by '
                            f'{diff:.1f} m/s² RMS (> {100 * MAX_DISAGREEMENT:.0f} % of the '
                            f'{peak:.0f} m/s² peak): left out of the floor')
            continue
        pairs.append((twin, r, diff))
    if not pairs:
        return Floor(None, 'none', {}, warnings) if warnings else None
    details = {'pairs': [{'primary': p.name, 'redundant': r.name, 'rms_difference_mps2': d}
                         for p, r, d in pairs]}
    covered = {p.location for p, _, _ in pairs}
    dt = float(np.median(np.diff(acd.t_s)))
    if covered >= {p.location for p in primaries}:
        twin_mean = np.mean([r.values for _, r, _ in pairs], axis=0)
        gap = (acd.accel_mps2 - twin_mean)[win]
        diff = _rms(gap)
        details['method'] = ('RMS of the fitted channel minus the same average of the '
                             'redundant channels, / sqrt(2)')
    else:
        diff = float(np.sqrt(np.mean([d ** 2 for _, _, d in pairs]) / len(primaries)))
        gap = (pairs[0][0].values - pairs[0][1].values)[win]
        details['method'] = ('co-located pairs pooled (RMS), / sqrt(2) for the pair, / '
                             'sqrt(primaries averaged)')
    gap = gap[np.isfinite(gap)]
    n_eff = gap.size * dt / correlation_length_s(gap, dt) if gap.size > 2 else 1.0
    return Floor(diff / np.sqrt(2.0), 'redundant_sensors', details, warnings, float(n_eff))


def measure_floor(acd, t_end_s: float, noise) -> Floor:
    """Return the floor of ``acd`` over 0..t_end_s (s).

    Redundant sensors, else the pre-trigger noise (``noise``: residual.Noise from the pre-trigger
    record), else none.
    """
    found = redundant_floor(acd, t_end_s)
    if found is not None and found.value_mps2 is not None:
        return found
    warnings = found.warnings if found is not None else []
    if noise.rms_mps2 and noise.pre_n_eff >= MIN_FLOOR_SAMPLES:
        return Floor(float(noise.rms_mps2), 'pretrigger',
                     {'method': 'standard deviation of the channel before t = 0',
                      'samples': noise.method}, warnings, float(noise.pre_n_eff))
    return Floor(None, 'none', {'method': 'no redundant body accelerometers and no '
                                          f'pre-trigger record of {MIN_FLOOR_SAMPLES:g} '
                                          'effective samples'}, warnings)
