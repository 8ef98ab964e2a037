from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import torch

from ahtbench import nets
from ahtbench.overcooked import engine
from ahtbench.overcooked.layouts import LAYOUTS
from ahtbench.overcooked.observe import cell_codes, observation_shape, observe
from ahtbench.train import kernels, population_net, ppo
from ahtbench.train.optimizer import FlatAdam
from ahtbench.train.partner_pool import partner_actions
from ahtbench.train.ppo import (
    Minibatch,
    PartnerPool,
    PopulationNet,
    PPOConfig,
    _minibatch_grads,
    train,
)

TINY = PPOConfig(env_steps=2 * 8 * 32, games=8, rollout_steps=32, epochs=2, minibatches=2)


def late_state(name: str, n: int = 6, steps: int = 370) -> engine.State:
    """Games with items on counters, cooking pots and the urgency layer on."""
    rng = np.random.default_rng(0)
    s = engine.reset(LAYOUTS[name], n, 0)
    for _ in range(steps):
        s, *_ = engine.step(s, rng.integers(0, 6, (n, 2)))
    return s


@pytest.mark.parametrize("name", LAYOUTS)
def test_population_net_computes_each_members_actor_critic_on_the_observation(name, backend):
    layout = LAYOUTS[name]
    pop = PopulationNet(
        nets.PolicyConfig(observation_shape(layout)), [1, 2], engine.rules(layout).initial_cells
    )
    s = late_state(name)
    codes = torch.from_numpy(cell_codes(s)[1])
    logits, values = pop(codes[None].expand(2, -1, -1).contiguous())
    for k in range(2):
        dense_logits, dense_values = pop.member(k)(observe(s)[1])
        torch.testing.assert_close(logits[k], dense_logits, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(values[k], dense_values, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("name", LAYOUTS)
def test_the_update_and_the_rollout_compute_the_same_outputs(name):
    """The update looks up only the changed cells, the rollout every cell."""
    layout = LAYOUTS[name]
    pop = PopulationNet(
        nets.PolicyConfig(observation_shape(layout)), [1, 2], engine.rules(layout).initial_cells
    )
    codes = torch.from_numpy(cell_codes(late_state(name)))  # member k plays seat k
    with torch.no_grad():
        sparse = pop._layers(codes, None, sparse=True)[1][-1]
        dense = pop._layers(codes, None, sparse=False)[1][-1]
    torch.testing.assert_close(sparse, dense, atol=1e-5, rtol=1e-5)


def test_group_order_groups_keys_of_any_size():
    rng = np.random.default_rng(0)
    for high in (50, 70_000, 3_000_000):
        keys = torch.from_numpy(rng.integers(0, high, 5000))
        grouped = keys[population_net._group_order(keys)]
        assert (grouped[1:] >= grouped[:-1]).all()


def _dense_ppo_loss(model, obs, batch, config):
    """The PPO loss of one member, by autograd on the plain network (the reference)."""
    logits, value = model(obs)
    logp_all = torch.log_softmax(logits, -1)
    ratio = torch.exp(logp_all.gather(-1, batch.act[:, None])[:, 0] - batch.logp)
    adv = (batch.adv - batch.adv.mean()) / (batch.adv.std() + 1e-8)  # per minibatch
    clip = config.clip
    policy_loss = -torch.min(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv).mean()
    v_clipped = batch.val + (value - batch.val).clamp(-clip, clip)
    value_loss = 0.5 * torch.max((value - batch.ret) ** 2, (v_clipped - batch.ret) ** 2).mean()
    entropy = -(logp_all.exp() * logp_all).sum(-1).mean()
    return policy_loss + config.vf_coef * value_loss - config.ent_coef * entropy


@pytest.mark.parametrize("name", ["cramped_room", "counter_circuit"])
def test_hand_written_ppo_gradients_equal_autograd_on_the_dense_networks(
    name, backend, monkeypatch
):
    layout = LAYOUTS[name]
    config = PPOConfig(layout=name)
    pop = PopulationNet(
        nets.PolicyConfig(observation_shape(layout), hidden=(64, 64, 32)),
        [3, 4],
        engine.rules(layout).initial_cells,
    )
    # Perturb every weight so that no gradient is zero by construction (fresh critic/actor
    # heads are tiny) and ratios and values fall on both sides of the clip range.
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in pop.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=gen))
    s = late_state(name, n=300)
    codes = torch.from_numpy(cell_codes(s).reshape(2, 300, -1))  # member k plays seat k
    n = codes.shape[1]
    logits, value = pop(codes)
    act = torch.randint(0, 6, (2, n), generator=gen)
    logp = torch.log_softmax(logits, -1).gather(-1, act[..., None])[..., 0]
    samples = Minibatch(
        codes,
        act,
        logp + 0.3 * torch.randn(2, n, generator=gen),
        3.0 + torch.randn(2, n, generator=gen),
        value + torch.randn(2, n, generator=gen),
        value + 0.3 * torch.randn(2, n, generator=gen),
    )
    index = torch.randperm(n, generator=gen)[:260]  # a minibatch of two blocks and a part
    pop.ppo_grads(samples, index, config)
    obs = observe(s[index.numpy()])
    for k in range(2):
        dense = pop.member(k)
        member_batch = Minibatch(*(x[k, index] for x in samples))
        _dense_ppo_loss(dense, obs[k], member_batch, config).backward()
        actor = [m for m in dense.actor if isinstance(m, torch.nn.Linear)]
        critic = [m for m in dense.critic if isinstance(m, torch.nn.Linear)]
        h = actor[0].out_features
        close = dict(atol=1e-6, rtol=1e-4)
        torch.testing.assert_close(pop.w_in.grad[k, :, :h], actor[0].weight.grad.T, **close)
        torch.testing.assert_close(pop.w_in.grad[k, :, h:], critic[0].weight.grad.T, **close)
        torch.testing.assert_close(pop.b_in.grad[k, 0, :h], actor[0].bias.grad, **close)
        torch.testing.assert_close(pop.b_in.grad[k, 0, h:], critic[0].bias.grad, **close)
        for i, (w, b) in enumerate(zip(pop.w_hidden, pop.b_hidden, strict=True)):
            for side, linears in ((0, actor), (1, critic)):
                j = side * pop.k + k
                torch.testing.assert_close(w.grad[j], linears[i + 1].weight.grad.T, **close)
                torch.testing.assert_close(b.grad[j, 0], linears[i + 1].bias.grad, **close)
        torch.testing.assert_close(pop.w_actor.grad[k], actor[-1].weight.grad.T, **close)
        torch.testing.assert_close(pop.b_actor.grad[k, 0], actor[-1].bias.grad, **close)
        torch.testing.assert_close(pop.w_critic.grad[k], critic[-1].weight.grad.T, **close)
        torch.testing.assert_close(pop.b_critic.grad[k, 0], critic[-1].bias.grad, **close)

    # Split over three threads, the parts' gradients sum to the whole minibatch's.
    monkeypatch.setattr(ppo, "MIN_PART_C", 1)
    monkeypatch.setattr(ppo, "MIN_PART_TORCH", 1)
    whole = pop.flat_grad.clone()
    shards = [pop] + [pop.grad_shard() for _ in range(2)]
    if backend == "c":
        kernels.set_threads(3)
    with ThreadPoolExecutor(2) as pool:
        _, used = _minibatch_grads(shards, pool, samples, index, config)
    assert len(used) == 3
    torch.testing.assert_close(sum(s.flat_grad for s in used), whole, atol=1e-7, rtol=1e-5)


