"""Evaluate a policy on instance files: success rate, average steps, lower bound.

    python evaluate.py --checkpoint checkpoints/cpu_max.pt          # shipped 40x40 sets
    python evaluate.py --policy greedy                              # the no-learning baseline
    python evaluate.py --checkpoint PATH --sizes 40 80 --json out.json
    python evaluate.py --checkpoint PATH --instances my_set.npz --max-steps 300
    python evaluate.py --random 40 1 --random 20 2                  # fresh instances

Protocol (paper §V, DHC's test script): every instance runs until all agents
stand on their goals at once or the step limit (256 on 40x40, 386 on 80x80);
success rate = share of instances solved; average steps = mean episode length
over all instances, a failed one counting the limit; lower bound = mean over
instances of the longest individual shortest path. All instances of a file
run together, one batched forward per step.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

import env as E
from model import Network, comm_neighbours

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "cpu_max.pt"


def greedy_actions(obs: np.ndarray) -> np.ndarray:
    """The greedy shortest-path follower (design.md §5): the first move, in
    action order, that shortens the agent's way (its heuristic channel is set
    at the agent's own cell); stay if none does. No learning."""
    return first_bit(greedy_mask(obs))


def first_bit(bits: np.ndarray) -> np.ndarray:
    """(N,) the lowest action whose bit is set in each uint8 bit set."""
    return np.argmax((bits[:, None] >> np.arange(5)) & 1, axis=1)


def greedy_mask(obs: np.ndarray) -> np.ndarray:
    """(N,) uint8 bit set of the moves the greedy follower counts as right:
    bit a set for every action a that shortens the agent's way, bit 0
    (stay) where none does (on its goal)."""
    r = obs.shape[-1] // 2
    shortens = obs[:, 2:6, r, r].astype(np.uint8)                  # (N, 4)
    bits = (shortens << np.arange(1, 5, dtype=np.uint8)).sum(1).astype(np.uint8)
    return np.where(bits == 0, 1, bits).astype(np.uint8)


class PIBT:
    """Priority Inheritance with Backtracking (Okumura et al., AIJ 2022), one
    joint step at a time: a centralised planner that sees every agent. Agents
    plan in priority order; each takes its nearest-to-goal free neighbour
    cell (ties: action order), and an agent standing there must move away
    first (inheritance) or the cell is given up (backtracking). Priority
    grows by 1 each step an agent is off its goal and drops to its fraction
    on it (pypibt's rule). Its joint moves never collide under either
    conflict rule. Call it once per environment step: it keeps the
    priorities of the episode."""

    def __init__(self, env: E.GridEnv):
        self.env = env
        H, W = env.obstacles.shape
        self.W, n = W, env.num_agents
        d = env.dist.reshape(n, -1).astype(np.float64)
        d[:, env.obstacles.ravel()] = np.inf
        self.dist = d                                                # (n, H*W), inf on walls
        self.priority = env.shortest_paths / (H * W)
        self.t = env.t

    def __call__(self) -> np.ndarray:
        env, W = self.env, self.W
        pos = env.positions
        if env.t != self.t:
            on_goal = (pos == env.goals).all(1)
            self.priority = np.where(on_goal, self.priority % 1, self.priority + 1)
            self.t = env.t
        n = len(pos)
        H = env.obstacles.shape[0]
        target = pos[:, None] + E.DELTAS                               # (n, 5, 2)
        inside = ((target >= 0) & (target < (H, W))).all(-1)
        cell = np.where(inside, target[..., 0] * W + target[..., 1], 0)
        cost = np.where(inside, np.take_along_axis(self.dist, cell, 1), np.inf)
        order = np.argsort(cost, axis=1, kind="stable")
        here = (pos[:, 0] * W + pos[:, 1]).tolist()
        options = [[c for c, k in zip(cell[i, order[i]].tolist(), cost[i, order[i]])
                    if k < np.inf] for i in range(n)]
        now = {c: i for i, c in enumerate(here)}
        taken, to = {}, [-1] * n

        def plan(i: int) -> bool:
            for c in options[i]:
                if c in taken:
                    continue
                j = now.get(c, -1)
                if j >= 0 and to[j] == here[i]:               # j already moves into i's cell
                    continue
                to[i], taken[c] = c, i
                if j >= 0 and j != i and to[j] < 0 and not plan(j):
                    continue
                return True
            to[i], taken[here[i]] = here[i], i
            return False

        for i in np.argsort(-self.priority, kind="stable").tolist():
            if to[i] < 0:
                plan(i)
        step = np.array(to) - np.array(here)
        return np.select([step == -W, step == W, step == -1, step == 1], [1, 2, 3, 4], 0)


