"""Numba kernel of measure's points CSV: rows of numbers as text, each float written as Python's
repr() writes it (the shortest digits that read back to the same float64, closest to it among
those; fixed notation for decimal exponents -4 < e <= 16, else d.ddde+XX), each whole-number
column as str(int). The digits come from Ryu (Ulf Adams, "Ryu: fast float-to-string conversion",
PLDI 2018), with the 128-bit products done in 64-bit halves. Same rules as _kernels.py: flat
C-contiguous arrays, parallel only over the outer loop (blocks of rows), each iteration writing
its own slot; the twin is Python's repr() itself (tests/test_measure.py compares the bytes on
random bit patterns of every exponent, the special values and measured points)."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

BLOCK_ROWS = 4096       # rows per parallel iteration
CELL_MAX = 25           # bytes a cell can take with its separator ('-1.2345678901234567e-308,')


def _tables() -> tuple[np.ndarray, np.ndarray]:
    """Ryu's 125-bit tables of 5^i (its top bits) and of 5^-i (2^k / 5^i + 1), as (lo, hi) uint64."""
    pos = np.zeros((326, 2), dtype=np.uint64)
    for i in range(326):
        p = 5 ** i
        shift = p.bit_length() - 125
        v = p >> shift if shift >= 0 else p << -shift
        pos[i] = (v & (2 ** 64 - 1), v >> 64)
    inv = np.zeros((342, 2), dtype=np.uint64)
    for i in range(342):
        p = 5 ** i
        v = (1 << (p.bit_length() - 1 + 125)) // p + 1
        inv[i] = (v & (2 ** 64 - 1), v >> 64)
    return pos, inv


POW5_SPLIT, POW5_INV_SPLIT = _tables()
POW10 = np.array([10 ** k for k in range(20)], dtype=np.uint64)
U0, U1, U2, U4, U5, U10, U32, U64 = (np.uint64(v) for v in (0, 1, 2, 4, 5, 10, 32, 64))
M32 = np.uint64(0xFFFFFFFF)
MAX64 = np.uint64(2 ** 64 - 1)
MANT_MASK = np.uint64((1 << 52) - 1)
HIDDEN = np.uint64(1 << 52)
EXP_MASK = np.uint64(0x7FF)
SIGN_BIT = np.uint64(1 << 63)


@njit(cache=True, inline="always")
def _umul128(a, b):
    """(lo, hi) of the 128-bit product of two uint64."""
    a_lo, a_hi = a & M32, a >> U32
    b_lo, b_hi = b & M32, b >> U32
    p00, p01, p10, p11 = a_lo * b_lo, a_lo * b_hi, a_hi * b_lo, a_hi * b_hi
    mid = (p00 >> U32) + (p01 & M32) + (p10 & M32)
    lo = ((mid & M32) << U32) | (p00 & M32)
    hi = p11 + (p01 >> U32) + (p10 >> U32) + (mid >> U32)
    return lo, hi


@njit(cache=True, inline="always")
def _mul_shift(m, lo, hi, j):
    """(m * (hi:lo)) >> j for 64 < j < 128 (m of at most 55 bits)."""
    _, high0 = _umul128(m, lo)
    low1, high1 = _umul128(m, hi)
    room = MAX64 - high0
    if low1 > room:          # the sum carries into high1 (written so that no uint64 wraps)
        s = low1 - room - U1
        high1 += U1
    else:
        s = high0 + low1
    d = np.uint64(j - 64)
    return (high1 << (U64 - d)) | (s >> d)


@njit(cache=True, inline="always")
def _pow5_factor(v):
    n = 0
    while v % U5 == U0:
        v //= U5
        n += 1
    return n


@njit(cache=True, inline="always")
def _drop_digit(vr, vp, vm):
    """The three bounds without their last decimal digit, and vr's dropped digit."""
    return vr // U10, vp // U10, vm // U10, vr % U10


