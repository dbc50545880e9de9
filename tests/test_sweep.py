"""What the tester's sweep of issue 28 found in experiments/ and benchmark/ (each test fails on the code before it): a
damaged or odd log stops neither plot.py nor paper.py --plot and is named as left out; a bad flag of plot.py, paper.py,
tb_summary.py, calibrate.py or env_speed.py is refused in one line before any work; run.py leaves a run's seed and
name to the runner and runs only the training scripts."""

import importlib.util
import os
import sys

import paper
import plot
import pytest
import run
import runner
import tb_summary
import tyro
from test_paper import ROOT, finish, paper_main, plot_main, refused, synthetic_runs, write_log


def benchmark(name):
    """benchmark/NAME.py as a module (the folder is no package)."""
    spec = importlib.util.spec_from_file_location(name, os.path.join(ROOT, "benchmark", f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


calibrate, env_speed = benchmark("calibrate"), benchmark("env_speed")


def make_jobs(*argv):
    """run.py's jobs for argv (its flags, then `-- extra args`)."""
    extra = list(argv[argv.index("--") + 1 :]) if "--" in argv else []
    flags = list(argv[: argv.index("--")]) if "--" in argv else list(argv)
    return run.make_jobs(run.parser().parse_args(flags), extra)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--scripts", "maddpg.py", "--", "--seed", "5"], "extra args: --seed is the runner's to set"),
        (["--scripts", "maddpg.py", "--", "--exp-name=x"], "extra args: --exp-name is the runner's to set"),
        (["--scripts", "maddpg.py:--seed 3"], "--scripts 'maddpg.py:--seed 3': --seed is the runner's to set (--seeds)"),
        (["--scripts", "flocking_env.py"], "--scripts: no training script flocking_env.py in "),
        (["--scripts", "experiments/run.py"], "--scripts: no training script experiments/run.py in "),
    ],
)
def test_run_py_leaves_the_seed_and_the_name_to_the_runner_and_runs_only_training_scripts(argv, message):
    assert refused(make_jobs, *argv).startswith(f"run.py: error: {message}")


def test_run_py_names_a_run_by_its_own_exp_name_in_either_form():
    (job,) = make_jobs("--scripts", "maddpg.py:--exp-name=mine", "--seeds", "1")
    assert job.name == "mine"


def damaged_logs(folder):
    """Three runs of maddpg, plus what is no run's log or a damaged one: random bytes, a folder, a non-numeric seed."""
    synthetic_runs(folder, ["maddpg"])
    logs = folder / "logs"
    (logs / "maddpg__4.log").write_bytes(bytes(range(256)) * 8)  # not UTF-8, no evaluation line
    (logs / "maddpg__5.log").mkdir()
    (logs / "maddpg__x.log").write_text((logs / "maddpg__1.log").read_text())


def test_plot_reads_around_damaged_logs_and_names_the_runs_it_leaves_out(tmp_path, monkeypatch, capsys):
    damaged_logs(tmp_path)
    runs, _, _ = plot.load([tmp_path])
    assert sorted(runs["maddpg"]) == [1, 2, 3]
    plot_main(monkeypatch, tmp_path, "--out", tmp_path / "c.png", "--reps", "20")
    printed = capsys.readouterr().out
    assert f"left out: {tmp_path / 'logs' / 'maddpg__4.log'} has no evaluation line (not evaluated yet, or damaged)" in printed
    assert "| maddpg | 3 |" in printed


def test_paper_plot_names_a_finished_run_whose_log_holds_no_evaluation_or_is_a_folder(tmp_path, capsys):
    names = paper.FIGURES["fig3"][1]
    synthetic_runs(tmp_path, names)
    finish(tmp_path, names)
    (tmp_path / "logs" / "maddpg__1.log").write_bytes(bytes(range(256)) * 8)
    (tmp_path / "logs" / "maddpg__2.log").unlink()
    (tmp_path / "logs" / "maddpg__2.log").mkdir()
    paper_main("--plot", "--figures", "fig3", "--seeds", "1", "2", "3", "--out", str(tmp_path), "--figures-dir", str(tmp_path))
    left_out = capsys.readouterr().out.split("\n")[0]
    assert "maddpg seed 1 (no evaluation line in its log)" in left_out and "maddpg seed 2 (log missing)" in left_out
    assert runner.unfinished(str(tmp_path), paper.make_jobs(paper.Args(seeds=(2,), configs=("maddpg",)))[0]) == "log missing"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--reps", "0"], "--reps must be >= 1 and --last >= 0, got 0 and 5"),
        (["--last", "-1"], "--reps must be >= 1 and --last >= 0, got 2000 and -1"),
        (["--reference", "pf"], "--reference takes LABEL=SUCCESS_RATE, a rate in [0, 1]: pf"),
        (["--reference", "pf=nan"], "--reference takes LABEL=SUCCESS_RATE, a rate in [0, 1]: pf=nan"),
        (["--out", "c.txt"], "c.txt: a figure's file name ends in one of "),
        (["--out", "f/c.png"], "cannot write the figure f/c.png: "),
        (["--names", "nosuch"], "--names: no runs of nosuch (have: maddpg)"),
        (["--names", "maddpg", "--out", "d.png"], "cannot write the figure d.png: a folder is there"),
    ],
)
def test_plot_refuses_a_bad_flag_in_one_line_before_any_work(argv, message, tmp_path, monkeypatch):
    synthetic_runs(tmp_path, ["maddpg"])
    (tmp_path / "f").write_text("")
    (tmp_path / "d.png").mkdir()
    monkeypatch.chdir(tmp_path)
    argv = [tmp_path, *(["--out", "c.png"] if "--out" not in argv else []), *argv]
    assert refused(plot_main, monkeypatch, *argv).startswith(f"plot.py: error: {message}")


