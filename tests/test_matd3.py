"""matd3.py and mh_matd3.py on hand-made tensors: the twin-critic min target, target policy smoothing within its clip,
the delayed actor (and expected-action policy) updates, and MH-MATD3 with beta = 0 == MATD3."""

import copy
from types import SimpleNamespace

import torch
import torch.nn.functional as F
from helpers import batch, fake_envs

import matd3
import mh_matd3


def td3_args(**overrides):
    args = dict(gamma=0.9, tau=0.01, global_reward=False, policy_noise=0.2, noise_clip=0.5, max_grad_norm=None)
    args |= dict(eta=0.05, beta=2.0, no_selectivity=False, no_marl=False, alpha_from_grad=False)
    return SimpleNamespace(**{**args, **overrides})


def matd3_setup(envs, seed=0):
    torch.manual_seed(seed)
    actor, qf1, qf2 = matd3.Actor(envs), matd3.QNetwork(envs), matd3.QNetwork(envs)
    a_opt = torch.optim.Adam(actor.parameters(), lr=1e-3)
    q_opt = torch.optim.Adam(list(qf1.parameters()) + list(qf2.parameters()), lr=1e-3)
    return [actor, qf1, qf2, copy.deepcopy(actor), copy.deepcopy(qf1), copy.deepcopy(qf2), a_opt, q_opt]


def matd3_update(data, s, args, update_actor):
    actor, qf1, qf2, target_actor, qf1_target, qf2_target, a_opt, q_opt = s
    return matd3.update(data, actor, qf1, qf2, target_actor, qf1_target, qf2_target, a_opt, q_opt, args, update_actor)


def mh_setup(envs, seed=0):
    torch.manual_seed(seed)
    actor, qf1, qf2 = mh_matd3.Actor(envs), mh_matd3.QNetwork(envs), mh_matd3.QNetwork(envs)
    expected_actor = mh_matd3.ExpectedActor(envs)
    a_opt = torch.optim.Adam(actor.parameters(), lr=1e-3)
    q_opt = torch.optim.Adam(list(qf1.parameters()) + list(qf2.parameters()), lr=1e-3)
    e_opt = torch.optim.Adam(expected_actor.parameters(), lr=1e-3)
    targets = [copy.deepcopy(actor), copy.deepcopy(qf1), copy.deepcopy(qf2)]
    return [actor, qf1, qf2, expected_actor, *targets, a_opt, q_opt, e_opt]


def mh_update(data, s, args, update_actor):
    return mh_matd3.update(data, *s, args, update_actor)


def test_twin_critic_target_is_the_min_of_both():
    envs = fake_envs()
    data = batch()
    s = matd3_setup(envs)
    actor, qf1, qf2, target_actor, qf1_target, qf2_target = s[:6]
    args = td3_args(policy_noise=0.0)  # no smoothing: the target actions are exactly pi'(o')
    with torch.no_grad():
        next_joint = (matd3.joint(data.next_observations), matd3.joint(target_actor(data.next_observations)))
        target = torch.min(qf1_target(*next_joint), qf2_target(*next_joint))
        y = data.rewards + 0.9 * (1 - data.terminations) * target
        joint = (matd3.joint(data.observations), matd3.joint(data.actions))
        expected1, expected2 = (
            F.mse_loss(qf1(*joint), y, reduction="none").mean(1),
            F.mse_loss(qf2(*joint), y, reduction="none").mean(1),
        )
        assert not torch.equal(qf1_target(*next_joint), qf2_target(*next_joint))
    logs = matd3_update(data, s, args, update_actor=False)
    torch.testing.assert_close(logs["losses/qf1_loss"], expected1)
    torch.testing.assert_close(logs["losses/qf2_loss"], expected2)


