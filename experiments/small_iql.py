"""Pure IQL on small maps (issue 23, part 1): why one agent on 10x10 learns
slowly, and the levers that make it learn. No prior, no demonstrations, plain
DHC rewards: the paper's method on the smallest cases, one lever at a time.

    python -m experiments.small_iql list                      # the runs and their flags
    python -m experiments.small_iql run NAME [NAME ...] [--seeds 0,1]
    python -m experiments.small_iql table                     # results/small_iql.csv + markdown
    python -m experiments.small_iql offline runs/small_iql/act64_s0 [LEARNER ...]
                              # the learner alone on that run's frozen replay: small_iql_offline.csv
    python -m experiments.small_iql stalls POLICY             # where its greedy episodes fail, and why
    python -m experiments.small_iql failures POLICY           # how two agents' greedy episodes fail
    python -m experiments.small_iql compare A B [--seeds 3-5] # run B against run A, paired by seed
    python -m experiments.small_iql fresh NAME [--seeds 0-5] [--instance-seed 4242]
                              [--instances 500]
                              # each seed's last policy on 500 instances that are not the
                              # validation set's: results/small_iql_fresh.csv

Every run: 1 thread, acting and learning in turn (--no-overlap: two runs side by
side use both cores), greedy validation on 50 fixed 10x10 instances (seed 777,
never a test set) every 25 updates (100 in the longer runs). Each run's log.csv is copied to
results/small_iql/NAME_sSEED.csv, so the table survives the git-ignored runs/.
"""
from __future__ import annotations

import sys

import numpy as np
import torch

import env
import evaluate
import model
import run_folder
from experiments import stats
from experiments.runner import (ROOT, SMALL_MAP_PRECISION, cli, distinct, no_arguments,
                               number_arg,
                               small_map_policy, split_seeds,
                               take_option, train_run, usage)

RESULTS = ROOT / "results" / "small_iql"
THRESHOLD = 0.95
"""the ladder's bar: greedy validation success at or above it"""

# The issue's command: the `cpu` preset cut to one agent on 10x10, pure RL.
BASE = ["--prior", "none", "--demo-envs", "0", "--term", "none", "--start-agents", "1",
        "--max-agents", "1", "--start-size", "10", "--max-size", "10", "--no-curriculum",
        "--val-size", "10", "--val-agents", "1", "--learning-starts", "5000",
        "--batch-size", "32", "--updates", "400", "--eval-every", "25", "--log-every", "25",
        "--checkpoint-every", "100", "--threads", "1", "--no-overlap",
        "--precision", SMALL_MAP_PRECISION]
ACT16_LR = ["--agent-steps-per-update", "16", "--lr", "1e-3", "--lr-milestones", "1"]
"""the replay ratio that helped, with a constant learning rate: the base of the later levers"""


TWO = ["--start-agents", "2", "--max-agents", "2", "--val-agents", "2"]
RUNG1_POLICY = "results/small_iql/policies/act16-lr-gamma95-long_s3.pt"
"""the first rung's best policy, as it ended (gamma 0.95, seed 3: 96 % at update 1300, 94 %
at 2000)"""


def on_act16_lr(updates: int, *flags) -> list:
    """A lever on top of ACT16_LR, `updates` long, validated every 100 updates."""
    return ACT16_LR + ["--updates", str(updates), "--eval-every", "100", *flags]


