"""Bad files and bad numbers, for every algorithm script: --load-model on a damaged or foreign file exits with one
line naming the file and the fault (NaN weights included), a model of other env kwargs loads with a one-line note,
--save-model writes atomically, and a non-finite loss stops the run at once with one line (step, agent, quantity) after
flushing the logs, keeping the last finite weights."""

import io
import json
import os
import pickle
import random

import pytest
import torch
import tyro
from helpers import SCRIPTS, TINY, Learner, batch, eval_lines, fake_envs, run, run_main
from test_maddpg import base_args


def script_parts(script, argv=()):
    """A script's module, parsed args, envs and networks dict, built as its main block builds them."""
    module = __import__(script[: -len(".py")])
    args = tyro.cli(module.Args, args=["--no-cuda", *argv])
    envs = module.make_env(args, 1, 0)
    learner = Learner(module, envs)
    networks = {name: net for name, net in learner.networks().items() if "target" not in name}
    return module, args, envs, networks


def load_error(script, path, argv=()):
    """The one-line message with which load_checkpoint exits on path."""
    module, args, envs, networks = script_parts(script, argv)
    with pytest.raises(SystemExit) as exit_info:
        module.load_checkpoint(str(path), networks, args, envs, torch.device("cpu"))
    message = exit_info.value.code
    assert isinstance(message, str) and "\n" not in message, message
    assert message.startswith(f"{script}: error: --load-model {path}: "), message
    return message


class NotWeights:
    """Anything torch.load(weights_only=True) must refuse to unpickle."""


class Payload:
    """A pickle that would run code when loaded."""

    def __reduce__(self):
        return (print, ("this must never print",))


@pytest.fixture(scope="module")
def saved_models(tmp_path_factory):
    """A good model of every script (4 flocking agents), saved in-process."""
    folder = tmp_path_factory.mktemp("models")
    paths = {}
    for script in SCRIPTS:
        module, args, envs, networks = script_parts(script)
        paths[script] = folder / f"{script}.cleanrl_model"
        module.save_checkpoint(str(paths[script]), networks, args, envs)
    return paths


