"""Evaluate a policy on instance files: success rate, average steps, lower bound.

    python evaluate.py                                              # shipped policy, 40x40 sets
    python evaluate.py --limit 20                                   # the first 20 of each set
    python evaluate.py --policy greedy                              # the no-learning baseline
    python evaluate.py --checkpoint PATH --sizes 40 80 --json out.json
    python evaluate.py --checkpoint PATH --instances my_set.npz --max-steps 300
    python evaluate.py --random 40 1 --random 20 2                  # fresh instances

Protocol (paper §V, DHC's test script): every instance runs until all agents
stand on their goals at once or the step limit (256 on 40x40, 386 on 80x80);
success rate = share of instances solved; average steps = mean episode length
over all instances, a failed one counting the limit; lower bound = mean over
instances of the longest individual shortest path; arrived = mean share of
agents on their goal at the end. All instances of a file run together, one
batched forward per step; a row is printed as each file finishes.

Also here, because they run this protocol or read what it measured: the
validation sets train.py scores its policy on (`Validation`) and the run log
(`Log` writes log.csv while training; `read_log`, `plot_log` read it).
"""
import argparse
import dataclasses
import json
import math
import re
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

import env
import planners
from model import LIMITS, PRECISIONS, Network, comm_neighbours, load_policy
from run_folder import (OneLineParser, check_output, one_line, quiet_broken_pipe, read_json,
                        read_log, replace_atomic, validation_agents, validation_label,
                        write_text_atomic)

ROOT = Path(__file__).resolve().parent
DEFAULT_CHECKPOINT = ROOT / "checkpoints" / "cpu_max.pt"


def make_envs(maps, starts, goals, max_steps: int, conflict: str = "paper",
              where: str = "instances") -> list:
    """One GridEnv per instance; a bad one is named: `where: instance k: ...`."""
    envs = []
    for k, (m, s, g) in enumerate(zip(maps, starts, goals)):
        try:
            envs.append(env.GridEnv(m, s, g, max_steps=max_steps, conflict=conflict))
        except ValueError as err:
            raise ValueError(f"{where}: instance {k}: {err}") from None
    return envs


def run_instances(maps, starts, goals, policy, max_steps: int, conflict: str = "paper",
                  progress: bool = False, desc: str = "") -> "Rollout":
    """Run every instance to success or `max_steps`. `policy` is a Network,
    "greedy" or "pibt" (the centralised planner)."""
    return run_envs(make_envs(maps, starts, goals, max_steps, conflict), policy, progress, desc)


@dataclasses.dataclass
class Rollout:
    """What run_envs measured, one entry per environment (B of them)."""

    steps: np.ndarray           # (B,) episode length; max_steps where it failed
    solved: np.ndarray          # (B,) bool: every agent on its goal at once
    team_return: np.ndarray     # (B,) raw Table I rewards summed over agents and steps
    arrived: np.ndarray         # (B,) share of agents on their goal at the end (POGEMA's ISR)
    soc: np.ndarray = None      # (B,) sum of costs: each agent's last arrival on its goal, the
                                # episode's length where it ends off it (POGEMA's SoC)
    positions: list = None      # record=True: (B, n, 2) before the first step and after each
    actions: list = None        # record=True: (B, n) each step's actions, -1 where ended


