// RF in luminance for Levenberg-Marquardt (lm.h): per texel and measured view, over the
// lights l,
//   Y(l) ~ lz (d + sum_k (a_k lx + b_k ly + c_k lz)^n_k),
// with the diffuse luminance d held (the problem's held input, from LAF) and no linear
// coefficient. geometry[s] = (lx, ly, lz, lz).
#include "lm_lobes.h"

#define MODEL_LINEAR 0

inline void model_value(const vecf *theta, const model_aux *aux, float4 geometry,
                        vecf *a, vecf *b) {
    *a = (vecf)(0.0f);
    *b = geometry.w * (aux->diffuse + lobe_sum(theta, aux->exponent, geometry));
}

inline void model_jacobian(const vecf *theta, const model_aux *aux, float4 geometry, vecf c,
                           vecf *a, vecf *b, vecf *g) {
    *a = (vecf)(0.0f);
    *b = geometry.w * (aux->diffuse + lobe_sum_gradient(theta, aux->exponent, aux->slope,
                                                        geometry, (vecf)(geometry.w), g));
}

#include "lm.h"
