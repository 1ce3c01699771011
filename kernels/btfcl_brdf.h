// Microfacet BRDF used by the synthetic material renderer.
#pragma once

// Reflected radiance factor pi * f(v, l) * (n . l) of a Lambertian + GGX surface.
//
// rho_d: diffuse albedo, f0: Schlick reflectance at normal incidence, alpha: GGX roughness.
// Uses the height-correlated Smith visibility term (Heitz 2014), which already contains the
// 1 / (4 (n . l) (n . v)) factor. Returns 0 when the light is behind the surface.
inline float3 btfcl_brdf_cos(float3 n, float3 v, float3 l, float3 rho_d, float3 f0,
                             float alpha) {
    // branch-free, so that CPU compilers can vectorize across work-items
    float facing = dot(n, l) > 0.0f ? 1.0f : 0.0f;
    float nl = fmax(dot(n, l), 1e-4f);
    float nv = fmax(dot(n, v), 1e-4f);   // a hit facet can face away by a rounding error
    float3 h = normalize(v + l);
    float nh = fmax(dot(n, h), 0.0f);
    float a2 = alpha * alpha;
    float d = nh * nh * (a2 - 1.0f) + 1.0f;
    float ndf = a2 / (M_PI_F * d * d);
    float vis = 0.5f / (nl * sqrt(nv * nv * (1.0f - a2) + a2)
                        + nv * sqrt(nl * nl * (1.0f - a2) + a2));
    float c = 1.0f - fmax(dot(v, h), 0.0f);
    float fresnel_weight = c * c * c * c * c;
    float3 fresnel = f0 + (1.0f - f0) * fresnel_weight;
    return facing * (rho_d + M_PI_F * ndf * vis * fresnel) * nl;
}
