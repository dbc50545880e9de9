"""Run the paper's figures (Qiu et al. 2023, Figs. 2-4) over 5 seeds, resumably, locally or on Slurm, and draw them.

    python experiments/paper.py --dry-run                 # the 60 commands, one per line
    python experiments/paper.py                           # run them here, --workers at a time; rerun to resume
    python experiments/paper.py --slurm                   # or as one Slurm job array (submitit)
    python experiments/paper.py --plot                    # docs/figures/paper_fig2.png ..., the tables, the claims, the cost

The figures are data (FIGURES): 12 distinct configurations (CONFIGS), each run once per seed even where two figures
share it (MADDPG is Fig. 2's baseline and Fig. 3's "no help"). Each run is
`python SCRIPT --seed S --no-cuda --exp-name NAME [its flags] --env-kwargs JSON` in OUT/, JSON by default the
paper-difficulty preset (8 agents, sensing radius 0.6 m; docs/flocking_env.md), with OMP_NUM_THREADS=1, by
experiments/runner.py (as run.py's runs): its log OUT/logs/NAME__S.log (first lines: the command and the git commit),
its record OUT/logs/NAME__S.json when it ends (command, exit code, wall time, git commit, start time). Before anything
is launched (--dry-run too), each configuration's flags get the checks its script makes at start (tyro's parse, its
check_args), so a matrix every run of which would fail at start is refused in one line. A run whose
record is whole, says exit 0 with the same flags and whose log is there is skipped on a rerun; any other is redone (its
log and TensorBoard folder replaced). A kernel lock (flock) on OUT/logs/NAME__S.lock, held until both the runner and
the run have ended, keeps two invocations (or Slurm tasks on a file system with working flock) from running a job
twice. Ctrl-C or SIGTERM stops the runs going (redone next time) and starts no more; `--plot` reads only finished runs
and names the others.
"""

import contextlib
import importlib
import io
import json
import os
import shlex
import shutil
import sys
import time
from dataclasses import dataclass
from typing import Literal

import runner
import tyro
from runner import NO_RECORD, ROOT, Job, job_path, make_logs, old_run_folders, read_record, run_all, run_job, unfinished

sys.path.insert(0, ROOT)
import flocking_env  # noqa: E402 (the env's own check of --env-kwargs)

# the environment the matrix runs on, chosen by MADDPG's success alone before any MH run on it (docs/flocking_env.md)
PAPER_DIFFICULTY = '{"n_agents": 8, "sensing_radius": 0.6}'
MC_SEEDS = 20  # --rules mid-band: the bootstrap's generator seeds behind each CI end's Monte Carlo error (issue 31)

# NAME: (script, its flags); NAME is also the run's --exp-name, so logs and TensorBoard runs never collide
CONFIGS = {
    "mh_maddpg": ("mh_maddpg.py", ()),
    "maddpg": ("maddpg.py", ()),
    "maddpg_gr": ("maddpg.py", ("--global-reward",)),
    "de_maddpg": ("de_maddpg.py", ()),
    "seac_maddpg": ("seac_maddpg.py", ()),
    "mh_maddpg_no_selectivity": ("mh_maddpg.py", ("--no-selectivity",)),
    "mh_maddpg_no_marl": ("mh_maddpg.py", ("--no-marl",)),
    "mh_matd3": ("mh_matd3.py", ()),
    "matd3": ("matd3.py", ()),
    "matd3_gr": ("matd3.py", ("--global-reward",)),
    "de_matd3": ("de_matd3.py", ()),
    "seac_matd3": ("seac_matd3.py", ()),
}
# figure: (title, {NAME: legend label}); the first NAME is the method, compared with each of the others
FIGURES = {
    "fig2": (
        "Fig. 2: MH-MADDPG and the baselines",
        {
            "mh_maddpg": "MH-MADDPG",
            "maddpg": "MADDPG",
            "maddpg_gr": "MADDPG-GR",
            "de_maddpg": "DE-MADDPG",
            "seac_maddpg": "SEAC-MADDPG",
        },
    ),
    "fig3": (
        "Fig. 3: ablations of MH-MADDPG",
        {
            "mh_maddpg": "MH-MADDPG",
            "maddpg": "no help (MADDPG)",
            "mh_maddpg_no_selectivity": "no selectivity",
            "mh_maddpg_no_marl": "no MARL",
        },
    ),
    "fig4": (
        "Fig. 4: MH-MATD3 and the baselines",
        {
            "mh_matd3": "MH-MATD3",
            "matd3": "MATD3",
            "matd3_gr": "MATD3-GR",
            "de_matd3": "DE-MATD3",
            "seac_matd3": "SEAC-MATD3",
        },
    ),
}


