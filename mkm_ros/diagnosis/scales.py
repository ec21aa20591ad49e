"""What the data tell the searches before they start: scales, start chains, record length.

``uniform_chain`` and ``anchor_chain`` are chains built from physics (the data's single-mass
equivalent stiffness, the bilinear anchor's fit) that every search starts from beside the
fitted reference; ``probe_scales`` the data's scales the effects take their probes from;
``too_short`` whether the record runs on long enough after the pulse to judge a residual.
"""
from __future__ import annotations

import numpy as np

MIN_CORRELATIONS = 3  # residual correlation lengths the record must run on after the pulse
PULSE_LEVEL = 0.10  # the pulse lasts while the smoothed |a| is above 10 % of its peak
# ...smoothed with its sign over 20 ms: a CFC 60 channel's noise (5 % of the peak in a noisy
# test) averages down over ~8 of its 2.5 ms correlation lengths, a 60-150 ms pulse does not
PULSE_SMOOTH_S = 0.020
UNIFORM_ZETA = 0.1  # damping ratio of the uniform chain start (structural damping)


def uniform_chain(problem) -> np.ndarray:
    """Return k and c of a uniform chain of the single-mass equivalent stiffness.

    k and c of a chain whose elements are alike and whose series stiffness is the data's
    single-mass equivalent k = m (v0 / C)² (C the dynamic crush), damped at UNIFORM_ZETA:
    a start from physics, independent of any fit. Clipped into the bounds.
    """
    tg = problem.target
    mass = problem.chain.total_mass_kg
    v0 = problem.v0_mps
    crush = float(np.max(tg.deformation_m[tg.mask])) if tg.deformation_m is not None else None
    if not crush or crush <= 0:
        vel = v0 + np.cumsum(tg.accel_mps2[tg.mask]) * problem.scenario.dt_s
        crush = float(np.max(np.cumsum(vel) * problem.scenario.dt_s))
    k_eq = mass * (v0 / max(crush, 1e-3)) ** 2
    c_eq = 2.0 * UNIFORM_ZETA * np.sqrt(k_eq * mass)
    e = problem.chain.n_elements
    x = np.concatenate([np.full(e, e * k_eq), np.full(e, e * c_eq)])
    return np.clip(x, problem.lower, problem.upper)


def too_short(problem, before) -> str | None:
    """Why the record is too short to judge, or None.

    It must run on for MIN_CORRELATIONS residual correlation lengths after the pulse (|a|
    smoothed over PULSE_SMOOTH_S above PULSE_LEVEL of its peak), so the unloading and the rebound
    are seen and the residual tests have samples.
    """
    tg = problem.target
    t, a = tg.t_s[tg.mask], tg.accel_mps2[tg.mask]
    dt = t[1] - t[0]
    w = min(max(1, int(round(PULSE_SMOOTH_S / dt))), t.size)
    box = np.ones(w)  # a moving mean over the samples there are (no zeros past the ends)
    count = np.convolve(np.ones_like(a), box, mode='same')
    smooth = np.abs(np.convolve(a, box, mode='same') / count)
    pulse_end = float(t[np.flatnonzero(smooth >= PULSE_LEVEL * smooth.max())[-1]])
    after = float(t[-1]) - pulse_end
    need = MIN_CORRELATIONS * before.correlation_s
    if after >= need:
        return None
    return (f'{problem.acd.source}: too short to judge: the record ends {1e3 * after:.0f} ms '
            f'after the pulse (which ends at {1e3 * pulse_end:.0f} ms); it needs '
            f'{MIN_CORRELATIONS} residual correlation lengths ({1e3 * need:.0f} ms)')


def probe_scales(problem, reference, before) -> dict:
    """Scales of the data and the reference from which the effects take their probes."""
    comp = reference.response.compression_m()[0]
    k = reference.x[:problem.chain.n_elements]
    tg = problem.target
    a = tg.accel_mps2[tg.mask]
    t = tg.t_s[tg.mask]
    peak = float(np.max(np.abs(a)))
    pulse = reference.metrics.get('pulse') or {}
    rest = pulse.get('restitution', {}) if isinstance(pulse, dict) else {}
    crush = pulse.get('dynamic_crush_m', {}) if isinstance(pulse, dict) else {}
    crush_m = crush.get('data') if isinstance(crush, dict) else None
    mass = problem.chain.total_mass_kg
    return {'max_compression_m': float(comp.max()),
            'max_spring_force_N': float(np.abs(comp * k[None, :]).max()),
            'restitution': rest.get('data') if isinstance(rest, dict) else None,
            'onset_s': float(t[np.flatnonzero(np.abs(a) >= 0.1 * peak)[0]]),
            'crush_m': crush_m,
            'mean_force_N': mass * problem.v0_mps ** 2 / (2.0 * crush_m) if crush_m else None,
            'dominant_hz': before.dominant_hz, 'peak_accel_mps2': peak,
            'body_mass_kg': float(problem.chain.m[0])}


def anchor_chain(problem, anchor: dict | None) -> np.ndarray | None:
    """Return k and c of a uniform chain with the anchor's stiffness and damping.

    k and c of a uniform chain whose series stiffness and damping are the anchor's (the
    single-mass bilinear fit), clipped into the bounds; None without an anchor.
    """
    if not anchor:
        return None
    e = problem.chain.n_elements
    k, c = anchor['parameters']['k_N_per_m'], anchor['parameters']['c_Ns_per_m']
    x = np.concatenate([np.full(e, e * k), np.full(e, e * c)])
    return np.clip(x, problem.lower, problem.upper)
