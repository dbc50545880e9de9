"""Where the CPU time of one vector step of a training script's loop goes: the env's step against the update.

    OMP_NUM_THREADS=1 python benchmark/step_share.py [--env-id ENV ...] [--env-kwargs JSON] [--num-envs 4]
        [--scripts maddpg matd3] [--updates-per-step 1 2 4] [--buffer-size 300000] [--seconds 1] [--repeats 3]

Runs the loop of maddpg.py's main block after learning starts (every script's is the same text) on the vec env that
flocking_env.make_vec_env builds, and times each of its parts in place, every iteration:
    act        the actor's forward on the observations, the Gaussian exploration noise, .numpy(), clip, check_actions
    env_step   envs.step(actions), finished copies reset inside it (mpe2's PettingZooVecEnv steps its copies one after
               another in Python; the flocking env steps them all in one batched core)
    rb_add     rb.add of the step's num_envs transitions
    rb_sample  rb.sample(batch_size) from a buffer of --buffer-size transitions (filled with random ones of the env's
               sizes before the loop starts)
    update     update() of the script with its default Args, the actors moving on its schedule (every
               policy_frequency-th update: a TD3 file's number is the mean of its actor and critic-only updates)
Not timed: the TensorBoard writes (finished episodes, the logs every 100 iterations) and the evaluations. The networks
are built from update()'s signature as the tests build them (tests/helpers.py's Learner), on the real env's sizes,
with fused Adam as the scripts use.

Prints one line per env, script and part, `ENV script=S num_envs=E part=P ms=X share=Y alone_ms=Z`: ms per loop
iteration timed in place, its share of the iteration, and the part timed alone in a loop of its own (hot caches: the
loop's parts evict each other's code and data, so each costs more in place). Then one line per --updates-per-step K,
`ENV script=S num_envs=E part=total updates_per_step=K ms=X sps=Z env_share=A update_share=B alone_ms=.. alone_sps=..`,
with rb_sample and update counted K times, sps = num_envs * 1000 / ms (the training loop's transitions per CPU
second) and update_share the share of the K samples and updates.
Times are this process's CPU time (time.process_time) on one torch thread, so waiting for a core on a loaded machine
does not count; each is the best of --repeats measurements of at least --seconds CPU seconds (in place: the measurement
with the smallest total). Other processes still share the L3 cache and the memory bus: on a busy machine the in-place
numbers, whose working set (env, networks, buffer) spills out of a core's own caches, vary by a quarter from run to run,
the alone ones hardly; compare numbers measured under the same load, and a real run with the in-place ones.
"""

import argparse
import importlib
import json
import math
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before torch and numpy start their thread pools: one core's time

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests"))
from helpers import MODULES, Learner  # noqa: E402

import flocking_env  # noqa: E402
import maddpg  # noqa: E402

ENVS = ["mpe2.simple_spread_v3", "mpe2.simple_speaker_listener_v4", flocking_env.ENV_ID]
PARTS = ["act", "env_step", "rb_add", "rb_sample", "update"]  # in the loop's order


def default_kwargs(env_id):
    """The env kwargs a run on env_id needs: mpe2's envs with Box actions, the flocking env's defaults."""
    return {"continuous_actions": True} if env_id.startswith("mpe2.") else {}


