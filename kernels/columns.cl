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
// + c % VW: column j of `dst` (`width` columns) from column keep[j] of `src`, every sample.
__kernel void gather_blocks(__global const uint *src, __global uint *dst,
                            __global const int *keep, const int samples, const int width) {
    const int j = get_global_id(0), s = get_global_id(1);
    if (j >= width) return;
    const int c = keep[j];
    dst[((long)(j / VW) * samples + s) * VW + j % VW] =
        src[((long)(c / VW) * samples + s) * VW + c % VW];
}
