"""The blind cases: what each truth is, how it is acquired, and the verdict it must get.

Every case draws its chain (masses, stiffnesses, dampings, per-element effect magnitudes) and
its noise from one seed (MKM_BLIND_SEED in CI, default 1), inside the ranges written here.
Kinds: 'null' (a linear chain: must be none_needed), 'library' (an effect the library has a
name for, in another functional form: must be explained or partially_explained with exactly
that name, its parameters within the stated tolerance), 'outside' (physics outside the
library's laws: unexplained or partially_explained, or explained/discovered only with the
name listed in ``allowed``, never another), 'short' (a record that ends with the pulse:
exit 2 and insufficient_data), 'nofloor' (a linear chain whose 10 ms pre-trigger record is
too short to measure a floor: unexplained, never none_needed). Names are the library's effect
names, used only to map a truth to the answer (mkm_ros is not imported).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import acquire, truth


@dataclass(frozen=True)
class Case:
    """A blind case: chain size, mass (kg), speed (m/s), acquisition, effect and answer."""

    name: str
    kind: str
    n_masses: int
    mass_kg: float
    v0_mps: float
    rate_hz: float
    pre_s: float
    noise_share: float
    effect: str = 'linear'
    expect: str | None = None  # the library name a 'library' case must get
    allowed: tuple = ()  # names an 'outside' case may be explained or discovered with
    accel_in_g: bool = False
    with_crush: bool = False
    with_force: bool = False  # the record carries a load-cell wall's barrier_force_N


CASES = (
    Case('null_4m_12ms', 'null', 4, 1150.0, 12.0, 10000.0, 0.045, 0.02),
    Case('null_6m_14ms_g', 'null', 6, 1800.0, 14.5, 20000.0, 0.040, 0.01, accel_in_g=True),
    Case('null_8m_15ms', 'null', 8, 2300.0, 15.5, 12500.0, 0.030, 0.03, with_crush=True),
    Case('plateau_5m', 'library', 5, 1500.0, 15.0, 10000.0, 0.030, 0.02, 'fold',
         'crush_force_plateau'),
    Case('plateau_7m_g', 'library', 7, 2100.0, 13.0, 20000.0, 0.020, 0.015, 'fold',
         'crush_force_plateau', accel_in_g=True),
    Case('power_law_4m', 'library', 4, 1300.0, 14.0, 12500.0, 0.024, 0.02, 'power',
         'progressive_stiffness'),
    Case('closing_gap_6m', 'library', 6, 1700.0, 15.5, 10000.0, 0.035, 0.02, 'gap',
         'progressive_stiffness', with_crush=True),
    Case('plastic_3m', 'library', 3, 1050.0, 11.5, 10000.0, 0.030, 0.02, 'plastic',
         'plastic_unloading'),
    Case('plastic_9m_g', 'library', 9, 2450.0, 15.0, 12500.0, 0.044, 0.03, 'plastic',
         'plastic_unloading', accel_in_g=True),
    Case('strain_rate_5m', 'library', 5, 1400.0, 16.0, 20000.0, 0.030, 0.01, 'rate',
         'rate_dependent_damping'),
    Case('power_damper_6m', 'library', 6, 1900.0, 12.5, 10000.0, 0.050, 0.02, 'damper',
         'rate_dependent_damping'),
    Case('trigger_early_5m', 'library', 5, 1600.0, 14.0, 10000.0, 0.030, 0.02, 'delay',
         'time_offset'),
    Case('trigger_early_8m_g', 'library', 8, 2200.0, 11.0, 12500.0, 0.040, 0.04, 'delay',
         'time_offset', accel_in_g=True),
    Case('trigger_late_6m', 'library', 6, 1750.0, 13.5, 12500.0, 0.040, 0.02, 'late',
         'time_offset'),
    Case('floor_pan_mode_6m', 'outside', 6, 1600.0, 15.0, 20000.0, 0.030, 0.02, 'mode',
         allowed=('structural_mode',)),
    Case('tearing_mount_5m', 'outside', 5, 1750.0, 14.0, 12500.0, 0.040, 0.02, 'detach',
         allowed=('detaching_mass',)),
    Case('engine_wall_7m', 'outside', 7, 2000.0, 15.5, 10000.0, 0.030, 0.02, 'path',
         allowed=('second_load_path',)),
    Case('hidden_poly_5m', 'outside', 5, 1450.0, 13.5, 10000.0, 0.030, 0.02, 'poly',
         allowed=('discovered',)),
    Case('short_record_4m', 'short', 4, 1250.0, 13.0, 10000.0, 0.020, 0.02),
    Case('no_floor_3m_16ms', 'nofloor', 3, 1000.0, 16.0, 10000.0, 0.010, 0.05),
)


@dataclass
class Built:
    """A drawn case: the vehicle, its acquisition, and the truth figures its checks need."""

    case: Case
    vehicle: truth.Vehicle
    acq: acquire.Acquisition
    facts: dict = field(default_factory=dict)
    # {param: (lo, hi)} the named effect's fitted parameters must lie in (SI)
    tolerances: dict = field(default_factory=dict)


def _chain(case: Case, rng):
    """Masses (front to rear), k, c of a linear chain, and its quarter period (s)."""
    n = case.n_masses
    body = rng.uniform(0.50, 0.70) * case.mass_kg
    front = rng.uniform(0.02, 0.06) * case.mass_kg if n > 2 else 0.0
    rest = case.mass_kg - body - front
    middle = rng.dirichlet(np.full(n - 2, 2.5)) * rest if n > 2 else np.array([])
    m = np.concatenate([[front], middle, [body]]) if n > 2 else np.array([rest, body])
    quarter = rng.uniform(0.060, 0.090)  # time to the dynamic crush of a lumped car
    k_series = case.mass_kg * (np.pi / (2.0 * quarter)) ** 2
    weights = rng.uniform(0.5, 2.0, n)
    k = k_series * weights.sum() / weights
    zeta = rng.uniform(0.12, 0.30, n)  # each element's c/k as a whole car damped at zeta
    c = 2.0 * zeta * np.sqrt(k_series * case.mass_kg) * k / k_series
    return m, k, c, quarter


def _effect(case: Case, veh: truth.Vehicle, acq, quarter: float, rng) -> tuple[dict, dict]:
    """Apply the case's effect with per-element magnitudes; (facts, tolerances)."""
    n, k = len(veh.m), veh.k
    force = case.mass_kg * case.v0_mps * np.pi / (2.0 * quarter)  # peak of the linear car
    travel = force / k  # each element's compression at that force
    law = veh.laws
    if case.effect == 'fold':
        share = rng.uniform(0.25, 0.50, n)
        law.fold_N = share * force
        veh.k = k * (1.0 - share)
        return ({'fold_N': law.fold_N},
                {'plateau_force_N': (0.3 * law.fold_N.min(), 4.0 * law.fold_N.max())})
    if case.effect == 'power':
        law.stiff_ref_m = rng.uniform(0.5, 0.8, n) * travel
        law.stiff_pow = rng.uniform(2.0, 3.0, n)
        return {'stiff_ref_m': law.stiff_ref_m}, {'onset_m': (0.0, 1.2 * travel.max())}
    if case.effect == 'gap':
        hit = rng.choice(n, size=2, replace=False)
        law.gap_m[hit] = rng.uniform(0.3, 0.5, 2) * travel[hit]
        law.gap_N_per_m15[hit] = rng.uniform(6.0, 12.0, 2) * k[hit] / np.sqrt(travel[hit])
        gaps = law.gap_m[hit]
        return {'gap_m': gaps}, {'onset_m': (0.25 * gaps.min(), 4.0 * gaps.max())}
    if case.effect == 'plastic':
        law.plastic_ratio = rng.uniform(6.0, 30.0, n)
        law.elastic_share = rng.uniform(0.03, 0.12, n)
        eff = (1.0 - law.elastic_share) * law.plastic_ratio + law.elastic_share
        return {'unload_ratio': eff}, {'unload_ratio': (0.25 * eff.min(), 4.0 * eff.max())}
    if case.effect == 'rate':
        law.rate_ref_mps = rng.uniform(0.15, 0.5, n) * case.v0_mps
        law.rate_q = rng.uniform(2.0, 4.0, n)
        veh.k = 0.7 * k
        return {'rate_q': law.rate_q}, {'rate_gain': (0.02, 10.0)}
    if case.effect == 'damper':
        law.damp_pow = rng.uniform(1.6, 2.0, n)
        law.damp_pow_c = rng.uniform(0.8, 1.2, n) * force / case.v0_mps ** law.damp_pow
        veh.c = 0.25 * veh.c  # a little structural damping stays linear
        return ({'damp_pow': law.damp_pow},
                {'rate_exponent': (max(0.0, law.damp_pow.min() - 1.6),
                                   law.damp_pow.max() - 1.0 + 0.6)})
    if case.effect in ('delay', 'late'):  # the trigger fires before / after first contact
        acq.delay_s = float(rng.uniform(0.008, 0.014) if case.effect == 'delay'
                            else -rng.uniform(0.004, 0.010))
        return ({'delay_s': acq.delay_s},
                {'offset_s': (acq.delay_s - 0.0015, acq.delay_s + 0.0015)})
    return _outside(case, veh, quarter, force, travel, rng)


