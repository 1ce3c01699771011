// SLAF in luminance for Levenberg-Marquardt (lm.h): per texel, over the samples (v, l),
//   Y(v, l) ~ T_v lz (d + sum_k s_k(v, l)),
// with the view scales T_v the linear coefficients (one group per view: GROUP = lights), the
// diffuse luminance d held (the problem's held input, from LAF) and the lobes on
// w = (vx lx, vy ly, vz lz). geometry[s] = (vx lx, vy ly, vz lz, lz).
#include "lm_lobes.h"

#define MODEL_LINEAR 1

inline void model_value(const vecf *theta, const model_aux *aux, float4 geometry,
                        vecf *a, vecf *b) {
    *a = geometry.w * (aux->diffuse + lobe_sum(theta, aux->exponent, geometry));
    *b = (vecf)(0.0f);
}

inline void model_jacobian(const vecf *theta, const model_aux *aux, float4 geometry, vecf c,
                           vecf *a, vecf *b, vecf *g) {
    vecf lobes = lobe_sum_gradient(theta, aux->exponent, aux->slope, geometry,
                                   c * geometry.w, g);
    *a = geometry.w * (aux->diffuse + lobes);
    *b = (vecf)(0.0f);
}

#include "lm.h"