@pytest.mark.parametrize("script", SCRIPTS)
def test_load_model_refuses_bad_files_with_one_line(script, saved_models, tmp_path):
    good = saved_models[script].read_bytes()
    cases = {
        "empty": (b"", "empty"),
        "truncated": (good[: len(good) // 2], "truncated or corrupt"),
        "text": (b"these are not the weights you are looking for\n" * 20, "not a torch model file"),
        "bytes": (random.Random(0).randbytes(4096), "not a torch model file"),  # the unpickler's error is not a global's
        "tensor": (None, "not a model saved by --save-model"),
        "code": (None, "refusing to unpickle"),
    }
    for name, (content, reason) in cases.items():
        path = tmp_path / f"{name}.cleanrl_model"
        if name == "tensor":
            torch.save(torch.zeros(3), path)
        elif name == "code":
            torch.save({"signature": {}, "actor": NotWeights()}, path)
        else:
            path.write_bytes(content)
        assert reason in load_error(script, path), name


@pytest.mark.parametrize("script", SCRIPTS)
def test_an_unreadable_model_file_is_refused_in_one_line(script, saved_models, monkeypatch):
    # as root every file is readable, so the refusal of open() is what stands in for a file without read permission
    module = __import__(script[: -len(".py")])
    real_open = open

    def refusing_open(file, *args, **kwargs):
        if str(file) == str(saved_models[script]):
            raise PermissionError(13, "Permission denied", str(file))
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(module, "open", refusing_open, raising=False)
    assert load_error(script, saved_models[script]).endswith("cannot read it (Permission denied)")


@pytest.mark.parametrize("script", SCRIPTS)
def test_load_model_refuses_weights_of_another_type_or_not_a_dict(script, saved_models, tmp_path):
    checkpoint = torch.load(saved_models[script])
    path = tmp_path / "damaged.cleanrl_model"
    torch.save(checkpoint | {"actor": 5}, path)
    assert "its weights do not fit this script's networks (" in load_error(script, path)
    # load_state_dict would cast them: complex weights lose their imaginary part (with a warning), integers load silently
    for dtype in (torch.complex64, torch.int64, torch.float64):
        actor = dict(checkpoint["actor"]) | {"fc1.weight": checkpoint["actor"]["fc1.weight"].to(dtype)}
        torch.save(checkpoint | {"actor": actor}, path)
        assert load_error(script, path).endswith(f": damaged: actor fc1.weight is {dtype}, not torch.float32")


@pytest.mark.parametrize("script", SCRIPTS)
def test_load_model_refuses_non_finite_weights(script, saved_models, tmp_path):
    checkpoint = torch.load(saved_models[script])
    for network, value in (("actor", float("nan")), ("qf1", float("inf"))):
        damaged = {name: dict(part) for name, part in checkpoint.items()}
        damaged[network]["fc1.weight"] = damaged[network]["fc1.weight"].clone()
        damaged[network]["fc1.weight"][0, 0, 0] = value
        path = tmp_path / f"{network}.cleanrl_model"
        torch.save(damaged, path)
        assert load_error(script, path).endswith(f": damaged: {network} fc1.weight holds NaN or inf")


@pytest.mark.parametrize("script", SCRIPTS)
def test_a_plain_pickle_is_refused_in_one_line_without_torch_warnings(script, tmp_path, recwarn, capsys):
    path = tmp_path / "payload.pkl"
    path.write_bytes(pickle.dumps({"signature": {}, "actor": Payload()}))
    assert load_error(script, path).endswith(": not a torch model file")  # torch reads no pickle of its own in it
    assert not recwarn.list and capsys.readouterr() == ("", "")


@pytest.mark.parametrize("script", SCRIPTS)
def test_a_model_of_other_env_kwargs_loads_with_a_note(script, saved_models, capsys):
    module, args, envs, networks = script_parts(script, ["--env-kwargs", json.dumps({"max_speed": 2.0, "n_agents": 4})])
    module.load_checkpoint(str(saved_models[script]), networks, args, envs, torch.device("cpu"))
    note = f"{script}: note: --load-model {saved_models[script]} was saved with other env kwargs: max_speed default -> 2.0"
    assert capsys.readouterr().out == note + "\n"
    module, args, envs, networks = script_parts(script, ["--env-kwargs", json.dumps({"n_agents": 4})])
    module.load_checkpoint(str(saved_models[script]), networks, args, envs, torch.device("cpu"))
    assert capsys.readouterr().out == ""  # the same env: no note


@pytest.mark.parametrize("script", SCRIPTS)
def test_load_model_refuses_another_script_or_environment(script, saved_models):
    other = next(s for s in SCRIPTS if s != script)
    assert f"saved by {other}, not by {script}" in load_error(script, saved_models[other])
    message = load_error(script, saved_models[script], ["--n-agents", "3"])
    assert "saved for flocking_v0 with 4 agents" in message and "this run has flocking_v0 with 3 agents" in message
    kwargs = json.dumps({"continuous_actions": True, "N": 4})
    message = load_error(script, saved_models[script], ["--env-id", "mpe2.simple_spread_v3", "--env-kwargs", kwargs])
    assert "this run has mpe2.simple_spread_v3" in message


@pytest.mark.parametrize("script", SCRIPTS)
def test_a_good_model_loads_into_fresh_networks(script, saved_models):
    module, args, envs, networks = script_parts(script)
    for network in networks.values():
        for p in network.parameters():
            p.data.zero_()
    module.load_checkpoint(str(saved_models[script]), networks, args, envs, torch.device("cpu"))
    saved = torch.load(saved_models[script])
    for name, network in networks.items():
        for key, tensor in network.state_dict().items():
            assert torch.equal(tensor, saved[name][key]), (name, key)


@pytest.mark.parametrize("script", SCRIPTS)
def test_save_is_atomic(script, saved_models, tmp_path, monkeypatch):
    module, args, envs, networks = script_parts(script)
    path = tmp_path / "model.cleanrl_model"
    path.write_bytes(saved_models[script].read_bytes())
    before = path.read_bytes()

    real_save = torch.save

    def interrupted_save(obj, f):
        buffer = io.BytesIO()
        real_save(obj, buffer)
        f.write(buffer.getvalue()[:100])  # half-written, then the process is interrupted
        raise KeyboardInterrupt

    monkeypatch.setattr(module.torch, "save", interrupted_save)
    with pytest.raises(KeyboardInterrupt):
        module.save_checkpoint(str(path), networks, args, envs)
    assert path.read_bytes() == before  # the good model is untouched
    assert os.listdir(tmp_path) == ["model.cleanrl_model"]  # and no temporary file is left behind


@pytest.mark.parametrize("script", SCRIPTS)
def test_a_damaged_model_through_the_command_line(script, saved_models, tmp_path):
    broken = tmp_path / "broken.model"
    broken.write_bytes(saved_models[script].read_bytes()[:-200])
    result = run(script, "--eval-only", "--load-model", str(broken), "--no-cuda", cwd=tmp_path, timeout=120)
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
    (line,) = result.stderr.strip().splitlines()
    assert str(broken) in line and "truncated or corrupt" in line


@pytest.mark.parametrize("module_name", [s[: -len(".py")] for s in SCRIPTS])
def test_a_nan_reward_stops_the_update_before_any_step(module_name):
    learner = Learner(__import__(module_name), fake_envs())
    data = batch()
    rewards = data.rewards.clone()
    rewards[1, 3] = float("nan")
    before = {name: [p.clone() for p in net.parameters()] for name, net in learner.networks().items()}
    # agent 1's critic loss, or the loss of a critic all agents share (de_*.py's global critic)
    with pytest.raises(FloatingPointError, match=r"non-finite losses/qf1_loss (of agent 1|\(shared by all agents\)) \(nan\)"):
        learner.update(data._replace(rewards=rewards), base_args(), update_actor=True)
    for name, net in learner.networks().items():
        assert all(torch.isfinite(p).all() for p in net.parameters()), name
        if "actor" not in name:  # the actors may have stepped on their finite loss; nothing else has
            assert all(torch.equal(p, q) for p, q in zip(before[name], net.parameters())), name


@pytest.mark.parametrize("script", SCRIPTS)
def test_a_nan_reward_stops_the_run_with_one_line(script, tmp_path):
    argv = [*TINY, "--env-id", "nan_reward_env", "--env-kwargs", json.dumps({"nan_after": 30}), "--save-model"]
    result = run_main(script, argv, tmp_path)  # in-process: tests/ (nan_reward_env) is on the path
    assert result.returncode == 1
    (line,) = result.stderr.splitlines()
    assert line.startswith(f"{script}: error: non-finite losses/")
    assert "at global_step" in line and "logs flushed" in line
    assert "of agent" in line or "(shared by all agents)" in line  # de_*.py: the global critic's loss
    assert eval_lines(result.stdout) == []  # NaN rewards from step 120 on: stopped at the first update
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert any(name.startswith("events.out.tfevents") for name in os.listdir(run_dir))
    (model,) = run_dir.glob("*.cleanrl_model")
    assert str(model.relative_to(tmp_path)) in line
    saved = torch.load(model)
    assert saved["signature"]["algorithm"] == script
    for name, state in saved.items():
        if isinstance(state, dict) and name not in ("signature", "args"):
            assert all(torch.isfinite(t).all() for t in state.values()), name
