"""From a truth to what a crash lab delivers, and the ACD CSV a user writes from it.

The chain of a data acquisition system, written for the blind suite with scipy.signal (it
imports nothing from mkm_ros): the true acceleration on a fine grid (zero before contact),
sensor noise, a causal analog-like anti-alias low-pass (8-pole Butterworth at a quarter of
the sample rate), sampling, an ADC of a fixed step, a bias removed by the pre-trigger mean,
then a zero-phase channel filter (a 2-pole Butterworth run forward and backward, corner at
this file's own choice) like the CFC 60 class a lab would state in the file's metadata.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import signal

STANDARD_GRAVITY = 9.80665  # m/s² per g, to write an accel_g column
OVERSAMPLE = 8  # the analog side runs on a grid 8x finer than the ADC
FORCE_ADC_STEP_N = 200.0  # a load-cell wall's summed channel: 0.2 kN steps
FORCE_NOISE_SHARE = 0.01  # its noise after the channel filter, a share of its peak


@dataclass
class Acquisition:
    """How a case is acquired.

    Sample rate (Hz), pre-trigger (s), record after t = 0 (s), noise std after the channel
    filter as a share of the peak |a|, ADC step (g), channel corner (Hz), trigger delay: the
    first contact happens delay_s after the record's t = 0 (before it where negative: a trigger
    that fires late).
    """

    rate_hz: float
    pre_s: float
    post_s: float
    noise_share: float
    adc_step_g: float = 0.2
    corner_hz: float = 125.0
    delay_s: float = 0.0
    bias_mps2: float = 0.0
    accel_in_g: bool = False
    with_crush: bool = False
    with_force: bool = False  # a load-cell wall: the summed barrier force, its own channel


def channel_filter(x: np.ndarray, rate_hz: float, corner_hz: float) -> np.ndarray:
    """Zero-phase 2-pole Butterworth, forward and backward (4 poles, -6 dB at the corner)."""
    sos = signal.butter(2, corner_hz, btype='low', fs=rate_hz, output='sos')
    return signal.sosfiltfilt(sos, x, padtype='constant', padlen=min(3 * 64, len(x) - 1))


def anti_alias(x: np.ndarray, fine_hz: float, rate_hz: float) -> np.ndarray:
    """Causal 8-pole Butterworth at a quarter of the ADC's rate, on the fine grid."""
    sos = signal.butter(8, 0.25 * rate_hz, btype='low', fs=fine_hz, output='sos')
    return signal.sosfilt(sos, x)


def fine_dt(acq: Acquisition) -> float:
    """Time step (s) the truth must be integrated on for ``deliver``."""
    return 1.0 / (acq.rate_hz * OVERSAMPLE)


def deliver(t_true: np.ndarray, a_true: np.ndarray, acq: Acquisition,
            rng: np.random.Generator, force_N: np.ndarray | None = None) -> dict:
    """Deliver the record of a truth on the fine grid (t_true from 0 at contact).

    Returns {t_s, accel_mps2 (delivered), clean_mps2 (the same chain without noise and ADC),
    noise_mps2 (their difference), contact_s}; with the wall's force on the car (N, >= 0
    rearwards, on t_true) also force_N: that channel through the same chain (its own noise,
    FORCE_NOISE_SHARE of its peak, and ADC, FORCE_ADC_STEP_N).
    """
    rec = _channel(t_true, a_true, acq, rng, acq.noise_share,
                   acq.adc_step_g * STANDARD_GRAVITY, acq.bias_mps2)
    if force_N is not None:
        rec['force_N'] = _channel(t_true, force_N, acq, rng, FORCE_NOISE_SHARE,
                                  FORCE_ADC_STEP_N, 0.0)['accel_mps2']
    return rec


def _channel(t_true, a_true, acq: Acquisition, rng, noise_share: float, step: float,
             bias: float) -> dict:
    """One channel of ``deliver``: the truth's signal as the lab records it."""
    fine = acq.rate_hz * OVERSAMPLE
    dt = 1.0 / fine
    # record time on the fine grid, the ADC's samples at whole multiples of 1/rate; 50 ms of
    # run-in for the analog filter before the exported window
    n_lead = OVERSAMPLE * int(np.ceil((acq.pre_s + 0.05) * acq.rate_hz))
    n_total = n_lead + int(np.ceil(acq.post_s * fine)) + OVERSAMPLE
    t = (np.arange(n_total) - n_lead) * dt
    a = np.interp(t - acq.delay_s, t_true, a_true, left=0.0, right=a_true[-1])
    raw_noise = rng.standard_normal(len(a))
    clean = anti_alias(a, fine, acq.rate_hz)[::OVERSAMPLE]
    noise = anti_alias(raw_noise, fine, acq.rate_hz)[::OVERSAMPLE]
    ts = t[::OVERSAMPLE]
    # the lab records from before the exported window: its filter's start-up falls outside
    keep = (ts >= -acq.pre_s - 1e-9) & (ts <= acq.post_s + 1e-9)
    clean_out = channel_filter(clean, acq.rate_hz, acq.corner_hz)
    shaped = channel_filter(noise, acq.rate_hz, acq.corner_hz)
    peak = float(np.max(np.abs(clean_out[keep])))
    scale = noise_share * peak / float(np.std(shaped[keep]))
    adc = np.round((clean + scale * noise + bias) / step) * step
    adc = adc - np.mean(adc[keep & (ts < 0)])  # the bias, from the pre-trigger record
    out = channel_filter(adc, acq.rate_hz, acq.corner_hz)
    return {'t_s': ts[keep], 'accel_mps2': out[keep], 'clean_mps2': clean_out[keep],
            'noise_mps2': (out - clean_out)[keep], 'contact_s': acq.delay_s}


