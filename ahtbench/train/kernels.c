/* Fused CPU kernels for the PPO trainer: the population network's forward pass, Gumbel-max
 * sampling, self-play rollouts (with engine.c's step and observe.c's codes, by pointer), the PPO
 * loss's gradient (forward and backward in one call), clipping with Adam, a whole update of
 * every minibatch in one call, and GAE, on a small pool of threads of their own.
 *
 * These compute what ppo.py's torch code computes (the tests compare them), without torch's cost
 * per operation, which at 1,024 samples a minibatch is most of the time. ahtbench/native.py
 * compiles this file with the system C compiler at first use; without one, the trainer runs the
 * torch code. It is one translation unit in parts: kernels_vector.h (8-float arithmetic),
 * kernels_pool.h (threads), kernels_net.h (the network's layers), this file (forward pass,
 * sampling, rollouts, GAE) and kernels_update.h (gradient, Adam, the one-call update).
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

#include "kernels_vector.h"
#include "kernels_pool.h"
#include "kernels_net.h"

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

#include "kernels_update.h"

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
