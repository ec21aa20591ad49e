"""The blind truth: a lumped-mass car driven into a rigid wall, integrated with solve_ivp.

Written from the physics for the blind suite; it imports nothing from mkm_ros.

Layout: masses 0..n-1 from the front (0 touches the wall) to the rear (n-1 is the passenger
compartment, where the accelerometer sits unless a side mass carries it). Coordinates u_i are
forward travels since contact (m), velocities w_i forward (m/s). Element 0 joins the wall and
mass 0 and can only push; element j >= 1 joins mass j-1 (ahead) and mass j (behind) with
compression d_j = u_j - u_{j-1}. A positive element force F_j is compressive: it pushes the mass
behind rearwards and the one ahead forwards. Optional extras, each with its own law:
- side masses hung on a chain mass by a spring-damper mount that breaks at a force (an
  instrument floor pan, a component that tears off);
- a wall contact of an inner mass after its own gap (a second load path);
- per-element law changes (``Laws``): a folding force added to k d, power-law or closing-gap
  stiffening, plastic set with an elastic remainder, a strain-rate enhanced spring, a power-law
  damper, a hidden polynomial spring.
Accelerations are SAE X (negative while the car decelerates).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

FOLD_WIDTH_M = 0.004  # a fold's force builds up over the first 4 mm of crush
FOLD_RATE_MPS = 0.05  # ...and fades as the crush rate falls through 5 cm/s
HERTZ_POWER = 1.5  # contact of blunt bodies: force grows with the overlap to the 3/2
MAX_STEP_S = 2e-4  # the integrator steps over no law's kink by more than 0.2 ms


@dataclass
class Laws:
    """Per-element law terms (arrays of the element count, 0 where unused).

    fold_N: folding force added to k d while the element is compressed further (a fold does
    work and gives none back: it drops out as the crush rate turns negative);
    stiff_ref_m, stiff_pow: spring k d (1 + (d/ref)^pow);
    gap_m, gap_N_per_m15: closing-gap contact K max(d - gap, 0)^1.5;
    plastic_ratio: unloading slope / k of the plastic part (0: elastic), elastic_share: the
    part of k that stays elastic; rate_ref_mps, rate_q: spring times 1 + (|r|/ref)^(1/q);
    damp_pow, damp_pow_c: a power-law damper damp_pow_c r0 sign(r) |r/r0|^pow beside the
    linear c r (0: none); poly_a, poly_b, poly_ref_m: spring k d (1 - a x + b x^2) with
    x = d / poly_ref_m.
    """

    n: int
    fold_N: np.ndarray = None
    stiff_ref_m: np.ndarray = None
    stiff_pow: np.ndarray = None
    gap_m: np.ndarray = None
    gap_N_per_m15: np.ndarray = None
    plastic_ratio: np.ndarray = None
    elastic_share: np.ndarray = None
    rate_ref_mps: np.ndarray = None
    rate_q: np.ndarray = None
    damp_pow: np.ndarray = None
    damp_pow_c: np.ndarray = None
    poly_a: np.ndarray = None
    poly_b: np.ndarray = None
    poly_ref_m: np.ndarray = None

    def __post_init__(self):
        for name in self.__dataclass_fields__:
            if name != 'n' and getattr(self, name) is None:
                setattr(self, name, np.zeros(self.n))
            elif name != 'n':
                setattr(self, name, np.asarray(getattr(self, name), float))


@dataclass
class SideMass:
    """A mass hung on chain mass ``host`` by a mount (k, c) that breaks at ``break_N``."""

    mass_kg: float
    host: int
    k_N_per_m: float
    c_Ns_per_m: float
    break_N: float = np.inf


@dataclass
class Vehicle:
    """Masses front to rear (kg), element k (N/m) and c (N s/m), element 0 at the wall."""

    m: np.ndarray
    k: np.ndarray
    c: np.ndarray
    laws: Laws = None
    sides: list[SideMass] = field(default_factory=list)
    sensor: int = -1  # -1: the compartment; s >= 0: side mass s carries the accelerometer
    wall_mass: int = -1  # an inner mass that meets the wall after wall_gap_m (-1: none)
    wall_gap_m: float = 0.0
    wall_k_N_per_m: float = 0.0
    wall_c_Ns_per_m: float = 0.0

    def __post_init__(self):
        self.m, self.k, self.c = (np.asarray(x, float) for x in (self.m, self.k, self.c))
        if self.laws is None:
            self.laws = Laws(len(self.m))

    @property
    def total_kg(self) -> float:
        return float(self.m.sum() + sum(s.mass_kg for s in self.sides))


def element_forces(veh: Vehicle, d, r, dmax):
    """Compute the compressive element forces (N).

    At compressions d (m), rates r (m/s) and largest compressions dmax (m); arrays (n,) or
    (n, T).
    """
    law = veh.laws
    shape = (-1,) + (1,) * (np.ndim(d) - 1)
    k, c = veh.k.reshape(shape), veh.c.reshape(shape)

    def col(a):
        return a.reshape(shape)
    pos = np.maximum(d, 0.0)
    spring = k * d
    poly = col(law.poly_ref_m) > 0
    x = d / np.where(poly, col(law.poly_ref_m), 1.0)
    spring = np.where(poly, k * d * (1.0 - col(law.poly_a) * x + col(law.poly_b) * x * x),
                      spring)
    stiff = col(law.stiff_ref_m) > 0
    spring = spring * (1.0 + np.where(stiff, (pos / np.where(stiff, col(law.stiff_ref_m), 1.0))
                                      ** col(law.stiff_pow), 0.0))
    rated = col(law.rate_ref_mps) > 0
    boost = np.abs(r) / np.where(rated, col(law.rate_ref_mps), 1.0)
    spring = spring * (1.0 + np.where(rated & (d > 0),
                                      boost ** (1.0 / np.where(rated, col(law.rate_q), 1.0)),
                                      0.0))
    plastic = col(law.plastic_ratio) > 0
    ku = k * np.where(plastic, col(law.plastic_ratio), 1.0)
    set_m = dmax * (1.0 - k / ku)
    share = col(law.elastic_share)
    hysteretic = np.maximum(np.minimum(k * d, ku * (d - set_m)), 0.0)
    spring = np.where(plastic, (1.0 - share) * hysteretic + share * k * d, spring)
    loading = 0.5 * (1.0 + np.tanh(r / FOLD_RATE_MPS))
    spring = spring + col(law.fold_N) * np.tanh(pos / FOLD_WIDTH_M) * loading
    spring = spring + col(law.gap_N_per_m15) * np.maximum(d - col(law.gap_m), 0.0) ** HERTZ_POWER
    powered = col(law.damp_pow) > 0
    r0 = 1.0  # m/s: the power-law damper's reference rate
    damper = c * r + np.where(powered, col(law.damp_pow_c) * r0 * np.sign(r) * (np.abs(r) / r0)
                              ** np.where(powered, col(law.damp_pow), 1.0), 0.0)
    return spring + damper


class _Rhs:
    """dy/dt of y = [u (n), w (n), dmax (n), side u (s), side w (s)], vectorised over T."""

    def __init__(self, veh: Vehicle):
        self.veh = veh
        self.n, self.s = len(veh.m), len(veh.sides)
        self.attached = np.ones(self.s, bool)

    def split(self, y):
        n, s = self.n, self.s
        return y[:n], y[n:2 * n], y[2 * n:3 * n], y[3 * n:3 * n + s], y[3 * n + s:]

    def compression(self, u, w):
        zero = np.zeros_like(u[:1])
        return (u - np.concatenate([zero, u[:-1]]), w - np.concatenate([zero, w[:-1]]))

    def mounts(self, y):
        """Mount forces (s, ...) N, positive when the side mass pushes its host forwards."""
        u, w, _, su, sw = self.split(y)
        out = np.zeros_like(su)
        for i, side in enumerate(self.veh.sides):
            if self.attached[i]:
                out[i] = (side.k_N_per_m * (su[i] - u[side.host])
                          + side.c_Ns_per_m * (sw[i] - w[side.host]))
        return out

    def forces(self, y):
        """Return the element forces, the inner mass' wall force and the mount forces."""
        u, w, dmax, _, _ = self.split(y)
        d, r = self.compression(u, w)
        f = element_forces(self.veh, d, r, dmax)
        f[0] = np.where(d[0] > 0, np.maximum(f[0], 0.0), 0.0)
        veh = self.veh
        wall = np.zeros_like(u[0])
        if veh.wall_mass >= 0:
            over = u[veh.wall_mass] - veh.wall_gap_m
            push = veh.wall_k_N_per_m * over + veh.wall_c_Ns_per_m * w[veh.wall_mass]
            wall = np.where(over > 0, np.maximum(push, 0.0), 0.0)
        return f, wall, self.mounts(y)

    def __call__(self, _t, y):
        u, w, dmax, _, _ = self.split(y)
        f, wall, mount = self.forces(y)
        ahead = np.concatenate([f[1:], np.zeros_like(f[:1])])  # element behind each mass
        net = ahead - f
        if self.veh.wall_mass >= 0:
            net[self.veh.wall_mass] = net[self.veh.wall_mass] - wall
        for i, side in enumerate(self.veh.sides):
            net[side.host] = net[side.host] + mount[i]
        m = self.veh.m.reshape((-1,) + (1,) * (np.ndim(u) - 1))
        acc = net / m
        d, r = self.compression(u, w)
        grows = (d >= dmax - 1e-7) & (r > 0)
        side_acc = -mount / np.array([sd.mass_kg for sd in self.veh.sides]).reshape(
            (-1,) + (1,) * (np.ndim(u) - 1)) if self.s else mount
        return np.concatenate([w, acc, np.where(grows, r, 0.0), y[3 * self.n + self.s:],
                               side_acc])


