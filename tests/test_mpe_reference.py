"""experiments/mpe_reference.py: the hand-made policies' actions, where their controller steers, how they rank, and
that the score is the one maddpg.py's evaluate gives the same policy."""

import importlib
import json

import mpe_reference as ref
import numpy as np
import pytest
import torch

import flocking_env

KWARGS = ref.ENV_KWARGS


def force(action):
    """The force direction mpe2 makes of a mover's action (..., 5): (a[2] - a[1], a[4] - a[3])."""
    return np.stack([action[..., 2] - action[..., 1], action[..., 4] - action[..., 3]], axis=-1)


def spread_obs(landmarks, others=((3.0, 3.0), (-3.0, 3.0)), velocity=(0.0, 0.0)):
    """A hand-made simple_spread (N=3) observation (1, 18): landmarks and others relative to the agent."""
    parts = [velocity, (0.5, -0.5), *landmarks, *others, (0.0, 0.0, 0.0, 0.0)]
    return np.concatenate([np.asarray(p, dtype=np.float32).ravel() for p in parts])[None]


def assert_points_at(action, direction):
    f, d = force(action)[0], np.asarray(direction, dtype=np.float64)
    assert np.dot(f, d) / (np.linalg.norm(f) * np.linalg.norm(d)) > 0.999, (f, d)


@pytest.mark.parametrize("task", list(ref.POLICIES))
def test_every_policy_acts_in_its_box_with_the_vec_envs_shape(task):
    envs = flocking_env.make_vec_env(task, 4, None, KWARGS)
    obs = envs.reset(seed=7)
    obs = np.concatenate([obs, 100 * obs])  # far targets too: the controller's force must stay within the Box
    for name, make_policy in ref.POLICIES[task].items():
        actions = make_policy(envs, 16.0, np.random.default_rng(0))(obs)
        assert actions.shape == (8, envs.n_agents, envs.act_dim), name
        assert actions.dtype == np.float32, name
        assert (actions >= envs.action_low).all() and (actions <= envs.action_high).all(), name  # padding: low = high = 0


def test_random_policy_spreads_over_the_whole_box():
    envs = flocking_env.make_vec_env(ref.SPEAKER_LISTENER, 1, None, KWARGS)
    obs = np.zeros((4000, envs.n_agents, envs.obs_dim), dtype=np.float32)
    actions = ref.POLICIES[ref.SPEAKER_LISTENER]["random"](envs, None, np.random.default_rng(0))(obs)
    speaker, listener = actions[:, 0, :3], actions[:, 1]
    assert np.allclose(speaker.mean(axis=0), 0.5, atol=0.03) and np.allclose(listener.mean(axis=0), 0.5, atol=0.03)
    assert speaker.min() < 0.01 and speaker.max() > 0.99 and (actions[:, 0, 3:] == 0).all()  # the padding stays 0


def test_controller_pushes_the_agent_toward_its_target():
    target = np.array([[0.3, -0.4]], dtype=np.float32)
    assert_points_at(ref.fly_to(target, np.zeros((1, 2), np.float32), 2.0), (0.3, -0.4))  # below saturation
    far = ref.fly_to(100 * target, np.zeros((1, 2), np.float32), 2.0)
    assert_points_at(far, (0.3, -0.4))  # saturated: scaled as a whole, not clipped axis by axis
    assert np.abs(force(far)).max() == pytest.approx(1.0)
    # moving toward it already: the agent aims at the target minus the COAST x velocity it will still coast
    velocity = np.array([[0.5, 0.0]], dtype=np.float32)
    assert_points_at(ref.fly_to(target, velocity, 2.0), (0.3 - ref.COAST * 0.5, -0.4))


def test_controller_drives_a_real_mpe2_agent_onto_its_landmark():
    envs = flocking_env.make_vec_env(ref.SPREAD, 1, None, KWARGS)
    policy = ref.team(envs, [ref.assignment(k, 8.0) for k in range(3)])
    obs = envs.reset(seed=3)
    start = np.linalg.norm(obs[0, 0, 4:6])
    for _ in range(20):
        obs, *_ = envs.step(policy(obs))
    assert start > 0.3 and np.linalg.norm(obs[0, 0, 4:6]) < 0.15  # agent 0 sits on landmark 0


def test_spread_policies_pick_their_landmark():
    # landmarks 0 (0.1, 0), 1 (-1, 0), 2 (5, 5); the others at (0.2, 0) and (5, 5.1). Nearest: landmark 0. The least
    # total distance: the other beside landmark 0 takes it (0.1 + 1.0 < 0.1 + 1.2), so this agent takes landmark 1.
    obs = spread_obs([(0.1, 0.0), (-1.0, 0.0), (5.0, 5.0)], others=[(0.2, 0.0), (5.0, 5.1)])
    assert_points_at(ref.nearest_landmark(2.0)(obs), (0.1, 0.0))
    assert_points_at(ref.matching(2.0)(obs), (-1.0, 0.0))
    assert_points_at(ref.assignment(2, 2.0)(obs), (5.0, 5.0))
    assert_points_at(ref.assignment(1, 2.0)(obs), (-1.0, 0.0))


