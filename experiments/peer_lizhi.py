"""Run a public MADDPG or MATD3 on mpe2 as its own users run it, then score its saved actors on our scale: issue 30's peer.

    git clone https://github.com/Lizhi-sjtu/MARL-code-pytorch PEER      # measured at commit fc2dbf2 (tested: see below)
    python experiments/peer_lizhi.py --peer-dir PEER --algorithm MATD3 --task simple_spread --seed 11

The peer is Lizhi-sjtu/MARL-code-pytorch's 4.MADDPG_MATD3_MPE (one Python file per algorithm, an actor, a critic and
two Adam optimizers per agent, orthogonal initialisation, gradient norms clipped to 10, Gaussian exploration noise
decaying 0.2 -> 0.05 over 300k steps, batch 1024, learning rates 5e-4, every agent trained on its own minibatch after
every environment step; MATD3 adds target smoothing, twin critics and actor updates every 2nd step). Its code is not
copied into this repository: this script copies its five files from --peer-dir into --work-dir and changes only
  1. make_env.py: experiments/lizhi_make_env.py, the original particle envs' API over mpe2 (its docstring says how
     actions map, what done means, which rewards), as the peer's README asks for an MPE with a `discrete` switch;
  2. MADDPG_MATD3_main.py: `--env_name` and `--seed` flags where it hard-codes env_index = 0 and seed=0 (PATCH below);
  3. the folders it saves into (model/TASK/, data_train/), which its users create;
  4. replay_buffer.py, unless --original-sampler: its minibatch draw np.random.choice(current_size, 1024,
     replace=False), a permutation of the whole buffer (about 5 ms at 300k transitions, three times a step), becomes
     the shim's sample_indices, the same law (every 1024-subset equally likely, from numpy's same global generator) at
     O(batch) (SAMPLER_PATCH below): the peer's learning is unchanged in law, not draw for draw.
Then `python MADDPG_MATD3_main.py --algorithm ALG --env_name TASK --seed S --max_train_steps T` runs there with its
other defaults (one torch thread with OMP_NUM_THREADS=1, as the runner sets it), its console lines echoed as `peer | `.
It evaluates itself every 5000 steps (agent 0's summed reward, 3 episodes) and saves its actors then; after it ends,
each actor saved at a multiple of --eval-frequency is evaluated as our scripts evaluate theirs (maddpg.py's
`evaluate`, the same vec env, --eval-episodes episodes seeded seed + 100000, the mean over episodes of the mean over
agents of each agent's return), printed as our scripts print it (`global_step=..., SPS=..., eval_return=...`, SPS
being the peer's training speed at that step), and the last one on --final-eval-episodes episodes (`final_eval: ...`),
so experiments/plot.py and the benchmark's tables read a peer's log as a run of ours.

A 300k-step run of the peer takes about 3 hours here as it is (its minibatch draw, item 4, grows with its buffer), a
sitting or more; the speed patch takes about 5-6 ms off each of its three sample() calls a step at 300k transitions,
about 2.3-2.5 hours a run (estimated from benchmark/peer_sampler.py's timings of its updates). Runs can outlast a
sitting either way: the shim checkpoints the run every --checkpoint-every steps (experiments/lizhi_make_env.py says
what it saves), and a rerun of the same command (same flags, peer commit and shim) resumes the earlier attempt's last
checkpoint, bit for bit the run it would have been; anything else starts the work folder afresh. SIGTERM (the
runner's stop) ends the peer with this script. The checkpoint is removed once the run is whole and scored.
"""

import argparse
import functools
import importlib
import importlib.util
import json
import math
import os
import pickle
import re
import shutil
import signal
import subprocess
import sys
import time
import types

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
PEER_FOLDER = "4.MADDPG_MATD3_MPE"
PEER_FILES = ("MADDPG_MATD3_main.py", "maddpg.py", "matd3.py", "networks.py", "replay_buffer.py")
TESTED_COMMIT = "fc2dbf29b717f385dc17b7045cfcb20d115358cb"
# the whole change to the peer's main file: (its text, ours), each found exactly once
PATCH = (
    (
        "    args = parser.parse_args()\n",
        '    parser.add_argument("--env_name", type=str, default="simple_speaker_listener", help="the MPE task")\n'
        '    parser.add_argument("--seed", type=int, default=0, help="the seed of numpy, torch and the env")\n'
        "    args = parser.parse_args()\n",
    ),
    ("    env_index = 0\n", "    env_index = env_names.index(args.env_name)\n"),
    ("number=1, seed=0)", "number=1, seed=args.seed)"),
)
# the speed patch of its replay buffer (left out with --original-sampler): the same law of minibatches, O(batch) a draw
SAMPLER_PATCH = (
    ("import numpy as np\n", "import numpy as np\nfrom make_env import sample_indices\n"),
    (
        "index = np.random.choice(self.current_size, size=self.batch_size, replace=False)",
        "index = sample_indices(self.current_size, self.batch_size)",
    ),
)
PEER_LINE = re.compile(r"total_steps:(\d+)")
MPE_ENV = {"simple_spread": "mpe2.simple_spread_v3", "simple_speaker_listener": "mpe2.simple_speaker_listener_v4"}