@dataclass
class Args:
    figures: tuple[str, ...] = tuple(FIGURES)
    """the figures whose runs to do or draw: any of fig2 (MADDPG family), fig3 (ablations), fig4 (MATD3 family)"""
    configs: tuple[str, ...] | None = None
    """run only these configurations of --figures, in this order within each seed, e.g. seac_maddpg seac_matd3
    (default: all of them, in the figures' order; see CONFIGS)"""
    seeds: tuple[int, ...] = (1, 2, 3, 4, 5)
    """the seeds of every configuration"""
    total_timesteps: int | None = None
    """environment steps of every run (default: the scripts' own, 300,000)"""
    final_eval_episodes: int | None = None
    """an end-of-training evaluation of every run on this many episodes (the scripts' --final-eval-episodes; default:
    none); the mid-band rules of --plot judge "final" by it"""
    eta: float | None = None
    """--eta of the MH configurations (mh_*), e.g. recalibrated on another environment (default: the scripts' own)"""
    updates_per_step: int | None = None
    """--updates-per-step of every run (default: the scripts' own, 1); give such runs their own --out"""
    workers: int = os.cpu_count() or 1
    """runs at a time on this machine (each gets one thread)"""
    start_within_h: float | None = None
    """start runs only during the first this many hours; the runs going then finish, the others wait for a rerun
    (default: no limit)"""
    end_within_h: float | None = None
    """start a run only if it is expected to end inside the first this many hours (as long as the longest finished run
    of its configuration under --out, of any when it has none; no estimate before the first); the others wait for a
    rerun (default: no limit)"""
    out: str = "results/paper"
    """the output folder: logs/ (logs, records, locks), runs/ (TensorBoard), slurm/ (Slurm logs)"""
    env_kwargs: str = PAPER_DIFFICULTY
    """JSON keyword arguments of the environment, passed to every run; the default is the paper-difficulty preset
    (docs/flocking_env.md), '{}' is the default environment"""
    dry_run: bool = False
    """print the commands, one per line, and nothing else"""
    slurm: bool = False
    """submit the runs not finished yet as one Slurm job array (one task per run, one CPU each) instead"""
    slurm_partition: str | None = None
    """the Slurm partition (default: the cluster's)"""
    slurm_timeout_min: int = 240
    """the time limit of each Slurm array task, in minutes"""
    track: bool = False
    """log every run to wandb: one project, runs grouped by configuration (WANDB_RUN_GROUP) and tagged with figures"""
    wandb_project_name: str = "mh-marl-paper"
    """the wandb project of --track"""
    plot: bool = False
    """run nothing: draw FIGURES_DIR/paper_FIG.png from the logs in OUT, print each figure's tables and the paper's
    claims about it, judged (claims.py), and what the finished runs cost (minutes per run, run-hours)"""
    figures_dir: str = "docs/figures"
    """where --plot writes the figures"""
    last: int = 5
    """--plot: evaluations averaged for the final performance"""
    reps: int | None = None
    """--plot: bootstrap resamples behind every confidence interval (default: 2,000 by the matrix's rules, 50,000 by
    the mid-band study's)"""
    rules: Literal["matrix", "mid-band"] = "matrix"
    """--plot: judge the claims by the matrix's rules (docs/results.md) or the mid-band study's (issue 31): "final" the
    end-of-training evaluation, stability relative to the level reached, every CI end's Monte Carlo error over
    MC_SEEDS bootstrap seeds and "fragile" marks (claims.py)"""
    allow_mixed_commits: bool = False
    """--plot: draw a figure whose runs' logs record different git commits"""


