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
 * them: an observation is mostly zeros, and that is where the time goes.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

/* A product and a sum are two roundings unless fmaf says otherwise: never fuse them here. */
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#elif defined(__GNUC__)
#pragma GCC optimize("fp-contract=off")
#endif

#define BLOCK 192
#define MAX_INPUTS 65536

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
    if (codes) {
        for (; k + 8 <= K; k += 8) {
            uint64_t word;
            memcpy(&word, codes + k, 8);
            if (!word) continue;
            for (int i = k; i < k + 8; i++)
                if (codes[i]) index[n++] = i;
        }
        for (; k < K; k++)
            if (codes[k]) index[n++] = k;
    } else {
        for (; k < K; k++)
            if (x[k] != 0.0f) index[n++] = k;
    }
    return n;
}

/* acc[0..8 V) = fma(x_k, w_k[0..8 V), acc) for each input k listed in index, in order: V vectors
 * of 8 outputs side by side, so that V chains of fused multiply-adds run at once. */
#if defined(__AVX__) && defined(__FMA__)
#include <immintrin.h>
static inline __attribute__((always_inline)) void fma_inputs(const int V, float *acc, int n,
                                                             const int *index, const float *x,
                                                             const uint8_t *codes, const float *w,
                                                             long ldw) {
    __m256 a[8];
    for (int v = 0; v < V; v++) a[v] = _mm256_loadu_ps(acc + 8 * v);
    for (int e = 0; e < n; e++) {
        int k = index[e];
        __m256 xk = _mm256_set1_ps(codes ? (float)codes[k] : x[k]);
        const float *wk = w + (long)k * ldw;
        for (int v = 0; v < V; v++) a[v] = _mm256_fmadd_ps(xk, _mm256_loadu_ps(wk + 8 * v), a[v]);
    }
    for (int v = 0; v < V; v++) _mm256_storeu_ps(acc + 8 * v, a[v]);
}
#else
static inline void fma_inputs(const int V, float *acc, int n, const int *index, const float *x,
                              const uint8_t *codes, const float *w, long ldw) {
    for (int e = 0; e < n; e++) {
        int k = index[e];
        float xk = codes ? (float)codes[k] : x[k];
        for (int j = 0; j < 8 * V; j++) acc[j] = fmaf(xk, w[(long)k * ldw + j], acc[j]);
    }
}
#endif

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
        if (is_wide(N)) {
            int index[MAX_INPUTS];
            for (int s = 0; s < n; s++)
                wide_row(K, N, layer == 0 ? (codes ? NULL : x + (long)s * K) : in + (long)s * K,
                         layer == 0 && codes ? codes + (long)s * K : NULL, net->w[layer],
                         net->b[layer], dst + (long)s * N, index);
        } else {
            const float *src = layer == 0 ? x : in, *w = net->w[layer], *b = net->b[layer];
            int four = N - N % 4;
            for (int s = 0; s < n; s++) {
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
