"""The peer's minibatch draw with and without the speed patch of experiments/peer_lizhi.py, measured in one run.

    git clone https://github.com/Lizhi-sjtu/MARL-code-pytorch PEER
    OMP_NUM_THREADS=1 python benchmark/peer_sampler.py --peer-dir PEER [--sizes 50000 150000 300000] [--calls 200]

Loads the peer's own replay_buffer.py twice, as it is and with SAMPLER_PATCH applied (its np.random.choice(current_size,
1024, replace=False) replaced by the shim's sample_indices), fills a buffer of spread's shapes (3 agents, observations
of 18, actions of 2) with random rows up to each size, and times its whole sample() call (the index draw, then the
15 arrays indexed and turned into tensors) and the index draw alone, in milliseconds of this process's CPU time per
call, the best of --repeats. The peer calls sample() once per agent per environment step (three times on spread).
"""

import argparse
import functools
import importlib.util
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
    args = parser.parse_args()
    path = os.path.join(args.peer_dir, peer_lizhi.PEER_FOLDER, "replay_buffer.py")
    if not os.path.isfile(path):
        parser.error(f"--peer-dir {args.peer_dir}: no {peer_lizhi.PEER_FOLDER}/replay_buffer.py (git clone the peer)")
    if min(args.sizes) < 4096 or min(args.calls, args.repeats) < 1:
        parser.error("--sizes must be >= 4096 (the patch's own path), --calls and --repeats >= 1")
    with open(path) as f:
        original = f.read()
    patched = original
    for old, new in peer_lizhi.SAMPLER_PATCH:
        patched = patched.replace(old, new)
    folder = tempfile.mkdtemp()
    try:
        shutil.copy(lizhi_make_env.__file__, os.path.join(folder, "make_env.py"))
        sys.path.insert(0, folder)
        buffers = {"original": load(folder, original, "buffer_original"), "patched": load(folder, patched, "buffer_patched")}
    finally:
        shutil.rmtree(folder)
    rng = np.random.default_rng(0)
    peer_args = types.SimpleNamespace(N=3, buffer_size=max(args.sizes), batch_size=1024, obs_dim_n=[18] * 3)
    peer_args.action_dim_n = [2] * 3
    print(f"peer: {args.peer_dir} at {peer_lizhi.peer_commit(args.peer_dir)}; ms of CPU time per call, best of {args.repeats}")
    print("| filled rows | sample(), as it is | sample(), patched | index draw, as it is | index draw, patched |")
    print("|---|---|---|---|---|")
    for size in args.sizes:
        row = []
        for module in buffers.values():
            buffer = module.ReplayBuffer(peer_args)
            for arrays in (buffer.buffer_obs_n, buffer.buffer_a_n, buffer.buffer_r_n, buffer.buffer_s_next_n):
                for a in arrays:
                    a[:size] = rng.standard_normal((size, a.shape[1]))
            for a in buffer.buffer_done_n:
                a[:size] = 0.0
            buffer.current_size = buffer.count = size
            row.append(ms_per_call(buffer.sample, args.calls, args.repeats))
        as_it_is = functools.partial(np.random.choice, size, 1024, replace=False)
        for draw in (as_it_is, functools.partial(lizhi_make_env.sample_indices, size, 1024)):
            row.append(ms_per_call(draw, args.calls, args.repeats))
        print(f"| {size} | " + " | ".join(f"{t:.2f}" for t in row) + " |")


if __name__ == "__main__":
    main()
