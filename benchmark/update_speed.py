"""Time one full training update (all agents) of maddpg.py against a plain per-agent-loop implementation,
and the update of every other script against maddpg.py's.

    python benchmark/update_speed.py [--repeats 200] [--threads 2]

Both do the same work per update on the same minibatch: n actor updates (eq. 3), n critic updates (eq. 1-2) and the
soft target updates, with fused Adam. The per-agent version holds one nn.Sequential per network and loops over the
agents in Python, as most MADDPG implementations do; maddpg.py holds stacked weights (one batched matmul per layer
for all agents). Minibatch sampling is outside the timed region. Prints milliseconds per update and the ratio.
The second table times one update of every algorithm script (discovered like the tests do; the TD3 files average
their actor and off-actor steps) relative to maddpg.py's, round-robin so that load on the machine hits all alike.

    python benchmark/update_speed.py --before /tmp/before [--scripts mh_maddpg mh_matd3]

measures a change instead: DIR is a checkout of the code before it (`git worktree add /tmp/before HEAD~1`), and
every script whose file differs there (or those named) is timed before and after, round-robin, at n = 3, 4 and 8.
On a machine busy with other work (training runs), `--clock cpu --threads 1` times this thread's CPU time instead of
the elapsed time, which the other processes' turns on the cores inflate.

    python benchmark/update_speed.py --floor [--agents 4 8] [--batch 256 1024] [--products] --threads 1 --clock cpu

times every script's update against its floor: the matrix products it makes (every bmm/baddbmm/mm/addmm of its forward
and backward passes, recorded from one real update with their shapes and strides), each replayed alone in a loop; Adam,
the soft updates and the rest are their own columns (docs/maddpg.md says how). One line per script and setting:
`SCRIPT n=N batch=B update_ms=X floor_ms=Y ratio=R adam_ms=.. soft_ms=.. rest_ms=.. products=K gflop=.. ...`.
"""

import argparse
import copy
import importlib
import importlib.util
import os
import resource
import sys
import time
from collections import Counter
from types import SimpleNamespace
from typing import NamedTuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.utils._python_dispatch import TorchDispatchMode

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests"))
from helpers import MODULES, Learner, fake_envs  # noqa: E402

import maddpg  # noqa: E402


def fake_batch(n, batch, obs_dim, act_dim):
    g = torch.Generator().manual_seed(0)
    return maddpg.ReplayBufferSamples(
        observations=torch.randn(n, batch, obs_dim, generator=g),
        actions=torch.rand(n, batch, act_dim, generator=g) * 2 - 1,
        next_observations=torch.randn(n, batch, obs_dim, generator=g),
        rewards=torch.randn(n, batch, generator=g),
        terminations=(torch.rand(n, batch, generator=g) < 0.05).float(),
    )


class PerAgentMADDPG:
    """The same update written the common way: a Python loop over agents, one small network per agent."""

    def __init__(self, n, obs_dim, act_dim, args):
        def mlp(inp, out, tanh):
            layers = [nn.Linear(inp, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU(), nn.Linear(64, out)]
            return nn.Sequential(*layers, nn.Tanh()) if tanh else nn.Sequential(*layers)

        self.args, self.n = args, n
        self.actors = [mlp(obs_dim, act_dim, True) for _ in range(n)]
        self.critics = [mlp(n * (obs_dim + act_dim), 1, False) for _ in range(n)]
        self.target_actors = [copy.deepcopy(a) for a in self.actors]
        self.target_critics = [copy.deepcopy(c) for c in self.critics]
        self.actor_opts = [torch.optim.Adam(a.parameters(), lr=1e-3, fused=True) for a in self.actors]
        self.critic_opts = [torch.optim.Adam(c.parameters(), lr=1e-3, fused=True) for c in self.critics]

    def update(self, data):
        n, args = self.n, self.args
        obs, actions = data.observations, data.actions
        joint_obs = torch.cat(list(obs), -1)
        for i in range(n):
            acts = list(actions)
            acts[i] = self.actors[i](obs[i])
            loss = -self.critics[i](torch.cat([joint_obs] + acts, -1)).mean()
            self.actor_opts[i].zero_grad()
            loss.backward()
            self.actor_opts[i].step()
        with torch.no_grad():
            next_joint_obs = torch.cat(list(data.next_observations), -1)
            next_acts = [self.target_actors[j](data.next_observations[j]) for j in range(n)]
        for i in range(n):
            with torch.no_grad():
                target = self.target_critics[i](torch.cat([next_joint_obs] + next_acts, -1)).squeeze(-1)
                y = data.rewards[i] + args.gamma * (1 - data.terminations[i]) * target
            q = self.critics[i](torch.cat([joint_obs] + list(actions), -1)).squeeze(-1)
            loss = F.mse_loss(q, y)
            self.critic_opts[i].zero_grad()
            loss.backward()
            self.critic_opts[i].step()
        with torch.no_grad():
            for net, target in zip(self.actors + self.critics, self.target_actors + self.target_critics):
                for p, tp in zip(net.parameters(), target.parameters()):
                    tp.lerp_(p, args.tau)


def stacked_maddpg(n, obs_dim, act_dim, args):
    envs = fake_envs(n, obs_dim, act_dim)
    actor, qf1 = maddpg.Actor(envs), maddpg.QNetwork(envs)
    target_actor, qf1_target = copy.deepcopy(actor), copy.deepcopy(qf1)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=1e-3, fused=True)
    q_opt = torch.optim.Adam(qf1.parameters(), lr=1e-3, fused=True)
    return lambda data: maddpg.update(data, actor, qf1, target_actor, qf1_target, actor_opt, q_opt, args, True)


