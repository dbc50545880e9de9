"""experiments/mpe_benchmark.py: its commands (judging seeds apart from tuning seeds, the recipe, the peer), its argument
checks, its reading of finished runs, the factor study's rule on hand-made scores, and --plot on stand-in logs."""

import json
import os
import shlex

import mpe_benchmark as benchmark
import numpy as np
import pytest
import tyro


def args_of(*argv):
    return tyro.cli(benchmark.Args, args=list(argv))


def commands(*argv):
    """The jobs `mpe_benchmark.py ARGV --dry-run` lists."""
    args = args_of(*argv, "--dry-run")
    benchmark.check(args)
    return benchmark.make_jobs(args)


def test_the_benchmark_runs_ours_on_the_judging_seeds_and_the_peer_on_its_own():
    jobs = commands()
    ours = [job for job in jobs if not job.command[1].endswith("peer_lizhi.py")]
    peers = [job for job in jobs if job.command[1].endswith("peer_lizhi.py")]
    assert len(ours) == 2 * 2 * 5 and {job.seed for job in ours} == {11, 12, 13, 14, 15}
    assert {job.name for job in peers} == {"lizhi_maddpg_spread", "lizhi_matd3_spread", "lizhi_matd3_speaker_listener"}
    assert {job.seed for job in peers} == {11, 12, 13} and len(peers) == 9
    for job in ours:
        flags = list(job.command[2:])
        assert flags[flags.index("--env-kwargs") + 1] == '{"continuous_actions": true}'
        assert flags[flags.index("--final-eval-episodes") + 1] == "256"
        assert flags[flags.index("--exp-name") + 1] == job.name  # the log and the TensorBoard run carry one name
    assert len({(job.name, job.seed) for job in jobs}) == len(jobs)


def test_the_tuning_seeds_are_none_of_the_judging_seeds():
    tuning = commands("--tuning")
    assert {job.seed for job in tuning} == {1, 2, 3}
    assert {job.name for job in tuning} == {f"maddpg_spread_{f}" for f in benchmark.FACTORS}
    assert not {job.seed for job in tuning} & {job.seed for job in commands()}


def test_a_recipe_goes_into_every_run_of_its_task(monkeypatch):
    monkeypatch.setitem(benchmark.RECIPE, "spread", ("--batch-size", "1024"))
    for job in commands("--configs", "maddpg", "matd3"):
        assert ("--batch-size" in job.command) == job.name.endswith("_spread")


def test_every_factor_sets_flags_its_script_takes():
    """Each factor's flags pass maddpg.py's own parse and checks (paper.check_commands, as the runner does first)."""
    import paper

    paper.check_commands(commands("--tuning", "--seeds", "1"))


@pytest.mark.parametrize(
    "argv, said",
    [
        (["--configs", "maddpg", "ippo"], "--configs: unknown ippo"),
        (["--tasks", "simple_tag"], "--tasks: unknown simple_tag"),
        (["--tuning", "--configs", "maddpg"], "--configs: unknown maddpg"),
        (["--tuning", "--tasks", "speaker_listener"], "--tuning runs on spread only"),
        (["--seeds", "-1"], "must lie in [0, 2**31)"),
        (["--total-timesteps", "1234"], "multiple of 5000"),
        (["--workers", "0"], "--workers must be positive"),
        (["--end-within-h", "0"], "--end-within-h must be positive, got 0.0"),
    ],
)
def test_bad_arguments_get_one_line(argv, said):
    with pytest.raises(SystemExit) as exited:
        benchmark.check(args_of(*argv))
    assert said in str(exited.value) and str(exited.value).startswith("mpe_benchmark.py: error:")


def fake_run(out, job, returns, final, exit_code=0):
    """A finished run's log and record as the runner and our scripts write them."""
    os.makedirs(os.path.join(out, "logs"), exist_ok=True)
    lines = [shlex.join(job.command), "# git commit abc123"]
    lines += [
        f"global_step={10000 * (k + 1)}, SPS=100, eval_return={r:.2f}, eval_success_rate=nan" for k, r in enumerate(returns)
    ]
    if final is not None:
        lines.append(
            f"final_eval: global_step={10000 * len(returns)}, episodes=256, eval_return={final:.2f}, eval_success_rate=nan"
        )
    with open(os.path.join(out, "logs", f"{job.name}__{job.seed}.log"), "w") as f:
        f.write("\n".join(lines) + "\n")
    record = {"command": list(job.command), "exit_code": exit_code, "wall_time_s": 600.0, "git_commit": "abc123"}
    with open(os.path.join(out, "logs", f"{job.name}__{job.seed}.json"), "w") as f:
        json.dump(record, f)


