// Lafortune lobes, VW independent problems at a time (btfcl_vector.h).
//
// Lobe k has the parameters (Cx, Cy, Cz, u) at theta[4k .. 4k + 3]. The exponent is fitted
// in the variable u, n = EXPONENT_MAX / (1 + exp(-u)), which keeps it in (0, EXPONENT_MAX).
// Over a sample's weights w = (wx, wy, wz) the lobe is s = max(Cx wx + Cy wy + Cz wz, 0)^n:
// LAF and SLAF weigh with w = (vx lx, vy ly, vz lz), RF (lobes per view) with w = l.
// Fits run on luminance normalised to a maximum of 1 per texel, where |C_j| <= C_MAX
// holds every lobe that matters; larger C only reach spikes between samples, and lose the
// base to float32 cancellation. Build options: VW, LOBES, EXPONENT_MAX, C_MAX.
#pragma once
#include "btfcl_math.h"

#define LOBE_TINY 1e-30f
// Lanes whose lobes all have |C_j| <= C_MAX (false for NaN).
inline veci lobes_valid(const vecf *theta) {
    veci valid = (veci)(-1);
    for (int k = 0; k < LOBES; ++k)
        for (int j = 0; j < 3; ++j) valid &= fabs(theta[4 * k + j]) <= C_MAX;
    return valid;
}

// Lanes with a lobe at a bound: some |C_j| within 1e-4 (relative) of C_MAX, or an exponent
// within 0.1% of EXPONENT_MAX (u >= ln 999; the exponent approaches its bound only as u
// grows without limit).
inline veci lobes_at_bound(const vecf *theta) {
    veci at = (veci)(0);
    for (int k = 0; k < LOBES; ++k) {
        for (int j = 0; j < 3; ++j) at |= fabs(theta[4 * k + j]) >= C_MAX * (1.0f - 1e-4f);
        at |= theta[4 * k + 3] >= 6.9067548f;
    }
    return at;
}

// The exponents n of the lobes of theta, and dn/du.
inline void lobe_exponents(const vecf *theta, vecf *exponent, vecf *slope) {
    for (int k = 0; k < LOBES; ++k) {
        vecf n = EXPONENT_MAX / (1.0f + exp(-theta[4 * k + 3]));
        exponent[k] = n;
        slope[k] = n - n * n * (1.0f / EXPONENT_MAX);
    }
}

// The sum of the lobes at weights w.
inline vecf lobe_sum(const vecf *theta, const vecf *exponent, float4 w) {
    vecf sum = (vecf)(0.0f);
    for (int k = 0; k < LOBES; ++k) {
        vecf base = theta[4 * k] * w.x + theta[4 * k + 1] * w.y + theta[4 * k + 2] * w.z;
        vecf lobe = btfcl_exp2(exponent[k] * btfcl_log2(BTFCL_MAX(base, LOBE_TINY)));
        sum += BTFCL_SELECT((vecf)(0.0f), lobe, base > 0.0f);
    }
    return sum;
}

// The sum of the lobes at weights w, and its derivatives d[4k + j] by theta[4k + j], times
// `factor`: ds/dC_j = n s / base w_j, ds/du = s log(base) dn/du; 0 where base <= 0.
inline vecf lobe_sum_gradient(const vecf *theta, const vecf *exponent, const vecf *slope,
                              float4 w, vecf factor, vecf *d) {
    vecf sum = (vecf)(0.0f);
    for (int k = 0; k < LOBES; ++k) {
        vecf base = theta[4 * k] * w.x + theta[4 * k + 1] * w.y + theta[4 * k + 2] * w.z;
        vecf clamped = BTFCL_MAX(base, LOBE_TINY);
        vecf log2_base = btfcl_log2(clamped);
        vecf lobe = BTFCL_SELECT((vecf)(0.0f), btfcl_exp2(exponent[k] * log2_base), base > 0.0f);
        sum += lobe;
        vecf along = factor * exponent[k] * lobe / clamped;
        d[4 * k] = along * w.x;
        d[4 * k + 1] = along * w.y;
        d[4 * k + 2] = along * w.z;
        d[4 * k + 3] = factor * lobe * (log2_base * 0.693147181f) * slope[k];   // ln base
    }
    return sum;
}
