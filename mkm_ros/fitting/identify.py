"""Which fitted parameters do the data determine? Uncertainty at the polished optimum.

Linearised least squares in the search space z (log10 for k and c, ``fitting.space``): with J_s
and r_s the Jacobian and residual rows of signal s (``fitting.objective``), the Fisher
information is

    F = sum_s J_s' J_s / (sigma_s² · N_s / N_eff_s),   sigma_s² = |r_s|² / N_s,

and cov(z) = F^-1. Residual samples are not independent (filtered data, model error), so each
signal counts with its effective sample size N_eff = N (1 - rho1) / (1 + rho1), rho1 the lag-1
autocorrelation of its residual (domain notes: system identification practice). Directions F
does not see (eigenvalues below 1e-12 of the largest) get a variance 1e12 times the
best-seen one.

A parameter is **undetermined** when its 95 % interval spans more than a decade (|z ± 1.96
sigma_z| wider than 1 in log10; a parameter searched on a linear scale by the ratio of its
ends, so a negative one by their sizes, and unbounded when the interval holds 0: not even its
sign is known), or when it ends on a search bound (the data would move it out
of the box, so its value is the box's, not the data's).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mkm_ros.fitting.space import SearchSpace

Z95 = 1.959963984540054  # two-sided 95 % normal quantile
MAX_DECADES = 1.0
EIG_FLOOR = 1e-12


@dataclass(frozen=True)
class ParameterUncertainty:
    """How well the data determine one parameter.

    value (SI), sigma_z (std in the search space: decades for log parameters, SI otherwise),
    95 % interval low..high (SI), width_decades (|log10 high/low|; inf when the interval holds
    0), on_bound, determined, reason (why not).
    """

    name: str
    value: float
    sigma_z: float
    low: float
    high: float
    width_decades: float
    on_bound: bool
    determined: bool
    reason: str = ''

    def to_json(self) -> dict:
        return {'value': self.value, 'sigma_search': self.sigma_z, 'low': self.low,
                'high': self.high, 'width_decades': self.width_decades,
                'on_bound': self.on_bound, 'determined': self.determined, 'reason': self.reason}


@dataclass
class Identifiability:
    """Per-parameter uncertainties and the effective sample size of each signal's residual."""

    parameters: list[ParameterUncertainty]
    n_eff: dict = field(default_factory=dict)
    rho1: dict = field(default_factory=dict)

    @property
    def undetermined(self) -> list[str]:
        return [p.name for p in self.parameters if not p.determined]

    def to_json(self) -> dict:
        return {'undetermined': self.undetermined, 'count_undetermined': len(self.undetermined),
                'rule': f'95 % interval wider than {MAX_DECADES:g} decade, or on a search bound',
                'n_eff': self.n_eff, 'rho1': self.rho1,
                'parameters': {p.name: p.to_json() for p in self.parameters}}


def lag1(r: np.ndarray) -> float:
    """Lag-1 autocorrelation of a residual (mean removed), clipped to [0, 0.999]."""
    r = np.asarray(r, float) - np.mean(r)
    den = float(np.dot(r, r))
    if den <= 0.0 or r.size < 3:
        return 0.0
    return float(np.clip(np.dot(r[1:], r[:-1]) / den, 0.0, 0.999))


def effective_n(r: np.ndarray) -> tuple[float, float]:
    """(N_eff, rho1) of residual r: N (1 - rho1) / (1 + rho1), at least 1."""
    rho = lag1(r)
    return max(1.0, r.size * (1.0 - rho) / (1.0 + rho)), rho


def identify(jac: np.ndarray, residual: np.ndarray, x: np.ndarray, space: SearchSpace,
             names, blocks: dict) -> Identifiability:
    """Uncertainties at x from the residual (N,) and its Jacobian (N, D) with respect to z.

    blocks: {signal: slice of the residual rows}; each signal gets its own noise level and
    N_eff. Fixed dimensions (lower == upper) are reported as determined with sigma 0.
    """
    jac = np.asarray(jac, float)
    free = space.hi - space.lo > 0
    fisher = np.zeros((space.dim, space.dim))
    n_eff, rho = {}, {}
    for name, rows in blocks.items():
        r, j = residual[rows], jac[rows]
        if r.size == 0:
            continue
        n_eff[name], rho[name] = effective_n(r)
        var = max(float(np.dot(r, r)) / r.size, 1e-300)
        fisher += j.T @ j / (var * r.size / n_eff[name])
    cov = _inverse(fisher[np.ix_(free, free)])
    sigma = np.zeros(space.dim)
    sigma[free] = np.sqrt(np.maximum(np.diag(cov), 0.0))
    z = space.to_search(x)
    bound = space.on_bound(x) & free
    out = []
    for i, name in enumerate(names):
        lo_z, hi_z = z[i] - Z95 * sigma[i], z[i] + Z95 * sigma[i]
        if space.log[i]:
            low, high = 10.0 ** lo_z if np.isfinite(lo_z) else 0.0, 10.0 ** min(hi_z, 300.0)
            width = hi_z - lo_z
        else:  # decades between the ends; a signed one (a time offset) by their size
            low, high = lo_z, hi_z
            width = abs(np.log10(high / low)) if low * high > 0 else np.inf
        reasons = []
        if bound[i]:
            reasons.append('on a search bound')
        if width > MAX_DECADES:
            reasons.append(f'95 % interval spans {width:.3g} decades' if np.isfinite(width)
                           else '95 % interval unbounded')
        out.append(ParameterUncertainty(name, float(x[i]), float(sigma[i]), float(low),
                                        float(high), float(width), bool(bound[i]),
                                        not reasons, '; '.join(reasons)))
    return Identifiability(out, n_eff, rho)


def _inverse(fisher: np.ndarray) -> np.ndarray:
    """Invert F by eigen-decomposition, eigenvalues floored at EIG_FLOOR x the largest.

    A direction the data do not see gets a variance ~1e12 times the best-seen one (effectively
    unbounded), shared among the parameters by their loading on it.
    """
    if fisher.size == 0:
        return fisher
    w, v = np.linalg.eigh(fisher)
    top = float(w.max())
    if top <= 0.0:
        return np.full(fisher.shape, np.inf)
    return (v / np.maximum(w, EIG_FLOOR * top)) @ v.T


def signal_blocks(objective) -> dict:
    """{signal: slice} of the objective's residual rows (``Objective.residuals_of`` order)."""
    out, start = {}, 0
    for s in objective.signals:
        n = int(s.mask.sum())
        out[s.name] = slice(start, start + n)
        start += n
    return out


def identify_fit(problem, polish) -> Identifiability:
    """Assess the identifiability of a polished chain fit (``FitResult.polish``) of ``problem``."""
    return identify(polish.jac, polish.residual, polish.x, problem.space, problem.names,
                    signal_blocks(problem.objective))
