"""The flocking environment: PettingZoo's API tests, dynamics and reward terms on hand-made states, the batched core
against the ParallelEnv, the vectorized entry point, bad inputs and the calibration ordering."""

import functools
import json
import os
import signal
import subprocess
import sys
import tracemalloc
from types import SimpleNamespace

import numpy as np
import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test

import flocking_env
from flocking_env import FlockingConfig, FlockingCore


def make_core(num_envs=1, **kwargs):
    kwargs.setdefault("accel_noise", 0.0)
    core = FlockingCore(num_envs, FlockingConfig(**kwargs), seed=0)
    core.reset()
    return core


def place(core, positions, target=(5.0, 0.0), velocities=None):
    """Put the agents of env 0 at hand-made positions (n, 2), with the target centre at `target`."""
    core.positions[0] = np.asarray(positions, dtype=np.float64)
    core.velocities[0] = 0.0 if velocities is None else np.asarray(velocities, dtype=np.float64)
    core.targets[0] = target
    core._update_geometry()


SQUARE = [[0.0, 0.0], [0.3, 0.0], [0.0, 0.3], [0.3, 0.3]]


# PettingZoo's own tests ----------------------------------------------------------------------------------------------


def test_parallel_api():
    parallel_api_test(flocking_env.parallel_env(), num_cycles=200)


def test_aec_api():
    api_test(flocking_env.env(), num_cycles=100)


def test_seed():
    parallel_seed_test(flocking_env.parallel_env)


def test_max_cycles():
    # PettingZoo's test steps unseeded random actions and needs the episode to reach max_cycles (4 steps); on the
    # Markov env a random first contact ends it earlier now and then (a flaky failure), so failures do not end it here
    # (no success is possible within 4 steps)
    keep_going = SimpleNamespace(
        parallel_env=functools.partial(flocking_env.parallel_env, terminate_on_failure=False),
        env=functools.partial(flocking_env.env, terminate_on_failure=False),
    )
    max_cycles_test(keep_going)


def test_metadata_and_spaces():
    env = flocking_env.parallel_env(n_agents=3)
    assert env.metadata["name"] == "flocking_v0"
    assert "rgb_array" in env.metadata["render_modes"]
    assert env.possible_agents == ["agent_0", "agent_1", "agent_2"]
    assert env.observation_space("agent_0").shape == (4 + 4 * 2,)
    assert np.all(env.action_space("agent_1").low == -1) and np.all(env.action_space("agent_1").high == 1)


# Dynamics --------------------------------------------------------------------------------------------------------------


def test_double_integrator_step_matches_formula():
    core = make_core()
    place(core, SQUARE, velocities=[[0.1, 0.0]] * 4)
    cfg = core.config
    action = np.array([0.5, -0.25])
    core.step(np.tile(action, (1, 4, 1)))
    v = (1 - cfg.damping * cfg.dt) * np.array([0.1, 0.0]) + cfg.max_accel * action * cfg.dt
    np.testing.assert_allclose(core.velocities[0, 0], v)
    np.testing.assert_allclose(core.positions[0, 0], np.array(SQUARE[0]) + v * cfg.dt)


def test_speed_cap_and_action_clipping():
    core = make_core()
    place(core, SQUARE, velocities=[[0.99, 0.0]] * 4)
    core.step(np.full((1, 4, 2), 1.0))
    np.testing.assert_allclose(np.linalg.norm(core.velocities[0], axis=-1), core.config.max_speed)
    clipped, huge = make_core(), make_core()
    place(clipped, SQUARE)
    place(huge, SQUARE)
    clipped.step(np.full((1, 4, 2), 1.0))
    huge.step(np.full((1, 4, 2), 50.0))
    np.testing.assert_array_equal(clipped.positions, huge.positions)


def test_gusts_are_seeded_noise():
    a, b = make_core(accel_noise=1.0), make_core(accel_noise=1.0)
    still = make_core()
    for core in (a, b, still):
        place(core, SQUARE)
        core.step(np.zeros((1, 4, 2)))
    np.testing.assert_array_equal(a.positions, b.positions)
    assert not np.allclose(a.positions, still.positions)


