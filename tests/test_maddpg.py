"""maddpg.py's pieces on hand-made tensors: the stacked layers, the critics' joint inputs, the critic target (eq. 2)
with termination vs truncation, the actor loss (eq. 3) and the global reward."""

import copy
from types import SimpleNamespace

import torch
import torch.nn.functional as F
from helpers import batch, fake_envs

import maddpg


def networks(envs, seed=0):
    torch.manual_seed(seed)
    actor, qf1 = maddpg.Actor(envs), maddpg.QNetwork(envs)
    return actor, qf1, copy.deepcopy(actor), copy.deepcopy(qf1)


def test_stacked_linear_is_n_independent_linears():
    layer = maddpg.StackedLinear(3, 4, 2)
    x = torch.randn(3, 5, 4)
    for i in range(3):
        torch.testing.assert_close(layer(x)[i], x[i] @ layer.weight[i] + layer.bias[i])


def test_joint_inputs():
    x = torch.arange(3 * 2 * 1, dtype=torch.float32).reshape(3, 2, 1)  # agent k, sample b -> 2k + b
    own = -x - 100
    j = maddpg.joint(x)
    assert j.shape == (3, 2, 3)
    torch.testing.assert_close(j[1, 1], torch.tensor([1.0, 3.0, 5.0]))  # every critic sees all agents in order
    jo = maddpg.joint_with_own(x, own)
    torch.testing.assert_close(jo[0, 1], torch.tensor([-101.0, 3.0, 5.0]))  # critic 0: slot 0 is its own
    torch.testing.assert_close(jo[2, 0], torch.tensor([0.0, 2.0, -104.0]))  # critic 2: slot 2 is its own


def test_actor_action_bounds():
    envs = fake_envs(n=2)
    envs.action_low[:] = 0.0
    envs.action_high[:] = [[1.0, 1.0], [4.0, 4.0]]
    actor = maddpg.Actor(envs)
    out = actor(torch.randn(2, 100, 5) * 50)
    assert out[0].min() >= 0 and out[0].max() <= 1 and out[1].max() <= 4 and out[1].max() > 2


def test_update_critic_loss_and_target_by_hand():
    envs = fake_envs()
    data = batch()
    actor, qf1, target_actor, qf1_target = networks(envs)
    args = SimpleNamespace(gamma=0.9, tau=0.01, global_reward=False)
    with torch.no_grad():
        next_a = [target_actor(data["next_observations"])[i] for i in range(3)]
        joint_next = torch.cat(list(data["next_observations"]) + next_a, -1)
        expected = []
        for i in range(3):
            q_next = qf1_target(joint_next.expand(3, -1, -1), torch.zeros(3, 7, 0))[i]
            y = data["rewards"][i] + 0.9 * (1 - data["terminations"][i]) * q_next  # terminated: y = r; truncated: bootstrap
            q = qf1(
                torch.cat(list(data["observations"]), -1).expand(3, -1, -1),
                torch.cat(list(data["actions"]), -1).expand(3, -1, -1),
            )[i]
            expected.append(F.mse_loss(q, y))
        pi = actor(data["observations"])
        actor_expected = []
        for i in range(3):
            acts = list(data["actions"])
            acts[i] = pi[i]
            actor_expected.append(
                -qf1(torch.cat(list(data["observations"]), -1).expand(3, -1, -1), torch.cat(acts, -1).expand(3, -1, -1))[
                    i
                ].mean()
            )
    a_opt = torch.optim.Adam(actor.parameters(), lr=1e-3)
    q_opt = torch.optim.Adam(qf1.parameters(), lr=1e-3)
    logs = maddpg.update(data, actor, qf1, target_actor, qf1_target, a_opt, q_opt, args)
    torch.testing.assert_close(logs["losses/actor_loss"], torch.stack(actor_expected))
    # the critic is evaluated after the actor step, which does not change it
    torch.testing.assert_close(logs["losses/qf_loss"], torch.stack(expected))


def test_global_reward_trains_every_critic_on_the_sum():
    envs = fake_envs()
    data = batch()
    summed = dict(data, rewards=data["rewards"].sum(0, keepdim=True).expand(3, -1).clone())
    logs = []
    for d, global_reward in ((data, True), (summed, False)):
        actor, qf1, target_actor, qf1_target = networks(envs)
        a_opt = torch.optim.Adam(actor.parameters(), lr=1e-3)
        q_opt = torch.optim.Adam(qf1.parameters(), lr=1e-3)
        args = SimpleNamespace(gamma=0.9, tau=0.01, global_reward=global_reward)
        logs.append(maddpg.update(d, actor, qf1, target_actor, qf1_target, a_opt, q_opt, args))
    torch.testing.assert_close(logs[0]["losses/qf_loss"], logs[1]["losses/qf_loss"])


def test_actor_gradient_reaches_only_its_own_actor():
    envs = fake_envs()
    data = batch()
    actor, qf1, _, _ = networks(envs)
    pi = actor(data["observations"])
    loss = -qf1(maddpg.joint(data["observations"]), maddpg.joint_with_own(data["actions"], pi)).mean(1)
    loss[1].backward()
    grad = actor.fc1.weight.grad
    assert grad[1].abs().sum() > 0 and grad[0].abs().sum() == 0 and grad[2].abs().sum() == 0


def test_soft_target_update():
    envs = fake_envs()
    data = batch()
    actor, qf1, target_actor, qf1_target = networks(envs)
    before = qf1_target.fc1.weight.clone()
    args = SimpleNamespace(gamma=0.9, tau=0.25, global_reward=False)
    maddpg.update(
        data,
        actor,
        qf1,
        target_actor,
        qf1_target,
        torch.optim.Adam(actor.parameters()),
        torch.optim.Adam(qf1.parameters()),
        args,
    )
    torch.testing.assert_close(qf1_target.fc1.weight, 0.75 * before + 0.25 * qf1.fc1.weight)
