"""Run training scripts over seeds, a few at a time, and keep their logs: the command behind every result in docs/.

    python experiments/run.py --scripts maddpg.py mh_maddpg.py --seeds 1 2 3 [--workers 2] [--out results] [-- extra args]

Each run is `python SCRIPT --seed S --no-cuda [extra args]` in `OUT/`, so its TensorBoard logs land in `OUT/runs/` and
its console output in `OUT/logs/SCRIPT-NAME__S.log`, whose first lines are the command and the git commit it ran at
("+dirty" when the work tree had uncommitted changes). A script may carry its own flags after a colon, quoted:
"mh_maddpg.py:--no-selectivity --exp-name mh_maddpg_no_selectivity". With --workers 2 each run gets one thread.
A run that exits non-zero is reported with the last line of its log; the other runs go on, and the runner's own exit
code is the largest of theirs. Runs start seed by seed (every script's seed 1 first); with --by-script, script by
script (every seed of the first script first: what a study needs when a later setting is computed from an earlier one).
Then `python experiments/plot.py OUT` draws the curves and prints the final-performance table.
"""

import argparse
import os
import shlex
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def git_commit():
    """The commit HEAD is at, with "+dirty" when tracked files have uncommitted changes ("unknown" outside git)."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True)
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True, text=True
        )
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return commit.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def run_logged(cmd, log_path, cwd, env, on_start=None):
    """Run cmd in cwd with its output in log_path, whose first lines are the command and the git commit; on_start gets
    the process id once it runs. Returns the exit code, the wall time in seconds and the commit."""
    start, commit = time.time(), git_commit()
    with open(log_path, "w") as log:
        log.write(shlex.join(cmd) + "\n")
        log.write(f"# git commit {commit}\n")
        log.flush()
        process = subprocess.Popen(cmd, cwd=cwd, stdout=log, stderr=subprocess.STDOUT, env=env)
        if on_start is not None:
            on_start(process.pid)
        code = process.wait()
    return code, time.time() - start, commit


def last_line(log_path):
    """The last non-blank line of a log ("(empty)" when it has none), which says why a run failed."""
    with open(log_path) as log:
        lines = [line.strip() for line in log if line.strip()]
    return lines[-1] if lines else "(empty)"


def launch(script_spec, seed, out, extra, threads):
    script, _, own_flags = script_spec.partition(":")
    flags = shlex.split(own_flags)
    name = next((flags[i + 1] for i, f in enumerate(flags[:-1]) if f == "--exp-name"), script[: -len(".py")])
    cmd = [sys.executable, os.path.join(ROOT, script), "--seed", str(seed), "--no-cuda", *flags, *extra]
    log_path = os.path.join(out, "logs", f"{name}__{seed}.log")
    code, wall, _ = run_logged(cmd, log_path, out, {**os.environ, "OMP_NUM_THREADS": str(threads)})
    report = f"{name} seed {seed}: exit {code} after {wall:.0f} s -> {log_path}"
    if code != 0:  # say why, and let the other runs go on
        report += f"\n    FAILED, its log ends: {last_line(log_path)}"
    print(report, flush=True)
    return code


def job_list(scripts, seeds, by_script=False):
    """The (script, seed) pairs in the order they start."""
    if by_script:
        return [(s, seed) for s in scripts for seed in seeds]
    return [(s, seed) for seed in seeds for s in scripts]


def main():
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scripts", nargs="+", required=True)
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="results")
    parser.add_argument("--threads", type=int, default=None, help="torch threads per run (default: cores / workers)")
    parser.add_argument("--by-script", action="store_true", help="start every seed of a script before the next script")
    args = parser.parse_args(argv)
    os.makedirs(os.path.join(args.out, "logs"), exist_ok=True)
    threads = args.threads or max(1, (os.cpu_count() or 1) // args.workers)
    jobs = job_list(args.scripts, args.seeds, args.by_script)
    with ThreadPoolExecutor(args.workers) as pool:
        codes = list(pool.map(lambda job: launch(job[0], job[1], args.out, extra, threads), jobs))
    sys.exit(max(codes))


if __name__ == "__main__":
    main()
