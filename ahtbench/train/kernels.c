/* Fused CPU kernels for the PPO trainer: the population network's forward pass, Gumbel-max
 * sampling, self-play rollouts (with engine.c's step and observe.c's codes, by pointer), the PPO
 * loss's gradient (forward and backward in one call), clipping with Adam, a whole update of
 * every minibatch in one call, and GAE, on a small pool of threads of their own.
 *
 * These compute what ppo.py's torch code computes (the tests compare them), without torch's cost
 * per operation, which at 1,024 samples a minibatch is most of the time. ahtbench/native.py
 * compiles this file with the system C compiler at first use; without one, the trainer runs the
 * torch code.
 *
 * Shapes follow ppo.py: K members, N samples each, HW cells, A actions; widths[0..L] the hidden
 * widths (h0 = widths[0]); the first layer's actor and critic outputs stand side by side (2*h0);
 * hidden layer i has weights (2K, widths[i], widths[i+1]), actor members first. All arrays are
 * row-major and contiguous.
 *
 * The matrix products use GCC's vector extensions (8 floats), which compile to AVX on x86 and to
 * pairs of NEON operations elsewhere. Results are deterministic: the summation order depends
 * only on the shapes.
 */
#include <math.h>
#ifdef __AVX__
#include <immintrin.h>
#endif
#include <pthread.h>
#include <sched.h>
#include <stdatomic.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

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

/* Scratch memory per thread, grown as needed and kept between calls. */
static __thread float *scratch;
static __thread size_t scratch_size;

static float *get_scratch(size_t n) {
    if (n > scratch_size) {
        free(scratch);
        scratch = malloc(n * sizeof(float));
        scratch_size = scratch ? n : 0;
    }
    return scratch;
}

/* A small pool of threads: run_parallel(fn, arg, n) runs fn(arg, 0..n-1), part 0 on the caller
 * and the others on workers, and returns when all are done. Between jobs a worker polls for
 * WAIT_NS, yielding its core to any other thread that wants it (waking a sleeping thread costs
 * tens of microseconds, a rollout step's forward pass about a hundred), and then sleeps. */
#define MAX_THREADS 64
#define WAIT_NS 2000000L

static struct {
    pthread_mutex_t run, lock;
    pthread_cond_t wake;
    pthread_t thread[MAX_THREADS];
    int n_workers;
    atomic_uint generation;
    atomic_int pending, ready;
    void (*fn)(void *, int);
    void *arg;
    int n_parts;
} pool = {.run = PTHREAD_MUTEX_INITIALIZER,
           .lock = PTHREAD_MUTEX_INITIALIZER,
           .wake = PTHREAD_COND_INITIALIZER};

static inline void cpu_relax(void) {
#if defined(__x86_64__) || defined(__i386__)
    __builtin_ia32_pause();
#elif defined(__aarch64__)
    __asm__ volatile("yield");
#endif
}

static void *worker(void *id_ptr) {
    int id = (int)(intptr_t)id_ptr;
    unsigned seen = atomic_load(&pool.generation);
    atomic_fetch_add(&pool.ready, 1); /* set_threads waits for this: no job starts before */
    for (;;) {
        unsigned now;
        struct timespec since, t;
        clock_gettime(CLOCK_MONOTONIC, &since);
        for (int spin = 1; (now = atomic_load(&pool.generation)) == seen; spin++) {
            cpu_relax();
            if (spin % 64) continue;
            sched_yield();
            clock_gettime(CLOCK_MONOTONIC, &t);
            if ((t.tv_sec - since.tv_sec) * 1000000000L + (t.tv_nsec - since.tv_nsec) > WAIT_NS) {
                pthread_mutex_lock(&pool.lock);
                while (atomic_load(&pool.generation) == seen) pthread_cond_wait(&pool.wake, &pool.lock);
                pthread_mutex_unlock(&pool.lock);
            }
        }
        seen = now;
        if (id < pool.n_parts) pool.fn(pool.arg, id);
        atomic_fetch_sub(&pool.pending, 1);
    }
    return NULL;
}

/* After fork the child has no workers: start afresh. */
static void pool_after_fork(void) {
    pthread_mutex_init(&pool.run, NULL);
    pthread_mutex_init(&pool.lock, NULL);
    pthread_cond_init(&pool.wake, NULL);
    pool.n_workers = 0;
    atomic_store(&pool.ready, 0);
}

static void register_fork(void) { pthread_atfork(NULL, NULL, pool_after_fork); }

/* Start workers for n threads in all (the caller's among them); returns how many of those n
 * there are. */
int set_threads(int n) {
    static pthread_once_t once = PTHREAD_ONCE_INIT;
    pthread_once(&once, register_fork);
    pthread_mutex_lock(&pool.run);
    n = n < 1 ? 1 : n > MAX_THREADS ? MAX_THREADS : n;
    while (pool.n_workers < n - 1) {
        if (pthread_create(&pool.thread[pool.n_workers], NULL, worker,
                           (void *)(intptr_t)(pool.n_workers + 1)))
            break;
        pthread_detach(pool.thread[pool.n_workers]);
        pool.n_workers++;
    }
    while (atomic_load(&pool.ready) < pool.n_workers) cpu_relax();
    int usable = n < pool.n_workers + 1 ? n : pool.n_workers + 1; /* workers are never stopped */
    pthread_mutex_unlock(&pool.run);
    return usable;
}

static void run_parallel(void (*fn)(void *, int), void *arg, int n_parts) {
    if (n_parts <= 1) {
        fn(arg, 0);
        return;
    }
    pthread_mutex_lock(&pool.run); /* one job at a time */
    int workers = pool.n_workers;
    pool.fn = fn, pool.arg = arg, pool.n_parts = n_parts;
    atomic_store(&pool.pending, workers);
    pthread_mutex_lock(&pool.lock);
    atomic_fetch_add(&pool.generation, 1);
    pthread_cond_broadcast(&pool.wake);
    pthread_mutex_unlock(&pool.lock);
    fn(arg, 0);
    for (int part = workers + 1; part < n_parts; part++) fn(arg, part); /* more parts than workers */
    for (int spin = 1; atomic_load(&pool.pending) > 0; spin++)
        if (spin % 64) cpu_relax();
        else sched_yield(); /* the worker may be waiting for this core */
    pthread_mutex_unlock(&pool.run);
}

/* The network's shape and weights (views into PopulationNet's flat buffer). */
typedef struct {
    int K, HW, n_plain, n_channels, urgency, n_actions, n_layers; /* n_layers = len(widths) */
    const int *widths;
    const int64_t *base; /* (HW) each cell's base code */
    const float *table;  /* (n_plain, n_channels) the channels of each code, urgency off */
    /* Where cell c's row for code q differs from its base code's: the entries e in
     * [diff_start[c * n_plain + q], diff_start[c * n_plain + q + 1]), each a row diff_row[e] =
     * c * n_channels + channel of the first layer and the difference diff_val[e]. */
    const int32_t *diff_start, *diff_row;
    const float *diff_val;
    const float *w_in;   /* (K, HW*n_channels, 2h0) the first layer, actor and critic side by side */
    const float *b_in;   /* (K, 2h0) */
    const float *const *w_hidden, *const *b_hidden;
    const float *w_actor, *b_actor, *w_critic, *b_critic; /* (K,hL,A) (K,1,A) (K,hL,1) (K,1,1) */
} Net;

#define HEAD 8 /* the output layers padded to one vector: A <= 8 actions, or the value */

