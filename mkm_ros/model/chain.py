"""Lumped-mass chains: the paper's 7-mass Multiple Kelvin Model and smaller presets.

A chain is a value: masses (kg) ordered from the vehicle body (index 0, rear) to the front
mass that meets the barrier (index N-1), and N-1 Kelvin elements, element i joining mass i and
mass i+1. The stiffness k_i (N/m) and damping c_i (N·s/m) are the parameters that are fitted, so
they are passed to the simulation separately (many sets at once) rather than stored here.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mkm_ros.errors import InputError

# Table 1 of the seed paper (Perodua Myvi, 1320 kg), rear to front.
PAPER_MASS_NAMES = ('vehicle_body', 'firewall', 'subframes', 'engine_and_mount',
                    'transmission_and_mount', 'longitudinal_beam', 'radiator_and_bumper')
PAPER_MASSES_KG = (900.0, 100.0, 50.0, 180.0, 40.0, 45.0, 5.0)
PAPER_K_INIT = (30e3, 600e3, 800e3, 100e3, 500e3, 90e3)   # N/m, Table 1
PAPER_C_INIT = (70e3, 10e3, 6e3, 10e3, 80e3, 70e3)        # N·s/m, Table 1
PAPER_K_OPT = (33.27e3, 93.63e3, 99.78e3, 50.00e3, 95.92e3, 93.14e3)  # N/m, Table 2
PAPER_C_OPT = (44.36e3, 89.25e3, 62.55e3, 50.00e3, 50.00e3, 100.00e3)  # N·s/m, Table 2

# A light contact plate lets the single Kelvin model use the same chain code: while it rests on
# the barrier it is held there, so the loading phase is exactly one mass on one Kelvin element.
_PLATE_FRACTION = 0.005


@dataclass(frozen=True)
class Chain:
    """Masses of a lumped-mass chain, rear (vehicle body) first, front (barrier side) last."""

    masses_kg: tuple[float, ...]
    names: tuple[str, ...]
    preset: str = 'custom'

    def __post_init__(self):
        m = np.asarray(self.masses_kg, dtype=float)
        if m.ndim != 1 or m.size < 2:
            raise InputError(f'model.masses_kg: need at least 2 masses (got {m.size})')
        if not np.all(np.isfinite(m)):
            raise InputError('model.masses_kg: values must be finite numbers')
        bad = np.flatnonzero(m <= 0)
        if bad.size:
            raise InputError(f'model.masses_kg: mass m{bad[0] + 1} must be > 0 '
                             f'(got {m[bad[0]]:g})')
        if len(self.names) != m.size:
            raise InputError(f'model.mass_names: {len(self.names)} names for {m.size} masses')

    @property
    def n_masses(self) -> int:
        return len(self.masses_kg)

    @property
    def n_elements(self) -> int:
        return len(self.masses_kg) - 1

    @property
    def total_mass_kg(self) -> float:
        return float(sum(self.masses_kg))

    @property
    def m(self) -> np.ndarray:
        """Masses as an array, kg."""
        return np.asarray(self.masses_kg, dtype=float)

    def scaled_to(self, total_mass_kg: float) -> 'Chain':
        """Return the chain with the same mass proportions, masses summing to ``total_mass_kg``."""
        if not np.isfinite(total_mass_kg) or total_mass_kg <= 0:
            raise InputError(f'test_mass_kg: must be > 0 (got {total_mass_kg})')
        f = total_mass_kg / self.total_mass_kg
        return Chain(tuple(float(x) * f for x in self.masses_kg), self.names, self.preset)

    def parameter_names(self) -> list[str]:
        """Names of the fitted parameters in vector order: k1..kE then c1..cE."""
        e = self.n_elements
        return [f'k{i + 1}' for i in range(e)] + [f'c{i + 1}' for i in range(e)]


def mkm7() -> Chain:
    """Return the paper's seven-mass Multiple Kelvin Model (Table 1 masses, 1320 kg)."""
    return Chain(PAPER_MASSES_KG, PAPER_MASS_NAMES, 'mkm7')


def single_kelvin(total_mass_kg: float = sum(PAPER_MASSES_KG)) -> Chain:
    """One mass on one Kelvin element (the classic Kelvin crash model), as a 2-node chain."""
    plate = total_mass_kg * _PLATE_FRACTION
    return Chain((total_mass_kg - plate, plate), ('vehicle_body', 'contact_plate'),
                 'single_kelvin')


def two_mass(total_mass_kg: float = sum(PAPER_MASSES_KG)) -> Chain:
    """Body and front structure (engine, beams, bumper) with one Kelvin element between them.

    The split keeps the paper's proportions: m1 is the body, the rest lumps into the front mass.
    """
    body = PAPER_MASSES_KG[0] / sum(PAPER_MASSES_KG) * total_mass_kg
    return Chain((body, total_mass_kg - body), ('vehicle_body', 'front_structure'), 'two_mass')


PRESETS = {'mkm7': mkm7, 'single_kelvin': single_kelvin, 'two_mass': two_mass}


def preset(name: str) -> Chain:
    """Chain by preset name (``mkm7``, ``single_kelvin``, ``two_mass``)."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise InputError(f"model.preset: unknown preset '{name}' "
                         f"(known: {', '.join(PRESETS)})") from None
