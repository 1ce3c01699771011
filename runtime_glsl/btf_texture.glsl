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

// Entry `entry` of a table texture (btfcl/output/textures.py, "tables"): entries fill each
// layer row by row.
vec4 btf_table_fetch(sampler2DArray table, int entry) {
    ivec3 size = textureSize(table, 0);
    int per_layer = size.x * size.y;
    int layer = entry / per_layer;
    int rest = entry - layer * per_layer;
    return texelFetch(table, ivec3(rest % size.x, rest / size.x, layer), 0);
}

// Where texel `texel` of slot `slot` lies (btfcl/output/textures.py, "slots"): .xy the
// texel of the layer, .z the layer within its array, .w the array. `extent` is the size of
// array 0 (textureSize), `size` the material's (W, H).
ivec4 btf_slot_address(ivec3 extent, ivec2 size, int slot, ivec2 texel) {
    ivec2 tiles = extent.xy / size;
    int per_layer = tiles.x * tiles.y;
    int layer = slot / per_layer;
    int tile = slot - layer * per_layer;
    ivec2 origin = ivec2(tile % tiles.x, tile / tiles.x) * size;
    return ivec4(origin + texel, layer % extent.z, layer / extent.z);
}

// Slot `slot` of a slot texture held in one array, at `texel` of mip level `level`; `size`
// the material's (W, H) at that level (btf_level_size).
vec4 btf_slot_fetch(sampler2DArray slots, ivec2 size, int slot, ivec2 texel, int level) {
    ivec3 extent = textureSize(slots, level);
    return texelFetch(slots, btf_slot_address(extent, size, slot, texel).xyz, level);
}

#endif  // BTF_TEXTURE_GLSL
