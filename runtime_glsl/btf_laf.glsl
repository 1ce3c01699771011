// btfcl runtime: Lafortune lobes (LAF, McAllister et al. 2002; Meseth et al. 2003, section
// 3), evaluated per texel from their textures. Needs btf_texture.glsl.
#ifndef BTF_LAF_GLSL
#define BTF_LAF_GLSL

// Lobes per texel at most: the loops over a texel's lobes run to it (a constant, which a
// SIMD renderer runs faster than a loop of unknown length). Hosts define it as their
// materials' largest lobe count (the manifest's parameters.lobes); btfcl's lobe models take 1
// to 4.
#ifndef BTF_MAX_LOBES
#define BTF_MAX_LOBES 4
#endif
#if BTF_MAX_LOBES < 1 || BTF_MAX_LOBES > 4
#error "BTF_MAX_LOBES must be 1 to 4"
#endif

// The largest elevation of the materials' measured views and lights, whole degrees from the
// normal (hosts define it from the manifest, btfcl.glsl.source.defines; 75 for UBO2003 and
// UBO2014). The lobes take a direction beyond it at it (btf_measured): beyond, the data
// never constrained them, and a lobe of coefficients above 1 grows as (C . l)^n past
// float's range.
#ifndef BTF_MEASURED_THETA
#define BTF_MEASURED_THETA 75
#endif

// Unit direction `d`, moved to BTF_MEASURED_THETA from the normal at its own azimuth where it
// lies beyond (azimuth 0 within 1e-6 of straight down; the lobes' direction, the cosine
// staying the query's).
vec3 btf_measured(vec3 d) {
    const float lowest = cos(radians(float(BTF_MEASURED_THETA)));
    if (d.z >= lowest) return d;
    float across = length(d.xy);
    vec2 toward = across > 1e-6 ? d.xy / across : vec2(1.0, 0.0);
    return vec3(toward * sqrt(1.0 - lowest * lowest), lowest);
}

// The Lafortune lobe max(dot(C, w), 0)^n of lobe = (Cx, Cy, Cz, n).
float btf_lobe(vec4 lobe, vec3 w) {
    float base = dot(lobe.xyz, w);
    return base > 0.0 ? exp2(lobe.w * log2(base)) : 0.0;
}

// Where lobes k = 0 .. lobe_count - 1 of a texel lie in `lobes` at mip level `level`: slots
// first + k (btf_level_origin; size: the material's (W, H) at level 0), found once for all
// the texels a filter reads.
void btf_lobe_origins(sampler2DArray lobes, ivec2 size, int first, int lobe_count, int level,
                      out ivec3 origins[BTF_MAX_LOBES]) {
    for (int k = 0; k < BTF_MAX_LOBES; ++k)
        origins[k] = k < lobe_count ? btf_level_origin(lobes, size, first + k, level) : ivec3(0);
}

// The lobes of a texel, read from `origins`: (Cx, Cy, Cz, n) each, zero past lobe_count.
void btf_lobe_fetch(sampler2DArray lobes, ivec3 origins[BTF_MAX_LOBES], int lobe_count,
                    ivec2 texel, int level, out vec4 values[BTF_MAX_LOBES]) {
    for (int k = 0; k < BTF_MAX_LOBES; ++k)
        values[k] = k < lobe_count ? texelFetch(lobes, origins[k] + ivec3(texel, 0), level)
                                   : vec4(0.0);
}

// sum_k s_k(w) of a texel's lobes `values`, for w = view * light (componentwise).
float btf_lobe_sum(vec4 values[BTF_MAX_LOBES], int lobe_count, vec3 w) {
    float s = 0.0;
    for (int k = 0; k < BTF_MAX_LOBES; ++k)
        if (k < lobe_count) s += btf_lobe(values[k], w);
    return s;
}

// Mean of LAF over `taps` texels of mip level `level` along the uv segment `span` centred on
// uv (btf_tap_texel; a filter's taps along a pixel's footprint), for unit local directions
// `view` and `light`: linear RGB, cosine included (do not multiply by n . l again); 0 for
// light.z <= 0. The lobes are evaluated at the query directions themselves, within the
// measured elevation (btf_measured). albedo, lobes:
// the output's textures of those names; size: material (W, H) at level 0; lobe_count: K (the
// manifest's parameters.lobes); level: 0 to the manifest's mip_levels.
vec3 btf_laf_taps(sampler2DArray albedo, sampler2DArray lobes, ivec2 size, int lobe_count,
                  vec2 uv, vec3 view, vec3 light, int level, vec2 span, int taps) {
    if (light.z <= 0.0) return vec3(0.0);
    ivec2 at = btf_level_size(size, level);
    ivec3 diffuse = btf_level_origin(albedo, size, 0, level);
    ivec3 specular = btf_level_origin(albedo, size, 1, level);
    ivec3 origins[BTF_MAX_LOBES];
    btf_lobe_origins(lobes, size, 0, lobe_count, level, origins);
    vec3 w = btf_measured(view) * btf_measured(light);
    vec3 sum = vec3(0.0);
    for (int t = 0; t < taps; ++t) {
        ivec3 texel = ivec3(btf_tap_texel(uv, span, t, taps, at), 0);
        vec4 values[BTF_MAX_LOBES];
        btf_lobe_fetch(lobes, origins, lobe_count, texel.xy, level, values);
        sum += texelFetch(albedo, diffuse + texel, level).rgb
               + texelFetch(albedo, specular + texel, level).rgb
                 * btf_lobe_sum(values, lobe_count, w);
    }
    return light.z * sum / float(taps);
}

// LAF at texture coordinate `uv` from mip level `level`: btf_laf_taps with one tap.
vec3 btf_laf_level(sampler2DArray albedo, sampler2DArray lobes, ivec2 size, int lobe_count,
                   vec2 uv, vec3 view, vec3 light, int level) {
    return btf_laf_taps(albedo, lobes, size, lobe_count, uv, view, light, level, vec2(0.0), 1);
}

// btf_laf_level at level 0, the full-resolution material.
vec3 btf_laf(sampler2DArray albedo, sampler2DArray lobes, ivec2 size, int lobe_count,
             vec2 uv, vec3 view, vec3 light) {
    return btf_laf_level(albedo, lobes, size, lobe_count, uv, view, light, 0);
}

#endif  // BTF_LAF_GLSL
