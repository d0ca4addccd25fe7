"""Pure IQL on small maps (issue 23, part 1): why one agent on 10x10 learns
slowly, and the levers that make it learn. No prior, no demonstrations, plain
DHC rewards: the paper's method on the smallest cases, one lever at a time.

    python -m experiments.small_iql list                      # the runs and their flags
    python -m experiments.small_iql run NAME [NAME ...] [--seeds 0,1]
    python -m experiments.small_iql table                     # results/small_iql.csv + markdown
    python -m experiments.small_iql offline runs/small_iql/act64_s0 [LEARNER ...]
                              # the learner alone on that run's frozen replay: small_iql_offline.csv

Every run: 1 thread, acting and learning in turn (--no-overlap: two runs side by
side use both cores), greedy validation on 50 fixed 10x10 instances (seed 777,
never a test set) every 25 updates (100 in the longer runs). Each run's log.csv is copied to
results/small_iql/NAME_sSEED.csv, so the table survives the git-ignored runs/.
"""
from __future__ import annotations

import csv
import io
import sys

import numpy as np

import evaluate
import model
from experiments.runner import ROOT, cli, split_seeds, train_run

RESULTS = ROOT / "results" / "small_iql"
THRESHOLD = 0.95
"""the ladder's bar: greedy validation success at or above it"""

# The command: the `cpu` preset cut to one agent on 10x10, pure RL.
BASE = ["--prior", "none", "--demo-envs", "0", "--term", "none", "--start-agents", "1",
        "--max-agents", "1", "--start-size", "10", "--max-size", "10", "--no-curriculum",
        "--val-size", "10", "--val-agents", "1", "--learning-starts", "5000",
        "--batch-size", "32", "--updates", "400", "--eval-every", "25", "--log-every", "25",
        "--checkpoint-every", "100", "--threads", "1", "--no-overlap"]
ACT16_LR = ["--agent-steps-per-update", "16", "--lr", "1e-3", "--lr-milestones", "1"]
"""the replay ratio that helped, with a constant learning rate: the base of the later levers"""
RUNS = {
    # name: (lever, value, flags on top of BASE)
    "base": ("none (the issue's command)", "-", []),
    "ep64": ("episode length", "64 steps (was 256)", ["--episode-steps", "64"]),
    "act64": ("agent-steps per update", "64 (was 400)", ["--agent-steps-per-update", "64"]),
    "target10": ("target period", "10 updates (was 50)", ["--target-every", "10"]),
    "nstep16": ("n-step", "16 (was 2)", ["--n-step", "16"]),
    "act16": ("agent-steps per update", "16 (was 400): one step of the 16 envs",
              ["--agent-steps-per-update", "16"]),
    "act16-lr-long": ("agent-steps 16 + constant lr 1e-3, longer", "2000 updates",
                      ACT16_LR + ["--updates", "2000", "--eval-every", "100"]),
    "act16-lr-nstep8": ("n-step on top of act16-lr", "8 (was 2), 800 updates",
                        ACT16_LR + ["--updates", "800", "--eval-every", "100", "--n-step", "8"]),
    "act16-lr-nstep16": ("n-step on top of act16-lr", "16 (was 2), 800 updates",
                         ACT16_LR + ["--updates", "800", "--eval-every", "100", "--n-step", "16"]),
    "act16-lr-4000": ("act16-lr-long, twice as long", "4000 updates",
                      ACT16_LR + ["--updates", "4000", "--eval-every", "100"]),
    "act16-lr-double": ("double DQN on top of act16-lr", "on, 800 updates",
                        ACT16_LR + ["--updates", "800", "--eval-every", "100", "--double-q"]),
    "act16-lr-gamma95": ("discount on top of act16-lr", "0.95 (was 0.99), 800 updates",
                         ACT16_LR + ["--updates", "800", "--eval-every", "100", "--gamma", "0.95"]),
    "act16-lr-small": ("network size on top of act16-lr", "8 channels, hidden 32, 800 updates",
                       ACT16_LR + ["--updates", "800", "--eval-every", "100", "--channels", "8",
                                   "--hidden", "32"]),
    "sink": ("several at once", "act 32, n-step 8, gamma 0.95, target 20",
             ["--agent-steps-per-update", "32", "--n-step", "8", "--gamma", "0.95",
              "--target-every", "20"]),
}


def run(name: str, seed: int):
    flags = RUNS[name][2] + ["--seed", str(seed)]
    train_run(BASE + flags, ROOT / "runs" / "small_iql" / f"{name}_s{seed}",
              RESULTS / f"{name}_s{seed}.csv")


def summary(name: str, seed: int) -> dict:
    lever, value, flags = RUNS[name]
    log = evaluate.read_log(RESULTS / f"{name}_s{seed}.csv")
    n = sorted(evaluate.validation_agents(log))[0]
    evaluated = np.flatnonzero(np.isfinite(log[f"val{n}_success"]))
    success = log[f"val{n}_success"][evaluated]
    hit = np.flatnonzero(success >= THRESHOLD)
    first = evaluated[hit[0]] if len(hit) else None
    last = evaluated[-1]
    return dict(run=name, seed=seed, lever=lever, value=value, flags=" ".join(flags),
                updates=int(log["update"][last]), minutes=round(log["wall_s"][last] / 60, 2),
                end_success=float(success[-1]), best_success=float(success.max()),
                end_steps=float(log[f"val{n}_steps"][last]),
                first_update=int(log["update"][first]) if first is not None else "",
                first_minutes=round(log["wall_s"][first] / 60, 2) if first is not None else "",
                every=int(np.diff(log["update"][evaluated]).min()) if len(evaluated) > 1 else "",
                curve=" ".join(f"{100 * s:.0f}" for s in success))


