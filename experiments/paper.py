"""Run the paper's figures (Qiu et al. 2023, Figs. 2-4) over 5 seeds, resumably, locally or on Slurm, and draw them.

    python experiments/paper.py --dry-run                 # the 60 commands, one per line
    python experiments/paper.py                           # run them here, --workers at a time; rerun to resume
    python experiments/paper.py --slurm                   # or as one Slurm job array (submitit)
    python experiments/paper.py --plot                    # docs/figures/paper_fig2.png ..., the tables, the claims, the cost

The figures are data (FIGURES): 12 distinct configurations (CONFIGS), each run once per seed even where two figures
share it (MADDPG is Fig. 2's baseline and Fig. 3's "no help"). Each run is
`python SCRIPT --seed S --no-cuda --exp-name NAME [its flags] --env-kwargs JSON` in OUT/, JSON by default the
paper-difficulty preset (8 agents, sensing radius 0.6 m; docs/flocking_env.md), logged by run.py's
run_logged to OUT/logs/NAME__S.log (first lines: the command and the git commit) with OMP_NUM_THREADS=1. A run that
ends writes OUT/logs/NAME__S.json (command, exit code, wall time, git commit); one that exited 0 with the same flags
is skipped on a rerun, a failed or interrupted one is redone (its log and TensorBoard folder replaced).
OUT/logs/NAME__S.lock (created atomically, holding the host, its boot id and the process ids and start times of the
runner and the run) keeps two invocations on one folder from running a job twice; a lock whose processes are all gone
on this host (or that was written before its last boot) is stale and taken over, one from another host counts as live
(delete it by hand if that host died). Ctrl-C or SIGTERM stops the runs going (redone next time) and starts no more;
`--plot` reads only finished runs.
"""

import fcntl
import glob
import json
import os
import shlex
import shutil
import signal
import socket
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass

import tyro
from claims import claims_report
from plot import STD_NOTE, check_commits, complete_runs, draw, final_table, improvement_table, load
from run import ROOT, last_line, run_logged

# the environment the matrix runs on, chosen by MADDPG's success alone before any MH run on it (docs/flocking_env.md)
PAPER_DIFFICULTY = '{"n_agents": 8, "sensing_radius": 0.6}'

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
    workers: int = os.cpu_count() or 1
    """runs at a time on this machine (each gets one thread)"""
    start_within_h: float | None = None
    """start runs only during the first this many hours; the runs going then finish, the others wait for a rerun
    (default: no limit)"""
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
    reps: int = 2000
    """--plot: bootstrap resamples behind every confidence interval"""
    allow_mixed_commits: bool = False
    """--plot: draw a figure whose runs' logs record different git commits"""


@dataclass(frozen=True)
class Job:
    """One run: configuration NAME at one seed, its command line and the environment variables it adds."""

    name: str
    seed: int
    command: tuple[str, ...]
    env: tuple[tuple[str, str], ...]


@dataclass(frozen=True)
class Outcome:
    """What run_job did: "done" (ran), "skipped" (finished before), "elsewhere" (another process holds its lock);
    run_local adds "error" (the runner itself failed on the job, last_line says how) and "postponed" (not started:
    --start-within-h had passed)."""

    status: str
    exit_code: int | None = None
    wall_s: float = 0.0
    last_line: str = ""