def _outside(case: Case, veh: truth.Vehicle, quarter, force, travel, rng):
    """Apply an outside-library truth; (facts, tolerances of the allowed name's parameters)."""
    law = veh.laws
    if case.effect == 'mode':
        share, hz = rng.uniform(0.15, 0.25), rng.uniform(20.0, 30.0)
        side = share * veh.m[-1]
        veh.m[-1] -= side
        k_s = side * (2.0 * np.pi * hz) ** 2
        c_s = 2.0 * rng.uniform(0.04, 0.10) * np.sqrt(k_s * side)
        veh.sides.append(truth.SideMass(side, len(veh.m) - 1, k_s, c_s))
        veh.sensor = 0
        return {'mode_hz': hz}, {'frequency_hz': (hz - 4.0, hz + 4.0)}
    if case.effect == 'detach':
        share = rng.uniform(0.12, 0.20)
        side = share * case.mass_kg
        veh.m[-1] -= side
        k_s = side * (2.0 * np.pi * rng.uniform(150.0, 250.0)) ** 2  # a stiff, damped mount
        veh.sides.append(truth.SideMass(side, len(veh.m) - 1, k_s,
                                        2.0 * 0.6 * np.sqrt(k_s * side)))
        probe = truth.crash(veh, case.v0_mps, 3.0 * quarter, 1e-4)
        held = side * float(np.max(np.abs(np.gradient(probe['side_w_mps'][0], 1e-4))))
        brk = veh.sides[0].break_N = rng.uniform(0.85, 0.95) * held  # torn before the peak
        return ({'share': share, 'break_N': brk},
                {'mass_fraction': (share / 3.0, 3.0 * share)})
    if case.effect == 'path':
        j = 1 + int(np.argmax(veh.m[1:-1]))
        probe = truth.crash(veh, case.v0_mps, 4.0 * quarter, 1e-4)
        gap = rng.uniform(0.5, 0.75) * float(probe['u_m'][j].max())
        veh.wall_mass, veh.wall_gap_m = j, gap
        veh.wall_k_N_per_m = rng.uniform(1.0, 3.0) * force / travel.sum()
        veh.wall_c_Ns_per_m = 0.05 * np.sqrt(veh.wall_k_N_per_m * veh.m[j])
        return {'gap_m': gap, 'mass': j}, {'gap_m': (gap / 3.0, 3.0 * gap)}
    if case.effect == 'poly':
        law.poly_ref_m = travel.copy()
        law.poly_a = rng.uniform(1.0, 1.3, len(veh.m))
        law.poly_b = rng.uniform(0.6, 0.9, len(veh.m))
        return {'poly_a': law.poly_a, 'poly_b': law.poly_b}, {}
    if case.effect == 'linear':
        return {}, {}
    raise ValueError(f'unknown blind effect {case.effect!r}')


