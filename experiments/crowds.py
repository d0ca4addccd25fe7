"""The 64-agent gap: how the policy fails with 32 and 64 agents on 40x40, and
the levers tried against it.

    python -m experiments.crowds diagnose [POLICY ...]   # how it fails (default: the shipped policy)
    python -m experiments.crowds list                    # the lever runs and their flags
    python -m experiments.crowds run NAME [NAME ...]     # train them, then evaluate at 32 / 64
    python -m experiments.crowds evaluate NAME [...]     # evaluate a trained run again
    python -m experiments.crowds table                   # results/crowds.csv + a markdown table

Instances: made like the validation set (40x40, density 0.3, seed 777, never
the test sets), 50 per agent count. "arrived" is the share of agents on their
goal when the episode ends, a measure that still moves where success is 0.
Runs: 1 thread, two side by side use both cores; logs and evaluations are
copied to results/crowds/, so the table survives the git-ignored runs/.
"""
import json
import sys
from pathlib import Path

import numpy as np
import torch

import env
import evaluate
import model
import planners
import run_folder
import train
from experiments.runner import ROOT, claim, cli, distinct, no_arguments, train_run, usage

AGENTS, INSTANCES, SEED = (32, 64), 50, train.Config().val_seed
RESULTS = ROOT / "results" / "crowds"
CROWD = ["--crowd-agents", "32,64"]
# Fine-tunes of the shipped policy at the default run's final learning rate.
FINE_TUNE = ["--preset", "cpu-wide", "--init", "checkpoints/cpu_max.pt", "--updates", "600",
             "--lr", "2.5e-4", "--lr-milestones", "1", "--no-random-warm-up", "--eval-every", "300"]
# The cpu-wide recipe cut to 1500 updates, seed 1: the CoRS-DHC arm of
# experiments/cors_vs_dhc.py, whose seed-1 policy is checkpoints/cors_dhc.pt.
SHORT = ["--preset", "cpu-wide", "--updates", "1500", "--seed", "1"]
VAL32 = ["--val-agents", "1,4,8,16,32"]
RUNS = {
    # name: (lever, value, flags; every run adds --threads 1)
    "ft-control": ("fine-tune (control)", "600 updates, mixture 1-16 agents", FINE_TUNE),
    "ft-crowd": ("+ crowds in the mixture", "32 and 64 agents on 40x40", FINE_TUNE + CROWD),
    "ft-crowd-cw0.1": ("+ prior weight where others are in view", "0.1, with crowds",
                       FINE_TUNE + CROWD + ["--prior-crowded-weight", "0.1"]),
    "ft-crowd-prior0": ("+ no prior", "weight 0, with crowds (pure RL fine-tune)",
                        FINE_TUNE + CROWD + ["--prior-weight", "0", "--prior-crowded-weight", "0"]),
    "s1": ("1500 updates from scratch (control)", "mixture 1-16 agents", SHORT),
    "s1-crowd": ("+ crowds in the mixture", "32 and 64 agents on 40x40", SHORT + CROWD),
    "s1-crowd-cw3": ("+ prior weight where others are in view", "3, with crowds",
                     SHORT + CROWD + ["--prior-crowded-weight", "3"]),
    "s1-nstep5": ("n-step returns", "5 (cpu preset: 2)", SHORT + ["--n-step", "5"]),
    "s1-fp32": ("bf16 encoder", "off (float32 throughout)", SHORT + ["--precision", "float32"]),
    "s1-target200": ("target-network period", "200 updates (cpu preset: 50)",
                     SHORT + ["--target-every", "200"]),
    "s1-replay2x": ("replay ratio", "200 agent-steps per update (cpu preset: 400)",
                    SHORT + ["--agent-steps-per-update", "200"]),
    # issue 17: the expert's ties and the stall escape while acting (validation up to 32 agents)
    "s1-ties": ("PIBT's ties", "seeded random (cpu preset: action order)",
                SHORT + VAL32 + ["--expert-ties", "random"]),
    "s1-escape5": ("stall escape while acting", "random action after 5 steps stalled",
                   SHORT + VAL32 + ["--actor-escape", "5"]),
    "s1-approve": ("PIBT's ties in the labels", "every move as short as PIBT's approved",
                   SHORT + VAL32 + ["--expert-ties", "approve"]),
    "s1-escape5-ties": ("stall escape + PIBT's ties", "5 steps; seeded random ties",
                        SHORT + VAL32 + ["--actor-escape", "5", "--expert-ties", "random"]),
    "s1-escape5-crowd": ("stall escape + crowds in the mixture", "5 steps; 32 and 64 agents",
                         SHORT + VAL32 + ["--actor-escape", "5"] + CROWD),
}
# A run already made elsewhere with the same flags: (policy, log).
MADE = {"s1": (ROOT / "checkpoints" / "cors_dhc.pt",
               ROOT / "results" / "cors_vs_dhc" / "max_s1_log.csv")}


def instances(n: int):
    return env.generate_instances(40, n, INSTANCES, env.TESTSET_DENSITY, SEED)