def make_envs(maps, starts, goals, max_steps: int, conflict: str = "paper",
              where: str = "instances") -> list:
    """One GridEnv per instance; a bad one is named: `where: instance k: ...`."""
    envs = []
    for k, (m, s, g) in enumerate(zip(maps, starts, goals)):
        try:
            envs.append(E.GridEnv(m, s, g, max_steps=max_steps, conflict=conflict))
        except ValueError as err:
            raise ValueError(f"{where}: instance {k}: {err}") from None
    return envs


def run_instances(maps, starts, goals, policy, max_steps: int, conflict: str = "paper",
                  progress: bool = False, desc: str = "") -> tuple:
    """Run every instance to success or `max_steps`; returns the episode
    lengths (max_steps where it failed) and a bool array of successes.
    `policy` is a Network, "greedy" or "pibt" (the centralised planner)."""
    return run_envs(make_envs(maps, starts, goals, max_steps, conflict), policy, progress, desc)


@torch.no_grad()
def run_envs(envs: list, policy, progress: bool = False, desc: str = "", *,
             returns: bool = False, trace: list | None = None,
             action_trace: list | None = None, epsilon: float = 0.0, seed: int = 0) -> tuple:
    """run_instances on environments already built (all with the same agent
    count and step limit); they are stepped to their end. `returns`: also the
    team's raw return per instance (Table I rewards summed over agents and
    steps). `trace`: a list that receives the (K, n, 2) positions before the
    first step and after every step; `action_trace`: one that receives the (K, n)
    actions of every step, -1 in environments already ended. `epsilon` > 0 (a
    diagnostic, not the test protocol): each agent's action is replaced by a
    uniformly random one with this probability, drawn from `seed`."""
    max_steps = envs[0].max_steps
    K, n = len(envs), envs[0].num_agents
    obs = np.stack([e.observe() for e in envs])                    # (K, n, 6, V, V)
    active = np.ones(K, bool)
    steps = np.full(K, max_steps)
    solved = np.zeros(K, bool)
    team_return = np.zeros(K)
    net = None if isinstance(policy, str) else policy
    rng = np.random.default_rng(seed)
    planners = [PIBT(e) for e in envs] if policy == "pibt" else None
    if net is not None:
        hidden = net.initial_hidden(K * n).view(K, n, -1)
    if trace is not None:
        trace.append(np.stack([e.positions for e in envs]))
    for t in tqdm(range(max_steps), disable=not progress, desc=desc, leave=False):
        live = np.flatnonzero(active)
        flat_obs = obs[live].reshape(-1, *obs.shape[2:])           # (k*n, 6, V, V)
        if planners is not None:
            actions = [planners[k]() for k in live]
        elif net is None:
            actions = greedy_actions(flat_obs).reshape(len(live), n)
        else:
            actions, h = network_step(net, np.stack([envs[k].positions for k in live]),
                                      flat_obs, hidden[live].reshape(len(live) * n, -1))
            hidden[live] = h.view(len(live), n, -1)
            actions = actions.reshape(len(live), n)
        if epsilon > 0:
            actions = np.asarray(actions)
            noise = rng.random(actions.shape) < epsilon
            actions = np.where(noise, rng.integers(len(E.ACTIONS), size=actions.shape), actions)
        if action_trace is not None:
            taken = np.full((K, n), -1)
            taken[live] = actions
            action_trace.append(taken)
        for k, a in zip(live, actions):
            obs[k], reward, terminated, truncated, _ = envs[k].step(a)
            team_return[k] += reward.sum()
            if terminated:
                steps[k], solved[k], active[k] = envs[k].t, True, False
            elif truncated:
                active[k] = False
        if trace is not None:
            trace.append(np.stack([e.positions for e in envs]))
        if not active.any():
            break
    return (steps, solved, team_return) if returns else (steps, solved)


@torch.no_grad()
def network_step(net: Network, positions: np.ndarray, obs: np.ndarray, hidden: torch.Tensor):
    """One greedy step of the network for k environments with n agents each:
    positions (k, n, 2), obs (k*n, 6, V, V), hidden (k*n, H) -> (actions
    (k*n,), new hidden). Agents listen only inside their own environment."""
    k, n = positions.shape[:2]
    device = net.advantage.weight.device
    near = comm_neighbours(positions, net.config.comm_agents, net.config.obs_radius)
    near = np.where(near >= 0, near + (np.arange(k) * n)[:, None, None], -1)
    q, hidden = net.step(torch.from_numpy(obs).float().to(device), hidden,
                         torch.from_numpy(near.reshape(k * n, -1)).to(device))
    return q.argmax(1).cpu().numpy(), hidden


def lower_bound(envs: list) -> float:
    """Mean over instances of the longest individual shortest path."""
    return float(np.mean([e.shortest_paths.max() for e in envs]))


