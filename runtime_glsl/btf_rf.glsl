// btfcl runtime: reflectance fields (RF, Meseth et al. 2003, section 3): per measured view
// its own RGB lobe albedo and lobes on the light direction. Needs btf_texture.glsl,
// btf_directions.glsl and btf_laf.glsl (for its lobe helpers).
#ifndef BTF_RF_GLSL
#define BTF_RF_GLSL

// Mean of RF over `taps` texels of mip level `level` along the uv segment `span` centred on
// uv (btf_tap_texel), for unit local directions `view` and `light`: linear RGB, cosine
// included (do not multiply by n . l again); 0 for light.z <= 0. The per-view outputs
// lz (rho_d + rho_v sum_k s_vk(light)) at the three measured views around `view` (the
// lobes at `light` within the measured elevation, btf_measured) are
// blended with the view lookup's weights (which sum to 1, so rho_d is taken once); the
// lookup is made once for all taps. albedo (slot 0: rho_d, slot 1 + v: rho_v) and lobes
// (slot v K + k: lobe k of view v): the output's textures of those names; view_lut /
// view_triangles: its view lookup textures; size: material (W, H) at level 0; lobe_count: K.
vec3 btf_rf_taps(sampler2DArray albedo, sampler2DArray lobes, usampler2D view_lut,
                 sampler2DArray view_triangles, ivec2 size, int lobe_count, vec2 uv,
                 vec3 view, vec3 light, int level, vec2 span, int taps) {
    if (light.z <= 0.0) return vec3(0.0);
    ivec3 vi;
    vec3 vw;
    btf_direction_weights(view_lut, view_triangles, view, vi, vw);
    ivec2 at = btf_level_size(size, level);
    ivec3 diffuse = btf_level_origin(albedo, size, 0, level);
    vec3 lobe_light = btf_measured(light);
    vec3 sum = vec3(0.0);
    for (int t = 0; t < taps; ++t)
        sum += texelFetch(albedo, diffuse + ivec3(btf_tap_texel(uv, span, t, taps, at), 0),
                          level).rgb;
    for (int a = 0; a < 3; ++a) {
        if (vw[a] != 0.0) {
            ivec3 specular = btf_level_origin(albedo, size, 1 + vi[a], level);
            ivec3 origins[BTF_MAX_LOBES];
            btf_lobe_origins(lobes, size, vi[a] * lobe_count, lobe_count, level, origins);
            for (int t = 0; t < taps; ++t) {
                ivec3 texel = ivec3(btf_tap_texel(uv, span, t, taps, at), 0);
                vec4 values[BTF_MAX_LOBES];
                btf_lobe_fetch(lobes, origins, lobe_count, texel.xy, level, values);
                sum += vw[a] * texelFetch(albedo, specular + texel, level).rgb
                       * btf_lobe_sum(values, lobe_count, lobe_light);
            }
        }
    }
    return light.z * sum / float(taps);
}

// RF at texture coordinate `uv` from mip level `level`: btf_rf_taps with one tap.
vec3 btf_rf_level(sampler2DArray albedo, sampler2DArray lobes, usampler2D view_lut,
                  sampler2DArray view_triangles, ivec2 size, int lobe_count, vec2 uv,
                  vec3 view, vec3 light, int level) {
    return btf_rf_taps(albedo, lobes, view_lut, view_triangles, size, lobe_count, uv, view,
                       light, level, vec2(0.0), 1);
}

// btf_rf_level at level 0, the full-resolution material.
vec3 btf_rf(sampler2DArray albedo, sampler2DArray lobes, usampler2D view_lut,
            sampler2DArray view_triangles, ivec2 size, int lobe_count, vec2 uv, vec3 view,
            vec3 light) {
    return btf_rf_level(albedo, lobes, view_lut, view_triangles, size, lobe_count, uv, view,
                        light, 0);
}

#endif  // BTF_RF_GLSL
