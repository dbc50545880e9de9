"""The peer's minibatch draw with and without the speed patch of experiments/peer_lizhi.py, measured in one run.

    git clone https://github.com/Lizhi-sjtu/MARL-code-pytorch PEER
    OMP_NUM_THREADS=1 python benchmark/peer_sampler.py --peer-dir PEER [--sizes 50000 150000 300000] [--calls 200]
    OMP_NUM_THREADS=1 python benchmark/peer_sampler.py --peer-dir PEER --algorithm MATD3   # and a step's updates

Loads the peer's own replay_buffer.py twice, as it is and with SAMPLER_PATCH applied (its np.random.choice(current_size,
1024, replace=False) replaced by the shim's sample_indices), fills a buffer of spread's shapes (3 agents, observations
of 18, actions of 2) with random rows up to each size, and times its whole sample() call (the index draw, then the
15 arrays indexed and turned into tensors) and the index draw alone, in milliseconds of this process's CPU time per
call, the best of --repeats. The peer calls sample() once per agent per environment step (three times on spread).
With --algorithm, also a whole step's updates as the peer's Runner makes them (each agent's train(), which samples its
own minibatch, over --steps steps), its agents built with the defaults its main file's flags give, and the hours a
300k-step run spends in them as it is and patched (the step times piecewise linear in the buffer's size through
--sizes, flat below the smallest): the environment, the action choice and the evaluations are not in them.
"""

import argparse
import ast
import contextlib
import functools
import importlib.util
import io
import os
import shutil
import sys
import tempfile
import time
import types

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "experiments"))
import lizhi_make_env  # noqa: E402
import peer_lizhi  # noqa: E402


def load(folder, text, name):
    with open(os.path.join(folder, f"{name}.py"), "w") as f:
        f.write(text)
    spec = importlib.util.spec_from_file_location(name, os.path.join(folder, f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def peer_defaults(main_text):
    """{flag: default} of the peer's main file's argparse flags (read with ast, not run)."""
    defaults = {}
    for node in ast.walk(ast.parse(main_text)):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "add_argument":
            default = next((k.value for k in node.keywords if k.arg == "default"), None)
            if default is not None:
                expression = compile(ast.Expression(default), "peer", "eval")
                defaults[node.args[0].value.lstrip("-")] = eval(expression, {"int": int, "float": float})
    return defaults


def run_hours(sizes, ms_per_step, total=300_000):
    """Hours of total steps at ms_per_step[i] per step at sizes[i] filled rows, piecewise linear, flat below sizes[0]."""
    steps = np.arange(total)
    return float(np.interp(steps, sizes, ms_per_step).sum() / 1e3 / 3600)


def ms_per_call(fn, calls, repeats):
    best = float("inf")
    for _ in range(repeats):
        start = time.process_time()
        for _ in range(calls):
            fn()
        best = min(best, (time.process_time() - start) / calls * 1e3)
    return best


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--peer-dir", required=True, help="a checkout of Lizhi-sjtu/MARL-code-pytorch")
    parser.add_argument("--sizes", type=int, nargs="+", default=[50_000, 150_000, 300_000], help="filled rows")
    parser.add_argument("--calls", type=int, default=200, help="sample() calls per measurement")
    parser.add_argument("--repeats", type=int, default=3, help="measurements per row (the best is kept)")
    parser.add_argument("--algorithm", choices=("MADDPG", "MATD3"), default=None, help="also time a step's updates")
    parser.add_argument("--steps", type=int, default=40, help="steps of updates per measurement (with --algorithm)")
    args = parser.parse_args()
    path = os.path.join(args.peer_dir, peer_lizhi.PEER_FOLDER, "replay_buffer.py")
    if not os.path.isfile(path):
        parser.error(f"--peer-dir {args.peer_dir}: no {peer_lizhi.PEER_FOLDER}/replay_buffer.py (git clone the peer)")
    if min(args.sizes) < 4096 or min(args.calls, args.repeats, args.steps) < 1:
        parser.error("--sizes must be >= 4096 (the patch's own path), --calls, --repeats and --steps >= 1")
    args.sizes = sorted(args.sizes)
    with open(path) as f:
        original = f.read()
    with open(os.path.join(args.peer_dir, peer_lizhi.PEER_FOLDER, "MADDPG_MATD3_main.py")) as f:
        defaults = peer_defaults(f.read())
    patched = original
    for old, new in peer_lizhi.SAMPLER_PATCH:
        patched = patched.replace(old, new)
    folder = tempfile.mkdtemp()
    try:
        shutil.copy(lizhi_make_env.__file__, os.path.join(folder, "make_env.py"))
        sys.path.insert(0, folder)
        buffers = {"original": load(folder, original, "buffer_original"), "patched": load(folder, patched, "buffer_patched")}
        if args.algorithm:
            with open(os.path.join(args.peer_dir, peer_lizhi.PEER_FOLDER, "networks.py")) as f:
                load(folder, f.read(), "networks")
            with open(os.path.join(args.peer_dir, peer_lizhi.PEER_FOLDER, f"{args.algorithm.lower()}.py")) as f:
                algorithm = getattr(load(folder, f.read(), "peer_algorithm"), args.algorithm)
    finally:
        shutil.rmtree(folder)
    rng = np.random.default_rng(0)
    peer_args = types.SimpleNamespace(**defaults, N=3, obs_dim_n=[18] * 3, action_dim_n=[2] * 3)
    peer_args.buffer_size = max(args.sizes)
    print(f"peer: {args.peer_dir} at {peer_lizhi.peer_commit(args.peer_dir)}; ms of CPU time per call, best of {args.repeats}")
    head = "| filled rows | sample(), as it is | sample(), patched | index draw, as it is | index draw, patched |"
    print(head + (f" {args.algorithm}: a step's updates, as it is | patched |" if args.algorithm else ""))
    print("|---|---|---|---|---|" + ("---|---|" if args.algorithm else ""))
    updates = []
    for size in args.sizes:
        row, step = [], []
        for module in buffers.values():
            buffer = module.ReplayBuffer(peer_args)
            for arrays in (buffer.buffer_obs_n, buffer.buffer_a_n, buffer.buffer_r_n, buffer.buffer_s_next_n):
                for a in arrays:
                    a[:size] = rng.standard_normal((size, a.shape[1]))
            for a in buffer.buffer_done_n:
                a[:size] = 0.0
            buffer.current_size = buffer.count = size
            row.append(ms_per_call(buffer.sample, args.calls, args.repeats))
            if args.algorithm:
                with contextlib.redirect_stdout(io.StringIO()):  # its networks print a line each
                    agents = [algorithm(peer_args, i) for i in range(peer_args.N)]
                train = lambda: [agent.train(buffer, agents) for agent in agents]  # noqa: B023, E731 (called here)
                step.append(ms_per_call(train, args.steps, args.repeats))
        as_it_is = functools.partial(np.random.choice, size, 1024, replace=False)
        for draw in (as_it_is, functools.partial(lizhi_make_env.sample_indices, size, 1024)):
            row.append(ms_per_call(draw, args.calls, args.repeats))
        updates.append(step)
        print(f"| {size} | " + " | ".join(f"{t:.2f}" for t in row + step) + " |")
    if args.algorithm:
        hours = [run_hours(args.sizes, [u[i] for u in updates]) for i in range(2)]
        print(f"\nthe updates of a 300k-step run: {hours[0]:.2f} h as it is, {hours[1]:.2f} h patched")


if __name__ == "__main__":
    main()
