/* `hand_features` (bc.py) in C: the same float32 features of the acting player, computed from
 * the observation alone, value for value (bc.py's numpy code is the reference; the tests compare
 * the two). Built by ahtbench/native.py; without a compiler bc.py runs its numpy code. */
#include <math.h>
#include <stdint.h>

/* Observation channels (ahtbench/overcooked/observe.py) and tile codes (layouts.Tile). */
enum { POS = 0, OTHER_POS = 1, FACING = 2, OTHER_FACING = 6, EMPTY_COUNTER = 11, POT_ONIONS = 16,
       COOK_TIME = 20, READY = 21, PLATE = 22, ONION = 23, N_CHANNELS = 26 };
enum { FLOOR, COUNTER, ONION_PILE, PLATE_PILE, POT, SERVING };
#define N_TARGETS 7
#define FAR 10.0f
#define MAX_CELLS 4096

static int argmax_channel(const uint8_t *o, int cells, int channel) {
    int best = 0;
    for (int c = 1; c < cells; c++)
        if (o[c * N_CHANNELS + channel] > o[best * N_CHANNELS + channel]) best = c;
    return best;
}

/* Whether cell c of observation o is target t (the order of bc.py's `targets`). */
static int is_target(int t, const uint8_t *o, const uint8_t *tile, int c) {
    const uint8_t *x = o + c * N_CHANNELS;
    int counter = tile[c] == COUNTER, pot = tile[c] == POT;
    switch (t) {
        case 0: return tile[c] == ONION_PILE || (counter && x[ONION] > 0);
        case 1: return tile[c] == PLATE_PILE || (counter && x[PLATE] > 0);
        case 2: return (counter || pot) && x[READY] > 0 && tile[c] != FLOOR;
        case 3: return tile[c] == SERVING;
        case 4: return counter && x[EMPTY_COUNTER] > 0;
        case 5: return pot && x[COOK_TIME] == 0 && x[READY] == 0 && x[POT_ONIONS] < 3;
        default: return pot && (x[COOK_TIME] > 0 || x[READY] > 0);
    }
}

/* obs (n, cells, 26) uint8 -> out (n, F) float32. steps (cells, cells) float32 is
 * steps[target * cells + from]; xy (cells, 2); wall (cells, 4) the blocked neighbours; tile
 * (cells) the tile codes; pots (n_pots) the pot cells in grid order. Returns 0, or -1 for a
 * kitchen of more than MAX_CELLS cells. */
int hand_features(int n, int cells, const uint8_t *obs, const float *steps, const int64_t *xy,
                   const uint8_t *wall, const uint8_t *tile, int n_pots, const int64_t *pots,
                   float unreachable, float *out) {
    int width = 2 * (4 + 3 + 3 * N_TARGETS + 4) + 6 * n_pots + 4;
    int listed[N_TARGETS][MAX_CELLS], n_listed[N_TARGETS];
    if (cells > MAX_CELLS) return -1;
    for (int s = 0; s < n; s++) {
        const uint8_t *o = obs + (long)s * cells * N_CHANNELS;
        float *f = out + (long)s * width;
        for (int t = 0; t < N_TARGETS; t++) {
            n_listed[t] = 0;
            for (int c = 0; c < cells; c++)
                if (is_target(t, o, tile, c)) listed[t][n_listed[t]++] = c;
        }
        int me = argmax_channel(o, cells, POS), other = argmax_channel(o, cells, OTHER_POS);
        for (int who = 0; who < 2; who++) {
            int cell = who ? other : me;
            const uint8_t *x = o + cell * N_CHANNELS;
            int facing = who ? OTHER_FACING : FACING;
            for (int d = 0; d < 4; d++) *f++ = x[facing + d] > 0;
            *f++ = x[ONION] > 0;
            *f++ = x[PLATE] > 0;
            *f++ = x[READY] > 0;
            for (int t = 0; t < N_TARGETS; t++) {
                /* the first nearest target cell, as numpy's argmin over the cells */
                int best = -1;
                float d_best = INFINITY;
                for (int e = 0; e < n_listed[t]; e++) {
                    int c = listed[t][e];
                    float d = steps[(long)c * cells + cell];
                    if (d < d_best) best = c, d_best = d;
                }
                int found = best >= 0 && d_best < unreachable;
                *f++ = found ? (float)(xy[2 * best] - xy[2 * cell]) : 0.0f;
                *f++ = found ? (float)(xy[2 * best + 1] - xy[2 * cell + 1]) : 0.0f;
                *f++ = found ? d_best / FAR : 1.0f;
            }
            for (int d = 0; d < 4; d++) *f++ = wall[cell * 4 + d];
        }
        for (int p = 0; p < n_pots; p++) {
            const uint8_t *x = o + pots[p] * N_CHANNELS;
            *f++ = (float)x[POT_ONIONS] / 3.0f;
            *f++ = x[COOK_TIME] > 0;
            *f++ = x[READY] > 0;
            *f++ = (float)x[COOK_TIME] / 20.0f;
            *f++ = (float)(xy[2 * pots[p]] - xy[2 * me]);
            *f++ = (float)(xy[2 * pots[p] + 1] - xy[2 * me + 1]);
        }
        *f++ = (float)(xy[2 * other] - xy[2 * me]);
        *f++ = (float)(xy[2 * other + 1] - xy[2 * me + 1]);
        *f++ = (float)xy[2 * me];
        *f++ = (float)xy[2 * me + 1];
    }
    return 0;
}

