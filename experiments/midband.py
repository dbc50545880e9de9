"""The mid-band regime of issue 31, chosen by MADDPG alone before any other run of that study (docs/results.md, "The
mid-band study (issue 31): rules fixed before its runs", step 1).

    python experiments/midband.py --dry-run     # the ladder of candidates and every candidate's commands
    python experiments/midband.py               # run the selection (resumable); it stops at the first candidate chosen
    python experiments/midband.py --status      # per candidate: potential field, each seed's success, mean, verdict

Candidates of the flocking environment (team size and sensing radius only) on a fixed ladder, from FIRST: after a
candidate judged too easy comes NEXT[name][0], after one too hard NEXT[name][1]. Each candidate is `maddpg.py --seed S
--no-cuda --exp-name maddpg_NAME --env-kwargs KWARGS --final-eval-episodes 256` (the scripts' defaults otherwise) for
seeds 1-3, through experiments/runner.py (OMP_NUM_THREADS=1, logs and records in OUT/logs, a finished run skipped on a
rerun), --workers at a time. A candidate's score is the mean over its 3 seeds of the 256-episode end-of-training success
rate; it is chosen when that lies in BAND and below the potential field's success rate on it (2,000 episodes, seed 0,
flocking_env.evaluate_policy, kept in OUT/potential_field.json); too easy above the band or at or above the potential
field, too hard below the band. A candidate is judged as soon as its finished seeds decide it whatever its other seeds
would do (each taken at 0 and at 1): its other seeds then do not run. Two invocations on one OUT share a candidate's
seeds: each starts only runs the other does not hold, and waits for the other's when none is left.
"""

import json
import os
import shlex
import sys
import time
from dataclasses import dataclass

import tyro
from runner import ROOT, Job, held_elsewhere, job_path, make_logs, run_all, unfinished

# NAME: the environment's kwargs
CANDIDATES = {
    "n6_s05": {"n_agents": 6, "sensing_radius": 0.5},
    "n6_s045": {"n_agents": 6, "sensing_radius": 0.45},
    "n6_s055": {"n_agents": 6, "sensing_radius": 0.55},
    "n8_s08": {"n_agents": 8, "sensing_radius": 0.8},
    "n8_s07": {"n_agents": 8, "sensing_radius": 0.7},
    "n8_s09": {"n_agents": 8, "sensing_radius": 0.9},
}
FIRST = "n6_s05"
# NAME: (the next candidate if NAME is too easy, if too hard); None: none, the selection ends without a regime
NEXT = {
    "n6_s05": ("n6_s045", "n6_s055"),
    "n6_s045": ("n8_s08", "n8_s08"),
    "n6_s055": ("n8_s08", "n8_s08"),
    "n8_s08": ("n8_s07", "n8_s09"),
    "n8_s07": (None, None),
    "n8_s09": (None, None),
}
BAND = (0.30, 0.60)  # the mean end-of-training success of a chosen candidate, both ends included
SEEDS = (1, 2, 3)
WAIT_S = 60  # how often a run held by another invocation is looked at again
PF_EPISODES, PF_SEED = 2000, 0


@dataclass
class Args:
    out: str = "results/midband/selection"
    """the output folder: logs/ (logs, records, locks), runs/ (TensorBoard), potential_field.json"""
    workers: int = os.cpu_count() or 1
    """runs at a time on this machine (each gets one thread)"""
    start_within_h: float | None = None
    """start runs only during the first this many hours of this invocation (over all its candidates and batches); the
    runs going then finish, the others wait for a rerun"""
    total_timesteps: int | None = None
    """environment steps of every run (default: the script's own, 300,000; other values are for trying the tool)"""
    dry_run: bool = False
    """print the ladder and every candidate's commands, and nothing else"""
    status: bool = False
    """run nothing: print the candidates judged or begun so far, with their potential field, seeds and verdict"""


def check(args):
    """Exit with one line on bad arguments."""
    errors = [f"--workers must be positive, got {args.workers}"] if args.workers < 1 else []
    if args.start_within_h is not None and not args.start_within_h > 0:
        errors.append(f"--start-within-h must be positive, got {args.start_within_h}")
    if args.total_timesteps is not None and args.total_timesteps < 1:
        errors.append(f"--total-timesteps must be positive, got {args.total_timesteps}")
    if args.dry_run and args.status:
        errors.append("--dry-run and --status each print instead of running: give one")
    if errors:
        raise SystemExit(f"midband.py: error: {'; '.join(errors)}")


def jobs(name, args):
    """The runs of candidate name, seed by seed."""
    out = []
    for seed in SEEDS:
        command = [sys.executable, os.path.join(ROOT, "maddpg.py"), "--seed", str(seed), "--no-cuda"]
        command += [
            "--exp-name",
            f"maddpg_{name}",
            "--env-kwargs",
            json.dumps(CANDIDATES[name]),
            "--final-eval-episodes",
            "256",
        ]
        if args.total_timesteps is not None:
            command += ["--total-timesteps", str(args.total_timesteps)]
        out.append(Job(f"maddpg_{name}", seed, tuple(command), (("OMP_NUM_THREADS", "1"),)))
    return out