def test_reset_starts_a_connected_flock_at_rest_without_contact():
    core = FlockingCore(64, FlockingConfig(n_agents=5), seed=3)
    core.reset()
    cfg = core.config
    assert np.all(core.velocities == 0)
    assert core.reach.all()  # connected
    assert not core.collisions.any()
    assert np.abs(core.positions.mean(axis=1)).max() < 0.2
    dist = np.linalg.norm(core.targets, axis=-1)
    assert np.all((dist >= cfg.target_distance_min) & (dist <= cfg.target_distance_max))


# Rewards and episode end ---------------------------------------------------------------------------------------------


def test_collision_detection_and_penalty():
    core = make_core()
    d = 2 * core.config.agent_radius
    place(core, [[0.0, 0.0], [d - 0.01, 0.0], [0.0, 0.3], [0.3, 0.3]])
    _, _, _, _, info = core.step(np.zeros((1, 4, 2)))
    np.testing.assert_array_equal(info["contacts"][0], [1, 1, 0, 0])
    np.testing.assert_allclose(info["reward_collision"][0], [-1.0, -1.0, 0.0, 0.0])
    place(core, [[0.0, 0.0], [d + 0.01, 0.0], [0.0, 0.3], [0.3, 0.3]])
    _, _, _, _, info = core.step(np.zeros((1, 4, 2)))
    assert info["contacts"].sum() == 0 and np.all(info["reward_collision"] == 0)


def test_flock_break_detection_and_penalty():
    core = make_core()
    place(core, [[0.0, 0.0], [0.3, 0.0], [0.0, 0.3], [3.0, 3.0]])
    _, _, _, _, info = core.step(np.zeros((1, 4, 2)))
    assert info["flock_broken"][0]
    penalty = core.config.flock_penalty
    np.testing.assert_allclose(info["reward_flock"][0], [-penalty / 3] * 3 + [-penalty])
    # a chain is connected even though the ends are far apart
    place(core, [[0.0, 0.0], [0.6, 0.0], [1.2, 0.0], [1.8, 0.0]])
    _, _, _, _, info = core.step(np.zeros((1, 4, 2)))
    assert not info["flock_broken"][0] and np.all(info["reward_flock"] == 0)


def test_progress_reward_is_distance_gain_to_the_target_disc():
    core = make_core()
    radius = core.config.scaled_target_radius
    place(core, SQUARE, target=(2.0, 0.0), velocities=[[1.0, 0.0]] * 4)
    before = np.linalg.norm(core.targets[0] - core.positions[0], axis=-1) - radius
    _, rewards, _, _, info = core.step(np.zeros((1, 4, 2)))
    after = np.linalg.norm(core.targets[0] - core.positions[0], axis=-1) - radius
    np.testing.assert_allclose(info["reward_progress"][0], before - after)
    np.testing.assert_allclose(rewards[0], before - after, rtol=1e-6)


def test_success_terminates_with_bonus_only_when_clean():
    core = make_core()
    inside = np.array([[-0.1, -0.1], [0.1, -0.1], [-0.1, 0.1], [0.1, 0.1]])
    place(core, inside + 2.0, target=(2.0, 2.0))
    _, rewards, terminated, truncated, info = core.step(np.zeros((1, 4, 2)))
    assert terminated[0] and not truncated[0] and info["is_success"][0]
    np.testing.assert_allclose(info["reward_success"][0], core.config.success_bonus)
    # without termination on failure, the same arrival after a collision earlier in the episode is not a success
    core = make_core(terminate_on_failure=False)
    place(core, [[0.0, 0.0], [0.05, 0.0], [0.0, 0.3], [0.3, 0.3]])
    _, _, terminated, _, _ = core.step(np.zeros((1, 4, 2)))
    assert not terminated[0]
    place(core, inside + 2.0, target=(2.0, 2.0))
    _, _, terminated, _, info = core.step(np.zeros((1, 4, 2)))
    assert not terminated[0] and not info["is_success"][0] and np.all(info["reward_success"] == 0)


