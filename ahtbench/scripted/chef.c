/* The scripted chef's step in C: the decisions of ahtbench/scripted/chef.py, game by game.
 *
 * One act() is one call, chef_step, in three phases, because the numpy chef draws random
 * numbers for the whole batch in between, and only when some game needs them: plan decodes
 * the observation, picks each game's target and the move towards it and says which games
 * idle or sidestep; then the random numbers the numpy code draws, in its order, from the
 * chef's own numpy Generator (its bit generator's C interface, so the stream is the same);
 * finish applies them and updates the state kept between steps. Every rule, and every
 * tie-break (argmin and argmax take the first index), follows the numpy code, so both make
 * identical decisions (tests/test_scripted.py).
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

enum { N_CHANNELS = 26 };
/* Observation channels (ahtbench.overcooked.observe). */
enum { SELF = 0, OTHER = 1, SELF_FACING = 2, EMPTY_COUNTER = 11, POT_ONIONS = 16,
       COOK_TIME = 20, SOUP = 21, PLATE = 22, ONION = 23 };
enum { NOTHING = 0, ONION_ITEM = 1, PLATE_ITEM = 2, SOUP_ITEM = 3 };
enum { STAY = 4, INTERACT = 5 };
/* _Kind */
enum { K_OTHER = 0, K_ONION_PILE = 1, K_PLATE_PILE = 2, K_POT = 3, K_SERVING = 4, K_COUNTER = 5,
       K_COUNTER_ONION = 6, K_COUNTER_PLATE = 7, K_COUNTER_SOUP = 8, N_KINDS = 9 };
/* Preference */
enum { P_ALL = 0, P_ONION_ONLY = 1, P_DISH_ONLY = 2, P_PUT_ONION = 3, P_PUT_DISH = 4 };
enum { ONIONS_PER_SOUP = 3 };

typedef struct {
    long n_cells, n_pots;
    const int64_t *kind, *pot_index, *pots, *steps, *free_steps, *free_first, *facing_delta;
    const int8_t *first;
    const uint8_t *near, *is_floor, *is_counter, *reach_pot, *reach_serving;
} Tables;

/* ChefConfig and the chef's constants (named once, in chef.py). */
typedef struct {
    long preference, horizon; /* horizon < 0: sees the whole kitchen */
    long anticipate, patience, latency;
    long unreachable, through_partner, no_task, active_window, carry_window, give_way_steps,
        detour_steps, plate_lead;
} Config;

/* What the chef keeps between steps, (B,) arrays ((B, latency) for history, (B, N) spots). */
typedef struct {
    int64_t *last_pos, *last_dest, *blocked, *detour, *held_up_for, *pressed, *press_left,
        *partner_seen_pos, *partner_seen_held, *partner_still, *partner_holding, *held, *history;
    double *spots;
} State;

/* From plan to finish within one step, (B,) arrays. */
typedef struct {
    int64_t *action, *target, *seen_pos, *scene_pos, *partner_pos, *seen_held;
    uint8_t *idle, *sidestep, *blocked_now, *waiting;
} Plan;

/* numpy's bitgen_t (numpy/random/bitgen.h): a bit generator's C interface. */
typedef struct {
    void *state;
    uint64_t (*next_uint64)(void *st);
    uint32_t (*next_uint32)(void *st);
    double (*next_double)(void *st);
    uint64_t (*next_raw)(void *st);
} BitGen;

/* Generator.integers(0, 4) for an int64 result: numpy's bounded draw for a range below 2^32,
 * Lemire's multiply with rejection (random_bounded_uint64_fill, not masked). */
static int64_t draw_below4(BitGen *rng) {
    const uint32_t rng_excl = 4;
    uint64_t m = (uint64_t)rng->next_uint32(rng->state) * rng_excl;
    uint32_t leftover = (uint32_t)m;
    if (leftover < rng_excl) {
        const uint32_t threshold = (UINT32_MAX - (rng_excl - 1)) % rng_excl;
        while (leftover < threshold) {
            m = (uint64_t)rng->next_uint32(rng->state) * rng_excl;
            leftover = (uint32_t)m;
        }
    }
    return (int64_t)(m >> 32);
}

