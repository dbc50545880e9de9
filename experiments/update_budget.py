"""The update budget as a factor (issue 31, step 4 of the mid-band study, docs/results.md): does the critic's training
budget change what mutual help does?

    python experiments/update_budget.py --probe  [the study's flags]   # the timing probe: K = 4, or 2?
    python experiments/update_budget.py          [the study's flags]   # the judge, once the runs are in

The study's runs are paper.py's: MADDPG and MH-MADDPG at the default budget (one update per vector step of 4
transitions) in --default-out, the same configurations, seeds and flags with --updates-per-step K in --raised-out
(`paper.py --configs maddpg mh_maddpg --updates-per-step K --out RAISED ...`). Both folders' runs are selected as
paper.py selects them (same commands, records that exited 0), so a run of other flags or one still going counts not.

--probe runs the rule's timing probe: MH-MADDPG, seed 1, 20,000 steps past --learning-starts at --updates-per-step K,
beside whatever else runs (the rule: beside one other run), in RAISED/probe; it prints the run's steps per second
after learning starts (from its logged SPS at the first evaluation after learning starts and at the last) and what a
300,000-step run would take at that rate; above LIMIT_H the study uses K = 2 instead, and says so.

The judge prints, on the end-of-training success rate ("final", the runs' --final-eval-episodes evaluation) and on the
mean success rate over training ("auc"), rliable's P(A > B) with its stratified bootstrap 95% CI (--reps resamples)
and the Monte Carlo error of each CI end over MC_SEEDS bootstrap seeds ("fragile" within two of them of 1/2), for:
each script at K against itself at the default, and MH-MADDPG against MADDPG at each budget; then each side's IQM
and what the runs cost.
"""

import os
import re
import sys
from dataclasses import dataclass, replace

import tyro

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import paper  # noqa: E402
from runner import job_path, read_record, run_job, unfinished  # noqa: E402

LIMIT_H = 2.5  # the rule: a 300,000-step MH run above this at K = 4 means K = 2
PROBE_STEPS = 20_000  # the probe's steps past learning starts
CONFIGS = ("maddpg", "mh_maddpg")
SPS_LINE = re.compile(r"global_step=(\d+), SPS=(\d+)")


@dataclass
class Args:
    default_out: str = "results/midband"
    """the folder of the default-budget runs (paper.py's --out)"""
    raised_out: str = "results/midband_updates"
    """the folder of the raised-budget runs (paper.py's --out with --updates-per-step)"""
    updates_per_step: int = 4
    """K of the raised budget: updates per vector step (4 = one update per transition at num_envs 4)"""
    seeds: tuple[int, ...] = (21, 22, 23)
    """the seeds compared at both budgets"""
    env_kwargs: str = '{"n_agents": 6, "sensing_radius": 0.5}'
    """the regime's JSON environment kwargs, as given to paper.py"""
    eta: float | None = None
    """the MH runs' --eta, as given to paper.py (the study's recalibrated eta)"""
    final_eval_episodes: int = 256
    """the runs' --final-eval-episodes, as given to paper.py ("final" is that end-of-training evaluation)"""
    total_timesteps: int | None = None
    """the runs' --total-timesteps, as given to paper.py (default: the scripts' own, 300,000)"""
    probe: bool = False
    """run the timing probe instead of judging"""
    reps: int = 50_000
    """bootstrap resamples behind every confidence interval"""


def study(args, budget):
    """paper.py's Args of the runs at budget (None: the default one)."""
    out = args.default_out if budget is None else args.raised_out
    return paper.Args(
        figures=("fig2",), configs=CONFIGS, seeds=args.seeds, total_timesteps=args.total_timesteps,
        final_eval_episodes=args.final_eval_episodes, eta=args.eta, updates_per_step=budget, out=out,
        env_kwargs=args.env_kwargs,
    )  # fmt: skip


def check(args):
    """Exit with one line on bad arguments."""
    if args.updates_per_step < 2:
        raise SystemExit(
            f"update_budget.py: error: --updates-per-step must be >= 2 (the raised budget), got {args.updates_per_step}"
        )
    if args.final_eval_episodes < 1:
        raise SystemExit(f"update_budget.py: error: --final-eval-episodes must be >= 1, got {args.final_eval_episodes}")
    if args.reps < 1:
        raise SystemExit(f"update_budget.py: error: --reps must be >= 1, got {args.reps}")
    for budget in (None, args.updates_per_step):
        try:
            paper.check(study(args, budget))  # seeds, env kwargs: paper.py's own checks
        except SystemExit as err:
            raise SystemExit(str(err.code).replace("paper.py:", "update_budget.py:", 1)) from None
    if not args.probe:
        missing = [out for out in (args.default_out, args.raised_out) if not os.path.isdir(out)]
        if missing:
            raise SystemExit(f"update_budget.py: error: no folder {missing[0]} (the runs' --out)")


