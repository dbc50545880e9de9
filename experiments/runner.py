"""The runner of experiments/paper.py and experiments/run.py: jobs a few at a time, resumable, none ever run twice.

A job NAME at seed S runs its command in OUT, its output in OUT/logs/NAME__S.log (first lines: the command, the git
commit); when it ends, OUT/logs/NAME__S.json records its command, exit code, wall time, commit and start time. It is
finished when that record is whole (a dict of those types), says exit 0 for the same script and flags (wandb's aside)
and the log is there; any other job is (re)done, its old record and TensorBoard folders removed first. A job runs under
fcntl.flock on OUT/logs/NAME__S.lock, taken by the runner and inherited by the run's process, so the kernel frees it
when both have ended, however they ended: two invocations on one folder, or Slurm tasks beside them on a file system
whose flock works across hosts (NFSv4, Lustre mounted with -o flock), never run a job twice. The lock file stays; only
its lock counts. SIGINT or SIGTERM stops the runs going (their records say so: redone next time), starts no more, and
is ignored from then on; the exit code is then 130.
"""

import fcntl
import glob
import json
import math
import os
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import Counter, namedtuple
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# status: "done" (it ran, exit_code says how it ended), "skipped" (finished before), "elsewhere" (another process holds
# its lock), "postponed" (not started: stopped, or past the start window), "outlasting" (not started: it would not end
# inside the end window), "error" (the runner failed on it, last_line says how, as it says what the log of a failed run
# ends with)
Outcome = namedtuple("Outcome", "status exit_code wall_s last_line", defaults=(None, 0.0, ""))


# glibc's malloc, each run's unless the user's environment or the job sets its own: keep the big blocks an update frees
# (above the default mmap threshold, they are unmapped and faulted in again every update: 2,200-4,300 minor page faults
# an update at 8 agents). Measured end to end (8 agents, sensing radius 0.6, 8000 steps, one thread, a loaded 2-core
# machine, process CPU time user+sys, mean of 2 interleaved runs): seac_maddpg.py 66.5 -> 56.6 s (1.17x), mh_maddpg.py
# 51.1 -> 48.8 s (1.05x), maddpg.py 27.6 -> 26.2 s (1.05x); MH's and SEAC's system time 3-8 s -> 0.5 s; the same evaluations.
MALLOC_ENV = {"MALLOC_MMAP_THRESHOLD_": "4000000000", "MALLOC_TRIM_THRESHOLD_": "4000000000", "MALLOC_TOP_PAD_": "268435456"}


@dataclass(frozen=True)
class Job:
    """One run: NAME at one seed, its command line and the environment variables it adds."""

    name: str
    seed: int
    command: tuple[str, ...]
    env: tuple[tuple[str, str], ...] = ()


class Stop(threading.Event):
    """Set by a signal: no job starts after it, and run_all sends SIGTERM to the runs going (procs)."""

    def __init__(self):
        super().__init__()
        self.procs = set()


def job_path(out, job, suffix):
    """OUT/logs/NAME__SEED.SUFFIX: the job's log, record or lock."""
    return os.path.join(out, "logs", f"{job.name}__{job.seed}.{suffix}")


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


def last_line(log_path):
    """What a log says last (said_last of its lines)."""
    with open(log_path, errors="replace") as log:
        return said_last(log)


def said_last(lines):
    """The last non-blank of lines or, where it closes a box (tyro's errors), the box's first line; "(empty)"."""
    lines = [line.strip() for line in lines if line.strip()]
    if lines and lines[-1].startswith("╰"):
        lines = lines[: max((k for k, line in enumerate(lines) if line.startswith("╭")), default=len(lines) - 2) + 2]
    return lines[-1].strip("│ ") if lines else "(empty)"


def read_record(path):
    """The record at path; None when it is missing or damaged (not JSON, not a dict, a field missing or mistyped)."""
    try:
        with open(path) as f:
            r = json.load(f)
    except (OSError, ValueError, RecursionError):
        return None
    number = lambda x: type(x) in (int, float) and math.isfinite(x) and x >= 0  # noqa: E731 (a bool is no number here)
    whole = isinstance(r, dict) and type(r.get("exit_code")) is int and isinstance(r.get("command"), list)
    whole = whole and all(isinstance(w, str) for w in r["command"]) and number(r.get("wall_time_s"))
    return r if whole and number(r.get("start_time", 0)) else None


def result_flags(command):
    """What of a command shapes its result: the script's file name (the checkout may move), its flags but wandb's."""
    flags, rest = [os.path.basename(command[1])] if len(command) > 1 else [], iter(command[2:])
    for flag in rest:
        if flag == "--wandb-project-name":
            next(rest, None)
        elif flag != "--track":
            flags.append(flag)
    return flags