class Loop:
    """module's training loop after learning starts, one method per part; each reads and writes the loop's state."""

    def __init__(self, module, envs, buffer_size):
        self.module, self.envs, self.args = module, envs, module.Args()
        self.learner = Learner(module, envs, seed=self.args.seed, fused=True)
        self.actor, self.device = self.learner["actor"], torch.device("cpu")
        self.rb = module.ReplayBuffer(buffer_size, envs, self.device, self.args.seed)
        g, n, low, high = torch.Generator().manual_seed(0), envs.n_agents, envs.action_low, envs.action_high
        self.rb.add(  # random transitions of the env's sizes, the buffer full
            torch.randn(buffer_size, n, envs.obs_dim, generator=g),
            torch.randn(buffer_size, n, envs.obs_dim, generator=g),
            torch.as_tensor(low) + torch.as_tensor(high - low) * torch.rand(buffer_size, n, envs.act_dim, generator=g),
            torch.randn(buffer_size, n, generator=g),
            (torch.rand(buffer_size, n, generator=g) < 0.01).float(),
        )
        self.obs = envs.reset(seed=self.args.seed)
        self.update_number = 0

    def act(self):
        args, action_low, action_high = self.args, self.envs.action_low, self.envs.action_high
        with torch.no_grad():
            actions = self.actor(torch.as_tensor(self.obs, device=self.device).transpose(0, 1))
            actions += torch.normal(0, self.actor.action_scale.expand_as(actions) * args.exploration_noise)
            actions = actions.transpose(0, 1).cpu().numpy().clip(action_low, action_high)
        self.module.check_actions(actions)
        self.actions = actions

    def env_step(self):
        self.next_obs, self.rewards, self.terminations, _, self.infos = self.envs.step(self.actions)

    def rb_add(self):
        self.rb.add(self.obs, self.infos["final_obs"], self.actions, self.rewards, self.terminations)

    def rb_sample(self):
        self.data = self.rb.sample(self.args.batch_size)

    def update(self):
        self.update_number += 1
        self.learner.update(self.data, self.args, self.update_number % self.args.policy_frequency == 0)

    def in_place(self, seconds, repeats):
        """Milliseconds of CPU time per iteration of each part, timed in place in iterations of the loop: those of the
        best of `repeats` runs of at least `seconds` CPU seconds (whole schedules of policy_frequency iterations)."""
        parts, frequency = [getattr(self, part) for part in PARTS], self.args.policy_frequency

        def iteration(spent):
            for i, part in enumerate(parts):
                start = time.process_time()
                part()
                spent[i] += time.process_time() - start
            self.obs = self.next_obs

        for _ in range(10 * frequency):  # warm-up
            iteration([0.0] * len(parts))
        best = [math.inf]
        for _ in range(repeats):
            spent, iterations, start = [0.0] * len(parts), 0, time.process_time()
            while time.process_time() - start < seconds:
                for _ in range(frequency):
                    iteration(spent)
                iterations += frequency
            if sum(spent) / iterations * 1000 < sum(best):
                best = [s / iterations * 1000 for s in spent]
        return dict(zip(PARTS, best))

    def alone(self, seconds, repeats):
        """Milliseconds of CPU time per call of each part timed alone, in a loop of its own (update over whole
        schedules), on the loop's state as in_place left it."""
        frequency = self.args.policy_frequency
        schedule = lambda: [self.update() for _ in range(frequency)]
        fns = {part: getattr(self, part) for part in PARTS} | {"update": schedule}
        return {part: ms_per_call(fn, seconds, repeats) / (frequency if part == "update" else 1) for part, fn in fns.items()}


def ms_per_call(fn, seconds, repeats):
    """Milliseconds of this process's CPU time per fn() call: the best of `repeats` loops of at least `seconds` CPU
    seconds each, after a warm-up; the clock is read every ~5 ms of calls, so reading it costs nothing measurable."""
    start = time.process_time()
    for _ in range(3):
        fn()
    chunk = max(1, round(0.005 / max((time.process_time() - start) / 3, 1e-7)))
    best = math.inf
    for _ in range(repeats):
        calls, start = 0, time.process_time()
        while time.process_time() - start < seconds:
            for _ in range(chunk):
                fn()
            calls += chunk
        best = min(best, (time.process_time() - start) / calls * 1000)
    return best