RUNS = {
    # name: (lever, value, flags on top of BASE)
    "base": ("none (the issue's command)", "-", []),
    "ep64": ("episode length", "64 steps (was 256)", ["--episode-steps", "64"]),
    "act64": ("agent-steps per update", "64 (was 400)", ["--agent-steps-per-update", "64"]),
    "target10": ("target period", "10 updates (was 50)", ["--target-every", "10"]),
    "nstep16": ("n-step", "16 (was 2)", ["--n-step", "16"]),
    "act16": ("agent-steps per update", "16 (was 400): one step of the 16 envs",
              ["--agent-steps-per-update", "16"]),
    "act16-lr-long": ("agent-steps 16 + constant lr 1e-3, longer", "2000 updates",
                      on_act16_lr(2000)),
    "act16-lr-nstep8": ("n-step on top of act16-lr", "8 (was 2), 800 updates",
                        on_act16_lr(800, "--n-step", "8")),
    "act16-lr-nstep16": ("n-step on top of act16-lr", "16 (was 2), 800 updates",
                         on_act16_lr(800, "--n-step", "16")),
    "act16-lr-4000": ("act16-lr-long, twice as long", "4000 updates",
                      on_act16_lr(4000)),
    "act16-lr-double": ("double DQN on top of act16-lr", "on, 800 updates",
                        on_act16_lr(800, "--double-q")),
    "act16-lr-gamma95": ("discount on top of act16-lr", "0.95 (was 0.99), 800 updates",
                         on_act16_lr(800, "--gamma", "0.95")),
    "act16-lr3e-3": ("learning rate on top of act16-lr", "3e-3 constant (was 1e-3), 2000 updates",
                     on_act16_lr(2000, "--lr", "3e-3")),
    "act16-lr-mc": ("return bound on top of act16-lr", "--mc-bound (off), 2000 updates",
                    on_act16_lr(2000, "--mc-bound")),
    "act16-2000": ("lr schedule on act16, stretched", "1e-3 halved at 50 and 80 %, 2000 updates",
                   ["--agent-steps-per-update", "16", "--updates", "2000", "--eval-every", "100"]),
    "act16-lr-gamma95-long": ("discount on top of act16-lr, longer", "0.95, 2000 updates",
                              on_act16_lr(2000, "--gamma", "0.95")),
    "act16-lr-gamma90-long": ("discount on top of act16-lr, longer", "0.90, 2000 updates",
                              on_act16_lr(2000, "--gamma", "0.9")),
    "act8-gamma95-long": ("agent-steps per update on top of act16-lr-gamma95-long",
                          "8 (was 16): one step of 8 envs (was 16), 2000 updates",
                          on_act16_lr(2000, "--gamma", "0.95", "--num-envs", "8",
                                      "--agent-steps-per-update", "8")),
    "nstep1-gamma95-long": ("n-step on top of act16-lr-gamma95-long", "1 (was 2), 2000 updates",
                            on_act16_lr(2000, "--gamma", "0.95", "--n-step", "1")),
    "wide-gamma95-long": ("network size on top of act16-lr-gamma95-long",
                          "32 channels, hidden 128 (was 16, 64), 2000 updates",
                          on_act16_lr(2000, "--gamma", "0.95", "--channels", "32",
                                      "--hidden", "128")),
    "wider-gamma95-long": ("network size on top of wide-gamma95-long",
                           "64 channels, hidden 256 (was 32, 128), 2000 updates",
                           on_act16_lr(2000, "--gamma", "0.95", "--channels", "64",
                                       "--hidden", "256")),
    "wide-h256": ("GRU size on top of wide-gamma95-long (half of wider-gamma95-long)",
                  "hidden 256 (was 128), 32 channels, 2000 updates",
                  on_act16_lr(2000, "--gamma", "0.95", "--channels", "32", "--hidden", "256")),
    "wide-eps3": ("exploration across the actors on top of wide-gamma95-long",
                  "eps_k = 0.4^(1 + 3k/15): 0.4 to 0.026 (was 0.4 to 0.0007), 2000 updates",
                  on_act16_lr(2000, "--gamma", "0.95", "--channels", "32", "--hidden", "128",
                              "--epsilon-alpha", "3")),
    "wide-decay": ("learning-rate schedule on top of wide-gamma95-long",
                   "1e-3 halved at updates 1000 and 1600 (was constant), 2000 updates",
                   on_act16_lr(2000, "--gamma", "0.95", "--channels", "32", "--hidden", "128",
                               "--lr-milestones", "0.5,0.8")),
    "eps3-gamma95-long": ("exploration across the actors on top of act16-lr-gamma95-long",
                          "eps_k = 0.4^(1 + 3k/15): 0.4 to 0.026 (was 0.4 to 0.0007), 2000 updates",
                          on_act16_lr(2000, "--gamma", "0.95", "--epsilon-alpha", "3")),
    "act16-lr-gamma95-ema": ("Polyak-averaged weights validated, on act16-lr-gamma95-long",
                             "--ema 0.99 (online weights), 2000 updates",
                             on_act16_lr(2000, "--gamma", "0.95", "--ema", "0.99")),
    "act16-lr-b128": ("batch on top of act16-lr", "128 agent-sequences (was 32), 2000 updates",
                      on_act16_lr(2000, "--batch-size", "128")),
    "act16-lr-small": ("network size on top of act16-lr", "8 channels, hidden 32, 800 updates",
                       on_act16_lr(800, "--channels", "8", "--hidden", "32")),
    # the second rung: two agents on 10x10 (validation: 50 instances with two agents)
    "two-gamma95": ("two agents, the first rung's recipe (act16-lr, gamma 0.95)",
                    "2 agents, 2000 updates", on_act16_lr(2000, "--gamma", "0.95", *TWO)),
    "two-gamma95-init": ("two agents from the first rung's gamma-0.95 policy (seed 3, 94 % at its end)",
                         "--init, 2000 updates",
                         on_act16_lr(2000, "--gamma", "0.95", *TWO, "--init", RUNG1_POLICY)),
    "two-gamma95-init-ep64": ("episode length on top of two-gamma95-init", "64 steps (was 256)",
                              on_act16_lr(2000, "--gamma", "0.95", *TWO, "--init", RUNG1_POLICY,
                                          "--episode-steps", "64")),
    "sink": ("several at once", "act 32, n-step 8, gamma 0.95, target 20",
             ["--agent-steps-per-update", "32", "--n-step", "8", "--gamma", "0.95",
              "--target-every", "20"]),
}


