/* kernels.c's arithmetic on 8-float vectors: loads and stores, the register-tiled matrix
 * product, tanh, exp and log, and row operations. Included once, by kernels.c. */
typedef float v8 __attribute__((vector_size(32)));

static inline v8 load8(const float *p) {
    v8 v;
    memcpy(&v, p, sizeof v);
    return v;
}

static inline void store8(float *p, v8 v) { memcpy(p, &v, sizeof v); }

/* One register tile of C: R rows by W = 8 * V columns (V = 1 or 2), see gemm. With R and V
 * constants after inlining, the accumulators live in registers: 6 x 16 or 12 x 8 leave room for
 * one row of B and one broadcast in AVX2's 16 registers, and keep both FMA units busy. */
static inline __attribute__((always_inline)) void tile(const int R, const int V, int K,
                                                      const float *a, long ai, long ak,
                                                      const float *b, long ldb, float *c, long ldc,
                                                      const float *bias, int accumulate) {
    v8 s[12][2];
    for (int r = 0; r < R; r++)
        for (int v = 0; v < V; v++)
            s[r][v] = accumulate ? load8(c + r * ldc + 8 * v) : bias ? load8(bias + 8 * v) : (v8){0};
    for (int k = 0; k < K; k++, a += ak, b += ldb) {
        v8 bv[2];
        for (int v = 0; v < V; v++) bv[v] = load8(b + 8 * v);
        for (int r = 0; r < R; r++) {
            float x = a[r * ai];
            for (int v = 0; v < V; v++) s[r][v] += x * bv[v];
        }
    }
    for (int r = 0; r < R; r++)
        for (int v = 0; v < V; v++) store8(c + r * ldc + 8 * v, s[r][v]);
}

#define TILE_CASE(R, V) \
    case R: tile(R, V, K, a, ai, ak, b, ldb, c, ldc, bias_j, accumulate); break;

/* C[i, j] = (accumulate ? C[i, j] : bias[j] or 0) + sum_k A(i, k) B[k, j], where
 * A(i, k) = A[i * ai + k * ak] (so A or its transpose), B is K x N with row stride ldb and C is
 * M x N with row stride ldc. */
static void gemm(int M, int N, int K, const float *A, long ai, long ak, const float *B, long ldb,
                 float *C, long ldc, const float *bias, int accumulate) {
    int j = 0;
    for (; j + 16 <= N; j += 16)
        for (int i = 0; i < M; i += 6) {
            const float *a = A + (long)i * ai, *b = B + j, *bias_j = bias ? bias + j : NULL;
            float *c = C + (long)i * ldc + j;
            switch (M - i < 6 ? M - i : 6) {
                TILE_CASE(1, 2) TILE_CASE(2, 2) TILE_CASE(3, 2)
                TILE_CASE(4, 2) TILE_CASE(5, 2) TILE_CASE(6, 2)
            }
        }
    for (; j + 8 <= N; j += 8)
        for (int i = 0; i < M; i += 12) {
            const float *a = A + (long)i * ai, *b = B + j, *bias_j = bias ? bias + j : NULL;
            float *c = C + (long)i * ldc + j;
            switch (M - i < 12 ? M - i : 12) {
                TILE_CASE(1, 1) TILE_CASE(2, 1) TILE_CASE(3, 1) TILE_CASE(4, 1)
                TILE_CASE(5, 1) TILE_CASE(6, 1) TILE_CASE(7, 1) TILE_CASE(8, 1)
                TILE_CASE(9, 1) TILE_CASE(10, 1) TILE_CASE(11, 1) TILE_CASE(12, 1)
            }
        }
    for (; j < N; j++)
        for (int i = 0; i < M; i++) {
            float s = accumulate ? C[(long)i * ldc + j] : bias ? bias[j] : 0.0f;
            for (int k = 0; k < K; k++) s += A[(long)i * ai + (long)k * ak] * B[(long)k * ldb + j];
            C[(long)i * ldc + j] = s;
        }
}

/* tanh: Eigen's rational approximation (within a few float ulps; exactly +-1 beyond |x| = 7.9),
 * written on vectors because the compiler does not vectorise the clamp by itself. */
typedef int v8i __attribute__((vector_size(32)));

static inline v8 tanh8(v8 v) {
    const float lim = 7.90531110763549805f;
    v8 hi = (v8){0} + lim, lo = (v8){0} - lim;
#ifdef __AVX__ /* min and max return their second operand for NaN: NaN stays NaN */
    v = (v8)_mm256_max_ps((__m256)lo, _mm256_min_ps((__m256)hi, (__m256)v));
#else
    v8i over = v > hi, under = v < lo;
    v = (v8)((over & (v8i)hi) | (~over & (v8i)v));
    v = (v8)((under & (v8i)lo) | (~under & (v8i)v));
#endif
    v8 v2 = v * v;
    v8 p = v2 * -2.76076847742355e-16f + 2.00018790482477e-13f;
    p = p * v2 + -8.60467152213735e-11f;
    p = p * v2 + 5.12229709037114e-08f;
    p = p * v2 + 1.48572235717979e-05f;
    p = p * v2 + 6.37261928875436e-04f;
    p = p * v2 + 4.89352455891786e-03f;
    v8 q = v2 * 1.19825839466702e-06f + 1.18534705686654e-04f;
    q = q * v2 + 2.26843463243900e-03f;
    q = q * v2 + 4.89352518554385e-03f;
    return v * p / q;
}