@torch.no_grad()
def run_envs(envs: list, policy, progress: bool = False, desc: str = "", *,
             record: bool = False, epsilon: float = 0.0, escape: int = 0,
             random_ties: bool = False, seed: int = 0) -> Rollout:
    """run_instances on environments already built (all with the same agent
    count and step limit); they are stepped to their end. `record`: keep
    every step's positions and actions. The test protocol is the default
    (argmax, no noise); the others, each seeded by `seed`:
    `epsilon` > 0, a diagnostic: each agent's action is replaced by a
    uniformly random one with this probability;
    `escape` = K > 0, the stall escape: an agent off its goal whose position
    has not changed for K steps acts uniformly at random until it moves (its
    own history only, nothing centralised);
    `random_ties`: greedy and PIBT break ties between equal moves at random."""
    max_steps = envs[0].max_steps
    B, n = len(envs), envs[0].num_agents
    obs = np.stack([e.observe() for e in envs])                    # (B, n, 6, V, V)
    active = np.ones(B, bool)
    steps = np.full(B, max_steps)
    solved = np.zeros(B, bool)
    team_return = np.zeros(B)
    net = None if isinstance(policy, str) else policy
    # one stream per episode and protocol, from the seed and the instance's place in `envs`:
    # an instance's draws never depend on which of its neighbours are still running
    noise_rngs = [np.random.default_rng([seed, 0, k]) for k in range(B)]
    escape_rngs = [np.random.default_rng([seed, 1, k]) for k in range(B)]
    ties_rng = np.random.default_rng([seed, 2])
    still = np.zeros((B, n), int)                     # steps each agent has not moved
    arrival = np.where([(e.positions == e.goals).all(1) for e in envs], 0, -1)  # (B, n); -1 off
    pibt = None
    if policy == "pibt":
        pibt = [planners.PIBT(e, np.random.default_rng([seed, 3, k]) if random_ties else None)
                for k, e in enumerate(envs)]
    if net is not None:
        hidden = net.initial_hidden(B * n).view(B, n, -1)
    positions = [np.stack([e.positions for e in envs])] if record else None
    taken = [] if record else None
    for _ in tqdm(range(max_steps), disable=not progress, desc=desc, leave=False):
        live = np.flatnonzero(active)
        flat_obs = obs[live].reshape(-1, *obs.shape[2:])           # (b*n, 6, V, V), b live
        if pibt is not None:
            actions = np.stack([pibt[k]() for k in live])
        elif net is None:
            actions = planners.greedy_actions(flat_obs, ties_rng if random_ties else None
                                              ).reshape(len(live), n)
        else:
            actions, h = network_step(net, np.stack([envs[k].positions for k in live]),
                                      flat_obs, hidden[live].reshape(len(live) * n, -1))
            hidden[live] = h.view(len(live), n, -1)
            actions = actions.reshape(len(live), n)
        if epsilon > 0:
            noise = np.stack([noise_rngs[k].random(n) for k in live]) < epsilon
            moves = np.stack([noise_rngs[k].integers(len(env.ACTIONS), size=n) for k in live])
            actions = np.where(noise, moves, actions)
        if escape > 0:
            stalled = still[live] >= escape
            moves = np.stack([escape_rngs[k].integers(len(env.ACTIONS), size=n) for k in live])
            actions = np.where(stalled, moves, actions)
        if record:
            taken.append(np.full((B, n), -1))
            taken[-1][live] = actions
        for k, a in zip(live, actions):
            before = envs[k].positions
            obs[k], reward, terminated, truncated, _ = envs[k].step(a)
            if escape > 0:
                after = envs[k].positions
                stays = (after == before).all(1) & (after != envs[k].goals).any(1)
                still[k] = np.where(stays, still[k] + 1, 0)
            team_return[k] += reward.sum()
            on = (envs[k].positions == envs[k].goals).all(1)
            arrival[k] = np.where(on, np.where(arrival[k] < 0, envs[k].t, arrival[k]), -1)
            if terminated:
                steps[k], solved[k], active[k] = envs[k].t, True, False
            elif truncated:
                active[k] = False
        if record:
            positions.append(np.stack([e.positions for e in envs]))
        if not active.any():
            break
    arrived = np.array([(e.positions == e.goals).all(1).mean() for e in envs])
    soc = np.where(arrival >= 0, arrival, steps[:, None]).sum(1)
    return Rollout(steps, solved, team_return, arrived, soc, positions, taken)


@torch.no_grad()
def network_step(net: Network, positions: np.ndarray, obs: np.ndarray, hidden: torch.Tensor):
    """One greedy step of the network for B environments with n agents each:
    positions (B, n, 2), obs (B*n, 6, V, V), hidden (B*n, D) -> (actions
    (B*n,), new hidden). Agents listen only inside their own environment."""
    B, n = positions.shape[:2]
    device = net.advantage.weight.device
    near = comm_neighbours(positions, net.config.comm_agents, net.config.obs_radius)
    near = np.where(near >= 0, near + (np.arange(B) * n)[:, None, None], -1)
    q, hidden = net.step(torch.from_numpy(obs).float().to(device), hidden,
                         torch.from_numpy(near.reshape(B * n, -1)).to(device))
    return q.argmax(1).cpu().numpy(), hidden


