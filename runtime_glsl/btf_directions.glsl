// btfcl runtime: directions and their lookup. Needs btf_texture.glsl.
//
// Conventions (btfcl DESIGN.md): directions are unit vectors in the texel's local frame
// (z = surface normal, x along u, y along v, pointing away from the surface). A direction
// between measured ones is blended from the three measured directions of its triangle on
// the parabolic disc, found through a lookup texture (candidate triangles per cell) with
// analytic barycentric weights, exactly as btfcl's reference decoder does.
#ifndef BTF_DIRECTIONS_GLSL
#define BTF_DIRECTIONS_GLSL

// Parabolic projection of a unit direction onto the unit disc: (x, y) / (1 + z). Directions
// below the horizon map onto the horizon circle; straight down maps to (1, 0).
vec2 btf_parabolic(vec3 d) {
    if (d.z >= 0.0) return d.xy / (1.0 + d.z);
    float r = length(d.xy);
    return r > 0.0 ? d.xy / r : vec2(1.0, 0.0);
}

// The unit direction at point p of the parabolic disc (the inverse of btf_parabolic).
vec3 btf_unparabolic(vec2 p) {
    float r2 = dot(p, p);
    return vec3(2.0 * p, 1.0 - r2) / (1.0 + r2);
}

// Barycentric weights of p in triangle (a, b, c); (1, 0, 0) for a degenerate triangle
// (a direction set of a single direction).
vec3 btf_barycentric(vec2 p, vec2 a, vec2 b, vec2 c) {
    vec2 e1 = b - a, e2 = c - a, d = p - a;
    float det = e1.x * e2.y - e1.y * e2.x;
    if (abs(det) < 1e-12) return vec3(1.0, 0.0, 0.0);
    float wb = (d.x * e2.y - d.y * e2.x) / det;
    float wc = (e1.x * d.y - e1.y * d.x) / det;
    return vec3(1.0 - wb - wc, wb, wc);
}

// Weights of the point of triangle (a, b, c) closest to p, for p outside it: the nearest of
// the projections onto the three edges (the first on ties).
vec3 btf_closest_point_weights(vec2 p, vec2 a, vec2 b, vec2 c) {
    vec2 corners[3] = vec2[3](a, b, c);
    float best = 1e30;
    vec3 weights = vec3(1.0, 0.0, 0.0);
    for (int i = 0; i < 3; ++i) {
        int j = (i + 1) % 3;
        vec2 edge = corners[j] - corners[i];
        float t = clamp(dot(p - corners[i], edge) / max(dot(edge, edge), 1e-30), 0.0, 1.0);
        vec2 q = corners[i] + t * edge - p;
        float distance = dot(q, q);
        if (distance < best) {
            best = distance;
            weights = vec3(0.0);
            weights[i] = 1.0 - t;
            weights[j] = t;
        }
    }
    return weights;
}

// Candidates a lookup cell lists at most (most list one to eight; the loop stops at the first
// that holds the point), and the flag of a cell's last candidate. With
// BTF_FIRST_CANDIDATE_ONLY (btfcl's shader-cost counter) only the first is tested.
#define BTF_MAX_CANDIDATES 64
const uint BTF_LAST_CANDIDATE = 0x8000u;

// Entry k of a lookup texture's candidate lists, stored row by row after its R x R cells.
uint btf_lookup_entry(usampler2D lut, int r, int k) {
    int row = btf_quotient(k, r);
    return texelFetch(lut, ivec2(k - row * r, r + row), 0).r;
}

// Test candidate triangle t (an entry of `triangles`) for point p: it replaces the best so
// far (its squared distance `best`, 0 inside, and its weights and points) if nearer.
void btf_test_candidate(sampler2DArray triangles, vec2 p, int t, inout float best,
                        inout int chosen, inout vec3 weights, inout vec2 a, inout vec2 b,
                        inout vec2 c) {
    vec4 ab = btf_table_fetch(triangles, 3 * t);
    vec2 tc = btf_table_fetch(triangles, 3 * t + 1).xy;
    vec3 w = btf_barycentric(p, ab.xy, ab.zw, tc);
    float distance = 0.0;
    if (min(w.x, min(w.y, w.z)) < 0.0) {
        w = btf_closest_point_weights(p, ab.xy, ab.zw, tc);
        vec2 q = w.x * ab.xy + w.y * ab.zw + w.z * tc - p;
        distance = dot(q, q);
    }
    if (distance < best) {
        best = distance;
        chosen = t;
        weights = w;
        a = ab.xy;
        b = ab.zw;
        c = tc;
    }
}

// The three measured directions to blend for `dir`, their weights (non-negative, sum 1)
// and their points a, b, c on the parabolic disc. `lut`: R x R cells over the parabolic disc
// [-1, 1]^2 (nearest cell), each the index of its list of candidate triangles, then the
// lists; `triangles`: per triangle t the table entries 3t (A.xy, B.xy), 3t + 1 (C.xy),
// 3t + 2 (the indices). The first candidate containing the point wins, or else the one whose
// closest point is nearest: the containing triangle inside the hull, the nearest hull point
// outside. Matches btfcl's lookup_weights.
void btf_direction_triangle(usampler2D lut, sampler2DArray triangles, vec3 dir,
                            out ivec3 ids, out vec3 weights, out vec2 a, out vec2 b,
                            out vec2 c) {
    vec2 p = btf_parabolic(dir);
    int r = textureSize(lut, 0).x;
    ivec2 cell = clamp(ivec2(floor((p + 1.0) * 0.5 * float(r))), ivec2(0), ivec2(r - 1));
    int first = int(texelFetch(lut, cell, 0).r);
    float best = 1e30;
    int chosen = 0;
#ifdef BTF_FIRST_CANDIDATE_ONLY
    btf_test_candidate(triangles, p, int(btf_lookup_entry(lut, r, first) &
                       (BTF_LAST_CANDIDATE - 1u)), best, chosen, weights, a, b, c);
#else
    for (int i = 0; i < BTF_MAX_CANDIDATES; ++i) {
        uint entry = btf_lookup_entry(lut, r, first + i);
        btf_test_candidate(triangles, p, int(entry & (BTF_LAST_CANDIDATE - 1u)), best, chosen,
                           weights, a, b, c);
        if (best == 0.0 || (entry & BTF_LAST_CANDIDATE) != 0u) break;
    }
#endif
    ids = ivec3(btf_table_fetch(triangles, 3 * chosen + 2).xyz + 0.5);
}

// The three measured directions to blend for `dir` and their weights.
void btf_direction_weights(usampler2D lut, sampler2DArray triangles, vec3 dir,
                           out ivec3 ids, out vec3 weights) {
    vec2 a, b, c;
    btf_direction_triangle(lut, triangles, dir, ids, weights, a, b, c);
}

// Both direction lookups of a (view, light) query: the measured views vi and lights li to
// blend, with weights vw and lw; the model's value is sum_ab vw[a] lw[b] M(vi[a], li[b]).
void btf_pair_weights(usampler2D view_lut, sampler2DArray view_triangles,
                      usampler2D light_lut, sampler2DArray light_triangles,
                      vec3 view, vec3 light, out ivec3 vi, out vec3 vw,
                      out ivec3 li, out vec3 lw) {
    btf_direction_weights(view_lut, view_triangles, view, vi, vw);
    btf_direction_weights(light_lut, light_triangles, light, li, lw);
}

#endif  // BTF_DIRECTIONS_GLSL
