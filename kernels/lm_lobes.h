// What the lobe models' Levenberg-Marquardt programs share (lm_laf.cl, lm_slaf.cl,
// lm_rf.cl): K Lafortune lobes (btfcl_lobes.h) as the 4 K parameters, the bound a step may
// reach, and the per-pass values: the exponents, dn/du and the problem's held diffuse
// luminance (0 for LAF, which fits it as its linear coefficient).
#pragma once
#include "btfcl_lobes.h"

#define MODEL_PARAMETERS (4 * LOBES)
// parameters a step may reach, and where they sit at the edge of that range
#define model_valid lobes_valid
#define model_at_bound lobes_at_bound

typedef struct { vecf exponent[LOBES], slope[LOBES], diffuse; } model_aux;

inline void model_prepare(const vecf *theta, vecf held, model_aux *aux) {
    lobe_exponents(theta, aux->exponent, aux->slope);
    aux->diffuse = held;
}
