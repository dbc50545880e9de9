"""mh_maddpg.py's equations on hand-made tensors: the gate and help loss (eq. 5), where gradients flow, the
expected-action loss (eq. 4), alpha (eq. 7), the ablations, and beta = 0 == MADDPG."""

import copy
from types import SimpleNamespace

import pytest
import torch
import tyro
from helpers import Learner, batch, fake_envs

import maddpg
import mh_maddpg


def mh_args(**overrides):
    args = dict(
        gamma=0.9,
        tau=0.01,
        global_reward=False,
        eta=0.05,
        beta=2.0,
        no_selectivity=False,
        no_marl=False,
        alpha_from_grad=False,
        max_grad_norm=None,
    )
    return SimpleNamespace(**{**args, **overrides})


def mh_setup(envs, seed=0):
    torch.manual_seed(seed)
    actor, qf1 = mh_maddpg.Actor(envs), mh_maddpg.QNetwork(envs)
    expected_actor = mh_maddpg.ExpectedActor(envs)
    opts = [torch.optim.Adam(m.parameters(), lr=1e-3) for m in (actor, qf1, expected_actor)]
    return actor, qf1, expected_actor, copy.deepcopy(actor), copy.deepcopy(qf1), opts


def mh_update(data, setup, args):
    actor, qf1, expected_actor, target_actor, qf1_target, (a_opt, q_opt, e_opt) = setup
    return mh_maddpg.update(data, actor, qf1, expected_actor, target_actor, qf1_target, a_opt, q_opt, e_opt, args, True)


# Indexing ------------------------------------------------------------------------------------------------------------


def test_expected_of_routes_mu_j_of_i():
    n, b, d = 3, 1, 1
    # mu_j's output slot k is its expectation of agent others(j)[k]; encode (j, target agent) as 10 j + target
    expected = torch.tensor([[[[1.0], [2.0]]], [[[10.0], [12.0]]], [[[20.0], [21.0]]]])  # (n_j, B, n - 1, d)
    out = mh_maddpg.expected_of(expected)  # (n_i, n - 1, B, d)
    assert out.shape == (n, n - 1, b, d)
    torch.testing.assert_close(out[0].flatten(), torch.tensor([10.0, 20.0]))  # what agents 1 and 2 expect of agent 0
    torch.testing.assert_close(out[1].flatten(), torch.tensor([1.0, 21.0]))
    torch.testing.assert_close(out[2].flatten(), torch.tensor([2.0, 12.0]))


def test_joint_with_expected_puts_own_action_in_own_slot():
    pi = torch.tensor([[[100.0]], [[101.0]], [[102.0]]])  # (n, B, d)
    expected = torch.tensor([[[[1.0], [2.0]]], [[[10.0], [12.0]]], [[[20.0], [21.0]]]])
    out = mh_maddpg.joint_with_expected(pi, expected)  # (n, B, n * d)
    torch.testing.assert_close(out[0, 0], torch.tensor([100.0, 1.0, 2.0]))
    torch.testing.assert_close(out[1, 0], torch.tensor([10.0, 101.0, 12.0]))
    torch.testing.assert_close(out[2, 0], torch.tensor([20.0, 21.0, 102.0]))


@pytest.mark.parametrize("module", ["mh_maddpg", "mh_matd3"])
def test_q_of_proposals_is_the_critic_on_each_proposal_in_agent_i_s_slot(module):
    module = __import__(module)
    n, b, k = 4, 6, 3
    envs = fake_envs(n=n)
    data = batch(n=n, b=b)
    qf = module.QNetwork(envs)
    proposals = torch.rand(n, k, b, envs.act_dim) * 2 - 1
    joint_obs = module.joint(data.observations)
    by_hand = torch.stack([qf(joint_obs, module.joint_with_own(data.actions, proposals[:, p])) for p in range(k)], 1)
    q = module.q_of_proposals(qf, data.observations, data.actions, proposals)
    assert q.shape == (n, k, b)
    torch.testing.assert_close(q, by_hand)
    # the proposal sits in agent i's own slot: critic i sees a change of the proposal for agent i and no other
    moved = proposals.clone()
    moved[2] += 0.5
    changed = (module.q_of_proposals(qf, data.observations, data.actions, moved) - q).abs().amax(dim=(1, 2))
    assert changed[2] > 1e-4 and torch.all(changed[[0, 1, 3]] == 0)