@pytest.mark.parametrize(
    "failure",
    [
        [[0.0, 0.0], [0.05, 0.0], [0.0, 0.3], [0.3, 0.3]],  # agents 0 and 1 in contact
        [[0.0, 0.0], [0.3, 0.0], [0.0, 0.3], [3.0, 3.0]],  # agent 3 cut off from the flock
    ],
    ids=["contact", "flock break"],
)
def test_the_first_failure_terminates_the_episode_with_its_penalty(failure):
    """The Markov fix: success needs a clean episode, so the first contact or flock break ends it (not a success, no
    bonus, that step's penalty paid); every state an episode goes on from can still succeed."""
    core = make_core()
    place(core, SQUARE)
    _, _, terminated, _, _ = core.step(np.zeros((1, 4, 2)))
    assert not terminated[0]  # a clean step goes on
    place(core, failure)
    _, rewards, terminated, truncated, info = core.step(np.zeros((1, 4, 2)))
    assert terminated[0] and not truncated[0] and not info["is_success"][0]
    assert np.all(info["reward_success"] == 0) and (rewards[0] < info["reward_progress"][0]).any()
    env = flocking_env.make_vec_env("flocking_v0", 1, 0, {"accel_noise": 0.0})
    env.core.positions[0] = np.asarray(failure, dtype=np.float64)
    env.core._update_geometry()
    _, _, terminations, truncations, infos = env.step(np.zeros((1, 4, 2), dtype=np.float32))
    assert terminations.all() and not truncations.any() and infos["episode"]["done"][0]
    assert infos["episode"]["success"][0] == 0 and infos["episode"]["length"][0] == 1


def test_reward_scale_multiplies_every_term():
    runs = []
    for scale in (1.0, 10.0):
        core = make_core(reward_scale=scale)
        place(core, [[0.0, 0.0], [0.05, 0.0], [0.0, 0.3], [3.0, 3.0]], velocities=[[1.0, 0.0]] * 4)
        runs.append(core.step(np.zeros((1, 4, 2))))
    (_, rewards1, _, _, info1), (_, rewards10, _, _, info10) = runs
    for term in ("reward_progress", "reward_collision", "reward_flock", "reward_success"):
        np.testing.assert_allclose(info10[term], 10.0 * info1[term])
    assert (info1["reward_collision"] != 0).any() and (info1["reward_flock"] != 0).any()
    np.testing.assert_allclose(rewards10, 10.0 * rewards1, rtol=1e-6)


def test_time_limit_is_truncation_not_termination():
    env = flocking_env.parallel_env(max_cycles=7)
    env.reset(seed=0)
    for _ in range(7):
        _, _, terminations, truncations, _ = env.step({a: np.zeros(2, dtype=np.float32) for a in env.agents})
    assert all(truncations.values()) and not any(terminations.values())
    assert env.agents == []


def test_infos_carry_each_reward_term():
    env = flocking_env.parallel_env()
    env.reset(seed=0)
    _, rewards, _, _, infos = env.step({a: np.ones(2, dtype=np.float32) for a in env.agents})
    for agent, info in infos.items():
        terms = sum(info[k] for k in ("reward_progress", "reward_collision", "reward_flock", "reward_success"))
        assert rewards[agent] == pytest.approx(terms, abs=1e-6)


# Observations ----------------------------------------------------------------------------------------------------------


def test_observation_layout():
    core = make_core(n_agents=3)
    place(core, [[0.0, 0.0], [0.3, 0.0], [0.0, 0.4]], target=(2.0, 1.0), velocities=[[0.1, 0.2], [0.0, 0.0], [0.3, 0.0]])
    obs = core.observations()[0]
    np.testing.assert_allclose(obs[1], [0.0, 0.0, 1.7, 1.0, -0.3, 0.0, 0.1, 0.2, -0.3, 0.4, 0.3, 0.0], atol=1e-6)
    parts = flocking_env.split_observation(obs, 3)
    np.testing.assert_allclose(parts["rel_pos"][1], [[-0.3, 0.0], [-0.3, 0.4]], atol=1e-6)


