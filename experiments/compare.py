"""One configuration against others, by name, from any folders of finished runs: P(A > B) on the end-of-training success
rate and on the mean success rate over training, with the mid-band study's statistics (docs/results.md).

    python experiments/compare.py results/midband_beta_c:mh_maddpg_beta_c results/midband:maddpg \
        results/midband:mh_maddpg --seeds 21 22 23 24 25

Each side is FOLDER:NAME, the runs FOLDER/logs/NAME__SEED.log of --seeds that finished (a record that exited 0, a log
with its end-of-training evaluation, the scripts' --final-eval-episodes); the first side is A, judged against each
other. Sides must share the environment and the budget (--env-kwargs, --total-timesteps, --final-eval-episodes of
their commands), else the comparison is refused; what else their commands set is printed beside them. Printed: each
side's runs, IQMs and minutes per run, then for each B rliable's P(A > B) over pairs of seeds with its stratified
bootstrap 95% CI (--reps resamples) and the Monte Carlo error of each CI end over MC_SEEDS bootstrap seeds ("fragile"
within two of them of 1/2; claims.judge_part), judged as a claim's part is. experiments/update_budget.py prints its
comparisons with the same rows.
"""

import json
import os
import sys
from dataclasses import dataclass

import numpy as np
import tyro

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from runner import read_record  # noqa: E402

MIN_RUNS = 3  # plot.MIN_SEEDS: fewest runs a side for a verdict
SHARED = ("--env-kwargs", "--total-timesteps", "--final-eval-episodes")  # what every side must run alike
UNSHOWN = ("--seed", "--exp-name", "--no-cuda", "--env-kwargs", "--total-timesteps", "--final-eval-episodes")


@dataclass
class Args:
    sides: tyro.conf.Positional[tuple[str, ...]]
    """FOLDER:NAME of each side, A first: the runs FOLDER/logs/NAME__SEED.log"""
    seeds: tuple[int, ...] = (21, 22, 23, 24, 25)
    """the seeds of every side"""
    reps: int = 50_000
    """bootstrap resamples behind every confidence interval"""


def side_runs(folder, name, seeds):
    """({seed: curve array}, {seed: end-of-training array}, [wall seconds], [command]) of the finished runs of NAME in
    folder among seeds."""
    from plot import load, load_finals

    runs, finals = load([folder])[0].get(name, {}), load_finals([folder]).get(name, {})
    kept, ended, walls, commands = {}, {}, [], []
    for seed in seeds:
        record = read_record(os.path.join(folder, "logs", f"{name}__{seed}.json"))
        if record is None or record["exit_code"] != 0 or seed not in runs or seed not in finals:
            continue
        kept[seed], ended[seed] = runs[seed], finals[seed]
        walls.append(record["wall_time_s"])
        commands.append(record["command"])
    return kept, ended, walls, commands


def flag_values(command):
    """{flag: value, or True for a flag without one} of a run's command (the script's flags, after its path)."""
    values, flags = {}, command[2:]
    for k, flag in enumerate(flags):
        if flag.startswith("--"):
            value = flags[k + 1] if k + 1 < len(flags) and not flags[k + 1].startswith("--") else True
            values[flag] = json.loads(value) if flag == "--env-kwargs" else value
    return values


def side_row(label, runs, finals, walls):
    """A markdown row: the side's finished runs, the IQM of its final and mean success rates, its minutes per run."""
    from plot import SUCCESS
    from rliable import metrics

    if not runs:
        return f"| {label} | 0 | | | |"
    iqm = lambda x: metrics.aggregate_iqm(np.asarray(x)[:, None])  # noqa: E731
    final = [finals[seed][SUCCESS] for seed in sorted(runs)]
    auc = [runs[seed][:, SUCCESS].mean() for seed in sorted(runs)]
    return f"| {label} | {len(runs)} | {iqm(final):.3f} | {iqm(auc):.3f} | {np.mean(walls) / 60:.1f} |"


SIDES_HEAD = [
    "| runs | finished | final success, IQM | mean success over training, IQM | minutes per run |",
    "|---|---|---|---|---|",
]
PAIRS_HEAD = ["| A > B | score | measured | verdict |", "|---|---|---|---|"]


