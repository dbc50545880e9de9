"""What the algorithm scripts do with arguments and runs that cannot work (issue 28): every float flag finite and in its
range, every fault of a command line in one line, the seed in numpy's range, a memory estimate that refuses a run the
machine cannot hold before anything is allocated, non-finite actions stopped before the env sees them, and a final
evaluation after the last update. In-process: check_args and check_memory called directly, and a script's main block
run with runpy (no subprocess: the process itself is not what is tested here)."""

import contextlib
import dataclasses
import json
import os
import re
import resource
import time
from types import SimpleNamespace

import pytest
import torch
import tyro
from helpers import MODULES, ROOT, SCRIPTS, run_main
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import flocking_env

SHORT = ["--learning-starts", "200", "--batch-size", "64", "--eval-episodes", "4", "--buffer-size", "1000", "--no-cuda"]


@contextlib.contextmanager
def address_space_limit(headroom=4 * 2**30):
    """Cap this process's address space a few GiB above what it maps now, so that a regressed memory check fails the
    test with an allocation error instead of running the machine out of memory."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    with open("/proc/self/statm") as f:
        mapped = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    resource.setrlimit(
        resource.RLIMIT_AS, (min(mapped + headroom, hard) if hard != resource.RLIM_INFINITY else mapped + headroom, hard)
    )
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def module_of(name):
    return __import__(name)


def refusal(module, argv):
    """The one line with which check_args exits on argv."""
    with pytest.raises(SystemExit) as exit_info:
        module.check_args(tyro.cli(module.Args, args=argv))
    message = exit_info.value.code
    script = f"{module.__name__}.py"
    assert isinstance(message, str) and message.startswith(f"{script}: error: ") and "\n" not in message, message
    return message.removeprefix(f"{script}: error: ")


def accepts(module, argv):
    module.check_args(tyro.cli(module.Args, args=argv))  # exits on a refusal: the test fails


def float_flags(module):
    return [field.name for field in dataclasses.fields(module.Args) if field.type is float]


@pytest.mark.parametrize("name", MODULES)
def test_every_float_flag_must_be_finite(name):
    module = module_of(name)
    flags = float_flags(module)
    assert {"actor_learning_rate", "gamma", "tau", "exploration_noise"} <= set(flags)
    for flag in flags:
        for value in ("nan", "inf", "-inf"):
            message = refusal(module, [f"--{flag.replace('_', '-')}", value])
            assert message == f"--{flag.replace('_', '-')} must be a finite number, got {float(value)}", message


@pytest.mark.parametrize("name", MODULES)
def test_every_fault_is_reported_in_one_line(name):
    module = module_of(name)
    argv = ["--gamma", "nan", "--batch-size", "0", "--seed", "-1", "--exploration-noise", "1e30", "--exp-name", "x/y"]
    faults = refusal(module, argv).split("; ")
    assert [fault.split()[0] for fault in faults] == ["--gamma", "--batch-size", "--seed", "--exp-name", "--exploration-noise"]


@pytest.mark.parametrize("name", MODULES)
def test_ranges_of_the_numbers(name):
    module = module_of(name)
    assert refusal(module, ["--exploration-noise", "1e30"]) == (
        "--exploration-noise must be in [0, 1] (times half the action range), got 1e+30"
    )
    for seed in (-1, 2**31, 10**20):
        assert refusal(module, ["--seed", str(seed)]) == f"--seed must be in [0, 2**31), got {seed}"
    accepts(module, ["--seed", str(2**31 - 1), "--exploration-noise", "1"])
    for flag in ("--eta", "--beta", "--seac-lambda", "--policy-noise", "--noise-clip"):
        if flag[2:].replace("-", "_") in float_flags(module):
            assert refusal(module, [flag, "-1"]) == f"{flag} must be >= 0, got -1.0"


@pytest.mark.parametrize("name", MODULES)
def test_a_run_that_could_not_train_is_refused(name):
    module = module_of(name)
    run = ["--total-timesteps", "1000", "--num-envs", "4"]  # 250 vector steps
    assert refusal(module, [*run, "--learning-starts", "1000"]) == (
        "--learning-starts (1000) leaves no update in --total-timesteps 1000"
    )
    accepts(module, [*run, "--learning-starts", "996", "--policy-frequency", "2"])  # one update, at vector step 250
    # the updates are vector steps 51 to 250; the actors move on the multiples of --policy-frequency
    assert refusal(module, [*run, "--learning-starts", "200", "--policy-frequency", "251"]) == (
        "--policy-frequency (251) falls on none of the 200 updates: no actor would move"
    )
    accepts(module, [*run, "--learning-starts", "200", "--policy-frequency", "250"])
    assert refusal(module, [*run, "--learning-starts", "996", "--policy-frequency", "3"]).startswith("--policy-frequency (3)")
    assert refusal(module, ["--policy-frequency", str(10**12)]).startswith(f"--policy-frequency ({10**12}) falls on none")
    accepts(module, ["--eval-only", "--load-model", str(ROOT / "README.md"), *run, "--learning-starts", "5000"])  # no training


@pytest.mark.parametrize("name", MODULES)
def test_names_and_env_arguments(name, tmp_path):
    module = module_of(name)
    for bad in ("x/y", "", "../up"):
        assert refusal(module, ["--exp-name", bad]).startswith("--exp-name must be a name without a path separator")
    assert refusal(module, ["--env-kwargs", "null"]) == "--env-kwargs must be a JSON dict, got null"
    message = refusal(module, ["--n-agents", "5", "--env-kwargs", '{"n_agents": 3}'])
    assert message == "--n-agents (5) conflicts with --env-kwargs' n_agents (3): give it once"
    accepts(module, ["--n-agents", "3", "--env-kwargs", '{"n_agents": 3}'])
    assert refusal(module, ["--load-model", str(tmp_path)]) == f"--load-model {tmp_path} is a folder, not a model file"
    os.mkfifo(tmp_path / "fifo")  # open() would wait for a writer
    for path in (tmp_path / "fifo", "/dev/null"):
        assert refusal(module, ["--load-model", str(path)]) == f"--load-model {path} is not a regular file"
    assert refusal(module, ["--load-model", str(tmp_path / "none")]) == f"--load-model no such file {tmp_path / 'none'}"
    assert refusal(module, ["--final-eval-episodes", "0"]) == "--final-eval-episodes must be > 0, got 0"


def memory_refusal(module, argv, memory, device="cpu", monkeypatch=None):
    """check_memory's one line on argv, with `memory` GiB of machine (and of GPU memory); None if the run fits."""
    args = tyro.cli(module.Args, args=argv)
    monkeypatch.setattr(flocking_env, "machine_memory", lambda: memory * 2**30)
    monkeypatch.setattr(torch.cuda, "get_device_properties", lambda device: SimpleNamespace(total_memory=memory * 2**30))
    try:
        module.check_memory(args, torch.device(device))
    except SystemExit as exit_info:
        message = exit_info.code
        assert isinstance(message, str) and "\n" not in message
        return message
    return None


