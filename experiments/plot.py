"""Learning curves and the final-performance table from the logs that experiments/run.py keeps.

    python experiments/plot.py results/maddpg results/mh_maddpg --out docs/figures/mh_vs_maddpg.png

Reads every `logs/NAME__SEED.log` under the given folders (the evaluation lines the scripts print), groups runs by
NAME, and draws evaluation success rate (fifth-root y scale, as the paper) and evaluation return (symmetric-log y
scale, linear within +-0.1) against environment steps: the IQM (interquartile mean) over seeds with a 95% confidence
band. Prints a markdown table of final performance (the mean of each run's last --last evaluations; --last 0: of all
of them, how fast it learns): mean +- std over seeds (ddof 0), and the mean and the IQM with 95% CIs; with
--improvement-of NAME, a second table of the probability that NAME's final performance beats each other run's
(--improvement-over NAME: that each other run's beats NAME's), with its verdict: "better" when the 95% CI lies above
1/2, "worse" when below, "equal" when every score ties, "inconclusive" otherwise ("too few seeds" below 3 runs a side,
"not compared" when the two end at different steps). Statistics by rliable (Agarwal et al. 2021): stratified
bootstrap percentile CIs over seeds, seeded, so a table is the same on every call. A run that ends before the other
seeds of its name, or evaluates at other steps, is left out with a note.

Figures never mix code silently: the logs must all record the same git commit (their second line), or commits whose
run code is the same (the scripts those runs ran, named by each log's first line, flocking_env.py and
requirements.txt: a study commits its logs and docs as it goes, and a change to one script leaves the runs of the
others comparable), or plot.py stops with one line unless --allow-mixed-commits. A "+dirty" commit counts as its
base commit (the uncommitted changes are not recorded, so two dirty runs could not be told apart either); the note
under the table says how many runs were dirty. Logs that record no commit (written before run.py recorded it) count
as one commit, "unrecorded".
"""

import argparse
import glob
import os
import re
import subprocess
import warnings
from collections import Counter, defaultdict
from itertools import zip_longest

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from rliable import library as rly  # noqa: E402

EVAL_LINE = re.compile(r"global_step=(\d+), SPS=\d+, eval_return=([^,\s]+), eval_success_rate=(\S+)")
COMMIT_LINE = re.compile(r"^# git commit (\S+)$", re.MULTILINE)
SCRIPT_WORD = re.compile(r"(\S+\.py)(?:\s|$)")  # the script in a log's first line, the command
SUCCESS, RETURN = 2, 1  # columns of a run's evaluations: step, return, success
MIN_SEEDS = 3  # fewest runs per side for a verdict: 3 vs 3 seeds all separated by chance has probability 1/20


def load(folders):
    """({name: {seed: array (evaluations, 3) of step, return, success}}, {name: {seed: git commit of the run}},
    {name: {seed: the script it ran, None when its command names none}})"""
    runs, commits, scripts = defaultdict(dict), defaultdict(dict), defaultdict(dict)
    for folder in folders:
        for path in sorted(glob.glob(os.path.join(folder, "logs", "*__*.log"))):
            name, seed = os.path.basename(path)[: -len(".log")].rsplit("__", 1)
            if not (seed.isdigit() and os.path.isfile(path)):  # not a run's log (NAME__SEED.log): a copy, a folder
                continue
            with open(path, errors="replace") as f:  # a damaged byte must not hide the run's other lines
                text = f.read()
            rows = [tuple(float(x) for x in m.groups()) for m in EVAL_LINE.finditer(text)]
            if rows:
                runs[name][int(seed)] = np.array(rows)
                commit = COMMIT_LINE.search(text)
                commits[name][int(seed)] = commit.group(1) if commit else "unrecorded"
                script = SCRIPT_WORD.search(text.split("\n", 1)[0])
                scripts[name][int(seed)] = os.path.basename(script.group(1)) if script else None
    return runs, commits, scripts


FINAL_EVAL_LINE = re.compile(r"final_eval: global_step=(\d+), episodes=\d+, eval_return=([^,\s]+), eval_success_rate=(\S+)")


