"""A second starting policy (issue 40, docs/experiments/second_start.md): bay's primary pair,
`none` and `max0.5`, from the second rung's policy at seed 1 instead of `coop.START`.

    python -m experiments.small_iql run two-gamma95-init-ep64 --seeds 1   # the second start
    python -m experiments.second_start run none max0.5 --seeds 0-4
    python -m experiments.second_start table     # max0.5 - none paired, beside the first start

Each finished seed leaves results/coop/second_start/ARM_sSEED.json (bay's test split,
instance by instance), its validation log under logs/ and its policy under policies/.
"""
from __future__ import annotations

import numpy as np

from experiments import coop, stats
from experiments.runner import ROOT, arms_by_seed, cli, no_arguments, usage

NAME = "second_start"
START2 = "results/small_iql/policies/two-gamma95-init-ep64_s1.pt"
"""the second start: the second rung's recipe at seed 1, its last policy (second_start.md)"""
RESULTS = coop.RESULTS / NAME
ARMS, SEEDS = ("none", "max0.5"), range(5)


def flags(arm: str) -> list:
    """The bay study's recipe and arm, from START2 instead of coop.START."""
    recipe = list(coop.RECIPE)
    recipe[recipe.index("--init") + 1] = START2
    return recipe + coop.ARMS[arm] + coop.alone("bay")


def run(arm: str, seed: int):
    if not (ROOT / START2).is_file():
        raise ValueError(f"{START2} is not there yet: python -m experiments.small_iql run "
                         "two-gamma95-init-ep64 --seeds 1, then copy its policy.pt there")
    result = coop.trained_seed(RESULTS, f"coop_{NAME}", arm, seed, flags(arm),
                               lambda net: dict(test=coop.play(net, split="test", names=("bay",))))
    print(f"{arm} s{seed}: bay test {100 * np.mean(result['test']['bay']['solved']):.1f} %",
          flush=True)


def success(done: dict) -> dict:
    """{arm: {seed: bay test success}} of `coop.finished`'s results."""
    return {arm: {seed: float(np.mean(r["test"]["bay"]["solved"])) for seed, r in by_seed.items()}
            for arm, by_seed in done.items()}


def reading(second: dict) -> str:
    """second_start.md's reading of max0.5 - none from the second start, once all of SEEDS
    are in for both arms."""
    seeds = [s for s in SEEDS if s in second.get("none", {}) and s in second.get("max0.5", {})]
    if len(seeds) < len(SEEDS):
        return (f"primary comparison: {len(seeds)} of the {len(SEEDS)} paired seeds it is read "
                "at are in; not read yet")
    p = stats.paired_seeds([second["none"][s] for s in seeds],
                           [second["max0.5"][s] for s in seeds])
    answer = ("carries to a second start" if p["ci_low"] > 0 else "reversed"
              if p["ci_high"] < 0 else "not seen from this start")
    low, high, mark = stats.clipped_points(p)
    return (f"primary comparison (second start, max0.5 - none, seeds {seeds[0]}-{seeds[-1]}): "
            f"{100 * p['mean_diff']:+.1f} points [{low:+.1f}, {high:+.1f}]{mark}, sign-flip p "
            f"{p['p']:.3f}: **{answer}**")


def table():
    """Where the seeds ran; each arm's seeds from the second start beside the first's, with
    second - first paired by seed (the secondary read); max0.5 - none from the second start
    and the rule's reading of it."""
    done = coop.finished(RESULTS, ARMS)
    second, first = success(done), success(coop.finished(coop.RESULTS / "bay", ARMS))
    if not all(arm in second for arm in ARMS):
        raise ValueError(f"no finished seed of both arms under {RESULTS.relative_to(ROOT)} yet")
    print(coop.provenance_line(done) + "\n")
    print("| arm | start | seeds | success per seed | mean | second − first, paired |\n"
          "|---|---|---|---|---|---|")
    for arm in ARMS:
        both = [s for s in SEEDS if s in second[arm] and s in first.get(arm, {})]
        diff = "-"
        if len(both) > 1:
            diff = stats.points_cell(stats.paired_seeds([first[arm][s] for s in both],
                                                        [second[arm][s] for s in both]))
        for label, got in (("second", second), ("first", first)):
            seeds = [s for s in SEEDS if s in got.get(arm, {})]
            print(f"| {arm} | {label} | {len(seeds)} | "
                  + " ".join(f"{100 * got[arm][s]:.1f}" for s in seeds)
                  + f" | {100 * np.mean([got[arm][s] for s in seeds]):.1f} % | "
                  + (diff if label == "second" else "") + " |")
    print("\n" + reading(second))
    print(stats.CLIPPED)


def main(argv: list):
    if argv[:1] == ["table"]:
        no_arguments(argv[1:], "table")
        return table()
    if argv[:1] != ["run"]:
        usage(__doc__, argv, "experiments.second_start", ("run", "table"))
    arms_by_seed(argv[1:], ARMS, run)


if __name__ == "__main__":
    cli(main)
