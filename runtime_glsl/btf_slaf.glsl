// btfcl runtime: scaled Lafortune lobes (SLAF, Daubert et al. 2001; Meseth et al. 2003,
// section 3): LAF times an RGB scale per measured view. Needs btf_texture.glsl,
// btf_directions.glsl and btf_laf.glsl.
#ifndef BTF_SLAF_GLSL
#define BTF_SLAF_GLSL

// Mean of SLAF over `taps` texels of mip level `level` along the uv segment `span` centred
// on uv (btf_tap_texel), for unit local directions `view` and `light`: linear RGB, cosine
// included (do not multiply by n . l again); 0 for light.z <= 0. The per-view outputs
// T_v LAF(v, light) at the three measured views around `view` are blended with the view
// lookup's weights, each evaluated at `light` itself (within the measured elevation,
// btf_measured); the measured views come from the
// triangle table's disc points. The lookup is made once for all taps. albedo, lobes, scale:
// the output's textures of those names; view_lut / view_triangles: its view lookup
// textures; size: material (W, H) at level 0; lobe_count: K.
vec3 btf_slaf_taps(sampler2DArray albedo, sampler2DArray lobes, sampler2DArray scale,
                   usampler2D view_lut, sampler2DArray view_triangles, ivec2 size,
                   int lobe_count, vec2 uv, vec3 view, vec3 light, int level, vec2 span,
                   int taps) {
    if (light.z <= 0.0) return vec3(0.0);
    ivec3 vi;
    vec3 vw;
    vec2 points[3];
    btf_direction_triangle(view_lut, view_triangles, view, vi, vw, points[0], points[1],
                           points[2]);
    ivec2 at = btf_level_size(size, level);
    ivec3 diffuse = btf_level_origin(albedo, size, 0, level);
    ivec3 specular = btf_level_origin(albedo, size, 1, level);
    ivec3 origins[BTF_MAX_LOBES];
    btf_lobe_origins(lobes, size, 0, lobe_count, level, origins);
    ivec3 scales[3];
    vec3 products[3];                      // measured view times light, per blended view
    vec3 lobe_light = btf_measured(light);
    for (int a = 0; a < 3; ++a) {
        scales[a] = btf_level_origin(scale, size, vi[a], level);
        products[a] = btf_unparabolic(points[a]) * lobe_light;
    }
    vec3 sum = vec3(0.0);
    for (int t = 0; t < taps; ++t) {
        ivec3 texel = ivec3(btf_tap_texel(uv, span, t, taps, at), 0);
        vec3 rho_d = texelFetch(albedo, diffuse + texel, level).rgb;
        vec3 rho_s = texelFetch(albedo, specular + texel, level).rgb;
        vec4 values[BTF_MAX_LOBES];
        btf_lobe_fetch(lobes, origins, lobe_count, texel.xy, level, values);
        for (int a = 0; a < 3; ++a)
            if (vw[a] != 0.0)
                sum += vw[a] * texelFetch(scale, scales[a] + texel, level).rgb
                       * (rho_d + rho_s * btf_lobe_sum(values, lobe_count, products[a]));
    }
    return light.z * sum / float(taps);
}

// SLAF at texture coordinate `uv` from mip level `level`: btf_slaf_taps with one tap.
vec3 btf_slaf_level(sampler2DArray albedo, sampler2DArray lobes, sampler2DArray scale,
                    usampler2D view_lut, sampler2DArray view_triangles, ivec2 size,
                    int lobe_count, vec2 uv, vec3 view, vec3 light, int level) {
    return btf_slaf_taps(albedo, lobes, scale, view_lut, view_triangles, size, lobe_count, uv,
                         view, light, level, vec2(0.0), 1);
}

// btf_slaf_level at level 0, the full-resolution material.
vec3 btf_slaf(sampler2DArray albedo, sampler2DArray lobes, sampler2DArray scale,
              usampler2D view_lut, sampler2DArray view_triangles, ivec2 size, int lobe_count,
              vec2 uv, vec3 view, vec3 light) {
    return btf_slaf_level(albedo, lobes, scale, view_lut, view_triangles, size, lobe_count,
                          uv, view, light, 0);
}

#endif  // BTF_SLAF_GLSL