def test_member_starts_as_the_actor_critic_of_its_seed():
    layout = LAYOUTS["cramped_room"]
    config = nets.PolicyConfig(observation_shape(layout))
    pop = PopulationNet(config, [7])
    fresh = nets.ActorCritic(config, seed=7)
    assert all(
        torch.equal(a, b)
        for a, b in zip(
            pop.member(0).state_dict().values(), fresh.state_dict().values(), strict=True
        )
    )


def test_training_is_deterministic_given_the_seed():
    a, b = train(TINY), train(TINY)
    assert [r["policy_loss"] for r in a.curve] == [r["policy_loss"] for r in b.curve]
    assert torch.equal(a.net.w_in, b.net.w_in)


def test_population_members_train_independently_with_their_own_gammas():
    result = train(TINY, members=2, gammas=[0.9, 0.99], seeds=[0, 1])
    assert result.net.k == 2 and not torch.equal(result.net.w_in[0], result.net.w_in[1])
    assert result.env_steps == TINY.updates * TINY.games * TINY.rollout_steps


def test_best_response_trains_against_a_partner_pool():
    layout = LAYOUTS["cramped_room"]
    config = nets.PolicyConfig(observation_shape(layout))
    pool = PartnerPool(
        [nets.ActorCritic(config, seed=s) for s in (10, 11)], "cramped_room", speeds=[0.0, 1.0]
    )
    result = train(TINY, partners=pool)
    assert result.net.k == 1 and len(result.curve) == TINY.updates


