"""experiments/lizhi_make_env.py (the peer's make_env over mpe2) and experiments/peer_lizhi.py (copy, patch, run, score),
the latter with a stand-in peer: files with the real peer's interface (the lines the patch changes, its Actor, its
save names, its console line), since the peer's code is not in this repository."""

import os
import re
import subprocess
import sys
import textwrap

import lizhi_make_env
import numpy as np
import peer_lizhi
import pytest
import torch
from plot import EVAL_LINE

# the real peer's Actor (networks.py) and the lines of its main file and replay buffer that the patches replace, around a
# stand-in Runner
# with the real one's structure (agent_n with networks and optimizers, a replay buffer of buffer_* arrays, total_steps,
# noise_std, evaluate_rewards, numpy's and torch's generators used, evaluate_policy first) that trains once an episode,
# evaluates and saves its actors every 5000 steps as the peer does; STAND_IN_STOP=K:SIGNAL makes it signal itself at
# step K (a hard kill, or the SIGTERM the runner sends)
STAND_IN_NETWORKS = textwrap.dedent(
    """
    import torch
    import torch.nn as nn
    import torch.nn.functional as F


    class Actor(nn.Module):
        def __init__(self, args, agent_id):
            super(Actor, self).__init__()
            self.max_action = args.max_action
            self.fc1 = nn.Linear(args.obs_dim_n[agent_id], args.hidden_dim)
            self.fc2 = nn.Linear(args.hidden_dim, args.hidden_dim)
            self.fc3 = nn.Linear(args.hidden_dim, args.action_dim_n[agent_id])

        def forward(self, x):
            x = F.relu(self.fc1(x))
            x = F.relu(self.fc2(x))
            return self.max_action * torch.tanh(self.fc3(x))
    """
)
STAND_IN_REPLAY_BUFFER = textwrap.dedent(
    """
    import numpy as np


    class ReplayBuffer:
        def __init__(self, dims):
            self.count, self.current_size, self.buffer_size, self.batch_size = 0, 0, 20000, 8
            self.buffer_obs_n = [np.empty((20000, d)) for d in dims]

        def store_transition(self, obs_n):
            for stored, obs in zip(self.buffer_obs_n, obs_n):
                stored[self.count] = obs
            self.count, self.current_size = self.count + 1, self.current_size + 1

        def sample(self, ):
            index = np.random.choice(self.current_size, size=self.batch_size, replace=False)
            return index
    """
)
STAND_IN_MAIN = textwrap.dedent(
    """
    import argparse
    import os
    import signal
    import numpy as np
    import torch
    from make_env import make_env
    from networks import Actor
    from replay_buffer import ReplayBuffer


    class Agent:
        def __init__(self, args, agent_id):
            self.actor = Actor(args, agent_id)
            self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=1e-2)
            self.actor_pointer = 0

        def train(self, batch):
            self.actor_pointer += 1
            loss = (self.actor(batch) - torch.randn(1)).pow(2).mean()
            self.actor_optimizer.zero_grad()
            loss.backward()
            self.actor_optimizer.step()


    class Runner:
        def __init__(self, args, env_name, number, seed):
            self.args, self.env_name = args, env_name
            self.env = make_env(env_name, discrete=False)
            self.env_evaluate = make_env(env_name, discrete=False)
            args.obs_dim_n = [s.shape[0] for s in self.env.observation_space]
            args.action_dim_n = [s.shape[0] for s in self.env.action_space]
            args.max_action, args.hidden_dim = 1.0, 64
            np.random.seed(seed)
            torch.manual_seed(seed)
            self.agent_n = [Agent(args, i) for i in range(self.env.n)]
            self.replay_buffer = ReplayBuffer(args.obs_dim_n)
            self.evaluate_rewards, self.total_steps, self.noise_std = [], 0, 0.2

        def run(self):
            self.evaluate_policy()
            stop = os.environ.get("STAND_IN_STOP", "0:KILL").split(":")
            while self.total_steps < self.args.max_train_steps:
                obs_n = self.env.reset()
                for t in range(25):
                    a_n = [np.random.normal(0, self.noise_std, s.shape).clip(-1, 1) for s in self.env.action_space]
                    if t < 2:  # the env's first steps of each episode only: the test's time
                        obs_n, r_n, done_n, _ = self.env.step(a_n)
                    self.replay_buffer.store_transition(obs_n)
                    self.total_steps += 1
                    self.noise_std = max(self.noise_std - 1e-4, 0.05)
                    if self.total_steps % 25 == 0:
                        index = self.replay_buffer.sample()
                        for agent, stored in zip(self.agent_n, self.replay_buffer.buffer_obs_n):
                            agent.train(torch.tensor(stored[index], dtype=torch.float))
                    if self.total_steps % 5000 == 0:
                        self.evaluate_policy()
                    if self.total_steps == int(stop[0]):
                        os.kill(os.getpid(), getattr(signal, "SIG" + stop[1]))

        def evaluate_policy(self):
            obs_n, reward = self.env_evaluate.reset(), 0.0
            for _ in range(25):
                with torch.no_grad():
                    a_n = [a.actor(torch.tensor(o, dtype=torch.float)).numpy() for a, o in zip(self.agent_n, obs_n)]
                obs_n, r_n, _, _ = self.env_evaluate.step([a + np.random.normal(0, 0, a.shape) for a in a_n])
                reward += r_n[0]
            self.evaluate_rewards.append(reward)
            print(f"total_steps:{self.total_steps} \t evaluate_reward:{reward} \t noise_std:{self.noise_std}", flush=True)
            for i, agent in enumerate(self.agent_n):
                name = f"{self.args.algorithm}_actor_number_1_step_{int(self.total_steps / 1000)}k_agent_{i}.pth"
                torch.save(agent.actor.state_dict(), f"./model/{self.env_name}/{name}")


    if __name__ == '__main__':
        parser = argparse.ArgumentParser("stand-in")
        parser.add_argument("--max_train_steps", type=int, default=int(1e6))
        parser.add_argument("--algorithm", type=str, default="MATD3")
        args = parser.parse_args()

        env_names = ["simple_speaker_listener", "simple_spread"]
        env_index = 0
        runner = Runner(args, env_name=env_names[env_index], number=1, seed=0)
        runner.run()
    """
)