def probe_job(args):
    """The probe: MH-MADDPG, seed 1, learning starts plus PROBE_STEPS steps, at the raised budget, no final evaluation."""
    probe = replace(study(args, args.updates_per_step), seeds=(1,), final_eval_episodes=None, configs=("mh_maddpg",))
    probe.total_timesteps = learning_starts() + PROBE_STEPS
    return paper.make_jobs(probe)[0]


def learning_starts():
    """mh_maddpg.py's default --learning-starts."""
    import mh_maddpg

    return mh_maddpg.Args().learning_starts


def probe_estimate(log_text, learning_starts, total=300_000):
    """(steps per second after learning starts, hours of a total-step run at that rate) from a run's log: each logged
    SPS is steps over the seconds since the start, so the seconds between the first evaluation past learning starts
    and the last give the rate; the hours add the time to that first evaluation. None when fewer than two such lines."""
    points = [(int(step), int(step) / int(sps)) for step, sps in SPS_LINE.findall(log_text) if int(sps) > 0]
    after = [(step, seconds) for step, seconds in points if step > learning_starts]
    if len(after) < 2:
        return None
    (step0, t0), (step1, t1) = after[0], after[-1]
    rate = (step1 - step0) / (t1 - t0)
    return rate, (t0 + (total - step0) / rate) / 3600


def run_probe(args):
    """Run the probe (resumable: a finished one is read again, not rerun), print its estimate; returns the study's K."""
    job = probe_job(args)
    out = os.path.join(args.raised_out, "probe")
    print(f"probe: {' '.join(job.command[1:])}\n  in {out}")
    outcome = run_job(job, out)  # "skipped" when an earlier probe of the same command finished
    if outcome.status not in ("done", "skipped") or unfinished(out, job) is not None:
        why = unfinished(out, job) or outcome.status
        raise SystemExit(f"update_budget.py: error: the probe did not finish ({why}); see {job_path(out, job, 'log')}")
    with open(job_path(out, job, "log"), errors="replace") as f:
        estimate = probe_estimate(f.read(), learning_starts(), args.total_timesteps or 300_000)
    if estimate is None:
        raise SystemExit(
            f"update_budget.py: error: fewer than two SPS lines past learning starts in {job_path(out, job, 'log')}"
        )
    rate, hours = estimate
    k = args.updates_per_step if hours <= LIMIT_H else 2
    print(f"after learning starts: {rate:.0f} steps/s; a {args.total_timesteps or 300_000:,}-step MH-MADDPG run at "
          f"K = {args.updates_per_step}: about {hours:.2f} h (limit {LIMIT_H} h): the study uses K = {k}")  # fmt: skip
    return k


def finished(args, budget):
    """{name: ({seed: curve array}, {seed: end-of-training array}, [wall seconds])} of the finished runs at budget,
    selected as paper.py selects them."""
    from plot import load, load_finals

    s = study(args, budget)
    runs, finals = load([s.out])[0], load_finals([s.out])
    kept = {}
    for job in paper.make_jobs(s):
        if unfinished(s.out, job) is None and job.seed in runs.get(job.name, {}) and job.seed in finals.get(job.name, {}):
            curves, ends, walls = kept.setdefault(job.name, ({}, {}, []))
            curves[job.seed], ends[job.seed] = runs[job.name][job.seed], finals[job.name][job.seed]
            walls.append(read_record(job_path(s.out, job, "json"))["wall_time_s"])
    return kept


def label(args, name, raised):
    """A side's name in the tables: the script and its budget."""
    return f"{'MH-MADDPG' if name == 'mh_maddpg' else 'MADDPG'} (K = {args.updates_per_step if raised else 1})"


# (A, B) of each judged comparison, a side (name, raised): each script at K against itself at the default, then
# MH-MADDPG against MADDPG at the default and at K
COMPARISONS = [((name, True), (name, False)) for name in CONFIGS] + [(("mh_maddpg", r), ("maddpg", r)) for r in (False, True)]


def judge(args):
    """Print the sides' table and the comparisons' verdicts (see the module's docstring), in compare.py's rows."""
    from compare import PAIRS_HEAD, SIDES_HEAD, footnote, pair_rows, side_row

    got = {(name, raised): side for raised in (False, True)
           for name, side in finished(args, args.updates_per_step if raised else None).items()}  # fmt: skip
    empty = ({}, {}, [])
    seeds = " ".join(map(str, args.seeds))
    print(f"# The update budget: K = {args.updates_per_step} against the default (K = 1), seeds {seeds}\n")
    print("\n".join(SIDES_HEAD))
    for side in [(name, raised) for name in CONFIGS for raised in (False, True)]:
        print(side_row(label(args, *side), *got.get(side, empty)))
    print("\n" + "\n".join(PAIRS_HEAD))
    for a, b in COMPARISONS:
        sides = [got.get(x, empty)[:2] for x in (a, b)]
        print("\n".join(pair_rows(label(args, *a), label(args, *b), *sides, args.reps)))
    print("\n" + footnote(args.reps, args.final_eval_episodes))


def main(args):
    check(args)
    return run_probe(args) if args.probe else judge(args)


if __name__ == "__main__":
    main(tyro.cli(Args))