def test_each_game_is_played_by_the_partner_drawn_for_it():
    layout = LAYOUTS["cramped_room"]
    config = nets.PolicyConfig(observation_shape(layout))
    members = [nets.ActorCritic(config, seed=s) for s in (10, 11)]
    for k, member in enumerate(members):  # member k always plays action k + 1
        with torch.no_grad():
            last = member.actor[-1]
            last.weight.zero_()
            last.bias.copy_(torch.full((6,), -1e4))
            last.bias[k + 1] = 0.0
    pool = PartnerPool(members, "cramped_room")
    obs = cell_codes(engine.reset(layout, 8, 0))[1]
    gen = torch.Generator().manual_seed(0)
    for seed in (1, 2):
        order = np.random.default_rng(seed).permutation(8)
        a = partner_actions(pool, obs, order, np.ones(8), gen)
        assert (a[order[:4]] == 1).all() and (a[order[4:]] == 2).all()


def test_games_must_split_evenly_over_partners():
    layout = LAYOUTS["cramped_room"]
    config = nets.PolicyConfig(observation_shape(layout))
    pool = PartnerPool([nets.ActorCritic(config, seed=s) for s in (1, 2, 3)], "cramped_room")
    with pytest.raises(ValueError, match="multiple of the partners"):
        train(TINY, partners=pool)


class Interrupted(Exception):
    pass


@pytest.mark.parametrize("mode", ["self-play", "best response"])
def test_an_interrupted_run_resumes_exactly_where_it_stopped(tmp_path, mode):
    config = PPOConfig(env_steps=5 * 8 * 16, games=8, rollout_steps=16, epochs=1, minibatches=2)
    policy = nets.PolicyConfig(observation_shape(LAYOUTS["cramped_room"]))

    def run(**kw):
        pool = None
        if mode == "best response":
            pool = PartnerPool([nets.ActorCritic(policy, seed=5)], "cramped_room", [0.5, 1.0])
        return train(config, partners=pool, **kw)

    straight = run()
    resume = tmp_path / "run.resume.pt"

    def stop_after_three(row):
        if row["update"] == 3:
            raise Interrupted

    with pytest.raises(Interrupted):
        run(resume_file=resume, save_every_s=0.0, on_update=stop_after_three)
    assert resume.is_file()
    resumed = run(resume_file=resume, save_every_s=0.0)
    assert not resume.is_file()
    assert [r["policy_loss"] for r in resumed.curve] == [r["policy_loss"] for r in straight.curve]
    assert all(
        torch.equal(a, b)
        for a, b in zip(
            resumed.net.state_dict().values(), straight.net.state_dict().values(), strict=True
        )
    )


def test_a_resume_file_of_another_run_is_refused(tmp_path):
    resume = tmp_path / "run.resume.pt"
    with pytest.raises(Interrupted):
        train(TINY, resume_file=resume, save_every_s=0.0, on_update=_raise)
    with pytest.raises(ValueError, match="different run"):
        train(TINY, members=2, seeds=[0, 1], resume_file=resume)


def _raise(row):
    raise Interrupted


def _both_paths(monkeypatch, fn):
    """fn() with the kernels, then with the torch code."""
    if kernels.library() is None:
        pytest.skip(kernels.status())
    with_c = fn()
    with monkeypatch.context() as m:
        m.setattr(kernels, "library", lambda: None)
        return with_c, fn()


