"""`make_env` for Lizhi-sjtu/MARL-code-pytorch's MADDPG/MATD3 (4.MADDPG_MATD3_MPE) over mpe2: the peer of issue 30.

experiments/peer_lizhi.py copies this file into the peer's folder as make_env.py. The peer was written for OpenAI's
particle envs (gym 0.10.5) with its authors' `discrete` switch (their README): lists with one entry per agent,
`env.n`, `env.observation_space[i]`, `env.action_space[i]`, `reset() -> obs_n`, `step(a_n) -> obs_n, r_n, done_n, info_n`.
With discrete=False the original env reads a mover's action as a force direction u in [-1, 1]^2 (times the
sensitivity 5) and a speaker's as its message c, taken as given. mpe2 reads a mover's continuous action as Box(0, 1, (5,))
with u_x = a[2] - a[1], u_y = a[4] - a[3] (times the same 5, mpe2/_mpe_utils/simple_env.py `_set_action`), so u maps to
a = (0, relu(-u_x), relu(u_x), relu(-u_y), relu(u_y)): the same force, inside mpe2's Box. A speaker's message, which
the peer's tanh gives in [-1, 1] and the original env passed on as it was, maps to (c + 1) / 2 in mpe2's Box(0, 1, (3,)):
mpe2 1.1.1 clips an action outside its Box (with a warning), which would zero every negative entry of a message; the
affine map keeps all of it (the listener sees an affine image of what the original env showed it). done_n is mpe2's
termination, never true on spread and speaker-listener, as the original envs, which have no done callback there, report:
the peer's own episode_limit of 25 ends each episode, where mpe2's max_cycles (25) truncates it. The rewards are mpe2's
(spread: each agent's mix of the shared and its own collision term, local_ratio 0.5), the ones our scripts learn from.
The first reset seeds mpe2 from numpy's global generator, which the peer seeds with its --seed (the original envs
drew every episode from that generator), so a run is repeatable for a fixed seed.

Resuming (ours, not the peer's: a 300k-step run takes longer than a sitting here). With PEER_CHECKPOINT set (by
experiments/peer_lizhi.py), the training env's reset, called by the peer's `Runner.run` at each episode's start, writes
the run's whole state every PEER_CHECKPOINT_EVERY steps, a multiple of the peer's evaluation frequency (5000): the
agents' networks and optimizers (state dicts, MATD3's actor_pointer), the filled rows of the replay buffer,
total_steps, noise_std, the evaluation returns, numpy's and torch's global generators and both envs' mpe2 generators.
A new process with the file there restores it at its first reset (the one of the evaluation `run` starts with, which
then evaluates the restored actors at the restored step, as the run did there: its line printed again, the same
actors saved again under the same name) and, at the training env's first reset, puts back the generators and the
evaluation list as they were at the checkpoint, so the rest of the run is the one the uninterrupted run would have
made (tests/test_peer_lizhi.py checks it, bit for bit). A run stopped between checkpoints redoes the steps since the
last one.
"""

import importlib
import os
import sys

import numpy as np
import torch
from gymnasium import spaces

TASKS = {"simple_spread": "mpe2.simple_spread_v3", "simple_speaker_listener": "mpe2.simple_speaker_listener_v4"}


def peer_action_dims(world):
    """The original env's continuous action size of each agent: dim_p for a mover, dim_c for a speaker (both if both)."""
    return [world.dim_p * agent.movable + world.dim_c * (not agent.silent) for agent in world.agents]


def to_mpe2(action, agent, world):
    """An agent's action as the original env reads it (u, then c), (..., its size) -> the same as mpe2 reads it."""
    action = np.asarray(action, dtype=np.float32)
    u, c = action[..., : world.dim_p * agent.movable], (action[..., world.dim_p * agent.movable :] + 1) / 2
    if not agent.movable:
        return c
    force = np.zeros(action.shape[:-1] + (2 * world.dim_p + 1,), dtype=np.float32)  # (no-op, -x, +x, -y, +y)
    force[..., 1::2], force[..., 2::2] = np.maximum(-u, 0), np.maximum(u, 0)
    return np.concatenate([force, c], axis=-1)


def sample_indices(n, k):
    """k distinct indices of range(n), each k-subset equally likely, from numpy's global generator: the law of the
    peer's `np.random.choice(n, size=k, replace=False)` at O(k) instead of its O(n) permutation (the speed patch,
    experiments/peer_lizhi.py). Draws with replacement and redraws the repeats: whatever the draws, the procedure treats
    every index alike, so every k-subset is as likely as any other. Where n < 4k, the peer's own call (cheap there)."""
    if n < 4 * k:
        return np.random.choice(n, size=k, replace=False)
    index = np.unique(np.random.randint(0, n, size=k))
    while len(index) < k:
        index = np.unique(np.concatenate([index, np.random.randint(0, n, size=k - len(index))]))
    return index


CHECKPOINT = os.environ.get("PEER_CHECKPOINT")
CHECKPOINT_EVERY = int(os.environ.get("PEER_CHECKPOINT_EVERY", "10000"))


