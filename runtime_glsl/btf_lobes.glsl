// btfcl runtime: the lobe models LAF, SLAF and RF (Meseth et al. 2003, section 3), evaluated
// per texel from their textures. LAF is analytic in both directions; SLAF and RF blend their
// per-view outputs over the three measured views around the query view, each at the query
// light itself. Needs btf_common.glsl.
//
// Every function returns linear RGB at texture coordinate `uv` for unit local directions
// `view` and `light`, cosine included (do not multiply by n . l again); 0 for light.z <= 0.
// albedo, lobes, scale: the output's textures of those names; view_lut / view_triangles:
// its view lookup textures; size: material (W, H); lobe_count: K.
#ifndef BTF_LOBES_GLSL
#define BTF_LOBES_GLSL

// The Lafortune lobe max(dot(C, w), 0)^n of lobe = (Cx, Cy, Cz, n).
float btf_lobe(vec4 lobe, vec3 w) {
    float base = dot(lobe.xyz, w);
    return base > 0.0 ? exp2(lobe.w * log2(base)) : 0.0;
}

// LAF's lz (rho_d + rho_s sum_k s_k(v, l)) at one texel.
vec3 btf_laf_texel(sampler2DArray albedo, sampler2DArray lobes, ivec2 size, int lobe_count,
                   ivec2 texel, vec3 view, vec3 light) {
    float s = 0.0;
    for (int k = 0; k < lobe_count; ++k)
        s += btf_lobe(btf_slot_fetch(lobes, size, k, texel), view * light);
    return light.z * (btf_slot_fetch(albedo, size, 0, texel).rgb
                      + btf_slot_fetch(albedo, size, 1, texel).rgb * s);
}

vec3 btf_laf(sampler2DArray albedo, sampler2DArray lobes, ivec2 size, int lobe_count,
             vec2 uv, vec3 view, vec3 light) {
    if (light.z <= 0.0) return vec3(0.0);
    return btf_laf_texel(albedo, lobes, size, lobe_count, btf_texel(uv, size), view, light);
}

vec3 btf_slaf(sampler2DArray albedo, sampler2DArray lobes, sampler2DArray scale,
              usampler2D view_lut, sampler2DArray view_triangles, ivec2 size, int lobe_count,
              vec2 uv, vec3 view, vec3 light) {
    if (light.z <= 0.0) return vec3(0.0);
    ivec3 vi;
    vec3 vw;
    vec2 points[3];
    btf_direction_triangle(view_lut, view_triangles, view, vi, vw, points[0], points[1],
                           points[2]);
    ivec2 texel = btf_texel(uv, size);
    vec3 result = vec3(0.0);
    for (int a = 0; a < 3; ++a) {
        if (vw[a] != 0.0) {
            vec3 measured = btf_unparabolic(points[a]);
            result += vw[a] * btf_slot_fetch(scale, size, vi[a], texel).rgb
                      * btf_laf_texel(albedo, lobes, size, lobe_count, texel, measured, light);
        }
    }
    return result;
}

vec3 btf_rf(sampler2DArray albedo, sampler2DArray lobes, usampler2D view_lut,
            sampler2DArray view_triangles, ivec2 size, int lobe_count, vec2 uv, vec3 view,
            vec3 light) {
    if (light.z <= 0.0) return vec3(0.0);
    ivec3 vi;
    vec3 vw;
    btf_direction_weights(view_lut, view_triangles, view, vi, vw);
    ivec2 texel = btf_texel(uv, size);
    vec3 diffuse = btf_slot_fetch(albedo, size, 0, texel).rgb;
    vec3 result = vec3(0.0);
    for (int a = 0; a < 3; ++a) {
        if (vw[a] != 0.0) {
            float s = 0.0;
            for (int k = 0; k < lobe_count; ++k)
                s += btf_lobe(btf_slot_fetch(lobes, size, vi[a] * lobe_count + k, texel),
                              light);
            result += vw[a] * (diffuse + btf_slot_fetch(albedo, size, 1 + vi[a], texel).rgb
                               * s);
        }
    }
    return light.z * result;
}

#endif  // BTF_LOBES_GLSL
