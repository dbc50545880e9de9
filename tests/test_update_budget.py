"""experiments/update_budget.py: the timing probe's estimate and decision, and the judge of the update-budget factor
(issue 31, step 4), on hand-made logs and records."""

import json
import os
import subprocess
import sys

import numpy as np
import paper
import pytest
import runner
import tyro
import update_budget
from helpers import ROOT

STUDY = ["--eta", "0.0007", "--seeds", "21", "22", "23"]


def budget_args(tmp_path, *argv):
    argv = ["--default-out", str(tmp_path / "default"), "--raised-out", str(tmp_path / "raised"), *STUDY, *argv]
    return tyro.cli(update_budget.Args, args=argv)


def test_the_probe_estimate_is_the_rate_past_learning_starts_plus_the_time_before():
    log = "\n".join(
        [
            "python mh_maddpg.py --seed 1",
            "global_step=4000, SPS=1000, eval_return=1.00, eval_success_rate=0.00",  # before learning starts: not read
            "global_step=10000, SPS=500, eval_return=1.00, eval_success_rate=0.00",  # 20 s since the start
            "global_step=20000, SPS=200, eval_return=1.00, eval_success_rate=0.00",  # 100 s
        ]
    )
    rate, hours = update_budget.probe_estimate(log, learning_starts=5000)
    assert rate == pytest.approx(10000 / 80)
    assert hours == pytest.approx((20 + 290_000 / rate) / 3600)  # 0.65 h
    assert update_budget.probe_estimate(log, learning_starts=5000, total=20_000)[1] == pytest.approx(100 / 3600)
    assert update_budget.probe_estimate(log.rsplit("\n", 1)[0], learning_starts=5000) is None  # one line past it


def test_the_probe_is_mh_maddpg_seed_1_twenty_thousand_steps_past_learning_starts_at_the_raised_budget(tmp_path):
    job = update_budget.probe_job(budget_args(tmp_path))
    command = " ".join(job.command)
    assert job.name == "mh_maddpg" and job.seed == 1 and os.path.basename(job.command[1]) == "mh_maddpg.py"
    assert "--total-timesteps 25000" in command and "--updates-per-step 4" in command and "--eta 0.0007" in command
    assert '"n_agents": 6, "sensing_radius": 0.5' in command and "--final-eval-episodes" not in command
    paper.check_commands([job])  # the script takes these flags


@pytest.mark.parametrize("seconds_per_step, k", [(0.02, 4), (0.04, 2)])  # 300k steps: about 1.7 h; about 3.3 h
def test_the_probe_decides_k_by_the_two_and_a_half_hour_limit(tmp_path, monkeypatch, capsys, seconds_per_step, k):
    def fake_run_job(job, out):  # what run_job leaves: the log with its SPS lines, the record
        os.makedirs(os.path.join(out, "logs"), exist_ok=True)
        lines = [" ".join(job.command), "# git commit " + "a" * 40]
        lines += [f"global_step={s}, SPS={round(s / (5 + (s - 5000) * seconds_per_step))}" for s in (10000, 20000)]
        with open(runner.job_path(out, job, "log"), "w") as f:
            f.write("\n".join(lines) + "\n")
        with open(runner.job_path(out, job, "json"), "w") as f:
            json.dump({"command": list(job.command), "exit_code": 0, "wall_time_s": 1.0, "git_commit": "a" * 40}, f)
        return runner.Outcome("done", 0, 1.0)

    monkeypatch.setattr(update_budget, "run_job", fake_run_job)
    assert update_budget.main(budget_args(tmp_path, "--probe")) == k
    assert f"the study uses K = {k}" in capsys.readouterr().out


def write_run(folder, job, success, final, record_command=None):
    """The log (periodic evaluations: success, return 10 x success; the end-of-training one: final) and record of a
    finished run, as run_job leaves them; record_command: another command in the record (a run of other flags)."""
    os.makedirs(os.path.join(folder, "logs"), exist_ok=True)
    lines = [" ".join(job.command), "# git commit " + "a" * 40]
    lines += [
        f"global_step={10000 * (k + 1)}, SPS=100, eval_return={10 * s:.2f}, eval_success_rate={s:.2f}"
        for k, s in enumerate(success)
    ]
    lines.append(f"final_eval: global_step=300000, episodes=256, eval_return={10 * final:.2f}, eval_success_rate={final:.2f}")
    with open(runner.job_path(folder, job, "log"), "w") as f:
        f.write("\n".join(lines) + "\n")
    record = {"command": list(record_command or job.command), "exit_code": 0, "wall_time_s": 600.0, "git_commit": "a" * 40}
    with open(runner.job_path(folder, job, "json"), "w") as f:
        json.dump(record, f)


