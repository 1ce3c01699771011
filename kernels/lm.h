// Levenberg-Marquardt for many independent small non-linear least-squares problems, one per
// vector lane (VW per work-item), with the linear coefficients projected out (variable
// projection). Included by a model's program after the model, which defines:
//
//   MODEL_PARAMETERS   P, the non-linear parameters theta
//   MODEL_LINEAR       1: f = c_g A + B with one linear coefficient c_g >= 0 per group of
//                      GROUP consecutive samples, solved in closed form for each theta;
//                      0: f = B
//   model_aux, model_prepare(theta, held, aux)   values derived once per pass
//   model_value(theta, aux, geometry, a, b)          A and B of one sample
//   model_jacobian(theta, aux, geometry, c, a, b, g) also g = d(c A + B) / d theta
//
// Problem p has samples s = 0..S-1 with data y[p / VW][s][p % VW] (each work-item's lanes
// read one contiguous stream), the shared geometry[s] and a held value held[p] (the model's
// per-problem input). The cost is sum_s r_s^2 with r = y - f. With the column
// sums G^T G, G^T r, G^T A and A^T A of the model's derivatives G, each group contributes
// the projected G^T G - (G^T A)(A^T G) / A^T A to J^T J (Kaufman's variable-projection
// Jacobian) and G^T r to the gradient q (r is orthogonal to A at the optimal c); groups
// whose c is clamped at 0 contribute G^T G unprojected. A step solves
// (J^T J + lambda D^2) delta = q by Cholesky, D being Marquardt's column scales (the
// largest column norms seen), or takes the scaled gradient step q / ((1 + lambda) D^2)
// where the damped matrix is not positive definite. A step is kept only if it lowers the
// cost. Damping follows Nielsen (1999): after a kept step with gain ratio rho (actual over
// predicted reduction) lambda *= max(1/3, 1 - (2 rho - 1)^3) and nu = 2; after a rejected
// one lambda *= nu and nu doubles.
//
// State, planes of n problems (a multiple of VW): theta [P], linear [G] (c at theta), trial
// [G] (c at the trial point), cost, lambda, nu, scale [P], jtj [P (P + 1) / 2] (packed
// upper triangle), gradient [P], status, iterations. Build options: VW, GROUP, GROUPS, STAGE,
// the model's.
#include "btfcl_vector.h"

#define P MODEL_PARAMETERS
#define PACKED (P * (P + 1) / 2)
#define UPPER(i, j) ((i) * P - (i) * ((i) - 1) / 2 + (j) - (i))    // i <= j
#define BLOCK 64                 // samples summed in float before adding to the totals
// STAGE (a build option): samples whose Jacobian rows normal_equations stages before adding
// them to J^T J, whose P (P + 1) / 2 sums outnumber a CPU's vector registers (36 for two
// lobes): added per sample, each would be loaded and stored once a sample
#define LAMBDA_START 1e-3f
#define LAMBDA_MIN 1e-9f
#define LAMBDA_MAX 1e9f           // beyond this no step lowers the cost: stop
#define TINY 1e-30f

// status codes (btfcl/compute/lm.py)
#define RUNNING 0
#define CONVERGED 1
#define ITERATION_CAP 2
#define SINGULAR 3
#define NONFINITE 4
#define AT_BOUND 5
#define STALLED 6

