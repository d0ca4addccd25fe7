"""The trainer ablation: short runs from the former `cpu` preset, one lever at a time.

    python -m experiments.ablation list                  # the runs and their flags
    python -m experiments.ablation run NAME [NAME ...]   # train them, one after another
    python -m experiments.ablation table                 # results/ablation.csv + a markdown table

Every run: seed 0, 1 thread (two runs side by side use both cores), the same
validation instances (greedy policy, 40x40, 1/4/8/16 agents, 50 each, seed
777, never the test sets). Each run's log.csv is copied to
results/ablation/NAME.csv, so the table survives the git-ignored runs/.
"""
from __future__ import annotations

import sys

import numpy as np

import evaluate
import run_folder
import train
from experiments.runner import ROOT, cli, distinct, no_arguments, train_run, usage

SHORT = ["--preset", "cpu-wide", "--updates", "500", "--eval-every", "100", "--log-every", "25", "--threads", "1"]
# The `cpu` preset as it stood before this ablation (pure RL, DHC's curriculum
# to 10 agents, lr 3e-4 halved at 20 % / 60 %); every run starts from it.
BEFORE = ["--prior", "none", "--demo-envs", "0", "--curriculum", "--max-agents", "10",
          "--lr", "3e-4", "--lr-milestones", "0.2,0.6"]
PIBT = ["--prior", "pibt"]
MIX16 = ["--no-curriculum", "--max-agents", "16"]
LR = ["--lr", "1e-3", "--lr-milestones", "1"]          # 1e-3, constant
RUNS = {
    # name: (lever, value, flags on top of SHORT and BEFORE)
    "base": ("none (the cpu preset before, pure RL)", "-", []),
    "greedy": ("prior", "greedy, weight 1 alone / 0.1 crowded",
               ["--prior", "greedy", "--prior-crowded-weight", "0.1"]),
    "pibt": ("prior", "PIBT, weight 1", PIBT),
    "pibt-start4x20": ("prior + curriculum", "PIBT, curriculum from 4 agents on 20x20",
                       PIBT + ["--start-agents", "4", "--start-size", "20"]),
    "pibt-mix10": ("prior + curriculum", "PIBT, no curriculum: 1-10 agents x 10-40 uniform",
                   PIBT + ["--no-curriculum"]),
    "pibt-mix16": ("prior + curriculum", "PIBT, no curriculum: 1-16 agents x 10-40 uniform",
                   PIBT + MIX16),
    "pibt-mix16-lr1e-3": ("+ learning rate", "PIBT, 1-16 agents, lr 1e-3 constant",
                          PIBT + MIX16 + LR),
    "pibt-mix16-lr1e-3-seed1": ("+ learning rate", "as pibt-mix16-lr1e-3, seed 1",
                                PIBT + MIX16 + LR + ["--seed", "1"]),
    "pibt-mix16-wide": ("+ width", "PIBT, 1-16 agents, 64 channels / 128 hidden",
                        PIBT + MIX16 + ["--channels", "64", "--hidden", "128"]),
    "pibt-mix16-lr1e-3-crowd0.3": ("+ prior weight where others are in view",
                                   "as pibt-mix16-lr1e-3, weight 0.3 where crowded",
                                   PIBT + MIX16 + LR + ["--prior-crowded-weight", "0.3"]),
    "pibt-mix16-demo4": ("+ demonstrations", "as pibt-mix16-lr1e-3, 4 of 16 envs follow PIBT",
                         PIBT + MIX16 + LR + ["--demo-envs", "4"]),
    "pibt-mix16-demo4-seed1": ("+ demonstrations", "as pibt-mix16-demo4, seed 1",
                               PIBT + MIX16 + LR + ["--demo-envs", "4", "--seed", "1"]),
    "pibt-mix16-demo8": ("+ demonstrations", "as pibt-mix16-demo4, 8 of 16 envs follow PIBT",
                         PIBT + MIX16 + LR + ["--demo-envs", "8"]),
}
RESULTS = ROOT / "results" / "ablation"


def run(name: str):
    flags = RUNS[name][2]
    train_run(SHORT + BEFORE + flags, ROOT / "runs" / "ablation" / name, RESULTS / f"{name}.csv")


def summary(name: str) -> dict:
    lever, value, flags = RUNS[name]
    log = run_folder.read_log(RESULTS / f"{name}.csv")
    vals = sorted(run_folder.validation_agents(log))
    evaluated = np.flatnonzero(np.isfinite(log[f"val{vals[0]}_success"]))
    last, half = evaluated[-1], evaluated[(len(evaluated) - 1) // 2]
    row = dict(run=name, lever=lever, value=value, flags=" ".join(flags),
               updates=int(log["update"][last]), minutes=round(log["wall_s"][last] / 60, 1),
               updates_per_s=round(log["update"][last] / log["wall_s"][last], 2),
               half_update=int(log["update"][half]))
    for n in vals:
        row[f"half_{n}"] = log[f"val{n}_success"][half]
        row[f"end_{n}"] = log[f"val{n}_success"][last]
        row[f"end_steps_{n}"] = log[f"val{n}_steps"][last]
    return row


def references() -> dict:
    """Validation success of the two non-learning policies, on the runs' instances."""
    val = evaluate.Validation(train.make_config("cpu-wide"))
    out = {}
    for policy in ("greedy", "pibt"):
        out[policy] = {n: evaluate.run_instances(*val.sets[n], policy, val.max_steps).solved.mean()
                       for n in val.sets}
    return out


def table():
    rows = [summary(n) for n in RUNS if (RESULTS / f"{n}.csv").is_file()]
    if not rows:
        sys.exit("no ablation run yet: python -m experiments.ablation run base")
    run_folder.write_csv_atomic(ROOT / "results" / "ablation.csv", rows[0], rows)
    vals = [k[4:] for k in rows[0] if k.startswith("end_") and not k.startswith("end_steps")]
    head = " / ".join(vals)
    print(f"| run | lever | value | success at update {rows[0]['half_update']} ({head} agents) "
          f"| at update {rows[0]['updates']} | upd/s |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        pct = lambda key: " / ".join(f"{100 * r[f'{key}_{n}']:.0f}" for n in vals)  # noqa: E731
        print(f"| {r['run']} | {r['lever']} | {r['value']} | {pct('half')} | {pct('end')} "
              f"| {r['updates_per_s']} |")
    for policy, success in references().items():
        name = {"greedy": "greedy follower", "pibt": "PIBT (the expert, centralised)"}[policy]
        print(f"| *{policy}* | no learning | {name} | | "
              f"{' / '.join(f'{100 * success[int(n)]:.0f}' for n in vals)} | |")


def main(argv: list):
    if not argv or argv[0] not in ("list", "run", "table"):
        usage(__doc__, argv, "experiments.ablation", ("list", "run", "table"))
    if argv[0] in ("list", "table"):
        no_arguments(argv[1:], argv[0])
    distinct(argv[1:], "run")
    if argv[0] == "list":
        for name, (lever, value, flags) in RUNS.items():
            print(f"{name:16} {lever:28} {value:40} {' '.join(flags)}")
    elif argv[0] == "run":
        unknown = [n for n in argv[1:] if n not in RUNS]
        if unknown or len(argv) < 2:
            sys.exit(f"unknown or no run names {unknown}; see: python -m experiments.ablation list")
        for name in argv[1:]:
            run(name)
    else:
        table()


if __name__ == "__main__":
    cli(main)
