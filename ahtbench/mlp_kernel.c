/* The forward pass of a trained MLP (torch Linear layers, tanh or ReLU between them) for the
 * fixed players: bit for bit what torch computes, in one call per step and without torch's cost
 * per operation.
 *
 * Bit for bit means the same float operations in the same order. torch's Linear is MKL's sgemm,
 * whose order on AVX2 machines was read off its results (mlp_kernel.py checks it again on every
 * machine before it uses this file, and plays torch where it differs):
 *
 *   - a layer of 16 or more outputs, 4 or more rows: out = bias, then for each block of 192
 *     inputs, out += (the block's products summed by fused multiply-adds in input order,
 *     starting from 0);
 *   - a layer of fewer outputs (the 6 logits): each output's dot product in lanes, input k's
 *     product rounded, then added to lane k % L; the lanes summed by halving (lane i + lane
 *     i + L/2, ...), then the bias added; L = 4 for outputs below the last multiple of 4, else 8;
 *   - tanh is MKL's vmsTanh, the function torch's tanh calls (given by its address).
 *
 * A zero input adds nothing to a fused multiply-add (fma(0, w, s) = s), so the first layer skips
 * them: an observation is mostly zeros. Each row's operations and their order are fixed by the
 * list above; what is free is how rows share the work: hidden layers take two rows at a time
 * (one load of the weights for both) and the narrow output layer eight, one row per vector lane.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>
#if defined(__AVX__)
#include <immintrin.h>
#endif

/* A product and a sum are two roundings unless fmaf says otherwise: never fuse them here. */
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#elif defined(__GNUC__)
#pragma GCC optimize("fp-contract=off")
#endif

#define BLOCK 192
#define MAX_INPUTS 65536
#define MAX_NARROW8 1024 /* inputs of a narrow layer played 8 rows at once (its stack copy) */

typedef void (*vector_tanh)(int n, const float *in, float *out, long long mode);

typedef struct {
    int n_layers;      /* Linear layers */
    const int *sizes;  /* n_layers + 1 widths: input, hidden..., output */
    /* layer i's weights: (sizes[i], sizes[i + 1]) input-major for a wide layer, torch's
     * (sizes[i + 1], sizes[i]) for a narrow one */
    const float *const *w;
    const float *const *b;
    int relu; /* else tanh */
    vector_tanh tanh;
    long long tanh_mode;
} Mlp;

static int is_wide(int n_out) { return n_out >= 16 && n_out % 8 == 0; }

/* Where row x (K inputs, float or uint8 codes) is not zero: their indices, in order. */
static int nonzeros(int K, const float *x, const uint8_t *codes, int *index) {
    int n = 0, k = 0;
#if defined(__AVX2__)
    /* a mask of the nonzero lanes of 32 codes at a time, read off bit by bit */
    if (codes) {
        for (; k + 32 <= K; k += 32) {
            __m256i v = _mm256_loadu_si256((const __m256i *)(codes + k));
            uint32_t m = ~(uint32_t)_mm256_movemask_epi8(_mm256_cmpeq_epi8(v, _mm256_setzero_si256()));
            for (; m; m &= m - 1) index[n++] = k + __builtin_ctz(m);
        }
    }
#endif
    if (codes) {
        for (; k < K; k++)
            if (codes[k]) index[n++] = k;
    } else {
        for (; k < K; k++)
            if (x[k] != 0.0f) index[n++] = k;
    }
    return n;
}

#if defined(__AVX__) && defined(__FMA__)
/* wide_row's arithmetic for outputs [j, j + 8 V): per block of inputs, acc = fma(x_k, w_k, acc)
 * for each nonzero input k in order, from 0, then out += acc; V chains of fused multiply-adds
 * at once, the outputs and the sums in registers. */
static inline __attribute__((always_inline)) void sparse_row(const int V, int K, int N, int n,
                                                             const int *index, const float *x,
                                                             const uint8_t *codes, const float *w,
                                                             const float *b, float *out, int j) {
    __m256 o[8];
    for (int v = 0; v < V; v++) o[v] = _mm256_loadu_ps(b + j + 8 * v);
    for (int start = 0, e = 0; start < K; start += BLOCK) {
        __m256 acc[8];
        for (int v = 0; v < V; v++) acc[v] = _mm256_setzero_ps();
        for (; e < n && index[e] < start + BLOCK; e++) {
            int k = index[e];
            __m256 xk = _mm256_set1_ps(codes ? (float)codes[k] : x[k]);
            const float *wk = w + (long)k * N + j;
            for (int v = 0; v < V; v++) acc[v] = _mm256_fmadd_ps(xk, _mm256_loadu_ps(wk + 8 * v), acc[v]);
        }
        for (int v = 0; v < V; v++) o[v] = _mm256_add_ps(o[v], acc[v]);
    }
    for (int v = 0; v < V; v++) _mm256_storeu_ps(out + j + 8 * v, o[v]);
}