/* What BCAgent.act (bc.py) does after the net, numpy's operations in numpy's order (float64):
 * where each game's player stands and faces (cell * 4 + facing, the first maximum of channel
 * POS over the cells and of its cell's four facing channels); Carroll's anti-stuck rule where
 * stuck_steps > 0 (a game whose last k places all equal this one plays its net's
 * probabilities without the k actions taken there, renormalised, or uniformly over the other
 * actions where nothing is left); then, with draws u (n,), the number of running sums below
 * the draw (at most A - 1), else the most likely action (the first maximum, a NaN first).
 * obs (n, cells, 26) uint8, probs (n, A) float64 (not written); where_hist and acted_hist
 * (n, k) int64 are shifted by one step in place, the new place and action appended. */
void bc_choose(int n, int A, int cells, const uint8_t *obs, const double *probs,
               int stuck_steps, int k, int64_t *where_hist, int64_t *acted_hist,
               const double *u, int64_t *action) {
    double p[64];
    for (int s = 0; s < n; s++) {
        const uint8_t *o = obs + (long)s * cells * N_CHANNELS;
        const double *q = probs + (long)s * A;
        int64_t *wh = where_hist + (long)s * k, *ah = acted_hist + (long)s * k;
        int cell = argmax_channel(o, cells, POS), facing = 0;
        for (int d = 1; d < 4; d++)
            if (o[cell * N_CHANNELS + FACING + d] > o[cell * N_CHANNELS + FACING + facing]) facing = d;
        int64_t where = (int64_t)cell * 4 + facing;
        int stuck = stuck_steps > 0;
        for (int i = 0; stuck && i < k; i++) stuck = wh[i] == where;
        for (int a = 0; a < A; a++) p[a] = q[a];
        if (stuck) {
            unsigned char blocked[64] = {0};
            for (int i = 0; i < k; i++) blocked[ah[i] < 0 ? ah[i] + A : ah[i]] = 1;
            double total = 0.0, free = 0.0;
            for (int a = 0; a < A; a++) {
                p[a] = blocked[a] ? 0.0 : q[a];
                total += p[a];
                free += !blocked[a];
            }
            for (int a = 0; a < A; a++)
                p[a] = total > 0 ? p[a] / total : (double)!blocked[a] / free;
        }
        int64_t chosen = 0;
        if (u) {
            double sum = 0.0;
            for (int a = 0; a < A; a++) {
                sum = a == 0 ? p[0] : sum + p[a];
                chosen += sum < u[s];
            }
            if (chosen > A - 1) chosen = A - 1;
        } else {
            for (int a = 0; a < A; a++) {
                if (p[a] != p[a]) {
                    chosen = a;
                    break;
                }
                if (p[a] > p[chosen]) chosen = a;
            }
        }
        for (int i = 0; i + 1 < k; i++) {
            wh[i] = wh[i + 1];
            ah[i] = ah[i + 1];
        }
        wh[k - 1] = where;
        ah[k - 1] = chosen;
        action[s] = chosen;
    }
}
