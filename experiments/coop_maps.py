"""The cooperation benchmark's maps and instances (issue 23): small hand-made
maps where selfish agents block each other and someone must give way, and
small random dense maps; the optimum where it is cheap (two agents: a search
over joint states under the environment's own rules).

    python -m experiments.coop_maps write      # testsets/coop/{train,val,test}/*.npz from seeds
    python -m experiments.coop_maps show       # every map drawn as text, with its counts

Hand-made maps ('#' wall, '.' free, 'y' a free cell of the give-way set):

    bay      the Theorem 1 corridor: agent 0 stands on its goal in a corridor,
             agent 1 must pass it; a bay beside the goal. Standing still on its
             goal costs agent 0 nothing (Table I), stepping aside costs it 2 moves.
    pocket   two agents swap ends of a corridor with one pocket in the middle:
             one must wait in it; the better choice is the agent with slack.
    door     two rooms joined by one door, one agent crossing each way: one
             must wait beside the door for the other.
    cross    two corridors (2 wide) crossing; four agents go straight across.

Random maps: DHC's generator (env.random_instance) at density 0.3: 8x8 with
3 agents, 10x10 with 4, 12x12 with 6.

Instance k of a map is seeded by (split seed, map index, k), so any one can
be regenerated alone; train, val and test use different seeds, and a fresh
seed gives instances no run has seen.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

import env
from experiments.runner import ROOT, cli, no_arguments, usage

COOP_DIR = ROOT / "testsets" / "coop"
SPLITS = {"train": (1, 500), "val": (2, 40), "test": (3, 200)}
"""split: (seed, instances per map); a run learns from train, is validated on val
(its curve), and reported on test; `fresh` instances come from any other seed"""

DRAWN = {
    "bay": """
        #####y#####
        ...........""",
    "pocket": """
        #####y#####
        ...........""",
    "door": """
        ....#....
        ....#....
        ....y....
        ....#....""",
    "cross": """
        ###..###
        ###..###
        ###..###
        ........
        ........
        ###..###
        ###..###
        ###..###""",
}
RANDOM = {"rand8": (8, 3), "rand10": (10, 4), "rand12": (12, 6)}
"""name: (size, agents), density 0.3 (the test sets')"""
NAMES = list(DRAWN) + list(RANDOM)
GIVE_WAY = {"bay": "enters", "pocket": "enters", "door": "second"}
"""how the agent that gives way is seen: it is the first to stand on a 'y' cell (the bay,
the pocket), or the second to reach the room it is going to (the door)"""


def drawn(name: str):
    """(obstacles (H, W) bool, the give-way cells (k, 2)) of a hand-made map."""
    rows = [line.strip() for line in DRAWN[name].strip().splitlines()]
    chars = np.array([list(r) for r in rows])
    return chars == "#", np.argwhere(chars == "y")


def _columns(row_cells, lo, hi):
    return [c for c in row_cells if lo <= c[1] <= hi]


