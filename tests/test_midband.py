"""experiments/midband.py: issue 31's choice of the mid-band regime by MADDPG alone (docs/results.md): its verdict on
hand-made scores (early decisions included), the ladder it walks, its commands, and resuming."""

import fcntl
import json
import os

import midband
import numpy as np
import pytest
import tyro


def args_of(*argv):
    return tyro.cli(midband.Args, args=list(argv))


@pytest.mark.parametrize(
    "scores, pf, said",
    [
        ({1: 0.4, 2: 0.5, 3: 0.45}, 0.6, "chosen"),
        ({1: 0.3, 2: 0.3, 3: 0.3}, 0.6, "chosen"),  # the band's ends are in it
        ({1: 0.1, 2: 0.2, 3: 0.6}, 0.9, "chosen"),  # 0.8999... / 3 in floats: 0.30 all the same
        ({1: 0.6, 2: 0.6, 3: 0.6}, 0.61, "chosen"),
        ({1: 0.6, 2: 0.6, 3: 0.6}, 0.6, "too easy"),  # not below the potential field
        ({1: 0.65, 2: 0.62, 3: 0.62}, 0.9, "too easy"),
        ({1: 0.95, 2: 0.95}, 0.9, "too easy"),  # 1.9 / 3 > 0.6 whatever seed 3 does
        ({1: 0.55, 2: 0.5}, 0.9, None),  # seed 3 at 0 gives 0.35, at 1 gives 0.68: open
        ({1: 0.0, 2: 0.0}, 0.9, None),  # seed 3 at 1 would give 0.33
        ({1: 0.0, 2: 0.0, 3: 0.8}, 0.9, "too hard"),
        ({1: 0.1, 2: 0.1, 3: 0.1}, 0.9, "too hard"),
        ({1: 0.0}, 0.9, None),
        ({}, 0.9, None),
    ],
)
def test_a_candidate_is_judged_as_soon_as_its_finished_seeds_decide_it(scores, pf, said):
    assert midband.verdict(scores, pf) == said


def test_the_ladder_starts_with_the_probe_and_keeps_to_team_size_and_sensing():
    assert midband.CANDIDATES[midband.FIRST] == {"n_agents": 6, "sensing_radius": 0.5}
    assert set(midband.NEXT) == set(midband.CANDIDATES)
    assert all(set(kwargs) == {"n_agents", "sensing_radius"} for kwargs in midband.CANDIDATES.values())
    easier, harder = midband.NEXT[midband.FIRST]  # too easy: less sensing; too hard: more
    assert midband.CANDIDATES[easier]["sensing_radius"] < 0.5 < midband.CANDIDATES[harder]["sensing_radius"]


def test_every_candidate_runs_maddpg_on_its_env_with_the_end_of_training_evaluation():
    import paper

    args = args_of()
    for name, kwargs in midband.CANDIDATES.items():
        runs = midband.jobs(name, args)
        assert [job.seed for job in runs] == [1, 2, 3]
        for job in runs:
            flags = list(job.command[2:])
            assert job.command[1].endswith("maddpg.py") and json.loads(flags[flags.index("--env-kwargs") + 1]) == kwargs
            assert flags[flags.index("--final-eval-episodes") + 1] == "256" and "--total-timesteps" not in flags
            assert flags[flags.index("--exp-name") + 1] == job.name == f"maddpg_{name}"
    paper.check_commands([job for name in midband.CANDIDATES for job in midband.jobs(name, args)[:1]])


def fake_runner(out, success_of):
    """A stand-in for runner.run_all: each job it is given finishes at once, its log ending in the end-of-training
    evaluation success_of[(name, seed)]; the jobs it was given are recorded."""
    calls = []

    def run_all(jobs, out_, workers, start_within_h=None):
        calls.append([(job.name, job.seed) for job in jobs])
        for job in jobs:
            with open(os.path.join(out, "logs", f"{job.name}__{job.seed}.log"), "w") as f:
                f.write(" ".join(job.command) + "\n# git commit abc\n")
                f.write("global_step=10000, SPS=1, eval_return=1.00, eval_success_rate=0.10\n")
                s = success_of[job.name.removeprefix("maddpg_"), job.seed]
                f.write(f"final_eval: global_step=300000, episodes=256, eval_return=1.00, eval_success_rate={s:.3f}\n")
            with open(os.path.join(out, "logs", f"{job.name}__{job.seed}.json"), "w") as f:
                json.dump({"command": list(job.command), "exit_code": 0, "wall_time_s": 1.0, "git_commit": "abc"}, f)
        return 0

    return run_all, calls


