"""Shared by the tests (and benchmark/update_speed.py): the algorithm scripts (discovered, so a new script is tested
without being listed), a script run as a user runs it (through a subprocess, or its main block in-process), a stand-in
for the vec env, an agent-major minibatch, and every script's networks and optimizers built from its update() signature."""

import contextlib
import copy
import gc
import inspect
import io
import os
import random
import re
import runpy
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

import maddpg

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = sorted(p.name for p in ROOT.glob("*.py") if p.name != "flocking_env.py")  # every algorithm script
MODULES = [s[: -len(".py")] for s in SCRIPTS]

# A smoke run: two evaluations (at 300 and 600) with 400 updates between them
TINY = [
    "--total-timesteps",
    "600",
    "--learning-starts",
    "200",
    "--batch-size",
    "64",
    "--eval-frequency",
    "300",
    "--eval-episodes",
    "4",
    "--no-cuda",
]


def run(script, *args, cwd, timeout=300):
    """`python script *args` in cwd, as a user runs it (one thread, wandb offline): a CompletedProcess."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline"}
    return subprocess.run(
        [sys.executable, str(ROOT / script), *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env
    )


def run_main(script, argv, cwd):
    """script's main block run in this process as `python script *argv` runs it in cwd (torch on one thread, like
    run()'s OMP_NUM_THREADS=1), without the seconds of imports a process pays: a CompletedProcess whose returncode
    and stderr are what the process's would be for a sys.exit (a message: 1 and that line) and whose stdout is what
    it printed. Any other exception propagates, as a traceback would. The working directory, sys.argv, sys.modules'
    existing entries, torch's thread count and cuDNN flag, and the global random states are restored afterwards, so
    runs in one pytest worker do not depend on each other's order."""
    saved_cwd, saved_argv, saved_modules = os.getcwd(), sys.argv, dict(sys.modules)
    saved_threads, saved_deterministic = torch.get_num_threads(), torch.backends.cudnn.deterministic
    saved_random = random.getstate(), np.random.get_state(), torch.get_rng_state()
    stdout, stderr, returncode = io.StringIO(), io.StringIO(), 0
    try:
        os.chdir(cwd)
        sys.argv = [str(ROOT / script), *argv]
        torch.set_num_threads(1)
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            try:
                runpy.run_path(str(ROOT / script), run_name="__main__")
            except SystemExit as exit_info:
                if isinstance(exit_info.code, str):  # what the interpreter does with sys.exit("message")
                    print(exit_info.code, file=sys.stderr)
                    returncode = 1
                else:
                    returncode = exit_info.code or 0
    finally:
        gc.collect()  # the run's globals (its replay buffer among them) are held by reference cycles: free them now
        os.chdir(saved_cwd)
        sys.argv = saved_argv
        sys.modules.update((name, module) for name, module in saved_modules.items() if sys.modules.get(name) is not module)
        torch.set_num_threads(saved_threads)
        torch.backends.cudnn.deterministic = saved_deterministic
        random.setstate(saved_random[0])
        np.random.set_state(saved_random[1])
        torch.set_rng_state(saved_random[2])
    return subprocess.CompletedProcess([script, *argv], returncode, stdout.getvalue(), stderr.getvalue())


def eval_lines(stdout):
    """The periodic evaluations a run printed: (global_step, eval_return, eval_success_rate) strings."""
    return re.findall(r"global_step=(\d+), SPS=\d+, eval_return=(\S+), eval_success_rate=(\S+)", stdout)


# update() arguments by name: the network class each learnable one is (the first one the script has), and what each
# optimizer steps
NETWORKS = {
    "actor": ("Actor",),
    "qf1": ("GlobalQNetwork", "QNetwork"),  # de_*.py: qf1 (and qf2) is the one global critic
    "qf2": ("GlobalQNetwork", "QNetwork"),
    "qf1_local": ("LocalQNetwork",),
    "qf2_local": ("LocalQNetwork",),
    "expected_actor": ("ExpectedActor",),
}
OPTIMIZERS = {
    "actor_optimizer": ("actor",),
    "q_optimizer": ("qf1", "qf2", "qf1_local", "qf2_local"),
    "expected_optimizer": ("expected_actor",),
}


def fake_envs(n=3, obs_dim=5, act_dim=2):
    """What the networks read from make_vec_env's result, with actions in [-1, 1]."""
    return SimpleNamespace(
        n_agents=n,
        obs_dim=obs_dim,
        act_dim=act_dim,
        action_low=-np.ones((n, act_dim), np.float32),
        action_high=np.ones((n, act_dim), np.float32),
        others_columns=None,
    )


def batch(n=3, b=7, obs_dim=5, act_dim=2, seed=0):
    """A minibatch as ReplayBuffer.sample returns it; every third sample is terminated (y = r) for every agent, the
    rest bootstrap (mixed_terminations gives agents that terminate apart)."""
    g = torch.Generator().manual_seed(seed)
    return maddpg.ReplayBufferSamples(
        observations=torch.randn(n, b, obs_dim, generator=g),
        actions=torch.rand(n, b, act_dim, generator=g) * 2 - 1,
        next_observations=torch.randn(n, b, obs_dim, generator=g),
        rewards=torch.randn(n, b, generator=g),
        terminations=(torch.arange(b) % 3 == 0).float().expand(n, b),
    )


def mixed_terminations(data):
    """data with terminations that differ between agents: samples 0, 3, 6, ... terminated for every agent,
    1, 4, 7, ... for agent 0 only, the rest for none."""
    terminations = data.terminations.clone()
    terminations[0, 1::3] = 1.0
    return data._replace(terminations=terminations)


class Learner:
    """The arguments of module.update between data and args, built as the script builds them (networks in the order
    of update()'s signature, targets as copies, Adam optimizers); .update(data, args, update_actor) makes one update."""

    def __init__(self, module, envs, seed=0, lr=1e-3, fused=False):
        self.module = module
        skip = ("data", "args", "update_actor", "diagnose")
        self.names = [p for p in inspect.signature(module.update).parameters if p not in skip]
        torch.manual_seed(seed)
        self.parts = {}
        for name in self.names:
            if name in NETWORKS:
                cls = next(getattr(module, c) for c in NETWORKS[name] if hasattr(module, c))
                self.parts[name] = cls(envs)
        for name in self.names:
            if name.startswith("target_") or name.endswith("_target"):
                self.parts[name] = copy.deepcopy(self.parts[name.removeprefix("target_").removesuffix("_target")])
        if "swaps" in self.names:  # seac_*.py
            self.parts["swaps"] = module.swap_index(envs, "cpu")
        for name in self.names:
            if name in OPTIMIZERS:
                params = [p for net in OPTIMIZERS[name] if net in self.parts for p in self.parts[net].parameters()]
                self.parts[name] = torch.optim.Adam(params, lr=lr, fused=fused)

    def __getitem__(self, name):
        return self.parts[name]

    def networks(self):
        """Name -> network, every network update() takes (targets included)."""
        return {name: part for name, part in self.parts.items() if isinstance(part, torch.nn.Module)}

    def perturb_targets(self, scale=0.3, seed=1):
        """Move every target network away from its online copy, so that a target mixed up with its online network
        (or one target with another) changes the result."""
        g = torch.Generator().manual_seed(seed)
        with torch.no_grad():
            for name, net in self.networks().items():
                if name.startswith("target_") or name.endswith("_target"):
                    for p in net.parameters():
                        p.add_(scale * torch.randn(p.shape, generator=g))

    def update(self, data, args, update_actor=True):
        return self.module.update(data, *(self.parts[name] for name in self.names), args, update_actor)