def test_the_kernels_advantages_equal_torchs(monkeypatch):
    gen = torch.Generator().manual_seed(0)
    reward = torch.randn(64, 3, 10, generator=gen)
    done = (torch.rand(64, 3, 10, generator=gen) < 0.05).float()
    value = torch.randn(65, 3, 10, generator=gen)
    gamma = torch.tensor([0.9, 0.95, 0.99])
    c, t = _both_paths(monkeypatch, lambda: ppo._gae(reward, done, value, gamma, 0.95))
    torch.testing.assert_close(c, t, atol=1e-5, rtol=1e-5)


def test_the_kernels_sample_what_torch_samples(monkeypatch):
    layout = LAYOUTS["cramped_room"]
    pop = PopulationNet(nets.PolicyConfig(observation_shape(layout)), [1, 2])
    with torch.no_grad():  # logits large enough for the samples to vary
        pop.w_actor.mul_(30.0)
    codes = torch.from_numpy(cell_codes(late_state("cramped_room", n=300)))
    c, t = _both_paths(monkeypatch, lambda: pop.act(codes, torch.Generator().manual_seed(1)))
    assert torch.equal(c[0], t[0]) and len(c[0].unique()) == 6
    torch.testing.assert_close(c[1], t[1], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(c[2], t[2], atol=1e-5, rtol=1e-5)


def _adam_steps(shards_per_step=2, steps=5, resume_at=None):
    """A K = 2 population net after `steps` Adam steps on fixed random gradients (summed over
    shards, clipped), optionally reloading the optimiser's state halfway."""
    layout = LAYOUTS["cramped_room"]
    pop = PopulationNet(nets.PolicyConfig(observation_shape(layout)), [0, 1])
    shards = [pop] + [pop.grad_shard() for _ in range(shards_per_step - 1)]
    adam = FlatAdam(pop)
    gen = torch.Generator().manual_seed(0)
    rows = pop.w_in.shape[1]
    for step in range(steps):
        if step == resume_at:
            state = {
                k: v.clone() if torch.is_tensor(v) else v for k, v in adam.state_dict().items()
            }
            adam = FlatAdam(pop)
            adam.load_state_dict(state)
        for s in shards:
            s.flat_grad.copy_(torch.randn(s.flat_grad.shape, generator=gen))
            s.w_in.grad[:, rows // 2 :] = 0  # rows no observation reaches
            if kernels.library() is not None:  # tell the kernels which rows have gradients
                kernels._view(s).touched.zero_()
                kernels._view(s).touched.view(2, rows)[:, : rows // 2] = 1
        adam.step(1e-3 * (step + 1), 0.5, shards)
    return pop


@pytest.mark.parametrize("threads", [1, 2])
def test_the_rollout_in_c_plays_what_the_step_loop_plays(monkeypatch, threads):
    """kernels.rollout's games, actions and rewards, through a whole training run of two
    members whose rollouts cross an episode's end (96-step rollouts, 400-step episodes)."""
    if not kernels.can_roll_out(LAYOUTS["cramped_room"]):
        pytest.skip(kernels.status())
    config = PPOConfig(env_steps=32 * 96 * 5, games=32, rollout_steps=96, epochs=1, minibatches=2)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        in_c = train(config, members=2)
        monkeypatch.setattr(kernels, "can_roll_out", lambda layout: False)
        step_loop = train(config, members=2)
    finally:
        torch.set_num_threads(before)
    assert [r["episodes"] for r in in_c.curve] == [0, 0, 0, 0, 64]
    untimed = [repr({**r, "seconds": None}) for r in in_c.curve]  # repr: nan equals nan
    assert untimed == [repr({**r, "seconds": None}) for r in step_loop.curve]
    assert torch.equal(in_c.net.flat, step_loop.net.flat)


@pytest.mark.parametrize("threads", [1, 2])
def test_one_call_update_takes_the_minibatch_steps_one_by_one(monkeypatch, threads):
    """kernels.ppo_update against _minibatch_grads and _Adam.step per minibatch: the same
    weights (bit for bit on one thread; two threads sum the gradient norms in two parts)."""
    if kernels.library() is None:
        pytest.skip(kernels.status())
    monkeypatch.setattr(ppo, "MIN_PART_C", 64)
    layout, config = LAYOUTS["counter_circuit"], PPOConfig(layout="counter_circuit")
    s = late_state("counter_circuit", n=150)
    codes = torch.from_numpy(cell_codes(s).reshape(2, 150, -1))
    gen = torch.Generator().manual_seed(0)
    order = torch.stack([torch.randperm(150, generator=gen) for _ in range(2)])
    kernels.set_threads(threads)

    def fresh():
        pop = PopulationNet(
            nets.PolicyConfig(observation_shape(layout)), [3, 4], engine.rules(layout).initial_cells
        )
        return pop, [pop] + [pop.grad_shard() for _ in range(threads - 1)], FlatAdam(pop)

    pop, shards, adam = fresh()
    logits, value = pop(codes)
    act = torch.randint(0, 6, (2, 150), generator=gen)
    logp = torch.log_softmax(logits, -1).gather(-1, act[..., None])[..., 0]
    noise = [torch.randn(2, 150, generator=gen) for _ in range(3)]
    samples = Minibatch(codes, act, logp + 0.3 * noise[0], noise[1], value + noise[2], value)
    stats = kernels.ppo_update(shards, samples, order, 64, ppo.MIN_PART_C, config, adam, 1e-3)
    one_call, steps = pop.flat.clone(), adam.steps

    pop, shards, adam = fresh()
    expected = torch.zeros(3)
    for epoch in order:
        for idx in epoch.split(64):  # 64, 64 and 22 samples: the last on one thread
            part_stats, used = _minibatch_grads(shards, None, samples, idx, config)
            expected += part_stats.mean(1)
            adam.step(1e-3, config.max_grad_norm, used)
    assert steps == adam.steps == 6
    torch.testing.assert_close(stats, expected)
    if threads == 1:
        assert torch.equal(one_call, pop.flat)
    else:
        torch.testing.assert_close(one_call, pop.flat, atol=1e-6, rtol=1e-5)
        assert not torch.equal(one_call, PopulationNet(
            nets.PolicyConfig(observation_shape(layout)), [3, 4], engine.rules(layout).initial_cells
        ).flat)  # fmt: skip


def test_the_kernels_optimiser_step_equals_torchs(monkeypatch):
    c, t = _both_paths(monkeypatch, _adam_steps)
    torch.testing.assert_close(c.flat, t.flat, atol=1e-6, rtol=1e-5)
    fresh = PopulationNet(nets.PolicyConfig(observation_shape(LAYOUTS["cramped_room"])), [0, 1])
    half = fresh.w_in.shape[1] // 2
    assert torch.equal(c.w_in[:, half:], fresh.w_in[:, half:])  # skipped rows stay as they were


def test_a_reloaded_optimiser_continues_exactly(monkeypatch):
    if kernels.library() is None:
        pytest.skip(kernels.status())
    assert torch.equal(_adam_steps(resume_at=3).flat, _adam_steps().flat)


def test_the_kernels_use_no_more_threads_than_asked():
    if kernels.library() is None:
        pytest.skip(kernels.status())
    assert kernels.set_threads(3) == 3
    assert kernels.set_threads(1) == 1 and kernels._threads == 1


def test_training_without_the_kernels_is_deterministic_too(monkeypatch):
    monkeypatch.setattr(kernels, "library", lambda: None)
    a, b = train(TINY), train(TINY)
    assert [r["policy_loss"] for r in a.curve] == [r["policy_loss"] for r in b.curve]


def test_the_optimiser_is_torchs_adam_after_clipping(monkeypatch):
    """_Adam (either path) is torch.optim.Adam(eps=1e-5) on the clipped gradient."""
    layout = LAYOUTS["cramped_room"]
    config = nets.PolicyConfig(observation_shape(layout))
    ours, theirs = PopulationNet(config, [0]), PopulationNet(config, [0])
    adam = FlatAdam(ours)
    reference = torch.optim.Adam([theirs.flat], lr=1e-3, eps=1e-5)
    theirs.flat.grad = theirs.flat_grad
    gen = torch.Generator().manual_seed(0)
    for _ in range(4):
        g = torch.randn(ours.flat.shape, generator=gen)
        ours.flat_grad.copy_(g)
        if kernels.library() is not None:
            kernels._view(ours).touched.fill_(1)
        adam.step(1e-3, 0.5, [ours])
        theirs.flat_grad.copy_(g)
        theirs.clip_grads(0.5)
        reference.step()
    torch.testing.assert_close(ours.flat, theirs.flat, atol=1e-6, rtol=1e-5)