#define SPARSE_CASE(V) \
    case V: sparse_row(V, K, N, n, index, x, codes, w, b, out, j); break;

/* One wide layer for one row whose inputs are x (float) or codes (uint8); index is scratch for
 * K ints. */
static void wide_row(int K, int N, const float *x, const uint8_t *codes, const float *w,
                     const float *b, float *out, int *index) {
    int n = nonzeros(K, x, codes, index);
    for (int j = 0; j < N; j += 64) switch ((N - j < 64 ? N - j : 64) / 8) {
            SPARSE_CASE(1) SPARSE_CASE(2) SPARSE_CASE(3) SPARSE_CASE(4)
            SPARSE_CASE(5) SPARSE_CASE(6) SPARSE_CASE(7) SPARSE_CASE(8)
        }
}
#else
/* acc[0..8 V) = fma(x_k, w_k[0..8 V), acc) for each input k listed in index, in order. */
static inline void fma_inputs(const int V, float *acc, int n, const int *index, const float *x,
                              const uint8_t *codes, const float *w, long ldw) {
    for (int e = 0; e < n; e++) {
        int k = index[e];
        float xk = codes ? (float)codes[k] : x[k];
        for (int j = 0; j < 8 * V; j++) acc[j] = fmaf(xk, w[(long)k * ldw + j], acc[j]);
    }
}

#define FMA_CASE(V) \
    case V: fma_inputs(V, acc, n, index, x, codes, w, ldw); break;

static void fma_outputs(int width, float *acc, int n, const int *index, const float *x,
                        const uint8_t *codes, const float *w, long ldw) {
    switch (width / 8) {
        FMA_CASE(1) FMA_CASE(2) FMA_CASE(3) FMA_CASE(4)
        FMA_CASE(5) FMA_CASE(6) FMA_CASE(7) FMA_CASE(8)
    }
}

/* One wide layer for one row whose inputs are x (float) or codes (uint8); index is scratch for
 * K ints. */
static void wide_row(int K, int N, const float *x, const uint8_t *codes, const float *w,
                     const float *b, float *out, int *index) {
    int n = nonzeros(K, x, codes, index);
    memcpy(out, b, N * sizeof(float));
    for (int start = 0, e0 = 0; start < K; start += BLOCK) {
        int e1 = e0;
        while (e1 < n && index[e1] < start + BLOCK) e1++;
        for (int j = 0; j < N; j += 64) {
            int width = N - j < 64 ? N - j : 64;
            float acc[64] = {0};
            fma_outputs(width, acc, e1 - e0, index + e0, x, codes, w + j, N);
            for (int v = 0; v < width; v++) out[j + v] += acc[v];
        }
        e0 = e1;
    }
}
#endif

/* One narrow layer's output: x's dot product with w_j (its row of torch's weight) in L lanes,
 * then the bias. */
#define NARROW(L)                                                                  \
    static float narrow_output##L(int K, const float *x, const float *w_j, float bias) { \
        float lane[L] = {0};                                                       \
        int k = 0;                                                                 \
        for (; k + L <= K; k += L)                                                 \
            for (int i = 0; i < L; i++) lane[i] += x[k + i] * w_j[k + i];          \
        for (; k < K; k++) lane[k % L] += x[k] * w_j[k];                           \
        for (int half = L / 2; half >= 1; half /= 2)                               \
            for (int i = 0; i < half; i++) lane[i] += lane[i + half];              \
        return lane[0] + bias;                                                     \
    }
NARROW(4)
NARROW(8)

#if defined(__AVX__) && defined(__FMA__)
/* wide_row's arithmetic for rows r0 and r0 + 1 (R = 2) or r0 alone (R = 1) at once, outputs
 * [j, j + 8 V), every input taken (a zero input adds nothing: fma(0, w, s) = s): the two rows
 * share each load of the weights and keep 2 V chains of fused multiply-adds in flight. */
