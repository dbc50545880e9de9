"""Hand-made inputs shared by the algorithm tests: a stand-in for the vec env and an agent-major minibatch."""

from types import SimpleNamespace

import numpy as np
import torch


def fake_envs(n=3, obs_dim=5, act_dim=2):
    """What the networks read from make_vec_env's result, with actions in [-1, 1]."""
    return SimpleNamespace(
        n_agents=n,
        obs_dim=obs_dim,
        act_dim=act_dim,
        action_low=-np.ones((n, act_dim), np.float32),
        action_high=np.ones((n, act_dim), np.float32),
    )


def batch(n=3, b=7, obs_dim=5, act_dim=2, seed=0):
    """A minibatch as ReplayBuffer.sample returns it; every third sample is terminated (y = r), the rest bootstrap."""
    g = torch.Generator().manual_seed(seed)
    return {
        "observations": torch.randn(n, b, obs_dim, generator=g),
        "next_observations": torch.randn(n, b, obs_dim, generator=g),
        "actions": torch.rand(n, b, act_dim, generator=g) * 2 - 1,
        "rewards": torch.randn(n, b, generator=g),
        "terminations": (torch.arange(b) % 3 == 0).float().expand(n, b),
    }
