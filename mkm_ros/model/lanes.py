"""Dense linear algebra on groups of LANES = 8 small matrices at once, compiled (numba).

A group stores its matrices as (S, C, LANES) arrays (row, column, lane; C = S rounded up to a
multiple of 4, the extra columns zero) so that one vector instruction serves all eight lanes.
``mat_vec`` is the one hand-unrolled kernel (products of matrix and vector, and by rows the
matrix products of ``mat_mul``); ``expm_levels`` builds exp(A h / 2**j) from it. A lane's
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
    on flat C-order arrays (rows, cols, LANES), (rows, LANES), (cols, LANES). Written out lane
    by lane, four outputs at a time, with unsigned offsets: the accumulators stay in vector
    registers (numba's own loops would keep them in memory, three times slower). fastmath only
    contracts a*b + c into one fused multiply-add, the same instruction in every lane.
    """
    for ib in range(0, cols, 4):
        a00 = a01 = a02 = a03 = a04 = a05 = a06 = a07 = 0.0
        a10 = a11 = a12 = a13 = a14 = a15 = a16 = a17 = 0.0
        a20 = a21 = a22 = a23 = a24 = a25 = a26 = a27 = 0.0
        a30 = a31 = a32 = a33 = a34 = a35 = a36 = a37 = 0.0
        for q in range(rows):
            vo = uint64(q * LANES)
            mo = uint64((q * cols + ib) * LANES)
            v0 = vec[vo + uint64(0)]
            v1 = vec[vo + uint64(1)]
            v2 = vec[vo + uint64(2)]
            v3 = vec[vo + uint64(3)]
            v4 = vec[vo + uint64(4)]
            v5 = vec[vo + uint64(5)]
            v6 = vec[vo + uint64(6)]
            v7 = vec[vo + uint64(7)]
            a00 += m_t[mo + uint64(0)] * v0
            a01 += m_t[mo + uint64(1)] * v1
            a02 += m_t[mo + uint64(2)] * v2
            a03 += m_t[mo + uint64(3)] * v3
            a04 += m_t[mo + uint64(4)] * v4
            a05 += m_t[mo + uint64(5)] * v5
            a06 += m_t[mo + uint64(6)] * v6
            a07 += m_t[mo + uint64(7)] * v7
            a10 += m_t[mo + uint64(8)] * v0
            a11 += m_t[mo + uint64(9)] * v1
            a12 += m_t[mo + uint64(10)] * v2
            a13 += m_t[mo + uint64(11)] * v3
            a14 += m_t[mo + uint64(12)] * v4
            a15 += m_t[mo + uint64(13)] * v5
            a16 += m_t[mo + uint64(14)] * v6
            a17 += m_t[mo + uint64(15)] * v7
            a20 += m_t[mo + uint64(16)] * v0
            a21 += m_t[mo + uint64(17)] * v1
            a22 += m_t[mo + uint64(18)] * v2
            a23 += m_t[mo + uint64(19)] * v3
            a24 += m_t[mo + uint64(20)] * v4
            a25 += m_t[mo + uint64(21)] * v5
            a26 += m_t[mo + uint64(22)] * v6
            a27 += m_t[mo + uint64(23)] * v7
            a30 += m_t[mo + uint64(24)] * v0
            a31 += m_t[mo + uint64(25)] * v1
            a32 += m_t[mo + uint64(26)] * v2
            a33 += m_t[mo + uint64(27)] * v3
            a34 += m_t[mo + uint64(28)] * v4
            a35 += m_t[mo + uint64(29)] * v5
            a36 += m_t[mo + uint64(30)] * v6
            a37 += m_t[mo + uint64(31)] * v7
        oo = uint64(ib * LANES)
        out[oo + uint64(0)] = a00
        out[oo + uint64(1)] = a01
        out[oo + uint64(2)] = a02
        out[oo + uint64(3)] = a03
        out[oo + uint64(4)] = a04
        out[oo + uint64(5)] = a05
        out[oo + uint64(6)] = a06
        out[oo + uint64(7)] = a07
        out[oo + uint64(8)] = a10
        out[oo + uint64(9)] = a11
        out[oo + uint64(10)] = a12
        out[oo + uint64(11)] = a13
        out[oo + uint64(12)] = a14
        out[oo + uint64(13)] = a15
        out[oo + uint64(14)] = a16
        out[oo + uint64(15)] = a17
        out[oo + uint64(16)] = a20
        out[oo + uint64(17)] = a21
        out[oo + uint64(18)] = a22
        out[oo + uint64(19)] = a23
        out[oo + uint64(20)] = a24
        out[oo + uint64(21)] = a25
        out[oo + uint64(22)] = a26
        out[oo + uint64(23)] = a27
        out[oo + uint64(24)] = a30
        out[oo + uint64(25)] = a31
        out[oo + uint64(26)] = a32
        out[oo + uint64(27)] = a33
        out[oo + uint64(28)] = a34
        out[oo + uint64(29)] = a35
        out[oo + uint64(30)] = a36
        out[oo + uint64(31)] = a37


@njit(error_model='numpy')
def mat_mul(a, b, out):
    """Write out = a @ b in every lane, for (S, C, LANES) groups.

    Only the first S columns of a count; out's extra columns come out zero when b's are.
    """
    s, cols = a.shape[0], a.shape[1]
    bf = b.reshape(-1)
    for i in range(s):
        mat_vec(bf, a[i].reshape(-1), out[i].reshape(-1), s, cols)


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
        for lane in range(LANES):
            if squarings[lane] > it:
                acc[:, :, lane] = tmp[:, :, lane]
    out[levels] = acc
    for j in range(levels - 1, -1, -1):
        mat_mul(out[j + 1], out[j + 1], out[j])
