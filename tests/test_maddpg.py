"""maddpg.py's pieces on hand-made tensors: the stacked layers, the critics' joint inputs, the critic target (eq. 2)
with termination vs truncation, the actor loss (eq. 3) and the global reward."""

import copy
from types import SimpleNamespace

import pytest
import torch
import torch.nn.functional as F
from helpers import MODULES, Learner, batch, fake_envs

import maddpg


def networks(envs, seed=0):
    torch.manual_seed(seed)
    actor, qf1 = maddpg.Actor(envs), maddpg.QNetwork(envs)
    return actor, qf1, copy.deepcopy(actor), copy.deepcopy(qf1)


def base_args(**overrides):
    """Every script's update() arguments (the variants' extra knobs at their defaults)."""
    args = dict(gamma=0.9, tau=0.01, global_reward=False, policy_noise=0.2, noise_clip=0.5, max_grad_norm=None)
    args |= dict(eta=0.05, beta=2.0, no_selectivity=False, no_marl=False, alpha_from_grad=False)
    args |= dict(seac_lambda=1.0)
    return SimpleNamespace(**{**args, **overrides})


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
    envs.action_low[:] = [[0.0, 0.0], [-3.0, -3.0]]
    envs.action_high[:] = [[1.0, 1.0], [4.0, 4.0]]
    actor = maddpg.Actor(envs)
    out = actor(torch.randn(2, 1000, 5) * 50)  # large inputs saturate the tanh at both ends
    for agent, (low, high) in enumerate(((0.0, 1.0), (-3.0, 4.0))):
        assert out[agent].min() >= low and out[agent].max() <= high
        assert out[agent].min() < low + 0.01 * (high - low) and out[agent].max() > high - 0.01 * (high - low)


def test_update_critic_loss_and_target_by_hand():
    envs = fake_envs()
    data = batch()
    actor, qf1, target_actor, qf1_target = networks(envs)
    args = SimpleNamespace(gamma=0.9, tau=0.01, global_reward=False, max_grad_norm=None)
    with torch.no_grad():
        next_a = [target_actor(data.next_observations)[i] for i in range(3)]
        joint_next = torch.cat(list(data.next_observations) + next_a, -1)
        expected = []
        for i in range(3):
            q_next = qf1_target(joint_next.expand(3, -1, -1), torch.zeros(3, 7, 0))[i]
            y = data.rewards[i] + 0.9 * (1 - data.terminations[i]) * q_next  # terminated: y = r; truncated: bootstrap
            q = qf1(
                torch.cat(list(data.observations), -1).expand(3, -1, -1),
                torch.cat(list(data.actions), -1).expand(3, -1, -1),
            )[i]
            expected.append(F.mse_loss(q, y))
        pi = actor(data.observations)
        actor_expected = []
        for i in range(3):
            acts = list(data.actions)
            acts[i] = pi[i]
            actor_expected.append(
                -qf1(torch.cat(list(data.observations), -1).expand(3, -1, -1), torch.cat(acts, -1).expand(3, -1, -1))[i].mean()
            )
    a_opt = torch.optim.Adam(actor.parameters(), lr=1e-3)
    q_opt = torch.optim.Adam(qf1.parameters(), lr=1e-3)
    logs = maddpg.update(data, actor, qf1, target_actor, qf1_target, a_opt, q_opt, args, True)
    torch.testing.assert_close(logs["losses/actor_loss"], torch.stack(actor_expected))
    # the critic is evaluated after the actor step, which does not change it
    torch.testing.assert_close(logs["losses/qf1_loss"], torch.stack(expected))


def test_global_reward_trains_every_critic_on_the_sum():
    envs = fake_envs()
    data = batch()
    summed = data._replace(rewards=data.rewards.sum(0, keepdim=True).expand(3, -1).clone())
    logs = []
    for d, global_reward in ((data, True), (summed, False)):
        actor, qf1, target_actor, qf1_target = networks(envs)
        a_opt = torch.optim.Adam(actor.parameters(), lr=1e-3)
        q_opt = torch.optim.Adam(qf1.parameters(), lr=1e-3)
        args = SimpleNamespace(gamma=0.9, tau=0.01, global_reward=global_reward, max_grad_norm=None)
        logs.append(maddpg.update(d, actor, qf1, target_actor, qf1_target, a_opt, q_opt, args, True))
    torch.testing.assert_close(logs[0]["losses/qf1_loss"], logs[1]["losses/qf1_loss"])


