/* engine.py's `step` in C, one game at a time (built by ahtbench.native; engine.py runs its numpy
 * code where this cannot be built, and the tests compare the two). The rules and the tables are
 * engine.py's: see its docstring. */
#include <stdint.h>
#include <string.h>

typedef struct {
    int n_cells, n_pots, n_cell_codes, horizon;
    const uint8_t *blocked;       /* (H*W) the cell is not floor */
    const int64_t *move_delta;    /* (6) flat offset of each action */
    const int64_t *facing_delta;  /* (4) flat offset of the faced cell */
    const int64_t *pot_cells;     /* (n_pots) */
    /* indexed by held * n_cell_codes + cell code: the outcome of one interact */
    const int64_t *new_held;
    const uint8_t *new_cell, *takes_plate;
    const float *reward, *shaped;
    const uint8_t *cook;          /* (n_cell_codes) a pot's code after one step of cooking */
    float plate_pickup_reward;
    int counter_plate, pot_empty, plate, interact, n_moves;
} Rules;

/* JaxMARL's condition for the plate-pickup bonus, on the map before the pickup: no plate on any
 * counter, and fewer plates in hands than non-empty pots. */
static int plate_pickup_useful(const Rules *r, const uint8_t *cells, const int64_t *held) {
    for (int c = 0; c < r->n_cells; c++)
        if (cells[c] == r->counter_plate) return 0;
    int busy = 0;
    for (int i = 0; i < r->n_pots; i++) busy += cells[r->pot_cells[i]] != r->pot_empty;
    return (held[0] == r->plate) + (held[1] == r->plate) < busy;
}

/* One joint step of n games: state (pos, facing, held (n, 2); cells (n, H*W); time (n)) and
 * actions (n, 2) -> the new state, reward (n), shaped (n, 2) and done (n). */
void step(const Rules *r, long n, const int64_t *pos, const int64_t *facing, const int64_t *held,
          const uint8_t *cells, const int64_t *time, const int64_t *actions, int64_t *new_pos,
          int64_t *new_facing, int64_t *new_held, uint8_t *new_cells, int64_t *new_time,
          float *reward, float *shaped, uint8_t *done) {
    int nc = r->n_cells;
    for (long b = 0; b < n; b++) {
        const int64_t *p = pos + 2 * b, *f = facing + 2 * b, *a = actions + 2 * b;
        int64_t *np_ = new_pos + 2 * b, *nf = new_facing + 2 * b, *h = new_held + 2 * b;
        uint8_t *c = new_cells + b * nc;

        /* Movement: blocked steps and collisions leave players where they were. */
        int64_t ahead[2];
        for (int i = 0; i < 2; i++) {
            ahead[i] = p[i] + r->move_delta[a[i]];
            if (r->blocked[ahead[i]]) ahead[i] = p[i];
        }
        int stuck = ahead[0] == ahead[1] || (ahead[0] == p[1] && ahead[1] == p[0]);
        for (int i = 0; i < 2; i++) {
            np_[i] = stuck ? p[i] : ahead[i];
            nf[i] = a[i] < r->n_moves ? a[i] : f[i];
        }

        /* Interactions, player 0 first, on the cells faced before this step. */
        memcpy(c, cells + b * nc, nc);
        h[0] = held[2 * b], h[1] = held[2 * b + 1];
        reward[b] = 0.0f;
        for (int i = 0; i < 2; i++) {
            shaped[2 * b + i] = 0.0f;
            if (a[i] != r->interact) continue;
            int64_t where = p[i] + r->facing_delta[f[i]];
            int64_t key = h[i] * r->n_cell_codes + c[where];
            float bonus = r->shaped[key];
            if (r->takes_plate[key] && plate_pickup_useful(r, c, h)) bonus += r->plate_pickup_reward;
            c[where] = r->new_cell[key];
            h[i] = r->new_held[key];
            reward[b] += r->reward[key];
            shaped[2 * b + i] = bonus;
        }

        /* Cooking: every pot with status in 1..20 counts down. */
        for (int i = 0; i < r->n_pots; i++) c[r->pot_cells[i]] = r->cook[c[r->pot_cells[i]]];

        new_time[b] = time[b] + 1;
        done[b] = new_time[b] >= r->horizon;
    }
}
