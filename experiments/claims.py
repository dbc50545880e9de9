"""The paper's claims about its figures (Qiu et al. 2023, Sec. 4), as data, each judged by a rule fixed before the
matrix ran (docs/results.md, "How the claims are judged"). `python experiments/paper.py --plot` prints them.

A claim is a list of parts, each "A beats B on SCORE" for one of success rate and return (the paper says "success rate
and reward" of most claims, and draws both). The scores of a run, from its evaluations (all runs of a claim must end
at the same step, the budget):
    final        the mean of its last `last` evaluations: the tables' final performance
    auc          the mean of all its evaluations (the area under its learning curve per step): how fast it learns
    early_auc    the mean of its evaluations in the first third of the budget
    gain         final minus its first evaluation: how much training improved it
    instability  the mean absolute residual of its evaluations in the second half of the budget from their
                 least-squares line: fluctuation, not trend
    margin       final, judged by the size of the gap: the IQM of A's minus the IQM of B's, at least MARGIN
A part is judged by rliable's probability of improvement P(A > B) over pairs of seeds and its stratified bootstrap
95% CI (plot.verdict): supported when A is "better", not supported when A is "worse" or "equal", inconclusive
otherwise; a margin part by the bootstrap 95% CI of the IQM gap: supported when it lies at or above MARGIN, not
supported when below, inconclusive otherwise. A claim is supported when every part is, not supported when any part is
not, inconclusive otherwise; "not judged" when a configuration it needs has no logs, fewer than MIN_SEEDS runs, or
runs that end at another step than the others (its parts that can be judged are, and listed: a study under way).

Added after the matrix ran, as notes that change no verdict: an end of a CI of P(A > B) that lies within resampling
noise of 1/2 is marked borderline (borderline_ends); a part whose runs all score the same says so (a tie at that
value); a stability claim gets a line on how instability goes with learning (instability_note).

The mid-band study's rules (issue 31, docs/results.md), each a keyword of claims_report, off by default so the
matrix's verdicts stay as they were judged:
    finals     {name: {seed: (step, return, success)}} of each run's end-of-training evaluation (plot.load_finals):
               "final", "margin" and "gain" use it instead of the mean of the last evaluations
    relative   stability relative to the level a run reaches: "instability" becomes its instability over its level
               (the mean of its second-half evaluations minus its first one, relative_instability); a run that has
               not learned (second-half success below LEARNED, or no level gained) has none, and a part with fewer
               than MIN_SEEDS learned runs on a side is "not judged"
    mc_seeds   the Monte Carlo error of every CI end: the bootstrap repeated with this many generator seeds in numpy
               (resampled_improvement, resampled_iqm_gap; the same resamples as rliable's, other draws), the standard
               deviation of each end over them; a part, and a claim resting on it, is "fragile" when an end of its CI
               lies within two of them of its threshold (1/2, or MARGIN)
"""

from dataclasses import dataclass

import numpy as np
from plot import MIN_SEEDS, RETURN, SUCCESS, curves, final_scores, interval_estimates, probability_of_improvement, verdict
from rliable import metrics
from scipy import stats

MARGIN = 0.1  # "by a large margin", "largely superior": at least 10 points of final success rate between the IQMs
BORDERLINE_REPS = 200_000  # resamples behind borderline_ends, a hundred times the CIs' 2,000
LEARNED = 0.05  # relative stability: a run has learned when its second-half evaluations succeed at least this often
SCORES = ("final", "auc", "early_auc", "gain", "instability", "margin")
BOTH = (SUCCESS, RETURN)
FIG2_BASELINES = ("maddpg", "maddpg_gr", "de_maddpg", "seac_maddpg")
FIG3_ABLATIONS = ("maddpg", "mh_maddpg_no_selectivity", "mh_maddpg_no_marl")
FIG4_BASELINES = ("matd3", "matd3_gr", "de_matd3", "seac_matd3")


@dataclass(frozen=True)
class Part:
    """The claim "a beats b on score", for the column (SUCCESS or RETURN) of the runs' evaluations."""

    score: str
    column: int
    a: str
    b: str


def beats(score, pairs, columns=BOTH):
    """The parts "a beats b on score" for every (a, b) of pairs and every column."""
    return tuple(Part(score, column, a, b) for a, b in pairs for column in columns)