def run(name: str, seed: int):
    flags = RUNS[name][2] + ["--seed", str(seed)]
    train_run(BASE + flags, ROOT / "runs" / "small_iql" / f"{name}_s{seed}",
              RESULTS / f"{name}_s{seed}.csv")


def summary(name: str, seed: int) -> dict:
    lever, value, flags = RUNS[name]
    log = run_folder.read_log(RESULTS / f"{name}_s{seed}.csv")
    n = sorted(run_folder.validation_agents(log))[0]
    evaluated = np.flatnonzero(np.isfinite(log[f"val{n}_success"]))
    success = log[f"val{n}_success"][evaluated]
    hit = np.flatnonzero(success >= THRESHOLD)
    first = evaluated[hit[0]] if len(hit) else None
    last = evaluated[-1]
    return dict(run=name, seed=seed, lever=lever, value=value, flags=" ".join(flags),
                updates=int(log["update"][last]), minutes=round(log["wall_s"][last] / 60, 2),
                end_success=float(success[-1]), best_success=float(success.max()),
                end_steps=float(log[f"val{n}_steps"][last]),
                first_update=int(log["update"][first]) if first is not None else "",
                first_minutes=round(log["wall_s"][first] / 60, 2) if first is not None else "",
                every=int(np.diff(log["update"][evaluated]).min()) if len(evaluated) > 1 else "",
                curve=" ".join(f"{100 * s:.0f}" for s in success))


def done() -> list:
    """(name, seed) of every run with a results file, in RUNS order."""
    found = []
    for name in RUNS:
        for path in sorted(RESULTS.glob(f"{name}_s*.csv")):
            seed = path.stem[len(name) + 2:]
            if seed.isdigit():
                found.append((name, int(seed)))
    return found


