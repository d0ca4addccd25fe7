"""CoRS-DHC against DHC on one budget (paper §V, Table III), at laptop scale.

    python -m experiments.cors_vs_dhc run ARM SEED [SEED ...]   # train (1 thread each)
    python -m experiments.cors_vs_dhc evaluate [RUN ...]        # every finished run, 40x40 sets
    python -m experiments.cors_vs_dhc best                      # best seed per arm: 80x80, checkpoints/
    python -m experiments.cors_vs_dhc compare                   # results/cors_vs_dhc.csv + tables
    python -m experiments.cors_vs_dhc shaping                   # how much the term changes the reward

Arms differ only in the reward: `none` (DHC), `max` (CoRS-DHC, Eq. 5, alpha
0.1675), `average` (Eq. 2, alpha 0.1675). Everything else is the `cpu-wide` preset
(the recipe experiments/ablation.py chose) cut to BUDGET. Two runs side by side
with 1 thread each use both cores. Each run's log.csv and the evaluation JSON
(with every instance's steps and success, so the arms pair on instances) go to
results/cors_vs_dhc/, because runs/ is git-ignored. The best seed of an arm is
chosen on the validation instances (the last validation of its log), never on
the test sets.
"""
import json
import subprocess
import sys

import numpy as np
import torch

import cors
import evaluate
import model
import run_folder
import train
from experiments.runner import (ROOT, cli, distinct, no_arguments, plain_name, seeds_arg,
                               train_run, usage)
from experiments.stats import paired, wilson
from run_folder import copy_atomic, write_csv_atomic

ARMS = {"none": ["--term", "none"],
        "max": ["--term", "max", "--alpha", "0.1675"],
        "average": ["--term", "average", "--alpha", "0.1675"]}
NAMES = {"none": "DHC", "max": "CoRS-DHC", "average": "CoRS-DHC, Eq. 2"}
BUDGET = ["--preset", "cpu-wide", "--updates", "1500", "--threads", "1"]
LIMIT_40, LIMIT_80 = 100, 50            # instances per shipped set
RUNS, RESULTS = ROOT / "runs" / "cmp", ROOT / "results" / "cors_vs_dhc"
CHECKPOINTS = {"none": ROOT / "checkpoints" / "dhc.pt", "max": ROOT / "checkpoints" / "cors_dhc.pt"}


def run(arm: str, seed: int):
    train_run(ARMS[arm] + BUDGET + ["--seed", seed], RUNS / f"{arm}_s{seed}",
              RESULTS / f"{arm}_s{seed}_log.csv")


def evaluate_policy(policy: str, name: str, sizes=(40,), limit=LIMIT_40):
    """evaluate.py on the shipped sets -> results/cors_vs_dhc/NAME_<size>.json."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    for size in sizes:
        out = RESULTS / f"{name}_{size}x{size}.json"
        who = ["--policy", policy] if policy in ("greedy", "pibt") else ["--checkpoint", policy]
        cmd = [sys.executable, str(ROOT / "evaluate.py"), *who, "--sizes", str(size),
               "--limit", str(limit), "--threads", "1", "--json", str(out)]
        print(" ".join(cmd[1:]), flush=True)
        subprocess.run(cmd, check=True, cwd=ROOT)


def finished_runs() -> list:
    """(arm, seed) of every run whose log reached BUDGET's updates."""
    updates = int(BUDGET[BUDGET.index("--updates") + 1])
    found = []
    for path in sorted(RESULTS.glob("*_s*_log.csv")):
        arm, seed = path.name[:-len("_log.csv")].rsplit("_s", 1)
        log = run_folder.read_log(path)
        if len(log["update"]) and log["update"][-1] >= updates:
            found.append((arm, int(seed)))
    return found


def validation_score(arm: str, seed: int) -> float:
    """Mean validation success over the multi-agent settings at the run's end."""
    log = run_folder.read_log(RESULTS / f"{arm}_s{seed}_log.csv")
    ns = [n for n in run_folder.validation_agents(log) if n > 1]
    return float(np.mean([log[f"val{n}_success"][-1] for n in ns]))


def best_seed(arm: str) -> int:
    seeds = [s for a, s in finished_runs() if a == arm]
    return max(seeds, key=lambda s: validation_score(arm, s))


def load(name: str, size: int = 40) -> dict:
    """{agents: row} of one evaluation JSON."""
    path = RESULTS / f"{name}_{size}x{size}.json"
    return {r["agents"]: r for r in json.loads(path.read_text())["results"]}


