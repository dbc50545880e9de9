"""experiments/runner.py (behind paper.py and run.py) with stand-in runs, tiny Python processes that import nothing
heavy: records and resuming, damaged records, the kernel lock between invocations and after a hard kill, signals,
--start-within-h, the progress line; and run.py's command line."""

import fcntl
import json
import os
import shlex
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pytest
import run
import runner

EXPERIMENTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments")
# tyro's error box, as a script prints it with PYTHONIOENCODING=utf-8 (maddpg.py --no-such-flag)
TYRO_BOX = """\
╭─ Unrecognized options ───────────────────────────╮
│ Unrecognized options: --no-such-flag             │
│ ──────────────────────────────────────────────── │
│ For full helptext, run /work/main/maddpg.py --help │
╰──────────────────────────────────────────────────╯"""
# a stand-in run (cwd is OUT): appends its pid and arguments to OUT/ran/EXP_NAME, sleeps --sleep seconds, prints an
# evaluation line, and fails with tyro's box while the file --fail-if names exists
STAND_IN = textwrap.dedent(
    f"""
    import os, sys, time
    args = sys.argv[1:]
    value = lambda flag, default: args[args.index(flag) + 1] if flag in args else default
    os.makedirs("ran", exist_ok=True)
    with open(os.path.join("ran", value("--exp-name", "x")), "a") as f:
        f.write(f"{{os.getpid()}} {{' '.join(args)}}\\n")
    time.sleep(float(value("--sleep", 0)))
    print("global_step=300, SPS=10, eval_return=-1.00, eval_success_rate=0.50", flush=True)
    if os.path.exists(value("--fail-if", "/nonexistent")):
        sys.exit({TYRO_BOX!r})
    """
)


def stand_in(out):
    path = os.path.join(out, "stand_in.py")
    with open(path, "w") as f:
        f.write(STAND_IN)
    return path


def stand_in_jobs(out, n, sleep=0.0):
    """n runner.Job stand-ins job0, job1, ... at seed 1; job K fails while OUT/fail_K exists."""
    script = stand_in(out)
    command = lambda k: (sys.executable, script, "--exp-name", f"job{k}", "--sleep", str(sleep), "--fail-if", f"fail_{k}")
    return [runner.Job(f"job{k}", 1, command(k)) for k in range(n)]


def ran(out, name):
    """The (pid, arguments) of each time the stand-in NAME ran."""
    path = os.path.join(out, "ran", name)
    return [line.split(" ", 1) for line in open(path).read().splitlines()] if os.path.exists(path) else []


def times_run(out, n):
    return [len(ran(out, f"job{k}")) for k in range(n)]