def parser():
    formatter = argparse.RawDescriptionHelpFormatter
    p = argparse.ArgumentParser(prog="peer_lizhi.py", description=__doc__, formatter_class=formatter)
    p.add_argument("--peer-dir", required=True, help="a checkout of Lizhi-sjtu/MARL-code-pytorch")
    p.add_argument("--algorithm", choices=("MADDPG", "MATD3"), required=True)
    p.add_argument("--task", choices=tuple(MPE_ENV), required=True)
    p.add_argument("--seed", type=int, required=True, help="the peer's seed; our evaluation episodes are seed + 100000")
    p.add_argument("--total-timesteps", type=int, default=300_000, help="the peer's --max_train_steps (default 300000)")
    p.add_argument(
        "--work-dir", default=None, help="where the peer runs (default: peers/ALGORITHM_TASK_SEED in the current folder)"
    )
    p.add_argument("--eval-frequency", type=int, default=10_000, help="steps between the actors scored (a multiple of 5000)")
    p.add_argument("--eval-episodes", type=int, default=32, help="episodes of each scored evaluation")
    p.add_argument("--final-eval-episodes", type=int, default=256, help="episodes of the last actors' evaluation")
    p.add_argument("--score-only", action="store_true", help="score the actors of an earlier run in --work-dir, run nothing")
    p.add_argument(
        "--checkpoint-every", type=int, default=10_000, help="steps between the run's checkpoints (a multiple of 5000)"
    )
    p.add_argument(
        "--original-sampler",
        action="store_true",
        help="keep the peer's np.random.choice(replace=False) minibatch draw (O(buffer) a draw; default: the speed patch)",
    )
    return p


def check(args):
    errors = []
    source = os.path.join(args.peer_dir, PEER_FOLDER)
    if not args.score_only and not all(os.path.isfile(os.path.join(source, f)) for f in PEER_FILES):
        errors.append(f"--peer-dir {args.peer_dir}: no {PEER_FOLDER}/ with {', '.join(PEER_FILES)} (git clone the peer)")
    if not 0 <= args.seed < 2**31:
        errors.append(f"--seed must be in [0, 2**31), got {args.seed}")
    if args.total_timesteps < 5000 or args.total_timesteps % 5000:
        errors.append(f"--total-timesteps must be a positive multiple of 5000 (it saves then), got {args.total_timesteps}")
    if args.checkpoint_every < 5000 or args.checkpoint_every % 5000:
        errors.append(
            f"--checkpoint-every must be a positive multiple of 5000 (it evaluates then), got {args.checkpoint_every}"
        )
    if args.eval_frequency < 5000 or args.eval_frequency % 5000:
        errors.append(f"--eval-frequency must be a positive multiple of 5000, got {args.eval_frequency}")
    if min(args.eval_episodes, args.final_eval_episodes) < 1:
        errors.append("--eval-episodes and --final-eval-episodes must be >= 1")
    if args.score_only and not os.path.isdir(args.work_dir or ""):
        errors.append(f"--score-only needs the --work-dir of an earlier run, got {args.work_dir}")
    if errors:
        raise SystemExit(f"peer_lizhi.py: error: {'; '.join(errors)}")


def peer_commit(peer_dir):
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=peer_dir, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


def attempt_of(args, commit):
    """What a work folder's checkpoint is valid for: the run's flags, the peer's commit, the shim's text."""
    with open(os.path.join(HERE, "lizhi_make_env.py")) as f:
        shim = f.read()
    keys = ("algorithm", "task", "seed", "total_timesteps", "checkpoint_every", "original_sampler")
    return {**{k: getattr(args, k) for k in keys}, "peer_commit": commit, "shim": shim}