def check(args):
    """Exit with one line on the first bad argument."""
    unknown = [f for f in args.figures if f not in FIGURES]
    errors = [f"--figures: unknown figure {unknown[0]} (known: {', '.join(FIGURES)})"] if unknown else []
    in_figures = [name for figure in args.figures if figure in FIGURES for name in FIGURES[figure][1]]
    outside = [name for name in args.configs or () if name not in in_figures]
    if outside:
        known = ", ".join(dict.fromkeys(in_figures))
        errors.append(f"--configs: {outside[0]} is not a configuration of --figures (they have: {known})")
    if not args.figures or not args.seeds or len(set(args.seeds)) != len(args.seeds) or args.configs == ():
        errors.append("--figures, --seeds and --configs need at least one value each, and the seeds must differ")
    if args.total_timesteps is not None and args.total_timesteps < 1:
        errors.append(f"--total-timesteps must be positive, got {args.total_timesteps}")
    if args.workers < 1:
        errors.append(f"--workers must be positive, got {args.workers}")
    if args.start_within_h is not None and not args.start_within_h > 0:
        errors.append(f"--start-within-h must be positive, got {args.start_within_h}")
    try:
        if not isinstance(json.loads(args.env_kwargs), dict):
            errors.append(f"--env-kwargs must be a JSON object, got {args.env_kwargs}")
    except json.JSONDecodeError as err:
        errors.append(f"--env-kwargs is not valid JSON ({err.msg}): {args.env_kwargs}")
    if args.plot and (args.dry_run or args.slurm):
        errors.append("--plot runs nothing: it goes without --dry-run and --slurm")
    if args.plot and args.configs is not None:
        errors.append("--configs picks runs to do; --plot draws whole figures (pick them with --figures)")
    if args.slurm and not args.dry_run and shutil.which("sbatch") is None:
        errors.append("--slurm: no sbatch on this machine's PATH")
    if errors:
        raise SystemExit(f"paper.py: error: {errors[0]}")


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
            env = {"OMP_NUM_THREADS": "1"}
            if args.track:
                command += ["--track", "--wandb-project-name", args.wandb_project_name]
                env["WANDB_RUN_GROUP"] = name
                env["WANDB_TAGS"] = ",".join(figure for figure in FIGURES if name in FIGURES[figure][1])
            jobs.append(Job(name, seed, tuple(command), tuple(env.items())))
    return jobs


def job_path(out, job, suffix):
    """OUT/logs/NAME__SEED.SUFFIX: the run's log, record or lock."""
    return os.path.join(out, "logs", f"{job.name}__{job.seed}.{suffix}")


def result_flags(command):
    """The flags of a run's command that shape its result: all but the interpreter, the script's path (the checkout
    may move) and the wandb ones (--track, --wandb-project-name NAME)."""
    flags, rest = [], iter(command[2:])
    for flag in rest:
        if flag == "--wandb-project-name":
            next(rest, None)
        elif flag != "--track":
            flags.append(flag)
    return flags


def finished(out, job):
    """Whether the job's record says it exited 0 with the same result flags (so a run tracked on wandb is finished
    for an invocation without --track, and the other way round)."""
    try:
        with open(job_path(out, job, "json")) as f:
            record = json.load(f)
    except (OSError, ValueError):
        return False
    return record.get("exit_code") == 0 and result_flags(record.get("command", [])) == result_flags(job.command)


def old_run_folders(out, job):
    """The job's TensorBoard folders of earlier tries, OUT/runs/ENV__NAME__SEED__TIME (the scripts' run name)."""
    runs = os.path.join(out, "runs")
    names = os.listdir(runs) if os.path.isdir(runs) else []
    return [os.path.join(runs, n) for n in sorted(names) if n.split("__")[1:3] == [job.name, str(job.seed)]]


def boot_id():
    """This machine's boot id ("-" where /proc has none): a lock written before the last boot is stale whatever its
    process ids, which a new boot hands out again."""
    try:
        with open("/proc/sys/kernel/random/boot_id") as f:
            return f.read().strip()
    except OSError:
        return "-"


def process_start(pid):
    """The process's start time in clock ticks since boot (/proc/PID/stat, field 22), "-" where it cannot be read: a
    process id with another start time is another process (ids are reused)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[19]  # fields 3.. follow the command name's ")"
    except (OSError, IndexError):
        return "-"


def holder(pid):
    """A lock's entry for one process: "PID:START"."""
    return f"{pid}:{process_start(pid)}"


