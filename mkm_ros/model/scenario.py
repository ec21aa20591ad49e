"""What the chain is subjected to (force or barrier) and the output grid: ``Scenario``.

Scenarios
- ``force``: the chain starts at rest and a force of magnitude F (default a 50 kN step) pushes the
  front mass rearwards (F_front = -F); a force history may be given instead.
- ``barrier``: every mass moves at v0 towards a rigid barrier at the front mass. At t = 0 the front
  mass is stopped (inelastic impact) and held while the chain pushes on it; the contact cannot
  pull, so the front mass leaves the barrier when the force of the last element on it would
  become tensile, and is stopped again if it comes back.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mkm_ros.errors import InputError

SCENARIOS = ('force', 'barrier')


@dataclass(frozen=True)
class Scenario:
    """What the chain is subjected to, and the output grid.

    kind: 'force' or 'barrier'. duration_s: simulated time, s. dt_s: output step, s.
    v0_mps: barrier impact speed, m/s (> 0). force_N: force-scenario magnitude, N, pushing the
    front mass rearwards; force_time_s/force_values_N optionally give a force history instead
    (linear interpolation, held at the last value). substeps: internal steps per output step.
    """

    kind: str = 'barrier'
    duration_s: float = 0.3
    dt_s: float = 1.0e-3
    v0_mps: float = 15.0
    force_N: float = 50.0e3
    force_time_s: tuple[float, ...] | None = None
    force_values_N: tuple[float, ...] | None = None
    substeps: int = 1

    def __post_init__(self):
        if self.kind not in SCENARIOS:
            raise InputError(f"scenario.kind: must be 'force' or 'barrier' (got '{self.kind}')")
        for name in ('duration_s', 'dt_s'):
            val = getattr(self, name)
            if not np.isfinite(val) or val <= 0:
                raise InputError(f'scenario.{name}: must be > 0 (got {val})')
        if self.duration_s < 2 * self.dt_s:
            raise InputError(f'scenario.duration_s: must cover at least two steps of '
                             f'dt_s={self.dt_s}')
        if self.kind == 'barrier' and (not np.isfinite(self.v0_mps) or self.v0_mps <= 0):
            raise InputError(f'scenario.v0_mps: impact speed must be > 0 (got {self.v0_mps})')
        if not np.isfinite(self.force_N):
            raise InputError(f'scenario.force_N: must be finite (got {self.force_N})')
        if (self.force_time_s is None) != (self.force_values_N is None):
            raise InputError('scenario.force_time_s: give force_time_s and force_values_N '
                             'together')
        if self.force_time_s is not None:
            ft = np.asarray(self.force_time_s, float)
            if ft.size < 2 or ft.size != len(self.force_values_N) or np.any(np.diff(ft) <= 0):
                raise InputError('scenario.force_time_s: need >= 2 strictly increasing times, '
                                 'one per force value')
        if int(self.substeps) < 1:
            raise InputError(f'scenario.substeps: must be >= 1 (got {self.substeps})')

    @property
    def n_samples(self) -> int:
        return int(round(self.duration_s / self.dt_s)) + 1

    @property
    def t_s(self) -> np.ndarray:
        return np.arange(self.n_samples) * self.dt_s

    @property
    def has_history(self) -> bool:
        return self.force_time_s is not None

    def front_force(self, t_s: np.ndarray) -> np.ndarray:
        """External force on the front mass along SAE X, N (negative = rearwards)."""
        if self.kind == 'barrier':
            return np.zeros_like(t_s)
        if self.has_history:
            return -np.interp(t_s, self.force_time_s, self.force_values_N)
        return np.full_like(t_s, -self.force_N)