def test_finished_reads_the_final_line_and_leaves_out_what_did_not_finish(tmp_path):
    out = str(tmp_path)
    args = args_of("--tuning", "--out", out, "--configs", "default", "batch_1024")
    jobs = {(job.name, job.seed): job for job in benchmark.make_jobs(args)}
    fake_run(out, jobs["maddpg_spread_default", 1], [-20, -18], -17.5)
    fake_run(out, jobs["maddpg_spread_default", 2], [-20, -18], None)  # no final evaluation: cut short
    fake_run(out, jobs["maddpg_spread_batch_1024", 1], [-20, -18], -16.0, exit_code=1)
    runs, commits, _, notes = benchmark.finished(args)
    assert list(runs) == ["maddpg_spread_default"] and list(runs["maddpg_spread_default"]) == [1]
    assert runs["maddpg_spread_default"][1][1] == -17.5 and commits["maddpg_spread_default"][1] == "abc123"
    assert any("seed 2 (no final evaluation" in note for note in notes)
    assert any("batch_1024 seed 1 (failed" in note for note in notes)


def hand_made(scores):
    """{name: {seed: (curve, final return)}} from {level: [final returns of seeds 1-3]}."""
    curve = np.array([[10000.0, -20.0, np.nan]])
    return {f"maddpg_spread_{level}": {s + 1: (curve, r) for s, r in enumerate(rs)} for level, rs in scores.items()}


def test_the_factor_rule_needs_half_a_unit_and_two_of_three_seeds():
    """Defaults' mean -17. A level helps when its mean is >= -16.5 and 2 of its 3 seeds end above -17; per factor the
    helping level of largest effect is chosen."""
    passive = {"mh_maddpg_spread_passive": {1: (np.array([[10000.0, 0.0, np.nan]]), 0.0)}}  # no level: left out
    lines = benchmark.factor_table(
        passive
        | hand_made(
            {
                "default": [-17.0, -16.0, -18.0],
                "lr_5e-4": [-16.4, -16.5, -16.6],  # +0.5, every seed above: helps
                "lr_3e-3": [-15.0, -15.5, -16.0],  # +1.5: helps more, chosen
                "tau_0.05": [-10.0, -18.0, -18.0],  # +1.67 from one seed: 1 of 3 above, does not help
                "batch_1024": [-16.6, -16.6, -16.6],  # +0.4: too small
                "noise_0.3": [-15.0, -15.0],  # two seeds: not judged yet
            }
        )
    )
    row = {line.split(" | ")[0].strip("| "): line for line in lines if line.startswith("| ")}
    assert row["lr_5e-4"].endswith("| yes |") and row["lr_3e-3"].endswith("| yes |")
    assert row["tau_0.05"].endswith("| no |") and row["batch_1024"].endswith("| no |")
    assert row["noise_0.3"].endswith("| not yet (3 seeds) |")
    assert lines[-1].endswith("chosen (the helping level of largest effect per factor): lr_3e-3")
    # pooled over the 6 levels (17 seeds, 11 degrees of freedom): squared deviations 2 + 0.02 + 0.5 + 42.67 + 0 + 0
    assert lines[-2].endswith("pooled: 2.03 (over 6 levels); an effect's standard error, 3 seeds against 3: 1.65")
    assert not any("passive" in line for line in lines)


