// Periodic grids over the unit texture square, sampled bilinearly.
//
// A grid of GRID x GRID samples stores sample (i, j) at the centre ((i + 0.5) / GRID,
// (j + 0.5) / GRID) of its cell, row j following v and column i following u.
#pragma once

#ifndef GRID
#error "define GRID (samples per side) when building a kernel that includes btfcl_grid.h"
#endif

// PoCL 3.0 compiles floor, mix and fmin to out-of-line calls, which took half of a small
// synthesis (shadow_map samples the grid thousands of times per cell); these are inline.
// floor for |x| < 2^31.
inline float btfcl_floor(float x) {
    float t = (float)(int)x;
    return t > x ? t - 1.0f : t;
}
#define BTFCL_MIX(a, b, t) ((a) + ((b) - (a)) * (t))

typedef struct {
    int i0, i1, j0, j1;   // the four neighbours' column and row, wrapped
    float fu, fv;         // bilinear weights of i1 and j1
} btfcl_bilinear;

inline btfcl_bilinear btfcl_bilinear_at(float2 uv) {
    uv -= (float2)(btfcl_floor(uv.x), btfcl_floor(uv.y));   // periodic: into [0, 1)
    float x = uv.x * GRID - 0.5f;           // in [-0.5, GRID - 0.5)
    float y = uv.y * GRID - 0.5f;
    float fx = btfcl_floor(x), fy = btfcl_floor(y);
    btfcl_bilinear b;
    b.fu = x - fx;
    b.fv = y - fy;
    b.i0 = (int)fx;
    b.j0 = (int)fy;
    b.i1 = b.i0 + 1;
    b.j1 = b.j0 + 1;
    b.i0 = b.i0 < 0 ? GRID - 1 : b.i0;      // the left neighbour of column 0 is GRID - 1
    b.j0 = b.j0 < 0 ? GRID - 1 : b.j0;
    b.i1 = b.i1 >= GRID ? 0 : b.i1;
    b.j1 = b.j1 >= GRID ? 0 : b.j1;
    return b;
}

inline float btfcl_grid_sample(__global const float *grid, float2 uv) {
    btfcl_bilinear b = btfcl_bilinear_at(uv);
    float top = BTFCL_MIX(grid[b.j0 * GRID + b.i0], grid[b.j0 * GRID + b.i1], b.fu);
    float bottom = BTFCL_MIX(grid[b.j1 * GRID + b.i0], grid[b.j1 * GRID + b.i1], b.fu);
    return BTFCL_MIX(top, bottom, b.fv);
}

inline float8 btfcl_grid_sample8(__global const float8 *grid, float2 uv) {
    btfcl_bilinear b = btfcl_bilinear_at(uv);
    float8 top = BTFCL_MIX(grid[b.j0 * GRID + b.i0], grid[b.j0 * GRID + b.i1], b.fu);
    float8 bottom = BTFCL_MIX(grid[b.j1 * GRID + b.i0], grid[b.j1 * GRID + b.i1], b.fu);
    return BTFCL_MIX(top, bottom, b.fv);
}

// Unit normal of the height field h(u, v) from central differences one cell apart.
inline float3 btfcl_grid_normal(__global const float *height, float2 uv) {
    const float e = 1.0f / GRID;
    float dhdu = (btfcl_grid_sample(height, uv + (float2)(e, 0.0f))
                  - btfcl_grid_sample(height, uv - (float2)(e, 0.0f))) / (2.0f * e);
    float dhdv = (btfcl_grid_sample(height, uv + (float2)(0.0f, e))
                  - btfcl_grid_sample(height, uv - (float2)(0.0f, e))) / (2.0f * e);
    return normalize((float3)(-dhdu, -dhdv, 1.0f));
}
