"""Crush-force shape: progressive stiffness (bottoming out) and a crush-force plateau."""
from __future__ import annotations

import numpy as np

from mkm_ros.diagnosis.effects.load_path import crumple_zone_chain
from mkm_ros.model.extended import Effect, EffectParam
from mkm_ros.model.laws import compile_law


def progressive_force(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out,
                      mass_out):
    """Bottoming out.

    Beyond an onset compression d0 (m, one for all elements) an element carries b·k·d0·((delta -
    d0)/d0)^n more, elastically: a stiffness step (n = 1) or a hardening power law (n > 1). state =
    [d0 (1), n (1), b·k limited for the substep (E)].
    """
    d0 = state[:, :1]
    over = np.maximum(delta - d0, 0.0) / d0
    element_out += state[:, 2:] * d0 * over ** state[:, 1:2]


def plateau_force(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out, mass_out):
    """Rails folding at a nearly constant force, beside an elastic structure.

    A folding part of stiffness (1 - h)·k in parallel with an elastic part h·k. The element is
    elastic with k up to the plateau force F (N, one value for every element, as for elements in
    series); beyond it the folding part crushes at a constant force and the element at the
    tangent stiffness h·k (h = 0: a flat plateau), the folds' permanent set dp growing as
    dp = delta - F/k. Unloading, the folding part springs back with (1 - h)·k until its force is
    gone at delta = dp; a folded rail carries no tension, so below dp only the elastic part h·k
    is left (the fold's force drops out and the elastic remainder gives back its energy), also
    stretched beyond its length by up to dp (further, the folds are pulled straight and the
    whole k returns). An element that never folded (dp = 0) is the linear k in tension too, so
    the law with F out of reach is the linear chain, and the force is continuous in F. state =
    [dp (E), F/k (E), h (1)]; the law cancels part of k: stable without a limit.
    """
    e = delta.shape[1]
    dp = np.maximum(state[:, :e], delta - state[:, e:2 * e])
    state[:, :e] = dp
    element_out -= (1.0 - state[:, 2 * e:]) * k * np.minimum(np.maximum(delta, -dp), dp)


def progressive_force_loop(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out,
                           mass_out):
    """Compute ``progressive_force`` element by element: its kernel (no temporaries, same bits)."""
    for r in range(delta.shape[0]):
        d0 = state[r, 0]
        for i in range(delta.shape[1]):
            over = np.maximum(delta[r, i] - d0, 0.0) / d0
            element_out[r, i] += state[r, 2 + i] * d0 * np.power(over, state[r, 1])


def plateau_force_loop(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out,
                       mass_out):
    """Compute ``plateau_force`` element by element: its kernel (no temporaries, same bits)."""
    e = delta.shape[1]
    for r in range(delta.shape[0]):
        soft = 1.0 - state[r, 2 * e]
        for i in range(e):
            d = delta[r, i]
            dp = np.maximum(state[r, i], d - state[r, e + i])
            state[r, i] = dp
            element_out[r, i] -= soft * k[r, i] * np.minimum(np.maximum(d, -dp), dp)


class ProgressiveStiffnessLaw:
    """``progressive_force`` as a law; params (P, 3) [d0, b, n]."""

    n_params = 3
    force = staticmethod(progressive_force)
    kernel = staticmethod(compile_law(progressive_force_loop))

    def __init__(self, ctx):
        self.ctx = ctx

    def init_state(self, k, c, params):
        bk = params[:, 1:2] * k
        bk = bk / np.maximum(1.0, self.ctx.stiffness(kx=params[:, 2:3] * bk))
        return np.hstack([params[:, :1], params[:, 2:3], bk])


class CrushForcePlateauLaw:
    """``plateau_force`` as a law; params (P, 2) [F, h]."""

    n_params = 2
    force = staticmethod(plateau_force)
    kernel = staticmethod(compile_law(plateau_force_loop))

    def __init__(self, ctx):
        self.ctx = ctx

    def init_state(self, k, c, params):
        return np.hstack([np.zeros_like(k), params[:, :1] / k, params[:, 1:2]])