def test_actor_gradient_reaches_only_its_own_actor():
    envs = fake_envs()
    data = batch()
    actor, qf1, _, _ = networks(envs)
    pi = actor(data.observations)
    loss = -qf1(maddpg.joint(data.observations), maddpg.joint_with_own(data.actions, pi)).mean(1)
    loss[1].backward()
    grad = actor.fc1.weight.grad
    assert grad[1].abs().sum() > 0 and grad[0].abs().sum() == 0 and grad[2].abs().sum() == 0


@pytest.mark.parametrize("module", MODULES)
def test_soft_target_update(module):
    """Every tensor of every target network moves to (1 - tau) target + tau online, with the online network after
    this update's steps."""
    learner = Learner(__import__(module), fake_envs())
    nets = learner.networks()
    targets = {name: net for name, net in nets.items() if name.startswith("target_") or name.endswith("_target")}
    assert targets and "target_actor" in targets and "qf1_target" in targets
    for net in targets.values():  # targets unlike their online networks, so that a missed tensor shows
        for p in net.parameters():
            p.data.add_(torch.randn_like(p))
    before = {name: copy.deepcopy(net) for name, net in targets.items()}
    learner.update(batch(), base_args(tau=0.25), update_actor=True)
    for name, net in targets.items():
        online = nets[name.removeprefix("target_").removesuffix("_target")]
        for (tensor, p_after), p_before, p_online in zip(
            net.named_parameters(), before[name].parameters(), online.parameters()
        ):
            torch.testing.assert_close(p_after, 0.75 * p_before + 0.25 * p_online, msg=f"{name}.{tensor}")


@pytest.mark.parametrize("module", MODULES)
def test_actor_and_targets_move_only_on_policy_steps(module):
    """update_actor=False moves the critics only; update_actor=True then moves every network."""
    learner = Learner(__import__(module), fake_envs())
    nets = learner.networks()
    critics = {name for name in nets if name.startswith("qf") and not name.endswith("_target")}
    snapshot = {name: copy.deepcopy(net) for name, net in nets.items()}
    logs = learner.update(batch(), base_args(), update_actor=False)
    assert "losses/actor_loss" not in logs

    def moved(name):
        return not all(torch.equal(p, q) for p, q in zip(snapshot[name].parameters(), nets[name].parameters()))

    assert {name for name in nets if moved(name)} == critics
    snapshot = {name: copy.deepcopy(net) for name, net in nets.items()}
    logs = learner.update(batch(), base_args(), update_actor=True)
    assert "losses/actor_loss" in logs
    assert {name for name in nets if moved(name)} == set(nets)


@pytest.mark.parametrize("module", MODULES)
def test_critic_is_one_mlp_on_the_joint_input(module):
    """QNetwork computes fc1 on [x, a] in two parts (for speed): it is the MLP on the concatenated input, per agent,
    wherever the input is split between x and a."""
    module = __import__(module)
    envs = fake_envs()
    torch.manual_seed(0)
    qf = module.QNetwork(envs)
    x, a = torch.randn(3, 7, 15), torch.randn(3, 7, 6)
    full = torch.cat([x, a], -1)
    with torch.no_grad():
        for i in range(3):
            h = F.relu(full[i] @ qf.fc1.weight[i] + qf.fc1.bias[i])
            h = F.relu(h @ qf.fc2.weight[i] + qf.fc2.bias[i])
            torch.testing.assert_close(qf(x, a)[i], (h @ qf.fc3.weight[i] + qf.fc3.bias[i]).squeeze(-1))
        for split in (0, 4, 21):
            torch.testing.assert_close(qf(full[..., :split], full[..., split:]), qf(x, a))


@pytest.mark.parametrize("module", MODULES)
def test_critic_weight_gradients_are_computed_once_per_update(module):
    """The actors' (and MH's mu's) passes through the critics compute no gradient for the critics' weights, only the
    critic step does (one backward pass); the critics are trainable again after the update."""
    learner = Learner(__import__(module), fake_envs())
    critics = {name: net for name, net in learner.networks().items() if name.startswith("qf") and not name.endswith("_target")}
    calls = {name: 0 for name in critics}
    for name, net in critics.items():
        for p in net.parameters():
            p.register_hook(lambda grad, name=name: calls.__setitem__(name, calls[name] + 1))
    learner.update(batch(), base_args(), update_actor=True)
    assert calls == {name: len(list(net.parameters())) for name, net in critics.items()}
    assert all(p.requires_grad for net in critics.values() for p in net.parameters())
