"""de_maddpg.py and de_matd3.py on hand-made tensors: the global critic learns the summed reward (one network for all
agents) until every agent has terminated, the local critics see only their own agent, the local critics' twin-min
target on their own terminations, the actor's gradient is the sum of both critics' gradients through its own action,
and every smoothed target action stays within its clip. Every target network is moved away from its online copy
first, so that a target mixed up with its online network fails."""

import pytest
import torch
import torch.nn.functional as F
from helpers import Learner, batch, fake_envs, mixed_terminations
from test_maddpg import base_args

import de_maddpg
import de_matd3

MODULES = [de_maddpg, de_matd3]


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__)
def test_the_global_critic_learns_the_summed_reward_once_for_all_agents(module):
    envs = fake_envs()
    data = mixed_terminations(batch())
    learner = Learner(module, envs)
    learner.perturb_targets()
    twin = module is de_matd3
    with torch.no_grad():
        joint_next_obs = torch.cat(list(data.next_observations), -1)[None]  # (1, B, n * obs_dim)
        joint_next_actions = torch.cat(list(learner["target_actor"](data.next_observations)), -1)[None]
        q_next = learner["qf1_target"](joint_next_obs, joint_next_actions)
        if twin:
            q_next = torch.min(q_next, learner["qf2_target"](joint_next_obs, joint_next_actions))
        team_terminated = data.terminations.amin(0)  # the team's episode ends when every agent's has
        assert (team_terminated < data.terminations[0]).any()  # agent 0 alone terminated on some samples
        y = data.rewards.sum(0) + 0.9 * (1 - team_terminated) * q_next[0]  # r_g = sum_j r_j
        joint_obs, joint_actions = torch.cat(list(data.observations), -1)[None], torch.cat(list(data.actions), -1)[None]
        expected = F.mse_loss(learner["qf1"](joint_obs, joint_actions)[0], y)
    assert sum(p.numel() for p in learner["qf1"].parameters()) == sum(
        p.numel() for p in de_maddpg.QNetwork(fake_envs(n=1, obs_dim=15, act_dim=6)).parameters()
    )  # one network with the joint input, not one per agent
    logs = learner.update(data, base_args(policy_noise=0.0), update_actor=False)
    assert logs["losses/qf1_loss"].shape == (1,)
    torch.testing.assert_close(logs["losses/qf1_loss"][0], expected)
    # the same team reward however it is split among the agents
    shuffled = data._replace(rewards=data.rewards[[2, 0, 1]])
    again = Learner(module, envs)
    again.perturb_targets()
    again = again.update(shuffled, base_args(policy_noise=0.0), update_actor=False)
    torch.testing.assert_close(again["losses/qf1_loss"], logs["losses/qf1_loss"])


def test_the_global_critic_scores_every_agents_input_with_one_network():
    envs = fake_envs()
    qf = de_maddpg.GlobalQNetwork(envs)
    x, a = torch.randn(3, 5, 15), torch.randn(3, 5, 6)
    out = qf(x, a)
    for k in range(3):
        torch.testing.assert_close(out[k], qf(x[k : k + 1], a[k : k + 1])[0])


