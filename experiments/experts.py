"""The players that do not learn, measured on every shipped set: the greedy
follower and the PIBT expert, each with ties broken by action order (the rule
behind this repo's first results) and at random (the published PIBT code's
rule), under the argmax protocol and under the stall escape.

    python -m experiments.experts run      # results/experts.json (about 15 min at 1 thread)
    python -m experiments.experts table    # the markdown table of docs/experiments/expert.md

Random ties and the escape are seeded (--seed of evaluate.py: 1 here), so
the numbers repeat. Every row: success %, average steps, arrived % and the
seconds per instance.
"""
import json
import time

import torch

import env
import evaluate
import run_folder
from experiments.runner import RESULTS, cli, usage

PLAYERS = {  # name: (policy, run_envs keywords)
    "greedy": ("greedy", {}),
    "greedy, random ties": ("greedy", dict(random_ties=True)),
    "greedy, escape 5": ("greedy", dict(escape=5)),
    "greedy, random ties + escape 5": ("greedy", dict(random_ties=True, escape=5)),
    "PIBT": ("pibt", {}),
    "PIBT, random ties": ("pibt", dict(random_ties=True)),
}
SEED = 1
OUT = RESULTS / "experts.json"


def measure(policy, size: int, agents: int, **kw) -> dict:
    maps, starts, goals = env.load_instances(env.testset_path(size, agents))
    envs = evaluate.make_envs(maps, starts, goals, env.step_limit(size))
    t0 = time.perf_counter()
    r = evaluate.run_envs(envs, policy, seed=SEED, **kw)
    return dict(size=size, agents=agents, instances=len(envs), success=float(r.solved.mean()),
                average_steps=float(r.steps.mean()), arrived=float(r.arrived.mean()),
                seconds_per_instance=(time.perf_counter() - t0) / len(envs),
                solved=r.solved.astype(int).tolist(), steps=r.steps.tolist())


def run():
    torch.set_num_threads(1)
    out = json.loads(OUT.read_text()) if OUT.is_file() else {}
    for name, (policy, kw) in PLAYERS.items():
        for size, counts in env.TESTSET_AGENTS.items():
            for n in counts:
                key = f"{name} | {size}x{size} | {n}"
                if key in out:
                    continue
                out[key] = measure(policy, size, n, **kw)
                r = out[key]
                print(f"{key}: {100 * r['success']:.1f} % / {r['average_steps']:.1f} / "
                      f"{100 * r['arrived']:.1f} %  ({r['seconds_per_instance']:.2f} s each)",
                      flush=True)
                run_folder.write_text_atomic(OUT, json.dumps(out, indent=1))


def table():
    out = json.loads(OUT.read_text())
    for size, counts in env.TESTSET_AGENTS.items():
        print(f"\n{size}x{size}, 200 instances per set: success % / average steps / arrived %")
        print("| player | " + " | ".join(f"{n} agents" for n in counts) + " |")
        print("|---|" + "---|" * len(counts))
        for name in PLAYERS:
            cells = [out.get(f"{name} | {size}x{size} | {n}") for n in counts]
            print(f"| {name} | " + " | ".join(
                "" if c is None else f"{100 * c['success']:.1f} / {c['average_steps']:.1f} / "
                f"{100 * c['arrived']:.1f}" for c in cells) + " |")


def main(argv: list):
    if argv == ["run"]:
        run()
    elif argv == ["table"]:
        table()
    else:
        usage(__doc__, argv, "experiments.experts", ("run", "table"))


if __name__ == "__main__":
    cli(main)