@pytest.mark.parametrize("name", MODULES)
def test_a_run_too_big_for_the_machine_is_refused_before_allocating(name, monkeypatch):
    module = module_of(name)
    start = time.process_time()
    message = memory_refusal(module, ["--n-agents", "100000"], 24, monkeypatch=monkeypatch)
    assert time.process_time() - start < 1  # an estimate, no env or tensor built
    assert message.startswith(f"{name}.py: error: this run needs about ") and "GiB of memory" in message
    assert "but this machine has 24.0 GiB" in message
    # 30 agents and a buffer of a million transitions: 27 GiB of buffer alone
    message = memory_refusal(module, ["--n-agents", "30", "--total-timesteps", "1000000"], 24, monkeypatch=monkeypatch)
    assert "replay buffer 27.3 GiB" in message
    assert memory_refusal(module, ["--n-agents", "30"], 24, monkeypatch=monkeypatch) is None  # 300k transitions: 8 GiB
    assert memory_refusal(module, [], 1, monkeypatch=monkeypatch) is None  # the defaults fit a small machine
    # with --cuda the buffer and the networks are on the GPU: its memory is what they must fit
    big = ["--n-agents", "30", "--total-timesteps", "1000000"]
    assert "of GPU memory" in memory_refusal(module, big, 24, "cuda", monkeypatch=monkeypatch)
    assert memory_refusal(module, big, 80, "cuda", monkeypatch=monkeypatch) is None


def test_the_memory_estimate_of_another_env(monkeypatch):
    kwargs = ["--env-id", "mpe2.simple_spread_v3", "--env-kwargs", json.dumps({"continuous_actions": True, "N": 3})]
    assert memory_refusal(module_of("maddpg"), kwargs, 1, monkeypatch=monkeypatch) is None
    huge = ["--buffer-size", str(10**11), "--total-timesteps", str(10**11)]
    assert "3 agents" in memory_refusal(module_of("maddpg"), [*kwargs, *huge], 24, monkeypatch=monkeypatch)