/* The item of a cell's channels, in uint8 arithmetic as numpy computes it. */
static int64_t item_of(const uint8_t *cell) {
    return (uint8_t)(cell[ONION] * ONION_ITEM + cell[PLATE] * PLATE_ITEM + cell[SOUP] * SOUP_ITEM);
}

static int64_t max64(int64_t a, int64_t b) { return a > b ? a : b; }
static int64_t min64(int64_t a, int64_t b) { return a < b ? a : b; }

/* Scratch of one game, n_cells long each. */
typedef struct {
    int64_t *items, *pot_onions, *pot_time, *pot_extra;
    uint8_t *empty_counter, *pot_ready, *pot_want;
} Scratch;

/* A game's view is its observation o (n_cells, 26), or its cell codes (n_cells,) with the
 * table of every code's 26 channels (ahtbench.overcooked.observe): the same bytes. */
#define CELL(c) (codes ? table + codes[c] * N_CHANNELS : o + (c) * N_CHANNELS)

static void plan_game(const Tables *t, const Config *cfg, State *st, Plan *pl, Scratch *w,
                      const uint8_t *o, const int64_t *codes, const uint8_t *table, long g) {
    const long n = t->n_cells, np_ = t->n_pots;
    const long pref = cfg->preference;
    const long latency = cfg->latency;

    /* decode, in one pass over the cells */
    long seen_pos = 0, partner = 0;
    uint8_t self_mark = CELL(0)[SELF], other_mark = CELL(0)[OTHER];
    for (long c = 0; c < n; c++) {
        const uint8_t *cell = CELL(c);
        if (cell[SELF] > self_mark) {
            self_mark = cell[SELF];
            seen_pos = c;
        }
        if (cell[OTHER] > other_mark) {
            other_mark = cell[OTHER];
            partner = c;
        }
        int counter = t->is_counter[c];
        w->items[c] = counter ? item_of(cell) : 0;
        w->empty_counter[c] = counter && cell[EMPTY_COUNTER] > 0;
    }
    const uint8_t *mine = CELL(seen_pos);
    long facing = 0;
    for (int d = 1; d < 4; d++)
        if (mine[SELF_FACING + d] > mine[SELF_FACING + facing]) facing = d;
    int64_t held = item_of(mine);
    int64_t partner_held = item_of(CELL(partner));
    for (long p = 0; p < np_; p++) {
        const uint8_t *cell = CELL(t->pots[p]);
        w->pot_onions[p] = cell[POT_ONIONS];
        w->pot_time[p] = cell[COOK_TIME];
        w->pot_ready[p] = cell[SOUP] > 0;
    }

    /* dead reckoning of a chef that sees late */
    long me = seen_pos;
    if (latency) {
        const int64_t *hist = st->history + g * latency;
        for (long k = 0; k < latency; k++) {
            int64_t action = hist[k];
            long ahead = me + t->facing_delta[action < 3 ? action : 3];
            if (action < 4) {
                if (t->is_floor[ahead] && ahead != partner) me = ahead;
                facing = action;
            }
        }
    }

    /* is the partner active? */
    int same_item = partner_held == st->partner_seen_held[g];
    int changed = !same_item || partner != st->partner_seen_pos[g];
    st->partner_still[g] = changed ? 0 : st->partner_still[g] + 1;
    st->partner_holding[g] = same_item ? st->partner_holding[g] + 1 : 0;
    st->partner_seen_pos[g] = partner;
    st->partner_seen_held[g] = partner_held;
    int active = st->partner_still[g] < cfg->active_window;

    /* sub-task choice */
    int right_of_way = held > partner_held || (held == partner_held && me < partner);
    int avoid = !right_of_way || !active || st->detour[g] > 0;
    const int64_t *steps = avoid ? t->steps + (partner * n + me) * n : t->free_steps + me * n;

    int partner_onion = 0, partner_plate = 0;
    if (cfg->anticipate) {
        int delivering = active && st->partner_holding[g] < cfg->carry_window;
        partner_onion = delivering && partner_held == ONION_ITEM;
        partner_plate = delivering && partner_held == PLATE_ITEM;
    }
    int64_t missing_sum = 0, serves_or_soon = 0, any_soon = 0, any_serves = 0;
    int64_t cook_left = 99;
    for (long p = 0; p < np_; p++) {
        int cooking = w->pot_time[p] > 0 || w->pot_onions[p] >= ONIONS_PER_SOUP;
        int ready = w->pot_ready[p];
        int accepts = !cooking && !ready;
        int serves = cooking || ready;
        int64_t missing = accepts ? ONIONS_PER_SOUP - w->pot_onions[p] : 0;
        int soon = accepts && missing == 1 && partner_onion;
        missing_sum += missing;
        serves_or_soon += serves || soon;
        any_soon |= soon;
        any_serves |= serves;
        cook_left = min64(cook_left, ready ? 0 : (cooking ? w->pot_time[p] : 99));
    }

    int empty = held == NOTHING;
    uint8_t kinds[N_KINDS] = {0};
    int does_onions = pref == P_ALL || pref == P_ONION_ONLY;
    int does_plates = pref == P_ALL || pref == P_DISH_ONLY;
    if (empty) {
        int i_use_pots = t->reach_pot[me];
        int someone_uses_pots = i_use_pots || t->reach_pot[partner];
        const int64_t *user_steps = t->free_steps + (i_use_pots ? me : partner) * n;
        if (does_onions) {
            int64_t need = missing_sum - partner_onion, on_counters = 0;
            for (long c = 0; c < n; c++)
                on_counters += w->items[c] == ONION_ITEM && user_steps[c] < cfg->unreachable;
            kinds[K_ONION_PILE] = someone_uses_pots && need - on_counters > 0;
            kinds[K_COUNTER_ONION] = i_use_pots && need > 0;
        } else if (pref == P_PUT_ONION) {
            kinds[K_ONION_PILE] = 1;
        }
        if (does_plates) {
            int64_t need = serves_or_soon - partner_plate, on_counters = 0;
            for (long c = 0; c < n; c++)
                on_counters += w->items[c] == PLATE_ITEM && user_steps[c] < cfg->unreachable;
            kinds[K_PLATE_PILE] = someone_uses_pots && need - on_counters > 0;
            kinds[K_COUNTER_PLATE] = i_use_pots && need > 0;
            kinds[K_COUNTER_SOUP] = t->reach_serving[me];
        } else if (pref == P_PUT_DISH) {
            kinds[K_PLATE_PILE] = 1;
        }
    }
    int holds_onion = does_onions && held == ONION_ITEM;
    int holds_plate = does_plates && held == PLATE_ITEM;
    if (does_plates) kinds[K_SERVING] = held == SOUP_ITEM;
    int64_t scatter_item = pref == P_PUT_ONION ? ONION_ITEM : (pref == P_PUT_DISH ? PLATE_ITEM : -1);
    int scatters = scatter_item >= 0 && held == scatter_item;
    if (scatter_item >= 0) kinds[K_COUNTER] = scatters;
    int64_t plate_delay = 0;
    if (does_plates && empty) plate_delay = min64(max64(cook_left - cfg->plate_lead, 0), 20);
    const double *spots = st->spots + g * n;
    /* pots: an onion goes to the fullest pot still taking onions, a plate waits at the pot
     * that will be ready first */
    for (long p = 0; p < np_; p++) {
        int cooking = w->pot_time[p] > 0 || w->pot_onions[p] >= ONIONS_PER_SOUP;
        int ready = w->pot_ready[p];
        w->pot_want[p] = (holds_onion && !cooking && !ready) || (holds_plate && (cooking || ready));
        w->pot_extra[p] = holds_onion ? -2 * w->pot_onions[p]
                                      : max64((ready ? 0 : w->pot_time[p]) - steps[t->pots[p]], 0);
    }
    int waits = holds_plate && any_soon && !any_serves;
    int has_use = 0;
    long target = 0;
    int64_t best_cost = cfg->no_task;
    for (long c = 0; c < n; c++) {
        int64_t code = t->kind[c] + w->items[c];
        long pot = t->pot_index[c];
        int want;
        int64_t extra;
        if (pot >= 0) {
            want = w->pot_want[pot];
            extra = w->pot_extra[pot];
        } else {
            want = kinds[code];
            extra = (code == K_PLATE_PILE || code == K_COUNTER_PLATE) ? plate_delay : 0;
            if (scatters) {
                int64_t random_cost = (int64_t)(spots[c] * 200.0) +
                                      (steps[c] >= cfg->through_partner ? cfg->through_partner : 0);
                extra += random_cost - steps[c];
            }
        }
        want = want && steps[c] < cfg->unreachable;
        has_use |= want;
        if (cfg->horizon >= 0) want = want && steps[c] <= cfg->horizon;
        int64_t cost = want ? steps[c] + extra : cfg->no_task;
        if (c == 0 || cost < best_cost) {
            best_cost = cost;
            target = c;
        }
    }
    int has_task = best_cost < cfg->no_task;
    int held_up = has_task && best_cost >= cfg->through_partner;
    st->held_up_for[g] = held_up ? st->held_up_for[g] + 1 : 0;
    int held_up_now = held_up && st->held_up_for[g] <= cfg->give_way_steps;

    int put_down = !empty && !has_task && !waits;
    if (cfg->horizon >= 0) put_down = put_down && !has_use;
    if (put_down) {
        int use_reachable = held == SOUP_ITEM ? t->reach_serving[me] : t->reach_pot[me];
        const int64_t *partner_steps = t->free_steps + partner * n;
        int64_t best = cfg->no_task;
        long best_c = 0;
        for (long c = 0; c < n; c++) {
            int partner_reaches = partner_steps[c] < cfg->unreachable;
            int ok = w->empty_counter[c] && steps[c] < cfg->unreachable;
            if (cfg->horizon >= 0) ok = ok && steps[c] <= cfg->horizon;
            int handoff = !use_reachable;
            ok = ok && (!handoff || partner_reaches);
            int64_t drop = handoff ? steps[c] + partner_steps[c] : steps[c] + 3 * partner_reaches;
            drop = ok ? drop : cfg->no_task;
            if (c == 0 || drop < best) {
                best = drop;
                best_c = c;
            }
        }
        target = best_c;
        has_task = best < cfg->no_task;
    }

    /* walking */
    long through = (partner * n + me) * n + target;
    int64_t first = avoid ? t->first[through] : t->free_first[me * n + target];
    int next_to = (avoid ? t->steps[through] : t->free_steps[me * n + target]) == 0;
    int facing_it = next_to && me + t->facing_delta[facing] == target;
    int64_t action = facing_it ? INTERACT : first;

    /* blocked by the partner? */
    int blocked = st->last_dest[g] >= 0 && seen_pos == st->last_pos[g] &&
                  t->near[partner * n + (st->last_dest[g] > 0 ? st->last_dest[g] : 0)];
    int moved = seen_pos != st->last_pos[g];
    st->blocked[g] = blocked ? st->blocked[g] + 1 : (moved ? 0 : st->blocked[g]);

    long pot = t->pot_index[target];
    pl->action[g] = action;
    pl->target[g] = target;
    pl->seen_pos[g] = seen_pos;
    pl->scene_pos[g] = me;
    pl->partner_pos[g] = partner;
    pl->seen_held[g] = held;
    pl->idle[g] = !has_task || held_up_now;
    pl->sidestep[g] = st->blocked[g] >= cfg->patience;
    pl->blocked_now[g] = blocked;
    pl->waiting[g] = held == PLATE_ITEM && pot >= 0 && !w->pot_ready[pot];
}