def test_sensing_radius_hides_far_agents():
    core = make_core(n_agents=3, sensing_radius=0.5)
    place(core, [[0.0, 0.0], [0.3, 0.0], [0.0, 0.6]])
    obs = core.observations()[0, 0]
    assert obs.shape == (4 + 5 * 2,)
    np.testing.assert_allclose(obs[4:], [0.3, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0], atol=1e-6)


def dense_observations(core):
    """The observations as the env computed them until 2026-12-18: one product with a dense (4n+2) x n obs_dim map
    (memory n^3), then the sensing mask. The reference the gathered observations must equal byte for byte."""
    n, cfg = core.n_agents, core.config
    width = 4 + 4 * (n - 1)
    w = np.zeros((4 * n + 2, n * width))
    for i in range(n):
        col = i * width
        w[4 * i + 2 : 4 * i + 4, col : col + 2] = np.eye(2)  # own velocity
        w[4 * n :, col + 2 : col + 4] = np.eye(2)  # target centre ...
        w[4 * i : 4 * i + 2, col + 2 : col + 4] -= np.eye(2)  # ... minus own position
        for k, j in enumerate(j for j in range(n) if j != i):
            w[4 * j : 4 * j + 4, col + 4 + 4 * k : col + 8 + 4 * k] += np.eye(4)  # (p_j, v_j) ...
            w[4 * i : 4 * i + 4, col + 4 + 4 * k : col + 8 + 4 * k] -= np.eye(4)  # ... minus (p_i, v_i)
    state = np.concatenate([core.positions, core.velocities], axis=-1).reshape(core.num_envs, -1)
    obs = (np.concatenate([state, core.targets], axis=-1) @ w).reshape(core.num_envs, n, -1)
    if cfg.sensing_radius is not None:
        rel = obs[..., 4:].reshape(core.num_envs, n, n - 1, 4)
        seen = (np.take_along_axis(core.pair_sq, core.others[None], axis=2) <= cfg.sensing_radius**2)[..., None]
        obs = np.concatenate([obs[..., :4], np.concatenate([rel * seen, seen], axis=-1).reshape(rel.shape[:2] + (-1,))], -1)
    return obs.astype(np.float32)


@pytest.mark.parametrize("n_agents", [3, 4, 8])
@pytest.mark.parametrize("sensing_radius", [None, 0.5])
def test_gathered_observations_are_the_dense_maps_bytes(n_agents, sensing_radius):
    """The observations are gathered from the state (memory E n^2) instead of one product with a dense map that grew as
    n^3 (954 GiB at 2000 agents); every byte stayed the same, signed zeros of a hand-made state included."""
    core = FlockingCore(6, FlockingConfig(n_agents=n_agents, sensing_radius=sensing_radius, max_cycles=20), seed=n_agents)
    obs, rng = core.reset(), np.random.default_rng(0)
    for t in range(40):
        assert obs.tobytes() == dense_observations(core).tobytes(), t
        obs, _, terminated, truncated, _ = core.step(rng.uniform(-1.2, 1.2, (6, n_agents, 2)))
        if (terminated | truncated).any():
            obs = core.reset(terminated | truncated)
    core.positions[0, :2], core.velocities[0, :2], core.targets[0] = -0.0, -0.0, (-0.0, 1.0)  # coincident, signed zeros
    core._update_geometry()
    assert core.observations().tobytes() == dense_observations(core).tobytes()


def test_a_step_needs_memory_in_e_n_squared_and_its_estimate_bounds_it():
    for num_envs, n_agents, sensing_radius in ((1, 128, None), (16, 64, 0.6)):
        tracemalloc.start()
        env = flocking_env.make_vec_env("flocking_v0", num_envs, 0, {"n_agents": n_agents, "sensing_radius": sensing_radius})
        obs = env.reset()
        for _ in range(2):
            obs = env.step(np.zeros((num_envs, n_agents, 2)))[0]
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert obs.shape == (num_envs, n_agents, env.obs_dim)
        assert peak <= flocking_env.step_memory(num_envs, n_agents)  # 2.1 MB and 7.4 MB, where the dense map took 268 MB


