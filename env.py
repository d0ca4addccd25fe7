"""Grid MAPF environment: rules, rewards, observations and instances.

Follows DHC (Ma et al., ICRA 2021) as used by CoRS (paper §III-B, Table I).
Coordinates are (row, col). Everything here is numpy; the hot paths (a joint
step, rewards, observations, distance maps) have no Python loop per agent.

Shape letters (docs/design.md §0, one meaning in every file): B problems side
by side (a batch, an instance file), n agents, H x W grid, r observation
radius, V = 2r + 1 view size.

    python env.py testsets     # regenerate testsets/*.npz from their seeds
    python env.py picture      # docs/state.png, docs/design.md's picture
    python env.py movingai --out DIR   # the 40x40 test sets as MovingAI .map + .scen files
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import zipfile
from pathlib import Path

import numpy as np

ACTIONS = ("stay", "up", "down", "left", "right")  # DHC's index order
DELTAS = np.array([(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)], dtype=np.int64)
CONFLICT_RULES = ("paper", "dhc")
UNREACHABLE = np.iinfo(np.int32).max  # distance of a cell cut off from the goal

TESTSET_SEED = 20240601
TESTSET_DIR = Path(__file__).resolve().parent / "testsets"
TESTSET_AGENTS = {40: (4, 8, 16, 32, 64), 80: (4, 8, 16, 32, 64, 128)}  # paper §V
TESTSET_MAX_STEPS = {40: 256, 80: 386}


def step_limit(size: int) -> int:
    """The test protocol's episode limit on a size x size map (256 elsewhere)."""
    return TESTSET_MAX_STEPS.get(size, 256)

TESTSET_SIZE = 200
TESTSET_DENSITY = 0.3


@dataclasses.dataclass(frozen=True)
class Rewards:
    """One agent's reward for one step (paper Table I)."""

    move_toward: float = -0.070
    """moved and its BFS distance to its goal decreased"""
    move_away: float = -0.075
    """moved and the distance increased (DHC: -0.075 for every move)"""
    stay_on_goal: float = 0.0
    stay_off_goal: float = -0.075
    collision: float = -0.5
    """tried to move and was stopped by an obstacle, the border or an agent"""
    finish: float = 3.0
    """every agent's reward on the step at which all stand on their goals"""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not _is_real(value) or not math.isfinite(value):
                raise ValueError(f"Rewards.{f.name} must be a finite number, got {value!r}")


# --------------------------------------------------------------------------
# Validation helpers: bad input fails here, with a message, not deep in numpy.

