// btfcl runtime: local PCA (Mueller et al. 2003), BTF(x, v, l) ~ mu_k(v, l) + sum_c w_c(x)
// b_kc(v, l) with k the texel's cluster, blended over the 3 x 3 neighbouring measured
// (view, light) pairs. Needs btf_texture.glsl and btf_directions.glsl.
#ifndef BTF_LPCA_GLSL
#define BTF_LPCA_GLSL

// Linear RGB of the local-PCA model at texture coordinate `uv` for unit local directions
// `view` and `light`, cosine included (do not multiply by n . l again), from mip level
// `level`; 0 for light.z <= 0.
// clusters: cluster id per texel; weights: the per-texel weights, 4 per slot; means: table
// of mu_k at entry (k V + v) L + l; bases: table of b_kc at entry ((k C + c) V + v) L + l;
// *_lut / *_triangles: the output's lookup and triangle textures; size: material (W, H) at
// level 0.
vec3 btf_lpca_level(usampler2D clusters, sampler2DArray weights, sampler2DArray means,
                    sampler2DArray bases,
                    usampler2D view_lut, sampler2DArray view_triangles,
                    usampler2D light_lut, sampler2DArray light_triangles,
                    ivec2 size, int components, int views, int lights,
                    vec2 uv, vec3 view, vec3 light, int level) {
    if (light.z <= 0.0) return vec3(0.0);
    ivec3 vi, li;
    vec3 vw, lw;
    btf_pair_weights(view_lut, view_triangles, light_lut, light_triangles, view, light,
                     vi, vw, li, lw);
    ivec2 at = btf_level_size(size, level);
    ivec2 texel = btf_texel(uv, at);
    int k = int(texelFetch(clusters, texel, level).r);
    ivec3 extent = textureSize(weights, level);
    vec3 result = vec3(0.0);
    for (int a = 0; a < 3; ++a)                  // the mean, with weight 1
        for (int b = 0; b < 3; ++b)
            result += vw[a] * lw[b]
                      * btf_table_fetch(means, (k * views + vi[a]) * lights + li[b]).rgb;
    vec4 quad = vec4(0.0);
    for (int c = 0; c < components; ++c) {
        if (c % 4 == 0)                          // weights come four to a slot
            quad = texelFetch(weights, btf_slot_address(extent, at, c / 4, texel).xyz, level);
        vec3 blended = vec3(0.0);
        for (int a = 0; a < 3; ++a)
            for (int b = 0; b < 3; ++b) {
                int entry = ((k * components + c) * views + vi[a]) * lights + li[b];
                blended += vw[a] * lw[b] * btf_table_fetch(bases, entry).rgb;
            }
        result += quad[c % 4] * blended;
    }
    return result;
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