/* Plan one step of n games; returns how many games idle or sidestep (random numbers are drawn
 * only when this is not 0), or -1 out of memory. */
static long plan(const Tables *t, const Config *cfg, State *st, Plan *pl, long n_games,
                 const uint8_t *obs, const int64_t *codes, const uint8_t *table) {
    const long n = t->n_cells;
    const long np_ = t->n_pots;
    Scratch w;
    int64_t *ints = malloc(sizeof(int64_t) * (n + 3 * np_ + 1));
    uint8_t *bytes = malloc(n + 2 * np_ + 1);
    if (!ints || !bytes) {
        free(ints);
        free(bytes);
        return -1;
    }
    w.items = ints;
    w.pot_onions = ints + n;
    w.pot_time = ints + n + np_;
    w.pot_extra = ints + n + 2 * np_;
    w.empty_counter = bytes;
    w.pot_ready = bytes + n;
    w.pot_want = bytes + n + np_;
    long needs_random = 0;
    for (long g = 0; g < n_games; g++) {
        plan_game(t, cfg, st, pl, &w, codes ? NULL : obs + g * n * N_CHANNELS,
                  codes ? codes + g * n : NULL, table, g);
        needs_random += pl->idle[g] || pl->sidestep[g];
    }
    free(ints);
    free(bytes);
    return needs_random;
}

