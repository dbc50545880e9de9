"""The shared base's knobs for the factor study (issue 30): --updates-per-step K makes K updates per vector step and
--policy-frequency counts those updates, --hidden-size sets every hidden layer of every network (and the memory
estimate), --max-grad-norm clips each agent's gradient norm before every optimizer step (None: nothing), and bad values
are refused in one line. In-process: check_args and check_memory called directly, update() on hand-made minibatches, a
script's main block run with runpy, every optimizer's steps counted by torch's global optimizer hook."""

from collections import Counter, defaultdict

import pytest
import torch
import tyro
from helpers import MODULES, OPTIMIZERS, SCRIPTS, Learner, batch, fake_envs, run_main
from test_maddpg import base_args
from torch.optim.optimizer import register_optimizer_step_post_hook

import flocking_env

# 20 vector steps of 4 transitions; the updates are at vector steps 11 to 20 (global_step 44 to 80)
SHORT_RUN = ["--total-timesteps", "80", "--num-envs", "4", "--learning-starts", "40", "--batch-size", "8"]
SHORT_RUN += ["--eval-episodes", "1", "--buffer-size", "100", "--no-cuda"]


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


@pytest.mark.parametrize("name", MODULES)
def test_the_per_agent_clip_is_clip_grad_norm_on_each_agents_own_copy(name):
    module = __import__(name)
    g = torch.Generator().manual_seed(0)
    # one optimizer's parameters over two networks (a critic's weight and bias, its twin's weight), 2 agents stacked
    params = [torch.nn.Parameter(torch.zeros(shape)) for shape in ((2, 3, 4), (2, 1, 4), (2, 4, 1))]
    size = torch.tensor([10.0, 0.01])  # agent 0's gradient norm far above the limit, agent 1's below it
    grads = [torch.randn(p.shape, generator=g) * size.view(-1, 1, 1) for p in params]
    for p, grad in zip(params, grads):
        p.grad = grad.clone()
    module.clip_grad_norm_per_agent(params, None)
    assert all(torch.equal(p.grad, grad) for p, grad in zip(params, grads))  # off: untouched
    module.clip_grad_norm_per_agent(params, 1.0)
    for agent in (0, 1):
        own = [torch.nn.Parameter(p[agent].detach().clone()) for p in params]  # the agent's own separate network
        for o, grad in zip(own, grads):
            o.grad = grad[agent].clone()
        torch.nn.utils.clip_grad_norm_(own, 1.0)
        for p, o in zip(params, own):
            torch.testing.assert_close(p.grad[agent], o.grad, rtol=1e-6, atol=0)
    assert all(torch.equal(p.grad[1], grad[1]) for p, grad in zip(params, grads))  # below the limit: exactly as it was
    norm_0 = torch.linalg.vector_norm(torch.cat([p.grad[0].flatten() for p in params]))
    torch.testing.assert_close(norm_0, torch.tensor(1.0))


def agent_norms(parameters):
    """Each agent's gradient norm over its slices of parameters, per leading size (n agents; DE's global critic has 1)."""
    grads = defaultdict(list)
    for p in parameters:
        if p.grad is not None:
            grads[p.shape[0]].append(p.grad.flatten(1))
    return {size: torch.linalg.vector_norm(torch.cat(g, 1), dim=1) for size, g in grads.items()}


def clipped_update(module, max_norm):
    """One update (actors included) of a fresh learner: each optimizer's per-agent gradient norms as its step saw
    them, and how far each optimizer's networks moved (the largest change of any weight)."""
    learner = Learner(module, fake_envs())
    optimizers = [name for name in OPTIMIZERS if name in learner.parts]
    stepped = {name: [learner[net] for net in OPTIMIZERS[name] if net in learner.parts] for name in optimizers}
    before = {name: [p.detach().clone() for net in nets for p in net.parameters()] for name, nets in stepped.items()}
    norms = {}
    for name in optimizers:
        learner[name].register_step_pre_hook(
            lambda opt, *_, name=name: norms.update({name: agent_norms(opt.param_groups[0]["params"])})
        )
    learner.update(batch(), base_args(max_grad_norm=max_norm), update_actor=True)
    moved = {}
    for name, nets in stepped.items():
        after = [p.detach() for net in nets for p in net.parameters()]
        moved[name] = max((a - b).abs().max().item() for a, b in zip(after, before[name]))
    return norms, moved


