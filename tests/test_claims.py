"""experiments/claims.py's notes beside a verdict (issue 27), none of which changes one: a CI end of P(A > B) within
resampling noise of 1/2 is marked borderline, a part whose runs all score the same says it is a tie at that value, and
a stability claim says how instability goes with learning. The matrix's own numbers stand in where they are the case."""

import claims
import numpy as np
import pytest

# final scores of the matrix's runs (docs/results.md), seeds 1-5: success of MH-MATD3 and MATD3, return of MH-MADDPG
# and DE-MADDPG; P(A > B)'s CI has an end near 1/2 in both
MH_MATD3_SUCCESS = [0.036, 0.08, 0.062, 0.024, 0.018]
MATD3_SUCCESS = [0.06, 0.048, 0.214, 0.13, 0.08]
MH_MADDPG_RETURN = [1.582, 1.78, 1.968, 1.724, 1.706]
DE_MADDPG_RETURN = [1.584, 1.612, 1.656, 1.588, 1.43]


def one_evaluation(values):
    """Runs of one evaluation each, of these success rates (score "final" with last=1 is that evaluation)."""
    return {seed: np.array([[300, 0.0, v]]) for seed, v in enumerate(values, 1)}


def test_resampled_improvement_has_the_bootstrap_distribution_of_p():
    # a = (1, 0, 0) against three ties at 0.5: a resample's P is the share of 1s it drew, P >= 1/2 when it drew 2 or 3
    p = claims.resampled_improvement(np.array([1.0, 0.0, 0.0]), np.full(3, 0.5), 200_000)
    assert set(np.round(np.unique(p), 9)) == {0.0, round(1 / 3, 9), round(2 / 3, 9), 1.0}
    assert (p >= 0.5).mean() == pytest.approx(7 / 27, abs=0.005)  # 3 (1/3)^2 (2/3) + (1/3)^3
    assert np.array_equal(p, claims.resampled_improvement(np.array([1.0, 0.0, 0.0]), np.full(3, 0.5), 200_000))


def test_a_ci_end_within_resampling_noise_of_one_half_is_marked_borderline_and_keeps_its_verdict():
    runs = {"mh": one_evaluation(MH_MATD3_SUCCESS), "plain": one_evaluation(MATD3_SUCCESS)}
    part = claims.Part("final", claims.SUCCESS, "mh", "plain")
    assert claims.judge_part(runs, part, 1, 2000) == (
        "P(A > B) = 0.18 [0.00, 0.48]; upper end borderline: 2.8% of 200,000 resamples >= 1/2",
        "not supported",
    )
    # the lower end, which must lie above 1/2 for "better": P(A > B) = 0.84 [0.52, 1.00] on the page
    assert claims.borderline_ends(np.array(MH_MADDPG_RETURN), np.array(DE_MADDPG_RETURN), 2000) == [
        "lower end borderline: 2.2% of 200,000 resamples <= 1/2"
    ]


def test_borderline_is_judged_at_the_cis_own_resample_count():
    a, b = np.array(MH_MATD3_SUCCESS), np.array(MATD3_SUCCESS)
    assert claims.borderline_ends(a, b, 2000) == ["upper end borderline: 2.8% of 200,000 resamples >= 1/2"]
    assert claims.borderline_ends(a, b, 200_000) == []  # 2.8% is 8 binomial errors from 2.5% at 200,000 resamples
    # every resample on one side of 1/2: no seed of any count of resamples moves an end across it
    assert claims.borderline_ends(np.arange(5.0) + 10, np.arange(5.0), 100) == []


def test_a_part_whose_runs_all_score_the_same_is_called_a_tie_at_that_value():
    runs = {name: {seed: np.zeros((3, 3)) for seed in (1, 2, 3)} for name in ("a", "b")}
    assert claims.judge_part(runs, claims.Part("early_auc", claims.SUCCESS, "a", "b"), 1, 100) == (
        "P(A > B) = 0.50 [0.50, 0.50]; every run 0.00: a tie",
        "not supported",
    )


