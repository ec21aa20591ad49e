"""Residual analysis: where in time a fit residual lives and what it follows.

The residual is data minus model (m/s², SAE X forward: a positive residual means the car
decelerates less than the model says) on the model grid inside the scored window. Measured
crash channels are CFC filtered, so even pure sensor noise is correlated from sample to sample;
the tests therefore use an effective sample size N_eff = N(1 - rho)/(1 + rho), rho the lag-one
autocorrelation of the noise on the model grid (from the pre-trigger record, or from the
channel's CFC bandwidth without one), and decimate the residual to about N_eff samples before
the whiteness test (autocorrelation within +-2.58/sqrt(N), 99 %) and the cross-correlations
with model-derived signals (same bounds).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scipy import stats

from mkm_ros.signals.cfc import MINUS_3DB_RATIO

Z99 = 2.58  # two-sided 99 % normal quantile of the whiteness bounds
WHITE_P = 0.01  # Ljung-Box: a residual is white unless p < 1 % (one test, not one per lag)
DOMINANT_BAND = 0.20  # the dominant frequency's band: +-20 % around it
MAX_LAG_S = 0.015  # cross-correlations look this far (s) either way
# pre-trigger samples left out, in units of 1/CFC seconds: before t = 0 the phaseless filter
# smears the pulse's onset (a 400 m/s² rise in 10 ms leaks < 0.5 m/s² beyond 0.4/CFC); at the
# record's start its start-up transient (time constant 0.11/CFC, signals.cfc) dies out
PRE_TRIGGER_GUARD_END = 0.4
PRE_TRIGGER_GUARD_START = 0.25
MIN_PRE_SAMPLES = 20
DEFAULT_CFC = 60

SIGNALS = {
    'crush': 'chain crush x1 - xN of the model (m)',
    'crush_rate': 'its rate (m/s)',
    'loading': 'loading indicator: 1 while the model crush grows, else 0',
    'unloading': 'unloading indicator: 1 from the dynamic crush until the rebound ends',
    'pulse_derivative': 'time derivative of the model body acceleration (m/s³)',
    'crush_beyond_threshold': 'crush beyond a threshold (40, 60 or 80 % of the peak), m',
    'rate_squared': 'crush rate times its magnitude (m²/s²)',
}


@dataclass
class Noise:
    """Measurement noise of the acceleration channel on the model grid.

    rms_mps2: standard deviation (None when the data has no usable pre-trigger record);
    rho: lag-one autocorrelation on the model grid; n_eff: effective number of independent
    samples in the scored window; method: how they were found; pre_n_eff: effective samples
    of the pre-trigger record (its length over the noise's correlation length).
    """

    rms_mps2: float | None
    rho: float
    n: int
    n_eff: float
    method: str
    pre_n_eff: float = 0.0

    @property
    def decimation(self) -> int:
        """Model samples per effectively independent sample."""
        return max(1, int(round(self.n / self.n_eff)))


def estimate_noise(acd, dt_model_s: float, n: int) -> Noise:
    """Estimate the channel noise and the effective number of samples.

    Noise level of the ACD channel from its pre-trigger samples, and the effective number
    of independent samples of the scored window.

    N_eff comes from the channel's CFC class (metadata 'accel_cfc', default 60): a channel
    filtered to f_3dB carries at most 2 f_3dB independent samples per second, so
    N_eff = N · min(1, 2 f_3dB dt) on the model grid; a short pre-trigger record would measure
    its correlation too loosely to do better. The noise level is the standard deviation of the
    pre-trigger samples, leaving out PRE_TRIGGER_GUARD_END/CFC s before t = 0 (the filter's
    smear of the onset) and PRE_TRIGGER_GUARD_START/CFC s at the start (its start-up); with
    fewer than MIN_PRE_SAMPLES left there is none.
    """
    try:
        cfc = int(float(acd.metadata.get('accel_cfc', DEFAULT_CFC)))
    except ValueError:
        cfc = DEFAULT_CFC
    f3db = MINUS_3DB_RATIO * cfc
    n_eff = max(n * min(1.0, 2.0 * f3db * dt_model_s), 2.0)
    rho = (1.0 - n_eff / n) / (1.0 + n_eff / n)
    pre = (acd.t_s < -PRE_TRIGGER_GUARD_END / cfc) & (
        acd.t_s > acd.t_s[0] + PRE_TRIGGER_GUARD_START / cfc)
    if pre.sum() >= MIN_PRE_SAMPLES:
        x = acd.accel_mps2[pre] - acd.accel_mps2[pre].mean()
        rms = float(np.std(x))
        if rms > 0:
            tau = correlation_length_s(x, acd.dt_s)
            return Noise(rms, rho, n, n_eff, f'pre-trigger record; N_eff from CFC {cfc}',
                         max(x.size * acd.dt_s / tau, 1.0))
    return Noise(None, rho, n, n_eff, f'CFC {cfc} bandwidth')


def model_signals(sim, index: int, mask: np.ndarray) -> dict[str, np.ndarray]:
    """Return the model-derived signals of one parameter set on a mask.

    The model-derived signals of SIGNALS for parameter set ``index`` of ``sim``, on mask.
    """
    t = sim.t_s[mask]
    crush = sim.deformation_m[index][mask]
    rate = np.gradient(crush, t)
    accel = sim.body_accel_mps2[index][mask]
    k_max = int(np.argmax(crush))
    velocity = sim.v[index][mask][:, 0]
    k_end = k_max + int(np.argmin(velocity[k_max:]))  # rebound velocity settles: pulse over
    unloading = np.zeros_like(t)
    unloading[k_max:k_end + 1] = 1.0
    peak = crush[k_max] if crush[k_max] > 0 else 1.0
    beyond = {f: np.maximum(crush - f * peak, 0.0) for f in (0.4, 0.6, 0.8)}
    return {'crush': crush, 'crush_rate': rate, 'loading': (rate > 0).astype(float),
            'unloading': unloading, 'pulse_derivative': np.gradient(accel, t),
            'crush_beyond_threshold': beyond, 'rate_squared': rate * np.abs(rate)}


def _acf(x: np.ndarray, lags: int) -> np.ndarray:
    x = x - x.mean()
    den = np.dot(x, x)
    if den == 0:
        return np.zeros(lags)
    return np.array([np.dot(x[:-j], x[j:]) / den for j in range(1, lags + 1)])


def _xcorr(r: np.ndarray, s: np.ndarray, lags: int) -> tuple[float, int]:
    """Largest |normalised cross-correlation| of r and s over +-lags samples: (value, lag)."""
    r = r - r.mean()
    s = s - s.mean()
    den = np.sqrt(np.dot(r, r) * np.dot(s, s))
    if den == 0:
        return 0.0, 0
    best, best_lag = 0.0, 0
    for j in range(-lags, lags + 1):
        v = np.dot(r[max(0, j):len(r) + min(0, j)], s[max(0, -j):len(s) + min(0, -j)]) / den
        if abs(v) > abs(best):
            best, best_lag = float(v), j
    return best, best_lag


@dataclass
class Phase:
    """The residual over one phase of the pulse.

    Times (s), RMS (m/s²), share of the residual energy, mean (m/s², > 0: the car decelerates less
    than the model).
    """

    start_s: float
    end_s: float
    rms_mps2: float
    energy_share: float
    mean_mps2: float


@dataclass
class ResidualAnalysis:
    """Structure of one residual. See the module docstring for the statistics."""

    t_s: np.ndarray
    residual_mps2: np.ndarray
    rms_mps2: float
    noise: Noise
    floor_mps2: float | None  # what a model cannot be expected to beat (diagnosis.floor)
    floor_ratio: float | None  # residual RMS / floor
    floor_upper_mps2: float | None  # the largest RMS at the floor (Floor.limit_mps2: F-test)
    phases: dict[str, Phase]
    decimation: int
    bound: float  # whiteness / independence bound +-2.58/sqrt(N) on the decimated residual
    acf: np.ndarray  # autocorrelation at lags 1.. of the decimated residual
    acf_outside: int  # lags outside the bound
    ljung_box_p: float  # p-value of the Ljung-Box Q over the same lags
    correlation_s: float  # correlation length: first lag where the autocorrelation < 1/e
    xcorr: dict[str, dict]  # signal -> {'r': value, 'lag_s': s, 'outside': bool}
    frequency_hz: np.ndarray = field(repr=False)
    power: np.ndarray = field(repr=False)
    dominant_hz: float = 0.0
    dominant_share: float = 0.0  # energy within +-20 % of the dominant frequency

    @property
    def white(self) -> bool:
        """The Ljung-Box test does not reject whiteness at WHITE_P."""
        return self.ljung_box_p >= WHITE_P

    @property
    def at_floor(self) -> bool:
        """Tell whether the residual RMS is within the floor's allowance.

        Residual RMS within floor_upper_mps2, the floor's F-test limit for a residual of this
        many effective samples (diagnosis.floor.Floor.limit_mps2); False without a floor.
        """
        return (self.floor_upper_mps2 is not None
                and self.rms_mps2 <= self.floor_upper_mps2)

    @property
    def structured(self) -> bool:
        """More than the data's floor, or not white; True when no floor is known."""
        return not (self.at_floor and self.white)

    def summary(self) -> str:
        """One line saying where the residual lives and what it follows."""
        parts = [f'RMS {self.rms_mps2:.2f} m/s²']
        if self.floor_ratio is not None:
            parts.append(f'{self.floor_ratio:.1f}x the floor')
        main = max(self.phases.items(), key=lambda kv: kv[1].energy_share)
        parts.append(f'{100 * main[1].energy_share:.0f} % of it in the {main[0]} phase')
        parts.append(f'Ljung-Box p = {self.ljung_box_p:.2g} '
                     f'({"white" if self.white else "not white"})')
        top = sorted(self.xcorr.items(), key=lambda kv: -abs(kv[1]['r']))[:2]
        parts.append('follows ' + ', '.join(f"{n} (r = {v['r']:+.2f})" for n, v in top))
        parts.append(f'dominant {self.dominant_hz:.0f} Hz')
        return '; '.join(parts)

    def to_json(self) -> dict:
        return {
            'rms_mps2': self.rms_mps2,
            'noise_rms_mps2': self.noise.rms_mps2,
            'floor_mps2': self.floor_mps2,
            'floor_ratio': self.floor_ratio,
            'floor_upper_mps2': self.floor_upper_mps2,
            'at_floor': self.at_floor,
            'noise_method': self.noise.method,
            'n': self.noise.n, 'n_eff': self.noise.n_eff, 'noise_rho': self.noise.rho,
            'structured': self.structured,
            'phases': {k: vars(v) for k, v in self.phases.items()},
            'whiteness': {'decimation': self.decimation, 'bound': self.bound,
                          'acf': [float(a) for a in self.acf], 'outside': self.acf_outside,
                          'ljung_box_p': self.ljung_box_p, 'white': self.white,
                          'correlation_s': self.correlation_s},
            'cross_correlation': self.xcorr,
            'spectrum': {'dominant_hz': self.dominant_hz, 'dominant_share': self.dominant_share},
            'summary': self.summary(),
        }


def phase_times(t: np.ndarray, accel_data: np.ndarray, v0: float,
                deformation: np.ndarray | None) -> tuple[float, float]:
    """(time of dynamic crush, end of the rebound) of the data, s.

    The dynamic crush is the largest measured deformation (or of the integrated pulse); the
    rebound ends where the data velocity v0 + integral of a reaches its minimum.
    """
    dt = np.diff(t, prepend=t[0])
    vel = v0 + np.cumsum(accel_data * dt)
    crush = deformation if deformation is not None else np.cumsum(vel * dt)
    k_max = int(np.argmax(crush))
    k_end = k_max + int(np.argmin(vel[k_max:]))
    return float(t[k_max]), float(t[k_end])


def correlation_length_s(r: np.ndarray, dt_s: float) -> float:
    """Return the correlation length (s) of a residual.

    First lag (s) at which the autocorrelation of r falls below 1/e (the record's length if
    it never does).
    """
    x = np.asarray(r, float) - np.mean(r)
    n = x.size
    spec = np.fft.rfft(x, 2 * n)
    acov = np.fft.irfft(spec * np.conj(spec))[:n]
    if acov[0] <= 0:
        return dt_s
    below = np.flatnonzero(acov / acov[0] < np.exp(-1.0))
    return float((below[0] if below.size else n) * dt_s)


def analyse(t: np.ndarray, residual: np.ndarray, signals: dict, noise: Noise,
            times: tuple[float, float], floor_mps2: float | None = None,
            floor_upper_mps2: float | None = None) -> ResidualAnalysis:
    """Analyse ``residual`` (m/s², on ``t``) against ``signals`` (model_signals) and ``noise``.

    times: (dynamic crush, end of rebound) in s, from phase_times: loading before the first,
    unloading between them, rebound after.
    """
    r = np.asarray(residual, float)
    rms = float(np.sqrt(np.mean(r ** 2)))
    energy = float(np.sum(r ** 2)) or 1.0
    t_m, t_e = times
    phases = {}
    for name, sel in (('loading', t < t_m), ('unloading', (t >= t_m) & (t <= t_e)),
                      ('rebound', t > t_e)):
        if sel.any():
            phases[name] = Phase(float(t[sel][0]), float(t[sel][-1]),
                                 float(np.sqrt(np.mean(r[sel] ** 2))),
                                 float(np.sum(r[sel] ** 2) / energy), float(np.mean(r[sel])))
    q = noise.decimation
    rd = r[::q]
    n_dec = rd.size
    bound = Z99 / np.sqrt(n_dec)
    lags = max(1, min(20, n_dec // 4))
    acf = _acf(rd, lags)
    q_stat = n_dec * (n_dec + 2) * np.sum(acf ** 2 / (n_dec - np.arange(1, lags + 1)))
    lb_p = float(stats.chi2.sf(q_stat, lags))
    dt = t[1] - t[0]
    max_lag = max(1, int(round(MAX_LAG_S / (dt * q))))
    xcorr = {}
    for name, sig in signals.items():
        options = sig if isinstance(sig, dict) else {None: sig}
        best = None
        for key, s in options.items():
            val, lag = _xcorr(rd, np.asarray(s)[::q], max_lag)
            if best is None or abs(val) > abs(best[0]):
                best = (val, lag, key)
        entry = {'r': best[0], 'lag_s': best[1] * q * dt, 'outside': bool(abs(best[0]) > bound)}
        if best[2] is not None:
            entry['threshold_fraction'] = best[2]
        xcorr[name] = entry
    win = np.hanning(r.size)
    power = np.abs(np.fft.rfft(r * win)) ** 2
    freq = np.fft.rfftfreq(r.size, dt)
    k = int(np.argmax(power[1:])) + 1 if power.size > 1 else 0
    f0 = float(freq[k])
    band = (freq >= (1.0 - DOMINANT_BAND) * f0) & (freq <= (1.0 + DOMINANT_BAND) * f0)
    share = float(power[band].sum() / power.sum()) if power.sum() > 0 else 0.0
    ratio = rms / floor_mps2 if floor_mps2 else None
    upper = floor_upper_mps2 if floor_upper_mps2 is not None else floor_mps2
    return ResidualAnalysis(t, r, rms, noise, floor_mps2, ratio, upper, phases, q, float(bound),
                            acf,
                            int(np.sum(np.abs(acf) > bound)), lb_p,
                            correlation_length_s(r, dt), xcorr, freq, power, f0, share)
