// btfcl runtime: filtering over texels. A model function evaluates the texel holding its uv;
// for magnification a host evaluates it at the four texels around the sample point and
// blends (bilinear over texels, correct for every model, the non-linear ones included),
// where btf_lod says the material is magnified. Needs nothing; NumPy reference:
// btfcl/glsl/filtering.py.
//
//     for (int k = 0; k < 4; ++k)
//         color += btf_bilinear_weight(uv, size, k)
//                  * btf_MODEL(..., btf_bilinear_uv(uv, size, k), view, light);
#ifndef BTF_FILTER_GLSL
#define BTF_FILTER_GLSL

// Texel-space position of uv on a material of `size` = (W, H): texel centres at integers.
vec2 btf_texel_position(vec2 uv, ivec2 size) {
    return uv * vec2(size) - 0.5;
}

// The uv of the centre of corner `corner` (0..3: +u bit 0, +v bit 1) of the four texels
// around uv.
vec2 btf_bilinear_uv(vec2 uv, ivec2 size, int corner) {
    vec2 base = floor(btf_texel_position(uv, size));
    vec2 offset = vec2(float(corner & 1), float(corner >> 1));
    return (base + offset + 0.5) / vec2(size);
}

// The bilinear weight of that corner; the four weights sum to 1.
float btf_bilinear_weight(vec2 uv, ivec2 size, int corner) {
    vec2 p = btf_texel_position(uv, size);
    vec2 f = p - floor(p);
    vec2 w = vec2((corner & 1) == 1 ? f.x : 1.0 - f.x, (corner >> 1) == 1 ? f.y : 1.0 - f.y);
    return w.x * w.y;
}

// Level of detail at uv (fragment shaders only): log2 of the texels one pixel step spans,
// from the uv derivatives as OpenGL chooses a mip level; below 0 where the material is
// magnified. Pass uv before wrapping (btf_uv_transform's), so that it is continuous.
float btf_lod(vec2 uv, ivec2 size) {
    vec2 dx = dFdx(uv) * vec2(size);
    vec2 dy = dFdy(uv) * vec2(size);
    return 0.5 * log2(max(dot(dx, dx), dot(dy, dy)));
}

// A pixel's footprint on the material (fragment shaders only), from the uv derivatives:
// .xy the longer of the two derivative vectors (uv per pixel step), .z its length in texels,
// .w the shorter one's in texels. An anisotropic filter spreads taps along .xy.
vec4 btf_footprint(vec2 uv, ivec2 size) {
    vec2 du = dFdx(uv), dv = dFdy(uv);
    float a = length(du * vec2(size)), b = length(dv * vec2(size));
    return a >= b ? vec4(du, a, b) : vec4(dv, b, a);
}

#endif  // BTF_FILTER_GLSL
