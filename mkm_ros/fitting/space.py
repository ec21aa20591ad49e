"""The search space of every optimiser in fitting/: a box with log10 dimensions.

Stiffnesses and damping coefficients span decades, so the PSO and the least-squares polish both
search z = log10(x) for the dimensions flagged ``log`` and z = x for the others; the objective
always sees x in the original space (SI for the crash model). This is the one place that maps
between the two, for the PSO (``fitting.pso``), the polish (``fitting.polish``), the
identifiability analysis (``fitting.identify``) and the diagnosis' extended models.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ON_BOUND_FRACTION = 1e-3  # within 0.1 % of the search range from a bound is "on the bound"


@dataclass(frozen=True)
class SearchSpace:
    """Box [lower, upper] (original space, shape (D,)) and the log10 flags (D,) bool.

    Construct with ``SearchSpace.of(lower, upper, log)``; the bounds are not validated here
    (``fitting.pso`` checks them and names the parameter in the error).
    """

    lower: np.ndarray
    upper: np.ndarray
    log: np.ndarray

    @classmethod
    def of(cls, lower, upper, log=None) -> 'SearchSpace':
        lower = np.asarray(lower, dtype=float)
        upper = np.asarray(upper, dtype=float)
        flags = np.zeros(lower.shape, bool) if log is None else np.array(log, dtype=bool)
        return cls(lower, upper, flags)

    @property
    def dim(self) -> int:
        return int(self.lower.size)

    @property
    def lo(self) -> np.ndarray:
        """Lower bound in the search space."""
        return self.to_search(self.lower)

    @property
    def hi(self) -> np.ndarray:
        """Upper bound in the search space."""
        return self.to_search(self.upper)

    def to_search(self, x) -> np.ndarray:
        """Map x (..., D), original space, to z, search space (a new array)."""
        z = np.array(x, dtype=float)
        z[..., self.log] = np.log10(z[..., self.log])
        return z

    def to_original(self, z) -> np.ndarray:
        """Map z (..., D), search space, to x, original space, clipped into the box.

        10**log10(bound) can miss the bound by an ulp; candidates must stay inside the box.
        """
        x = np.array(z, dtype=float)
        x[..., self.log] = 10.0 ** x[..., self.log]
        return np.clip(x, self.lower, self.upper, out=x)

    def on_bound(self, x) -> np.ndarray:
        """(D,) bool: x within ON_BOUND_FRACTION of the search range from a bound."""
        z = self.to_search(x)
        lo, hi = self.lo, self.hi
        tol = ON_BOUND_FRACTION * (hi - lo)
        return (hi - lo > 0) & ((z - lo <= tol) | (hi - z <= tol))