def table():
    rows = [summary(*key) for key in done()]
    if not rows:
        sys.exit("no run yet: python -m experiments.small_iql run base")
    run_folder.write_csv_atomic(ROOT / "results" / "small_iql.csv", rows[0], rows)
    print(f"| run | seed | lever | value | first update at >= {THRESHOLD:.0%} (min) "
          f"| success at the end | validation curve (%, every N updates) | N |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        first = f"{r['first_update']} ({r['first_minutes']})" if r["first_update"] != "" else "-"
        print(f"| {r['run']} | {r['seed']} | {r['lever']} | {r['value']} | {first} "
              f"| {100 * r['end_success']:.0f} % at {r['updates']} ({r['minutes']} min) "
              f"| {r['curve']} | {r['every']} |")


OFFLINE = {
    # name: config changes of the learner that learns from the frozen replay
    "schedule": {},
    "lr-const": dict(lr=1e-3, lr_milestones=(1.0,)),
    "lr3e-3": dict(lr=3e-3, lr_milestones=(1.0,)),
    "batch128": dict(batch_size=128),
    "target10": dict(target_every=10),
    "uniform": dict(lr=1e-3, lr_milestones=(1.0,), prio_alpha=0.0),
    "target200": dict(lr=1e-3, lr_milestones=(1.0,), target_every=200),
}
"""the learner alone: fresh weights on a finished run's replay, no new data"""


def offline(run_dir, names, updates: int = 400, every: int = 50):
    """Each OFFLINE learner (fresh weights, torch seed 0) trained `updates` times on the
    replay frozen in RUN_DIR/checkpoint.pt (`run act64` makes the one docs/experiments/first_rung.md uses),
    greedy validation every `every` updates; rows to results/small_iql_offline.csv."""
    import dataclasses
    import time

    import train
    torch.set_num_threads(1)
    state = model.load_checkpoint(f"{run_dir}/checkpoint.pt")
    base = train.Config.from_dict(state["config"]).check()
    validation = evaluate.Validation(base)
    rows = []
    for name in names:
        cfg = dataclasses.replace(base, updates=updates, **OFFLINE[name]).check()
        torch.manual_seed(0)
        learner = train.Learner(cfg, train.initial_network(cfg, "cpu", init=False), "cpu")
        replay = train.Replay(cfg)
        replay.load_state_dict(state["replay"])
        if "prio_alpha" in OFFLINE[name]:
            replay.priority[:] = 1.0
        rng, t0, curve = np.random.default_rng(0), time.perf_counter(), []
        for u in range(1, updates + 1):
            learner.update(replay, rng)
            if u % every == 0:
                curve.append(validation(learner.net)[f"val{base.val_agents[0]}_success"])
        episodes = list(replay.episodes)
        rows.append(dict(learner=name, changes=str(OFFLINE[name]), run=str(run_dir),
                         episodes=len(episodes), solved=sum(int(e.bootstrap[-1] == 0)
                                                            for e in episodes),
                         end_success=float(curve[-1]), seconds=round(time.perf_counter() - t0),
                         curve=" ".join(f"{100 * c:.0f}" for c in curve)))
        print(rows[-1], flush=True)
    merge_offline(rows)


def merge_offline(rows: list) -> None:
    """results/small_iql_offline.csv with `rows` in, keyed by (learner, run): a row of the
    same learner on another run stays."""
    run_folder.merge_csv(ROOT / "results" / "small_iql_offline.csv", rows,
                         lambda r: (r["learner"], str(r["run"])))


def endpoint(name: str, seed: int, last: int = 5) -> float:
    """A run's mean greedy validation success over its last `last` validations (at 100-update
    spacing: updates 1600-2000 of a 2000-update run): steadier than one validation."""
    log = run_folder.read_log(RESULTS / f"{name}_s{seed}.csv")
    success = log["val1_success"][np.isfinite(log["val1_success"])]
    if len(success) < last:
        raise ValueError(f"{name} seed {seed} has {len(success)} validations, fewer than {last}")
    return float(success[-last:].mean())


def compare(a: str, b: str, only=None):
    """Run B against run A over the seeds both have (or those of them in `only`, e.g. the
    test seeds alone): the endpoint per seed, the paired mean difference B - A with its
    95 % t interval and sign-flip p (stats.paired_seeds)."""
    runs = done()
    seeds = sorted({s for n, s in runs if n == a} & {s for n, s in runs if n == b})
    if only is not None:
        wanted = set(only)
        seeds = [s for s in seeds if s in wanted]
    if len(seeds) < 2:
        raise ValueError(f"{a} and {b} share {len(seeds)} seeds; a paired comparison needs 2")
    ea, eb = [endpoint(a, s) for s in seeds], [endpoint(b, s) for s in seeds]
    print(f"| seed | {a} | {b} | difference |\n|---|---|---|---|")
    for s, x, y in zip(seeds, ea, eb):
        print(f"| {s} | {100 * x:.1f} % | {100 * y:.1f} % | {100 * (y - x):+.1f} |")
    r = stats.paired_seeds(ea, eb)
    print(f"{b} - {a}: {100 * r['mean_diff']:+.1f} points over {r['seeds']} seeds, 95 % interval "
          f"{100 * r['ci_low']:+.1f} to {100 * r['ci_high']:+.1f}, sign-flip p = {r['p']:.3f}")
    return r


FRESH_SEED = 4242
"""instances for `fresh`: one agent on 10x10 like the validation set (seed 777), other starts,
goals and maps"""


def finished_policy(name: str, seed: int):
    """runs/small_iql/NAME_sSEED/policy.pt, checked to be the end of the run whose log is
    committed (results/small_iql/NAME_sSEED.csv): its seed, and its agent-steps those of the
    log's last row at the run's last update. A run still training, stopped early or rerun
    since is refused rather than paired with another run's endpoint."""
    path = ROOT / "runs" / "small_iql" / f"{name}_s{seed}" / "policy.pt"
    log_path = RESULTS / f"{name}_s{seed}.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no policy (python -m experiments.small_iql run "
                                f"{name} --seeds {seed} makes it)")
    if not log_path.is_file():
        raise FileNotFoundError(f"{log_path}: no log of that run (the run copies it there "
                                f"when it ends)")
    state = model.load_checkpoint(path, expect_format=None)
    log = run_folder.read_log(log_path)
    logged = (int(log["update"][-1]), int(log["agent_steps"][-1]))
    held = (state["config"].get("updates"), state.get("counters", {}).get("agent_steps"))
    if state["config"].get("seed") != seed or held != logged:
        raise ValueError(f"{path} is not the end of the run logged in {log_path}: seed "
                         f"{state['config'].get('seed')}, {held[0]} updates and {held[1]} "
                         f"agent-steps against seed {seed}, {logged[0]} and {logged[1]} (still "
                         f"training, stopped early, or rerun since?)")
    return path