def load_finals(folders):
    """{name: {seed: array (3,) of step, return, success}} of every log's end-of-training evaluation (the scripts'
    `final_eval:` line, --final-eval-episodes); a log without one is left out."""
    finals = defaultdict(dict)
    for folder in folders:
        for path in sorted(glob.glob(os.path.join(folder, "logs", "*__*.log"))):
            name, seed = os.path.basename(path)[: -len(".log")].rsplit("__", 1)
            if not (seed.isdigit() and os.path.isfile(path)):
                continue
            with open(path, errors="replace") as f:
                found = FINAL_EVAL_LINE.findall(f.read())
            if found:
                finals[name][int(seed)] = np.array([float(x) for x in found[-1]])
    return dict(finals)


def records_without_logs(folders, names=None):
    """Notes on the runs (of names, default all) whose record logs/NAME__SEED.json has lost its log: not drawn."""
    paths = [path for folder in folders for path in sorted(glob.glob(os.path.join(folder, "logs", "*__*.json")))]
    paths = [p for p in paths if names is None or os.path.basename(p).rsplit("__", 1)[0] in names]
    return [
        f"left out: {p.removesuffix('.json')}.log is missing (its record is there)"
        for p in paths
        if not os.path.isfile(p.removesuffix(".json") + ".log")
    ]


def logs_without_evaluations(folders, runs, names=None):
    """Notes on the run logs logs/NAME__SEED.log (of names, default all) under folders in which load found no
    evaluation line (runs as load gives them): a run that has not evaluated yet, or a damaged log; not drawn."""
    paths = [path for folder in folders for path in sorted(glob.glob(os.path.join(folder, "logs", "*__*.log")))]
    runs_of = [os.path.basename(path)[: -len(".log")].rsplit("__", 1) for path in paths]
    return [
        f"left out: {path} has no evaluation line (not evaluated yet, or damaged)"
        for path, (name, seed) in zip(paths, runs_of)
        if seed.isdigit() and os.path.isfile(path) and int(seed) not in runs.get(name, {}) and name in (names or [name])
    ]


RUN_CODE = (":(glob)*.py", "requirements.txt")  # what a run may execute: the top-level scripts, the env, the pins
SHARED_CODE = ("flocking_env.py", "requirements.txt")  # what every script executes besides itself
# a run's script that is not a top-level one: the files it executes (the peer's driver, its shim, and the evaluation it
# scores the peer's actors with)
CODE_OF = {"peer_lizhi.py": ("experiments/peer_lizhi.py", "experiments/lizhi_make_env.py", "maddpg.py")}


def same_code(commits, scripts=None, root=None):
    """True when git knows every commit and they hold the same run code: the scripts named, flocking_env.py and
    requirements.txt (each script imports only flocking_env.py from the project; no script named: only these two),
    or, when the scripts are not known (None, or None among them), every top-level script; a script of CODE_OF counts as
    the files it executes. Commits may differ in docs,
    results, tests, experiments/, benchmark/ and the scripts not named."""
    root = root or os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    if scripts is None or None in scripts:
        paths = RUN_CODE
    else:
        paths = (*sorted({path for script in scripts for path in CODE_OF.get(script, (script,))}), *SHARED_CODE)
    first, *others = commits
    for commit in others:
        try:
            diff = subprocess.run(["git", "diff", "--quiet", first, commit, "--", *paths], cwd=root, capture_output=True)
        except OSError:
            return False
        if diff.returncode != 0:  # 1: the code differs; 128: a commit git does not know ("unrecorded", another clone)
            return False
    return True


def check_commits(commits, allow_mixed, scripts=None, root=None, prog="plot.py"):
    """The one-line note on the commits behind the runs (scripts: {name: {seed: script}} as load gives them, to
    compare only the code the runs ran); exits with one line when their code differs, unless allow_mixed. The code is
    the same when every script is the same at the commits of the runs that ran it (a change to mh_maddpg.py between
    MADDPG's runs and MH's does not count) and flocking_env.py and requirements.txt are the same at all of them."""
    every = [commit for seeds in commits.values() for commit in seeds.values()]
    bases = Counter(commit.removesuffix("+dirty") for commit in every)
    listing = ", ".join(f"{base[:12]} ({count} run{'s' * (count > 1)})" for base, count in bases.most_common())
    if len(bases) > 1:
        ran = defaultdict(set)  # script: the commits of the runs that ran it
        for name, seeds in commits.items():
            for seed, commit in seeds.items():
                ran[scripts[name][seed] if scripts else None].add(commit.removesuffix("+dirty"))
        if None in ran:  # a run whose script is unknown: every script counts, at every commit
            same = same_code(list(bases), None, root)
        else:
            same = same_code(list(bases), set(), root) and all(same_code(sorted(c), {s}, root) for s, c in ran.items())
        if not same and not allow_mixed:
            error = f"the logs record {len(bases)} git commits: {listing}; rerun at one commit or pass --allow-mixed-commits"
            raise SystemExit(f"{prog}: error: {error}")
        listing += " (the same code)" if same else " (different code, allowed by --allow-mixed-commits)"
    dirty = sum(commit.endswith("+dirty") for commit in every)
    return f"git commit {listing}" + (f", {dirty} of them with uncommitted changes (+dirty)" if dirty else "")