def main(argv=None):
    parser = argparse.ArgumentParser(prog="step_share.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--env-id", nargs="+", default=ENVS, help=f"the envs (default: {' '.join(ENVS)})")
    parser.add_argument(
        "--env-kwargs",
        default=None,
        help='a JSON dict for every env named (default: {"continuous_actions": true} for mpe2 envs, {} for flocking)',
    )
    parser.add_argument("--num-envs", type=int, default=maddpg.Args.num_envs, help="copies in the vec env (>= 1)")
    parser.add_argument("--scripts", nargs="+", default=["maddpg", "matd3"], help=f"of: {' '.join(MODULES)}")
    parser.add_argument("--updates-per-step", type=int, nargs="+", default=[1, 2, 4], help="the K of the total lines")
    parser.add_argument(
        "--buffer-size",
        type=int,
        default=min(maddpg.Args.buffer_size, maddpg.Args.total_timesteps),
        help="transitions in the replay buffer (default: a default run's buffer at its end; >= the batch size)",
    )
    parser.add_argument("--seconds", type=float, default=1.0, help="CPU seconds per measurement (> 0)")
    parser.add_argument("--repeats", type=int, default=3, help="measurements of each; the best one is reported (>= 1)")
    cli = parser.parse_args(argv)
    if not (cli.seconds > 0 and math.isfinite(cli.seconds)):
        parser.error(f"--seconds must be a finite number > 0, got {cli.seconds}")
    for flag in ("repeats", "num_envs"):
        if getattr(cli, flag) < 1:
            parser.error(f"--{flag.replace('_', '-')} must be >= 1, got {getattr(cli, flag)}")
    if min(cli.updates_per_step) < 1:
        parser.error(f"--updates-per-step must be >= 1, got {min(cli.updates_per_step)}")
    cli.scripts = [name.removesuffix(".py") for name in cli.scripts]
    unknown = [name for name in cli.scripts if name not in MODULES]
    if unknown:
        parser.error(f"--scripts {' '.join(unknown)}: not a script (of: {' '.join(MODULES)})")
    batch = max(importlib.import_module(name).Args.batch_size for name in cli.scripts)
    if cli.buffer_size < batch:
        parser.error(f"--buffer-size must be >= the batch size ({batch}), got {cli.buffer_size}")
    try:
        kwargs = None if cli.env_kwargs is None else json.loads(cli.env_kwargs)
    except json.JSONDecodeError as err:
        parser.error(f"--env-kwargs is not valid JSON ({err.msg}): {cli.env_kwargs}")
    vec_envs = {}
    for env_id in cli.env_id:  # all built before any timing, so a bad one is refused at once
        try:
            env_kwargs = default_kwargs(env_id) if kwargs is None else kwargs
            vec_envs[env_id] = flocking_env.make_vec_env(env_id, cli.num_envs, 1, env_kwargs)
        except (ValueError, TypeError) as err:
            parser.error(f"--env-id {env_id}: {err}")
    torch.set_num_threads(1)
    print(
        f"# torch {torch.__version__}, 1 thread, process CPU time; each number the best of {cli.repeats} x"
        f" {cli.seconds:g} CPU s; a buffer of {cli.buffer_size} transitions; the scripts' default Args"
    )
    for env_id, envs in vec_envs.items():
        for name in cli.scripts:
            loop = Loop(importlib.import_module(name), envs, cli.buffer_size)
            ms, alone = loop.in_place(cli.seconds, cli.repeats), loop.alone(cli.seconds, cli.repeats)
            del loop  # its buffer, before the next one is filled
            head = f"{env_id} script={name}.py num_envs={cli.num_envs}"
            for part in ["env_step", "act", "rb_add", "rb_sample", "update"]:
                print(
                    f"{head} part={part} ms={ms[part]:.4f} share={ms[part] / sum(ms.values()):.4f} alone_ms={alone[part]:.4f}"
                )
            for k in cli.updates_per_step:
                total, alone_total = (
                    t["env_step"] + t["act"] + t["rb_add"] + k * (t["rb_sample"] + t["update"]) for t in (ms, alone)
                )
                print(
                    f"{head} part=total updates_per_step={k} ms={total:.4f} sps={cli.num_envs * 1000 / total:.0f}"
                    f" env_share={ms['env_step'] / total:.4f} update_share={k * (ms['rb_sample'] + ms['update']) / total:.4f}"
                    f" alone_ms={alone_total:.4f} alone_sps={cli.num_envs * 1000 / alone_total:.0f}"
                )


if __name__ == "__main__":
    main()