def test_plot_prints_the_tables_and_draws_the_curves(tmp_path, capsys):
    out, figures = str(tmp_path / "out"), str(tmp_path / "figures")
    args = args_of(
        "--out", out, "--tasks", "spread", "--configs", "maddpg", "de_maddpg", "lizhi_matd3", "--seeds", "11", "12", "13"
    )
    rng = np.random.default_rng(0)
    for job in benchmark.make_jobs(args):
        better = {"maddpg": 3.0, "de_maddpg": -3.0}.get(job.name.removesuffix("_spread"), 0.0)
        fake_run(out, job, list(-20 + better + rng.normal(size=3)), -15 + better + rng.normal())
    with open(os.path.join(out, "reference.json"), "w") as f:
        json.dump({"simple_spread_v3": {"assignment": {str(s): -8.8 for s in (11, 12, 13)}}, "commit": "abc"}, f)
    argv = ["--plot", "--out", out, "--tasks", "spread", "--seeds", "11", "12", "13", "--figures-dir", figures]
    argv += ["--configs", "maddpg", "de_maddpg", "lizhi_matd3"]
    benchmark.main(args_of(*argv, "--reps", "500"))
    text = capsys.readouterr().out
    assert "| maddpg_spread | 3 |" in text and "| lizhi_matd3_spread | 3 |" in text
    assert "| reference: assignment | 3 | -8.80 |" in text
    assert "| maddpg | lizhi_matd3 | 1.00 [1.00, 1.00] | better |" in text
    assert "| de_maddpg | maddpg | 0.00 [0.00, 0.00] | 0.00 [0.00, 0.00] | worse / worse |" in text
    assert os.path.isfile(os.path.join(figures, "benchmark_spread.png"))
    assert os.path.isfile(os.path.join(figures, "benchmark_spread_variants.png"))  # de_maddpg beside maddpg.py
    assert "9 finished runs, 1.50 run-hours" in text
    peer_log = os.path.join(out, "logs", "lizhi_matd3_spread__11.log")
    with open(peer_log, "a") as f:
        f.write("peer_training_s=10800 (to step 30000, over every attempt; work lost to a stop not counted)\n")
    benchmark.plot(args_of(*argv, "--reps", "100"))
    assert "| lizhi_matd3_spread | 3 | 66.7 (10.0-180.0) | 3.33 |" in capsys.readouterr().out  # one resumed run: 3 h


def test_the_curves_reference_lines_are_scored_on_the_curves_episodes(tmp_path, monkeypatch, capsys):
    """The table's reference rows are the 256-episode scores (reference.json), the figure's lines the 32-episode ones
    of the periodic evaluations (reference_periodic.json) where that file is there, else the 256-episode ones."""
    out = str(tmp_path / "out")
    args = args_of("--out", out, "--tasks", "spread", "--configs", "maddpg", "--seeds", "11", "12", "13")
    for job in benchmark.make_jobs(args):
        fake_run(out, job, [-20.0, -19.0, -18.0], -15.0)
    for name, value in (("reference.json", -8.8), ("reference_periodic.json", -10.5)):
        with open(os.path.join(out, name), "w") as f:
            json.dump({"simple_spread_v3": {"assignment": {str(s): value for s in (11, 12, 13)}}}, f)
    drawn = []
    monkeypatch.setattr(benchmark, "draw", lambda runs, path, title, lines=(), **kw: drawn.append(list(lines)))
    argv = ["--plot", "--out", out, "--tasks", "spread", "--seeds", "11", "12", "13", "--configs", "maddpg"]
    benchmark.main(args_of(*argv, "--reps", "200"))
    assert "| reference: assignment | 3 | -8.80 |" in capsys.readouterr().out
    assert drawn == [[("assignment (on these 32 episodes)", -10.5)]]
    os.remove(os.path.join(out, "reference_periodic.json"))
    benchmark.main(args_of(*argv, "--reps", "200"))
    assert drawn[-1] == [("assignment", -8.8)]


def test_plot_draws_the_variants_beside_their_scripts_and_tabulates_them_by_default(tmp_path, monkeypatch, capsys):
    """The variants get a figure of their own (a panel per script they change, that script's curve in it too); the
    main figure keeps ours and the peers; --plot without --configs takes the variants too."""
    out = str(tmp_path / "out")
    args = args_of("--out", out, "--tasks", "spread", "--configs", "maddpg", "matd3", "mh_maddpg", "--seeds", "11", "12", "13")
    for job in benchmark.make_jobs(args):
        fake_run(out, job, [-20.0, -19.0, -18.0], -15.0)
    drawn = {}
    monkeypatch.setattr(benchmark, "draw", lambda runs, path, title, lines=(), **kw: drawn.update({path: (runs, kw)}))
    argv = ["--plot", "--out", out, "--tasks", "spread", "--seeds", "11", "12", "13", "--figures-dir", "f", "--reps", "100"]
    benchmark.main(args_of(*argv))
    text = capsys.readouterr().out
    assert "| mh_maddpg | maddpg | 0.50 [" in text and "| ours | peer |" not in text  # no peer run: no empty table
    assert sorted(drawn["f/benchmark_spread.png"][0]) == ["maddpg_spread", "matd3_spread"]
    # a panel only where a variant has runs (none of mh_matd3, de_maddpg or seac_maddpg here)
    panels = drawn["f/benchmark_spread_variants.png"][1]["panels"]
    assert panels == {"mutual help on MADDPG": ["maddpg_spread", "mh_maddpg_spread"]}