static inline __attribute__((always_inline)) void wide_rows(const int R, const int V, int K,
                                                            int N, const float *x, const float *w,
                                                            const float *b, float *out, int j) {
    __m256 o[2][4];
    for (int r = 0; r < R; r++)
        for (int v = 0; v < V; v++) o[r][v] = _mm256_loadu_ps(b + j + 8 * v);
    for (int start = 0; start < K; start += BLOCK) {
        int end = K - start < BLOCK ? K : start + BLOCK;
        __m256 acc[2][4];
        for (int r = 0; r < R; r++)
            for (int v = 0; v < V; v++) acc[r][v] = _mm256_setzero_ps();
        for (int k = start; k < end; k++) {
            const float *wk = w + (long)k * N + j;
            __m256 wv[4];
            for (int v = 0; v < V; v++) wv[v] = _mm256_loadu_ps(wk + 8 * v);
            for (int r = 0; r < R; r++) {
                __m256 xk = _mm256_set1_ps(x[(long)r * K + k]);
                for (int v = 0; v < V; v++) acc[r][v] = _mm256_fmadd_ps(xk, wv[v], acc[r][v]);
            }
        }
        for (int r = 0; r < R; r++)
            for (int v = 0; v < V; v++) o[r][v] = _mm256_add_ps(o[r][v], acc[r][v]);
    }
    for (int r = 0; r < R; r++)
        for (int v = 0; v < V; v++) _mm256_storeu_ps(out + (long)r * N + j + 8 * v, o[r][v]);
}

#define WIDE_CASE(R, V) \
    case V: wide_rows(R, V, K, N, x, w, b, out, j); break;

/* A wide layer of float inputs (a hidden layer's outputs) for n rows, two at a time. */
static void wide_dense(int n, int K, int N, const float *x, const float *w, const float *b,
                       float *out) {
    int s = 0;
    for (; s + 2 <= n; s += 2, x += 2L * K, out += 2L * N)
        for (int j = 0; j < N; j += 32) switch ((N - j < 32 ? N - j : 32) / 8) {
                WIDE_CASE(2, 1) WIDE_CASE(2, 2) WIDE_CASE(2, 3) WIDE_CASE(2, 4)
            }
    for (; s < n; s++, x += K, out += N)
        for (int j = 0; j < N; j += 32) switch ((N - j < 32 ? N - j : 32) / 8) {
                WIDE_CASE(1, 1) WIDE_CASE(1, 2) WIDE_CASE(1, 3) WIDE_CASE(1, 4)
            }
}

/* narrow_output##L for 8 rows at once, one row per vector lane: lane[i] of the 8 rows in one
 * vector, the same products and sums in the same order for each row. xt holds the rows'
 * inputs transposed: (K, 8). out gets the 8 rows' output j, out[r * N]. */
#define NARROW8(L)                                                                     \
    static void narrow_outputs8_##L(int K, const float *xt, const float *w_j, float bias, \
                                    float *out, int N) {                               \
        __m256 lane[L];                                                                \
        for (int i = 0; i < L; i++) lane[i] = _mm256_setzero_ps();                     \
        int k = 0;                                                                     \
        for (; k + L <= K; k += L)                                                     \
            for (int i = 0; i < L; i++)                                                \
                lane[i] = _mm256_add_ps(                                               \
                    lane[i], _mm256_mul_ps(_mm256_loadu_ps(xt + 8L * (k + i)),         \
                                           _mm256_set1_ps(w_j[k + i])));               \
        for (; k < K; k++)                                                             \
            lane[k % L] = _mm256_add_ps(                                               \
                lane[k % L],                                                           \
                _mm256_mul_ps(_mm256_loadu_ps(xt + 8L * k), _mm256_set1_ps(w_j[k])));  \
        for (int half = L / 2; half >= 1; half /= 2)                                   \
            for (int i = 0; i < half; i++) lane[i] = _mm256_add_ps(lane[i], lane[i + half]); \
        float o[8];                                                                    \
        _mm256_storeu_ps(o, _mm256_add_ps(lane[0], _mm256_set1_ps(bias)));             \
        for (int r = 0; r < 8; r++) out[(long)r * N] = o[r];                           \
    }
NARROW8(4)
NARROW8(8)
#endif