@pytest.fixture(autouse=True)
def one_thread(monkeypatch):
    """The stand-in peer's process with one torch thread, as the runner runs the peer: a thread per run."""
    monkeypatch.setenv("OMP_NUM_THREADS", "1")


def stand_in_peer(root):
    folder = os.path.join(root, peer_lizhi.PEER_FOLDER)
    os.makedirs(folder)
    files = {"MADDPG_MATD3_main.py": STAND_IN_MAIN, "networks.py": STAND_IN_NETWORKS}
    files["replay_buffer.py"] = STAND_IN_REPLAY_BUFFER
    for name in peer_lizhi.PEER_FILES:
        with open(os.path.join(folder, name), "w") as f:
            f.write(files.get(name, ""))
    return root


@pytest.mark.parametrize("task", list(lizhi_make_env.TASKS))
def test_the_shim_gives_mpe2_the_force_and_message_the_original_env_would(task):
    """The original env (discrete=False) sets a mover's u to its action times 5 and a speaker's c to its action: through
    the shim, mpe2's agents get the same force, and the message's affine image (c + 1) / 2."""
    np.random.seed(0)
    env = lizhi_make_env.make_env(task)
    obs = env.reset()
    assert [o.shape for o in obs] == [s.shape for s in env.observation_space]
    actions = [np.random.uniform(-1, 1, s.shape) for s in env.action_space]
    env.step(actions)
    for agent, action in zip(env.world.agents, actions):
        if agent.movable:
            np.testing.assert_allclose(agent.action.u, 5 * action[:2], rtol=1e-6)
        if not agent.silent:
            np.testing.assert_allclose(agent.action.c, (action[-3:] + 1) / 2, rtol=1e-6)