/* Finish the step: random moves (rand_move (n,) in 0..3 and, for a chef that sees the whole
 * kitchen, rand_u (n,) in [0, 1); both NULL where plan returned 0), the no-double-press rule
 * of a chef that sees late, and the state for the next step. Writes the actions and, in
 * picked, the games whose player picked something up (they draw new counter preferences). */
static void finish(const Tables *t, const Config *cfg, State *st, const Plan *pl, long n_games,
                   const int64_t *rand_move, const double *rand_u, int64_t *actions,
                   uint8_t *picked) {
    const long n = t->n_cells;
    const long latency = cfg->latency;
    for (long g = 0; g < n_games; g++) {
        int64_t a = pl->action[g];
        if (rand_move) {
            int64_t move = rand_move[g];
            int64_t idle_action = move;
            if (cfg->horizon < 0) {
                int in_the_way = t->near[pl->partner_pos[g] * n + pl->scene_pos[g]] &&
                                 rand_u[g] < 0.5;
                idle_action = in_the_way ? move : STAY;
            }
            if (pl->idle[g]) a = idle_action;
            if (pl->sidestep[g]) {
                a = move;
                st->blocked[g] = 0;
            }
        }
        st->detour[g] = pl->blocked_now[g] ? cfg->detour_steps : max64(st->detour[g] - 1, 0);
        int64_t *hist = st->history + g * latency;
        if (latency) {
            int shown = pl->seen_held[g] != st->held[g] || st->press_left[g] <= 0;
            if (shown) st->pressed[g] = -1;
            if (a == INTERACT && pl->target[g] == st->pressed[g]) a = STAY;
            int press = a == INTERACT && !pl->waiting[g];
            if (press) {
                st->pressed[g] = pl->target[g];
                st->press_left[g] = latency;
            } else {
                st->press_left[g] -= 1;
            }
        }
        int64_t applied = latency ? hist[0] : a;
        int64_t dest = pl->seen_pos[g] + t->facing_delta[applied < 3 ? applied : 3];
        int on_floor = dest >= 0 && dest < n && t->is_floor[dest];
        st->last_dest[g] = applied < 4 && on_floor ? dest : -1;
        st->last_pos[g] = pl->seen_pos[g];
        picked[g] = pl->seen_held[g] != NOTHING && st->held[g] == NOTHING;
        st->held[g] = pl->seen_held[g];
        if (latency) {
            memmove(hist, hist + 1, (latency - 1) * sizeof(int64_t));
            hist[latency - 1] = a;
        }
        actions[g] = a;
    }
}

