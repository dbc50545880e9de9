"""Every algorithm script as a user runs it: one subprocess smoke run on the flocking env (exit code, files written)
compared with the same run made in-process (determinism), reloading its model, mpe2, bad arguments (one subprocess a
script, the matrix in-process) and a short run that must learn (beat the random policy). Runs other than the
subprocess ones go through helpers.run_main, the script's main block in this process, to skip the imports' seconds."""

import functools
import importlib
import json
import os
import re
import sys

import numpy as np
import pytest
import torch
import tyro
from helpers import SCRIPTS, TINY, eval_lines, run, run_main

import flocking_env

MH_SCRIPTS = [s for s in SCRIPTS if s.startswith("mh_")]
TD3_SCRIPTS = [s for s in SCRIPTS if s.endswith("matd3.py") or s.startswith("de_")]  # the scripts with TD3's noise


def evaluations(stdout):
    """Every evaluation line a run printed (the periodic ones and any other with an eval_return), without the
    speed, which differs from run to run."""
    return [re.sub(r"SPS=\d+, ", "", line) for line in stdout.splitlines() if "eval_return=" in line]


def one_line_error(result):
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "error" in result.stderr, result.stderr


@pytest.mark.parametrize("script", SCRIPTS)
def test_smoke_flocking_save_reload_and_same_seed_same_run(script, tmp_path):
    """One run through a subprocess (its exit code, logs, GIFs and model) and the same run in-process: the same
    evaluations and the same saved networks, bit for bit; then the saved model reloaded for evaluation only."""
    argv = [*TINY, "--seed", "3", "--save-model", "--capture-video"]
    (tmp_path / "process").mkdir()
    (tmp_path / "in_process").mkdir()
    result = run(script, *argv, cwd=tmp_path / "process")
    assert result.returncode == 0, result.stderr
    assert [int(step) for step, _, _ in eval_lines(result.stdout)] == [300, 600]
    same = run_main(script, argv, tmp_path / "in_process")
    assert same.returncode == 0, same.stderr
    assert evaluations(same.stdout) == evaluations(result.stdout) and len(evaluations(result.stdout)) >= 2
    models = []
    for folder in (tmp_path / "process", tmp_path / "in_process"):
        (run_dir,) = (folder / "runs").iterdir()
        assert any(name.startswith("events.out.tfevents") for name in os.listdir(run_dir))
        assert len(list((folder / "videos").rglob("*.gif"))) == 2
        models.append(run_dir / f"{script[:-3]}.cleanrl_model")
        assert models[-1].is_file()
    saved, saved_again = (torch.load(model) for model in models)
    assert saved.keys() == saved_again.keys() and saved["signature"] == saved_again["signature"]
    networks = [name for name, part in saved.items() if name not in ("signature", "args")]
    assert "actor" in networks
    for name in networks:
        assert saved[name].keys() == saved_again[name].keys(), name
        for key, tensor in saved[name].items():
            assert torch.equal(tensor, saved_again[name][key]), (name, key)
    model = str(models[0])
    reload = ["--eval-only", "--load-model", model, "--eval-episodes", "4", "--seed", "3", "--no-cuda"]
    reloaded = run_main(script, reload, tmp_path)  # the same evaluation episodes as the run's
    assert reloaded.returncode == 0, reloaded.stderr
    final_return = float(eval_lines(result.stdout)[-1][1])
    (evaluated,) = re.findall(r"^eval_only: .*eval_return=(\S+),", reloaded.stdout, re.MULTILINE)
    assert float(evaluated) == pytest.approx(final_return, abs=0.01)  # same actors, same evaluation episodes
    wrong = run_main(script, ["--eval-only", "--load-model", model, "--n-agents", "3", "--no-cuda"], tmp_path)
    one_line_error(wrong)


@pytest.mark.parametrize("script", SCRIPTS)
def test_smoke_mpe2(script, tmp_path):
    kwargs = json.dumps({"continuous_actions": True, "N": 3, "max_cycles": 25})
    argv = [*TINY, "--env-id", "mpe2.simple_spread_v3", "--env-kwargs", kwargs, "--num-envs", "2"]
    before = os.getcwd(), list(sys.argv), torch.get_num_threads(), torch.get_rng_state(), np.random.get_state()[1]
    result = run_main(script, argv, tmp_path)
    assert result.returncode == 0, result.stderr
    after = os.getcwd(), list(sys.argv), torch.get_num_threads(), torch.get_rng_state(), np.random.get_state()[1]
    assert before[:3] == after[:3] and torch.equal(before[3], after[3]) and (before[4] == after[4]).all()  # run_main restores
    assert len(eval_lines(result.stdout)) == 2 and eval_lines(result.stdout)[-1][2] == "nan"


def test_wandb_tracking_offline(tmp_path):
    result = run("maddpg.py", *TINY, "--track", cwd=tmp_path)  # run() sets WANDB_MODE=offline
    assert result.returncode == 0, result.stderr
    assert list((tmp_path / "wandb").glob("offline-run-*"))


BAD_ARGS = [
    ["--batch-size", "0"],
    ["--buffer-size", "-5"],
    ["--batch-size", "512", "--buffer-size", "256"],
    ["--total-timesteps", "0"],
    ["--env-id", "no_such_env_module"],
    ["--env-kwargs", "{not json"],
    ["--env-kwargs", "[1, 2]"],
    ["--env-kwargs", '{"no_such_kwarg": 1}'],
    ["--n-agents", "1"],
    ["--gamma", "1.5"],
    ["--policy-frequency", "0"],
    ["--eval-only"],
    ["--load-model", "does/not/exist.pt"],
]