def check(args):
    """Exit with one line on bad arguments, naming each."""
    unknown = [f for f in args.figures if f not in FIGURES]
    errors = [f"--figures: unknown figure {unknown[0]} (known: {', '.join(FIGURES)})"] if unknown else []
    in_figures = [name for figure in args.figures if figure in FIGURES for name in FIGURES[figure][1]]
    outside = [name for name in args.configs or () if name not in in_figures]
    if outside:
        known = ", ".join(dict.fromkeys(in_figures))
        errors.append(f"--configs: {outside[0]} is not a configuration of --figures (they have: {known})")
    if not args.figures or not args.seeds or len(set(args.seeds)) != len(args.seeds) or args.configs == ():
        errors.append("--figures, --seeds and --configs need at least one value each, and the seeds must differ")
    if not all(0 <= seed < 2**31 for seed in args.seeds):
        errors.append(f"--seeds must lie in [0, 2**31), got {' '.join(map(str, args.seeds))}")
    if args.total_timesteps is not None and args.total_timesteps < 1:
        errors.append(f"--total-timesteps must be positive, got {args.total_timesteps}")
    if args.workers < 1:
        errors.append(f"--workers must be positive, got {args.workers}")
    if args.start_within_h is not None and not args.start_within_h > 0:
        errors.append(f"--start-within-h must be positive, got {args.start_within_h}")
    if args.end_within_h is not None and not args.end_within_h > 0:
        errors.append(f"--end-within-h must be positive, got {args.end_within_h}")
    if args.reps is None:
        args.reps = 50_000 if args.rules == "mid-band" else 2000
    if args.last < 0 or args.reps < 1 or args.slurm_timeout_min < 1:
        got = f"{args.last}, {args.reps} and {args.slurm_timeout_min}"
        errors.append(f"--last must be >= 0, --reps and --slurm-timeout-min >= 1, got {got}")
    try:
        if not isinstance(json.loads(args.env_kwargs), dict):
            errors.append(f"--env-kwargs must be a JSON object, got {args.env_kwargs}")
        else:  # every run would fail on it: say so once, now
            flocking_env.FlockingConfig.from_kwargs(**json.loads(args.env_kwargs))
    except json.JSONDecodeError as err:
        errors.append(f"--env-kwargs is not valid JSON ({err.msg}): {args.env_kwargs}")
    except (TypeError, ValueError) as err:
        errors.append(f"--env-kwargs: {err}")
    if args.plot and (args.dry_run or args.slurm):
        errors.append("--plot runs nothing: it goes without --dry-run and --slurm")
    if args.plot and not os.path.isdir(args.out):
        errors.append(f"--plot: no folder {args.out} (--out: the folder of a matrix's logs/)")
    if args.plot and args.configs is not None:
        errors.append("--configs picks runs to do; --plot draws whole figures (pick them with --figures)")
    if args.slurm and not args.dry_run and shutil.which("sbatch") is None:
        errors.append("--slurm: no sbatch on this machine's PATH")
    if errors:
        raise SystemExit(f"paper.py: error: {'; '.join(errors)}")


def make_jobs(args):
    """Every run of args.figures (of args.configs only, in their order, if given), seed by seed (so a partial matrix
    has every configuration), each configuration once."""
    names = dict.fromkeys(args.configs or (name for figure in args.figures for name in FIGURES[figure][1]))
    jobs = []
    for seed in args.seeds:
        for name in names:
            script, flags = CONFIGS[name]
            command = [sys.executable, os.path.join(ROOT, script), "--seed", str(seed), "--no-cuda", "--exp-name", name]
            command += [*flags, "--env-kwargs", args.env_kwargs]
            if args.total_timesteps is not None:
                command += ["--total-timesteps", str(args.total_timesteps)]
            if args.final_eval_episodes is not None:
                command += ["--final-eval-episodes", str(args.final_eval_episodes)]
            if args.eta is not None and name.startswith("mh_"):
                command += ["--eta", repr(args.eta)]
            if args.updates_per_step is not None:
                command += ["--updates-per-step", str(args.updates_per_step)]
            env = {"OMP_NUM_THREADS": "1"}
            if args.track:
                command += ["--track", "--wandb-project-name", args.wandb_project_name]
                env["WANDB_RUN_GROUP"] = name
                env["WANDB_TAGS"] = ",".join(figure for figure in FIGURES if name in FIGURES[figure][1])
            jobs.append(Job(name, seed, tuple(command), tuple(env.items())))
    return jobs