def test_the_factor_study_plot_draws_one_panel_per_factor_beside_the_defaults(tmp_path, monkeypatch, capsys):
    """--tuning --plot: a panel per factor with a finished level (the defaults in each), the combination's beside the
    defaults once it has a run; no panel for a factor without runs, nor for the passive runs before they ran (their
    reference, the combination's maddpg.py, alone makes no panel)."""
    out, figures = str(tmp_path / "out"), str(tmp_path / "figures")
    monkeypatch.setattr(benchmark, "COMBINATION", ("tau_0.05",))
    args = args_of("--tuning", "--configs", "default", "tau_0.005", "tau_0.05", "hidden_128", "combination")
    for job in benchmark.make_jobs(args):
        fake_run(out, job, [-20.0, -18.0], -17.0)
    drawn, draw = [], benchmark.draw

    def recording(runs, path, title, **kwargs):
        drawn.append(kwargs["panels"])
        draw(runs, path, title, **kwargs)

    monkeypatch.setattr(benchmark, "draw", recording)
    benchmark.main(args_of("--tuning", "--plot", "--out", out, "--figures-dir", figures, "--reps", "100"))
    capsys.readouterr()
    assert drawn == [
        {
            "tau": ["maddpg_spread_default", "maddpg_spread_tau_0.005", "maddpg_spread_tau_0.05"],
            "hidden": ["maddpg_spread_default", "maddpg_spread_hidden_128"],
            "combination": ["maddpg_spread_default", "maddpg_spread_combination", "matd3_spread_combination"],
        }
    ]
    assert os.path.isfile(os.path.join(figures, "benchmark_tuning.png"))


def test_the_recipe_written_is_the_combination_the_rule_chose():
    """RECIPE, written by hand, holds COMBINATION's flags on both tasks (speaker-listener gets spread's)."""
    assert benchmark.RECIPE["spread"] == benchmark.combined(benchmark.COMBINATION)
    assert benchmark.RECIPE["speaker_listener"] == benchmark.RECIPE["spread"]


def test_the_variants_run_on_spread_and_mh_only_once_eta_is_set(monkeypatch):
    jobs = commands("--configs", "de_maddpg", "seac_maddpg")
    assert {job.name for job in jobs} == {"de_maddpg_spread", "seac_maddpg_spread"} and len(jobs) == 10
    monkeypatch.setitem(benchmark.ETA, "spread", None)
    with pytest.raises(SystemExit, match="eta on spread is not calibrated yet"):
        commands("--configs", "mh_maddpg")
    monkeypatch.setitem(benchmark.ETA, "spread", 0.0012)
    monkeypatch.setitem(benchmark.RECIPE, "spread", ("--batch-size", "1024"))
    for job in commands("--configs", "mh_maddpg", "mh_matd3"):
        flags = list(job.command)
        assert flags[flags.index("--eta") + 1] == "0.0012" and "--batch-size" in flags


def test_the_passive_runs_take_the_recipe_and_silence_the_help(monkeypatch):
    monkeypatch.setitem(benchmark.RECIPE, "spread", ("--updates-per-step", "2"))
    jobs = commands("--tuning", "--configs", "mh_passive", "--seeds", "1", "2")
    assert [(job.name, job.seed) for job in jobs] == [("mh_maddpg_spread_passive", 1), ("mh_maddpg_spread_passive", 2)]
    assert all(job.command[1].endswith("mh_maddpg.py") and "--beta" in job.command for job in jobs)
    assert all("--updates-per-step" in job.command for job in jobs)
    assert not any("--updates-per-step" in job.command for job in commands("--tuning", "--configs", "default"))