def lock_held(out, job):
    """Whether a process holds the job's lock (the lock file itself may stay on disk by design)."""
    with open(runner.job_path(out, job, "lock"), "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(f, fcntl.LOCK_UN)
    return False


def start_runner(out, jobs, workers, setup=""):
    """A separate process running runner.run_all on jobs in out, after the statements in setup; output merged. Its
    SIGINT is Python's default even where the tests run as a script's background job (which ignores SIGINT)."""
    plain = [(job.name, job.seed, job.command) for job in jobs]
    code = f"import signal, sys, time; sys.path.insert(0, {EXPERIMENTS!r}); import runner\n{setup}\n"
    code += "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
    code += f"sys.exit(runner.run_all([runner.Job(*job) for job in {plain!r}], {out!r}, {workers}))"
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def wait_for(condition, timeout=20.0):
    deadline = time.time() + timeout
    while not condition():
        assert time.time() < deadline, "timed out"
        time.sleep(0.01)


def test_a_run_writes_its_log_and_record_and_is_then_finished(tmp_path):
    out = str(tmp_path)
    (job,) = stand_in_jobs(out, 1)
    before = time.time()
    outcome = runner.run_job(job, out)
    assert outcome.status == "done" and outcome.exit_code == 0 and 0 < outcome.wall_s < 5
    log = (tmp_path / "logs" / "job0__1.log").read_text().splitlines()
    assert log[0] == shlex.join(job.command) and log[1] == f"# git commit {runner.git_commit()}"
    record = json.loads((tmp_path / "logs" / "job0__1.json").read_text())
    assert record["command"] == list(job.command) and record["exit_code"] == 0 and record["git_commit"] in log[1]
    # start_time is rounded to 0.1 s, so it may lie up to 0.05 s after the moment it records
    assert before - 1 <= record["start_time"] <= time.time() + 0.05 and 0 <= record["wall_time_s"] < 5
    assert runner.unfinished(out, job) is None and runner.run_job(job, out).status == "skipped"
    assert times_run(out, 1) == [1] and not lock_held(out, job)


@pytest.mark.parametrize(
    "record, log, why",
    [
        ("[]", True, "damaged record"),  # valid JSON, not a dict
        ('{"exit_code": 0, "command": 5, "wall_time_s": 1}', True, "damaged record"),
        ('{"exit_code": "0", "command": [], "wall_time_s": 1}', True, "damaged record"),
        ('{"exit_code": true, "command": [], "wall_time_s": 1}', True, "damaged record"),
        ('{"exit_code": 0.0, "command": [], "wall_time_s": 1}', True, "damaged record"),
        ('{"exit_code": 0, "command": [1], "wall_time_s": 1}', True, "damaged record"),
        ('{"exit_code": 0, "command": [], "wall_time_s": NaN}', True, "damaged record"),
        ('{"exit_code": 0, "command": [], "wall_time_s": 1, "start_time": "today"}', True, "damaged record"),
        ('{"exit_code": 0, "comm', True, "damaged record"),
        ("[" * 100_000, True, "damaged record"),  # nested too deep for the parser
        (None, True, runner.NO_RECORD),
        ("EXIT 1", True, "failed or interrupted (exit 1)"),
        ("EXIT -15", True, "failed or interrupted (exit -15)"),
        ("OTHER FLAGS", True, "other flags"),
        ("EXIT 0", False, "log missing"),  # a finished run whose log was deleted is not finished
    ],
)
def test_a_damaged_record_or_a_lost_log_means_not_finished_and_the_run_is_redone(record, log, why, tmp_path, capsys):
    out = str(tmp_path)
    (job,) = stand_in_jobs(out, 1)
    os.makedirs(tmp_path / "logs")
    whole = {"command": list(job.command), "exit_code": 0, "wall_time_s": 1.0}
    text = {
        "EXIT 0": json.dumps(whole),
        "EXIT 1": json.dumps({**whole, "exit_code": 1}),
        "EXIT -15": json.dumps({**whole, "exit_code": -15}),
        "OTHER FLAGS": json.dumps({**whole, "command": [*job.command, "--total-timesteps", "9"]}),
    }.get(record, record)
    if text is not None:
        (tmp_path / "logs" / "job0__1.json").write_text(text)
    if log:
        (tmp_path / "logs" / "job0__1.log").write_text("an earlier try\n")
    assert runner.unfinished(out, job) == why
    assert runner.run_all([job], out, 1) == 0 and times_run(out, 1) == [1]
    assert runner.unfinished(out, job) is None and "1 runs: 0 finished before, 1 to do" in capsys.readouterr().out


def test_what_counts_as_the_same_run_ignores_wandb_and_where_the_checkout_is(tmp_path):
    out = str(tmp_path)
    os.makedirs(tmp_path / "logs")
    (tmp_path / "logs" / "a__1.log").write_text("log\n")
    job = lambda *command: runner.Job("a", 1, ("python", *command))
    record = {"command": ["/old/python", "/old/checkout/maddpg.py", "--seed", "1", "--track"], "exit_code": 0}
    (tmp_path / "logs" / "a__1.json").write_text(json.dumps({**record, "wall_time_s": 1, "start_time": 5}))
    assert runner.unfinished(out, job("/new/maddpg.py", "--seed", "1")) is None
    assert runner.unfinished(out, job("maddpg.py", "--seed", "1", "--track", "--wandb-project-name", "p")) is None
    assert runner.unfinished(out, job("matd3.py", "--seed", "1")) == "other flags"  # another script
    assert runner.unfinished(out, job("maddpg.py", "--seed", "2")) == "other flags"


def test_a_failed_run_is_reported_by_its_error_the_others_go_on_and_a_rerun_redoes_it_alone(tmp_path, capsys):
    out = str(tmp_path)
    jobs = stand_in_jobs(out, 3)
    (tmp_path / "fail_1").touch()
    assert runner.run_all(jobs, out, 2) == 1
    printed = capsys.readouterr().out
    assert "job1 seed 1: exit 1 after 0 s -> " in printed  # not the box's bottom border:
    assert "    FAILED, its log ends: Unrecognized options: --no-such-flag\n" in printed
    assert "3/3 done (1 failed), 0 left, ETA 0s" in printed
    (tmp_path / "fail_1").unlink()
    assert runner.run_all(jobs, out, 2) == 0 and times_run(out, 3) == [1, 2, 1]
    printed = capsys.readouterr().out
    assert printed.startswith("3 runs: 2 finished before, 1 to do\njob1 seed 1: exit 0 after 0 s -> ")
    assert printed.endswith("; 1/1 done, 0 left, ETA 0s\n")  # the runs finished before are not "left"


def test_the_last_line_of_a_log_is_what_it_says_last(tmp_path):
    log = tmp_path / "x.log"
    value_error = ["╭─ Value error ─╮", "│ Error parsing --seed: 'abc' │", "│ ─── │", "│ --seed INT │", "╰───╯"]
    for text, last in [
        ("", "(empty)"),
        ("a\nlast words  \n\n", "last words"),
        (f"step 1\n{TYRO_BOX}\n", "Unrecognized options: --no-such-flag"),
        ("\n".join(value_error), "Error parsing --seed: 'abc'"),
    ]:
        log.write_text(text, encoding="utf-8")
        assert runner.last_line(log) == last
    log.write_bytes(b"b\x80\n")  # not UTF-8
    assert runner.last_line(log) == "b\ufffd"


def test_the_eta_is_each_left_runs_configuration_mean_shared_by_the_workers():
    a, b = runner.Job("a", 2, ()), runner.Job("b", 1, ())
    assert runner.eta({}, [a, b], 2) == "?"
    # a's mean is 6000 s; b has none of its own, so the mean of all, 6000 s too; shared by 2 workers
    assert runner.eta({"a": [7000.0, 5000.0]}, [a, b], 2) == "1h40m"
    assert runner.eta({"a": [7000.0, 5000.0], "b": [300.0]}, [b], 2) == "0h05m"  # one run left: its own length, not half
    assert runner.eta({"a": [30.0]}, [a], 1) == "30s"


def test_the_eta_reads_every_record_of_the_folder_earlier_invocations_included(tmp_path, capsys):
    out = str(tmp_path)
    jobs = stand_in_jobs(out, 2)
    os.makedirs(tmp_path / "logs")
    for stem, code, wall in (("job0__7", 0, 7200.0), ("job1__7", 1, 99999.0), ("job1__8", 0, "x")):  # failed, damaged
        (tmp_path / "logs" / f"{stem}.json").write_text(json.dumps({"command": [], "exit_code": code, "wall_time_s": wall}))
    assert runner.run_all(jobs, out, 1) == 0
    # job0: 7200 s and the ~0 s it just took; job1 has no run that exited 0, so the mean of all, 3600 s
    assert capsys.readouterr().out.splitlines()[1].endswith("; 1/2 done, 1 left, ETA 1h00m")


def test_two_invocations_never_run_the_same_job_twice(tmp_path):
    out = str(tmp_path)
    jobs = stand_in_jobs(out, 6, sleep=0.3)
    invocations = [start_runner(out, jobs, workers=2) for _ in range(2)]
    outputs = [p.communicate(timeout=60)[0] for p in invocations]
    assert [p.returncode for p in invocations] == [0, 0], outputs
    assert times_run(out, 6) == [1] * 6
    assert all(runner.unfinished(out, job) is None for job in jobs)
    assert "held by another invocation" in "".join(outputs) or "finished by another one" in "".join(outputs)


def test_a_run_keeps_its_lock_when_its_runner_is_killed_hard_and_is_redone_after(tmp_path):
    out = str(tmp_path)
    jobs = stand_in_jobs(out, 1, sleep=30.0)
    killed = start_runner(out, jobs, workers=1)
    wait_for(lambda: ran(out, "job0"))
    killed.kill()  # SIGKILL: no handler, no record; the run goes on
    killed.wait()
    assert lock_held(out, jobs[0]) and runner.run_job(jobs[0], out).status == "elsewhere"
    os.kill(int(ran(out, "job0")[0][0]), signal.SIGTERM)  # the run ends: the kernel frees its lock
    wait_for(lambda: not lock_held(out, jobs[0]))
    assert runner.unfinished(out, jobs[0]) == runner.NO_RECORD
    quick = stand_in_jobs(out, 1)  # the same command but the sleep: not finished either way
    assert runner.run_all(quick, out, 1) == 0 and times_run(out, 1) == [2]


@pytest.mark.parametrize(
    "how", ["SIGTERM", "two SIGINTs 20 ms apart", "SIGINT every 10 ms until it exits", "SIGTERM as runs start"]
)
def test_a_signal_stops_the_runs_going_cleanly_and_a_rerun_finishes_them(how, tmp_path):
    out = str(tmp_path)
    jobs = stand_in_jobs(out, 4, sleep=30.0)
    starting = how == "SIGTERM as runs start"  # the jobs hold their locks, their processes do not exist yet (for 3 s,
    # a margin for a loaded machine: a run that started before the signal would end with -15, not -9)
    slow_git = "runner.git_commit = lambda: (time.sleep(3.0), 'slow')[1]" if starting else ""
    process = start_runner(out, jobs, workers=2, setup=slow_git)
    if starting:
        wait_for(lambda: all(os.path.exists(runner.job_path(out, job, "lock")) for job in jobs[:2]))
    else:
        wait_for(lambda: times_run(out, 4)[:2] == [1, 1])
    if how == "two SIGINTs 20 ms apart":
        process.send_signal(signal.SIGINT)
        time.sleep(0.02)
        process.send_signal(signal.SIGINT)
    elif how == "SIGINT every 10 ms until it exits":
        while process.poll() is None:
            process.send_signal(signal.SIGINT)
            time.sleep(0.01)
    else:
        process.terminate()
    printed = process.communicate(timeout=20)[0]
    assert process.returncode == 130 and "Traceback" not in printed, printed
    assert "INTERRUPTED, redone next time" in printed and "interrupted: rerun the same command to resume" in printed
    assert times_run(out, 4)[2:] == [0, 0]  # none started after the signal
    codes = [json.loads(open(runner.job_path(out, job, "json")).read())["exit_code"] for job in jobs[:2]]
    assert codes == ([-9, -9] if starting else [-15, -15])  # SIGKILL for a run that starts after the signal
    assert not any(lock_held(out, job) for job in jobs)
    quick = stand_in_jobs(out, 4)
    assert runner.run_all(quick, out, 2) == 0 and times_run(out, 4) == [1 + (not starting)] * 2 + [1, 1]


def test_start_within_h_lets_the_runs_going_finish_and_starts_no_more(tmp_path, capsys):
    out = str(tmp_path)
    jobs = stand_in_jobs(out, 4, sleep=1.5)
    # two start at once (0.75 s of margin for a loaded machine), the window closes while they run
    assert runner.run_all(jobs, out, 2, start_within_h=0.75 / 3600) == 0
    assert times_run(out, 4) == [1, 1, 0, 0] and all(runner.unfinished(out, job) is None for job in jobs[:2])
    assert "2 runs not started: the start window (--start-within-h) had passed" in capsys.readouterr().out
    assert runner.run_all(jobs, out, 2) == 0 and times_run(out, 4) == [1, 1, 1, 1]


def test_end_within_h_starts_only_the_runs_expected_to_end_inside_it(tmp_path, capsys):
    """Expected: the longest finished run of the job's configuration (job0's: 2 h, job1's: 1 s), of any configuration
    for one without a finished run (job2: 2 h): only job1 fits a 1-hour window, and its worker does not wait."""
    out = str(tmp_path)
    jobs = stand_in_jobs(out, 3)
    os.makedirs(os.path.join(out, "logs"), exist_ok=True)
    for name, seed, wall in (("job0", 7, 10.0), ("job0", 8, 7200.0), ("job1", 7, 1.0), ("job1", 8, 5000.0)):
        with open(os.path.join(out, "logs", f"{name}__{seed}.json"), "w") as f:  # job1's 5000 s run failed: not counted
            json.dump({"command": ["x"], "exit_code": 0 if wall != 5000.0 else 1, "wall_time_s": wall}, f)
    assert runner.expected_wall(out, "job0") == 7200.0 and runner.expected_wall(out, "job1") == 1.0
    assert runner.expected_wall(out, "job2") == 7200.0
    assert runner.run_all(jobs, out, 1, end_within_h=1.0) == 0
    assert times_run(out, 3) == [0, 1, 0] and runner.unfinished(out, jobs[1]) is None
    printed = capsys.readouterr().out
    assert "2 runs not started: they would not have ended inside --end-within-h" in printed
    assert runner.run_all(jobs, out, 1) == 0 and times_run(out, 3) == [1, 1, 1]


def test_end_within_h_reads_the_estimate_as_each_run_would_start(tmp_path, capsys):
    """No finished run: the first starts (no estimate, inside the window); its own wall time (2 s and more), known when
    it ends, keeps the others out of the 1 s or so of a 3 s window left then (a loaded machine makes it less)."""
    out = str(tmp_path)
    jobs = stand_in_jobs(out, 3, sleep=2.0)
    assert runner.expected_wall(out, "job0") == 0.0
    assert runner.run_all(jobs, out, 1, end_within_h=3.0 / 3600) == 0
    assert times_run(out, 3) == [1, 0, 0]
    assert "2 runs not started: they would not have ended inside --end-within-h" in capsys.readouterr().out


def test_a_run_another_invocation_finished_meanwhile_is_not_counted_as_kept_out_by_a_window(tmp_path, capsys):
    """job1 (its longest run 2 h: outside a 1-hour window) is finished elsewhere while job0 runs: it is reported as
    finished by another one, not among the runs the window kept out."""
    out = str(tmp_path)
    jobs = stand_in_jobs(out, 2, sleep=2.0)
    jobs[1] = runner.Job("job1", 1, tuple(jobs[1].command[:4]) + ("--sleep", "0") + tuple(jobs[1].command[6:]))
    os.makedirs(os.path.join(out, "logs"), exist_ok=True)
    for name, wall in (("job0", 0.5), ("job1", 7200.0)):
        with open(os.path.join(out, "logs", f"{name}__9.json"), "w") as f:
            json.dump({"command": ["x"], "exit_code": 0, "wall_time_s": wall}, f)
    elsewhere = threading.Thread(target=lambda: wait_for(lambda: ran(out, "job0")) or runner.run_job(jobs[1], out))
    elsewhere.start()
    assert runner.run_all(jobs, out, 1, end_within_h=1.0) == 0
    elsewhere.join()
    assert times_run(out, 2) == [1, 1]
    printed = capsys.readouterr().out
    assert "job1 seed 1: finished by another one" in printed and "not started" not in printed


def test_an_error_of_the_runner_on_one_job_is_reported_and_the_others_go_on(tmp_path, capsys, monkeypatch):
    out = str(tmp_path)
    jobs = stand_in_jobs(out, 3)
    run_job = runner.run_job
    failing = lambda job, out, stop: run_job(job, out, stop) if job.name != "job1" else 1 / 0  # noqa: E731
    monkeypatch.setattr(runner, "run_job", failing)
    assert runner.run_all(jobs, out, 2) == 1 and times_run(out, 3) == [1, 0, 1]
    assert "job1 seed 1: not run; " in (printed := capsys.readouterr().out)
    assert "    ERROR in the runner: ZeroDivisionError: division by zero" in printed and "(1 error)" in printed


def test_a_run_gets_the_malloc_settings_unless_the_user_or_the_job_sets_its_own(tmp_path, monkeypatch):
    out = str(tmp_path)
    names = sorted(runner.MALLOC_ENV)
    show = f"import os; print(*(os.environ.get(name) for name in {names!r}))"
    monkeypatch.setenv("MALLOC_TOP_PAD_", "1")  # the user's own value
    job = runner.Job("env", 1, (sys.executable, "-c", show), (("MALLOC_MMAP_THRESHOLD_", "2"),))  # the job's own
    assert runner.run_job(job, out)[:2] == ("done", 0)
    seen = open(runner.job_path(out, job, "log")).read().splitlines()[-1].split()
    assert dict(zip(names, seen)) == {**runner.MALLOC_ENV, "MALLOC_TOP_PAD_": "1", "MALLOC_MMAP_THRESHOLD_": "2"}


def test_a_redone_run_replaces_the_tensorboard_folders_of_its_earlier_tries(tmp_path):
    out = str(tmp_path)
    jobs = stand_in_jobs(out, 2)
    kept = ["flocking_v0__job1__1__100", "flocking_v0__job0__11__100", "flocking_v0__job0_x__1__100", "notes"]
    for name in ["flocking_v0__job0__1__100", "flocking_v0__job0__1__200", *kept]:
        os.makedirs(tmp_path / "runs" / name)
    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "job1__1.log").write_text("finished\n")
    record = {"command": list(jobs[1].command), "exit_code": 0, "wall_time_s": 1}
    (tmp_path / "logs" / "job1__1.json").write_text(json.dumps(record))
    assert runner.run_all(jobs, out, 1) == 0 and times_run(out, 2) == [1, 0]
    assert sorted(os.listdir(tmp_path / "runs")) == sorted(kept)  # job0's gone; a finished job's stays