def check_commands(jobs):
    """Exit with one line when a script would refuse its run's flags, as `paper.py --total-timesteps 3000` would have
    every run fail at start (below the scripts' --learning-starts): each configuration's command checked, before any
    launch, the way its script checks it, tyro's parse then its check_args and check_memory, in this process (the
    scripts import torch: ~2 s, once). The first refusal is named with its configuration, and how many others fail too."""
    import torch  # the scripts import it anyway; paper.py's other paths need it not

    failed, checked = [], set()
    for job in jobs:
        script, flags = job.command[1], list(job.command[2:])
        if job.name in checked:  # the seeds differ only by --seed, in range (check)
            continue
        checked.add(job.name)
        module = importlib.import_module(os.path.basename(script).removesuffix(".py"))
        stderr = io.StringIO()
        try:
            with contextlib.redirect_stderr(stderr):  # tyro's box, when it refuses a flag: its first line is the message
                parsed = tyro.cli(module.Args, args=flags)
                module.check_args(parsed)
                device = torch.device("cuda" if torch.cuda.is_available() and parsed.cuda else "cpu")  # as the script
                module.check_memory(parsed, device)  # an estimate from the sizes: nothing is allocated
        except SystemExit as exited:
            if exited.code not in (0, None):
                said = exited.code if isinstance(exited.code, str) else runner.said_last(stderr.getvalue().splitlines())
                failed.append(f"{job.name}: {said}")
    if failed:
        others = f" (and {len(failed) - 1} more configuration{'s' * (len(failed) > 2)})" if len(failed) > 1 else ""
        raise SystemExit(f"paper.py: error: {failed[0]}{others}")


def submit_slurm(jobs, out, args, cluster="slurm"):
    """Submit the jobs not finished yet as one job array, a task per run with its own log folder OUT/slurm/JOBID_TASK;
    each task runs run_job, so locks and records work as they do here. cluster="debug" or "local" tries it here."""
    import cloudpickle
    import submitit

    out = os.path.abspath(out)  # the tasks may start elsewhere
    jobs = [job for job in jobs if unfinished(out, job) is not None]
    if not jobs:
        print(f"every run under {out} is finished")
        return []
    executor = submitit.AutoExecutor(folder=os.path.join(out, "slurm", "%j"), cluster=cluster)
    executor.update_parameters(name="mh-marl-paper", timeout_min=args.slurm_timeout_min, cpus_per_task=1)
    if args.slurm_partition is not None:
        executor.update_parameters(slurm_partition=args.slurm_partition)
    cloudpickle.register_pickle_by_value(runner)  # the tasks need not import experiments/
    submitted = executor.map_array(run_job, jobs, [out] * len(jobs))
    print(f"submitted {len(submitted)} array tasks as job {submitted[0].job_id.split('_')[0]}; logs in {out}/slurm/")
    return submitted


def busy_stretches(intervals):
    """The union of (start, end) intervals as a sorted list of disjoint stretches [start, end]."""
    stretches = []
    for start, end in sorted(intervals):
        if stretches and start <= stretches[-1][1]:
            stretches[-1][1] = max(stretches[-1][1], end)
        else:
            stretches.append([start, end])
    return stretches


