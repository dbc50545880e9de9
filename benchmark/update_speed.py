"""Time one full training update (all agents) of maddpg.py against a plain per-agent-loop implementation,
and the update of every other script against maddpg.py's.

    python benchmark/update_speed.py [--repeats 200] [--threads 2]

Both do the same work per update on the same minibatch: n actor updates (eq. 3), n critic updates (eq. 1-2) and the
soft target updates, with fused Adam. The per-agent version holds one nn.Sequential per network and loops over the
agents in Python, as most MADDPG implementations do; maddpg.py holds stacked weights (one batched matmul per layer
for all agents). Minibatch sampling is outside the timed region. Prints milliseconds per update and the ratio.
The second table times one update of mh_maddpg.py, matd3.py and mh_matd3.py (an average over the actor and the
off-actor steps of the TD3 files) relative to maddpg.py's.
"""

import argparse
import copy
import os
import sys
import time
from types import SimpleNamespace

import torch
import torch.nn as nn
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import maddpg  # noqa: E402
import matd3  # noqa: E402
import mh_maddpg  # noqa: E402
import mh_matd3  # noqa: E402


def fake_envs(n, obs_dim, act_dim):
    return SimpleNamespace(
        n_agents=n,
        obs_dim=obs_dim,
        act_dim=act_dim,
        action_low=-torch.ones(n, act_dim).numpy(),
        action_high=torch.ones(n, act_dim).numpy(),
    )


def fake_batch(n, batch, obs_dim, act_dim):
    g = torch.Generator().manual_seed(0)
    return maddpg.ReplayBufferSamples(
        observations=torch.randn(n, batch, obs_dim, generator=g),
        actions=torch.rand(n, batch, act_dim, generator=g) * 2 - 1,
        next_observations=torch.randn(n, batch, obs_dim, generator=g),
        rewards=torch.randn(n, batch, generator=g),
        terminations=(torch.rand(n, batch, generator=g) < 0.05).float(),
    )


class PerAgentMADDPG:
    """The same update written the common way: a Python loop over agents, one small network per agent."""

    def __init__(self, n, obs_dim, act_dim, args):
        def mlp(inp, out, tanh):
            layers = [nn.Linear(inp, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU(), nn.Linear(64, out)]
            return nn.Sequential(*layers, nn.Tanh()) if tanh else nn.Sequential(*layers)

        self.args, self.n = args, n
        self.actors = [mlp(obs_dim, act_dim, True) for _ in range(n)]
        self.critics = [mlp(n * (obs_dim + act_dim), 1, False) for _ in range(n)]
        self.target_actors = [copy.deepcopy(a) for a in self.actors]
        self.target_critics = [copy.deepcopy(c) for c in self.critics]
        self.actor_opts = [torch.optim.Adam(a.parameters(), lr=1e-3, fused=True) for a in self.actors]
        self.critic_opts = [torch.optim.Adam(c.parameters(), lr=1e-3, fused=True) for c in self.critics]

    def update(self, data):
        n, args = self.n, self.args
        obs, actions = data.observations, data.actions
        joint_obs = torch.cat(list(obs), -1)
        for i in range(n):
            acts = list(actions)
            acts[i] = self.actors[i](obs[i])
            loss = -self.critics[i](torch.cat([joint_obs] + acts, -1)).mean()
            self.actor_opts[i].zero_grad()
            loss.backward()
            self.actor_opts[i].step()
        with torch.no_grad():
            next_joint_obs = torch.cat(list(data.next_observations), -1)
            next_acts = [self.target_actors[j](data.next_observations[j]) for j in range(n)]
        for i in range(n):
            with torch.no_grad():
                target = self.target_critics[i](torch.cat([next_joint_obs] + next_acts, -1)).squeeze(-1)
                y = data.rewards[i] + args.gamma * (1 - data.terminations[i]) * target
            q = self.critics[i](torch.cat([joint_obs] + list(actions), -1)).squeeze(-1)
            loss = F.mse_loss(q, y)
            self.critic_opts[i].zero_grad()
            loss.backward()
            self.critic_opts[i].step()
        with torch.no_grad():
            for net, target in zip(self.actors + self.critics, self.target_actors + self.target_critics):
                for p, tp in zip(net.parameters(), target.parameters()):
                    tp.lerp_(p, args.tau)


def stacked_maddpg(n, obs_dim, act_dim, args):
    envs = fake_envs(n, obs_dim, act_dim)
    actor, qf1 = maddpg.Actor(envs), maddpg.QNetwork(envs)
    target_actor, qf1_target = copy.deepcopy(actor), copy.deepcopy(qf1)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=1e-3, fused=True)
    q_opt = torch.optim.Adam(qf1.parameters(), lr=1e-3, fused=True)
    return lambda data: maddpg.update(data, actor, qf1, target_actor, qf1_target, actor_opt, q_opt, args, True)


