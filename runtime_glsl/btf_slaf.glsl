// btfcl runtime: scaled Lafortune lobes (SLAF, Daubert et al. 2001; Meseth et al. 2003,
// section 3): LAF times an RGB scale per measured view. Needs btf_texture.glsl,
// btf_directions.glsl and btf_laf.glsl.
#ifndef BTF_SLAF_GLSL
#define BTF_SLAF_GLSL

// Linear RGB of SLAF at texture coordinate `uv` for unit local directions `view` and
// `light`, cosine included (do not multiply by n . l again), from mip level `level`; 0 for
// light.z <= 0. The per-view outputs T_v LAF(v, light) at the three measured views around
// `view` are blended with the view lookup's weights, each evaluated at `light` itself; the
// measured views come from the triangle table's disc points. albedo, lobes, scale: the
// output's textures of those names; view_lut / view_triangles: its view lookup textures;
// size: material (W, H) at level 0; lobe_count: K.
vec3 btf_slaf_level(sampler2DArray albedo, sampler2DArray lobes, sampler2DArray scale,
                    usampler2D view_lut, sampler2DArray view_triangles, ivec2 size,
                    int lobe_count, vec2 uv, vec3 view, vec3 light, int level) {
    if (light.z <= 0.0) return vec3(0.0);
    ivec3 vi;
    vec3 vw;
    vec2 points[3];
    btf_direction_triangle(view_lut, view_triangles, view, vi, vw, points[0], points[1],
                           points[2]);
    ivec2 at = btf_level_size(size, level);
    ivec2 texel = btf_texel(uv, at);
    vec3 result = vec3(0.0);
    for (int a = 0; a < 3; ++a) {
        if (vw[a] != 0.0) {
            vec3 measured = btf_unparabolic(points[a]);
            result += vw[a] * btf_slot_fetch(scale, at, vi[a], texel, level).rgb
                      * btf_laf_texel(albedo, lobes, at, lobe_count, texel, level, measured,
                                      light);
        }
    }
    return result;
}

// btf_slaf_level at level 0, the full-resolution material.
vec3 btf_slaf(sampler2DArray albedo, sampler2DArray lobes, sampler2DArray scale,
              usampler2D view_lut, sampler2DArray view_triangles, ivec2 size, int lobe_count,
              vec2 uv, vec3 view, vec3 light) {
    return btf_slaf_level(albedo, lobes, scale, view_lut, view_triangles, size, lobe_count,
                          uv, view, light, 0);
}

#endif  // BTF_SLAF_GLSL
