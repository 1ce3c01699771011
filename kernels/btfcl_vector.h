// The vector types of VW lanes that the kernels compute with, aligned vector loads and
// stores, and lane masks.
//
// Kernels vectorise across independent data by hand: PoCL does not vectorise loops across
// work-items. Two PoCL 3.0 quirks shape the code: the fma()/mad() builtins and vloadn/vstoren
// compile to out-of-line scalar calls (several times slower here), so multiply-adds are written
// as plain `a * b + c` expressions (which become vfmadd) and vectors are accessed through
// pointer casts. Casts need aligned addresses: buffers start aligned, and every row length,
// stride and offset passed to these kernels is a multiple of VW.
#pragma once

#if VW == 1
#define vecf float
#define veci int
#define vecu uint
#define as_vecf as_float
#define as_vecu as_uint
#define convert_veci convert_int
#define convert_vecf convert_float
#define as_veci as_int
#elif VW == 4
#define vecf float4
#define veci int4
#define vecu uint4
#define as_vecf as_float4
#define as_vecu as_uint4
#define convert_veci convert_int4
#define convert_vecf convert_float4
#define as_veci as_int4
#elif VW == 8
#define vecf float8
#define veci int8
#define vecu uint8
#define as_vecf as_float8
#define as_vecu as_uint8
#define convert_veci convert_int8
#define convert_vecf convert_float8
#define as_veci as_int8
#elif VW == 16
#define vecf float16
#define veci int16
#define vecu uint16
#define as_vecf as_float16
#define as_vecu as_uint16
#define convert_veci convert_int16
#define convert_vecf convert_float16
#define as_veci as_int16
#else
#error "define VW as 1, 4, 8 or 16"
#endif

#define BTFCL_LOAD(p, i) (*(__global const vecf *)((p) + (i)))
#define BTFCL_STORE(p, i, x) (*(__global vecf *)((p) + (i)) = (x))
#define BTFCL_LOADI(p, i) (*(__global const veci *)((p) + (i)))
#define BTFCL_STOREI(p, i, x) (*(__global veci *)((p) + (i)) = (x))

// PoCL 3.0 compiles the select, min, max and convert builtins on vectors to out-of-line
// calls too; hot loops use these inline forms instead (the ternary operator selects per lane
// on vectors).
#define BTFCL_SELECT(a, b, m) ((m) ? (b) : (a))
#define BTFCL_MAX(a, b) ((a) > (b) ? (a) : (b))
#define BTFCL_MIN(a, b) ((a) < (b) ? (a) : (b))
#if VW == 1
#define BTFCL_TO_INT(x) ((int)(x))
#define BTFCL_TO_FLOAT(x) ((float)(x))
#else
#define BTFCL_TO_INT(x) __builtin_convertvector((x), veci)
#define BTFCL_TO_FLOAT(x) __builtin_convertvector((x), vecf)
#endif

// Lane masks: comparisons give -1 per true lane on vectors but 1 on scalars, so masks are
// only tested through these (and combined with &, |, select).
// BTFCL_BITS turns a mask into all-ones / all-zeros unsigned lanes, for bitwise blends.
#if VW == 1
#define BTFCL_ANY(m) ((m) != 0)
#define BTFCL_NOT(m) (!(m))
#define BTFCL_BITS(m) (0u - (uint)((m) != 0))
#else
#define BTFCL_ANY(m) any(m)
#define BTFCL_NOT(m) (~(m))
#define BTFCL_BITS(m) as_vecu(m)
#endif

inline float btfcl_hsum(vecf v) {
#if VW == 1
    return v;
#elif VW == 4
    return (v.s0 + v.s1) + (v.s2 + v.s3);
#elif VW == 8
    float4 h = v.lo + v.hi;
    return (h.s0 + h.s1) + (h.s2 + h.s3);
#else
    float8 h8 = v.lo + v.hi;
    float4 h = h8.lo + h8.hi;
    return (h.s0 + h.s1) + (h.s2 + h.s3);
#endif
}

// x stored as a signed normalised 8-bit code and read back, `multiplier` being 127 over the
// value the texture's 1 stands for: rint(x * multiplier), clamped to +-127, times the
// step 1 / multiplier (one scalar division, not one per lane; 0 where multiplier is 0). The
// host computes the multipliers (snorm_multipliers in btfcl.core.precision), so that these
// codes equal snorm_codes' to the bit.
inline vecf btfcl_round_snorm8(vecf x, float multiplier) {
    if (multiplier <= 0.0f) return (vecf)(0.0f);
    return clamp(rint(x * multiplier), -127.0f, 127.0f) * (1.0f / multiplier);
}

// Round to the nearest half float (ties to even) and back without the fp16 extension: keep
// 10 of float's 23 mantissa bits; below 2^-14, where half floats are subnormal, round to a
// multiple of 2^-24 (adding and subtracting 1.5 * 2^23 rounds to an integer); from 65520 on
// (beyond the largest half, 65504) give infinity. Matches numpy's float32 -> float16 ->
// float32 for finite input.
inline vecf btfcl_round_half(vecf x) {
    vecu bits = as_vecu(x);
    vecu magnitude = bits & 0x7FFFFFFFu;
    vecf normal = as_vecf((bits + 0x0FFFu + ((bits >> 13) & 1u)) & 0xFFFFE000u);
    vecf tiny = ((x * 16777216.0f + 12582912.0f) - 12582912.0f) * 5.9604645e-8f;
    vecu small = BTFCL_BITS(magnitude < 0x38800000u);                  // |x| < 2^-14
    vecu large = BTFCL_BITS(magnitude >= 0x477FF000u);                 // |x| >= 65520
    vecu rounded = (as_vecu(tiny) & small) | (as_vecu(normal) & ~small);
    return as_vecf((((bits & 0x80000000u) | 0x7F800000u) & large) | (rounded & ~large));
}