def instance(name: str, rng: np.random.Generator):
    """(obstacles, starts (n, 2), goals (n, 2)) of one instance of map `name`."""
    if name in RANDOM:
        size, n = RANDOM[name]
        return env.random_instance(rng, size, n, env.TESTSET_DENSITY)
    grid, _ = drawn(name)
    H, W = grid.shape
    pick = lambda cells: cells[rng.integers(len(cells))]  # noqa: E731
    if name in ("bay", "pocket"):
        row = [(1, c) for c in range(W)]
        if name == "bay":                 # agent 0 on (or next to) its goal beside the bay
            goal0 = pick(_columns(row, 4, 6))
            start0 = (1, goal0[1] + rng.integers(-1, 2))
            start1, goal1 = pick(_columns(row, 0, 2)), pick(_columns(row, 8, 10))
        else:                             # both travel; starts and goals at either end
            start0, goal0 = pick(_columns(row, 0, 3)), pick(_columns(row, 7, 10))
            start1, goal1 = pick(_columns(row, 7, 10)), pick(_columns(row, 0, 3))
            while start1 == goal0 or goal1 == start0:
                start1, goal1 = pick(_columns(row, 7, 10)), pick(_columns(row, 0, 3))
        starts, goals = np.array([start0, start1]), np.array([goal0, goal1])
    elif name == "door":
        left = [tuple(c) for c in np.argwhere(~grid) if c[1] < 4]
        right = [tuple(c) for c in np.argwhere(~grid) if c[1] > 4]
        cells = [rng.permutation(len(left))[:2], rng.permutation(len(right))[:2]]
        starts = np.array([left[cells[0][0]], right[cells[1][0]]])
        goals = np.array([right[cells[1][1]], left[cells[0][1]]])
    else:                                 # cross: arms N, S, W, E; each agent to the opposite arm
        arm = {"N": [(r, c) for r in range(2) for c in (3, 4)],
               "S": [(r, c) for r in range(6, 8) for c in (3, 4)],
               "W": [(r, c) for r in (3, 4) for c in range(2)],
               "E": [(r, c) for r in (3, 4) for c in range(6, 8)]}
        starts, goals = [], []
        for a, b in (("N", "S"), ("S", "N"), ("W", "E"), ("E", "W")):
            starts.append(pick([c for c in arm[a] if c not in goals]))
            goals.append(pick([c for c in arm[b] if c not in starts]))
        starts, goals = np.array(starts), np.array(goals)
    if len({tuple(c) for c in starts}) < len(starts) or len({tuple(c) for c in goals}) < len(goals):
        raise AssertionError(f"{name}: drew a duplicate start or goal")
    return grid, starts, goals


def instances(name: str, count: int, seed: int):
    """`count` instances of map `name`, instance k seeded by (seed, map index, k)."""
    made = [instance(name, np.random.default_rng([seed, NAMES.index(name), k]))
            for k in range(count)]
    return tuple(np.stack(x) for x in zip(*made))


def split_path(split: str, name: str) -> Path:
    return COOP_DIR / split / f"{name}.npz"


def write():
    for split, (seed, count) in SPLITS.items():
        split_path(split, NAMES[0]).parent.mkdir(parents=True, exist_ok=True)
        for name in NAMES:
            env.save_instances(split_path(split, name), *instances(name, count, seed))
    print(f"wrote {len(SPLITS) * len(NAMES)} files under {COOP_DIR.relative_to(ROOT)}")


# ------------------------------------------------------------ the optimum (two agents)

def marks(name: str, starts) -> np.ndarray:
    """(2, H, W) bool: the cells on which agent i counts as having made its choice:
    the give-way cells (bay, pocket), or the room across the door from its start (door)."""
    grid, cells = drawn(name)
    out = np.zeros((2, *grid.shape), bool)
    if GIVE_WAY[name] == "enters":
        out[:, cells[:, 0], cells[:, 1]] = True
    else:
        door = cells[0, 1]
        cols = np.arange(grid.shape[1])
        for i in range(2):
            far = cols > door if starts[i][1] < door else cols < door
            out[i][:, far] = True
    return out & ~grid


