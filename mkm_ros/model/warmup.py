"""Compile and cache the model's kernels once (``python -m mkm_ros.model.warmup``).

numba caches compiled code on disk beside the sources; ``scripts/setup.sh`` runs this so the
first simulation on a machine does not pay the compilation (tens of seconds). Prints what it
compiled and how long it took.
"""
from __future__ import annotations

import time

import numpy as np

from mkm_ros.model import jit
from mkm_ros.model.chain import mkm7
from mkm_ros.model.laws import compile_law
from mkm_ros.model.scenario import Scenario
from mkm_ros.model.simulate import simulate, simulate_stepping


def _quiet_force(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out, mass_out):
    """Add no force: a law to compile the stepping loop with laws."""


class _QuietLaw:
    n_params = 0
    force = staticmethod(_quiet_force)
    kernel = staticmethod(compile_law(_quiet_force))

    def init_state(self, k, c, params):
        return np.zeros((k.shape[0], 0))


def main() -> None:
    if not jit.compiled():
        print('mkm_ros.model.warmup: numba not in use, nothing to compile')
        return
    t0 = time.perf_counter()
    chain = mkm7()
    k, c = np.full(6, 1e5), np.full(6, 1e4)
    for kind in ('force', 'barrier'):
        sc = Scenario(kind=kind, duration_s=0.01)
        simulate(chain, k, c, sc)
        simulate(chain, k, c, sc, outputs='body')
        simulate_stepping(chain, k, c, Scenario(kind=kind, duration_s=0.01, substeps=2),
                          [_QuietLaw()], [np.zeros((1, 0))])
    simulate(chain, k, c, Scenario(kind='force', duration_s=0.01, force_time_s=(0.0, 1.0),
                                   force_values_N=(1.0, 1.0)))
    print(f'mkm_ros.model.warmup: kernels compiled and cached in {time.perf_counter() - t0:.1f} s')


if __name__ == '__main__':
    main()