def pid_alive(pid, start):
    """Whether process pid is the one that started at start (by its start time; by os.kill where that is unknown)."""
    if start != "-":
        return process_start(pid) == start
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        pass
    return True


LOCK_GRACE_S = 60  # a lock still empty or unreadable this long after it was made: its maker died writing it
LOCK_FORMAT = "v2"  # "v2 HOST BOOT_ID PID:START [PID:START]"; before it (until 2026-12-15): "HOST PID [PID]"


def holder_alive(text, age_s):
    """Whether the lock text names a live process; one on another host cannot be checked: live. age_s: seconds since
    the lock file was written. A lock of the older format "HOST PID [PID]" is judged by its process ids alone."""
    try:
        words = text.split()
        if words and words[0] == LOCK_FORMAT:
            host, boot, *holders = words[1:]
            holders = [(int(pid), start) for pid, start in (h.split(":") for h in holders)]
        else:
            host, *pids = words
            boot, holders = boot_id(), [(int(pid), "-") for pid in pids]
        if not holders:
            raise ValueError("no process in the lock")
    except ValueError:  # empty or half written: live while its maker may still be writing it
        return age_s < LOCK_GRACE_S
    if host != socket.gethostname():
        return True
    if boot != boot_id():  # written before this machine's last boot: none of its processes is running
        return False
    return any(pid_alive(pid, start) for pid, start in holders)


def acquire(lock):
    """Create the lock file atomically with this host, boot and process; False when a live process holds it."""
    while True:
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            with open(os.path.join(os.path.dirname(lock), ".lock-breaking"), "a") as mutex:
                fcntl.flock(mutex, fcntl.LOCK_EX)  # one breaker at a time, so none deletes a lock just taken afresh
                try:
                    with open(lock) as f:
                        text = f.read()
                    age_s = time.time() - os.path.getmtime(lock)
                except FileNotFoundError:
                    continue
                if holder_alive(text, age_s):
                    return False
                os.remove(lock)  # stale: its processes are gone
            continue
        with os.fdopen(fd, "w") as f:
            f.write(f"{LOCK_FORMAT} {socket.gethostname()} {boot_id()} {holder(os.getpid())}")
        return True


class RunsGoing:
    """The process ids of the runs this process has going (pids, guarded by lock), which run_local stops when it is
    interrupted, and stop: set then, so that no run starts after it and one starting now is stopped. Pickled fresh (a
    Slurm task gets its own, empty)."""

    def __init__(self):
        self.pids, self.lock, self.stop = set(), threading.Lock(), threading.Event()

    def __reduce__(self):
        return RunsGoing, ()


RUNS = RunsGoing()


def run_job(job, out):
    """Run one job under its lock unless it is finished; write its record when it ends. Returns its Outcome."""
    lock = job_path(out, job, "lock")
    if not acquire(lock):
        return Outcome("elsewhere")
    try:
        if finished(out, job):
            return Outcome("skipped")
        if RUNS.stop.is_set():
            return Outcome("postponed")
        log = job_path(out, job, "log")
        if os.path.exists(job_path(out, job, "json")):  # an old record (other flags, or failed) must not outlive its log
            os.remove(job_path(out, job, "json"))
        for folder in old_run_folders(out, job):  # nor the TensorBoard folder of an interrupted or failed try
            shutil.rmtree(folder)
        started = []

        def add_pid(pid):  # the run outlives a runner killed hard; its lock must too
            with RUNS.lock:
                started.append(pid)
                RUNS.pids.add(pid)
                if RUNS.stop.is_set():  # interrupted while this run was starting: stop it too
                    os.kill(pid, signal.SIGTERM)
            with open(lock, "a") as f:
                f.write(f" {holder(pid)}")

        try:
            code, wall, commit = run_logged(list(job.command), log, out, {**os.environ, **dict(job.env)}, add_pid)
        finally:
            with RUNS.lock:
                RUNS.pids.difference_update(started)
        record = {"command": list(job.command), "exit_code": code, "wall_time_s": round(wall, 1), "git_commit": commit}
        with open(job_path(out, job, "json.tmp"), "w") as f:
            json.dump(record, f, indent=1)
        os.replace(job_path(out, job, "json.tmp"), job_path(out, job, "json"))
        return Outcome("done", code, wall, last_line(log) if code != 0 else "")
    finally:
        os.remove(lock)