/* One act() of n games: the view is obs (n, H, W, 26) uint8, or codes (n, H * W) int64 with
 * the encoding table (obs NULL). Draws from rng what the numpy chef draws, in its order: where
 * some game idles or sidesteps, a move in 0..3 per game (Generator.integers(0, 4, n)) and, for
 * a chef that sees the whole kitchen, a coin per game (Generator.random(n)), into the caller's
 * move and u buffers; then, for each game whose player picked something up, in game order, a
 * new row of counter preferences (spots, (n, n_cells)). Returns 0, or -1 out of memory. */
long chef_step(const Tables *t, const Config *cfg, State *st, Plan *pl, long n_games,
               const uint8_t *obs, const int64_t *codes, const uint8_t *table, BitGen *rng,
               int64_t *move, double *u, int64_t *actions, uint8_t *picked) {
    long needs = plan(t, cfg, st, pl, n_games, obs, codes, table);
    if (needs < 0) return -1;
    const int draw_u = cfg->horizon < 0;
    if (needs) {
        for (long g = 0; g < n_games; g++) move[g] = draw_below4(rng);
        if (draw_u)
            for (long g = 0; g < n_games; g++) u[g] = rng->next_double(rng->state);
    }
    finish(t, cfg, st, pl, n_games, needs ? move : NULL, needs && draw_u ? u : NULL, actions,
           picked);
    const long n = t->n_cells;
    double *spots = st->spots;
    for (long g = 0; g < n_games; g++)
        if (picked[g])
            for (long c = 0; c < n; c++) spots[g * n + c] = rng->next_double(rng->state);
    return 0;
}
