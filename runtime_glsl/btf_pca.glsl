// btfcl runtime: per-view PCA (Sattler et al. 2003), BTF(x, v, l) ~ m_v(x) + sum_c
// alpha_c(v, l) E_c(x, v), blended over the 3 x 3 neighbouring measured (view, light) pairs.
// Needs btf_texture.glsl and btf_directions.glsl.
#ifndef BTF_PCA_GLSL
#define BTF_PCA_GLSL

// Texture arrays the Eigen-Textures span (the manifest's eigen layout "arrays"), 1 to 4.
#ifndef BTF_PCA_ARRAYS
#define BTF_PCA_ARRAYS 1
#endif
#if BTF_PCA_ARRAYS < 1 || BTF_PCA_ARRAYS > 4
#error "BTF_PCA_ARRAYS must be 1 to 4"
#endif

// RGB at address `at` (btf_slot_address: .xy texel, .z layer, .w array) of mip level
// `level`. Sampler arrays may only be indexed by constants in GLSL 330 and ES 300, hence the
// branches.
vec3 btf_pca_fetch(sampler2DArray eigen[BTF_PCA_ARRAYS], ivec4 at, int level) {
#if BTF_PCA_ARRAYS == 1
    return texelFetch(eigen[0], at.xyz, level).rgb;
#else
    if (at.w == 0) return texelFetch(eigen[0], at.xyz, level).rgb;
    if (at.w == 1) return texelFetch(eigen[1], at.xyz, level).rgb;
#if BTF_PCA_ARRAYS >= 3
    if (at.w == 2) return texelFetch(eigen[2], at.xyz, level).rgb;
#endif
#if BTF_PCA_ARRAYS == 4
    if (at.w == 3) return texelFetch(eigen[3], at.xyz, level).rgb;
#endif
    return vec3(0.0);
#endif
}

// Sum of slot `slot`'s RGB over the taps (btf_tap_texel) of mip level `level` (`size`: the
// material's at level 0, `extent`: textureSize(eigen[0], 0)).
vec3 btf_pca_tap_sum(sampler2DArray eigen[BTF_PCA_ARRAYS], ivec3 extent, ivec2 size,
                     int slot, vec2 uv, vec2 span, int taps, int level) {
    ivec4 origin = btf_level_address(extent, size, slot, ivec2(0), level);
    ivec2 at = btf_level_size(size, level);
    vec3 sum = vec3(0.0);
    for (int t = 0; t < taps; ++t)
        sum += btf_pca_fetch(eigen, origin + ivec4(btf_tap_texel(uv, span, t, taps, at),
                                                   0, 0), level);
    return sum;
}

// Mean of the PCA model over `taps` texels of mip level `level` along the uv segment `span`
// centred on uv (btf_tap_texel), for unit local directions `view` and `light`: linear RGB,
// cosine included (do not multiply by n . l again); 0 for light.z <= 0. The model is linear
// in the Eigen-Textures, so their taps are summed before they are weighted: the lookups and
// the weights are found once. `weights` holds per view v a block of 1 + L ceil(C/4) entries:
// the scale of its mean image, then per light the alpha_c(v, l) times the Eigen-Textures'
// scales, so half, float and signed normalised 8-bit textures are read alike.
// eigen/weights: the output's "eigen" and "weights" textures; *_lut / *_triangles: its
// lookup and triangle textures; size: material (W, H) at level 0; components: C; lights: L.
// Half-float Eigen-Textures hold values up to 65504; btfcl stores float beyond that.
vec3 btf_pca_taps(sampler2DArray eigen[BTF_PCA_ARRAYS], sampler2DArray weights,
                  usampler2D view_lut, sampler2DArray view_triangles,
                  usampler2D light_lut, sampler2DArray light_triangles,
                  ivec2 size, int components, int lights, vec2 uv, vec3 view, vec3 light,
                  int level, vec2 span, int taps) {
    if (light.z <= 0.0) return vec3(0.0);
    ivec3 vi, li;
    vec3 vw, lw;
    btf_pair_weights(view_lut, view_triangles, light_lut, light_triangles, view, light,
                     vi, vw, li, lw);
    ivec3 extent = textureSize(eigen[0], 0);
    int quads = (components + 3) / 4;
    vec3 result = vec3(0.0);
    for (int a = 0; a < 3; ++a) {
        if (vw[a] != 0.0) {
            int first = vi[a] * (components + 1);
            int block = vi[a] * (lights * quads + 1);     // the view's entries of `weights`
            // the light weights sum to 1, so the blended mean is the view's mean
            vec3 value = btf_table_fetch(weights, block).x *
                         btf_pca_tap_sum(eigen, extent, size, first, uv, span, taps, level);
            for (int q = 0; q < quads; ++q) {
                vec4 alpha = vec4(0.0);
                for (int b = 0; b < 3; ++b)
                    alpha += lw[b] * btf_table_fetch(weights, block + 1 + li[b] * quads + q);
                for (int j = 0; j < 4; ++j)
                    if (4 * q + j < components)
                        value += alpha[j] * btf_pca_tap_sum(eigen, extent, size,
                                                            first + 1 + 4 * q + j, uv, span,
                                                            taps, level);
            }
            result += vw[a] * value;
        }
    }
    return result / float(taps);
}

// The PCA model at texture coordinate `uv` from mip level `level`: btf_pca_taps with one tap.
vec3 btf_pca_level(sampler2DArray eigen[BTF_PCA_ARRAYS], sampler2DArray weights,
                   usampler2D view_lut, sampler2DArray view_triangles,
                   usampler2D light_lut, sampler2DArray light_triangles,
                   ivec2 size, int components, int lights, vec2 uv, vec3 view, vec3 light,
                   int level) {
    return btf_pca_taps(eigen, weights, view_lut, view_triangles, light_lut, light_triangles,
                        size, components, lights, uv, view, light, level, vec2(0.0), 1);
}

// btf_pca_level at level 0, the full-resolution material.
vec3 btf_pca(sampler2DArray eigen[BTF_PCA_ARRAYS], sampler2DArray weights,
             usampler2D view_lut, sampler2DArray view_triangles,
             usampler2D light_lut, sampler2DArray light_triangles,
             ivec2 size, int components, int lights, vec2 uv, vec3 view, vec3 light) {
    return btf_pca_level(eigen, weights, view_lut, view_triangles, light_lut,
                         light_triangles, size, components, lights, uv, view, light, 0);
}

#endif  // BTF_PCA_GLSL
