"""Our MADDPG and MATD3 on public MPE tasks, side by side with a public implementation: issue 30 (docs/benchmarks.md).

    python experiments/benchmark.py --dry-run          # every command, one per line
    python experiments/benchmark.py                    # run them, --workers at a time; rerun to resume
    python experiments/benchmark.py --tuning           # the factor study on spread, tuning seeds 1-3 (its own --out)
    python experiments/benchmark.py --plot             # the tables and curves of docs/benchmarks.md

The tasks are mpe2's simple_spread_v3 (3 agents) and simple_speaker_listener_v4 (a speaker that sees the goal's
colour, a listener that moves), continuous actions, 25 steps an episode, 300,000 environment steps a run. Our runs:
`python SCRIPT --seed S --no-cuda --exp-name NAME --env-id ENV --env-kwargs '{"continuous_actions": true}'
--final-eval-episodes 256 [RECIPE's flags]`, judged on seeds 11-15, which no tuning run uses. The peer's runs:
experiments/peer_lizhi.py (Lizhi-sjtu/MARL-code-pytorch as its users run it, scored on our scale), seeds 11-13.
--tuning runs FACTORS one at a time on spread with maddpg.py, seeds 1-3, into results/benchmark_tuning. Every run goes
through experiments/runner.py (as paper.py's): OMP_NUM_THREADS=1, its log OUT/logs/NAME__S.log (command, git commit,
the evaluation lines), its record OUT/logs/NAME__S.json; a finished run is skipped on a rerun. "Final return" is a
run's last line, the evaluation after its last update on 256 episodes (seeded S + 100000, the same episodes for every
method at one seed); the curves are the 32-episode evaluations every 10,000 steps.
"""

import os
import shlex
import sys
from dataclasses import dataclass

import tyro
from runner import ROOT, Job, make_logs, run_all

CONTINUOUS = '{"continuous_actions": true}'
# NAME: mpe2 module
TASKS = {
    "spread": "mpe2.simple_spread_v3",
    "speaker_listener": "mpe2.simple_speaker_listener_v4",
}
# NAME: (script, its flags): our configurations; RECIPE adds a task's flags to every one of them
OURS = {
    "maddpg": ("maddpg.py", ()),
    "matd3": ("matd3.py", ()),
}
# flags of our runs per task, fixed by the factor study before any judging run (docs/benchmarks.md): none yet
RECIPE = {
    "spread": (),
    "speaker_listener": (),
}
# NAME: (the peer's --algorithm, the tasks it runs)
PEERS = {
    "lizhi_maddpg": ("MADDPG", ("spread",)),
    "lizhi_matd3": ("MATD3", ("spread", "speaker_listener")),
}
PEER_TASK = {"spread": "simple_spread", "speaker_listener": "simple_speaker_listener"}
# the factor study: NAME: flags, each against the defaults (maddpg.py on spread), in the order they run
FACTORS = {
    "default": (),
    "batch_1024": ("--batch-size", "1024"),
    "lr_5e-4": ("--actor-learning-rate", "5e-4", "--critic-learning-rate", "5e-4"),
    "lr_3e-3": ("--actor-learning-rate", "3e-3", "--critic-learning-rate", "3e-3"),
    "noise_0.05": ("--exploration-noise", "0.05"),
    "noise_0.3": ("--exploration-noise", "0.3"),
    "tau_0.005": ("--tau", "0.005"),
    "tau_0.05": ("--tau", "0.05"),
    "updates_2": ("--updates-per-step", "2"),
    "updates_4": ("--updates-per-step", "4"),
    "hidden_128": ("--hidden-size", "128"),
    "grad_norm_10": ("--max-grad-norm", "10"),
    "grad_norm_1": ("--max-grad-norm", "1"),
}


@dataclass
class Args:
    tuning: bool = False
    """run (or list, or --plot) the factor study instead of the benchmark: FACTORS with maddpg.py on spread"""
    configs: tuple[str, ...] | None = None
    """run only these configurations (OURS, PEERS, or with --tuning FACTORS), e.g. maddpg matd3 (default: all)"""
    tasks: tuple[str, ...] = tuple(TASKS)
    """the tasks: spread, speaker_listener (--tuning: spread only)"""
    seeds: tuple[int, ...] | None = None
    """our seeds (default: 11-15, or 1-3 with --tuning)"""
    peer_seeds: tuple[int, ...] = (11, 12, 13)
    """the peer's seeds"""
    peer_dir: str = os.path.join(os.path.dirname(ROOT), "peers", "MARL-code-pytorch")
    """a checkout of Lizhi-sjtu/MARL-code-pytorch (git clone https://github.com/Lizhi-sjtu/MARL-code-pytorch)"""
    total_timesteps: int = 300_000
    """environment steps of every run"""
    workers: int = os.cpu_count() or 1
    """runs at a time on this machine (each gets one thread)"""
    start_within_h: float | None = None
    """start runs only during the first this many hours; the others wait for a rerun"""
    out: str | None = None
    """the output folder (default: results/benchmark, or results/benchmark_tuning with --tuning)"""
    dry_run: bool = False
    """print the commands, one per line, and nothing else"""


