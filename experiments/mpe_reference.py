"""Reference points for the MPE benchmark (issue 30): hand-made policies on mpe2's simple_spread_v3 (N=3) and
simple_speaker_listener_v4, continuous actions, 25 steps, scored exactly as the scripts score their final evaluation.

    python experiments/mpe_reference.py                     # 256 episodes of each judging seed 11-15, both tasks
    python experiments/mpe_reference.py --episodes 16 --seeds 11 --out /tmp/reference.json

Every policy acts on each agent's own observation only (`team`). The score of a policy at a judging seed S is what
`maddpg.py --seed S --final-eval-episodes 256` prints as final_eval's return for its actor: one episode in each of
--episodes copies of `flocking_env.make_vec_env(TASK, E, seed, {"continuous_actions": True})`, reset with seed
S + 100000 (copy e gets S + 100000 + e), no noise, the mean over episodes of the mean over agents of each agent's
episode return (`evaluate`, maddpg.py's evaluate without torch). A flying policy's gain is the best of GAINS on
--tuning-episodes episodes from TUNING_SEED, a seed range no evaluation uses (checked), chosen before any judging
episode is played. It prints which gain won and a markdown table (task, policy, the mean over seeds of the per-seed
score, its min-max over seeds), and writes --out: {task: {policy: {seed: score}}}, task as mpe2 names it
(simple_spread_v3, simple_speaker_listener_v4: what experiments/mpe_benchmark.py reads), plus "gains" ({task: {policy:
gain}}), "episodes", "tuning_seed", "tuning_episodes", "command" and "git_commit" (runner.git_commit()). The judging
seeds' episodes overlap, as the scripts' do: seed S plays episodes S + 100000 to S + 100255, so seeds 11 and 15 share
252 of their 256 and a deterministic policy's min-max over seeds is narrow.

What mpe2 1.1.1's source says (mpe2/_mpe_utils/simple_env.py, core.py and the two scenario files):
- A mover's continuous action a in Box(0, 1, (5,)) becomes the force u = 5 (a[2] - a[1], a[4] - a[3])
  (`agent.action.u[0] += action[0][2] - action[0][1]`, `agent.action.u[1] += action[0][4] - action[0][3]`,
  `sensitivity = 5.0`, `agent.action.u *= sensitivity`); a[0] does nothing. Each step, dt = 0.1, damping 0.25, mass 1:
  p <- p + v dt, then v <- 0.75 v + u dt (core.py's integrate_state), no speed limit in these two tasks. parallel_env
  wraps the env in pettingzoo's ClipOutOfBoundsWrapper (simple_env.make_env), so an action outside [0, 1] is clipped
  with a warning: the force per axis is at most 5, whatever the actor outputs.
- simple_spread: each agent observes [own velocity (2), own position (2), every landmark minus own position (2 N, in
  world.landmarks order, the same for every agent), every other agent minus own position (2 (N-1)), the others'
  communication (2 (N-1), always 0: the agents are silent)], 6 N = 18 numbers. Its reward: half the team's -(sum over
  landmarks of the distance of the agent nearest to it), half its own -1 for each other agent closer than 0.3.
- simple_speaker_listener: the speaker (agent 0, cannot move) observes only the goal landmark's colour (3) and its
  action is its message, Box(0, 1, (3,)); the listener observes [own velocity (2), each landmark minus own position
  (6, in world.landmarks order), the speaker's message (3)]: no colours and no position of its own. The landmarks' colours
  are fixed by their order, landmark k's the largest in channel k (0.65 in it, 0.15 in the others), so the goal colour's
  argmax is the goal's index in the listener's list. The message the listener sees after step t is the speaker's action
  of step t, so at the first step it hears only zeros. Both agents' reward is -(squared distance listener-goal).
"""

import itertools
import json
import os
import shlex
import sys
from dataclasses import dataclass

import numpy as np
import tyro
from runner import ROOT, git_commit

sys.path.insert(0, ROOT)
import flocking_env  # noqa: E402 (the repo root, where the scripts live)

