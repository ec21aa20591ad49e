"""Dense linear algebra on groups of LANES = 8 small matrices at once, compiled (numba).

A group stores its matrices as (S, C, LANES) arrays (row, column, lane; C = S rounded up to a
multiple of 4, the extra columns zero) so that one vector instruction serves all eight lanes.
``mat_vec`` is the hand-unrolled kernel (products of matrix and vector; ``mat_mul`` takes the
rows of a matrix product two at a time in the same order); ``expm_levels`` builds
exp(A h / 2**j) from them. A lane's
arithmetic never depends on the other lanes (per-lane scaling and squaring), so a matrix gets
the same bits in any lane of any group.
"""
from __future__ import annotations

import math

import numpy as np

from mkm_ros.model.jit import njit, uint64

LANES = 8
THETA = 0.5  # 1-norm of the scaled matrix the Taylor polynomial is evaluated on
TAYLOR = tuple(1.0 / math.factorial(j) for j in range(15)) + (0.0,)  # degree 14, padded to 16


@njit
def padded(s):
    """Columns of a group matrix with s rows: s rounded up to a multiple of 4."""
    return -(-s // 4) * 4


@njit(error_model='numpy', fastmath={'contract'})
def mat_vec(m_t, vec, out, rows, cols):
    """Write out = M vec in every lane.

    out[i, lane] = sum_q m_t[q, i, lane] vec[q, lane] for q < rows, i < cols (a multiple of 4),
    on flat C-order arrays (rows, cols, LANES), (rows, LANES), (cols, LANES). Four outputs at a
    time, each a tuple of its LANES lanes (``_lanes``, ``_fma``, ``_store``: inlined, written
    out lane by lane with unsigned offsets): the accumulators stay in vector registers (numba's
    own loops would keep them in memory, three times slower). fastmath only contracts a*b + c
    into one fused multiply-add, the same instruction in every lane.
    """
    for ib in range(0, cols, 4):
        a0 = a1 = a2 = a3 = _ZERO
        for q in range(rows):
            v = _lanes(vec, uint64(q * LANES))
            mo = uint64((q * cols + ib) * LANES)
            a0 = _fma(a0, m_t, mo, v)
            a1 = _fma(a1, m_t, mo + uint64(LANES), v)
            a2 = _fma(a2, m_t, mo + uint64(2 * LANES), v)
            a3 = _fma(a3, m_t, mo + uint64(3 * LANES), v)
        oo = uint64(ib * LANES)
        _store(out, oo, a0)
        _store(out, oo + uint64(LANES), a1)
        _store(out, oo + uint64(2 * LANES), a2)
        _store(out, oo + uint64(3 * LANES), a3)


_ZERO = (0.0,) * LANES


@njit(inline='always')
def _lanes(arr, o):
    """Return the LANES values arr[o], arr[o + 1], ... as a tuple (one vector register)."""
    return (arr[o], arr[o + uint64(1)], arr[o + uint64(2)], arr[o + uint64(3)],
            arr[o + uint64(4)], arr[o + uint64(5)], arr[o + uint64(6)], arr[o + uint64(7)])


@njit(inline='always')
def _fma(acc, m_t, o, v):
    """Return acc + m_t[o:o + LANES] * v lane by lane (a fused multiply-add in mat_vec)."""
    m = _lanes(m_t, o)
    return (acc[0] + m[0] * v[0], acc[1] + m[1] * v[1], acc[2] + m[2] * v[2],
            acc[3] + m[3] * v[3], acc[4] + m[4] * v[4], acc[5] + m[5] * v[5],
            acc[6] + m[6] * v[6], acc[7] + m[7] * v[7])


@njit(inline='always')
def _store(out, o, acc):
    """Write the LANES values of acc to out[o], out[o + 1], ..."""
    out[o] = acc[0]
    out[o + uint64(1)] = acc[1]
    out[o + uint64(2)] = acc[2]
    out[o + uint64(3)] = acc[3]
    out[o + uint64(4)] = acc[4]
    out[o + uint64(5)] = acc[5]
    out[o + uint64(6)] = acc[6]
    out[o + uint64(7)] = acc[7]


@njit(error_model='numpy')
def mat_mul(a, b, out):
    """Write out = a @ b in every lane, for (S, C, LANES) groups.

    Only the first S columns of a count; out's extra columns come out zero when b's are. Two
    rows of out at a time (``_two_rows``), so that they share the loads of b; every element
    is still summed in the order of ``mat_vec`` (the same bits).
    """
    s, cols = a.shape[0], a.shape[1]
    bf = b.reshape(-1)
    for i in range(0, s - 1, 2):
        _two_rows(bf, a[i].reshape(-1), a[i + 1].reshape(-1), out[i].reshape(-1),
                  out[i + 1].reshape(-1), s, cols)
    if s % 2:
        mat_vec(bf, a[s - 1].reshape(-1), out[s - 1].reshape(-1), s, cols)


@njit(error_model='numpy', fastmath={'contract'})
def _two_rows(m_t, va, vb, oa, ob, rows, cols):
    """Write oa = M va and ob = M vb in every lane (``mat_vec`` twice, M's loads shared)."""
    for ib in range(0, cols, 4):
        a0 = a1 = a2 = a3 = b0 = b1 = b2 = b3 = _ZERO
        for q in range(rows):
            x = _lanes(va, uint64(q * LANES))
            y = _lanes(vb, uint64(q * LANES))
            mo = uint64((q * cols + ib) * LANES)
            a0 = _fma(a0, m_t, mo, x)
            b0 = _fma(b0, m_t, mo, y)
            a1 = _fma(a1, m_t, mo + uint64(LANES), x)
            b1 = _fma(b1, m_t, mo + uint64(LANES), y)
            a2 = _fma(a2, m_t, mo + uint64(2 * LANES), x)
            b2 = _fma(b2, m_t, mo + uint64(2 * LANES), y)
            a3 = _fma(a3, m_t, mo + uint64(3 * LANES), x)
            b3 = _fma(b3, m_t, mo + uint64(3 * LANES), y)
        oo = uint64(ib * LANES)
        _store(oa, oo, a0)
        _store(oa, oo + uint64(LANES), a1)
        _store(oa, oo + uint64(2 * LANES), a2)
        _store(oa, oo + uint64(3 * LANES), a3)
        _store(ob, oo, b0)
        _store(ob, oo + uint64(LANES), b1)
        _store(ob, oo + uint64(2 * LANES), b2)
        _store(ob, oo + uint64(3 * LANES), b3)


@njit(error_model='numpy')
def expm_levels(a, h, levels, out, work):
    """Write out[j] = expm(a h / 2**j), j = 0..levels, of an (S, C, LANES) group.

    work: (>= 6, S, C, LANES) scratch. Taylor polynomial of degree 14 (Paterson-Stockmeyer) on
    a scaled by 2**-s per lane so that its 1-norm is <= THETA (truncation < 1e-16), squared
    back per lane, then squared level by level: the binary fractions of the step come for free.
    """
    s = a.shape[0]
    x, x2, x3, x4, acc, tmp = work[0], work[1], work[2], work[3], work[4], work[5]
    scale = h / 2.0 ** levels
    squarings = np.zeros(LANES, dtype=np.int64)
    for lane in range(LANES):
        norm = 0.0
        for j in range(s):
            col = 0.0
            for i in range(s):
                col += abs(a[i, j, lane])
            norm = max(norm, col * scale)
        while norm > THETA:
            norm *= 0.5
            squarings[lane] += 1
        f = scale / 2.0 ** squarings[lane]
        for i in range(s):
            for j in range(a.shape[1]):
                x[i, j, lane] = a[i, j, lane] * f
    mat_mul(x, x, x2)
    mat_mul(x2, x, x3)
    mat_mul(x2, x2, x4)
    for q in range(3, -1, -1):  # sum of x^j / j! as blocks of four terms, Horner in x^4
        if q < 3:
            mat_mul(x4, acc, tmp)
        c0, c1, c2, c3 = TAYLOR[4 * q], TAYLOR[4 * q + 1], TAYLOR[4 * q + 2], TAYLOR[4 * q + 3]
        for i in range(s):
            for j in range(a.shape[1]):
                for lane in range(LANES):
                    val = c1 * x[i, j, lane] + c2 * x2[i, j, lane] + c3 * x3[i, j, lane]
                    if i == j:
                        val += c0
                    acc[i, j, lane] = val if q == 3 else tmp[i, j, lane] + val
    for it in range(squarings.max()):
        mat_mul(acc, acc, tmp)
        for i in range(s):  # loops, not a view per lane: the lanes that still square take it
            for j in range(a.shape[1]):
                for lane in range(LANES):
                    if squarings[lane] > it:
                        acc[i, j, lane] = tmp[i, j, lane]
    out[levels] = acc
    for j in range(levels - 1, -1, -1):
        mat_mul(out[j + 1], out[j + 1], out[j])
