// btfcl runtime: reflectance fields (RF, Meseth et al. 2003, section 3): per measured view
// its own RGB lobe albedo and lobes on the light direction. Needs btf_texture.glsl,
// btf_directions.glsl and btf_laf.glsl (for btf_lobe).
#ifndef BTF_RF_GLSL
#define BTF_RF_GLSL

// Linear RGB of RF at texture coordinate `uv` for unit local directions `view` and `light`,
// cosine included (do not multiply by n . l again), from mip level `level`; 0 for
// light.z <= 0. The per-view outputs lz (rho_d + rho_v sum_k s_vk(light)) at the three
// measured views around `view` are blended with the view lookup's weights. albedo (slot 0:
// rho_d, slot 1 + v: rho_v) and lobes (slot v K + k: lobe k of view v): the output's
// textures of those names; view_lut / view_triangles: its view lookup textures; size:
// material (W, H) at level 0; lobe_count: K.
vec3 btf_rf_level(sampler2DArray albedo, sampler2DArray lobes, usampler2D view_lut,
                  sampler2DArray view_triangles, ivec2 size, int lobe_count, vec2 uv,
                  vec3 view, vec3 light, int level) {
    if (light.z <= 0.0) return vec3(0.0);
    ivec3 vi;
    vec3 vw;
    btf_direction_weights(view_lut, view_triangles, view, vi, vw);
    ivec2 at = btf_level_size(size, level);
    ivec2 texel = btf_texel(uv, at);
    vec3 diffuse = btf_slot_fetch(albedo, at, 0, texel, level).rgb;
    vec3 result = vec3(0.0);
    for (int a = 0; a < 3; ++a) {
        if (vw[a] != 0.0) {
            float s = 0.0;
            for (int k = 0; k < lobe_count; ++k)
                s += btf_lobe(btf_slot_fetch(lobes, at, vi[a] * lobe_count + k, texel, level),
                              light);
            result += vw[a] * (diffuse + btf_slot_fetch(albedo, at, 1 + vi[a], texel,
                                                        level).rgb * s);
        }
    }
    return light.z * result;
}

// btf_rf_level at level 0, the full-resolution material.
vec3 btf_rf(sampler2DArray albedo, sampler2DArray lobes, usampler2D view_lut,
            sampler2DArray view_triangles, ivec2 size, int lobe_count, vec2 uv, vec3 view,
            vec3 light) {
    return btf_rf_level(albedo, lobes, view_lut, view_triangles, size, lobe_count, uv, view,
                        light, 0);
}

#endif  // BTF_RF_GLSL