def cost_table(args):
    """What the finished runs of the matrix (its --figures, --seeds, flags) cost, from their records: per configuration
    the runs, minutes per run (mean and range) and run-hours with their share, and the total; then the wall time the
    runs were going, the union of their intervals (each from its recorded start time or, in a record without one, its
    TensorBoard folder's start stamp, the scripts' run name ENV__NAME__SEED__TIME, to that plus its wall time).
    Markdown lines."""
    walls, intervals, unstamped = {}, [], 0
    for job in make_jobs(args):
        if unfinished(args.out, job) is None:
            record = read_record(job_path(args.out, job, "json"))
            walls.setdefault(job.name, []).append(record["wall_time_s"])
            stamps = [folder.rsplit("__", 1)[1] for folder in old_run_folders(args.out, job)[-1:]]
            start = record.get("start_time", int(stamps[0]) if stamps and stamps[0].isdigit() else None)
            if start is None:
                unstamped += 1
            else:
                intervals.append((start, start + record["wall_time_s"]))
    if not walls:
        return ["no finished runs yet"]
    total = sum(sum(w) for w in walls.values())
    lines = ["| configuration | runs | minutes per run, mean (min-max) | run-hours | share |", "|---|---|---|---|---|"]
    for name, w in sorted(walls.items(), key=lambda item: -sum(item[1])):
        minutes = f"{sum(w) / len(w) / 60:.1f} ({min(w) / 60:.1f}-{max(w) / 60:.1f})"
        lines.append(f"| {name} | {len(w)} | {minutes} | {sum(w) / 3600:.2f} | {sum(w) / total:.0%} |")
    runs, hours = sum(len(w) for w in walls.values()), total / 3600
    lines.append(
        f"\n{runs} finished runs, {hours:.2f} run-hours: about {hours / args.workers:.1f} hours at --workers {args.workers}"
    )
    if intervals:
        stretches = busy_stretches(intervals)
        busy = sum(end - start for start, end in stretches) / 3600
        first, last = (time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(t)) for t in (stretches[0][0], stretches[-1][1]))
        lines.append(
            f"wall time with runs going: {busy:.2f} hours in {len(stretches)} stretches, from {first} to {last}"
            + (f" ({unstamped} run{'s' * (unstamped > 1)} without a start time left out)" if unstamped else "")
        )
    return lines


def seed_ranges(seeds):
    """The seeds, sorted, each run of consecutive ones as a range: "21-23, 25"."""
    spans = []
    for seed in sorted(seeds):
        if spans and seed == spans[-1][1] + 1:
            spans[-1][1] = seed
        else:
            spans.append([seed, seed])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in spans)


def not_run_yet(seeds_by_name):
    """The runs with neither record nor log, {name: seeds}, as "N runs of this matrix (seeds 24-30: a, b; seed 5: c)",
    grouped by their seeds: a study that gives some configurations fewer seeds sees which are not run."""
    groups = {}  # the seeds -> the names missing them
    for name, seeds in seeds_by_name.items():
        groups.setdefault(tuple(sorted(seeds)), []).append(name)
    said = "; ".join(f"seed{'s' * (len(s) > 1)} {seed_ranges(s)}: {', '.join(names)}" for s, names in groups.items())
    return f"{sum(map(len, seeds_by_name.values()))} runs of this matrix" + (f" ({said})" if said else "")


