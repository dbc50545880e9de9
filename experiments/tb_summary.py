"""Print TensorBoard scalars of finished runs at a few points in training: how a run's internals evolved.

    python experiments/tb_summary.py "results/mh_maddpg/runs/*" --tags mh/alpha mh/gate_open_fraction mh/help_loss

For each run folder matching the glob, prints each tag at --points evenly spaced logged steps (value at that step).
With --window START END, prints instead, per tag, the median of every value logged at START <= step <= END, pooled
over all matching runs (the measurement the mutual-help study's rules use, docs/mh_maddpg.md), with its count.
Of several folders of one run (ENV__NAME__SEED__STARTTIME with the same NAME and SEED) only the newest is read.
"""

import argparse
import glob
import os
import sys

import numpy as np
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


def newest_per_run(runs):
    """(the newest folder of each run, the older ones): CleanRL names a run folder ENV__NAME__SEED__STARTTIME, so a
    run redone after an interruption leaves a second, partial folder of the same NAME and SEED, which must not be
    pooled with the complete one. Folders not named so are kept as they are."""
    newest = {}
    for run in runs:
        parts = os.path.basename(run.rstrip("/")).split("__")
        key, start = os.path.join(os.path.dirname(run.rstrip("/")), "__".join(parts[:-1])), parts[-1]
        if len(parts) < 4 or not (parts[-1].isdigit() and parts[-2].isdigit()):  # not ENV__NAME__SEED__STARTTIME
            key, start = run, "0"
        if key not in newest or int(start) > int(newest[key][1]):
            newest[key] = (run, start)
    kept = sorted(run for run, _ in newest.values())
    return kept, sorted(set(runs) - set(kept))


def load(run):
    events = EventAccumulator(run, size_guidance={"scalars": 0})
    events.Reload()
    return events


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", help="glob of run folders (quote it)")
    parser.add_argument("--tags", nargs="+", default=["mh/alpha", "mh/gate_open_fraction", "mh/help_loss"])
    parser.add_argument("--points", type=int, default=6, help="logged steps per tag, evenly spaced (at most all of them)")
    parser.add_argument("--window", nargs=2, type=int, metavar=("START", "END"), help="pooled median over these steps")
    args = parser.parse_args()
    if args.points < 1 or (args.window is not None and args.window[0] > args.window[1]):
        sys.exit(f"tb_summary.py: error: --points must be >= 1 and --window START <= END, got {args.points} and {args.window}")
    runs = sorted(glob.glob(args.runs))
    if not runs:
        parser.error(f"no run folder matches {args.runs}")
    runs, older = newest_per_run(runs)
    if older:
        print(f"left out, an older folder of the same run (interrupted and redone?): {', '.join(older)}")
    if args.window is not None:
        start, end = args.window
        print(f"{len(runs)} runs: " + ", ".join(runs))
        loaded = [load(run) for run in runs]  # once: reading a run's events is the slow part
        for tag in args.tags:
            values = [
                s.value
                for events in loaded
                if tag in events.Tags()["scalars"]
                for s in events.Scalars(tag)
                if start <= s.step <= end
            ]
            if not values:
                sys.exit(f"tb_summary.py: error: no {tag} logged at steps {start}..{end} in those runs")
            print(f"  {tag:26s} median {np.median(values):.4g} over {len(values)} values at steps {start}..{end}")
        return
    for run in runs:
        events = load(run)
        print(run)
        for tag in args.tags:
            if tag not in events.Tags()["scalars"]:
                continue
            scalars = events.Scalars(tag)
            points = min(args.points, len(scalars))  # more would repeat values
            picks = [scalars[round(k * (len(scalars) - 1) / max(points - 1, 1))] for k in range(points)]
            print(f"  {tag:26s} " + "  ".join(f"{s.step // 1000}k: {s.value:.3g}" for s in picks))


if __name__ == "__main__":
    main()