def prepare(args):
    """--work-dir ready to run: the one of an earlier attempt of this same run if it left a checkpoint (returns the
    step to resume at), else a fresh one holding the peer's files, the shim and the patch (returns 0)."""
    attempt = attempt_of(args, peer_commit(args.peer_dir))
    try:
        with open(os.path.join(args.work_dir, "attempt.json")) as f:
            earlier = json.load(f)
        state = torch.load(os.path.join(args.work_dir, "checkpoint.pt"), map_location="cpu", weights_only=False)
        if earlier == attempt:
            return state["total_steps"]
    except (OSError, ValueError, RuntimeError, EOFError, KeyError, pickle.UnpicklingError):
        pass  # no earlier attempt of this run, or one without a whole checkpoint: start afresh
    if (
        os.path.isdir(args.work_dir)
        and os.listdir(args.work_dir)
        and not os.path.exists(os.path.join(args.work_dir, "attempt.json"))
    ):  # never wipe a folder this script did not make (the peer's clone, the current folder)
        raise SystemExit(
            f"peer_lizhi.py: error: --work-dir {args.work_dir} is not empty and holds no peer run: not removing it"
        )
    shutil.rmtree(args.work_dir, ignore_errors=True)
    os.makedirs(os.path.join(args.work_dir, "model", args.task))
    os.makedirs(os.path.join(args.work_dir, "data_train"))
    for name in PEER_FILES:
        shutil.copy(os.path.join(args.peer_dir, PEER_FOLDER, name), args.work_dir)
    shutil.copy(os.path.join(HERE, "lizhi_make_env.py"), os.path.join(args.work_dir, "make_env.py"))
    patches = {"MADDPG_MATD3_main.py": PATCH, "replay_buffer.py": () if args.original_sampler else SAMPLER_PATCH}
    for name, patch in patches.items():
        with open(os.path.join(args.work_dir, name)) as f:
            text = f.read()
        for old, new in patch:
            if text.count(old) != 1:
                raise SystemExit(f"peer_lizhi.py: error: the peer's {name} has {text.count(old)} of {old.strip()!r}, not 1")
            text = text.replace(old, new)
        with open(os.path.join(args.work_dir, name), "w") as f:
            f.write(text)
    with open(os.path.join(args.work_dir, "attempt.json"), "w") as f:
        json.dump(attempt, f)
    return 0


def read_times(work_dir, until=math.inf):
    """{step: training seconds at it} from work_dir/times.txt, up to step until."""
    try:
        with open(os.path.join(work_dir, "times.txt")) as f:
            rows = [line.split() for line in f if line.strip()]
    except OSError:
        return {}
    return {int(step): float(t) for step, t in rows if int(step) <= until}


def run_peer(args, resume_at):
    """Run the peer in --work-dir (resumed at step resume_at from its checkpoint, or from the start), echoing its lines;
    each evaluation line's step and the training seconds so far go to work_dir/times.txt (earlier attempts' seconds up
    to the checkpoint, then this one's). SIGTERM goes on to the peer."""
    command = [sys.executable, "-u", "MADDPG_MATD3_main.py", "--algorithm", args.algorithm, "--env_name", args.task]
    command += ["--seed", str(args.seed), "--max_train_steps", str(args.total_timesteps)]
    print(f"peer command (in {args.work_dir}): {' '.join(command[1:])}", flush=True)
    times = read_times(args.work_dir, resume_at) if resume_at else {}
    offset, start = times.get(resume_at, 0.0), time.time()
    with open(os.path.join(args.work_dir, "times.txt"), "w") as f:
        f.writelines(f"{step} {t:.1f}\n" for step, t in sorted(times.items()))
    env = {**os.environ, "PEER_CHECKPOINT": os.path.abspath(os.path.join(args.work_dir, "checkpoint.pt"))}
    env["PEER_CHECKPOINT_EVERY"] = str(args.checkpoint_every)
    pipe = {"stdout": subprocess.PIPE, "stderr": subprocess.STDOUT, "text": True}
    # close_fds=False: the peer inherits the runner's lock on the job, so the lock outlives this script if it is killed
    with subprocess.Popen(command, cwd=args.work_dir, env=env, close_fds=False, **pipe) as p:
        signal.signal(signal.SIGTERM, lambda signum, frame: p.send_signal(signal.SIGTERM))
        with open(os.path.join(args.work_dir, "times.txt"), "a") as f:
            for line in p.stdout:
                match = PEER_LINE.match(line)
                if match and int(match.group(1)) not in times:  # a resumed run's first line repeats the checkpoint's
                    times[int(match.group(1))] = offset + time.time() - start
                    f.write(f"{match.group(1)} {times[int(match.group(1))]:.1f}\n")
                    f.flush()
                print(f"peer | {line.rstrip()}", flush=True)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if p.returncode != 0:
        raise SystemExit(f"peer_lizhi.py: error: the peer exited with {p.returncode} (its last lines are above)")
    return times