def test_smoothing_noise_stays_within_its_clip_and_the_action_bounds(monkeypatch):
    envs = fake_envs()
    data = batch(b=4000)
    s = matd3_setup(envs)
    seen = {}
    original = s[4].forward

    def spy(x, a):
        seen["next_actions"] = a.detach().clone()
        return original(x, a)

    monkeypatch.setattr(s[4], "forward", spy)
    args = td3_args(policy_noise=10.0, noise_clip=0.3)  # huge noise: everything is clipped
    matd3_update(data, s, args, update_actor=False)
    with torch.no_grad():
        pi_target = s[3](data.next_observations)  # (n, B, act)
    next_actions = seen["next_actions"][0].reshape(4000, 3, 2).transpose(0, 1)
    deviation = next_actions - pi_target
    assert deviation.abs().max() <= 0.3 + 1e-6  # |clipped noise| * action_scale (= 1)
    assert next_actions.abs().max() <= 1.0
    assert (deviation.abs() > 0.29).float().mean() > 0.5  # the clip is hit, not a lucky draw


def test_mh_matd3_with_beta_zero_is_matd3():
    envs = fake_envs()
    data = batch()
    mh, base = mh_setup(envs), matd3_setup(envs)
    for k in range(4):
        torch.manual_seed(k)
        mh_update(data, mh, td3_args(beta=0.0), update_actor=k % 2 == 0)
        torch.manual_seed(k)
        matd3_update(data, base, td3_args(), update_actor=k % 2 == 0)
    for m, b in zip(mh[:3] + mh[4:7], base[:6]):
        for p, q in zip(m.parameters(), b.parameters()):
            torch.testing.assert_close(p, q)


def test_mh_matd3_gate_and_alpha_use_q1():
    envs = fake_envs()
    data = batch(b=64)
    s = mh_setup(envs)
    actor, qf1, qf2, expected_actor = s[:4]
    with torch.no_grad():
        for p in qf2.parameters():  # make Q^2 disagree with Q^1, so that a gate built from Q^2 shows
            p.add_(torch.randn_like(p))
        joint_obs = mh_matd3.joint(data.observations)
        expected_for_me = mh_matd3.expected_of(expected_actor(joint_obs))  # (n, n - 1, B, act_dim)
        pi = actor(data.observations)

        def gate_and_q_own(qf):
            q_own = qf(joint_obs, mh_matd3.joint_with_own(data.actions, pi))
            q_expected = torch.stack(
                [qf(joint_obs, mh_matd3.joint_with_own(data.actions, expected_for_me[:, k])) for k in range(2)], 1
            )  # (n, n - 1, B)
            return (q_expected + 0.05 - q_own[:, None] > 0).float().mean(dim=(1, 2)), q_own

        gate1, q1 = gate_and_q_own(qf1)
        gate2, _ = gate_and_q_own(qf2)
    assert not torch.equal(gate1, gate2)
    logs = mh_update(data, s, td3_args(beta=1.5), update_actor=True)
    torch.testing.assert_close(logs["mh/alpha"], 1.5 * q1.abs().mean(1))
    torch.testing.assert_close(logs["mh/gate_open_fraction"], gate1)


def test_mh_matd3_alpha_from_grad_uses_q1():
    """--alpha-from-grad (ours): alpha_i = beta * mean_b ||dQ^1_i/da_i|| at pi_i, with a Q^2 made to disagree."""
    envs = fake_envs()
    data = batch(b=32)
    s = mh_setup(envs)
    actor, qf1, qf2 = s[:3]
    with torch.no_grad():
        for p in qf2.parameters():
            p.add_(torch.randn_like(p))

    def alpha_of(qf):
        pi = actor(data.observations).detach().requires_grad_(True)
        q_own = qf(mh_matd3.joint(data.observations), mh_matd3.joint_with_own(data.actions, pi))
        (grad,) = torch.autograd.grad(q_own.sum(), pi)  # sample b of agent i only reaches Q_i(b)
        return 1.5 * grad.norm(dim=-1).mean(1)

    alpha1, alpha2 = alpha_of(qf1), alpha_of(qf2)
    assert not torch.allclose(alpha1, alpha2)
    logs = mh_update(data, s, td3_args(beta=1.5, alpha_from_grad=True), update_actor=True)
    torch.testing.assert_close(logs["mh/alpha"], alpha1)