# Eq. 5 ---------------------------------------------------------------------------------------------------------------


def test_gate_opens_exactly_when_expected_plus_eta_beats_own():
    q_own = torch.tensor([[1.0, 1.0, 1.0, 1.0]])  # (n = 2 agents -> use agent 0 only), B = 4
    q_expected = torch.tensor([[[0.90, 0.96, 1.00, 0.94]]])  # (1, n - 1, B)
    pi = torch.zeros(1, 4, 2)
    expected_for_me = torch.tensor([[[[3.0, 4.0]] * 4]])  # distance 5 everywhere
    loss, gate, distance = mh_maddpg.help_loss(pi, expected_for_me, q_own, q_expected, eta=0.05)
    torch.testing.assert_close(gate, torch.tensor([[[0.0, 1.0, 1.0, 0.0]]]))  # 0.96 + 0.05 > 1; 0.94 + 0.05 < 1
    torch.testing.assert_close(distance, torch.full((1, 1, 4), 5.0))
    torch.testing.assert_close(loss, torch.tensor([5.0 * 2 / 4]))
    _, gate, _ = mh_maddpg.help_loss(pi, expected_for_me, q_own, q_expected, eta=0.05, selective=False)
    assert torch.all(gate == 1)


def test_help_loss_averages_over_the_other_agents_with_an_unsquared_norm():
    pi = torch.tensor([[[0.0, 0.0]], [[1.0, 1.0]], [[0.0, 0.0]]], requires_grad=True)  # (n = 3, B = 1, 2)
    expected_for_me = torch.tensor([[[[3.0, 4.0]], [[0.0, 1.0]]], [[[1.0, 1.0]], [[1.0, 1.0]]], [[[6.0, 8.0]], [[0.0, 0.0]]]])
    q_own = torch.zeros(3, 1)
    q_expected = torch.tensor([[[1.0], [1.0]], [[1.0], [1.0]], [[1.0], [-1.0]]])  # agent 2's second gate is shut
    loss, _, _ = mh_maddpg.help_loss(pi, expected_for_me, q_own, q_expected, eta=0.0)
    torch.testing.assert_close(loss.detach(), torch.tensor([(5.0 + 1.0) / 2, 0.0, 10.0 / 2]))
    loss[0].backward()
    torch.testing.assert_close(pi.grad[0, 0], -(torch.tensor([3.0, 4.0]) / 5 + torch.tensor([0.0, 1.0])) / 2)


def test_no_gradient_reaches_mu_or_the_critic_through_the_help_loss():
    envs = fake_envs()
    data = batch()
    actor, qf1, expected_actor, _, _, _ = mh_setup(envs)
    expected_for_me = mh_maddpg.expected_of(expected_actor(mh_maddpg.joint(data.observations)))  # with graph
    pi = actor(data.observations)
    q_own = qf1(mh_maddpg.joint(data.observations), mh_maddpg.joint_with_own(data.actions, pi))
    q_expected = qf1(
        mh_maddpg.joint(data.observations).repeat(1, 2, 1),
        mh_maddpg.joint_with_own(data.actions.repeat(1, 2, 1), expected_for_me.flatten(1, 2)),
    ).unflatten(1, (2, 7))
    loss, gate, _ = mh_maddpg.help_loss(pi, expected_for_me, q_own.detach(), q_expected, eta=0.05)
    assert gate.sum() > 0
    loss.sum().backward()
    assert all(p.grad is None for p in expected_actor.parameters())
    assert all(p.grad is None for p in qf1.parameters())
    assert actor.fc1.weight.grad.abs().sum() > 0


# Eq. 4 ---------------------------------------------------------------------------------------------------------------


