// Dense single-precision matrix products for the linear models.
//
//   gemm_nt: C[b][s][m][n] = sum over k in split s of (A[b][m][k] - u[b][k]) (B[b][n][k] - u[b][k])
//            with u = 0, or with `centre` set, u the row `offsets` (one row of K per batch),
//            which centres the columns of a Gram matrix without a centred copy of A.
//            With `upper` set (Gram matrices, A = B), blocks strictly below the diagonal
//            are skipped and left unwritten; the host mirrors the upper triangle.
//
// Row-major operands; b is a batch index with element strides passed as arguments; offsets
// are 64-bit, so operands may exceed 2^31 elements. gemm_nt splits the k range into chunks of `split` (a multiple of VW)
// and writes one partial product per chunk, which the host sums in float64: each partial is
// a short float32 sum, so rounding does not grow with k.
//
// Build options: VW (vector width along the contiguous axis, see btfcl_vector.h), TM x TN
// (outputs per work-item, each a vector accumulator summed horizontally at the end).
#include "btfcl_vector.h"

// lda / ldb: row lengths (elements), multiples of VW; k beyond `k_total` must be zero-padded.
__kernel void gemm_nt(__global const float *a, __global const float *b, __global float *c,
                      const int m_total, const int n_total, const int k_total,
                      const int lda, const int ldb, const int split,
                      const long stride_a, const long stride_b, const int splits,
                      const int centre, __global const float *offsets, const int upper) {
    const int n0 = get_global_id(0) * TN;
    const int m0 = get_global_id(1) * TM;
    const int batch = get_global_id(2) / splits;
    const int chunk = get_global_id(2) % splits;
    if (n0 >= n_total || m0 >= m_total || (upper && n0 + TN <= m0)) return;
    a += batch * stride_a;
    b += batch * stride_b;
    offsets += (long)batch * lda;
    const int k_begin = chunk * split;
    const int k_end = min(k_begin + split, k_total);
    vecf acc[TM][TN];
    for (int i = 0; i < TM; ++i)
        for (int j = 0; j < TN; ++j) acc[i][j] = (vecf)(0.0f);
    // rows past the matrix edge are clamped to the last row; their outputs are not written
    long row_a[TM], row_b[TN];
    for (int i = 0; i < TM; ++i) row_a[i] = (long)min(m0 + i, m_total - 1) * lda;
    for (int j = 0; j < TN; ++j) row_b[j] = (long)min(n0 + j, n_total - 1) * ldb;
    for (int k = k_begin; k < k_end; k += VW) {
        // (unrolled by the compiler: TM and TN are build-time constants)
        vecf va[TM], vb[TN];
        const vecf u = centre ? BTFCL_LOAD(offsets, k) : (vecf)(0.0f);
        #pragma unroll
        for (int i = 0; i < TM; ++i) va[i] = BTFCL_LOAD(a, row_a[i] + k) - u;
        #pragma unroll
        for (int j = 0; j < TN; ++j) vb[j] = BTFCL_LOAD(b, row_b[j] + k) - u;
        #pragma unroll
        for (int i = 0; i < TM; ++i)
            #pragma unroll
            for (int j = 0; j < TN; ++j) acc[i][j] += va[i] * vb[j];
    }
    __global float *out = c + (long)get_global_id(2) * m_total * n_total;
    for (int i = 0; i < TM; ++i)
        for (int j = 0; j < TN; ++j)
            if (m0 + i < m_total && n0 + j < n_total)
                out[(m0 + i) * n_total + n0 + j] = btfcl_hsum(acc[i][j]);
}