def check_in_process(script, argv):
    """What a script does with its arguments before training (parse, check, build the envs), without a subprocess."""
    module = importlib.import_module(script[: -len(".py")])
    with pytest.raises(SystemExit) as exit_info:
        args = tyro.cli(module.Args, args=argv)
        module.check_args(args)
        module.make_env(args, 1, 0)
    message = exit_info.value.code
    assert isinstance(message, str) and message.startswith(f"{script}: error: ") and "\n" not in message, message


@pytest.mark.parametrize("script", SCRIPTS)
@pytest.mark.parametrize("bad", BAD_ARGS, ids=lambda bad: " ".join(bad))
def test_bad_arguments_exit_with_one_line(script, bad):
    check_in_process(script, bad)


@pytest.mark.parametrize("script", SCRIPTS)
def test_bad_arguments_through_a_subprocess(script, tmp_path):
    """What only a process shows, once a script: exit code 1 and the one line on stderr, no traceback, nothing written;
    a bad argument caught by check_args does the same through the main block in-process."""
    result = run(script, "--env-kwargs", '{"no_such_kwarg": 1}', "--no-cuda", cwd=tmp_path, timeout=60)
    one_line_error(result)
    assert result.stderr.startswith(f"{script}: error: ")
    one_line_error(run_main(script, ["--batch-size", "0", "--no-cuda"], tmp_path))
    assert not (tmp_path / "runs").exists()


MH_BAD_ARGS = [
    ["--beta", "-1"],
    ["--eta", "-0.1"],
    ["--env-id", "mpe2.simple_v3", "--env-kwargs", '{"continuous_actions": true}'],  # a single agent
]


@pytest.mark.parametrize("script", MH_SCRIPTS)
@pytest.mark.parametrize("bad", MH_BAD_ARGS, ids=lambda bad: " ".join(bad))
def test_mutual_help_bad_arguments(script, bad):
    check_in_process(script, bad)


@pytest.mark.parametrize("script", TD3_SCRIPTS)
@pytest.mark.parametrize("bad", [["--noise-clip", "-1"], ["--policy-noise", "-0.1"]], ids=lambda bad: " ".join(bad))
def test_td3_bad_arguments(script, bad):
    check_in_process(script, bad)


SEAC_BAD_ARGS = [
    ["--seac-lambda", "-1"],
    ["--env-id", "mpe2.simple_speaker_listener_v4", "--env-kwargs", '{"continuous_actions": true}'],  # unlike agents
    ["--env-id", "mpe2.simple_v3", "--env-kwargs", '{"continuous_actions": true}'],  # a single agent
    ["--global-reward"],  # the shared terms learn the other agents' own rewards
]


@pytest.mark.parametrize("script", [s for s in SCRIPTS if s.startswith("seac_")])
@pytest.mark.parametrize("bad", SEAC_BAD_ARGS, ids=lambda bad: " ".join(bad))
def test_seac_bad_arguments(script, bad):
    check_in_process(script, bad)


@pytest.mark.parametrize("script", [s for s in SCRIPTS if s.startswith("de_")])
def test_de_refuses_global_reward(script):
    check_in_process(script, ["--global-reward"])


# An easy setting: 2 agents, a large target close by, no gusts.
EASY = {"target_distance_min": 1.0, "target_distance_max": 1.5, "accel_noise": 0.0, "target_radius": 0.6}
# Each script's short run, by this rule (fixed before the test's pass or fail at these lengths was looked at): the
# shortest total_timesteps, in steps of 1000, at which every one of seeds 1-3 reaches a success rate >= 0.5 at that
# length and 1000 steps later, and >= 0.25 1000 steps earlier (on this EASY env, learning_starts 2000, evaluated every
# 1000 steps up to a cap 1000 above an earlier estimate); a script with no such length under its cap (mh_matd3: seed 2
# reached 0.53 only at its cap, 13000), or not listed, runs the old 20000.
LEARNING_STEPS = {
    "de_maddpg.py": 7000,
    "de_matd3.py": 10000,
    "maddpg.py": 6000,
    "matd3.py": 9000,
    "mh_maddpg.py": 9000,
    "mh_matd3.py": 20000,
    "seac_maddpg.py": 7000,
    "seac_matd3.py": 7000,
}


@functools.cache
def random_return():
    return flocking_env.evaluate_policy(flocking_env.random_policy, 32, n_agents=2, **EASY)["return"].mean()


def short_run(script, cwd, *extra):
    """The final evaluation (return, success rate) of script's short run on EASY with seed 1, made in-process."""
    steps = LEARNING_STEPS.get(script, 20000)
    argv = ["--n-agents", "2", "--env-kwargs", json.dumps(EASY), "--total-timesteps", str(steps)]
    argv += ["--learning-starts", "2000", "--eval-frequency", str(steps), "--no-cuda", "--seed", "1", *extra]
    result = run_main(script, argv, cwd)
    assert result.returncode == 0, result.stderr
    (step, final_return, final_success) = eval_lines(result.stdout)[-1]
    assert int(step) == steps
    return float(final_return), float(final_success)


@pytest.mark.parametrize("script", SCRIPTS)
def test_short_run_learns(script, tmp_path):
    """A run as short as still separates learned from random (LEARNING_STEPS); with the actors' learning rate at
    1e-9, or update() skipped, every script fails this test."""
    final_return, final_success = short_run(script, tmp_path)
    baseline = random_return()
    # on the Markov env a random episode ends at its first failure (return about -0.6) and a success is worth about 5.5,
    # so 25% success is the binding bar; the return must beat random too
    assert final_return > baseline + 1, (final_return, baseline)
    assert final_success > 0.25