# figure: [(the paper's words, the parts that must all hold)]
CLAIMS = {
    "fig2": [
        ("MH-MADDPG learns the fastest", beats("auc", [("mh_maddpg", b) for b in FIG2_BASELINES])),
        (
            "MH-MADDPG achieves the best success rate and reward after training",
            beats("final", [("mh_maddpg", b) for b in FIG2_BASELINES]),
        ),
        ("MADDPG-GR results in poor performance", beats("final", [("maddpg", "maddpg_gr")])),
        (
            "DE-MADDPG and SEAC-MADDPG surpass MADDPG in success rate and reward",
            beats("final", [("de_maddpg", "maddpg"), ("seac_maddpg", "maddpg")]),
        ),
        (
            "DE-MADDPG and SEAC-MADDPG are still inferior to MH-MADDPG",
            beats("final", [("mh_maddpg", "de_maddpg"), ("mh_maddpg", "seac_maddpg")]),
        ),
        (
            "the stability of SEAC-MADDPG is the worst",
            beats("instability", [("seac_maddpg", b) for b in ("mh_maddpg", "maddpg", "maddpg_gr", "de_maddpg")]),
        ),
    ],
    "fig3": [
        (
            "MH-MADDPG is largely superior to the three ablations throughout training",
            beats("auc", [("mh_maddpg", b) for b in FIG3_ABLATIONS])
            + beats("final", [("mh_maddpg", b) for b in FIG3_ABLATIONS])
            + beats("margin", [("mh_maddpg", b) for b in FIG3_ABLATIONS], (SUCCESS,)),
        ),
        (
            "in contrast to 'no help' (MADDPG), 'no MARL' can hardly improve the performance by training",
            beats("gain", [("maddpg", "mh_maddpg_no_marl")]),
        ),
        (
            "'no selectivity' hinders the training in the early stage",
            beats("early_auc", [("mh_maddpg", "mh_maddpg_no_selectivity"), ("maddpg", "mh_maddpg_no_selectivity")]),
        ),
    ],
    "fig4": [
        (
            "MH-MATD3 surpasses the baselines by a large margin in success rate and reward",
            beats("final", [("mh_matd3", b) for b in FIG4_BASELINES])
            + beats("margin", [("mh_matd3", b) for b in FIG4_BASELINES], (SUCCESS,)),
        ),
        (
            "DE-MATD3 and SEAC-MATD3 are even inferior to MATD3",
            beats("final", [("matd3", "de_matd3"), ("matd3", "seac_matd3")]),
        ),
        ("the stability of DE-MATD3 is poor, unlike MH-MATD3", beats("instability", [("de_matd3", "mh_matd3")])),
    ],
}


def scores(seeds, score, column, last, final=None):
    """array (seeds,): each run's score (see the module's docstring) on column, the runs cut to the shortest; final
    ({seed: (step, return, success)} of the end-of-training evaluations) is then "final" (in "margin" and "gain" too)."""
    c = curves(seeds)  # (evaluations, 3, seeds)
    steps, values = c[:, 0, 0], c[:, column]
    if final is not None and score in ("final", "margin", "gain"):
        ended = np.array([final[seed][column] for seed in seeds])
        return ended - values[0] if score == "gain" else ended
    if score in ("final", "margin"):
        return final_scores(seeds, last)[:, column]
    if score == "auc":
        return final_scores(seeds, 0)[:, column]
    if score == "early_auc":
        return values[steps <= steps[-1] / 3].mean(0)
    if score == "gain":
        return final_scores(seeds, last)[:, column] - values[0]
    if score == "instability":
        late_steps, late = steps[steps > steps[-1] / 2], values[steps > steps[-1] / 2]
        design = np.stack([late_steps, np.ones_like(late_steps)], axis=1)  # a line per run: late = design @ (slope, level)
        fit = design @ np.linalg.lstsq(design, late, rcond=None)[0]
        return np.abs(late - fit).mean(0)
    raise ValueError(f"unknown score {score!r}, not one of {SCORES}")


def relative_instability(seeds, column):
    """array (seeds,): each run's instability on column over the level it reaches there, the mean of its second-half
    evaluations minus its first evaluation; NaN for a run that has not learned: its second-half success rate below
    LEARNED, or no level gained on column (not learning is not stability)."""
    c = curves(seeds)
    late = c[:, 0, 0] > c[-1, 0, 0] / 2
    level = c[late, column].mean(0) - c[0, column]
    learned = (c[late, SUCCESS].mean(0) >= LEARNED) & (level > 0)
    return np.where(learned, scores(seeds, "instability", column, 0) / np.where(learned, level, 1.0), np.nan)


