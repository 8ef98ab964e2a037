/* kernels.c's update: the PPO loss's gradient of a minibatch (forward and backward in one
 * pass), clipping with Adam, and a whole update of every minibatch in one job. Included once,
 * by kernels.c. */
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
