/* kernels.c's network: its shape and weights, the first layer (per changed cell), the deeper
 * layers and heads of one block of samples. Included once, by kernels.c. */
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
