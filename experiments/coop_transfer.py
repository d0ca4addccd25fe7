"""The corridors' transfer split (issue 40, docs/experiments/near_control.md): `bay` and
`pocket` in geometries no run trained on, and every stored bay and pocket policy played on
them. The corridors' own test splits repeat their training configurations (196 of bay's
200 test instances are in its train split), so they cannot say whether a policy learned
"step aside into the free side cell" or one move for one drawn corridor; these can.

    python -m experiments.coop_transfer write   # testsets/coop/transfer/MAP_GEOMETRY.npz
    python -m experiments.coop_transfer show    # instance 0 of each, drawn as text
    python -m experiments.coop_transfer play [MAP ...] [--arms none,max0.5]
                                # results/coop_transfer.csv: the stored policies played
    python -m experiments.coop_transfer table   # per geometry and arm, paired against `none`

Geometries (each map's own rules for starts and goals, scaled to its corridor):

    mirror     left and right swapped: agent 1 comes from the other end
    flip       the corridor's side cell below it instead of above
    upright    the corridor turned upright (11 x 2): the moves are up and down
    longer     a 2 x 15 corridor, the side cell in its middle (column 7)
    offcentre  a 2 x 15 corridor, the side cell at column 9

The test split's own geometry (2 x 11, the side cell at column 5, above) is the reference,
`trained`, drawn from the same rules at this file's seed.
"""
from __future__ import annotations

import csv
import sys

import numpy as np

import env
import evaluate
import run_folder
from experiments import coop, runner, stats
from experiments.runner import (ROOT, cli, no_arguments, provenance, small_map_policy,
                                take_option, usage)

TRANSFER_DIR = ROOT / "testsets" / "coop" / "transfer"
MAPS = ("bay", "pocket")
SEED, COUNT = 6, 200
"""the transfer split's seed (the coop splits use 1-3, `fresh` 4) and instances per file"""
GEOMETRIES = {"trained": (11, 5, None), "mirror": (11, 5, "mirror"), "flip": (11, 5, "flip"),
              "upright": (11, 5, "upright"), "longer": (15, 7, None), "offcentre": (15, 9, None)}
"""geometry: (corridor length W, the side cell's column, the transform applied)"""
RESULTS = ROOT / "results" / "coop_transfer.csv"


def corridor(name: str, width: int, side: int, rng: np.random.Generator):
    """(obstacles (2, W), starts, goals) of one `bay` or `pocket` instance on a 2 x W corridor
    whose side cell is at column `side`, by coop_maps.instance's rules scaled to it: on bay
    agent 0 stands on (or next to) its goal beside the side cell and agent 1 passes from the
    first three columns to the last three; on pocket both travel between the first and last
    four columns. W = 11, side = 5 is the benchmark's own map."""
    if name not in MAPS:
        raise ValueError(f"{name!r}: the transfer split has {MAPS}")
    grid = np.ones((2, width), bool)
    grid[0, side], grid[1] = False, False
    pick = lambda lo, hi: (1, int(rng.integers(lo, hi + 1)))  # noqa: E731
    if name == "bay":
        if not 5 <= side <= width - 6:
            raise ValueError(f"bay's side cell at {side} leaves no room on a 2 x {width} corridor")
        goal0 = pick(side - 1, side + 1)
        start0 = (1, goal0[1] + int(rng.integers(-1, 2)))
        start1, goal1 = pick(0, 2), pick(width - 3, width - 1)
    else:
        if not 4 <= side <= width - 5:
            raise ValueError(f"pocket's side cell at {side} is not between the two ends")
        start0, goal0 = pick(0, 3), pick(width - 4, width - 1)
        start1, goal1 = pick(width - 4, width - 1), pick(0, 3)
        while start1 == goal0 or goal1 == start0:
            start1, goal1 = pick(width - 4, width - 1), pick(0, 3)
    return grid, np.array([start0, start1]), np.array([goal0, goal1])


def transform(kind, grid, starts, goals):
    """The instance mirrored left-right, flipped top-bottom or turned upright (transposed)."""
    H, W = grid.shape
    if kind is None:
        return grid, starts, goals
    if kind == "mirror":
        move = lambda p: np.stack([p[:, 0], W - 1 - p[:, 1]], 1)  # noqa: E731
        return grid[:, ::-1], move(starts), move(goals)
    if kind == "flip":
        move = lambda p: np.stack([H - 1 - p[:, 0], p[:, 1]], 1)  # noqa: E731
        return grid[::-1], move(starts), move(goals)
    if kind == "upright":
        return grid.T, starts[:, ::-1], goals[:, ::-1]
    raise ValueError(f"unknown transform {kind!r}")