static inline v8 select8(v8i mask, v8 a, v8 b) { return (v8)((mask & (v8i)a) | (~mask & (v8i)b)); }

/* exp and log of 8 floats (Cephes' single-precision polynomials, within a few ulps): the
 * softmax and sampling of a sample's actions as one vector instead of one call per action.
 * exp8 flushes below -87.3 (exp about 1e-38) rather than to 0; log8(0) is -inf, log8 of a
 * negative or NaN is NaN, log8(inf) is inf. */
static inline v8 exp8(v8 x) {
    v8 hi = (v8){0} + 88.3762626647949f, lo = (v8){0} - 87.3365478515625f;
    v8i nan = x != x;
    x = select8(x > hi, hi, x);
    x = select8(x < lo, lo, x);
    const float round = 12582912.0f; /* 1.5 * 2^23: adding and taking it away rounds to an integer */
    v8 fx = (x * 1.44269504088896341f + round) - round;
    x = x - fx * 0.693359375f - fx * -2.12194440e-4f;
    v8 y = x * 1.9875691500E-4f + 1.3981999507E-3f;
    y = y * x + 8.3334519073E-3f;
    y = y * x + 4.1665795894E-2f;
    y = y * x + 1.6666665459E-1f;
    y = y * x + 5.0000001201E-1f;
    y = y * (x * x) + x + 1.0f;
    v8i n = __builtin_convertvector(fx, v8i);
    return select8(nan, x, y * (v8)((n + 127) << 23));
}

static inline v8 log8(v8 x) {
    v8 in = x;
    v8i i = (v8i)x;
    v8i e = (i >> 23) - 126;
    v8 m = (v8)((i & 0x007fffff) | 0x3f000000); /* x = m 2^e, m in [0.5, 1) */
    v8i small = m < 0.707106781186547524f;
    e = e + small; /* a true mask is -1 */
    m = m + select8(small, m, (v8){0}) - 1.0f;
    v8 z = m * m;
    v8 y = m * 7.0376836292E-2f + -1.1514610310E-1f;
    y = y * m + 1.1676998740E-1f;
    y = y * m + -1.2420140846E-1f;
    y = y * m + 1.4249322787E-1f;
    y = y * m + -1.6668057665E-1f;
    y = y * m + 2.0000714765E-1f;
    y = y * m + -2.4999993993E-1f;
    y = y * m + 3.3333331174E-1f;
    y = y * m * z;
    v8 ef = __builtin_convertvector(e, v8);
    y = y + ef * -2.12194440e-4f - 0.5f * z;
    v8 r = m + y + ef * 0.693359375f;
    r = select8(in == 0.0f, (v8){0} - INFINITY, r);
    r = select8(in == INFINITY, in, r);
    return select8((in < 0.0f) | (in != in), (v8){0} + NAN, r);
}

static void tanh_inplace(float *x, long n) {
    long i = 0;
    for (; i + 8 <= n; i += 8) store8(x + i, tanh8(load8(x + i)));
    if (i < n) { /* the tail, through one padded vector */
        float tail[8] = {0};
        memcpy(tail, x + i, (n - i) * sizeof(float));
        store8(tail, tanh8(load8(tail)));
        memcpy(x + i, tail, (n - i) * sizeof(float));
    }
}

/* dst[j] += src[j] for j < n. */
static inline void add_row(float *dst, const float *src, int n) {
    int j = 0;
    for (; j + 8 <= n; j += 8) store8(dst + j, load8(dst + j) + load8(src + j));
    for (; j < n; j++) dst[j] += src[j];
}

/* dst[j] += sum over rows s < n of src[s * ld + j], for j < width: the sums are kept in
 * registers, 64 columns at a time (adding row by row into dst would wait on each store). */
static void add_column_sums(float *dst, const float *src, int n, int width, long ld) {
    int j0 = 0;
    for (; j0 + 8 <= width; j0 += 64) {
        int v_n = (width - j0) / 8 < 8 ? (width - j0) / 8 : 8;
        v8 acc[8] = {{0}};
        for (int s = 0; s < n; s++)
            for (int v = 0; v < v_n; v++) acc[v] += load8(src + s * ld + j0 + 8 * v);
        for (int v = 0; v < v_n; v++) store8(dst + j0 + 8 * v, load8(dst + j0 + 8 * v) + acc[v]);
        if (v_n < 8) {
            j0 += 8 * v_n;
            break;
        }
    }
    for (int j = j0; j < width; j++)
        for (int s = 0; s < n; s++) dst[j] += src[s * ld + j];
}

/* g *= 1 - y^2: the gradient through y = tanh(x). */
static void tanh_backward(float *g, const float *y, long n) {
    for (long i = 0; i < n; i++) g[i] *= 1.0f - y[i] * y[i];
}

/* dst[j] += a * src[j] for j < n. */
static inline void axpy(float *dst, float a, const float *src, int n) {
    int j = 0;
    for (; j + 8 <= n; j += 8) store8(dst + j, load8(dst + j) + a * load8(src + j));
    for (; j < n; j++) dst[j] += a * src[j];
}
