"""seac_maddpg.py and seac_matd3.py on hand-made tensors: the swap puts agent k's experience in agent i's place and is
its own inverse, in the flocking env the swapped observation is exactly what agent i would observe in agent k's
place, the shared critic and actor terms by a plain per-pair loop, and --seac-lambda 0 is exactly the parent."""

import copy

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from helpers import Learner, batch, fake_envs
from test_maddpg import base_args

import flocking_env
import maddpg
import matd3
import seac_maddpg
import seac_matd3

MODULES = [seac_maddpg, seac_matd3]


def pairs(n):
    """(i, m, k): critic i, its m-th other agent k (index order), as the swap index enumerates them."""
    return [(i, m, k) for i in range(n) for m, k in enumerate(j for j in range(n) if j != i)]


def test_the_swap_puts_agent_k_in_agent_i_place_and_is_its_own_inverse():
    envs = fake_envs(n=3, obs_dim=5, act_dim=2)  # a generic env: observations move as they are
    obs_index, act_index, partner = seac_maddpg.swap_index(envs, "cpu")
    data = batch(n=3, b=7)  # s = 7 // 2 = 3 samples for each other agent's experience, the 7th unused
    shared = seac_maddpg.shared_experience(data, (obs_index, act_index, partner))
    assert shared.observations.shape == (3, 6, 15) and shared.rewards.shape == (3, 6)
    for i, m, k in pairs(3):
        rows = slice(m * 3, (m + 1) * 3)  # critic i's m-th pair, on the m-th slice of the minibatch
        obs = shared.observations[i, rows].unflatten(-1, (3, 5))
        actions = shared.actions[i, rows].unflatten(-1, (3, 2))
        next_obs = shared.next_observations[i, rows].unflatten(-1, (3, 5))
        for slot in range(3):
            source = {i: k, k: i}.get(slot, slot)
            torch.testing.assert_close(obs[:, slot], data.observations[source, rows])
            torch.testing.assert_close(actions[:, slot], data.actions[source, rows])
            torch.testing.assert_close(next_obs[:, slot], data.next_observations[source, rows])
        torch.testing.assert_close(shared.rewards[i, rows], data.rewards[k, rows])
        torch.testing.assert_close(shared.terminations[i, rows], data.terminations[k, rows])
        assert partner[i, m] == k
        for index in (obs_index[i, m], act_index[i, m]):  # swapping twice is the identity
            assert torch.equal(index[index], torch.arange(len(index)))


