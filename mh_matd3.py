# docs and experiment results: docs/matd3.md
"""MH-MATD3: Mutual-Help MARL (Qiu et al., ICASSP 2023) built on MATD3; `diff matd3.py mh_matd3.py` is what it adds.

Each agent i also learns an expected-action policy mu_i(o) -> the actions it expects of every other agent, and
selectively imitates what the others expect of it:
    expected (eq. 4): -Q_i(o, a_i = pi_i(o_i), a_-i = mu_i(o)), only mu_i is updated by it
    help     (eq. 5): mean_batch 1/(n-1) sum_{j != i} ||pi_i(o_i) - mu_j(o, i)||_2 * gate_ij,
                      gate_ij = step(Q_i(o, a_i = mu_j(o, i)) + eta - Q_i(o, a_i = pi_i(o_i))), step(x) = 1 if x > 0 else 0
    actor    (eq. 6): L_actor_i + alpha_i * L_help_i,  alpha_i = beta * mean_batch |Q_i(o, a_i = pi_i(o_i))| (eq. 7, detached)
The other agents' actions inside Q_i come from the buffer; the gate and mu_j(o, i) carry no gradient. mu_i reads the
joint observation, has tanh outputs in the other agents' Boxes, no target network, and uses the actor learning rate.
Ablations (the paper's Fig. 3): `--beta 0` is "no help" (= maddpg.py), `--no-selectivity` (every gate 1),
`--no-marl` (drop L_actor_i from eq. 6). Ours, not the paper's, off by default: `--alpha-from-grad`
(alpha_i = beta * mean_batch ||dQ_i/da_i|| at pi_i, the help force measured against the policy gradient).
Update order per step (Algorithm 1): expected actions of the others, actors (eq. 6), critics, expected-action
policies (eq. 4, with the updated actor and critic), soft target updates. All agents update at once, so every agent's
help loss uses the others' mu_j from before this step's eq. 4 update.
On MATD3 the gate, alpha_i and eq. 4 use Q^1, and mu_i moves on the actors' (delayed) schedule.

MATD3 (Ackermann et al. 2019): maddpg.py with TD3's three changes; `diff maddpg.py matd3.py` is exactly them.

- twin critics Q_i^1, Q_i^2 and the min target y_i = r_i + gamma (1 - terminated_i) min(Q'^1_i, Q'^2_i)(o', a~'),
- target policy smoothing for every agent j: a~'_j = clip(pi'_j(o'_j) + clip(N(0, policy_noise), -noise_clip,
  noise_clip), low, high) (noise in units of half the action range),
- delayed actor and target updates: `--policy-frequency` defaults to 2 (maddpg.py has the same flag at 1, no
  delay); the actors ascend Q^1.
`--global-reward` gives MATD3-GR.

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
    policy_noise: float = 0.2
    """the scale of policy noise (target policy smoothing)"""
    noise_clip: float = 0.5
    """noise clip parameter of the Target Policy Smoothing Regularization"""
    policy_frequency: int = 2
    """the frequency (in updates) of training the actors and updating the targets; 1 = every update, as MADDPG (at most
    the run's number of updates)"""
    learning_starts: int = 5_000
    """timestep to start learning (uniform random actions before it); it must leave at least one update"""
    global_reward: bool = False
    """if toggled, every critic learns from the sum of all agents' rewards (MADDPG-GR)"""
    eval_frequency: int = 10_000
    """environment transitions between evaluations"""
    eval_episodes: int = 32
    """number of evaluation episodes (run in parallel, without exploration noise)"""
    final_eval_episodes: int | None = None
    """number of episodes of the evaluation after the last update (default: --eval-episodes)"""
    eta: float = 0.0007
    """eta of eq. 5: an expected action is imitated when Q_i(expected) + eta > Q_i(own); 0.0007 is calibrated to our Q
    scale (a tenth of the median gap in passive runs, docs/mh_maddpg.md), the paper's literal value is 0.05"""
    beta: float = 2.0
    """beta of eq. 7: alpha_i = beta * mean |Q_i|; 0 gives no help (MADDPG)"""
    alpha_from_grad: bool = False
    """ours, not the paper's (docs/mh_maddpg.md): alpha_i = beta * mean_batch ||dQ_i/da_i|| at pi_i instead of eq. 7"""
    no_selectivity: bool = False
    """ablation: every gate is 1 (full adoption of the expected actions)"""
    no_marl: bool = False
    """ablation: drop the MADDPG actor loss from eq. 6 (only help the others)"""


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
    if not 0 <= args.exploration_noise <= 1:
        refuse("exploration_noise", f"must be in [0, 1] (times half the action range), got {args.exploration_noise}")
    if not args.policy_noise >= 0:
        refuse("policy_noise", f"must be >= 0, got {args.policy_noise}")
    if not args.noise_clip >= 0:
        refuse("noise_clip", f"must be >= 0, got {args.noise_clip}")
    if args.eta < 0:
        refuse("eta", f"must be >= 0, got {args.eta}")
    if args.beta < 0:
        refuse("beta", f"must be >= 0, got {args.beta}")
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
        sys.exit(
            f"{os.path.basename(__file__)}: error: mutual help needs at least 2 agents, {args.env_id} has {envs.n_agents}"
        )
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


class ExpectedActor(nn.Module):
    """The n expected-action policies: joint observations (n, B, n * obs_dim) -> mu_i(o), the actions agent i expects
    of every other agent in index order (n, B, n - 1, act_dim), each within that agent's Box."""

    def __init__(self, envs, hidden_size=64):
        super().__init__()
        n = envs.n_agents
        self.fc1 = StackedLinear(n, n * envs.obs_dim, hidden_size)
        self.fc2 = StackedLinear(n, hidden_size, hidden_size)
        self.fc_mu = StackedLinear(n, hidden_size, (n - 1) * envs.act_dim)
        low, high = torch.as_tensor(envs.action_low), torch.as_tensor(envs.action_high)  # (n, act_dim)
        others = torch.arange(n).expand(n, n)[~torch.eye(n, dtype=torch.bool)].reshape(n, n - 1)  # row i: j != i
        self.register_buffer("action_scale", ((high - low) / 2.0)[others][:, None])  # (n, 1, n - 1, act_dim)
        self.register_buffer("action_bias", ((high + low) / 2.0)[others][:, None])

    def forward(self, x):
        x = F.relu(self.fc1(x), inplace=True)
        x = F.relu(self.fc2(x), inplace=True)
        x = torch.tanh(self.fc_mu(x)).unflatten(-1, self.action_scale.shape[-2:])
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


def expected_of(expected):
    """mu_j(o, i) for every agent i: (n_j, B, n - 1, act_dim) -> (n_i, n - 1, B, act_dim), j != i in index order."""
    n, batch, _, act_dim = expected.shape
    others = ~torch.eye(n, dtype=torch.bool, device=expected.device)  # others[j, i]: i != j
    full = expected.new_zeros(n, n, batch, act_dim)  # full[j, i] = mu_j(o, i), what agent j expects of agent i
    full[others] = expected.transpose(1, 2).flatten(0, 1)  # row j: mu_j's n - 1 actions, in index order
    return full.transpose(0, 1)[others].unflatten(0, (n, n - 1))  # row i: every mu_j(o, i), in index order of j


def joint_with_expected(pi, expected):
    """Critic i's joint action for eq. 4: pi[i] in slot i and mu_i(o)'s n - 1 actions, in index order, in the other
    slots: (n, B, d), (n, B, n - 1, d) -> (n, B, n * d)."""
    n, batch, act_dim = pi.shape
    own = torch.eye(n, dtype=torch.bool, device=pi.device)  # own[i, s]: slot s of critic i is agent i's
    slots = pi.new_zeros(n, n, batch, act_dim)  # (critic, slot, B, act_dim)
    slots[own] = pi
    slots[~own] = expected.transpose(1, 2).flatten(0, 1)  # critic i's other slots, in index order: mu_i(o)
    return slots.transpose(1, 2).reshape(n, batch, -1)


def q_of_proposals(qf, observations, actions, proposals):
    """Q_i(o, a_i = p, a_-i from the buffer) for k proposals p per agent i: observations (n, B, obs_dim), actions
    (n, B, act_dim), proposals (n, k, B, act_dim) -> (n, k, B). The same as calling qf on the k proposals folded into
    the batch axis (tested), for less: fc1 is linear, so on a proposal it is fc1 on the buffer's sample plus the change
    in agent i's slot alone, (p - a_i) W_ii, and its wide joint part is computed once for all k."""
    n, k, batch, act_dim = proposals.shape
    hidden = qf.first_layer(joint(observations), joint(actions))  # fc1 on the buffer's sample: (n, B, hidden)
    agents = torch.arange(n, device=proposals.device)
    own_weight = qf.fc1.weight[:, -n * act_dim :].unflatten(1, (n, act_dim))[agents, agents]  # W_ii: (n, act_dim, hidden)
    change = torch.bmm((proposals - actions[:, None]).flatten(1, 2), own_weight)  # (n, k * B, hidden)
    x = change.unflatten(1, (k, batch)).add_(hidden[:, None]).relu_().flatten(1, 2)  # in place: no (n, k * B, hidden) copies
    x = qf.fc2(x).relu_()
    return qf.fc3(x).squeeze(-1).unflatten(1, (k, batch))


def help_loss(pi, expected_for_me, q_own, q_expected, eta, selective=True):
    """Eq. 5 per agent: pi (n, B, d), expected_for_me = mu_j(o, i) (n, n - 1, B, d), q_own (n, B), q_expected (n, n - 1, B).

    Returns the loss (n,), the gates (n, n - 1, B) and the distances ||pi_i(o_i) - mu_j(o, i)|| (n, n - 1, B).
    """
    gate = (q_expected + eta - q_own[:, None] > 0).float() if selective else torch.ones_like(q_expected)
    distance = torch.linalg.vector_norm(pi[:, None] - expected_for_me.detach(), dim=-1)
    return (distance * gate.detach()).mean(dim=(1, 2)), gate, distance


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
    qf2,
    expected_actor,
    target_actor,
    qf1_target,
    qf2_target,
    actor_optimizer,
    q_optimizer,
    expected_optimizer,
    args,
    update_actor,
    diagnose=False,
):
    """One training update of all agents on a minibatch, in the order of Algorithm 1; returns per-agent logs.
    The actors, the expected-action policies and the targets move only when update_actor (every policy_frequency updates).
    With diagnose, also measures the mechanism (the gradients of both actor terms, the gate's gap, mu's saturation)."""
    n_agents = data.rewards.shape[0]
    rewards = data.rewards.sum(0, keepdim=True).expand(n_agents, -1) if args.global_reward else data.rewards
    logs = {}

    if update_actor:
        # expected actions for every agent i from every mu_j, j != i (with their graph: mu moves only in eq. 4 below)
        expected = expected_actor(joint(data.observations))  # mu_i(o): (n_agents, batch, n_agents - 1, act_dim)
        with torch.no_grad():
            expected_for_me = expected_of(expected)  # mu_j(o, i) for every agent i: (n_agents, n_agents - 1, batch, act_dim)
            # Q_i(o, a_i = mu_j(o, i)) for all n - 1 proposals, the other agents' actions from the buffer: (n, n - 1, batch)
            q_expected = q_of_proposals(qf1, data.observations, data.actions, expected_for_me)

        # actors (eq. 6): the MADDPG loss (eq. 3) plus alpha_i (eq. 7) times the help loss (eq. 5)
        qf1.requires_grad_(False)  # only the actors move here: no gradients for the critics' weights
        pi = actor(data.observations)  # (n_agents, batch, act_dim)
        q_own = qf1(joint(data.observations), joint_with_own(data.actions, pi))  # (n_agents, batch)
        actor_loss = -q_own.mean(1)  # (n_agents,)
        check_finite("losses/actor_loss", actor_loss)
        mh_help_loss, gate, distance = help_loss(
            pi, expected_for_me, q_own.detach(), q_expected, args.eta, not args.no_selectivity
        )
        if args.alpha_from_grad:  # ours: the help force scaled by the policy gradient's norm (docs/mh_maddpg.md)
            q_grad = torch.autograd.grad(q_own.sum(), pi, retain_graph=True)[0]  # dQ_i/da_i per sample: (n, batch, act)
            alpha = args.beta * torch.linalg.vector_norm(q_grad, dim=-1).mean(1)  # (n_agents,)
        else:
            alpha = args.beta * q_own.detach().abs().mean(1)  # (n_agents,)
        mh_actor_loss = alpha * mh_help_loss + (0 if args.no_marl else actor_loss)
        check_finite("mh/actor_loss", mh_actor_loss)
        if diagnose:  # what moves pi_i: both terms' gradients with respect to its output, and why (docs/mh_maddpg.md)
            actor_grad = torch.autograd.grad(actor_loss.sum(), pi, retain_graph=True)[0]  # (n_agents, batch, act_dim)
            help_grad = torch.autograd.grad((alpha * mh_help_loss).sum(), pi, retain_graph=True)[0]
            logs["mh/actor_grad_norm"] = torch.linalg.vector_norm(actor_grad, dim=(1, 2))
            logs["mh/help_grad_norm"] = torch.linalg.vector_norm(help_grad, dim=(1, 2))
            logs["mh/help_to_actor_grad_ratio"] = logs["mh/help_grad_norm"] / logs["mh/actor_grad_norm"]
            logs["mh/median_gap"] = (q_own.detach()[:, None] - q_expected).flatten(1).median(1).values
            saturated = ((expected - expected_actor.action_bias) / expected_actor.action_scale).abs() > 0.95
            logs["mh/expected_saturated_fraction"] = saturated.float().mean(dim=(1, 2, 3))
        actor_optimizer.zero_grad()
        mh_actor_loss.sum().backward()
        clip_grad_norm_per_agent(actor.parameters(), args.max_grad_norm)
        actor_optimizer.step()
        qf1.requires_grad_(True)
        logs["losses/actor_loss"] = actor_loss.detach()

    # critics (eq. 1-2), with the min of the twin targets on smoothed target actions
    with torch.no_grad():
        clipped_noise = (torch.randn_like(data.actions) * args.policy_noise).clamp(-args.noise_clip, args.noise_clip)
        next_actions = target_actor(data.next_observations) + clipped_noise * target_actor.action_scale
        next_actions = next_actions.clamp(
            target_actor.action_bias - target_actor.action_scale, target_actor.action_bias + target_actor.action_scale
        )
        qf1_next_target = qf1_target(joint(data.next_observations), joint(next_actions))
        qf2_next_target = qf2_target(joint(data.next_observations), joint(next_actions))
        min_qf_next_target = torch.min(qf1_next_target, qf2_next_target)
        next_q_value = rewards + args.gamma * (1 - data.terminations) * min_qf_next_target  # (n_agents, batch)
    qf1_a_values = qf1(joint(data.observations), joint(data.actions))
    qf2_a_values = qf2(joint(data.observations), joint(data.actions))
    qf1_loss = F.mse_loss(qf1_a_values, next_q_value, reduction="none").mean(1)  # (n_agents,)
    check_finite("losses/qf1_loss", qf1_loss)  # a non-finite Q value or target makes its loss non-finite
    qf2_loss = F.mse_loss(qf2_a_values, next_q_value, reduction="none").mean(1)
    check_finite("losses/qf2_loss", qf2_loss)
    qf_loss = qf1_loss + qf2_loss
    q_optimizer.zero_grad()
    qf_loss.sum().backward()
    clip_grad_norm_per_agent([*qf1.parameters(), *qf2.parameters()], args.max_grad_norm)
    q_optimizer.step()
    logs["losses/qf1_values"] = qf1_a_values.detach().mean(1)
    logs["losses/qf2_values"] = qf2_a_values.detach().mean(1)
    logs["losses/qf1_loss"] = qf1_loss.detach()
    logs["losses/qf2_loss"] = qf2_loss.detach()
    logs["losses/qf_loss"] = qf_loss.detach() / 2.0

    if update_actor:
        # expected-action policies (eq. 4): only mu_i moves, with the updated pi_i and Q_i held fixed
        with torch.no_grad():
            pi = actor(data.observations)
        qf1.requires_grad_(False)  # only mu moves here
        expected_loss = -qf1(joint(data.observations), joint_with_expected(pi, expected)).mean(1)
        check_finite("mh/expected_loss", expected_loss)
        expected_optimizer.zero_grad()
        expected_loss.sum().backward()
        clip_grad_norm_per_agent(expected_actor.parameters(), args.max_grad_norm)
        expected_optimizer.step()
        qf1.requires_grad_(True)
        logs["mh/actor_loss"] = mh_actor_loss.detach()
        logs["mh/alpha"] = alpha
        logs["mh/help_loss"] = mh_help_loss.detach()
        logs["mh/gate_open_fraction"] = gate.mean(dim=(1, 2))
        logs["mh/expected_loss"] = expected_loss.detach()
        logs["mh/expected_distance"] = distance.detach().mean(dim=(1, 2))

        # update the target networks
        with torch.no_grad():
            for param, target_param in zip(actor.parameters(), target_actor.parameters()):
                target_param.lerp_(param, args.tau)
            for param, target_param in zip(qf1.parameters(), qf1_target.parameters()):
                target_param.lerp_(param, args.tau)
            for param, target_param in zip(qf2.parameters(), qf2_target.parameters()):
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
    qf2 = QNetwork(envs, args.hidden_size).to(device)
    expected_actor = ExpectedActor(envs, args.hidden_size).to(device)
    networks = {  # what --save-model writes and --load-model reads
        "actor": actor,
        "qf1": qf1,
        "qf2": qf2,
        "expected_actor": expected_actor,
    }
    if args.load_model is not None:
        load_checkpoint(args.load_model, networks, args, envs, device)
    target_actor = Actor(envs, args.hidden_size).to(device)
    qf1_target = QNetwork(envs, args.hidden_size).to(device)
    qf2_target = QNetwork(envs, args.hidden_size).to(device)
    target_actor.load_state_dict(actor.state_dict())
    qf1_target.load_state_dict(qf1.state_dict())
    qf2_target.load_state_dict(qf2.state_dict())
    q_optimizer = optim.Adam(list(qf1.parameters()) + list(qf2.parameters()), lr=args.critic_learning_rate, fused=True)
    actor_optimizer = optim.Adam(actor.parameters(), lr=args.actor_learning_rate, fused=True)
    expected_optimizer = optim.Adam(expected_actor.parameters(), lr=args.actor_learning_rate, fused=True)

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
                        qf2,
                        expected_actor,
                        target_actor,
                        qf1_target,
                        qf2_target,
                        actor_optimizer,
                        q_optimizer,
                        expected_optimizer,
                        args,
                        update_actor,
                        iteration % 100 == 0 and k == args.updates_per_step - 1,  # diagnose: the logged update's mh/ logs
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
