// Per-view PCA, pass 2: project a tile onto the per-view weights and measure the error.
//
// For view v and a vector of VW texels (one work-item each), with X[l] the RGB values under
// light l and alpha[l][c] the orthonormal weights of the view:
//   mean     m    = (1 / L) sum_l X[l]
//   textures E[c] = sum_l alpha[l][c] (X[l] - m)                  (the Eigen-Textures)
//   error         = sum_l || X[l] - (m + sum_c alpha[l][c] E[c]) ||_RGB,  and its square sum,
// once with m and E as computed, once rounded to half floats and once stored as signed
// normalised 8-bit codes (code multipliers 127 / scale: multiplier[v][0] for m,
// multiplier[v][1 + c] for E[c]), as they would be exported. m and E are written out as the
// view's slots (m first), so that the exported mean image is the one measured here.
//
// Layouts (n texels per channel plane, a multiple of VW):
//   data [V][L][3][n]   alpha [V][L][C]   multiplier [V][C + 1]   slots (out) [V][C + 1][3][n]
//   errors (out) [6][V][n]: float eps, float squares, half eps, half squares, 8-bit eps,
//                           8-bit squares
// Build options: VW (btfcl_vector.h), COMPONENTS (a multiple of 4; the host pads alpha with
// zero columns).
#include "btfcl_vector.h"

__kernel void pca_project(__global const float *data, __global const float *alpha,
                          __global const float *multiplier, const int lights, const int n,
                          __global float *slots, __global float *errors) {
    const int t = get_global_id(0) * VW;
    const int v = get_global_id(1);
    const int views = get_global_size(1);
    if (t >= n) return;
    __global const float *x = data + (long)v * lights * 3 * n;
    __global const float *a = alpha + v * lights * COMPONENTS;
    __global const float *mult = multiplier + v * (COMPONENTS + 1);
    const float inverse = 1.0f / lights;
    vecf m[3], e[COMPONENTS][3];
    for (int ch = 0; ch < 3; ++ch) {
        vecf sum = (vecf)(0.0f);
        for (int l = 0; l < lights; ++l) sum += BTFCL_LOAD(x, (l * 3 + ch) * n + t);
        m[ch] = sum * inverse;
    }
    // four components at a time, so that the 12 accumulators stay in registers
    for (int c0 = 0; c0 < COMPONENTS; c0 += 4) {
        vecf acc[4][3];
        for (int j = 0; j < 4; ++j)
            for (int ch = 0; ch < 3; ++ch) acc[j][ch] = (vecf)(0.0f);
        for (int l = 0; l < lights; ++l)
            for (int ch = 0; ch < 3; ++ch) {
                vecf centred = BTFCL_LOAD(x, (l * 3 + ch) * n + t) - m[ch];
                for (int j = 0; j < 4; ++j) acc[j][ch] += a[l * COMPONENTS + c0 + j] * centred;
            }
        for (int j = 0; j < 4; ++j)
            for (int ch = 0; ch < 3; ++ch) e[c0 + j][ch] = acc[j][ch];
    }
    vecf mh[3], eh[COMPONENTS][3], mb[3], eb[COMPONENTS][3];
    for (int ch = 0; ch < 3; ++ch) {
        mh[ch] = btfcl_round_half(m[ch]);
        mb[ch] = btfcl_round_snorm8(m[ch], mult[0]);
        BTFCL_STORE(slots, (v * (COMPONENTS + 1) * 3 + ch) * (long)n + t, m[ch]);
        for (int c = 0; c < COMPONENTS; ++c) {
            eh[c][ch] = btfcl_round_half(e[c][ch]);
            eb[c][ch] = btfcl_round_snorm8(e[c][ch], mult[1 + c]);
            BTFCL_STORE(slots, ((v * (COMPONENTS + 1) + 1 + c) * 3 + ch) * (long)n + t,
                        e[c][ch]);
        }
    }
    vecf eps = (vecf)(0.0f), sq = (vecf)(0.0f), eps_h = (vecf)(0.0f), sq_h = (vecf)(0.0f);
    vecf eps_b = (vecf)(0.0f), sq_b = (vecf)(0.0f);
    for (int l = 0; l < lights; ++l) {
        vecf d2 = (vecf)(0.0f), dh2 = (vecf)(0.0f), db2 = (vecf)(0.0f);
        for (int ch = 0; ch < 3; ++ch) {
            vecf model = m[ch], model_h = mh[ch], model_b = mb[ch];
            for (int c = 0; c < COMPONENTS; ++c) {
                model += a[l * COMPONENTS + c] * e[c][ch];
                model_h += a[l * COMPONENTS + c] * eh[c][ch];
                model_b += a[l * COMPONENTS + c] * eb[c][ch];
            }
            vecf value = BTFCL_LOAD(x, (l * 3 + ch) * n + t);
            d2 += (model - value) * (model - value);
            dh2 += (model_h - value) * (model_h - value);
            db2 += (model_b - value) * (model_b - value);
        }
        eps += sqrt(d2);
        sq += d2;
        eps_h += sqrt(dh2);
        sq_h += dh2;
        eps_b += sqrt(db2);
        sq_b += db2;
    }
    const long plane = (long)views * n;
    BTFCL_STORE(errors, v * (long)n + t, eps);
    BTFCL_STORE(errors, plane + v * (long)n + t, sq);
    BTFCL_STORE(errors, 2 * plane + v * (long)n + t, eps_h);
    BTFCL_STORE(errors, 3 * plane + v * (long)n + t, sq_h);
    BTFCL_STORE(errors, 4 * plane + v * (long)n + t, eps_b);
    BTFCL_STORE(errors, 5 * plane + v * (long)n + t, sq_b);
}