// The cost at theta. Per group the coefficient c is found from the residuals shifted by the
// previous coefficient c0 (linear[g]), which keeps the closed-form cost
// sum (r0 - dc A)^2 = sum r0^2 - 2 dc sum A r0 + dc^2 sum A^2 free of cancellation near the
// optimum; the new coefficients go to trial[g].
inline vecf cost_at(const vecf *theta, vecf held, __global const float *y,
                    __global const float4 *geometry, int samples, int n, int p,
                    __global const float *linear, __global float *trial) {
    model_aux aux;
    model_prepare(theta, held, &aux);
    vecf cost = (vecf)(0.0f);
    for (int first = 0, group = 0; first < samples; first += GROUP, ++group) {
#if MODEL_LINEAR
        vecf c0 = BTFCL_LOAD(linear, group * (long)n + p);
        vecf saa = (vecf)(0.0f), sar = (vecf)(0.0f);
#endif
        vecf srr = (vecf)(0.0f);
        for (int block = first; block < first + GROUP; block += BLOCK) {
            vecf brr = (vecf)(0.0f), bar = (vecf)(0.0f), baa = (vecf)(0.0f);
            #pragma unroll 2
            for (int s = block; s < min(block + BLOCK, first + GROUP); ++s) {
                vecf a, b;
                model_value(theta, &aux, geometry[s], &a, &b);
                vecf r = BTFCL_LOAD(y, ((long)p * samples) + s * VW) - b;
#if MODEL_LINEAR
                r -= c0 * a;
                baa += a * a;
                bar += a * r;
#endif
                brr += r * r;
            }
            srr += brr;
#if MODEL_LINEAR
            saa += baa;
            sar += bar;
#endif
        }
#if MODEL_LINEAR
        vecf c = max(c0 + select((vecf)(0.0f), sar / saa, saa > TINY), 0.0f);
        vecf dc = c - c0;
        srr += dc * (dc * saa - 2.0f * sar);
        BTFCL_STORE(trial, group * (long)n + p, c);
#endif
        cost += select(srr, (vecf)(0.0f), srr < 0.0f);   // rounding; NaN stays NaN
    }
    return cost;
}

// J^T J (packed) and q = J^T r at theta with the coefficients linear[g] optimal there;
// returns the cost from the residuals themselves.
inline vecf normal_equations(const vecf *theta, vecf held, __global const float *y,
                             __global const float4 *geometry, int samples, int n, int p,
                             __global const float *linear, vecf *jtj, vecf *q) {
    model_aux aux;
    model_prepare(theta, held, &aux);
    // the sums in arrays of this function, indexed by constants once the loops unroll, so
    // that they stay in registers instead of going through the caller's memory per sample
    vecf m[PACKED], g_r[P];
    for (int i = 0; i < PACKED; ++i) m[i] = (vecf)(0.0f);
    for (int i = 0; i < P; ++i) g_r[i] = (vecf)(0.0f);
    vecf cost = (vecf)(0.0f);
    for (int first = 0, group = 0; first < samples; first += GROUP, ++group) {
        vecf c = (vecf)(0.0f);
#if MODEL_LINEAR
        c = BTFCL_LOAD(linear, group * (long)n + p);
        vecf saa = (vecf)(0.0f), sag[P];
        for (int i = 0; i < P; ++i) sag[i] = (vecf)(0.0f);
#endif
        for (int block = first; block < first + GROUP; block += STAGE) {
            vecf rows[STAGE][P];        // the block's Jacobian rows, zero past the group
            #pragma unroll 2
            for (int k = 0; k < STAGE; ++k) {
                const int s = block + k;
                if (s >= first + GROUP) {
                    for (int i = 0; i < P; ++i) rows[k][i] = (vecf)(0.0f);
                    continue;
                }
                vecf a, b, g[P];
                model_jacobian(theta, &aux, geometry[s], c, &a, &b, g);
                vecf r = BTFCL_LOAD(y, ((long)p * samples) + s * VW) - c * a - b;
                cost += r * r;
                #pragma unroll
                for (int i = 0; i < P; ++i) {
                    g_r[i] += g[i] * r;
                    rows[k][i] = g[i];
#if MODEL_LINEAR
                    sag[i] += a * g[i];
#endif
                }
#if MODEL_LINEAR
                saa += a * a;
#endif
            }
            // the block's rows join each sum of J^T J in their order; with STAGE > 1 a sum
            // that does not fit in the registers goes through memory once a block
            #pragma unroll
            for (int i = 0; i < P; ++i)
                #pragma unroll
                for (int j = i; j < P; ++j) {
                    vecf sum = m[UPPER(i, j)];
                    #pragma unroll
                    for (int k = 0; k < STAGE; ++k) sum += rows[k][i] * rows[k][j];
                    m[UPPER(i, j)] = sum;
                }
        }
#if MODEL_LINEAR
        vecf projected = select((vecf)(0.0f), 1.0f / saa, (c > 0.0f) & (saa > TINY));
        for (int i = 0; i < P; ++i)
            for (int j = i; j < P; ++j) m[UPPER(i, j)] -= sag[i] * sag[j] * projected;
#endif
    }
    for (int i = 0; i < PACKED; ++i) jtj[i] = m[i];
    for (int i = 0; i < P; ++i) q[i] = g_r[i];
    return cost;
}