def instances(name: str, geometry: str, count: int = COUNT, seed: int = SEED):
    """`count` instances of map `name` in `geometry`, instance k seeded by (seed, map, k)."""
    width, side, kind = GEOMETRIES[geometry]
    made = [transform(kind, *corridor(name, width, side,
                                      np.random.default_rng([seed, MAPS.index(name), k])))
            for k in range(count)]
    return tuple(np.stack(x) for x in zip(*made))


def path(name: str, geometry: str):
    return TRANSFER_DIR / f"{name}_{geometry}.npz"


def write():
    TRANSFER_DIR.mkdir(parents=True, exist_ok=True)
    for name in MAPS:
        for geometry in GEOMETRIES:
            env.save_instances(path(name, geometry), *instances(name, geometry))
    print(f"wrote {len(MAPS) * len(GEOMETRIES)} files under {TRANSFER_DIR.relative_to(ROOT)}")


def show():
    for name in MAPS:
        for geometry in GEOMETRIES:
            grid, starts, goals = (x[0] for x in env.load_instances(path(name, geometry)))
            chars = np.where(grid, "#", ".").astype("<U1")
            for k, (s, g) in enumerate(zip(starts, goals)):
                chars[tuple(g)] = "ab"[k]
            for k, s in enumerate(starts):
                chars[tuple(s)] = "AB"[k]
            print(f"{name} {geometry} (instance 0; A, B start, a, b goal; A on a: on its goal)")
            print("\n".join("    " + "".join(row) for row in chars) + "\n")


def stored_policies():
    """[(map, arm, seed, path)] of every policy the bay and pocket studies stored."""
    out = []
    for name in MAPS:
        for p in sorted((coop.RESULTS / name / "policies").glob("*_s*.pt")):
            arm, _, seed = p.stem.rpartition("_s")
            if seed.isdigit():
                out.append((name, arm, int(seed), p))
    return out


def play(names=MAPS, arms=None) -> list:
    """Stored bay and pocket policies (all of `names`' maps, or those of `arms`), greedy, on
    their map's transfer files: one row per (map, geometry, arm, seed), merged into
    results/coop_transfer.csv by that key. A key already there with another result is
    refused unless --overwrite: the same policy on the same file plays the same episodes."""
    import torch
    torch.set_num_threads(1)
    files = {(n, g): env.load_instances(path(n, g)) for n in names for g in GEOMETRIES}
    old = read_rows() if RESULTS.is_file() else []
    rows, where = [], provenance()
    for name, arm, seed, policy_path in stored_policies():
        if name not in names or arms is not None and arm not in arms:
            continue
        net = small_map_policy(policy_path)
        for geometry in GEOMETRIES:
            maps, starts, goals = files[name, geometry]
            envs = evaluate.make_envs(maps, starts, goals, coop.STEPS, where=f"{name} {geometry}")
            result = evaluate.run_envs(envs, net)
            rows.append(dict(map=name, geometry=geometry, arm=arm, seed=seed,
                             instances=len(envs), success=round(float(result.solved.mean()), 4),
                             steps=round(float(result.steps.mean()), 3), **where))
        print(f"{name} {arm} s{seed}: " + " ".join(
            f"{r['geometry']} {100 * r['success']:.0f}%" for r in rows[-len(GEOMETRIES):]),
            flush=True)
    if not rows:
        raise ValueError(f"no stored policy of {list(names)} {arms or ''} to play")
    key = lambda r: (r["map"], r["geometry"], r["arm"], str(r["seed"]))  # noqa: E731
    new = {key(r): r for r in rows}
    for r in old:
        if key(r) in new and (float(r["success"]), float(r["steps"])) != \
                (new[key(r)]["success"], new[key(r)]["steps"]):
            if not runner.OVERWRITE:
                raise ValueError(f"{RESULTS.name}: {' '.join(key(r))} was {r['success']}, plays "
                                 f"{new[key(r)]['success']} now; add --overwrite to replace it")
    merged = [r for r in old if key(r) not in new] + rows
    run_folder.write_csv_atomic(RESULTS, merged[-1], merged)   # rows added, none changed
    return rows


