// btfcl runtime: local PCA (Mueller et al. 2003), BTF(x, v, l) ~ mu_k(v, l) + sum_c w_c(x)
// b_kc(v, l) with k the texel's cluster, blended over the 3 x 3 neighbouring measured
// (view, light) pairs. Needs btf_texture.glsl and btf_directions.glsl.
#ifndef BTF_LPCA_GLSL
#define BTF_LPCA_GLSL

// mu_k or b_kc (`first`: k V or (k C + c) V, its table's entries being (first + v) L + l)
// blended over the measured (view, light) pairs vi x li with weights vw x lw.
vec3 btf_lpca_blend(sampler2DArray table, int first, int lights, ivec3 vi, vec3 vw,
                    ivec3 li, vec3 lw) {
    vec3 blended = vec3(0.0);
    for (int a = 0; a < 3; ++a)
        for (int b = 0; b < 3; ++b)
            blended += vw[a] * lw[b]
                       * btf_table_fetch(table, (first + vi[a]) * lights + li[b]).rgb;
    return blended;
}

// Mean of the local-PCA model over `taps` texels of mip level `level` along the uv segment
// `span` centred on uv (btf_tap_texel), for unit local directions `view` and `light`: linear
// RGB, cosine included (do not multiply by n . l again); 0 for light.z <= 0. The direction
// lookups are made once for all taps; each tap blends its own cluster's means and bases.
// clusters: cluster id per texel; weights: the per-texel weights, 4 per slot; means: table
// of mu_k at entry (k V + v) L + l; bases: table of b_kc at entry ((k C + c) V + v) L + l;
// *_lut / *_triangles: the output's lookup and triangle textures; size: material (W, H) at
// level 0.
vec3 btf_lpca_taps(usampler2D clusters, sampler2DArray weights, sampler2DArray means,
                   sampler2DArray bases,
                   usampler2D view_lut, sampler2DArray view_triangles,
                   usampler2D light_lut, sampler2DArray light_triangles,
                   ivec2 size, int components, int views, int lights,
                   vec2 uv, vec3 view, vec3 light, int level, vec2 span, int taps) {
    if (light.z <= 0.0) return vec3(0.0);
    ivec3 vi, li;
    vec3 vw, lw;
    btf_pair_weights(view_lut, view_triangles, light_lut, light_triangles, view, light,
                     vi, vw, li, lw);
    ivec2 at = btf_level_size(size, level);
    ivec3 extent = textureSize(weights, 0);
    int quads = (components + 3) / 4;            // weights come four to a slot
    vec3 result = vec3(0.0);
    for (int t = 0; t < taps; ++t) {
        ivec2 texel = btf_tap_texel(uv, span, t, taps, at);
        int k = int(texelFetch(clusters, texel, level).r);
        result += btf_lpca_blend(means, k * views, lights, vi, vw, li, lw);
        for (int q = 0; q < quads; ++q) {
            vec4 quad = texelFetch(weights, btf_level_address(extent, size, q, texel, level).xyz,
                                   level);
            for (int j = 0; j < 4; ++j) {
                int c = 4 * q + j;
                if (c < components)
                    result += quad[j] * btf_lpca_blend(bases, (k * components + c) * views,
                                                       lights, vi, vw, li, lw);
            }
        }
    }
    return result / float(taps);
}

// The local-PCA model at texture coordinate `uv` from mip level `level`: btf_lpca_taps with
// one tap.
vec3 btf_lpca_level(usampler2D clusters, sampler2DArray weights, sampler2DArray means,
                    sampler2DArray bases,
                    usampler2D view_lut, sampler2DArray view_triangles,
                    usampler2D light_lut, sampler2DArray light_triangles,
                    ivec2 size, int components, int views, int lights,
                    vec2 uv, vec3 view, vec3 light, int level) {
    return btf_lpca_taps(clusters, weights, means, bases, view_lut, view_triangles, light_lut,
                         light_triangles, size, components, views, lights, uv, view, light,
                         level, vec2(0.0), 1);
}

// btf_lpca_level at level 0, the full-resolution material.
vec3 btf_lpca(usampler2D clusters, sampler2DArray weights, sampler2DArray means,
              sampler2DArray bases, usampler2D view_lut, sampler2DArray view_triangles,
              usampler2D light_lut, sampler2DArray light_triangles,
              ivec2 size, int components, int views, int lights,
              vec2 uv, vec3 view, vec3 light) {
    return btf_lpca_level(clusters, weights, means, bases, view_lut, view_triangles,
                          light_lut, light_triangles, size, components, views, lights, uv,
                          view, light, 0);
}

#endif  // BTF_LPCA_GLSL