SPREAD, SPEAKER_LISTENER = "mpe2.simple_spread_v3", "mpe2.simple_speaker_listener_v4"
ENV_KWARGS = {"continuous_actions": True}
EVAL_SEED_OFFSET = 100_000  # the scripts' eval_seed = seed + 100000
TUNING_SEED = 1_000_000  # the gains' tuning episodes: seeds TUNING_SEED + e, no judging seed's evaluation comes near
GAINS = (0.5, 1.0, 2.0, 4.0, 8.0, 16.0)  # force per unit of distance to the target, before the force is capped at 1
# seconds of coasting: a mover left alone still travels v dt / damping = 0.4 v (v <- 0.75 v each step), so it aims
# at its target minus 0.4 v, not to overshoot. Tried on 128 other episodes (seeds 1000-1127), best gain each: without
# the term assignment scored -13.1 (-9.9 with it), matching -9.7 (-7.2), nearest landmark -16.9 either way; 0.8, 1.2
# and 2 s did worse than 0.4 on both policies tried (nearest landmark -18.6 to -20.8, assignment -13.6 to -19.5).
COAST = 0.1 / 0.25


@dataclass
class Args:
    episodes: int = 256
    """evaluation episodes of each judging seed S (seeds S + 100000 + e, e < episodes): the scripts' --final-eval-episodes"""
    seeds: tuple[int, ...] = (11, 12, 13, 14, 15)
    """the judging seeds: the --seed of the runs the reference points stand beside"""
    tuning_episodes: int = 256
    """episodes each gain of GAINS is tried on (seeds TUNING_SEED + e), to pick each flying policy's gain"""
    out: str = "results/benchmark/reference.json"
    """the JSON file written: {task: {policy: {seed: score}}}, the gains, the command and the git commit"""


# ---------------------------------------------------------------------------------------------------------------------
# Hand-made policies: an agent's policy maps its own observations (E, obs_dims[k]) to its actions (E, act_dims[k])
# ---------------------------------------------------------------------------------------------------------------------


def mover_action(force):
    """mpe2's Box(0, 1, (5,)) action (..., 5) whose force (a[2] - a[1], a[4] - a[3]) is force (..., 2), scaled down as
    a whole where a component exceeds 1 (so the force keeps its direction; mpe2 would clip each axis on its own)."""
    force = force / np.maximum(1.0, np.abs(force).max(axis=-1, keepdims=True))
    action = np.zeros(force.shape[:-1] + (5,), dtype=np.float32)
    action[..., 1], action[..., 2] = np.maximum(-force[..., 0], 0.0), np.maximum(force[..., 0], 0.0)
    action[..., 3], action[..., 4] = np.maximum(-force[..., 1], 0.0), np.maximum(force[..., 1], 0.0)
    return action


def fly_to(target, velocity, gain):
    """The proportional controller: force gain x (target - COAST x velocity), target relative to the agent (E, 2)."""
    return mover_action(gain * (target - COAST * velocity))


def spread_view(obs):
    """A simple_spread agent's observation (E, 6 N) as its velocity (E, 2), the landmarks (E, N, 2) and the other
    agents (E, N - 1, 2), both relative to it."""
    n = obs.shape[-1] // 6
    return obs[:, 0:2], obs[:, 4 : 4 + 2 * n].reshape(-1, n, 2), obs[:, 4 + 2 * n : 4 * n + 2].reshape(-1, n - 1, 2)


def nearest_landmark(gain):
    """simple_spread: fly to the landmark nearest to the agent."""

    def act(obs):
        velocity, landmarks, _ = spread_view(obs)
        nearest = np.linalg.norm(landmarks, axis=-1).argmin(axis=-1)  # (E,)
        return fly_to(landmarks[np.arange(len(obs)), nearest], velocity, gain)

    return act


