// Synthetic BTF renderer: a periodic height field with a spatially varying BRDF, seen
// orthographically from each view and lit by distant lights, with self-occlusion (the view
// ray stops at the first surface it meets) and soft self-shadowing.
//
// Build options: GRID (map resolution), TRACE_STEP (march step in grid cells), BISECTIONS,
// MAX_STEPS, PENUMBRA (1 / tangent of the penumbra angle).
#include "btfcl_grid.h"
#include "btfcl_brdf.h"

// Steps of a march over a horizontal distance `reach`, at most MAX_STEPS.
inline int march_steps(float reach) {
    return clamp((int)ceil(reach * GRID / TRACE_STEP), 1, MAX_STEPS);
}

// The first surface point met by the ray coming from direction `dir` towards the point
// `base` of the base plane. Heights lie in [0, relief], so the ray enters the relief at
// horizontal distance relief * tan(theta) from `base` and meets the surface by `base`.
inline float2 first_hit(__global const float *height, float2 base, float3 dir, float relief) {
    float sin_theta = length(dir.xy);
    if (sin_theta < 1e-6f) return base;
    float2 heading = dir.xy / sin_theta;
    float cot_theta = dir.z / sin_theta;                   // height gained per unit distance
    float reach = relief / cot_theta;
    int steps = march_steps(reach);
    float step = reach / steps;
    float above = reach;                                   // distance known to be above
    float below = 0.0f;
    for (int k = 1; k <= steps; ++k) {
        float d = reach - k * step;
        if (d * cot_theta <= btfcl_grid_sample(height, base + d * heading)) {
            below = d;
            above = d + step;
            break;
        }
    }
    for (int k = 0; k < BISECTIONS; ++k) {
        float d = 0.5f * (above + below);
        if (d * cot_theta <= btfcl_grid_sample(height, base + d * heading)) below = d;
        else above = d;
    }
    return base + below * heading;
}

// For every texel seen from one view: where the view ray hits the surface, and the surface
// there. surface[3 * t + 0..2] = (u, v, n.x, n.y), (n.z, rho_d), (f0, alpha).
__kernel void trace_views(__global const float *height, __global const float8 *params,
                          __global const float4 *views, const int view, const int size,
                          const float relief, __global float4 *surface) {
    int t = get_global_id(0);
    int texels = size * size;
    if (t >= texels) return;
    int row = t / size, col = t % size;
    // texture coordinates of the texel centre: row 0 is the top row (v = 1)
    float2 base = (float2)((col + 0.5f) / size, 1.0f - (row + 0.5f) / size);
    float2 hit = first_hit(height, base, views[view].xyz, relief);
    float3 n = btfcl_grid_normal(height, hit);
    float8 p = btfcl_grid_sample8(params, hit);
    int out = 3 * t;
    surface[out + 0] = (float4)(hit, n.x, n.y);
    surface[out + 1] = (float4)(n.z, p.s0, p.s1, p.s2);
    surface[out + 2] = (float4)(p.s3, p.s4, p.s5, p.s6);
}

// Soft visibility of each light at each grid sample: 0 in shadow, 1 fully lit.
__kernel void shadow_map(__global const float *height, __global const float4 *lights,
                         const float relief, __global float *visibility) {
    int cell = get_global_id(0);
    int light = get_global_id(1);
    if (cell >= GRID * GRID) return;
    float3 dir = lights[light].xyz;
    float sin_theta = length(dir.xy);
    float lit = 1.0f;
    // at the relief's top (h0 == relief) nothing lies above: fully lit
    if (sin_theta > 1e-6f && height[cell] < relief) {
        float2 start = (float2)((cell % GRID + 0.5f) / GRID, (cell / GRID + 0.5f) / GRID);
        float h0 = height[cell];
        float2 heading = dir.xy / sin_theta;
        float cot_theta = dir.z / sin_theta;
        float reach = (relief - h0) / cot_theta;           // where the ray leaves the relief
        int steps = march_steps(reach);
        float step = reach / steps;
        for (int k = 1; k <= steps; ++k) {
            float d = k * step;
            float clearance = h0 + d * cot_theta
                              - btfcl_grid_sample(height, start + d * heading);
            // clearance / d is the tangent of the angle by which the ray clears the relief
            float shade = PENUMBRA * clearance / d;
            lit = shade < lit ? shade : lit;
        }
    }
    visibility[light * GRID * GRID + cell] = clamp(lit, 0.0f, 1.0f);
}

// Values of all texels and lights for one view: out[(light * texels + t) * 3 + channel].
__kernel void shade(__global const float4 *surface, __global const float *visibility,
                    __global const float4 *views, __global const float4 *lights,
                    const int view, const int size, const float ambient,
                    __global float *out) {
    int t = get_global_id(0);
    int light = get_global_id(1);
    int texels = size * size;
    if (t >= texels) return;
    int at = 3 * t;
    float4 s0 = surface[at], s1 = surface[at + 1], s2 = surface[at + 2];
    float3 n = (float3)(s0.z, s0.w, s1.x);
    float3 rho_d = s1.yzw;
    float3 l = lights[light].xyz;
    float lit = btfcl_grid_sample(visibility + light * GRID * GRID, s0.xy);
    float3 value = lit * btfcl_brdf_cos(n, views[view].xyz, l, rho_d, s2.xyz, s2.w)
                   + ambient * rho_d * fmax(l.z, 0.0f);
    vstore3(value, light * texels + t, out);
}