def lower_bound(envs: list) -> float:
    """Mean over instances of the longest individual shortest path."""
    return float(np.mean([e.shortest_paths.max() for e in envs]))


def relative(path) -> str:
    """`path` relative to the repository when it lies inside it (results/
    files name their inputs so on any machine), else as given."""
    try:
        return Path(path).resolve().relative_to(ROOT).as_posix()
    except (ValueError, OSError):
        return str(path)


def evaluate_file(path, policy, max_steps=None, conflict="paper", limit=None,
                  progress=False, instances=None, epsilon=0.0, escape=0, random_ties=False,
                  seed=0) -> dict:
    """One row of the results table; `instances` = (maps, starts, goals)
    instead of reading `path` (which then only names the row); the protocol
    options are run_envs'."""
    maps, starts, goals = (env.load_instances(path) if instances is None
                           else env._check_instances(*instances, str(path)))
    if limit is not None:
        if isinstance(limit, bool) or not isinstance(limit, (int, np.integer)) or limit < 1:
            raise ValueError(f"limit must be a number of instances >= 1, got {limit!r}")
        maps, starts, goals = maps[:limit], starts[:limit], goals[:limit]
    size = maps.shape[1]
    if max_steps is None:
        max_steps = env.step_limit(size)
    t0 = time.perf_counter()
    envs = make_envs(maps, starts, goals, max_steps, conflict, where=str(path))
    bound = lower_bound(envs)
    result = run_envs(envs, policy, progress, desc=Path(path).name, epsilon=epsilon,
                      escape=escape, random_ties=random_ties, seed=seed)
    H, W = maps.shape[1:]
    return dict(file=relative(path), size=size if H == W else f"{H}x{W}",
                agents=starts.shape[1], instances=len(maps),
                max_steps=max_steps, success=float(result.solved.mean()),
                average_steps=float(result.steps.mean()), lower_bound=bound,
                arrived=float(result.arrived.mean()),
                # POGEMA's names (docs/design.md §8): CSR = success, ISR = arrived, makespan =
                # average steps, the same quantities here; SoC the mean sum of costs
                CSR=float(result.solved.mean()), ISR=float(result.arrived.mean()),
                SoC=float(result.soc.mean()), makespan=float(result.steps.mean()),
                seconds=round(time.perf_counter() - t0, 1),
                **{k: v for k, v in dict(epsilon=epsilon, escape=escape,
                                         random_ties=random_ties).items() if v},
                **({"seed": seed} if epsilon or escape or random_ties else {}),
                steps=result.steps.tolist(), solved=result.solved.astype(int).tolist(),
                soc=result.soc.tolist())


# ============================================================== validation (train.py's curve)

class Validation:
    """The greedy policy (epsilon = 0, the evaluation's protocol) on fixed
    instances made like the test sets but from their own seed: the learning
    curve that chooses recipes. Test sets are never used for that."""

    def __init__(self, cfg):
        """`cfg`: a train.Config (its val_size, val_agents, val_instances, val_seed, val_steps), or
        with cfg.val_files, the instances of those files: one curve per file, named by it."""
        limit = lambda size: cfg.val_steps or env.step_limit(size)  # noqa: E731
        self.max_steps = limit(cfg.val_size)
        if cfg.val_files:
            try:
                files = env.instance_files(cfg.val_files)
            except (OSError, ValueError) as err:
                raise type(err)(f"--val-files {err}") from None
            self.sets = {name: (maps, starts, goals) for name, maps, starts, goals in files}
            bad = [name for name in self.sets
                   if name.isdigit() or not re.fullmatch(r"[A-Za-z0-9_.-]+", name)]
            if bad:
                raise ValueError(f"--val-files: {bad[0]!r} cannot name a log column: a file's "
                                 "name must be ASCII letters, digits, '_', '.' or '-', not all digits")
        else:
            self.sets = {n: env.generate_instances(cfg.val_size, n, cfg.val_instances,
                                                   env.TESTSET_DENSITY, cfg.val_seed)
                         for n in cfg.val_agents}
        where = (lambda key: f"--val-files {cfg.val_files}: {key}") if cfg.val_files else str
        self.envs = {key: make_envs(*instances, limit(instances[0].shape[1]),
                                    where=where(key))              # BFS maps once
                     for key, instances in self.sets.items()}

    def columns(self) -> list:
        return [f"val{n}_{k}" for n in self.sets for k in ("success", "steps")]

    def __call__(self, net: Network) -> dict:
        """Per agent count n: val<n>_success, val<n>_steps, and val<n>_return,
        the raw team return per agent (Table I rewards)."""
        row = {}
        for n, envs in self.envs.items():
            for e in envs:
                e.reset()
            result = run_envs(envs, net)
            row[f"val{n}_success"] = result.solved.mean()
            row[f"val{n}_steps"] = result.steps.mean()
            row[f"val{n}_return"] = result.team_return.mean() / envs[0].num_agents
        return row


