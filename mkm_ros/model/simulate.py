"""Batch simulation of a Kelvin chain: many (k, c) sets in one call, the model's front door.

``simulate`` picks the path: the exact linear path (``exact``) for the plain chain in a force
step or barrier scenario, the stepping integrator (``stepping``) when element laws are added or
the force has a history. Both work on the same equations (``linalg``), scenarios (``scenario``)
and results (``result``); the compiled kernels and their NumPy twins are chosen by ``jit``.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from mkm_ros.errors import InputError
from mkm_ros.model.chain import Chain
from mkm_ros.model.exact import simulate_exact
from mkm_ros.model.laws import ElementLaw, LegacyLaw, compile_law
from mkm_ros.model.linalg import as_batch, checked_batch, expm_batch
from mkm_ros.model.result import BodyResponse, SimResult, crush_m
from mkm_ros.model.scenario import SCENARIOS, Scenario
from mkm_ros.model.stepping import simulate_stepping

__all__ = ['SCENARIOS', 'BodyResponse', 'ElementLaw', 'LegacyLaw', 'Scenario', 'SimResult',
           'as_batch',
           'compile_law', 'crush_m', 'expm_batch', 'simulate', 'simulate_stepping']


def simulate(chain: Chain, k, c, scenario: Scenario, *, laws: Sequence[ElementLaw] = (),
             law_params: Sequence[np.ndarray] = (), outputs: str = 'all',
             engine: int | None = None):
    """Simulate P parameter sets of ``chain`` in ``scenario``.

    k: stiffness, N/m, (P, E) or (E,); c: damping, N·s/m, same shape. ``laws`` adds extra element
    force laws (``mkm_ros.model.laws``), each with parameters of shape (P, n_params) in
    ``law_params``. Invalid sets (k <= 0, c < 0, non-finite) and sets whose integration blew up
    come back with ``stable`` False and zero responses. outputs: 'all' returns a SimResult;
    'body' a BodyResponse (body acceleration, crush and total force only: what an objective
    reads, several times cheaper to write out on the exact path); ``engine`` (0-based) adds
    that mass' acceleration to it.
    """
    if len(law_params) != len(laws):
        raise InputError(f'law_params: {len(law_params)} parameter arrays for {len(laws)} laws')
    if outputs not in ('all', 'body'):
        raise InputError(f"outputs: 'all' or 'body' (got '{outputs}')")
    if engine is not None and not (outputs == 'body' and 0 <= engine < chain.n_masses):
        raise InputError(f'engine: a mass index 0..{chain.n_masses - 1} of the body outputs '
                         f"(got {engine} with outputs='{outputs}')")
    if laws or scenario.has_history:
        res = simulate_stepping(chain, k, c, scenario, laws, law_params)
        return res if outputs == 'all' else res.body(engine)
    k, c, valid = checked_batch(k, c, chain.n_elements)
    res = simulate_exact(chain, k, c, scenario, outputs, engine)
    res.stable &= valid
    bad = ~res.stable
    if bad.any():
        if outputs == 'all':
            arrays = (res.x, res.v, res.a)
        else:
            arrays = (res.body_accel_mps2, res.deformation_m, res.total_force_N,
                      res.engine_accel_mps2)
        for arr in arrays:
            if arr is not None:
                arr[bad] = 0.0
    return res
