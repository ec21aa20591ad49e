"""Linear algebra of the Kelvin chain for a batch of parameter sets.

Checks, system matrices, matrix exponentials.

Equations of motion (seed paper, Eqs. 7-13), written with SAE X forward and element compression
``delta_i = x_i - x_(i+1)`` and compressive element force ``F_i = k_i delta_i + c_i ddelta_i``::

    m_1 a_1 = -F_1
    m_i a_i =  F_(i-1) - F_i
    m_N a_N =  F_(N-1) + F_front

The paper's equations are these with the axis reversed (its F pushes the front mass into the
car); the physics is identical and the signs here match SAE crash data.
"""
from __future__ import annotations

import numpy as np

from mkm_ros.errors import InputError

# [13/13] Pade coefficients of exp (Higham 2005)
_PADE13 = (64764752532480000., 32382376266240000., 7771770303897600., 1187353796428800.,
           129060195264000., 10559470521600., 670442572800., 33522128640., 1323241920.,
           40840800., 960960., 16380., 182., 1.)
_THETA13 = 5.371920351148152


def as_batch(k, c, n_elements: int) -> tuple[np.ndarray, np.ndarray]:
    """k, c as (P, E) float arrays; a single set may be given as (E,)."""
    k = np.atleast_2d(np.asarray(k, dtype=float))
    c = np.atleast_2d(np.asarray(c, dtype=float))
    if k.shape != c.shape or k.shape[1] != n_elements:
        raise InputError(f'parameters: need k and c of {n_elements} elements each '
                         f'(got k {k.shape[1:]}, c {c.shape[1:]})')
    return k, c


def checked_batch(k, c, n_elements: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (k, c, valid): k, c as (P, E) C-ordered arrays, invalid sets replaced by ones.

    An invalid set (a k <= 0, a c < 0 or a non-finite value) is replaced by ones so it
    integrates harmlessly; valid (P,) marks the others. The one place that decides what a
    valid Kelvin element is.
    """
    k, c = as_batch(k, c, n_elements)
    valid = np.all(np.isfinite(k) & np.isfinite(c) & (k > 0) & (c >= 0), axis=1)
    k = np.ascontiguousarray(np.where(valid[:, None], k, 1.0))
    c = np.ascontiguousarray(np.where(valid[:, None], c, 1.0))
    return k, c, valid


def system_matrices(m: np.ndarray, k: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Return A (P, 2N, 2N) of the free chain for state [x, v]: dz/dt = A z + B f, B = [0; 1/m]."""
    p, e = k.shape
    n = e + 1
    stiff = np.zeros((p, n, n))
    damp = np.zeros((p, n, n))
    idx = np.arange(e)
    for mat, val in ((stiff, k), (damp, c)):
        mat[:, idx, idx] += val
        mat[:, idx + 1, idx + 1] += val
        mat[:, idx, idx + 1] -= val
        mat[:, idx + 1, idx] -= val
    a = np.zeros((p, 2 * n, 2 * n))
    a[:, :n, n:] = np.eye(n)
    a[:, n:, :n] = -stiff / m[:, None]
    a[:, n:, n:] = -damp / m[:, None]
    return a


def hold_front(a: np.ndarray) -> np.ndarray:
    """Return the matrices of the contact mode.

    The barrier holds the front mass, so the rows of its position and velocity vanish (works on
    [x, v] states, with or without appended inputs).
    """
    n = a.shape[-2] // 2
    held = a.copy()
    held[..., [n - 1, 2 * n - 1], :] = 0.0
    return held


def expm_batch(a: np.ndarray) -> np.ndarray:
    """Matrix exponential of a stack (P, S, S).

    Scaling and squaring with a [13/13] Pade approximant (Higham 2005), vectorised over the
    stack (scipy's expm loops over it). The squarings are chosen per matrix, so a parameter set
    gets the same bits alone or in any batch.
    """
    b = _PADE13
    norm = np.abs(a).sum(axis=-2).max(axis=-1)
    with np.errstate(divide='ignore'):
        squarings = np.maximum(0, np.ceil(np.log2(norm / _THETA13))).astype(int)
    a = a / (2.0 ** squarings)[:, None, None]
    eye = np.broadcast_to(np.eye(a.shape[-1]), a.shape)
    a2 = a @ a
    a4 = a2 @ a2
    a6 = a4 @ a2
    u = a @ (a6 @ (b[13] * a6 + b[11] * a4 + b[9] * a2) + b[7] * a6 + b[5] * a4 + b[3] * a2
             + b[1] * eye)
    v = a6 @ (b[12] * a6 + b[10] * a4 + b[8] * a2) + b[6] * a6 + b[4] * a4 + b[2] * a2 + b[0] * eye
    r = np.linalg.solve(v - u, v + u)
    for j in range(int(squarings.max(initial=0))):
        sel = squarings > j
        r[sel] = r[sel] @ r[sel]
    return r


def input_matrix(m: np.ndarray, k: np.ndarray, c: np.ndarray, held: bool) -> np.ndarray:
    """Return the (P, 3N, 3N) generator of [x, v, u] with mass forces u (N, SAE X) held.

    expm of it times h is [[Phi, Gamma], [0, I]]. held: the contact mode (front mass held by
    the barrier).
    """
    p, e = k.shape
    n = e + 1
    s = 2 * n
    aug = np.zeros((p, s + n, s + n))
    aug[:, :s, :s] = system_matrices(m, k, c)
    aug[:, n:s, s:] = np.diag(1.0 / m)
    if held:
        aug[:, :s] = hold_front(aug[:, :s])
    return aug


def step_matrices(m: np.ndarray, k: np.ndarray, c: np.ndarray, h_s: float,
                  held: bool) -> np.ndarray:
    """Return [Phi | Gamma] (P, 2N, 3N) of one step h_s with mass forces u held over it.

    z(t + h) = Phi z(t) + Gamma u (see ``input_matrix``).
    """
    s = 2 * (k.shape[1] + 1)
    return expm_batch(input_matrix(m, k, c, held) * h_s)[:, :s, :]