static int max_width(const Net *net) {
    int h = 2 * net->widths[0];
    for (int i = 1; i < net->n_layers; i++) h = net->widths[i] > h ? net->widths[i] : h;
    return h;
}

/* dst[j] += a * src[j] for j < n. */
static inline void axpy(float *dst, float a, const float *src, int n) {
    int j = 0;
    for (; j + 8 <= n; j += 8) store8(dst + j, load8(dst + j) + a * load8(src + j));
    for (; j < n; j++) dst[j] += a * src[j];
}

/* The observation is the table's row of each cell's code, so the first layer is a sum over cells
 * of table rows times the cell's weights. Most cells keep their base code (the layout's start),
 * so it is computed as what the base codes give, plus for each changed cell the weights of the
 * channels where its row differs from the base row's, times that difference. */

/* Member k's first-layer terms shared by all samples: base (2h0), the bias plus what the base
 * codes give, and urgency (2h0), the urgency channel's weights summed over cells. */
static void first_layer_terms(const Net *net, int k, float *base, float *urgency) {
    int h2 = 2 * net->widths[0], nc = net->n_channels;
    const float *w = net->w_in + (long)k * net->HW * nc * h2;
    memcpy(base, net->b_in + (long)k * h2, h2 * sizeof(float));
    memset(urgency, 0, h2 * sizeof(float));
    for (int cell = 0; cell < net->HW; cell++) {
        const float *t = net->table + net->base[cell] * nc, *wc = w + (long)cell * nc * h2;
        for (int ch = 0; ch < nc; ch++)
            if (t[ch] != 0.0f) axpy(base, t[ch], wc + (long)ch * h2, h2);
        add_row(urgency, wc + (long)net->urgency * h2, h2);
    }
}

/* Bit j of the result: cell j's code less off differs from base[j], for n <= 64 cells (four at
 * a time with AVX2: the branches of a cell-by-cell test are what a sample's lookups wait on). */
static inline uint64_t changed_cells(const int64_t *c, const int64_t *base, int64_t off, int n) {
    uint64_t mask = 0;
    int j = 0;
#ifdef __AVX2__
    __m256i o = _mm256_set1_epi64x(off);
    for (; j + 4 <= n; j += 4) {
        __m256i a = _mm256_sub_epi64(_mm256_loadu_si256((const __m256i *)(c + j)), o);
        __m256i b = _mm256_loadu_si256((const __m256i *)(base + j));
        unsigned same = (unsigned)_mm256_movemask_pd(_mm256_castsi256_pd(_mm256_cmpeq_epi64(a, b)));
        mask |= (uint64_t)(~same & 15u) << j;
    }
#endif
    for (; j < n; j++) mask |= (uint64_t)(c[j] - off != base[j]) << j;
    return mask;
}

/* Runs BODY with `cell` and `code` for each cell of one sample's codes c (HW) whose code (less
 * the urgency offset) is not its base code. */
#define FOR_CHANGED_CELL(net, c, urgent, BODY)                                           \
    for (int cell0_ = 0; cell0_ < (net)->HW; cell0_ += 64) {                             \
        int64_t off_ = (urgent) ? (net)->n_plain : 0;                                    \
        int n_ = (net)->HW - cell0_ < 64 ? (net)->HW - cell0_ : 64;                      \
        for (uint64_t m_ = changed_cells((c) + cell0_, (net)->base + cell0_, off_, n_); m_; \
             m_ &= m_ - 1) {                                                             \
            int cell = cell0_ + __builtin_ctzll(m_);                                     \
            int64_t code = (c)[cell] - off_;                                             \
            BODY                                                                         \
        }                                                                                \
    }

/* Runs BODY with `row` (a row of the first layer's weights) and `diff` for each channel of each
 * changed cell of one sample's codes c (HW): where the cell's row differs from its base's. */
#define FOR_CHANGED(net, c, urgent, BODY)                                                \
    FOR_CHANGED_CELL(net, c, urgent, {                                                   \
        long q_ = (long)cell * (net)->n_plain + code;                                    \
        for (int e = (net)->diff_start[q_]; e < (net)->diff_start[q_ + 1]; e++) {        \
            long row = (net)->diff_row[e];                                               \
            float diff = (net)->diff_val[e];                                             \
            BODY                                                                         \
        }                                                                                \
    })

/* The first layer for n samples of member k: x (n, 2h0), tanh of the pre-activation. */
static void first_layer(const Net *net, int k, const int64_t *codes, int n, const float *base,
                        const float *urgency, float *x) {
    int h2 = 2 * net->widths[0], nc = net->n_channels;
    const float *w = net->w_in + (long)k * net->HW * nc * h2;
    for (int s = 0; s < n; s++) {
        const int64_t *c = codes + (long)s * net->HW;
        float *x_s = x + (long)s * h2;
        int urgent = c[0] >= net->n_plain; /* on in every cell or in none */
        memcpy(x_s, base, h2 * sizeof(float));
        if (urgent) add_row(x_s, urgency, h2);
        FOR_CHANGED(net, c, urgent, axpy(x_s, diff, w + row * h2, h2);)
    }
    tanh_inplace(x, (long)n * h2);
}

/* The update's first layer, per (cell, code) instead of per (cell, channel): within one
 * minibatch the weights are fixed, so each changed cell's code q = cell * n_plain + code gets a
 * slot holding D[q], the sum over its differing channels of diff times the weights' row, once;
 * a sample then adds one row per changed cell, and its gradient goes to one row per changed
 * cell, dD[q], which becomes the weights' gradient once per minibatch (slots_to_grads). */
typedef struct {
    int32_t *of;    /* (HW * n_plain) q's slot, or -1 */
    int32_t *q;     /* (slots) the q of each slot */
    float *rows;    /* (slots, 2h0) D */
    float *grads;   /* (slots, 2h0) dD */
    int n;
} Slots;

/* The first layer for n samples of member k (weights w): x (n, 2h0), tanh of the
 * pre-activation; each sample's slots go to used (n, 1 + HW): their count, then the slots. */
static void first_layer_slots(const Net *net, const float *w, const int64_t *codes, int n,
                              const float *base, const float *urgency, Slots *sl, int32_t *used,
                              float *x) {
    int h2 = 2 * net->widths[0], hw = net->HW;
    for (int s = 0; s < n; s++) {
        const int64_t *c = codes + (long)s * hw;
        float *x_s = x + (long)s * h2;
        int32_t *u = used + (long)s * (hw + 1), count = 0;
        int urgent = c[0] >= net->n_plain; /* on in every cell or in none */
        memcpy(x_s, base, h2 * sizeof(float));
        if (urgent) add_row(x_s, urgency, h2);
        FOR_CHANGED_CELL(net, c, urgent, {
            long q = (long)cell * net->n_plain + code;
            int slot = sl->of[q];
            if (slot < 0) {
                slot = sl->of[q] = sl->n++;
                sl->q[slot] = (int32_t)q;
                float *d = sl->rows + (long)slot * h2;
                memset(d, 0, h2 * sizeof(float));
                memset(sl->grads + (long)slot * h2, 0, h2 * sizeof(float));
                for (int e = net->diff_start[q]; e < net->diff_start[q + 1]; e++)
                    axpy(d, net->diff_val[e], w + (long)net->diff_row[e] * h2, h2);
            }
            add_row(x_s, sl->rows + (long)slot * h2, h2);
            u[1 + count++] = slot;
        })
        u[0] = count;
    }
    tanh_inplace(x, (long)n * h2);
}

