"""Flocking navigation: n agents must reach a target disc together, keeping the flock and avoiding collisions.

A PettingZoo environment written for the MH-MARL reference implementations (see docs/flocking_env.md for the
environment card: every constant, every reward term, the observation layout, the calibration and the speed tables).

- `FlockingCore` is the batched simulator: one `step` advances E environments x n agents with numpy array operations.
- `parallel_env(**kwargs)` is the PettingZoo `ParallelEnv`, a thin view of a core with E = 1; `env(**kwargs)` is
  its AEC form (PettingZoo's converter).
- `make_vec_env(env_id, num_envs, seed, env_kwargs)` is what the training scripts use: arrays shaped
  (num_envs, n_agents, ...) with autoreset, the final observation of finished episodes and per-episode statistics,
  for this environment (batched core) or any PettingZoo parallel env with Box spaces (stacked copies).
- `potential_field_policy` and `greedy_policy` are hand-made policies on each agent's own observation.
- `save_video(frames, path)` writes rendered frames to a GIF or an MP4.

Agents are 2-D double-integrator points. Each step (semi-implicit Euler, dt), with w ~ N(0, accel_noise^2 I) a gust:
    a = a_max * clip(action, -1, 1) + w;  v <- (1 - damping dt) v + a dt;  v <- v * min(1, v_max / |v|);  p <- p + v dt
Out-of-bound actions are clipped to [-1, 1]; actions of the wrong shape, NaN, inf, complex numbers, strings or objects,
and actions for unknown agents raise ValueError. Agents do not bounce off each other: a contact is only counted and
penalised. A step's memory grows as E n^2 (`step_memory`); a team that cannot fit the machine is refused at once.
"""

import contextlib
import dataclasses
import importlib
import json
import numbers
import os
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

ENV_ID = "flocking_v0"


@dataclass(frozen=True)
class FlockingConfig:
    """Every constant of the environment (docs/flocking_env.md explains how they were calibrated)."""

    n_agents: int = 4
    """number of agents (>= 2)"""
    max_cycles: int = 100
    """steps before truncation (10 s of simulated time with dt = 0.1)"""
    dt: float = 0.1
    """integration step (s)"""
    agent_radius: float = 0.05
    """agents are discs of this radius; two collide when their centres are closer than 2 * agent_radius"""
    max_accel: float = 2.0
    """acceleration of a full action, a_max (m/s^2)"""
    max_speed: float = 1.0
    """speed cap v_max (m/s)"""
    damping: float = 0.25
    """linear velocity damping (1/s): v <- (1 - damping dt) v + a dt"""
    accel_noise: float = 1.0
    """std of a Gaussian disturbance added to each agent's acceleration every step, per axis (m/s^2): gusts"""
    spawn_spacing: float = 0.3
    """distance between neighbours of the starting lattice (m)"""
    spawn_jitter: float = 0.05
    """uniform jitter added to each starting position, per axis (m)"""
    flock_radius: float = 0.7
    """two agents are linked when closer than this; the flock is broken when the link graph is disconnected (m)"""
    target_radius: float = 0.25
    """radius of the target disc for 4 agents; it scales with sqrt(n_agents / 4) so it always holds the flock (m)"""
    target_distance_min: float = 2.0
    """minimum distance of the target centre from the flock centre at reset (m)"""
    target_distance_max: float = 3.0
    """maximum distance of the target centre from the flock centre at reset (m)"""
    progress_coef: float = 1.0
    """reward per metre of progress toward the target disc"""
    collision_penalty: float = 1.0
    """penalty per step for each other agent an agent is in contact with"""
    flock_penalty: float = 0.5
    """penalty per step, times the fraction of the other agents an agent is not connected to"""
    success_bonus: float = 5.0
    """bonus every agent gets on the step the episode succeeds"""
    reward_scale: float = 1.0
    """every reward term is multiplied by it (a study knob: the learners and eta are not scale-invariant)"""
    terminate_on_failure: bool = True
    """end the episode at its first contact or flock break (that step's penalties included): success is then still
    possible in every non-terminal state, so the state is Markov; False runs a failed episode on to max_cycles"""
    sensing_radius: float | None = None
    """None: every agent sees all others; a distance: others farther than it are zeroed and flagged unseen"""
    render_mode: str | None = None
    """None or "rgb_array\""""
    render_size: int = 400
    """side of the rendered square frame (pixels)"""

    def __post_init__(self):
        if isinstance(self.n_agents, bool) or not isinstance(self.n_agents, (int, np.integer)) or self.n_agents < 2:
            raise ValueError(f"n_agents must be an integer >= 2, got {self.n_agents!r}")
        if isinstance(self.max_cycles, bool) or not isinstance(self.max_cycles, (int, np.integer)) or self.max_cycles < 1:
            raise ValueError(f"max_cycles must be an integer >= 1, got {self.max_cycles!r}")
        positive = ["dt", "agent_radius", "max_accel", "max_speed", "spawn_spacing", "flock_radius", "target_radius"]
        positive += ["target_distance_min", "render_size", "reward_scale"]
        for name in positive:
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        non_negative = [
            "damping",
            "accel_noise",
            "spawn_jitter",
            "progress_coef",
            "collision_penalty",
            "flock_penalty",
            "success_bonus",
        ]
        for name in non_negative:
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.target_distance_max < self.target_distance_min:
            raise ValueError("target_distance_max must be >= target_distance_min")
        if self.sensing_radius is not None and not (np.isfinite(self.sensing_radius) and self.sensing_radius > 0):
            raise ValueError(f"sensing_radius must be None or a finite number > 0, got {self.sensing_radius!r}")
        if self.render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {self.render_mode!r}")

    @classmethod
    def from_kwargs(cls, **kwargs):
        valid = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(kwargs) - set(valid))
        if unknown:
            raise TypeError(f"unknown flocking_env argument(s) {unknown}; valid ones are {valid}")
        return cls(**kwargs)

    @property
    def scaled_target_radius(self):
        return self.target_radius * np.sqrt(self.n_agents / 4.0)

    @property
    def obs_dim(self):
        per_other = 5 if self.sensing_radius is not None else 4
        return 4 + per_other * (self.n_agents - 1)


