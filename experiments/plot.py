"""Learning curves and the final-performance table from the logs that experiments/run.py keeps.

    python experiments/plot.py results/maddpg results/mh_maddpg --out docs/figures/mh_vs_maddpg.png

Reads every `logs/NAME__SEED.log` under the given folders (the evaluation lines the scripts print), groups runs by
NAME, and draws evaluation success rate (fifth-root y scale, as the paper) and evaluation return (symmetric-log y
scale) against environment steps: the mean over seeds with a 95% bootstrap confidence band. Prints a markdown table
of final performance (the mean of each run's last --last evaluations): mean +- std over seeds, and the IQM
(interquartile mean, 25% trimmed) with a 95% bootstrap CI.
"""

import argparse
import glob
import os
import re
from collections import defaultdict

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

EVAL_LINE = re.compile(r"global_step=(\d+), SPS=\d+, eval_return=(\S+), eval_success_rate=(\S+)")


def load(folders):
    """{name: {seed: array (evaluations, 3) of step, return, success}}"""
    runs = defaultdict(dict)
    for folder in folders:
        for path in sorted(glob.glob(os.path.join(folder, "logs", "*__*.log"))):
            name, seed = os.path.basename(path)[: -len(".log")].rsplit("__", 1)
            rows = [tuple(float(x) for x in m.groups()) for m in EVAL_LINE.finditer(open(path).read())]
            if rows:
                runs[name][int(seed)] = np.array(rows)
    return runs


def trim_mean(x, proportion=0.25, axis=-1):
    """Mean after cutting int(proportion * n) values from each end (scipy.stats.trim_mean)."""
    x = np.sort(x, axis=axis)
    n = x.shape[axis]
    cut = int(proportion * n)
    return np.take(x, np.arange(cut, n - cut), axis=axis).mean(axis=axis)


def bootstrap_ci(values, statistic, rng, resamples=2000):
    """95% percentile bootstrap CI of statistic over the seeds (last axis of values)."""
    idx = rng.integers(0, values.shape[-1], size=(resamples, values.shape[-1]))
    stats = statistic(values[..., idx], axis=-1)
    return np.percentile(stats, 2.5, axis=-1), np.percentile(stats, 97.5, axis=-1)


def fifth_root_scale(ax):
    ax.set_yscale("function", functions=(lambda y: np.sign(y) * np.abs(y) ** 0.2, lambda y: np.sign(y) * np.abs(y) ** 5))
    ax.set_yticks([0, 0.01, 0.1, 0.3, 0.6, 1.0])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+")
    parser.add_argument("--out", default="curves.png")
    parser.add_argument("--title", default="")
    parser.add_argument("--names", nargs="*", default=None, help="only the runs of these NAMEs (default: every run found)")
    parser.add_argument("--last", type=int, default=5, help="evaluations averaged for the final performance")
    parser.add_argument(
        "--reference", nargs="*", default=[], help="LABEL=SUCCESS_RATE dashed lines, e.g. 'potential field=0.788'"
    )
    args = parser.parse_args()
    runs = load(args.folders)
    if args.names is not None:
        runs = {name: runs[name] for name in args.names if name in runs}
    if not runs:
        raise SystemExit(f"no evaluation logs under {args.folders}")
    rng = np.random.default_rng(0)
    fig, (ax_s, ax_r) = plt.subplots(1, 2, figsize=(11, 4))
    print("| algorithm | seeds | final success rate, mean +- std | IQM [95% CI] | final return, mean +- std | IQM [95% CI] |")
    print("|---|---|---|---|---|---|")
    for name, seeds in runs.items():
        length = min(len(r) for r in seeds.values())
        curves = np.stack([r[:length] for r in seeds.values()], axis=-1)  # (evaluations, 3, seeds)
        steps = curves[:, 0, 0]
        for ax, col in ((ax_s, 2), (ax_r, 1)):
            low, high = bootstrap_ci(curves[:, col], np.mean, rng)
            (line,) = ax.plot(steps, curves[:, col].mean(-1), label=f"{name} ({len(seeds)} seeds)")
            ax.fill_between(steps, low, high, color=line.get_color(), alpha=0.2)
        final = curves[-args.last :].mean(0)  # (3, seeds)
        cells = []
        for col, fmt in ((2, "{:.2f}"), (1, "{:.2f}")):
            iqm_low, iqm_high = bootstrap_ci(final[col], trim_mean, rng)
            cells.append(f"{fmt.format(final[col].mean())} +- {fmt.format(final[col].std())}")
            cells.append(f"{fmt.format(trim_mean(final[col]))} [{fmt.format(iqm_low)}, {fmt.format(iqm_high)}]")
        print(f"| {name} | {len(seeds)} | " + " | ".join(cells) + " |")
    for reference in args.reference:
        label, _, value = reference.rpartition("=")
        ax_s.axhline(float(value), color="grey", linestyle="--", linewidth=1, label=label)
    fifth_root_scale(ax_s)
    ax_s.set_ylim(0, 1)
    ax_r.set_yscale("symlog")
    ax_s.set_ylabel("evaluation success rate")
    ax_r.set_ylabel("evaluation return (mean over agents)")
    for ax in (ax_s, ax_r):
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
    ax_s.legend(loc="upper left", fontsize=8)
    fig.suptitle(args.title)
    fig.tight_layout()
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"\nfinal = mean of each run's last {args.last} evaluations; figure: {args.out}")


if __name__ == "__main__":
    main()