def complete_runs(runs):
    """(runs without those that end before the longest run of their name or evaluate at other steps than the most of
    its seeds that reach that end, a note on each run left out). curves lines runs up by evaluation, so a run in
    progress, stopped or failed would otherwise cut every seed of its name to its length, and a log that lost an
    evaluation line would set its evaluations against its other seeds' of other steps, without a word."""
    kept, notes = {}, []
    for name, seeds in runs.items():
        end = max(r[-1, 0] for r in seeds.values())
        steps = Counter(tuple(r[:, 0]) for r in seeds.values() if r[-1, 0] == end).most_common(1)[0][0]
        kept[name] = {seed: r for seed, r in seeds.items() if tuple(r[:, 0]) == steps}
        for seed, r in seeds.items():
            if r[-1, 0] < end:
                notes.append(f"left out: {name} seed {seed} ends at step {r[-1, 0]:.0f}, its other seeds at {end:.0f}")
            elif seed not in kept[name]:
                first = next(k for k, (t, u) in enumerate(zip_longest(r[:, 0], steps)) if t != u)
                notes.append(
                    f"left out: {name} seed {seed} evaluates at other steps than its other seeds "
                    f"({len(r)} evaluations, theirs {len(steps)}; they part at evaluation {first + 1})"
                )
    if notes:
        notes.append("(a run left out is in progress, stopped or failed, or its log lost or gained an evaluation line)")
    return kept, notes


def curves(seeds):
    """array (evaluations, 3, seeds) of every seed's evaluations, cut to the shortest run (by row: complete_runs
    first leaves out the runs that would misalign)."""
    length = min(len(r) for r in seeds.values())
    return np.stack([r[:length] for r in seeds.values()], axis=-1)


def final_scores(seeds, last):
    """array (seeds, 3): each run's mean over its last `last` evaluations, or over all of them when last is 0 (the
    area under its learning curve per step: how fast it learns); column 0 is the step."""
    return curves(seeds)[-last:].mean(0).T if last else curves(seeds).mean(0).T


def measured(last, ended=None):
    """What a table of final_scores(seeds, last) (or with ended, of the end-of-training evaluations) measures, in its
    header."""
    return "end-of-training" if ended is not None else "final" if last else "mean over training of the"


def scores_of(runs, last, ended=None):
    """{name: array (seeds, 3)}: final_scores(seeds, last) of every run name, or with ended ({name: {seed: (step,
    return, success)}}, load_finals) each run's end-of-training evaluation, in the runs' seed order."""
    if ended is None:
        return {name: final_scores(seeds, last) for name, seeds in runs.items()}
    return {name: np.stack([ended[name][seed] for seed in seeds]) for name, seeds in runs.items()}


def iqm_per_step(scores):
    """rliable's aggregate_iqm at every evaluation of a (runs, tasks, evaluations) score array, vectorized over the
    evaluations: the same 25% trimmed mean over runs and tasks (scipy.stats.trim_mean's cut), in numpy, because a
    scipy call per evaluation and bootstrap resample takes minutes per figure."""
    flat = np.sort(scores.reshape(-1, scores.shape[-1]), axis=0)  # (runs * tasks, evaluations)
    cut = int(0.25 * len(flat))
    return flat[cut : len(flat) - cut].mean(0)


def iqm_and_mean(scores):
    """rliable's IQM and mean (aggregate_iqm, aggregate_mean) of a (runs, tasks) score matrix, in numpy for the same
    reason as iqm_per_step: rliable's scipy call takes milliseconds, and a table's CIs make 50,000 of them per row."""
    return np.array([iqm_per_step(scores[..., None])[0], scores.mean()])