// delta solving (jtj + lambda diag(scale^2)) delta = q; the scaled gradient step in lanes
// where the damped matrix is not positive definite.
inline void damped_step(const vecf *jtj, const vecf *q, const vecf *scale, vecf lambda,
                        vecf *delta) {
    vecf r[PACKED];          // upper Cholesky factor, M = R^T R
    veci definite = (veci)(-1);
    for (int i = 0; i < P; ++i) {
        for (int j = i; j < P; ++j) {
            vecf m = jtj[UPPER(i, j)];
            if (i == j) m += lambda * scale[i] * scale[i];
            for (int k = 0; k < i; ++k) m -= r[UPPER(k, i)] * r[UPPER(k, j)];
            if (i == j) {
                vecf floor = 1e-7f * (jtj[UPPER(i, i)] + lambda * scale[i] * scale[i]);
                definite &= (m > floor) & (m > TINY);
                m = sqrt(select((vecf)(1.0f), m, m > TINY));
            } else {
                m /= r[UPPER(i, i)];
            }
            r[UPPER(i, j)] = m;
        }
    }
    vecf z[P];
    for (int i = 0; i < P; ++i) {          // R^T z = q
        vecf v = q[i];
        for (int k = 0; k < i; ++k) v -= r[UPPER(k, i)] * z[k];
        z[i] = v / r[UPPER(i, i)];
    }
    for (int i = P - 1; i >= 0; --i) {     // R delta = z
        vecf v = z[i];
        for (int k = i + 1; k < P; ++k) v -= r[UPPER(i, k)] * delta[k];
        delta[i] = v / r[UPPER(i, i)];
    }
    for (int i = 0; i < P; ++i) {
        vecf gradient_step = q[i] / max((1.0f + lambda) * scale[i] * scale[i], TINY);
        delta[i] = select(gradient_step, delta[i], definite);
    }
}

// Marquardt's scales: the largest column norms of J seen so far, in `lanes`.
inline void update_scales(const vecf *jtj, vecf *scale, veci lanes) {
    for (int i = 0; i < P; ++i)
        scale[i] = select(scale[i], max(scale[i], sqrt(max(jtj[UPPER(i, i)], 0.0f))), lanes);
}

// Lanes whose Jacobian is zero while the cost is not: nothing tells a step where to go.
inline veci no_information(const vecf *jtj, vecf cost) {
    veci zero = cost > 0.0f;
    for (int i = 0; i < P; ++i) zero &= jtj[UPPER(i, i)] <= 0.0f;
    return zero;
}

// Lanes whose gradient is (nearly) orthogonal to every column: max_i |q_i| / (scale_i |r|).
inline veci small_gradient(const vecf *q, const vecf *scale, vecf cost, float gtol) {
    vecf largest = (vecf)(0.0f);
    for (int i = 0; i < P; ++i) largest = max(largest, fabs(q[i]) / scale[i]);
    return (largest <= gtol * sqrt(cost)) | (cost <= 0.0f);
}

inline void load_planes(__global const float *x, int planes, int n, int p, vecf *out) {
    for (int i = 0; i < planes; ++i) out[i] = BTFCL_LOAD(x, i * (long)n + p);
}

inline void store_planes(__global float *x, int planes, int n, int p, const vecf *in) {
    for (int i = 0; i < planes; ++i) BTFCL_STORE(x, i * (long)n + p, in[i]);
}

// Copy the trial coefficients of the lanes in `lanes` to linear.
inline void keep_trial(__global float *linear, __global const float *trial, int n, int p,
                       veci lanes) {
#if MODEL_LINEAR
    for (int g = 0; g < GROUPS; ++g) {
        long at = g * (long)n + p;
        BTFCL_STORE(linear, at, select(BTFCL_LOAD(linear, at), BTFCL_LOAD(trial, at), lanes));
    }
#endif
}