def plot_log(path, out_png=None):
    """The run's curves from its log.csv: losses; the validation success
    (greedy policy, fixed instances) against updates and against wall time,
    with the exploring actors' success on their curriculum settings dashed.
    Returns the matplotlib Figure (shown inline in a notebook); saved when
    `out_png` is given. No pyplot, so the caller's backend is left alone."""
    from matplotlib.figure import Figure

    log = read_log(path)
    fig = Figure(figsize=(14, 4.4), layout="constrained")
    a, b, c = fig.subplots(1, 3)
    a.plot(log["update"], log["loss"], lw=1, label="total")
    if np.nansum(log.get("prior_loss", [0])) > 0:
        a.plot(log["update"], log["prior_loss"], lw=1, label="margin (prior)")
    a.set(xlabel="update", ylabel="loss", yscale="log", title="training loss")
    a.legend(fontsize=8)
    b.plot(log["update"], log["success"], "k--", lw=0.8, label="exploring actors, own settings")
    for n in validation_agents(log):
        success = log[f"val{n}_success"]
        has = np.isfinite(success)
        b.plot(log["update"][has], success[has], "o-", ms=3, label=validation_label(n))
        c.plot(log["wall_s"][has] / 60, success[has], "o-", ms=3, label=validation_label(n))
    b.set(xlabel="update", ylabel="success", ylim=(-0.02, 1.02),
          title="validation success (greedy policy)")
    c.set(xlabel="wall time (min)", ylabel="success", ylim=(-0.02, 1.02),
          title="validation success against time")
    fig.legend(*b.get_legend_handles_labels(), loc="outside lower center", ncol=6, fontsize=8)
    if out_png is not None:
        replace_atomic(out_png, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    return fig


def readable_dpi(fig, ax, shape, pixels: int = 14) -> int:
    """The dpi at which a map of `shape` drawn in `ax` (square cells) gets `pixels` a cell."""
    box = ax.get_position()                                            # figure fractions
    cell = min(box.width * fig.get_figwidth() / shape[1],
               box.height * fig.get_figheight() / shape[0])              # inches
    return max(80, math.ceil(pixels / cell))


def crop_box(shape, traces, goals, margin: int = 2, least: int = 12) -> tuple:
    """(r0, r1, c0, c1), inclusive: the rows and columns every trace's agents visit and their
    goals, `margin` cells wider and at least `least` cells a side, inside the map: what a
    readable animation of a large map draws."""
    cells = np.concatenate([np.concatenate([np.reshape(p, (-1, 2)) for p in t]) for t in traces]
                           + [np.reshape(goals, (-1, 2))])
    box = []
    for axis, size in enumerate(shape):
        lo, hi = int(cells[:, axis].min()) - margin, int(cells[:, axis].max()) + margin
        short = max(0, min(least, size) - (hi - lo + 1))
        lo, hi = lo - short // 2, hi + short - short // 2
        shift = max(0, -lo) - max(0, hi - (size - 1))
        box += [max(0, lo + shift), min(size - 1, hi + shift)]
    return tuple(box)


def animate(obstacles, starts, goals, policies: dict, out, max_steps: int,
            conflict: str = "paper", fps: int = 8, dpi: int | None = None,
            crop: bool = True) -> int:
    """A GIF (Pillow) of one instance under each policy side by side
    ({title: policy}), drawn by env.render; a panel whose episode ended holds
    its last frame. `crop`: only the rows and columns the agents use (`crop_box`), so
    that a 40x40 map's agents stay readable. `dpi`: by default at least 14 pixels a
    cell (80 dpi gave a 40x40 map 8). Returns the number of frames."""
    import types
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.figure import Figure

    runs = []
    for title, policy in policies.items():
        grid_env = make_envs([obstacles], [starts], [goals], max_steps, conflict)[0]
        result = run_envs([grid_env], policy, record=True)
        runs.append((title, grid_env, [p[0] for p in result.positions], bool(result.solved[0])))
    frames = max(len(trace) for _, _, trace, _ in runs)
    shape = np.shape(obstacles)
    r0, r1, c0, c1 = (crop_box(shape, [trace for _, _, trace, _ in runs], goals) if crop
                      else (0, shape[0] - 1, 0, shape[1] - 1))
    fig = Figure(figsize=(4.0 * len(runs), 4.3))
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.02, top=0.88, wspace=0.06)
    axes = fig.subplots(1, len(runs), squeeze=False)[0]

    def draw(t):
        for ax, (title, grid_env, trace, solved) in zip(axes, runs):
            ax.clear()
            last = min(t, len(trace) - 1)
            state = types.SimpleNamespace(obstacles=grid_env.obstacles, goals=grid_env.goals,
                                          positions=trace[last], num_agents=grid_env.num_agents)
            end = (" solved" if solved else " unsolved") if last == len(trace) - 1 else ""
            env.render(state, ax, title=f"{title}\nt = {last}{end}")
            ax.set_xlim(c0 - 0.5, c1 + 0.5)
            ax.set_ylim(r1 + 0.5, r0 - 0.5)
        return list(axes)

    dpi = readable_dpi(fig, axes[0], (r1 - r0 + 1, c1 - c0 + 1)) if dpi is None else dpi
    FuncAnimation(fig, draw, frames=frames).save(out, writer=PillowWriter(fps=fps), dpi=dpi)
    return frames