def iqm_gap(a, b):
    return np.array([metrics.aggregate_iqm(a) - metrics.aggregate_iqm(b)])


def resampled_improvement(a, b, reps, seed=0):
    """array (reps,): P(A > B) (a tie counting one half) of reps stratified bootstrap resamples of the scores a (seeds,)
    and b (seeds,), each side's seeds drawn with replacement as rliable draws them, from generator seed; in numpy,
    since rliable makes a scipy call per resample. A resample's P is its wins over pairs: count_a @ wins @ count_b /
    pairs, where count_a says how often it drew each seed of a."""
    a, b = np.round(a, 9), np.round(b, 9)  # as plot.probability_of_improvement
    wins = (a[:, None] > b[None]) + 0.5 * (a[:, None] == b[None])  # (seeds of a, seeds of b)
    rng = np.random.default_rng(seed)
    count_a = rng.multinomial(len(a), np.full(len(a), 1 / len(a)), size=reps)  # (reps, seeds of a)
    count_b = rng.multinomial(len(b), np.full(len(b), 1 / len(b)), size=reps)  # (reps, seeds of b)
    return np.einsum("ri,ij,rj->r", count_a, wins, count_b) / (len(a) * len(b))


def resampled_iqm_gap(a, b, reps, seed=0):
    """array (reps,): the IQM of a minus the IQM of b (rliable's aggregate_iqm, a 25% trimmed mean) of reps stratified
    bootstrap resamples, from generator seed."""
    rng = np.random.default_rng(seed)
    draw = lambda x: x[rng.integers(0, len(x), size=(reps, len(x)))]  # noqa: E731
    return stats.trim_mean(draw(a), 0.25, axis=1) - stats.trim_mean(draw(b), 0.25, axis=1)


def fragile_ends(a, b, reps, mc_seeds, ends, margin=False):
    """The ends of a part's 95% CI (ends: (low, high)) that lie within two Monte Carlo standard deviations of their
    threshold (1/2 for P(A > B), MARGIN for a margin part's IQM gap), as text; the standard deviation of each end over
    mc_seeds repeats of the bootstrap with reps resamples from other generator seeds (a deterministic end, every
    resample alike, is never fragile)."""
    resample = resampled_iqm_gap if margin else resampled_improvement
    threshold = MARGIN if margin else 0.5
    repeats = np.array([np.percentile(resample(a, b, reps, seed), [2.5, 97.5]) for seed in range(mc_seeds)])
    repeats = np.round(repeats, 9)  # 0.6 - 0.5 is 0.0999...: float noise is no Monte Carlo error
    sd = repeats.std(0, ddof=1)
    return [
        f"{name} end {end:.3f} fragile: within 2 x {s:.4f} (its sd over {mc_seeds} bootstrap seeds) of {threshold:g}"
        for name, end, s in zip(("lower", "upper"), ends, sd)
        if s > 1e-9 and abs(end - threshold) <= 2 * s  # a deterministic end: the std of equal floats is not 0 exactly
    ]


def borderline_ends(a, b, reps):
    """The ends of the 95% CI of P(A > B) from reps resamples that another seed of its resamples could put on the other
    side of 1/2, as text: an end whose share of BORDERLINE_REPS resamples beyond 1/2 (P <= 1/2 for the lower end, which
    must lie above 1/2 for "better"; P >= 1/2 for the upper end) is within two standard errors of 2.5% at reps resamples
    (the binomial error of that share, sqrt(share (1 - share) / reps))."""
    p = resampled_improvement(a, b, BORDERLINE_REPS)
    ends = []
    for end, share, beyond in (("lower", (p <= 0.5).mean(), "<="), ("upper", (p >= 0.5).mean(), ">=")):
        if abs(share - 0.025) <= 2 * np.sqrt(share * (1 - share) / reps):
            ends.append(f"{end} end borderline: {share:.1%} of {BORDERLINE_REPS:,} resamples {beyond} 1/2")
    return ends