/* The slots' gradients into the first layer's weights (g_w, marking the rows touched), and the
 * slots emptied. */
static void slots_to_grads(const Net *net, Slots *sl, float *g_w, uint8_t *touched) {
    int h2 = 2 * net->widths[0];
    for (int slot = 0; slot < sl->n; slot++) {
        int32_t q = sl->q[slot];
        const float *g = sl->grads + (long)slot * h2;
        for (int e = net->diff_start[q]; e < net->diff_start[q + 1]; e++) {
            long row = net->diff_row[e];
            axpy(g_w + row * h2, net->diff_val[e], g, h2);
            touched[row] = 1;
        }
        sl->of[q] = -1;
    }
    sl->n = 0;
}

/* The deeper layers of one side (0 actor, 1 critic) of member k for n samples: acts[i] (n,
 * widths[i]) with row stride ld[i] holds layer i's activation on entry for i = 0 and on exit for
 * the rest; out (n, HEAD) the padded output layer. head_w (hL, HEAD) and head_b (HEAD) are the
 * padded output weights. */
static void tower_forward(const Net *net, int side, int k, int n, float *const *acts, const long *ld,
                          const float *head_w, const float *head_b, float *out) {
    int L = net->n_layers, K = net->K;
    for (int i = 0; i + 1 < L; i++) {
        int wi = net->widths[i], wo = net->widths[i + 1];
        long m = (long)side * K + k;
        gemm(n, wo, wi, acts[i], ld[i], 1, net->w_hidden[i] + m * wi * wo, wo, acts[i + 1], ld[i + 1],
             net->b_hidden[i] + m * wo, 0);
        tanh_inplace(acts[i + 1], (long)n * wo); /* deeper layers are contiguous (ld = width) */
    }
    int hl = net->widths[L - 1];
    if (side == 0) {
        gemm(n, HEAD, hl, acts[L - 1], ld[L - 1], 1, head_w, HEAD, out, HEAD, head_b, 0);
        return;
    }
    /* the critic's one output: a dot product, not a padded product (only column 0 is read) */
    const float *w = net->w_critic + (long)k * hl;
    for (int s = 0; s < n; s++) {
        const float *x = acts[L - 1] + s * ld[L - 1];
        v8 acc = {0};
        int i = 0;
        for (; i + 8 <= hl; i += 8) acc += load8(x + i) * load8(w + i);
        float sum = 0.0f;
        for (int j = 0; j < 8; j++) sum += acc[j];
        for (; i < hl; i++) sum += x[i] * w[i];
        out[s * HEAD] = net->b_critic[k] + sum;
    }
}

/* Member k's output layers padded to HEAD columns: w (2, hL, HEAD), b (2, HEAD). */
static void padded_heads(const Net *net, int k, float *w, float *b) {
    int hl = net->widths[net->n_layers - 1], A = net->n_actions;
    memset(w, 0, 2 * hl * HEAD * sizeof(float));
    memset(b, 0, 2 * HEAD * sizeof(float));
    for (int i = 0; i < hl; i++) {
        for (int a = 0; a < A; a++) w[i * HEAD + a] = net->w_actor[((long)k * hl + i) * A + a];
        w[(hl + i) * HEAD] = net->w_critic[(long)k * hl + i];
    }
    for (int a = 0; a < A; a++) b[a] = net->b_actor[(long)k * A + a];
    b[HEAD] = net->b_critic[k];
}

/* Per-thread layout of the activations of a block of n samples: the first layer (n, 2h0), then
 * per side each deeper layer (n, widths[i]) and the output (n, HEAD). */
typedef struct {
    float *acts[2][16];
    long ld[2][16];
    float *out[2];
    size_t floats;
} Block;

static int block_layout(const Net *net, int n, float *mem, Block *b) {
    int L = net->n_layers, h2 = 2 * net->widths[0];
    if (L > 16) return -1;
    size_t off = (size_t)n * h2;
    for (int side = 0; side < 2; side++) {
        b->acts[side][0] = mem ? mem + side * net->widths[0] : NULL;
        b->ld[side][0] = h2;
        for (int i = 1; i < L; i++) {
            b->acts[side][i] = mem ? mem + off : NULL;
            b->ld[side][i] = net->widths[i];
            off += (size_t)n * net->widths[i];
        }
        b->out[side] = mem ? mem + off : NULL;
        off += (size_t)n * HEAD;
    }
    b->floats = off;
    return 0;
}

#define BLOCK 128 /* samples per block: a block's activations stay in the core's cache */

/* Member k's weights as the forward pass reads them: the output layers padded (heads: w (2, hL,
 * HEAD) then b (2, HEAD)) and the first layer's base and urgency terms (2h0 each). */
typedef struct {
    float *head_w, *head_b, *base, *urgency;
} MemberTerms;

static size_t member_terms_floats(const Net *net) {
    return 2 * (size_t)net->widths[net->n_layers - 1] * HEAD + 2 * HEAD + 4 * (size_t)net->widths[0];
}

static MemberTerms member_terms(const Net *net, int k, float *mem) {
    int hl = net->widths[net->n_layers - 1], h2 = 2 * net->widths[0];
    MemberTerms m = {mem, mem + 2 * hl * HEAD, mem + 2 * hl * HEAD + 2 * HEAD, NULL};
    m.urgency = m.base + h2;
    padded_heads(net, k, m.head_w, m.head_b);
    first_layer_terms(net, k, m.base, m.urgency);
    return m;
}

/* Logits (n, A) and values (n) of n <= BLOCK samples of member k, codes (n, HW); blk is a block
 * layout for BLOCK samples. Each sample's result depends on its codes only, not on which
 * samples share its block. */
static void forward_block(const Net *net, int k, int n, const int64_t *codes, const MemberTerms *m,
                          const Block *blk, float *logits, float *values) {
    int hl = net->widths[net->n_layers - 1], A = net->n_actions;
    first_layer(net, k, codes, n, m->base, m->urgency, blk->acts[0][0]);
    for (int side = 0; side < 2; side++)
        tower_forward(net, side, k, n, blk->acts[side], blk->ld[side], m->head_w + side * hl * HEAD,
                      m->head_b + side * HEAD, blk->out[side]);
    for (int s = 0; s < n; s++) {
        memcpy(logits + (long)s * A, blk->out[0] + s * HEAD, A * sizeof(float));
        values[s] = blk->out[1][s * HEAD];
    }
}

/* Logits and values of samples [begin, end) of each member (see forward). */
static int forward_range(const Net *net, int N, int begin, int end, const int64_t *codes,
                         float *logits, float *values) {
    Block blk;
    if (net->n_actions > HEAD || block_layout(net, BLOCK, NULL, &blk)) return -1;
    size_t terms = member_terms_floats(net);
    float *mem = get_scratch(blk.floats + terms);
    if (!mem) return -1;
    block_layout(net, BLOCK, mem + terms, &blk);
    for (int k = 0; k < net->K; k++) {
        MemberTerms m = member_terms(net, k, mem);
        for (int s0 = begin; s0 < end; s0 += BLOCK) {
            int n = end - s0 < BLOCK ? end - s0 : BLOCK;
            long at = (long)k * N + s0;
            forward_block(net, k, n, codes + at * net->HW, &m, &blk, logits + at * net->n_actions,
                          values + at);
        }
    }
    return 0;
}