def evaluate_file(path, policy, max_steps=None, conflict="paper", limit=None,
                  progress=False, instances=None, epsilon=0.0) -> dict:
    """One row of the results table; `instances` = (maps, starts, goals)
    instead of reading `path` (which then only names the row). `arrived`: the
    mean over instances of the share of agents on their goal at the end."""
    maps, starts, goals = (E.load_instances(path) if instances is None
                           else E._check_instances(*instances, str(path)))
    if limit is not None:
        if isinstance(limit, bool) or not isinstance(limit, (int, np.integer)) or limit < 1:
            raise ValueError(f"limit must be a number of instances >= 1, got {limit!r}")
        maps, starts, goals = maps[:limit], starts[:limit], goals[:limit]
    size = maps.shape[1]
    if max_steps is None:
        max_steps = E.step_limit(size)
    t0 = time.perf_counter()
    envs = make_envs(maps, starts, goals, max_steps, conflict, where=str(path))
    bound = lower_bound(envs)
    steps, solved = run_envs(envs, policy, progress, desc=Path(path).name, epsilon=epsilon)
    arrived = np.array([(e.positions == e.goals).all(1).mean() for e in envs])
    return dict(file=str(path), size=size, agents=starts.shape[1], instances=len(maps),
                max_steps=max_steps, success=float(solved.mean()),
                average_steps=float(steps.mean()), lower_bound=bound,
                arrived=float(arrived.mean()),
                seconds=round(time.perf_counter() - t0, 1),
                **({"epsilon": epsilon} if epsilon else {}),
                steps=steps.tolist(), solved=solved.astype(int).tolist())


def animate(obstacles, starts, goals, policies: dict, out, max_steps: int,
            conflict: str = "paper", fps: int = 8, dpi: int = 80) -> int:
    """A GIF (Pillow) of one instance under each policy side by side
    ({title: policy}), drawn by env.render; a panel whose episode ended holds
    its last frame. Returns the number of frames."""
    import types
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.figure import Figure

    runs = []
    for title, policy in policies.items():
        trace = []
        env = make_envs([obstacles], [starts], [goals], max_steps, conflict)[0]
        _, solved = run_envs([env], policy, trace=trace)
        runs.append((title, env, [p[0] for p in trace], bool(solved[0])))
    frames = max(len(trace) for _, _, trace, _ in runs)
    fig = Figure(figsize=(4.0 * len(runs), 4.3))
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.02, top=0.88, wspace=0.06)
    axes = fig.subplots(1, len(runs), squeeze=False)[0]

    def draw(t):
        for ax, (title, env, trace, solved) in zip(axes, runs):
            ax.clear()
            last = min(t, len(trace) - 1)
            state = types.SimpleNamespace(obstacles=env.obstacles, goals=env.goals,
                                          positions=trace[last], num_agents=env.num_agents)
            end = (" solved" if solved else " unsolved") if last == len(trace) - 1 else ""
            E.render(state, ax, title=f"{title}\nt = {last}{end}")
        return list(axes)

    FuncAnimation(fig, draw, frames=frames).save(out, writer=PillowWriter(fps=fps), dpi=dpi)
    return frames


def _policy(name: str):
    """(policy, table title, short label) for "greedy", "pibt" or a checkpoint path."""
    if name == "greedy":
        return "greedy", "greedy shortest-path follower", "greedy"
    if name == "pibt":
        return "pibt", "PIBT, centralised one-step planner (the prior's expert)", "PIBT"
    from train import load_policy
    net, cfg = load_policy(name)
    return (net, f"{name} (term={cfg.term}, alpha={cfg.alpha:g}, preset={cfg.preset})",
            f"{Path(name).name}: term {cfg.term}" + (f", alpha {cfg.alpha:g}"
                                                     if cfg.term != "none" else ""))


def job_instances(path, random, seed: int) -> tuple:
    """(maps, starts, goals) of one job: the file at `path`, or with `random`
    = (size, agents), fresh instances made like the test sets from `seed`."""
    if random is None:
        return E.load_instances(path)
    return E.generate_instances(*random, E.TESTSET_SIZE, E.TESTSET_DENSITY, seed)


def print_table(rows, title):
    print(title)
    print(f"{'instances':<28}{'agents':>7}{'success %':>11}{'avg steps':>11}"
          f"{'lower bnd':>11}{'arrived %':>11}{'time s':>8}")
    for r in rows:
        print(f"{Path(r['file']).name[:27]:<28}{r['agents']:>7}{100 * r['success']:>11.1f}"
              f"{r['average_steps']:>11.2f}{r['lower_bound']:>11.2f}{100 * r['arrived']:>11.1f}"
              f"{r['seconds']:>8.1f}")