def seeds_by_arm() -> dict:
    """{arm: seeds} of the finished and evaluated runs."""
    runs = [(a, s) for a, s in finished_runs() if (RESULTS / f"{a}_s{s}_40x40.json").is_file()]
    return {a: sorted(s for r, s in runs if r == a) for a in ARMS if any(r == a for r, _ in runs)}


def collect() -> list:
    """One row per policy (every seed of every arm, and greedy) and 40x40 set."""
    def rows_of(name, policy, arm, seed, validation):
        for n, r in load(name).items():
            k, m = sum(r["solved"]), r["instances"]
            lo, hi = wilson(k, m)
            yield dict(policy=policy, arm=arm, seed=seed, agents=n, instances=m, success=k / m,
                       success_lo=lo, success_hi=hi, average_steps=r["average_steps"],
                       lower_bound=r["lower_bound"], validation=validation)

    rows = [row for arm, seeds in seeds_by_arm().items() for seed in seeds
            for row in rows_of(f"{arm}_s{seed}", NAMES[arm], arm, seed,
                               validation_score(arm, seed))]
    return rows + list(rows_of("greedy", "greedy", "greedy", "", ""))


def compare(write: bool = True):
    """Print the tables; `write`: also results/cors_vs_dhc.csv."""
    seeds = seeds_by_arm()
    if not any(seeds.values()):
        raise ValueError(f"no per-seed results in {RESULTS} (run `python -m experiments."
                         "cors_vs_dhc run ...` first); results/cors_vs_dhc.csv is left as it is")
    rows, arms = collect(), list(seeds)
    if write:
        write_csv_atomic(ROOT / "results" / "cors_vs_dhc.csv", rows[0], rows)

    agents = sorted({r["agents"] for r in rows})
    print("Per policy, shipped 40x40 sets (first %d instances each): success %% [95 %% Wilson "
          "interval] / average steps" % LIMIT_40)
    print("| policy | seed | " + " | ".join(f"{n} agents" for n in agents) + " |")
    print("|---|---|" + "---|" * len(agents))
    for key in dict.fromkeys((r["policy"], r["seed"]) for r in rows):
        cells = {r["agents"]: r for r in rows if (r["policy"], r["seed"]) == key}
        print(f"| {key[0]} | {key[1]} | " + " | ".join(
            f"{100 * c['success']:.0f} [{100 * c['success_lo']:.0f}, {100 * c['success_hi']:.0f}]"
            f" / {c['average_steps']:.1f}" for c in (cells[n] for n in agents)) + " |")

    print("\nOver seeds: mean success % (min-max) / mean average steps (min-max)")
    print("| arm | seeds | " + " | ".join(f"{n} agents" for n in agents) + " |")
    print("|---|---|" + "---|" * len(agents))
    spread = {}
    for arm in arms:
        cells = []
        for n in agents:
            s = np.array([r["success"] for r in rows if r["arm"] == arm and r["agents"] == n])
            t = np.array([r["average_steps"] for r in rows if r["arm"] == arm and r["agents"] == n])
            spread[arm, n] = (s, t)
            cells.append(f"{100 * s.mean():.1f} ({100 * s.min():.0f}-{100 * s.max():.0f}) / "
                         f"{t.mean():.1f} ({t.min():.1f}-{t.max():.1f})")
        print(f"| {NAMES[arm]} | {len(seeds[arm])} | " + " | ".join(cells) + " |")

    for arm in [a for a in arms if a != "none"]:
        common = [s for s in seeds[arm] if s in seeds.get("none", [])]
        if not common:
            continue
        print(f"\nPaired on the same instances, {NAMES[arm]} minus DHC, seed by seed "
              "(steps: mean difference +- 95 % interval; solved by only one of the two)")
        print("| agents | " + " | ".join(f"seed {s}" for s in common) +
              " | success diff of the means | seed spread (DHC / CoRS) | beyond spread? |")
        print("|---|" + "---|" * len(common) + "---|---|---|")
        for n in agents:
            cells = []
            for s in common:
                p = paired(load(f"none_s{s}")[n], load(f"{arm}_s{s}")[n])
                cells.append(f"{p['steps_diff']:+.1f} +- {p['steps_diff_ci']:.1f}; "
                             f"{p['only_b']} vs {p['only_a']}")
            (sa, _), (sb, _) = spread["none", n], spread[arm, n]
            diff = sb.mean() - sa.mean()
            widest = max(np.ptp(sa), np.ptp(sb))
            print(f"| {n} | " + " | ".join(cells) + f" | {100 * diff:+.1f} | "
                  f"{100 * np.ptp(sa):.0f} / {100 * np.ptp(sb):.0f} | "
                  f"{'yes' if abs(diff) > widest else 'no'} |")
    print("\nBest seed per arm (validation):",
          ", ".join(f"{NAMES[a]} seed {best_seed(a)}" for a in arms))
    for arm in [a for a in arms if (RESULTS / f"{a}_best_80x80.json").is_file()]:
        rows80 = load(f"{arm}_best", 80)
        print(f"80x80, {NAMES[arm]} seed {best_seed(arm)} (first {LIMIT_80} per set): " + ", ".join(
            f"{n}: {100 * r['success']:.0f} % / {r['average_steps']:.1f}"
            for n, r in sorted(rows80.items())))
    if (RESULTS / "greedy_80x80.json").is_file():
        print("80x80, greedy: " + ", ".join(f"{n}: {100 * r['success']:.0f} % / "
                                            f"{r['average_steps']:.1f}"
                                            for n, r in sorted(load("greedy", 80).items())))