NO_RECORD = "no record: going, or killed"


def unfinished(out, job):
    """Why the job is not finished, in a few words; None when it is."""
    record = read_record(job_path(out, job, "json"))
    if record is None:
        return "damaged record" if os.path.exists(job_path(out, job, "json")) else NO_RECORD
    if record["exit_code"] != 0:
        return f"failed or interrupted (exit {record['exit_code']})"
    if result_flags(record["command"]) != result_flags(job.command):
        return "other flags"
    return None if os.path.isfile(job_path(out, job, "log")) else "log missing"


def held_elsewhere(out, job):
    """Whether another invocation holds the job's lock: its run is going there (run_job would skip it)."""
    try:
        fd = os.open(job_path(out, job, "lock"), os.O_WRONLY)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def old_run_folders(out, job):
    """The job's TensorBoard folders, OUT/runs/ENV__NAME__SEED__TIME (the scripts' run name), oldest first."""
    names = sorted(os.listdir(os.path.join(out, "runs"))) if os.path.isdir(os.path.join(out, "runs")) else []
    return [os.path.join(out, "runs", n) for n in names if n.split("__")[1:3] == [job.name, str(job.seed)]]


def make_logs(out, prog):
    """Create OUT/logs, or exit with one line saying why it cannot be."""
    try:
        os.makedirs(os.path.join(out, "logs"), exist_ok=True)
    except OSError as err:
        raise SystemExit(f"{prog}: error: --out {out}: cannot create {os.path.join(out, 'logs')} ({err.strerror})") from None