def test_the_shim_reports_no_done_at_the_time_limit_and_repeats_for_a_seed():
    """done_n is mpe2's termination (never at the 25-step limit, as the original env): the peer bootstraps there;
    the first reset draws mpe2's seed from numpy's global generator, so a seeded peer sees the same episodes."""
    firsts = []
    for _ in range(2):
        np.random.seed(3)
        env = lizhi_make_env.make_env("simple_spread")
        firsts.append(env.reset()[0])
        for _ in range(25):
            _, rewards, done, _ = env.step([np.zeros(2)] * env.n)
        assert done == [False] * env.n and len(rewards) == env.n
    np.testing.assert_array_equal(*firsts)


def test_the_shim_refuses_discrete_actions_and_unknown_tasks():
    with pytest.raises(ValueError, match="continuous"):
        lizhi_make_env.make_env("simple_spread", discrete=True)
    with pytest.raises(ValueError, match="simple_tag"):
        lizhi_make_env.make_env("simple_tag")


@pytest.mark.parametrize("n, k", [(8, 2), (12, 3)])
def test_the_speed_patchs_sampler_draws_every_subset_alike(n, k):
    """sample_indices(n, k) (n >= 4k: its own path, not np.random.choice's) has np.random.choice(replace=False)'s law:
    k distinct indices, each of the C(n, k) subsets equally likely (a chi-square test over 400 draws per subset)."""
    from itertools import combinations

    from scipy.stats import chisquare

    np.random.seed(0)
    subsets = {s: 0 for s in combinations(range(n), k)}
    for _ in range(400 * len(subsets)):
        index = lizhi_make_env.sample_indices(n, k)
        subsets[tuple(sorted(index.tolist()))] += 1  # a KeyError if an index repeats or lies outside range(n)
    assert chisquare(list(subsets.values())).pvalue > 1e-3


def test_the_speed_patchs_sampler_gives_distinct_indices_in_range_and_is_seeded():
    for n, k in [(1025, 1024), (4096, 1024), (300_000, 1024)]:
        index = lizhi_make_env.sample_indices(n, k)
        assert len(np.unique(index)) == k and 0 <= index.min() and index.max() < n
    draws = []
    for _ in range(2):
        np.random.seed(3)
        draws.append(lizhi_make_env.sample_indices(300_000, 1024))
    assert np.array_equal(*draws)  # numpy's global generator, which the peer seeds and the checkpoint keeps


def test_the_sampler_benchmark_refuses_a_missing_peer_in_one_line(tmp_path):
    script = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmark", "peer_sampler.py")
    out = subprocess.run([sys.executable, script, "--peer-dir", str(tmp_path)], capture_output=True, text=True)
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.splitlines()[-1].startswith("peer_sampler.py: error: --peer-dir") and "git clone" in out.stderr