def test_a_team_too_large_for_the_machine_is_refused_before_allocating(monkeypatch):
    monkeypatch.setattr(flocking_env, "machine_memory", lambda: 2**30)
    FlockingCore(4, FlockingConfig(n_agents=32))
    with pytest.raises(ValueError, match=r"4 environment\(s\) of 2000 agents need about 1.7 GiB .* machine.s 1.0 GiB"):
        FlockingCore(4, FlockingConfig(n_agents=2000))
    monkeypatch.undo()
    with pytest.raises(ValueError, match=r"of 1000000 agents need about 119,209.3 GiB"):
        flocking_env.parallel_env(n_agents=10**6)  # at once, not after building n^2 index arrays
    with pytest.raises(ValueError, match="need about"):
        flocking_env.make_vec_env("flocking_v0", 10**9, 0)


# Batched core == ParallelEnv -------------------------------------------------------------------------------------------


def test_batched_core_and_parallel_env_give_identical_trajectories():
    env = flocking_env.parallel_env()
    core = FlockingCore(1, FlockingConfig(), seed=None)
    observations, _ = env.reset(seed=11)
    core.seed(11)
    core_obs = core.reset()
    rng = np.random.default_rng(0)
    for _ in range(60):
        np.testing.assert_array_equal(np.stack([observations[a] for a in env.possible_agents]), core_obs[0])
        actions = rng.uniform(-1.2, 1.2, size=(1, 4, 2))
        observations, rewards, terminations, truncations, _ = env.step({a: actions[0, i] for i, a in enumerate(env.agents)})
        core_obs, core_rewards, terminated, truncated, _ = core.step(actions)
        np.testing.assert_array_equal(np.array(list(rewards.values()), dtype=np.float32), core_rewards[0])
        assert all(v == terminated[0] for v in terminations.values())
        assert all(v == truncated[0] for v in truncations.values())
        if terminated[0] or truncated[0]:  # random actions soon end an episode with a contact or a flock break
            break


def test_batched_core_is_reproducible_for_a_seed():
    runs = []
    for _ in range(2):
        core = FlockingCore(8, FlockingConfig(), seed=5)
        obs = [core.reset()]
        for t in range(20):
            obs.append(core.step(np.full((8, 4, 2), 0.3 * np.sin(t)))[0])
        runs.append(np.stack(obs))
    np.testing.assert_array_equal(runs[0], runs[1])


# Vectorized entry point ------------------------------------------------------------------------------------------------


def test_vec_env_autoreset_final_obs_and_episode_stats():
    env = flocking_env.make_vec_env("flocking_v0", num_envs=3, seed=0, env_kwargs={"max_cycles": 5})
    obs = env.reset()
    assert obs.shape == (3, 4, env.obs_dim)
    total = np.zeros((3, 4))
    for _ in range(5):
        next_obs, rewards, terminations, truncations, infos = env.step(np.zeros((3, 4, 2)))
        total += rewards
    assert truncations.all() and not terminations.any()
    ep = infos["episode"]
    assert ep["done"].all() and np.all(ep["length"] == 5)
    np.testing.assert_allclose(ep["return"], total, rtol=1e-5)
    assert not np.array_equal(next_obs, infos["final_obs"])  # next_obs starts the new episode
    np.testing.assert_array_equal(env.core.steps, 0)


def test_vec_env_json_kwargs_and_bad_ids():
    env = flocking_env.make_vec_env("flocking_v0", 2, 0, json.dumps({"n_agents": 3}))
    assert env.n_agents == 3
    for env_id in ["no_such_module_xyz", "", ".", ".flocking_env", "mpe2..x", "a b", None, 5]:  # importlib: ValueError...
        with pytest.raises(ValueError, match=f"unknown env id {env_id!r}: use 'flocking_v0'"):
            flocking_env.make_vec_env(env_id, 1)
    with pytest.raises(ValueError, match="not valid JSON"):
        flocking_env.make_vec_env("flocking_v0", 1, 0, "{n_agents: 3")
    with pytest.raises(ValueError, match="JSON object"):
        flocking_env.make_vec_env("flocking_v0", 1, 0, "[1, 2]")
    with pytest.raises(ValueError, match="num_envs"):
        flocking_env.make_vec_env("flocking_v0", 0)