def one_line_exit(result):
    """The message of a run that exits with one line."""
    assert result.returncode == 1, result
    (line,) = result.stderr.splitlines()
    return line


@pytest.mark.parametrize("script", SCRIPTS)
def test_main_refuses_a_huge_team_at_once(script, tmp_path):
    start = time.process_time()
    with address_space_limit():
        line = one_line_exit(run_main(script, ["--n-agents", "100000", "--no-cuda"], tmp_path))
    assert line.startswith(f"{script}: error: this run needs about "), line
    assert time.process_time() - start < 2 and not (tmp_path / "runs").exists()


@pytest.mark.parametrize("script", SCRIPTS)
def test_a_file_in_the_way_of_an_output_folder_stops_the_run_before_it_trains(script, tmp_path, monkeypatch):
    argv = [*SHORT, "--total-timesteps", "3000", "--eval-frequency", "1000"]  # a late check: 800 updates first
    steps, adam_step = [], torch.optim.Adam.step  # every script's optimizers are Adam: count their steps

    def counted(self, *args, **kwargs):
        steps.append(1)
        return adam_step(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.Adam, "step", counted)
    for folder, flags in (("videos", ["--capture-video"]), ("runs", [])):
        (tmp_path / folder).write_text("a file, not a folder")
        line = one_line_exit(run_main(script, [*argv, *flags], tmp_path))
        assert re.fullmatch(rf"{script}: error: cannot create {folder}/[^ ]+ \(Not a directory\)", line), line
        assert steps == [], f"{len(steps)} optimizer steps before the check"  # no step trained
        (tmp_path / folder).unlink()


@pytest.mark.parametrize("script", SCRIPTS)
def test_a_final_evaluation_after_the_last_update(script, tmp_path):
    # shorter than --eval-frequency: no evaluation but the final one
    argv = [*SHORT, "--total-timesteps", "300", "--eval-frequency", "1000", "--final-eval-episodes", "3"]
    result = run_main(script, argv, tmp_path)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    (final,) = [line for line in lines if line.startswith("final_eval: ")]
    assert final.startswith("final_eval: global_step=300, episodes=3, eval_return=") and ", eval_success_rate=" in final
    assert not [line for line in lines if "SPS=" in line]
    (events,) = (tmp_path / "runs").rglob("events.out.tfevents*")
    tags = EventAccumulator(str(events)).Reload().Tags()["scalars"]
    assert {"eval/final_return", "eval/final_success_rate"} <= set(tags)


@pytest.mark.parametrize("script", SCRIPTS)
def test_non_finite_actions_stop_the_run_in_one_line(script, tmp_path):
    # a finite loss, a step of 1e30: the weights stay finite, the actions do not
    argv = [*SHORT, "--total-timesteps", "400", "--eval-frequency", "1000", "--actor-learning-rate", "1e30", "--save-model"]
    message = one_line_exit(run_main(script, argv, tmp_path))
    assert message.startswith(f"{script}: error: non-finite "), message
    assert "at global_step" in message and "stopped (logs flushed" in message
    assert any((tmp_path / "runs").rglob("events.out.tfevents*"))
    # its weights are finite, so they were saved and load; evaluating them stops in one line too
    (model,) = (tmp_path / "runs").rglob("*.cleanrl_model")
    message = one_line_exit(run_main(script, ["--eval-only", "--load-model", str(model), "--no-cuda"], tmp_path))
    assert message.startswith(f"{script}: error: --load-model {model}: its actors give non-finite actions of agent ")


def test_the_eta_and_the_videos_are_printed(tmp_path):
    argv = [*SHORT, "--total-timesteps", "400", "--eval-frequency", "300", "--capture-video"]
    result = run_main("maddpg.py", argv, tmp_path)
    assert result.returncode == 0, result.stderr
    out = result.stdout
    (eta,) = [line for line in out.splitlines() if line.startswith("eta: ")]
    assert eta.startswith("eta: 100 transitions left at ") and "about " in eta
    (video,) = [line.removeprefix("video saved to ") for line in out.splitlines() if line.startswith("video saved to ")]
    assert (tmp_path / video).is_file() and video.endswith("eval_300.gif")
