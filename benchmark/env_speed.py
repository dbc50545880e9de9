"""Agent-steps per second of the flocking environment against mpe2's simple_spread_v3, measured in one run.

    python benchmark/env_speed.py [--n-agents 4] [--seconds 2] [--repeats 1]

Rows: the batched core (FlockingCore.step) at 1, 16, 256 and 1024 environments, the ParallelEnv (dict in, dict out,
one environment), and mpe2 simple_spread_v3 (ParallelEnv, continuous actions) with the same number of agents.
Actions are uniform random and pre-drawn; episodes are reset when they end (the core resets only the finished ones).
`--memory` prints instead the peak memory of a vector env's reset and steps (tracemalloc) per (env, agent, agent)
triple, against `flocking_env.step_memory`, the estimate the env refuses a team that cannot fit the machine with.
Rates are per second of this process's CPU time, so that other processes on a loaded machine do not slow them down
(run it with OMP_NUM_THREADS=1 to count one core); --repeats measures each row several times and keeps the best.
"""

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import flocking_env  # noqa: E402


def rate(step, agent_steps_per_call, seconds, repeats=1):
    """Calls step() for at least `seconds` of CPU time (after a warm-up), `repeats` times, and returns the best
    agent-steps per CPU second."""
    for _ in range(3):
        step()
    best = 0.0
    for _ in range(repeats):
        calls, start = 0, time.process_time()
        while time.process_time() - start < seconds:
            step()
            calls += 1
        best = max(best, calls * agent_steps_per_call / (time.process_time() - start))
    return best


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


def memory_rows():
    """Peak traced bytes of make_vec_env, reset and 3 steps, per (env, agent, agent) triple."""
    import tracemalloc

    print("| envs | agents | sensing | peak bytes / (env, agent, agent) | step_memory estimate |")
    print("|---|---|---|---|---|")
    for sensing in (None, 0.6):
        for num_envs, n in ((1, 128), (4, 256), (16, 64), (256, 32)):
            tracemalloc.start()
            env = flocking_env.make_vec_env(flocking_env.ENV_ID, num_envs, 0, {"n_agents": n, "sensing_radius": sensing})
            obs = env.reset()
            for _ in range(3):  # the caller holds the last observations while the env computes the next ones
                obs = env.step(np.zeros((num_envs, n, 2)))[0]
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            del env, obs
            pairs = num_envs * n**2
            estimate = flocking_env.step_memory(num_envs, n)
            print(f"| {num_envs} | {n} | {sensing} | {peak / pairs:.0f} | {estimate / pairs:.0f} |")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-agents", type=int, default=4)
    parser.add_argument("--seconds", type=float, default=2.0, help="CPU seconds per measurement")
    parser.add_argument("--repeats", type=int, default=1, help="measurements per row; the best one is reported")
    parser.add_argument("--memory", action="store_true", help="print the peak memory per pair of agents instead")
    args = parser.parse_args()
    if args.n_agents < 2:
        parser.error(f"--n-agents must be >= 2, got {args.n_agents}")
    if not (args.seconds > 0 and args.seconds < float("inf")):
        parser.error(f"--seconds must be a finite number > 0, got {args.seconds}")
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    if args.memory:
        return memory_rows()
    if flocking_env.step_memory(1024, args.n_agents) > flocking_env.machine_memory():  # the largest row's
        parser.error(f"--n-agents {args.n_agents}: 1024 environments of it cannot fit this machine's memory")
    from mpe2 import simple_spread_v3

    rng = np.random.default_rng(0)
    n = args.n_agents
    rows = []
    for num_envs in (1, 16, 256, 1024):
        core = core_stepper(num_envs, n, rng)
        rows.append((f"flocking batched core, {num_envs} envs", rate(core, num_envs * n, args.seconds, args.repeats)))
    parallel = parallel_stepper(flocking_env.parallel_env(n_agents=n), rng)
    rows.append(("flocking ParallelEnv", rate(parallel, n, args.seconds, args.repeats)))
    mpe = simple_spread_v3.parallel_env(N=n, continuous_actions=True, max_cycles=25)
    mpe_rate = rate(parallel_stepper(mpe, rng), n, args.seconds, args.repeats)
    rows.append(("mpe2 simple_spread_v3 ParallelEnv", mpe_rate))
    print(f"n_agents = {n}, best of {args.repeats} x {args.seconds:.1f} CPU s per row\n")
    print("| what | agent-steps / CPU s | vs mpe2 |")
    print("|---|---|---|")
    for name, value in rows:
        print(f"| {name} | {value:,.0f} | {value / mpe_rate:.1f}x |")


if __name__ == "__main__":
    main()
