// log2 and exp2 on vecf, branch-free and inline. PoCL 3.0's vector exp and log (and the
// select/floor builtins an implementation would use) are out-of-line calls that cost more
// than the rest of a Levenberg-Marquardt pass; these are several times faster at a relative
// error below 1e-6 (tests/test_lm.py compares the lobe kernels with float64 references).
#pragma once
#include "btfcl_vector.h"

// log2(x) for finite x > 0 (normal floats): x = m 2^e with m in [sqrt(1/2), sqrt(2)), then
// ln m = 2 atanh(t), t = (m - 1) / (m + 1), |t| < 0.172, by its series to t^9.
inline vecf btfcl_log2(vecf x) {
    veci bits = as_veci(x);
    veci e = ((bits >> 23) & 0xFF) - 127;
    vecf m = as_vecf((bits & 0x7FFFFF) | 0x3F800000);
    veci high = m > 1.41421356f;
    m = BTFCL_SELECT(m, m * 0.5f, high);
    e += BTFCL_SELECT((veci)(0), (veci)(1), high);
    vecf t = (m - 1.0f) / (m + 1.0f);
    vecf t2 = t * t;
    vecf series = ((((t2 * (1.0f / 9.0f) + (1.0f / 7.0f)) * t2 + 0.2f) * t2
                    + (1.0f / 3.0f)) * t2 + 1.0f) * t;
    return BTFCL_TO_FLOAT(e) + series * 2.88539008f;      // 2 / ln 2
}

// 2^x; 0 below -126, x clamped at 127. 2^x = 2^i 2^(f + 1/2) / sqrt(2) with i = floor(x),
// f = x - i - 1/2 in [-1/2, 1/2), 2^f by its Taylor series to f^6.
inline vecf btfcl_exp2(vecf x) {
    vecf clamped = BTFCL_MIN(BTFCL_MAX(x, -126.0f), 127.0f);
    veci i = BTFCL_TO_INT(clamped);                      // truncated towards zero
    i -= BTFCL_SELECT((veci)(0), (veci)(1), BTFCL_TO_FLOAT(i) > clamped);   // floor
    vecf f = (clamped - BTFCL_TO_FLOAT(i) - 0.5f) * 0.693147181f;           // ln 2
    vecf p = ((((((f * (1.0f / 720.0f) + (1.0f / 120.0f)) * f + (1.0f / 24.0f)) * f
                 + (1.0f / 6.0f)) * f + 0.5f) * f + 1.0f) * f + 1.0f) * 1.41421356f;
    return BTFCL_SELECT(p * as_vecf((i + 127) << 23), (vecf)(0.0f), x < -126.0f);
}