/* Gumbel-max samples of n categorical distributions over A logits, given uniform draws u (n, A)
 * (as ppo._sample: argmax of logits - log(-log(u)), u clamped to [1e-12, 1]), and the
 * log-probability of each sample. */
static void sample(int n, int A, const float *logits, const float *u, int64_t *action, float *logp) {
    for (int s = 0; s < n; s++) {
        const float *l = logits + (long)s * A, *r = u + (long)s * A;
        float lv[8], uv[8];
        float top = l[0];
        for (int a = 0; a < 8; a++) {
            lv[a] = a < A ? l[a] : 0.0f;
            uv[a] = a < A ? (r[a] < 1e-12f ? 1e-12f : r[a] > 1.0f ? 1.0f : r[a]) : 0.5f;
            if (a < A) top = l[a] > top ? l[a] : top;
        }
        v8 noise = log8(-log8(load8(uv))), e = exp8(load8(lv) - top);
        int best = 0;
        float best_v = -INFINITY, z = 0.0f;
        for (int a = 0; a < A; a++) {
            float v = lv[a] - noise[a];
            if (v > best_v) best_v = v, best = a;
            z += e[a];
        }
        action[s] = best;
        logp[s] = l[best] - top - logf(z);
    }
}

typedef struct {
    const Net *net;
    int N, n_parts;
    const int64_t *codes;
    float *logits, *values;
    const float *u; /* NULL: no sampling */
    int64_t *action;
    float *logp;
    int failed;
} ForwardJob;

static void forward_part(void *job_ptr, int part) {
    ForwardJob *job = job_ptr;
    int begin = (int)((long)job->N * part / job->n_parts);
    int end = (int)((long)job->N * (part + 1) / job->n_parts);
    if (forward_range(job->net, job->N, begin, end, job->codes, job->logits, job->values))
        job->failed = 1;
    else if (job->u)
        for (int k = 0; k < job->net->K; k++) {
            long at = (long)k * job->N + begin;
            int A = job->net->n_actions;
            sample(end - begin, A, job->logits + at * A, job->u + at * A, job->action + at,
                   job->logp + at);
        }
}

/* Logits (K, N, A) and values (K, N) of codes (K, N, HW), the samples split over up to
 * n_threads threads; and, given uniform draws u (K, N, A), each sample's action and its
 * log-probability (else u, action and logp are NULL). Returns 0, or -1 if out of memory or the
 * shape is unsupported. */
int forward(const Net *net, int N, const int64_t *codes, float *logits, float *values,
            const float *u, int64_t *action, float *logp, int n_threads) {
    ForwardJob job = {net, N, 1, codes, logits, values, u, action, logp, 0};
    int parts = (net->K * N) / 64; /* a part of fewer samples costs more to hand over */
    job.n_parts = parts < 1 ? 1 : parts < n_threads ? parts : n_threads;
    if (job.n_parts > N) job.n_parts = N > 0 ? N : 1;
    run_parallel(forward_part, &job, job.n_parts);
    return job.failed ? -1 : 0;
}

/* The game's C functions (engine.c's step, observe.c's cell_codes), handed over by pointer so
 * that the rules live in one place, and what they take besides the state. */
typedef void (*StepFn)(const void *rules, long n, const int64_t *pos, const int64_t *facing,
                       const int64_t *held, const uint8_t *cells, const int64_t *time,
                       const int64_t *actions, int64_t *new_pos, int64_t *new_facing,
                       int64_t *new_held, uint8_t *new_cells, int64_t *new_time, float *reward,
                       float *shaped, uint8_t *done);
typedef void (*CodesFn)(long n, int n_cells, const int64_t *pos, const int64_t *facing,
                        const int64_t *held, const uint8_t *cells, const int64_t *time, int horizon,
                        int urgency_steps, int urgent, int player, int n_items, int other,
                        int64_t *codes);

typedef struct {
    StepFn step;
    CodesFn cell_codes;
    const void *rules;
    int horizon, urgency_steps, urgent, player, n_items, other;
} Game;

/* n_games games' state, (n, 2) pos, facing and held, (n, HW) cells and (n) time. */
typedef struct {
    int64_t *pos, *facing, *held;
    uint8_t *cells;
    int64_t *time;
} Games;

typedef struct {
    const Net *net;
    const Game *game;
    Games state[2]; /* the state in state[0]; each step writes the other one */
    int T, g, n_parts;
    const float *u;        /* (T, K, 2g, A) uniform draws */
    int64_t *obs, *act;    /* (T, K, 2g, HW) codes seen, (T, K, 2g) actions */
    float *logp, *value;   /* (T, K, 2g) */
    float *reward, *shaped; /* (T, K*g), (T, K*g, 2) */
    int failed;
} RolloutJob;

/* Part p plays games [j0, j1) of every member for all T steps: no part waits for another. */
static void rollout_part(void *job_ptr, int part) {
    RolloutJob *job = job_ptr;
    const Net *net = job->net;
    const Game *game = job->game;
    int K = net->K, g = job->g, HW = net->HW, A = net->n_actions, T = job->T;
    int j0 = (int)((long)g * part / job->n_parts), j1 = (int)((long)g * (part + 1) / job->n_parts);
    int nb = j1 - j0;
    if (nb <= 0) return;
    Block blk;
    if (A > HEAD || block_layout(net, BLOCK, NULL, &blk)) {
        job->failed = 1;
        return;
    }
    size_t terms = member_terms_floats(net);
    size_t floats = blk.floats + K * terms + (size_t)2 * nb * (A + 1);
    floats += floats % 2; /* the int64 arrays after the floats stay aligned */
    size_t ints = (size_t)nb * (2 * HW + 2) + nb; /* codes (2, nb, HW), joint (nb, 2), done */
    float *mem = malloc(floats * sizeof(float) + ints * sizeof(int64_t));
    if (!mem) {
        job->failed = 1;
        return;
    }
    block_layout(net, BLOCK, mem, &blk);
    float *logits = mem + blk.floats, *values = logits + (size_t)2 * nb * A;
    float *terms_mem = values + 2 * nb;
    int64_t *codes = (int64_t *)(mem + floats), *joint = codes + (size_t)2 * nb * HW;
    uint8_t *done = (uint8_t *)(joint + 2 * nb);
    MemberTerms m[K];
    for (int k = 0; k < K; k++) m[k] = member_terms(net, k, terms_mem + k * terms);
    long n_games = (long)K * g, per_step = 2L * g * K;
    for (int t = 0; t < T; t++) {
        const Games *cur = &job->state[t % 2], *next = &job->state[(t + 1) % 2];
        for (int k = 0; k < K; k++) {
            long b0 = (long)k * g + j0;
            game->cell_codes(nb, HW, cur->pos + 2 * b0, cur->facing + 2 * b0, cur->held + 2 * b0,
                             cur->cells + b0 * HW, cur->time + b0, game->horizon,
                             game->urgency_steps, game->urgent, game->player, game->n_items,
                             game->other, codes);
            /* both seats' rows in blocks of BLOCK (rows: seat * nb + j) */
            for (int s0 = 0; s0 < 2 * nb; s0 += BLOCK) {
                int n = 2 * nb - s0 < BLOCK ? 2 * nb - s0 : BLOCK;
                forward_block(net, k, n, codes + (size_t)s0 * HW, &m[k], &blk, logits + s0 * A,
                              values + s0);
            }
            for (int seat = 0; seat < 2; seat++) {
                /* this seat's samples are contiguous in the member's 2g: seat * g + j */
                long at = t * per_step + (long)k * 2 * g + (long)seat * g + j0;
                memcpy(job->obs + at * HW, codes + (size_t)seat * nb * HW,
                       (size_t)nb * HW * sizeof(int64_t));
                sample(nb, A, logits + (size_t)seat * nb * A, job->u + at * A, job->act + at,
                       job->logp + at);
                memcpy(job->value + at, values + (size_t)seat * nb, nb * sizeof(float));
                for (int j = 0; j < nb; j++) joint[2 * j + seat] = job->act[at + j];
            }
            long r = t * n_games + b0;
            game->step(game->rules, nb, cur->pos + 2 * b0, cur->facing + 2 * b0, cur->held + 2 * b0,
                       cur->cells + b0 * HW, cur->time + b0, joint, next->pos + 2 * b0,
                       next->facing + 2 * b0, next->held + 2 * b0, next->cells + b0 * HW,
                       next->time + b0, job->reward + r, job->shaped + 2 * r, done);
        }
    }
    free(mem);
}