def optimum(obstacles, starts, goals, marked=None, limit: int = 64) -> dict:
    """Breadth-first search over joint states of two agents under env.step_positions
    (the paper's conflict rule): the shortest makespan (steps until both stand on their
    goals at once), and with `marked` ((2, H, W) bool, `marks`), the shortest makespan
    when agent 0, or agent 1, is the first to stand on one of its marked cells:
    {"makespan": m, 0: m0, 1: m1} (None where not reached within `limit`)."""
    grid = env.as_obstacles(obstacles)
    starts, goals = np.asarray(starts), np.asarray(goals)
    if len(starts) != 2:
        raise ValueError(f"optimum searches two agents, got {len(starts)}")
    H, W = grid.shape
    special = np.zeros((2, H, W), bool) if marked is None else np.asarray(marked, bool)
    joint = np.stack(np.meshgrid(np.arange(5), np.arange(5), indexing="ij"), -1).reshape(25, 2)
    # state: positions (2, 2) and who first stood on a give-way cell: 2 nobody, 0, 1, 3 both
    pos, who = starts[None], np.array([2])
    seen = {(*starts.ravel(), 2)}
    found = {"makespan": None, 0: None, 1: None}
    for t in range(1, limit + 1):
        F = len(pos)
        nxt, _ = env.step_positions(grid, np.repeat(pos, 25, 0), np.tile(joint, (F, 1)))
        w = np.repeat(who, 25)
        on = np.stack([special[i][nxt[:, i, 0], nxt[:, i, 1]] for i in (0, 1)], -1)  # (F*25, 2)
        first = np.where(on[:, 0] & on[:, 1], 3, np.where(on[:, 0], 0, np.where(on[:, 1], 1, 2)))
        w = np.where(w == 2, first, w)
        done = (nxt == goals).all((1, 2))
        for k in (0, 1):
            if found[k] is None and (done & (w == k)).any():
                found[k] = t
        if found["makespan"] is None and done.any():
            found["makespan"] = t
        if found["makespan"] is not None and (marked is None or (
                found[0] is not None and found[1] is not None)):
            break
        keys = np.c_[nxt.reshape(-1, 4), w]
        _, first_of = np.unique(keys, axis=0, return_index=True)
        fresh = [i for i in first_of if tuple(keys[i]) not in seen and not done[i]]
        seen.update(tuple(keys[i]) for i in fresh)
        pos, who = nxt[fresh], w[fresh]
        if not len(pos):
            break
    return found


def should_give_way(name: str, obstacles, starts, goals) -> int | None:
    """The agent that gives way in every optimal joint plan (by GIVE_WAY's sense), or None
    when both choices are optimal (or for maps with no give-way cells)."""
    if name not in GIVE_WAY:
        return None
    best = optimum(obstacles, starts, goals, marks(name, starts))
    m0, m1 = best[0], best[1]
    big = 10 ** 6
    m0, m1 = m0 or big, m1 or big
    if m0 == m1:
        return None
    enters = 0 if m0 < m1 else 1          # the agent that stands on the cell first, optimally
    return enters if GIVE_WAY[name] == "enters" else 1 - enters


def gave_way(name: str, positions: np.ndarray) -> int | None:
    """Who gave way in one recorded episode, positions (T+1, 2, 2): by GIVE_WAY's sense,
    from the first agent to stand on one of its marked cells (`marks`); None if no one
    did, or both at once. On the door an agent that reaches the far room and comes back
    still counts as first: read it on solved episodes."""
    if name not in GIVE_WAY:
        return None
    marked = marks(name, positions[0])
    on = np.stack([marked[i][positions[:, i, 0], positions[:, i, 1]] for i in (0, 1)], -1)
    steps = np.flatnonzero(on.any(1))                                        # on (T+1, 2)
    if not len(steps) or on[steps[0]].all():
        return None
    enters = int(np.flatnonzero(on[steps[0]])[0])
    return enters if GIVE_WAY[name] == "enters" else 1 - enters


def show():
    for name in NAMES:
        if name in DRAWN:
            grid, cells = drawn(name)
            print(f"{name}: {grid.shape[0]}x{grid.shape[1]}, give-way cells {cells.tolist()}")
            print("\n".join("    " + line.strip() for line in DRAWN[name].strip().splitlines()))
        else:
            print(f"{name}: random {RANDOM[name][0]}x{RANDOM[name][0]}, {RANDOM[name][1]} agents, "
                  f"density {env.TESTSET_DENSITY}")


def main(argv: list):
    if argv[:1] in (["write"], ["show"]):
        no_arguments(argv[1:], argv[0])
    if argv[:1] == ["write"]:
        write()
    elif argv[:1] == ["show"]:
        show()
    else:
        usage(__doc__, argv, "experiments.coop_maps", ("write", "show"))


if __name__ == "__main__":
    cli(main)