def assignment(agent, gain):
    """simple_spread: agent i flies to landmark i (every agent lists the landmarks in the same order)."""

    def act(obs):
        velocity, landmarks, _ = spread_view(obs)
        return fly_to(landmarks[:, agent], velocity, gain)

    return act


def matching(gain):
    """simple_spread: every agent computes, from its own observation, the matching of agents to landmarks of least
    total distance and flies to its landmark in it. All agents see the same geometry, so (ties aside) they agree
    without communicating. N! matchings are tried: fine for N = 3."""

    def act(obs):
        velocity, landmarks, others = spread_view(obs)
        agents = np.concatenate([np.zeros_like(others[:, :1]), others], axis=1)  # (E, N, 2), itself first
        orders = np.array(list(itertools.permutations(range(landmarks.shape[1]))))  # (N!, N): agent j -> landmark
        distances = np.linalg.norm(landmarks[:, orders] - agents[:, None], axis=-1)  # (E, N!, N)
        mine = orders[distances.sum(axis=-1).argmin(axis=-1), 0]  # (E,) the landmark the best matching gives it
        return fly_to(landmarks[np.arange(len(obs)), mine], velocity, gain)

    return act


def speaker(obs):
    """simple_speaker_listener's speaker: announce the goal's index, one-hot, as the message (its observation is the
    goal's colour, whose largest channel is the goal's index)."""
    return np.eye(3, dtype=np.float32)[obs.argmax(axis=-1)]


def listener(gain):
    """simple_speaker_listener's listener: fly to the landmark the message names; before any message (the first step)
    to the landmarks' centroid, the point of least expected squared distance to a goal drawn uniformly among them."""

    def act(obs):
        velocity, landmarks, message = obs[:, 0:2], obs[:, 2:8].reshape(-1, 3, 2), obs[:, 8:11]
        named = landmarks[np.arange(len(obs)), message.argmax(axis=-1)]
        target = np.where(message.max(axis=-1, keepdims=True) > 0, named, landmarks.mean(axis=1))
        return fly_to(target, velocity, gain)

    return act


def uniform_random(envs, agent, rng):
    """Uniform in the agent's action Box."""
    low, high = envs.action_low[agent, : envs.act_dims[agent]], envs.action_high[agent, : envs.act_dims[agent]]
    return lambda obs: rng.uniform(low, high, (len(obs), len(low))).astype(np.float32)


def team(envs, agent_policies):
    """The joint policy of agents each acting on its own observation only: observations (E, n_agents, obs_dim) ->
    actions (E, n_agents, act_dim), agent k's the output of agent_policies[k] on its observation's true size,
    zero-padded as the vec env pads."""

    def act(obs):
        actions = np.zeros((len(obs), envs.n_agents, envs.act_dim), dtype=np.float32)
        for k, policy in enumerate(agent_policies):
            actions[:, k, : envs.act_dims[k]] = policy(obs[:, k, : envs.obs_dims[k]])
        return actions

    return act


# POLICIES[task][name]: (envs, gain, rng) -> the team's policy; gain is None for the policies without one
POLICIES = {
    SPREAD: {
        "random": lambda envs, gain, rng: team(envs, [uniform_random(envs, k, rng) for k in range(envs.n_agents)]),
        "nearest landmark": lambda envs, gain, rng: team(envs, [nearest_landmark(gain)] * envs.n_agents),
        "assignment": lambda envs, gain, rng: team(envs, [assignment(k, gain) for k in range(envs.n_agents)]),
        "matching": lambda envs, gain, rng: team(envs, [matching(gain)] * envs.n_agents),
    },
    SPEAKER_LISTENER: {
        "random": lambda envs, gain, rng: team(envs, [uniform_random(envs, k, rng) for k in range(envs.n_agents)]),
        "scripted pair": lambda envs, gain, rng: team(envs, [speaker, listener(gain)]),
    },
}
TUNED = {"nearest landmark", "assignment", "matching", "scripted pair"}  # the policies with a gain