def rollout(policy, n: int) -> tuple:
    """(envs after the run, positions (T+1, K, n, 2), actions (T, K, n), solved)."""
    envs = evaluate.make_envs(*instances(n), env.step_limit(40))
    result = evaluate.run_envs(envs, policy, record=True)
    return envs, np.stack(result.positions), np.stack(result.actions), result.solved


def jams(grid_env: env.GridEnv, action: np.ndarray, stuck: np.ndarray) -> dict:
    """What each stuck agent's last action runs into."""
    positions, obstacles = grid_env.positions, grid_env.obstacles
    target = positions + env.DELTAS[action]
    inside = ((target >= 0) & (target < obstacles.shape)).all(1)
    occupant = {tuple(p): i for i, p in enumerate(positions)}
    on_goal = (positions == grid_env.goals).all(1)
    kinds = dict(stay=0, obstacle=0, head_on=0, same_empty_cell=0, agent_off_goal=0,
                 agent_on_goal=0)
    for i in np.flatnonzero(stuck):
        cell = tuple(target[i])
        j = occupant.get(cell)
        if action[i] == 0:
            kinds["stay"] += 1
        elif not inside[i] or obstacles[cell]:
            kinds["obstacle"] += 1
        elif j is None:
            kinds["same_empty_cell"] += 1   # it bounced off a free cell: under the paper's
            #                                 rule, another agent moved there too
        elif (target[j] == positions[i]).all():
            kinds["head_on"] += 1
        else:
            kinds["agent_on_goal" if on_goal[j] else "agent_off_goal"] += 1
    return kinds


def diagnose(name: str, window: int = 30) -> dict:
    """Per agent count: success; arrived (share of agents on their goal at the
    end) and arrived_at (the same after step t); stuck (share of the agents not
    arrived that did not move in the last `window` steps); stuck_repeat (of
    those, the share that took one action all that time); stuck_pibt_agrees (of
    those, the share whose last action a PIBT planner started afresh in the
    final state also picks); into (what the stuck agents' last actions run
    into, as shares: `jams`)."""
    policy = name if name in ("greedy", "pibt") else model.load_policy(name)[0]
    out = dict(policy=name, window=window)
    for n in AGENTS:
        envs, pos, act, solved = rollout(policy, n)
        w = min(window, len(act))                     # episodes may all end sooner
        goals = np.stack([e.goals for e in envs])
        at_goal = (pos == goals[None]).all(-1)                       # (T+1, K, n)
        arrived = at_goal[-1]
        moved = (pos[-w:] != pos[-w - 1:-1]).any(-1).any(0)
        stuck = ~arrived & ~moved
        kinds = {}
        for k, e in enumerate(envs):
            for kind, c in jams(e, act[-1, k], stuck[k]).items():
                kinds[kind] = kinds.get(kind, 0) + c
        total = max(sum(kinds.values()), 1)
        repeated = (act[-w:] == act[-1]).all(0)
        pibt = np.array([planners.PIBT(e)() for e in envs])
        out[n] = dict(success=float(solved.mean()), arrived=float(arrived.mean()),
                      arrived_at={t: float(at_goal[min(t, len(at_goal) - 1)].mean())
                                  for t in (25, 50, 100, 150, 200, 256)},
                      stuck=float(stuck[~arrived].mean()) if (~arrived).any() else 0.0,
                      stuck_repeat=float(repeated[stuck].mean()) if stuck.any() else 0.0,
                      stuck_pibt_agrees=float((pibt == act[-1])[stuck].mean())
                      if stuck.any() else 0.0,
                      into={k: v / total for k, v in kinds.items()})
    return out


def print_diagnosis(d: dict):
    print(f"\n{d['policy']}")
    for n in AGENTS:
        r = d[n]
        curve = "  ".join(f"{t}: {100 * v:.0f}" for t, v in r["arrived_at"].items())
        print(f"  {n} agents: success {100 * r['success']:.0f} %, "
              f"arrived {100 * r['arrived']:.1f} % (by step  {curve})")
        print(f"    of the agents not arrived, {100 * r['stuck']:.0f} % did not move in the last "
              f"{d['window']} steps; {100 * r['stuck_repeat']:.0f} % of those repeat one action, "
              f"which a PIBT started afresh in the final state picks for "
              f"{100 * r['stuck_pibt_agrees']:.0f} %")
        print("    their last action: " + ", ".join(f"{k.replace('_', ' ')} {100 * v:.0f} %"
                                                   for k, v in r["into"].items()))


def evaluation(policy, escape: int = 0) -> dict:
    """Success, average steps and arrived with 32 and 64 agents on the
    diagnosis instances; `escape` > 0: under the stall escape (seed 1)."""
    rows = {}
    for n in AGENTS:
        r = evaluate.evaluate_file(f"val_40x40_{n}agents_seed{SEED}", policy,
                                   instances=instances(n), escape=escape, seed=1)
        rows[n] = {k: r[k] for k in ("success", "average_steps", "arrived")}
    return rows