def test_our_judging_runs_wait_for_the_recipe(monkeypatch):
    """Before the factor study fixes a task's recipe, running ours there is refused in one line (the peer's may run);
    --dry-run lists them with the defaults."""
    monkeypatch.setitem(benchmark.RECIPE, "spread", None)
    with pytest.raises(SystemExit, match="our runs on spread wait for its recipe"):
        benchmark.check(args_of("--configs", "maddpg", "--tasks", "spread"))
    benchmark.check(args_of("--configs", "lizhi_matd3", "--tasks", "spread"))
    with pytest.raises(SystemExit, match="mh_passive waits for spread's recipe"):
        benchmark.check(args_of("--tuning", "--configs", "mh_passive"))
    monkeypatch.setitem(benchmark.RECIPE, "spread", ())
    benchmark.check(args_of("--configs", "maddpg", "--tasks", "spread"))


def test_the_combination_waits_for_its_levels_and_joins_their_flags(monkeypatch):
    """--configs combination is refused until COMBINATION is written; then maddpg.py and matd3.py run its levels' flags
    together on seeds 1-3 (one level: maddpg.py's runs are that level's, so only matd3.py runs); a COMBINATION naming
    two levels of one factor, or no level, is refused in one line."""
    import paper

    monkeypatch.setattr(benchmark, "COMBINATION", None)
    with pytest.raises(SystemExit, match="combination waits for the factor table's chosen levels"):
        benchmark.check(args_of("--tuning", "--configs", "combination"))
    monkeypatch.setattr(benchmark, "COMBINATION", ())
    with pytest.raises(SystemExit, match="COMBINATION is empty"):
        benchmark.check(args_of("--tuning", "--configs", "combination"))
    monkeypatch.setattr(benchmark, "COMBINATION", ("lr_5e-4", "noise_0.05", "updates_2"))
    jobs = commands("--tuning", "--configs", "combination")
    assert [(job.name, job.seed) for job in jobs] == [
        (f"{script}_spread_combination", seed) for seed in (1, 2, 3) for script in ("maddpg", "matd3")
    ]
    for job in jobs:
        flags = list(job.command)
        assert flags[flags.index("--critic-learning-rate") + 1] == "5e-4"
        assert flags[flags.index("--exploration-noise") + 1] == "0.05"
        assert flags[flags.index("--updates-per-step") + 1] == "2"
    paper.check_commands(jobs)
    monkeypatch.setattr(benchmark, "COMBINATION", ("tau_0.05",))
    assert {job.name for job in commands("--tuning", "--configs", "combination")} == {"matd3_spread_combination"}
    for bad in (("lr_5e-4", "lr_3e-3"), ("default",), ("lr_1e-9",)):
        monkeypatch.setattr(benchmark, "COMBINATION", bad)
        with pytest.raises(SystemExit, match="COMBINATION must name levels of FACTORS, one per factor"):
            commands("--tuning", "--configs", "combination")


def test_the_recipe_is_the_combination_unless_the_best_level_alone_beats_it():
    runs = hand_made({"default": [-17.0] * 3, "lr_5e-4": [-15.0] * 3, "noise_0.05": [-16.0] * 3, "combination": [-14.0] * 3})
    assert benchmark.recipe_rule(runs, ("lr_5e-4", "noise_0.05"))[-1] == (
        "recipe: --actor-learning-rate 5e-4 --critic-learning-rate 5e-4 --exploration-noise 0.05 (lr_5e-4, noise_0.05)"
    )
    runs["maddpg_spread_combination"] = hand_made({"c": [-15.5] * 3})["maddpg_spread_c"]  # below lr_5e-4 alone
    assert benchmark.recipe_rule(runs, ("lr_5e-4", "noise_0.05"))[-1] == (
        "recipe: --actor-learning-rate 5e-4 --critic-learning-rate 5e-4 (lr_5e-4)"
    )
    assert benchmark.recipe_rule(runs, ("noise_0.05",))[-1] == "recipe: --exploration-noise 0.05 (noise_0.05)"
    assert benchmark.recipe_rule(runs, ()) == ["recipe: the defaults (no level helps)"]
    del runs["maddpg_spread_combination"][3]
    assert benchmark.recipe_rule(runs, ("lr_5e-4", "noise_0.05"))[-1].startswith("recipe: not yet")
    assert not any(line.startswith("| combination") for line in benchmark.factor_table(runs))


