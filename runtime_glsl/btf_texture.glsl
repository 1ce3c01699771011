// btfcl runtime: texture addressing. Every function takes its textures and sizes as
// arguments.
//
// Conventions (btfcl DESIGN.md): texel (col, row) of an H x W material covers
// uv = ((col + 0.5) / W, 1 - (row + 0.5) / H) at its centre; uv repeats. Textures hold
// per-texel "slots" or "tables" (btfcl/output/textures.py); the addresses here match it.
// Mip level k of a slot texture (btfcl/output/levels.py) is level k of the same texture
// array: the same atlas with every side halved k times, a material of btf_level_size.
#ifndef BTF_TEXTURE_GLSL
#define BTF_TEXTURE_GLSL

// a / b rounded down, for a >= 0, b > 0, a + b < 2^31 and a quotient below 2^22, without
// integer division, which SIMD CPU renderers (llvmpipe) run one lane at a time: the float
// quotient, corrected by its remainder. float(a) rounds by at most 2^-24 of a (and float(b)
// is exact wherever the quotient reaches 2^21), and GLSL divides within 2.5 ulp, so the
// float quotient lies within 0.875 of a / b and one correction either way suffices.
int btf_quotient(int a, int b) {
    int q = int(float(a) / float(b));
    int r = a - q * b;
    return q + int(r >= b) - int(r < 0);
}

// The material's (W, H) at mip level `level` of a material of `size` = (W, H) texels.
ivec2 btf_level_size(ivec2 size, int level) {
    return max(size >> level, ivec2(1));
}

// Texel (col, row) holding uv for a material of `size` = (W, H) texels, with wrapping.
ivec2 btf_texel(vec2 uv, ivec2 size) {
    vec2 f = fract(uv);
    ivec2 texel = ivec2(floor(vec2(f.x, 1.0 - f.y) * vec2(size)));
    return clamp(texel, ivec2(0), size - 1);   // f.y == 0 maps to the last row
}

// Texel of tap `t` of `taps` spread evenly over the uv segment `span` centred on uv (a filter's
// taps along a pixel's footprint): the one holding uv + span ((t + 0.5) / taps - 0.5).
ivec2 btf_tap_texel(vec2 uv, vec2 span, int t, int taps, ivec2 size) {
    return btf_texel(uv + span * ((float(t) + 0.5) / float(taps) - 0.5), size);
}

// Entry `entry` of a table texture (btfcl/output/textures.py, "tables"): entries fill each
// layer row by row.
vec4 btf_table_fetch(sampler2DArray table, int entry) {
    ivec3 size = textureSize(table, 0);
    int per_layer = size.x * size.y;
    int layer = btf_quotient(entry, per_layer);
    int rest = entry - layer * per_layer;
    int row = btf_quotient(rest, size.x);
    return texelFetch(table, ivec3(rest - row * size.x, row, layer), 0);
}

// Where texel `texel` of slot `slot` lies (btfcl/output/textures.py, "slots"): .xy the
// texel of the layer, .z the layer within its array, .w the array. `extent` is the size of
// array 0 (textureSize), `size` the material's (W, H).
ivec4 btf_slot_address(ivec3 extent, ivec2 size, int slot, ivec2 texel) {
    ivec2 tiles = ivec2(btf_quotient(extent.x, size.x), btf_quotient(extent.y, size.y));
    int per_layer = tiles.x * tiles.y;
    int layer = btf_quotient(slot, per_layer);
    int tile = slot - layer * per_layer;
    int row = btf_quotient(tile, tiles.x);
    int array = btf_quotient(layer, extent.z);
    return ivec4(ivec2(tile - row * tiles.x, row) * size + texel, layer - array * extent.z,
                 array);
}

// btf_slot_address at mip level `level`, from level 0's `extent` (textureSize(slots, 0)) and
// `size` (the material's (W, H)): level k's atlas is level 0's with every side halved k times
// (btfcl/output/levels.py), so a slot's origin there is level 0's halved k times. Addresses
// come from level 0, whose sizes are the same for every pixel: a size query at a level that
// varies from pixel to pixel is not answered per pixel by every renderer (llvmpipe answered
// some pixels of a mip filter with a neighbour's level).
ivec4 btf_level_address(ivec3 extent, ivec2 size, int slot, ivec2 texel, int level) {
    ivec4 origin = btf_slot_address(extent, size, slot, ivec2(0));
    return ivec4((origin.xy >> level) + texel, origin.zw);
}

// Where slot `slot` of a slot texture held in one array begins at mip level `level` (`size`:
// the material's (W, H) at level 0): its texel (0, 0) and layer, to which a texel's
// (col, row) at that level is added.
ivec3 btf_level_origin(sampler2DArray slots, ivec2 size, int slot, int level) {
    return btf_level_address(textureSize(slots, 0), size, slot, ivec2(0), level).xyz;
}

// Slot `slot` of a slot texture held in one array, at `texel` of mip level `level`; `size`
// the material's (W, H) at that level (btf_level_size), level 0's size shifted right `level`
// times exactly (levels stop where a side becomes odd), so shifting it back gives level 0's.
vec4 btf_slot_fetch(sampler2DArray slots, ivec2 size, int slot, ivec2 texel, int level) {
    return texelFetch(slots, btf_level_origin(slots, size << level, slot, level)
                             + ivec3(texel, 0), level);
}

#endif  // BTF_TEXTURE_GLSL
