"""benchmark/update_speed.py's floor (issue 29): the matrix products it records from one real update are the ones the
update makes, as torch.profiler sees them, for every script and both kinds of update, and as derived by hand for
maddpg.py. No timing is asserted (the benchmark prints the numbers)."""

import importlib
import re
import sys
from collections import Counter

import pytest
import torch
import torch.nn.functional as F
from helpers import MODULES, ROOT, batch
from torch.profiler import profile

import maddpg

sys.path.insert(0, str(ROOT / "benchmark"))
import update_speed  # noqa: E402

N, B, OBS, ACT, HIDDEN = 3, 16, 5, 2, 64  # sizes that differ from each other, so a shape names its factors


def recorded_products(name, update_actor):
    """The products update_speed records from one update of kind update_actor, and the profiler's view of the next."""
    torch.set_num_threads(1)
    step = update_speed.ScriptUpdate(importlib.import_module(name), N, OBS, ACT, update_speed.update_args())
    data = batch(N, B, OBS, ACT)
    calls = [call for call in update_speed.record(step, data, update_actor) if call.name in update_speed.PRODUCTS]
    with profile(record_shapes=True) as prof:
        step.update(data, update_actor)
    return calls, prof.events()


def shapes(calls):
    return Counter((call.name, tuple(t.shape for t in call.tensors())) for call in calls)


@pytest.mark.parametrize("update_actor", [True, False], ids=["actor", "critic-only"])
@pytest.mark.parametrize("name", MODULES)
def test_recorded_products_are_the_ones_the_profiler_sees(name, update_actor):
    calls, events = recorded_products(name, update_actor)
    aten = [(e.name.removeprefix("aten::"), e.input_shapes) for e in events if e.name.startswith("aten::")]
    profiled = Counter((op, tuple(tuple(s) for s in inputs if s)) for op, inputs in aten if op in update_speed.PRODUCTS)
    assert shapes(calls) == profiled
    other = {op for op, _ in aten if re.search("mm|mv|dot", op) and op not in update_speed.PRODUCTS}
    assert not other, f"{name} makes products the floor does not count: {other}"


def maddpg_products(update_actor):
    """maddpg.py's products derived from its update by hand: n stacked layers (n, batch, in) @ (n, in, out), a bias
    baddbmm'd in; critic fc1 as x W_x + b (baddbmm) plus a W_a (bmm); backward: a layer's input gradient
    (g @ W^T) where its input needs one, its weight gradient (x^T @ g) where its weight does."""
    n, b, o, a, h = N, B, OBS, ACT, HIDDEN

    def forward(inp, out, bias=True):
        return ("baddbmm", ((n, 1, out), (n, b, inp), (n, inp, out))) if bias else ("bmm", ((n, b, inp), (n, inp, out)))

    def input_grad(inp, out):
        return ("bmm", ((n, b, out), (n, out, inp)))

    def weight_grad(inp, out):
        return ("bmm", ((n, inp, b), (n, b, out)))

    actor = [forward(o, h), forward(h, h), forward(h, a)]
    critic = [forward(n * o, h), forward(n * a, h, bias=False), forward(h, h), forward(h, 1)]
    products = []
    if update_actor:  # eq. 3: the critics frozen, the gradient flows to the actors through the action part of fc1
        products += actor + critic + [input_grad(h, 1), input_grad(h, h), input_grad(n * a, h)]
        products += [input_grad(h, a), weight_grad(h, a), input_grad(h, h), weight_grad(h, h), weight_grad(o, h)]
    products += actor + critic + critic  # target actors and critics, then the critics
    products += [input_grad(h, 1), weight_grad(h, 1), input_grad(h, h), weight_grad(h, h)]
    products += [weight_grad(n * a, h), weight_grad(n * o, h)]  # the inputs are data: no input gradient for fc1
    return Counter(products)


@pytest.mark.parametrize("update_actor", [True, False], ids=["actor", "critic-only"])
def test_maddpg_products_are_the_hand_derived_ones(update_actor):
    calls, _ = recorded_products("maddpg", update_actor)
    expected = maddpg_products(update_actor)
    assert shapes(calls) == expected
    flop = sum(2 * count * a[0] * a[1] * a[2] * b[-1] for (_, (*_, a, b)), count in expected.items())
    assert sum(call.flop() for call in calls) == flop  # 2 x batch x rows x inner x columns per product


# Part 2: what the speed-up changed computes what it computed before -----------------------------------------------


