"""Second load path: a parallel element that engages once a gap has closed."""
from __future__ import annotations

import numpy as np

from mkm_ros.model.extended import Effect, EffectParam
from mkm_ros.model.laws import compile_law


# each element behind the engine in the start chain, in multiples of a uniform chain element
# (20x a crumple element on a 7-mass chain, whose engine is its fourth mass); start only
CAGE_STIFFER = 10.0


def span_start(mass_names, n_masses: int) -> int:
    """First mass of the second load path.

    The engine where the chain names one (Kamal's engine reaching the barrier), else the body (a
    path across the whole chain).
    """
    for i, name in enumerate(mass_names):
        if 'engine' in name.lower() and i < n_masses - 1:
            return i
    return 0


def crumple_zone_chain(chain, uniform) -> np.ndarray | None:
    """Return the uniform chain with its compliance ahead of the engine (k and c).

    The crumple zone in front of the engine carries the series stiffness of the uniform chain,
    each element behind it (firewall, passenger cell) is CAGE_STIFFER uniform elements stiff
    (Kamal 1970: the engine travels to the barrier as the front crushes). None where the
    chain names no engine mass (``span_start`` 0): the uniform chain is then that chain.
    """
    a = span_start(chain.names, chain.m.size)
    if a == 0:
        return None
    e = chain.n_elements
    x = np.array(uniform, float)
    k_series = 1.0 / np.sum(1.0 / x[:e])
    x[:a] = CAGE_STIFFER * e * k_series
    x[a:e] = (e - a) * k_series
    return x


def load_path_force(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out,
                    mass_out):
    """Apply the second load path: a spring that engages after a gap.

    A spring k2 (N/m) between mass a and the front mass that engages once their approach
    D = x_a - x_N exceeds a gap g (m): F = k2·max(D - g, 0), compressive only, as a force pair
    on masses a and N (mass_out). state = [gap, k2 limited for the substep, a] per row.
    """
    n = x.shape[1]
    a = int(state[0, 2])
    f = state[:, 1] * np.maximum(x[:, a] - x[:, n - 1] - state[:, 0], 0.0)
    mass_out[:, a] -= f
    mass_out[:, n - 1] += f


def load_path_force_loop(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out,
                         mass_out):
    """Compute ``load_path_force`` row by row: its kernel (no temporaries, same bits)."""
    n = x.shape[1]
    for r in range(x.shape[0]):
        a = int(state[0, 2])
        f = state[r, 1] * np.maximum(x[r, a] - x[r, n - 1] - state[r, 0], 0.0)
        mass_out[r, a] -= f
        mass_out[r, n - 1] += f


class SecondLoadPathLaw:
    """``load_path_force`` as a law; params (P, 2) [g, k2]."""

    n_params = 2
    force = staticmethod(load_path_force)
    kernel = staticmethod(compile_law(load_path_force_loop))

    def __init__(self, ctx):
        self.ctx = ctx
        self.start = span_start(ctx.mass_names, ctx.masses_kg.size)

    def init_state(self, k, c, params):
        m = self.ctx.masses_kg
        red = m[self.start] * m[-1] / (m[self.start] + m[-1])
        k2 = params[:, 1:2]
        k2 = k2 / np.maximum(1.0, k2 * self.ctx.h_s ** 2 / red / 4.0)
        return np.hstack([params[:, :1], k2, np.full_like(k2, float(self.start))])


class SecondLoadPath(Effect):
    """A second load path from the engine to the front, engaging after a gap.

    Kamal's lumped-mass model (Kamal 1970, SAE 700414) gives the engine its own spring to
    the barrier, engaging once the structure in front of it has crushed; piecewise-linear
    gap springs in Munyazikwiye, Karimi, Robbersmyr 2017; Huang 2002 ch. 4 (engine and
    firewall stack-up).
    """

    name = 'second_load_path'
    meaning = ('second load path: a parallel element (the engine block reaching the barrier '
               'through the crushed front) that engages after a gap closes')
    reference = 'Kamal 1970 (SAE 700414); Munyazikwiye et al. 2017; Huang 2002 ch. 4'
    # bounds: the gap is between 1 cm and the 1 m of a crumple zone; the stiffness spans the
    # chain's own element range (10 kN/m to 100 MN/m)
    params = (EffectParam('gap_m', 'm', 0.01, 1.0, True, 1.0,
                          'approach of the engine (or body) to the front at which it engages'),
              EffectParam('stiffness_N_per_m', 'N/m', 1.0e4, 1.0e8, True, 1.0e4,
                          'stiffness of the second load path once engaged'))
    signal = 'crush_beyond_threshold'

    def probes(self, scales):
        # gaps across the crush the data reach; a stiffness that carries the mean crush force
        # over the last third of the crush
        crush = scales.get('crush_m') or 0.5
        k2 = 3.0 * (scales.get('mean_force_N') or 1e5) / crush
        return self.clip(np.array([[f * crush, k2] for f in (0.3, 0.5, 0.7)]))

    def start_chain(self, chain, uniform):
        """Return the uniform chain with its compliance ahead of the path's first mass.

        The crumple zone in front of the engine carries the series stiffness of the uniform
        chain, each element behind it (firewall, passenger cell) is CAGE_STIFFER uniform
        elements stiff (Kamal 1970: the engine travels to the barrier as the front crushes;
        the whole chain keeps 95 % of that series stiffness on a 7-mass chain). From the
        reference, whose compression may sit behind the engine, a gap across the crush is
        never reached and the path never engages. None where the path spans the whole chain
        (no engine mass): the uniform chain is then that chain.
        """
        return crumple_zone_chain(chain, uniform)

    def law(self, ctx):
        return SecondLoadPathLaw(ctx)
