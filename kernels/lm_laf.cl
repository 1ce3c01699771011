// LAF in luminance for Levenberg-Marquardt (lm.h): per texel, over the samples (v, l),
//   Y(v, l) ~ lz (c + sum_k s_k(v, l)),
// with the diffuse luminance c the linear coefficient (one group: all samples) and the lobes
// on w = (vx lx, vy ly, vz lz). geometry[s] = (vx lx, vy ly, vz lz, lz).
#include "lm_lobes.h"

#define MODEL_LINEAR 1

inline void model_value(const vecf *theta, const model_aux *aux, float4 geometry,
                        vecf *a, vecf *b) {
    *a = (vecf)(geometry.w);
    *b = geometry.w * lobe_sum(theta, aux->exponent, geometry);
}

inline void model_jacobian(const vecf *theta, const model_aux *aux, float4 geometry, vecf c,
                           vecf *a, vecf *b, vecf *g) {
    *a = (vecf)(geometry.w);
    *b = geometry.w * lobe_sum_gradient(theta, aux->exponent, aux->slope, geometry,
                                        (vecf)(geometry.w), g);
}

#include "lm.h"
