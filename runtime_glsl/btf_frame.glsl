// btfcl runtime: from a mesh to the material. The uv transform a scene gives a material,
// the material's local frame from the mesh's world-space normal and tangent, and world
// directions in that frame (the `view` and `light` every model function takes). Needs
// nothing; NumPy reference: btfcl/glsl/frame.py.
//
// Conventions: the material's frame has x along its u, y along its v and z the normal
// (btfcl DESIGN.md). A mesh tangent is glTF's and MikkTSpace's: xyz along +u of the mesh's
// uv, w = +-1 the handedness, the bitangent (along +v) being w * cross(normal, tangent).
#ifndef BTF_FRAME_GLSL
#define BTF_FRAME_GLSL

// The material's uv from the mesh's, as glTF's KHR_texture_transform defines it: scaled,
// then rotated by `rotation` radians (u' = c u + s v, v' = -s u + c v), then offset.
vec2 btf_uv_transform(vec2 uv, vec2 scale, vec2 offset, float rotation) {
    float c = cos(rotation), s = sin(rotation);
    vec2 scaled = scale * uv;
    return offset + vec2(c * scaled.x + s * scaled.y, c * scaled.y - s * scaled.x);
}

// The material's frame in world space, columns x, y, z orthonormal: z the unit `normal`;
// x along the material's u, y along its v, for a mesh `tangent` (above) and the uv transform
// of `scale` and `rotation` (btf_uv_transform; the offset does not turn the frame). A
// mirrored mapping (w = -1, or a negative scale) gives a left-handed frame, as it must.
mat3 btf_local_frame(vec3 normal, vec4 tangent, vec2 scale, float rotation) {
    vec3 n = normalize(normal);
    vec3 t = normalize(tangent.xyz - n * dot(n, tangent.xyz));
    vec3 b = tangent.w * cross(n, t);
    // the material's u and v axes: the columns of d(mesh uv) / d(material uv), the inverse
    // of the transform's rotation-and-scale, in the mesh's (t, b)
    float c = cos(rotation), s = sin(rotation);
    vec3 u_axis = normalize(t * (c / scale.x) + b * (s / scale.y));
    vec3 v_axis = t * (-s / scale.x) + b * (c / scale.y);
    v_axis = normalize(v_axis - u_axis * dot(u_axis, v_axis));   // a non-uniform scale skews
    return mat3(u_axis, v_axis, n);
}

// World direction `w` in the frame of btf_local_frame.
vec3 btf_to_local(mat3 frame, vec3 w) {
    return w * frame;     // (dot(w, x), dot(w, y), dot(w, z))
}

#endif  // BTF_FRAME_GLSL
