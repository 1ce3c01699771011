// btfcl runtime: Lafortune lobes (LAF, McAllister et al. 2002; Meseth et al. 2003, section
// 3), evaluated per texel from their textures. Needs btf_texture.glsl.
#ifndef BTF_LAF_GLSL
#define BTF_LAF_GLSL

// The Lafortune lobe max(dot(C, w), 0)^n of lobe = (Cx, Cy, Cz, n).
float btf_lobe(vec4 lobe, vec3 w) {
    float base = dot(lobe.xyz, w);
    return base > 0.0 ? exp2(lobe.w * log2(base)) : 0.0;
}

// LAF's lz (rho_d + rho_s sum_k s_k(v, l)) at one texel of mip level `level` (`size`: the
// material's at that level).
vec3 btf_laf_texel(sampler2DArray albedo, sampler2DArray lobes, ivec2 size, int lobe_count,
                   ivec2 texel, int level, vec3 view, vec3 light) {
    float s = 0.0;
    for (int k = 0; k < lobe_count; ++k)
        s += btf_lobe(btf_slot_fetch(lobes, size, k, texel, level), view * light);
    return light.z * (btf_slot_fetch(albedo, size, 0, texel, level).rgb
                      + btf_slot_fetch(albedo, size, 1, texel, level).rgb * s);
}

// Linear RGB of LAF at texture coordinate `uv` for unit local directions `view` and
// `light`, cosine included (do not multiply by n . l again), from mip level `level` (0 to
// the manifest's mip_levels); 0 for light.z <= 0. Analytic in both directions: the lobes
// are evaluated at the query directions themselves. albedo, lobes: the output's textures of
// those names; size: material (W, H) at level 0; lobe_count: K (the manifest's
// parameters.lobes).
vec3 btf_laf_level(sampler2DArray albedo, sampler2DArray lobes, ivec2 size, int lobe_count,
                   vec2 uv, vec3 view, vec3 light, int level) {
    if (light.z <= 0.0) return vec3(0.0);
    ivec2 at = btf_level_size(size, level);
    return btf_laf_texel(albedo, lobes, at, lobe_count, btf_texel(uv, at), level, view, light);
}

// btf_laf_level at level 0, the full-resolution material.
vec3 btf_laf(sampler2DArray albedo, sampler2DArray lobes, ivec2 size, int lobe_count,
             vec2 uv, vec3 view, vec3 light) {
    return btf_laf_level(albedo, lobes, size, lobe_count, uv, view, light, 0);
}

#endif  // BTF_LAF_GLSL