def fake_study(args, level):
    """Runs of both budgets: success level[(name, raised)] plus a seed's small offset, every run learning."""
    for raised in (False, True):
        s = update_budget.study(args, args.updates_per_step if raised else None)
        for job in paper.make_jobs(s):
            top = level[job.name, raised] + 0.01 * (job.seed - 21)
            write_run(s.out, job, np.linspace(0, top, 6), top)


def test_the_judge_compares_each_budget_and_mh_against_maddpg_at_each(tmp_path, capsys):
    args = budget_args(tmp_path, "--reps", "200")
    level = {("maddpg", False): 0.3, ("maddpg", True): 0.6, ("mh_maddpg", False): 0.4, ("mh_maddpg", True): 0.5}
    fake_study(args, level)
    update_budget.main(args)
    printed = capsys.readouterr().out
    assert "| MADDPG (K = 4) | 3 | 0.610 |" in printed and "| 10.0 |" in printed  # the IQM of 0.60, 0.61, 0.62
    assert "| MADDPG (K = 4) > MADDPG (K = 1) | final, success | P(A > B) = 1.00 [1.00, 1.00] | supported |" in printed
    assert "| MH-MADDPG (K = 4) > MH-MADDPG (K = 1) | auc, success | P(A > B) = 1.00 [1.00, 1.00] | supported |" in printed
    assert "| MH-MADDPG (K = 1) > MADDPG (K = 1) | final, success | P(A > B) = 1.00" in printed
    assert "| MH-MADDPG (K = 4) > MADDPG (K = 4) | final, success | P(A > B) = 0.00 [0.00, 0.00] | not supported |" in printed
    assert "(256 episodes)" in printed and "20 bootstrap seeds" in printed


def test_the_judge_reads_the_end_of_training_evaluation_and_only_runs_of_the_studys_commands(tmp_path, capsys):
    args = budget_args(tmp_path, "--reps", "200")
    fake_study(args, {side: 0.3 for side in [("maddpg", False), ("maddpg", True), ("mh_maddpg", False), ("mh_maddpg", True)]})
    raised = update_budget.study(args, 4)
    for job in paper.make_jobs(raised):  # the raised MADDPG ends higher, its periodic evaluations are the default's
        if job.name == "maddpg":
            write_run(raised.out, job, np.linspace(0, 0.3 + 0.01 * (job.seed - 21), 6), 0.9)
    update_budget.main(args)
    printed = capsys.readouterr().out
    assert "| MADDPG (K = 4) > MADDPG (K = 1) | final, success | P(A > B) = 1.00 [1.00, 1.00] | supported |" in printed
    assert "| MADDPG (K = 4) > MADDPG (K = 1) | auc, success | P(A > B) = 0.50" in printed
    job = next(j for j in paper.make_jobs(raised) if j.name == "mh_maddpg" and j.seed == 23)
    other = [
        x for x in job.command if x not in ("--updates-per-step", "4")
    ]  # a run of the default budget, in the wrong folder
    write_run(raised.out, job, np.linspace(0, 0.3, 6), 0.3, record_command=other)
    update_budget.main(args)
    printed = capsys.readouterr().out
    assert "| MH-MADDPG (K = 4) | 2 |" in printed
    said = "| MH-MADDPG (K = 4) > MH-MADDPG (K = 1) | final, success | | not judged (fewer than 3 finished runs a side) |"
    assert said in printed


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--updates-per-step", "1"], "--updates-per-step must be >= 2"),
        (["--env-kwargs", '{"n_agents": 0}'], "update_budget.py: error: --env-kwargs"),
        (["--seeds", "21", "21"], "the seeds must differ"),
        (["--final-eval-episodes", "0"], "--final-eval-episodes must be >= 1"),
    ],
)
def test_bad_arguments_are_refused_in_one_line(tmp_path, argv, message):
    os.makedirs(tmp_path / "default"), os.makedirs(tmp_path / "raised")
    with pytest.raises(SystemExit) as exited:
        update_budget.main(budget_args(tmp_path, *argv))
    assert message in str(exited.value) and "\n" not in str(exited.value)
    assert str(exited.value).startswith("update_budget.py: error:")


def test_a_missing_folder_is_named_from_the_command_line(tmp_path):
    command = [sys.executable, "experiments/update_budget.py", "--default-out", str(tmp_path / "nowhere")]
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
    assert (
        done.returncode == 1
        and done.stderr.strip() == f"update_budget.py: error: no folder {tmp_path / 'nowhere'} (the runs' --out)"
    )