class ScriptUpdate:
    """One update of any script, built from its update() signature (tests/helpers.py's Learner, fused Adam as the
    scripts use), with the actor steps on the script's default schedule (every policy_frequency-th call); the time
    its optimizers spend in step() is added up in .adam_time (by CLOCK)."""

    def __init__(self, module, n, obs_dim, act_dim, args):
        self.learner = Learner(module, fake_envs(n, obs_dim, act_dim), fused=True)
        self.args, self.frequency, self.calls, self.adam_time = args, module.Args.policy_frequency, 0, 0.0
        self.kinds = (True, False) if self.frequency > 1 else (True,)  # the kinds of update its schedule makes
        started = []
        for optimizer in (part for part in self.learner.parts.values() if isinstance(part, torch.optim.Optimizer)):
            optimizer.register_step_pre_hook(lambda *_: started.append(CLOCK()))
            optimizer.register_step_post_hook(lambda *_: setattr(self, "adam_time", self.adam_time + CLOCK() - started.pop()))

    def update(self, data, update_actor):
        return self.learner.update(data, self.args, update_actor)

    def __call__(self, data):
        self.calls += 1
        return self.update(data, self.calls % self.frequency == 0)


def load_script(path, name):
    """The script at path as a module called name: a second copy of a script (the code before a change)."""
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def before_after(cli, args):
    """Print the update time of each changed script before (in cli.before) and after (here) a change."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    read = lambda folder, name: open(os.path.join(folder, f"{name}.py")).read()
    if not os.path.isdir(cli.before):
        sys.exit(f"update_speed.py: error: --before {cli.before}: not a folder")
    present = [m for m in MODULES if os.path.isfile(os.path.join(cli.before, f"{m}.py"))]
    cli.scripts = [name.removesuffix(".py") for name in cli.scripts or []]  # de_maddpg or de_maddpg.py
    unknown = [name for name in cli.scripts if name not in present]
    if unknown:
        sys.exit(f"update_speed.py: error: --scripts {' '.join(unknown)}: not a script in both checkouts")
    names = cli.scripts or [m for m in present if read(cli.before, m) != read(here, m)]
    if not names:
        sys.exit(f"update_speed.py: error: no script differs between {cli.before} and {here}; name some with --scripts")
    print(f"torch {torch.__version__}, {cli.threads} threads, batch 256, obs_dim = 4n, round-robin over {cli.rounds} rounds\n")
    print("| script | n agents | before (ms) | after (ms) | speed-up |")
    print("|---|---|---|---|---|")
    for n in (3, 4, 8):
        obs_dim, act_dim = 4 * n, 2
        data = fake_batch(n, 256, obs_dim, act_dim)
        steps = {}
        for name in names:
            before = load_script(os.path.join(cli.before, f"{name}.py"), f"before_{name}")
            steps[name, "before"] = ScriptUpdate(before, n, obs_dim, act_dim, args)
            steps[name, "after"] = ScriptUpdate(importlib.import_module(name), n, obs_dim, act_dim, args)
        times = {key: [] for key in steps}
        for _ in range(cli.rounds):
            for key, step in steps.items():
                times[key].append(ms_per_call(step, data, max(1, cli.repeats // cli.rounds)))
        for name in names:
            before, after = (float(np.median(times[name, when])) for when in ("before", "after"))
            print(f"| {name}.py | {n} | {before:.2f} | {after:.2f} | {before / after:.2f}x |")


CLOCK = time.perf_counter  # --clock cpu: time.thread_time (one thread) or time.process_time


def ms_per_call(fn, data, repeats):
    for _ in range(10):
        fn(data)
    start = CLOCK()
    for _ in range(repeats):
        fn(data)
    return (CLOCK() - start) / repeats * 1000


PRODUCTS = ("bmm", "baddbmm", "mm", "addmm")  # the matrix products the floor sums (aten op names, backward's too)
SOFT = ("lerp_",)  # the soft target updates


class TensorSpec(NamedTuple):
    shape: tuple
    stride: tuple
    dtype: torch.dtype


class Call(NamedTuple):
    """One aten call as recorded: the op, its arguments with every tensor replaced by its TensorSpec."""

    op: object
    args: tuple
    kwargs: tuple

    @property
    def name(self):
        return self.op.overloadpacket.__name__

    def tensors(self):
        return [a for a in self.args if isinstance(a, TensorSpec)]

    def flop(self):
        """Multiply-adds times 2 of a product (a bias added by baddbmm/addmm not counted): A (..., n, k) @ B (..., k, m)."""
        a, b = self.tensors()[-2:]
        return 2 * int(np.prod(a.shape)) * b.shape[-1]

    def materialise(self, generator):
        """The call's arguments as new tensors of the same shapes, strides and dtypes, random values."""

        def make(spec):
            size = 1 + sum((s - 1) * st for s, st in zip(spec.shape, spec.stride)) if all(spec.shape) else 0
            return torch.randn(size, generator=generator).to(spec.dtype).as_strided(spec.shape, spec.stride)

        args = [make(a) if isinstance(a, TensorSpec) else a for a in self.args]
        kwargs = {k: make(v) if isinstance(v, TensorSpec) else v for k, v in self.kwargs}
        return args, kwargs