def test_run_py_runs_every_script_and_seed_with_its_flags_and_the_extra_args_and_resumes(tmp_path, capsys):
    script = stand_in(str(tmp_path))
    argv = ["--scripts", f"{script}:--exp-name a", script, "--seeds", "1", "2", "--out", str(tmp_path / "o"), "--workers", "1"]
    assert run.main([*argv, "--", "--sleep", "0"]) == 0
    out = str(tmp_path / "o")
    assert [args for _, args in ran(out, "a")] == [f"--seed {s} --no-cuda --exp-name a --sleep 0" for s in (1, 2)]
    assert [args for _, args in ran(out, "x")] == [f"--seed {s} --no-cuda --sleep 0" for s in (1, 2)]  # no --exp-name
    assert sorted(os.listdir(tmp_path / "o" / "logs")) == sorted(
        f"{n}__{s}.{x}" for n in ("stand_in", "a") for s in (1, 2) for x in ("json", "lock", "log")
    )
    assert run.main([*argv, "--", "--sleep", "0"]) == 0 and len(ran(out, "a")) == 2  # finished: skipped
    assert "4 runs: 4 finished before, 0 to do" in capsys.readouterr().out
    assert run.main([*argv, "--by-script", "--", "--sleep", "0", "--fail-if", "logs"]) == 1  # other flags: rerun
    assert [args.split()[1] for _, args in ran(out, "a")[2:]] == ["1", "2"]  # --by-script: a's seeds first
    assert "    FAILED, its log ends: Unrecognized options: --no-such-flag" in capsys.readouterr().out