def improvement(x, y):
    """rliable's metrics.probability_of_improvement of two (runs, tasks) score matrices, in numpy: per task the share
    of the pairs (x_i, y_j) with x_i > y_j, a tie counting one half (scipy's Mann-Whitney U over the number of pairs),
    averaged over the tasks. rliable makes a scipy call of milliseconds per resample: one CI at 50,000 took minutes."""
    return np.mean((x[:, None] > y[None]) + 0.5 * (x[:, None] == y[None]))


def interval_estimates(score_dict, statistic, reps):
    """rliable's point estimates and stratified bootstrap 95% percentile CIs, seeded per key: rliable 1.2 draws its
    resamples from numpy's global random state (not from the random_state it is given), so that state is seeded for
    each key and restored afterwards. A key's CI is then the same on every call, whichever other keys are asked."""
    points, cis, state = {}, {}, np.random.get_state()
    try:
        with warnings.catch_warnings():  # arch (under rliable) deprecates the RandomState that rliable hands it
            warnings.filterwarnings("ignore", "random_state is deprecated", FutureWarning)
            for key, scores in score_dict.items():
                np.random.seed(0)
                point, ci = rly.get_interval_estimates(
                    {key: scores}, statistic, reps=reps, random_state=np.random.RandomState(0)
                )
                points[key], cis[key] = point[key], ci[key]
    finally:
        np.random.set_state(state)
    return points, cis


def final_table(runs, last, reps, ended=None):
    """Markdown lines: per run name, seeds, then for success rate and return: mean +- std [95% CI], IQM [95% CI]; the
    std is over seeds with numpy's default ddof 0 (STD_NOTE); with ended, of the end-of-training evaluations."""
    lines = [
        f"| algorithm | seeds | {measured(last, ended)} success rate, mean +- std [95% CI] | IQM [95% CI] "
        f"| {measured(last, ended)} return, mean +- std [95% CI] | IQM [95% CI] |",
        "|---|---|---|---|---|---|",
    ]
    finals = scores_of(runs, last, ended)
    cells = defaultdict(list)
    for col in (SUCCESS, RETURN):
        points, cis = interval_estimates({name: f[:, col : col + 1] for name, f in finals.items()}, iqm_and_mean, reps)
        for name, f in finals.items():
            (iqm, mean), ((iqm_low, mean_low), (iqm_high, mean_high)) = points[name], cis[name]
            cells[name].append(f"{mean:.2f} +- {f[:, col].std():.2f} [{mean_low:.2f}, {mean_high:.2f}]")
            cells[name].append(f"{iqm:.2f} [{iqm_low:.2f}, {iqm_high:.2f}]")
    lines += [f"| {name} | {len(runs[name])} | " + " | ".join(cells[name]) + " |" for name in runs]
    return lines


STD_NOTE = "std over seeds with ddof 0"


def ends(runs, name):
    """The last step of name's runs."""
    return int(max(r[-1, 0] for r in runs[name].values()))


def probability_of_improvement(a, b, reps):
    """rliable's P(A > B) over pairs of seeds (ties count one half) of two score vectors (seeds,), with its stratified
    bootstrap 95% CI: (point, low, high). The scores are rounded to 9 decimals first: two runs with the same
    evaluations in another order have means that differ in the last bit (0.958 and 0.9579999999999999), and unrounded
    their tie would count as a win for one of them."""
    a, b = np.round(a, 9), np.round(b, 9)  # the logs give 2 decimals, so rounding merges only float noise
    points, cis = interval_estimates({"pair": (a[:, None], b[:, None])}, improvement, reps)
    return points["pair"], cis["pair"][0, 0], cis["pair"][1, 0]


def verdict(low, high, seeds=MIN_SEEDS):
    """What a 95% CI [low, high] of P(A > B) says, by the rule fixed before the paper matrix ran (docs/results.md):
    "better" when it lies above 1/2, "worse" when below, "equal" when both its ends are exactly 1/2 (every score tied,
    e.g. all zero), "inconclusive" otherwise; "too few seeds" when the smaller side has fewer than MIN_SEEDS runs
    (with 1 seed each, one pair decides P, and its CI is [0, 0] or [1, 1])."""
    if seeds < MIN_SEEDS:
        return "too few seeds"
    if low > 0.5:
        return "better"
    if high < 0.5:
        return "worse"
    return "equal" if low == high == 0.5 else "inconclusive"