def crush_from_accel(t: np.ndarray, a: np.ndarray, v0: float) -> np.ndarray:
    """Integrate the crush (m) a user derives from the record.

    The travel since t = 0 at v0 (the wall does not move), trapezoidal, zero before t = 0.
    """
    post = t >= 0
    v = np.zeros_like(a)
    x = np.zeros_like(a)
    i0 = int(np.flatnonzero(post)[0])
    v[i0] = v0
    dt = np.diff(t)
    for i in range(i0 + 1, len(t)):
        v[i] = v[i - 1] + 0.5 * (a[i] + a[i - 1]) * dt[i - 1]
        x[i] = x[i - 1] + 0.5 * (v[i] + v[i - 1]) * dt[i - 1]
    return x


def write_csv(path, rec: dict, acq: Acquisition, v0: float, mass_kg: float,
              note: str) -> None:
    """Write the ACD CSV as a user does: '# key: value' metadata, then the columns."""
    t, a = rec['t_s'], rec['accel_mps2']
    lines = [f'# {note}', f'# impact_speed_mps: {v0:.3f}', f'# test_mass_kg: {mass_kg:.1f}',
             '# accel_cfc: 60']
    cols = ['time_s', 'accel_g' if acq.accel_in_g else 'accel_mps2']
    data = [t, a / STANDARD_GRAVITY if acq.accel_in_g else a]
    fmt = ['{:.6f}', '{:.5f}' if acq.accel_in_g else '{:.4f}']
    if acq.with_crush:
        cols.append('deformation_m')
        data.append(np.maximum(crush_from_accel(t, a, v0), 0.0))
        fmt.append('{:.6f}')
    if acq.with_force:  # SAE X on the car: the wall pushes it rearwards, a negative force
        lines.append('# barrier_force_cfc: 60')  # stated as the accelerometer's class
        cols.append('barrier_force_N')
        data.append(-rec['force_N'])
        fmt.append('{:.1f}')
    lines.append(','.join(cols))
    for row in zip(*data):
        lines.append(','.join(f.format(v) for f, v in zip(fmt, row)))
    with open(path, 'w', encoding='utf-8') as f:
        f.write('\n'.join(lines) + '\n')


def with_metadata(src, dst, key: str, factor: float) -> None:
    """Copy the ACD CSV ``src`` to ``dst`` with its ``# key: value`` metadata times ``factor``.

    A user's small error in the stated impact speed or test mass (the stability checks).
    """
    with open(src, encoding='utf-8') as f:
        lines = f.read().splitlines()
    hits = [i for i, line in enumerate(lines) if line.startswith(f'# {key}:')]
    if not hits:
        raise ValueError(f'{src}: no "# {key}:" metadata line to change')
    for i in hits:
        lines[i] = f'# {key}: {float(lines[i].split(":", 1)[1]) * factor:.6f}'
    with open(dst, 'w', encoding='utf-8') as f:
        f.write('\n'.join(lines) + '\n')


# issue 10's stability check: (label, metadata key or None, factor, extra mkm arguments)
PERTURBATIONS = (('v0 +0.1 %', 'impact_speed_mps', 1.001, ()),
                 ('mass -0.1 %', 'test_mass_kg', 0.999, ()),
                 ('PSO seed 2', None, 1.0, ('--set', 'pso.seed=2')))


def perturbations(csv, folder):
    """Yield (label, tag, CSV, extra mkm arguments) of each of PERTURBATIONS of ``csv``.

    The v0 and mass variants are copies written into ``folder`` (``<stem>_<key>.csv``); the
    seed variant diagnoses ``csv`` itself with other arguments.
    """
    for label, key, factor, extra in PERTURBATIONS:
        path = csv
        if key is not None:
            path = Path(folder) / f'{Path(csv).stem}_{key}.csv'
            with_metadata(csv, path, key, factor)
        yield label, key or 'pso_seed', path, list(extra)