def test_the_sampler_benchmark_reads_the_peers_defaults_and_sums_a_runs_hours():
    import importlib.util

    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmark", "peer_sampler.py")
    spec = importlib.util.spec_from_file_location("peer_sampler", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.peer_defaults(STAND_IN_MAIN) == {"max_train_steps": 1_000_000, "algorithm": "MATD3"}
    # 100 steps at 1 s, 100 from 1 s rising by 10 ms a step, 100 at 2 s: 100 + 149.5 + 200 seconds
    assert bench.run_hours([100, 200], [1000.0, 2000.0], total=300) == pytest.approx(449.5 / 3600)


def test_the_patch_changes_only_the_task_and_the_seed(tmp_path):
    peer = stand_in_peer(str(tmp_path / "peer"))
    args = peer_lizhi.parser().parse_args(
        ["--peer-dir", peer, "--algorithm", "MADDPG", "--task", "simple_spread", "--seed", "5"]
    )
    args.work_dir = str(tmp_path / "work")
    peer_lizhi.prepare(args)
    with open(os.path.join(args.work_dir, "MADDPG_MATD3_main.py")) as f:
        patched = f.read()
    assert "env_index = env_names.index(args.env_name)" in patched and "seed=args.seed)" in patched
    for old, new in peer_lizhi.PATCH:
        patched = patched.replace(new, old)
    assert patched == STAND_IN_MAIN  # undoing the patch gives the peer's file back
    with open(os.path.join(args.work_dir, "replay_buffer.py")) as f:
        patched = f.read()
    assert "np.random.choice" not in patched and "sample_indices(self.current_size, self.batch_size)" in patched
    for old, new in peer_lizhi.SAMPLER_PATCH:
        patched = patched.replace(new, old)
    assert patched == STAND_IN_REPLAY_BUFFER
    args.original_sampler, args.work_dir = True, str(tmp_path / "work_original")
    peer_lizhi.prepare(args)
    with open(os.path.join(args.work_dir, "replay_buffer.py")) as f:
        assert f.read() == STAND_IN_REPLAY_BUFFER
    assert os.path.isdir(os.path.join(args.work_dir, "model", "simple_spread"))
    with open(os.path.join(args.work_dir, "make_env.py")) as f, open(lizhi_make_env.__file__) as g:
        assert f.read() == g.read()


def test_a_peer_whose_main_file_changed_is_refused(tmp_path):
    peer = stand_in_peer(str(tmp_path / "peer"))
    with open(os.path.join(peer, peer_lizhi.PEER_FOLDER, "MADDPG_MATD3_main.py"), "w") as f:
        f.write(STAND_IN_MAIN.replace("    env_index = 0\n", "    env_index = 1\n"))
    argv = ["--peer-dir", peer, "--algorithm", "MATD3", "--task", "simple_spread", "--seed", "1"]
    with pytest.raises(SystemExit, match="env_index = 0"):
        peer_lizhi.main([*argv, "--work-dir", str(tmp_path / "work")])


def test_bad_arguments_get_one_line(tmp_path):
    argv = ["--peer-dir", str(tmp_path), "--algorithm", "MATD3", "--task", "simple_spread", "--seed", "-1"]
    with pytest.raises(SystemExit) as exited:
        peer_lizhi.main([*argv, "--total-timesteps", "7000"])
    message = str(exited.value)
    assert message.startswith("peer_lizhi.py: error:") and "\n" not in message
    assert "git clone" in message and "--seed" in message and "multiple of 5000" in message


def test_a_stand_in_peer_runs_and_is_scored_on_our_scale(tmp_path, capsys):
    """Copy, patch, run (its lines echoed), then our evaluation of its saved actors at every --eval-frequency steps and
    the final one, in our scripts' lines; the score is what maddpg.py's evaluate gives those actors."""
    peer = stand_in_peer(str(tmp_path / "peer"))
    work = str(tmp_path / "work")
    argv = ["--peer-dir", peer, "--algorithm", "MATD3", "--task", "simple_speaker_listener", "--seed", "2"]
    argv += ["--total-timesteps", "10000", "--eval-frequency", "5000", "--eval-episodes", "3", "--final-eval-episodes", "5"]
    peer_lizhi.main([*argv, "--work-dir", work])
    out = capsys.readouterr().out
    assert "peer | total_steps:10000" in out
    rows = [m.groups() for m in EVAL_LINE.finditer(out)]
    assert [int(step) for step, _, _ in rows] == [5000, 10000]
    assert all(int(re.search(r"SPS=(\d+)", line).group(1)) > 0 for line in out.splitlines() if line.startswith("global_step="))
    final = re.search(r"final_eval: global_step=10000, episodes=5, eval_return=(\S+),", out)
    assert final is not None

    sys.path.insert(0, peer_lizhi.ROOT)
    import flocking_env
    from maddpg import evaluate

    envs = flocking_env.make_vec_env("mpe2.simple_speaker_listener_v4", 5, 100_002, {"continuous_actions": True})
    args = peer_lizhi.parser().parse_args([*argv, "--work-dir", work])
    expected, _, _ = evaluate(peer_lizhi.PeerActors(args, envs, 10000), envs, torch.device("cpu"), 100_002)
    assert float(final.group(1)) == pytest.approx(expected, abs=0.006)
    # scoring again from the saved actors alone gives the same lines
    peer_lizhi.main([*argv, "--work-dir", work, "--score-only"])
    assert [m.groups() for m in EVAL_LINE.finditer(capsys.readouterr().out)] == rows


def final_actors(work):
    folder = os.path.join(work, "model", "simple_spread")
    return {name: torch.load(os.path.join(folder, name)) for name in sorted(os.listdir(folder))}


def test_a_run_stopped_and_resumed_is_the_run_never_stopped(tmp_path, capsys, monkeypatch):
    """Killed hard, or by SIGTERM (the runner's stop), at 7010 steps, after its checkpoint at 5000: the rerun resumes
    from 5000 and ends with the same actors, the same scores and the same actors saved at every step as a run that was
    never stopped; the whole run then leaves no checkpoint behind."""
    peer = stand_in_peer(str(tmp_path / "peer"))
    argv = ["--peer-dir", peer, "--algorithm", "MATD3", "--task", "simple_spread", "--seed", "4"]
    argv += ["--total-timesteps", "10000", "--eval-frequency", "5000", "--eval-episodes", "2", "--final-eval-episodes", "3"]
    argv += ["--checkpoint-every", "5000"]
    peer_lizhi.main([*argv, "--work-dir", str(tmp_path / "whole")])
    whole = [m.groups()[1:] for m in EVAL_LINE.finditer(capsys.readouterr().out)]
    for stop in ("7010:KILL", "7010:TERM"):
        work = str(tmp_path / stop.replace(":", "_"))
        monkeypatch.setenv("STAND_IN_STOP", stop)
        with pytest.raises(SystemExit, match="the peer exited with"):
            peer_lizhi.main([*argv, "--work-dir", work])
        assert torch.load(os.path.join(work, "checkpoint.pt"), weights_only=False)["total_steps"] == 5000
        monkeypatch.delenv("STAND_IN_STOP")
        capsys.readouterr()
        peer_lizhi.main([*argv, "--work-dir", work])
        out = capsys.readouterr().out
        assert "resuming an earlier attempt of this run from its checkpoint at step 5000" in out
        assert [m.groups()[1:] for m in EVAL_LINE.finditer(out)] == whole
        a, b = final_actors(str(tmp_path / "whole")), final_actors(work)
        assert list(a) == list(b) and len(a) == 3 * 3  # 0, 5 and 10k steps
        for name in a:
            assert all(torch.equal(a[name][k], b[name][k]) for k in a[name])
        assert not os.path.exists(os.path.join(work, "checkpoint.pt"))
        assert re.search(r"^peer_training_s=\d+ ", out, re.MULTILINE)  # the whole run's time, for the cost table


def test_a_checkpoint_of_another_run_is_not_resumed(tmp_path, capsys, monkeypatch):
    """A work folder whose checkpoint is of seed 1 starts afresh for seed 2 (and would for other flags, another peer
    commit or another shim)."""
    peer = stand_in_peer(str(tmp_path / "peer"))
    argv = ["--peer-dir", peer, "--algorithm", "MATD3", "--task", "simple_spread", "--total-timesteps", "10000"]
    argv += [
        "--eval-episodes",
        "2",
        "--final-eval-episodes",
        "2",
        "--checkpoint-every",
        "5000",
        "--work-dir",
        str(tmp_path / "w"),
    ]
    monkeypatch.setenv("STAND_IN_STOP", "7010:KILL")
    with pytest.raises(SystemExit):
        peer_lizhi.main([*argv, "--seed", "1"])
    assert os.path.exists(tmp_path / "w" / "checkpoint.pt")
    monkeypatch.delenv("STAND_IN_STOP")
    capsys.readouterr()
    peer_lizhi.main([*argv, "--seed", "2"])  # another seed in the same folder: starts afresh
    assert "resuming" not in capsys.readouterr().out


def test_a_folder_it_did_not_make_is_never_wiped(tmp_path):
    peer = stand_in_peer(str(tmp_path / "peer"))
    keep = tmp_path / "mine"
    keep.mkdir()
    (keep / "notes.txt").write_text("mine")
    argv = ["--peer-dir", peer, "--algorithm", "MATD3", "--task", "simple_spread", "--seed", "1", "--work-dir", str(keep)]
    with pytest.raises(SystemExit, match="is not empty and holds no peer run"):
        peer_lizhi.main(argv)
    assert (keep / "notes.txt").read_text() == "mine"