def q_of_proposals_before(qf, observations, actions, proposals):
    """mh_*.py's q_of_proposals as it was up to commit d68dd8e: every step a new (n, k * B, hidden) tensor."""
    n, k, batch, act_dim = proposals.shape
    hidden = qf.first_layer(maddpg.joint(observations), maddpg.joint(actions))
    agents = torch.arange(n, device=proposals.device)
    own_weight = qf.fc1.weight[:, -n * act_dim :].unflatten(1, (n, act_dim))[agents, agents]
    change = torch.bmm((proposals - actions[:, None]).flatten(1, 2), own_weight)
    x = F.relu(change.unflatten(1, (k, batch)) + hidden[:, None]).flatten(1, 2)
    x = F.relu(qf.fc2(x))
    return qf.fc3(x).squeeze(-1).unflatten(1, (k, batch))


BEFORE = {"q_of_proposals": q_of_proposals_before}  # a helper the speed-up changed -> its implementation before
SPED_UP = [name for name in MODULES if any(hasattr(importlib.import_module(name), helper) for helper in BEFORE)]


@pytest.mark.parametrize("name", SPED_UP)
def test_the_sped_up_update_is_the_update_before(name, monkeypatch):
    """Six updates (both kinds) from the same weights on the same minibatch, with the helpers as they were before and
    as they are: the same logs and the same weights, to float rounding."""
    module, n = importlib.import_module(name), 4
    data, args = batch(n, 64, OBS, ACT), update_speed.update_args()
    before, after = (update_speed.ScriptUpdate(module, n, OBS, ACT, args) for _ in range(2))
    for step in range(6):
        with monkeypatch.context() as patch:
            for helper, implementation in BEFORE.items():
                if hasattr(module, helper):
                    patch.setattr(module, helper, implementation)
            torch.manual_seed(step)  # the TD3 files' target noise
            logs_before = before.update(data, step % 2 == 0)
        torch.manual_seed(step)
        logs_after = after.update(data, step % 2 == 0)
        torch.testing.assert_close(logs_after, logs_before)
    for (net, old), new in zip(before.learner.networks().items(), after.learner.networks().values()):
        torch.testing.assert_close(dict(new.named_parameters()), dict(old.named_parameters()), msg=net)


def critic_forward_before(self, x, a):
    """QNetwork.forward up to 9fddbf7: relus that return new tensors."""
    x = F.relu(self.first_layer(x, a))
    x = F.relu(self.fc2(x))
    return self.fc3(x).squeeze(-1)


def first_layer_before(self, x, a):
    """QNetwork.first_layer up to 9fddbf7: its two parts summed into a new tensor."""
    split = x.shape[-1]
    return torch.baddbmm(self.fc1.bias, x, self.fc1.weight[:, :split]) + torch.bmm(a, self.fc1.weight[:, split:])


def actor_forward_before(self, x):
    """Actor.forward up to 9fddbf7."""
    x = F.relu(self.fc1(x))
    x = F.relu(self.fc2(x))
    x = torch.tanh(self.fc_mu(x))
    return x * self.action_scale + self.action_bias


def expected_actor_forward_before(self, x):
    """mh_*.py's ExpectedActor.forward up to 9fddbf7."""
    x = F.relu(self.fc1(x))
    x = F.relu(self.fc2(x))
    x = torch.tanh(self.fc_mu(x)).unflatten(-1, self.action_scale.shape[-2:])
    return x * self.action_scale + self.action_bias


# (class, method) the in-place change of 9fddbf7 touched in every script -> the method before it
METHODS_BEFORE = {
    ("QNetwork", "forward"): critic_forward_before,
    ("QNetwork", "first_layer"): first_layer_before,
    ("Actor", "forward"): actor_forward_before,
    ("ExpectedActor", "forward"): expected_actor_forward_before,
}


@pytest.mark.parametrize("name", MODULES)
def test_the_in_place_networks_give_exactly_the_update_before(name, monkeypatch):
    """Six updates (both kinds) from the same weights on the same minibatch, with the networks' relus and fc1's sum
    as they were before 9fddbf7 and in place as now: bit for bit the same logs and weights (the same float operations
    in the same order; only where their results are written changed)."""
    module, n = importlib.import_module(name), 4
    data, args = batch(n, 64, OBS, ACT), update_speed.update_args()
    before, after = (update_speed.ScriptUpdate(module, n, OBS, ACT, args) for _ in range(2))
    for step in range(6):
        with monkeypatch.context() as patch:
            for (cls, method), implementation in METHODS_BEFORE.items():
                if hasattr(module, cls) and method in vars(getattr(module, cls)):
                    patch.setattr(getattr(module, cls), method, implementation)
            torch.manual_seed(step)
            logs_before = before.update(data, step % 2 == 0)
        torch.manual_seed(step)
        logs_after = after.update(data, step % 2 == 0)
        torch.testing.assert_close(logs_after, logs_before, rtol=0, atol=0)
    for (net, old), new in zip(before.learner.networks().items(), after.learner.networks().values()):
        torch.testing.assert_close(dict(new.named_parameters()), dict(old.named_parameters()), rtol=0, atol=0, msg=net)