def test_expected_action_loss_moves_only_mu_i():
    envs = fake_envs()
    data = batch()
    actor, qf1, expected_actor, _, _, _ = mh_setup(envs)
    with torch.no_grad():
        pi = actor(data.observations)
    joint_obs = mh_maddpg.joint(data.observations)
    expected_loss = -qf1(joint_obs, mh_maddpg.joint_with_expected(pi, expected_actor(joint_obs))).mean(1)
    expected_loss[1].backward()
    grad = expected_actor.fc1.weight.grad
    assert grad[1].abs().sum() > 0 and grad[0].abs().sum() == 0 and grad[2].abs().sum() == 0
    assert all(p.grad is None for p in actor.parameters())


def test_update_steps_mu_but_the_expected_loss_does_not_move_actor_or_critic():
    envs = fake_envs()
    data = batch()
    setup = mh_setup(envs)
    reference = mh_setup(envs)
    mh_update(data, setup, mh_args(beta=0.0))
    # the same update on the twin setup without the expected-action policy step
    actor, qf1, expected_actor, target_actor, qf1_target, (a_opt, q_opt, e_opt) = reference
    e_opt.step = lambda: None
    mh_maddpg.update(data, actor, qf1, expected_actor, target_actor, qf1_target, a_opt, q_opt, e_opt, mh_args(beta=0.0), True)
    for moved, still in ((setup[0], reference[0]), (setup[1], reference[1])):
        for p, q in zip(moved.parameters(), still.parameters()):
            torch.testing.assert_close(p, q)
    assert not torch.equal(setup[2].fc1.weight, reference[2].fc1.weight)


@pytest.mark.parametrize("module", ["mh_maddpg", "mh_matd3"])
def test_expected_loss_is_eq_4_with_the_updated_actor_and_critic_and_mu_before_its_step(module):
    """Algorithm 1's order: eq. 4 is -Q_i(o, a_i = pi_i(o_i), a_-i = mu_i(o)) with pi_i and Q_i after their steps and
    mu_i before its own (the update computes mu_i(o) once, before the actor step, and reuses it here)."""
    module = __import__(module)
    learner = Learner(module, fake_envs())
    data = batch()
    mu_before = copy.deepcopy(learner["expected_actor"])
    logs = learner.update(data, mh_args(policy_noise=0.2, noise_clip=0.5), update_actor=True)
    with torch.no_grad():
        joint_obs = module.joint(data.observations)
        pi = learner["actor"](data.observations)
        by_hand = -learner["qf1"](joint_obs, module.joint_with_expected(pi, mu_before(joint_obs))).mean(1)
    torch.testing.assert_close(logs["mh/expected_loss"], by_hand)


# Eq. 6-7 and the ablations -------------------------------------------------------------------------------------------


def test_alpha_is_beta_times_batch_mean_abs_q():
    envs = fake_envs()
    data = batch()
    setup = mh_setup(envs)
    actor, qf1 = setup[0], setup[1]
    with torch.no_grad():
        q_own = qf1(mh_maddpg.joint(data.observations), mh_maddpg.joint_with_own(data.actions, actor(data.observations)))
    logs = mh_update(data, setup, mh_args(beta=2.5))
    torch.testing.assert_close(logs["mh/alpha"], 2.5 * q_own.abs().mean(1))
    torch.testing.assert_close(logs["mh/actor_loss"], logs["losses/actor_loss"] + logs["mh/alpha"] * logs["mh/help_loss"])


def test_no_selectivity_opens_every_gate():
    logs = mh_update(batch(), mh_setup(fake_envs()), mh_args(no_selectivity=True))
    torch.testing.assert_close(logs["mh/gate_open_fraction"], torch.ones(3))


def test_no_marl_actor_loss_is_the_help_term_alone():
    logs = mh_update(batch(), mh_setup(fake_envs()), mh_args(no_marl=True))
    torch.testing.assert_close(logs["mh/actor_loss"], logs["mh/alpha"] * logs["mh/help_loss"])


