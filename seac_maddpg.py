# docs and experiment results: docs/seac_maddpg.md
"""SEAC-MADDPG: Shared Experience Actor-Critic (Christianos, Schafer, Albrecht, NeurIPS 2020) moved onto MADDPG;
`diff maddpg.py seac_maddpg.py` is exactly the sharing.

For agent i and every other agent k, sigma_ik swaps slots i and k of the joint tuple (o, a, o'), so that agent k's
experience appears in agent i's place (in the flocking env each observation's list of the other agents is re-ordered
too, so the swapped observation is exactly what agent i would observe in agent k's place); sum_k runs over k != i:
    critic: MSE(Q_i(o, a), y_i) + lambda * sum_k MSE(Q_i(sigma o, sigma a), r_k + gamma (1 - term_k) Q'_i(sigma o', a~'))
            a~'_s = pi'_s((sigma o')_s) for every slot s: each agent acts by its own target policy in the swapped world
    actor:  -Q_i(o, a | a_i = pi_i(o_i)) - lambda * sum_k Q_i(sigma o, sigma a | slot i = pi_i((sigma o)_i))
With deterministic policies there is no importance ratio (as SEAC's off-policy sibling SEQL). `--seac-lambda`
(default 1, SEAC's seac_coef) weighs the shared terms; 0 gives exactly maddpg.py's update. Agents must share their
observation and action spaces and be at least 2 (refused otherwise); `--global-reward` is refused (the shared
terms learn the other agents' own rewards). Each MSE_k and Q_i term over another agent k's experience is
estimated on its own 1/(n - 1) slice of the minibatch (as SEQL splits its minibatch across the agents), so the
shared terms cost about one minibatch instead of n - 1; the own terms use the whole minibatch, as the parent. The
sharing is gathered for the whole minibatch at once: no Python loop over agent pairs.

MADDPG (Lowe et al. 2017) with local rewards is the base:

Per agent i: a decentralized tanh actor pi_i(o_i) and a centralized critic Q_i(o, a_1..a_n) with target copies.
    critic (eq. 1-2): (Q_i(o, a) - y_i)^2,  y_i = r_i + gamma (1 - terminated_i) Q'_i(o', pi'_1(o'_1)..pi'_n(o'_n))
    actor  (eq. 3):   -Q_i(o, a_1..pi_i(o_i)..a_n), the other agents' actions from the replay buffer
Truncation (time limit) is not termination: the target bootstraps through it. `--global-reward` trains every critic
on r_g = sum_j r_j (the paper's MADDPG-GR baseline).

The n agents' networks are held as stacked weights (one batched matmul per layer for all agents), and every agent's
critic input is built for the whole minibatch at once, so a training update has no Python loop over agents.
All agents share one minibatch per update (as in the original MADDPG code). Each update follows the paper's
Algorithm 1: actors, then critics, then soft target updates; with `--policy-frequency k` the actors and the targets
move only every k-th update (TD3's delay, the default 1 is MADDPG's every update).
`global_step` counts environment transitions: each vector step adds num_envs of them and makes `--updates-per-step`
updates, each on its own minibatch (at the default 1, `--num-envs 4` takes 4x fewer updates per transition than
`--num-envs 1`).
"""

import json
import math
import os
import pickle
import random
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import torch.optim as optim
import tyro
from torch.utils.tensorboard import SummaryWriter

import flocking_env