// What the host learns of the model (btfcl/compute/lm.py): its parameter count and whether
// it has linear coefficients.
__kernel void lm_describe(__global int *out) {
    out[0] = MODEL_PARAMETERS;
    out[1] = MODEL_LINEAR;
}

// Cost, coefficients, normal equations and scales at the starting theta; status RUNNING,
// or NONFINITE (non-finite parameters or cost: theta is left as given), or CONVERGED
// (zero gradient), or SINGULAR (zero Jacobian). linear holds zeros (passes = 2: the second
// pass shifts by the first's coefficients, see cost_at) or a close guess (passes = 1).
__kernel void lm_start(__global const float *y, __global const float4 *geometry,
                       __global const float *held, const int samples, const int n,
                       __global const float *theta, __global float *linear,
                       __global float *trial, __global float *cost, __global float *lambda,
                       __global float *nu, __global float *scale, __global float *jtj,
                       __global float *gradient, __global int *status,
                       __global int *iterations, const int passes, const float gtol) {
    const int p = get_global_id(0) * VW;
    if (p >= n) return;
    vecf th[P], m[PACKED], q[P], d[P];
    load_planes(theta, P, n, p, th);
    vecf k = BTFCL_LOAD(held, p);
    veci all = (veci)(-1);
    for (int pass = 0; pass < passes * MODEL_LINEAR; ++pass) {
        cost_at(th, k, y, geometry, samples, n, p, linear, trial);
        keep_trial(linear, trial, n, p, all);
    }
    vecf c = normal_equations(th, k, y, geometry, samples, n, p, linear, m, q);
    for (int i = 0; i < P; ++i) {        // the column norms; 1 for columns that are zero
        vecf norm = sqrt(max(m[UPPER(i, i)], 0.0f));
        d[i] = select((vecf)(1.0f), norm, norm > 0.0f);
    }
    veci finite = isfinite(c);
    for (int i = 0; i < P; ++i) finite &= isfinite(th[i]);
    for (int i = 0; i < PACKED; ++i) finite &= isfinite(m[i]);
    veci done = small_gradient(q, d, c, gtol);
    veci st = select(select((veci)(RUNNING), (veci)(CONVERGED), done), (veci)(SINGULAR),
                     no_information(m, c));
    st = select(st, (veci)(NONFINITE), BTFCL_NOT(finite));
    BTFCL_STORE(cost, p, select((vecf)(INFINITY), c, finite));
    BTFCL_STORE(lambda, p, (vecf)(LAMBDA_START));
    BTFCL_STORE(nu, p, (vecf)(2.0f));
    store_planes(scale, P, n, p, d);
    store_planes(jtj, PACKED, n, p, m);
    store_planes(gradient, P, n, p, q);
    BTFCL_STOREI(status, p, st);
    BTFCL_STOREI(iterations, p, (veci)(0));
}

