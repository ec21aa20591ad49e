"""Element force laws: the protocol the stepping integrator runs, and an adapter for old laws.

A law adds forces to the linear Kelvin chain (the diagnosis' missing effects). It is a small
object with a plain NumPy reference implementation and, optionally, the same function compiled
(its fast path). The integrator calls the law once per substep for the rows of its block (the
parameter sets it acts on), holds the forces it returns over the substep and integrates the
linear chain exactly.

Protocol (``ElementLaw``)::

    n_params: int                                   # parameters per row
    init_state(k, c, params) -> (R, n_state) array  # state at t = 0, float64, C order
    force(t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out, mass_out) -> None
    kernel: ``force`` (or its loop twin) compiled with LAW_SIGNATURE, or None

A law written as a class holds both as static methods of one module-level function::

    force = staticmethod(plastic_force)
    kernel = staticmethod(compile_law(plastic_force))

Arguments of ``force`` (R rows = parameter sets, N masses, E = N - 1 elements, SI units, SAE X
forward, all float64 2-D arrays in C order except the two scalars):

- ``t_s``: time at the start of the substep, s; ``h_s``: substep length, s.
- ``x``, ``v`` (R, N): mass displacements from the start position (m) and velocities (m/s).
- ``delta``, ``ddelta`` (R, E): element compressions x_i - x_(i+1) (m, > 0 crushed) and their
  rates (m/s, > 0 while being crushed).
- ``k``, ``c`` (R, E): the linear stiffness (N/m) and damping (N·s/m) of each element.
- ``params`` (R, n_params): the law's parameters (SI, the law documents them).
- ``state`` (R, n_state): the law's own state; it updates it in place (largest compression,
  permanent set, an extra degree of freedom it integrates over h_s, constants of the run).
- ``element_out`` (R, E): the law ADDS its extra compressive element force, N (acts on both
  masses of the element like k·delta + c·ddelta).
- ``mass_out`` (R, N): the law ADDS external forces on single masses along SAE X, N (e.g. the
  reaction of a body-mounted oscillator on m1).

``force`` must be written so that numba can compile it (NumPy array expressions, np.maximum,
np.minimum, np.where, np.abs, slicing, in-place updates, or plain loops; no Python objects).
Constants a law needs (its LawContext, the impact speed, ...) go into ``state`` at
``init_state``. The compiled and the NumPy path then compute the same law, and a test pins the
kernel to the reference bit for bit. A kernel may instead compile a twin of ``force`` written
as loops over rows and elements with the same scalar arithmetic (the library's laws do: each
array expression of ``force`` allocates a temporary at every substep, which costs a compiled
call ten times the loop's time).

Choice of path: ``simulate_stepping`` runs its compiled loop when numba is available
(``mkm_ros.model.jit.compiled()``) and every law of the run has a kernel; otherwise the NumPy
loop, which calls ``force``. Old-style laws (``init_state(n_sets, n_elements)`` returning a dict,
``extra_force(delta, ddelta, k, c, params, state)`` returning (R, E) forces) are wrapped by
``LegacyLaw`` and always run on the NumPy loop.
"""
from __future__ import annotations

from typing import Callable, Protocol

import numpy as np

from mkm_ros.model import jit


def _signature():
    t = jit.types()
    if t is None:
        return None
    arr = t.Array(t.float64, 2, 'C')
    return t.void(t.float64, t.float64, arr, arr, arr, arr, arr, arr, arr, arr, arr, arr)


LAW_SIGNATURE = _signature()


def compile_law(force: Callable) -> Callable | None:
    """Return the fast path of a law: ``force`` compiled for LAW_SIGNATURE, cached on disk.

    ``force`` is a module-level function; None where numba is not installed.
    """
    if LAW_SIGNATURE is None:
        return None
    return jit.njit(LAW_SIGNATURE)(force)


class ElementLaw(Protocol):
    """An element force law run by the stepping integrator (see the module docstring)."""

    n_params: int
    kernel: Callable | None

    def init_state(self, k: np.ndarray, c: np.ndarray, params: np.ndarray) -> np.ndarray: ...

    def force(self, t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out,
              mass_out) -> None: ...


class LegacyLaw:
    """Adapter for a law of the first protocol: NumPy loop only.

    The protocol: ``init_state(n_sets, n_elements)`` -> dict,
    ``extra_force(delta, ddelta, k, c, params, state)`` -> (R, E) N.
    """

    kernel = None

    def __init__(self, law):
        self.law = law
        self.n_params = law.n_params
        self._state: dict | None = None

    def init_state(self, k, c, params):
        self._state = self.law.init_state(k.shape[0], k.shape[1])
        return np.zeros((k.shape[0], 0))

    def force(self, t_s, h_s, x, v, delta, ddelta, k, c, params, state, element_out, mass_out):
        element_out += self.law.extra_force(delta, ddelta, k, c, params, self._state)


def kernel_of(law) -> Callable | None:
    """Return the compiled kernel of a protocol law, or None.

    Unbound if it was stored as a plain class attribute.
    """
    kernel = getattr(law, 'kernel', None)
    return getattr(kernel, '__func__', kernel)


def as_law(law) -> ElementLaw:
    """``law`` itself when it follows the protocol, else wrapped by ``LegacyLaw``."""
    if hasattr(law, 'force'):
        return law
    if hasattr(law, 'extra_force'):
        return LegacyLaw(law)
    raise TypeError(f'{law!r}: not an element law (needs force or extra_force)')
