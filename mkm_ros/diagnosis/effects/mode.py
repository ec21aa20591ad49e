"""Structural mode: the accelerometer's structure rings on the body at 15-40 Hz."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from mkm_ros.diagnosis.residual import DOMINANT_BAND
from mkm_ros.model import jit
from mkm_ros.model.jit import njit
from mkm_ros.model.extended import Effect, EffectParam
from mkm_ros.model.simulate import SimResult


def oscillator_response(accel: np.ndarray, dt_s: float, freq_hz, zeta) -> np.ndarray:
    """Return the acceleration of a base-excited oscillator on the body.

    Absolute acceleration (P, T) of a light mass on a spring and damper (natural frequency
    freq_hz, damping ratio zeta, (P,) each) whose base moves with ``accel`` (P, T), m/s², from
    rest at t = 0: H(s) = (2ζωs + ω²) / (s² + 2ζωs + ω²), discretised by the bilinear
    transform prewarped at ω (exact at the resonance). Hand-written because every set has its
    own coefficients and one recursion over time serves the whole batch.
    """
    w = 2.0 * np.pi * np.asarray(freq_hz, float).reshape(-1, 1)
    z = np.asarray(zeta, float).reshape(-1, 1)
    kk = w / np.tan(w * dt_s / 2.0)
    b1, b0 = 2.0 * z * w, w ** 2
    d0 = kk ** 2 + b1 * kk + b0
    n = ((b1 * kk + b0) / d0, 2.0 * b0 / d0, (b0 - b1 * kk) / d0)
    d = ((2.0 * b0 - 2.0 * kk ** 2) / d0, (kk ** 2 - b1 * kk + b0) / d0)
    x = np.asarray(accel, float)
    y = np.zeros_like(x)
    coef = [np.ascontiguousarray(np.broadcast_to(q, (x.shape[0], 1))[:, 0]) for q in n + d]
    if jit.compiled():
        _recursion(np.ascontiguousarray(x), *coef, y)
        return y
    x1 = x2 = y1 = y2 = np.zeros(x.shape[0])
    for i in range(x.shape[1]):
        xi = x[:, i]
        yi = (coef[0] * xi + coef[1] * x1 + coef[2] * x2 - coef[3] * y1 - coef[4] * y2)
        y[:, i] = yi
        x2, x1, y2, y1 = x1, xi, y1, yi
    return y


@njit
def _recursion(x, n0, n1, n2, d0, d1, y):
    """Run the recursion of ``oscillator_response`` set by set (its NumPy loop's arithmetic)."""
    for r in range(x.shape[0]):
        x1 = x2 = y1 = y2 = 0.0
        for i in range(x.shape[1]):
            xi = x[r, i]
            yi = n0[r] * xi + n1[r] * x1 + n2[r] * x2 - d0[r] * y1 - d1[r] * y2
            y[r, i] = yi
            x2, x1, y2, y1 = x1, xi, y1, yi


class StructuralMode(Effect):
    """A structural mode: the accelerometer on a sprung substructure of the body.

    A body-mounted mass on a spring (the substructure the accelerometer sits on: floor pan,
    seat crossmember), driven by the body's motion; a share of the measured signal rings at the
    mode's frequency. Lumped-mass practice: Kamal 1970 ("Analysis and simulation of vehicle to
    barrier impact", SAE 700414) adds body-mounted masses on springs; Huang 2002 ch. 2 and 5 on
    the 20-30 Hz folding and ringing of measured pulses. The sensor structure is light against
    the body, so it does not act back on the chain.
    """

    name = 'structural_mode'
    meaning = ('structural mode: the accelerometer sits on body structure that rings on a '
               'spring at 15-40 Hz, so part of the measured pulse oscillates')
    reference = 'Kamal 1970 (SAE 700414); Huang 2002 ch. 2, 5'
    # bounds: frequency 15-40 Hz (body and floor modes of cars; the 1 ms grid resolves them
    # with 25 samples per period or more); damping ratio 2-70 % (welded steel to a mode that
    # barely rings); participation 0 (off) to 1 (the sensor reads the substructure alone)
    params = (EffectParam('frequency_hz', 'Hz', 15.0, 40.0, False, 25.0,
                          'natural frequency of the body-mounted mass on its spring'),
              EffectParam('damping_ratio', '1', 0.02, 0.7, True, 0.2,
                          'damping ratio of the mode'),
              EffectParam('participation', '1', 0.0, 1.0, False, 0.0,
                          'share of the measured acceleration that is the ringing structure'))
    signal = 'pulse_derivative'
    kind = 'transform'

    def signature(self, values, before) -> str | None:
        """Say why the residual before the mode shows no mode at its frequency, or None.

        A mode rings at its frequency: the residual it explains peaks there (within the
        residual analysis' DOMINANT_BAND). A mode fitted elsewhere reshapes the pulse like a
        filter; the data show no mode.
        """
        f, dom = float(values[0]), float(before.dominant_hz or 0.0)
        if abs(dom - f) <= DOMINANT_BAND * f:
            return None
        return (f'structural_mode at {f:.1f} Hz: the residual before it peaks at {dom:.1f} Hz, '
                f'not within {100 * DOMINANT_BAND:.0f} %: no mode rings in it')

    def probes(self, scales):
        # the residual's dominant frequency when it lies in the band, else the band's centre
        f = scales.get('dominant_hz') or 25.0
        f = float(np.clip(f, 15.0, 40.0))
        return self.clip(np.array([[f, 0.1, 0.5], [f, 0.3, 0.5], [25.0, 0.1, 0.5]]))

    def transform(self, sim: SimResult, params: np.ndarray) -> SimResult:
        params = np.atleast_2d(np.asarray(params, float))
        body = sim.a[..., 0]
        ring = oscillator_response(body, sim.t_s[1] - sim.t_s[0], params[:, 0], params[:, 1])
        mu = params[:, 2:3]
        a = sim.a.copy()
        a[..., 0] = (1.0 - mu) * body + mu * ring
        return replace(sim, a=a)