def test_vec_env_stacks_pettingzoo_envs_and_pads_heterogeneous_agents():
    env = flocking_env.make_vec_env("mpe2.simple_adversary_v3", 2, 0, {"continuous_actions": True, "max_cycles": 3})
    assert env.obs_dims == [8, 10, 10] and env.obs_dim == 10
    obs = env.reset()
    assert obs.shape == (2, 3, 10) and np.all(obs[:, 0, 8:] == 0)
    for _ in range(3):
        obs, rewards, terminations, truncations, infos = env.step(np.full((2, 3, env.act_dim), 0.5, dtype=np.float32))
    assert infos["episode"]["done"].all() and np.all(infos["episode"]["length"] == 3)
    np.testing.assert_array_equal(env.action_low, 0.0)


def test_vec_env_pettingzoo_is_seeded():
    kwargs = {"continuous_actions": True, "N": 3}
    a = flocking_env.make_vec_env("mpe2.simple_spread_v3", 2, 7, kwargs).reset()
    b = flocking_env.make_vec_env("mpe2.simple_spread_v3", 2, 7, kwargs).reset()
    np.testing.assert_array_equal(a, b)


# Bad input -------------------------------------------------------------------------------------------------------------


def test_bad_actions_raise_clear_errors():
    env = flocking_env.parallel_env()
    env.reset(seed=0)
    good = {a: np.zeros(2, dtype=np.float32) for a in env.agents}
    with pytest.raises(ValueError, match="agent_2 must have shape"):
        env.step({**good, "agent_2": np.zeros(3)})
    with pytest.raises(ValueError, match="agent_1 is not finite"):
        env.step({**good, "agent_1": np.array([np.nan, 0.0])})
    with pytest.raises(ValueError, match="agent_3 is not finite"):
        env.step({**good, "agent_3": np.array([0.0, np.inf])})
    with pytest.raises(ValueError, match="missing actions"):
        env.step({"agent_0": np.zeros(2)})
    core = make_core()
    with pytest.raises(ValueError, match="shape"):
        core.step(np.zeros((1, 3, 2)))
    with pytest.raises(ValueError, match="agent_2"):
        core.step(np.where(np.arange(4)[None, :, None] == 2, np.nan, 0.0) * np.ones((1, 4, 2)))


def test_bad_kwargs_raise_clear_errors():
    with pytest.raises(TypeError, match="valid ones are"):
        flocking_env.parallel_env(n_agent=3)
    with pytest.raises(ValueError, match="n_agents"):
        flocking_env.parallel_env(n_agents=1)
    with pytest.raises(ValueError, match="max_speed"):
        flocking_env.parallel_env(max_speed=-1.0)
    with pytest.raises(ValueError, match="render_mode"):
        flocking_env.parallel_env(render_mode="human")
    with pytest.raises(ValueError, match="reward_scale"):
        flocking_env.parallel_env(reward_scale=0.0)


def step_one_action(api, action):
    """Step one of the env's four APIs with `action` as the first agent's action (the others' are zero)."""
    if api == "parallel":
        env = flocking_env.parallel_env()
        env.reset(seed=0)
        return env.step({a: action if a == "agent_0" else np.zeros(2) for a in env.agents})
    if api == "aec":
        env = flocking_env.env()
        env.reset(seed=0)
        return env.step(action)
    if api == "vec":
        env = flocking_env.make_vec_env("flocking_v0", 2, 0)
    else:
        env = flocking_env.make_vec_env("mpe2.simple_spread_v3", 2, 0, {"continuous_actions": True, "N": 2})
    env.reset()
    actions = np.zeros((2, env.n_agents, env.act_dim), dtype=object)
    actions[0, 0, :2] = action
    return env.step(actions.tolist())