def test_scripted_pair_names_the_goal_and_the_listener_flies_to_it():
    envs = flocking_env.make_vec_env(ref.SPEAKER_LISTENER, 3, None, KWARGS)
    world_colours = np.stack([lm.color for lm in envs.envs[0].unwrapped.world.landmarks]).astype(np.float32)
    assert (ref.speaker(world_colours) == np.eye(3)).all()  # landmark k's colour -> message k
    landmarks = np.array([0.5, 0.0, 0.0, 0.7, -0.4, -0.4], dtype=np.float32)
    obs = np.zeros((4, 11), dtype=np.float32)
    obs[:, 2:8] = landmarks
    obs[:3, 8:11] = np.eye(3)  # messages naming landmarks 0, 1, 2; the last heard nothing yet
    actions = ref.listener(2.0)(obs)
    for k, target in enumerate([(0.5, 0.0), (0.0, 0.7), (-0.4, -0.4), landmarks.reshape(3, 2).mean(axis=0)]):
        assert_points_at(actions[k : k + 1], target)


def test_on_a_few_spread_episodes_assignment_beats_nearest_landmark_beats_random():
    spread = flocking_env.make_vec_env(ref.SPREAD, 16, None, KWARGS)
    policies, rng = ref.POLICIES[ref.SPREAD], np.random.default_rng(0)
    score = {name: ref.evaluate(make(spread, 4.0, rng), spread, 100_011) for name, make in policies.items()}
    assert score["assignment"] > score["nearest landmark"] + 3 > score["random"] + 6  # -7.3, -15.8, -23.8
    assert score["matching"] > score["nearest landmark"] + 3  # -7.5: on 16 episodes level with assignment


def test_on_a_few_speaker_listener_episodes_the_pair_beats_random_and_a_listener_deaf_to_the_message():
    pair = flocking_env.make_vec_env(ref.SPEAKER_LISTENER, 16, None, KWARGS)
    policies = ref.POLICIES[ref.SPEAKER_LISTENER]
    score = ref.evaluate(policies["scripted pair"](pair, 4.0, None), pair, 100_011)  # -5.7
    assert score > 10 + ref.evaluate(policies["random"](pair, None, np.random.default_rng(0)), pair, 100_011)  # -31.4
    mute = ref.team(pair, [lambda obs: np.zeros((len(obs), 3), np.float32), ref.listener(4.0)])  # to the centroid: -14.2
    assert score > 5 + ref.evaluate(mute, pair, 100_011)


def as_actor(policy):
    """The policy as maddpg.py's evaluate calls an actor: (n_agents, E, obs_dim) tensor -> (n_agents, E, act_dim)."""
    return lambda obs: torch.as_tensor(policy(obs.transpose(0, 1).numpy())).transpose(0, 1)


def test_main_scores_each_seeds_evaluation_episodes_as_maddpgs_evaluate_does(tmp_path, capsys):
    maddpg = importlib.import_module("maddpg")  # the repo root is on pytest's pythonpath
    out = tmp_path / "reference.json"
    assert ref.main(ref.Args(episodes=3, seeds=(11, 14), tuning_episodes=2, out=str(out))) == 0
    results = json.loads(out.read_text())
    assert "| simple_spread_v3 | assignment |" in capsys.readouterr().out
    assert set(results) >= {"simple_spread_v3", "simple_speaker_listener_v4", "gains", "command", "git_commit"}
    for task, policies in ref.POLICIES.items():
        envs, name_in_json = flocking_env.make_vec_env(task, 3, None, KWARGS), task.removeprefix("mpe2.")
        for name, make_policy in policies.items():
            for seed in (11, 14):
                gain = results["gains"][name_in_json].get(name)
                policy = make_policy(envs, gain, np.random.default_rng(seed + 100_000))
                expected, _, _ = maddpg.evaluate(as_actor(policy), envs, "cpu", seed + 100_000)
                assert results[name_in_json][name][str(seed)] == pytest.approx(expected, rel=1e-12), (task, name, seed)


def test_check_refuses_judging_seeds_whose_episodes_overlap_the_tuning_episodes():
    with pytest.raises(SystemExit, match="899745's evaluation episodes overlap .* 900255's evaluation episodes overlap"):
        ref.check(ref.Args(seeds=(11, 899_745, 900_255)))  # 899745's last episode is the tuning's first
    ref.check(ref.Args(seeds=(11, 899_744, 900_256)))  # 256 episodes ending just before the tuning ones, or just after