def fresh(name: str, seeds, instances: int = 500, seed: int = FRESH_SEED, max_steps: int = 256):
    """Each seed's last policy (finished_policy) greedy on `instances` one-agent 10x10
    instances from instance seed `seed`, not the validation set's (777): its success measured
    ten times as finely as the 50 validation instances can (a binomial 95 % half-width of about
    2 points at 95 %, not 6), with no selection on them. Rows (one per run, seed, instance seed
    and count) go to results/small_iql_fresh.csv, replacing only that same row."""
    seeds = list(seeds)
    if not seeds:
        raise ValueError("fresh needs at least one seed")
    paths = [finished_policy(name, k) for k in seeds]          # every check before any play
    torch.set_num_threads(1)
    maps, starts, goals = env.generate_instances(10, 1, instances, env.TESTSET_DENSITY, seed)
    rows = []
    for k, path in zip(seeds, paths):
        solved = evaluate.run_instances(maps, starts, goals, small_map_policy(path),
                                        max_steps).solved
        p = float(solved.mean())
        half = 1.96 * np.sqrt(p * (1 - p) / instances)           # binomial (Wald) 95 % half-width
        rows.append(dict(run=name, seed=k, instances=instances, instance_seed=seed,
                         success=round(p, 4), half_width=round(float(half), 4),
                         validation_endpoint=round(endpoint(name, k), 4)))
        print(f"{name} seed {k}: {100 * p:.1f} % +- {100 * half:.1f} of {instances} fresh "
              f"instances (validation endpoint {100 * rows[-1]['validation_endpoint']:.1f} %)",
              flush=True)
    run_folder.merge_csv(ROOT / "results" / "small_iql_fresh.csv", rows, lambda r: (
        r["run"], str(r["seed"]), str(r["instance_seed"]), str(r["instances"])))
    return rows


def optimal_q(d, gamma: float = 0.99, rewards=None):
    """(Q* of the best move, Q* of standing still) of one agent alone at BFS distance d >= 1
    from its goal, under Table I's rewards: d - 1 moves towards it, then the finish."""
    r = rewards or env.Rewards()
    d = np.asarray(d, float)
    value = r.move_toward * (1 - gamma ** (d - 1)) / (1 - gamma) + gamma ** (d - 1) * r.finish
    return value, r.stay_off_goal + gamma * value