@functools.cache
def load_module(folder, name):
    """The module folder/name.py, imported once, under a name of its own (another work dir's is another module)."""
    spec = importlib.util.spec_from_file_location(f"peer_{abs(hash(folder))}_{name}", os.path.join(folder, f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class PeerActors:
    """The peer's saved actors of one step as our evaluate() expects an actor: observations (n, E, obs_dim) padded to
    the largest agent's -> actions (n, E, act_dim) in mpe2's spaces, through the shim's own action map."""

    def __init__(self, args, envs, step):
        networks, shim = (load_module(args.work_dir, name) for name in ("networks", "make_env"))
        self.shim, self.envs = shim, envs
        self.world = envs.envs[0].unwrapped.world
        dims = shim.peer_action_dims(self.world)
        peer_args = types.SimpleNamespace(
            max_action=1.0, obs_dim_n=envs.obs_dims, action_dim_n=dims, hidden_dim=64, use_orthogonal_init=False
        )
        self.actors = []
        for i in range(envs.n_agents):
            actor = networks.Actor(peer_args, i)
            name = f"{args.algorithm}_actor_number_1_step_{step // 1000}k_agent_{i}.pth"  # the peer's save_model
            path = os.path.join(args.work_dir, "model", args.task, name)
            actor.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
            self.actors.append(actor.eval())

    def __call__(self, obs):
        actions = np.zeros((self.envs.n_agents, obs.shape[1], self.envs.act_dim), dtype=np.float32)
        for i, (actor, agent) in enumerate(zip(self.actors, self.world.agents)):
            u = actor(obs[i, :, : self.envs.obs_dims[i]].cpu()).numpy()
            actions[i, :, : self.envs.act_dims[i]] = self.shim.to_mpe2(u, agent, self.world)
        return torch.as_tensor(actions)


def score(args, times):
    """Print our scripts' evaluation lines for the actors saved at every --eval-frequency steps, then the final one."""
    sys.path.insert(0, ROOT)
    import flocking_env
    from maddpg import evaluate

    eval_seed = args.seed + 100_000
    kwargs = {"continuous_actions": True}
    envs = flocking_env.make_vec_env(MPE_ENV[args.task], args.eval_episodes, eval_seed, kwargs)
    final_envs = flocking_env.make_vec_env(MPE_ENV[args.task], args.final_eval_episodes, eval_seed, kwargs)
    for step in range(args.eval_frequency, args.total_timesteps + 1, args.eval_frequency):
        eval_return, _, _ = evaluate(PeerActors(args, envs, step), envs, torch.device("cpu"), eval_seed)
        sps = int(step / times[step]) if times.get(step) else 0
        print(f"global_step={step}, SPS={sps}, eval_return={eval_return:.2f}, eval_success_rate=nan")
    step = args.total_timesteps
    eval_return, _, _ = evaluate(PeerActors(args, final_envs, step), final_envs, torch.device("cpu"), eval_seed)
    print(
        f"final_eval: global_step={step}, episodes={args.final_eval_episodes}, eval_return={eval_return:.2f}, "
        "eval_success_rate=nan"
    )
    if times.get(step):  # a resumed run's record holds only its last attempt's wall time; this is the whole run's
        print(f"peer_training_s={times[step]:.0f} (to step {step}, over every attempt; work lost to a stop not counted)")


def main(argv=None):
    args = parser().parse_args(argv)
    args.work_dir = args.work_dir or os.path.join("peers", f"{args.algorithm}_{args.task}_{args.seed}")
    args.peer_dir = os.path.abspath(args.peer_dir)
    check(args)
    if not args.score_only:
        commit = peer_commit(args.peer_dir)
        note = "" if commit == TESTED_COMMIT else f" (this script was tested at {TESTED_COMMIT[:7]})"
        print(f"peer: Lizhi-sjtu/MARL-code-pytorch {PEER_FOLDER} at commit {commit}{note}", flush=True)
        resume_at = prepare(args)
        if resume_at:
            print(f"peer: resuming an earlier attempt of this run from its checkpoint at step {resume_at}", flush=True)
        run_peer(args, resume_at)
    score(args, read_times(args.work_dir))
    if not args.score_only and os.path.exists(os.path.join(args.work_dir, "checkpoint.pt")):
        os.remove(os.path.join(args.work_dir, "checkpoint.pt"))  # the run is whole: its saved actors are what is kept


if __name__ == "__main__":
    main()