@dataclass
class Args:
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment (part of the run folder's name: no path separator)"""
    seed: int = 1
    """seed of the experiment, in [0, 2**31)"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=True`"""
    cuda: bool = True
    """if toggled, cuda will be enabled when available"""
    track: bool = False
    """if toggled, this experiment will be tracked with Weights and Biases (works offline with WANDB_MODE=offline)"""
    wandb_project_name: str = "mh-marl"
    """the wandb's project name"""
    wandb_entity: str | None = None
    """the entity (team) of wandb's project"""
    capture_video: bool = False
    """whether to save a GIF of one evaluation episode at every evaluation (to `videos/{run_name}`, printed)"""
    save_model: bool = False
    """whether to save the networks to `runs/{run_name}` at the end of training (or when a non-finite loss stops it)"""
    load_model: str | None = None
    """path of a model saved by `--save-model`: its networks initialise this run"""
    eval_only: bool = False
    """with `--load-model`: only evaluate the loaded actors (and render them with `--capture-video`), no training"""

    # Algorithm specific arguments
    env_id: str = flocking_env.ENV_ID
    """the environment: flocking_v0, or the module path of a PettingZoo parallel env with Box spaces"""
    env_kwargs: str = "{}"
    """a JSON dict of keyword arguments for the environment, e.g. '{"continuous_actions": true}'"""
    n_agents: int | None = None
    """number of agents of the flocking env (default 4); other envs take theirs from --env-kwargs"""
    total_timesteps: int = 300_000
    """total environment transitions of the experiment (summed over the num_envs environments)"""
    actor_learning_rate: float = 1e-3
    """the learning rate of the actors' optimizer"""
    critic_learning_rate: float = 1e-3
    """the learning rate of the critics' optimizer"""
    num_envs: int = 4
    """the number of parallel environments; each vector step adds num_envs transitions and makes --updates-per-step updates"""
    buffer_size: int = int(1e6)
    """the replay memory buffer size (transitions)"""
    gamma: float = 0.95
    """the discount factor gamma"""
    tau: float = 0.01
    """target smoothing coefficient"""
    batch_size: int = 256
    """the batch size of samples from the replay memory"""
    updates_per_step: int = 1
    """the number of updates per vector step, each on its own minibatch (K updates per num_envs transitions)"""
    hidden_size: int = 64
    """the width of every hidden layer of the actors and critics"""
    max_grad_norm: float | None = None
    """if set, each agent's gradient norm is clipped to this before every optimizer step, over all the networks that
    optimizer steps (its actor; its critic, twins together): torch.nn.utils.clip_grad_norm_ per agent; off by default"""
    exploration_noise: float = 0.1
    """the scale of the Gaussian exploration noise (times half the action range), in [0, 1]: above 1 most actions would
    be clipped to the bounds"""
    policy_frequency: int = 1
    """the frequency (in updates) of training the actors and updating the targets; 1 = every update, as MADDPG (at most
    the run's number of updates)"""
    learning_starts: int = 5_000
    """timestep to start learning (uniform random actions before it); it must leave at least one update"""
    global_reward: bool = False
    """not for SEAC: its shared terms learn the other agents' own rewards (refused)"""
    eval_frequency: int = 10_000
    """environment transitions between evaluations"""
    eval_episodes: int = 32
    """number of evaluation episodes (run in parallel, without exploration noise)"""
    final_eval_episodes: int | None = None
    """number of episodes of the evaluation after the last update (default: --eval-episodes)"""
    seac_lambda: float = 1.0
    """lambda of SEAC: the weight of the other agents' experience in each agent's critic and actor losses (0: the parent)"""


def check_args(args):
    """Exit with one line naming every bad argument ("; " between them), the first fault of each flag."""
    errors = {}  # flag -> what is wrong with it

    def refuse(name, reason):
        errors.setdefault(name, f"--{name.replace('_', '-')} {reason}")

    for name, value in vars(args).items():  # every float flag, a new one included
        if isinstance(value, float) and not math.isfinite(value):
            refuse(name, f"must be a finite number, got {value}")
    positive = ["batch_size", "buffer_size", "num_envs", "eval_frequency", "eval_episodes", "policy_frequency"]
    positive += ["actor_learning_rate", "critic_learning_rate"]
    positive += [] if args.final_eval_episodes is None else ["final_eval_episodes"]
    positive += ["updates_per_step", "hidden_size"]
    positive += [] if args.max_grad_norm is None else ["max_grad_norm"]
    for name in positive:
        if not getattr(args, name) > 0:
            refuse(name, f"must be > 0, got {getattr(args, name)}")
    if not 0 <= args.seed < 2**31:
        refuse("seed", f"must be in [0, 2**31), got {args.seed}")
    if not args.exp_name or "/" in args.exp_name or os.sep in args.exp_name:
        refuse("exp_name", f"must be a name without a path separator (it names the run folder), got {args.exp_name!r}")
    if not args.eval_only and not args.total_timesteps >= args.num_envs:
        refuse("total_timesteps", f"must be >= --num-envs ({args.num_envs}), got {args.total_timesteps}")
    if args.learning_starts < 0:
        refuse("learning_starts", f"must be >= 0, got {args.learning_starts}")
    if not args.eval_only and args.num_envs > 0 and args.total_timesteps >= args.num_envs:
        first, last = args.learning_starts // args.num_envs + 1, args.total_timesteps // args.num_envs  # updating iterations
        k = max(args.updates_per_step, 1)  # updates per iteration, numbered from 1 at iteration 1 (the loop's update_number)
        first_update, last_update = (first - 1) * k + 1, last * k
        if last < first:
            refuse("learning_starts", f"({args.learning_starts}) leaves no update in --total-timesteps {args.total_timesteps}")
        elif args.policy_frequency > 0 and last_update // args.policy_frequency * args.policy_frequency < first_update:
            updates = last_update - first_update + 1
            refuse(
                "policy_frequency", f"({args.policy_frequency}) falls on none of the {updates} updates: no actor would move"
            )
    if args.batch_size > args.buffer_size:
        refuse("batch_size", f"({args.batch_size}) must not exceed --buffer-size ({args.buffer_size})")
    if not 0 <= args.gamma <= 1:
        refuse("gamma", f"must be in [0, 1], got {args.gamma}")
    if not 0 < args.tau <= 1:
        refuse("tau", f"must be in (0, 1], got {args.tau}")
    if args.seac_lambda < 0:
        refuse("seac_lambda", f"must be >= 0, got {args.seac_lambda}")
    if args.global_reward:
        refuse("global_reward", "is not for SEAC: the shared terms train each critic on the other agents' own rewards")
    if not 0 <= args.exploration_noise <= 1:
        refuse("exploration_noise", f"must be in [0, 1] (times half the action range), got {args.exploration_noise}")
    if args.eval_only and args.load_model is None:
        refuse("eval_only", "needs --load-model PATH")
    if args.load_model is not None and os.path.isdir(args.load_model):
        refuse("load_model", f"{args.load_model} is a folder, not a model file")
    elif args.load_model is not None and not os.path.exists(args.load_model):
        refuse("load_model", f"no such file {args.load_model}")
    elif args.load_model is not None and not os.path.isfile(args.load_model):  # a FIFO would block, a device never end
        refuse("load_model", f"{args.load_model} is not a regular file")
    try:
        env_kwargs = json.loads(args.env_kwargs)
    except json.JSONDecodeError as err:
        env_kwargs = {}
        refuse("env_kwargs", f"is not valid JSON ({err.msg}): {args.env_kwargs}")
    if not isinstance(env_kwargs, dict):
        env_kwargs = {}
        refuse("env_kwargs", f"must be a JSON dict, got {args.env_kwargs}")
    if args.n_agents is not None and args.env_id != flocking_env.ENV_ID:
        refuse("n_agents", "is for the flocking env; set other envs' agents in --env-kwargs")
    elif args.n_agents is not None and env_kwargs.get("n_agents", args.n_agents) != args.n_agents:
        refuse("n_agents", f"({args.n_agents}) conflicts with --env-kwargs' n_agents ({env_kwargs['n_agents']}): give it once")
    if errors:
        sys.exit(f"{os.path.basename(__file__)}: error: {'; '.join(errors.values())}")


def make_env(args, num_envs, seed, capture_video=False):
    env_kwargs = json.loads(args.env_kwargs)
    if args.n_agents is not None:
        env_kwargs["n_agents"] = args.n_agents
    if capture_video:
        env_kwargs["render_mode"] = "rgb_array"
    try:
        envs = flocking_env.make_vec_env(args.env_id, num_envs, seed, env_kwargs)
    except (ValueError, TypeError) as err:
        sys.exit(f"{os.path.basename(__file__)}: error: {err}")
    if envs.n_agents < 2:
        sys.exit(f"{os.path.basename(__file__)}: error: sharing needs at least 2 agents, {args.env_id} has {envs.n_agents}")
    same = len(set(envs.obs_dims)) == 1 and len(set(envs.act_dims)) == 1
    same = same and (envs.action_low == envs.action_low[0]).all() and (envs.action_high == envs.action_high[0]).all()
    if not same:
        sys.exit(
            f"{os.path.basename(__file__)}: error: shared experience needs agents with identical observation and action "
            f"spaces; {args.env_id} has observation sizes {envs.obs_dims} and action sizes {envs.act_dims} (or other bounds)"
        )
    if args.batch_size < envs.n_agents - 1:
        sys.exit(f"{os.path.basename(__file__)}: error: --batch-size must be >= n_agents - 1 = {envs.n_agents - 1}")
    return envs


def check_memory(args, device):
    """Exit with one line, before the buffer, the networks or the flocking envs exist, when the memory that the run's
    sizes imply cannot fit this machine (flocking_env.machine_memory(); the GPU's too with --cuda). The estimate counts
    what grows with the sizes: the replay buffer (torch.zeros touches every page), two critics (TD3's twins; one in
    MADDPG, its room covers MH's expected actor) and the actors with targets, gradients and Adam's two moments, the
    minibatch's joint critic inputs, and the flocking envs' pairwise (episodes, n, n) arrays."""
    env_kwargs = json.loads(args.env_kwargs) | ({} if args.n_agents is None else {"n_agents": args.n_agents})
    if args.env_id in (flocking_env.ENV_ID, "flocking_env"):  # sized without being built: its arrays grow as n^2
        try:
            config = flocking_env.FlockingConfig.from_kwargs(**env_kwargs)
        except (ValueError, TypeError):
            return  # make_env reports the bad env argument
        n, obs_dim, act_dim = config.n_agents, config.obs_dim, 2
    else:
        envs = make_env(args, 1, args.seed)
        n, obs_dim, act_dim = envs.n_agents, envs.obs_dim, envs.act_dim
    final_episodes = args.eval_episodes if args.final_eval_episodes is None else args.final_eval_episodes
    transitions = 0 if args.eval_only else min(args.buffer_size, args.total_timesteps)  # what the buffer can ever hold
    h = args.hidden_size
    critic = n * (n * (obs_dim + act_dim) * h + h * h + h + 2 * h + 1)  # per agent: fc1 to fc3 with biases
    actor = n * (obs_dim * h + h * h + h * act_dim + 2 * h + act_dim)
    parts = {  # bytes, float32
        "replay buffer": 4 * transitions * n * (2 * obs_dim + act_dim + 2),
        "networks": 4 * 5 * (2 * critic + actor),  # weights, targets, gradients, Adam's two moments
        "minibatch": 4 * 4 * n * args.batch_size * n * (obs_dim + act_dim),  # observations, next ones, actions (x2)
    }
    # the flocking envs' pairwise (episode, agent, other agent) arrays at a step's peak, as the env itself estimates them
    episodes = args.num_envs + args.eval_episodes + final_episodes
    parts["envs"] = flocking_env.step_memory(episodes, n) if args.env_id in (flocking_env.ENV_ID, "flocking_env") else 0
    learner = parts["replay buffer"] + parts["networks"] + parts["minibatch"]
    if device.type == "cuda":
        fits = {"memory": (parts["envs"], flocking_env.machine_memory(), "this machine")}
        fits["GPU memory"] = (learner, torch.cuda.get_device_properties(device).total_memory, "the GPU")
    else:
        fits = {"memory": (learner + parts["envs"], flocking_env.machine_memory(), "this machine")}
    gib = 2**30
    for kind, (needed, available, where) in fits.items():
        if needed > available:
            detail = ", ".join(f"{name} {size / gib:.1f} GiB" for name, size in parts.items())
            sys.exit(
                f"{os.path.basename(__file__)}: error: this run needs about {needed / gib:.1f} GiB of {kind} ({detail}; "
                f"{n} agents, observations of {obs_dim}) but {where} has {available / gib:.1f} GiB: lower --n-agents, "
                "--buffer-size, --batch-size or the episode counts"
            )


class StackedLinear(nn.Module):
    """n independent linear layers applied in one batched matmul: (n, batch, in) -> (n, batch, out)."""

    def __init__(self, n, in_features, out_features):
        super().__init__()
        bound = 1 / np.sqrt(in_features)  # nn.Linear's default initialisation, per agent
        self.weight = nn.Parameter(torch.empty(n, in_features, out_features).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(n, 1, out_features).uniform_(-bound, bound))

    def forward(self, x):
        return torch.baddbmm(self.bias, x, self.weight)


class QNetwork(nn.Module):
    """The n centralized critics: each agent's joint (observation, action) input (n, B, in) -> Q values (n, B)."""

    def __init__(self, envs, hidden_size=64):
        super().__init__()
        n = envs.n_agents
        self.fc1 = StackedLinear(n, n * (envs.obs_dim + envs.act_dim), hidden_size)
        self.fc2 = StackedLinear(n, hidden_size, hidden_size)
        self.fc3 = StackedLinear(n, hidden_size, 1)

    def forward(self, x, a):
        x = F.relu(self.first_layer(x, a), inplace=True)
        x = F.relu(self.fc2(x), inplace=True)
        return self.fc3(x).squeeze(-1)

    def first_layer(self, x, a):
        """fc1 on [x, a], in two parts: a pass that needs gradients only for a (the actors') skips x's wide part."""
        split = x.shape[-1]
        return torch.baddbmm(self.fc1.bias, x, self.fc1.weight[:, :split]).add_(torch.bmm(a, self.fc1.weight[:, split:]))


class Actor(nn.Module):
    """The n decentralized actors: observations (n, B, obs_dim) -> actions (n, B, act_dim) within each Box."""

    def __init__(self, envs, hidden_size=64):
        super().__init__()
        n = envs.n_agents
        self.fc1 = StackedLinear(n, envs.obs_dim, hidden_size)
        self.fc2 = StackedLinear(n, hidden_size, hidden_size)
        self.fc_mu = StackedLinear(n, hidden_size, envs.act_dim)
        low, high = torch.as_tensor(envs.action_low), torch.as_tensor(envs.action_high)  # (n, act_dim)
        self.register_buffer("action_scale", ((high - low) / 2.0)[:, None, :])
        self.register_buffer("action_bias", ((high + low) / 2.0)[:, None, :])

    def forward(self, x):
        x = F.relu(self.fc1(x), inplace=True)
        x = F.relu(self.fc2(x), inplace=True)
        x = torch.tanh(self.fc_mu(x))
        return x * self.action_scale + self.action_bias


def joint(x):
    """Every critic's joint input from per-agent tensors: (n, B, d) -> (n, B, n * d), the same for all critics."""
    n, batch, _ = x.shape
    return x.transpose(0, 1).reshape(batch, -1).expand(n, -1, -1)


def joint_with_own(x, own):
    """Like joint(x), with slot i of critic i's input taken from own[i]: (n, B, d), (n, B, d) -> (n, B, n * d)."""
    n, batch, _ = x.shape
    own_slot = torch.eye(n, dtype=torch.bool, device=x.device)[:, :, None, None]  # (critic, slot, 1, 1)
    return torch.where(own_slot, own[None], x[None]).transpose(1, 2).reshape(n, batch, -1)


class SharedExperience(NamedTuple):
    """SEAC's shared experience: for each critic i, the minibatch under every swap sigma_ik (k != i in index order),
    the m-th other agent k on the m-th of n - 1 equal slices of the minibatch (s = batch // (n - 1) samples each, as
    SEQL splits its minibatch across the agents' experience), the slices folded into the batch axis. Joint tensors,
    as the critics read them."""

    observations: torch.Tensor  # (n_agents, (n_agents - 1) * s, n_agents * obs_dim)
    actions: torch.Tensor  # (n_agents, (n_agents - 1) * s, n_agents * act_dim)
    next_observations: torch.Tensor  # (n_agents, (n_agents - 1) * s, n_agents * obs_dim)
    rewards: torch.Tensor  # (n_agents, (n_agents - 1) * s): agent k's reward
    terminations: torch.Tensor  # (n_agents, (n_agents - 1) * s): agent k's termination


def swap_index(envs, device):
    """The swaps sigma_ik of agents i and k, for every ordered pair (i, k != i), as gather indices into flat joint
    observations (n * obs_dim) and actions (n * act_dim): obs_index (n, n - 1, n * obs_dim), act_index
    (n, n - 1, n * act_dim), and partner (n, n - 1), the k of each pair.

    In the world where agents i and k exchange their states, slot s holds what agent sigma(s) held. Where the env says
    how its observations list the other agents (envs.others_columns: the others in index order, skipping the
    observer, as the flocking env does), each observation's entries about the others are re-ordered too, so every
    slot sees exactly what its agent would observe in the swapped world; otherwise (None) an observation is moved
    as it is. Built once with Python loops; update() only gathers."""
    n, obs_dim, act_dim, columns = envs.n_agents, envs.obs_dim, envs.act_dim, envs.others_columns
    obs_index = np.zeros((n, n - 1, n * obs_dim), np.int64)
    act_index = np.zeros((n, n - 1, n * act_dim), np.int64)
    partner = np.zeros((n, n - 1), np.int64)
    for i in range(n):
        for m, k in enumerate(j for j in range(n) if j != i):
            sigma = np.arange(n)
            sigma[[i, k]] = k, i
            partner[i, m] = k
            for s in range(n):
                source = np.arange(obs_dim)  # the columns of o_sigma(s) that make up slot s's observation
                if columns is not None:
                    others_of_slot = [j for j in range(n) if j != s]
                    others_of_source = [j for j in range(n) if j != sigma[s]]
                    for position, j in enumerate(others_of_slot):  # the agent now in slot j is sigma(j)
                        source[columns[position]] = columns[others_of_source.index(sigma[j])]
                obs_index[i, m, s * obs_dim : (s + 1) * obs_dim] = sigma[s] * obs_dim + source
                act_index[i, m, s * act_dim : (s + 1) * act_dim] = sigma[s] * act_dim + np.arange(act_dim)
    return tuple(torch.as_tensor(x, device=device) for x in (obs_index, act_index, partner))


def shared_experience(data, swaps):
    """The minibatch under every swap sigma_ik, for each critic i, with agent k's reward and termination; the m-th
    other agent's swap takes the m-th slice of the minibatch, so the shared terms cost about one minibatch, not n - 1."""
    obs_index, act_index, partner = swaps
    n, batch = data.rewards.shape
    s = batch // (n - 1)
    pair = torch.arange(n - 1, device=partner.device)

    def slices(x):  # (n, B, ...) -> (n, n - 1, s, ...): slice m of the minibatch for the m-th other agent
        return x[:, : (n - 1) * s].unflatten(1, (n - 1, s))

    def swapped(x, index):  # per-agent (n, B, d) -> (n, (n - 1) * s, n * d)
        joint_slices = slices(joint(x))[0].expand(n, -1, -1, -1)  # (n, n - 1, s, n * d), the same for every critic
        return torch.gather(joint_slices, 3, index[:, :, None].expand(-1, -1, s, -1)).flatten(1, 2)

    return SharedExperience(
        observations=swapped(data.observations, obs_index),
        actions=swapped(data.actions, act_index),
        next_observations=swapped(data.next_observations, obs_index),
        rewards=slices(data.rewards)[partner, pair].flatten(1),
        terminations=slices(data.terminations)[partner, pair].flatten(1),
    )


def per_slot(x):
    """Critic-major joint tensors (n, B', n * d) -> the rows of each slot, for the stacked actors: (n, n * B', d)."""
    n = x.shape[0]
    return x.unflatten(-1, (n, -1)).permute(2, 0, 1, 3).reshape(n, -1, x.shape[-1] // n)


def per_critic(x):
    """The inverse of per_slot: (n, n * B', d) -> (n, B', n * d)."""
    n = x.shape[0]
    return x.unflatten(1, (n, -1)).permute(1, 2, 0, 3).flatten(2)


def own_slot(x):
    """Slot i of critic i's joint tensor: (n, B', n * d) -> (n, B', d)."""
    agents = torch.arange(x.shape[0], device=x.device)
    return x.unflatten(-1, (x.shape[0], -1))[agents, :, agents]


def with_own_slot(x, own):
    """Critic i's joint tensor (n, B', n * d) with slot i taken from own[i]: own (n, B', d) -> (n, B', n * d)."""
    n = own.shape[0]
    own_slot_mask = torch.eye(n, dtype=torch.bool, device=own.device)[:, None, :, None]  # (critic, 1, slot, 1)
    return torch.where(own_slot_mask, own[:, :, None], x.unflatten(-1, (n, -1))).flatten(2)


class ReplayBufferSamples(NamedTuple):
    """A minibatch, agent-major: observations (n, B, obs_dim), actions (n, B, act_dim), rewards (n, B), ..."""

    observations: torch.Tensor
    actions: torch.Tensor
    next_observations: torch.Tensor
    rewards: torch.Tensor
    terminations: torch.Tensor


class ReplayBuffer:
    """Transitions of all agents, stored as tensors of shape (buffer_size, n_agents, ...); samples are agent-major."""

    def __init__(self, buffer_size, envs, device, seed):
        n, self.size, self.pos, self.buffer_size = envs.n_agents, 0, 0, buffer_size
        self.observations = torch.zeros((buffer_size, n, envs.obs_dim), device=device)
        self.next_observations = torch.zeros((buffer_size, n, envs.obs_dim), device=device)
        self.actions = torch.zeros((buffer_size, n, envs.act_dim), device=device)
        self.rewards = torch.zeros((buffer_size, n), device=device)
        self.terminations = torch.zeros((buffer_size, n), device=device)
        self.rng = np.random.default_rng(seed)
        self.device = device

    def add(self, obs, next_obs, actions, rewards, terminations):
        idx = (self.pos + np.arange(len(obs))) % self.buffer_size
        for storage, value in zip(
            (self.observations, self.next_observations, self.actions, self.rewards, self.terminations),
            (obs, next_obs, actions, rewards, terminations),
        ):
            storage[idx] = torch.as_tensor(value, dtype=torch.float32, device=self.device)
        self.pos = (self.pos + len(obs)) % self.buffer_size
        self.size = min(self.size + len(obs), self.buffer_size)

    def sample(self, batch_size):
        idx = torch.as_tensor(self.rng.integers(0, self.size, size=batch_size), device=self.device)
        return ReplayBufferSamples(
            observations=self.observations[idx].transpose(0, 1),
            actions=self.actions[idx].transpose(0, 1),
            next_observations=self.next_observations[idx].transpose(0, 1),
            rewards=self.rewards[idx].T,
            terminations=self.terminations[idx].T,
        )


def check_finite(name, value):
    """Raise FloatingPointError naming the quantity and the first agent whose entry of value (n_agents,) is not finite
    (a single entry is a quantity shared by all agents). update() calls it on every loss before the optimizer step
    that would use it, so no NaN ever reaches the weights."""
    finite = torch.isfinite(value)
    if not finite.all():
        agent = int((~finite).nonzero()[0, 0])
        whose = f"of agent {agent}" if len(value) > 1 else "(shared by all agents)"
        raise FloatingPointError(f"non-finite {name} {whose} ({value[agent].item()})")


def clip_grad_norm_per_agent(parameters, max_norm):
    """torch.nn.utils.clip_grad_norm_ for each agent on its own: every parameter holds the agents' weights stacked along
    dim 0, and agent i's gradient norm is over its slice [i] of all of them (a network of one slice, DE's global critic,
    is clipped as one). Each agent's slices are scaled by clamp(max_norm / (norm_i + 1e-6), max=1.0), as clip_grad_norm_
    scales a network's gradients; max_norm None (the default) does nothing."""
    if max_norm is None:
        return
    grads = [p.grad for p in parameters if p.grad is not None]
    per_tensor = torch.stack([torch.linalg.vector_norm(g.flatten(1), dim=1) for g in grads])  # (tensors, n_agents)
    scale = (max_norm / (torch.linalg.vector_norm(per_tensor, dim=0) + 1e-6)).clamp(max=1.0)  # (n_agents,)
    for g in grads:
        g.mul_(scale.view(-1, *(1,) * (g.dim() - 1)))


def update(
    data,
    actor,
    qf1,
    target_actor,
    qf1_target,
    actor_optimizer,
    q_optimizer,
    swaps,
    args,
    update_actor,
):
    """One training update of all agents on a minibatch, in the order of Algorithm 1; returns per-agent logs.
    The actors and the targets move only when update_actor (every policy_frequency updates)."""
    n_agents = data.rewards.shape[0]
    rewards = data.rewards.sum(0, keepdim=True).expand(n_agents, -1) if args.global_reward else data.rewards
    logs = {}
    # every other agent k's transition in agent i's slot, on a slice of the minibatch (none at lambda 0)
    shared = shared_experience(data, swaps) if args.seac_lambda > 0 else None

    if update_actor:
        # actors (eq. 3): each agent's own action from its actor, the others' from the buffer
        qf1.requires_grad_(False)  # only the actors move here: no gradients for the critics' weights
        pi = actor(data.observations)  # (n_agents, batch, act_dim)
        q_own = qf1(joint(data.observations), joint_with_own(data.actions, pi))  # (n_agents, batch)
        actor_loss = -q_own.mean(1)  # (n_agents,)
        check_finite("losses/actor_loss", actor_loss)
        actor_shared_loss = torch.zeros_like(actor_loss)
        if args.seac_lambda > 0:  # lambda 0 is the parent exactly, at its cost and random stream
            # shared experience: agent i's actor in agent k's place, its action in slot i of the swapped joint action
            pi_shared = actor(own_slot(shared.observations))  # (n_agents, (n_agents - 1) * s, act_dim)
            q_shared = qf1(shared.observations, with_own_slot(shared.actions, pi_shared))
            actor_shared_loss = -q_shared.unflatten(1, (n_agents - 1, -1)).mean(2).sum(1)  # (n_agents,): summed over k
            check_finite("seac/actor_shared_loss", actor_shared_loss)
        seac_actor_loss = actor_loss + args.seac_lambda * actor_shared_loss
        actor_optimizer.zero_grad()
        seac_actor_loss.sum().backward()
        clip_grad_norm_per_agent(actor.parameters(), args.max_grad_norm)
        actor_optimizer.step()
        qf1.requires_grad_(True)
        logs["losses/actor_loss"] = actor_loss.detach()
        logs["seac/actor_shared_loss"] = actor_shared_loss.detach()
        logs["seac/actor_loss"] = seac_actor_loss.detach()

    # critics (eq. 1-2)
    with torch.no_grad():
        next_actions = target_actor(data.next_observations)
        qf1_next_target = qf1_target(joint(data.next_observations), joint(next_actions))
        next_q_value = rewards + args.gamma * (1 - data.terminations) * qf1_next_target  # (n_agents, batch)
    qf1_a_values = qf1(joint(data.observations), joint(data.actions))
    qf1_loss = F.mse_loss(qf1_a_values, next_q_value, reduction="none").mean(1)  # (n_agents,)
    check_finite("losses/qf1_loss", qf1_loss)  # a non-finite Q value or target makes its loss non-finite

    # shared experience: critic i also learns agent k's transitions in its slot, with agent k's reward; in the swapped
    # world every agent acts by its own target policy on what it would observe there
    qf1_shared_loss = torch.zeros_like(qf1_loss)
    if args.seac_lambda > 0:
        with torch.no_grad():
            shared_next_actions = target_actor(per_slot(shared.next_observations))  # every slot's agent, all pairs at once
            shared_next_actions = per_critic(shared_next_actions)  # (n_agents, (n_agents - 1) * s, n_agents * act_dim)
            qf1_next_target_shared = qf1_target(shared.next_observations, shared_next_actions)
            next_q_value_shared = shared.rewards + args.gamma * (1 - shared.terminations) * qf1_next_target_shared
        qf1_a_values_shared = qf1(shared.observations, shared.actions)
        qf1_shared_loss = F.mse_loss(qf1_a_values_shared, next_q_value_shared, reduction="none")
        qf1_shared_loss = qf1_shared_loss.unflatten(1, (n_agents - 1, -1)).mean(2).sum(1)  # (n_agents,): summed over k
        check_finite("seac/qf1_shared_loss", qf1_shared_loss)
    q_optimizer.zero_grad()
    (qf1_loss + args.seac_lambda * qf1_shared_loss).sum().backward()
    clip_grad_norm_per_agent(qf1.parameters(), args.max_grad_norm)
    q_optimizer.step()
    logs["losses/qf1_values"] = qf1_a_values.detach().mean(1)
    logs["losses/qf1_loss"] = qf1_loss.detach()
    logs["seac/qf1_shared_loss"] = qf1_shared_loss.detach()

    if update_actor:
        # update the target networks
        with torch.no_grad():
            for param, target_param in zip(actor.parameters(), target_actor.parameters()):
                target_param.lerp_(param, args.tau)
            for param, target_param in zip(qf1.parameters(), qf1_target.parameters()):
                target_param.lerp_(param, args.tau)
    return logs


def check_actions(actions):
    """Raise FloatingPointError naming the first agent whose action (num_envs, n_agents, act_dim) is not finite: an
    optimizer step on a finite loss can still leave non-finite weights (a huge learning rate); the env must not act."""
    bad = ~np.isfinite(actions)
    if bad.any():
        agent = int(np.argwhere(bad)[0, 1])
        raise FloatingPointError(f"non-finite actions of agent {agent} ({actions[:, agent][bad[:, agent]][0]})")


def evaluate(actor, envs, device, seed, capture_video=False):
    """One episode in each of the envs' copies without exploration noise.

    Returns the mean over episodes of the mean over agents of each agent's episode return, the success rate
    (nan for envs without one) and, with capture_video, the frames of the first copy's episode.
    """
    obs = envs.reset(seed=seed)
    returns, successes = np.zeros(envs.num_envs), np.zeros(envs.num_envs)
    finished = np.zeros(envs.num_envs, dtype=bool)
    frames = [envs.render(0)] if capture_video else []
    while not finished.all():
        with torch.no_grad():
            actions = actor(torch.as_tensor(obs, device=device).transpose(0, 1)).transpose(0, 1).cpu().numpy()
        check_actions(actions)
        obs, _, _, _, infos = envs.step(actions)
        episode = infos["episode"]
        new = episode["done"] & ~finished
        returns[new] = episode["return"][new].mean(axis=-1)
        successes[new] = episode["success"][new]
        if capture_video and not finished[0]:
            frames.append(envs.render(0))
        finished |= episode["done"]
    return returns.mean(), successes.mean(), frames


def model_signature(args, envs):
    """What a saved model is valid for: the script that wrote it, the env and its agents' sizes."""
    return {
        "algorithm": os.path.basename(__file__),
        "env_id": args.env_id,
        "n_agents": envs.n_agents,
        "obs_dim": envs.obs_dim,
        "act_dim": envs.act_dim,
    }


def save_checkpoint(path, networks, args, envs):
    """Write the networks' weights and what they are valid for, atomically: to a temporary file in the same folder,
    renamed over path once complete, so an interrupted save never leaves a half-written model where a good one was."""
    checkpoint = {"signature": model_signature(args, envs), "args": vars(args)}
    checkpoint |= {name: network.state_dict() for name, network in networks.items()}
    fd, tmp_path = tempfile.mkstemp(dir=os.path.dirname(path) or ".", prefix=".saving-", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(checkpoint, f)
        os.replace(tmp_path, path)
    except BaseException:
        os.unlink(tmp_path)
        raise


def load_checkpoint(path, networks, args, envs, device):
    """Load a model written by save_checkpoint into networks, or exit with one line saying what is wrong with the file.
    torch.load keeps weights_only=True: a file that would need arbitrary code unpickled is refused, never run."""

    def fail(reason):
        sys.exit(f"{os.path.basename(__file__)}: error: --load-model {path}: {reason}")

    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as err:  # unreadable: no permission, an I/O error
        fail(f"cannot read it ({err.strerror})")
    if not head:
        fail("the file is empty")
    try:
        with warnings.catch_warnings():  # torch warns in two lines about a plain pickle's protocol: the refusal says it all
            warnings.simplefilter("ignore", UserWarning)
            checkpoint = torch.load(path, map_location=device, weights_only=True)
    except pickle.UnpicklingError as err:  # the weights-only unpickler: a global it will not import, or no pickle at all
        if "Unsupported global" in str(err) or "GLOBAL" in str(err):
            fail("it holds objects other than weights and plain values; refusing to unpickle them")
        fail("not a torch model file")
    except Exception:  # torch raises RuntimeError, EOFError, ValueError, ... on damaged archives
        fail("truncated or corrupt (not a complete torch archive)" if head == b"PK\x03\x04" else "not a torch model file")
    if not isinstance(checkpoint, dict) or not isinstance(checkpoint.get("signature"), dict):
        fail("not a model saved by --save-model")
    saved, wanted = checkpoint["signature"], model_signature(args, envs)
    if saved.get("algorithm") != wanted["algorithm"]:
        fail(f"saved by {saved.get('algorithm')}, not by {wanted['algorithm']}")
    if saved != wanted:
        describe = "{env_id} with {n_agents} agents (obs_dim {obs_dim}, act_dim {act_dim})".format
        fail(f"saved for {describe(**(dict.fromkeys(wanted, '?') | saved))}, but this run has {describe(**wanted)}")
    try:
        for name, network in networks.items():
            for key, tensor in network.state_dict().items():  # load_state_dict would cast another dtype (complex: a warning)
                saved_tensor = checkpoint[name].get(key)
                if isinstance(saved_tensor, torch.Tensor) and saved_tensor.dtype != tensor.dtype:
                    fail(f"damaged: {name} {key} is {saved_tensor.dtype}, not {tensor.dtype}")
            network.load_state_dict(checkpoint[name])
    except (KeyError, RuntimeError, TypeError, AttributeError) as err:  # keys, shapes, or not a dict of tensors
        fail(f"its weights do not fit this script's networks ({type(err).__name__}: {str(err).splitlines()[0]})")
    for name, network in networks.items():
        for key, tensor in network.state_dict().items():
            if tensor.is_floating_point() and not torch.isfinite(tensor).all():
                fail(f"damaged: {name} {key} holds NaN or inf")
    try:
        saved_kwargs = dict(json.loads(checkpoint["args"]["env_kwargs"]))
    except (KeyError, TypeError, ValueError):  # a file without its args: nothing to compare
        return
    run_kwargs = json.loads(args.env_kwargs)
    keys = sorted((saved_kwargs.keys() | run_kwargs.keys()) - {"n_agents"})  # the agents are in the signature
    changed = [key for key in keys if saved_kwargs.get(key) != run_kwargs.get(key)]
    if changed:  # evaluating a policy in another setting is legitimate: say so and go on
        what = ", ".join(f"{key} {saved_kwargs.get(key, 'default')} -> {run_kwargs.get(key, 'default')}" for key in changed)
        print(f"{os.path.basename(__file__)}: note: --load-model {path} was saved with other env kwargs: {what}")


if __name__ == "__main__":
    args = tyro.cli(Args)
    check_args(args)
    run_name = f"{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}"

    # TRY NOT TO MODIFY: seeding
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic

    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    check_memory(args, device)

    # env setup
    envs = make_env(args, args.num_envs, args.seed)
    eval_seed = args.seed + 100_000  # the same evaluation episodes at every evaluation, none of them seen in training
    eval_envs = make_env(args, args.eval_episodes, eval_seed, args.capture_video)

    # ALGO LOGIC: initialize agent here:
    actor = Actor(envs, args.hidden_size).to(device)
    qf1 = QNetwork(envs, args.hidden_size).to(device)
    networks = {  # what --save-model writes and --load-model reads
        "actor": actor,
        "qf1": qf1,
    }
    if args.load_model is not None:
        load_checkpoint(args.load_model, networks, args, envs, device)
    swaps = swap_index(envs, device)  # SEAC's agent swaps, as gather indices
    target_actor = Actor(envs, args.hidden_size).to(device)
    qf1_target = QNetwork(envs, args.hidden_size).to(device)
    target_actor.load_state_dict(actor.state_dict())
    qf1_target.load_state_dict(qf1.state_dict())
    q_optimizer = optim.Adam(qf1.parameters(), lr=args.critic_learning_rate, fused=True)
    actor_optimizer = optim.Adam(actor.parameters(), lr=args.actor_learning_rate, fused=True)

    # TRY NOT TO MODIFY: the output folders, made before any evaluation or update: a file in the way stops the run now
    folders = [f"videos/{run_name}"] if args.capture_video else []
    folders += [] if args.eval_only else [f"runs/{run_name}"]  # the logs, the saved model
    for folder in folders:
        try:
            os.makedirs(folder, exist_ok=True)
        except OSError as err:
            sys.exit(f"{os.path.basename(__file__)}: error: cannot create {folder} ({err.strerror})")

    if args.eval_only:
        try:
            eval_return, eval_success, frames = evaluate(actor, eval_envs, device, eval_seed, args.capture_video)
        except FloatingPointError as err:
            sys.exit(f"{os.path.basename(__file__)}: error: --load-model {args.load_model}: its actors give {err}")
        print(f"eval_only: {args.eval_episodes} episodes, eval_return={eval_return:.2f}, eval_success_rate={eval_success:.2f}")
        if args.capture_video:
            flocking_env.save_video(frames, f"videos/{run_name}/eval.gif")
            print(f"video saved to videos/{run_name}/eval.gif")
        sys.exit(0)

    if args.track:
        import wandb

        wandb.init(
            project=args.wandb_project_name,
            entity=args.wandb_entity,
            sync_tensorboard=True,
            config=vars(args),
            name=run_name,
            save_code=True,
        )
    writer = SummaryWriter(f"runs/{run_name}")
    writer.add_text(
        "hyperparameters",
        "|param|value|\n|-|-|\n%s" % ("\n".join([f"|{key}|{value}|" for key, value in vars(args).items()])),
    )

    model_path = f"runs/{run_name}/{args.exp_name}.cleanrl_model"
    rb = ReplayBuffer(min(args.buffer_size, args.total_timesteps), envs, device, args.seed)  # no room the run cannot fill
    action_low, action_high = envs.action_low, envs.action_high  # (n_agents, act_dim)
    start_time = time.time()

    # TRY NOT TO MODIFY: start the game
    learning_start = None  # (time, global_step) of the first update
    try:
        obs = envs.reset(seed=args.seed)
        for iteration in range(1, args.total_timesteps // args.num_envs + 1):
            global_step = iteration * args.num_envs  # environment transitions so far, this step's included
            # ALGO LOGIC: put action logic here
            if global_step <= args.learning_starts:
                actions = np.random.uniform(action_low, action_high, (args.num_envs,) + action_low.shape)
            else:
                with torch.no_grad():
                    actions = actor(torch.as_tensor(obs, device=device).transpose(0, 1))
                    actions += torch.normal(0, actor.action_scale.expand_as(actions) * args.exploration_noise)
                    actions = actions.transpose(0, 1).cpu().numpy().clip(action_low, action_high)
                check_actions(actions)

            # TRY NOT TO MODIFY: execute the game and log data.
            next_obs, rewards, terminations, truncations, infos = envs.step(actions)

            # TRY NOT TO MODIFY: record rewards for plotting purposes
            episode = infos["episode"]
            for env_idx in np.flatnonzero(episode["done"]):
                writer.add_scalar("charts/episodic_return", episode["return"][env_idx].mean(), global_step)
                writer.add_scalar("charts/episodic_length", episode["length"][env_idx], global_step)
                if envs.is_flocking:
                    writer.add_scalar("charts/success_rate", episode["success"][env_idx], global_step)

            # TRY NOT TO MODIFY: save data to replay buffer; the final observation of a finished episode is its next_obs
            rb.add(obs, infos["final_obs"], actions, rewards, terminations)

            # TRY NOT TO MODIFY: CRUCIAL step easy to overlook
            obs = next_obs

            # ALGO LOGIC: training.
            if global_step > args.learning_starts:
                if global_step - args.num_envs <= args.learning_starts:  # the first update: the ETA's speed counts from here
                    learning_start = (time.time(), global_step)
                for k in range(args.updates_per_step):  # each update on its own minibatch
                    update_number = (iteration - 1) * args.updates_per_step + k + 1  # = iteration at one per step
                    data = rb.sample(args.batch_size)
                    update_actor = update_number % args.policy_frequency == 0
                    logs = update(
                        data,
                        actor,
                        qf1,
                        target_actor,
                        qf1_target,
                        actor_optimizer,
                        q_optimizer,
                        swaps,
                        args,
                        update_actor,
                    )
                if iteration % 100 == 0:  # the last update's logs
                    for tag, value in logs.items():
                        writer.add_scalar(tag, value.mean().item(), global_step)
                    writer.add_scalar("charts/SPS", int(global_step / (time.time() - start_time)), global_step)

            if global_step // args.eval_frequency > (global_step - args.num_envs) // args.eval_frequency:
                eval_return, eval_success, frames = evaluate(actor, eval_envs, device, eval_seed, args.capture_video)
                writer.add_scalar("eval/episodic_return", eval_return, global_step)
                if envs.is_flocking:
                    writer.add_scalar("eval/success_rate", eval_success, global_step)
                sps = int(global_step / (time.time() - start_time))
                print(
                    f"global_step={global_step}, SPS={sps}, eval_return={eval_return:.2f}, "
                    f"eval_success_rate={eval_success:.2f}"
                )
                if args.capture_video:
                    flocking_env.save_video(frames, f"videos/{run_name}/eval_{global_step}.gif")
                    print(f"video saved to videos/{run_name}/eval_{global_step}.gif")
                if learning_start is not None and global_step > learning_start[1]:  # once, at the training speed so far
                    speed = (global_step - learning_start[1]) / (time.time() - learning_start[0])
                    left = (args.total_timesteps - global_step) / speed  # seconds
                    when = f"{left / 60:.0f} min" if left < 3600 else f"{left / 3600:.1f} h ({left / 86400:.1f} days)"
                    print(f"eta: {args.total_timesteps - global_step} transitions left at {speed:.0f}/s: about {when}")
                    learning_start = None

        # one more evaluation after the last update (a run shorter than --eval-frequency has no other)
        final_episodes = args.eval_episodes if args.final_eval_episodes is None else args.final_eval_episodes
        final_envs = eval_envs if final_episodes == args.eval_episodes else make_env(args, final_episodes, eval_seed)
        eval_return, eval_success, _ = evaluate(actor, final_envs, device, eval_seed)
        writer.add_scalar("eval/final_return", eval_return, global_step)
        if envs.is_flocking:
            writer.add_scalar("eval/final_success_rate", eval_success, global_step)
        print(
            f"final_eval: global_step={global_step}, episodes={final_episodes}, eval_return={eval_return:.2f}, "
            f"eval_success_rate={eval_success:.2f}"
        )
    except FloatingPointError as err:  # stop at once: no non-finite number reaches the weights or the env
        writer.close()
        saved = ""
        if args.save_model and all(torch.isfinite(p).all() for net in networks.values() for p in net.parameters()):
            save_checkpoint(model_path, networks, args, envs)
            saved = f", the weights (all finite) saved to {model_path}"
        elif args.save_model:
            saved = ", the weights are not finite: not saved"
        sys.exit(f"{os.path.basename(__file__)}: error: {err} at global_step {global_step}: stopped (logs flushed{saved})")

    if args.save_model:
        save_checkpoint(model_path, networks, args, envs)
        print(f"model saved to {model_path}")

    writer.close()