def test_a_stability_claim_says_how_instability_goes_with_learning():
    # steps 1-6, second half 4-6; a learner's seed s returns 0, s, 0 there (mean absolute residual 4 s / 9 from its
    # level line) and ends at success s / 10; a steady run is flat at 0: instability and success are proportional
    learner = {s: np.array([[t, s * (t == 5), s / 10 * (t == 6)] for t in range(1, 7)], float) for s in (1, 2, 3)}
    steady = {s: np.array([[t, 1.0, 0.0] for t in range(1, 7)]) for s in (1, 2, 3)}
    runs = {"de_matd3": steady, "mh_matd3": learner}
    labels = {"fig4": {"de_matd3": "DE-MATD3", "mh_matd3": "MH-MATD3"}}
    note = (
        "Return instability and learning: over all 6 runs, a run's return instability correlates r = 1.00 with its "
        "final success rate; median return instability (final success IQM): DE-MATD3 0.00 (0.00), MH-MATD3 0.89 (0.20)"
    )
    assert claims.instability_note(runs, ["de_matd3", "mh_matd3"], 1, labels["fig4"]) == note
    lines = claims.claims_report(runs, ["fig4"], 1, 50, labels)
    claim = lines.index('**fig4: "the stability of DE-MATD3 is poor, unlike MH-MATD3": not supported**')
    assert note in lines[claim:] and lines.count(note) == 1  # under the stability claim, not under the others
    runs["de_matd3"] = {s: np.where(np.arange(3) == 2, np.nan, r) for s, r in steady.items()}  # no success rate
    assert claims.instability_note(runs, ["de_matd3", "mh_matd3"], 1, {}) is None


def test_a_claim_not_judged_yet_lists_the_parts_its_runs_can_judge():
    """A study under way (issue 31): MH-MATD3 and MATD3 are in, the other baselines not; the claim waits for them,
    and its parts against MATD3 are judged and listed, the others said to wait."""
    runs = {"mh_matd3": one_evaluation([0.1, 0.2, 0.3]), "matd3": one_evaluation([0.6, 0.7, 0.8])}
    lines = claims.claims_report(runs, ["fig4"], 1, 50)
    head = lines.index(
        '**fig4: "MH-MATD3 surpasses the baselines by a large margin in success rate and reward": not judged** '
        "(no logs of de_matd3, matd3_gr, seac_matd3; 3 of its 12 parts can be, below)"
    )
    table = lines[head + 2 : head + 17]
    assert table[2].startswith("| mh_matd3 > matd3 | final, success | P(A > B) = 0.00 [0.00, 0.00]")
    assert table[2].endswith("| not supported |") and len(table) == 15 and table[-1] == ""
    assert "| mh_matd3 > de_matd3 | final, success | not yet: no logs of de_matd3 | not judged |" in table
    assert sum(line.endswith("| not judged |") for line in table) == 9
    # a claim none of whose parts can be judged is one line, as before
    assert lines[
        lines.index(
            '**fig4: "DE-MATD3 and SEAC-MATD3 are even inferior to MATD3": not judged** (no logs of de_matd3, seac_matd3)'
        )
        + 2
    ].startswith("**fig4:")


# The mid-band study's rules (issue 31): the end-of-training evaluation as "final", stability relative to the level
# reached, and the Monte Carlo error of every CI end with "fragile" marks.


