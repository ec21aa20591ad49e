"""The response of a batch simulation as one named object: ``SimResult``.

Channels are labelled like python-control's time responses: the mass names come from the chain
(m1 = the vehicle body, rear, .. mN = the front mass at the barrier), the units are SI and the
signs SAE X forward (body acceleration negative while the car decelerates). ``as_table`` and
``to_csv`` give one parameter set as the columns ``t_s, x1_m, v1_mps, a1_mps2, ...,
deformation_m`` that ``mkm simulate`` writes.
"""
from __future__ import annotations

import io
import os
import tempfile
from dataclasses import dataclass, field

import numpy as np

from mkm_ros.model.chain import Chain
from mkm_ros.model.scenario import Scenario

UNITS = {'t': 's', 'x': 'm', 'v': 'm/s', 'a': 'm/s²', 'deformation': 'm', 'element_force': 'N'}
_COLUMN_UNITS = {'x': 'm', 'v': 'mps', 'a': 'mps2'}  # unit suffixes of the CSV column names


def crush_m(x: np.ndarray, kind: str) -> np.ndarray:
    """Crush from mass displacements x (..., N), m, positive.

    barrier: the body's travel x_1 since first contact, which is what integrating the body
    accelerometer twice gives and what ACD deformation is; it equals x_1 - x_N while the front
    rests on the barrier and stays comparable after the front leaves it. force: x_1 - x_N.
    """
    return x[..., 0] if kind == 'barrier' else x[..., 0] - x[..., -1]


def total_force(a: np.ndarray, masses_kg: np.ndarray) -> np.ndarray:
    """Return sum_i m_i a_i of accelerations a (..., N), N: the barrier's force on the chain.

    Summed mass by mass from m1, left to right, so the compiled body path
    (``exact_kernel``), which writes it without the accelerations, gets the same bits.
    """
    out = a[..., 0] * masses_kg[0]
    for i in range(1, a.shape[-1]):
        out = out + a[..., i] * masses_kg[i]
    return out


@dataclass
class BodyResponse:
    """What an objective reads of P responses (``simulate(..., outputs='body')``).

    The body acceleration (P, T), m/s², SAE X (negative while decelerating), the crush (P, T),
    m (see ``crush_m``), contact (P, T) and stable (P,), on the grid t_s, and the total force
    (P, T), N (``total_force``: the barrier force in the barrier scenario), and where asked
    for, one more mass' acceleration (P, T), m/s² (the engine accelerometer's). Duck-types the
    properties of SimResult a score uses.
    """

    t_s: np.ndarray
    body_accel_mps2: np.ndarray
    deformation_m: np.ndarray
    contact: np.ndarray
    stable: np.ndarray
    chain: Chain
    scenario: Scenario
    total_force_N: np.ndarray | None = None
    engine_accel_mps2: np.ndarray | None = None