def test_step_6_tries_the_recipe_on_flocking_after_its_cost_check(monkeypatch):
    """--flocking: the cost check first (maddpg.py, seed 1, 50k steps, with and without the recipe), then maddpg.py and
    matd3.py with and without it on the default env and the paper-difficulty preset, seeds 1-3, 256 final episodes;
    the recipe's flags in its arm only; refused in one line until the recipe is fixed, or when it is the defaults."""
    import paper

    monkeypatch.setitem(benchmark.RECIPE, "spread", None)
    with pytest.raises(SystemExit, match="--flocking waits for spread's recipe"):
        benchmark.check(args_of("--flocking"))
    monkeypatch.setitem(benchmark.RECIPE, "spread", ())
    with pytest.raises(SystemExit, match="recipe is the defaults"):
        benchmark.check(args_of("--flocking"))
    with pytest.raises(SystemExit, match="no --tuning, no --configs"):
        benchmark.check(args_of("--flocking", "--tuning"))
    monkeypatch.setitem(benchmark.RECIPE, "spread", ("--actor-learning-rate", "5e-4", "--updates-per-step", "2"))
    benchmark.check(args_of("--flocking"))
    jobs = commands("--flocking")
    assert [job.name for job in jobs[:2]] == ["cost_defaults", "cost_recipe"] and len(jobs) == 2 + 2 * 2 * 2 * 3
    for job in jobs:
        flags = list(job.command[2:])
        assert ("--updates-per-step" in flags) == job.name.endswith("_recipe")
        assert "--env-id" not in flags  # the flocking env, each script's default
        if job.name.startswith("cost_"):
            assert job.seed == 1 and flags[flags.index("--total-timesteps") + 1] == "50000"
            assert flags[flags.index("--env-kwargs") + 1] == "{}" and "--final-eval-episodes" not in flags
        else:
            kwargs = "{}" if "_default_" in job.name else paper.PAPER_DIFFICULTY
            assert flags[flags.index("--env-kwargs") + 1] == kwargs and "--total-timesteps" not in flags
            assert flags[flags.index("--final-eval-episodes") + 1] == "256"
            assert job.command[1].endswith(job.name.split("_")[0] + ".py")
    assert {job.seed for job in jobs[2:]} == {1, 2, 3} and len({(j.name, j.seed) for j in jobs}) == len(jobs)
    paper.check_commands(jobs)


def flocking_runs(scores):
    """{name: {seed: (curve, final return, final success)}} from {name: [(final success, success over training)]}."""
    runs = {}
    for name, pairs in scores.items():
        for seed, (final, auc) in enumerate(pairs, 1):
            curve = np.array([[10000.0, -1.0, auc], [20000.0, -1.0, auc]])
            runs.setdefault(name, {})[seed] = (curve, -1.0, final)
    return runs


def test_step_6_calls_the_recipe_worse_below_the_margin_on_two_of_three_seeds():
    good = [(0.5, 0.3)] * 3
    scores = {f"{s}_{e}_{a}": good for s in ("maddpg", "matd3") for e in ("default", "preset") for a in ("defaults", "recipe")}
    lines = benchmark.flocking_table(flocking_runs(scores))
    assert lines[-1] == "\nverdict: worse on none: the recipe becomes the defaults" and len(lines) == 2 + 8 + 1
    scores["matd3_preset_recipe"] = [(0.46, 0.3), (0.46, 0.3), (0.6, 0.3)]  # mean 0.507: not 0.03 below
    assert benchmark.flocking_table(flocking_runs(scores))[-1].endswith("the recipe becomes the defaults")
    scores["matd3_preset_recipe"] = [(0.46, 0.3), (0.46, 0.3), (0.5, 0.3)]  # 0.473: 0.027 below
    assert benchmark.flocking_table(flocking_runs(scores))[-1].endswith("the recipe becomes the defaults")
    scores["matd3_preset_recipe"] = [(0.2, 0.3), (0.51, 0.3), (0.51, 0.3)]  # 0.407, 0.09 below, but 1 seed below only
    assert benchmark.flocking_table(flocking_runs(scores))[-1].endswith("the recipe becomes the defaults")
    scores["matd3_preset_recipe"] = [(0.3, 0.3), (0.4, 0.3), (0.6, 0.3)]  # 0.433, 2 of 3 below
    assert benchmark.flocking_table(flocking_runs(scores))[-1] == (
        "\nverdict: worse on matd3 preset final_success: the defaults stay"
    )
    scores["maddpg_default_recipe"] = [(0.5, 0.2)] * 3  # success over training 0.1 below
    assert (
        "worse on maddpg default auc_success, matd3 preset final_success"
        in benchmark.flocking_table(flocking_runs(scores))[-1]
    )
    scores["maddpg_default_recipe"] = [(np.nan, 0.3)] * 3  # a log without a success rate: no verdict, not "none worse"
    assert "(no success rate)" in benchmark.flocking_table(flocking_runs(scores))[-1]
    del scores["maddpg_default_recipe"]
    assert "not yet" in benchmark.flocking_table(flocking_runs(scores))[-1]