def plot_figures(args):
    """Draw FIGURES_DIR/paper_FIG.png for every figure from the logs in OUT and print its two tables, then the paper's
    claims about the figures with their verdicts (claims.py), then what the runs cost (cost_table)."""
    from claims import claims_report  # matplotlib and rliable take seconds to import: only --plot needs them
    from plot import (
        STD_NOTE,
        check_commits,
        check_figure_path,
        complete_runs,
        draw,
        final_table,
        improvement_table,
        load,
        load_finals,
    )

    for figure in args.figures:
        check_figure_path(os.path.join(args.figures_dir, f"paper_{figure}.png"), prog="paper.py")
    runs, commits, scripts = load([args.out])
    # only the runs of this matrix (--seeds, --env-kwargs, --total-timesteps) that finished: one in progress,
    # interrupted or failed would cut its configuration's curves and final scores to its length
    why, left_out, not_run = {}, [], {}
    for job in make_jobs(args):
        why[job.name, job.seed] = reason = unfinished(args.out, job)
        if reason == NO_RECORD and not os.path.exists(job_path(args.out, job, "log")):
            not_run.setdefault(job.name, []).append(job.seed)  # neither record nor log
        elif reason is not None:
            left_out.append(f"{job.name} seed {job.seed} ({reason})")
        elif job.seed not in runs.get(job.name, {}):
            why[job.name, job.seed] = "no evaluation line in its log"
            left_out.append(f"{job.name} seed {job.seed} ({why[job.name, job.seed]})")
    left_out += [
        f"{name} seed {seed} (not a run of this matrix)" for name in runs for seed in runs[name] if (name, seed) not in why
    ]
    runs = {name: {seed: r for seed, r in seeds.items() if why.get((name, seed), "") is None} for name, seeds in runs.items()}
    runs = {name: seeds for name, seeds in runs.items() if seeds}
    if left_out or not_run:
        print(f"left out: {', '.join(left_out) or 'none'}; not run yet: {not_run_yet(not_run)}\n")
    runs, misaligned = complete_runs(runs)  # a finished run whose log lost an evaluation line
    if misaligned:
        print("\n".join(misaligned) + "\n")
    commits = {name: {seed: commits[name][seed] for seed in seeds} for name, seeds in runs.items()}
    # the claims read every figure's runs, drawn or not: one code behind all of them (each figure's note follows)
    check_commits(commits, args.allow_mixed_commits, scripts, prog="paper.py")
    ended, finals = None, None  # --rules mid-band: the end-of-training evaluations of the runs kept
    if args.rules == "mid-band":
        finals = {
            name: {s: f for s, f in seeds.items() if s in runs.get(name, {})}
            for name, seeds in load_finals([args.out]).items()
        }
        complete = all(seed in finals.get(name, {}) for name, seeds in runs.items() for seed in seeds)
        ended = finals if complete else None  # the tables' final, when every run has one (the claims check per part)
        if not complete:
            print("some runs have no end-of-training evaluation: the tables' final is the mean of the last evaluations\n")
    heads = {figure: next(iter(FIGURES[figure][1])) for figure in args.figures}  # the MH configuration it compares with
    undrawn = [figure for figure, head in heads.items() if head not in runs]  # a figure needs it
    if len(undrawn) == len(heads):
        first = ", ".join(f"{figure}'s {heads[figure]}" for figure in undrawn)
        raise SystemExit(f"paper.py: error: no finished run of {first} under {args.out}/logs: nothing to draw")
    for figure in args.figures:
        title, labels = FIGURES[figure]
        fig_runs = {name: runs[name] for name in labels if name in runs}
        missing = [name for name in labels if name not in runs]
        if figure in undrawn:  # the matrix is under way: say so and draw the others
            print(f"## {title}\n\nnot drawn yet: no finished run of {heads[figure]} (missing: {', '.join(missing)})\n")
            continue
        note = check_commits({name: commits[name] for name in fig_runs}, args.allow_mixed_commits, scripts, prog="paper.py")
        path = os.path.join(args.figures_dir, f"paper_{figure}.png")
        draw(fig_runs, path, title, labels=labels, reps=args.reps)
        print(f"## {title}\n")
        fig_ended = None if ended is None else {name: ended[name] for name in fig_runs}
        print("\n".join(final_table(fig_runs, args.last, args.reps, fig_ended)))
        if len(fig_runs) > 1:
            print("\n" + "\n".join(improvement_table(fig_runs, next(iter(labels)), args.last, args.reps, ended=fig_ended)))
        final = "the end-of-training evaluation" if fig_ended else f"mean of each run's last {args.last} evaluations"
        print(f"\nfinal = {final}; {STD_NOTE}; {note}; figure: {path}")
        if missing:
            print(f"missing: {', '.join(missing)}")
        print()
    labels = {figure: FIGURES[figure][1] for figure in args.figures}
    if args.rules == "mid-band":
        print("## The paper's claims, judged by the mid-band study's rules (docs/results.md, issue 31)\n")
        report = claims_report(runs, args.figures, args.last, args.reps, labels, finals, relative=True, mc_seeds=MC_SEEDS)
    else:
        print("## The paper's claims, judged by the rules of docs/results.md\n")
        report = claims_report(runs, args.figures, args.last, args.reps, labels)
    print("\n".join(report))
    print("\n## What the finished runs cost\n")
    print("\n".join(cost_table(args)))


def main(args):
    check(args)
    if args.plot:
        return plot_figures(args)
    jobs = make_jobs(args)
    check_commands(jobs)
    if args.dry_run:
        try:
            print("\n".join(shlex.join(job.command) for job in jobs), flush=True)
        except BrokenPipeError:  # `paper.py --dry-run | head`: the reader has what it wanted
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # and Python's flush at exit must not fail
        return 0
    make_logs(args.out, "paper.py")
    if args.slurm:
        submit_slurm(jobs, args.out, args)
        return 0
    return run_all(jobs, args.out, args.workers, args.start_within_h, args.end_within_h)


if __name__ == "__main__":
    sys.exit(main(tyro.cli(Args, description=__doc__.splitlines()[0])))