// Up to `steps` iterations of the lanes still RUNNING. A lane stops CONVERGED when a kept
// step lowers the cost by at most ftol (relative), or moves theta by at most xtol
// (relative, scaled, and times 1 + lambda: under heavy damping about the scaled gradient
// step's length, since a run of rejected steps grows lambda, and a step that damping
// shrank has not converged), or leaves a gradient below gtol (small_gradient), or when a
// rejected step promised at most ftol, or when lambda exceeds LAMBDA_MAX (no step lowers
// the cost in float32); AT_BOUND instead where the step it stops on was rejected for
// leaving the parameter bounds (model_valid) or the parameters it stops at lie on one
// (model_at_bound), STALLED where that step's cost was not finite; SINGULAR when the
// Jacobian is zero (no_information); ITERATION_CAP after max_iterations trial steps.
__kernel void lm_iterate(__global const float *y, __global const float4 *geometry,
                         __global const float *held, const int samples, const int n,
                         __global float *theta, __global float *linear, __global float *trial,
                         __global float *cost, __global float *lambda, __global float *nu,
                         __global float *scale, __global float *jtj, __global float *gradient, __global int *status,
                         __global int *iterations, const int max_iterations, const int steps,
                         const float ftol, const float xtol, const float gtol) {
    const int p = get_global_id(0) * VW;
    if (p >= n) return;
    veci st = BTFCL_LOADI(status, p);
    veci active = st == RUNNING;
    if (!BTFCL_ANY(active)) return;
    vecf th[P], m[PACKED], q[P], d[P];
    load_planes(theta, P, n, p, th);
    load_planes(jtj, PACKED, n, p, m);
    load_planes(gradient, P, n, p, q);
    load_planes(scale, P, n, p, d);
    vecf c = BTFCL_LOAD(cost, p), lam = BTFCL_LOAD(lambda, p), growth = BTFCL_LOAD(nu, p);
    vecf k = BTFCL_LOAD(held, p);
    veci it = BTFCL_LOADI(iterations, p);
    for (int step = 0; step < steps && BTFCL_ANY(active); ++step) {
        vecf delta[P], candidate[P];
        damped_step(m, q, d, lam, delta);
        vecf promised = (vecf)(0.0f), moved = promised, size = promised;
        for (int i = 0; i < P; ++i) {
            delta[i] = select((vecf)(0.0f), delta[i], active);
            candidate[i] = th[i] + delta[i];
            promised += q[i] * delta[i] + lam * d[i] * d[i] * delta[i] * delta[i];
            moved += d[i] * d[i] * delta[i] * delta[i];
            size += d[i] * d[i] * th[i] * th[i];
        }
        vecf trial_cost = cost_at(candidate, k, y, geometry, samples, n, p, linear, trial);
        veci valid = model_valid(candidate);
        veci kept = active & valid & (trial_cost < c);   // false for NaN
        veci rejected = active & BTFCL_NOT(kept);
        // why a rejected step failed, should the lane stop on it
        veci reason = select(select((veci)(CONVERGED), (veci)(STALLED),
                                    BTFCL_NOT(isfinite(trial_cost))),
                             (veci)(AT_BOUND), BTFCL_NOT(valid));
        it += select((veci)(0), (veci)(1), active);
        veci done = kept & ((c - trial_cost <= ftol * c)
                            | ((1.0f + lam) * sqrt(moved) <= xtol * (sqrt(size) + xtol)));
        done |= rejected & (promised <= ftol * c);
        for (int i = 0; i < P; ++i) th[i] = select(th[i], candidate[i], kept);
        keep_trial(linear, trial, n, p, kept);
        vecf gain = 2.0f * (c - trial_cost) / max(promised, TINY) - 1.0f;
        vecf shrink = max(1.0f / 3.0f, 1.0f - gain * gain * gain);
        lam = select(select(lam, lam * growth, rejected), max(lam * shrink, LAMBDA_MIN), kept);
        growth = select(select(growth, growth * 2.0f, rejected), (vecf)(2.0f), kept);
        if (BTFCL_ANY(kept)) {
            vecf m2[PACKED], q2[P];
            vecf c2 = normal_equations(th, k, y, geometry, samples, n, p, linear, m2, q2);
            for (int i = 0; i < PACKED; ++i) m[i] = select(m[i], m2[i], kept);
            for (int i = 0; i < P; ++i) q[i] = select(q[i], q2[i], kept);
            // the residuals' own cost where finite (it can only differ by rounding)
            c = select(c, select(trial_cost, c2, isfinite(c2)), kept);
            update_scales(m, d, kept);
            done |= kept & small_gradient(q, d, c, gtol);
            st = select(st, (veci)(SINGULAR), kept & no_information(m, c));
        }
        veci stop = active & (st == RUNNING) & (done | (lam > LAMBDA_MAX));
        veci outcome = select(select((veci)(CONVERGED), reason, rejected), (veci)(AT_BOUND),
                              model_at_bound(th));
        st = select(st, outcome, stop);
        st = select(st, (veci)(ITERATION_CAP), (st == RUNNING) & (it >= max_iterations));
        active = st == RUNNING;
    }
    store_planes(theta, P, n, p, th);
    store_planes(jtj, PACKED, n, p, m);
    store_planes(gradient, P, n, p, q);
    store_planes(scale, P, n, p, d);
    BTFCL_STORE(cost, p, c);
    BTFCL_STORE(lambda, p, lam);
    BTFCL_STORE(nu, p, growth);
    BTFCL_STOREI(status, p, st);
    BTFCL_STOREI(iterations, p, it);
}
