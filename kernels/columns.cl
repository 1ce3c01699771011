// The LM solver's compaction (btfcl/compute/lm.py): the columns `keep` of arrays laid out by
// column (one problem per column), copied on the device bit for bit as 32-bit words, floats
// and status codes alike. Build option: VW, the columns of a block of the data.

// Word (p, j) of `dst`, planes of `dst_width` columns, from word (p, keep[j]) of `src`,
// planes of `src_width`.
__kernel void gather_planes(__global const uint *src, __global uint *dst,
                            __global const int *keep, const int src_width,
                            const int dst_width) {
    const int j = get_global_id(0), plane = get_global_id(1);
    if (j >= dst_width) return;
    dst[(long)plane * dst_width + j] = src[(long)plane * src_width + keep[j]];
}

// The data in blocks of VW columns, sample s of column c at ((c / VW) * samples + s) * VW
// + c % VW: block b of `dst` (its columns b VW + lane) from the columns keep[b VW + lane] of
// `src`. Work-item (i, b) writes word i = s VW + lane of block b, so that neighbouring
// work-items write neighbouring words.
__kernel void gather_blocks(__global const uint *src, __global uint *dst,
                            __global const int *keep, const int samples) {
    const int i = get_global_id(0), block = get_global_id(1);
    if (i >= samples * VW) return;
    const int s = i / VW, c = keep[block * VW + i % VW];
    dst[(long)block * samples * VW + i] = src[((long)(c / VW) * samples + s) * VW + c % VW];
}