@njit(cache=True)
def shortest(bits):
    """Ryu's d2d: (digits, exponent) of the shortest decimal digits * 10^exponent that reads back
    as the finite, nonzero float64 of these bits (the closest such, ties to an even digit)."""
    mant = bits & MANT_MASK
    iexp = np.int64((bits >> np.uint64(52)) & EXP_MASK)
    if iexp == 0:
        e2 = 1 - 1023 - 52 - 2
        m2 = mant
    else:
        e2 = iexp - 1023 - 52 - 2
        m2 = HIDDEN | mant
    accept = (m2 & U1) == U0
    mv = U4 * m2
    mm_shift = U1 if (mant != U0 or iexp <= 1) else U0
    vm_tz = False
    vr_tz = False
    if e2 >= 0:
        q = ((e2 * 78913) >> 18) - (1 if e2 > 3 else 0)
        e10 = q
        k = 125 + (((q * 1217359) >> 19) + 1) - 1
        i = -e2 + q + k
        lo, hi = POW5_INV_SPLIT[q, 0], POW5_INV_SPLIT[q, 1]
        vr = _mul_shift(mv, lo, hi, i)
        vp = _mul_shift(mv + U2, lo, hi, i)
        vm = _mul_shift(mv - U1 - mm_shift, lo, hi, i)
        if q <= 21:
            if mv % U5 == U0:
                vr_tz = _pow5_factor(mv) >= q
            elif accept:
                vm_tz = _pow5_factor(mv - U1 - mm_shift) >= q
            elif _pow5_factor(mv + U2) >= q:
                vp -= U1
    else:
        q = ((-e2 * 732923) >> 20) - (1 if -e2 > 1 else 0)
        e10 = q + e2
        i = -e2 - q
        k = (((i * 1217359) >> 19) + 1) - 125
        j = q - k
        lo, hi = POW5_SPLIT[i, 0], POW5_SPLIT[i, 1]
        vr = _mul_shift(mv, lo, hi, j)
        vp = _mul_shift(mv + U2, lo, hi, j)
        vm = _mul_shift(mv - U1 - mm_shift, lo, hi, j)
        if q <= 1:
            vr_tz = True
            if accept:
                vm_tz = mm_shift == U1
            else:
                vp -= U1
        elif q < 63:
            vr_tz = (mv & ((U1 << np.uint64(q)) - U1)) == U0
    removed = 0
    last = U0
    if vm_tz or vr_tz:
        while vp // U10 > vm // U10:
            vm_tz = vm_tz and vm % U10 == U0
            vr_tz = vr_tz and last == U0
            vr, vp, vm, last = _drop_digit(vr, vp, vm)
            removed += 1
        if vm_tz:
            while vm % U10 == U0:
                vr_tz = vr_tz and last == U0
                vr, vp, vm, last = _drop_digit(vr, vp, vm)
                removed += 1
        if vr_tz and last == U5 and vr % U2 == U0:
            last = U4
        up = (vr == vm and (not accept or not vm_tz)) or last >= U5
    else:
        up = False
        while vp // U10 > vm // U10:
            up = vr % U10 >= U5
            vr //= U10
            vp //= U10
            vm //= U10
            removed += 1
        up = vr == vm or up
    return vr + (U1 if up else U0), e10 + removed


@njit(cache=True)
def _write_uint(out, p, v):
    """The decimal digits of a uint64 at out[p:], returns the end."""
    n = 1
    while n < 20 and v >= POW10[n]:
        n += 1
    for k in range(n - 1, -1, -1):
        out[p + k] = np.uint8(48 + np.int64(v % U10))
        v //= U10
    return p + n


@njit(cache=True)
def write_float(out, p, x, bits):
    """repr(x) as ASCII at out[p:] (bits: the float64's bits); returns the end."""
    if x != x:
        out[p], out[p + 1], out[p + 2] = 110, 97, 110          # nan
        return p + 3
    if bits & SIGN_BIT:
        out[p] = 45          # '-'
        p += 1
    if x == 0.0:
        out[p], out[p + 1], out[p + 2] = 48, 46, 48            # 0.0
        return p + 3
    if np.isinf(x):
        out[p], out[p + 1], out[p + 2] = 105, 110, 102         # inf
        return p + 3
    digits, e = shortest(bits)
    n = 1
    while n < 20 and digits >= POW10[n]:
        n += 1
    decpt = e + n
    if decpt <= -4 or decpt > 16:
        start = p
        p = _write_uint(out, p + 1, digits)
        out[start] = out[start + 1]       # the first digit, then the point
        if n > 1:
            out[start + 1] = 46
        else:
            p -= 1
        out[p] = 101          # 'e'
        x10 = decpt - 1
        out[p + 1] = 45 if x10 < 0 else 43
        x10 = -x10 if x10 < 0 else x10
        p += 2
        if x10 < 10:
            out[p] = 48
            p += 1
        return _write_uint(out, p, np.uint64(x10))
    if decpt <= 0:
        out[p] = 48
        out[p + 1] = 46
        p += 2
        for _ in range(-decpt):
            out[p] = 48
            p += 1
        return _write_uint(out, p, digits)
    if decpt >= n:
        p = _write_uint(out, p, digits)
        for _ in range(decpt - n):
            out[p] = 48
            p += 1
        out[p] = 46
        out[p + 1] = 48
        return p + 2
    end = _write_uint(out, p + 1, digits)
    for k in range(decpt):           # shift the integer digits left by one, then the point
        out[p + k] = out[p + 1 + k]
    out[p + decpt] = 46
    return end


@njit(cache=True, parallel=True)
def format_rows(values, bits, is_int, out, lengths):
    """Rows of text for the columns values (C, N) (bits: the same array viewed as uint64): cell i of
    column c is str(int(v)) where is_int[c], else repr(v); cells joined by ',' and each row ended
    by '\\n'. Block b (rows b*BLOCK_ROWS ...) is written from out[b, 0] on, lengths[b] its byte
    count; out (B, BLOCK_ROWS * C * CELL_MAX)."""
    C = values.shape[0]
    N = values.shape[1]
    n_blocks = (N + BLOCK_ROWS - 1) // BLOCK_ROWS
    for b in prange(n_blocks):
        row = out[b]
        p = 0
        for i in range(b * BLOCK_ROWS, min(N, (b + 1) * BLOCK_ROWS)):
            for c in range(C):
                v = values[c, i]
                if is_int[c]:
                    if v < 0:
                        row[p] = 45
                        p += 1
                        v = -v
                    p = _write_uint(row, p, np.uint64(v))
                else:
                    p = write_float(row, p, v, bits[c, i])
                row[p] = 44 if c < C - 1 else 10
                p += 1
        lengths[b] = p