/* T self-play steps of K * g games, member k playing both seats of games [k*g, (k+1)*g): each
 * step the members' forward pass on both seats' codes, Gumbel-max actions from the draws u, and
 * one engine step. The games are split over up to n_threads threads, each playing its own games
 * for all T steps. state[0] holds the state on entry; on exit the state is in state[T % 2].
 * Returns 0, or -1 if out of memory or the shape is unsupported. */
int rollout(const Net *net, const Game *game, const Games *state, int T, int g, const float *u,
            int64_t *obs, int64_t *act, float *logp, float *value, float *reward, float *shaped,
            int n_threads) {
    RolloutJob job = {net, game, {state[0], state[1]}, T, g, 1, u, obs, act, logp, value, reward,
                      shaped, 0};
    int parts = g / 16; /* fewer games a part cost more to hand over than they save */
    job.n_parts = parts < 1 ? 1 : parts < n_threads ? parts : n_threads;
    run_parallel(rollout_part, &job, job.n_parts);
    return job.failed ? -1 : 0;
}

/* A minibatch: samples index[0..N) of the rollout's, whose arrays are (K, n_samples) (codes
 * (K, n_samples, HW)): actions, their log-probabilities when played, advantages (normalised per
 * member over the minibatch here), returns and value estimates. */
typedef struct {
    const int64_t *codes, *act;
    const float *logp, *adv, *ret, *val;
    const int64_t *index;
    long n_samples;
    int N;
} Batch;

/* Member k's block of minibatch positions [begin, begin + n), gathered. */
typedef struct {
    int64_t *codes, *act;
    float *logp, *adv, *ret, *val;
} Gathered;

static void gather(const Batch *b, int hw, int k, int begin, int n, float adv_mean, float adv_scale,
                   const Gathered *g) {
    for (int s = 0; s < n; s++) {
        long i = (long)k * b->n_samples + b->index[begin + s];
        memcpy(g->codes + (long)s * hw, b->codes + i * hw, hw * sizeof(int64_t));
        g->act[s] = b->act[i];
        g->logp[s] = b->logp[i];
        g->adv[s] = (b->adv[i] - adv_mean) * adv_scale;
        g->ret[s] = b->ret[i];
        g->val[s] = b->val[i];
    }
}

/* Where ppo_grads writes the gradients, shaped as the weights (views into a flat gradient
 * buffer, overwritten), and stats (3, K): policy loss, value loss and entropy. */
typedef struct {
    float *w_in, *b_in;
    float *const *w_hidden, *const *b_hidden;
    float *w_actor, *b_actor, *w_critic, *b_critic;
    float *stats;
    uint8_t *touched; /* (K*HW*n_channels) set for each first-layer row given a gradient */
} Grads;

/* The loss of a block's outputs and its gradient with respect to them, in place: out[0] (n,
 * HEAD) logits become d loss / d logits, out[1]'s column 0 d loss / d value. */
static void loss_grad(int n, int A, float *const *out, const int64_t *act, const float *logp_old,
                      const float *adv, const float *ret, const float *val, float clip,
                      float ent_coef, float vf_coef, float total, double *stats) {
    for (int s = 0; s < n; s++) {
        float *l = out[0] + s * HEAD;
        float top = l[0];
        for (int a = 1; a < A; a++) top = l[a] > top ? l[a] : top;
        float z = 0.0f, logp[HEAD], p[HEAD];
        v8 e = exp8(load8(l) - top); /* l has HEAD = 8 columns; those past A are not read */
        for (int a = 0; a < A; a++) z += p[a] = e[a];
        float lz = logf(z), inv_z = 1.0f / z, entropy = 0.0f;
        for (int a = 0; a < A; a++) {
            logp[a] = l[a] - top - lz;
            p[a] *= inv_z;
            entropy -= p[a] * logp[a];
        }
        float ratio = expf(logp[act[s]] - logp_old[s]);
        float surr = ratio * adv[s];
        float rc = ratio < 1 - clip ? 1 - clip : ratio > 1 + clip ? 1 + clip : ratio;
        float surr_clipped = rc * adv[s];
        stats[0] -= (surr < surr_clipped ? surr : surr_clipped) / total;
        stats[2] += entropy / total;
        float g_logp = surr <= surr_clipped ? surr * (-1.0f / total) : 0.0f;
        for (int a = 0; a < A; a++)
            l[a] = p[a] * (logp[a] + entropy) * (ent_coef / total) - g_logp * p[a];
        for (int a = A; a < HEAD; a++) l[a] = 0.0f;
        l[act[s]] += g_logp;

        float *v = out[1] + s * HEAD;
        float d = v[0] - val[s];
        float dc = d < -clip ? -clip : d > clip ? clip : d;
        float err = v[0] - ret[s], err_clipped = val[s] + dc - ret[s];
        float lv = err * err, lvc = err_clipped * err_clipped;
        stats[1] += 0.5f * (lv > lvc ? lv : lvc) / total;
        float g_clipped = fabsf(d) <= clip ? err_clipped : 0.0f;
        float g = lv > lvc ? err : lv < lvc ? g_clipped : 0.5f * (err + g_clipped);
        v[0] = g * (vf_coef / total);
        for (int a = 1; a < HEAD; a++) v[a] = 0.0f;
    }
}

/* The gradient of the PPO loss of the minibatch (see ppo.py's ppo_grads) from its positions
 * [begin, end): each member's loss is the mean over the whole minibatch, so the parts of a
 * minibatch sum to its gradient. */