def test_step_6_makes_the_flocking_runs_only_when_the_cost_check_passes(monkeypatch, tmp_path, capsys):
    out = str(tmp_path)
    monkeypatch.setitem(benchmark.RECIPE, "spread", ("--updates-per-step", "2"))
    args = args_of("--flocking", "--out", out)
    cost, runs = benchmark.flocking_jobs(args)
    assert benchmark.cost_check(args, cost)[0] is None
    calls = []
    monkeypatch.setattr(benchmark, "run_all", lambda jobs, *rest: calls.append([j.name for j in jobs]) or 0)

    def finish(walls, starts):
        for job, w, start in zip(cost, walls, starts):
            fake_run(out, job, [-1.0], None)
            with open(os.path.join(out, "logs", f"{job.name}__1.json")) as f:
                record = json.load(f)
            record = {**record, "wall_time_s": w, **({} if start is None else {"start_time": start})}
            with open(os.path.join(out, "logs", f"{job.name}__1.json"), "w") as f:
                json.dump(record, f)

    for wall, made in ((900.0, False), (700.0, True)):
        finish((500.0, wall), (1000.0, 1030.0))
        ratio, line = benchmark.cost_check(args, cost)
        assert ratio == wall / 500.0 and f"ratio {wall / 500.0:.2f} (limit 1.5; started together)" in line
        calls.clear()
        assert benchmark.main(args_of("--flocking", "--out", out)) == 0
        assert calls == [["cost_defaults", "cost_recipe"]] + ([[job.name for job in runs]] if made else [])
        capsys.readouterr()
        benchmark.plot_flocking(args_of("--flocking", "--plot", "--out", out))
        said = capsys.readouterr().out
        assert ("the 24 flocking runs are not made (the defaults stay)" in said) != made
        assert ("left out: 24 not run yet" in said) == made  # runs the rule never makes are not "left"
    # one of the two run alone (started 10 minutes apart), or a record without its start: no ratio, no flocking runs
    for starts, said in (((1000.0, 1600.0), "started 600 s apart"), ((1000.0, None), "start times unrecorded")):
        finish((500.0, 600.0), starts)
        ratio, line = benchmark.cost_check(args, cost)
        assert ratio is None and f"not side by side ({said})" in line
        calls.clear()
        assert benchmark.main(args_of("--flocking", "--out", out)) == 0 and calls == [["cost_defaults", "cost_recipe"]]


