"""experiments/paper.py and experiments/plot.py without training: the 60-run matrix, its arguments, the Slurm array
(submitit's debug and local executors), rliable's statistics against hand computations, plotting synthetic logs, the
runs --plot leaves out and why, the cost table, and the refusal to mix git commits. The runner itself:
tests/test_runner.py."""

import json
import os
import shlex
import subprocess
import sys

import claims
import numpy as np
import paper
import plot
import pytest
import runner
import tb_summary
import tyro
from helpers import ROOT
from plot import (
    check_commits,
    final_scores,
    final_table,
    improvement_table,
    interval_estimates,
    iqm_and_mean,
    iqm_per_step,
    probability_of_improvement,
    verdict,
)
from rliable import metrics
from test_runner import stand_in_jobs, times_run

PAPER = os.path.join(ROOT, "experiments", "paper.py")
PLOT = os.path.join(ROOT, "experiments", "plot.py")


def paper_cli(*argv, cwd=ROOT):
    return subprocess.run([sys.executable, PAPER, *argv], capture_output=True, text=True, timeout=120, cwd=cwd)


def paper_main(*argv):
    """paper.py's main in this process: what paper_cli runs, without a process's seconds of imports."""
    return paper.main(tyro.cli(paper.Args, args=list(argv)))


def refused(call, *argv):
    """The one line call(*argv) exits with."""
    with pytest.raises(SystemExit) as exited:
        call(*argv)
    message = str(exited.value.code)
    assert "\n" not in message and exited.value.code not in (0, None), message
    return message


def plot_main(monkeypatch, *argv):
    """plot.py's main in this process."""
    monkeypatch.setattr(sys, "argv", ["plot.py", *map(str, argv)])
    return plot.main()


def test_the_dry_run_lists_60_distinct_commands_of_the_12_configurations():
    result = paper_cli("--dry-run")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert len(lines) == 60 and len(set(lines)) == 60
    names = [line.split("--exp-name ")[1].split()[0] for line in lines]
    assert sorted(set(names)) == sorted(paper.CONFIGS) and len(paper.CONFIGS) == 12
    assert all(names.count(name) == 5 for name in paper.CONFIGS)
    expected = {  # the script and flags behind each curve of the paper
        "maddpg_gr": ("maddpg.py", "--global-reward"),
        "matd3_gr": ("matd3.py", "--global-reward"),
        "mh_maddpg_no_selectivity": ("mh_maddpg.py", "--no-selectivity"),
        "mh_maddpg_no_marl": ("mh_maddpg.py", "--no-marl"),
        "seac_matd3": ("seac_matd3.py", "--env-kwargs"),
    }
    for line, name in zip(lines, names):
        assert " --no-cuda " in line and " --seed " in line and "--track" not in line
        if name in expected:
            script, flag = expected[name]
            assert f"/{script} " in line and f" {flag}" in line, line


def test_subsets_budget_tracking_and_env_kwargs_reach_every_command():
    args = tyro.cli(
        paper.Args,
        args=["--figures", "fig3", "--seeds", "7", "--total-timesteps", "600", "--track", "--env-kwargs", '{"n": 3}'],
    )
    jobs = paper.make_jobs(args)
    assert [job.name for job in jobs] == ["mh_maddpg", "maddpg", "mh_maddpg_no_selectivity", "mh_maddpg_no_marl"]
    for job in jobs:
        command, env = " ".join(job.command), dict(job.env)
        assert "--seed 7" in command and "--total-timesteps 600" in command and '--env-kwargs {"n": 3}' in command
        assert "--track --wandb-project-name mh-marl-paper" in command
        assert env["OMP_NUM_THREADS"] == "1" and env["WANDB_RUN_GROUP"] == job.name
    assert dict(jobs[1].env)["WANDB_TAGS"] == "fig2,fig3"  # MADDPG is in both figures, run once


