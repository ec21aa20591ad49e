"""A measured channel as a value: samples in SI on the test's time grid, with what they are.

Readers return one ``Signal`` per physical channel they use (each body accelerometer, the
engine accelerometers, the summed barrier force), so consumers can compare redundant sensors
(the diagnosis' noise floor) or trace a figure back to its channel numbers.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KINDS = ('body_accel', 'engine_accel', 'barrier_force')
SAE_X = 'SAE X forward: negative while the car decelerates / is pushed rearwards'


@dataclass(frozen=True)
class Signal:
    """One channel (or a sum of channels) on the AcdData time grid.

    kind: 'body_accel', 'engine_accel' or 'barrier_force'. t_s: (T,) s, the AcdData's grid.
    values: (T,) in ``unit`` (m/s² or N), NaN where the channel has no valid data (e.g. an
    accelerometer that failed mid-test).
    cfc: SAE J211 class the values were filtered with (None: raw). channels: source channel
    (curve) numbers. location: sensor attachment code (e.g. FLLR); status: 'P' primary or 'R'
    redundant; description: the source's own text. Bias (pre-trigger mean) removed.
    """

    kind: str
    t_s: np.ndarray
    values: np.ndarray
    unit: str
    cfc: int | None
    channels: tuple[int, ...]
    location: str = ''
    status: str = 'P'
    description: str = ''
    sign: str = SAE_X

    @property
    def name(self) -> str:
        """e.g. 'body_accel_093' or 'barrier_force_107-627' (kind and channel numbers)."""
        if not self.channels:
            return self.kind
        if len(self.channels) == 1:
            return f'{self.kind}_{self.channels[0]:03d}'
        return f'{self.kind}_{self.channels[0]:03d}-{self.channels[-1]:03d}'

    @property
    def label(self) -> str:
        """e.g. 'curves 099,100': the source channels in words."""
        return 'curves ' + ','.join(f'{c:03d}' for c in self.channels)

    @property
    def valid(self) -> np.ndarray:
        """(T,) bool: samples with valid data."""
        return np.isfinite(self.values)

    def select(self, keep: np.ndarray) -> 'Signal':
        """Return the same channel on a subset of the samples."""
        return Signal(self.kind, self.t_s[keep], self.values[keep], self.unit, self.cfc,
                      self.channels,
                      self.location, self.status, self.description, self.sign)

    def describe(self) -> dict:
        """JSON-ready description (no samples)."""
        valid = self.valid
        return {'name': self.name, 'kind': self.kind, 'unit': self.unit, 'cfc': self.cfc,
                'channels': list(self.channels), 'location': self.location,
                'status': self.status, 'description': self.description, 'sign': self.sign,
                'valid_samples': int(valid.sum())}