class Progress:
    """The line "done D / running R / left L (failed F, ...), ETA": redrawn in place on a terminal; elsewhere printed
    under the report of each run that ends. Reports of finished runs go above it. The ETA sums, over the runs not
    ended yet, the mean wall time of the finished runs of their configuration (from every record in OUT/logs, earlier
    invocations' included; the mean over all configurations for one not run yet), divided by the workers, and is at
    least the longest of those runs."""

    KINDS = ("failed", "interrupted", "error", "skipped", "elsewhere", "postponed")

    def __init__(self, jobs, workers, out):
        self.total, self.workers, self.stream = len(jobs), workers, sys.stdout
        self.counts = dict.fromkeys(("done", "running", *self.KINDS), 0)
        self.left = {(job.name, job.seed) for job in jobs if not finished(out, job)}  # not ended, not finished before
        self.walls = {}  # configuration NAME: {seed: wall time of its run that exited 0}
        for path in glob.glob(os.path.join(out, "logs", "*__*.json")):
            try:
                with open(path) as f:
                    record = json.load(f)
            except (OSError, ValueError):
                continue
            if record.get("exit_code") == 0 and "wall_time_s" in record:
                name, seed = os.path.basename(path)[: -len(".json")].rsplit("__", 1)
                self.walls.setdefault(name, {})[seed] = record["wall_time_s"]
        self.lock = threading.Lock()
        self.tty = self.stream.isatty()

    def eta(self):
        every = [wall for walls in self.walls.values() for wall in walls.values()]
        if not every:
            return "?"
        mean = sum(every) / len(every)
        left = [sum(self.walls[n].values()) / len(self.walls[n]) if n in self.walls else mean for n, _ in self.left]
        seconds = max(sum(left) / self.workers, max(left, default=0))
        return f"{int(seconds // 3600)}h{int(seconds % 3600 // 60):02d}m" if seconds >= 60 else f"{seconds:.0f}s"

    def line(self):
        c = self.counts
        left = self.total - sum(c.values())
        extra = ", ".join(f"{c[k]} {k}" for k in self.KINDS if c[k])
        extra = f" ({extra})" if extra else ""
        return f"done {c['done'] + c['skipped']} / running {c['running']} / left {left}{extra}, ETA {self.eta()}"

    def show(self, message=None, final=False):
        with self.lock:
            if self.tty:
                self.stream.write("\r\033[K" + (message + "\n" if message else "") + self.line() + ("\n" if final else ""))
            elif message or final:
                self.stream.write((message + "\n" if message else "") + self.line() + "\n")
            self.stream.flush()

    def start(self):
        with self.lock:
            self.counts["running"] += 1
        self.show()

    def end(self, job, outcome, log):
        kind = outcome.status
        if kind == "done" and outcome.exit_code != 0:
            kind = "interrupted" if outcome.exit_code < 0 else "failed"  # a signal ended it, or it failed by itself
        with self.lock:
            self.counts["running"] -= 1
            self.counts[kind] += 1
            self.left.discard((job.name, job.seed))
            if kind == "done":
                self.walls.setdefault(job.name, {})[str(job.seed)] = outcome.wall_s  # a redone run replaces its record
        message = None
        if outcome.status == "done":
            message = f"{job.name} seed {job.seed}: exit {outcome.exit_code} after {outcome.wall_s:.0f} s -> {log}"
            if kind == "failed":  # say why, and let the other runs go on
                message += f"\n    FAILED, its log ends: {outcome.last_line}"
            elif kind == "interrupted":
                message += f"\n    INTERRUPTED by signal {-outcome.exit_code}: redone on the next invocation"
        elif kind == "error":
            message = f"{job.name} seed {job.seed}: ERROR in paper.py itself: {outcome.last_line}"
        self.show(message)