def build(case: Case, seed: int) -> Built:
    """Draw the case's truth and acquisition from ``seed`` (the same seed, the same case)."""
    rng = np.random.default_rng([seed, sum(map(ord, case.name))])
    m, k, c, quarter = _chain(case, rng)
    veh = truth.Vehicle(m, k, c)
    acq = acquire.Acquisition(case.rate_hz, case.pre_s, 3.0 * quarter + 0.08, case.noise_share,
                              corner_hz=float(rng.uniform(110.0, 135.0)),
                              bias_mps2=float(rng.uniform(-2.0, 2.0)),
                              accel_in_g=case.accel_in_g, with_crush=case.with_crush,
                              with_force=case.with_force)
    facts, tol = _effect(case, veh, acq, quarter, rng)
    facts['quarter_s'] = quarter
    return Built(case, veh, acq, facts, tol)


def generate(case: Case, seed: int, path) -> dict:
    """Write the case's ACD CSV to ``path``; the truth, the record and the build."""
    b = build(case, seed)
    rng = np.random.default_rng([seed, 7, sum(map(ord, case.name))])
    dt = acquire.fine_dt(b.acq)
    run = truth.crash(b.vehicle, case.v0_mps, b.acq.post_s + 0.01, dt)
    if case.kind == 'short':  # end the record as the pulse falls through 20 % of its peak
        a = np.abs(run['accel_mps2'])
        last = np.flatnonzero(a >= 0.2 * a.max())[-1]
        b.acq.post_s = float(run['t_s'][last])
    rec = acquire.deliver(run['t_s'], run['accel_mps2'], b.acq, rng,
                          run['wall_N'] if b.acq.with_force else None)
    acquire.write_csv(path, rec, b.acq, case.v0_mps, b.vehicle.total_kg,
                      f'blind case {case.name}, seed {seed}')
    return {'built': b, 'truth': run, 'record': rec}