def _policy(name: str, precision: str = "auto"):
    """(policy, table title, short label) for "greedy", "pibt" or a checkpoint path."""
    if name == "greedy":
        return "greedy", "greedy shortest-path follower", "greedy"
    if name == "pibt":
        return "pibt", "PIBT, centralised one-step planner (the prior's expert)", "PIBT"
    net, cfg = load_policy(name, precision=precision)
    term, alpha, preset = cfg.get("term", "?"), cfg.get("alpha", "?"), cfg.get("preset", "?")
    alpha_text = f"{alpha:g}" if isinstance(alpha, (int, float)) else str(alpha)
    return (net, f"{relative(name)} (term={term}, alpha={alpha_text}, preset={preset})",
            f"{Path(name).name}: term {term}" + (f", alpha {alpha_text}" if term != "none"
                                                 else ""))


RANDOM_INSTANCES = env.TESTSET_SIZE


def job_instances(path, source, seed: int, limit: int | None = None) -> tuple:
    """(maps, starts, goals) of one job: the file at `path`; with `source` = ("random", size,
    agents), fresh instances made like the test sets from `seed` (only the first `limit`:
    instance k is seeded by k, so they are the same); with ("movingai", map, scens, agents),
    one instance per scenario file (env.load_movingai)."""
    if source is None:
        return env.load_instances(path)
    if source[0] == "movingai":
        _, map_file, scens, agents = source
        return tuple(np.stack(a) for a in zip(*(env.load_movingai(map_file, scen, agents)
                                                for scen in scens)))
    count = min(limit or RANDOM_INSTANCES, RANDOM_INSTANCES)
    return env.generate_instances(*source[1:], count, env.TESTSET_DENSITY, seed)


HEADER = (f"{'instances':<28}{'agents':>7}{'success %':>11}{'avg steps':>11}"
          f"{'lower bnd':>11}{'arrived %':>11}{'SoC':>10}{'time s':>8}\n"
          f"{'':<35}{'(CSR)':>11}{'(makespan)':>11}{'':>11}{'(ISR)':>11}")
"""the second line: POGEMA's name of each column that is the same quantity"""


def table_row(r: dict) -> str:
    return (f"{Path(r['file']).name[:27]:<28}{r['agents']:>7}{100 * r['success']:>11.1f}"
            f"{r['average_steps']:>11.2f}{r['lower_bound']:>11.2f}{100 * r['arrived']:>11.1f}"
            f"{r['SoC']:>10.1f}{r['seconds']:>8.1f}")