@torch.no_grad()
def stalls(path, instances: int = 50, seed: int = 777, max_steps: int = 256):
    """The policy at POLICY greedy on the rung's validation instances (one agent, 10x10, the
    same 50 as the runs' curve): how its failed episodes end (standing still or looping), the
    greedy step beside the shortening moves at every state it visits, and, where it stands
    still, the learned Q(stay) - Q(best shortening move) against Q*'s (optimal_q)."""
    policy = small_map_policy(path)
    maps, starts, goals = env.generate_instances(10, 1, instances, env.TESTSET_DENSITY, seed)
    fresh = lambda: evaluate.make_envs(maps, starts, goals, max_steps)     # noqa: E731
    envs = fresh()
    hidden = policy.initial_hidden(len(envs))
    no_one = np.full((len(envs), policy.config.comm_agents), -1)
    trail, qs, heur, dist = [], [], [], []
    for _ in range(max_steps):
        obs = np.stack([e.observe()[0] for e in envs])
        q, hidden = policy.step(torch.from_numpy(obs).float(), hidden, torch.from_numpy(no_one))
        pos = np.stack([e.positions[0] for e in envs])
        trail.append(pos)
        qs.append(q.numpy())
        heur.append(obs[:, 2:, policy.config.obs_radius, policy.config.obs_radius])
        dist.append([e.dist[0][tuple(p)] for e, p in zip(envs, pos)])
        for e, a in zip(envs, q.argmax(1).numpy()):
            if not e.done:
                e.step(np.array([a]))
    trail, qs, heur, dist = map(np.stack, (trail, qs, heur, dist))      # (T, B, ...)
    solved = np.array([e.done and (e.positions == e.goals).all() for e in envs])
    print(f"greedy (the test protocol): {solved.mean():.0%} solved")
    print(f"stall escape after 4 steps: "
          f"{evaluate.run_envs(fresh(), policy, escape=4).solved.mean():.0%} solved")
    first = np.zeros(dist.shape, bool)                # each cell's first visit, off the goal
    for k in range(len(envs)):
        seen = set()
        for t, p in enumerate(map(tuple, trail[:, k])):
            first[t, k] = dist[t, k] > 0 and p not in seen
            seen.add(p)
    greedy = qs.argmax(-1)
    shortening = np.concatenate([np.zeros((*heur.shape[:2], 1), bool), heur], -1)   # (T, B, 5)
    wrong = first & ~np.take_along_axis(shortening, greedy[..., None], -1)[..., 0]
    print(f"cells visited off the goal (first visits): {first.sum()}; greedy step not a "
          f"shortening move at {wrong.sum()} ({wrong.sum() / first.sum():.1%}), "
          f"standing still at {(wrong & (greedy == 0)).sum()}")
    rows = []
    for k in np.flatnonzero(~solved):
        cells = len({tuple(p) for p in trail[-50:, k]})
        d = int(dist[-1, k])
        best = qs[-1, k, 1:][heur[-1, k]].max()
        q_gap = best - qs[-1, k, 0]
        best_star, stay_star = optimal_q(d)
        rows.append((k, "stands still" if cells == 1 else f"loops over {cells} cells", d,
                     qs[-1, k, 0], best, q_gap, best_star - stay_star))
    print(f"failed: {len(rows)} of {len(envs)}")
    print("| instance | how it ends | distance left | Q(stay) | Q(best shortening move) "
          "| learned gap | Q* gap |")
    print("|---|---|---|---|---|---|---|")
    for k, how, d, q0, qb, g, g_star in rows:
        print(f"| {k} | {how} | {d} | {q0:.3f} | {qb:.3f} | {g:+.3f} | {g_star:+.3f} |")


