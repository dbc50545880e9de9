"""experiments/compare.py: one configuration against others from folders of finished runs (the beta_c arm's report,
issue 31), on hand-made logs and records."""

import json
import os
import subprocess
import sys

import compare
import numpy as np
import pytest
import tyro
from helpers import ROOT

ENV = '{"n_agents": 6, "sensing_radius": 0.5}'


def write_run(folder, name, seed, level, flags=(), exit_code=0, final=True, env=ENV):
    """A run as run.py leaves it: its log (periodic success rising to level, the end-of-training one at level) and its
    record."""
    os.makedirs(os.path.join(folder, "logs"), exist_ok=True)
    command = ["python", f"/x/{name.split('_beta')[0]}.py", "--seed", str(seed), "--no-cuda", "--exp-name", name, *flags]
    command += ["--env-kwargs", env, "--final-eval-episodes", "256"]
    lines = [" ".join(command), "# git commit " + "a" * 40]
    lines += [
        f"global_step={10000 * (k + 1)}, SPS=100, eval_return={10 * s:.2f}, eval_success_rate={s:.2f}"
        for k, s in enumerate(np.linspace(0, level, 5))
    ]
    if final:
        lines.append(
            f"final_eval: global_step=50000, episodes=256, eval_return={10 * level:.2f}, eval_success_rate={level:.2f}"
        )
    with open(os.path.join(folder, "logs", f"{name}__{seed}.log"), "w") as f:
        f.write("\n".join(lines) + "\n")
    record = {"command": command, "exit_code": exit_code, "wall_time_s": 1200.0, "git_commit": "a" * 40}
    with open(os.path.join(folder, "logs", f"{name}__{seed}.json"), "w") as f:
        json.dump(record, f)


def compare_main(*argv):
    return compare.main(tyro.cli(compare.Args, args=[*argv, "--reps", "200"]))


def test_the_arm_is_judged_against_each_other_side_on_its_end_of_training_evaluation(tmp_path, capsys):
    arm, study = str(tmp_path / "arm"), str(tmp_path / "study")
    for seed in (21, 22, 23):
        write_run(arm, "mh_maddpg_beta_c", seed, 0.5 + 0.01 * seed, flags=["--eta", "0.001", "--beta", "0.3"])
        write_run(study, "maddpg", seed, 0.3 + 0.01 * seed)
        write_run(study, "mh_maddpg", seed, 0.7 + 0.01 * seed, flags=["--eta", "0.001"])
    compare_main(f"{arm}:mh_maddpg_beta_c", f"{study}:maddpg", f"{study}:mh_maddpg", "--seeds", "21", "22", "23")
    printed = capsys.readouterr().out
    a = f"mh_maddpg_beta_c ({arm})"
    assert f"| {a} > maddpg ({study}) | final, success | P(A > B) = 1.00 [1.00, 1.00] | supported |" in printed
    assert f"| {a} > mh_maddpg ({study}) | auc, success | P(A > B) = 0.00 [0.00, 0.00] | not supported |" in printed
    assert f"| {a} | 3 | 0.720 |" in printed and "| 20.0 |" in printed  # the IQM of 0.71-0.73; 1200 s a run
    assert f"- {a}: `mh_maddpg.py` --eta 0.001 --beta 0.3" in printed and "maddpg.py` the script's defaults" in printed
    assert "(256 episodes)" in printed


def test_only_finished_runs_with_an_end_of_training_evaluation_count(tmp_path, capsys):
    arm, study = str(tmp_path / "arm"), str(tmp_path / "study")
    for seed in (21, 22, 23):
        write_run(arm, "mh_maddpg_beta_c", seed, 0.9)
        write_run(study, "maddpg", seed, 0.1)
    write_run(arm, "mh_maddpg_beta_c", 22, 0.9, exit_code=1)  # failed
    write_run(study, "maddpg", 23, 0.1, final=False)  # a log without its end-of-training evaluation
    compare_main(f"{arm}:mh_maddpg_beta_c", f"{study}:maddpg", "--seeds", "21", "22", "23")
    printed = capsys.readouterr().out
    assert f"| mh_maddpg_beta_c ({arm}) | 2 |" in printed and f"| maddpg ({study}) | 2 |" in printed
    assert "| final, success | | not judged (fewer than 3 finished runs a side) |" in printed


def test_sides_of_other_environments_are_refused_in_one_line(tmp_path):
    arm, study = str(tmp_path / "arm"), str(tmp_path / "study")
    for seed in (21, 22, 23):
        write_run(arm, "mh_maddpg_beta_c", seed, 0.5)
        write_run(study, "maddpg", seed, 0.5, env='{"n_agents": 8}')
    with pytest.raises(SystemExit) as exited:
        compare_main(f"{arm}:mh_maddpg_beta_c", f"{study}:maddpg", "--seeds", "21", "22", "23")
    said = str(exited.value)
    assert said.startswith("compare.py: error: the sides' runs differ in --env-kwargs") and "\n" not in said
    for seed in (21, 22, 23):  # the same kwargs in another order are the same environment
        write_run(study, "maddpg", seed, 0.5, env='{"sensing_radius": 0.5, "n_agents": 6}')
    assert compare_main(f"{arm}:mh_maddpg_beta_c", f"{study}:maddpg", "--seeds", "21", "22", "23") == 0


@pytest.mark.parametrize(
    "argv, said",
    [
        (["{tmp}:maddpg"], "give at least two sides"),
        (["{tmp}:maddpg", "maddpg"], "'maddpg' is not FOLDER:NAME"),
        (["{tmp}:maddpg", "{tmp}/nowhere:maddpg"], "no folder"),
        (["{tmp}:maddpg", "{tmp}:mh_maddpg", "--seeds", "1", "1"], "--seeds needs at least one seed, each once"),
    ],
)
def test_bad_arguments_are_refused_in_one_line(tmp_path, argv, said):
    os.makedirs(tmp_path / "logs")
    command = [sys.executable, "experiments/compare.py", *(a.format(tmp=tmp_path) for a in argv)]
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 1 and said in done.stderr and done.stderr.count("\n") == 1
    assert done.stderr.startswith("compare.py: error:")