def improvement_table(runs, of, last, reps, over=False, ended=None):
    """Markdown lines: the probability that run name `of` beats each other run name in final success rate and return
    (P(X > Y) over pairs of seeds, ties counting one half), with stratified bootstrap 95% CIs and their verdict; with
    over, the probability that each other run name beats `of` (a study's settings against one reference). A run name
    whose runs end at another step than `of`'s is not compared (it would set one horizon against another). With ended,
    the end-of-training evaluations are the final scores."""
    flag = "--improvement-over" if over else "--improvement-of"
    if of not in runs:
        raise SystemExit(f"plot.py: error: {flag} {of}: no such run name (have: {', '.join(runs)})")
    finals = scores_of(runs, last, ended)
    head = f"| P(setting > {of}) |" if over else f"| P({of} > baseline) |"
    judged = "the setting is" if over else f"{of} is"
    said = measured(last, ended)
    lines = [
        f"{head} {said} success rate [95% CI] | {said} return [95% CI] | {judged} (success / return) |",
        "|---|---|---|---|",
    ]
    for name in finals:
        if name == of:
            continue
        if ends(runs, name) != ends(runs, of):
            lines.append(
                f"| {name} | ends at step {ends(runs, name)} | {of} at {ends(runs, of)} | not compared (other horizons) |"
            )
            continue
        cells, verdicts = [], []
        for col in (SUCCESS, RETURN):
            a, b = (finals[name], finals[of]) if over else (finals[of], finals[name])
            point, low, high = probability_of_improvement(a[:, col], b[:, col], reps)
            cells.append(f"{point:.2f} [{low:.2f}, {high:.2f}]")
            verdicts.append(verdict(low, high, min(len(runs[name]), len(runs[of]))))
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {' / '.join(verdicts)} |")
    return lines


def fifth_root_scale(ax):
    ax.set_yscale("function", functions=(lambda y: np.sign(y) * np.abs(y) ** 0.2, lambda y: np.sign(y) * np.abs(y) ** 5))
    ax.set_yticks([0, 0.01, 0.1, 0.3, 0.6, 1.0])


SYMLOG_TICKS = tuple(m * 10.0**e for e in range(-1, 4) for m in (1, 2, 5))  # 0.1, 0.2, 0.5, 1, 2, 5, ..., 5000


def symlog_scale(ax, linthresh=0.1):
    """A symmetric-log y axis, linear within +-linthresh (matplotlib's default, 2, would leave returns of a few units
    on a linear axis), ticked at 0 and +-SYMLOG_TICKS within the data, labelled as plain numbers."""
    ax.set_yscale("symlog", linthresh=linthresh)
    low, high = ax.get_ylim()
    ticks = [t for t in sorted((*(-t for t in SYMLOG_TICKS), 0, *SYMLOG_TICKS)) if low <= t <= high]
    ax.set_yticks(ticks, [f"{t:g}" for t in ticks])
    ax.set_yticks([], minor=True)


def check_figure_path(out, prog="plot.py"):
    """Exit with one line, before any work, when a figure cannot be saved to out: a format matplotlib does not write
    (it names the format by the extension), a folder, or a parent that is not a folder."""
    formats = matplotlib.figure.Figure().canvas.get_supported_filetypes()
    extension = os.path.splitext(out)[1].lstrip(".").lower()
    parent = os.path.dirname(os.path.abspath(out))
    while not os.path.exists(parent):  # the first existing folder above it: draw creates the rest
        parent = os.path.dirname(parent)
    if extension not in formats:
        raise SystemExit(f"{prog}: error: {out}: a figure's file name ends in one of .{', .'.join(sorted(formats))}")
    if os.path.isdir(out) or not os.path.isdir(parent):
        where = "a folder is there" if os.path.isdir(out) else f"{parent} is not a folder"
        raise SystemExit(f"{prog}: error: cannot write the figure {out}: {where}")


