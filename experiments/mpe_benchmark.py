"""Our MADDPG and MATD3 on public MPE tasks, side by side with a public implementation: issue 30 (docs/benchmarks.md).

    python experiments/mpe_benchmark.py --dry-run          # every command, one per line
    python experiments/mpe_benchmark.py                    # run them, --workers at a time; rerun to resume
    python experiments/mpe_benchmark.py --tuning           # the factor study on spread, tuning seeds 1-3 (its own --out)
    python experiments/mpe_benchmark.py --plot             # the tables and curves of docs/benchmarks.md
    python experiments/mpe_benchmark.py --configs lizhi_maddpg lizhi_matd3      # the peer's runs only
    python experiments/mpe_benchmark.py --tuning --configs combination     # the chosen levels together (COMBINATION)
    python experiments/mpe_benchmark.py --flocking          # step 6: the recipe on the flocking env, after a cost check
    python experiments/mpe_benchmark.py --tuning --configs mh_passive --seeds 1 2   # step 7: the runs that set MH's eta
    python experiments/mpe_benchmark.py --configs mh_maddpg mh_matd3 de_maddpg seac_maddpg   # step 7: the variants

The tasks are mpe2's simple_spread_v3 (3 agents) and simple_speaker_listener_v4 (a speaker that sees the goal's
colour, a listener that moves), continuous actions, 25 steps an episode, 300,000 environment steps a run. Our runs:
`python SCRIPT --seed S --no-cuda --exp-name NAME --env-id ENV --env-kwargs '{"continuous_actions": true}'
--final-eval-episodes 256 [RECIPE's flags]`, judged on seeds 11-15, which no tuning run uses. The peer's runs:
experiments/peer_lizhi.py (Lizhi-sjtu/MARL-code-pytorch as its users run it, scored on our scale), seeds 11-13.
--tuning runs FACTORS one at a time on spread with maddpg.py, seeds 1-3, into results/benchmark_tuning. Our judging
runs of a task wait until its RECIPE is fixed; MH's wait for ETA, set by the passive runs. Every run goes
through experiments/runner.py (as paper.py's): OMP_NUM_THREADS=1, its log OUT/logs/NAME__S.log (command, git commit,
the evaluation lines), its record OUT/logs/NAME__S.json; a finished run is skipped on a rerun. "Final return" is a
run's last line, the evaluation after its last update on 256 episodes (seeded S + 100000, the same episodes for every
method at one seed); the curves are the 32-episode evaluations every 10,000 steps.
"""

import json
import os
import re
import shlex
import sys
from collections import defaultdict
from dataclasses import dataclass