def run_local(jobs, out, workers, start_within_h=None):
    """Run the jobs here, workers at a time, with a live progress line; none starts later than start_within_h hours
    from now (the runs going then finish). Ctrl-C or SIGTERM stops the runs going (they
    are redone on the next invocation) and starts no more. The exit code is 0 when no run failed, was interrupted or
    hit an error of the runner (runs held by another invocation are its business), 1 otherwise, 130 when interrupted."""
    progress = Progress(jobs, workers, out)

    last_start = None if start_within_h is None else time.time() + 3600 * start_within_h

    def work(job):
        progress.start()
        try:
            if not (RUNS.stop.is_set() or (last_start is not None and time.time() > last_start)):
                outcome = run_job(job, out)
            else:  # interrupted, or --start-within-h has passed
                outcome = Outcome("skipped" if finished(out, job) else "postponed")
        except Exception as err:  # a bad lock, a full disk: say so, count it, go on with the others
            outcome = Outcome("error", last_line=f"{type(err).__name__}: {err}")
        progress.end(job, outcome, job_path(out, job, "log"))
        return outcome

    def stop(signum, frame):
        raise KeyboardInterrupt

    RUNS.stop.clear()
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, stop) if main_thread else None
    pool, broken = ThreadPoolExecutor(workers), 0
    try:
        pending = {pool.submit(work, job) for job in jobs}
        while pending:
            done, pending = wait(pending, timeout=30, return_when=FIRST_COMPLETED)
            for future in done:
                if future.exception() is not None:  # outside work()'s own try (the progress line): say so
                    broken += 1
                    print(f"ERROR in paper.py itself: {type(future.exception()).__name__}: {future.exception()}")
            if progress.tty:
                progress.show()  # the ETA moves on even when nothing finishes
    except KeyboardInterrupt:
        with RUNS.lock:
            RUNS.stop.set()  # no run starts from now on, and one starting now is stopped as its process appears
            for pid in RUNS.pids:
                try:
                    os.kill(pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        pool.shutdown(wait=True, cancel_futures=True)  # none starts; the runs going write their records (exit < 0)
        progress.show(final=True)
        print(f"interrupted: rerun the same command to resume; runs under {out} that did not finish are redone")
        return 130
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
    progress.show(final=True)
    if progress.counts["postponed"]:
        print(f"{progress.counts['postponed']} runs not started: --start-within-h {start_within_h} had passed; rerun to go on")
    if progress.counts["elsewhere"]:
        print(f"{progress.counts['elsewhere']} runs were held by another invocation on {out}; rerun when it is done")
    return 1 if broken or any(progress.counts[k] for k in ("failed", "interrupted", "error")) else 0


def submit_slurm(jobs, out, args, cluster="slurm"):
    """Submit the jobs not finished yet as one job array, a task per run with its own log folder OUT/slurm/JOBID_TASK;
    each task runs run_job, so locks and records work as they do here. cluster="debug" or "local" tries it here."""
    import cloudpickle
    import submitit

    out = os.path.abspath(out)  # the tasks may start elsewhere
    jobs = [job for job in jobs if not finished(out, job)]
    if not jobs:
        print(f"every run under {out} is finished")
        return []
    executor = submitit.AutoExecutor(folder=os.path.join(out, "slurm", "%j"), cluster=cluster)
    executor.update_parameters(name="mh-marl-paper", timeout_min=args.slurm_timeout_min, cpus_per_task=1)
    if args.slurm_partition is not None:
        executor.update_parameters(slurm_partition=args.slurm_partition)
    for module in {sys.modules[run_logged.__module__], sys.modules[__name__]} - {sys.modules["__main__"]}:
        cloudpickle.register_pickle_by_value(module)  # the tasks need not import experiments/ (__main__ goes by value)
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
    runs were going, the union of their intervals (each from its TensorBoard folder's start stamp, the scripts' run
    name ENV__NAME__SEED__TIME, to that plus its recorded wall time). Markdown lines."""
    walls, intervals, unstamped = {}, [], 0
    for job in make_jobs(args):
        if finished(args.out, job):
            with open(job_path(args.out, job, "json")) as f:
                wall = json.load(f)["wall_time_s"]
            walls.setdefault(job.name, []).append(wall)
            folders = old_run_folders(args.out, job)
            try:
                start = int(folders[-1].rsplit("__", 1)[1])
                intervals.append((start, start + wall))
            except (IndexError, ValueError):
                unstamped += 1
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
            + (f" ({unstamped} run{'s' * (unstamped > 1)} without a TensorBoard folder left out)" if unstamped else "")
        )
    return lines


def plot_figures(args):
    """Draw FIGURES_DIR/paper_FIG.png for every figure from the logs in OUT and print its two tables, then the paper's
    claims about the figures with their verdicts (claims.py), then what the runs cost (cost_table)."""
    runs, commits, scripts = load([args.out])
    # only the runs of this matrix (--seeds, --env-kwargs, --total-timesteps) that finished: one in progress,
    # interrupted or failed would cut its configuration's curves and final scores to its length
    done = {(job.name, job.seed) for job in make_jobs(args) if finished(args.out, job)}
    left_out = [f"{name} seed {seed}" for name in runs for seed in sorted(runs[name]) if (name, seed) not in done]
    runs = {name: {seed: r for seed, r in seeds.items() if (name, seed) in done} for name, seeds in runs.items()}
    runs = {name: seeds for name, seeds in runs.items() if seeds}
    if left_out:
        why = "not a finished run of this matrix (in progress, interrupted, failed, or other flags)"
        print(f"left out, {why}: {', '.join(left_out)}\n")
    runs, misaligned = complete_runs(runs)  # a finished run whose log lost an evaluation line
    if misaligned:
        print("\n".join(misaligned) + "\n")
    commits = {name: {seed: commits[name][seed] for seed in seeds} for name, seeds in runs.items()}
    # the claims read every figure's runs, drawn or not: one code behind all of them (each figure's note follows)
    check_commits(commits, args.allow_mixed_commits, scripts, prog="paper.py")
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
        print("\n".join(final_table(fig_runs, args.last, args.reps)))
        if len(fig_runs) > 1:
            print("\n" + "\n".join(improvement_table(fig_runs, next(iter(labels)), args.last, args.reps)))
        print(f"\nfinal = mean of each run's last {args.last} evaluations; {STD_NOTE}; {note}; figure: {path}")
        if missing:
            print(f"missing: {', '.join(missing)}")
        print()
    print("## The paper's claims, judged by the rules of docs/results.md\n")
    labels = {figure: FIGURES[figure][1] for figure in args.figures}
    print("\n".join(claims_report(runs, args.figures, args.last, args.reps, labels)))
    print("\n## What the finished runs cost\n")
    print("\n".join(cost_table(args)))


def main(args):
    check(args)
    if args.plot:
        return plot_figures(args)
    jobs = make_jobs(args)
    if args.dry_run:
        print("\n".join(shlex.join(job.command) for job in jobs))
        return 0
    os.makedirs(os.path.join(args.out, "logs"), exist_ok=True)
    if args.slurm:
        submit_slurm(jobs, args.out, args)
        return 0
    return run_local(jobs, args.out, args.workers, args.start_within_h)


if __name__ == "__main__":
    sys.exit(main(tyro.cli(Args, description=__doc__.splitlines()[0])))