def draw(runs, out, title="", references=(), labels=None, reps=2000):
    """Save to out the success-rate and return curves of every run name: IQM over seeds and a 95% CI band."""
    labels = labels or {}
    fig, (ax_s, ax_r) = plt.subplots(1, 2, figsize=(11, 4))
    for name, seeds in runs.items():
        c = curves(seeds)  # (evaluations, 3, seeds)
        steps = c[:, 0, 0]
        for ax, col in ((ax_s, SUCCESS), (ax_r, RETURN)):
            points, cis = interval_estimates({name: c[:, col].T[:, None, :]}, iqm_per_step, reps)  # (seeds, 1 task, steps)
            (line,) = ax.plot(
                steps, points[name], label=f"{labels.get(name, name)} ({len(seeds)} seed{'s' * (len(seeds) > 1)})"
            )
            ax.fill_between(steps, cis[name][0], cis[name][1], color=line.get_color(), alpha=0.2)
    for label, value in references:
        ax_s.axhline(value, color="grey", linestyle="--", linewidth=1, label=label)
    fifth_root_scale(ax_s)
    ax_s.set_ylim(0, 1)
    symlog_scale(ax_r)
    ax_s.set_ylabel("evaluation success rate (IQM)")
    ax_r.set_ylabel("evaluation return, mean over agents (IQM)")
    for ax in (ax_s, ax_r):
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
    ax_s.legend(loc="upper left", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+")
    parser.add_argument("--out", default="curves.png")
    parser.add_argument("--title", default="")
    parser.add_argument("--names", nargs="*", default=None, help="only the runs of these NAMEs (default: every run found)")
    parser.add_argument(
        "--last", type=int, default=5, help="evaluations averaged for the final performance; 0: all (how fast runs learn)"
    )
    parser.add_argument(
        "--reference", nargs="*", default=[], help="LABEL=SUCCESS_RATE dashed lines, e.g. 'potential field=0.788'"
    )
    parser.add_argument("--improvement-of", default=None, help="also print P(this NAME > each other NAME), final performance")
    parser.add_argument(
        "--improvement-over", default=None, help="also print P(each other NAME > this NAME), final performance"
    )
    parser.add_argument("--allow-mixed-commits", action="store_true", help="plot logs that record different git commits")
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap resamples behind every confidence interval")
    args = parser.parse_args()
    references = [reference.rpartition("=")[::2] for reference in args.reference]
    try:
        references = [(label, float(value)) for label, value in references]
    except ValueError:
        references = []
    if args.reps < 1 or args.last < 0:
        raise SystemExit(f"plot.py: error: --reps must be >= 1 and --last >= 0, got {args.reps} and {args.last}")
    if len(references) != len(args.reference) or not all(0 <= value <= 1 for _, value in references):
        raise SystemExit(f"plot.py: error: --reference takes LABEL=SUCCESS_RATE, a rate in [0, 1]: {' '.join(args.reference)}")
    check_figure_path(args.out)
    runs, commits, scripts = load(args.folders)
    if not runs:
        raise SystemExit(f"plot.py: error: no evaluation logs under {', '.join(f'{f}/logs' for f in args.folders)}")
    if args.names is not None and not set(args.names) & set(runs):
        raise SystemExit(f"plot.py: error: --names: no runs of {' '.join(args.names)} (have: {', '.join(runs)})")
    if args.names is not None:
        runs = {name: runs[name] for name in args.names if name in runs}
    unread = logs_without_evaluations(args.folders, runs, args.names)
    runs, left_out = complete_runs(runs)
    left_out = records_without_logs(args.folders, args.names) + unread + left_out
    note = check_commits({name: {s: commits[name][s] for s in runs[name]} for name in runs}, args.allow_mixed_commits, scripts)
    lines = final_table(runs, args.last, args.reps)
    if args.improvement_of is not None:
        lines += ["", *improvement_table(runs, args.improvement_of, args.last, args.reps)]
    if args.improvement_over is not None:
        lines += ["", *improvement_table(runs, args.improvement_over, args.last, args.reps, over=True)]
    if left_out:
        print("\n".join(left_out) + "\n")
    print("\n".join(lines))
    draw(runs, args.out, args.title, references, reps=args.reps)
    what = f"final = mean of each run's last {args.last} evaluations" if args.last else "the mean of all evaluations"
    print(f"\n{what}; {STD_NOTE}; {note}; figure: {args.out}")


if __name__ == "__main__":
    main()