def successes(name, args):
    """{seed: end-of-training success rate} of candidate name's finished runs."""
    from plot import load_finals

    finals = load_finals([args.out]).get(f"maddpg_{name}", {})
    return {
        job.seed: float(finals[job.seed][2])
        for job in jobs(name, args)
        if unfinished(args.out, job) is None and job.seed in finals
    }


def verdict(scores, potential_field):
    """A candidate's verdict, "chosen", "too easy" or "too hard", or None while the scores of its finished seeds
    ({seed: success}) leave it open: the mean over SEEDS lies between (sum + 0 per seed left) / 3 and (sum + 1 per seed
    left) / 3."""
    seeds = len(SEEDS)
    left, total = seeds - len(scores), sum(scores.values())
    low, high = round(total / seeds, 9), round((total + left) / seeds, 9)  # 0.1 + 0.2 + 0.6 is 0.8999...: at 0.30
    if low > BAND[1] or low >= potential_field:
        return "too easy"
    if high < BAND[0]:
        return "too hard"
    return "chosen" if not left else None


def potential_fields(names, args):
    """{name: the potential field's success rate} of names, computed once (about a minute each) into
    OUT/potential_field.json."""
    path = os.path.join(args.out, "potential_field.json")
    rates = {}
    if os.path.isfile(path):
        with open(path) as f:
            rates = json.load(f)
    missing = [name for name in names if name not in rates]
    if missing:
        import flocking_env

        for name in missing:
            stats = flocking_env.evaluate_policy(flocking_env.potential_field_policy, PF_EPISODES, PF_SEED, **CANDIDATES[name])
            rates[name] = float(stats["success"].mean())
        with open(path + ".tmp", "w") as f:
            json.dump(rates, f, indent=1)
        os.replace(path + ".tmp", path)
    return {name: rates[name] for name in names}


def status_lines(args):
    """Markdown lines: the candidates begun, in ladder order, each with its potential field, seeds, mean, verdict."""
    lines = ["| candidate | --env-kwargs | potential field | end-of-training success per seed | mean | verdict |"]
    lines.append("|---|---|---|---|---|---|")
    name = FIRST
    while name is not None:
        scores = successes(name, args)
        begun = scores or any(os.path.exists(job_path(args.out, job, "log")) for job in jobs(name, args))
        if not begun:
            break
        pf = potential_fields([name], args)[name]
        said = verdict(scores, pf)
        cells = ", ".join(f"{seed}: {s:.3f}" for seed, s in sorted(scores.items())) or "-"
        mean = f"{sum(scores.values()) / len(scores):.3f}" if len(scores) == len(SEEDS) else "-"
        lines.append(f"| {name} | `{json.dumps(CANDIDATES[name])}` | {pf:.3f} | {cells} | {mean} | {said or 'open'} |")
        if said in (None, "chosen"):
            break
        name = NEXT[name][0 if said == "too easy" else 1]
    return lines


def main(args):
    check(args)
    if args.dry_run:
        for name in CANDIDATES:
            easier, harder = NEXT[name]
            print(f"# {name} {json.dumps(CANDIDATES[name])}: if too easy -> {easier}, if too hard -> {harder}")
            print("\n".join(shlex.join(job.command) for job in jobs(name, args)))
        return 0
    if args.status:
        print("\n".join(status_lines(args)))
        return 0
    from paper import check_commands  # the flags checked as maddpg.py checks them, before any run

    check_commands([job for name in CANDIDATES for job in jobs(name, args)[:1]])
    make_logs(args.out, "midband.py")
    deadline = None if args.start_within_h is None else time.time() + 3600 * args.start_within_h  # for every batch
    name = FIRST
    while name is not None:
        pf = potential_fields([name], args)[name]
        said, waiting = verdict(successes(name, args), pf), 0
        while said is None:
            left = [job for job in jobs(name, args) if unfinished(args.out, job) is not None]
            if not left:  # every seed finished, and still open: a log without its end-of-training evaluation
                print(f"midband.py: {name}: a finished run has no end-of-training evaluation in its log", flush=True)
                return 1
            todo = [job for job in left if not held_elsewhere(args.out, job)][: args.workers]  # the free ones
            if not todo:  # every run left is going under another invocation: its end may decide the candidate
                if waiting != len(left):
                    print(f"midband.py: {name}: waiting for {len(left)} runs held by another invocation", flush=True)
                waiting = len(left)
                time.sleep(WAIT_S)
                said = verdict(successes(name, args), pf)
                continue
            window = None if deadline is None else max(0.0, (deadline - time.time()) / 3600)
            code = run_all(todo, args.out, args.workers, window)
            if code:
                return code
            if any(unfinished(args.out, job) is not None for job in todo):
                print("midband.py: runs did not finish (postponed or stopped): rerun to resume", flush=True)
                return 1
            said = verdict(successes(name, args), pf)
        print(f"{name} {json.dumps(CANDIDATES[name])}: {said} (potential field {pf:.3f})", flush=True)
        if said == "chosen":
            print(f"the mid-band regime: --env-kwargs '{json.dumps(CANDIDATES[name])}'")
            return 0
        name = NEXT[name][0 if said == "too easy" else 1]
    print("no candidate is chosen: the study says so and stops (docs/results.md)")
    return 0


if __name__ == "__main__":
    sys.exit(main(tyro.cli(Args, description=__doc__.splitlines()[0])))