def run(name: str):
    RESULTS.mkdir(parents=True, exist_ok=True)
    if name in MADE:
        claim(RESULTS / f"{name}.csv", RESULTS / f"{name}.json")
        (RESULTS / f"{name}.csv").write_bytes(Path(MADE[name][1]).read_bytes())
    else:
        train_run(RUNS[name][2] + ["--threads", "1"], ROOT / "runs" / "crowds" / name,
                  RESULTS / f"{name}.csv", claims=(RESULTS / f"{name}.json",))
    evaluate_run(name)


def evaluate_run(name: str):
    """results/crowds/NAME.json: the run's policy at 32 and 64 agents, argmax
    and under the stall escape."""
    policy = MADE[name][0] if name in MADE else ROOT / "runs" / "crowds" / name / "policy.pt"
    net = model.load_policy(policy)[0]
    result = dict(run=name, policy=str(Path(policy).relative_to(ROOT)), crowds=evaluation(net),
                  crowds_escape5=evaluation(net, escape=5))
    run_folder.write_text_atomic(RESULTS / f"{name}.json", json.dumps(result, indent=1))


def table():
    rows = []
    for name, (lever, value, flags) in RUNS.items():
        path = RESULTS / f"{name}.json"
        if not path.is_file():
            continue
        result = json.loads(path.read_text())
        crowds, escaped = result["crowds"], result.get("crowds_escape5")
        log = run_folder.read_log(RESULTS / f"{name}.csv")
        validated = np.flatnonzero(np.isfinite(log["val4_success"]))
        if not len(validated):
            print(f"{name}: its log has no validation row, left out", file=sys.stderr)
            continue
        last = validated[-1]
        row = dict(run=name, lever=lever, value=value, flags=" ".join(flags),
                   updates=int(log["update"][last]))
        row.update({f"val{n}": log[f"val{n}_success"][last] for n in (4, 8, 16)})
        for n in AGENTS:
            row[f"success_{n}"] = crowds[str(n)]["success"]
            row[f"arrived_{n}"] = crowds[str(n)]["arrived"]
            row[f"escape_success_{n}"] = escaped[str(n)]["success"] if escaped else ""
            row[f"escape_arrived_{n}"] = escaped[str(n)]["arrived"] if escaped else ""
        rows.append(row)
    if not rows:
        sys.exit("no run yet: python -m experiments.crowds run ft-control")
    for policy in ("greedy", "pibt"):
        print(f"{policy}: on the 32- and 64-agent test sets, with and without the escape "
              "(a minute or two)...", file=sys.stderr, flush=True)
        crowd, escaped = evaluation(policy), evaluation(policy, escape=5)
        rows.append(dict(run=policy, lever="no learning", value="", flags="", updates="",
                         val4="", val8="", val16="",
                         **{f"{k}_{n}": crowd[n][k] for n in AGENTS
                            for k in ("success", "arrived")},
                         **{f"escape_{k}_{n}": escaped[n][k] for n in AGENTS
                            for k in ("success", "arrived")}))
    run_folder.write_csv_atomic(ROOT / "results" / "crowds.csv", rows[0], rows)
    print("| run | lever | value | updates | success 4 / 8 / 16 | 32 agents: success / arrived "
          "| 64 agents: success / arrived | with the escape: 32 | with the escape: 64 |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        val = " / ".join(f"{100 * r[f'val{n}']:.0f}" for n in (4, 8, 16)) if r["updates"] else ""
        cells = [f"{100 * r[f'{k}success_{n}']:.0f} / {100 * r[f'{k}arrived_{n}']:.1f}"
                 if r[f"{k}success_{n}"] != "" else "" for k in ("", "escape_") for n in AGENTS]
        name = r["run"] if r["updates"] else f"*{r['run']}*"
        print(f"| {name} | {r['lever']} | {r['value']} | {r['updates']} | {val} | "
              + " | ".join(cells) + " |")

def main(argv: list):
    torch.set_num_threads(1)
    commands = ("diagnose", "list", "run", "evaluate", "table")
    if not argv or argv[0] not in commands:
        usage(__doc__, argv, "experiments.crowds", commands)
    if argv[0] in ("list", "table"):
        no_arguments(argv[1:], argv[0])
    distinct(argv[1:], "name")
    if any(not name.strip() for name in argv[1:]):
        raise ValueError(f"`{argv[0]}`: an empty name")
    if argv[0] == "diagnose":
        for name in argv[1:] or [str(evaluate.DEFAULT_CHECKPOINT)]:
            d = diagnose(name)
            print_diagnosis(d)
            RESULTS.mkdir(parents=True, exist_ok=True)
            run_folder.write_text_atomic(RESULTS / f"diagnose_{Path(name).stem}.json",
                                    json.dumps(d, indent=1))
    elif argv[0] == "list":
        for name, (lever, value, flags) in RUNS.items():
            print(f"{name:16} {lever:42} {value:42} {' '.join(flags)}")
    elif argv[0] in ("run", "evaluate"):
        unknown = [n for n in argv[1:] if n not in RUNS]
        if unknown or len(argv) < 2:
            sys.exit(f"unknown or no run names {unknown}; see: python -m experiments.crowds list")
        for name in argv[1:]:
            (run if argv[0] == "run" else evaluate_run)(name)
    else:
        table()


if __name__ == "__main__":
    cli(main)