@dataclass
class SimResult:
    """Responses of P parameter sets on T output samples of N masses (SI, SAE X forward).

    x: displacement from the start position, m; v: velocity, m/s; a: acceleration, m/s²;
    all (P, T, N). contact: front mass held by the barrier, (P, T). stable: (P,) False where
    the parameters were invalid or the integration blew up (their arrays are then zero).
    element_force: (P, T, E) compressive element forces, N (stepping integrator only).
    """

    t_s: np.ndarray
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    contact: np.ndarray
    stable: np.ndarray
    chain: Chain
    scenario: Scenario
    element_force: np.ndarray | None = field(default=None, repr=False)
    # (P, L, N) accelerations on the L output steps before t = 0, oldest first, where contact
    # came before t = 0 (a time offset below 0); None: no motion but constant speed before it
    lead_a: np.ndarray | None = field(default=None, repr=False)

    @property
    def mass_names(self) -> tuple[str, ...]:
        """Names of the masses, rear (m1, the vehicle body) to front (mN)."""
        return tuple(self.chain.names)

    @property
    def body_accel_mps2(self) -> np.ndarray:
        """Acceleration of m1, the vehicle body, (P, T); negative while decelerating."""
        return self.a[..., 0]

    @property
    def deformation_m(self) -> np.ndarray:
        """Crush as crash data measure it (P, T), m: see ``crush_m``."""
        return crush_m(self.x, self.scenario.kind)

    def compression_m(self) -> np.ndarray:
        """Element compressions delta_i = x_i - x_(i+1), (P, T, E)."""
        return self.x[..., :-1] - self.x[..., 1:]

    def labels(self) -> list[dict]:
        """One entry per CSV column: {column, quantity, mass (name or ''), unit}."""
        out = [{'column': 't_s', 'quantity': 't', 'mass': '', 'unit': UNITS['t']}]
        for i, name in enumerate(self.mass_names):
            for q in ('x', 'v', 'a'):
                out.append({'column': f'{q}{i + 1}_{_COLUMN_UNITS[q]}', 'quantity': q,
                            'mass': name, 'unit': UNITS[q]})
        out.append({'column': 'deformation_m', 'quantity': 'deformation', 'mass': '',
                    'unit': UNITS['deformation']})
        return out

    def as_table(self, index: int = 0) -> dict[str, np.ndarray]:
        """Return parameter set ``index`` as ordered columns {name: (T,) array}.

        t_s, then x, v, a of every mass (x1_m, v1_mps, a1_mps2, ...), then deformation_m.
        """
        cols = {'t_s': self.t_s}
        for i in range(self.x.shape[-1]):
            cols[f'x{i + 1}_m'] = self.x[index, :, i]
            cols[f'v{i + 1}_mps'] = self.v[index, :, i]
            cols[f'a{i + 1}_mps2'] = self.a[index, :, i]
        cols['deformation_m'] = self.deformation_m[index]
        return cols

    def csv_text(self, index: int = 0, comments=()) -> str:
        """``as_table(index)`` as CSV text: '# ' comment lines, a header, '%.9g' values."""
        cols = self.as_table(index)
        buf = io.StringIO()
        for line in comments:
            buf.write(f'# {line}\n')
        buf.write(','.join(cols) + '\n')
        np.savetxt(buf, np.column_stack(list(cols.values())), delimiter=',', fmt='%.9g')
        return buf.getvalue()

    def to_csv(self, path_or_buffer, index: int = 0, comments=()) -> None:
        """Write ``csv_text(index, comments)`` to a text buffer, or to a path atomically.

        Atomically: a temporary file beside it, then a rename.
        """
        text = self.csv_text(index, comments)
        if hasattr(path_or_buffer, 'write'):
            path_or_buffer.write(text)
            return
        path = os.fspath(path_or_buffer)
        fd, tmp = tempfile.mkstemp(prefix='.' + os.path.basename(path) + '.',
                                   dir=os.path.dirname(os.path.abspath(path)))
        try:
            with os.fdopen(fd, 'w') as f:
                f.write(text)
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise

    def body(self, engine: int | None = None) -> BodyResponse:
        """Return the objective's view of this result (with mass ``engine``'s acceleration)."""
        return BodyResponse(self.t_s, self.body_accel_mps2, self.deformation_m, self.contact,
                            self.stable, self.chain, self.scenario,
                            total_force(self.a, np.asarray(self.chain.m, float)),
                            None if engine is None else self.a[..., engine].copy())

    def rows(self, start: int, stop: int) -> 'SimResult':
        """Parameter sets start..stop-1 as a SimResult of their own (views)."""
        force = None if self.element_force is None else self.element_force[start:stop]
        lead = None if self.lead_a is None else self.lead_a[start:stop]
        return SimResult(self.t_s, self.x[start:stop], self.v[start:stop], self.a[start:stop],
                         self.contact[start:stop], self.stable[start:stop], self.chain,
                         self.scenario, force, lead)