def run_job(job, out, stop=None):
    """Run the job under its lock unless it is finished; write its record when it ends. Returns its Outcome."""
    os.makedirs(os.path.join(out, "logs"), exist_ok=True)
    stop, fd = stop or Stop(), os.open(job_path(out, job, "lock"), os.O_WRONLY | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return Outcome("elsewhere")
        if unfinished(out, job) is None:
            return Outcome("skipped")
        if stop.is_set():
            return Outcome("postponed")
        if os.path.exists(job_path(out, job, "json")):  # an old record must not outlive the log it is about
            os.remove(job_path(out, job, "json"))
        for folder in old_run_folders(out, job):  # nor an earlier try's TensorBoard folder
            shutil.rmtree(folder)
        log, start, commit = job_path(out, job, "log"), time.time(), git_commit()
        with open(log, "w") as f:
            f.write(f"{shlex.join(job.command)}\n# git commit {commit}\n")
            f.flush()
            env = {**MALLOC_ENV, **os.environ, **dict(job.env), "PYTHONIOENCODING": "utf-8"}  # tyro's boxes, any locale
            process = subprocess.Popen(job.command, cwd=out, stdout=f, stderr=subprocess.STDOUT, env=env, pass_fds=(fd,))
        stop.procs.add(process)
        if stop.is_set():  # stopped while it started
            process.kill()
        code, wall = process.wait(), time.time() - start
        stop.procs.discard(process)
        record = {"command": list(job.command), "exit_code": code, "wall_time_s": round(wall, 1), "git_commit": commit}
        with open(job_path(out, job, "json.tmp"), "w") as f:
            json.dump({**record, "start_time": round(start, 1)}, f, indent=1)
        os.replace(job_path(out, job, "json.tmp"), job_path(out, job, "json"))
        return Outcome("done", code, wall, last_line(log) if code != 0 else "")
    finally:
        os.close(fd)  # the run's process, if it is still going, holds the lock on


def eta(walls, left, workers):
    """The time the jobs left take: each its NAME's mean in walls ({NAME: [s]}; the mean of all for a new NAME), the
    sum shared by the workers, at least the longest of them."""
    every = [wall for name_walls in walls.values() for wall in name_walls]
    if not every:
        return "?"
    times = [sum(walls.get(job.name, every)) / len(walls.get(job.name, every)) for job in left]
    s = max(sum(times) / workers, max(times, default=0))
    return f"{int(s // 3600)}h{int(s % 3600 // 60):02d}m" if s >= 60 else f"{s:.0f}s"


ENDS = {
    "failed": "FAILED, its log ends",
    "interrupted": "INTERRUPTED, redone next time; its log ends",
    "error": "ERROR in the runner",
}


def finished_walls(out):
    """{NAME: the wall times of its runs under OUT that exited 0}, any invocation's."""
    walls = {}
    for path in sorted(glob.glob(os.path.join(out, "logs", "*__*.json"))):
        if (record := read_record(path)) is not None and record["exit_code"] == 0:
            walls.setdefault(os.path.basename(path).rsplit("__", 1)[0], []).append(record["wall_time_s"])
    return walls


def expected_wall(out, name):
    """How long a run of NAME is expected to take here, in seconds: the longest of its runs under OUT that exited 0,
    of every configuration's when NAME has none; 0 when none has finished (no estimate)."""
    walls = finished_walls(out)
    return max(walls.get(name) or [wall for name_walls in walls.values() for wall in name_walls] or [0.0])


def run_all(jobs, out, workers, start_within_h=None, end_within_h=None):
    """Run the jobs not finished here, workers at a time, none after start_within_h hours (the runs going then finish)
    and none that would not end inside end_within_h hours (by expected_wall, looked up as it would start: a job that
    does not fit leaves its worker to the next one, which may); a line per job that ends, with the counts, the jobs left
    and an ETA. Returns the exit code: 130 when a signal stopped it, 1 when a run failed or was interrupted or the
    runner failed on one, else 0."""
    stop, counts = Stop(), Counter()
    deadline = math.inf if start_within_h is None else time.time() + 3600 * start_within_h
    end_by = math.inf if end_within_h is None else time.time() + 3600 * end_within_h

    def on_signal(signum, frame):
        stop.set()  # first: a run started from now on ignores SIGTERM, as this process will, and is killed as it starts
        for s in (signal.SIGINT, signal.SIGTERM):  # a second Ctrl-C (during Python's exit, too) must not break the stop
            signal.signal(s, signal.SIG_IGN)
        for process in list(stop.procs):
            process.terminate()

    main = threading.current_thread() is threading.main_thread()
    # a signal ignored already stays so (a script's background job ignores SIGINT, and so does its runner)
    mine = [s for s in (signal.SIGINT, signal.SIGTERM) if main and signal.getsignal(s) is not signal.SIG_IGN]
    previous = {s: signal.signal(s, on_signal) for s in mine}
    todo = [job for job in jobs if unfinished(out, job) is not None]
    left, walls = list(todo), finished_walls(out)  # walls: for the ETA, this invocation's runs added as they end
    print(f"{len(jobs)} runs: {len(jobs) - len(todo)} finished before, {len(todo)} to do", flush=True)

    def work(job):
        if unfinished(out, job) is None:  # finished by another invocation since: not a run the windows kept out
            return Outcome("skipped")
        if time.time() >= deadline:
            return Outcome("postponed")
        if time.time() + expected_wall(out, job.name) >= end_by:  # no estimate yet: it starts inside the window
            return Outcome("outlasting")
        return run_job(job, out, stop)

    with ThreadPoolExecutor(workers) as pool:
        futures = {pool.submit(work, job): job for job in todo}
        for future in as_completed(futures):
            job = futures[future]
            left.remove(job)
            try:
                outcome = future.result()
            except Exception as err:  # a full disk, say: report it, go on with the others
                outcome = Outcome("error", last_line=f"{type(err).__name__}: {err}")
            kind = outcome.status
            if kind == "done" and outcome.exit_code != 0:
                kind = "interrupted" if outcome.exit_code < 0 or stop.is_set() else "failed"
            elif kind == "done":
                walls.setdefault(job.name, []).append(outcome.wall_s)
            counts[kind] += 1
            if kind in ("postponed", "outlasting"):
                continue
            what = f"exit {outcome.exit_code} after {outcome.wall_s:.0f} s -> {job_path(out, job, 'log')}"
            what = {"elsewhere": "held by another invocation", "skipped": "finished by another one", "error": "not run"}.get(
                kind, what
            )
            more = ", ".join(f"{n} {k}" for k, n in counts.items() if k not in ("done", "postponed", "outlasting"))
            done = f"{len(todo) - len(left)}/{len(todo)} done" + (f" ({more})" if more else "")
            print(f"{job.name} seed {job.seed}: {what}; {done}, {len(left)} left, ETA {eta(walls, left, workers)}")
            if kind in ENDS:
                print(f"    {ENDS[kind]}: {outcome.last_line}")
            sys.stdout.flush()
    for s, handler in previous.items() if not stop.is_set() else ():  # after a stop, signals stay ignored until exit
        signal.signal(s, handler)
    if counts["postponed"] and not stop.is_set():
        print(f"{counts['postponed']} runs not started: the start window (--start-within-h) had passed; rerun to go on")
    if counts["outlasting"] and not stop.is_set():
        print(
            f"{counts['outlasting']} runs not started: they would not have ended inside --end-within-h (a run is expected"
            " to take as long as the longest finished run of its configuration here); rerun to go on"
        )
    if stop.is_set():
        print(f"interrupted: rerun the same command to resume; the runs under {out} that did not finish are redone")
    return 130 if stop.is_set() else 1 if counts["failed"] + counts["interrupted"] + counts["error"] else 0