def pair_rows(label_a, label_b, a, b, reps):
    """Markdown rows, on final and on auc success, of P(A > B); a and b: (runs, finals) of each side."""
    from claims import Part, judge_part
    from paper import MC_SEEDS
    from plot import SUCCESS

    rows = []
    for score in ("final", "auc"):
        said = f"| {label_a} > {label_b} | {score}, success |"
        if min(len(a[0]), len(b[0])) < MIN_RUNS:
            rows.append(f"{said} | not judged (fewer than {MIN_RUNS} finished runs a side) |")
            continue
        part, runs, finals = Part(score, SUCCESS, "A", "B"), {"A": a[0], "B": b[0]}, {"A": a[1], "B": b[1]}
        measured, verdict = judge_part(runs, part, 0, reps, finals, mc_seeds=MC_SEEDS)
        rows.append(f"{said} {measured} | {verdict} |")
    return rows


def footnote(reps, episodes):
    from paper import MC_SEEDS

    return (
        f"final = the end-of-training evaluation ({episodes} episodes); mean success over training = the mean of the "
        f"periodic evaluations (auc); P(A > B) over pairs of seeds with its 95% CI from {reps:,} stratified bootstrap "
        f"resamples; fragile: a CI end within two Monte Carlo sd ({MC_SEEDS} bootstrap seeds) of 1/2"
    )


def check(args):
    """Exit with one line on bad arguments; returns the sides as (folder, name)."""
    errors, sides = [], []
    if len(args.sides) < 2:
        errors.append(f"give at least two sides, FOLDER:NAME each, A first (got {len(args.sides)})")
    for side in args.sides:
        folder, _, name = side.rpartition(":")
        if not folder or not name:
            errors.append(f"{side!r} is not FOLDER:NAME")
        elif not os.path.isdir(os.path.join(folder, "logs")):
            errors.append(f"no folder {os.path.join(folder, 'logs')} (side {side})")
        sides.append((folder, name))
    if not args.seeds or len(set(args.seeds)) != len(args.seeds):
        errors.append("--seeds needs at least one seed, each once")
    if args.reps < 1:
        errors.append(f"--reps must be >= 1, got {args.reps}")
    if errors:
        raise SystemExit(f"compare.py: error: {'; '.join(errors)}")
    return sides


def main(args):
    sides = check(args)
    got = {side: side_runs(*side, args.seeds) for side in sides}
    labels = {side: f"{side[1]} ({side[0]})" for side in sides}
    shared = {}  # flag: {value: the sides that ran it}
    for side, (_, _, _, commands) in got.items():
        for command in commands:
            values = flag_values(command)
            for flag in SHARED:
                shared.setdefault(flag, {}).setdefault(json.dumps(values.get(flag), sort_keys=True), set()).add(side)
    differ = [flag for flag, by_value in shared.items() if len(by_value) > 1]
    if differ:
        said = "; ".join(
            f"{json.loads(value)} in {', '.join(sorted(labels[s] for s in who))}" for value, who in shared[differ[0]].items()
        )
        raise SystemExit(f"compare.py: error: the sides' runs differ in {differ[0]} ({said}): not one experiment")
    print(f"# {labels[sides[0]]} against {', '.join(labels[s] for s in sides[1:])}, seeds {' '.join(map(str, args.seeds))}\n")
    print("\n".join(SIDES_HEAD))
    for side in sides:
        print(side_row(labels[side], *got[side][:3]))
    print()
    for side in sides:  # what each side's commands set beyond the shared environment and budget
        commands = got[side][3]
        if commands:
            flags = {f: v for f, v in flag_values(commands[0]).items() if f not in UNSHOWN}
            said = " ".join(f if v is True else f"{f} {v}" for f, v in flags.items()) or "the script's defaults"
            print(f"- {labels[side]}: `{os.path.basename(commands[0][1])}` {said}")
    print("\n" + "\n".join(PAIRS_HEAD))
    a = got[sides[0]][:2]
    for side in sides[1:]:
        print("\n".join(pair_rows(labels[sides[0]], labels[side], a, got[side][:2], args.reps)))
    episodes = next(iter(shared.get("--final-eval-episodes", {"null": None})))  # one value, or no finished run
    print("\n" + footnote(args.reps, json.loads(episodes)))
    return 0


if __name__ == "__main__":
    sys.exit(main(tyro.cli(Args, description=__doc__.splitlines()[0])))
