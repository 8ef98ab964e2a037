"""`ScriptedChef`: the scripted chef as an `Agent` (see `ahtbench.scripted` for what it does)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ahtbench.overcooked.engine import ONIONS_PER_SOUP, Action
from ahtbench.overcooked.layouts import Layout, get_layout
from ahtbench.overcooked.observe import N_CHANNELS, encoding_table
from ahtbench.overcooked.paths import UNREACHABLE
from ahtbench.scripted import native_chef
from ahtbench.scripted.config import _SCATTERED, ChefConfig, Preference
from ahtbench.scripted.scene import (
    _NOTHING,
    _ONION_ITEM,
    _PLATE_ITEM,
    _SOUP_ITEM,
    Scene,
    decode,
)
from ahtbench.scripted.tables import _N_KINDS, _THROUGH_PARTNER, _Kind, chef_tables

_NO_TASK = 1 << 20
# A partner that has neither moved nor changed what it holds for this many steps is inactive:
# the chef stops counting on it and plans around it (an idle partner would otherwise stall it).
_ACTIVE_WINDOW = 12
# Likewise an item the partner has carried for this many steps is no longer counted as on its way.
_CARRY_WINDOW = 40
# Steps to wait for the partner to clear the only way to a target before walking up to it.
_GIVE_WAY_STEPS = 6
# After being blocked, plan around the partner for this many steps even with right of way.
_DETOUR_STEPS = 4
_MOVES = np.array([Action.UP, Action.DOWN, Action.RIGHT, Action.LEFT], np.int64)
# A plate fetch starts this many steps before the soup is done (about one walk pot -> plates).
_PLATE_LEAD = 6
_STAY, _INTERACT = int(Action.STAY), int(Action.INTERACT)


class ScriptedChef:
    """A scripted chef for one layout, playing one seat of B games (the `Agent` protocol).

    Its step runs in C (chef.c) where the library builds, else in numpy; both make the same
    decisions and draw the same random numbers.

    Args:
        layout: the kitchen (a name, path or `Layout`); the chef's tables are built for it.
        config: bias parameters; the default is the full, anticipating chef.
        native: run chef.c (True: required, False: the numpy code, None: where it builds).
    """

    def __init__(
        self, layout: str | Layout, config: ChefConfig | None = None, native: bool | None = None
    ) -> None:
        self.layout = get_layout(layout)
        self.config = config or ChefConfig()
        self.tables = chef_tables(self.layout)
        lib = native_chef.library() if native is not False else None
        if native and lib is None:
            raise RuntimeError(f"the C chef is unavailable: {native_chef.implementation()}")
        self._native = (
            None
            if lib is None
            else native_chef.NativeStep(lib, self.tables, _c_config(self.config))
        )
        self.reset(1, 0)

    def reset(self, n_games: int, seed: int) -> None:
        """New episodes in n_games games; the seed drives sidesteps, idling and scattering."""
        n = int(n_games)
        self._rng = np.random.default_rng(seed)
        self._last_pos = np.full(n, -1, np.int64)
        self._last_dest = np.full(n, -1, np.int64)  # floor cell the last move aimed at, or -1
        self._blocked = np.zeros(n, np.int64)
        self._detour = np.zeros(n, np.int64)  # steps left planning around the partner
        self._avoid = np.ones(n, bool)
        self._held_up = np.zeros(n, bool)
        self._held_up_for = np.zeros(n, np.int64)
        self._pressed = np.full(n, -1, np.int64)  # target of an interaction not yet seen to work
        self._press_left = np.zeros(n, np.int64)
        self._partner_seen_pos = np.full(n, -1, np.int64)  # partner's cell last step
        self._partner_seen_held = np.full(n, -1, np.int64)  # and what it held
        self._partner_still = np.zeros(n, np.int64)  # steps the partner has not changed
        self._partner_holding = np.zeros(n, np.int64)  # steps it has held its current item
        self._spots = self._rng.random((n, self.layout.n_cells))  # counter choice of scatterers
        self._held = np.zeros(n, np.int64)
        self._rows = np.arange(n)[:, None]
        # Own actions not yet visible in a late observation (the first ones: stays).
        self._history = np.full((n, self.config.latency), _STAY, np.int64)
        if self._native is not None:
            self._native.bind(
                {name: getattr(self, f"_{name}") for name in native_chef.STATE_FIELDS},
                self._rng,
            )

    @property
    def reads_codes(self) -> bool:
        """`act_codes` decides as `act` does (unless a subclass changed `act`)."""
        return type(self).act is ScriptedChef.act

    def act(self, obs: np.ndarray) -> np.ndarray:
        """(B, H, W, 26) uint8 observations of this seat -> (B,) int64 actions."""
        if self._native is not None:
            return self._act_native(obs)
        seen = decode(obs, self.layout)
        self._fit(seen.pos.shape[0])
        latency = self.config.latency
        scene = self._dead_reckon(seen) if latency else seen
        target, has_task = self._choose_targets(scene)
        action = self._walk(scene, target)
        action = self._unstick(scene, seen, action, has_task)
        if latency:
            action = self._no_double_press(scene, action, target)
        # The move the next observation will show the outcome of: for a chef seeing late, the
        # oldest one not yet seen.
        applied = self._history[:, 0] if latency else action
        self._remember(seen, applied)
        if latency:
            self._history = np.concatenate([self._history[:, 1:], action[:, None]], axis=1)
        return action

    def act_codes(self, codes: np.ndarray) -> np.ndarray:
        """`act` from cell codes, (B, H * W) int64 with ``observe``'s meaning (the observation
        is ``encoding_table()[codes]``): the same decisions, without making the observation."""
        codes = np.ascontiguousarray(codes, np.int64)
        if codes.ndim != 2 or codes.shape[1] != self.layout.n_cells:
            raise ValueError(f"codes of shape {codes.shape}; expected (B, {self.layout.n_cells})")
        if self._native is None:
            shape = (len(codes), self.layout.height, self.layout.width, N_CHANNELS)
            return self.act(encoding_table()[codes].reshape(shape))
        self._fit(len(codes))
        return self._native.step(codes=codes)

    def _fit(self, n: int) -> None:
        """A batch of another size starts new episodes."""
        if self._last_pos.shape[0] != n:
            self.reset(n, int(self._rng.integers(1 << 31)))

    def _act_native(self, obs: np.ndarray) -> np.ndarray:
        """`act` by chef.c, drawing the random numbers the numpy code draws, in its order."""
        obs = np.ascontiguousarray(obs, np.uint8)
        shape = (self.layout.height, self.layout.width, N_CHANNELS)
        if obs.ndim != 4 or obs.shape[1:] != shape:
            raise ValueError(f"observations of shape {obs.shape}; expected (B, *{shape})")
        self._fit(obs.shape[0])
        return self._native.step(obs=obs)

    def _dead_reckon(self, scene: Scene) -> Scene:
        """Where a chef that sees `latency` steps late is now: its observed cell and facing
        moved on by the actions it took since (ignoring collisions, which later observations
        correct), as a person predicts their own position from what they did."""
        t = self.tables
        pos, facing = scene.pos, scene.facing
        for k in range(self._history.shape[1]):
            action = self._history[:, k]
            moves = action < 4
            ahead = pos + t.facing_delta[np.minimum(action, 3)]
            pos = np.where(moves & t.is_floor[ahead] & (ahead != scene.partner_pos), ahead, pos)
            facing = np.where(moves, action, facing)
        return replace(scene, pos=pos, facing=facing)

    # --- sub-task choice -------------------------------------------------------------------

    def _partner_active(self, scene: Scene) -> np.ndarray:
        """(B,) bool: the partner moved or changed what it holds within `_ACTIVE_WINDOW` steps
        (and update how long it has held its item)."""
        same_item = scene.partner_held == self._partner_seen_held
        changed = ~same_item | (scene.partner_pos != self._partner_seen_pos)
        self._partner_still = np.where(changed, 0, self._partner_still + 1)
        self._partner_holding = np.where(same_item, self._partner_holding + 1, 0)
        self._partner_seen_pos, self._partner_seen_held = scene.partner_pos, scene.partner_held
        return self._partner_still < _ACTIVE_WINDOW

    def _choose_targets(self, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
        """Pick each game's target tile.

        Returns:
            (target, has_task): (B,) int64 flat target cell and (B,) bool whether a sub-task was
            found (False: the target is meaningless and the chef idles or wanders).
        """
        t, cfg = self.tables, self.config
        pref = cfg.preference
        me, partner = scene.pos, scene.partner_pos
        held, partner_held = scene.held, scene.partner_held
        n = len(me)
        rows = self._rows
        active = self._partner_active(scene)
        # Two players walking opposite ways through a corridor would both reroute forever, so
        # only one gives way: the one carrying the less advanced item (ties: the higher cell
        # index). The other walks straight unless the partner seems inactive or just blocked it.
        right_of_way = (held > partner_held) | ((held == partner_held) & (me < partner))
        self._avoid = ~right_of_way | ~active | (self._detour > 0)
        steps = np.where(self._avoid[:, None], t.steps[partner, me], t.free_steps[me])  # (B, N)
        reachable = steps < UNREACHABLE

        cooking, ready = scene.pot_cooking, scene.pot_ready
        accepts = ~cooking & ~ready  # (B, P): pots still taking onions
        serves = cooking | ready  # (B, P): pots a plate can wait at
        missing = np.where(accepts, ONIONS_PER_SOUP - scene.pot_onions, 0)
        if cfg.anticipate:
            # What an active partner carries counts as on its way (unless carried for long).
            delivering = active & (self._partner_holding < _CARRY_WINDOW)
            partner_onion = delivering & (partner_held == _ONION_ITEM)
            partner_plate = delivering & (partner_held == _PLATE_ITEM)
        else:
            partner_onion = partner_plate = np.zeros(n, bool)
        # A pot the partner's onion completes will need a plate too.
        soon = accepts & (missing == 1) & partner_onion[:, None]

        # Which kinds of cell each game wants to interact with: (B, N_KINDS) by `_Kind`.
        empty = held == _NOTHING
        kinds = np.zeros((n, _N_KINDS), bool)
        does_onions = pref in (Preference.ALL, Preference.ONION_ONLY)
        does_plates = pref in (Preference.ALL, Preference.DISH_ONLY)
        items = scene.counter_item
        if empty.any():
            i_use_pots = t.reach_pot[me]
            someone_uses_pots = i_use_pots | t.reach_pot[partner]
            # Items on counters already meet the demand only where whoever fills the pots
            # (this player, or the partner it supplies) can pick them up.
            user_reaches = t.free_steps[np.where(i_use_pots, me, partner)] < UNREACHABLE
            if does_onions:
                onion_need = missing.sum(axis=1) - partner_onion
                on_counters = ((items == _ONION_ITEM) & user_reaches).sum(axis=1)
                kinds[:, _Kind.ONION_PILE] = someone_uses_pots & (onion_need - on_counters > 0)
                kinds[:, _Kind.COUNTER_ONION] = i_use_pots & (onion_need > 0)
            elif pref == Preference.PUT_ONION_EVERYWHERE:
                kinds[:, _Kind.ONION_PILE] = True
            if does_plates:
                plate_need = (serves | soon).sum(axis=1) - partner_plate
                on_counters = ((items == _PLATE_ITEM) & user_reaches).sum(axis=1)
                kinds[:, _Kind.PLATE_PILE] = someone_uses_pots & (plate_need - on_counters > 0)
                kinds[:, _Kind.COUNTER_PLATE] = i_use_pots & (plate_need > 0)
                kinds[:, _Kind.COUNTER_SOUP] = t.reach_serving[me]
            elif pref == Preference.PUT_DISH_EVERYWHERE:
                kinds[:, _Kind.PLATE_PILE] = True
            kinds &= empty[:, None]
        holds_onion = (held == _ONION_ITEM) if does_onions else np.zeros(n, bool)
        holds_plate = (held == _PLATE_ITEM) if does_plates else np.zeros(n, bool)
        if does_plates:
            kinds[:, _Kind.SERVING] = held == _SOUP_ITEM
        scatter_item = _SCATTERED.get(pref)
        if scatter_item is not None:
            scatters = held == scatter_item
            kinds[:, _Kind.COUNTER] = scatters
        code = t.kind + items  # (B, N) `_Kind` of each cell (counters by what lies on them)
        want = kinds[rows, code]
        extra = np.zeros(want.shape, np.int64)
        if does_plates and empty.any():
            # Fetch a plate early enough to meet the soup, but not so early that a pot waits
            # for onions meanwhile: delay plate fetches by the soonest soup's cooking time.
            cook_left = np.where(ready, 0, np.where(cooking, scene.pot_time, 99)).min(axis=1)
            delay = np.zeros((n, _N_KINDS), np.int64)
            delay[:, _Kind.PLATE_PILE] = delay[:, _Kind.COUNTER_PLATE] = np.minimum(
                np.maximum(cook_left - _PLATE_LEAD, 0), 20
            )
            extra = delay[rows, code]
        if scatter_item is not None:
            # Scatterers put their item on a random free counter, not the nearest one.
            # (A counter behind the partner keeps its detour cost, so a blocked one is let go.)
            random_cost = (self._spots * 200).astype(np.int64) + np.where(
                steps >= _THROUGH_PARTNER, _THROUGH_PARTNER, 0
            )
            extra += np.where(scatters[:, None], random_cost - steps, 0)

        # Pots: an onion goes to the fullest pot still taking onions (so one soup starts
        # cooking sooner); a plate waits at the pot that will be ready first (cost: the later
        # of arriving and the soup being done).
        pot_steps = steps[:, t.pots]
        want[:, t.pots] = (holds_onion[:, None] & accepts) | (holds_plate[:, None] & serves)
        extra[:, t.pots] = np.where(
            holds_onion[:, None],
            -2 * scene.pot_onions,
            np.maximum(np.where(ready, 0, scene.pot_time) - pot_steps, 0),
        )
        # A plate for a pot the partner is about to fill waits where it is: walking up to the
        # pot could block the only cell the partner's onion must pass.
        waits = holds_plate & soon.any(axis=1) & ~serves.any(axis=1)

        want &= reachable
        if cfg.horizon is not None:
            # A myopic chef carrying an item whose use lies out of sight wanders with it; it
            # does not put it down (it would pick it up again at once).
            has_use = want.any(axis=1)
            want &= steps <= cfg.horizon
        cost = np.where(want, steps + extra, _NO_TASK)
        target = cost.argmin(axis=1)
        best_cost = cost[rows[:, 0], target]
        has_task = best_cost < _NO_TASK
        # The partner stands on the only way to the best task: better to give it a few steps to
        # pass than to walk up to it and both wait; then walk up, so an idle partner makes way.
        held_up = has_task & (best_cost >= _THROUGH_PARTNER)
        self._held_up_for = np.where(held_up, self._held_up_for + 1, 0)
        self._held_up = held_up & (self._held_up_for <= _GIVE_WAY_STEPS)

        # An item with no use now goes on a counter: one the partner can reach when its use lies
        # out of this player's reach (a hand-off), else the nearest one, keeping shared counters
        # free for hand-offs.
        put_down = ~empty & ~has_task & ~waits
        if cfg.horizon is not None:
            put_down &= ~has_use
        if put_down.any():
            games = np.flatnonzero(put_down)
            h, c_steps = held[games], steps[games]
            use_reachable = np.where(
                h == _SOUP_ITEM, t.reach_serving[me[games]], t.reach_pot[me[games]]
            )
            partner_steps = t.free_steps[partner[games]]
            partner_reaches = partner_steps < UNREACHABLE
            ok = scene.empty_counter[games] & reachable[games]
            if cfg.horizon is not None:
                ok &= c_steps <= cfg.horizon
            handoff = ~use_reachable[:, None]
            ok &= ~handoff | partner_reaches
            drop_cost = np.where(handoff, c_steps + partner_steps, c_steps + 3 * partner_reaches)
            drop_cost = np.where(ok, drop_cost, _NO_TASK)
            best = drop_cost.argmin(axis=1)
            target[games] = best
            has_task[games] = drop_cost[np.arange(len(games)), best] < _NO_TASK
        return target, has_task

    # --- walking ---------------------------------------------------------------------------

    def _walk(self, scene: Scene, target: np.ndarray) -> np.ndarray:
        """(B,) the next action towards each target: a move, a turn, or INTERACT when facing it."""
        t = self.tables
        me = scene.pos
        avoid = self._avoid
        first = np.where(avoid, t.first[scene.partner_pos, me, target], t.free_first[me, target])
        next_to = (
            np.where(avoid, t.steps[scene.partner_pos, me, target], t.free_steps[me, target]) == 0
        )
        facing_it = next_to & (me + t.facing_delta[scene.facing] == target)
        return np.where(facing_it, _INTERACT, first)

    def _unstick(
        self, scene: Scene, seen: Scene, action: np.ndarray, has_task: np.ndarray
    ) -> np.ndarray:
        """Replace actions where the chef has nothing to do or has been blocked too long.

        `scene` is where the chef believes it is now, `seen` what the observation shows; a move
        was blocked when the observation shows the chef where it was before it.
        """
        t, n = self.tables, len(action)
        blocked = (
            (self._last_dest >= 0)
            & (seen.pos == self._last_pos)
            & t.near[seen.partner_pos, np.maximum(self._last_dest, 0)]
        )
        # Count blocked moves until a move gets through: turns and waits in between (a chef
        # that believes it moved turns next) do not reset the count.
        moved = seen.pos != self._last_pos
        self._blocked = np.where(blocked, self._blocked + 1, np.where(moved, 0, self._blocked))
        sidestep = self._blocked >= self.config.patience
        idle = ~has_task | self._held_up
        if idle.any() or sidestep.any():  # draw random numbers only when some game needs them
            random_move = _MOVES[self._rng.integers(0, 4, size=n)]
            if self.config.horizon is None:
                # Idle: stay, but step aside now and then when the partner is next to us, since
                # we may stand on the one cell it needs.
                in_the_way = t.near[scene.partner_pos, scene.pos] & (self._rng.random(n) < 0.5)
                idle_action = np.where(in_the_way, random_move, _STAY)
            else:
                idle_action = random_move  # a myopic chef with nothing in sight wanders
            action = np.where(idle, idle_action, action)
            action = np.where(sidestep, random_move, action)
            self._blocked = np.where(sidestep, 0, self._blocked)
        self._detour = np.where(blocked, _DETOUR_STEPS, np.maximum(self._detour - 1, 0))
        return action

    def _no_double_press(self, scene: Scene, action: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Do not repeat an interaction within `latency` steps, before its effect can show.

        A chef that sees the world late still sees its old hands after a pick-up or put-down;
        pressing again would undo the first press. Only waiting with a plate at a cooking pot
        repeats an interaction on purpose.
        """
        t = self.tables
        shown = (scene.held != self._held) | (self._press_left <= 0)
        self._pressed = np.where(shown, -1, self._pressed)
        pressing = action == _INTERACT
        action = np.where(pressing & (target == self._pressed), _STAY, action)
        pot = t.pot_index[target]
        waiting = (
            (scene.held == _PLATE_ITEM)
            & (pot >= 0)
            & ~scene.pot_ready[self._rows[:, 0], np.maximum(pot, 0)]
        )
        press = (action == _INTERACT) & ~waiting
        self._pressed = np.where(press, target, self._pressed)
        self._press_left = np.where(press, self.config.latency, self._press_left - 1)
        return action

    def _remember(self, seen: Scene, action: np.ndarray) -> None:
        """Keep what the next step compares with: the observed cell and the move made from it."""
        t = self.tables
        is_move = action < 4
        dest = seen.pos + t.facing_delta[np.minimum(action, 3)]
        self._last_dest = np.where(is_move & t.is_floor[dest], dest, -1)
        self._last_pos = seen.pos
        # Scatterers draw a fresh counter preference each time they pick something up.
        picked = (seen.held != _NOTHING) & (self._held == _NOTHING)
        if picked.any():
            self._spots[picked] = self._rng.random((int(picked.sum()), self.layout.n_cells))
        self._held = seen.held


_PREFERENCE_CODES = {p: i for i, p in enumerate(Preference)}


def _c_config(config: ChefConfig) -> dict[str, int]:
    """The config and constants of chef.c for one chef."""
    return {
        "preference": _PREFERENCE_CODES[config.preference],
        "horizon": -1 if config.horizon is None else config.horizon,
        "anticipate": int(config.anticipate),
        "patience": config.patience,
        "latency": config.latency,
        "unreachable": UNREACHABLE,
        "through_partner": _THROUGH_PARTNER,
        "no_task": _NO_TASK,
        "active_window": _ACTIVE_WINDOW,
        "carry_window": _CARRY_WINDOW,
        "give_way_steps": _GIVE_WAY_STEPS,
        "detour_steps": _DETOUR_STEPS,
        "plate_lead": _PLATE_LEAD,
    }


def implementation() -> str:
    """'c' where the chef's step runs chef.c, else 'numpy' and why."""
    return native_chef.implementation()
