"""f64 exp, log and cos for the kernels, on every backend (and atan2 for pixels).

Taichi 1.7's SPIR-V backend (Vulkan) has no 64-bit exp, log or trig: a
kernel that calls ti.exp on an f64 stops with a compiler error there. The
kernels call these functions instead; on backends that have the native ones
(CPU, CUDA) they are the native ones, so those numbers do not change; on the
others they are the small routines below, each within 1 ulp of NumPy over
the range the model uses (tests/test_fmath.py measures it):

- ``exp``: x = k ln2 + r with |r| <= ln2/2 (ln2 in two parts, the first with
  trailing zeros so that k * LN2_HI is exact), e^r by its Taylor series to
  r^13 (the next term is below 2^-57 of the sum, an eighth of an ulp), times 2^k built from the
  exponent bits (in two factors, so that subnormal results round once).
- ``log``: x = 2^e m with m in [sqrt(1/2), sqrt(2)), f = m - 1 (exact), and
  log(1 + f) = f - f^2/2 + s (f^2/2 + R(s^2)) with s = f / (2 + f) and
  R(z) = sum_k 2 z^k / (2k + 1) to z^12 (z <= 0.0295, so the next term is
  below 2^-62); then e ln2 added in two parts.
- ``cos``: x = q pi/2 + r with pi/2 in three parts of 33 bits and a tail
  (exact products for |q| < 2^20, so |x| <= COS_MAX = 1.6e6, NaN beyond; the tail keeps r
  accurate where cos x is near 0), cos or sin of |r| <= pi/4 by their
  Taylor series to r^20 / r^19, chosen and signed by q mod 4.
"""

import math

import taichi as ti

from .runtime import llvm_backend


LN2_HI = 6.93147180369123816490e-01  # ln 2 rounded to 32 significant bits
LN2_LO = 1.90821492927058770002e-10  # ln 2 - LN2_HI
INV_LN2 = 1.44269504088896338700e+00
PIO2_1 = 1.57079632673412561417e+00  # pi/2 in three parts of 33 bits
PIO2_2 = 6.07710050630396597660e-11
PIO2_3 = 2.02226624871116645580e-21
PIO2_3T = 8.47842766036889956997e-32  # pi/2 - (PIO2_1 + PIO2_2 + PIO2_3)
COS_MAX = 1.6e6  # |x| where q * PIO2_k stays exact (q < 2^20); beyond it cos_portable is NaN, not inexact
EXP_MAX = 709.782712893383973096  # exp overflows above, ...
EXP_MIN = -745.133219101941108420  # ... and is 0 below
TAYLOR_EXP = 13
LOG_TERMS = 12
TAYLOR_COS = 10  # cos to r^20, sin to r^19
COS_C = tuple((-1.0) ** k / math.factorial(2 * k) for k in range(1, TAYLOR_COS + 1))  # of z^k, z = r^2
SIN_C = tuple((-1.0) ** k / math.factorial(2 * k + 1) for k in range(1, TAYLOR_COS + 1))
LOG_C = tuple(2.0 / (2 * k + 1) for k in range(1, LOG_TERMS + 1))


def native() -> bool:
    """The backend has f64 transcendentals (LLVM: CPU, CUDA); read when a kernel compiles."""
    return llvm_backend()


@ti.func
def exp(x):
    out = ti.f64(0.0)
    if ti.static(native()):
        out = ti.exp(ti.cast(x, ti.f64))
    else:
        out = exp_portable(ti.cast(x, ti.f64))
    return out


@ti.func
def log(x):
    out = ti.f64(0.0)
    if ti.static(native()):
        out = ti.log(ti.cast(x, ti.f64))
    else:
        out = log_portable(ti.cast(x, ti.f64))
    return out


@ti.func
def cos(x):
    out = ti.f64(0.0)
    if ti.static(native()):
        out = ti.cos(ti.cast(x, ti.f64))
    else:
        out = cos_portable(ti.cast(x, ti.f64))
    return out