def test_the_end_of_training_evaluation_is_final_when_given():
    """By their last periodic evaluations A is below B; by their end-of-training evaluations it is above."""
    runs = {"a": one_evaluation([0.1, 0.2, 0.3]), "b": one_evaluation([0.5, 0.5, 0.5])}
    finals = {
        "a": {s: np.array([300, 0.0, 0.8 + s / 100]) for s in (3, 1, 2)},
        "b": {s: np.array([300, 0.0, 0.2]) for s in (1, 2, 3)},
    }
    part = claims.Part("final", claims.SUCCESS, "a", "b")
    assert claims.judge_part(runs, part, 1, 200)[1] == "not supported"
    assert claims.judge_part(runs, part, 1, 200, finals)[1] == "supported"
    gain = claims.scores(runs["a"], "gain", claims.SUCCESS, 1, finals["a"])
    assert np.allclose(gain, [0.81 - 0.1, 0.82 - 0.2, 0.83 - 0.3])  # each run's final minus its own first evaluation
    del finals["b"][2]
    auc_only = claims.claims_report(
        {"mh_matd3": runs["a"], "de_matd3": runs["b"]}, ["fig4"], 1, 50, finals=finals | {"de_matd3": {}}
    )
    assert '**fig4: "the stability of DE-MATD3 is poor, unlike MH-MATD3": not judged**' not in auc_only  # no final in it
    lines = claims.claims_report(
        {"mh_matd3": runs["a"], "matd3": runs["b"], **{n: runs["b"] for n in claims.FIG4_BASELINES}},
        ["fig4"],
        1,
        50,
        finals=finals,
    )
    assert any("not judged** (no end-of-training evaluation:" in line for line in lines)


def test_stability_relative_to_the_level_leaves_out_runs_that_have_not_learned():
    """Steps 1-6, second half 4-6. A learner at success level 0.5 wobbling +-0.1 has instability 4 * 0.1 / 9 and relative
    instability that over 0.5; a run that never succeeds has none, so a claim that rests on it is not judged, where the
    matrix's absolute rule called the non-learner the more stable."""

    def run(level, wobble):
        late = {4: level, 5: level + wobble, 6: level}
        return np.array([[t, 0.0, late.get(t, 0.0)] for t in range(1, 7)])

    learner = {s: run(0.5, 0.1 * s) for s in (1, 2, 3)}
    flat = {s: run(0.0, 0.0) for s in (1, 2, 3)}
    rel = claims.relative_instability(learner, claims.SUCCESS)
    assert np.allclose(rel, [4 * 0.1 * s / 9 / (0.5 + 0.1 * s / 3) for s in (1, 2, 3)])
    assert np.isnan(claims.relative_instability(flat, claims.SUCCESS)).all()
    runs = {"flat": flat, "learner": learner}
    part = claims.Part("instability", claims.SUCCESS, "flat", "learner")
    assert claims.judge_part(runs, part, 1, 200)[1] == "not supported"  # absolute: the flat run fluctuates less
    measured, judged = claims.judge_part(runs, part, 1, 200, relative=True)
    assert judged == "not judged" and measured.startswith("flat learned in 0 of 3 runs, learner learned in 3 of 3 runs")
    falling = {s: r.copy() for s, r in learner.items()}
    for r in falling.values():
        r[:, 1] = -np.arange(6.0)  # learns to succeed, while its return falls: no level gained on the return
    assert np.isnan(claims.relative_instability(falling, claims.RETURN)).all()
    assert not np.isnan(claims.relative_instability(falling, claims.SUCCESS)).any()
    steady = {s: run(0.5, 0.01) for s in (1, 2, 3)}  # the same level, a tenth of the wobble
    runs["steady"] = steady
    measured, judged = claims.judge_part(
        runs, claims.Part("instability", claims.SUCCESS, "learner", "steady"), 1, 200, relative=True
    )
    assert judged == "supported" and measured.endswith("(3 vs 3 learned runs)")
    assert claims.judge_claim(["not judged", "not judged"]) == "not judged"
    assert claims.judge_claim(["supported", "not judged"]) == "inconclusive"


