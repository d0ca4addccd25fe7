"""The shipped policy, greedy and PIBT on MovingAI-format maps (issue 42,
docs/experiments/movingai.md): maps of another shape than the 40x40 test sets, read the way
MAPF code reads the MovingAI benchmark (env.load_movingai, evaluate.py --map/--scen).

    python -m experiments.movingai write   # testsets/movingai/: two maps, 25 scenarios each
    python -m experiments.movingai run     # results/movingai.csv: 3 players x 2 maps x 4 counts
    python -m experiments.movingai table   # that CSV as a markdown table

The maps are generated here, from SEED, in the benchmark's naming:

    random-32-32-20   32 x 32, i.i.d. obstacles at density 0.2 (the benchmark's random map)
    maze-32-32-2      a 32 x 32 maze with corridors two cells wide (depth-first carving)

Each scenario file holds 32 entries whose starts and goals are distinct cells of the map's
largest connected component, drawn uniformly (the benchmark's "random" scenarios); an
instance of n agents takes a scenario's first n entries, as MAPF papers do. The same call
as `python evaluate.py --map testsets/movingai/random-32-32-20.map --scen
testsets/movingai/random-32-32-20-random-*.scen --agents 4 8 16 32` makes every row.
"""
from __future__ import annotations

import csv
import io

import numpy as np

import env
import evaluate
import model
from experiments.runner import ROOT, cli, no_arguments, provenance, write_result, usage

MOVINGAI_DIR = ROOT / "testsets" / "movingai"
MAPS = ("random-32-32-20", "maze-32-32-2")
SCENARIOS, ENTRIES, AGENTS = 25, 32, (4, 8, 16, 32)
"""25 scenario files a map, as the MovingAI MAPF benchmark has"""
SEED = 42
PLAYERS = {"shipped": str(evaluate.DEFAULT_CHECKPOINT), "greedy": "greedy", "pibt": "pibt"}
RESULTS = ROOT / "results" / "movingai.csv"
FIELDS = ("map", "player", "agents", "instances", "success", "average_steps", "lower_bound",
          "arrived", "SoC", "CSR", "ISR", "makespan", "cpu", "native_bf16", "torch",
          "precision", "commit")


def random_map(rng: np.random.Generator, size: int = 32, density: float = 0.2) -> np.ndarray:
    return (rng.random((size, size)) < density).astype(np.uint8)


def maze_map(rng: np.random.Generator, size: int = 32, width: int = 2) -> np.ndarray:
    """Depth-first carving on a grid of rooms `width` cells wide with one-cell walls between;
    the map's last rows and columns that the rooms do not fill stay walls."""
    rooms = (size - 1) // (width + 1)
    grid = np.ones((size, size), np.uint8)
    corner = lambda r, c: (1 + r * (width + 1), 1 + c * (width + 1))  # noqa: E731
    seen, stack = {(0, 0)}, [(0, 0)]
    r0, c0 = corner(0, 0)
    grid[r0:r0 + width, c0:c0 + width] = 0
    while stack:
        r, c = stack[-1]
        nexts = [(r + dr, c + dc) for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1))
                 if 0 <= r + dr < rooms and 0 <= c + dc < rooms and (r + dr, c + dc) not in seen]
        if not nexts:
            stack.pop()
            continue
        nr, nc = nexts[rng.integers(len(nexts))]
        (a, b), (y, x) = corner(r, c), corner(nr, nc)
        grid[min(a, y):max(a, y) + width, min(b, x):max(b, x) + width] = 0   # room and wall
        seen.add((nr, nc))
        stack.append((nr, nc))
    return grid


def scenario(rng: np.random.Generator, grid: np.ndarray, entries: int = ENTRIES) -> tuple:
    """(starts, goals) (entries, 2): distinct cells of the largest connected component."""
    labels = env.connected_components(grid)
    free = labels[labels >= 0]
    largest = np.bincount(free).argmax()
    cells = np.argwhere(labels == largest)
    pick = rng.choice(len(cells), 2 * entries, replace=False)
    return cells[pick[:entries]], cells[pick[entries:]]


def paths(name: str) -> tuple:
    """(the .map, [the .scen files]) of one map."""
    return (MOVINGAI_DIR / f"{name}.map",
            [MOVINGAI_DIR / f"{name}-random-{k + 1}.scen" for k in range(SCENARIOS)])


def write():
    """testsets/movingai/: each map and its scenarios, from SEED and the map's place."""
    MOVINGAI_DIR.mkdir(parents=True, exist_ok=True)
    for index, (name, make) in enumerate(zip(MAPS, (random_map, maze_map))):
        rng = np.random.default_rng([SEED, index])
        grid = make(rng)
        map_file, scens = paths(name)
        for k, scen in enumerate(scens):
            env.write_movingai(map_file, scen, grid, *scenario(rng, grid), write_map=k == 0)
        print(f"{evaluate.relative(map_file)} + {len(scens)} scenarios")


def run():
    """Every player on every map and agent count: results/movingai.csv."""
    rows, where = [], provenance()
    for name in MAPS:
        map_file, scens = paths(name)
        for player, policy in PLAYERS.items():
            net = policy if policy in ("greedy", "pibt") else \
                model.load_policy(policy, precision="float32")[0]
            for n in AGENTS:
                instances = evaluate.job_instances(map_file, ("movingai", map_file, scens, n), 0)
                r = evaluate.evaluate_file(map_file, net, instances=instances)
                rows.append({"map": name, "player": player, **{k: r[k] for k in FIELDS
                                                                 if k in r}, **where})
                print(f"{name:16} {player:8} {n:3} agents: success {100 * r['success']:5.1f} %,"
                      f" SoC {r['SoC']:7.1f}, makespan {r['makespan']:6.1f}", flush=True)
    text = io.StringIO()
    w = csv.DictWriter(text, fieldnames=FIELDS)
    w.writeheader()
    w.writerows({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in row.items()}
                for row in rows)
    write_result(RESULTS, text.getvalue())
    print(RESULTS.relative_to(ROOT))


def table():
    """results/movingai.csv as markdown: success % / makespan / SoC per player and count."""
    with open(RESULTS, newline="") as f:
        rows = {(r["map"], r["player"], int(r["agents"])): r for r in csv.DictReader(f)}
    print("| map | agents | " + " | ".join(f"{p} (CSR % / makespan / SoC)" for p in PLAYERS)
          + " |")
    print("|---|---|" + "---|" * len(PLAYERS))
    for name in MAPS:
        for n in AGENTS:
            cells = []
            for p in PLAYERS:
                r = rows[name, p, n]
                cells.append(f"{100 * float(r['CSR']):.0f} / {float(r['makespan']):.1f} / "
                             f"{float(r['SoC']):.0f}")
            print(f"| {name} | {n} | " + " | ".join(cells) + " |")
    first = next(iter(rows.values()))
    print(f"\n{first['cpu']}, torch {first['torch']}, encoder {first['precision']}, "
          f"commit {first['commit']}; {first['instances']} instances a row")


def main(argv: list):
    commands = {"write": write, "run": run, "table": table}
    if not argv or argv[0] not in commands:
        usage(__doc__, argv, "experiments.movingai", tuple(commands))
    no_arguments(argv[1:], argv[0])
    commands[argv[0]]()


if __name__ == "__main__":
    cli(main)