def test_the_selection_walks_the_ladder_and_stops_at_the_first_candidate_chosen(tmp_path, monkeypatch, capsys):
    """n6_s05 too easy after two seeds (0.9, 0.95), so its seed 3 never runs; n6_s045 too hard (0.1, 0.2, 0.1); then
    n8_s08 in the band (0.4, 0.5, 0.35) and below its potential field: chosen, and nothing after it runs."""
    out = str(tmp_path)
    monkeypatch.setattr(midband, "potential_fields", lambda names, args: {name: 0.6 for name in names})
    success = {("n6_s05", 1): 0.9, ("n6_s05", 2): 0.95, ("n6_s045", 1): 0.1, ("n6_s045", 2): 0.2, ("n6_s045", 3): 0.1}
    success |= {("n8_s08", 1): 0.4, ("n8_s08", 2): 0.5, ("n8_s08", 3): 0.35}
    run_all, calls = fake_runner(out, success)
    monkeypatch.setattr(midband, "run_all", run_all)
    assert midband.main(args_of("--out", out, "--workers", "2")) == 0
    assert calls == [
        [("maddpg_n6_s05", 1), ("maddpg_n6_s05", 2)],
        [("maddpg_n6_s045", 1), ("maddpg_n6_s045", 2)],
        [("maddpg_n6_s045", 3)],
        [("maddpg_n8_s08", 1), ("maddpg_n8_s08", 2)],
        [("maddpg_n8_s08", 3)],
    ]
    printed = capsys.readouterr().out
    assert "n6_s05 " in printed and "too easy" in printed and "n6_s045" in printed and "too hard" in printed
    assert printed.strip().endswith("""the mid-band regime: --env-kwargs '{"n_agents": 8, "sensing_radius": 0.8}'""")
    calls.clear()  # a rerun runs nothing: every run it needs is finished
    assert midband.main(args_of("--out", out, "--workers", "2")) == 0 and calls == []
    table = midband.status_lines(args_of("--out", out))
    assert [line.split(" | ")[0].strip("| ") for line in table[2:]] == ["n6_s05", "n6_s045", "n8_s08"]
    assert table[-1].endswith("| 0.417 | chosen |") and "| too easy |" in table[2]


def test_a_run_stopped_before_it_ends_leaves_the_selection_to_a_rerun(tmp_path, monkeypatch, capsys):
    out = str(tmp_path)
    monkeypatch.setattr(midband, "potential_fields", lambda names, args: {name: 0.6 for name in names})
    monkeypatch.setattr(midband, "run_all", lambda jobs, *rest: 0)  # postponed: nothing ran
    assert midband.main(args_of("--out", out)) == 1
    assert "rerun to resume" in capsys.readouterr().out


def test_two_invocations_share_a_candidates_seeds_and_wait_for_each_others_runs(tmp_path, monkeypatch, capsys):
    """Seed 1 of n6_s05 is going under another invocation (its lock held): --workers 1 runs seed 2, then seed 3, then
    waits for seed 1 instead of giving up; the other invocation's seed 1 ends (0.4) and decides the candidate."""
    out = str(tmp_path)
    monkeypatch.setattr(midband, "potential_fields", lambda names, args: {name: 0.6 for name in names})
    run_all, calls = fake_runner(out, {("n6_s05", 1): 0.4, ("n6_s05", 2): 0.45, ("n6_s05", 3): 0.5})
    monkeypatch.setattr(midband, "run_all", run_all)
    held = midband.jobs(midband.FIRST, args_of())[0]
    os.makedirs(tmp_path / "logs", exist_ok=True)
    lock = open(midband.job_path(out, held, "lock"), "w")
    fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)  # the other invocation's run

    def other_invocation_ends(seconds):  # while this one waits, the other's run of seed 1 finishes
        run_all([held], out, 1)
        lock.close()

    monkeypatch.setattr(midband.time, "sleep", other_invocation_ends)
    assert midband.main(args_of("--out", out, "--workers", "1")) == 0
    assert calls == [[("maddpg_n6_s05", 2)], [("maddpg_n6_s05", 3)], [("maddpg_n6_s05", 1)]]  # the last: the other's
    printed = capsys.readouterr().out
    assert "n6_s05: waiting for 1 runs held by another invocation" in printed and "the mid-band regime" in printed