@pytest.mark.parametrize("sensing", [None, 0.5])
def test_in_the_flocking_env_the_swapped_observation_is_what_agent_i_would_see_in_agent_k_place(sensing):
    n = 4
    envs = flocking_env.make_vec_env("flocking_v0", 1, 0, {"n_agents": n, "sensing_radius": sensing})
    core = envs.core
    rng = np.random.default_rng(0)
    positions, velocities = rng.normal(size=(1, n, 2)) * 0.4, rng.normal(size=(1, n, 2))
    target = np.array([[2.0, -1.0]])

    def observe(pos, vel):  # the observations of a state built by hand
        core.positions, core.velocities, core.targets = pos.copy(), vel.copy(), target.copy()
        core._update_geometry()
        return torch.as_tensor(core.observations()[0])  # (n, obs_dim)

    obs = observe(positions, velocities)
    obs3 = obs[:, None].expand(-1, 3, -1)  # one sample for each of the 3 other agents' slices
    data = batch(n=n, b=3, obs_dim=envs.obs_dim)._replace(observations=obs3, next_observations=obs3)
    shared = seac_maddpg.shared_experience(data, seac_maddpg.swap_index(envs, "cpu"))
    moved_as_is = []
    for i, m, k in pairs(n):
        exchanged = [k if j == i else i if j == k else j for j in range(n)]  # agents i and k trade places
        expected = observe(positions[:, exchanged], velocities[:, exchanged])
        torch.testing.assert_close(shared.observations[i, m].unflatten(-1, (n, -1)), expected)
        moved_as_is.append(torch.equal(expected[i], obs[k]))
    # agent k's own observation, moved as it is, would be wrong for non-neighbouring indices (0 and 2: agent k lists
    # agent i first, agent i in k's place lists agent k second), so the re-ordering is tested, not just the move
    assert not all(moved_as_is) and any(moved_as_is)


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__)
def test_the_shared_terms_equal_a_per_pair_loop(module):
    envs = fake_envs()
    data = batch()
    learner = Learner(module, envs)
    n, b = 3, data.rewards.shape[1]
    twin = module is seac_matd3
    nets = {name: copy.deepcopy(net) for name, net in learner.networks().items()}
    s = b // (n - 1)
    with torch.no_grad():
        critic_loss = torch.zeros(2 if twin else 1, n)
        actor_loss = torch.zeros(n)
        for i, m, k in pairs(n):
            exchanged = [k if j == i else i if j == k else j for j in range(n)]
            rows = slice(m * s, (m + 1) * s)  # the m-th other agent's slice of the minibatch
            obs, actions = data.observations[exchanged, rows], data.actions[exchanged, rows]
            next_obs = data.next_observations[exchanged, rows]
            joint_obs = torch.cat(list(obs), -1).expand(n, -1, -1)
            joint_actions = torch.cat(list(actions), -1).expand(n, -1, -1)
            next_joint = torch.cat(list(next_obs), -1).expand(n, -1, -1)
            next_actions = torch.cat(list(nets["target_actor"](next_obs)), -1).expand(n, -1, -1)  # every slot its own pi'
            q_next = nets["qf1_target"](next_joint, next_actions)[i]
            if twin:
                q_next = torch.min(q_next, nets["qf2_target"](next_joint, next_actions)[i])
            y = data.rewards[k, rows] + 0.9 * (1 - data.terminations[k, rows]) * q_next
            for c, qf in enumerate(["qf1", "qf2"] if twin else ["qf1"]):
                critic_loss[c, i] += F.mse_loss(nets[qf](joint_obs, joint_actions)[i], y)
            own = list(actions)
            own[i] = nets["actor"](obs)[i]  # agent i's actor on what it sees in agent k's place
            actor_loss[i] -= nets["qf1"](joint_obs, torch.cat(own, -1).expand(n, -1, -1))[i].mean()
    logs = learner.update(data, base_args(policy_noise=0.0), update_actor=True)
    torch.testing.assert_close(logs["seac/actor_shared_loss"], actor_loss)
    # the critics are evaluated after the actor step, which does not change them
    torch.testing.assert_close(logs["seac/qf1_shared_loss"], critic_loss[0])
    if twin:
        torch.testing.assert_close(logs["seac/qf2_shared_loss"], critic_loss[1])


@pytest.mark.parametrize("module, parent", [(seac_maddpg, maddpg), (seac_matd3, matd3)], ids=["seac_maddpg", "seac_matd3"])
def test_lambda_zero_is_exactly_the_parent(module, parent):
    envs = fake_envs()
    data = batch()
    seac, base = Learner(module, envs), Learner(parent, envs)
    streams = []
    for learner, args in ((base, base_args()), (seac, base_args(seac_lambda=0.0))):
        torch.manual_seed(0)  # once: the random stream (smoothing noise) must stay the parent's over the updates too
        for k in range(4):
            learner.update(data, args, update_actor=k % 2 == 0)
        streams.append(torch.randn(5))
    torch.testing.assert_close(streams[0], streams[1], rtol=0, atol=0)
    for name, net in base.networks().items():
        for p, q in zip(net.parameters(), seac.networks()[name].parameters()):
            assert torch.equal(p, q), name
    moved = Learner(module, envs)
    torch.manual_seed(0)
    moved.update(data, base_args(seac_lambda=1.0), update_actor=True)
    assert not torch.equal(moved["qf1"].fc1.weight, Learner(parent, envs)["qf1"].fc1.weight)