@pytest.mark.parametrize("global_reward", [False, True])
def test_beta_zero_is_maddpg(global_reward):
    envs = fake_envs()
    data = batch()
    setup = mh_setup(envs)
    torch.manual_seed(0)
    actor, qf1 = maddpg.Actor(envs), maddpg.QNetwork(envs)
    target_actor, qf1_target = copy.deepcopy(actor), copy.deepcopy(qf1)
    a_opt, q_opt = torch.optim.Adam(actor.parameters(), lr=1e-3), torch.optim.Adam(qf1.parameters(), lr=1e-3)
    for _ in range(3):
        mh_update(data, setup, mh_args(beta=0.0, global_reward=global_reward))
        maddpg.update(data, actor, qf1, target_actor, qf1_target, a_opt, q_opt, mh_args(global_reward=global_reward), True)
    for mh_net, net in zip(setup[:2] + setup[3:5], (actor, qf1, target_actor, qf1_target)):
        for p, q in zip(mh_net.parameters(), net.parameters()):
            torch.testing.assert_close(p, q)


def test_help_pulls_pi_toward_expected_actions():
    envs = fake_envs()
    data = batch(b=64)
    setup = mh_setup(envs)
    setup[5][2].step = lambda: None  # hold every mu_j still: pi_i must move toward mu_j(o, i)
    logs = [mh_update(data, setup, mh_args(beta=50.0, no_marl=True, no_selectivity=True)) for _ in range(30)]
    assert logs[-1]["mh/expected_distance"].mean() < logs[0]["mh/expected_distance"].mean()


# The instrumentation (every 100 updates in a run) ----------------------------------------------------------------------


@pytest.mark.parametrize("module", ["mh_maddpg", "mh_matd3"])
def test_diagnostics_measure_both_gradients_the_gap_and_saturation_without_changing_the_update(module):
    module = __import__(module)
    envs = fake_envs()
    data = batch(b=32)
    learner, twin = Learner(module, envs), Learner(module, envs)
    actor, qf1, expected_actor = learner["actor"], learner["qf1"], learner["expected_actor"]
    args = mh_args(beta=1.5, policy_noise=0.2, noise_clip=0.5)
    with torch.no_grad():
        expected_actor.fc_mu.bias[1] += 100.0  # agent 1's proposals saturate, the others' stay inside
    # the same quantities by hand, before the update moves anything
    pi = actor(data.observations)
    joint_obs = module.joint(data.observations)
    q_own = qf1(joint_obs, module.joint_with_own(data.actions, pi))
    with torch.no_grad():
        mu = expected_actor(joint_obs)
        expected_for_me = module.expected_of(mu)
        q_expected = torch.stack(
            [qf1(joint_obs, module.joint_with_own(data.actions, expected_for_me[:, k])) for k in range(2)], 1
        )
    alpha = 1.5 * q_own.detach().abs().mean(1)
    help_value, _, _ = module.help_loss(pi, expected_for_me, q_own.detach(), q_expected, 0.05)
    actor_grad = torch.autograd.grad(-q_own.mean(1).sum(), pi, retain_graph=True)[0]
    help_grad = torch.autograd.grad((alpha * help_value).sum(), pi)[0]
    torch.manual_seed(0)  # the same smoothing noise (mh_matd3) in both updates
    logs = module.update(data, *(learner.parts[name] for name in learner.names), args, True, diagnose=True)
    torch.testing.assert_close(logs["mh/actor_grad_norm"], actor_grad.flatten(1).norm(dim=1))
    torch.testing.assert_close(logs["mh/help_grad_norm"], help_grad.flatten(1).norm(dim=1))
    torch.testing.assert_close(logs["mh/help_to_actor_grad_ratio"], logs["mh/help_grad_norm"] / logs["mh/actor_grad_norm"])
    gaps = (q_own.detach()[:, None] - q_expected).flatten(1)
    torch.testing.assert_close(logs["mh/median_gap"], gaps.median(1).values)
    saturation = logs["mh/expected_saturated_fraction"]
    assert saturation[1] == 1.0 and saturation[0] < 0.5 and saturation[2] < 0.5
    # measuring changes nothing: the twin learner, updated without diagnose, ends with the same weights
    with torch.no_grad():
        twin["expected_actor"].fc_mu.bias[1] += 100.0
    torch.manual_seed(0)
    plain = twin.update(data, args, update_actor=True)
    assert "mh/actor_grad_norm" not in plain
    for name, net in learner.networks().items():
        for p, q in zip(net.parameters(), twin.networks()[name].parameters()):
            assert torch.equal(p, q), name