static int ppo_grads_range(const Net *net, const Batch *batch, int begin, int end, float clip,
                           float ent_coef, float vf_coef, const Grads *grads) {
    float total = (float)batch->N;
    int L = net->n_layers, K = net->K, A = net->n_actions, hw = net->HW, nc = net->n_channels;
    int h0 = net->widths[0], h2 = 2 * h0, hl = net->widths[L - 1];
    Block blk;
    if (A > HEAD || block_layout(net, BLOCK, NULL, &blk)) return -1;
    int wmax = max_width(net);
    size_t heads = 4 * (size_t)hl * HEAD + 4 * HEAD;
    size_t transposed = 2 * (size_t)hl * HEAD; /* member k's weights transposed, see below */
    for (int i = 0; i + 1 < L; i++) transposed += 2 * (size_t)net->widths[i] * net->widths[i + 1];
    size_t extra = heads + 2 * (size_t)BLOCK * wmax + transposed + 3 * h2;
    extra += (size_t)BLOCK * (2 * hw + 6); /* the gathered block */
    size_t n_q = (size_t)hw * net->n_plain;
    extra += 2 * n_q + (size_t)BLOCK * (hw + 1) + 2 * n_q * h2; /* the slots */
    float *mem = get_scratch(blk.floats + extra);
    if (!mem) return -1;
    block_layout(net, BLOCK, mem + extra, &blk);
    /* the gathered block first: int64 codes (BLOCK, HW) and actions, then its floats */
    int64_t *g_codes = (int64_t *)mem;
    float *g_rest = (float *)(g_codes + (size_t)BLOCK * (hw + 1));
    Gathered g_blk = {g_codes, g_codes + (size_t)BLOCK * hw, g_rest, g_rest + BLOCK,
                      g_rest + 2 * BLOCK, g_rest + 3 * BLOCK};
    float *head_w = g_rest + 4 * BLOCK, *head_b = head_w + 2 * hl * HEAD;
    float *g_head_w = head_b + 2 * HEAD, *g_head_b = g_head_w + 2 * hl * HEAD;
    float *g_a = g_head_b + 2 * HEAD, *g_b = g_a + (size_t)BLOCK * wmax;
    float *w_t = g_b + (size_t)BLOCK * wmax;
    float *base = w_t + transposed, *urgency = base + h2;
    int32_t *used = (int32_t *)(urgency + 2 * h2);
    Slots sl = {used + (size_t)BLOCK * (hw + 1), sl.of + n_q, (float *)(sl.q + n_q), NULL, 0};
    sl.grads = sl.rows + n_q * h2;
    for (size_t q = 0; q < n_q; q++) sl.of[q] = -1;

    for (int i = 0; i + 1 < L; i++) {
        memset(grads->w_hidden[i], 0, sizeof(float) * 2 * K * net->widths[i] * net->widths[i + 1]);
        memset(grads->b_hidden[i], 0, sizeof(float) * 2 * K * net->widths[i + 1]);
    }
    memset(grads->w_in, 0, sizeof(float) * K * hw * nc * h2);
    memset(grads->touched, 0, (size_t)K * hw * nc);
    memset(grads->b_in, 0, sizeof(float) * K * h2);
    for (int k = 0; k < K; k++) {
        double stats[3] = {0, 0, 0};
        padded_heads(net, k, head_w, head_b);
        first_layer_terms(net, k, base, urgency);
        /* the weights the backward pass multiplies by, transposed once per call: per side the
         * output layer's (HEAD, hL), then each hidden layer's (wo, wi), deepest first */
        float *wt_side[2];
        for (int side = 0, at = 0; side < 2; side++) {
            float *t = wt_side[side] = w_t + at;
            const float *hwt = head_w + side * hl * HEAD;
            for (int i = 0; i < hl; i++)
                for (int a = 0; a < HEAD; a++) t[a * hl + i] = hwt[i * HEAD + a];
            t += hl * HEAD;
            for (int i = L - 2; i >= 0; i--) {
                int wi = net->widths[i], wo = net->widths[i + 1];
                const float *w = net->w_hidden[i] + ((long)side * K + k) * wi * wo;
                for (int r = 0; r < wi; r++)
                    for (int c = 0; c < wo; c++) t[c * wi + r] = w[r * wo + c];
                t += wi * wo;
            }
            at = (int)(t - w_t);
        }
        memset(g_head_w, 0, sizeof(float) * (2 * hl * HEAD + 2 * HEAD));
        float *g_bias = grads->b_in + (long)k * h2, *g_w = grads->w_in + (long)k * hw * nc * h2;
        float *g_urg = urgency + h2;
        memset(g_urg, 0, h2 * sizeof(float));
        uint8_t *touched = grads->touched + (long)k * hw * nc;
        /* advantages normalised over the whole minibatch (torch's std: N - 1) */
        double sum = 0.0, sq = 0.0;
        for (int s = 0; s < batch->N; s++) sum += batch->adv[(long)k * batch->n_samples + batch->index[s]];
        double mean = sum / batch->N;
        for (int s = 0; s < batch->N; s++) {
            double d = batch->adv[(long)k * batch->n_samples + batch->index[s]] - mean;
            sq += d * d;
        }
        double std = batch->N > 1 ? sqrt(sq / (batch->N - 1)) : NAN;
        float adv_scale = (float)(1.0 / (std + 1e-8));
        for (int s0 = begin; s0 < end; s0 += BLOCK) {
            int n = end - s0 < BLOCK ? end - s0 : BLOCK;
            gather(batch, hw, k, s0, n, (float)mean, adv_scale, &g_blk);
            const int64_t *codes = g_blk.codes;
            first_layer_slots(net, net->w_in + (long)k * hw * nc * h2, codes, n, base, urgency, &sl,
                              used, blk.acts[0][0]);
            for (int side = 0; side < 2; side++)
                tower_forward(net, side, k, n, blk.acts[side], blk.ld[side], head_w + side * hl * HEAD,
                              head_b + side * HEAD, blk.out[side]);
            loss_grad(n, A, blk.out, g_blk.act, g_blk.logp, g_blk.adv, g_blk.ret, g_blk.val, clip,
                      ent_coef, vf_coef, total, stats);

            for (int side = 0; side < 2; side++) {
                float *const *acts = blk.acts[side];
                const long *ld = blk.ld[side];
                long m = (long)side * K + k;
                /* output layer: its weight gradient, then the gradient into the last layer */
                float *gw = g_head_w + side * hl * HEAD, *gb = g_head_b + side * HEAD;
                const float *wt = wt_side[side];
                if (side == 0) {
                    gemm(hl, HEAD, n, acts[L - 1], 1, ld[L - 1], blk.out[0], HEAD, gw, HEAD, NULL, 1);
                    add_column_sums(gb, blk.out[0], n, HEAD, HEAD);
                    gemm(n, hl, HEAD, blk.out[0], HEAD, 1, wt, hl, g_a, hl, NULL, 0);
                } else { /* the critic's one output (see tower_forward); wt's row 0 is its weights */
                    float g_w[hl];
                    memset(g_w, 0, sizeof g_w);
                    for (int s = 0; s < n; s++) {
                        float g_v = blk.out[1][s * HEAD];
                        gb[0] += g_v;
                        axpy(g_w, g_v, acts[L - 1] + s * ld[L - 1], hl);
                        float *g_s = g_a + (long)s * hl;
                        memset(g_s, 0, hl * sizeof(float));
                        axpy(g_s, g_v, wt, hl);
                    }
                    for (int i = 0; i < hl; i++) gw[i * HEAD] += g_w[i];
                }
                wt += hl * HEAD;
                for (int i = L - 2; i >= 0; i--) {
                    int wi = net->widths[i], wo = net->widths[i + 1];
                    for (int s = 0; s < n; s++) tanh_backward(g_a + s * wo, acts[i + 1] + s * ld[i + 1], wo);
                    gemm(wi, wo, n, acts[i], 1, ld[i], g_a, wo, grads->w_hidden[i] + m * wi * wo, wo,
                         NULL, 1);
                    add_column_sums(grads->b_hidden[i] + m * wo, g_a, n, wo, wo);
                    gemm(n, wi, wo, g_a, wo, 1, wt, wi, g_b, wi, NULL, 0);
                    wt += wi * wo;
                    float *t = g_a;
                    g_a = g_b, g_b = t;
                }
                /* into the first layer's half of this side (reusing its slot in the block) */
                float *x = acts[0];
                for (int s = 0; s < n; s++) {
                    float *xs = x + s * h2, *gs = g_a + s * h0;
                    for (int j = 0; j < h0; j++) xs[j] = gs[j] * (1.0f - xs[j] * xs[j]);
                }
            }
            /* first layer: blk.acts[0][0] now holds d loss / d pre-activation (n, 2h0) */
            const float *g = blk.acts[0][0];
            add_column_sums(g_bias, g, n, h2, h2);
            for (int s = 0; s < n; s++) {
                const float *gs = g + (long)s * h2;
                const int32_t *u = used + (long)s * (hw + 1);
                if (codes[(long)s * hw] >= net->n_plain) add_row(g_urg, gs, h2);
                for (int i = 1; i <= u[0]; i++) add_row(sl.grads + (long)u[i] * h2, gs, h2);
            }
        }
        slots_to_grads(net, &sl, g_w, touched);
        /* what every sample's base codes and urgency gave */
        for (int cell = 0; cell < hw; cell++) {
            const float *t = net->table + net->base[cell] * nc;
            float *gc = g_w + (long)cell * nc * h2;
            for (int ch = 0; ch < nc; ch++)
                if (t[ch] != 0.0f) axpy(gc + (long)ch * h2, t[ch], g_bias, h2), touched[cell * nc + ch] = 1;
            add_row(gc + (long)net->urgency * h2, g_urg, h2);
            touched[cell * nc + net->urgency] = 1;
        }
        for (int i = 0; i < hl; i++) {
            for (int a = 0; a < A; a++) grads->w_actor[((long)k * hl + i) * A + a] = g_head_w[i * HEAD + a];
            grads->w_critic[(long)k * hl + i] = g_head_w[(hl + i) * HEAD];
        }
        for (int a = 0; a < A; a++) grads->b_actor[(long)k * A + a] = g_head_b[a];
        grads->b_critic[k] = g_head_b[HEAD];
        for (int q = 0; q < 3; q++) grads->stats[q * K + k] = (float)stats[q];
    }
    return 0;
}