class Resume:
    """The checkpoint of the peer's run (module docstring): what to save, and the two steps of restoring it."""

    envs = []  # every MultiAgentEnv of this process, in the order made: the Runner's training env, then its evaluation env
    checked = False  # whether this process has looked for a checkpoint to resume (at its first reset)
    saved = None  # the checkpoint restored in this process, until the training env's first reset has put back its rest

    @classmethod
    def on_reset(cls, env, runner):
        if CHECKPOINT is None or runner is None or not hasattr(runner, "agent_n"):
            return
        if not cls.checked and os.path.exists(CHECKPOINT):
            cls.restore(runner)
        cls.checked = True
        if env is not cls.envs[0]:
            return
        if cls.saved is not None:  # the restored run's first training episode: back to the state at the checkpoint
            runner.evaluate_rewards = list(cls.saved["evaluate_rewards"])
            cls.set_generators(cls.saved)
            cls.saved = None
        elif runner.total_steps % CHECKPOINT_EVERY == 0 and runner.total_steps > 0:
            cls.save(runner)

    @staticmethod
    def objects_of(agent):
        return {k: v for k, v in vars(agent).items() if isinstance(v, (torch.nn.Module, torch.optim.Optimizer))}

    @classmethod
    def save(cls, runner):
        buffer, size = runner.replay_buffer, runner.replay_buffer.current_size
        state = {
            "total_steps": runner.total_steps,
            "noise_std": runner.noise_std,
            "evaluate_rewards": list(runner.evaluate_rewards),
            "agents": [
                {
                    "objects": {k: v.state_dict() for k, v in cls.objects_of(agent).items()},
                    "plain": {k: v for k, v in vars(agent).items() if isinstance(v, (int, float)) and not isinstance(v, bool)},
                }
                for agent in runner.agent_n
            ],
            "buffer": {
                "count": buffer.count,
                "current_size": size,
                "arrays": {k: [a[:size].copy() for a in v] for k, v in vars(buffer).items() if isinstance(v, list)},
            },
            "numpy": np.random.get_state(),
            "torch": torch.get_rng_state(),
            "envs": [env.env.unwrapped.np_random.bit_generator.state for env in cls.envs],
        }
        torch.save(state, CHECKPOINT + ".tmp")
        os.replace(CHECKPOINT + ".tmp", CHECKPOINT)

    @classmethod
    def restore(cls, runner):
        state = torch.load(CHECKPOINT, weights_only=False)  # written by this file's save: numpy arrays and states
        for agent, saved in zip(runner.agent_n, state["agents"]):
            for name, obj in cls.objects_of(agent).items():
                obj.load_state_dict(saved["objects"][name])
            vars(agent).update(saved["plain"])
        buffer, size = runner.replay_buffer, state["buffer"]["current_size"]
        for name, arrays in state["buffer"]["arrays"].items():
            for stored, saved in zip(getattr(buffer, name), arrays):
                stored[:size] = saved
        buffer.count, buffer.current_size = state["buffer"]["count"], size
        runner.total_steps, runner.noise_std = state["total_steps"], state["noise_std"]
        runner.evaluate_rewards = list(state["evaluate_rewards"])
        cls.set_generators(state)
        cls.saved = state
        print(f"make_env: resumed at step {state['total_steps']} from {CHECKPOINT}", flush=True)

    @classmethod
    def set_generators(cls, state):
        np.random.set_state(state["numpy"])
        torch.set_rng_state(state["torch"])
        for env, saved in zip(cls.envs, state["envs"]):
            env.env.unwrapped.np_random.bit_generator.state = saved
            env.seeded = True


class MultiAgentEnv:
    """One mpe2 parallel env behind the original particle envs' list API."""

    def __init__(self, scenario_name):
        if scenario_name not in TASKS:
            raise ValueError(f"make_env: no mpe2 task for {scenario_name!r} (known: {', '.join(TASKS)})")
        self.env = importlib.import_module(TASKS[scenario_name]).parallel_env(continuous_actions=True)
        self.agents = list(self.env.possible_agents)
        self.world = self.env.unwrapped.world
        self.n = len(self.agents)
        self.observation_space = [self.env.observation_space(a) for a in self.agents]
        dims = peer_action_dims(self.world)
        self.action_space = [spaces.Box(-1.0, 1.0, (d,), np.float32) for d in dims]
        self.seeded = False
        Resume.envs.append(self)

    def reset(self):
        Resume.on_reset(self, sys._getframe(1).f_locals.get("self"))  # the caller: the peer's Runner.run or evaluate_policy
        seed = None if self.seeded else int(np.random.randint(2**31))
        self.seeded = True
        obs, _ = self.env.reset(seed=seed)
        return [obs[a] for a in self.agents]

    def step(self, action_n):
        actions = {a: to_mpe2(u, agent, self.world) for a, u, agent in zip(self.agents, action_n, self.world.agents)}
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        obs_n = [obs[a] for a in self.agents]
        rewards_n, done_n = [rewards[a] for a in self.agents], [terminations[a] for a in self.agents]
        return obs_n, rewards_n, done_n, {"n": [infos[a] for a in self.agents]}

    def close(self):
        self.env.close()


def make_env(scenario_name, discrete=False):
    if discrete:
        raise ValueError("make_env: this shim gives the continuous actions only (discrete=False)")
    return MultiAgentEnv(scenario_name)
