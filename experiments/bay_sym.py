"""Training on symmetric copies (issue 40, docs/experiments/bay_sym.md): does `bay`'s
give-way hold in every orientation when the training instances come in every orientation?
On the transfer split, bay's policies collapse mirrored, flipped or upright
(docs/experiments/near_control.md): the view is egocentric but not symmetric, and every
training instance had one orientation. Here the train and validation splits come in all
eight orientations of the corridor (the square's symmetries), arms `none` and `max0.5`.

    python -m experiments.bay_sym write          # testsets/coop/bay_sym/{train,val}/ORIENTATION.npz
    python -m experiments.bay_sym run ARM [ARM ...] --seeds 0-9
    python -m experiments.bay_sym table          # per geometry, max0.5 - none paired by seed

Each finished seed leaves results/coop/bay_sym/ARM_sSEED.json (bay's test split and every
transfer geometry, instance by instance), its validation log under logs/ and its policy
under policies/.
"""
from __future__ import annotations

import numpy as np

import env
import evaluate
import run_folder
from experiments import coop, coop_maps, coop_transfer, stats
from experiments.runner import ROOT, arms_by_seed, cli, no_arguments, usage

NAME = "bay_sym"
DATA = ROOT / "testsets" / "coop" / NAME
RESULTS = coop.RESULTS / NAME
ORIENTATIONS = {"identity": (), "mirror": ("mirror",), "flip": ("flip",),
                "turn180": ("mirror", "flip"), "upright": ("upright",),
                "upright_mirror": ("upright", "mirror"), "upright_flip": ("upright", "flip"),
                "upright_turn180": ("upright", "mirror", "flip")}
"""the eight symmetries of the corridor, each a sequence of coop_transfer.transform's moves"""
ARMS = ("none", "max0.5")
UPDATES, EVAL_EVERY = 2400, 400
"""the budget, stated before any run (bay_sym.md): twice bay's 1200 updates"""
PRIMARY = ("mirror", "flip", "upright")
"""the transfer geometries where every bay policy collapsed: the primary endpoint is a
seed's mean success over them"""


def orient(moves, grid, starts, goals):
    for move in moves:
        grid, starts, goals = coop_transfer.transform(move, grid, starts, goals)
    return grid, starts, goals


def oriented(split: str, moves) -> tuple:
    """bay's `split` with every instance moved by `moves`."""
    made = [orient(moves, *instance)
            for instance in zip(*env.load_instances(coop_maps.split_path(split, "bay")))]
    return tuple(np.stack(x) for x in zip(*made))


def write():
    """testsets/coop/bay_sym/: bay's train and validation splits in the eight orientations."""
    for split in ("train", "val"):
        (DATA / split).mkdir(parents=True, exist_ok=True)
        for name, moves in ORIENTATIONS.items():
            env.save_instances(DATA / split / f"{name}.npz", *oriented(split, moves))
    print(f"wrote {2 * len(ORIENTATIONS)} files under {evaluate.relative(DATA)}")


def flags(arm: str) -> list:
    """coop's recipe and arm, with the symmetric splits and this study's budget."""
    return coop.RECIPE + coop.ARMS[arm] + [
        "--train-files", str((DATA / "train").relative_to(ROOT)),
        "--val-files", str((DATA / "val").relative_to(ROOT)),
        "--updates", str(UPDATES), "--eval-every", str(EVAL_EVERY)]


def play_transfer(net) -> dict:
    """{geometry: {steps, solved}} on bay's transfer files, instance by instance."""
    out = {}
    for geometry in coop_transfer.GEOMETRIES:
        maps, starts, goals = env.load_instances(coop_transfer.path("bay", geometry))
        result = evaluate.run_envs(evaluate.make_envs(maps, starts, goals, coop.STEPS), net)
        out[geometry] = dict(steps=result.steps.tolist(), solved=result.solved.astype(int).tolist())
    return out


def run(arm: str, seed: int):
    """One seed of one arm: results/coop/bay_sym/ARM_sSEED.json, its log and its policy."""
    result = coop.trained_seed(RESULTS, f"coop_{NAME}", arm, seed, flags(arm), lambda net: dict(
        test=coop.play(net, split="test", names=("bay",)), transfer=play_transfer(net)))
    print(f"{arm} s{seed}: test {100 * np.mean(result['test']['bay']['solved']):.1f} %, " +
          ", ".join(f"{g} {100 * np.mean(r['solved']):.0f} %"
                    for g, r in result["transfer"].items()), flush=True)


def successes() -> dict:
    """{arm: {seed: {geometry: success}}}, bay's test split as `test`, the primary endpoint
    (mean over PRIMARY) as `primary`."""
    out = {}
    for path in sorted(RESULTS.glob("*_s*.json")):
        r = run_folder.read_json(path)
        row = {"test": float(np.mean(r["test"]["bay"]["solved"]))}
        row.update({g: float(np.mean(v["solved"])) for g, v in r["transfer"].items()})
        row["primary"] = float(np.mean([row[g] for g in PRIMARY]))
        out.setdefault(r["arm"], {})[int(r["seed"])] = row
    return out


def table():
    """Per geometry: each arm's mean success (seeds) and max0.5 - none paired by seed."""
    got = successes()
    if not all(arm in got for arm in ARMS):
        raise ValueError(f"no finished seed of both arms under {RESULTS.relative_to(ROOT)} yet")
    seeds = sorted(set(got["none"]) & set(got["max0.5"]))
    print(f"bay_sym: greedy success, mean over seeds; max0.5 - none in points, paired over "
          f"seeds {seeds} (95 % t interval, sign-flip p)\n")
    print("| geometry | none | max0.5 | max0.5 − none |\n|---|---|---|---|")
    for geometry in ("primary", "test", *coop_transfer.GEOMETRIES):
        a = [100 * got["max0.5"][s][geometry] for s in seeds]
        b = [100 * got["none"][s][geometry] for s in seeds]
        cell = "(two seeds needed)"
        if len(seeds) > 1:
            r = stats.paired_seeds(b, a)
            cell = (f"{r['mean_diff']:+.1f} [{r['ci_low']:+.1f}, {r['ci_high']:+.1f}] "
                    f"p {r['p']:.3f}")
        print(f"| {geometry} | {np.mean(b):.1f} | {np.mean(a):.1f} | {cell} |")


def main(argv: list):
    if argv[:1] in (["write"], ["table"]):
        no_arguments(argv[1:], argv[0])
        return write() if argv[0] == "write" else table()
    if argv[:1] != ["run"]:
        usage(__doc__, argv, "experiments.bay_sym", ("write", "run", "table"))
    arms_by_seed(argv[1:], ARMS, run)


if __name__ == "__main__":
    cli(main)
