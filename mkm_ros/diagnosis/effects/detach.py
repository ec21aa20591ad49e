"""Detaching mass: part of the body mass separates once its mounts carry a force."""
from __future__ import annotations

import numpy as np

from mkm_ros.model.extended import Effect, EffectParam
from mkm_ros.model.laws import compile_law


def detach_force(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out, mass_out):
    """Apply the detaching mass: a share mu of m1 hangs on mounts of strength Fd (N).

    While attached it decelerates with the body, so the mounts carry mu·f1 (f1 the linear force of
    the first element on the body); once that exceeds Fd they break, for good, and the body carries
    on as (1 - mu)·m1: its acceleration -f1/((1 - mu)·m1) is the chain's -f1/m1 plus an extra force
    -g = -f1·mu/(1 - mu) on m1 (mass_out). state = [broken (0/1), gain mu/(1 - mu) limited for the
    substep, f1 at which the mounts break (N)] per row.
    """
    f1 = k[:, 0] * delta[:, 0] + c[:, 0] * ddelta[:, 0]
    state[:, 0] = np.where(f1 > state[:, 2], 1.0, state[:, 0])
    mass_out[:, 0] -= np.where(state[:, 0] > 0.0, state[:, 1] * f1, 0.0)


def detach_force_loop(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out,
                      mass_out):
    """Compute ``detach_force`` row by row: its kernel (no temporaries, same bits)."""
    for r in range(x.shape[0]):
        f1 = k[r, 0] * delta[r, 0] + c[r, 0] * ddelta[r, 0]
        if f1 > state[r, 2]:
            state[r, 0] = 1.0
        mass_out[r, 0] -= state[r, 1] * f1 if state[r, 0] > 0.0 else 0.0


class DetachingMassLaw:
    """``detach_force`` as a law; params (P, 2) [mu, Fd]."""

    n_params = 2
    force = staticmethod(detach_force)
    kernel = staticmethod(compile_law(detach_force_loop))

    def __init__(self, ctx):
        self.ctx = ctx

    def init_state(self, k, c, params):
        mu = params[:, :1]
        gain = mu / (1.0 - mu)
        m1 = self.ctx.masses_kg[0]
        stiff = (gain * k[:, :1] * self.ctx.h_s ** 2 + gain * c[:, :1] * self.ctx.h_s) / m1 / 4.0
        return np.hstack([np.zeros_like(mu), gain / np.maximum(1.0, stiff), params[:, 1:2] / mu])


class DetachingMass(Effect):
    """A mass that separates from the structure during the crash.

    Engine or battery mounts that shear (Huang 2002 ch. 5, engine mount separation; Kamal 1970's
    lumped masses on breakable mounts). The body then decelerates as a lighter mass.
    """

    name = 'detaching_mass'
    meaning = ('detaching mass: part of the body mass (engine, battery, cargo) tears off its '
               'mounts at a force and no longer loads the body')
    reference = 'Huang 2002 ch. 5; Kamal 1970 (SAE 700414)'
    # bounds: 1-50 % of the body mass (a battery to an engine with its subframe); mounts of
    # 1 kN to 1 MN (a bracket to a subframe's bolts)
    params = (EffectParam('mass_fraction', '1', 0.01, 0.5, True, 0.01,
                          'share of the body mass that detaches'),
              EffectParam('detach_force_N', 'N', 1.0e3, 1.0e6, True, 1.0e6,
                          'force on its mounts at which the mass tears off'))
    signal = 'loading'

    def probes(self, scales):
        # mounts that break at a third or two thirds of the force the detaching share of the
        # body feels at the measured peak
        m1 = scales.get('body_mass_kg') or 1000.0
        peak = scales.get('peak_accel_mps2') or 300.0
        rows = [[mu, f * mu * m1 * peak] for mu in (0.1, 0.25) for f in (0.33, 0.67)]
        return self.clip(np.array(rows))

    def law(self, ctx):
        return DetachingMassLaw(ctx)
