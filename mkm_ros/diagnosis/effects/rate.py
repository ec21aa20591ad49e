"""Rate-dependent damping: the damping force grows faster than linearly with crush rate."""
from __future__ import annotations

import numpy as np

from mkm_ros.model.extended import Effect, EffectParam
from mkm_ros.model.laws import compile_law


def rate_force(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out, mass_out):
    """Strain-rate hardening.

    The damping force c·ddelta grows to c·ddelta·(1 + g·(|ddelta|/v0)^n), n < 1 the Cowper-Symonds
    form (1/q), n = 1 quadratic damping. state = [g·c (E), substep limit of its damping (E), 1/v0
    (1), n (1)].
    """
    e = delta.shape[1]
    gain = (np.abs(ddelta) * state[:, 2 * e:2 * e + 1]) ** state[:, 2 * e + 1:]
    element_out += state[:, :e] * ddelta * gain / np.maximum(1.0, state[:, e:2 * e] * gain)


def rate_force_loop(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out, mass_out):
    """Compute ``rate_force`` element by element: its kernel (no temporaries, same bits)."""
    e = delta.shape[1]
    for r in range(delta.shape[0]):
        for i in range(e):
            dd = ddelta[r, i]
            gain = np.power(np.abs(dd) * state[r, 2 * e], state[r, 2 * e + 1])
            element_out[r, i] += state[r, i] * dd * gain / np.maximum(1.0, state[r, e + i] * gain)


class RateDependentDampingLaw:
    """``rate_force`` as a law; params (P, 2) [g, n]."""

    n_params = 2
    force = staticmethod(rate_force)
    kernel = staticmethod(compile_law(rate_force_loop))

    def __init__(self, ctx):
        self.ctx = ctx

    def init_state(self, k, c, params):
        gc = params[:, :1] * c
        n = params[:, 1:2]
        return np.hstack([gc, self.ctx.stiffness(cx=(1.0 + n) * gc),
                          np.full_like(n, 1.0 / self.ctx.v0_mps), n])


class RateDependentDamping(Effect):
    """Rate-dependent damping: the damper force grows with the crush rate.

    Quadratic (velocity-squared) damping of crushing structure, the lumped form of strain-
    rate hardening (Cowper-Symonds in Huang 2002 ch. 4; Pawlus et al. 2010 on damping laws).
    """

    name = 'rate_dependent_damping'
    meaning = ('rate-dependent damping (strain-rate effect): the damping force grows faster '
               'than linearly with the crush rate')
    reference = 'Huang 2002 ch. 4 (Cowper-Symonds); Pawlus, Karimi, Robbersmyr 2010'
    # bounds: at a crush rate of v0 the damping grows by 1 % to 10x; the exponent spans
    # Cowper-Symonds' 1/q of steels (q 4-10: 0.1-0.25) to quadratic damping (1) and beyond
    params = (EffectParam('rate_gain', '1', 0.01, 10.0, True, 0.01,
                          'extra damping at a crush rate of v0, as a multiple of c: '
                          'damping force c·rate·(1 + g·(|rate|/v0)^n)'),
              EffectParam('rate_exponent', '1', 0.1, 2.0, True, 1.0,
                          'exponent n of the rate dependence'))
    signal = 'rate_squared'

    def probes(self, scales):
        g = self.grid(0, 3)  # a neutral grid over the bounds, quadratic and Cowper-Symonds
        return np.array([[g[0], 1.0], [g[1], 1.0], [g[2], 1.0], [g[1], 0.25]])

    def law(self, ctx):
        return RateDependentDampingLaw(ctx)