def print_table(rows, title):
    print(title)
    print(HEADER)
    for r in rows:
        print(table_row(r))


def at_least(low: int, limit: str):
    """An argparse type: an integer from `low` to model.LIMITS[limit], the one table of
    bounds, so a huge count is refused before any work."""
    high = LIMITS[limit]

    def integer(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < low:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {text!r}")
        if value > high:
            raise argparse.ArgumentTypeError(f"must be <= {high} on this machine, got {text!r}")
        return value
    integer.bounds = (low, high)
    return integer


def threads(text: str) -> int:
    """An argparse type: a torch thread count, 1 to 4x this machine's cores."""
    return at_least(1, "threads")(text)


def number(low: float = -math.inf, high: float = math.inf):
    """An argparse type: a finite number in [low, high]."""
    def real(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and low <= value <= high):
            bounds = " and ".join(t for t in (f">= {low:g}" if low > -math.inf else "",
                                              f"<= {high:g}" if high < math.inf else "") if t)
            wanted = f"a finite number {bounds}".strip()
            raise argparse.ArgumentTypeError(f"must be {wanted}, got {text!r}")
        return value
    real.bounds = (low, high)
    return real


def main(argv=None):
    try:
        _main(argv)
    except BrokenPipeError:                 # | head: the reader has gone
        quiet_broken_pipe()
    except KeyboardInterrupt:
        sys.exit("interrupted")


def build_parser() -> argparse.ArgumentParser:
    """evaluate.py's command line (its cross-flag checks are _main's)."""
    p = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT),
                   help="policy.pt or checkpoint.pt from train.py [%(default)s]")
    p.add_argument("--policy", choices=["network", "greedy", "pibt"], default="network",
                   help="instead of a checkpoint: greedy, the shortest-path follower; pibt, "
                        "the centralised PIBT planner (sees every agent, not a fair rival)")
    p.add_argument("--instances", nargs="+", help="npz instance files (default: shipped sets)")
    p.add_argument("--sizes", nargs="+", type=int, default=[40], choices=[40, 80],
                   help="which shipped sets when --instances is not given [40]")
    p.add_argument("--random", nargs=2, type=at_least(1, "max_agents"), action="append",
                   metavar=("SIZE", "AGENTS"),
                   help="instead, 200 fresh instances of this size and agent count at density "
                        "0.3 (seeded by --seed); may be repeated")
    p.add_argument("--map", help="instead, a MovingAI .map file (with --scen and --agents): one "
                                 "row per agent count, one instance per --scen file")
    p.add_argument("--scen", nargs="+", help="with --map: MovingAI .scen files of that map; "
                                             "an instance takes the first AGENTS entries of one")
    p.add_argument("--agents", nargs="+", type=at_least(1, "max_agents"),
                   help="with --map: the agent counts, e.g. 4 8 16")
    p.add_argument("--seed", type=at_least(0, "seed"), default=1,
                   help="seed of --random instances and of the protocol's random draws "
                        "(--epsilon, --escape, --random-ties) [1]")
    p.add_argument("--max-steps", type=at_least(1, "episode_steps"),
                   help="step limit (default 256 on 40x40, 386 on 80x80)")
    p.add_argument("--conflict", choices=env.CONFLICT_RULES, default="paper")
    p.add_argument("--limit", type=at_least(1, "instances"),
                   help="only the first N instances of each file")
    p.add_argument("--epsilon", type=number(0, 1), default=0.0,
                   help="a diagnostic, not the test protocol: each agent acts at random with this "
                        "probability (seeded by --seed) [0]")
    p.add_argument("--escape", type=at_least(0, "actor_escape"), default=0, metavar="K",
                   help="a separately labelled protocol, not the test protocol: an agent off its "
                        "goal that has not moved for K steps acts at random until it moves "
                        "(the stall escape; its own history only) [0: off]")
    p.add_argument("--random-ties", action="store_true",
                   help="greedy and pibt break ties between equal moves at random (seeded)")
    p.add_argument("--precision", choices=PRECISIONS, default="auto",
                   help="the encoder's arithmetic: auto (bf16 only where this CPU or GPU runs it "
                        "natively), float32 or bf16; a policy file does not choose it [auto]")
    p.add_argument("--threads", type=threads, default=1,
                   help="torch threads; 1 is fastest on a 2-core machine, busy or idle "
                        "(benchmarks/eval_threads.py) [1]")
    p.add_argument("--json", help="write the results here; a file already there is replaced only "
                                  "by results that hold all of it (wall times aside) or with "
                                  "--overwrite")
    p.add_argument("--overwrite", action="store_true",
                   help="let --json replace a file with other results")
    p.add_argument("--gif", help="instead of evaluating: animate instance --index of the first "
                                 "instance file under this policy and each --versus, side by side")
    p.add_argument("--versus", action="append", metavar="POLICY",
                   help="with --gif: another checkpoint, or greedy / pibt; may be repeated")
    p.add_argument("--index", type=at_least(0, "instances"), default=0,
                   help="with --gif: which instance [0]")
    return p


