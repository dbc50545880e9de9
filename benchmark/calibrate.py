"""Calibration of the flocking environment: success, return, collisions and flock breaks of hand-made policies.

    python benchmark/calibrate.py --episodes 1000 --n-agents 4 [--env-kwargs '{"accel_noise": 0.0}']

Prints a markdown table (the one in docs/flocking_env.md). Each policy acts on each agent's own observation; every
episode runs in its own environment (flocking_env.evaluate_policy), so short episodes are not over-counted.
"""

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import flocking_env  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--n-agents", type=int, default=None, help="default 4, or the n_agents of --env-kwargs")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--env-kwargs", default="{}", help="JSON dict of environment constants to override")
    args = parser.parse_args()
    try:
        env_kwargs = json.loads(args.env_kwargs)
    except json.JSONDecodeError as err:
        parser.error(f"--env-kwargs is not valid JSON ({err.msg}): {args.env_kwargs}")
    if not isinstance(env_kwargs, dict):
        parser.error(f"--env-kwargs must be a JSON dict, got {args.env_kwargs}")
    if args.n_agents is not None and env_kwargs.get("n_agents", args.n_agents) != args.n_agents:
        parser.error(f"--n-agents {args.n_agents} contradicts the n_agents of --env-kwargs {args.env_kwargs}")
    env_kwargs.setdefault("n_agents", 4 if args.n_agents is None else args.n_agents)
    if args.episodes < 1 or args.seed < 0:
        parser.error(f"--episodes must be >= 1 and --seed >= 0, got {args.episodes} and {args.seed}")
    try:  # the env's own checks, before any work
        config = flocking_env.FlockingConfig.from_kwargs(**env_kwargs)
    except (TypeError, ValueError) as err:
        parser.error(f"--env-kwargs / --n-agents: {err}")
    if flocking_env.step_memory(args.episodes, config.n_agents) > flocking_env.machine_memory():  # one env per episode
        parser.error(f"--episodes {args.episodes} of {config.n_agents} agents at once cannot fit this machine's memory")
    print(f"{args.episodes} episodes per policy, seed {args.seed}, env_kwargs {env_kwargs}\n")
    print(
        "| policy | success rate | mean return (per agent) | collisions / episode | episodes with a collision "
        "| episodes with a flock break | timeouts without collision or break | mean length |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name in ("random", "greedy", "potential_field"):
        policy = flocking_env.POLICIES[name]
        name = name.replace("_", " ")
        s = flocking_env.evaluate_policy(policy, args.episodes, args.seed, **env_kwargs)
        ci = 1.96 * np.sqrt(s["success"].mean() * (1 - s["success"].mean()) / len(s["success"]))
        print(
            f"| {name} | {100 * s['success'].mean():.1f}% +- {100 * ci:.1f} | {s['return'].mean():.2f} "
            f"| {s['collisions'].mean():.2f} | {100 * (s['collisions'] > 0).mean():.1f}% "
            f"| {100 * s['flock_broken'].mean():.1f}% | {100 * s['timeout_clean'].mean():.1f}% | {s['length'].mean():.1f} |"
        )


if __name__ == "__main__":
    main()