def check(args):
    """Exit with one line on bad arguments, naming each."""
    known = FACTORS if args.tuning else {**OURS, **PEERS}
    errors = [f"--configs: unknown {name} (known: {', '.join(known)})" for name in args.configs or () if name not in known]
    errors += [f"--tasks: unknown {task} (known: {', '.join(TASKS)})" for task in args.tasks if task not in TASKS]
    if args.tuning and tuple(args.tasks) not in (("spread",), tuple(TASKS)):
        errors.append("--tuning runs on spread only")
    seeds = (*(args.seeds or ()), *args.peer_seeds)
    if not all(0 <= seed < 2**31 for seed in seeds):
        errors.append(f"--seeds and --peer-seeds must lie in [0, 2**31), got {' '.join(map(str, seeds))}")
    if args.total_timesteps < 5000 or args.total_timesteps % 5000:
        errors.append(
            f"--total-timesteps must be a positive multiple of 5000 (the peer saves then), got {args.total_timesteps}"
        )
    if args.workers < 1:
        errors.append(f"--workers must be positive, got {args.workers}")
    if errors:
        raise SystemExit(f"benchmark.py: error: {'; '.join(errors)}")


def ours(name, script, flags, task, seed, args):
    command = [sys.executable, os.path.join(ROOT, script), "--seed", str(seed), "--no-cuda", "--exp-name", name]
    command += ["--env-id", TASKS[task], "--env-kwargs", CONTINUOUS, "--final-eval-episodes", "256", *flags]
    if args.total_timesteps != 300_000:
        command += ["--total-timesteps", str(args.total_timesteps)]
    return Job(name, seed, tuple(command), (("OMP_NUM_THREADS", "1"),))


def make_jobs(args):
    """The runs, seed by seed (a partial benchmark has every configuration), named NAME_TASK (--tuning:
    maddpg_spread_FACTOR)."""
    if args.tuning:
        names = args.configs or tuple(FACTORS)
        seeds = args.seeds or (1, 2, 3)
        return [ours(f"maddpg_spread_{f}", "maddpg.py", FACTORS[f], "spread", s, args) for s in seeds for f in names]
    jobs, names = [], args.configs or (*OURS, *PEERS)
    for seed in args.seeds or (11, 12, 13, 14, 15):
        for task in args.tasks:
            for name in (n for n in names if n in OURS):
                script, flags = OURS[name]
                jobs.append(ours(f"{name}_{task}", script, (*flags, *RECIPE[task]), task, seed, args))
    for seed in args.peer_seeds:
        for task in args.tasks:
            for name in (n for n in names if n in PEERS and task in PEERS[n][1]):
                command = [sys.executable, os.path.join(ROOT, "experiments", "peer_lizhi.py"), "--peer-dir", args.peer_dir]
                command += ["--algorithm", PEERS[name][0], "--task", PEER_TASK[task], "--seed", str(seed)]
                if args.total_timesteps != 300_000:
                    command += ["--total-timesteps", str(args.total_timesteps)]
                jobs.append(Job(f"{name}_{task}", seed, tuple(command), (("OMP_NUM_THREADS", "1"),)))
    return jobs


def main(args):
    check(args)
    args.out = args.out or os.path.join("results", "benchmark_tuning" if args.tuning else "benchmark")
    jobs = make_jobs(args)
    if args.dry_run:
        print("\n".join(shlex.join(job.command) for job in jobs), flush=True)
        return 0
    from paper import check_commands  # each configuration's flags checked as its script checks them

    check_commands([job for job in jobs if not job.command[1].endswith("peer_lizhi.py")])
    make_logs(args.out, "benchmark.py")
    return run_all(jobs, args.out, args.workers, args.start_within_h)


if __name__ == "__main__":
    sys.exit(main(tyro.cli(Args, description=__doc__.splitlines()[0])))