def evaluate(policy, envs, seed):
    """maddpg.py's evaluate, in numpy: one episode in each of the envs' copies (reset with seed, copy e with seed + e),
    the mean over episodes of the mean over agents of each agent's episode return."""
    obs = envs.reset(seed=seed)
    returns = np.zeros(envs.num_envs)
    finished = np.zeros(envs.num_envs, dtype=bool)
    while not finished.all():
        obs, _, _, _, infos = envs.step(policy(obs))
        episode = infos["episode"]
        new = episode["done"] & ~finished
        returns[new] = episode["return"][new].mean(axis=-1)
        finished |= episode["done"]
    return returns.mean()


def tune_gain(task, name, envs):
    """The gain of GAINS with the best score on the tuning episodes (the smaller on a tie), and each gain's score."""
    scores = {gain: evaluate(POLICIES[task][name](envs, gain, None), envs, TUNING_SEED) for gain in GAINS}
    return max(scores, key=scores.get), scores


def check(args):
    """Exit with one line naming every bad argument."""
    faults = [] if args.episodes >= 1 else [f"--episodes must be >= 1, got {args.episodes}"]
    faults += [] if args.tuning_episodes >= 1 else [f"--tuning-episodes must be >= 1, got {args.tuning_episodes}"]
    faults += [] if args.seeds else ["--seeds needs at least one seed"]
    faults += [f"--seeds: {s} is not in [0, 2**31)" for s in args.seeds if not 0 <= s < 2**31]
    faults += [f"--seeds: {s} appears twice" for s in sorted(set(args.seeds)) if args.seeds.count(s) > 1]
    overlap = [s for s in args.seeds if s + EVAL_SEED_OFFSET < TUNING_SEED + args.tuning_episodes]
    overlap = [s for s in overlap if TUNING_SEED < s + EVAL_SEED_OFFSET + args.episodes]
    faults += [f"--seeds: {s}'s evaluation episodes overlap the tuning episodes (seeds {TUNING_SEED}+)" for s in overlap]
    if faults:
        sys.exit(f"mpe_reference.py: error: {'; '.join(faults)}")


def main(args):
    check(args)
    results, all_gains, rows = {}, {}, []
    for task, policies in POLICIES.items():
        task_name = task.removeprefix("mpe2.")
        tuning_envs = flocking_env.make_vec_env(task, args.tuning_episodes, TUNING_SEED, ENV_KWARGS)
        gains = {}
        for name in policies:
            if name in TUNED:  # every gain chosen before a judging episode is played
                gains[name], scores = tune_gain(task, name, tuning_envs)
                tried = ", ".join(f"{gain:g}: {score:.2f}" for gain, score in scores.items())
                print(f"{task_name} {name}: gain {gains[name]:g} (tuning return at each gain, {tried})", flush=True)
        envs = flocking_env.make_vec_env(task, args.episodes, None, ENV_KWARGS)
        results[task_name], all_gains[task_name] = {}, gains
        for name, make_policy in policies.items():
            scores = {}
            for seed in args.seeds:
                eval_seed = seed + EVAL_SEED_OFFSET
                policy = make_policy(envs, gains.get(name), np.random.default_rng(eval_seed))
                scores[str(seed)] = float(evaluate(policy, envs, eval_seed))
            results[task_name][name] = scores
            values = list(scores.values())
            rows.append(f"| {task_name} | {name} | {np.mean(values):.2f} | {min(values):.2f} to {max(values):.2f} |")
    print(f"\nper-agent mean episode return, {args.episodes} episodes of each seed {', '.join(map(str, args.seeds))}\n")
    print("| task | policy | mean over seeds | min to max over seeds |\n|---|---|---|---|")
    print("\n".join(rows))
    results |= {"gains": all_gains, "episodes": args.episodes, "tuning_episodes": args.tuning_episodes}
    results |= {"tuning_seed": TUNING_SEED, "command": shlex.join(["python", *sys.argv]), "git_commit": git_commit()}
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(results, f, indent=1)
        f.write("\n")
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(tyro.cli(Args, description=__doc__.splitlines()[0])))
