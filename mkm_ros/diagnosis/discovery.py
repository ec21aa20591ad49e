"""Discovery beyond the library: a sparse force law fitted to the data's own force-crush curve.

When no library effect explains the residual, the diagnosis looks for the law in the data.
The force the structure carries is implied by the measurements: the barrier force where the
test has load cells (F = -barrier force, compressive positive, N), else the body acceleration
times the vehicle mass (F = -M·a1, the rigid-body estimate). Against the crush D (the body's
travel since contact, m), its rate V (m/s) and the largest crush so far Dmax, a candidate basis
of compression and rate terms (``BASIS``: powers of D, V and V|V|, the sign of V, loading and
unloading switches, gap-activated terms max(D - g, 0) at gaps across the measured crush) is
regressed sparsely with pysindy's STLSQ (sequentially thresholded least squares, columns
normalised) over a path of thresholds, each support refitted by least squares; the support with
the lowest BIC on the effective sample size is the discovered law. The basis is filtered as the
force channel was (zero outside the contact): the filter is linear, so a law in the basis is
then regressed exactly, the damper's step at contact included. The contact ends at the end
of the rebound, or where the force falls through CONTACT_END of its peak after the largest
crush if that comes first. On a blind rigid car against a quadratic spring and damper (no
linear part, test/test_discovery_blind.py; 36 draws of mass, speed, law and 1-3 % noise,
from the load cells and from the acceleration) the law's two terms within 10 / 15 % came out
at 28 of 36 draws, at 9 of 36 with the unfiltered basis and the rebound's end alone (at 25
with only the end changed).

The law then enters the chain as an effect (``DiscoveredLaw``): a load path between the body
and the front mass carrying gain·F(D, V, Dmax), D = x1 - xN, refitted with the chain's k and c
(the gain switches it off at 0, so the extended model nests the linear chain) and judged by the
same rules as a library effect, its BIC counting every fitted coefficient.
"""
from __future__ import annotations

import numpy as np

from mkm_ros.model.extended import Effect, EffectParam
from mkm_ros.model.laws import compile_law
from mkm_ros.signals.cfc import MINUS_3DB_RATIO, filter_model_pulse

THRESHOLDS = np.geomspace(0.05, 3.0, 16)  # STLSQ thresholds: coefficients of unit-norm terms
#                                          fitted to the unit-norm force
GAPS = (0.25, 0.5, 0.75)  # gap-activated terms at these fractions of the measured crush
N_TERMS = 11
LINEAR_TERMS = (0, 3)  # D and V: what the chain's own springs and dampers already are
CONTACT_END = 0.05  # the contact ends where the force falls through this share of its peak


def _features(d, v, dmax, crush: float) -> np.ndarray:
    """Return the basis (T, N_TERMS) in SI units.

    The order of ``BASIS``.
    """
    load = (v > 0).astype(float)
    cols = [d, d ** 2, d ** 3, v, v * np.abs(v), np.sign(v), load * d,
            (1.0 - load) * (dmax - d)] + [np.maximum(d - g * crush, 0.0) for g in GAPS]
    return np.column_stack(cols)


BASIS = (('D', 'N/m', 'crush'), ('D^2', 'N/m²', 'crush squared'),
         ('D^3', 'N/m³', 'crush cubed'), ('V', 'N·s/m', 'crush rate (damping)'),
         ('V|V|', 'N·s²/m²', 'crush rate squared (quadratic damping)'),
         ('sign(V)', 'N', 'a constant force against the crush motion (folding friction)'),
         ('[V>0]·D', 'N/m', 'stiffness while loading only'),
         ('[V<=0]·(Dmax-D)', 'N/m', 'elastic recovery while unloading, from the largest crush'),
         ) + tuple((f'max(D-{g:g}C,0)', 'N/m', f'a gap closing at {100 * g:.0f} % of the '
                    f'measured crush C') for g in GAPS)