typedef struct {
    const Net *net;
    const Batch *batch;
    int n_parts;
    float clip, ent_coef, vf_coef;
    const Grads *grads;
    int failed;
} GradsJob;

static void grads_part(void *job_ptr, int part) {
    GradsJob *job = job_ptr;
    int N = job->batch->N;
    int begin = (int)((long)N * part / job->n_parts), end = (int)((long)N * (part + 1) / job->n_parts);
    if (ppo_grads_range(job->net, job->batch, begin, end, job->clip, job->ent_coef, job->vf_coef,
                        &job->grads[part]))
        job->failed = 1;
}

/* The gradient of the PPO loss of the minibatch, its samples split into n_parts parts on as many
 * threads: part p writes grads[p] (their sum is the minibatch's gradient, see adam_step) and the
 * losses of all parts are summed into grads[0].stats. */
int ppo_grads(const Net *net, const Batch *batch, int n_parts, const Grads *grads, float clip,
              float ent_coef, float vf_coef) {
    GradsJob job = {net, batch, n_parts, clip, ent_coef, vf_coef, grads, 0};
    run_parallel(grads_part, &job, n_parts);
    for (int p = 1; p < n_parts; p++)
        for (int i = 0; i < 3 * net->K; i++) grads[0].stats[i] += grads[p].stats[i];
    return job.failed ? -1 : 0;
}

/* One optimiser step on the flat weights, as the trainer's torch code does it: the gradient is
 * the sum of the shards' gradients; each member's part is scaled so that its norm is at most
 * max_norm; then torch.optim.Adam's update (bias-corrected, eps outside the square root).
 *
 * The weights are runs of one member each, covering them all: run r is weights [start, start +
 * len) of member `member`, runs (4, R) holding start, len, member and row. A run with row >= 0
 * is a row of the first layer, most of which no observation ever reaches: it is skipped unless
 * active[row], which is set once a shard's `touched` has it. A skipped row's gradient has always
 * been zero, so Adam would leave it and its moments unchanged.
 *
 * It runs in two passes over the runs, which ppo_update splits between threads: adam_sum (the
 * shards' sum, each member's squared norm) and, once the norms are known, adam_apply. */
typedef struct {
    int n_shards;
    float *const *grads;
    const uint8_t *const *touched;
    uint8_t *active;
    int n_runs;
    const int64_t *runs;
    int K;
    float max_norm, *param, *m, *v, lr, beta1, beta2, eps;
} Adam;

static void adam_sum(const Adam *o, int r0, int r1, float *sq) {
    const int64_t *start = o->runs, *len = o->runs + o->n_runs, *member = o->runs + 2 * o->n_runs,
                  *row = o->runs + 3 * o->n_runs;
    float *g = o->grads[0];
    for (int r = r0; r < r1; r++) {
        if (row[r] >= 0) {
            for (int s = 0; s < o->n_shards; s++) o->active[row[r]] |= o->touched[s][row[r]];
            if (!o->active[row[r]]) continue;
        }
        float *restrict x = g + start[r];
        long nr = len[r], i = 0;
        for (int s = 1; s < o->n_shards; s++) add_row(x, o->grads[s] + start[r], nr);
        v8 acc = {0};
        for (; i + 8 <= nr; i += 8) acc += load8(x + i) * load8(x + i);
        float q = 0.0f;
        for (; i < nr; i++) q += x[i] * x[i];
        for (int j = 0; j < 8; j++) q += acc[j];
        sq[member[r]] += q;
    }
}

/* scale (K): each member's clipping factor from its squared norm sq. */
static void clip_scales(int K, const float *sq, float max_norm, float *scale) {
    for (int k = 0; k < K; k++) {
        float c = max_norm / (sqrtf(sq[k]) + 1e-6f);
        scale[k] = c < 1.0f ? c : 1.0f;
    }
}

static void adam_apply(const Adam *o, int r0, int r1, const float *scale, int64_t step) {
    const int64_t *start = o->runs, *len = o->runs + o->n_runs, *member = o->runs + 2 * o->n_runs,
                  *row = o->runs + 3 * o->n_runs;
    double bias1 = 1.0 - pow(o->beta1, (double)step), bias2 = 1.0 - pow(o->beta2, (double)step);
    float step_size = (float)(o->lr / bias1), bias2_sqrt = (float)sqrt(bias2);
    float beta1 = o->beta1, beta2 = o->beta2, eps = o->eps;
    for (int r = r0; r < r1; r++) {
        if (row[r] >= 0 && !o->active[row[r]]) continue;
        float c = scale[member[r]];
        const float *restrict gr = o->grads[0] + start[r];
        float *restrict p = o->param + start[r], *restrict mr = o->m + start[r];
        float *restrict vr = o->v + start[r];
        long nr = len[r];
        for (long i = 0; i < nr; i++) {
            float gi = gr[i] * c;
            mr[i] += (1.0f - beta1) * (gi - mr[i]);
            vr[i] = vr[i] * beta2 + (1.0f - beta2) * gi * gi;
            p[i] -= step_size * mr[i] / (sqrtf(vr[i]) / bias2_sqrt + eps);
        }
    }
}