def done() -> list:
    """(name, seed) of every run with a results file, in RUNS order."""
    found = []
    for name in RUNS:
        for path in sorted(RESULTS.glob(f"{name}_s*.csv")):
            seed = path.stem[len(name) + 2:]
            if seed.isdigit():
                found.append((name, int(seed)))
    return found


def table():
    rows = [summary(*key) for key in done()]
    if not rows:
        sys.exit("no run yet: python -m experiments.small_iql run base")
    model.write_csv_atomic(ROOT / "results" / "small_iql.csv", rows[0], rows)
    print(f"| run | seed | lever | value | first update at >= {THRESHOLD:.0%} (min) "
          f"| success at the end | validation curve (%, every N updates) | N |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        first = f"{r['first_update']} ({r['first_minutes']})" if r["first_update"] != "" else "-"
        print(f"| {r['run']} | {r['seed']} | {r['lever']} | {r['value']} | {first} "
              f"| {100 * r['end_success']:.0f} % at {r['updates']} ({r['minutes']} min) "
              f"| {r['curve']} | {r['every']} |")


OFFLINE = {
    # name: config changes of the learner that learns from the frozen replay
    "schedule": {},
    "lr-const": dict(lr=1e-3, lr_milestones=(1.0,)),
    "lr3e-3": dict(lr=3e-3, lr_milestones=(1.0,)),
    "batch128": dict(batch_size=128),
    "target10": dict(target_every=10),
    "uniform": dict(lr=1e-3, lr_milestones=(1.0,), prio_alpha=0.0),
    "target200": dict(lr=1e-3, lr_milestones=(1.0,), target_every=200),
}
"""the learner alone: fresh weights on a finished run's replay, no new data"""


def offline(run_dir, names, updates: int = 400, every: int = 50):
    """Each OFFLINE learner (fresh weights, torch seed 0) trained `updates` times on the
    replay frozen in RUN_DIR/checkpoint.pt (`run act64` makes the one docs §8.1 uses),
    greedy validation every `every` updates; rows to results/small_iql_offline.csv."""
    import dataclasses
    import time

    import torch
    import train
    torch.set_num_threads(1)
    state = model.load_checkpoint(f"{run_dir}/checkpoint.pt")
    base = train.Config.from_dict(state["config"]).check()
    validation = evaluate.Validation(base)
    rows = []
    for name in names:
        cfg = dataclasses.replace(base, updates=updates, **OFFLINE[name]).check()
        torch.manual_seed(0)
        learner = train.Learner(cfg, train.initial_network(cfg, "cpu", init=False), "cpu")
        replay = train.Replay(cfg)
        replay.load_state_dict(state["replay"])
        if "prio_alpha" in OFFLINE[name]:
            replay.priority[:] = 1.0
        rng, t0, curve = np.random.default_rng(0), time.perf_counter(), []
        for u in range(1, updates + 1):
            learner.update(replay, rng)
            if u % every == 0:
                curve.append(validation(learner.net)[f"val{base.val_agents[0]}_success"])
        episodes = list(replay.episodes)
        rows.append(dict(learner=name, changes=str(OFFLINE[name]), run=str(run_dir),
                         episodes=len(episodes), solved=sum(int(e.bootstrap[-1] == 0)
                                                            for e in episodes),
                         end_success=float(curve[-1]), seconds=round(time.perf_counter() - t0),
                         curve=" ".join(f"{100 * c:.0f}" for c in curve)))
        print(rows[-1], flush=True)
    path = ROOT / "results" / "small_iql_offline.csv"
    with open(path) if path.is_file() else io.StringIO() as f:       # other learners' rows stay
        old = [r for r in csv.DictReader(f) if r["learner"] not in names]
    model.write_csv_atomic(path, rows[0], old + rows)


def main(argv: list):
    if argv[:1] == ["offline"]:
        if len(argv) < 2:
            sys.exit("usage: python -m experiments.small_iql offline RUN_DIR [LEARNER ...] "
                     f"(learners: {', '.join(OFFLINE)})")
        unknown = [n for n in argv[2:] if n not in OFFLINE]
        if unknown:
            raise ValueError(f"unknown offline learners {unknown}; choose from {list(OFFLINE)}")
        return offline(argv[1], argv[2:] or list(OFFLINE))
    if not argv or argv[0] not in ("list", "run", "table"):
        sys.exit(__doc__ + (f"\nunknown command {argv[0]!r}" if argv else ""))
    if argv[0] == "list":
        for name, (lever, value, flags) in RUNS.items():
            print(f"{name:16} {lever:28} {value:28} {' '.join(flags)}")
    elif argv[0] == "run":
        names, seeds = split_seeds(argv[1:])
        unknown = [n for n in names if n not in RUNS]
        if unknown or not names:
            sys.exit(f"unknown or no run names {unknown}; see: python -m experiments.small_iql list")
        for name in names:
            for seed in seeds:
                run(name, seed)
    else:
        table()


if __name__ == "__main__":
    cli(main)