static void activate(const Mlp *net, float *x, long n) {
    if (net->relu) {
        for (long i = 0; i < n; i++) x[i] = x[i] > 0.0f ? x[i] : 0.0f;
    } else {
        net->tanh((int)n, x, x, net->tanh_mode);
    }
}

/* n rows of inputs (float x or uint8 codes, (n, sizes[0])) -> out (n, sizes[n_layers]).
 * scratch holds 2 * n * (the widest hidden layer) floats. Returns 0, or -1 for a shape this
 * file does not compute. */
int mlp_forward(const Mlp *net, int n, const float *x, const uint8_t *codes, float *out,
                float *scratch) {
    int widest = 0;
    for (int i = 1; i < net->n_layers; i++) widest = net->sizes[i] > widest ? net->sizes[i] : widest;
    float *in = NULL, *next = scratch;
    for (int layer = 0; layer < net->n_layers; layer++) {
        int K = net->sizes[layer], N = net->sizes[layer + 1];
        int last = layer == net->n_layers - 1;
        float *dst = last ? out : next;
        if (K > MAX_INPUTS || (layer == 0 && codes && !is_wide(N))) return -1;
        if (is_wide(N) && layer > 0) {
#if defined(__AVX__) && defined(__FMA__)
            wide_dense(n, K, N, in, net->w[layer], net->b[layer], dst);
#else
            int index[MAX_INPUTS];
            for (int s = 0; s < n; s++)
                wide_row(K, N, in + (long)s * K, NULL, net->w[layer], net->b[layer],
                         dst + (long)s * N, index);
#endif
        } else if (is_wide(N)) {
            int index[MAX_INPUTS];
            for (int s = 0; s < n; s++)
                wide_row(K, N, codes ? NULL : x + (long)s * K, codes ? codes + (long)s * K : NULL,
                         net->w[layer], net->b[layer], dst + (long)s * N, index);
        } else {
            const float *src = layer == 0 ? x : in, *w = net->w[layer], *b = net->b[layer];
            int four = N - N % 4, s = 0;
#if defined(__AVX__) && defined(__FMA__)
            float xt[8 * MAX_NARROW8];
            for (; K <= MAX_NARROW8 && s + 8 <= n; s += 8) {
                for (int r = 0; r < 8; r++)
                    for (int k = 0; k < K; k++) xt[8L * k + r] = src[(long)(s + r) * K + k];
                float *o = dst + (long)s * N;
                for (int j = 0; j < four; j++)
                    narrow_outputs8_4(K, xt, w + (long)j * K, b[j], o + j, N);
                for (int j = four; j < N; j++)
                    narrow_outputs8_8(K, xt, w + (long)j * K, b[j], o + j, N);
            }
#endif
            for (; s < n; s++) {
                const float *row = src + (long)s * K;
                float *o = dst + (long)s * N;
                for (int j = 0; j < four; j++) o[j] = narrow_output4(K, row, w + (long)j * K, b[j]);
                for (int j = four; j < N; j++) o[j] = narrow_output8(K, row, w + (long)j * K, b[j]);
            }
        }
        if (!last) {
            activate(net, dst, (long)n * N);
            in = dst;
            next = dst == scratch ? scratch + (long)n * widest : scratch;
        }
    }
    return 0;
}

/* nets.sample_actions for float32 logits (n, A), given its uniform draws u (n,): numpy's
 * operations in numpy's order, in double: each row less its maximum (NaN if any is NaN), exp,
 * running sums left to right, the draw scaled by the total, the action the number of running
 * sums below it, at most A - 1. exp is the C library's; mlp_kernel.py checks it is numpy's. */
void sample_softmax(int n, int A, const float *logits, const double *u, int64_t *action) {
    double cdf[256];
    for (int s = 0; s < n; s++) {
        const float *l = logits + (long)s * A;
        double m = l[0];
        for (int a = 1; a < A; a++) {
            double v = l[a];
            if (v != v || m != m) m = m != m ? m : v; /* numpy's maximum keeps NaN */
            else if (v > m) m = v;
        }
        double sum = 0.0;
        for (int a = 0; a < A; a++) {
            double p = exp((double)l[a] - m);
            sum = a == 0 ? p : sum + p;
            cdf[a] = sum;
        }
        double threshold = u[s] * cdf[A - 1];
        int64_t below = 0;
        for (int a = 0; a < A; a++) below += cdf[a] < threshold;
        action[s] = below < A - 1 ? below : A - 1;
    }
}