def test_the_goal_says_how_far_each_script_is_from_the_best_peer_and_the_references():
    """Step 4: met when the CI of P(ours > best peer) does not lie below 1/2 (better above it); on spread the IQM's CI
    must clear the nearest-landmark policy, and the gap to the assignment policy is reported."""
    curve = np.array([[10000.0, -20.0, np.nan]])
    seeds = lambda rs: {s: (curve, r) for s, r in enumerate(rs, 11)}  # noqa: E731
    runs = {
        "maddpg_spread": seeds([-12.0, -12.5, -13.0, -12.2, -12.8]),
        "matd3_spread": seeds([-16.0, -17.0, -16.5, -16.8, -16.2]),
        "lizhi_maddpg_spread": seeds([-14.0, -14.5, -15.0]),
        "lizhi_matd3_spread": seeds([-13.0, -12.9, -12.6]),  # the best peer
    }
    refs = {"nearest landmark": -16.63, "assignment": -9.38}
    maddpg, matd3 = benchmark.goal_lines(runs, "spread", refs, 2000)
    assert maddpg.startswith("- maddpg: against the best peer (lizhi_matd3) P [") and maddpg.count(": met") == 1
    assert "clearly above the nearest landmark (-16.63)" in maddpg and "NOT" not in maddpg
    assert matd3.startswith("- matd3: against the best peer (lizhi_matd3) P [0.00, 0.00]: NOT met")
    assert "NOT clearly above the nearest landmark" in matd3 and "below the assignment policy (-9.38)" in matd3
    runs["maddpg_spread"] = seeds([-10.0] * 5)
    assert "better: met" in benchmark.goal_lines(runs, "spread", refs, 2000)[0]
    assert benchmark.goal_lines({"maddpg_speaker_listener": seeds([-8.0] * 5)}, "speaker_listener", {}, 2000) == [
        "- maddpg: no peer or reference to judge it against yet"
    ]
    # one or two peer seeds: the goal is not judged, whatever P says (here it would say "better: met")
    for few in ([-20.9], [-20.9, -21.0]):
        runs["lizhi_matd3_spread"] = runs["lizhi_maddpg_spread"] = seeds(few)
        maddpg = benchmark.goal_lines(runs, "spread", refs, 2000)[0]
        assert "met" not in maddpg and f"not judged (5 and {len(few)} seeds, 3 a side needed)" in maddpg


def test_the_per_task_command_lines_are_the_recipe_and_the_scripts_take_them():
    """docs/benchmarks.md's per-task lines (step 6, the cost check failed): the flocking ones are the defaults (the
    preset's kwargs paper.py's), the MPE ones a task's env-id, continuous actions and RECIPE's flags, word for word;
    each accepted by its script as paper.py checks a run."""
    import re

    import paper
    from runner import Job

    with open(os.path.join(benchmark.ROOT, "docs", "benchmarks.md")) as f:
        section = f.read().split("## Per-task command lines")[1].split("\n## ")[0]
    lines = [line for block in re.findall(r"```bash\n(.*?)```", section, re.S) for line in block.splitlines()]
    seen, jobs = set(), []
    for line in lines:
        words = shlex.split(line)
        assert words[0] == "python" and words[1] in ("maddpg.py", "matd3.py")
        flags = words[2:]
        if "--env-id" in flags:
            task = next(t for t, env in benchmark.TASKS.items() if env == flags[1])
            assert flags[:4] == ["--env-id", benchmark.TASKS[task], "--env-kwargs", benchmark.CONTINUOUS]
            assert tuple(flags[4:]) == benchmark.RECIPE[task]
        else:
            task = "preset" if flags else "default"
            assert flags in ([], ["--env-kwargs", paper.PAPER_DIFFICULTY])
        seen.add((words[1], task))
        jobs.append(Job(f"{words[1]}_{task}", 1, ("python", os.path.join(benchmark.ROOT, words[1]), *flags), ()))
    tasks = ("default", "preset", *benchmark.TASKS)
    assert seen == {(script, task) for script in ("maddpg.py", "matd3.py") for task in tasks} and len(lines) == 8
    paper.check_commands(jobs)


def test_the_eta_written_for_spread_is_a_tenth_of_the_passive_runs_median_gap(monkeypatch, capsys):
    """Step 7's rule on the committed passive runs (results/benchmark_tuning/runs/*spread_passive*): the median of both
    runs' mh/median_gap from 150k to 300k steps, as tb_summary.py --window prints it; ETA = a tenth of it, two
    significant digits."""
    import sys

    import tb_summary

    runs = os.path.join(benchmark.ROOT, "results", "benchmark_tuning", "runs", "*mh_maddpg_spread_passive*")
    argv = ["tb_summary.py", runs, "--tags", "mh/median_gap", "--window", "150000", "300000"]
    monkeypatch.setattr(sys, "argv", argv)
    tb_summary.main()
    said = capsys.readouterr().out
    assert said.startswith("2 runs: ")
    median = float(said.split("median ")[1].split()[0])
    assert benchmark.ETA["spread"] == float(f"{median / 10:.2g}") == 0.0055