import numpy as np
import tyro
from runner import NO_RECORD, ROOT, Job, job_path, make_logs, read_record, run_all, unfinished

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
    "mh_maddpg": ("mh_maddpg.py", ()),
    "mh_matd3": ("mh_matd3.py", ()),
    "de_maddpg": ("de_maddpg.py", ()),
    "seac_maddpg": ("seac_maddpg.py", ()),
}
VARIANTS = ("mh_maddpg", "mh_matd3", "de_maddpg", "seac_maddpg")  # step 7: on spread only, run by naming them in --configs
COMPARE = (("mh_maddpg", "maddpg"), ("mh_matd3", "matd3"), ("de_maddpg", "maddpg"), ("seac_maddpg", "maddpg"))  # step 7
# --plot: the variants' figure, benchmark_TASK_variants.png, one panel each: {subtitle: configurations, the base first}
VARIANT_PANELS = {
    "mutual help on MADDPG": ("maddpg", "mh_maddpg"),
    "mutual help on MATD3": ("matd3", "mh_matd3"),
    "DE and SEAC on MADDPG": ("maddpg", "de_maddpg", "seac_maddpg"),
}
# MH's eta per task, by the passive-run rule (docs/benchmarks.md, step 7), fixed before any MH run there; None: not yet.
# Written 2026-12-18, before any MH run on spread: the passive runs' (--tuning --configs mh_passive --seeds 1 2) median
# mh/median_gap from 150k to 300k steps is 0.05517 (752 values), a tenth of it to two significant digits
ETA = {
    "spread": 0.0055,
}
# flags of our runs per task, fixed by the factor study before any judging run (docs/benchmarks.md); None: not fixed
# yet, and our judging runs there wait (--dry-run lists them with the defaults). Written 2026-12-18 by the recipe rule
# (the combination: maddpg.py's mean final return -12.12 against tau_0.05 alone -12.77), before any judging run;
# speaker-listener is not tuned and gets spread's
_FLAGS = "--actor-learning-rate 5e-4 --critic-learning-rate 5e-4 --exploration-noise 0.3 --tau 0.05 --hidden-size 128"
RECIPE = {
    "spread": tuple(_FLAGS.split()),
    "speaker_listener": tuple(_FLAGS.split()),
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
# the combination of the levels the factor table chooses (its "chosen" line), written here by hand once every level has
# its 3 seeds and before the combination runs (--tuning --configs combination: maddpg.py and matd3.py, seeds 1-3);
# None: not fixed yet. Written 2026-12-18 from the table of the 39 runs (docs/benchmarks.md), before any combination run
COMBINATION = ("lr_5e-4", "noise_0.3", "tau_0.05", "hidden_128")
# with --tuning, after the recipe: the passive runs that set MH's eta on spread (step 7; seeds 1 2)
PASSIVE = ("mh_maddpg.py", ("--beta", "0"))
# --flocking (step 6): spread's recipe against the defaults on the flocking env, the default one and paper.py's preset,
# if a COST_STEPS run of maddpg.py with it takes at most COST_LIMIT times the defaults' wall time, the two started
# together (at most TOGETHER_S apart); WORSE is the rule's margin on success (docs/benchmarks.md)
FLOCKING_ENVS = ("default", "preset")
COST_STEPS, COST_LIMIT, TOGETHER_S, WORSE = 50_000, 1.5, 60, 0.03


@dataclass
class Args:
    tuning: bool = False
    """run (or list, or --plot) the factor study instead of the benchmark: FACTORS with maddpg.py on spread"""
    flocking: bool = False
    """run (or list, or --plot) step 6 instead of the benchmark: the cost check of spread's recipe, then, if it passes,
    maddpg.py and matd3.py with and without it on the flocking env (default and paper-difficulty), seeds 1-3"""
    configs: tuple[str, ...] | None = None
    """run only these configurations (OURS, PEERS, or with --tuning FACTORS, combination and mh_passive), e.g. maddpg
    matd3 (default: maddpg, matd3 and the peers; --plot: those and the variants; --tuning: every factor); the variants
    (mh_maddpg mh_matd3 de_maddpg seac_maddpg) run on spread when named, MH once ETA has its value; combination once
    COMBINATION is written"""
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
    end_within_h: float | None = None
    """start a run only if it is expected to end inside the first this many hours (as long as the longest finished run
    of its configuration under --out, of any when it has none; no estimate before the first); the others wait for a
    rerun"""
    out: str | None = None
    """the output folder (default: results/benchmark, results/benchmark_tuning with --tuning, results/benchmark_flocking
    with --flocking)"""
    dry_run: bool = False
    """print the commands, one per line, and nothing else"""
    plot: bool = False
    """run nothing: print the tables of the finished runs (final return per task with the reference rows and P(ours >
    peer); with --tuning the factor table by the study's rule) and draw FIGURES_DIR/benchmark_TASK.png (--tuning:
    benchmark_tuning.png)"""
    figures_dir: str = "docs/figures"
    """where --plot writes the figures"""
    reps: int = 50_000
    """--plot: bootstrap resamples behind every confidence interval"""
    allow_mixed_commits: bool = False
    """--plot: tabulate runs whose logs record different git commits of the code they ran"""


def check(args):
    """Exit with one line on bad arguments, naming each."""
    known = [*FACTORS, "combination", "mh_passive"] if args.tuning else [*OURS, *PEERS]
    errors = [f"--configs: unknown {name} (known: {', '.join(known)})" for name in args.configs or () if name not in known]
    names = args.configs or ("maddpg", "matd3")
    waiting = [t for t in args.tasks if RECIPE.get(t) is None and any(n in OURS for n in names)]
    if waiting and not (args.dry_run or args.plot or args.tuning or args.flocking):
        errors.append(
            f"our runs on {waiting[0]} wait for its recipe (RECIPE is not fixed yet: docs/benchmarks.md, the factor "
            "study); --configs lizhi_maddpg lizhi_matd3 runs the peer's"
        )
    if args.tuning and "combination" in (args.configs or ()) and not COMBINATION and not (args.dry_run or args.plot):
        errors.append(
            "--configs combination waits for the factor table's chosen levels (COMBINATION is not fixed yet)"
            if COMBINATION is None
            else "--configs combination: COMBINATION is empty (no level helps: the recipe is the defaults)"
        )
    if args.tuning and "mh_passive" in (args.configs or ()) and RECIPE["spread"] is None and not (args.dry_run or args.plot):
        errors.append("--configs mh_passive waits for spread's recipe (RECIPE is not fixed yet)")
    for name in (n for n in args.configs or () if n.startswith("mh_") and not args.tuning):
        uncalibrated = [task for task in args.tasks if task in ETA and ETA[task] is None]
        if uncalibrated:
            errors.append(
                f"--configs {name}: MH's eta on {uncalibrated[0]} is not calibrated yet (ETA; docs/benchmarks.md: "
                "run --tuning --configs mh_passive --seeds 1 2 first)"
            )
    errors += [f"--tasks: unknown {task} (known: {', '.join(TASKS)})" for task in args.tasks if task not in TASKS]
    if args.tuning and tuple(args.tasks) not in (("spread",), tuple(TASKS)):
        errors.append("--tuning runs on spread only")
    if args.flocking and (args.tuning or args.configs):
        errors.append("--flocking runs its own configurations: no --tuning, no --configs")
    if args.flocking and not RECIPE["spread"] and not (args.dry_run or args.plot):
        errors.append(
            "--flocking waits for spread's recipe (RECIPE is not fixed yet)"
            if RECIPE["spread"] is None
            else "--flocking: spread's recipe is the defaults (no level helps): nothing to try on flocking"
        )
    seeds = (*(args.seeds or ()), *args.peer_seeds)
    if not all(0 <= seed < 2**31 for seed in seeds):
        errors.append(f"--seeds and --peer-seeds must lie in [0, 2**31), got {' '.join(map(str, seeds))}")
    if args.total_timesteps < 5000 or args.total_timesteps % 5000:
        errors.append(
            f"--total-timesteps must be a positive multiple of 5000 (the peer saves then), got {args.total_timesteps}"
        )
    if args.workers < 1:
        errors.append(f"--workers must be positive, got {args.workers}")
    for flag, hours in (("--start-within-h", args.start_within_h), ("--end-within-h", args.end_within_h)):
        if hours is not None and not hours > 0:
            errors.append(f"{flag} must be positive, got {hours}")
    if errors:
        raise SystemExit(f"mpe_benchmark.py: error: {'; '.join(errors)}")


def ours(name, script, flags, task, seed, args):
    command = [sys.executable, os.path.join(ROOT, script), "--seed", str(seed), "--no-cuda", "--exp-name", name]
    command += ["--env-id", TASKS[task], "--env-kwargs", CONTINUOUS, "--final-eval-episodes", "256", *flags]
    if args.total_timesteps != 300_000:
        command += ["--total-timesteps", str(args.total_timesteps)]
    return Job(name, seed, tuple(command), (("OMP_NUM_THREADS", "1"),))


def combined(levels):
    """The flags of FACTORS' levels together; each level must be a level of FACTORS but the defaults, one per factor."""
    unknown = [level for level in levels if level not in FACTORS or level == "default"]
    factors = [level.rsplit("_", 1)[0] for level in levels]
    if unknown or len(set(factors)) < len(factors):
        raise SystemExit(
            f"mpe_benchmark.py: error: COMBINATION must name levels of FACTORS, one per factor, got {', '.join(levels)}"
        )
    return tuple(flag for level in levels for flag in FACTORS[level])


def flocking_jobs(args):
    """Step 6's jobs: (the cost check: maddpg.py, seed 1, COST_STEPS steps, cost_defaults and cost_recipe; the runs:
    SCRIPT_ENV_ARM, maddpg and matd3, ENV default or preset, ARM defaults or recipe, seed by seed)."""
    from paper import PAPER_DIFFICULTY

    kwargs, recipe = {"default": "{}", "preset": PAPER_DIFFICULTY}, RECIPE["spread"] or ()
    arms = (("defaults", ()), ("recipe", recipe))

    def job(name, script, flags, env, seed, final=("--final-eval-episodes", "256")):
        command = [sys.executable, os.path.join(ROOT, script), "--seed", str(seed), "--no-cuda", "--exp-name", name]
        command += ["--env-kwargs", kwargs[env], *final, *flags]
        if args.total_timesteps != 300_000 and final:
            command += ["--total-timesteps", str(args.total_timesteps)]
        return Job(name, seed, tuple(command), (("OMP_NUM_THREADS", "1"),))

    steps = ("--total-timesteps", str(min(COST_STEPS, args.total_timesteps)))
    cost = [job(f"cost_{arm}", "maddpg.py", (*steps, *flags), "default", 1, final=()) for arm, flags in arms]
    runs = [
        job(f"{script}_{env}_{arm}", f"{script}.py", flags, env, seed)
        for seed in args.seeds or (1, 2, 3)
        for env in FLOCKING_ENVS
        for script in ("maddpg", "matd3")
        for arm, flags in arms
    ]
    return cost, runs


def make_jobs(args):
    """The runs, seed by seed (a partial benchmark has every configuration), named NAME_TASK (--tuning:
    maddpg_spread_FACTOR; --flocking: flocking_jobs's, the cost check first)."""
    if args.flocking:
        cost, runs = flocking_jobs(args)
        return cost + runs
    if args.tuning:
        names, jobs = args.configs or tuple(FACTORS), []
        for seed in args.seeds or (1, 2, 3):
            for f in names:
                if f == "combination":
                    flags = combined(COMBINATION or ())
                    single = COMBINATION is not None and len(COMBINATION) == 1  # maddpg.py's runs are the level's
                    jobs += [] if single else [ours("maddpg_spread_combination", "maddpg.py", flags, "spread", seed, args)]
                    jobs.append(ours("matd3_spread_combination", "matd3.py", flags, "spread", seed, args))
                elif f == "mh_passive":
                    jobs.append(
                        ours(
                            "mh_maddpg_spread_passive",
                            PASSIVE[0],
                            (*PASSIVE[1], *(RECIPE["spread"] or ())),
                            "spread",
                            seed,
                            args,
                        )
                    )
                else:
                    jobs.append(ours(f"maddpg_spread_{f}", "maddpg.py", FACTORS[f], "spread", seed, args))
        return jobs
    jobs, names = [], args.configs or ("maddpg", "matd3", *PEERS)
    for seed in args.seeds or (11, 12, 13, 14, 15):
        for task in args.tasks:
            for name in (n for n in names if n in OURS and (n not in VARIANTS or task in ETA)):
                script, flags = OURS[name]
                eta = ("--eta", str(ETA[task])) if name.startswith("mh_") else ()
                jobs.append(ours(f"{name}_{task}", script, (*flags, *(RECIPE[task] or ()), *eta), task, seed, args))
    for seed in args.peer_seeds:
        for task in args.tasks:
            for name in (n for n in names if n in PEERS and task in PEERS[n][1]):
                command = [sys.executable, os.path.join(ROOT, "experiments", "peer_lizhi.py"), "--peer-dir", args.peer_dir]
                command += ["--algorithm", PEERS[name][0], "--task", PEER_TASK[task], "--seed", str(seed)]
                if args.total_timesteps != 300_000:
                    command += ["--total-timesteps", str(args.total_timesteps)]
                jobs.append(Job(f"{name}_{task}", seed, tuple(command), (("OMP_NUM_THREADS", "1"),)))
    return jobs


FINAL_LINE = re.compile(r"final_eval: global_step=\d+, episodes=\d+, eval_return=([^,\s]+)(?:, eval_success_rate=(\S+))?")
HELPS = 0.5  # the factor study's rule (docs/benchmarks.md): the least effect on the mean final return that helps


def finished(args):
    """({NAME: {seed: (curve (evaluations, 3) of step, return, success; final return; final success, nan on MPE)}},
    {NAME: {seed: commit}}, {NAME: {seed: script}}, notes on the jobs left out) of the finished jobs of args (with
    --flocking its runs, not the cost check's)."""
    from plot import load

    curves, commits, scripts = load([args.out])
    runs, kept_commits, kept_scripts, notes, not_run = defaultdict(dict), defaultdict(dict), defaultdict(dict), [], 0
    for job in flocking_jobs(args)[1] if args.flocking else make_jobs(args):
        why = unfinished(args.out, job)
        if why == NO_RECORD and not os.path.exists(job_path(args.out, job, "log")):
            not_run += 1  # neither record nor log: not started
            continue
        if why is None:
            with open(job_path(args.out, job, "log"), errors="replace") as f:
                final = FINAL_LINE.findall(f.read())
            why = None if final and job.seed in curves.get(job.name, {}) else "no final evaluation in its log"
        if why is not None:
            notes.append(f"{job.name} seed {job.seed} ({why})")
            continue
        runs[job.name][job.seed] = (curves[job.name][job.seed], float(final[-1][0]), float(final[-1][1] or "nan"))
        kept_commits[job.name][job.seed] = commits[job.name][job.seed]
        kept_scripts[job.name][job.seed] = scripts[job.name][job.seed]
    if not_run:
        notes.append(f"{not_run} not run yet")
    return dict(runs), dict(kept_commits), dict(kept_scripts), notes


def finals(seeds, score="final"):
    """array (seeds,) of the runs' scores, in seed order: "final" the 256-episode final return, "last5" the mean of the
    last 5 periodic evaluations (docs/results.md's final), "auc" the mean of all of them (results.md's auc);
    "final_success" and "auc_success" the same of the success rate (flocking)."""
    pick = {
        "final": lambda run: run[1],
        "last5": lambda run: run[0][-5:, 1].mean(),
        "auc": lambda run: run[0][:, 1].mean(),
        "final_success": lambda run: run[2],
        "auc_success": lambda run: run[0][:, 2].mean(),
    }[score]
    return np.array([pick(seeds[seed]) for seed in sorted(seeds)])


def final_rows(runs, reps):
    """Markdown rows: per run name, seeds, final return mean +- std (ddof 0) and rliable's IQM [95% CI], the mean of the
    last 5 periodic evaluations and the mean over training."""
    from plot import interval_estimates, iqm_and_mean

    points, cis = interval_estimates({name: finals(seeds)[:, None] for name, seeds in runs.items()}, iqm_and_mean, reps)
    rows = []
    for name, seeds in runs.items():
        f, (iqm, _), ((low, _), (high, _)) = finals(seeds), points[name], cis[name]
        more = f"{finals(seeds, 'last5').mean():.2f} | {finals(seeds, 'auc').mean():.2f}"
        rows.append(f"| {name} | {len(f)} | {f.mean():.2f} +- {f.std():.2f} | {iqm:.2f} [{low:.2f}, {high:.2f}] | {more} |")
    return rows


def references(args, name="reference.json"):
    """{task: {policy: mean over our seeds of its score}} from OUT/name (experiments/mpe_reference.py): reference.json
    on the final evaluation's 256 episodes, reference_periodic.json on the periodic evaluations' 32 (the curves')."""
    path = os.path.join(args.out, name)
    if not os.path.isfile(path):
        return {}
    with open(path) as f:
        scores = json.load(f)
    seeds = [str(s) for s in args.seeds or (11, 12, 13, 14, 15)]
    means = {}
    for task, module in TASKS.items():
        for policy, by_seed in scores.get(module.split(".")[-1], {}).items():
            if all(s in by_seed for s in seeds):
                means.setdefault(task, {})[policy] = float(np.mean([by_seed[s] for s in seeds]))
    return means


def draw(runs, path, title, lines=(), column=1, panels=None):
    """Save the evaluation curves (column 1 the return, 2 the success rate) of every run name (IQM over seeds, 95% CI
    band) and dashed reference lines; with panels ({subtitle: run names}) one small plot per entry, sharing the axes."""
    import matplotlib.pyplot as plt
    from plot import curves, interval_estimates, iqm_per_step

    panels = {title: list(runs)} if panels is None else panels
    cols = min(len(panels), 4)
    rows = -(-len(panels) // cols)
    size = (7, 4.5) if len(panels) == 1 else (3.6 * cols, max(2.9 * rows, 4.2))  # room for the y label on one row
    fig, axes = plt.subplots(rows, cols, figsize=size, sharex=True, sharey=True, squeeze=False)
    for ax, (subtitle, names) in zip(axes.flat, panels.items()):
        for name in (n for n in names if n in runs):
            seeds = runs[name]
            c = curves({seed: run[0] for seed, run in seeds.items()})  # (evaluations, 3, seeds)
            points, cis = interval_estimates({name: c[:, column].T[:, None, :]}, iqm_per_step, 2000)
            (line,) = ax.plot(c[:, 0, 0], points[name], label=f"{name} ({len(seeds)} seeds)")
            ax.fill_between(c[:, 0, 0], cis[name][0], cis[name][1], color=line.get_color(), alpha=0.2)
        for label, value in lines:
            ax.axhline(value, color="grey", linestyle="--", linewidth=1)
            ax.annotate(label, (ax.get_xlim()[0], value), fontsize=7, color="grey", va="bottom")
        ax.xaxis.set_major_formatter(lambda x, _: f"{x / 1000:.0f}k")
        ax.set_title(subtitle, fontsize=10 if len(panels) == 1 else 9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7 if len(panels) == 1 else 6)
    for ax in axes.flat[len(panels) :]:
        ax.set_visible(False)
    what = "return, mean over agents" if column == 1 else "success rate"
    if len(panels) == 1:
        axes[0, 0].set_xlabel("environment steps")
        axes[0, 0].set_ylabel(f"evaluation {what} (IQM, 95% CI)")
    else:
        fig.suptitle(title)
        fig.supxlabel("environment steps")
        fig.supylabel(f"evaluation {what} (IQM, 95% CI)")
    fig.tight_layout()
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def judged_levels(runs):
    """{level: (final returns by seed, effect, seeds above the defaults' mean, helps)} of every factor level with
    finished runs, by the study's rule (docs/benchmarks.md); {} without a finished run of the defaults."""
    if "maddpg_spread_default" not in runs:
        return {}
    base = finals(runs["maddpg_spread_default"]).mean()
    judged = {}
    for name, seeds in runs.items():
        level = name.removeprefix("maddpg_spread_")
        if level == name or level not in FACTORS:  # the passive runs and the combination are no factor level
            continue
        f = finals(seeds)
        effect, above = f.mean() - base, int((f > base).sum())
        judged[level] = (f, effect, above, level != "default" and len(f) == 3 and effect >= HELPS and above >= 2)
    return judged


def chosen_levels(runs):
    """The helping level of largest effect of every factor, in FACTORS' order."""
    best = {}
    for level, (_, effect, _, helps) in judged_levels(runs).items():
        factor = level.rsplit("_", 1)[0]
        if helps and effect > best.get(factor, ("", -np.inf))[1]:
            best[factor] = (level, effect)
    return tuple(level for level in FACTORS if level in {chosen for chosen, _ in best.values()})


def factor_table(runs):
    """Markdown lines: every factor level's runs against the defaults' by the study's rule (docs/benchmarks.md)."""
    judged = judged_levels(runs)
    if not judged:
        return ["no finished run of the defaults yet"]
    lines = [
        "| level | seeds | final return per seed | mean | effect | seeds above the defaults' mean | helps |",
        "|---|---|---|---|---|---|---|",
    ]
    for level, (f, effect, above, helps) in judged.items():
        cells = " ".join(f"{x:.2f}" for x in f)
        verdict = "-" if level == "default" else ("yes" if helps else "no" if len(f) == 3 else "not yet (3 seeds)")
        lines.append(f"| {level} | {len(f)} | {cells} | {f.mean():.2f} | {effect:+.2f} | {above} | {verdict} |")
    df = sum(len(f) - 1 for f, *_ in judged.values())
    if df:  # the seed noise: a level's seeds' standard deviation pooled over the levels, and an effect's standard error
        sd = np.sqrt(sum(((f - f.mean()) ** 2).sum() for f, *_ in judged.values()) / df)
        said = (
            f"{sd:.2f} (over {len(judged)} levels); an effect's standard error, 3 seeds against 3: {sd * np.sqrt(2 / 3):.2f}"
        )
        lines.append(f"\nthe seeds' standard deviation within a level, pooled: {said}")
    picked = ", ".join(chosen_levels(runs)) or "none"
    lines.append(f"\nchosen (the helping level of largest effect per factor): {picked}")
    return lines


def recipe_rule(runs, levels):
    """Markdown lines: the recipe by the study's rule (docs/benchmarks.md): the combination of the chosen levels, unless
    maddpg.py's mean final return with it lies below the best chosen level's alone; then that level."""
    if not levels:
        return ["recipe: the defaults (no level helps)"]
    unjudged = [level for level in levels if len(runs.get(f"maddpg_spread_{level}", {})) < 3]
    if unjudged:
        return [f"recipe: not yet ({', '.join(unjudged)} without its 3 seeds)"]
    single = {level: finals(runs[f"maddpg_spread_{level}"]).mean() for level in levels}
    best = max(single, key=single.get)
    name = "maddpg_spread_" + (levels[0] if len(levels) == 1 else "combination")  # one level: its runs are the combination's
    if len(runs.get(name, {})) < 3:
        return [f"recipe: not yet (the combination {', '.join(levels)} needs maddpg.py's 3 seeds)"]
    together = finals(runs[name]).mean()
    lines = [f"combination {', '.join(levels)}: maddpg.py's mean final return {together:.2f}; the best level alone"]
    lines[0] += f" ({best}) {single[best]:.2f}"
    picked = levels if together >= single[best] else (best,)
    return lines + [f"recipe: {' '.join(shlex.join(FACTORS[level]) for level in picked)} ({', '.join(picked)})"]


def cost_check(args, cost):
    """(the recipe's wall time over the defaults' in step 6's cost check, None while it is not finished; a line on it)."""
    records = {}
    for job in cost:
        why = unfinished(args.out, job)
        if why is not None:
            return None, f"cost check: {job.name} not finished ({why})"
        records[job.name.removeprefix("cost_")] = read_record(job_path(args.out, job, "json"))
    walls = {arm: r["wall_time_s"] for arm, r in records.items()}
    steps = cost[0].command[cost[0].command.index("--total-timesteps") + 1]
    said = f"cost check (maddpg.py, seed 1, {steps} steps, default environment): defaults {walls['defaults']:.0f} s, "
    said += f"recipe {walls['recipe']:.0f} s"
    starts = [r.get("start_time") for r in records.values()]
    if None in starts or abs(starts[0] - starts[1]) > TOGETHER_S:  # one ran alone, or beside something else
        apart = "start times unrecorded" if None in starts else f"started {abs(starts[0] - starts[1]):.0f} s apart"
        return None, f"{said}: not side by side ({apart}); remove both records (logs/cost_*__1.json) and rerun"
    ratio = walls["recipe"] / walls["defaults"]
    return ratio, f"{said}, ratio {ratio:.2f} (limit {COST_LIMIT}; started together)"


def flocking_table(runs):
    """Markdown lines: step 6's rule (docs/benchmarks.md) per script, environment and score, and its verdict."""
    lines = [
        "| script | environment | score | defaults per seed | mean | recipe per seed | mean | difference | recipe seeds "
        "below the defaults' mean | worse |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    worse, missing = [], []
    for script in ("maddpg", "matd3"):
        for env in FLOCKING_ENVS:
            arms = {arm: runs.get(f"{script}_{env}_{arm}", {}) for arm in ("defaults", "recipe")}
            if min(len(seeds) for seeds in arms.values()) < 3 or set(arms["defaults"]) != set(arms["recipe"]):
                missing.append(f"{script} {env}")
                continue
            for score in ("final_success", "auc_success"):
                d, r = finals(arms["defaults"], score), finals(arms["recipe"], score)
                if np.isnan(d).any() or np.isnan(r).any():  # a log without a success rate: no verdict from it
                    missing.append(f"{script} {env} {score} (no success rate)")
                    continue
                below = int((r < d.mean()).sum())
                bad = r.mean() < d.mean() - WORSE and below >= 2
                worse += [f"{script} {env} {score}"] if bad else []
                cells = [" ".join(f"{x:.3f}" for x in d), f"{d.mean():.3f}", " ".join(f"{x:.3f}" for x in r)]
                cells += [f"{r.mean():.3f}", f"{r.mean() - d.mean():+.3f}", str(below), "yes" if bad else "no"]
                lines.append(f"| {script}.py | {env} | {score.replace('_', ' ')} | {' | '.join(cells)} |")
    if missing:
        return lines + [f"\nverdict: not yet (3 seeds of both arms with success rates needed: {', '.join(missing)})"]
    said = f"worse on {', '.join(worse)}: the defaults stay" if worse else "worse on none: the recipe becomes the defaults"
    return lines + [f"\nverdict: {said}"]


def plot_flocking(args):
    """Print step 6's cost check, its table by the rule and its curves."""
    from plot import check_commits

    cost, flocking_runs = flocking_jobs(args)
    ratio, line = cost_check(args, cost)
    print(f"## Step 6: spread's recipe ({shlex.join(RECIPE['spread'] or ())}) on the flocking environment\n\n{line}")
    if ratio is not None and ratio > COST_LIMIT:
        print(
            f"\nverdict: the recipe costs more than {COST_LIMIT}x the defaults: it stays a per-task recipe, and the "
            f"{len(flocking_runs)} flocking runs are not made (the defaults stay)"
        )
        return
    runs, commits, scripts, notes = finished(args)
    if notes:
        print(f"\nleft out: {', '.join(notes)}")
    if runs:
        note = check_commits(commits, args.allow_mixed_commits, scripts, prog="mpe_benchmark.py")
        print("\n" + "\n".join(flocking_table(runs)) + f"\n\n{note}")
        for env in FLOCKING_ENVS:
            env_runs = {name: seeds for name, seeds in runs.items() if f"_{env}_" in name}
            if env_runs:
                path = os.path.join(args.figures_dir, f"benchmark_flocking_{env}.png")
                draw(env_runs, path, f"flocking {env}: the recipe against the defaults", column=2)


def goal_lines(task_runs, task, refs, reps):
    """Markdown lines: how far each of our scripts is from step 4's goal on task (docs/benchmarks.md): against the best
    peer (highest mean final return), met when the 95% CI of P(ours > peer) does not lie below 1/2, "better" when it
    lies above, not judged with fewer than MIN_SEEDS runs a side; on spread also clearly above the nearest-landmark
    policy (the 95% CI of our IQM above it) and the gap of our IQM to the assignment policy."""
    from plot import MIN_SEEDS, interval_estimates, iqm_and_mean, probability_of_improvement

    peers = {p: finals(task_runs[f"{p}_{task}"]) for p in PEERS if f"{p}_{task}" in task_runs}
    best = max(peers, key=lambda p: peers[p].mean()) if peers else None
    lines = []
    for name in (n for n in ("maddpg", "matd3") if f"{n}_{task}" in task_runs):
        ours = finals(task_runs[f"{name}_{task}"])
        said = []
        if best is not None and min(len(ours), len(peers[best])) < MIN_SEEDS:
            few = f"{len(ours)} and {len(peers[best])} seeds, {MIN_SEEDS} a side needed"
            said.append(f"against the best peer so far ({best}): not judged ({few})")
        elif best is not None:
            _, low, high = probability_of_improvement(ours, peers[best], reps)
            met = "better: met" if low > 0.5 else "met" if high >= 0.5 else "NOT met"
            said.append(f"against the best peer ({best}) P [{low:.2f}, {high:.2f}]: {met}")
        if task == "spread" and {"nearest landmark", "assignment"} <= set(refs):
            points, cis = interval_estimates({name: ours[:, None]}, iqm_and_mean, reps)
            iqm, low = points[name][0], cis[name][0][0]
            above = "clearly above" if low > refs["nearest landmark"] else "NOT clearly above"
            said.append(f"IQM {iqm:.2f} [CI low {low:.2f}] {above} the nearest landmark ({refs['nearest landmark']:.2f})")
            said.append(f"{refs['assignment'] - iqm:.2f} below the assignment policy ({refs['assignment']:.2f})")
        lines.append(f"- {name}: " + "; ".join(said or ["no peer or reference to judge it against yet"]))
    return lines


PEER_TIME = re.compile(r"^peer_training_s=(\d+)", re.MULTILINE)


def minutes(args, name, seed):
    """A finished run's minutes: its record's wall time, or for a peer run the training time over all its attempts
    that peer_lizhi.py prints (the record holds only the last attempt's)."""
    job = Job(name, seed, ())
    with open(job_path(args.out, job, "log"), errors="replace") as f:
        peer = PEER_TIME.search(f.read())
    return int(peer.group(1)) / 60 if peer else read_record(job_path(args.out, job, "json"))["wall_time_s"] / 60


def cost(runs, args):
    """Markdown lines: minutes per run and run-hours per configuration, from the records (a peer's from its log)."""
    lines = ["| configuration | runs | minutes per run, mean (min-max) | run-hours |", "|---|---|---|---|"]
    total = 0.0
    for job_name in runs:
        walls = [minutes(args, job_name, seed) for seed in runs[job_name]]
        total += sum(walls) / 60
        lines.append(
            f"| {job_name} | {len(walls)} | {np.mean(walls):.1f} ({min(walls):.1f}-{max(walls):.1f}) | {sum(walls) / 60:.2f} |"
        )
    lines.append(f"\n{sum(len(s) for s in runs.values())} finished runs, {total:.2f} run-hours")
    return lines


def plot(args):
    """Print the tables of the finished runs and draw the figures."""
    from plot import check_commits, probability_of_improvement, verdict

    if not args.tuning and not args.flocking and args.configs is None:  # every finished run: ours, the peers, the variants
        args.configs = ("maddpg", "matd3", *PEERS, *VARIANTS)
    if args.tuning and args.configs is None:  # every finished run of the study, the combination's and passive ones too
        args.configs = (*FACTORS, *(("combination",) if COMBINATION else ()))
        args.configs += () if RECIPE["spread"] is None else ("mh_passive",)
    runs, commits, scripts, notes = finished(args)
    if notes:
        print(f"left out: {', '.join(notes)}\n")
    if not runs:
        raise SystemExit(f"mpe_benchmark.py: error: no finished run under {args.out}/logs")
    note = check_commits(commits, args.allow_mixed_commits, scripts, prog="mpe_benchmark.py")
    if args.tuning:
        print("## The factor study: maddpg.py on spread, seeds 1-3, final return (256 episodes)\n")
        print("\n".join(factor_table(runs)))
        chosen = chosen_levels(runs)
        if COMBINATION is not None and set(COMBINATION) != set(chosen):
            said = f"{', '.join(COMBINATION) or 'empty'}) is not the chosen levels ({', '.join(chosen) or 'none'}"
            print(f"\nCOMBINATION ({said}): mend one")
        if COMBINATION is not None:
            print("\n" + "\n".join(recipe_rule(runs, COMBINATION)))
        panels = {}  # one per factor (the defaults and its levels), the combination beside the defaults, the passive
        # runs beside the combination's maddpg.py (the recipe without the mu_i heads); a panel's first curve is its reference
        for level in (level for level in FACTORS if level != "default"):
            panels.setdefault(level.rsplit("_", 1)[0], ["maddpg_spread_default"]).append(f"maddpg_spread_{level}")
        panels["combination"] = ["maddpg_spread_default", "maddpg_spread_combination", "matd3_spread_combination"]
        panels["mh_passive"] = ["maddpg_spread_combination", "mh_maddpg_spread_passive"]
        panels = {k: v for k, v in panels.items() if any(n in runs for n in v[1:])}
        path = os.path.join(args.figures_dir, "benchmark_tuning.png")
        draw(runs, path, "maddpg.py on spread: one factor at a time, against the defaults", panels=panels)
    refs = references(args)
    for task in [] if args.tuning else args.tasks:
        task_runs = {name: seeds for name, seeds in runs.items() if name.endswith(f"_{task}")}
        if not task_runs:
            continue
        print(f"## {task}: final return (256 episodes after the last update)\n")
        print("| configuration | seeds | mean +- std | IQM [95% CI] | last 5 evaluations, mean | over training, mean |")
        print("|---|---|---|---|---|---|\n" + "\n".join(final_rows(task_runs, args.reps)))
        for policy, value in refs.get(task, {}).items():
            print(f"| reference: {policy} | {len(args.seeds or range(5))} | {value:.2f} | | | |")
        against = [(n, p) for n in OURS for p in PEERS if f"{n}_{task}" in task_runs and f"{p}_{task}" in task_runs]
        if against:
            print("\n| ours | peer | P(ours > peer) [95% CI] | ours is |\n|---|---|---|---|")
        for name, peer in against:
            a, b = finals(task_runs[f"{name}_{task}"]), finals(task_runs[f"{peer}_{task}"])
            point, low, high = probability_of_improvement(a, b, args.reps)
            said = verdict(low, high, min(len(a), len(b)))
            print(f"| {name} | {peer} | {point:.2f} [{low:.2f}, {high:.2f}] | {said} |")
        pairs = [(x, base) for x, base in COMPARE if f"{x}_{task}" in task_runs and f"{base}_{task}" in task_runs]
        if pairs:
            print("\n| X | Y | P(X > Y), final return [95% CI] | over training [95% CI] | X is (final / over training) |")
            print("|---|---|---|---|---|")
        for x, base in pairs:
            cells, said = [], []
            for score in ("final", "auc"):
                a, b = finals(task_runs[f"{x}_{task}"], score), finals(task_runs[f"{base}_{task}"], score)
                point, low, high = probability_of_improvement(a, b, args.reps)
                cells.append(f"{point:.2f} [{low:.2f}, {high:.2f}]")
                said.append(verdict(low, high, min(len(a), len(b))))
            print(f"| {x} | {base} | {cells[0]} | {cells[1]} | {' / '.join(said)} |")
        goal = goal_lines(task_runs, task, refs.get(task, {}), args.reps)
        if goal:
            print("\nThe goal (step 4):\n" + "\n".join(goal))
        periodic = references(args, "reference_periodic.json").get(task)  # the curves' episodes, else the final's
        lines = [(f"{p} (on these 32 episodes)", v) for p, v in periodic.items()] if periodic else refs.get(task, {}).items()
        main_runs = {name: seeds for name, seeds in task_runs.items() if name.removesuffix(f"_{task}") not in VARIANTS}
        draw(main_runs, os.path.join(args.figures_dir, f"benchmark_{task}.png"), f"mpe2 {task}", lines)
        if len(main_runs) < len(task_runs):  # the variants beside the scripts they change, in a figure of their own
            panels = {title: [f"{n}_{task}" for n in names] for title, names in VARIANT_PANELS.items()}
            panels = {k: v for k, v in panels.items() if any(n in task_runs for n in v[1:])}
            path = os.path.join(args.figures_dir, f"benchmark_{task}_variants.png")
            draw(task_runs, path, f"mpe2 {task}: the variants beside the scripts they change", lines, panels=panels)
        print()
    print(f"\n{note}; {args.reps} bootstrap resamples\n\n## Cost\n")
    print("\n".join(cost(runs, args)))


def main(args):
    check(args)
    args.out = args.out or os.path.join(
        "results", "benchmark_tuning" if args.tuning else "benchmark_flocking" if args.flocking else "benchmark"
    )
    if args.plot:
        return plot_flocking(args) if args.flocking else plot(args)
    jobs = make_jobs(args)
    if args.dry_run:
        print("\n".join(shlex.join(job.command) for job in jobs), flush=True)
        return 0
    from paper import check_commands  # each configuration's flags checked as its script checks them

    check_commands([job for job in jobs if not job.command[1].endswith("peer_lizhi.py")])
    make_logs(args.out, "mpe_benchmark.py")
    if not args.flocking:
        return run_all(jobs, args.out, args.workers, args.start_within_h, args.end_within_h)
    cost, runs = flocking_jobs(args)  # the cost check's two runs side by side (nothing else should run then)
    code = run_all(cost, args.out, min(args.workers, 2), args.start_within_h, args.end_within_h)
    ratio, line = cost_check(args, cost)
    print(line, flush=True)
    if code or ratio is None or ratio > COST_LIMIT:
        print(f"the flocking runs are not made: {'the recipe costs more than the limit' if ratio else 'see above'}")
        return code
    return run_all(runs, args.out, args.workers, args.start_within_h, args.end_within_h)


if __name__ == "__main__":
    sys.exit(main(tyro.cli(Args, description=__doc__.splitlines()[0])))
