"""The objective: one definition of ``error`` over one or several measured signals.

The same definition serves every front: mkm fit, the ROS optimizer, the diagnosis.

Signals (names used in config, JSON and CONTRACTS.md), model side -> data side:
  body_accel     m1's acceleration, m/s²            <- the body accelerometers (ACD accel)
  barrier_force  sum of m_i·a_i over the chain, N   <- the summed barrier load cells (barrier
                 (= minus the force of the front     scenario only; SAE X of the car: negative
                 element on the held front mass)     while the barrier pushes the car back)
  engine_accel   the engine mass' acceleration,     <- the engine accelerometer
                 m/s² (``engine_index``: mkm7 m4,
                 two_mass m2; single_kelvin has none)
  deformation    the body's travel since contact, m <- ACD deformation (crush)
Each model signal is CFC filtered like its data channel (class from the ACD metadata
``accel_cfc``, ``barrier_force_cfc``, ``engine_accel_cfc``) when the model grid is fine enough
for that class (J211: sampling >= 6x the -3 dB frequency), else left unfiltered; deformation is
never filtered.

Normalisation: with RMSE_s the RMSE of signal s over its scored samples and RMS_s the RMS of
its data there,

    error = RMS_body · sqrt( sum_s w_s · (RMSE_s / RMS_s)² )      [m/s²]

so each signal counts by its relative misfit (no unit dominates) and the figure reads as a body
acceleration RMSE: with body_accel alone (a record without load cells, or barrier_force
weighted 0) it IS the RMSE of the body acceleration. By default body_accel and barrier_force
weigh 1 each (``config``). It is a sum of squares: ``residuals`` returns the vector r with
|r|² = error², which the least-squares polish minimises.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mkm_ros.errors import InputError
from mkm_ros.model.result import total_force
from mkm_ros.signals.cfc import (CFC_CLASSES, MIN_RATE_PER_3DB, MINUS_3DB_RATIO,
                                 filter_model_pulse)

SIGNALS = ('body_accel', 'barrier_force', 'engine_accel', 'deformation')
UNITS = {'body_accel': 'm/s²', 'barrier_force': 'N', 'engine_accel': 'm/s²', 'deformation': 'm'}
CFC_KEYS = {'body_accel': 'accel_cfc', 'barrier_force': 'barrier_force_cfc',
            'engine_accel': 'engine_accel_cfc'}
# the engine mass of each preset: (masses of the preset, 0-based index of the engine mass)
ENGINE_MASS = {'mkm7': (7, 3), 'two_mass': (2, 1)}


@dataclass(frozen=True)
class SignalTarget:
    """One measured signal on the model grid.

    data: (T,) in the signal's SI unit; mask: (T,) samples scored (inside the window and
    inside the channel's valid record); scale: RMS of data over mask (> 0); cfc: class the
    model is filtered with (None: unfiltered); zero_samples: model-grid steps of the channel's
    record before t = 0, on whose mean the data are zeroed (J211: the pre-trigger bias removed).
    """

    name: str
    data: np.ndarray
    mask: np.ndarray
    scale: float
    cfc: int | None
    zero_samples: int = 0

    @property
    def unit(self) -> str:
        return UNITS[self.name]


def model_cfc(cfc_text, dt_s: float) -> int | None:
    """Return the CFC class to filter a model signal with.

    The data channel's class (metadata text) when the model grid (dt_s, s) is fine enough for
    it, else None (the model signal is left unfiltered).
    """
    try:
        cfc = int(float(cfc_text)) if cfc_text not in (None, '') else None
    except (ValueError, OverflowError):  # the ACD readers refuse these; programmatic data
        return None
    if cfc not in CFC_CLASSES or 1.0 / dt_s < MIN_RATE_PER_3DB * MINUS_3DB_RATIO * cfc:
        return None
    return cfc


def engine_index(chain, override: int = 0) -> int | None:
    """Return the 0-based index of the engine mass of ``chain``, or None.

    ``override`` (1-based, 0 = automatic) wins, else a mass named 'engine...' (mkm7: m4
    engine_and_mount), else the preset's when the chain has the preset's masses (two_mass: m2
    front_structure, which holds the engine), else None.
    """
    if override:
        if not 1 <= override <= chain.n_masses:
            raise InputError(f'model.engine_mass: m{override} is not a mass of the '
                             f'{chain.n_masses}-mass chain')
        return override - 1
    for i, name in enumerate(chain.names):
        if 'engine' in name:
            return i
    count, index = ENGINE_MASS.get(chain.preset, (0, None))
    return index if chain.n_masses == count else None


@dataclass(frozen=True)
class Objective:
    """Weighted, normalised multi-signal least squares (module docstring).

    signals: the scored signals (weight > 0), body_accel first; weights: {name: w}; masses_kg:
    the chain's masses (barrier force = sum m_i a_i); engine: engine mass index or None;
    dt_s: model grid step, s.
    """

    signals: tuple[SignalTarget, ...]
    weights: dict
    masses_kg: np.ndarray
    engine: int | None
    dt_s: float
    reference_scale: float  # RMS of the body acceleration data, m/s²

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.signals]

    @property
    def body_outputs(self) -> bool:
        """Whether ``outputs='body'`` gives all it scores (body, force, engine acceleration).

        Those channels of a BodyResponse (the engine's with ``engine=self.engine``) are bit for
        bit those of a full SimResult (its crush is summed otherwise, equal to about 1e-13 m
        only: a weighted deformation reads every mass).
        """
        return set(self.names) <= {'body_accel', 'barrier_force', 'engine_accel'}

    def _project(self, name: str, a: np.ndarray) -> np.ndarray:
        """Signal ``name`` (P, T) of accelerations a (P, T, N): a body, force or engine curve."""
        if name == 'body_accel':
            return a[..., 0]
        if name == 'barrier_force':
            return total_force(a, self.masses_kg)
        if name == 'engine_accel':
            return a[..., self.engine]
        raise KeyError(name)

    def _zero(self, name: str, lead: np.ndarray | None,
              samples: int | None = None) -> np.ndarray | float:
        """Return the (P, 1) zero of signal ``name`` of a response moving (``lead``) before 0.

        Crash data are zeroed on the mean of their record before t = 0 (SAE J211: the
        pre-trigger bias removed), which holds the start of a pulse whose contact came before
        it: the model is zeroed on the same ``samples`` steps (None: the scored signal's
        ``SignalTarget.zero_samples``), so that the two are compared as processed alike. 0 when
        the model is at rest before t = 0 or the data have no record there.
        """
        if samples is None:
            samples = next((s.zero_samples for s in self.signals if s.name == name), 0)
        if lead is None or not samples:
            return 0.0
        y = self._project(name, lead)
        return y[..., -samples:].sum(axis=-1, keepdims=True) / samples

    def model_signal(self, name: str, a: np.ndarray, deformation: np.ndarray | None = None,
                     cfc: int | None = None, lead: np.ndarray | None = None,
                     zero_samples: int | None = None) -> np.ndarray:
        """Return the model curve (P, T) of signal ``name``, filtered with ``cfc``.

        Computed from accelerations a (P, T, N), m/s², and the deformation (P, T), m; ``cfc`` None
        leaves it unfiltered. lead: the accelerations (P, L, N) before t = 0 of a response whose
        contact came before it (``SimResult.lead_a``), which the filter smears into t >= 0; the
        curve is then zeroed like its data (``_zero``, on ``zero_samples`` steps).
        """
        if name == 'deformation':
            return np.asarray(deformation)
        y = self._project(name, a)
        if cfc is not None:
            y = filter_model_pulse(y, self.dt_s, cfc,
                                   None if lead is None else self._project(name, lead))
        return y - self._zero(name, lead, zero_samples)

    def curves(self, a: np.ndarray, deformation: np.ndarray | None = None,
               lead: np.ndarray | None = None, force: np.ndarray | None = None,
               engine: np.ndarray | None = None) -> dict:
        """Return {name: (P, T)} the scored model signals, each filtered like its data.

        The signals of one CFC class go through one filter call. lead: as for ``model_signal``.
        force, engine: the (P, T) barrier force and engine acceleration when a holds the body
        alone (a BodyResponse's).
        """
        given = {'barrier_force': force, 'engine_accel': engine}

        def unfiltered(name):
            if given.get(name) is not None:
                return given[name]
            if name != 'body_accel' and a.shape[-1] != self.masses_kg.size:
                raise ValueError(f'a response of the body alone has no {name}')
            return self._project(name, a)

        raw = {s.name: (np.asarray(deformation) if s.name == 'deformation' else
                        unfiltered(s.name) - self._zero(s.name, lead))
               for s in self.signals if s.cfc is None}
        for cfc in {s.cfc for s in self.signals if s.cfc is not None}:
            names = [s.name for s in self.signals if s.cfc == cfc]
            leads = None if lead is None else np.concatenate([self._project(n, lead)
                                                              for n in names])
            rows = filter_model_pulse(np.concatenate([unfiltered(n) for n in names]),
                                      self.dt_s, cfc, leads)
            for n, part in zip(names, np.split(rows, len(names))):
                raw[n] = part - self._zero(n, lead)
        return {s.name: raw[s.name] for s in self.signals}

    def residuals_of(self, curves: dict, stable=None) -> np.ndarray:
        """Return the (P, N) weighted residual vectors, |r|² = error².

        Unstable rows get large finite values (100 x the data scale) so a least-squares step
        onto them is rejected.
        """
        parts = []
        for s in self.signals:
            f = np.sqrt(self.weights[s.name] / s.mask.sum()) * self.reference_scale / s.scale
            parts.append(f * (np.asarray(curves[s.name])[:, s.mask] - s.data[s.mask]))
        r = np.concatenate(parts, axis=1)
        bad = ~np.isfinite(r).all(axis=1)
        if stable is not None:
            bad |= ~np.asarray(stable, bool)
        if bad.any():
            r[bad] = 100.0 * self.reference_scale
        return r

    def errors_of(self, curves: dict, stable) -> np.ndarray:
        """(P,) error, m/s²; unstable or non-finite sets score +inf."""
        r = self.residuals_of(curves)
        err = np.sqrt(np.sum(r * r, axis=1))
        return np.where(np.asarray(stable, bool) & np.isfinite(err), err, np.inf)

    def rmse_of(self, curves: dict) -> dict:
        """{name: (P,)} plain RMSE of each scored signal, in its unit."""
        return {s.name: np.sqrt(np.mean((np.asarray(curves[s.name])[:, s.mask]
                                         - s.data[s.mask]) ** 2, axis=1))
                for s in self.signals}

    # -- on a SimResult of the chain -------------------------------------------------------
    def residuals(self, sim) -> np.ndarray:
        """(P, N) residual vectors of a chain SimResult (a BodyResponse if ``body_outputs``)."""
        return self.residuals_of(self.curves(_accel(sim), sim.deformation_m,
                                             getattr(sim, 'lead_a', None), *_body_extras(sim)),
                                 sim.stable)

    def errors(self, sim) -> np.ndarray:
        """(P,) errors, m/s², of a chain SimResult (a BodyResponse if ``body_outputs``)."""
        return self.errors_of(self.curves(_accel(sim), sim.deformation_m,
                                          getattr(sim, 'lead_a', None), *_body_extras(sim)),
                              sim.stable)


def _accel(sim) -> np.ndarray:
    """(P, T, N) accelerations of a SimResult; (P, T, 1), the body's, of a BodyResponse."""
    a = getattr(sim, 'a', None)
    return a if a is not None else sim.body_accel_mps2[..., None]


def build_objective(target, weights: dict, chain, scenario_kind: str, dt_s: float,
                    engine_mass: int = 0) -> Objective:
    """Build the objective of ``target`` (a ``problem.Target``) with ``weights`` {signal: w >= 0}.

    A weighted signal the data lack, or the scenario cannot produce (barrier force in the
    force scenario, engine acceleration of a chain without an engine mass), is an InputError
    naming ``objective.weights.<signal>``.
    """
    unknown = sorted(set(weights) - set(SIGNALS))
    if unknown:
        raise InputError(f'objective.weights.{unknown[0]}: unknown signal '
                         f'(known: {", ".join(SIGNALS)})')
    if weights.get('body_accel', 0.0) <= 0.0:
        raise InputError('objective.weights.body_accel: must be > 0 (the body acceleration is '
                         'the signal every error is expressed in)')
    engine = engine_index(chain, engine_mass)
    signals = []
    for name in SIGNALS:
        w = float(weights.get(name, 0.0))
        if w <= 0.0:
            continue
        where = f'objective.weights.{name}'
        if name not in target.signals:
            raise InputError(f'{where}: {target.source} has no {name} signal')
        if name == 'barrier_force' and scenario_kind != 'barrier':
            raise InputError(f'{where}: only the barrier scenario has a barrier force')
        if name == 'engine_accel' and engine is None:
            raise InputError(f'{where}: the {chain.preset} chain has no engine mass '
                             '(set model.engine_mass)')
        signals.append(target.signals[name])
    ref = target.signals['body_accel'].scale
    return Objective(tuple(signals), {s.name: float(weights[s.name]) for s in signals},
                     chain.m, engine, dt_s, ref)


def _body_extras(sim) -> tuple:
    """Return a BodyResponse's (P, T) barrier force and engine acceleration, (force, engine).

    (None, None) for a SimResult, whose accelerations give both.
    """
    if getattr(sim, 'a', None) is not None:
        return None, None
    return getattr(sim, 'total_force_N', None), getattr(sim, 'engine_accel_mps2', None)
