"""Run training scripts over seeds, a few at a time, and keep their logs: the command behind every result in docs/.

    python experiments/run.py --scripts maddpg.py mh_maddpg.py --seeds 1 2 3 [--workers 2] [--out results] [-- extra args]

Each run is `python SCRIPT --seed S --no-cuda [its own flags] [extra args]` in OUT/, so its TensorBoard logs land in
OUT/runs/ and its console output in OUT/logs/NAME__S.log (NAME: the script's --exp-name, else its file name without .py),
whose first lines are the command and the git commit it ran at ("+dirty" when the work tree had uncommitted changes).
A script may carry its own flags after a colon, quoted: "mh_maddpg.py:--no-selectivity --exp-name mh_maddpg_no_selectivity";
everything after a lone `--` goes to every run (e.g. `-- --total-timesteps 100000`). The runner sets each run's seed,
and its name only through the script's own --exp-name (a --seed or an --exp-name among the extra args is refused: the
runs would all be one seed, or one name, logged under others). The runs go through
experiments/runner.py, as experiments/paper.py's do: a run that ends writes OUT/logs/NAME__S.json (command, exit code,
wall time, git commit, start time), a rerun of the same command skips the runs that exited 0 with the same flags and
redoes the others, a lock keeps two invocations on one OUT from running a run twice, --start-within-h and
--end-within-h keep a sitting's runs inside its hours (as paper.py's do), and Ctrl-C stops the runs going. A
run that exits non-zero is reported with its log's last line (a tyro error by its text) and the others go on; the exit
code is then 1 (130 when interrupted). Runs start seed by seed (every script's seed 1 first); with --by-script, script
by script (every seed of the first script first: what a study needs when a later setting is computed from an earlier
one). Then `python experiments/plot.py OUT` draws the curves and prints the final-performance table.
"""

import argparse
import os
import shlex
import sys

from runner import ROOT, Job, make_logs, run_all

EPILOG = """extra args: everything after a lone -- is passed to every run's script, after its own flags, e.g.
  python experiments/run.py --scripts maddpg.py --seeds 1 2 -- --total-timesteps 100000 --env-kwargs '{"n_agents": 8}'"""


def parser():
    p = argparse.ArgumentParser(
        prog="run.py", description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--scripts", nargs="+", required=True, metavar="SCRIPT[:FLAGS]", help="the scripts to run (see above)")
    p.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3], help="the seeds of every script (default: 1 2 3)")
    p.add_argument("--workers", type=int, default=2, help="runs at a time (default: 2)")
    p.add_argument("--out", default="results", help="the output folder: logs/, runs/ (default: results)")
    p.add_argument("--threads", type=int, default=None, help="torch threads per run (default: cores / workers)")
    p.add_argument("--by-script", action="store_true", help="start every seed of a script before the next script")
    p.add_argument(
        "--start-within-h",
        type=float,
        default=None,
        metavar="H",
        help="start runs only during the first H hours; the runs going then finish, the others wait for a rerun",
    )
    p.add_argument(
        "--end-within-h",
        type=float,
        default=None,
        metavar="H",
        help="start a run only if it is expected to end inside the first H hours (as long as the longest finished run "
        "of its name under --out, of any when it has none; no estimate before the first); the others wait for a rerun",
    )
    return p


# the repository's training scripts: its top-level scripts but the environment's module (a script outside the
# repository, a variant of one's own, runs too)
SCRIPTS = sorted(f for f in os.listdir(ROOT) if f.endswith(".py") and f != "flocking_env.py")


def set_by_runner(flags):
    """The first of flags that sets what the runner sets itself, --seed or --exp-name (in either form), or ""."""
    return next((f.split("=")[0] for f in flags if f.split("=")[0] in ("--seed", "--exp-name")), "")


def make_jobs(args, extra):
    """The runs, in the order they start; exits with one line on a bad script spec, seed or count."""
    errors, specs = [], []
    if set_by_runner(extra):  # every run would get the same seed or name, logged under the runner's
        errors.append(f"extra args: {set_by_runner(extra)} is the runner's to set (--seeds; a script's own --exp-name)")
    for spec in args.scripts:
        script, _, own = spec.partition(":")
        try:
            flags = shlex.split(own)
        except ValueError as err:  # an unclosed quote
            errors.append(f"--scripts {spec!r}: {err}")
            continue
        flags = [part for flag in flags for part in (flag.split("=", 1) if flag.startswith("--exp-name=") else [flag])]
        name = next((flags[i + 1] for i, f in enumerate(flags[:-1]) if f == "--exp-name"), os.path.basename(script)[:-3])
        path = os.path.realpath(os.path.join(ROOT, script))
        inside = os.path.commonpath([path, os.path.realpath(ROOT)]) == os.path.realpath(ROOT)
        if not (path.endswith(".py") and os.path.isfile(path)) or (inside and os.path.relpath(path, ROOT) not in SCRIPTS):
            errors.append(f"--scripts: no training script {script} in {ROOT} (there: {', '.join(SCRIPTS)})")
        elif "--seed" in set_by_runner(flags):
            errors.append(f"--scripts {spec!r}: --seed is the runner's to set (--seeds)")
        elif "/" in name:
            errors.append(f"--scripts {spec!r}: a run name has no /, got {name}")
        elif name in [other for other, _, _ in specs]:
            errors.append(f"--scripts: two runs named {name} (give one its own --exp-name)")
        specs.append((name, script, flags))
    if len(set(args.seeds)) != len(args.seeds) or not all(0 <= s < 2**31 for s in args.seeds):
        errors.append(f"--seeds must differ and lie in [0, 2**31), got {' '.join(map(str, args.seeds))}")
    if args.workers < 1 or (args.threads is not None and args.threads < 1):
        errors.append(f"--workers and --threads must be positive, got {args.workers} and {args.threads}")
    for flag, hours in (("--start-within-h", args.start_within_h), ("--end-within-h", args.end_within_h)):
        if hours is not None and not hours > 0:
            errors.append(f"{flag} must be positive, got {hours}")
    if errors:
        raise SystemExit(f"run.py: error: {'; '.join(errors)}")
    threads = str(args.threads or max(1, (os.cpu_count() or 1) // args.workers))
    if args.by_script:
        pairs = [(spec, seed) for spec in specs for seed in args.seeds]
    else:
        pairs = [(spec, seed) for seed in args.seeds for spec in specs]
    jobs = []
    for (name, script, flags), seed in pairs:
        command = (sys.executable, os.path.join(ROOT, script), "--seed", str(seed), "--no-cuda", *flags, *extra)
        jobs.append(Job(name, seed, command, (("OMP_NUM_THREADS", threads),)))
    return jobs


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    args = parser().parse_args(argv[: argv.index("--")] if "--" in argv else argv)
    jobs = make_jobs(args, extra)
    make_logs(args.out, "run.py")
    return run_all(jobs, args.out, args.workers, args.start_within_h, args.end_within_h)


if __name__ == "__main__":
    sys.exit(main())
