// RGB moments and errors of the lobe models, in their per-view form: for view v, texel x
// and light l the model is
//   M(x, v, l) = lz (D_v(x) + A_v(x) sum_k max(a_k lx + b_k ly + c_k lz, 0)^n_k)
// (LAF: D = rho_d, A = rho_s and (a, b, c) = (Cx vx, Cy vy, Cz vz) for every view; SLAF the
// same scaled by T_v; RF its own per-view lobes and albedos).
//
// Layouts (n texels, a multiple of VW): data [V][L][3][n]; lobes [V][4K][n] as (a, b, c, n);
// lights [L] = (lx, ly, lz, lz); diffuse, albedo [V][3][n].
// Build options: VW, LOBES, EXPONENT_MAX (btfcl_lobes.h).
#include "btfcl_lobes.h"

inline void view_lobes(__global const float *lobes, int n, long at, vecf *theta,
                       vecf *exponent) {
    for (int i = 0; i < 4 * LOBES; ++i) theta[i] = BTFCL_LOAD(lobes, at + i * (long)n);
    for (int k = 0; k < LOBES; ++k) exponent[k] = theta[4 * k + 3];
}

// Per view and texel the sums over lights, for the RGB albedos' normal equations:
// moments [V][9][n] = (sum lz^2, sum lz^2 S, sum lz^2 S^2, sum lz y_c (3), sum lz S y_c (3)).
__kernel void lobe_moments(__global const float *data, __global const float *lobes,
                           __global const float4 *lights, const int count, const int n,
                           __global float *moments) {
    const int t = get_global_id(0) * VW;
    const int v = get_global_id(1);
    if (t >= n) return;
    vecf theta[4 * LOBES], exponent[LOBES];
    view_lobes(lobes, n, v * 4L * LOBES * n + t, theta, exponent);
    vecf q0 = (vecf)(0.0f), q1 = q0, q2 = q0, m0[3] = {q0, q0, q0}, m1[3] = {q0, q0, q0};
    for (int l = 0; l < count; ++l) {
        float lz = lights[l].w;
        vecf s = lobe_sum(theta, exponent, lights[l]);
        q0 += lz * lz;
        q1 += lz * lz * s;
        q2 += lz * lz * s * s;
        for (int ch = 0; ch < 3; ++ch) {
            vecf y = BTFCL_LOAD(data, ((v * (long)count + l) * 3 + ch) * n + t);
            m0[ch] += lz * y;
            m1[ch] += lz * s * y;
        }
    }
    __global float *out = moments + v * 9L * n + t;
    BTFCL_STORE(out, 0, q0);
    BTFCL_STORE(out, n, q1);
    BTFCL_STORE(out, 2L * n, q2);
    for (int ch = 0; ch < 3; ++ch) {
        BTFCL_STORE(out, (3L + ch) * n, m0[ch]);
        BTFCL_STORE(out, (6L + ch) * n, m1[ch]);
    }
}

// Per view and texel the sum over lights of the RGB error norm and of its square:
// errors [2][V][n].
__kernel void lobe_error(__global const float *data, __global const float *lobes,
                         __global const float *diffuse, __global const float *albedo,
                         __global const float4 *lights, const int count, const int n,
                         __global float *errors) {
    const int t = get_global_id(0) * VW;
    const int v = get_global_id(1);
    if (t >= n) return;
    const int views = get_global_size(1);
    vecf theta[4 * LOBES], exponent[LOBES], d[3], a[3];
    view_lobes(lobes, n, v * 4L * LOBES * n + t, theta, exponent);
    for (int ch = 0; ch < 3; ++ch) {
        d[ch] = BTFCL_LOAD(diffuse, (v * 3L + ch) * n + t);
        a[ch] = BTFCL_LOAD(albedo, (v * 3L + ch) * n + t);
    }
    vecf eps = (vecf)(0.0f), squares = eps;
    for (int l = 0; l < count; ++l) {
        float lz = lights[l].w;
        vecf s = lobe_sum(theta, exponent, lights[l]);
        vecf e2 = (vecf)(0.0f);
        for (int ch = 0; ch < 3; ++ch) {
            vecf e = BTFCL_LOAD(data, ((v * (long)count + l) * 3 + ch) * n + t)
                     - lz * (d[ch] + a[ch] * s);
            e2 += e * e;
        }
        eps += sqrt(e2);
        squares += e2;
    }
    BTFCL_STORE(errors, v * (long)n + t, eps);
    BTFCL_STORE(errors, (views + v) * (long)n + t, squares);
}