def crash(veh: Vehicle, v0_mps: float, t_end_s: float, dt_s: float) -> dict:
    """Integrate the crash from first contact (t = 0, every mass at v0) to t_end_s.

    Returns {t_s, accel_mps2 (the sensor's), u_m, w_mps (chain, (n, T)), wall_N (total force
    of the wall on the car, >= 0 rearwards), detached_s (break times, NaN if never)}.
    """
    rhs = _Rhs(veh)
    n, s = rhs.n, rhs.s
    y0 = np.concatenate([np.zeros(n), np.full(n, v0_mps), np.zeros(n), np.zeros(s),
                         np.full(s, v0_mps)])
    t_out = np.arange(0.0, t_end_s + 0.5 * dt_s, dt_s)
    breaks = np.full(s, np.nan)
    pieces, t0 = [], 0.0
    while True:
        events = []
        for i, side in enumerate(veh.sides):
            if rhs.attached[i] and np.isfinite(side.break_N):
                def ev(t, y, i=i, lim=side.break_N):
                    return abs(rhs.mounts(y)[i]) - lim
                ev.terminal = True
                events.append((i, ev))
        sol = solve_ivp(rhs, (t0, t_out[-1]), y0, method='LSODA', max_step=MAX_STEP_S,
                        rtol=1e-6, atol=1e-8, dense_output=True, events=[e for _, e in events])
        pieces.append((t0, sol.t[-1], sol.sol, rhs.attached.copy()))
        hit = [j for j, (_, _) in enumerate(events) if len(sol.t_events[j])]
        if sol.status != 1 or not hit:
            break
        i = events[hit[0]][0]
        breaks[i] = t0 = float(sol.t_events[hit[0]][0])
        rhs.attached[i] = False
        y0 = sol.y_events[hit[0]][0]
    ys = np.zeros((3 * n + 2 * s, len(t_out)))
    dys = np.zeros_like(ys)
    walls = np.zeros(len(t_out))
    for a, b, dense, attached in pieces:
        sel = (t_out >= a) & (t_out <= b)
        if not sel.any():
            continue
        rhs.attached = attached
        ys[:, sel] = dense(t_out[sel])
        dys[:, sel] = rhs(0.0, ys[:, sel])
        f, wall, _ = rhs.forces(ys[:, sel])
        walls[sel] = f[0] + wall
    acc = dys[n:2 * n]
    sensor = acc[-1] if veh.sensor < 0 else dys[3 * n + s + veh.sensor]
    return {'t_s': t_out, 'accel_mps2': sensor, 'u_m': ys[:n], 'w_mps': ys[n:2 * n],
            'side_w_mps': ys[3 * n + s:], 'wall_N': walls, 'detached_s': breaks}
