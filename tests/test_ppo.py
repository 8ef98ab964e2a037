import numpy as np
import pytest
import torch

from ahtbench import nets
from ahtbench.overcooked import engine
from ahtbench.overcooked.layouts import LAYOUTS
from ahtbench.overcooked.observe import cell_codes, observation_shape, observe
from ahtbench.train.ppo import PartnerPool, PopulationNet, PPOConfig, train

TINY = PPOConfig(env_steps=2 * 8 * 32, games=8, rollout_steps=32, epochs=2, minibatches=2)


def late_state(name: str, n: int = 6, steps: int = 370) -> engine.State:
    """Games with items on counters, cooking pots and the urgency layer on."""
    rng = np.random.default_rng(0)
    s = engine.reset(LAYOUTS[name], n, 0)
    for _ in range(steps):
        s, *_ = engine.step(s, rng.integers(0, 6, (n, 2)))
    return s


@pytest.mark.parametrize("name", LAYOUTS)
def test_population_net_computes_each_members_actor_critic_on_the_observation(name):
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


def test_population_net_gradients_equal_the_dense_networks():
    layout = LAYOUTS["cramped_room"]
    pop = PopulationNet(
        nets.PolicyConfig(observation_shape(layout)), [3], engine.rules(layout).initial_cells
    )
    dense = pop.member(0)
    s = late_state("cramped_room")
    logits, values = pop(torch.from_numpy(cell_codes(s)[0])[None])
    (logits.square().sum() + values.sum()).backward()
    dl, dv = dense(observe(s)[0])
    (dl.square().sum() + dv.sum()).backward()
    torch.testing.assert_close(
        pop.w_in.grad[0, :, :64], dense.actor[0].weight.grad.T, atol=1e-5, rtol=1e-4
    )
    torch.testing.assert_close(
        pop.w_in.grad[0, :, 64:], dense.critic[0].weight.grad.T, atol=1e-5, rtol=1e-4
    )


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
