/* observe.py's `cell_codes` in C (built by ahtbench.native; observe.py runs its numpy code where
 * this cannot be built, and the tests compare the two). */
#include <stdint.h>
#include <string.h>

/* Cell codes (2, n, H*W) of n games' states (pos, facing, held (n, 2); cells (n, H*W); time
 * (n)): seat s sees the cells' codes, its own player's code at its cell and the other player's
 * (offset by `other`) at theirs, all offset by `urgent` once fewer than urgency_steps remain. */
void cell_codes(long n, int n_cells, const int64_t *pos, const int64_t *facing,
                const int64_t *held, const uint8_t *cells, const int64_t *time, int horizon,
                int urgency_steps, int urgent, int player, int n_items, int other, int64_t *codes) {
    for (long b = 0; b < n; b++) {
        int64_t off = horizon - time[b] < urgency_steps ? urgent : 0;
        int64_t code[2];
        for (int i = 0; i < 2; i++) code[i] = player + facing[2 * b + i] * n_items + held[2 * b + i] + off;
        for (int seat = 0; seat < 2; seat++) {
            int64_t *row = codes + (seat * n + b) * n_cells;
            const uint8_t *c = cells + b * n_cells;
            for (int j = 0; j < n_cells; j++) row[j] = c[j] + off;
            row[pos[2 * b + seat]] = code[seat];
            row[pos[2 * b + 1 - seat]] = code[1 - seat] + other;
        }
    }
}

/* Observations from codes: for each of n rows (rows[i] of codes, (*, n_cells)), each cell's code
 * c (clipped to [0, n_codes), as numpy's take(mode="clip")) becomes row c of table (n_codes,
 * channels) in out (n, n_cells, channels). */
static inline __attribute__((always_inline)) void expand(const int C, long n, int n_cells,
                                                         const int64_t *rows, const int64_t *codes,
                                                         const uint8_t *table, int n_codes,
                                                         uint8_t *out) {
    for (long i = 0; i < n; i++) {
        const int64_t *src = codes + rows[i] * n_cells;
        uint8_t *dst = out + i * n_cells * C;
        for (int c = 0; c < n_cells; c++, dst += C) {
            int64_t code = src[c] < 0 ? 0 : src[c] >= n_codes ? n_codes - 1 : src[c];
            memcpy(dst, table + code * C, C); /* a constant size: a few moves, no call */
        }
    }
}

void expand_rows(long n, int n_cells, const int64_t *rows, const int64_t *codes,
                 const uint8_t *table, int n_codes, int channels, uint8_t *out) {
    if (channels == 26)
        expand(26, n, n_cells, rows, codes, table, n_codes, out);
    else
        expand(channels, n, n_cells, rows, codes, table, n_codes, out);
}