@ti.func
def atan2(y, x):
    """For pixel angles only (the Voronoi edge dashes): where there is no f64
    atan2, the f32 one, whose 1e-7 rad is far below a pixel."""
    out = ti.f64(0.0)
    if ti.static(native()):
        out = ti.atan2(y, x)
    else:
        out = ti.cast(ti.atan2(ti.cast(y, ti.f32), ti.cast(x, ti.f32)), ti.f64)
    return out


@ti.func
def is_nan(x: ti.f64):
    """From the bits: Taichi's own simplification may fold x != x to False."""
    bits = ti.bit_cast(x, ti.i64)
    return ((bits >> 52) & 0x7FF) == 0x7FF and (bits & ti.i64(0x000FFFFFFFFFFFFF)) != 0


@ti.func
def pow2(m):
    """2^m for an integer -1022 <= m <= 1023, from its exponent bits."""
    return ti.bit_cast(ti.cast(m + 1023, ti.i64) << 52, ti.f64)


@ti.func
def exp_portable(x: ti.f64) -> ti.f64:
    out = ti.f64(0.0)
    if is_nan(x):
        out = x
    elif x > EXP_MAX:
        out = ti.f64(math.inf)
    elif x >= EXP_MIN:
        k = ti.cast(ti.floor(x * INV_LN2 + 0.5), ti.i32)
        kf = ti.cast(k, ti.f64)
        r = (x - kf * LN2_HI) - kf * LN2_LO
        p = ti.f64(1.0)
        for n in ti.static(range(TAYLOR_EXP, 0, -1)):
            p = 1.0 + p * r / n
        k1 = k // 2
        out = p * pow2(k1) * pow2(k - k1)
    return out


@ti.func
def log_portable(x: ti.f64) -> ti.f64:
    out = ti.f64(0.0)
    if is_nan(x) or x < 0.0:
        out = ti.f64(math.nan)
    elif x == 0.0:
        out = -ti.f64(math.inf)
    elif x > 1.7976931348623157e308:
        out = x
    else:
        e0 = 0
        y = x
        if y < 2.2250738585072014e-308:  # subnormal: scale into the normal range first
            y *= 18014398509481984.0  # 2^54
            e0 = -54
        bits = ti.bit_cast(y, ti.i64)
        e = ti.cast((bits >> 52) & 0x7FF, ti.i32) - 1023 + e0
        m = ti.bit_cast((bits & ti.i64(0x000FFFFFFFFFFFFF)) | ti.i64(0x3FF0000000000000), ti.f64)  # in [1, 2)
        if m > 1.4142135623730951:
            m *= 0.5
            e += 1
        f = m - 1.0
        hfsq = 0.5 * f * f
        s = f / (2.0 + f)
        z = s * s
        R = ti.f64(0.0)
        for k in ti.static(range(LOG_TERMS, 0, -1)):
            R = z * (ti.static(LOG_C[k - 1]) + R)
        ef = ti.cast(e, ti.f64)
        out = ef * LN2_HI + (f - (hfsq - (s * (hfsq + R) + ef * LN2_LO)))
    return out


@ti.func
def cos_portable(x: ti.f64) -> ti.f64:
    out = ti.f64(0.0)
    if is_nan(x) or ti.abs(x) > COS_MAX:
        out = ti.f64(math.nan)
    else:
        q = ti.floor(x / PIO2_1 + 0.5)
        r = (((x - q * PIO2_1) - q * PIO2_2) - q * PIO2_3) - q * PIO2_3T
        z = r * r
        c = ti.f64(0.0)  # cos r - 1, then cos r
        sn = ti.f64(0.0)  # sin r / r - 1, then sin r
        for k in ti.static(range(TAYLOR_COS, 0, -1)):
            c = z * (ti.static(COS_C[k - 1]) + c)
            sn = z * (ti.static(SIN_C[k - 1]) + sn)
        c = 1.0 + c
        sn = r + r * sn
        n = ti.cast(q - 4.0 * ti.floor(q * 0.25), ti.i32)  # q mod 4
        if n == 0:
            out = c
        elif n == 1:
            out = -sn
        elif n == 2:
            out = -c
        else:
            out = sn
    return out
