"""Print TensorBoard scalars of finished runs at a few points in training: how a run's internals evolved.

    python experiments/tb_summary.py "results/mh_maddpg/runs/*" --tags mh/alpha mh/gate_open_fraction mh/help_loss

For each run folder matching the glob, prints each tag at --points evenly spaced logged steps (value at that step).
"""

import argparse
import glob

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", help="glob of run folders (quote it)")
    parser.add_argument("--tags", nargs="+", default=["mh/alpha", "mh/gate_open_fraction", "mh/help_loss"])
    parser.add_argument("--points", type=int, default=6)
    args = parser.parse_args()
    for run in sorted(glob.glob(args.runs)):
        events = EventAccumulator(run, size_guidance={"scalars": 0})
        events.Reload()
        print(run)
        for tag in args.tags:
            if tag not in events.Tags()["scalars"]:
                continue
            scalars = events.Scalars(tag)
            picks = [scalars[round(k * (len(scalars) - 1) / max(args.points - 1, 1))] for k in range(args.points)]
            print(f"  {tag:26s} " + "  ".join(f"{s.step // 1000}k: {s.value:.3g}" for s in picks))


if __name__ == "__main__":
    main()