@pytest.mark.parametrize("api", ["parallel", "aec", "vec", "pettingzoo vec"])
def test_complex_string_and_object_actions_are_refused_real_numbers_of_any_kind_pass(api):
    """A complex action lost its imaginary part (with a ComplexWarning at most) and the string "1" became 1.0."""
    for action, kind in (([0.5 + 1j, 0.0], "complex"), (["1", "0"], "string"), ([None, 0.0], "object")):
        with pytest.raises(ValueError, match=rf"must be real numbers \(bool, int or float\), got {kind} values"):
            step_one_action(api, action)
    for action in ([True, False], [1, 0], [0.5, -0.5], np.array([1, 0], dtype=np.int8), [10**30, 0]):
        step_one_action(api, action)


def test_an_aec_action_is_checked_when_given_and_can_be_replaced():
    env = flocking_env.env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action of agent_0 must be real numbers"):
        env.step(np.array([0.5j, 0.0]))
    assert env.agent_selection == "agent_0"
    for _ in range(4):
        env.step(np.zeros(2, dtype=np.float32))
    assert env.agent_selection == "agent_0" and env.rewards["agent_3"] != 0  # the cycle completed


def test_actions_for_unknown_agents_are_refused():
    env = flocking_env.parallel_env()
    env.reset(seed=0)
    good = {a: np.zeros(2) for a in env.agents}
    with pytest.raises(ValueError, match=r"actions for unknown agents \['agent_4', 'scout'\]; the agents are \['agent_0'"):
        env.step({**good, "agent_4": np.zeros(2), "scout": np.zeros(2)})
    env.step(good)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--n-agents", "1"], "--n-agents must be >= 2, got 1"),
        (["--n-agents", "99999999999"], "of 99999999999 agents need about 1.2e+15 GiB"),
        (["--seed", "-1"], "--seed must be in [0, 2**32 - 1], got -1"),
        (["--seed", "99999999999999999999"], "--seed must be in [0, 2**32 - 1], got 99999999999999999999"),
        (["--out", "f.txt"], "--out must end in .gif, .mp4 or .png, got 'f.txt'"),
        (["--out", "/nonexistent/x.png"], "cannot write --out /nonexistent/x.png: No such file or directory"),
        (["--out", "/proc/e.gif"], "cannot write --out /proc/e.gif:"),
        (["--out", "{tmp}"], "--out must end in .gif, .mp4 or .png"),
        (["--out", "{tmp}/folder.gif"], "folder.gif: is a folder"),
        (["--out", "{tmp}/full.png"], "full.png: not a regular file"),  # a link to /dev/full: every write fails
        (["--out", "{tmp}/pipe.gif"], "pipe.gif: not a regular file"),  # opening it to write would wait for a reader
    ],
)
def test_the_render_cli_refuses_bad_input_in_one_line_before_the_episode(argv, message, tmp_path, monkeypatch, capsys):
    (tmp_path / "folder.gif").mkdir()
    (tmp_path / "full.png").symlink_to("/dev/full")
    os.mkfifo(tmp_path / "pipe.gif")
    argv = [a.format(tmp=tmp_path) for a in argv]
    monkeypatch.setattr(sys, "argv", ["flocking_env.py", *argv])
    monkeypatch.chdir(tmp_path)

    def hung(signum, frame):  # a check that opened the pipe to write would wait for a reader forever
        raise TimeoutError("flocking_env.main() did not return within 60 s")

    previous = signal.signal(signal.SIGALRM, hung)
    signal.alarm(60)
    try:
        with pytest.raises(SystemExit) as exit_:
            flocking_env.main()
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    out, err = capsys.readouterr()
    assert exit_.value.code != 0 and out == ""  # refused before the episode ran (it prints a summary)
    assert err.strip().splitlines()[-1].startswith("flocking_env.py: error: ") and message in err.strip().splitlines()[-1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["folder.gif", "full.png", "pipe.gif"]  # nothing written


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
@pytest.mark.parametrize("name", ["e.png", "e.gif", "e.mp4"])
def test_the_render_cli_reports_a_write_that_fails_after_the_episode_in_one_line(name, tmp_path, monkeypatch, capsys):
    (tmp_path / name).symlink_to("/dev/full")  # taken for a regular file below: a disk that fills up during the episode
    isfile = os.path.isfile
    monkeypatch.setattr(os.path, "isfile", lambda path: path == name or isfile(path))
    monkeypatch.setattr(sys, "argv", ["flocking_env.py", "--out", name])
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(flocking_env, "parallel_env", functools.partial(flocking_env.FlockingParallelEnv, max_cycles=3))
    with pytest.raises(SystemExit) as exit_:
        flocking_env.main()
    out, err = capsys.readouterr()
    assert exit_.value.code == 1 and "wrote" not in out
    assert err.strip().splitlines() == [f"flocking_env.py: error: cannot write --out {name}: No space left on device"]


def test_the_render_cli_writes_a_picture(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["flocking_env.py", "--n-agents", "3", "--seed", "4294967295", "--out", "e.PNG"])
    monkeypatch.chdir(tmp_path)
    short = functools.partial(flocking_env.FlockingParallelEnv, max_cycles=5, render_size=100)  # a quick episode
    monkeypatch.setattr(flocking_env, "parallel_env", short)
    flocking_env.main()
    assert capsys.readouterr().out.splitlines()[-1] == "wrote e.PNG" and (tmp_path / "e.PNG").stat().st_size > 500


# Rendering -------------------------------------------------------------------------------------------------------------


def test_render_rgb_array_and_save_gif(tmp_path):
    env = flocking_env.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    frames = [env.render()]
    for _ in range(3):
        env.step({a: np.ones(2, dtype=np.float32) for a in env.agents})
        frames.append(env.render())
    frame = frames[-1]
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    assert (np.all(frame == (200, 240, 200), axis=-1)).sum() > 100  # the target disc
    assert (np.all(frame == (30, 80, 200), axis=-1)).sum() > 20  # the agents
    for name in ("episode.gif", "episode.mp4"):
        flocking_env.save_video(frames, str(tmp_path / name))
        assert (tmp_path / name).stat().st_size > 1000
    import imageio.v2 as imageio

    assert len(imageio.mimread(tmp_path / "episode.gif")) == 4
    with pytest.raises(ValueError, match="render_mode"):
        flocking_env.parallel_env().render()


# Calibration ordering --------------------------------------------------------------------------------------------------


def test_calibration_ordering():
    random, greedy, apf = (
        flocking_env.evaluate_policy(policy, 100)
        for policy in (flocking_env.random_policy, flocking_env.greedy_policy, flocking_env.potential_field_policy)
    )
    assert random["success"].mean() == 0.0
    assert 0.4 < apf["success"].mean() < 0.97 and apf["return"].mean() > random["return"].mean() + 3
    assert greedy["success"].mean() < apf["success"].mean() and (greedy["collisions"] > 0).mean() > 0.5


@pytest.mark.parametrize("policy", sorted(flocking_env.POLICIES))
def test_hand_made_policies_read_sensing_observations(policy):
    """With limited sensing each other agent has a seen flag; every hand-made policy must read that layout (greedy did
    not: it split the observation as if without sensing and failed on the reshape)."""
    stats = flocking_env.evaluate_policy(flocking_env.POLICIES[policy], 20, n_agents=6, sensing_radius=0.6)
    assert stats["length"].min() >= 1 and np.isfinite(stats["return"]).all()


def test_calibrate_script_takes_n_agents_from_env_kwargs():
    script = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmark", "calibrate.py")
    run = lambda *a: subprocess.run([sys.executable, script, "--episodes", "5", *a], capture_output=True, text=True)  # noqa: E731
    ok = run("--env-kwargs", '{"n_agents": 6, "sensing_radius": 0.6}')
    assert ok.returncode == 0 and "'n_agents': 6" in ok.stdout.splitlines()[0] and "potential field" in ok.stdout
    clash = run("--n-agents", "5", "--env-kwargs", '{"n_agents": 6}')
    assert clash.returncode == 2 and "contradicts" in clash.stderr.strip().splitlines()[-1]
    bad = run("--env-kwargs", "{oops")
    assert bad.returncode == 2 and "not valid JSON" in bad.stderr.strip().splitlines()[-1]
