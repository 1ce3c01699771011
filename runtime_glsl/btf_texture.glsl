// btfcl runtime: texture addressing. Every function takes its textures and sizes as
// arguments.
//
// Conventions (btfcl DESIGN.md): texel (col, row) of an H x W material covers
// uv = ((col + 0.5) / W, 1 - (row + 0.5) / H) at its centre; uv repeats. Textures hold
// per-texel "slots" or "tables" (btfcl/output/textures.py); the addresses here match it.
#ifndef BTF_TEXTURE_GLSL
#define BTF_TEXTURE_GLSL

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

// Slot `slot` of a slot texture held in one array, at `texel`; `size` the material's (W, H).
vec4 btf_slot_fetch(sampler2DArray slots, ivec2 size, int slot, ivec2 texel) {
    return texelFetch(slots, btf_slot_address(textureSize(slots, 0), size, slot, texel).xyz, 0);
}

#endif  // BTF_TEXTURE_GLSL