@torch.no_grad()
def shaping(policy=CHECKPOINTS["max"]) -> dict:
    """Along the episodes of `policy` (greedy) on its validation instances:
    the share of agent-steps with a neighbour (where Eq. 5 applies) and the
    mean |shaped - raw| reward there, the finishing step left out."""
    net, saved = model.load_policy(policy)
    cfg = train.Config.from_dict(saved)
    val = evaluate.Validation(cfg)
    print(f"{policy}: its validation episodes, step by step (a few minutes)...", file=sys.stderr,
          flush=True)
    out = {}
    for n, envs in val.envs.items():
        with_term, steps, gap = 0, 0, []
        for e in envs:
            e.reset()
            shaped_env, hidden = cors.ShapedEnv(e, "max", cfg.alpha), net.initial_hidden(n)
            while not e.done:
                actions, hidden = evaluate.network_step(net, e.positions[None], e.observe(), hidden)
                _, shaped, terminated, _, info = shaped_env.step(actions)
                has = ~np.isnan(info["term"])
                if not terminated:
                    gap += list(np.abs(shaped - info["raw_rewards"])[has])
                with_term, steps = with_term + int(has.sum()), steps + n
        out[n] = dict(share=with_term / steps, mean_gap=float(np.mean(gap)) if gap else 0.0)
        print(f"{n:>3} agents: {100 * out[n]['share']:5.1f} % of agent-steps have a neighbour; "
              f"there |shaped - raw| = {out[n]['mean_gap']:.4f} on average")
    return out


def main(argv):
    commands = ("run", "evaluate", "best", "compare", "shaping")
    if not argv or argv[0] not in commands:
        usage(__doc__, argv, "experiments.cors_vs_dhc", commands)
    cmd, rest = argv[0], argv[1:]
    if cmd in ("best", "compare", "shaping"):
        no_arguments(rest, cmd)
    distinct(rest[1:] if cmd == "run" else rest, "seed" if cmd == "run" else "name")
    if cmd == "run":
        if len(rest) < 2 or rest[0] not in ARMS:
            sys.exit(f"usage: run ARM SEED [SEED ...], ARM one of {sorted(ARMS)}")
        for seed in seeds_arg(",".join(rest[1:]), "SEED"):
            run(rest[0], seed)
    elif cmd == "evaluate":
        names = [plain_name(n, "evaluate NAME") for n in rest] or [
            f"{a}_s{s}" for a, s in finished_runs()]
        for name in names:
            if name == "greedy":
                evaluate_policy("greedy", "greedy")
            elif not (RESULTS / f"{name}_40x40.json").is_file():
                evaluate_policy(str(RUNS / name / "policy.pt"), name)
    elif cmd == "best":
        for arm in [a for a in CHECKPOINTS if any(r[0] == a for r in finished_runs())]:
            seed = best_seed(arm)
            copy_atomic(RUNS / f"{arm}_s{seed}" / "policy.pt", CHECKPOINTS[arm])
            print(f"{NAMES[arm]}: seed {seed} -> {CHECKPOINTS[arm].relative_to(ROOT)}")
            evaluate_policy(str(CHECKPOINTS[arm]), f"{arm}_best", sizes=(80,), limit=LIMIT_80)
        if not (RESULTS / "greedy_80x80.json").is_file():
            evaluate_policy("greedy", "greedy", sizes=(80,), limit=LIMIT_80)
    elif cmd == "shaping":
        shaping()
    else:
        compare()


if __name__ == "__main__":
    cli(main)