class Recorder(TorchDispatchMode):
    """While active, logs every aten call named in names (forward and backward: the autograd engine runs CPU
    backward passes on this thread, under this mode) as a Call, with its arguments' shapes and strides."""

    def __init__(self, names):
        super().__init__()
        self.names, self.calls = set(names), []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func.overloadpacket.__name__ in self.names:
            spec = lambda x: TensorSpec(tuple(x.shape), x.stride(), x.dtype) if isinstance(x, torch.Tensor) else x
            self.calls.append(Call(func, tuple(spec(a) for a in args), tuple((k, spec(v)) for k, v in kwargs.items())))
        return func(*args, **kwargs)


def record(step, data, update_actor, names=PRODUCTS + SOFT):
    """The calls named in names that one real update of kind update_actor makes."""
    with Recorder(names) as recorder:
        step.update(data, update_actor)
    return recorder.calls


def time_alone(calls, repeats, rounds):
    """Seconds (by CLOCK) one call of each distinct Call takes replayed alone in a loop, on new tensors of its shapes
    and strides: the min over rounds of the mean of repeats calls."""
    generator, seconds = torch.Generator().manual_seed(0), {}
    for call in dict.fromkeys(calls):
        args, kwargs = call.materialise(generator)
        for _ in range(3):
            call.op(*args, **kwargs)
        best = float("inf")
        for _ in range(rounds):
            start = CLOCK()
            for _ in range(repeats):
                call.op(*args, **kwargs)
            best = min(best, (CLOCK() - start) / repeats)
        seconds[call] = best
    return seconds


def summary(kinds, alone):
    """Per update of the schedule (the mean over its kinds of update, each kind a list of recorded Calls): the floor
    and the soft updates' time (seconds, each call timed alone), the number of products and their GFLOP."""
    per_kind = []
    for calls in kinds:
        products = [call for call in calls if call.name in PRODUCTS]
        soft = sum(alone[call] for call in calls if call.name in SOFT)
        per_kind.append((sum(alone[call] for call in products), soft, len(products), sum(c.flop() for c in products) / 1e9))
    return [sum(column) / len(kinds) for column in zip(*per_kind)]


def reference_bmm(n, batch, cli):
    """GFLOP/s of one bmm (n, batch, 64) @ (n, 64, 64), a hidden layer's product, timed alone."""
    spec = lambda *shape: TensorSpec(shape, tuple(int(np.prod(shape[i + 1 :])) for i in range(3)), torch.float32)
    reference = Call(torch.ops.aten.bmm.default, (spec(n, batch, 64), spec(n, 64, 64)), ())
    return reference.flop() / time_alone([reference], cli.repeats, cli.rounds)[reference] / 1e9