def stacked_mh_maddpg(n, obs_dim, act_dim, args):
    envs = fake_envs(n, obs_dim, act_dim)
    actor, qf1, expected_actor = mh_maddpg.Actor(envs), mh_maddpg.QNetwork(envs), mh_maddpg.ExpectedActor(envs)
    target_actor, qf1_target = copy.deepcopy(actor), copy.deepcopy(qf1)
    opts = [torch.optim.Adam(m.parameters(), lr=1e-3, fused=True) for m in (actor, qf1, expected_actor)]
    return lambda data: mh_maddpg.update(data, actor, qf1, expected_actor, target_actor, qf1_target, *opts, args, True)


def stacked_matd3(module, n, obs_dim, act_dim, args):
    """matd3.update or mh_matd3.update, alternating actor and critic-only steps (policy_frequency 2)."""
    envs = fake_envs(n, obs_dim, act_dim)
    actor, qf1, qf2 = module.Actor(envs), module.QNetwork(envs), module.QNetwork(envs)
    expected = [module.ExpectedActor(envs)] if module is mh_matd3 else []
    targets = [copy.deepcopy(actor), copy.deepcopy(qf1), copy.deepcopy(qf2)]
    opts = [torch.optim.Adam(actor.parameters(), lr=1e-3, fused=True)]
    opts.append(torch.optim.Adam(list(qf1.parameters()) + list(qf2.parameters()), lr=1e-3, fused=True))
    opts += [torch.optim.Adam(m.parameters(), lr=1e-3, fused=True) for m in expected]
    calls = [0]

    def step(data):
        calls[0] += 1
        return module.update(data, actor, qf1, qf2, *expected, *targets, *opts, args, calls[0] % 2 == 0)

    return step


def ms_per_call(fn, data, repeats):
    for _ in range(10):
        fn(data)
    start = time.perf_counter()
    for _ in range(repeats):
        fn(data)
    return (time.perf_counter() - start) / repeats * 1000


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    cli = parser.parse_args()
    torch.set_num_threads(cli.threads)
    args = SimpleNamespace(gamma=0.95, tau=0.01, global_reward=False, policy_noise=0.2, noise_clip=0.5)
    args.__dict__.update(eta=0.05, beta=2.0, no_selectivity=False, no_marl=False)
    print(
        f"torch {torch.__version__}, {cli.threads} threads, flocking observation sizes (obs_dim = 4n), "
        f"{cli.repeats} updates per cell\n"
    )
    print("| n agents | batch | per-agent loop (ms) | maddpg.py stacked (ms) | speed-up |")
    print("|---|---|---|---|---|")
    for n in (3, 4, 8):
        for batch in (256, 1024):
            obs_dim, act_dim = 4 * n, 2
            data = fake_batch(n, batch, obs_dim, act_dim)
            loop = ms_per_call(PerAgentMADDPG(n, obs_dim, act_dim, args).update, data, cli.repeats)
            stacked = ms_per_call(stacked_maddpg(n, obs_dim, act_dim, args), data, cli.repeats)
            print(f"| {n} | {batch} | {loop:.2f} | {stacked:.2f} | {loop / stacked:.1f}x |")
    print("\n| n agents | batch | maddpg.py (ms) | mh_maddpg.py | matd3.py | mh_matd3.py | MH / MADDPG | MH-MATD3 / MATD3 |")
    print("|---|---|---|---|---|---|---|---|")
    for n in (3, 4, 8):
        batch = 256
        obs_dim, act_dim = 4 * n, 2
        data = fake_batch(n, batch, obs_dim, act_dim)
        times = [
            ms_per_call(stacked_maddpg(n, obs_dim, act_dim, args), data, cli.repeats),
            ms_per_call(stacked_mh_maddpg(n, obs_dim, act_dim, args), data, cli.repeats),
            ms_per_call(stacked_matd3(matd3, n, obs_dim, act_dim, args), data, cli.repeats),
            ms_per_call(stacked_matd3(mh_matd3, n, obs_dim, act_dim, args), data, cli.repeats),
        ]
        cells = " | ".join(f"{t:.2f}" for t in times)
        print(f"| {n} | {batch} | {cells} | {times[1] / times[0]:.2f}x | {times[3] / times[2]:.2f}x |")


if __name__ == "__main__":
    main()