@pytest.mark.parametrize("name", MODULES)
def test_max_grad_norm_clips_each_agent_before_every_optimizer_step(name):
    module = __import__(name)
    tiny = 1e-12
    norms_off, moved_off = clipped_update(module, None)
    norms, moved = clipped_update(module, tiny)
    assert norms.keys() == norms_off.keys() == {name for name in OPTIMIZERS if name in Learner(module, fake_envs()).parts}
    for optimizer, by_size in norms.items():
        for size, norm in by_size.items():
            assert (norms_off[optimizer][size] > tiny).all(), (optimizer, norms_off[optimizer])  # the limit bites
            assert (norm <= tiny).all(), (optimizer, size, norm)  # each agent's norm over all that optimizer steps
    # Adam on gradients far below its eps barely moves: the clip changed what update() does, for every optimizer
    for optimizer in moved:
        assert moved_off[optimizer] > 1e-4 and moved[optimizer] < 1e-3 * moved_off[optimizer], (optimizer, moved)


@pytest.mark.parametrize("name", MODULES)
def test_max_grad_norm_none_leaves_the_update_as_it_was(name, monkeypatch):
    module = __import__(name)
    results = []
    for no_clip_at_all in (False, True):
        if no_clip_at_all:
            monkeypatch.setattr(module, "clip_grad_norm_per_agent", lambda parameters, max_norm: None)
        learner = Learner(module, fake_envs())
        data = batch()
        for n in range(3):
            learner.update(data, base_args(max_grad_norm=None), update_actor=n % 2 == 0)
        results.append({name: [p.detach().clone() for p in net.parameters()] for name, net in learner.networks().items()})
    for net, params in results[0].items():
        assert all(torch.equal(a, b) for a, b in zip(params, results[1][net])), net


def optimizer_steps(script, argv, cwd):
    """The steps each optimizer of an in-process SHORT_RUN of script took, sorted (the critics' optimizer, which steps
    at every update, last)."""
    counts = Counter()
    handle = register_optimizer_step_post_hook(lambda optimizer, args, kwargs: counts.update([id(optimizer)]))
    cwd.mkdir()
    try:
        result = run_main(script, [*SHORT_RUN, *argv], cwd)
    finally:
        handle.remove()
    assert result.returncode == 0, result.stderr
    return sorted(counts.values())


@pytest.mark.parametrize("script", SCRIPTS)
def test_updates_per_step_makes_twice_the_optimizer_steps(script, tmp_path):
    one = optimizer_steps(script, ["--policy-frequency", "1"], tmp_path / "one")
    two = optimizer_steps(script, ["--policy-frequency", "1", "--updates-per-step", "2"], tmp_path / "two")
    assert len(one) >= 2 and one == [10] * len(one) and two == [20] * len(one), (one, two)


@pytest.mark.parametrize("script", SCRIPTS)
def test_policy_frequency_counts_updates_not_vector_steps(script, tmp_path):
    # one update per vector step: updates 11 to 20 are the vector steps, the actors move at 12, 15 and 18 (as before K)
    *actors, critics = optimizer_steps(script, ["--policy-frequency", "3"], tmp_path / "one")
    assert critics == 10 and actors and actors == [3] * len(actors), (actors, critics)
    # two per vector step: updates 21 to 40, the actors move at 21, 24, ..., 39: 7 (counting vector steps would give 6)
    *actors, critics = optimizer_steps(script, ["--policy-frequency", "3", "--updates-per-step", "2"], tmp_path / "two")
    assert critics == 20 and actors == [7] * len(actors), (actors, critics)


@pytest.mark.parametrize("script", SCRIPTS)
def test_hidden_size_sets_every_hidden_layer_of_every_network(script, tmp_path):
    result = run_main(script, [*SHORT_RUN, "--hidden-size", "32", "--save-model"], tmp_path)
    assert result.returncode == 0, result.stderr  # the targets too: loading the online weights into them needs 32
    (model,) = tmp_path.glob("runs/*/*.cleanrl_model")
    checkpoint = torch.load(model, weights_only=True)
    networks = {name: state for name, state in checkpoint.items() if name not in ("signature", "args")}
    assert {"actor", "qf1"} <= networks.keys()
    for name, state in networks.items():
        first, second, last = sorted({key.split(".")[0] for key in state if key.startswith("fc")})  # fc3 or fc_mu last
        assert state[f"{first}.weight"].shape[-1] == 32 and state[f"{first}.bias"].shape[-1] == 32, name
        assert state[f"{second}.weight"].shape[-2:] == (32, 32) and state[f"{second}.bias"].shape[-1] == 32, name
        assert state[f"{last}.weight"].shape[-2] == 32, name