class ProgressiveStiffness(Effect):
    """Progressive stiffness: elements stiffen beyond an onset compression.

    Piecewise-linear stiffening beyond a crush threshold (Munyazikwiye, Karimi, Robbersmyr
    2017, "A mathematical model for vehicle-occupant frontal crash using genetic algorithm";
    Huang 2002 ch. 4: the engine reaching the firewall, bottoming out).
    """

    name = 'progressive_stiffness'
    meaning = ('progressive stiffness (bottoming out): an element stiffens beyond an onset '
               'compression, e.g. when the engine reaches the firewall')
    reference = 'Munyazikwiye et al. 2017; Huang 2002 ch. 4'
    # bounds: onset from a few mm to the 1 m of a crumple zone; extra stiffness from 1 % to
    # 100x the element's own (a rigid block behind the structure); exponent 1 (a stiffness
    # step, a gap closing) to 4 (a steep power-law hardening)
    params = (EffectParam('onset_m', 'm', 0.005, 1.0, True, 1.0,
                          'compression of an element beyond which it stiffens'),
              EffectParam('stiffening', '1', 0.01, 100.0, True, 0.01,
                          'extra force at twice the onset, as a multiple of k x onset'),
              EffectParam('exponent', '1', 1.0, 4.0, True, 1.0,
                          'power of the extra force in the compression beyond the onset'))
    signal = 'crush_beyond_threshold'

    def probes(self, scales):
        # onsets across the compression the reference reaches, with the stiffness doubled
        dmax = scales['max_compression_m']
        return self.clip(np.array([[0.4 * dmax, 1.0, 1.0], [0.6 * dmax, 1.0, 1.0],
                                   [0.8 * dmax, 1.0, 1.0], [0.5 * dmax, 1.0, 2.0]]))

    def start_chain(self, chain, uniform):
        """Return the chain whose compression sits in the crumple zone ahead of the engine.

        Bottoming out (Huang 2002 ch. 4) stiffens the front as the engine reaches the
        firewall: from a reference whose compression sits elsewhere (dampers on their bound),
        no onset is reached where the data stiffen (``load_path.crumple_zone_chain``, the
        second load path's chain: both effects start from the same front).
        """
        return crumple_zone_chain(chain, uniform)

    def law(self, ctx):
        return ProgressiveStiffnessLaw(ctx)


class CrushForcePlateau(Effect):
    """A crush-force plateau: elements fold at a nearly constant force.

    A folding part in parallel with an elastic part (``plateau_force``): axial folding of
    thin-walled rails at a nearly constant mean crush force (Huang 2002 ch. 4; Pawlus et al.
    2010) beside the structure that stays elastic; a flat plateau at h = 0, a folding force plus
    a stiffness above it at h > 0; a folded rail carries no tension.
    """

    name = 'crush_force_plateau'
    meaning = ('crush force plateau: structure folding at a roughly constant force while an '
               'element is being crushed, beside an elastic share h of its stiffness')
    reference = 'Huang 2002 ch. 4; Pawlus, Karimi, Robbersmyr 2010'
    # bounds: 10 kN (a light bracket folds) to 10 MN (ten times any car's barrier force peak);
    # hardening 0 (a flat plateau) to 0.9 (nearly elastic)
    params = (EffectParam('plateau_force_N', 'N', 1.0e4, 1.0e7, True, 1.0e7,
                          'spring force at which an element folds and keeps crushing'),
              EffectParam('hardening', '1', 0.0, 0.9, False, 0.0,
                          'stiffness while folding, as a share of the element k'))
    signal = 'loading'

    def probes(self, scales):
        # the data's mean crush force m v0² / 2C is what a folding structure must carry: flat
        # plateaus about it, and folds at half of it beside an elastic part of a third and of
        # two thirds of k (the middle and the upper part of the hardening range)
        mean = scales.get('mean_force_N') or scales['max_spring_force_N']
        return self.clip(np.array([[0.5 * mean, 0.0], [1.0 * mean, 0.0], [0.5 * mean, 0.3],
                                   [0.5 * mean, 0.6]]))

    def law(self, ctx):
        return CrushForcePlateauLaw(ctx)