def test_configs_picks_configurations_of_the_figures_in_its_order_within_each_seed():
    args = tyro.cli(paper.Args, args=["--figures", "fig4", "--configs", "seac_matd3", "matd3_gr", "--seeds", "2", "3"])
    jobs = paper.make_jobs(args)
    assert [(job.name, job.seed) for job in jobs] == [("seac_matd3", 2), ("matd3_gr", 2), ("seac_matd3", 3), ("matd3_gr", 3)]
    matrix = {(job.name, job.seed): job for job in paper.make_jobs(tyro.cli(paper.Args, args=["--seeds", "2", "3"]))}
    assert all(job == matrix[job.name, job.seed] for job in jobs)  # the matrix's own runs, so either finishes the other


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--dry-run", "--figures", "fig2", "--configs", "matd3"], "--configs: matd3 is not a configuration"),
        (["--dry-run", "--configs"], "--figures, --seeds and --configs need at least one value each"),
        (["--plot", "--configs", "maddpg"], "--configs picks runs to do; --plot draws whole figures"),
        (["--dry-run", "--figures", "fig5"], "--figures: unknown figure fig5 (known: fig2, fig3, fig4)"),
        (["--dry-run", "--env-kwargs", "{bad"], "--env-kwargs is not valid JSON"),
        (["--dry-run", "--workers", "0"], "--workers must be positive, got 0"),
        (["--dry-run", "--start-within-h", "0"], "--start-within-h must be positive, got 0.0"),
        (["--dry-run", "--end-within-h", "-1"], "--end-within-h must be positive, got -1.0"),
        (["--plot", "--slurm"], "--plot runs nothing: it goes without --dry-run and --slurm"),
        (["--slurm"], "--slurm: no sbatch on this machine's PATH"),
        (["--dry-run", "--seeds", "1", "-1"], "--seeds must lie in [0, 2**31), got 1 -1"),
        (["--dry-run", "--seeds", str(2**31)], "--seeds must lie in [0, 2**31), got 2147483648"),
        (["--out", "a_file"], "--out a_file: cannot create a_file/logs (Not a directory)"),
        (["--plot", "--out", "nowhere"], "--plot: no folder nowhere (--out: the folder of a matrix's logs/)"),
        (["--workers", "0", "--seeds", "-1"], "--seeds must lie in [0, 2**31), got -1; --workers must be"),
        (  # refused as seac_matd3.py would refuse it, before any run is launched or any folder made
            ["--configs", "seac_matd3", "--seeds", "1", "--total-timesteps", "4999"],
            "seac_matd3: seac_matd3.py: error: --learning-starts (5000) leaves no update in --total-timesteps 4999",
        ),
        (  # and a run its script's memory estimate refuses
            ["--dry-run", "--configs", "maddpg", "--seeds", "1", "--env-kwargs", '{"n_agents": 100000}'],
            "maddpg: maddpg.py: error: this run needs about ",
        ),
    ],
)
def test_bad_arguments_are_refused_in_one_line(argv, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a bad check would run in tmp_path/results/paper, not in the repository
    (tmp_path / "a_file").write_text("")
    message_given = refused(paper_main, *argv)
    assert message_given.startswith("paper.py: error: ") and message in message_given
    assert sorted(os.listdir(tmp_path)) == ["a_file"]


def test_a_bad_argument_exits_with_code_1_and_one_line_and_a_dry_run_into_a_closed_pipe_quietly(tmp_path):
    result = paper_cli("--workers", "0", cwd=tmp_path)
    assert result.returncode == 1 and result.stderr == "paper.py: error: --workers must be positive, got 0\n"
    dry_run = subprocess.Popen([sys.executable, PAPER, "--dry-run"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    dry_run.stdout.close()  # as `paper.py --dry-run | head` once head has its lines
    assert dry_run.wait(timeout=60) == 0 and dry_run.stderr.read() == b""


def test_slurm_builds_a_60_task_array(tmp_path, monkeypatch):
    ran = []
    monkeypatch.setattr(paper, "run_job", lambda job, out: ran.append((job.name, job.seed)) or runner.Outcome("done", 0))
    args = tyro.cli(paper.Args, args=[])
    submitted = paper.submit_slurm(paper.make_jobs(args), str(tmp_path), args, cluster="debug")
    assert len(submitted) == 60
    assert all(job.result() == runner.Outcome("done", 0) for job in submitted)
    assert sorted(ran) == sorted((name, seed) for name in paper.CONFIGS for seed in range(1, 6))


def test_slurm_tasks_run_jobs_in_their_own_processes_and_skip_finished_ones(tmp_path):
    out = str(tmp_path)
    jobs = stand_in_jobs(out, 3)
    runner.run_all(jobs[:1], out, 1)  # finished before: not submitted
    args = tyro.cli(paper.Args, args=[])
    submitted = paper.submit_slurm(jobs, out, args, cluster="local")
    assert len(submitted) == 2
    assert [job.result().exit_code for job in submitted] == [0, 0]
    assert len({job.paths.folder for job in submitted}) == 2  # one log folder per task
    assert times_run(out, 3) == [1, 1, 1] and all(runner.unfinished(out, job) is None for job in jobs)


def test_rliable_statistics_agree_with_a_hand_computation():
    scores = np.array([[0.9], [0.1], [0.4], [0.2]])  # 4 seeds, 1 task
    assert iqm_and_mean(scores) == pytest.approx([(0.2 + 0.4) / 2, 0.4])  # IQM of 4 = mean of the middle two
    points, cis = interval_estimates({"a": scores}, iqm_and_mean, reps=500)
    assert points["a"] == pytest.approx([0.3, 0.4])
    assert np.all(cis["a"][0] <= points["a"]) and np.all(points["a"] <= cis["a"][1])
    assert np.all(cis["a"] >= 0.1) and np.all(cis["a"] <= 0.9)  # a resample's IQM or mean lies within the seeds
    constant = interval_estimates({"c": np.full((5, 1), 0.7)}, iqm_and_mean, reps=200)[1]["c"]
    assert constant == pytest.approx(np.full((2, 2), 0.7))
    x, y = np.array([[1.0], [2.0], [3.0], [4.0]]), np.array([[0.0], [2.0], [2.5], [5.0]])
    # pairs with x > y: 1 > 0; 2 > 0; 3 > 0, 2, 2.5; 4 > 0, 2, 2.5; the tie 2 = 2 counts half: (1 + 1 + 3 + 3 + 0.5) / 16
    assert metrics.probability_of_improvement(x, y) == pytest.approx(8.5 / 16)
    # equal final scores whose evaluations came in another order tie (their float means differ in the last bit)
    a, b = np.mean([0.97, 0.94, 0.97, 0.94, 0.97]), np.mean([0.94, 0.97, 0.97, 0.97, 0.94])
    assert a != b
    assert probability_of_improvement(np.full(3, a), np.full(3, b), reps=50) == (0.5, 0.5, 0.5)  # not 1: not a win
    curve = np.random.default_rng(0).random((5, 1, 7))  # (seeds, tasks, evaluations)
    assert iqm_per_step(curve) == pytest.approx([metrics.aggregate_iqm(curve[..., t]) for t in range(7)])


@pytest.mark.parametrize("shape_x, shape_y", [((5, 1), (3, 1)), ((4, 3), (6, 3)), ((1, 1), (1, 1)), ((7, 2), (7, 2))])
def test_numpy_statistics_equal_rliables_ties_and_many_tasks_included(shape_x, shape_y):
    """plot.improvement and plot.iqm_and_mean replace rliable's scipy calls inside the bootstrap: they must give
    rliable's value on every input (a tie counting one half, not as a win or a loss; tasks averaged), and so the same
    CI from the same resamples."""
    rng = np.random.default_rng(sum(shape_x + shape_y))
    x, y = rng.integers(0, 4, shape_x).astype(float), rng.integers(0, 4, shape_y).astype(float)  # many ties
    assert plot.improvement(x, y) == pytest.approx(metrics.probability_of_improvement(x, y), abs=1e-12)
    for scores in (x, y, rng.random(shape_x)):
        rliables = [metrics.aggregate_iqm(scores), metrics.aggregate_mean(scores)]
        assert iqm_and_mean(scores) == pytest.approx(rliables, abs=1e-12)
    if shape_x[1] == 1:
        a, b = x[:, 0], y[:, 0]
        _, cis = interval_estimates({"pair": (x, y)}, metrics.probability_of_improvement, 300)
        assert probability_of_improvement(a, b, 300)[1:] == pytest.approx(tuple(cis["pair"][:, 0]), abs=1e-12)


def write_log(folder, name, seed, commit, success, returns):
    """A log as run.py writes it, with one evaluation line per value of success and returns."""
    os.makedirs(os.path.join(folder, "logs"), exist_ok=True)
    lines = [f"python {name}.py --seed {seed}", f"# git commit {commit}"]
    lines += [
        f"global_step={10000 * (k + 1)}, SPS=100, eval_return={r:.2f}, eval_success_rate={s:.2f}"
        for k, (s, r) in enumerate(zip(success, returns))
    ]
    with open(os.path.join(folder, "logs", f"{name}__{seed}.log"), "w") as f:
        f.write("\n".join(lines) + "\n")


def finish(folder, names, seeds=(1, 2, 3), argv=()):
    """The records run_job writes when the runs NAME__SEED of the default matrix (with paper.py's argv) end with exit
    code 0."""
    for job in paper.make_jobs(tyro.cli(paper.Args, args=["--seeds", *map(str, seeds), *argv])):
        if job.name in names:
            with open(paper.job_path(str(folder), job, "json"), "w") as f:
                json.dump({"command": list(job.command), "exit_code": 0, "wall_time_s": 1.0, "git_commit": "a" * 40}, f)


def synthetic_runs(folder, names, seeds=(1, 2, 3), commit="a" * 40):
    rng = np.random.default_rng(0)
    for k, name in enumerate(names):
        for seed in seeds:
            success = np.clip(np.linspace(0, 0.2 * (k + 1), 8) + 0.05 * rng.random(8), 0, 1)
            write_log(folder, name, seed, commit, success, -10 + 20 * success)


def test_paper_plot_draws_each_figure_from_synthetic_logs(tmp_path, capsys):
    synthetic_runs(tmp_path, paper.FIGURES["fig3"][1])
    finish(tmp_path, paper.FIGURES["fig3"][1])
    figures = tmp_path / "figures"
    flags = ["--out", str(tmp_path), "--figures-dir", str(figures), "--reps", "50"]
    # a matrix under way: the figures with runs are drawn, the others said to be not drawn yet, the claims and cost follow
    paper_main("--plot", "--figures", "fig3", "fig4", *flags)
    printed = capsys.readouterr().out
    assert (figures / "paper_fig3.png").stat().st_size > 10_000 and not (figures / "paper_fig4.png").exists()
    assert "| mh_maddpg_no_marl | 3 |" in printed and "| P(mh_maddpg > baseline) |" in printed
    assert "git commit aaaaaaaaaaaa (12 runs)" in printed and "## What the finished runs cost" in printed
    not_drawn = "not drawn yet: no finished run of mh_matd3 (missing: mh_matd3, matd3, matd3_gr, de_matd3, seac_matd3)"
    assert not_drawn in printed
    paper_main("--plot", "--figures", "fig2", *flags)
    assert "missing: maddpg_gr, de_maddpg, seac_maddpg" in capsys.readouterr().out
    message = refused(paper_main, "--plot", "--figures", "fig4", *flags)
    assert message.startswith("paper.py: error: no finished run of fig4's mh_matd3 under")


def test_plot_cli_keeps_its_flags_and_adds_the_improvement_table(tmp_path):
    synthetic_runs(tmp_path / "a", ["maddpg", "mh_maddpg"])
    synthetic_runs(tmp_path / "b", ["matd3"])
    png = tmp_path / "out" / "c.png"
    argv = [PLOT, str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(png), "--title", "t", "--last", "3"]
    argv += ["--reference", "pf=0.788", "--names", "maddpg", "mh_maddpg", "--improvement-of", "mh_maddpg", "--reps", "100"]
    result = subprocess.run([sys.executable, *argv], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    table = result.stdout.splitlines()
    assert (
        table[2].startswith("| maddpg | 3 | ") and table[3].startswith("| mh_maddpg | 3 | ") and "matd3" not in result.stdout
    )
    # every mh_maddpg seed ends above every maddpg seed
    assert "| maddpg | 1.00 [1.00, 1.00] | 1.00 [1.00, 1.00] | better / better |" in table
    assert png.stat().st_size > 10_000


def test_final_scores_average_the_last_evaluations_and_a_bad_name_is_refused():
    seeds = {1: np.array([[1.0, 0.0, 0.0], [2.0, 4.0, 1.0], [3.0, 6.0, 0.5]]), 2: np.array([[1.0, 1.0, 0.0], [2.0, 2.0, 0.0]])}
    assert final_scores(seeds, 2).tolist() == [[1.5, 2.0, 0.5], [1.5, 1.5, 0.0]]  # cut to the shortest run first
    assert final_scores(seeds, 0).tolist() == [[1.5, 2.0, 0.5], [1.5, 1.5, 0.0]]  # 0: every evaluation (of 2)
    assert final_scores({1: seeds[1]}, 0).tolist() == [[2.0, 10 / 3, 0.5]]
    assert final_table({1: seeds}, 0, 10)[0].startswith("| algorithm | seeds | mean over training of the success rate,")
    with pytest.raises(SystemExit, match="--improvement-of nope: no such run name"):
        improvement_table({"maddpg": {1: np.zeros((2, 3))}}, "nope", 1, 10)


def test_improvement_over_a_reference_is_each_setting_against_it(tmp_path):
    ramp = lambda level: {s: np.array([[t, level + s, (level + s) / 100] for t in (1, 2)]) for s in (1, 2, 3)}
    runs = {"ref": ramp(10), "low": ramp(0), "high": ramp(20)}
    over = improvement_table(runs, "ref", 1, 100, over=True)
    assert over[0].startswith("| P(setting > ref) |") and over[0].endswith("| the setting is (success / return) |")
    assert over[2:] == [
        "| low | 0.00 [0.00, 0.00] | 0.00 [0.00, 0.00] | worse / worse |",
        "| high | 1.00 [1.00, 1.00] | 1.00 [1.00, 1.00] | better / better |",
    ]
    assert improvement_table(runs, "ref", 1, 100)[2] == "| low | 1.00 [1.00, 1.00] | 1.00 [1.00, 1.00] | better / better |"
    with pytest.raises(SystemExit, match="--improvement-over nope: no such run name"):
        improvement_table(runs, "nope", 1, 10, over=True)


def test_mixing_commits_is_refused_unless_allowed(tmp_path, capsys, monkeypatch):
    synthetic_runs(tmp_path, ["maddpg"], commit="a" * 40)
    synthetic_runs(tmp_path, ["mh_maddpg"], commit="b" * 40)
    argv = [tmp_path, "--out", tmp_path / "c.png", "--reps", "50"]
    message = refused(plot_main, monkeypatch, *argv)
    assert message.startswith("plot.py: error: the logs record 2 git commits: aaaaaaaaaaaa (3 runs), bbbbbbbbbbbb (3")
    plot_main(monkeypatch, *argv, "--allow-mixed-commits")
    assert "| mh_maddpg | 3 |" in capsys.readouterr().out
    # "+dirty" counts as its base commit, and the note says how many runs were dirty
    note = check_commits({"m": {1: "c" * 40, 2: "c" * 40 + "+dirty"}}, allow_mixed=False)
    assert note == "git commit cccccccccccc (2 runs), 1 of them with uncommitted changes (+dirty)"


def tb_summary_main(monkeypatch, *argv):
    monkeypatch.setattr(sys, "argv", ["tb_summary.py", *map(str, argv)])
    return tb_summary.main()


def test_tb_summary_window_is_the_median_pooled_over_runs(tmp_path, capsys, monkeypatch):
    """The study's rules read one number off the logs: the median of a tag over a window of steps, pooled over runs."""
    from torch.utils.tensorboard import SummaryWriter

    values = {"run_a": [9.0, 1.0, 2.0, 3.0], "run_b": [9.0, 4.0, 5.0, 9.0]}  # steps 0, 100, 200, 300
    for name, series in values.items():
        with SummaryWriter(tmp_path / name) as writer:
            for k, v in enumerate(series):
                writer.add_scalar("mh/median_gap", v, 100 * k)
    tb_summary_main(monkeypatch, tmp_path / "run_*", "--tags", "mh/median_gap", "--window", "100", "200")
    assert "median 3 over 4 values at steps 100..200" in capsys.readouterr().out  # of 1, 2, 4, 5
    message = refused(tb_summary_main, monkeypatch, tmp_path / "run_*", "--tags", "mh/alpha", "--window", "100", "200")
    assert message == "tb_summary.py: error: no mh/alpha logged at steps 100..200 in those runs"


def test_tb_summary_reads_only_the_newest_folder_of_a_redone_run(tmp_path, capsys, monkeypatch):
    from torch.utils.tensorboard import SummaryWriter

    values = {"flocking_v0__mh__1__100": [7.0], "flocking_v0__mh__1__200": [1.0], "flocking_v0__mh__2__150": [3.0]}
    for name, series in values.items():  # seed 1 was interrupted at time 100 and redone at 200
        with SummaryWriter(tmp_path / name) as writer:
            writer.add_scalar("mh/alpha", series[0], 100)
    tb_summary_main(monkeypatch, tmp_path / "*__mh__*", "--tags", "mh/alpha", "--window", "0", "200")
    printed = capsys.readouterr().out
    assert "median 2 over 2 values" in printed  # of 1 and 3: the interrupted run's 7 is left out
    assert "left out, an older folder of the same run" in printed and "flocking_v0__mh__1__100" in printed


def test_commits_that_differ_only_outside_the_run_code_are_the_same_code(tmp_path):
    """A study commits its logs as it goes, so its runs record several commits of one run code; a change to a top-level
    script or the env still counts."""
    from plot import same_code

    git = lambda *a: subprocess.run(["git", *a], cwd=tmp_path, capture_output=True, text=True, check=True).stdout.strip()  # noqa: E731
    git("init", "-q")
    git("config", "user.email", "t@t")
    git("config", "user.name", "t")
    commits = []
    steps = [("maddpg.py", "x = 1\n"), ("results/a/logs/m__1.log", "log\n"), ("docs/x.md", "doc\n"), ("tests/t.py", "t\n")]
    steps += [("experiments/run.py", "r\n"), ("mh_maddpg.py", "y = 2\n"), ("flocking_env.py", "e\n")]
    for path, text in steps:
        os.makedirs(os.path.dirname(tmp_path / path), exist_ok=True)
        (tmp_path / path).write_text(text)
        git("add", "-A")
        git("commit", "-qm", path)
        commits.append(git("rev-parse", "HEAD"))
    assert same_code(commits[:5], root=tmp_path)
    assert not same_code(commits[:6], root=tmp_path)  # mh_maddpg.py changed: with no scripts named, every script counts
    assert same_code(commits[:6], {"maddpg.py"}, root=tmp_path)  # ... but no run ran it
    assert not same_code(commits[:6], {"maddpg.py", "mh_maddpg.py"}, root=tmp_path)
    assert not same_code(commits[:6], {"maddpg.py", None}, root=tmp_path)  # a run whose script is unknown
    assert not same_code(commits, {"maddpg.py"}, root=tmp_path)  # flocking_env.py changed
    (tmp_path / "experiments" / "peer_lizhi.py").write_text("p\n")
    git("add", "-A")
    git("commit", "-qm", "peer")
    peer = [commits[-1], git("rev-parse", "HEAD")]
    assert same_code(peer, {"maddpg.py"}, root=tmp_path)
    assert not same_code(peer, {"peer_lizhi.py"}, root=tmp_path)  # the peer's runs execute experiments/peer_lizhi.py
    assert not same_code([commits[0], "unrecorded"], root=tmp_path)
    assert same_code(commits[:6], set(), root=tmp_path) and not same_code(commits, set(), root=tmp_path)  # env only
    # runs compare when each script is the same at the commits of the runs that ran it, and the env at all of them
    from plot import check_commits

    scripts = {"m": {1: "maddpg.py", 2: "maddpg.py"}, "h": {1: "mh_maddpg.py", 2: "mh_maddpg.py"}}
    same = {"m": {1: commits[0], 2: commits[4]}, "h": {1: commits[5], 2: commits[5] + "+dirty"}}
    note = check_commits(same, False, scripts, root=tmp_path)
    assert "(the same code)" in note  # mh_maddpg.py changed before h ran
    assert f"{commits[5][:12]} (2 runs), {commits[0][:12]} (1 run), " in note  # one run, not "1 runs"
    for moved in ({**same, "h": {1: commits[4], 2: commits[5]}}, {**same, "h": {1: commits[5], 2: commits[6]}}):
        with pytest.raises(SystemExit, match="rerun at one commit"):  # h's own script, or the env, changed between its runs
            check_commits(moved, False, scripts, root=tmp_path)
    with pytest.raises(SystemExit, match="rerun at one commit"):  # a script not known: every script counts
        check_commits(same, False, {**scripts, "h": {1: None, 2: "mh_maddpg.py"}}, root=tmp_path)


def test_plot_reads_the_script_each_run_ran_from_its_command(tmp_path):
    from plot import load

    synthetic_runs(tmp_path, ["maddpg"], seeds=(1,))
    path = tmp_path / "logs" / "mh_x__1.log"
    path.write_text("/v/bin/python /repo/mh_maddpg.py --seed 1 --no-cuda --exp-name mh_x\n# git commit abc\n")
    path.write_text(path.read_text() + "global_step=10000, SPS=1, eval_return=1.00, eval_success_rate=0.50\n")
    (tmp_path / "logs" / "odd__1.log").write_text("echo hi\nglobal_step=10, SPS=1, eval_return=1.00, eval_success_rate=0.50\n")
    _, commits, scripts = load([tmp_path])
    assert scripts == {"maddpg": {1: "maddpg.py"}, "mh_x": {1: "mh_maddpg.py"}, "odd": {1: None}}
    assert commits["mh_x"] == {1: "abc"} and commits["odd"] == {1: "unrecorded"}


def test_the_matrix_runs_on_the_paper_difficulty_preset_by_default():
    lines = [shlex.join(job.command) for job in paper.make_jobs(tyro.cli(paper.Args, args=["--figures", "fig2"]))]
    assert lines and all(line.endswith('--env-kwargs \'{"n_agents": 8, "sensing_radius": 0.6}\'') for line in lines)
    assert json.loads(paper.PAPER_DIFFICULTY) == {"n_agents": 8, "sensing_radius": 0.6}


def test_claim_scores_agree_with_a_hand_computation():
    steps = [50, 100, 150, 200, 250, 300]
    success = {1: [0.0, 0.2, 0.4, 0.5, 0.3, 0.6], 2: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1], 3: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]}
    seeds = {s: np.array([[t, 10 * v, v] for t, v in zip(steps, values)]) for s, values in success.items()}
    score = lambda name, column=claims.SUCCESS: claims.scores(seeds, name, column, last=2).tolist()
    assert score("final") == pytest.approx([0.45, 0.1, 0.45]) and score("margin") == score("final")
    assert score("final", claims.RETURN) == pytest.approx([4.5, 1.0, 4.5])
    assert score("auc") == pytest.approx([2.0 / 6, 0.1, 1.5 / 6])
    assert score("early_auc") == pytest.approx([0.1, 0.1, 0.05])  # steps <= 100, a third of 300
    assert score("gain") == pytest.approx([0.45, 0.0, 0.45])
    # steps 200, 250, 300 (> 150): 0.5, 0.3, 0.6 lie off their line by (1, -2, 1) / 6 of the second difference 0.5;
    # a straight line, however steep, is not unstable
    assert score("instability") == pytest.approx([4 * 0.5 / 6 / 3, 0.0, 0.0], abs=1e-12)
    with pytest.raises(ValueError, match="unknown score"):
        claims.scores(seeds, "nope", claims.SUCCESS, 2)


def test_a_part_is_judged_by_its_probability_of_improvement_and_a_claim_by_its_parts():
    assert [verdict(0.6, 0.9), verdict(0.1, 0.4), verdict(0.5, 0.5), verdict(0.3, 0.5), verdict(0.5, 0.9)] == [
        "better",
        "worse",
        "equal",
        "inconclusive",
        "inconclusive",
    ]
    assert verdict(1.0, 1.0, seeds=2) == "too few seeds"
    ramp = lambda level: {s: np.array([[t, level + s, (level + s) / 100] for t in (1, 2, 3)]) for s in (1, 2, 3, 4, 5)}
    runs = {"high": ramp(50), "low": ramp(0), "mid": ramp(0.5), "zero": {s: np.zeros((3, 3)) for s in (1, 2, 3)}}
    runs["nan"] = {s: np.full((3, 3), np.nan) for s in (1, 2, 3)}
    judge = lambda a, b, score="final": claims.judge_part(runs, claims.Part(score, claims.SUCCESS, a, b), 1, 200)
    assert judge("high", "low") == ("P(A > B) = 1.00 [1.00, 1.00]", "supported")  # every seed above every seed
    assert judge("low", "high")[1] == "not supported"
    assert judge("zero", "zero")[1] == "not supported"  # a tie is not a win
    assert judge("mid", "low")[0].startswith("P(A > B) = 0.60 [")  # 1.5..5.5 against 1..5: 15 of 25 pairs
    assert judge("mid", "low")[1] == "inconclusive"
    assert judge("nan", "low") == ("no values (NaN)", "inconclusive")
    assert judge("high", "low", "margin") == ("IQM gap +0.50 [+0.48, +0.52] (needs >= 0.1)", "supported")
    assert judge("mid", "low", "margin")[1] == "not supported"  # a gap of half a point
    edge = {n: {s: np.array([[1, 0, v]]) for s in (1, 2, 3)} for n, v in (("a", 0.7), ("b", 0.6))}
    # 0.7 - 0.6 is 0.0999... in floats: a gap of exactly 10 points is at or above the margin
    assert claims.judge_part(edge, claims.Part("margin", claims.SUCCESS, "a", "b"), 1, 50)[1] == "supported"
    wide = {"a": {s: np.array([[1, 0, v]]) for s, v in enumerate([0.0, 0.3, 0.6, 0.9, 1.0])}, "b": ramp(0)}
    assert claims.judge_part(wide, claims.Part("margin", claims.SUCCESS, "a", "b"), 1, 200)[1] == "inconclusive"
    assert claims.judge_claim(["supported", "supported"]) == "supported"
    assert claims.judge_claim(["supported", "inconclusive"]) == "inconclusive"
    assert claims.judge_claim(["inconclusive", "not supported", "supported"]) == "not supported"


def test_a_claim_is_not_judged_on_missing_runs_too_few_seeds_or_different_horizons():
    run = lambda end: np.array([[t, 0.0, 0.0] for t in range(10, end + 1, 10)])
    runs = {"a": {s: run(300) for s in (1, 2, 3)}, "b": {s: run(300) for s in (1, 2, 3)}, "two": {1: run(300), 2: run(300)}}
    runs["cut"] = {1: run(300), 2: run(150), 3: run(300)}
    assert claims.unjudgeable(runs, ["a", "b"]) is None
    assert claims.unjudgeable(runs, ["a", "nope"]) == "no logs of nope"
    assert claims.unjudgeable(runs, ["a", "two"]) == "fewer than 3 seeds: two (2)"
    assert claims.unjudgeable(runs, ["a", "cut"]) == "runs end at different steps: a 300, cut 150/300"


def test_bootstrap_intervals_are_seeded_per_key_and_leave_numpy_alone():
    rng = np.random.default_rng(1)
    x, y = rng.random((5, 1)), rng.random((5, 1))
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    first = interval_estimates({"x": x}, iqm_and_mean, reps=300)[1]["x"]
    again = interval_estimates({"y": y, "x": x}, iqm_and_mean, reps=300)[1]["x"]  # another key asked first
    assert np.array_equal(first, again) and first[0, 0] < first[1, 0]
    assert np.array_equal(np.random.get_state()[1], before)  # the caller's random stream is untouched


def test_the_docs_list_every_claim_as_the_code_judges_it():
    docs = open(os.path.join(ROOT, "docs", "results.md")).read()
    for line in claims.rules_table():
        assert line in docs, line


def test_every_claim_compares_configurations_of_its_own_figure():
    for figure, claim_list in claims.CLAIMS.items():
        for words, parts in claim_list:
            assert parts, words
            for part in parts:
                assert {part.a, part.b} <= set(paper.FIGURES[figure][1]), (figure, words)
                assert part.score in claims.SCORES and part.column in (claims.SUCCESS, claims.RETURN)
    assert sum(len(claim_list) for claim_list in claims.CLAIMS.values()) == 12


def test_paper_plot_prints_each_claim_with_its_verdict(tmp_path, capsys):
    synthetic_runs(tmp_path, paper.FIGURES["fig3"][1])  # later names learn more: MH-MADDPG is the worst of them
    finish(tmp_path, paper.FIGURES["fig3"][1])
    argv = ["--plot", "--out", str(tmp_path), "--figures-dir", str(tmp_path / "figures"), "--reps", "100"]
    paper_main(*argv, "--figures", "fig3")
    printed = capsys.readouterr().out
    assert '**fig3: "MH-MADDPG is largely superior to the three ablations throughout training": not supported**' in printed
    assert "| MH-MADDPG > no MARL | final, return | P(A > B) = 0.00 [0.00, 0.00] | not supported |" in printed
    assert "| no help (MADDPG) > no MARL | gain, success | P(A > B) = 0.00 [0.00, 0.00] | not supported |" in printed
    paper_main(*argv, "--figures", "fig2")
    assert '**fig2: "MADDPG-GR results in poor performance": not judged** (no logs of maddpg_gr)' in capsys.readouterr().out


def test_a_run_tracked_on_wandb_is_finished_for_an_invocation_without_track_and_back(tmp_path):
    tracked, plain = (paper.make_jobs(tyro.cli(paper.Args, args=a + ["--seeds", "1"]))[0] for a in (["--track"], []))
    assert "--track" in tracked.command and tracked.name == plain.name
    synthetic_runs(tmp_path, [tracked.name], seeds=(1,))
    with open(runner.job_path(str(tmp_path), tracked, "json"), "w") as f:
        json.dump({"command": list(tracked.command), "exit_code": 0, "wall_time_s": 1.0}, f)
    assert runner.unfinished(str(tmp_path), plain) is None and runner.unfinished(str(tmp_path), tracked) is None
    longer = paper.make_jobs(tyro.cli(paper.Args, args=["--seeds", "1", "--total-timesteps", "1000"]))[0]
    assert runner.unfinished(str(tmp_path), longer) == "other flags"  # a flag that shapes the result still counts


def test_not_run_yet_groups_the_configurations_by_the_seeds_they_miss():
    # the mid-band study: the four main configurations at seeds 21-30, the others at 21-23; --plot given 21-30
    seeds = {"maddpg_gr": list(range(24, 31)), "de_maddpg": [30, 24, 25, 26, 27, 28, 29], "matd3": [30], "x": [1, 3, 4]}
    said = paper.not_run_yet(seeds)
    assert said == "18 runs of this matrix (seeds 24-30: maddpg_gr, de_maddpg; seed 30: matd3; seeds 1, 3-4: x)"
    assert paper.not_run_yet({}) == "0 runs of this matrix"


def test_paper_plot_names_each_run_it_leaves_out_and_why(tmp_path, capsys):
    names = paper.FIGURES["fig3"][1]
    synthetic_runs(tmp_path, names, seeds=(1, 2, 3, 4))
    finish(tmp_path, names, seeds=(1, 2, 3))  # seed 4: in progress (a log, no record yet)
    write_log(tmp_path, "mh_maddpg", 4, "b" * 40, [0.9, 0.9], [9.0, 9.0])  # stopped at 20k steps, another commit
    logs = tmp_path / "logs"
    (logs / "maddpg__3.log").unlink()  # a finished run whose log was deleted
    (logs / "mh_maddpg_no_marl__2.json").write_text("[]")  # a damaged record
    record = json.loads((logs / "mh_maddpg__2.json").read_text())
    (logs / "mh_maddpg__2.json").write_text(json.dumps({**record, "exit_code": -15}))
    argv = ["--plot", "--figures", "fig3", "--out", str(tmp_path), "--figures-dir", str(tmp_path / "f"), "--reps", "50"]
    paper_main(*argv)
    printed = capsys.readouterr().out
    left_out = printed.split("\n")[0]
    for run in ("mh_maddpg seed 4", "maddpg seed 4", "mh_maddpg_no_selectivity seed 4", "mh_maddpg_no_marl seed 4"):
        assert f"{run} (no record: going, or killed)" in left_out
    assert "mh_maddpg seed 2 (failed or interrupted (exit -15))" in left_out and "maddpg seed 3 (log missing)" in left_out
    assert "mh_maddpg_no_marl seed 2 (damaged record)" in left_out
    seed_5 = "seed 5: mh_maddpg, maddpg, mh_maddpg_no_selectivity, mh_maddpg_no_marl"
    assert left_out.endswith(f"; not run yet: 4 runs of this matrix ({seed_5})")
    assert "| mh_maddpg | 2 |" in printed and "| maddpg | 2 |" in printed and "| mh_maddpg_no_marl | 2 |" in printed
    assert "git commit aaaaaaaaaaaa (9 runs)" in printed
    assert "\n9 finished runs, " in printed  # the cost table counts neither the run without its log nor the others
    paper_main(*argv, "--seeds", "1")  # --seeds chooses the runs --plot reads
    printed = capsys.readouterr().out
    assert "| mh_maddpg | 1 |" in printed and "mh_maddpg seed 2 (not a run of this matrix)" in printed


def test_plot_leaves_out_a_run_that_ends_before_its_other_seeds_or_whose_log_is_gone(tmp_path, capsys, monkeypatch):
    synthetic_runs(tmp_path, ["maddpg"])
    write_log(tmp_path, "maddpg", 4, "a" * 40, [0.0, 0.0], [-9.0, -9.0])  # in progress: 2 of 8 evaluations so far
    (tmp_path / "logs" / "maddpg__5.json").write_text("{}")  # a record whose log was deleted
    plot_main(monkeypatch, tmp_path, "--out", tmp_path / "c.png", "--reps", "50")
    printed = capsys.readouterr().out
    assert "| maddpg | 3 |" in printed
    assert "left out: maddpg seed 4 ends at step 20000, its other seeds at 80000" in printed
    assert f"left out: {tmp_path}/logs/maddpg__5.log is missing (its record is there)" in printed


def test_plot_leaves_out_a_run_whose_log_lost_an_evaluation_line(tmp_path):
    from plot import complete_runs

    run = lambda steps: np.array([[t, 1.0, 1.0 if t > 100 else 0.0] for t in steps])
    full, lost = range(10, 301, 10), [t for t in range(10, 301, 10) if t != 150]
    runs = {"m": {1: run(lost), 2: run(full), 3: run(full), 4: run(full)}}
    kept, notes = complete_runs(runs)
    assert sorted(kept["m"]) == [2, 3, 4]
    lost_line = "left out: m seed 1 evaluates at other steps than its other seeds (29 evaluations, theirs 30; they"
    assert notes[0] == lost_line + " part at evaluation 15)"  # step 150, the 15th
    twice = {**runs["m"], 1: run([*full[:3], 30, *full[3:]])}  # a line written twice: the same steps, one more row
    assert sorted(complete_runs({"m": twice})[0]["m"]) == [2, 3, 4]
    assert final_scores(kept["m"], 5)[:, 0].tolist() == [280.0] * 3  # the last 5 evaluations, 260..300, of each seed


def test_paper_plot_refuses_claims_on_mixed_code_even_of_a_figure_not_drawn(tmp_path, capsys):
    synthetic_runs(tmp_path, ["mh_matd3", "matd3", "de_matd3", "seac_matd3"], commit="a" * 40)  # fig4, drawn
    synthetic_runs(tmp_path, ["maddpg"], commit="a" * 40)
    synthetic_runs(tmp_path, ["maddpg_gr", "de_maddpg", "seac_maddpg"], commit="b" * 40)  # fig2: no mh_maddpg yet
    finish(tmp_path, ["mh_matd3", "matd3", "de_matd3", "seac_matd3", "maddpg", "maddpg_gr", "de_maddpg", "seac_maddpg"])
    flags = [
        "--plot",
        "--figures",
        "fig2",
        "fig4",
        "--out",
        str(tmp_path),
        "--figures-dir",
        str(tmp_path / "f"),
        "--reps",
        "20",
    ]
    assert refused(paper_main, *flags).startswith("paper.py: error: the logs record 2 git commits")
    paper_main(*flags, "--allow-mixed-commits")
    printed = capsys.readouterr().out
    assert '**fig2: "MADDPG-GR results in poor performance": ' in printed and "std over seeds with ddof 0" in printed


def test_the_return_axis_is_symlog_linear_within_a_tenth_with_plain_labels():
    import matplotlib.pyplot as plt
    from plot import symlog_scale

    fig, ax = plt.subplots()
    ax.plot([0, 1, 2], [-0.21, 1.0, 2.65])
    symlog_scale(ax)
    assert ax.get_yscale() == "symlog" and ax.yaxis.get_transform().linthresh == 0.1
    assert [t.get_text() for t in ax.get_yticklabels()] == ["-0.2", "-0.1", "0", "0.1", "0.2", "0.5", "1", "2"]
    plt.close(fig)


def test_improvement_tables_do_not_compare_runs_of_other_horizons():
    run = lambda end, v: {s: np.array([[t, v, v] for t in range(10, end + 1, 10)]) for s in (1, 2, 3)}
    runs = {"ref": run(300, 0.5), "short": run(150, 0.9), "same": run(300, 0.1)}
    lines = improvement_table(runs, "ref", 1, 50)
    assert lines[2] == "| short | ends at step 150 | ref at 300 | not compared (other horizons) |"
    assert lines[3] == "| same | 1.00 [1.00, 1.00] | 1.00 [1.00, 1.00] | better / better |"


def test_the_cost_table_sums_the_finished_runs_records_and_their_wall_time(tmp_path):
    synthetic_runs(tmp_path, ["mh_maddpg", "maddpg", "de_maddpg"], seeds=(1, 2))
    finish(tmp_path, ["mh_maddpg", "maddpg"], seeds=(1, 2))
    t0 = 1_800_000_000  # 2027-01-15 08:00 UTC
    # mh_maddpg 1 [0, 3600] and maddpg 1 [1000, 2200] overlap; mh_maddpg 2 [7200, 12000] and maddpg 2 [12000, 13200]
    # touch: 1.0 + 1.667 hours in 2 stretches
    runs = (
        ("mh_maddpg", 1, 3600.0, 0),
        ("mh_maddpg", 2, 4800.0, 7200),
        ("maddpg", 1, 1200.0, 1000),
        ("maddpg", 2, 1200.0, 12000),
    )
    for name, seed, wall, start in runs:
        path = tmp_path / "logs" / f"{name}__{seed}.json"
        path.write_text(json.dumps({**json.loads(path.read_text()), "wall_time_s": wall, "start_time": t0 + start}))
    failed = tmp_path / "logs" / "de_maddpg__1.json"  # a failed run costs time too, but is not a finished run
    failed.write_text(json.dumps({"command": [], "exit_code": 1, "wall_time_s": 99.0, "git_commit": "a" * 40}))
    args = tyro.cli(paper.Args, args=["--out", str(tmp_path), "--seeds", "1", "2", "--workers", "2"])
    lines = paper.cost_table(args)
    assert lines[2] == "| mh_maddpg | 2 | 70.0 (60.0-80.0) | 2.33 | 78% |"
    assert lines[3] == "| maddpg | 2 | 20.0 (20.0-20.0) | 0.67 | 22% |"
    assert lines[4] == "\n4 finished runs, 3.00 run-hours: about 1.5 hours at --workers 2"
    assert (
        lines[5] == "wall time with runs going: 2.67 hours in 2 stretches, from 2027-01-15 08:00 UTC to 2027-01-15 11:40 UTC"
    )
    # a record written before start_time was kept: the stamp of the run's newest TensorBoard folder (an earlier try's
    # folder has an older one); without either, the run is left out of the wall time
    path = tmp_path / "logs" / "maddpg__2.json"
    path.write_text(json.dumps({k: v for k, v in json.loads(path.read_text()).items() if k != "start_time"}))
    for stamp in (t0 + 5000, t0 + 12000):
        os.makedirs(tmp_path / "runs" / f"flocking_v0__maddpg__2__{stamp}")
    assert paper.cost_table(args)[5] == lines[5]
    for stamp in (t0 + 5000, t0 + 12000):
        os.rename(
            tmp_path / "runs" / f"flocking_v0__maddpg__2__{stamp}", tmp_path / "runs" / f"flocking_v0__maddpg__2__x{stamp}"
        )
    assert paper.cost_table(args)[5] == (
        "wall time with runs going: 2.33 hours in 2 stretches, from 2027-01-15 08:00 UTC to 2027-01-15 11:20 UTC"
        " (1 run without a start time left out)"
    )
    (tmp_path / "logs" / "maddpg__1.log").unlink()  # a run whose log is gone is not finished: it costs nothing here
    assert paper.cost_table(args)[4] == "\n3 finished runs, 2.67 run-hours: about 1.3 hours at --workers 2"
    assert paper.cost_table(tyro.cli(paper.Args, args=["--out", str(tmp_path), "--seeds", "3"])) == ["no finished runs yet"]


def test_the_mid_band_flags_reach_their_commands():
    """--final-eval-episodes and --updates-per-step go to every run, --eta to the MH configurations only (the
    ablations are MH runs too)."""
    argv = ["--seeds", "21", "--final-eval-episodes", "256", "--eta", "0.0012", "--updates-per-step", "4"]
    jobs = paper.make_jobs(tyro.cli(paper.Args, args=argv))
    assert len(jobs) == 12
    for job in jobs:
        command = " ".join(job.command)
        assert "--final-eval-episodes 256" in command and "--updates-per-step 4" in command
        assert ("--eta 0.0012" in command) == job.name.startswith("mh_")
    assert not any("--eta" in job.command for job in paper.make_jobs(tyro.cli(paper.Args, args=["--seeds", "21"])))
    paper.check_commands(jobs[:1])


def test_paper_plot_judges_the_claims_by_the_mid_band_rules_on_their_final_evaluations(tmp_path, capsys):
    names = paper.FIGURES["fig3"][1]
    synthetic_runs(tmp_path, names)
    finish(tmp_path, names, argv=["--final-eval-episodes", "256"])
    argv = ["--plot", "--out", str(tmp_path), "--figures-dir", str(tmp_path / "figures"), "--reps", "100"]
    argv += ["--figures", "fig3", "--final-eval-episodes", "256", "--rules", "mid-band"]
    paper_main(*argv)
    printed = capsys.readouterr().out
    assert "judged by the mid-band study's rules" in printed
    claim = '**fig3: "MH-MADDPG is largely superior to the three ablations throughout training": not judged**'
    assert f"{claim} (no end-of-training evaluation" in printed
    assert "some runs have no end-of-training evaluation: the tables' final is the mean of the last" in printed
    for k, name in enumerate(names):  # the end-of-training evaluations reverse the order: MH-MADDPG now the best
        for seed in (1, 2, 3):
            with open(tmp_path / "logs" / f"{name}__{seed}.log", "a") as f:
                line = f"eval_return={9 - k:.2f}, eval_success_rate={0.9 - 0.2 * k:.2f}"
                f.write(f"final_eval: global_step=80000, episodes=256, {line}\n")
    paper_main(*argv)
    printed = capsys.readouterr().out
    assert "| MH-MADDPG > no MARL | final, return | P(A > B) = 1.00 [1.00, 1.00] | supported |" in printed
    assert "end-of-training success rate, mean +- std" in printed and "final = the end-of-training evaluation;" in printed
    assert "| mh_maddpg | 3 | 0.90 +- 0.00" in printed  # the tables read the end-of-training evaluations too
    paper_main(*argv[:-2])  # the matrix's rules: the mean of the last 5 periodic evaluations, MH-MADDPG the worst
    assert "| MH-MADDPG > no MARL | final, return | P(A > B) = 0.00 [0.00, 0.00] | not supported |" in capsys.readouterr().out