@pytest.mark.parametrize("name", MODULES)
def test_the_memory_estimate_counts_the_hidden_size(name, monkeypatch):
    module = __import__(name)
    config = flocking_env.FlockingConfig.from_kwargs()
    envs = fake_envs(config.n_agents, config.obs_dim, 2)
    with torch.device("meta"):  # counted, not allocated
        critic, actor = (sum(p.numel() for p in net(envs, 4096).parameters()) for net in (module.QNetwork, module.Actor))
    networks = 4 * 5 * (2 * critic + actor) / 2**30  # check_memory's weights, targets, gradients and Adam moments
    monkeypatch.setattr(flocking_env, "machine_memory", lambda: 2**30)
    args = ["--buffer-size", "1000", "--no-cuda"]
    module.check_memory(tyro.cli(module.Args, args=args), torch.device("cpu"))  # 64 wide: fits 1 GiB
    with pytest.raises(SystemExit) as exit_info:
        module.check_memory(tyro.cli(module.Args, args=[*args, "--hidden-size", "4096"]), torch.device("cpu"))
    assert f"networks {networks:.1f} GiB" in exit_info.value.code and networks > 1, exit_info.value.code


@pytest.mark.parametrize("name", MODULES)
def test_bad_values_of_the_new_flags_are_refused_in_one_line(name):
    module = __import__(name)
    for flag, value, message in [
        ("--updates-per-step", "0", "must be > 0, got 0"),
        ("--updates-per-step", "-2", "must be > 0, got -2"),
        ("--hidden-size", "0", "must be > 0, got 0"),
        ("--hidden-size", "-1", "must be > 0, got -1"),
        ("--max-grad-norm", "0", "must be > 0, got 0.0"),
        ("--max-grad-norm", "-1", "must be > 0, got -1.0"),
        ("--max-grad-norm", "inf", "must be a finite number, got inf"),
        ("--max-grad-norm", "nan", "must be a finite number, got nan"),
    ]:
        assert refusal(module, [flag, value]) == f"{flag} {message}"
    assert refusal(module, ["--updates-per-step", "0", "--hidden-size", "0", "--max-grad-norm", "-1"]) == (
        "--updates-per-step must be > 0, got 0; --hidden-size must be > 0, got 0; --max-grad-norm must be > 0, got -1.0"
    )
    accepts(module, ["--updates-per-step", "3", "--hidden-size", "1", "--max-grad-norm", "1e-9"])
    accepts(module, ["--max-grad-norm", "None"])


@pytest.mark.parametrize("name", MODULES)
def test_the_policy_frequency_check_counts_updates(name):
    module = __import__(name)
    run = ["--total-timesteps", "1000", "--num-envs", "4", "--learning-starts", "200"]  # vector steps 51 to 250 update
    assert refusal(module, [*run, "--policy-frequency", "251"]) == (
        "--policy-frequency (251) falls on none of the 200 updates: no actor would move"
    )
    accepts(module, [*run, "--policy-frequency", "251", "--updates-per-step", "2"])  # updates 101 to 500
    accepts(module, [*run, "--policy-frequency", "500", "--updates-per-step", "2"])
    assert refusal(module, [*run, "--policy-frequency", "501", "--updates-per-step", "2"]) == (
        "--policy-frequency (501) falls on none of the 400 updates: no actor would move"
    )
    last = ["--total-timesteps", "1000", "--num-envs", "4", "--learning-starts", "996"]  # vector step 250 alone updates
    assert refusal(module, [*last, "--policy-frequency", "499"]).startswith("--policy-frequency (499) falls on none of the 1 ")
    accepts(module, [*last, "--policy-frequency", "499", "--updates-per-step", "2"])  # updates 499 and 500
    assert refusal(module, [*last, "--policy-frequency", "7", "--updates-per-step", "2"]) == (
        "--policy-frequency (7) falls on none of the 2 updates: no actor would move"
    )