def read_rows() -> list:
    """results/coop_transfer.csv's rows, each checked whole (a file cut short by a kill is
    named with its row, never read as data nor written back)."""
    with open(RESULTS, newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
    for k, r in enumerate(rows, start=2):
        try:
            assert None not in r and None not in r.values() and r["map"] in MAPS
            assert r["geometry"] in GEOMETRIES and r["seed"].isdigit()
            assert 0 <= float(r["success"]) <= 1 and 0 < float(r["steps"]) <= coop.STEPS
        except (AssertionError, KeyError, ValueError):
            raise ValueError(f"{RESULTS}: row {k} is not a whole result ({list(r.values())[:7]}); "
                             "cut short? `git checkout` it or play again with --overwrite") from None
    return rows


def table() -> dict:
    """Per map and geometry: each arm's mean success over its seeds, and each arm against
    `none` and near0.5 against max0.5, paired by seed (95 % t interval, sign-flip p)."""
    if not RESULTS.is_file():
        sys.exit("no transfer results yet: python -m experiments.coop_transfer play")
    rows = read_rows()
    got = {}
    for r in rows:
        got.setdefault((r["map"], r["geometry"], r["arm"]), {})[int(r["seed"])] = float(r["success"])
    out, clipped = {}, False
    for name in MAPS:
        arms = [a for a in coop.STUDIES[name] if (name, "trained", a) in got]
        if not arms:
            print(f"\n{name}: no policy played yet (python -m experiments.coop_transfer play "
                  f"{name})")
            continue
        print(f"\n{name}: greedy success per geometry, mean over seeds (seeds); paired "
              "differences in points, 95 % t interval, sign-flip p\n")
        print(coop.provenance_line({a: {int(r["seed"]): r for r in rows if r["map"] == name
                                        and r["arm"] == a and r["geometry"] == "trained"}
                                    for a in arms}).replace("the seeds ran", "the seeds played")
              + "\n")
        print("| geometry | " + " | ".join(f"`{a}`" for a in arms) + " | "
              + " | ".join(f"`{a}` − `{b}`" for a, b in pairs(arms)) + " |")
        print("|---|" + "---|" * (len(arms) + len(pairs(arms))))
        for geometry in GEOMETRIES:
            cells = [f"{100 * np.mean(list(got[name, geometry, a].values())):.1f} "
                     f"({len(got[name, geometry, a])})" for a in arms]
            for a, b in pairs(arms):
                common = sorted(set(got[name, geometry, a]) & set(got[name, geometry, b]))
                if len(common) < 2:
                    cells.append("–")
                    continue
                p = stats.paired_seeds([got[name, geometry, b][s] for s in common],
                                       [got[name, geometry, a][s] for s in common])
                out[name, geometry, a, b] = p
                clipped |= bool(stats.clipped_points(p)[2])
                cells.append(f"{stats.points_cell(p)} ({p['seeds']})")
            print(f"| {geometry} | " + " | ".join(cells) + " |")
    if clipped:
        print(f"\n{stats.CLIPPED}")
    return out


def pairs(arms) -> list:
    """The comparisons the table prints: Eq. 5 at 0.5 and the control against `none`, the
    control against Eq. 5 (near_control.md's two)."""
    return [(a, b) for a, b in (("max0.5", "none"), ("near0.5", "none"), ("near0.5", "max0.5"))
            if a in arms and b in arms]


def main(argv: list):
    commands = {"write": write, "show": show, "play": play, "table": table}
    if not argv or argv[0] not in commands:
        usage(__doc__, argv, "experiments.coop_transfer", tuple(commands))
    if argv[0] != "play":
        no_arguments(argv[1:], argv[0])
        return commands[argv[0]]()
    names, arms = take_option(argv[1:], "--arms")
    if arms == "" or any(n not in MAPS for n in names):
        raise ValueError(f"usage: play [MAP ...] [--arms A,B]; maps {MAPS}")
    names = tuple(names) or MAPS
    arms = None if arms is None else arms.split(",")
    known = {a for n in names for a in coop.STUDIES[n]}
    unknown = sorted(set(arms or ()) - known)
    if unknown:
        raise ValueError(f"--arms: {unknown} is no arm of {list(names)}'s studies "
                         f"({sorted(known)})")
    play(names, arms)


if __name__ == "__main__":
    cli(main)