def test_a_local_critic_sees_only_its_own_agent():
    envs = fake_envs()
    qf = de_maddpg.LocalQNetwork(envs)
    obs, actions = torch.randn(3, 5, 5), torch.rand(3, 5, 2) * 2 - 1
    out = qf(obs, actions)
    obs2, actions2 = obs.clone(), actions.clone()
    obs2[[0, 2]] += 10.0
    actions2[[0, 2]] = -actions2[[0, 2]]
    out2 = qf(obs2, actions2)
    torch.testing.assert_close(out2[1], out[1])  # agent 1's critic ignores agents 0 and 2
    assert not torch.allclose(out2[0], out[0])
    out2[1].sum().backward()
    grad = qf.fc1.weight.grad
    assert grad[1].abs().sum() > 0 and grad[0].abs().sum() == 0 and grad[2].abs().sum() == 0


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__)
def test_the_local_critics_learn_own_rewards_with_the_twin_min_target(module):
    envs = fake_envs()
    data = mixed_terminations(batch())
    learner = Learner(module, envs)
    learner.perturb_targets(scale=0.5)  # the twin targets disagree (so the min matters) and differ from the critics
    with torch.no_grad():
        next_pi = learner["target_actor"](data.next_observations)  # no smoothing noise: exactly pi'_i(o'_i)
        q1 = learner["qf1_local_target"](data.next_observations, next_pi)
        q2 = learner["qf2_local_target"](data.next_observations, next_pi)
        assert (q1 < q2).any() and (q2 < q1).any()
        y = data.rewards + 0.9 * (1 - data.terminations) * torch.min(q1, q2)  # (n, B): each agent's own reward and end
        expected1 = F.mse_loss(learner["qf1_local"](data.observations, data.actions), y, reduction="none").mean(1)
        expected2 = F.mse_loss(learner["qf2_local"](data.observations, data.actions), y, reduction="none").mean(1)
    logs = learner.update(data, base_args(policy_noise=0.0), update_actor=False)
    torch.testing.assert_close(logs["de/qf1_local_loss"], expected1)
    torch.testing.assert_close(logs["de/qf2_local_loss"], expected2)


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__)
def test_the_actor_gradient_is_the_sum_of_both_critics_gradients(module):
    envs = fake_envs()
    data = batch()
    learner = Learner(module, envs)
    actor = learner["actor"]

    def actor_grads(loss):
        return torch.autograd.grad(loss, list(actor.parameters()), retain_graph=True)

    pi = actor(data.observations)
    global_loss = -learner["qf1"](module.joint(data.observations), module.joint_with_own(data.actions, pi)).mean(1).sum()
    local_loss = -learner["qf1_local"](data.observations, pi).mean(1).sum()
    by_global, by_local = actor_grads(global_loss), actor_grads(local_loss)
    seen = {}
    learner["actor_optimizer"].step = lambda: seen.update(grads=[p.grad.clone() for p in actor.parameters()])
    learner.update(data, base_args(), update_actor=True)
    for g, g_global, g_local in zip(seen["grads"], by_global, by_local):
        torch.testing.assert_close(g, g_global + g_local)
    assert not torch.allclose(by_global[0], by_local[0])  # both terms contribute


@pytest.mark.parametrize(
    "module, target", [(de_maddpg, "qf1_local_target"), (de_matd3, "qf1_local_target"), (de_matd3, "qf1_target")]
)
def test_smoothed_target_actions_stay_within_the_clip_and_the_action_bounds(module, target, monkeypatch):
    envs = fake_envs()
    data = batch(b=4000)
    learner = Learner(module, envs)
    seen = {}
    forward = learner[target].forward

    def spy(x, a):
        seen["next_actions"] = a.detach().clone()
        return forward(x, a)

    monkeypatch.setattr(learner[target], "forward", spy)
    learner.update(data, base_args(policy_noise=10.0, noise_clip=0.3), update_actor=False)  # huge noise: all clipped
    with torch.no_grad():
        pi_target = learner["target_actor"](data.next_observations)  # (n, B, act_dim)
        if target == "qf1_target":  # the global critic: one joint action of every agent's smoothed target action
            pi_target = module.joint(pi_target)[:1]
    deviation = seen["next_actions"] - pi_target
    assert deviation.abs().max() <= 0.3 + 1e-6  # |clipped noise| * action_scale (= 1)
    assert seen["next_actions"].abs().max() <= 1.0
    assert (deviation.abs() > 0.29).float().mean() > 0.5  # the clip is hit: the noise is there, not a lucky draw


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__)
def test_the_global_critics_shared_observation_path_is_the_materialised_one(module):
    """The actors' pass feeds the global critic n views of one joint observation (joint()'s expand, stride 0), whose
    wide part first_layer computes once: the same values and the same gradients for the actors as with the n copies
    materialised (which takes the plain path)."""
    n = 8
    qf = module.GlobalQNetwork(fake_envs(n, 32, 2)).requires_grad_(False)
    x = module.joint(torch.randn(n, 64, 32))
    assert x.stride(0) == 0
    pi = torch.randn(n, 64, 2, requires_grad=True)
    others = torch.randn(n, 64, 2)
    shared = qf(x, module.joint_with_own(others, pi))
    copied = qf(x.contiguous(), module.joint_with_own(others, pi))
    assert torch.equal(shared, copied)
    assert torch.equal(*(torch.autograd.grad(q.sum(), pi)[0] for q in (shared, copied)))