def _main(argv=None):
    p = build_parser()
    args = p.parse_args(argv)
    if args.versus and not args.gif:
        p.error("--versus goes with --gif")
    if args.gif and args.limit:
        p.error("--limit goes with an evaluation, not --gif (which draws instance --index)")
    for flag, given in (("--sizes", args.sizes), ("--instances", args.instances),
                        ("--random", [tuple(r) for r in args.random or []]),
                        ("--scen", args.scen), ("--agents", args.agents)):
        twice = sorted({str(g) for g in given or [] if (given or []).count(g) > 1})
        if twice:
            p.error(f"{flag}: {', '.join(twice)} given twice; it would be played twice")
        if any(isinstance(g, str) and not g.strip() for g in given or []):
            p.error(f"{flag}: an empty file name")
    if args.map is not None and not args.map.strip():
        p.error("--map: an empty file name")
    for size, agents in args.random or []:
        if size > env.MAX_MAP_SIDE or agents > env.MAX_AGENTS:
            p.error(f"--random {size} {agents}: at most {env.MAX_MAP_SIDE} for SIZE and "
                    f"{env.MAX_AGENTS} for AGENTS")
        if 2 * agents > size * size:
            p.error(f"--random {size} {agents}: {agents} agents need {2 * agents} cells for their "
                    f"starts and goals, a {size}x{size} map has {size * size}")
    movingai = [args.map, args.scen, args.agents]
    if any(a is not None for a in movingai) and not all(a is not None for a in movingai):
        p.error("--map, --scen and --agents go together")
    if args.map and (args.random or args.instances):
        p.error("--map is instead of --instances and --random")
    if args.scen and len(args.scen) > env.MAX_INSTANCES:
        p.error(f"--scen: at most {env.MAX_INSTANCES} scenario files, got {len(args.scen)}")
    if args.map:
        jobs = [(args.map, ("movingai", args.map, args.scen, n)) for n in args.agents]
    elif args.random:
        jobs = [(f"random_{s}x{s}_{n}agents_seed{args.seed}", ("random", s, n))
                for s, n in args.random]
    else:
        jobs = [(path, None) for path in args.instances or
                [env.testset_path(s, n) for s in args.sizes for n in env.TESTSET_AGENTS[s]]]
    inputs = [path for path, source in jobs if source is None] + (
        [args.map, *args.scen] if args.map else []) + (
        [args.checkpoint] if args.policy == "network" else []) + list(args.versus or [])
    try:                                    # outputs: never a folder, nor one of the inputs
        for name, arg in (("--json", args.json), ("--gif", args.gif)):
            if arg is not None:
                check_output(arg, inputs, name)
        if args.gif is not None and Path(args.gif).suffix.lower() != ".gif":
            raise ValueError(f"--gif {args.gif}: the file name must end in .gif")
    except ValueError as err:
        p.error(str(err))
    torch.set_num_threads(args.threads)
    try:
        policy, title, label = _policy(args.checkpoint if args.policy == "network"
                                       else args.policy, args.precision)
        versus = [_policy(name, args.precision) for name in args.versus or []]
    except (ValueError, OSError) as err:
        sys.exit(f"error: {err}")
    if args.gif:
        return gif(args, jobs[0], [(policy, label)] + [(v[0], v[2]) for v in versus])
    for size, agents in args.random or []:   # before 200 instances are built
        need = min(args.limit or RANDOM_INSTANCES, RANDOM_INSTANCES) * size * size * agents * 4
        if need > 2 ** 32:
            sys.exit(f"error: --random {size} {agents}: its distance maps would need about "
                     f"{need / 2 ** 30:.0f} GiB (at most 4 GiB; try --limit)")
    try:                                    # every file read and checked before any work
        loaded = [(path, job_instances(path, source, args.seed, args.limit))
                  for path, source in jobs]
        for path, instances in loaded:
            maps, starts = instances[0][:args.limit], instances[1][:args.limit]
            need = maps.size * starts.shape[1] * 4           # the int32 distance maps
            if need > 2 ** 32:
                raise ValueError(f"{path}: its distance maps would need about "
                                 f"{need / 2 ** 30:.0f} GiB (at most 4 GiB; try --limit)")
            make_envs(*(a[:args.limit] for a in instances), 1, where=str(path))
    except (ValueError, OSError) as err:
        sys.exit(f"error: {err}")
    variant = ", ".join(text for on, text in (
        (args.random_ties, "random ties"), (args.epsilon, f"epsilon {args.epsilon:g}"),
        (args.escape, f"stall escape after {args.escape} steps")) if on)
    not_protocol = args.epsilon or args.escape
    encoder = f", encoder {policy.precision}" if isinstance(policy, Network) else ""
    print(title + encoder + (f", {variant}" if variant else "")
          + (" (not the test protocol)" if not_protocol else ""))
    print(HEADER, flush=True)
    rows = []
    for path, instances in loaded:
        rows.append(evaluate_file(path, policy, args.max_steps, args.conflict, args.limit,
                                  progress=sys.stderr.isatty(), instances=instances,
                                  epsilon=args.epsilon, escape=args.escape,
                                  random_ties=args.random_ties, seed=args.seed))
        if args.map:
            rows[-1]["scen"] = [relative(scen) for scen in args.scen]
        print(table_row(rows[-1]), flush=True)
    if args.json is not None:
        try:
            record = dict(policy=title, protocol=variant or "argmax (the test protocol)",
                          **({"precision": policy.precision} if isinstance(policy, Network)
                             else {}), results=rows)
            if Path(args.json).is_file() and not args.overwrite \
                    and not _covers(record, read_json(args.json)):
                sys.exit(f"error: --json {args.json} is already there with other results: "
                         "nothing written (add --overwrite to replace it)")
            write_text_atomic(args.json, json.dumps(record, indent=1), inputs, "--json")
        except (ValueError, OSError) as err:
            sys.exit(f"error: {err}")