def at_least(low: int):
    """An argparse type: an integer >= low."""
    def integer(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < low:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {text!r}")
        return value
    return integer


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT),
                   help="policy.pt or checkpoint.pt from train.py [%(default)s]")
    p.add_argument("--policy", choices=["network", "greedy", "pibt"], default="network",
                   help="instead of a checkpoint: greedy, the shortest-path follower; pibt, "
                        "the centralised PIBT planner (sees every agent, not a fair rival)")
    p.add_argument("--instances", nargs="+", help="npz instance files (default: shipped sets)")
    p.add_argument("--sizes", nargs="+", type=int, default=[40], choices=[40, 80],
                   help="which shipped sets when --instances is not given [40]")
    p.add_argument("--random", nargs=2, type=at_least(1), action="append",
                   metavar=("SIZE", "AGENTS"),
                   help="instead, 200 fresh instances of this size and agent count at density "
                        "0.3 (seeded by --seed); may be repeated")
    p.add_argument("--seed", type=at_least(0), default=1, help="seed of --random instances [1]")
    p.add_argument("--max-steps", type=at_least(1),
                   help="step limit (default 256 on 40x40, 386 on 80x80)")
    p.add_argument("--conflict", choices=E.CONFLICT_RULES, default="paper")
    p.add_argument("--limit", type=at_least(1), help="only the first N instances of each file")
    p.add_argument("--epsilon", type=float, default=0.0,
                   help="a diagnostic, not the test protocol: each agent acts at random with this "
                        "probability (seeded by --seed) [0]")
    p.add_argument("--threads", type=at_least(1), default=2)
    p.add_argument("--json", help="write the results here")
    p.add_argument("--gif", help="instead of evaluating: animate instance --index of the first "
                                 "instance file under this policy and each --versus, side by side")
    p.add_argument("--versus", action="append", metavar="POLICY",
                   help="with --gif: another checkpoint, or greedy / pibt; may be repeated")
    p.add_argument("--index", type=at_least(0), default=0, help="with --gif: which instance [0]")
    args = p.parse_args(argv)
    if args.versus and not args.gif:
        p.error("--versus goes with --gif")
    if not 0 <= args.epsilon <= 1:
        p.error(f"--epsilon must be in [0, 1], got {args.epsilon}")
    for size, agents in args.random or []:
        if 2 * agents > size * size:
            p.error(f"--random {size} {agents}: {agents} agents need {2 * agents} cells for their "
                    f"starts and goals, a {size}x{size} map has {size * size}")
    for name, arg in (("--json", args.json), ("--gif", args.gif)):
        out = Path(arg) if arg else None
        if out is not None and (out.is_dir() or not out.parent.is_dir()):
            p.error(f"{name} {out}: " + ("is a folder" if out.is_dir() else
                                         f"its folder {out.parent} does not exist"))
    torch.set_num_threads(args.threads)

    if args.random:
        jobs = [(f"random_{s}x{s}_{n}agents_seed{args.seed}", (s, n)) for s, n in args.random]
    else:
        jobs = [(path, None) for path in args.instances or
                [E.testset_path(s, n) for s in args.sizes for n in E.TESTSET_AGENTS[s]]]
    try:
        policy, title, label = _policy(args.checkpoint if args.policy == "network"
                                       else args.policy)
        versus = [_policy(name) for name in args.versus or []]
    except (ValueError, OSError) as err:
        sys.exit(f"error: {err}")
    if args.gif:
        return gif(args, jobs[0], [(policy, label)] + [(v[0], v[2]) for v in versus])
    rows = []
    for path, random in jobs:
        try:
            rows.append(evaluate_file(path, policy, args.max_steps, args.conflict, args.limit,
                                      progress=sys.stderr.isatty(),
                                      instances=job_instances(path, random, args.seed),
                                      epsilon=args.epsilon))
        except (ValueError, OSError) as err:
            sys.exit(f"error: {err}")
    print_table(rows, title + (f", epsilon {args.epsilon:g} (not the test protocol)"
                               if args.epsilon else ""))
    if args.json:
        try:
            Path(args.json).write_text(json.dumps(dict(policy=title, results=rows), indent=1))
        except OSError as err:
            sys.exit(f"error: cannot write --json {args.json} ({err.strerror or err})")


def gif(args, job, policies: list):
    """--gif: one instance of the first job under every policy."""
    path, random = job
    try:
        maps, starts, goals = job_instances(path, random, args.seed)
    except (ValueError, OSError) as err:
        sys.exit(f"error: {err}")
    if args.index >= len(maps):
        sys.exit(f"error: --index {args.index}: {path} holds {len(maps)} instances")
    max_steps = args.max_steps or E.step_limit(maps.shape[1])
    titles = {}
    for policy, label in policies:
        titles[label if label not in titles else f"{label} #{len(titles) + 1}"] = policy
    frames = animate(maps[args.index], starts[args.index], goals[args.index], titles, args.gif,
                     max_steps, args.conflict)
    print(f"{args.gif}: {Path(path).name} instance {args.index}, {frames} frames")


if __name__ == "__main__":
    main()