def spawn_offsets(n_agents, spacing):
    """Centred positions of a square lattice holding n agents, row by row: (n_agents, 2)."""
    cols = int(np.ceil(np.sqrt(n_agents)))
    idx = np.arange(n_agents)
    grid = np.stack([idx % cols, idx // cols], axis=-1).astype(np.float64) * spacing
    return grid - grid.mean(axis=0)


def connected_to(linked):
    """Reachability in the link graph, batched: (..., n, n) bool -> (..., n, n) bool, by repeated squaring."""
    n = linked.shape[-1]
    reach = (linked | np.eye(n, dtype=bool)).astype(np.float32)
    for _ in range(int(np.ceil(np.log2(max(n - 1, 1))))):
        reach = np.minimum(reach @ reach, 1.0)
    return reach > 0


def real_array(values, what, dtype=np.float64):
    """values as an array of dtype, for actions: bool, int and float values pass; complex numbers (whose imaginary part
    a conversion would drop), strings and other objects are a ValueError naming `what`."""
    try:
        array = np.asarray(values)
    except ValueError:
        raise ValueError(f"{what} must be an array of numbers, got a ragged sequence") from None
    if array.dtype == object and all(isinstance(v, numbers.Real) for v in array.flat):
        try:
            array = np.array(array.tolist(), dtype=np.float64)  # Python ints beyond int64
        except OverflowError:
            raise ValueError(f"{what} must be finite, got an integer too large for a float") from None
    if array.dtype.kind not in "biuf":
        kind = {"c": "complex", "U": "string", "S": "bytes", "O": "object"}.get(array.dtype.kind, "non-numeric")
        shown = f": {array}" if array.size <= 8 else ""
        raise ValueError(f"{what} must be real numbers (bool, int or float), got {kind} values ({array.dtype}){shown}")
    return np.asarray(array, dtype=dtype)


def step_memory(num_envs, n_agents):
    """Bytes that a step of num_envs environments of n_agents needs at its peak for its pairwise arrays (E, n, n) and
    (n, n): distances, contacts, links, connectivity, observations and their temporaries. Counted as 112 bytes per
    (env, agent, agent) triple and 16 per pair: measured 95-103 per triple, 107-111 with limited sensing
    (`python benchmark/env_speed.py --memory`), plus a margin."""
    return (112 * num_envs + 16) * n_agents**2


class FlockingCore:
    """E flocking environments stepped together. Arrays: positions/velocities (E, n, 2), targets (E, 2)."""

    def __init__(self, num_envs=1, config=None, seed=None):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.config = config if config is not None else FlockingConfig()
        self.num_envs = int(num_envs)
        n = self.config.n_agents
        self.n_agents = n
        need, limit = step_memory(self.num_envs, n) / 2**30, machine_memory() / 2**30  # GiB
        if need > limit:
            need = f"{need:,.1f}" if need < 1e6 else f"{need:.1e}"
            raise ValueError(
                f"{self.num_envs} environment(s) of {n} agents need about {need} GiB for a step's pairwise "
                f"(env, agent, agent) arrays, more than this machine's {limit:,.1f} GiB: use fewer agents or envs"
            )
        self.off_diag = ~np.eye(n, dtype=bool)
        self.pair_index = np.flatnonzero(self.off_diag).reshape(n, n - 1)  # row i: i n + j for the others j of agent i
        self.others = self.pair_index % n  # row i: the others of agent i, in index order
        self.offsets = spawn_offsets(n, self.config.spawn_spacing)
        self.rng = np.random.default_rng(seed)
        shape = (self.num_envs, n)
        self.positions = np.zeros(shape + (2,))
        self.velocities = np.zeros(shape + (2,))
        self.targets = np.zeros((self.num_envs, 2))
        self.distances = np.zeros(shape)  # distance of each agent to the target disc (0 inside)
        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        self.ever_collided = np.zeros(self.num_envs, dtype=bool)
        self.ever_broken = np.zeros(self.num_envs, dtype=bool)
        self._update_geometry()

    def seed(self, seed):
        self.rng = np.random.default_rng(seed)

    def reset(self, mask=None):
        """Reset the environments where mask is True (all when None); returns observations (E, n, obs_dim)."""
        cfg = self.config
        mask = np.ones(self.num_envs, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        k = int(mask.sum())
        if k:
            angle = self.rng.uniform(0, 2 * np.pi, size=k)  # orientation of the starting lattice
            rot = np.stack([np.cos(angle), -np.sin(angle), np.sin(angle), np.cos(angle)], axis=-1).reshape(k, 2, 2)
            jitter = self.rng.uniform(-cfg.spawn_jitter, cfg.spawn_jitter, size=(k, self.n_agents, 2))
            self.positions[mask] = np.einsum("kij,nj->kni", rot, self.offsets) + jitter
            self.velocities[mask] = 0.0
            heading = self.rng.uniform(0, 2 * np.pi, size=k)
            dist = self.rng.uniform(cfg.target_distance_min, cfg.target_distance_max, size=k)
            self.targets[mask] = np.stack([np.cos(heading), np.sin(heading)], axis=-1) * dist[:, None]
            self.steps[mask] = 0
            self.ever_collided[mask] = False
            self.ever_broken[mask] = False
            self._update_geometry()
        return self.observations()

    def _update_geometry(self):
        cfg = self.config
        delta = self.positions[:, None, :, :] - self.positions[:, :, None, :]  # (E, n, n, 2): p_j - p_i
        pair_sq = np.einsum("eijk,eijk->eij", delta, delta)
        self.collisions = (pair_sq < (2 * cfg.agent_radius) ** 2) & self.off_diag
        self.linked = (pair_sq < cfg.flock_radius**2) & self.off_diag
        self.reach = connected_to(self.linked)
        to_target = self.targets[:, None, :] - self.positions
        self.distances = np.maximum(np.sqrt(np.einsum("eik,eik->ei", to_target, to_target)) - cfg.scaled_target_radius, 0.0)
        self.pair_sq = pair_sq

    def observations(self):
        """(E, n, obs_dim) float32: [own velocity, target centre - own position, per other agent j (index order):
        p_j - p_i, v_j - v_i (and a seen flag when sensing_radius is set)], gathered from the state."""
        cfg = self.config
        e, n = self.num_envs, self.n_agents
        # + 0.0 turns -0.0 into 0.0, as the matrix product that computed the observations until 2026-12-18 did: they
        # are the same bytes
        state = np.concatenate([self.positions, self.velocities], axis=-1) + 0.0  # (E, n, 4): p_i, v_i
        obs = np.empty((e, n, cfg.obs_dim), dtype=np.float32)
        obs[..., 0:2] = state[..., 2:4]
        np.subtract((self.targets + 0.0)[:, None, :], state[..., 0:2], out=obs[..., 2:4], casting="same_kind")
        others = obs[..., 4:].reshape(e, n, n - 1, -1)  # (E, n, n-1, 4 or 5), a view
        np.subtract(np.take(state, self.others, axis=1), state[:, :, None, :], out=others[..., :4], casting="same_kind")
        if cfg.sensing_radius is not None:
            seen = np.take(self.pair_sq.reshape(e, n * n), self.pair_index, axis=1) <= cfg.sensing_radius**2  # (E, n, n-1)
            others[..., :4] *= seen[..., None]
            others[..., 4] = seen
        return obs

    def step(self, actions):
        """Advance every environment by one step.

        actions: (E, n, 2), clipped to [-1, 1]. Returns observations (E, n, obs_dim), rewards (E, n),
        terminated (E,), truncated (E,) and info: a dict of arrays, one reward term per key, plus contacts.
        """
        cfg = self.config
        actions = real_array(actions, "actions")
        if actions.shape != (self.num_envs, self.n_agents, 2):
            raise ValueError(f"actions must have shape {(self.num_envs, self.n_agents, 2)}, got {actions.shape}")
        if not np.isfinite(actions).all():
            env_idx, agent_idx, _ = np.argwhere(~np.isfinite(actions))[0]
            raise ValueError(f"action of agent_{agent_idx} (env {env_idx}) is not finite: {actions[env_idx, agent_idx]}")
        accel = cfg.max_accel * np.clip(actions, -1.0, 1.0)
        if cfg.accel_noise > 0:
            accel = accel + self.rng.normal(0.0, cfg.accel_noise, size=accel.shape)
        velocities = (1.0 - cfg.damping * cfg.dt) * self.velocities + accel * cfg.dt
        speed = np.sqrt(np.einsum("eik,eik->ei", velocities, velocities))[..., None]
        self.velocities = velocities * np.minimum(1.0, cfg.max_speed / np.maximum(speed, 1e-12))
        self.positions = self.positions + self.velocities * cfg.dt
        previous_distances = self.distances
        self._update_geometry()
        self.steps += 1

        contacts = self.collisions.sum(axis=-1)  # (E, n) other agents each agent touches
        disconnected = (self.n_agents - self.reach.sum(axis=-1)) / (self.n_agents - 1)  # (E, n) fraction not reachable
        broken = disconnected.max(axis=-1) > 0  # (E,)
        self.ever_collided |= contacts.any(axis=-1)
        self.ever_broken |= broken
        inside = self.distances <= 0.0
        failed = self.ever_collided | self.ever_broken
        success = inside.all(axis=-1) & ~failed
        scale = cfg.reward_scale
        info = {
            "reward_progress": scale * cfg.progress_coef * (previous_distances - self.distances),
            "reward_collision": -scale * cfg.collision_penalty * contacts,
            "reward_flock": -scale * cfg.flock_penalty * disconnected,
            "reward_success": np.repeat(scale * cfg.success_bonus * success[:, None], self.n_agents, axis=1),
            "contacts": contacts,
            "flock_broken": broken,
            "inside": inside,
            "is_success": success,
        }
        rewards = info["reward_progress"] + info["reward_collision"] + info["reward_flock"] + info["reward_success"]
        terminated = success | (failed if cfg.terminate_on_failure else False)
        truncated = (self.steps >= cfg.max_cycles) & ~terminated
        return self.observations(), rewards.astype(np.float32), terminated, truncated, info

    def render(self, env_index=0):
        """RGB frame (H, W, 3) uint8 of one environment: target disc (green), flock links (grey), agents (blue,
        red while in contact), drawn with numpy only (no display needed). The view is fixed for an episode."""
        cfg = self.config
        size = cfg.render_size
        pos, target = self.positions[env_index], self.targets[env_index]
        centre = target / 2  # fixed framing for an episode: the flock starts around the origin
        half = np.abs(target).max() / 2 + cfg.scaled_target_radius + 0.5
        scale = size / (2 * half)
        yy, xx = np.mgrid[0:size, 0:size]
        world_x = (xx + 0.5) / scale - half + centre[0]
        world_y = half - (yy + 0.5) / scale + centre[1]
        frame = np.full((size, size, 3), 255, dtype=np.uint8)
        to_target = np.hypot(world_x - target[0], world_y - target[1])
        frame[to_target <= cfg.scaled_target_radius] = (200, 240, 200)
        frame[np.abs(to_target - cfg.scaled_target_radius) <= 1.5 / scale] = (40, 150, 40)
        i, j = np.nonzero(np.triu(self.linked[env_index]))
        for t in np.linspace(0, 1, 4 * size):  # flock links as dotted segments
            link = pos[i] + t * (pos[j] - pos[i])
            px = ((link[:, 0] - centre[0] + half) * scale).astype(int)
            py = ((half - link[:, 1] + centre[1]) * scale).astype(int)
            ok = (px >= 0) & (px < size) & (py >= 0) & (py < size)
            frame[py[ok], px[ok]] = (150, 150, 150)
        touching = self.collisions[env_index].any(axis=-1)
        draw_radius = max(cfg.agent_radius, 3.0 / scale)
        for k in range(self.n_agents):
            disc = np.hypot(world_x - pos[k, 0], world_y - pos[k, 1]) <= draw_radius
            frame[disc] = (220, 30, 30) if touching[k] else (30, 80, 200)
        return frame


class FlockingParallelEnv(ParallelEnv):
    """PettingZoo ParallelEnv view of a FlockingCore with one environment."""

    metadata = {"name": ENV_ID, "render_modes": ["rgb_array"], "render_fps": 10, "is_parallelizable": True}

    def __init__(self, **kwargs):
        self.config = FlockingConfig.from_kwargs(**kwargs)
        self.render_mode = self.config.render_mode
        self.core = FlockingCore(1, self.config)
        self.possible_agents = [f"agent_{i}" for i in range(self.config.n_agents)]
        self.agents = []
        high = np.ones(2, dtype=np.float32)
        self._action_spaces = {a: spaces.Box(-high, high, dtype=np.float32) for a in self.possible_agents}
        obs_shape = (self.config.obs_dim,)
        self._observation_spaces = {
            a: spaces.Box(-np.inf, np.inf, shape=obs_shape, dtype=np.float32) for a in self.possible_agents
        }

    def observation_space(self, agent):
        return self._observation_spaces[agent]

    def action_space(self, agent):
        return self._action_spaces[agent]

    def reset(self, seed=None, options=None):
        if seed is not None:
            self.core.seed(seed)
        obs = self.core.reset()[0]
        self.agents = list(self.possible_agents)
        return {a: obs[i] for i, a in enumerate(self.agents)}, {a: {} for a in self.agents}

    def step(self, actions):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"missing actions for {missing}")
        unknown = [a for a in actions if a not in self.agents]
        if unknown:
            raise ValueError(f"actions for unknown agents {unknown}; the agents are {self.agents}")
        batch = np.zeros((1, self.num_agents, 2))
        for i, a in enumerate(self.agents):
            batch[0, i] = self.check_action(a, actions[a])
        obs, rewards, terminated, truncated, info = self.core.step(batch)
        agents = self.agents
        if terminated[0] or truncated[0]:
            self.agents = []
        infos = {
            a: {key: value[0][i] if value.ndim == 2 else value[0] for key, value in info.items()} for i, a in enumerate(agents)
        }
        return (
            {a: obs[0, i] for i, a in enumerate(agents)},
            {a: float(rewards[0, i]) for i, a in enumerate(agents)},
            {a: bool(terminated[0]) for a in agents},
            {a: bool(truncated[0]) for a in agents},
            infos,
        )

    def check_action(self, agent, action):
        """The action of one agent as a float64 array (2,); a ValueError naming the agent when it is not one."""
        action = real_array(action, f"action of {agent}")
        if action.shape != (2,):
            raise ValueError(f"action of {agent} must have shape (2,), got {action.shape}")
        if not np.isfinite(action).all():
            raise ValueError(f"action of {agent} is not finite: {action}")
        return action

    def render(self):
        if self.render_mode is None:
            raise ValueError("render() needs render_mode='rgb_array'")
        return self.core.render(0)

    def close(self):
        pass


def parallel_env(**kwargs):
    """The flocking environment as a PettingZoo ParallelEnv (kwargs: the fields of FlockingConfig)."""
    return FlockingParallelEnv(**kwargs)


class FlockingAECEnv(parallel_to_aec_wrapper):
    """PettingZoo's AEC form of the ParallelEnv, which checks each agent's action when it is given (the converter
    alone passes them on at the end of a cycle, when a bad one can no longer be replaced)."""

    def step(self, action):
        agent = self.agent_selection
        if not (self.terminations[agent] or self.truncations[agent]):
            action = self.env.check_action(agent, action)
        super().step(action)


def env(**kwargs):
    """The flocking environment in PettingZoo's AEC form."""
    return FlockingAECEnv(parallel_env(**kwargs))


# ---------------------------------------------------------------------------------------------------------------------
# Vectorized entry point for the training scripts
# ---------------------------------------------------------------------------------------------------------------------


class _EpisodeTracker:
    """Running per-episode return and length of E environments."""

    def __init__(self, num_envs, n_agents):
        self.returns = np.zeros((num_envs, n_agents))
        self.lengths = np.zeros(num_envs, dtype=np.int64)

    def update(self, rewards, done):
        self.returns += rewards
        self.lengths += 1
        episode = {"done": done, "return": self.returns.copy(), "length": self.lengths.copy()}
        self.returns[done] = 0.0
        self.lengths[done] = 0
        return episode


class FlockingVecEnv:
    """num_envs flocking environments on one batched core, with autoreset."""

    is_flocking = True

    def __init__(self, num_envs, seed=None, **kwargs):
        config = FlockingConfig.from_kwargs(**kwargs)
        self.core = FlockingCore(num_envs, config, seed)
        self.num_envs, self.n_agents = num_envs, config.n_agents
        self.agents = [f"agent_{i}" for i in range(self.n_agents)]
        self.obs_dims, self.act_dims = [config.obs_dim] * self.n_agents, [2] * self.n_agents
        self.obs_dim, self.act_dim = config.obs_dim, 2
        # where each other agent's entries sit in an observation: row m = the columns of the m-th other agent (the
        # others in index order, skipping the observer), so a script can re-order them (seac_*.py swaps agents)
        per_other = (config.obs_dim - 4) // (self.n_agents - 1)
        self.others_columns = 4 + np.arange((self.n_agents - 1) * per_other).reshape(self.n_agents - 1, per_other)
        self.action_low = -np.ones((self.n_agents, 2), dtype=np.float32)
        self.action_high = np.ones((self.n_agents, 2), dtype=np.float32)
        self.tracker = _EpisodeTracker(num_envs, self.n_agents)
        self.episode_contacts = np.zeros(num_envs, dtype=np.int64)

    def reset(self, seed=None):
        if seed is not None:
            self.core.seed(seed)
        self.tracker = _EpisodeTracker(self.num_envs, self.n_agents)
        self.episode_contacts[:] = 0
        return self.core.reset()

    def step(self, actions):
        """actions (E, n, 2) -> next_obs, rewards (E, n), terminations (E, n), truncations (E, n), infos."""
        next_obs, rewards, terminated, truncated, info = self.core.step(actions)
        done = terminated | truncated
        self.episode_contacts += info["contacts"].sum(axis=-1) // 2
        episode = self.tracker.update(rewards, done)
        episode["success"] = info["is_success"].astype(np.float64)
        episode["collisions"] = self.episode_contacts.copy()
        episode["flock_broken"] = self.core.ever_broken.copy()
        self.episode_contacts[done] = 0
        infos = {"final_obs": next_obs, "episode": episode, **info}
        if done.any():
            next_obs = self.core.reset(done)
        terminations = np.repeat(terminated[:, None], self.n_agents, axis=1)
        truncations = np.repeat(truncated[:, None], self.n_agents, axis=1)
        return next_obs, rewards, terminations, truncations, infos

    def render(self, env_index=0):
        return self.core.render(env_index)


class PettingZooVecEnv:
    """num_envs copies of any PettingZoo parallel env with Box spaces, stepped one after another, with autoreset.

    Observations and actions are zero-padded to the largest agent's size; the true sizes are obs_dims and act_dims.
    An agent that leaves before the others gets zero observations and rewards and counts as terminated.
    """

    is_flocking = False

    def __init__(self, module, num_envs, seed=None, **kwargs):
        self.envs = [module.parallel_env(**kwargs) for _ in range(num_envs)]
        first = self.envs[0]
        self.agents = list(first.possible_agents)
        for agent in self.agents:
            for kind, space in (("observation", first.observation_space(agent)), ("action", first.action_space(agent))):
                if not isinstance(space, spaces.Box) or len(space.shape) != 1:
                    raise ValueError(f"{agent}'s {kind} space must be a 1-D gymnasium Box, got {space}")
        self.num_envs, self.n_agents = num_envs, len(self.agents)
        self.obs_dims = [first.observation_space(a).shape[0] for a in self.agents]
        self.act_dims = [first.action_space(a).shape[0] for a in self.agents]
        self.obs_dim, self.act_dim = max(self.obs_dims), max(self.act_dims)
        self.others_columns = None  # the observation layout of an arbitrary env is unknown
        self.action_low = np.zeros((self.n_agents, self.act_dim), dtype=np.float32)
        self.action_high = np.zeros((self.n_agents, self.act_dim), dtype=np.float32)
        for k, a in enumerate(self.agents):
            space = first.action_space(a)
            if not (np.isfinite(space.low).all() and np.isfinite(space.high).all()):
                raise ValueError(f"{a}'s action space must be bounded, got {space}")
            self.action_low[k, : self.act_dims[k]] = space.low
            self.action_high[k, : self.act_dims[k]] = space.high
        self.seed = seed
        self.tracker = _EpisodeTracker(num_envs, self.n_agents)

    def _pack(self, obs_dict):
        obs = np.zeros((self.n_agents, self.obs_dim), dtype=np.float32)
        for k, a in enumerate(self.agents):
            if a in obs_dict:
                obs[k, : self.obs_dims[k]] = obs_dict[a]
        return obs

    def _reset_one(self, e, seed):
        obs, _ = self.envs[e].reset(seed=seed)
        return self._pack(obs)

    def reset(self, seed=None):
        seed = self.seed if seed is None else seed
        self.tracker = _EpisodeTracker(self.num_envs, self.n_agents)
        return np.stack([self._reset_one(e, None if seed is None else seed + e) for e in range(self.num_envs)])

    def step(self, actions):
        actions = real_array(actions, "actions", np.float32)
        if actions.shape != (self.num_envs, self.n_agents, self.act_dim):
            raise ValueError(f"actions must have shape {(self.num_envs, self.n_agents, self.act_dim)}, got {actions.shape}")
        if not np.isfinite(actions).all():
            env_idx, agent_idx, _ = np.argwhere(~np.isfinite(actions))[0]
            raise ValueError(f"action of {self.agents[agent_idx]} (env {env_idx}) is not finite")
        final_obs = np.zeros((self.num_envs, self.n_agents, self.obs_dim), dtype=np.float32)
        rewards = np.zeros((self.num_envs, self.n_agents), dtype=np.float32)
        terminations = np.zeros((self.num_envs, self.n_agents), dtype=bool)
        truncations = np.zeros((self.num_envs, self.n_agents), dtype=bool)
        for e, env_ in enumerate(self.envs):
            live = list(env_.agents)
            act = {a: actions[e, self.agents.index(a), : self.act_dims[self.agents.index(a)]] for a in live}
            obs, rew, term, trunc, _ = env_.step(act)
            final_obs[e] = self._pack(obs)
            for k, a in enumerate(self.agents):
                rewards[e, k] = rew.get(a, 0.0)
                terminations[e, k] = term.get(a, a not in live)
                truncations[e, k] = trunc.get(a, False)
        done = (terminations | truncations).all(axis=1) | np.array([not env_.agents for env_ in self.envs])
        episode = self.tracker.update(rewards, done)
        episode["success"] = np.full(self.num_envs, np.nan)
        episode["collisions"] = np.full(self.num_envs, np.nan)
        episode["flock_broken"] = np.full(self.num_envs, np.nan)
        next_obs = final_obs.copy()
        for e in np.flatnonzero(done):
            next_obs[e] = self._reset_one(e, None)
        return next_obs, rewards, terminations, truncations, {"final_obs": final_obs, "episode": episode}

    def render(self, env_index=0):
        return self.envs[env_index].render()


def machine_memory():
    """Bytes of memory this process may use: the machine's physical memory, or the cgroup's limit where that is lower
    (a container or a Slurm job). What the scripts and the env compare their memory estimates against."""
    limit = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path) as f:
                value = f.read().strip()
        except OSError:
            continue
        if value.isdigit():
            limit = min(limit, int(value))
    return limit


def make_vec_env(env_id=ENV_ID, num_envs=1, seed=None, env_kwargs=None):
    """num_envs copies of env_id as arrays shaped (num_envs, n_agents, ...).

    env_id: "flocking_v0" (this module, batched core) or the module path of a PettingZoo parallel env with Box spaces,
    e.g. "mpe2.simple_spread_v3". env_kwargs: a dict, or a JSON string of one, passed to the env constructor.
    """
    if isinstance(env_kwargs, str):
        try:
            env_kwargs = json.loads(env_kwargs)
        except json.JSONDecodeError as err:
            raise ValueError(f"env_kwargs is not valid JSON ({err.msg}): {env_kwargs!r}") from None
    env_kwargs = {} if env_kwargs is None else env_kwargs
    if not isinstance(env_kwargs, dict):
        raise ValueError(f"env_kwargs must be a JSON object (a dict), got {env_kwargs!r}")
    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
        raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    if env_id in (ENV_ID, "flocking_env"):
        return FlockingVecEnv(num_envs, seed, **env_kwargs)
    module_path = isinstance(env_id, str) and all(part.isidentifier() for part in env_id.split("."))  # not '', '.x'
    try:
        module = importlib.import_module(env_id) if module_path else None
    except ImportError:
        module = None
    if module is None:
        raise ValueError(
            f"unknown env id {env_id!r}: use {ENV_ID!r} or an importable module path such as 'mpe2.simple_spread_v3'"
        )
    if not callable(getattr(module, "parallel_env", None)):
        raise ValueError(f"env id {env_id!r}: module has no parallel_env() function")
    try:
        return PettingZooVecEnv(module, num_envs, seed, **env_kwargs)
    except TypeError as err:
        raise ValueError(f"env id {env_id!r} rejected env_kwargs {env_kwargs}: {err}") from None


# ---------------------------------------------------------------------------------------------------------------------
# Hand-made policies (each agent acts on its own observation only)
# ---------------------------------------------------------------------------------------------------------------------


def split_observation(obs, n_agents, sensing=False):
    """Views of a batch of observations (..., obs_dim): velocity (..., 2), target (..., 2), rel_pos and rel_vel
    (..., n-1, 2), seen (..., n-1)."""
    per_other = 5 if sensing else 4
    others = obs[..., 4:].reshape(obs.shape[:-1] + (n_agents - 1, per_other))
    seen = others[..., 4] > 0.5 if sensing else np.ones(others.shape[:-1], dtype=bool)
    return {
        "velocity": obs[..., 0:2],
        "target": obs[..., 2:4],
        "rel_pos": others[..., 0:2],
        "rel_vel": others[..., 2:4],
        "seen": seen,
    }


def greedy_policy(obs, n_agents, config=None, rng=None):
    """Full thrust straight at the target centre, ignoring everyone else. obs (..., obs_dim) -> actions (..., 2)."""
    sensing = config is not None and config.sensing_radius is not None
    target = split_observation(obs, n_agents, sensing)["target"]
    return target / np.maximum(np.linalg.norm(target, axis=-1, keepdims=True), 1e-8)


def potential_field_policy(obs, n_agents, config=None, rng=None, attraction=1.0, repulsion=0.04, cohesion=0.6, damping=0.5):
    """Artificial potential field: attraction to the target, repulsion from agents closer than 2.5 radii of contact,
    cohesion toward neighbours drifting out of the flock radius, and velocity damping. obs (..., obs_dim) -> (..., 2).
    """
    cfg = config if config is not None else FlockingConfig(n_agents=n_agents)
    parts = split_observation(obs.astype(np.float64), n_agents, cfg.sensing_radius is not None)
    target, rel_pos, seen = parts["target"], parts["rel_pos"], parts["seen"]
    dist = np.maximum(np.linalg.norm(rel_pos, axis=-1), 1e-6)  # (..., n-1)
    unit = rel_pos / dist[..., None]
    to_target = np.linalg.norm(target, axis=-1, keepdims=True)
    force = attraction * target / np.maximum(to_target, 1.0)
    near = 5 * cfg.agent_radius
    push = np.where((dist < near) & seen, repulsion * (1.0 / dist - 1.0 / near) / dist, 0.0)
    force -= (push[..., None] * unit).sum(axis=-2)
    pull = np.where(seen, np.maximum(dist - 0.7 * cfg.flock_radius, 0.0), 0.0)
    force += cohesion * (pull[..., None] * unit).sum(axis=-2)
    force -= damping * parts["velocity"]
    return np.clip(force, -1.0, 1.0)


def random_policy(obs, n_agents, config=None, rng=None):
    """Uniform random actions in [-1, 1]^2."""
    rng = np.random.default_rng() if rng is None else rng
    return rng.uniform(-1.0, 1.0, size=obs.shape[:-1] + (2,))


def evaluate_policy(policy, episodes, seed=0, **env_kwargs):
    """One episode in each of `episodes` parallel environments (so short episodes are not over-counted).

    policy(obs (E, n, obs_dim), n_agents, config, rng) -> actions (E, n, 2). Returns per-episode arrays: return (mean
    over agents), length, success, collisions, flock_broken, and timeout_clean (truncated without contact or break).
    """
    env_ = make_vec_env(ENV_ID, episodes, seed, env_kwargs)
    config, rng = env_.core.config, np.random.default_rng(seed)
    obs, finished = env_.reset(), np.zeros(episodes, dtype=bool)
    stats = {key: np.zeros(episodes) for key in ("return", "length", "success", "collisions", "flock_broken", "timeout_clean")}
    while not finished.all():
        obs, _, _, truncations, infos = env_.step(policy(obs, config.n_agents, config, rng))
        episode = infos["episode"]
        new = episode["done"] & ~finished
        stats["return"][new] = episode["return"][new].mean(axis=-1)
        for key in ("length", "success", "collisions", "flock_broken"):
            stats[key][new] = episode[key][new]
        stats["timeout_clean"][new] = truncations[new, 0] & (episode["collisions"][new] == 0) & ~episode["flock_broken"][new]
        finished |= episode["done"]
    return stats


def save_video(frames, path, fps=10):
    """Write a list of RGB frames to path: .gif (Pillow) or .mp4 (imageio-ffmpeg). Encoded in memory, then written, so
    that a failed write (a full disk) is this function's OSError, not an error an encoder's cleanup drops."""
    import imageio.v2 as imageio

    extension = os.path.splitext(str(path))[1].lower()
    if extension == ".gif":
        data = imageio.mimwrite("<bytes>", frames, format=extension, duration=1000 / fps, loop=0)
    else:
        data = imageio.mimwrite("<bytes>", frames, format=extension, fps=fps)
    with open(path, "wb") as f:
        f.write(data)


POLICIES = {"potential_field": potential_field_policy, "greedy": greedy_policy, "random": random_policy}


def main(argv=None):
    """Render one episode of a hand-made policy: python flocking_env.py --policy potential_field --out episode.gif"""
    import argparse

    parser = argparse.ArgumentParser(prog="flocking_env.py", description="Render one flocking episode of a hand-made policy.")
    parser.add_argument("--policy", choices=sorted(POLICIES), default="potential_field")
    parser.add_argument("--n-agents", type=int, default=4, help="number of agents (>= 2)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the episode and the policy, in [0, 2**32 - 1]")
    parser.add_argument("--out", default="episode.gif", help=".gif or .mp4 for the episode, .png for one picture of it")
    args = parser.parse_args(argv)
    if args.n_agents < 2:
        parser.error(f"--n-agents must be >= 2, got {args.n_agents}")
    if not 0 <= args.seed < 2**32:
        parser.error(f"--seed must be in [0, 2**32 - 1], got {args.seed}")
    if os.path.splitext(args.out)[1].lower() not in (".gif", ".mp4", ".png"):
        parser.error(f"--out must end in .gif, .mp4 or .png, got {args.out!r}")
    try:
        env_ = parallel_env(n_agents=args.n_agents, render_mode="rgb_array")
    except ValueError as err:  # a team too large for the machine's memory
        parser.error(str(err))
    if os.path.exists(args.out) and not os.path.isfile(args.out):  # a device such as /dev/full, a pipe or a folder
        parser.error(f"cannot write --out {args.out}: {'is a folder' if os.path.isdir(args.out) else 'not a regular file'}")
    existed = os.path.lexists(args.out)
    try:  # before the episode: a file that cannot be created is refused now, not after the work
        open(args.out, "ab").close()
    except OSError as err:
        parser.error(f"cannot write --out {args.out}: {err.strerror}")
    if not existed:
        os.remove(args.out)
    obs, _ = env_.reset(seed=args.seed)
    rng, frames, total = np.random.default_rng(args.seed), [env_.render()], 0.0
    while env_.agents:
        batch = np.stack([obs[a] for a in env_.agents])
        actions = POLICIES[args.policy](batch, args.n_agents, env_.config, rng)
        obs, rewards, terminations, _, infos = env_.step({a: actions[i] for i, a in enumerate(env_.agents)})
        total += np.mean(list(rewards.values()))
        frames.append(env_.render())
    success = bool(next(iter(infos.values()))["is_success"])
    print(f"{args.policy}: {len(frames) - 1} steps, mean return {total:.2f}, success {success}")
    try:
        if args.out.lower().endswith(".png"):
            import imageio.v2 as imageio

            stack = np.stack(frames)
            visited = (np.all(stack == (30, 80, 200), axis=-1) | np.all(stack == (220, 30, 30), axis=-1)).any(axis=0)
            picture = frames[-1].copy()  # the last frame over the agents' paths
            picture[visited & np.all(picture == 255, axis=-1)] = (185, 200, 240)
            data = imageio.imwrite("<bytes>", picture, format=".png")
            with open(args.out, "wb") as f:
                f.write(data)
        else:
            save_video(frames, args.out)
    except OSError as err:  # e.g. the disk filled up during the episode
        if not existed:  # no truncated picture left behind
            with contextlib.suppress(OSError):
                os.remove(args.out)
        parser.exit(1, f"flocking_env.py: error: cannot write --out {args.out}: {err.strerror or err}\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
