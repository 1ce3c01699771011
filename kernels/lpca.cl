// Local PCA (Mueller et al. 2003): assignment of apparent BRDFs to clusters.
//
// Each texel's apparent BRDF x (D values) is reconstructed in cluster k from its mean mu_k
// and orthonormal components b_k1..b_kC as mu_k + sum_c (b_kc . (x - mu_k)) b_kc, leaving the
// squared error
//     err_k = |x|^2 - 2 x.mu_k + |mu_k|^2 - sum_c (x.b_kc - mu_k.b_kc)^2.
// The dot products x.b_kc and x.mu_k come from a matrix product (gemm.cl) laid out per texel
// as proj[t][k * C + c] and proj[t][K * C + k]. The host centres x and mu on the training
// mean first, which keeps the terms of this difference small.
// Build options: VW (btfcl_vector.h), CLUSTERS, COMPONENTS.
#include "btfcl_vector.h"

// Squared norm of each of `rows` rows of x (rows of `stride` floats, a multiple of VW,
// zero-padded).
__kernel void row_squares(__global const float *x, const int rows, const int stride,
                          __global float *out) {
    const int row = get_global_id(0);
    if (row >= rows) return;
    __global const float *r = x + (long)row * stride;
    vecf acc = (vecf)(0.0f);
    for (int i = 0; i < stride; i += VW) {
        vecf v = BTFCL_LOAD(r, i);
        acc += v * v;
    }
    out[row] = btfcl_hsum(acc);
}

// Per texel: the cluster with the smallest error (the lowest index on ties), that error, and
// the coefficients b_kc . (x - mu_k) in it. mu2[k] = |mu_k|^2, mu_b[k * C + c] = mu_k . b_kc.
__kernel void lpca_assign(const int texels, __global const float *proj,
                          __global const float *x2, __global const float *mu2,
                          __global const float *mu_b,
                          __global int *cluster, __global float *error,
                          __global float *coefficients) {
    const int t = get_global_id(0);
    if (t >= texels) return;
    const int width = CLUSTERS * COMPONENTS + CLUSTERS;
    __global const float *p = proj + (long)t * width;
    float best = INFINITY;
    int chosen = 0;
    for (int k = 0; k < CLUSTERS; ++k) {
        float err = x2[t] - 2.0f * p[CLUSTERS * COMPONENTS + k] + mu2[k];
        for (int c = 0; c < COMPONENTS; ++c) {
            float coefficient = p[k * COMPONENTS + c] - mu_b[k * COMPONENTS + c];
            err -= coefficient * coefficient;
        }
        if (err < best) {
            best = err;
            chosen = k;
        }
    }
    cluster[t] = chosen;
    error[t] = fmax(best, 0.0f);   // rounding can take a near-exact fit below zero
    for (int c = 0; c < COMPONENTS; ++c)
        coefficients[t * COMPONENTS + c] =
            p[chosen * COMPONENTS + c] - mu_b[chosen * COMPONENTS + c];
}