def judge_part(runs, part, last, reps, finals=None, relative=False, mc_seeds=0):
    """(the measurement as text, "supported" / "not supported" / "inconclusive" / "not judged", with ", fragile" when
    mc_seeds marks it so) of one part; finals, relative and mc_seeds as claims_report's."""
    if relative and part.score == "instability":
        if any(np.isnan(curves(runs[name])[:, SUCCESS]).any() for name in (part.a, part.b)):  # no success: no level
            return "no values (NaN)", "inconclusive"
        a, b = (relative_instability(runs[name], part.column) for name in (part.a, part.b))
        learned = {name: x[~np.isnan(x)] for name, x in ((part.a, a), (part.b, b))}
        if min(len(x) for x in learned.values()) < MIN_SEEDS:
            said = ", ".join(f"{name} learned in {len(learned[name])} of {len(runs[name])} runs" for name in learned)
            return f"{said} (stability relative to the level needs {MIN_SEEDS} learned runs a side)", "not judged"
        a, b = learned.values()
    else:
        ended = part.score in ("final", "gain", "margin")  # the scores finals replaces; the others need none
        a, b = (
            scores(runs[name], part.score, part.column, last, None if finals is None or not ended else finals[name])
            for name in (part.a, part.b)
        )
    if np.isnan(a).any() or np.isnan(b).any():  # an env without a success rate
        return "no values (NaN)", "inconclusive"
    margin = part.score == "margin"
    if margin:
        points, cis = interval_estimates({"gap": (a[:, None], b[:, None])}, iqm_gap, reps)
        gap, low, high = np.round([points["gap"][0], *cis["gap"][:, 0]], 9)  # 0.7 - 0.6 is 0.0999...: a gap of 0.1
        judged = "supported" if low >= MARGIN else "not supported" if high < MARGIN else "inconclusive"
        measured, notes = f"IQM gap {gap:+.2f} [{low:+.2f}, {high:+.2f}] (needs >= {MARGIN})", []
    else:
        point, low, high = probability_of_improvement(a, b, reps)
        outcome = verdict(low, high, min(len(a), len(b)))
        judged = {"better": "supported", "worse": "not supported", "equal": "not supported"}.get(outcome, "inconclusive")
        every = np.unique(np.round(np.concatenate([a, b]), 9))
        tie = [f"every run {every[0]:.2f}: a tie"] if len(every) == 1 else []
        measured, notes = (
            f"P(A > B) = {point:.2f} [{low:.2f}, {high:.2f}]",
            tie or ([] if mc_seeds else borderline_ends(a, b, reps)),
        )
        measured += f" ({len(a)} vs {len(b)} learned runs)" if relative and part.score == "instability" else ""
    fragile = fragile_ends(a, b, reps, mc_seeds, (low, high), margin) if mc_seeds else []
    return "; ".join([measured, *notes, *fragile]), judged + (", fragile" if fragile else "")


def judge_claim(verdicts):
    """A claim's verdict from its parts' verdicts (", fragile" marks a part whose CI end lies within Monte Carlo error
    of its threshold): not supported when any part is (fragile when each such part is), supported when every part is
    (fragile when any is), "not judged" when no part could be, otherwise inconclusive (fragile when any part is: one
    could tip it)."""
    plain = [v.removesuffix(", fragile") for v in verdicts]
    fragile = [v.endswith(", fragile") for v in verdicts]
    if "not supported" in plain:
        deciding = [f for v, f in zip(plain, fragile) if v == "not supported"]
        return "not supported" + (", fragile" if all(deciding) else "")
    if all(v == "supported" for v in plain):
        return "supported" + (", fragile" if any(fragile) else "")
    if all(v == "not judged" for v in plain):
        return "not judged"
    return "inconclusive" + (", fragile" if any(fragile) else "")


def unjudgeable(runs, names):
    """Why a claim over the configurations names cannot be judged (None when it can): no logs, too few seeds, or
    runs that end at different steps (a part would compare A at one horizon with B at another)."""
    missing = [name for name in names if name not in runs]
    if missing:
        return f"no logs of {', '.join(missing)}"
    few = [f"{name} ({len(runs[name])})" for name in names if len(runs[name]) < MIN_SEEDS]
    if few:
        return f"fewer than {MIN_SEEDS} seeds: {', '.join(few)}"
    ends = {name: sorted({int(r[-1, 0]) for r in runs[name].values()}) for name in names}
    if len({end for e in ends.values() for end in e}) > 1:
        return "runs end at different steps: " + ", ".join(f"{name} {'/'.join(map(str, e))}" for name, e in ends.items())
    return None