def test_finished_runs_without_their_end_of_training_evaluation_stop_the_selection_in_one_line(tmp_path, monkeypatch, capsys):
    out = str(tmp_path)
    monkeypatch.setattr(midband, "potential_fields", lambda names, args: {name: 0.6 for name in names})
    run_all, calls = fake_runner(out, {("n6_s05", seed): 0.4 for seed in (1, 2, 3)})
    monkeypatch.setattr(midband, "run_all", run_all)
    os.makedirs(tmp_path / "logs")
    for job in midband.jobs(midband.FIRST, args_of()):  # finished runs whose logs lost their last line
        run_all([job], out, 1)
        path = midband.job_path(out, job, "log")
        lines = open(path).read().splitlines()
        open(path, "w").write("\n".join(lines[:-1]) + "\n")
    monkeypatch.setattr(midband.time, "sleep", lambda s: pytest.fail("waited for runs that no one holds"))
    assert midband.main(args_of("--out", out)) == 1
    assert "n6_s05: a finished run has no end-of-training evaluation in its log" in capsys.readouterr().out


def test_the_start_window_counts_from_the_invocation_not_from_each_batch(tmp_path, monkeypatch):
    """--start-within-h 0.25: a batch of seeds takes 0.1 h, so the next gets 0.15 h of the window, the one after 0.05
    (a fresh 0.25 each time would let a third batch start after the window has passed)."""
    out, clock, windows = str(tmp_path), [1000.0], []
    monkeypatch.setattr(midband.time, "time", lambda: clock[0])
    monkeypatch.setattr(midband, "potential_fields", lambda names, args: {name: 0.6 for name in names})
    success = {("n6_s05", 1): 0.9, ("n6_s05", 2): 0.95, ("n6_s045", 1): 0.1, ("n6_s045", 2): 0.2, ("n6_s045", 3): 0.1}
    success |= {("n8_s08", 1): 0.4, ("n8_s08", 2): 0.5, ("n8_s08", 3): 0.35}
    run_all, calls = fake_runner(out, success)

    def timed(jobs, out_, workers, start_within_h=None):
        windows.append(start_within_h)
        clock[0] += 360.0
        return run_all(jobs, out_, workers, start_within_h)

    monkeypatch.setattr(midband, "run_all", timed)
    midband.main(args_of("--out", out, "--workers", "2", "--start-within-h", "0.25"))
    assert windows == pytest.approx([0.25, 0.15, 0.05, 0.0, 0.0])


def test_the_potential_field_is_computed_once_and_kept(tmp_path, monkeypatch):
    import flocking_env

    calls = []

    def evaluate(policy, episodes, seed, **kwargs):
        calls.append((episodes, seed, kwargs))
        return {"success": np.array([1.0, 0.0, 0.0, 1.0])}

    monkeypatch.setattr(flocking_env, "evaluate_policy", evaluate)
    args = args_of("--out", str(tmp_path))
    assert midband.potential_fields(["n6_s05"], args) == {"n6_s05": 0.5}
    assert midband.potential_fields(["n6_s05"], args) == {"n6_s05": 0.5} and len(calls) == 1
    assert calls[0] == (2000, 0, {"n_agents": 6, "sensing_radius": 0.5})
    assert json.load(open(tmp_path / "potential_field.json")) == {"n6_s05": 0.5}


@pytest.mark.parametrize(
    "argv, said",
    [
        (["--workers", "0"], "--workers must be positive"),
        (["--total-timesteps", "0"], "--total-timesteps must be positive"),
        (["--dry-run", "--status"], "give one"),
    ],
)
def test_bad_arguments_get_one_line(argv, said):
    with pytest.raises(SystemExit, match=said):
        midband.check(args_of(*argv))