/* One step, on the calling thread (scale: (K) scratch). */
void adam_step(int n_shards, float *const *grads, const uint8_t *const *touched, uint8_t *active,
               int n_runs, const int64_t *runs, int K, float max_norm, float *scale, float *param,
               float *m, float *v, float lr, float beta1, float beta2, float eps, int64_t step) {
    Adam o = {n_shards, grads, touched, active, n_runs, runs, K, max_norm, param, m, v, lr,
              beta1, beta2, eps};
    for (int k = 0; k < K; k++) scale[k] = 0.0f;
    adam_sum(&o, 0, n_runs, scale);
    clip_scales(K, scale, max_norm, scale);
    adam_apply(&o, 0, n_runs, scale, step);
}

/* Threads of one job wait here for each other (n of them). */
typedef struct {
    atomic_int count, phase;
} Barrier;

static void barrier_wait(Barrier *b, int n) {
    int phase = atomic_load(&b->phase);
    if (atomic_fetch_add(&b->count, 1) == n - 1) {
        atomic_store(&b->count, 0);
        atomic_fetch_add(&b->phase, 1);
        return;
    }
    for (int spin = 1; atomic_load(&b->phase) == phase; spin++)
        if (spin % 64) cpu_relax();
        else sched_yield();
}

typedef struct {
    const Net *net;
    Batch batch; /* its index and N are each minibatch's */
    const int64_t *order; /* (epochs, n_samples) each epoch's permutation */
    int epochs, size, min_part, n_threads;
    float clip, ent_coef, vf_coef;
    const Grads *grads;   /* one per thread */
    Adam adam;            /* n_shards set per minibatch */
    int64_t first_step;
    const int *run_bounds; /* (n_threads + 1) each thread's runs */
    float *sq;             /* (n_threads, K) */
    float *stats;          /* (3) */
    Barrier barrier;
    atomic_int failed;
} UpdateJob;

static void update_part(void *job_ptr, int part) {
    UpdateJob *job = job_ptr;
    const Net *net = job->net;
    int K = net->K, P = job->n_threads, n = (int)job->batch.n_samples;
    int chunks = (n + job->size - 1) / job->size;
    int64_t step = job->first_step;
    float scale[K];
    for (int e = 0; e < job->epochs; e++)
        for (int c = 0; c < chunks; c++, step++) {
            Batch b = job->batch;
            b.index = job->order + (long)e * n + (long)c * job->size;
            b.N = n - c * job->size < job->size ? n - c * job->size : job->size;
            int parts = K * b.N / job->min_part;
            parts = parts < 1 ? 1 : parts < P ? parts : P;
            if (part < parts) {
                int begin = (int)((long)b.N * part / parts), end = (int)((long)b.N * (part + 1) / parts);
                if (!atomic_load(&job->failed) &&
                    ppo_grads_range(net, &b, begin, end, job->clip, job->ent_coef, job->vf_coef,
                                    &job->grads[part]))
                    atomic_store(&job->failed, 1);
            }
            barrier_wait(&job->barrier, P);
            if (atomic_load(&job->failed)) continue;
            if (part == 0) /* the losses: each member's, summed over parts; their mean over members */
                for (int q = 0; q < 3; q++) {
                    float mean = 0.0f;
                    for (int k = 0; k < K; k++) {
                        float sum = 0.0f;
                        for (int p = 0; p < parts; p++) sum += job->grads[p].stats[q * K + k];
                        mean += sum;
                    }
                    job->stats[q] += mean / K;
                }
            Adam o = job->adam;
            o.n_shards = parts;
            float *sq = job->sq + (long)part * K;
            for (int k = 0; k < K; k++) sq[k] = 0.0f;
            adam_sum(&o, job->run_bounds[part], job->run_bounds[part + 1], sq);
            barrier_wait(&job->barrier, P);
            for (int k = 0; k < K; k++) {
                scale[k] = 0.0f;
                for (int p = 0; p < P; p++) scale[k] += job->sq[(long)p * K + k];
            }
            clip_scales(K, scale, o.max_norm, scale);
            adam_apply(&o, job->run_bounds[part], job->run_bounds[part + 1], scale, step + 1);
            barrier_wait(&job->barrier, P);
        }
}

/* One PPO update: for each of the epochs, the minibatches of `size` samples in the order of its
 * permutation (order (epochs, n_samples); the last minibatch may be smaller), each one's gradient
 * split over up to n_threads threads (one part per min_part samples at least; part p into
 * grads[p], whose `.grads` the adam fields' `grads` point to) and an Adam step (adam_step's),
 * step numbers first_step + 1, ... The threads stay in one job and wait for each other between
 * the phases. stats (3) receives the sum over minibatches of the members' mean losses. Returns
 * 0, or -1 if out of memory or the shape is unsupported. */
int ppo_update(const Net *net, const Batch *batch, const int64_t *order, int epochs, int size,
               int min_part, int n_threads, const Grads *grads, float clip, float ent_coef,
               float vf_coef, float *const *flat_grads, const uint8_t *const *touched,
               uint8_t *active, int n_runs, const int64_t *runs, float max_norm, float *param,
               float *m, float *v, float lr, float beta1, float beta2, float eps,
               int64_t first_step, float *stats) {
    int usable = pool.n_workers + 1; /* a part past the workers would wait for itself */
    n_threads = n_threads < 1 ? 1 : n_threads > usable ? usable : n_threads;
    int K = net->K, bounds[MAX_THREADS + 1];
    float *sq = malloc(sizeof(float) * n_threads * K);
    if (!sq) return -1;
    /* each thread's runs: about the same number of weights to step (a row no observation has
     * reached yet costs next to nothing; few become active during one update) */
    const int64_t *len = runs + n_runs, *row = runs + 3 * n_runs;
    long total = 0, acc = 0;
    for (int r = 0; r < n_runs; r++) total += row[r] < 0 || active[row[r]] ? len[r] : 1;
    bounds[0] = 0;
    for (int p = 1, r = 0; p <= n_threads; p++) {
        while (r < n_runs && (p == n_threads || acc < total * p / n_threads))
            acc += row[r] < 0 || active[row[r]] ? len[r] : 1, r++;
        bounds[p] = r;
    }
    UpdateJob job = {net, *batch, order, epochs, size, min_part, n_threads, clip, ent_coef,
                     vf_coef, grads,
                     {0, flat_grads, touched, active, n_runs, runs, K, max_norm, param, m, v, lr,
                      beta1, beta2, eps},
                     first_step, bounds, sq, stats, {0, 0}, 0};
    for (int q = 0; q < 3; q++) stats[q] = 0.0f;
    run_parallel(update_part, &job, n_threads);
    free(sq);
    return atomic_load(&job.failed) ? -1 : 0;
}

/* Generalised advantage estimation, as ppo.py's loop computes it: T steps of K * per_agent
 * columns, member k's discounted by gamma[k]; reward and done (T, columns), value (T + 1,
 * columns) -> adv (T, columns). */
void gae(int T, int K, long per_agent, const float *reward, const float *done, const float *value,
         const float *gamma, float lambda, float *adv) {
    long n = K * per_agent;
    for (int t = T - 1; t >= 0; t--)
        for (int k = 0; k < K; k++) {
            float g = gamma[k], gl = g * lambda;
            long at = (long)t * n + k * per_agent;
            const float *restrict r = reward + at, *restrict d = done + at, *restrict v = value + at;
            const float *restrict v1 = value + at + n, *restrict next = adv + at + n;
            float *restrict a = adv + at;
            for (long c = 0; c < per_agent; c++) {
                float live = 1.0f - d[c];
                float delta = r[c] + g * v1[c] * live - v[c];
                a[c] = delta + gl * live * (t + 1 < T ? next[c] : 0.0f);
            }
        }
}