def floor_table(cli, args):
    """Per script and setting: its update's time against the matrix products it makes, each timed alone (the floor),
    and where the rest goes; one line per script, `SCRIPT n=N batch=B update_ms=X floor_ms=Y ratio=R ...`."""
    names = [name.removesuffix(".py") for name in cli.scripts] if cli.scripts else MODULES
    unknown = [name for name in names if name not in MODULES]
    if unknown:
        sys.exit(f"update_speed.py: error: --scripts {' '.join(unknown)}: not a script")
    if min(cli.agents) < 2 or min(cli.batch) < max(cli.agents):
        sys.exit("update_speed.py: error: --agents must be at least 2 and --batch at least the largest --agents")
    clock = {time.thread_time: "thread CPU time", time.process_time: "process CPU time"}.get(CLOCK, "wall time")
    print(
        f"torch {torch.__version__}, {cli.threads} threads, {clock}, obs_dim = 4n; every time the min over {cli.rounds}"
        f" rounds of the mean of {cli.repeats} calls (updates round-robin over the scripts); TD3 files average their"
        " two kinds of update"
    )
    for n in cli.agents:
        for batch in cli.batch:
            obs_dim, act_dim = 4 * n, 2
            data = fake_batch(n, batch, obs_dim, act_dim)
            gflops = reference_bmm(n, batch, cli)
            print(f"# n={n} batch={batch}: one bmm ({n}, {batch}, 64) @ ({n}, 64, 64) timed alone: {gflops:.1f} GFLOP/s")
            steps = {name: ScriptUpdate(importlib.import_module(name), n, obs_dim, act_dim, args) for name in names}
            for step in steps.values():
                for _ in range(10 * step.frequency):
                    step(data)
            recorded = {name: {kind: record(step, data, kind) for kind in step.kinds} for name, step in steps.items()}
            best = {name: (float("inf"),) for name in names}  # (update, adam, minor page faults) of the fastest round
            for _ in range(cli.rounds):
                for name, step in steps.items():
                    repeats = max(step.frequency, cli.repeats // step.frequency * step.frequency)  # both kinds alike
                    step.adam_time, faults, start = 0.0, page_faults(), CLOCK()
                    for _ in range(repeats):
                        step(data)
                    elapsed, faults = CLOCK() - start, page_faults() - faults
                    best[name] = min(best[name], (elapsed / repeats, step.adam_time / repeats, faults / repeats))
            alone = time_alone(
                [c for kinds in recorded.values() for calls in kinds.values() for c in calls], cli.repeats, cli.rounds
            )
            for name in names:
                floor, soft, count, gflop = summary(list(recorded[name].values()), alone)
                update, adam, faults = best[name]
                print(
                    f"{name} n={n} batch={batch} update_ms={update * 1e3:.2f} floor_ms={floor * 1e3:.2f}"
                    f" ratio={update / floor:.2f} adam_ms={adam * 1e3:.2f} soft_ms={soft * 1e3:.2f}"
                    f" rest_ms={(update - floor - adam - soft) * 1e3:.2f} products={count:g} gflop={gflop:.4f}"
                    f" floor_gflops={gflop / floor:.1f} minflt={faults:.0f}"
                )
                if cli.products:
                    print_products(name, recorded[name], alone)


def print_products(name, recorded, alone):
    """Each kind of update's products, one line per distinct (op, shapes, strides), with its count and time alone."""
    for kind, calls in recorded.items():
        print(f"#   {name} {'actor' if kind else 'critic-only'} update: op, shapes/strides, count: microseconds alone")
        for call, count in Counter(call for call in calls if call.name in PRODUCTS).items():
            shapes = " ".join(f"{t.shape}/{t.stride}" for t in call.tensors())
            print(f"#     {call.name} {shapes} x{count}: {alone[call] * 1e6:.1f} us")


def page_faults():
    """Minor page faults of this thread so far (memory the allocator got from the kernel and touched first)."""
    return resource.getrusage(resource.RUSAGE_THREAD).ru_minflt


def update_args():
    """The arguments every script's update() reads, with every mechanism on (seac_lambda 1, the help loss and its gate)."""
    args = SimpleNamespace(gamma=0.95, tau=0.01, global_reward=False, policy_noise=0.2, noise_clip=0.5, max_grad_norm=None)
    args.__dict__.update(eta=0.05, beta=2.0, no_selectivity=False, no_marl=False, seac_lambda=1.0, alpha_from_grad=False)
    return args


def main(argv=None):
    parser = argparse.ArgumentParser(prog="update_speed.py", description=__doc__.split("\n\n")[0].replace("\n", " "))
    parser.add_argument("--repeats", type=int, default=200, help="updates timed per cell (>= 1)")
    parser.add_argument(
        "--threads",
        type=int,
        default=min(torch.get_num_threads(), os.cpu_count()),
        help="torch threads (1 to the number of CPUs)",
    )
    parser.add_argument("--rounds", type=int, default=5, help="round-robin rounds of the script table (>= 1)")
    parser.add_argument("--before", default=None, help="a checkout of the code before a change: time it against this one")
    parser.add_argument(
        "--scripts",
        nargs="+",
        default=None,
        help="with --before: the scripts to time (default: changed); with --floor (default: all)",
    )
    parser.add_argument("--floor", action="store_true", help="every script's update against its matrix products timed alone")
    parser.add_argument("--agents", type=int, nargs="+", help="with --floor: the numbers of agents (default: 4 8)")
    parser.add_argument("--batch", type=int, nargs="+", help="with --floor: the minibatch sizes (default: 256)")
    parser.add_argument("--products", action="store_true", help="with --floor: also list each update's products")
    parser.add_argument(
        "--clock",
        choices=("wall", "cpu"),
        default="wall",
        help="wall: elapsed time (an idle machine); cpu: CPU time (the thread's with --threads 1, else the process's),"
        " steadier on a busy machine",
    )
    cli = parser.parse_args(argv)
    for flag in ("repeats", "threads", "rounds"):
        if getattr(cli, flag) < 1:
            parser.error(f"--{flag} must be >= 1, got {getattr(cli, flag)}")
    if cli.threads > os.cpu_count():  # torch crashes on a huge count, and threads beyond the CPUs time nothing useful
        parser.error(f"--threads must be at most this machine's {os.cpu_count()} CPUs, got {cli.threads}")
    if cli.before is not None and cli.floor:
        parser.error("--before and --floor are two modes: choose one")
    if cli.scripts is not None and cli.before is None and not cli.floor:
        parser.error("--scripts goes with --before or --floor")
    for flag in ("agents", "batch", "products"):
        if getattr(cli, flag) and not cli.floor:
            parser.error(f"--{flag} goes with --floor")
    cli.agents, cli.batch = cli.agents or [4, 8], cli.batch or [256]
    global CLOCK
    CLOCK = (time.thread_time if cli.threads == 1 else time.process_time) if cli.clock == "cpu" else time.perf_counter
    torch.set_num_threads(cli.threads)
    args = update_args()
    if cli.before is not None:
        return before_after(cli, args)
    if cli.floor:
        return floor_table(cli, args)
    print(
        f"torch {torch.__version__}, {cli.threads} threads, flocking observation sizes (obs_dim = 4n), "
        f"{cli.repeats} updates per cell\n"
    )
    print("| n agents | batch | per-agent loop (ms) | maddpg.py stacked (ms) | speed-up |")
    print("|---|---|---|---|---|")
    for n in (3, 4, 8):
        for batch in (256, 1024):
            obs_dim, act_dim = 4 * n, 2
            data = fake_batch(n, batch, obs_dim, act_dim)
            loop = ms_per_call(PerAgentMADDPG(n, obs_dim, act_dim, args).update, data, cli.repeats)
            stacked = ms_per_call(stacked_maddpg(n, obs_dim, act_dim, args), data, cli.repeats)
            print(f"| {n} | {batch} | {loop:.2f} | {stacked:.2f} | {loop / stacked:.1f}x |")
    print(
        "\nEvery script's update relative to maddpg.py's (batch 256; the TD3 files average their actor and critic-only"
        " steps; measured round-robin, the median of --rounds rounds, so a busy machine slows every script alike)\n"
    )
    sizes = (3, 4, 8)
    print("| script | " + " | ".join(f"n = {n}: ms, x maddpg" for n in sizes) + " |")
    print("|---|" + "---|" * len(sizes))
    rows = {name: [] for name in MODULES}
    for n in sizes:
        obs_dim, act_dim = 4 * n, 2
        data = fake_batch(n, 256, obs_dim, act_dim)
        steps = {name: ScriptUpdate(importlib.import_module(name), n, obs_dim, act_dim, args) for name in MODULES}
        times = {name: [] for name in MODULES}
        for _ in range(cli.rounds):
            for name, step in steps.items():
                times[name].append(ms_per_call(step, data, max(1, cli.repeats // cli.rounds)))
        for name in MODULES:
            rows[name].append(float(np.median(times[name])))
    for name in sorted(MODULES, key=lambda m: (m.replace("mh_", "").replace("de_", "").replace("seac_", ""), m)):
        cells = " | ".join(f"{t:.2f}, {t / base:.2f}x" for t, base in zip(rows[name], rows["maddpg"]))
        print(f"| {name}.py | {cells} |")


if __name__ == "__main__":
    main()