def instability_note(runs, names, last, labels):
    """A line under a stability claim over the configurations names: over every run of runs, the Pearson r of a run's
    return instability with its final success rate, then each configuration's median return instability and final
    success IQM (None where a success rate is NaN): where r is high, a configuration that fluctuates less may mainly
    learn less."""
    score = lambda name, s, column: scores(runs[name], s, column, last)
    instability = np.concatenate([score(name, "instability", RETURN) for name in runs])
    success = np.concatenate([score(name, "final", SUCCESS) for name in runs])
    if np.isnan(success).any():
        return None
    r = np.corrcoef(instability, success)[0, 1]
    medians = ", ".join(
        f"{labels.get(name, name)} {np.median(score(name, 'instability', RETURN)):.2f} "
        f"({metrics.aggregate_iqm(score(name, 'final', SUCCESS)[:, None]):.2f})"
        for name in names
    )
    return (
        f"Return instability and learning: over all {len(success)} runs, a run's return instability correlates "
        f"r = {r:.2f} with its final success rate; median return instability (final success IQM): {medians}"
    )


def blocked(runs, parts, finals=None):
    """Why the parts cannot be judged together (None when they can): unjudgeable's reasons over their
    configurations, or, with finals, runs without the end-of-training evaluation a final, gain or margin part needs."""
    why = unjudgeable(runs, sorted({name for part in parts for name in (part.a, part.b)}))
    if why is None and finals is not None:
        ended = {n for part in parts if part.score in ("final", "gain", "margin") for n in (part.a, part.b)}
        no_final = sorted(n for n in ended if not set(runs[n]) <= set(finals.get(n, {})))
        why = f"no end-of-training evaluation: {', '.join(no_final)}" if no_final else None
    return why


def claims_report(runs, figures, last, reps, labels=None, finals=None, relative=False, mc_seeds=0):
    """Markdown lines: for each claim of the figures, its verdict, then a table of its parts; labels: {figure: {name:
    legend label}} (default: the names); finals, relative, mc_seeds: the mid-band study's rules (the module's
    docstring), off by default. A claim that cannot be judged yet (blocked) still gets the table of the parts that can
    be, the others "not judged" with why, while its configurations come in; its verdict waits for all of them."""
    lines = []
    for figure in figures:
        names = (labels or {}).get(figure, {})
        for words, parts in CLAIMS[figure]:
            why = blocked(runs, parts, finals)
            ready = [part for part in parts if blocked(runs, [part], finals) is None] if why else parts
            if why:
                some = f"; {len(ready)} of its {len(parts)} parts can be, below" if ready else ""
                lines += [f'**{figure}: "{words}": not judged** ({why}{some})', ""]
                if not ready:
                    continue
            judged = {part: judge_part(runs, part, last, reps, finals, relative, mc_seeds) for part in ready}
            if not why:
                lines += [f'**{figure}: "{words}": {judge_claim([v for _, v in judged.values()])}**', ""]
            lines += ["| A beats B | score | measured | part |", "|---|---|---|---|"]
            for part in parts:
                measured, v = judged.get(part) or (f"not yet: {blocked(runs, [part], finals)}", "not judged")
                column = "success" if part.column == SUCCESS else "return"
                a, b = (names.get(name, name) for name in (part.a, part.b))
                lines.append(f"| {a} > {b} | {part.score}, {column} | {measured} | {v} |")
            lines.append("")
            if not why and any(part.score == "instability" for part in parts):
                note = instability_note(runs, dict.fromkeys(name for part in parts for name in (part.a, part.b)), last, names)
                lines += [note, ""] if note else []
    return lines


def describe(parts):
    """The parts of a claim in a line: "score (columns): a > b1, b2; ..." in the order they are listed."""
    columns = {}  # (score, a, b) -> the columns it is judged on
    for p in parts:
        columns.setdefault((p.score, p.a, p.b), []).append("success" if p.column == SUCCESS else "return")
    groups = {}  # (score, columns, a) -> every b
    for (score, a, b), cols in columns.items():
        groups.setdefault((score, " and ".join(cols), a), []).append(b)
    return "; ".join(f"{score} ({cols}): {a} > {', '.join(bs)}" for (score, cols, a), bs in groups.items())


def rules_table():
    """Markdown lines: every claim and its parts, as docs/results.md lists them (a test keeps the two the same)."""
    lines = ["| figure | the paper's words | parts: score (columns): A > each B |", "|---|---|---|"]
    for figure, claim_list in CLAIMS.items():
        lines += [f"| {figure[-1]} | {words} | {describe(parts)} |" for words, parts in claim_list]
    return lines