def _is_real(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def _as_int(value, name: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _as_array(value, what: str) -> np.ndarray:
    try:
        return np.asarray(value)
    except ValueError:
        raise ValueError(f"{what} must be a rectangular array (rows of equal length)") from None


def as_obstacles(obstacles) -> np.ndarray:
    grid = _as_array(obstacles, "obstacle map")
    if grid.ndim != 2 or grid.shape[0] < 1 or grid.shape[1] < 1:
        raise ValueError(f"obstacle map must be a non-empty 2-D array, got shape {grid.shape}")
    if grid.dtype != bool:
        if not np.isin(grid, (0, 1)).all():
            raise ValueError("obstacle map must be binary (0 free, 1 obstacle)")
        grid = grid.astype(bool)
    return grid


def _cell(rc) -> tuple:
    return tuple(int(v) for v in rc)


def _as_cells(cells, grid: np.ndarray, what: str, unique: bool = True) -> np.ndarray:
    cells = _as_array(cells, what)
    if cells.ndim != 2 or cells.shape[1] != 2 or len(cells) == 0:
        raise ValueError(f"{what} must have shape (n, 2) with n >= 1, got {cells.shape}")
    return _check_cells(cells, grid, what, unique)


def _check_cells(cells: np.ndarray, grid: np.ndarray, what: str, unique: bool = True):
    """cells (..., n, 2) as int64, refused unless integer, on the grid, off the
    obstacles and (`unique`) no two agents of one problem on the same cell."""
    if not np.issubdtype(cells.dtype, np.integer):
        raise ValueError(f"{what} must be integer (row, col) pairs, got dtype {cells.dtype}")
    cells = cells.astype(np.int64)

    def at(index) -> str:
        return f"{what}[{', '.join(str(int(i)) for i in index)}] = {_cell(cells[tuple(index)])}"

    outside = ~((cells >= 0) & (cells < grid.shape)).all(-1)
    if outside.any():
        raise ValueError(f"{at(np.argwhere(outside)[0])} is off the {grid.shape} grid")
    blocked = grid[cells[..., 0], cells[..., 1]]
    if blocked.any():
        raise ValueError(f"{at(np.argwhere(blocked)[0])} is on an obstacle")
    if unique and cells.shape[-2] > 1:
        key = cells[..., 0] * grid.shape[1] + cells[..., 1]
        order = np.argsort(key, axis=-1, kind="stable")
        ranked = np.take_along_axis(key, order, -1)
        shared = ranked[..., 1:] == ranked[..., :-1]
        if shared.any():
            *problem, k = np.argwhere(shared)[0]
            a, b = order[(*problem, k)], order[(*problem, k + 1)]
            where = f" in problem {problem[0]}" if problem else ""
            raise ValueError(f"agents {a} and {b} share the {what[:-1]} "
                             f"{_cell(cells[(*problem, a)])}{where}")
    return cells


def _as_actions(actions, shape: tuple) -> np.ndarray:
    actions = np.asarray(actions)
    if actions.shape != shape:
        raise ValueError(f"expected actions of shape {shape} (one per agent), got {actions.shape}")
    if not np.issubdtype(actions.dtype, np.integer):
        raise ValueError(f"actions must be integers 0-4, got dtype {actions.dtype}")
    if ((actions < 0) | (actions >= len(ACTIONS))).any():
        bad = actions[(actions < 0) | (actions >= len(ACTIONS))]
        raise ValueError(f"action index {int(bad.flat[0])} outside 0-4 {ACTIONS}")
    return actions


# --------------------------------------------------------------------------
# One joint step (paper §III-B "if two agents conflict ... positions remain
# unchanged"; DHC environment.py for the order of the checks).

def step_positions(obstacles, positions, actions, conflict: str = "paper"):
    """Resolve one joint step; returns (next_positions, collided).

    positions (n, 2) with actions (n,), or a batch of independent problems on
    the same map: positions (B, n, 2) with actions (B, n). Rules:
    off the grid or into an obstacle: collided, stays. Two agents swapping
    cells: both collided, stay. Several agents ending on one cell:
    `conflict="paper"` every mover there is collided and stays;
    `conflict="dhc"` the lowest-index mover takes a free contested cell.
    A mover into a cell whose occupant stays (by choice or bounce) is collided;
    bounces cascade to a fixpoint. Following and rotation cycles are allowed.
    Only agents that tried to move can be collided.
    """
    grid = as_obstacles(obstacles)
    if conflict not in CONFLICT_RULES:
        raise ValueError(f"conflict must be one of {CONFLICT_RULES}, got {conflict!r}")
    pos = _as_array(positions, "positions")
    if pos.ndim not in (2, 3) or pos.shape[-1] != 2:
        raise ValueError(f"positions must have shape (n, 2) or (B, n, 2), got {pos.shape}")
    pos = _check_cells(pos, grid, "positions")
    acts = _as_actions(actions, pos.shape[:-1])
    single = pos.ndim == 2
    if single:
        pos, acts = pos[None], acts[None]
    nxt, collided = _resolve(grid, pos, acts, conflict)
    return (nxt[0], collided[0]) if single else (nxt, collided)


def _resolve(grid: np.ndarray, pos: np.ndarray, acts: np.ndarray, conflict: str):
    """step_positions' rule on B joint steps at once; `conflict` a name of CONFLICT_RULES."""
    lowest_wins = conflict == "dhc"
    H, W = grid.shape
    B, n = acts.shape
    if B * n == 0:
        return pos.copy(), np.zeros((B, n), dtype=bool)
    tried = acts != 0
    target = pos + DELTAS[acts]                                       # (B, n, 2)
    inside = ((target >= 0) & (target < (H, W))).all(-1)
    clipped = np.minimum(np.maximum(target, 0), (H - 1, W - 1))
    ok = inside & ~grid[clipped[..., 0], clipped[..., 1]]
    moving = tried & ok
    collided = tried & ~ok
    target = np.where(moving[..., None], target, pos)

    # Cells as one integer key per (problem, cell), so the B problems never mix.
    batch = np.arange(B)[:, None] * (H * W)
    key_pos = (batch + pos[..., 0] * W + pos[..., 1]).ravel()         # (B*n,)
    key_tgt = (batch + target[..., 0] * W + target[..., 1]).ravel()
    moving, collided = moving.ravel(), collided.ravel()

    # Edge conflict: i enters j's cell while j enters i's.
    by_pos = np.argsort(key_pos)
    slot = np.minimum(np.searchsorted(key_pos[by_pos], key_tgt), B * n - 1)
    j = by_pos[slot]
    swap = moving & (key_pos[j] == key_tgt) & moving[j] & (key_tgt[j] == key_pos)
    moving &= ~swap
    collided |= swap
    key_tgt = np.where(moving, key_tgt, key_pos)

    # Vertex conflicts, to a fixpoint: every bounce puts an agent back on its
    # own cell, which can block the agent that was following it.
    while True:
        order = np.argsort(key_tgt, kind="stable")     # stable: lowest index first in a group
        k = key_tgt[order]
        first = np.concatenate(([True], k[1:] != k[:-1]))
        group = np.cumsum(first) - 1
        crowded = np.bincount(group)[group] > 1
        mover = moving[order]
        occupied = np.bincount(group, weights=~mover)[group] > 0  # someone stays there
        bounce = crowded & mover
        if lowest_wins:
            bounce &= occupied | ~first
        if not bounce.any():
            break
        loser = order[bounce]
        moving[loser] = False
        collided[loser] = True
        key_tgt[loser] = key_pos[loser]

    cell = key_tgt.reshape(B, n) - batch
    return np.stack((cell // W, cell % W), axis=-1), collided.reshape(B, n)


def step_rewards(rewards: Rewards, dist, positions, next_positions, actions, collided,
                 goals, agents=None) -> np.ndarray:
    """Per-agent step reward of Table I, without the team finish bonus.

    `dist` (n, H, W) holds each agent's BFS distance to its own goal. By
    default the last axis of positions/actions/collided is the agent axis
    (leading batch axes broadcast); `agents` names the agents otherwise.
    """
    agent = np.arange(dist.shape[0]) if agents is None else agents
    d_now = dist[agent, positions[..., 0], positions[..., 1]]
    d_next = dist[agent, next_positions[..., 0], next_positions[..., 1]]
    on_goal = (next_positions == goals).all(-1)
    stay = np.where(on_goal, rewards.stay_on_goal, rewards.stay_off_goal)
    move = np.where(d_next < d_now, rewards.move_toward, rewards.move_away)
    return np.where(collided, rewards.collision, np.where(actions == 0, stay, move))


# --------------------------------------------------------------------------
# Distance maps and heuristic channels (DHC: one BFS map per agent, once per episode).

def _neighbour_table(grid: np.ndarray) -> np.ndarray:
    """(H*W + 1, 4) flat index of each cell's up/down/left/right free neighbour;
    walls, borders and the extra sink row point to the sink H*W."""
    H, W = grid.shape
    rows, cols = np.divmod(np.arange(H * W), W)
    table = np.full((H * W + 1, 4), H * W, dtype=np.int64)
    for d, (dr, dc) in enumerate(DELTAS[1:]):
        r, c = rows + dr, cols + dc
        inside = (r >= 0) & (r < H) & (c >= 0) & (c < W)
        nb = np.where(inside, r * W + c, H * W)
        nb[inside] = np.where(grid.ravel()[nb[inside]], H * W, nb[inside])
        table[:H * W, d] = np.where(grid.ravel(), H * W, nb)
    return table


def distance_maps(obstacles, goals) -> np.ndarray:
    """(n, H, W) int32 BFS distance of every cell to each goal; UNREACHABLE on
    obstacles and cut-off cells. One wavefront for all goals at once: each
    round expands every agent's frontier by one move."""
    grid = as_obstacles(obstacles)
    return _distance_maps(grid, _as_cells(goals, grid, "goals", unique=False))


def _distance_maps(grid: np.ndarray, goals: np.ndarray) -> np.ndarray:
    H, W = grid.shape
    n, cells = len(goals), H * W + 1                   # + 1: the sink cell
    table = _neighbour_table(grid)
    dist = np.full(n * cells, UNREACHABLE, dtype=np.int32)
    dist[np.arange(n) * cells + H * W] = -1            # the sink is never "unreached"
    frontier = np.arange(n) * cells + goals[:, 0] * W + goals[:, 1]
    dist[frontier] = 0
    step = 0
    while len(frontier):
        step += 1
        agent, cell = np.divmod(frontier, cells)
        cand = (agent[:, None] * cells + table[cell]).ravel()
        frontier = np.unique(cand[dist[cand] == UNREACHABLE])
        dist[frontier] = step
    return dist.reshape(n, cells)[:, :H * W].reshape(n, H, W)


def heuristic_maps(obstacles, dist) -> np.ndarray:
    """(n, 4, H, W) bool: 1 where moving up/down/left/right decreases the
    agent's distance to its goal (DHC's four heuristic channels)."""
    grid = as_obstacles(obstacles)
    n, H, W = dist.shape
    padded = np.pad(dist, ((0, 0), (1, 1), (1, 1)), constant_values=UNREACHABLE)
    out = np.empty((n, 4, H, W), dtype=bool)
    for d, (dr, dc) in enumerate(DELTAS[1:]):
        out[:, d] = padded[:, 1 + dr:1 + dr + H, 1 + dc:1 + dc + W] < dist
    out &= ~grid
    return out


def connected_components(obstacles) -> np.ndarray:
    """(H, W) int label of each free cell's 4-connected component, -1 on
    obstacles: min-label propagation with pointer jumping."""
    grid = as_obstacles(obstacles)
    H, W = grid.shape
    table = _neighbour_table(grid)
    labels = np.append(np.arange(H * W), H * W)        # the sink keeps the largest label
    while True:
        new = np.minimum(labels, labels[table].min(1))
        new = new[new]                                 # pointer jumping: follow the label
        if np.array_equal(new, labels):
            break
        labels = new
    labels = labels[:H * W].reshape(H, W)
    return np.where(grid, -1, labels)


# --------------------------------------------------------------------------
# The environment.

OBS_RADIUS, OBS_CHANNELS = 4, 6
"""DHC's view: 9x9 cells around the agent, six channels (GridEnv.observe); what every
policy this project plays must read (model.load_policy checks a file's declared view)"""


class GridEnv:
    """Multi-agent grid pathfinding with DHC's observations and CoRS's rewards.

    Gymnasium's step order: `obs, rewards, terminated, truncated, info`, one
    entry per agent in `rewards`. The episode terminates on the step at which
    all agents stand on their goals (every agent gets `Rewards.finish`), and
    is truncated after `max_steps` steps.
    """

    def __init__(self, obstacles, starts, goals, *, rewards: Rewards = Rewards(),
                 obs_radius: int = OBS_RADIUS, max_steps: int = 256, conflict: str = "paper"):
        if conflict not in CONFLICT_RULES:
            raise ValueError(f"conflict must be one of {CONFLICT_RULES}, got {conflict!r}")
        if not isinstance(rewards, Rewards):
            raise ValueError(f"rewards must be an env.Rewards, got {type(rewards).__name__}")
        obs_radius = _as_int(obs_radius, "obs_radius", 0)
        max_steps = _as_int(max_steps, "max_steps", 1)
        # A copy: the caller's later edits would be walls the distance maps do not know.
        self.obstacles = as_obstacles(obstacles).copy()
        self.starts = _as_cells(starts, self.obstacles, "starts")
        self.goals = _as_cells(goals, self.obstacles, "goals")
        if len(self.starts) != len(self.goals):
            raise ValueError(f"{len(self.starts)} starts but {len(self.goals)} goals")
        self.num_agents = len(self.starts)
        self.rewards, self.obs_radius = rewards, obs_radius
        self.max_steps, self.conflict = max_steps, conflict

        self.dist = _distance_maps(self.obstacles, self.goals)
        agent = np.arange(self.num_agents)
        cut_off = self.dist[agent, self.starts[:, 0], self.starts[:, 1]] == UNREACHABLE
        if cut_off.any():
            i = int(np.flatnonzero(cut_off)[0])
            raise ValueError(f"goal {_cell(self.goals[i])} of agent {i} is unreachable "
                             f"from its start {_cell(self.starts[i])}")
        # Padded once by the radius, so every view is a plain slice (POGEMA).
        r = obs_radius
        self._obstacles_padded = np.pad(self.obstacles, r, constant_values=True)
        self._heuristic_padded = np.pad(heuristic_maps(self.obstacles, self.dist),
                                        ((0, 0), (0, 0), (r, r), (r, r)))
        self.reset()

    @classmethod
    def random(cls, size: int, num_agents: int, density: float | None = None,
               seed=None, **kwargs) -> "GridEnv":
        """A random instance from DHC's generator; `density=None` draws DHC's
        training density triangular(0, 0.33, 0.5). `seed`: int or Generator."""
        rng = np.random.default_rng(seed)
        return cls(*random_instance(rng, size, num_agents, density), **kwargs)

    @classmethod
    def from_text(cls, text: str, **kwargs) -> "GridEnv":
        """An instance drawn as text (see parse_map); every goal drawn."""
        grid, starts, goals = parse_map(text)
        if any(g is None for g in goals):
            raise ValueError("every agent needs its goal letter (a for agent 0, ...)")
        return cls(grid, starts, np.array(goals), **kwargs)

    @property
    def shortest_paths(self) -> np.ndarray:
        """(n,) each agent's shortest-path length from its start."""
        return self.dist[np.arange(self.num_agents), self.starts[:, 0], self.starts[:, 1]]

    def reset(self):
        self.positions = self.starts.copy()
        self.t = 0
        self.done = False
        return self.observe(), {}

    def step(self, actions):
        if self.done:
            raise RuntimeError("the episode is over; call reset() first")
        actions = _as_actions(actions, (self.num_agents,))
        nxt, collided = _resolve(self.obstacles, self.positions[None], actions[None],
                                 self.conflict)
        nxt, collided = nxt[0], collided[0]
        rewards = step_rewards(self.rewards, self.dist, self.positions, nxt, actions,
                               collided, self.goals)
        self.positions = nxt
        self.t += 1
        terminated = bool((nxt == self.goals).all())
        if terminated:                                 # team event (DHC)
            rewards = np.full(self.num_agents, self.rewards.finish)
        # Easy to overlook: a time limit truncates, it does not terminate.
        truncated = not terminated and self.t >= self.max_steps
        self.done = terminated or truncated
        return self.observe(), rewards, terminated, truncated, {"collided": collided}

    def observe(self) -> np.ndarray:
        """(n, 6, V, V) bool views centred on each agent: other agents,
        obstacles (outside the grid reads as obstacle), then the four
        heuristic channels up/down/left/right."""
        n, r, V = self.num_agents, self.obs_radius, 2 * self.obs_radius + 1
        rows, cols = self.positions[:, 0], self.positions[:, 1]
        win = np.arange(V)
        wr = (rows[:, None] + win)[:, :, None]                         # (n, V, 1)
        wc = (cols[:, None] + win)[:, None, :]                         # (n, 1, V)
        agents = np.zeros(self._obstacles_padded.shape, dtype=bool)
        agents[rows + r, cols + r] = True
        obs = np.empty((n, OBS_CHANNELS, V, V), dtype=bool)
        obs[:, 0] = agents[wr, wc]
        obs[:, 0, r, r] = False                                        # not itself
        obs[:, 1] = self._obstacles_padded[wr, wc]
        obs[:, 2:] = self._heuristic_padded[np.arange(n)[:, None, None, None],
                                            np.arange(4)[None, :, None, None],
                                            wr[:, None], wc[:, None]]
        return obs


# --------------------------------------------------------------------------
# Instances (DHC's generator) and the npz format.

def random_instance(rng: np.random.Generator, size: int, num_agents: int,
                    density: float | None = None):
    """(obstacles (size, size) bool, starts (n, 2), goals (n, 2)).

    DHC's recipe: i.i.d. obstacles; for each agent pick a component in
    proportion to its unused free cells (among those with at least two), then
    a start and a goal in it. No cell is used twice, as start or as goal.
    """
    if size < 1 or num_agents < 1:
        raise ValueError("size and num_agents must be >= 1")
    if density is None:
        density = rng.triangular(0, 0.33, 0.5)
    if not 0 <= density < 1:
        raise ValueError(f"density must be in [0, 1), got {density}")
    for _ in range(100):
        grid = rng.random((size, size)) < density
        labels = connected_components(grid).ravel()
        free = np.flatnonzero(labels >= 0)
        _, comp = np.unique(labels[free], return_inverse=True)
        left = np.bincount(comp)
        if (left // 2).sum() >= num_agents:
            break
    else:
        raise ValueError(f"cannot place {num_agents} agents on a {size}x{size} map "
                         f"of density {density:.2f}")
    # Shuffling each component once and taking cells from its end is the same
    # as DHC's uniform draws without replacement.
    members = [rng.permutation(free[comp == c]) for c in range(len(left))]
    cells = np.empty((num_agents, 2), dtype=np.int64)
    for i in range(num_agents):
        weight = np.where(left >= 2, left, 0)
        c = rng.choice(len(left), p=weight / weight.sum())
        left[c] -= 2
        cells[i] = members[c][left[c]:left[c] + 2]
    rc = np.stack(np.divmod(cells, size), axis=-1)   # (n, 2 [start, goal], 2 [row, col])
    return grid, rc[:, 0], rc[:, 1]


def generate_instances(size: int, num_agents: int, count: int, density: float | None,
                       seed: int):
    """`count` instances, instance k seeded by (seed, size, num_agents, k): any
    one can be regenerated alone."""
    maps = np.empty((count, size, size), dtype=np.uint8)
    starts = np.empty((count, num_agents, 2), dtype=np.int16)
    goals = np.empty((count, num_agents, 2), dtype=np.int16)
    for k in range(count):
        rng = np.random.default_rng([seed, size, num_agents, k])
        maps[k], starts[k], goals[k] = random_instance(rng, size, num_agents, density)
    return maps, starts, goals


def save_instances(path, maps, starts, goals) -> None:
    """Atomically: a kill leaves the previous file whole (a NAME.tmp.npz at most,
    which the next save overwrites and git ignores)."""
    maps, starts, goals = _check_instances(maps, starts, goals, str(path))
    _replace(path, lambda f: np.savez_compressed(
        f, maps=maps.astype(np.uint8), starts=starts.astype(np.int16),
        goals=goals.astype(np.int16)))


def _replace(path, write):
    """write(open file) into PATH.tmp.SUFFIX, renamed over PATH (run_folder's, made small)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp" + path.suffix)
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


# What an instance file may hold (refused above, before anything is allocated).
MAX_INSTANCES, MAX_MAP_SIDE, MAX_AGENTS, MAX_ARRAY_BYTES = 10_000, 1024, 4096, 2 ** 28
DEFLATE_RATIO = 1032            # deflate cannot expand more than this: a larger claim lies


def load_instances(path):
    """(maps (B, H, W) uint8, 1 = obstacle; starts, goals (B, n, 2) int16).
    A regular file only; each array's header is checked against the bytes
    the archive really holds (stored and compressed) and the limits above."""
    if Path(path).exists() and not Path(path).is_file():
        raise ValueError(f"{path}: not a regular file")
    try:
        with open(path, "rb") as f:
            is_zip = f.read(4) == b"PK\x03\x04"
        if not is_zip:
            raise ValueError("it is not a zip archive")
        data = np.load(path)
    except FileNotFoundError:
        raise
    except Exception as err:  # a directory, a truncated zip ...
        raise ValueError(f"{path}: not a readable npz instance file ({err})") from err
    with data:
        missing = {"maps", "starts", "goals"} - set(data.files)
        if missing:
            raise ValueError(f"{path}: instance file lacks {sorted(missing)}")
        maps, starts, goals = (_read_npz_array(data, k, path) for k in ("maps", "starts", "goals"))
    return _check_instances(maps, starts, goals, str(path))


def file_kind(path) -> str:
    """What a path that is there but no regular file or folder is: 'a FIFO', 'a device', ..."""
    import stat
    mode = Path(path).stat().st_mode
    for test, kind in ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return kind
    return "not a regular file"


def instance_files(path) -> list:
    """[(name, maps, starts, goals)] of one .npz instance file, or of every
    .npz in a folder (by name; `name` is the file's stem)."""
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.glob("*.npz") if not p.name.endswith(".tmp.npz"))
        if not files:
            raise ValueError(f"{path}: a folder with no .npz instance files")
    elif path.is_file():
        files = [path]
    elif path.exists():
        raise ValueError(f"{path}: {file_kind(path)}, not an instance file or folder")
    else:
        raise FileNotFoundError(f"{path}: no such instance file or folder")
    return [(f.stem, *load_instances(f)) for f in files]


def _read_npz_array(data, name: str, path) -> np.ndarray:
    """data[name], refused before allocation when its header claims more bytes
    than the archive holds."""
    fmt = np.lib.format
    try:
        names = data.zip.namelist()
        info = data.zip.getinfo(name + ".npy" if name + ".npy" in names else name)
        with data.zip.open(info) as f:
            version = fmt.read_magic(f)
            read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
            shape, _, dtype = read(f)
        if dtype.kind not in "biuf":
            raise ValueError(f"its dtype {dtype} is not boolean, integer or real")
        limits = {"maps": (MAX_INSTANCES, MAX_MAP_SIDE, MAX_MAP_SIDE)}.get(
            name, (MAX_INSTANCES, MAX_AGENTS, 2))
        if len(shape) == 3 and any(s > m for s, m in zip(shape, limits)):
            raise ValueError(f"its shape {shape} is over this project's limits {limits} (at most "
                             f"{MAX_INSTANCES} instances, maps {MAX_MAP_SIDE}x{MAX_MAP_SIDE}, "
                             f"{MAX_AGENTS} agents)")
        claimed = math.prod(shape) * dtype.itemsize
        stored = info.compress_size * (DEFLATE_RATIO if info.compress_type else 1)
        if claimed > min(info.file_size, stored) or claimed > MAX_ARRAY_BYTES:
            raise ValueError(f"its header claims shape {shape} of {dtype} "
                             f"({claimed / 2 ** 30:.3g} GiB) but it holds {info.file_size} bytes "
                             f"({info.compress_size} compressed; at most "
                             f"{MAX_ARRAY_BYTES // 2 ** 20} MiB an array)")
        return data[name]
    except (ValueError, OSError, EOFError, KeyError, MemoryError, zipfile.BadZipFile) as err:
        raise ValueError(f"{path}: array {name!r} is unreadable ({err})") from err


def _check_instances(maps, starts, goals, where: str):
    maps, starts, goals = np.asarray(maps), np.asarray(starts), np.asarray(goals)
    if maps.ndim != 3:
        raise ValueError(f"{where}: maps must be (B, H, W), got shape {maps.shape}")
    K, H, W = maps.shape
    if K == 0 or H == 0 or W == 0:
        raise ValueError(f"{where}: holds no instances (maps of shape {maps.shape})")
    for name, cells in (("starts", starts), ("goals", goals)):
        if cells.ndim != 3 or cells.shape[0] != K or cells.shape[2] != 2:
            raise ValueError(f"{where}: {name} must be (K={K}, n, 2), got shape {cells.shape}")
        if not np.issubdtype(cells.dtype, np.integer):
            raise ValueError(f"{where}: {name} must be integers, got {cells.dtype}")
        if ((cells < 0) | (cells >= (H, W))).any():
            raise ValueError(f"{where}: {name} has cells off the {H}x{W} grid")
    if starts.shape != goals.shape:
        raise ValueError(f"{where}: starts {starts.shape} and goals {goals.shape} differ")
    if starts.shape[1] == 0:
        raise ValueError(f"{where}: instances have no agents (starts of shape {starts.shape})")
    if maps.dtype.kind not in "biuf":
        raise ValueError(f"{where}: maps must be boolean or numbers 0/1, got {maps.dtype}")
    if not np.isin(maps, (0, 1)).all():
        raise ValueError(f"{where}: maps must be binary (0 free, 1 obstacle)")
    return maps.astype(np.uint8), starts.astype(np.int16), goals.astype(np.int16)


def testset_path(size: int, num_agents: int, root=TESTSET_DIR) -> Path:
    return Path(root) / f"{size}x{size}_{num_agents}agents.npz"


def make_testsets(root=TESTSET_DIR, sizes=(40, 80)) -> list[Path]:
    """The project's own test sets (paper §V: 200 instances, density 0.3)."""
    Path(root).mkdir(parents=True, exist_ok=True)
    paths = []
    for size in sizes:
        for n in TESTSET_AGENTS[size]:
            path = testset_path(size, n, root)
            save_instances(path, *generate_instances(size, n, TESTSET_SIZE, TESTSET_DENSITY,
                                                     TESTSET_SEED))
            paths.append(path)
    return paths


# MovingAI's benchmark files (movingai.com/benchmarks): x the column, y the row from the top left
MOVINGAI_FREE, MOVINGAI_BLOCKED, MAX_TEXT_BYTES = ".GS", "@OTW", 2 ** 24


def _text(path, what: str) -> list:
    """The lines of a small ASCII text file, else one ValueError naming it."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{what} {path}: {file_kind(path) if path.exists() else 'no such file'}")
    if path.stat().st_size > MAX_TEXT_BYTES:
        raise ValueError(f"{what} {path}: over {MAX_TEXT_BYTES >> 20} MiB, not a benchmark file")
    try:
        return path.read_text(encoding="ascii").splitlines()
    except UnicodeDecodeError:
        raise ValueError(f"{what} {path}: not an ASCII text file") from None


def read_movingai_map(path) -> np.ndarray:
    """(H, W) uint8, 1 = obstacle, from a MovingAI .map file."""
    lines = _text(path, "map")
    at = next((k for k, line in enumerate(lines) if line.strip().lower() == "map"), None)
    if at is None:
        raise ValueError(f"map {path}: no 'map' line (the header is type, height, width, map)")
    head = {k.lower(): v for k, v in ((line.split(None, 1) + [""])[:2] for line in lines[:at]
                                      if line.strip())}
    H, W = (int(head[k]) if head.get(k, "").isdigit() else 0 for k in ("height", "width"))
    if not (0 < H <= MAX_MAP_SIDE and 0 < W <= MAX_MAP_SIDE):
        raise ValueError(f"map {path}: its header needs 'height H' and 'width W' from 1 to "
                         f"{MAX_MAP_SIDE}, got {head}")
    rows = "\n".join(r.rstrip() for r in lines[at + 1:]).rstrip("\n").split("\n")
    if len(rows) != H:
        raise ValueError(f"map {path}: height {H} in its header, {len(rows)} rows drawn")
    for y, row in enumerate(rows):
        bad = set(row) - set(MOVINGAI_FREE + MOVINGAI_BLOCKED)
        if len(row) != W or bad:
            raise ValueError(f"map {path}: row y={y} (line {at + 2 + y}) " + (
                f"has {len(row)} cells, its header says width {W}" if len(row) != W else
                f"has {sorted(bad)}; cells are {MOVINGAI_FREE} free or {MOVINGAI_BLOCKED} blocked"))
    return np.isin(np.array([list(r) for r in rows]), list(MOVINGAI_BLOCKED)).astype(np.uint8)


def read_movingai_scen(path) -> np.ndarray:
    """(k, 6) int: width, height, start x, start y, goal x, goal y of each entry of a .scen
    file (its bucket, map name and optimal length are not needed)."""
    lines = [line.strip() for line in _text(path, "scenario") if line.strip()]
    version = bool(lines) and lines[0].split()[0].lower() == "version"     # a first line
    entries, lines = [], lines[version:]
    for at, line in enumerate(lines):
        fields = line.split("\t") if "\t" in line else line.split()
        if len(fields) != 9 or not all(f.lstrip("-").isdigit() for f in fields[2:8]):
            raise ValueError(f"scenario {path}: entry {at + 1} is not 'bucket map width height "
                             f"start_x start_y goal_x goal_y optimal': {line[:80]!r}")
        entries.append([int(f) for f in fields[2:8]])
    if not entries:
        raise ValueError(f"scenario {path}: no entries")
    return np.array(entries, dtype=np.int64)


def load_movingai(map_file, scen_file, agents: int) -> tuple:
    """(obstacles (H, W), starts (agents, 2), goals (agents, 2)) from a MovingAI map and the
    first `agents` entries of a scenario, cells as (row, col) = (y, x)."""
    grid, scen = read_movingai_map(map_file), read_movingai_scen(scen_file)
    agents = _as_int(agents, "agents", 1)
    if len(scen) < agents:
        raise ValueError(f"scenario {scen_file}: {len(scen)} entries, fewer than the {agents} "
                         "agents asked for")
    (H, W), scen = grid.shape, scen[:agents]
    for k, (w, h, *cells) in enumerate(scen):
        where = f"scenario {scen_file}: entry {k + 1}"
        if (w, h) != (W, H):
            raise ValueError(f"{where} is for a {w}x{h} map; {map_file} is {W}x{H} (W x H)")
        for name, (x, y) in (("start", cells[:2]), ("goal", cells[2:])):
            if not (0 <= x < W and 0 <= y < H):
                raise ValueError(f"{where}: its {name} (x={x}, y={y}) is outside the {W}x{H} map")
            if grid[y, x]:
                raise ValueError(f"{where}: its {name} (x={x}, y={y}) is on an obstacle")
    for name, xy in (("start", scen[:, 2:4]), ("goal", scen[:, 4:6])):
        seen = {}
        for k, (x, y) in enumerate(xy.tolist()):
            if seen.setdefault((x, y), k) != k:
                raise ValueError(f"scenario {scen_file}: entries {seen[x, y] + 1} and {k + 1} "
                                 f"share the {name} (x={x}, y={y})")
    return grid, scen[:, [3, 2]].astype(np.int16), scen[:, [5, 4]].astype(np.int16)


def write_movingai(map_file, scen_file, obstacles, starts, goals, write_map: bool = True):
    """MAP_FILE (unless `write_map` is False) and SCEN_FILE, one entry an agent (its optimal
    length the 4-connected shortest path, bucket = length // 4), as MovingAI readers load."""
    grid = as_obstacles(obstacles)
    H, W = grid.shape
    lengths = _distance_maps(grid, np.asarray(goals))[np.arange(len(goals)), *np.asarray(starts).T]
    rows = ["".join("@" if c else "." for c in row) for row in grid]
    scen = ["version 1"] + [f"{d // 4}\t{Path(map_file).name}\t{W}\t{H}\t{s[1]}\t{s[0]}\t{g[1]}"
                            f"\t{g[0]}\t{d}" for s, g, d in zip(starts, goals, lengths)]
    files = {scen_file: scen}
    if write_map:
        files[map_file] = [f"type octile\nheight {H}\nwidth {W}\nmap", *rows]
    for path, lines in files.items():
        _replace(path, lambda f: f.write(("\n".join(lines) + "\n").encode()))


def write_movingai_testsets(out, sizes=(40,), limit: int | None = None) -> list:
    """The shipped test sets as OUT/40x40_4agents/000.map, 000.scen, ...: one pair an instance."""
    paths = []
    for size in sizes:
        for n in TESTSET_AGENTS[size]:
            folder = Path(out) / testset_path(size, n).stem
            folder.mkdir(parents=True, exist_ok=True)
            maps, starts, goals = load_instances(testset_path(size, n))
            for k in range(len(maps) if limit is None else min(limit, len(maps))):
                paths += [folder / f"{k:03d}.map", folder / f"{k:03d}.scen"]
                write_movingai(*paths[-2:], maps[k], starts[k], goals[k])
    return paths


def parse_map(text: str):
    """A map drawn as text: '#' obstacle, '.' free, digits 0-9 the agents'
    starts, letters a-j their goals (a = agent 0's). Returns (obstacles,
    starts, goals); a goal not drawn is None."""
    rows = [line.strip() for line in text.strip().splitlines()]
    if not rows:
        raise ValueError("the drawn map is empty")
    if len({len(r) for r in rows}) != 1:
        raise ValueError("every row of a drawn map must have the same length")
    grid = np.array([[ch == "#" for ch in row] for row in rows])
    starts, goals = {}, {}
    for r, row in enumerate(rows):
        for c, ch in enumerate(row):
            if "0" <= ch <= "9":
                drawn, agent = starts, int(ch)
            elif "a" <= ch <= "j":
                drawn, agent = goals, ord(ch) - ord("a")
            elif ch in ".#":
                continue
            else:
                raise ValueError(f"unknown map character {ch!r} at row {r}, column {c}")
            if agent in drawn:
                raise ValueError(f"{ch!r} is drawn twice: at row {drawn[agent][0]}, column "
                                 f"{drawn[agent][1]} and at row {r}, column {c}")
            drawn[agent] = (r, c)
    if sorted(starts) != list(range(len(starts))):
        raise ValueError(f"agents must be numbered 0..n-1, got {sorted(starts)}")
    orphans = sorted(set(goals) - set(starts))
    if orphans:
        raise ValueError(f"goal letter {chr(ord('a') + orphans[0])!r} has no start: "
                         f"agent {orphans[0]} is not drawn")
    return grid, np.array([starts[i] for i in range(len(starts))]), \
        [goals.get(i) for i in range(len(starts))]


# --------------------------------------------------------------------------
# Pictures.

def agent_colours(n: int) -> np.ndarray:
    """(n, 4) RGBA: the colour `render` gives each agent."""
    import matplotlib.pyplot as plt
    if n <= 10:
        return plt.get_cmap("tab10")(np.arange(n))
    return plt.get_cmap("hsv")(np.linspace(0, 1, n, endpoint=False))


def render(env: GridEnv, ax=None, *, show_goals: bool = True, title: str | None = None):
    """Draw a state: obstacles black, agents as numbered discs, each goal a
    square of its agent's colour. Returns the matplotlib Axes."""
    import matplotlib.pyplot as plt

    if ax is None:
        H, W = env.obstacles.shape
        _, ax = plt.subplots(figsize=(min(8, 0.45 * W + 1), min(8, 0.45 * H + 1)))
    H, W = env.obstacles.shape
    ax.imshow(env.obstacles, cmap="Greys", vmin=0, vmax=1.4, interpolation="nearest")
    colours = agent_colours(env.num_agents)
    big = max(H, W)
    font = max(4, min(10, 220 / big))
    for i, ((r, c), (gr, gc)) in enumerate(zip(env.positions, env.goals)):
        if show_goals:
            ax.add_patch(plt.Rectangle((gc - 0.4, gr - 0.4), 0.8, 0.8, fill=False,
                                       ec=colours[i], lw=2))
        ax.add_patch(plt.Circle((c, r), 0.38, color=colours[i]))
        if big <= 40:
            ax.text(c, r, str(i), ha="center", va="center", fontsize=font, color="white")
    ax.set_xticks(np.arange(-0.5, W, 1), minor=True)
    ax.set_yticks(np.arange(-0.5, H, 1), minor=True)
    ax.grid(which="minor", color="lightgrey", lw=0.3 if big > 20 else 0.8)
    ax.tick_params(which="both", length=0, labelbottom=False, labelleft=False)
    ax.set_title(title if title is not None else f"t = {env.t}")
    return ax


def build_parser() -> argparse.ArgumentParser:
    """env.py's command line (the parser walk of tests/test_bad_inputs.py reads it)."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    ts = sub.add_parser("testsets", help="regenerate the shipped test sets from their seeds")
    ts.add_argument("--out", default=str(TESTSET_DIR), help="folder for the npz files")
    pic = sub.add_parser("picture", help="render instance 0 of a shipped test set to a PNG")
    pic.add_argument("--size", type=int, default=40, choices=sorted(TESTSET_AGENTS))
    pic.add_argument("--agents", type=int, default=16, choices=sorted(set(sum(
        TESTSET_AGENTS.values(), ()))))
    pic.add_argument("--out", default="docs/state.png")
    mai = sub.add_parser("movingai", help="write the shipped test sets as MovingAI .map/.scen")
    mai.add_argument("--out", required=True, help="their folder (a .map and .scen an instance)")
    mai.add_argument("--sizes", nargs="+", type=int, default=[40], choices=sorted(TESTSET_AGENTS))
    for p in (parser, ts, pic, mai):              # a refusal is one line, as everywhere
        p.error = lambda message, p=p: p.exit(2, f"{p.prog}: error: {message}\n")
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    out, picture = Path(args.out), args.command == "picture"
    wrong = out.is_dir() or out.suffix != ".png" if picture else out.exists() and not out.is_dir()
    if not args.out.strip() or wrong or any(p.is_file() for p in out.parents):
        parser.error(f"--out {args.out!r}: not a " + (".png file" if picture else "folder"))
    if picture and args.out == "docs/state.png" and (args.size, args.agents) != (40, 16):
        parser.error("docs/state.png is design.md's picture (40x40, 16 agents): give --out")
    try:
        if args.command == "testsets":
            for path in make_testsets(args.out):
                print(path)
        elif args.command == "movingai":
            paths = write_movingai_testsets(args.out, args.sizes)
            print(f"{len(paths) // 2} instances as .map + .scen under {args.out}")
        else:
            import matplotlib
            matplotlib.use("Agg")
            if args.agents not in TESTSET_AGENTS[args.size]:
                raise ValueError(f"no shipped set {args.size}x{args.size}, {args.agents} agents")
            maps, starts, goals = load_instances(testset_path(args.size, args.agents))
            ax = render(GridEnv(maps[0], starts[0], goals[0]),
                        title=f"{args.size}x{args.size}, {args.agents} agents (test instance 0)")
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            _replace(args.out, lambda f: ax.figure.savefig(f, format="png", dpi=90,
                                                           bbox_inches="tight"))
            print(args.out)
    except KeyboardInterrupt:
        sys.exit("interrupted")
    except BrokenPipeError:                  # | head: the reader has gone; end quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        sys.exit(1)
    except (ValueError, OSError) as err:
        sys.exit(f"error: {err}")


if __name__ == "__main__":
    main()
