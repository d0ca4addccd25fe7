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


READ_AT = 10
"""the paired seeds the table is read at (bay_sym.md: seeds 0-9 of both arms)"""
BAR = 0.8
"""'in every orientation': max0.5's mean primary endpoint at least this share of its mean on
bay's test split (bay_sym.md's reading)"""


def successes(done: dict) -> dict:
    """{arm: {seed: {geometry: success}}} of `coop.finished`'s results: bay's test split as
    `test`, the primary endpoint (mean over PRIMARY) as `primary`."""
    out = {}
    for arm, by_seed in done.items():
        for seed, r in by_seed.items():
            row = {"test": float(np.mean(r["test"]["bay"]["solved"]))}
            row.update({g: float(np.mean(v["solved"])) for g, v in r["transfer"].items()})
            row["primary"] = float(np.mean([row[g] for g in PRIMARY]))
            out.setdefault(arm, {})[seed] = row
    return out


def stored_bay() -> dict:
    """{arm: {seed: {geometry: success}}} of bay's own stored policies (trained on one
    orientation): `test` from results/coop/bay/, each transfer geometry and `primary` from
    results/coop_transfer.csv."""
    out = {arm: {seed: {"test": float(np.mean(r["test"]["bay"]["solved"]))}
                 for seed, r in by_seed.items()}
           for arm, by_seed in coop.finished(coop.RESULTS / "bay", ARMS).items()}
    if coop_transfer.RESULTS.is_file():
        for r in coop_transfer.read_rows():
            if r["map"] == "bay" and int(r["seed"]) in out.get(r["arm"], {}):
                out[r["arm"]][int(r["seed"])][r["geometry"]] = float(r["success"])
    for by_seed in out.values():
        for row in by_seed.values():
            if all(g in row for g in PRIMARY):
                row["primary"] = float(np.mean([row[g] for g in PRIMARY]))
    return out


def paired_cell(a: dict, b: dict, seeds, geometry: str) -> str:
    """b - a on `geometry` over `seeds`, in points: the clipped 95 % t interval and the
    sign-flip p; '-' where fewer than two seeds have it."""
    seeds = [s for s in seeds if geometry in a.get(s, {}) and geometry in b.get(s, {})]
    if len(seeds) < 2:
        return "-"
    return stats.points_cell(stats.paired_seeds([a[s][geometry] for s in seeds],
                                                [b[s][geometry] for s in seeds]))


def reading(got: dict, seeds) -> str:
    """bay_sym.md's reading of the primary comparison, once READ_AT paired seeds are in."""
    if len(seeds) < READ_AT:
        return (f"primary comparison: {len(seeds)} of the {READ_AT} paired seeds it is read at "
                "are in; not read yet")
    p = stats.paired_seeds([got["none"][s]["primary"] for s in seeds],
                           [got["max0.5"][s]["primary"] for s in seeds])
    primary = np.mean([got["max0.5"][s]["primary"] for s in seeds])
    test = np.mean([got["max0.5"][s]["test"] for s in seeds])
    if p["ci_low"] > 0:
        answer = ("Eq. 5's give-way holds in every orientation" if primary >= BAR * test else
                  "Eq. 5 helps, but not in every orientation alike")
    elif p["ci_high"] < 0:
        answer = "Eq. 5 hurts"
    else:
        answer = "no difference this design can see"
    low, high, mark = stats.clipped_points(p)
    return (f"primary comparison (max0.5 - none on the mean of {', '.join(PRIMARY)}, seeds "
            f"{seeds[0]}-{seeds[-1]}): {100 * p['mean_diff']:+.1f} points [{low:+.1f}, "
            f"{high:+.1f}]{mark}, sign-flip p {p['p']:.3f}; max0.5's primary mean "
            f"{100 * primary:.1f} % against {100 * BAR * test:.1f} % ({BAR:.0%} of its "
            f"{100 * test:.1f} % on bay's test split): **{answer}**")


def table():
    """Per geometry: each arm's mean success (seeds) and max0.5 - none paired by seed; the
    primary endpoint seed by seed; the rule's reading; bay_sym against bay's stored policies
    (the same seeds and start, one orientation's files)."""
    done = coop.finished(RESULTS, ARMS)
    got = successes(done)
    if not all(arm in got for arm in ARMS):
        raise ValueError(f"no finished seed of both arms under {RESULTS.relative_to(ROOT)} yet")
    seeds = sorted(set(got["none"]) & set(got["max0.5"]))
    print(coop.provenance_line(done))
    print(f"\nbay_sym: greedy success, mean over the paired seeds {seeds}; max0.5 - none in "
          "points (95 % t interval, exact sign-flip p)\n")
    print("| geometry | none | max0.5 | max0.5 − none |\n|---|---|---|---|")
    for geometry in ("primary", "test", *coop_transfer.GEOMETRIES):
        print(f"| {geometry} | {np.mean([100 * got['none'][s][geometry] for s in seeds]):.1f} | "
              f"{np.mean([100 * got['max0.5'][s][geometry] for s in seeds]):.1f} | "
              f"{paired_cell(got['none'], got['max0.5'], seeds, geometry)} |")
    print("\nthe primary endpoint (mean over " + ", ".join(PRIMARY) + ") seed by seed, %\n")
    print("| arm | " + " | ".join(f"s{s}" for s in seeds) + " |\n|---|" + "---|" * len(seeds))
    for arm in ARMS:
        print(f"| {arm} | " + " | ".join(f"{100 * got[arm][s]['primary']:.1f}" for s in seeds)
              + " |")
    print("\n" + reading(got, seeds))
    bay = stored_bay()
    print("\nsecondary: bay_sym - bay's stored policy of the same arm and seed (same start, "
          "eight orientations' files against one), points\n")
    print("| geometry | " + " | ".join(f"{arm}: bay | {arm}: bay_sym − bay" for arm in ARMS)
          + " |\n|---|" + "---|---|" * len(ARMS))
    for geometry in ("primary", "test", *coop_transfer.GEOMETRIES):
        cells = []
        for arm in ARMS:
            have = [s for s in got[arm] if geometry in bay.get(arm, {}).get(s, {})]
            cells += [f"{np.mean([100 * bay[arm][s][geometry] for s in have]):.1f}"
                      if have else "-", paired_cell(bay.get(arm, {}), got[arm], have, geometry)]
        print(f"| {geometry} | " + " | ".join(cells) + " |")
    print(f"\n{stats.CLIPPED}")
    return got


def main(argv: list):
    if argv[:1] in (["write"], ["table"]):
        no_arguments(argv[1:], argv[0])
        return write() if argv[0] == "write" else table()
    if argv[:1] != ["run"]:
        usage(__doc__, argv, "experiments.bay_sym", ("write", "run", "table"))
    arms_by_seed(argv[1:], ARMS, run)


if __name__ == "__main__":
    cli(main)