def test_run_py_starts_only_the_runs_expected_to_end_inside_end_within_h(tmp_path, capsys):
    """a's longest finished run took 2 h, stand_in's 1 s: in a 1-hour window only stand_in's two seeds start."""
    script, out = stand_in(str(tmp_path)), str(tmp_path / "o")
    os.makedirs(os.path.join(out, "logs"))
    for name, wall in (("a", 7200.0), ("stand_in", 1.0)):
        with open(os.path.join(out, "logs", f"{name}__9.json"), "w") as f:
            json.dump({"command": ["x"], "exit_code": 0, "wall_time_s": wall}, f)
    argv = ["--scripts", f"{script}:--exp-name a", script, "--seeds", "1", "2", "--out", out, "--workers", "1"]
    assert run.main([*argv, "--end-within-h", "1", "--", "--sleep", "0"]) == 0
    assert len(ran(out, "a")) == 0 and len(ran(out, "x")) == 2
    assert "2 runs not started: they would not have ended inside --end-within-h" in capsys.readouterr().out


def test_run_py_passes_its_windows_to_the_runner(tmp_path, monkeypatch):
    got = []
    monkeypatch.setattr(run, "run_all", lambda jobs, out, workers, *windows: got.append(windows) or 0)
    argv = ["--scripts", "maddpg.py", "--out", str(tmp_path / "o")]
    assert run.main([*argv, "--start-within-h", "0.5", "--end-within-h", "2"]) == 0 and run.main(argv) == 0
    assert got == [(0.5, 2.0), (None, None)]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--scripts", "maddpg.py", "--workers", "0"], "--workers and --threads must be positive, got 0 and None"),
        (["--scripts", "maddpg.py", "--threads", "-1"], "--workers and --threads must be positive, got 2 and -1"),
        (["--scripts", "maddpg.py:--exp-name 'x"], '--scripts "maddpg.py:--exp-name \'x": No closing quotation'),
        (["--scripts", "nope.py"], "--scripts: no training script nope.py in "),
        (["--scripts", "maddpg.py", "maddpg.py"], "--scripts: two runs named maddpg (give one its own --exp-name)"),
        (["--scripts", "maddpg.py:--exp-name a/b"], "--scripts 'maddpg.py:--exp-name a/b': a run name has no /, got a/b"),
        (["--scripts", "maddpg.py", "--seeds", "1", "1"], "--seeds must differ and lie in [0, 2**31), got 1 1"),
        (["--scripts", "maddpg.py", "--seeds", "-1"], "--seeds must differ and lie in [0, 2**31), got -1"),
        (["--scripts", "maddpg.py", "--seeds", str(2**31)], "--seeds must differ and lie in [0, 2**31), got 2147483648"),
        (["--scripts", "maddpg.py", "--start-within-h", "0"], "--start-within-h must be positive, got 0.0"),
        (["--scripts", "maddpg.py", "--end-within-h", "-1"], "--end-within-h must be positive, got -1.0"),
        (["--scripts", "maddpg.py", "--end-within-h", "nan"], "--end-within-h must be positive, got nan"),
    ],
)
def test_run_py_refuses_bad_arguments_in_one_line(argv, message, tmp_path):
    with pytest.raises(SystemExit) as refused:
        run.main([*argv, "--out", str(tmp_path / "o")])
    assert str(refused.value.code).startswith(f"run.py: error: {message}") and "\n" not in str(refused.value.code)
    assert not (tmp_path / "o").exists()  # refused before anything was made


def test_run_py_refuses_a_file_as_out_in_one_line_with_exit_code_1(tmp_path):
    (tmp_path / "f").write_text("")
    argv = [sys.executable, os.path.join(EXPERIMENTS, "run.py"), "--scripts", "maddpg.py", "--out", str(tmp_path / "f")]
    result = subprocess.run(argv, capture_output=True, text=True, timeout=30)
    assert result.returncode == 1 and result.stdout == ""
    f = tmp_path / "f"
    assert result.stderr == f"run.py: error: --out {f}: cannot create {f / 'logs'} (Not a directory)\n"


def test_run_py_help_explains_every_flag_and_the_extra_args(capsys):
    with pytest.raises(SystemExit) as done:
        run.main(["--help"])
    assert done.value.code == 0
    printed = capsys.readouterr().out
    assert all(action.help for action in run.parser()._actions)
    assert "extra args: everything after a lone -- is passed to every run's script" in printed
    for flag in (
        "--scripts",
        "--seeds",
        "--workers",
        "--out",
        "--threads",
        "--by-script",
        "--start-within-h",
        "--end-within-h",
    ):
        assert flag in printed