def _covers(new, old) -> bool:
    """Whether results `new` hold everything `old` holds (wall times aside): a rerun of the
    same command, perhaps with columns added since, replaces nothing it measured."""
    if isinstance(old, dict):
        return isinstance(new, dict) and all(
            k == "seconds" or k in new and _covers(new[k], v) for k, v in old.items())
    if isinstance(old, list):
        return isinstance(new, list) and len(new) == len(old) and all(map(_covers, new, old))
    return new == old


def gif(args, job, policies: list):
    """--gif: one instance of the first job under every policy."""
    path, random = job
    try:
        maps, starts, goals = job_instances(path, random, args.seed)
    except (ValueError, OSError) as err:
        sys.exit(f"error: {err}")
    if args.index >= len(maps):
        sys.exit(f"error: --index {args.index}: {path} holds {len(maps)} instances")
    max_steps = args.max_steps or env.step_limit(maps.shape[1])
    titles = {}
    for policy, label in policies:
        titles[label if label not in titles else f"{label} #{len(titles) + 1}"] = policy
    frames = []
    try:
        make_envs(maps[args.index:args.index + 1], starts[args.index:args.index + 1],
                  goals[args.index:args.index + 1], max_steps, where=str(path))
        replace_atomic(args.gif, lambda tmp: frames.append(animate(
            maps[args.index], starts[args.index], goals[args.index], titles, tmp, max_steps,
            args.conflict)), what="--gif")
    except (ValueError, OSError) as err:
        sys.exit(f"error: {one_line(err)}")
    frames = frames[0]
    print(f"{args.gif}: {Path(path).name} instance {args.index}, {frames} frames")


if __name__ == "__main__":
    main()
