"""Agent-steps per second of the flocking environment against mpe2's simple_spread_v3, measured in one run.

    python benchmark/env_speed.py [--n-agents 4] [--seconds 2]

Rows: the batched core (FlockingCore.step) at 1, 16, 256 and 1024 environments, the ParallelEnv (dict in, dict out,
one environment), and mpe2 simple_spread_v3 (ParallelEnv, continuous actions) with the same number of agents.
Actions are uniform random and pre-drawn; episodes are reset when they end (the core resets only the finished ones).
"""

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import flocking_env  # noqa: E402


def rate(step, agent_steps_per_call, seconds):
    """Calls step() for at least `seconds` (after a warm-up) and returns agent-steps per second."""
    for _ in range(3):
        step()
    calls, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        step()
        calls += 1
    return calls * agent_steps_per_call / (time.perf_counter() - start)


def core_stepper(num_envs, n_agents, rng):
    core = flocking_env.FlockingCore(num_envs, flocking_env.FlockingConfig(n_agents=n_agents), seed=0)
    core.reset()
    actions = rng.uniform(-1, 1, size=(16, num_envs, n_agents, 2))
    t = [0]

    def step():
        _, _, terminated, truncated, _ = core.step(actions[t[0] % 16])
        t[0] += 1
        done = terminated | truncated
        if done.any():
            core.reset(done)

    return step


def parallel_stepper(env, rng):
    env.reset(seed=0)
    agents = list(env.possible_agents)
    pool = [{a: rng.uniform(-1, 1, size=env.action_space(a).shape).astype(np.float32) for a in agents} for _ in range(16)]
    low = {a: env.action_space(a).low for a in agents}
    high = {a: env.action_space(a).high for a in agents}
    pool = [{a: np.clip(act[a], low[a], high[a]) for a in agents} for act in pool]
    t = [0]

    def step():
        env.step(pool[t[0] % 16])
        t[0] += 1
        if not env.agents:
            env.reset()

    return step


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-agents", type=int, default=4)
    parser.add_argument("--seconds", type=float, default=2.0, help="measuring time per row")
    args = parser.parse_args()
    from mpe2 import simple_spread_v3

    rng = np.random.default_rng(0)
    n = args.n_agents
    rows = []
    for num_envs in (1, 16, 256, 1024):
        rows.append(
            (f"flocking batched core, {num_envs} envs", rate(core_stepper(num_envs, n, rng), num_envs * n, args.seconds))
        )
    rows.append(("flocking ParallelEnv", rate(parallel_stepper(flocking_env.parallel_env(n_agents=n), rng), n, args.seconds)))
    mpe = simple_spread_v3.parallel_env(N=n, continuous_actions=True, max_cycles=25)
    mpe_rate = rate(parallel_stepper(mpe, rng), n, args.seconds)
    rows.append(("mpe2 simple_spread_v3 ParallelEnv", mpe_rate))
    print(f"n_agents = {n}, {args.seconds:.1f} s per row\n")
    print("| what | agent-steps / s | vs mpe2 |")
    print("|---|---|---|")
    for name, value in rows:
        print(f"| {name} | {value:,.0f} | {value / mpe_rate:.1f}x |")


if __name__ == "__main__":
    main()
