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