def test_alpha_from_grad_is_beta_times_batch_mean_norm_of_dq_da():
    """--alpha-from-grad (ours): alpha_i = beta * mean_b ||dQ_i/da_i|| at pi_i, computed here agent by agent, sample by
    sample; and then the help gradient's norm is at most beta times the policy gradient's (Cauchy-Schwarz)."""
    envs = fake_envs()
    data = batch(b=16)
    setup = mh_setup(envs)
    actor, qf1 = setup[0], setup[1]
    expected = torch.zeros(3)
    with torch.no_grad():
        pi = actor(data.observations)
    for i in range(3):
        norms = []
        for b in range(16):
            a_i = pi[i, b].clone().requires_grad_(True)
            actions = data.actions[:, b : b + 1].clone()
            actions = torch.cat([actions[:i], a_i.view(1, 1, -1), actions[i + 1 :]])
            q = qf1(mh_maddpg.joint(data.observations[:, b : b + 1]), mh_maddpg.joint(actions))[i, 0]
            norms.append(torch.linalg.vector_norm(torch.autograd.grad(q, a_i)[0]))
        expected[i] = 0.7 * torch.stack(norms).mean()
    logs = mh_maddpg.update(data, *setup[:5], *setup[5], mh_args(beta=0.7, alpha_from_grad=True), True, diagnose=True)
    torch.testing.assert_close(logs["mh/alpha"], expected)
    torch.testing.assert_close(logs["mh/actor_loss"], logs["losses/actor_loss"] + logs["mh/alpha"] * logs["mh/help_loss"])
    assert (logs["mh/help_to_actor_grad_ratio"] <= 0.7 + 1e-5).all()
    assert not torch.allclose(expected, 0.7 * logs["losses/actor_loss"].abs())  # not eq. 7's |Q|


@pytest.mark.parametrize("module", ["mh_maddpg", "mh_matd3"])
@pytest.mark.parametrize("ablation", [["--no-selectivity"], ["--no-marl"], ["--beta", "0"]], ids=lambda a: a[0])
def test_the_ablation_flags_change_what_the_update_computes(module, ablation):
    """Each ablation as its command-line flag: parsed and checked as the script does, then one update on the same
    networks and batch as one with the default arguments: the actors move differently, the critics alike, by the
    flag's own rule."""
    module = __import__(module)
    envs = fake_envs()
    data = batch(b=64)
    learners, logs = [], []
    for argv in ([], ablation):
        args = tyro.cli(module.Args, args=["--no-cuda", *argv])
        module.check_args(args)
        learners.append(Learner(module, envs))
        torch.manual_seed(0)  # the same smoothing noise (mh_matd3) in both updates
        logs.append(learners[-1].update(data, args, update_actor=True))
    default, ablated = logs
    gates = default["mh/gate_open_fraction"]
    assert torch.all(gates > 0) and torch.all(gates < 1)  # the default's gates open on some samples only
    moved = [not torch.equal(p, q) for p, q in zip(learners[0]["actor"].parameters(), learners[1]["actor"].parameters())]
    assert any(moved)
    for p, q in zip(learners[0]["qf1"].parameters(), learners[1]["qf1"].parameters()):
        torch.testing.assert_close(p, q)  # the critics step before the actors change anything they read
    if ablation == ["--no-selectivity"]:
        torch.testing.assert_close(ablated["mh/gate_open_fraction"], torch.ones(3))
    elif ablation == ["--no-marl"]:
        torch.testing.assert_close(ablated["mh/actor_loss"], ablated["mh/alpha"] * ablated["mh/help_loss"])
    else:
        torch.testing.assert_close(ablated["mh/alpha"], torch.zeros(3))
        torch.testing.assert_close(ablated["mh/actor_loss"], ablated["losses/actor_loss"])
