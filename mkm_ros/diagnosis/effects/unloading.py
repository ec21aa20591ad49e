"""Plastic unloading: elements unload along a steeper stiffness and carry no tension."""
from __future__ import annotations

import numpy as np

from mkm_ros.model.extended import Effect, EffectParam
from mkm_ros.model.laws import compile_law


def plastic_force(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out, mass_out):
    """Elasto-plastic spring.

    Load along k·delta, track the largest compression dmax, unload and reload along ku = r·k from
    (dmax, k·dmax); no tension: while the spring part is not compressive the element carries no
    force (an open gap), and the element never pulls. state = [dmax (E), ku (E), limit (E)]: only
    the added unloading stiffness needs the stability limit (cancelling k and c is stable in the
    exponential integrator).
    """
    e = delta.shape[1]
    dmax = np.maximum(state[:, :e], delta)
    state[:, :e] = dmax
    spring = k * dmax - state[:, e:2 * e] * (dmax - delta)  # = k·delta while loading
    damper = c * ddelta
    total = np.where(spring > 0.0, np.maximum(spring + damper, 0.0), 0.0)
    soft = np.where((total > 0.0) & (delta < dmax), state[:, 2 * e:], 1.0)
    element_out += (total - k * delta - damper) / soft


def plastic_force_loop(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out,
                       mass_out):
    """Compute ``plastic_force`` element by element: its kernel (no temporaries, same bits)."""
    e = delta.shape[1]
    for r in range(delta.shape[0]):
        for i in range(e):
            d = delta[r, i]
            dmax = np.maximum(state[r, i], d)
            state[r, i] = dmax
            spring = k[r, i] * dmax - state[r, e + i] * (dmax - d)
            damper = c[r, i] * ddelta[r, i]
            total = np.maximum(spring + damper, 0.0) if spring > 0.0 else 0.0
            soft = state[r, 2 * e + i] if total > 0.0 and d < dmax else 1.0
            element_out[r, i] += (total - k[r, i] * d - damper) / soft


class PlasticUnloadingLaw:
    """``plastic_force`` as a law; params (P, 1) r = ku / k."""

    n_params = 1
    force = staticmethod(plastic_force)
    kernel = staticmethod(compile_law(plastic_force_loop))

    def __init__(self, ctx):
        self.ctx = ctx

    def init_state(self, k, c, params):
        r = params[:, :1]
        limit = np.maximum(1.0, self.ctx.stiffness(kx=(r - 1.0) * k))
        return np.hstack([np.zeros_like(k), r * k, limit])


class PlasticUnloading(Effect):
    """Plastic unloading: elements unload along a steeper line, no tension.

    Elasto-plastic unloading (Pawlus, Karimi, Robbersmyr 2010, "Development of lumped-
    parameter mathematical models for a vehicle localized impact"; Huang, "Vehicle Crash
    Mechanics" 2002, ch. 3 on restitution): a single mass on such a spring rebounds with
    e = sqrt(k/ku) and keeps a permanent crush C(1 - e²).
    """

    name = 'plastic_unloading'
    meaning = ('elasto-plastic unloading: elements unload along a steeper stiffness and carry no '
               'tension, so the crush stays and the car rebounds little')
    reference = 'Pawlus, Karimi, Robbersmyr 2010; Huang 2002 ch. 3'
    # bounds: ku/k = 1 is elastic unloading; 400 is a restitution e = 0.05, below any vehicle
    # test (real cars rebound with e of 0 to 0.3)
    params = (EffectParam('unload_ratio', '1', 1.0, 400.0, True, 1.0,
                          'unloading stiffness ku / loading stiffness k of every element; one '
                          'mass rebounds with e = sqrt(k/ku) and keeps a crush C(1 - e²)'),)
    signal = 'unloading'

    def probes(self, scales):
        # the data's own restitution e gives the single-mass ratio 1/e²; a factor 4 either
        # way covers a chain whose elements unload unevenly
        e = float(np.clip(scales.get('restitution') or 0.3, 0.05, 0.95))
        return self.clip(np.array([[0.25 / e ** 2], [1.0 / e ** 2], [4.0 / e ** 2]]))

    def law(self, ctx):
        return PlasticUnloadingLaw(ctx)