def test_plot_refuses_folders_without_logs_in_its_own_format(tmp_path, monkeypatch):
    message = refused(plot_main, monkeypatch, tmp_path / "nowhere", "--out", tmp_path / "c.png")
    assert message == f"plot.py: error: no evaluation logs under {tmp_path / 'nowhere'}/logs"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--last", "-1"], "--last must be >= 0, --reps and --slurm-timeout-min >= 1, got -1, 2000 and 240"),
        (["--reps", "0"], "--last must be >= 0, --reps and --slurm-timeout-min >= 1, got 5, 0 and 240"),
        (["--slurm-timeout-min", "0"], "--last must be >= 0, --reps and --slurm-timeout-min >= 1, got 5, 2000 and 0"),
        (["--env-kwargs", '{"n_agents": 1}'], "--env-kwargs: n_agents must be an integer >= 2, got 1"),
        (["--env-kwargs", '{"bogus": 1}'], "--env-kwargs: unknown flocking_env argument(s) ['bogus']"),
        (  # below the scripts' --learning-starts: every run would fail at start, each in its own log
            ["--total-timesteps", "3000"],
            "mh_maddpg: mh_maddpg.py: error: --learning-starts (5000) leaves no update in --total-timesteps 3000"
            " (and 11 more configurations)",
        ),
    ],
)
def test_paper_refuses_what_every_run_or_the_plot_would_fail_on_in_one_line(argv, message):
    assert refused(paper_main, "--dry-run", *argv).startswith(f"paper.py: error: {message}")


def test_paper_names_a_flag_a_script_would_not_parse_by_tyros_message():
    job = paper.make_jobs(tyro.cli(paper.Args, args=["--configs", "maddpg", "--seeds", "1"]))[0]
    bad = runner.Job(job.name, job.seed, (*job.command, "--no-such-flag"))
    assert refused(paper.check_commands, [bad]) == "paper.py: error: maddpg: Unrecognized options: --no-such-flag"


def test_paper_plot_refuses_a_file_as_figures_dir_before_reading_the_runs(tmp_path):
    write_log(tmp_path, "mh_maddpg", 1, "a" * 40, [0.5], [1.0])
    (tmp_path / "f").write_text("")
    message = refused(paper_main, "--plot", "--out", str(tmp_path), "--figures-dir", str(tmp_path / "f"))
    assert (
        message
        == f"paper.py: error: cannot write the figure {tmp_path / 'f' / 'paper_fig2.png'}: {tmp_path / 'f'} is not a folder"
    )


def tb_main(monkeypatch, *argv):
    monkeypatch.setattr(sys, "argv", ["tb_summary.py", *map(str, argv)])
    return tb_summary.main()


@pytest.mark.parametrize("argv", [["--points", "0"], ["--points", "-1"], ["--window", "5", "1"]])
def test_tb_summary_refuses_no_points_and_an_empty_window(argv, tmp_path, monkeypatch):
    message = refused(tb_main, monkeypatch, tmp_path / "*", *argv)
    assert message.startswith("tb_summary.py: error: --points must be >= 1 and --window START <= END, got ")


def test_tb_summary_prints_at_most_every_logged_value(tmp_path, monkeypatch, capsys):
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(str(tmp_path / "flocking_v0__mh__1__100")) as writer:
        for step in range(3):
            writer.add_scalar("mh/alpha", step, step)
    tb_main(monkeypatch, tmp_path / "*", "--tags", "mh/alpha", "--points", str(10**6))  # 10**12 did not end before
    assert capsys.readouterr().out.split("\n")[1].split() == ["mh/alpha", "0k:", "0", "0k:", "1", "0k:", "2"]


@pytest.mark.parametrize(
    "module, argv, message",
    [
        (calibrate, ["--episodes", "0"], "--episodes must be >= 1 and --seed >= 0, got 0 and 0"),
        (calibrate, ["--seed", "-1"], "--episodes must be >= 1 and --seed >= 0, got 1000 and -1"),
        (calibrate, ["--n-agents", "1"], "--env-kwargs / --n-agents: n_agents must be an integer >= 2, got 1"),
        (calibrate, ["--env-kwargs", '{"bogus": 1}'], "--env-kwargs / --n-agents: unknown flocking_env argument(s)"),
        (calibrate, ["--episodes", str(10**12)], f"--episodes {10**12} of 4 agents at once cannot fit this machine's memory"),
        (env_speed, ["--n-agents", str(10**5)], "--n-agents 100000: 1024 environments of it cannot fit this machine's memory"),
    ],
)
def test_the_benchmarks_refuse_what_the_env_would_stop_on_in_one_line(module, argv, message, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", [f"{module.__name__}.py", *argv])
    with pytest.raises(SystemExit) as exited:
        module.main()
    assert exited.value.code == 2  # argparse's parser.error, as the benchmarks' other checks
    assert capsys.readouterr().err.splitlines()[-1].startswith(f"{module.__name__}.py: error: {message}")