def failures(path, agents: int = 2, instances: int = 50, seed: int = 777, max_steps: int = 256):
    """The policy at POLICY greedy on the second rung's validation instances (`agents` on 10x10,
    the runs' curve): how each failed episode ends, the agents' states as a set (on its goal,
    standing still, or moving over the last 50 steps), and whether any two end side by side."""
    policy = small_map_policy(path)
    maps, starts, goals = env.generate_instances(10, agents, instances, env.TESTSET_DENSITY, seed)
    result = evaluate.run_envs(evaluate.make_envs(maps, starts, goals, max_steps), policy,
                               record=True)
    trail = np.stack(result.positions)                                   # (T+1, B, n, 2)
    print(f"greedy (the test protocol): {result.solved.mean():.0%} solved, "
          f"{result.arrived.mean():.0%} of the agents on their goals at the end")
    kinds = {}
    for k in np.flatnonzero(~result.solved):
        end = trail[-1, k]
        gap = np.abs(end[:, None] - end[None]).sum(-1) + max_steps * np.eye(agents, dtype=int)
        how = []
        for i in range(agents):
            cells = len({tuple(p) for p in trail[-50:, k, i]})
            how.append("on its goal" if (end[i] == goals[k][i]).all() else
                       "stands still" if cells == 1 else "keeps moving")
        key = (" / ".join(sorted(how)), "side by side" if gap.min() == 1 else "apart")
        kinds[key] = kinds.get(key, 0) + 1
    print(f"failed: {int((~result.solved).sum())} of {instances}")
    print("| the agents at the end | side by side? | episodes |")
    print("|---|---|---|")
    for (how, near), count in sorted(kinds.items(), key=lambda item: -item[1]):
        print(f"| {how} | {near} | {count} |")
    return kinds


def main(argv: list):
    if argv[:1] == ["compare"]:
        names, seeds = split_seeds(argv[1:])
        if len(names) != 2 or not all(n in RUNS for n in names):
            sys.exit("usage: python -m experiments.small_iql compare A B [--seeds 3-5] "
                     "(two names of `list`)")
        return compare(*names, only=seeds if "--seeds" in argv else None)
    if argv[:1] == ["fresh"]:
        rest, numbers = argv[1:], {"--instance-seed": FRESH_SEED, "--instances": 500}
        kinds = {"--instance-seed": evaluate.at_least(0, "seed"),
                 "--instances": evaluate.at_least(1, "instances")}
        for flag in numbers:
            rest, value = take_option(rest, flag)
            if value is not None:
                numbers[flag] = number_arg(flag, value, kinds[flag])
        names, seeds = split_seeds(rest)
        if len(names) != 1 or names[0] not in RUNS:
            sys.exit("usage: python -m experiments.small_iql fresh NAME [--seeds 0-5] "
                     "[--instance-seed 4242] [--instances 500] (a name of `list`; seed 0 "
                     "without --seeds)")
        return fresh(names[0], seeds, instances=numbers["--instances"],
                     seed=numbers["--instance-seed"])
    if argv[:1] == ["stalls"]:
        if len(argv) != 2:
            sys.exit("usage: python -m experiments.small_iql stalls POLICY")
        return stalls(argv[1])
    if argv[:1] == ["failures"]:
        if len(argv) != 2:
            sys.exit("usage: python -m experiments.small_iql failures POLICY")
        return failures(argv[1])
    if argv[:1] == ["offline"]:
        if len(argv) < 2:
            sys.exit("usage: python -m experiments.small_iql offline RUN_DIR [LEARNER ...] "
                     f"(learners: {', '.join(OFFLINE)})")
        distinct(argv[2:], "learner")
        unknown = [n for n in argv[2:] if n not in OFFLINE]
        if unknown:
            raise ValueError(f"unknown offline learners {unknown}; choose from {list(OFFLINE)}")
        if not argv[1].strip():
            raise ValueError("offline RUN_DIR: an empty folder name")
        return offline(argv[1], argv[2:] or list(OFFLINE))
    if not argv or argv[0] not in ("list", "run", "table"):
        usage(__doc__, argv, "experiments.small_iql", None)
    if argv[0] in ("list", "table"):
        no_arguments(argv[1:], argv[0])
    if argv[0] == "list":
        for name, (lever, value, flags) in RUNS.items():
            print(f"{name:16} {lever:28} {value:28} {' '.join(flags)}")
    elif argv[0] == "run":
        names, seeds = split_seeds(argv[1:])
        distinct(names, "run")
        unknown = [n for n in names if n not in RUNS]
        if unknown or not names:
            sys.exit(f"unknown or no run names {unknown}; see: python -m experiments.small_iql list")
        for name in names:
            for seed in seeds:
                run(name, seed)
    else:
        table()


if __name__ == "__main__":
    cli(main)