def implied_force(problem) -> dict | None:
    """Return the force the structure carries, its crush and crush rate, from the data.

    The structure's force (N, compressive positive), crush D (m) and its rate V (m/s) on the
    model grid while the car is in contact; None when the data cannot give them. cfc: the
    force channel's stated class (what the basis is filtered with; None: unfiltered, as the
    objective compares it), bandwidth_cfc: the class that counts its effective samples.
    """
    tg = problem.target
    m = tg.mask
    dt = problem.scenario.dt_s
    a = tg.accel_mps2[m]
    v = problem.v0_mps + np.concatenate([[0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * dt)])
    d = tg.deformation_m[m] if tg.deformation_m is not None else np.concatenate(
        [[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
    barrier = tg.signals.get('barrier_force') if hasattr(tg, 'signals') else None
    body_cfc = tg.signals['body_accel'].cfc if hasattr(tg, 'signals') else None
    if barrier is not None and problem.scenario.kind == 'barrier' and barrier.mask[m].all():
        force, source, cfc = -barrier.data[m], 'barrier_force', barrier.cfc
    else:
        force, source, cfc = -problem.chain.total_mass_kg * a, 'body_accel x vehicle mass', \
            body_cfc
    # in contact: up to the end of the rebound (velocity at its minimum after the crush), or
    # before, where the force has fallen through CONTACT_END of its peak after the largest
    # crush: a car that leaves the wall fast (an elastic structure) flies free at a rebound
    # velocity whose noise puts its minimum anywhere in the flight, where the crush falls
    # through zero and every term of the basis but the force is nonzero
    k_max = int(np.argmax(d))
    end = k_max + int(np.argmin(v[k_max:])) + 1
    left = np.flatnonzero(force[k_max:end] < CONTACT_END * np.max(force))
    if left.size:
        end = k_max + int(left[0]) + 1
    if end < 20:
        return None
    return {'d': d[:end], 'v': v[:end], 'force': force[:end], 'source': source,
            'crush': float(d.max()), 'cfc': cfc, 'bandwidth_cfc': cfc or body_cfc}


def discover(problem) -> dict | None:
    """Return the sparse law of the implied force (module docstring), or None (no data, no law).

    Returns {terms: [(index, coefficient)], crush, source, rmse_N, linear (only D and V: a linear
    spring and damper, which the chain already has), formula_text, formula_symbols, terms_json}.
    """
    import pysindy as ps  # only the discovery step needs it

    data = implied_force(problem)
    if data is None:
        return None
    d, v, f = data['d'], data['v'], data['force']
    theta = _features(d, v, np.maximum.accumulate(d), data['crush'])
    if data['cfc']:
        theta = _filtered(theta, problem.scenario.dt_s, data['cfc'])
    n = f.size
    supports = set()
    # the force as a unit vector: STLSQ's thresholds then compare terms by their share of it
    target = f / (float(np.linalg.norm(f)) or 1.0)
    for thr in THRESHOLDS:
        opt = ps.STLSQ(threshold=thr, alpha=1e-9, normalize_columns=True, max_iter=50)
        opt.fit(theta, target)
        supports.add(tuple(np.flatnonzero(np.ravel(opt.coef_))))
    supports.discard(())
    if not supports:
        return None
    # effective samples of the force curve: a channel filtered to f_3dB carries 2 f_3dB
    # independent samples per second (the same rule as the diagnosis' N_eff); the BIC on them
    # keeps a law from chasing the curve's wiggles with collinear terms. Each support's
    # coefficients: least squares on its terms (no shrinkage)
    f3db = MINUS_3DB_RATIO * (data['bandwidth_cfc'] or 60)
    n_e = max(min(n, 2.0 * f3db * n * problem.scenario.dt_s), 5.0)
    best = None
    for support in sorted(supports):
        cols = list(support)
        coef = np.zeros(theta.shape[1])
        coef[cols] = np.linalg.lstsq(theta[:, cols], f, rcond=None)[0]
        rss = float(np.sum((theta @ coef - f) ** 2))
        bic = n_e * np.log(max(rss, 1e-300) / n) + len(cols) * np.log(n_e)
        if best is None or bic < best[0]:
            best = (bic, coef, rss)
    _, coef, rss = best
    terms = [(int(i), float(coef[i])) for i in np.flatnonzero(coef)]
    return dict(terms=terms, crush=data['crush'], source=data['source'],
                rmse_N=float(np.sqrt(rss / n)),
                linear=all(i in LINEAR_TERMS for i, _ in terms), **describe(terms))


def _filtered(theta: np.ndarray, dt_s: float, cfc: int) -> np.ndarray:
    """Return the basis (T, N_TERMS) filtered as the force channel is (zero outside contact).

    A law in the basis gives a force sum_i c_i theta_i; the channel's filter is linear, so the
    filtered force is sum_i c_i filter(theta_i): regressed so, the coefficients are the law's
    even where the filter smears its steps (the damper's at contact). Outside the contact the
    law's force is zero (the car flies free), so zeros go before and after the window.
    """
    pad = int(np.ceil(2.0 / (cfc * dt_s)))
    cols = np.concatenate([theta.T, np.zeros((theta.shape[1], pad))], axis=1)
    return filter_model_pulse(cols, dt_s, cfc)[:, :theta.shape[0]].T


def describe(terms) -> dict:
    """Return the law in words, in symbols and as JSON terms."""
    sym = ' + '.join(f'{c:.4g}*{BASIS[i][0]}' for i, c in terms).replace('+ -', '- ')
    words = '; '.join(f'{c:.4g} {BASIS[i][1]} x {BASIS[i][2]}' for i, c in terms)
    return {'formula_symbols': f'F = {sym}',
            'formula_text': f'structure force F (N, compressive) = sum of: {words} (D crush, '
                            'V crush rate, Dmax largest crush so far, C measured crush)',
            'terms_json': [{'term': BASIS[i][0], 'coefficient': c, 'unit': BASIS[i][1],
                            'meaning': BASIS[i][2]} for i, c in terms]}


def discovered_force(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out,
                     mass_out):
    """Apply the discovered law as a force pair between the body and the front mass.

    gain·F(D, V, Dmax) between the body and the front mass (a force pair on m1 and mN),
    D = x1 - xN, V = v1 - vN. state = [Dmax, crush C, coefficient per term (N_TERMS),
    substep limit] per row; params = [gain].
    """
    n = x.shape[1]
    dd = x[:, 0] - x[:, n - 1]
    vv = v[:, 0] - v[:, n - 1]
    dmax = np.maximum(state[:, 0], dd)
    state[:, 0] = dmax
    crush = state[:, 1]
    load = np.where(vv > 0.0, 1.0, 0.0)
    f = (state[:, 2] * dd + state[:, 3] * dd * dd + state[:, 4] * dd * dd * dd
         + state[:, 5] * vv + state[:, 6] * vv * np.abs(vv) + state[:, 7] * np.sign(vv)
         + state[:, 8] * load * dd + state[:, 9] * (1.0 - load) * (dmax - dd)
         + state[:, 10] * np.maximum(dd - GAPS[0] * crush, 0.0)
         + state[:, 11] * np.maximum(dd - GAPS[1] * crush, 0.0)
         + state[:, 12] * np.maximum(dd - GAPS[2] * crush, 0.0))
    f = params[:, 0] * f / state[:, 13]
    mass_out[:, 0] -= f
    mass_out[:, n - 1] += f


def discovered_force_loop(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out,
                          mass_out):
    """Compute ``discovered_force`` row by row: its kernel (no temporaries, same bits)."""
    n = x.shape[1]
    for r in range(x.shape[0]):
        dd = x[r, 0] - x[r, n - 1]
        vv = v[r, 0] - v[r, n - 1]
        dmax = np.maximum(state[r, 0], dd)
        state[r, 0] = dmax
        crush = state[r, 1]
        load = 1.0 if vv > 0.0 else 0.0
        f = (state[r, 2] * dd + state[r, 3] * dd * dd + state[r, 4] * dd * dd * dd
             + state[r, 5] * vv + state[r, 6] * vv * np.abs(vv) + state[r, 7] * np.sign(vv)
             + state[r, 8] * load * dd + state[r, 9] * (1.0 - load) * (dmax - dd)
             + state[r, 10] * np.maximum(dd - GAPS[0] * crush, 0.0)
             + state[r, 11] * np.maximum(dd - GAPS[1] * crush, 0.0)
             + state[r, 12] * np.maximum(dd - GAPS[2] * crush, 0.0))
        f = params[r, 0] * f / state[r, 13]
        mass_out[r, 0] -= f
        mass_out[r, n - 1] += f


class DiscoveredLawKernel:
    """``discovered_force`` as a law for the stepping integrator."""

    n_params = 1
    force = staticmethod(discovered_force)
    kernel = staticmethod(compile_law(discovered_force_loop))

    def __init__(self, ctx, coefficients: np.ndarray, crush: float):
        self.ctx, self.coef, self.crush = ctx, coefficients, crush

    def init_state(self, k, c, params):
        rows = k.shape[0]
        m = self.ctx.masses_kg
        red = m[0] * m[-1] / (m[0] + m[-1])
        kx = abs(self.coef[0]) + abs(self.coef[6]) + abs(self.coef[7]) + sum(
            abs(self.coef[8 + j]) for j in range(len(GAPS)))
        cx = abs(self.coef[3])
        limit = max(1.0, (kx * self.ctx.h_s ** 2 + cx * self.ctx.h_s) / red / 4.0)
        return np.column_stack([np.zeros(rows), np.full(rows, self.crush),
                                np.tile(self.coef, (rows, 1)), np.full(rows, limit)])


class DiscoveredLaw(Effect):
    """The law found by ``discover`` as an effect of the chain (module docstring).

    A data-driven lumped force-crush law in the spirit of Kamal's body-to-barrier spring, its
    shape from sparse identification (Brunton, Proctor, Kutz 2016, SINDy; de Silva et al. 2020,
    pysindy).
    """

    name = 'discovered'
    meaning = 'a force law of crush and crush rate found in the data by sparse regression'
    reference = 'Brunton, Proctor, Kutz 2016 (SINDy); Kamal 1970 (SAE 700414)'
    # bounds: 0 switches it off; 2 carries twice the force the data imply
    params = (EffectParam('gain', '1', 0.0, 2.0, False, 0.0,
                          'share of the discovered force law the chain carries in parallel'),)
    signal = 'loading'

    def __init__(self, found: dict):
        self.found = found
        self.coefficients = np.zeros(N_TERMS)
        for i, c in found['terms']:
            self.coefficients[i] = c

    @property
    def n_fitted(self) -> int:
        """Parameters the data fitted: the gain and every coefficient of the law."""
        return 1 + len(self.found['terms'])

    def probes(self, scales):
        return np.array([[0.5], [1.0]])

    def law(self, ctx):
        return DiscoveredLawKernel(ctx, self.coefficients, self.found['crush'])