def test_resampled_iqm_gap_matches_rliables_bootstrap_within_resampling_noise():
    from plot import interval_estimates

    a, b = np.array([0.5, 0.6, 0.62, 0.7, 0.9, 0.3]), np.array([0.4, 0.45, 0.5, 0.55, 0.2, 0.52])
    _, cis = interval_estimates({"gap": (a[:, None], b[:, None])}, claims.iqm_gap, 5000)
    ours = np.percentile(claims.resampled_iqm_gap(a, b, 5000), [2.5, 97.5])
    assert np.allclose(ours, cis["gap"][:, 0], atol=0.015)
    p = claims.resampled_improvement(a, b, 5000, seed=3)
    from plot import probability_of_improvement

    assert np.allclose(np.percentile(p, [2.5, 97.5]), probability_of_improvement(a, b, 5000)[1:], atol=0.03)


def test_a_ci_end_within_two_monte_carlo_sds_of_its_threshold_is_fragile():
    """The matrix's MH-MATD3 against MATD3 on success: the upper end 0.48 at 2,000 resamples lies within Monte Carlo
    error of 1/2 (at 2,000 resamples the end moves by about 0.02 between generator seeds); ten runs against ten
    separated ones are never fragile."""
    runs = {"mh": one_evaluation(MH_MATD3_SUCCESS), "plain": one_evaluation(MATD3_SUCCESS)}
    part = claims.Part("final", claims.SUCCESS, "mh", "plain")
    measured, judged = claims.judge_part(runs, part, 1, 2000, mc_seeds=20)
    assert judged == "not supported, fragile" and "upper end 0.480 fragile: within 2 x" in measured
    assert "borderline" not in measured  # the Monte Carlo error replaces the borderline note
    runs = {"hi": one_evaluation(np.arange(10) / 20 + 0.5), "lo": one_evaluation(np.arange(10) / 20)}
    assert claims.judge_part(runs, claims.Part("final", claims.SUCCESS, "hi", "lo"), 1, 2000, mc_seeds=20)[1] == "supported"
    gap = claims.fragile_ends(np.full(5, 0.6), np.full(5, 0.5), 2000, 20, (0.1, 0.1), margin=True)
    assert gap == []  # every resample gives the same gap: deterministic, not fragile
    a, b = np.array([0.3, 0.35, 0.4, 0.45, 0.5]), np.array([0.2, 0.25, 0.3, 0.35, 0.4])  # IQM gap 0.1, noisy
    low = np.percentile(claims.resampled_iqm_gap(a, b, 2000), 2.5)
    said = claims.fragile_ends(a, b, 2000, 20, (low, 0.1), margin=True)  # an end put on the threshold: fragile
    assert said and said[-1].startswith("upper end 0.100 fragile") and said[-1].endswith("of 0.1")
    assert claims.fragile_ends(a, b, 2000, 20, (low, 0.5), margin=True) == []  # judged against 0.1, not 1/2


def test_a_claim_is_fragile_when_a_part_deciding_it_is():
    assert claims.judge_claim(["supported", "supported, fragile"]) == "supported, fragile"
    assert claims.judge_claim(["supported", "supported"]) == "supported"
    assert claims.judge_claim(["not supported", "not supported, fragile"]) == "not supported"  # one robust refusal
    assert claims.judge_claim(["supported", "not supported, fragile"]) == "not supported, fragile"
    assert claims.judge_claim(["inconclusive", "supported, fragile"]) == "inconclusive, fragile"
    assert claims.judge_claim(["inconclusive", "supported"]) == "inconclusive"


def test_load_finals_reads_the_last_end_of_training_evaluation(tmp_path):
    from plot import load_finals

    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "maddpg__3.log").write_text(
        "python maddpg.py\n# git commit abc\nglobal_step=10000, SPS=1, eval_return=1.00, eval_success_rate=0.10\n"
        "final_eval: global_step=300000, episodes=256, eval_return=2.50, eval_success_rate=0.45\n"
    )
    (tmp_path / "logs" / "matd3__1.log").write_text("global_step=10000, SPS=1, eval_return=1.00, eval_success_rate=0.10\n")
    finals = load_finals([str(tmp_path)])
    assert list(finals) == ["maddpg"] and np.array_equal(finals["maddpg"][3], [300000, 2.5, 0.45])
