"""Does CoRS make agents cooperate? The cooperation benchmark (issue 23,
docs/experiments/benchmark.md): pure IQL on small maps where someone must give way,
the reward the only difference between the arms, paired by seed.

    python -m experiments.coop references          # greedy, PIBT, the optimum on the test split
    python -m experiments.coop run ARM [ARM ...] --seeds 0-9
    python -m experiments.coop fresh ARM --seeds 0-2   # the same policies on unseen instances
    python -m experiments.coop replay ARM --seeds 9   # a stored policy's test split played again
    python -m experiments.coop table               # results/coop.csv, coop_paired.csv + markdown
    python -m experiments.coop bay ARM [ARM ...] --seeds 0-9   # the bay study (bay alone)
    python -m experiments.coop bay-fresh ARM --seeds 0-2   # its policies on fresh bay instances
    python -m experiments.coop bay-table           # results/coop_bay.csv, coop_bay_paired.csv
    python -m experiments.coop bay-dose            # the dose curve: coop_bay_dose.csv, docs/bay_dose.png
    python -m experiments.coop pocket ARM [ARM ...] --seeds 0-9   # the same on pocket alone;
        # pocket-fresh, pocket-table likewise (results/coop/pocket/, results/coop_pocket*.csv)
    python -m experiments.coop door ARM [ARM ...] --seeds 0-9     # the same on door alone;
        # door-fresh, door-table likewise (results/coop/door/, results/coop_door*.csv)
    python -m experiments.coop pilot ARM [ARM ...] --seeds 100 [--name NAME] [-- FLAG ...]
        # the recipe (and train.py FLAGs after --) tried, never a result of the comparison:
        # its validation log results/coop/pilots/NAME_ARM_sSEED.csv (NAME: "pilot")

Arms: none (plain DHC rewards), average (Eq. 2) and max (Eq. 5), each with
alpha 0.1675 and 0.5. Seed s trains every arm from the same initial weights
(torch's seed) on the same sequence of instances, in the order episodes start
(--train-files: a random stream of its own), and the same exploration stream;
only the rewards differ (once episode lengths differ, which environment gets
which instance and draw can differ too). Each
finished seed leaves results/coop/ARM_sSEED.json (test split, instance by
instance) and results/coop/logs/ARM_sSEED.csv (its validation curve), so the
statistics can be recomputed by hand and the experiment can span sessions.
"""
from __future__ import annotations

import json
import sys

import numpy as np

import cors
import env
import evaluate
import model
import run_folder
from experiments import coop_maps, stats
from experiments.runner import (ROOT, SMALL_MAP_PRECISION, claim, cli, distinct, no_arguments,
                               plain_name, provenance, small_map_policy, split_seeds,
                               take_option, train_run, write_result, usage)

RESULTS = ROOT / "results" / "coop"
STEPS = 64
"""the benchmark's episode limit, in training, validation and the table (4x the longest
optimum or lower bound, 16 steps on rand12)"""
START = "results/small_iql/policies/two-gamma95-init-ep64_s0.pt"
"""the second rung's policy (two agents on 10x10, docs/experiments/second_rung.md): every arm and seed
starts from these weights, so the arms differ only in what the rewards teach after it"""
RECIPE = ["--preset", "cpu", "--prior", "none", "--demo-envs", "0", "--no-curriculum",
          "--train-files", "testsets/coop/train", "--val-files", "testsets/coop/val",
          "--episode-steps", str(STEPS), "--val-steps", str(STEPS),
          "--learning-starts", "5000", "--batch-size", "32", "--agent-steps-per-update", "16",
          "--lr", "1e-3", "--lr-milestones", "1", "--updates", "1500",
          "--eval-every", "250", "--log-every", "25", "--checkpoint-every", "250",
          "--gamma", "0.95", "--init", START, "--threads", "1", "--no-overlap",
          "--precision", SMALL_MAP_PRECISION]
"""the small-map IQL recipe of docs/experiments/first_rung.md (experiments/small_iql.py): the ladder's
gamma 0.95, from its second rung's weights (START)"""
MIXTURE = ["--updates", "6000", "--eval-every", "1000"]
"""the comparison's budget on the whole mixture (docs/experiments/mixture.md, pilots.md): 4x RECIPE's
1500 updates, stated after the seventh pilot and before any arm ran"""
ARMS = {
    "none": ["--term", "none"],
    "average0.1675": ["--term", "average", "--alpha", str(cors.PAPER_ALPHA)],
    "average0.5": ["--term", "average", "--alpha", "0.5"],
    "max0.1675": ["--term", "max", "--alpha", str(cors.PAPER_ALPHA)],
    "max0.5": ["--term", "max", "--alpha", "0.5"],
    "near0.5": ["--term", "near", "--alpha", "0.5"],
}
"""near0.5 is a control, not the paper (docs/experiments/near_control.md): Eq. (5)'s mixing
and neighbours, Table I's step cost in place of the neighbours' best replies"""
DOSE = (0.05, 0.1, 0.25, 0.35, 0.7, 0.9)
"""bay's dose curve (docs/experiments/bay_dose.md): Eq. 5 at these alphas beside the stored
0 (none), 0.1675 and 0.5"""
ARMS.update({f"max{a:g}": ["--term", "max", "--alpha", f"{a:g}"] for a in DOSE})
MIXTURE_ARMS = ("none", "average0.1675", "average0.5", "max0.1675", "max0.5")
"""the mixture comparison's arms (docs/experiments/mixture.md), stated before its runs; the
later arms (near0.5, the dose curve) are one-map studies' only"""
PRIMARY = ("max0.1675", "none")
"""the comparison stated before the runs (docs/experiments/mixture.md): the paper's term and alpha against plain DHC"""
READ_AT = 10
"""the table is read once this many seeds of the primary pair are in (mixture.md)"""
THRESHOLD = 0.8
"""updates to this mean validation success over the maps"""


def play(policy, split: str | None = None, seed: int | None = None,
         names=coop_maps.NAMES) -> dict:
    """The greedy policy on each map's instances (a split's file, or `seed`'s fresh
    ones), instance by instance: steps, solved, and who gave way."""
    out = {}
    for name in names:
        if split is not None:
            maps, starts, goals = env.load_instances(coop_maps.split_path(split, name))
        else:
            maps, starts, goals = coop_maps.instances(name, coop_maps.SPLITS["test"][1], seed)
        envs = evaluate.make_envs(maps, starts, goals, STEPS, where=name)
        result = evaluate.run_envs(envs, policy, record=True)
        positions = np.stack(result.positions)                           # (T+1, B, n, 2)
        out[name] = dict(steps=result.steps.tolist(), solved=result.solved.astype(int).tolist(),
                         gave_way=[coop_maps.gave_way(name, positions[:, k])
                                   for k in range(len(envs))])
    return out


def references(split: str = "test") -> dict:
    """Per map: greedy and PIBT (success, average steps), the optimum (two agents) or the
    lower bound, and who should give way, instance by instance."""
    out = {}
    for name in coop_maps.NAMES:
        maps, starts, goals = env.load_instances(coop_maps.split_path(split, name))
        row = dict(agents=int(starts.shape[1]), instances=len(maps))
        for policy in ("greedy", "pibt"):
            r = evaluate.run_instances(maps, starts, goals, policy, STEPS)
            row[policy] = dict(success=float(r.solved.mean()), average_steps=float(r.steps.mean()))
        envs = evaluate.make_envs(maps, starts, goals, STEPS)
        row["lower_bound"] = evaluate.lower_bound(envs)
        if starts.shape[1] == 2:
            row["optimum"] = [coop_maps.optimum(m, s, g)["makespan"]
                              for m, s, g in zip(maps, starts, goals)]
            row["optimal_makespan"] = float(np.mean(row["optimum"]))
        row["should_give_way"] = [coop_maps.should_give_way(name, m, s, g)
                                  for m, s, g in zip(maps, starts, goals)]
        out[name] = row
    path = RESULTS / f"references_{split}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    run_folder.write_text_atomic(path, json.dumps(out))
    return out


def load_references(split: str = "test") -> dict:
    path = RESULTS / f"references_{split}.json"
    return run_folder.read_json(path) if path.is_file() else references(split)


def run(arm: str, seed: int):
    flags = RECIPE + MIXTURE + ARMS[arm]
    out = train_run(flags + ["--seed", str(seed)],
                    ROOT / "runs" / "coop" / f"{arm}_s{seed}", RESULTS / "logs" / f"{arm}_s{seed}.csv",
                    claims=(RESULTS / f"{arm}_s{seed}.json", RESULTS / "policies" / f"{arm}_s{seed}.pt"))
    result = dict(arm=arm, seed=seed, flags=flags, cpu=model.cpu_description(),
                  precision=SMALL_MAP_PRECISION, test=play(small_map_policy(out / "policy.pt"), split="test"))
    (RESULTS / "policies").mkdir(parents=True, exist_ok=True)
    run_folder.write_text_atomic(RESULTS / f"{arm}_s{seed}.json", json.dumps(result))
    run_folder.copy_atomic(out / "policy.pt", RESULTS / "policies" / f"{arm}_s{seed}.pt")


def replay(arm: str, seed: int) -> dict:
    """(arm, seed)'s stored policy played again on the test split at SMALL_MAP_PRECISION,
    its JSON's `test` rewritten: for the runs whose test play took `auto`, bf16 on a CPU with
    native bf16 (docs/experiments/mixture.md). Returns how many instances per map changed."""
    path = RESULTS / f"{arm}_s{seed}.json"
    result = run_folder.read_json(path)
    before = result["test"]
    after = play(small_map_policy(RESULTS / "policies" / f"{arm}_s{seed}.pt"), split="test")
    changed = {name: int(sum(a != b for a, b in zip(before[name]["steps"], after[name]["steps"])))
               for name in after}
    result.update(precision=SMALL_MAP_PRECISION, test=after)
    write_result(path, json.dumps(result))
    refs = load_references()
    mean = [100 * per_seed(dict(test=t), refs)["mean_success"] for t in (before, after)]
    print(f"{arm} s{seed}: instances whose steps changed, per map: {changed}; seven-map mean "
          f"{mean[0]:.1f} -> {mean[1]:.1f} %")
    return changed


def alone(name: str) -> list:
    """The recipe on one map alone (the one-map studies: docs/experiments/bay.md, pocket.md, door.md):
    its train split, 1200 updates, validated on its 40 validation instances every 200."""
    return ["--train-files", f"testsets/coop/train/{name}.npz",
            "--val-files", f"testsets/coop/val/{name}.npz", "--updates", "1200", "--eval-every", "200"]


BAY = alone("bay")
STUDIES = {name: ("none", "max0.5", "max0.1675", "average0.5") for name in ("bay", "pocket", "door")}
STUDIES.update(bay=STUDIES["bay"] + ("near0.5",) + tuple(f"max{a:g}" for a in DOSE),
               pocket=STUDIES["pocket"] + ("near0.5",))
CONTROLS = {"near0.5": "max0.5"}
"""a control arm and the arm it is read against besides `none` (near_control.md's rule)"""
"""the one-map studies and their arms (the same for each), in the order they run; the first
two are the primary pair: bay's stated after one pilot seed (100) and before seeds 0-9
(bay.md), pocket's and door's carried over from bay before any run on their map (pocket.md, door.md)"""
BAY_ARMS = STUDIES["bay"]
STUDY_PRIMARY = ("max0.5", "none")
"""every one-map study's primary comparison: max0.5 - none"""


def trained_seed(folder, runs: str, arm: str, seed: int, flags: list, plays) -> dict:
    """Train (arm, seed) with `flags` into runs/RUNS/ARM_sSEED, then keep under `folder`:
    ARM_sSEED.json (where it ran, its flags, and `plays(net)`'s results), its validation log
    under logs/ and its policy under policies/. Every one-map study's seed (run_study,
    experiments.bay_sym, experiments.second_start)."""
    where = provenance()                                              # the code it starts with
    out = train_run(flags + ["--seed", str(seed)], ROOT / "runs" / runs / f"{arm}_s{seed}",
                    folder / "logs" / f"{arm}_s{seed}.csv",
                    claims=(folder / f"{arm}_s{seed}.json",
                            folder / "policies" / f"{arm}_s{seed}.pt"))
    net = small_map_policy(out / "policy.pt")
    result = dict(arm=arm, seed=seed, flags=flags, **where, **plays(net))
    (folder / "policies").mkdir(parents=True, exist_ok=True)
    run_folder.write_text_atomic(folder / f"{arm}_s{seed}.json", json.dumps(result))
    run_folder.copy_atomic(out / "policy.pt", folder / "policies" / f"{arm}_s{seed}.pt")
    return result


def run_study(name: str, arm: str, seed: int):
    """One seed of one arm on map `name` alone: its test split instance by instance, its
    validation log and policy under results/coop/NAME/."""
    trained_seed(RESULTS / name, f"coop_{name}", arm, seed, RECIPE + ARMS[arm] + alone(name),
                 lambda net: dict(test=play(net, split="test", names=(name,))))


def run_bay(arm: str, seed: int):
    run_study("bay", arm, seed)


def in_train(name: str, maps, starts, goals) -> int:
    """How many of these instances (grid, starts and goals) are also in map `name`'s train
    split (the random maps draw a grid per instance, the hand-made ones keep theirs)."""
    key = lambda m, s, g: tuple(np.asarray(x, np.int64).tobytes() for x in (m, s, g))  # noqa: E731
    seen = {key(*i) for i in zip(*env.load_instances(coop_maps.split_path("train", name)))}
    return int(sum(key(*i) in seen for i in zip(maps, starts, goals)))


def study_fresh(name: str, arm: str, seed: int, instances_seed: int = 4):
    """The policy of (arm, seed) from map `name`'s study on 200 instances from
    `instances_seed` (no split's seed), with how many of them coincide with a training
    instance (a short corridor has few distinct starts and goals)."""
    claim(RESULTS / name / f"{arm}_s{seed}_fresh.json")
    net = small_map_policy(RESULTS / name / "policies" / f"{arm}_s{seed}.pt")
    maps, starts, goals = coop_maps.instances(name, coop_maps.SPLITS["test"][1], instances_seed)
    result = dict(arm=arm, seed=seed, instances_seed=instances_seed,
                  in_train=in_train(name, maps, starts, goals),
                  fresh=play(net, seed=instances_seed, names=(name,)))
    run_folder.write_text_atomic(RESULTS / name / f"{arm}_s{seed}_fresh.json", json.dumps(result))


def bay_fresh(arm: str, seed: int, instances_seed: int = 4):
    study_fresh("bay", arm, seed, instances_seed)


def reached(by_seed: dict, seeds) -> str:
    """'k/n seeds, median U updates (M min)' of the seeds whose validation reached THRESHOLD."""
    hits = [by_seed[s] for s in seeds if by_seed[s]["updates_to"] is not None]
    if not hits:
        return f"0/{len(seeds)} seeds"
    return (f"{len(hits)}/{len(seeds)} seeds, median {np.median([h['updates_to'] for h in hits]):g} "
            f"({np.median([h['minutes_to'] for h in hits]):.1f} min)")


def study_table(name: str) -> dict:
    """Map `name`'s study: per arm and seed, test success, average steps and, among the
    solved episodes, the share where the agent that should give way (benchmark.md; instances where
    either choice is optimal left out) did, and the share where agent 0 did (a seed with
    none solved has neither); each
    arm's success against `none`, paired by seed. Writes results/coop_NAME.csv and
    results/coop_NAME_paired.csv; returns {arm: {seed: row}}."""
    should = load_references()[name]["should_give_way"]      # one per test instance
    rows, done, results = [], {}, finished(RESULTS / name, STUDIES[name])
    for arm, by_seed in results.items():
        for seed, result in by_seed.items():
            r = result["test"][name]
            solved = np.array(r["solved"], bool)
            if len(solved) != len(should):
                raise ValueError(f"{name} {arm} seed {seed}: {len(solved)} test episodes, but "
                                 f"the references hold {len(should)} instances")
            pairs = [(g, w) for g, w, ok in zip(r["gave_way"], should, solved)
                     if ok and w is not None]
            gave = [g for g, ok in zip(r["gave_way"], solved) if ok]
            logs = RESULTS / name / "logs"
            reach = (updates_to(arm, seed, logs=logs) if (logs / f"{arm}_s{seed}.csv").is_file()
                     else (None, None))
            row = dict(arm=arm, seed=seed, instances=len(solved), success=float(solved.mean()),
                       steps=float(np.mean(r["steps"])), updates_to=reach[0], minutes_to=reach[1],
                       right_agent_gives_way=float(np.mean([g == w for g, w in pairs])) if pairs
                       else float("nan"),
                       agent0_gives_way=float(np.mean([g == 0 for g in gave])) if gave
                       else float("nan"))
            done.setdefault(arm, {})[seed] = row
            rows.append(row)
    if not rows:
        sys.exit(f"no {name} seed has finished: python -m experiments.coop {name} none max0.5 "
                 "--seeds 0")
    run_folder.write_csv_atomic(RESULTS.parent / f"coop_{name}.csv", rows[0], rows)
    maps, starts, goals = env.load_instances(coop_maps.split_path("test", name))
    counts = {k: sum(w == k for w in should) for k in (0, 1, None)}
    print(f"{name}, test split ({len(starts)} instances, {in_train(name, maps, starts, goals)} of them "
          "also in the train split): greedy success per seed; the agent that should give way is "
          f"agent 0 on {counts[0]}, agent 1 on {counts[1]}, either on {counts[None]}\n")
    print(f"| arm | seeds | success per seed | mean ± 95 % t | steps | the right agent gives way | "
          f"agent 0 gives way | updates to {THRESHOLD:.0%} validation |")
    print("|---|---|---|---|---|---|---|---|")
    rows = []
    for arm, by_seed in done.items():
        seeds = sorted(by_seed)
        rows.append(f"| {arm} | {len(seeds)} | "
                    + " ".join(f"{100 * by_seed[s]['success']:.1f}" for s in seeds)
                    + f" | {interval([by_seed[s]['success'] for s in seeds], 100, '%')} | "
                    f"{interval([by_seed[s]['steps'] for s in seeds], 1, '')} | "
                    f"{interval([by_seed[s]['right_agent_gives_way'] for s in seeds], 100, '%')}"
                    f" | {interval([by_seed[s]['agent0_gives_way'] for s in seeds], 100, '%')} | "
                    + reached(by_seed, seeds) + " |")
    print("\n".join(rows))
    if any("%*" in row for row in rows):
        print(f"\n{OUT_OF_RANGE}")
    paired = []
    for arm in done:
        for against in ("none",) + ((CONTROLS[arm],) if arm in CONTROLS else ()):
            common = sorted(set(done[arm]) & set(done.get(against, {})))
            if arm == against or len(common) < 2:
                continue
            p = stats.paired_seeds([done[against][s]["success"] for s in common],
                                   [done[arm][s]["success"] for s in common])
            paired.append(dict(arm=arm, against=against, measure="success", **p))
    print("\n" + provenance_line(results))
    fresh = sorted((RESULTS / name).glob("*_fresh.json"))
    if fresh:
        print(f"\nthe same policies on fresh {name} instances (`{name}-fresh`), against their "
              "test split\n")
        print("| arm | seed | test | fresh (instances seed) | difference ± 95 % (binomial) | "
              "fresh instances also in train |")
        print("|---|---|---|---|---|---|")
        for path in fresh:
            f = run_folder.read_json(path)
            result = results.get(f["arm"], {}).get(f["seed"])
            if result is None:
                continue
            a = agreement(result["test"], f["fresh"], (name,))
            print(f"| {f['arm']} | {f['seed']} | {100 * a['test']:.1f} % | {100 * a['fresh']:.1f} % "
                  f"({f['instances_seed']}) | "
                  f"{100 * a['difference']:+.1f} ± {100 * a['half']:.1f} | {f['in_train']} of "
                  f"{a['episodes']} |")
    if not paired:
        (RESULTS.parent / f"coop_{name}_paired.csv").unlink(missing_ok=True)   # none stale
    else:
        run_folder.write_csv_atomic(RESULTS.parent / f"coop_{name}_paired.csv", paired[0], paired)
        print("\npaired over seeds, arm - against (95 % t interval, exact sign-flip p)\n")
        print("| arm | against | seeds | difference | 95 % interval | p |")
        print("|---|---|---|---|---|---|")
        for p in paired:
            low, high, mark = stats.clipped_points(p)
            print(f"| {p['arm']} | {p['against']} | {p['seeds']} | {100 * p['mean_diff']:+.1f} | "
                  f"[{low:+.1f}, {high:+.1f}]{mark} | {p['p']:.3f} |")
        if any(stats.clipped_points(p)[2] for p in paired):
            print(f"\n{stats.CLIPPED}")
    return done


def provenance_line(results: dict) -> str:
    """Where each arm's seeds ran, from their JSON (issue 40): CPU capability and precision,
    'unrecorded' for the files older than those fields; a paired arm whose seeds mix
    precisions is said to pool them."""
    parts, mixed = [], []
    for arm, by_seed in results.items():
        kinds = {}
        for seed, r in sorted(by_seed.items()):
            kind = (f"{r['cpu'].split(',')[0]} {r.get('precision', '?')}" if "cpu" in r
                    else "unrecorded")
            kinds.setdefault(kind, []).append(seed)
        parts.append(f"{arm}: " + "; ".join(f"{k} ({len(v)})" for k, v in kinds.items()))
        if len({k.split()[-1] for k in kinds if k != "unrecorded"}) > 1:
            mixed.append(arm)
    line = "where the seeds ran (CPU, precision; seeds): " + " | ".join(parts)
    return line + (f"\n**pools precisions**: {', '.join(mixed)} mix float32 and bf16 seeds"
                   if mixed else "")


def bay_table() -> dict:
    return study_table("bay")


DOSE_SEEDS = range(5)
"""the seeds every point of bay's dose curve has (docs/experiments/bay_dose.md)"""


def dose_arm(alpha: float) -> str:
    return "none" if alpha == 0 else f"max{alpha:g}"


STORED_SEEDS = range(10)
"""the seeds the bay study's own arms (alpha 0, 0.1675, 0.5) have; bay_dose.md shows their
ten-seed point beside the five-seed one"""


DOSE_ALPHAS = sorted({0.0, cors.PAPER_ALPHA, 0.5, *DOSE})
"""every point of the dose curve: the dose arms beside the bay study's own"""


def dose_results() -> dict:
    """{arm: {seed: result}} of every dose-curve arm under results/coop/bay/."""
    return finished(RESULTS / "bay", [dose_arm(a) for a in DOSE_ALPHAS])


def dose_success(done: dict, seeds=DOSE_SEEDS) -> tuple:
    """(alphas, {alpha: {seed: bay test success}}, the alphas with all of `seeds`): the dose
    curve's per-seed points of `dose_results()`."""
    alphas = DOSE_ALPHAS
    success = {a: {s: float(np.mean(done[dose_arm(a)][s]["test"]["bay"]["solved"]))
                   for s in seeds if s in done.get(dose_arm(a), {})} for a in alphas}
    return alphas, success, [a for a in alphas if len(success[a]) == len(seeds)]


def dose_point(values) -> tuple:
    """(mean, low, high) in %: the mean and its 95 % t interval clipped to [0, 100]."""
    v = [100 * x for x in values]
    mean = float(np.mean(v)) if v else float("nan")
    half = stats.t_half_width(v) if len(v) > 1 else float("nan")
    return mean, max(0.0, mean - half), min(100.0, mean + half)


def dose_figure(done: dict | None = None):
    """Bay's dose curve drawn (a matplotlib Figure, no pyplot: the caller's backend is left
    alone): per alpha the mean over seeds 0-4 with its clipped interval, every seed a grey
    dot; a point short of its five seeds is hollow; beside the bay study's own arms, their
    ten-seed point (a square). `done`: dose_results(), read here if not given."""
    from matplotlib.figure import Figure
    done = dose_results() if done is None else done
    alphas, success, complete = dose_success(done)
    _, success10, complete10 = dose_success(done, STORED_SEEDS)
    fig = Figure(figsize=(6.4, 3.6))
    ax = fig.subplots()
    for k, a in enumerate(complete10):
        mean, low, high = dose_point(success10[a].values())
        ax.errorbar([a + 0.02], [mean], yerr=[[mean - low], [high - mean]], fmt="s",
                    color="C1", capsize=3, label="seeds 0-9 (the bay study's arms)" if k == 0
                    else None)
    for a in alphas:
        v = [100 * success[a][s] for s in sorted(success[a])]
        if not v:
            continue
        mean, low, high = dose_point(success[a].values())
        ax.errorbar([a], [mean], yerr=[[mean - low], [high - mean]], fmt="o", color="C0",
                    mfc="C0" if a in complete else "white", capsize=4)
        ax.scatter([a] * len(v), v, s=12, color="0.5", zorder=3)
    ax.set(xlabel="α (Eq. 5)", ylabel="bay test success, %", ylim=(-5, 105),
           title="bay: success against α, seeds 0-4 (interval: 95 % t, clipped to 0-100)")
    if complete10:
        ax.legend(loc="lower right", fontsize=8)
    return fig


def bay_dose(figure=ROOT / "docs" / "bay_dose.png", write: bool = True) -> list:
    """Bay's dose curve (docs/experiments/bay_dose.md): test success per alpha over seeds
    0-4, each point's mean and 95 % t interval clipped to [0, 100] %, the paired differences
    its rule reads (alpha - 0, and 0.7 and 0.9 against 0.5). With `write`, writes
    results/coop_bay_dose.csv and the figure (`dose_figure`); a point short of its five
    seeds is drawn hollow and not read."""
    done = dose_results()
    alphas, success, complete = dose_success(done)
    _, success10, complete10 = dose_success(done, STORED_SEEDS)
    rows = [dict(alpha=a, arm=dose_arm(a), seed=s, success=v)
            for a in alphas for s, v in success[a].items()]
    if not rows:
        sys.exit("no dose-curve seed yet: python -m experiments.coop bay max0.05 --seeds 0")
    if write:
        run_folder.write_csv_atomic(RESULTS.parent / "coop_bay_dose.csv", rows[0], rows)
    print(provenance_line({arm: {s: r for s, r in by_seed.items() if s in DOSE_SEEDS}
                           for arm, by_seed in done.items()}) + "\n")
    print(f"bay, test success per alpha over seeds {DOSE_SEEDS.start}-{DOSE_SEEDS.stop - 1} "
          "(Eq. 5; alpha 0 is plain rewards)\n")
    print("| alpha | seeds | success per seed | mean ± 95 % t (clipped to 0-100) | seeds "
          f"{STORED_SEEDS.start}-{STORED_SEEDS.stop - 1}, the bay study's arms |")
    print("|---|---|---|---|---|")
    for a in alphas:
        v = [100 * success[a][s] for s in sorted(success[a])]
        mean, low, high = dose_point(success[a].values())
        ten = ("{:.1f} [{:.1f}, {:.1f}]".format(*dose_point(success10[a].values()))
               if a in complete10 else "")
        print(f"| {a:g} | {len(v)} | " + " ".join(f"{x:.1f}" for x in v) + f" | {mean:.1f} "
              f"[{low:.1f}, {high:.1f}]" + ("" if a in complete else " (not read)") +
              f" | {ten} |")
    print("\npaired over seeds 0-4 (95 % t interval, exact sign-flip p); read only where both "
          "arms have their five seeds\n")
    print("| arm | against | difference | 95 % interval | p |")
    print("|---|---|---|---|---|")
    pairs = [(a, 0.0) for a in alphas if a] + [(a, 0.5) for a in (0.7, 0.9)]
    for a, b in pairs:
        if a in complete and b in complete:
            p = stats.paired_seeds([success[b][s] for s in DOSE_SEEDS],
                                   [success[a][s] for s in DOSE_SEEDS])
            low, high, mark = stats.clipped_points(p)
            print(f"| {dose_arm(a)} | {dose_arm(b)} | {100 * p['mean_diff']:+.1f} | "
                  f"[{low:+.1f}, {high:+.1f}]{mark} | {p['p']:.3f} |")
    if write:
        fig = dose_figure(done)
        run_folder.replace_atomic(figure, lambda tmp: fig.savefig(tmp, format="png", dpi=100,
                                                                  bbox_inches="tight"))
    return rows


def pilot(arm: str, seed: int, name: str = "pilot", flags=()):
    """The recipe tried on `arm` (a seed outside the comparison's), validation log only."""
    train_run(RECIPE + ARMS[arm] + list(flags) + ["--seed", str(seed)],
              ROOT / "runs" / "coop_pilots" / f"{name}_{arm}_s{seed}",
              RESULTS / "pilots" / f"{name}_{arm}_s{seed}.csv")


def fresh(arm: str, seed: int, instances_seed: int = 4):
    """The policy of (arm, seed) on instances of the same maps that no run has seen (drawn
    from `instances_seed`, no split's seed), with how many of them per map coincide with a
    training instance (a short corridor has few distinct starts and goals)."""
    claim(RESULTS / f"{arm}_s{seed}_fresh.json")
    net = small_map_policy(RESULTS / "policies" / f"{arm}_s{seed}.pt")
    count = coop_maps.SPLITS["test"][1]
    in_train_by_map = {name: in_train(name, *coop_maps.instances(name, count, instances_seed))
                       for name in coop_maps.NAMES}
    result = dict(arm=arm, seed=seed, instances_seed=instances_seed, in_train=in_train_by_map,
                  fresh=play(net, seed=instances_seed))
    run_folder.write_text_atomic(RESULTS / f"{arm}_s{seed}_fresh.json", json.dumps(result))


def finished(folder=None, arms=MIXTURE_ARMS) -> dict:
    """{arm: {seed: result}} of every ARM_sSEED.json in `folder` (results/coop/)."""
    folder, out = RESULTS if folder is None else folder, {}
    for arm in arms:
        for path in sorted(folder.glob(f"{arm}_s*.json")):
            seed = path.stem[len(arm) + 2:]
            if seed.isdigit():
                out.setdefault(arm, {})[int(seed)] = run_folder.read_json(path)
    return out


def per_seed(result: dict, refs: dict, part: str = "test") -> dict:
    """One seed's numbers: success and average steps per map, their means over the maps,
    and on the give-way maps the share of solved episodes where the agent that should
    give way did (instances where both choices are optimal left out)."""
    row = {}
    for name, r in result[part].items():
        row[f"{name}_success"] = float(np.mean(r["solved"]))
        row[f"{name}_steps"] = float(np.mean(r["steps"]))
        if name in coop_maps.GIVE_WAY and part == "test":
            pairs = [(g, s) for g, s, ok in zip(r["gave_way"], refs[name]["should_give_way"],
                                                r["solved"]) if ok and s is not None]
            row[f"{name}_right_agent"] = (float(np.mean([g == s for g, s in pairs]))
                                          if pairs else float("nan"))
    row["mean_success"] = float(np.mean([row[f"{n}_success"] for n in coop_maps.NAMES]))
    row["mean_steps"] = float(np.mean([row[f"{n}_steps"] for n in coop_maps.NAMES]))
    return row


def updates_to(arm: str, seed: int, threshold: float = THRESHOLD, logs=None):
    """(updates, minutes) at the first validation where the mean success over the maps
    reaches `threshold`; (None, None) if never. `logs`: the folder (results/coop/logs/)."""
    log = run_folder.read_log((RESULTS / "logs" if logs is None else logs) / f"{arm}_s{seed}.csv")
    keys = [k for k in run_folder.validation_agents(log)]
    mean = np.mean([log[f"val{k}_success"] for k in keys], axis=0)
    hit = np.flatnonzero(np.isfinite(mean) & (mean >= threshold))
    if not len(hit):
        return None, None
    return int(log["update"][hit[0]]), float(log["wall_s"][hit[0]] / 60)


def run_minutes(arm: str, seed: int) -> float:
    """The wall-clock minutes of one comparison run, from its validation log's last row."""
    return float(run_folder.read_log(RESULTS / "logs" / f"{arm}_s{seed}.csv")["wall_s"][-1] / 60)


def exploring_success(name: str, arm: str, seed: int, upto: int = 200) -> float:
    """The exploring actors' success early in one study run: the mean of its log's `success`
    column (episodes solved among those ended in each 25-update row) up to update `upto`,
    rows without an ended episode left out; nan if there are none."""
    log = run_folder.read_log(RESULTS / name / "logs" / f"{arm}_s{seed}.csv")
    rows = (log["update"] <= upto) & np.isfinite(log["success"])
    return float(log["success"][rows].mean()) if rows.any() else float("nan")


OUT_OF_RANGE = ("* the t interval leaves 0-100 %: with few seeds, or seeds at the floor or "
                "the ceiling, it is no summary; read the seeds")
"""the footnote of a table with a starred cell (`interval`)"""


def interval(values, scale: float = 1.0, unit: str | None = None) -> str:
    """mean ± 95 % t half-width over seeds; with `unit`, times `scale` to one decimal. A
    share in % whose interval leaves 0-100 is starred (OUT_OF_RANGE says why)."""
    values = scale * np.asarray([v for v in values if np.isfinite(v)], float)
    spec = ".3f" if unit is None else ".1f"
    suffix = f" {unit}" if unit else ""
    if len(values) < 2:
        return f"{values.mean():{spec}}{suffix}" if len(values) else "-"
    mean, half = values.mean(), stats.t_half_width(values)
    star = "*" if unit == "%" and (mean - half < -1e-9 or mean + half > 100 + 1e-9) else ""
    return f"{mean:{spec}} ± {half:{spec}}{suffix}{star}"


def verdict(ci_low: float, ci_high: float) -> str:
    """mixture.md's rule, stated before the runs, on the primary comparison's 95 % interval."""
    if ci_low > 0:
        return "CoRS helps"
    if ci_high < 0:
        return "CoRS hurts"
    return "no difference this design can detect"


def read_primary(numbers: dict) -> str:
    """The primary comparison (PRIMARY, the seven-map mean success on the test split, paired
    by seed) in one line: read under mixture.md's rule once READ_AT seeds are in, not before."""
    shaped, against = PRIMARY
    common = sorted(set(numbers.get(shaped, {})) & set(numbers.get(against, {})))
    if len(common) < READ_AT:
        return (f"primary comparison ({shaped} - {against}): {len(common)} of the {READ_AT} "
                "paired seeds it is read at are in; not read yet")
    p = stats.paired_seeds([numbers[against][s]["mean_success"] for s in common],
                           [numbers[shaped][s]["mean_success"] for s in common])
    half = (p["ci_high"] - p["ci_low"]) / 2
    return (f"primary comparison ({shaped} - {against}, seeds {','.join(map(str, common))}): "
            f"{100 * p['mean_diff']:+.1f} points, 95 % interval "
            f"[{100 * p['ci_low']:+.1f}, {100 * p['ci_high']:+.1f}], sign-flip p = {p['p']:.3f}, "
            f"half-width {100 * half:.1f} points: **{verdict(p['ci_low'], p['ci_high'])}** "
            "(mixture.md's rule)")


def agreement(test: dict, fresh: dict, names) -> dict:
    """One policy's mean success over maps `names` on its test split and on fresh instances
    ({map: {"solved": [...]}} each), their difference and its 95 % half-width from the two
    samples' binomial errors, map by map (a mean over maps is a stratified mean; mixture.md:
    they must agree within it), and the fresh episodes."""
    a, b = ([np.asarray(part[n]["solved"], float) for n in names] for part in (test, fresh))
    var = sum(x.mean() * (1 - x.mean()) / len(x) for x in a + b)
    p1, p2 = float(np.mean([x.mean() for x in a])), float(np.mean([x.mean() for x in b]))
    half = float(1.96 * np.sqrt(var) / len(names))
    return dict(test=p1, fresh=p2, difference=p2 - p1, half=half,
                agree=abs(p2 - p1) <= half, episodes=sum(len(x) for x in b))


def fresh_table(done: dict) -> list:
    """Each mixture `fresh` result beside its seed's test split (`agreement` over the seven
    maps), with how many fresh instances are also in the train split."""
    rows = []
    for path in sorted(RESULTS.glob("*_fresh.json")):
        f = run_folder.read_json(path)
        test = done.get(f["arm"], {}).get(f["seed"])
        if test is not None:
            rows.append(dict(arm=f["arm"], seed=f["seed"], instances_seed=f["instances_seed"],
                             in_train=sum(f["in_train"].values()),
                             **agreement(test["test"], f["fresh"], coop_maps.NAMES)))
    return rows


def table():
    done = finished()
    if not done:
        sys.exit("no finished seed yet: python -m experiments.coop run none --seeds 0")
    refs = load_references()
    numbers = {arm: {s: per_seed(results[s], refs) for s in sorted(results)}
               for arm, results in done.items()}
    rows, paired = [], []
    for arm, by_seed in numbers.items():
        for s, row in by_seed.items():
            reach = updates_to(arm, s)
            rows.append(dict(arm=arm, seed=s, **row, updates_to=reach[0] or "",
                             minutes_to=round(reach[1], 2) if reach[1] else "",
                             minutes=round(run_minutes(arm, s), 3)))
        if arm != "none" and "none" in numbers:
            common = sorted(set(by_seed) & set(numbers["none"]))
            if len(common) >= 2:
                for key in ["mean_success", "mean_steps"] + [f"{n}_success"
                                                             for n in coop_maps.NAMES]:
                    p = stats.paired_seeds([numbers["none"][s][key] for s in common],
                                           [by_seed[s][key] for s in common])
                    paired.append(dict(arm=arm, against="none", measure=key, **p))
    run_folder.write_csv_atomic(RESULTS.parent / "coop.csv", rows[0], rows)
    if paired:
        run_folder.write_csv_atomic(RESULTS.parent / "coop_paired.csv", paired[0], paired)
    names = coop_maps.NAMES
    print("success on the test split, mean over seeds ± 95 % t interval (seeds)\n")
    print("| arm | seeds | " + " | ".join(names) + " | mean |")
    print("|---|---|" + "---|" * (len(names) + 1))
    for arm in done:
        arm_rows = [r for r in rows if r["arm"] == arm]
        cells = [interval([r[f"{n}_success"] for r in arm_rows]) for n in names]
        print(f"| {arm} | {len(arm_rows)} | " + " | ".join(cells)
              + f" | {interval([r['mean_success'] for r in arm_rows])} |")
    for policy in ("greedy", "pibt"):
        print(f"| *{policy}* | - | " + " | ".join(f"{refs[n][policy]['success']:.3f}"
                                                  for n in names) + " | |")
    print(f"\naverage steps (a failure counts the {STEPS}-step limit); optimum or lower bound "
          "below\n")
    print("| arm | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    for arm in done:
        arm_rows = [r for r in rows if r["arm"] == arm]
        print(f"| {arm} | " + " | ".join(interval([r[f"{n}_steps"] for r in arm_rows])
                                         for n in names) + " |")
    print("| *optimum / lower bound* | " + " | ".join(
        f"{refs[n]['optimal_makespan']:.2f}" if "optimal_makespan" in refs[n]
        else f"≥ {refs[n]['lower_bound']:.2f}" for n in names) + " |")
    print("\nthe right agent gives way (share of solved episodes where one choice is optimal)\n")
    ways = list(coop_maps.GIVE_WAY)
    print("| arm | " + " | ".join(ways) + f" | updates to {THRESHOLD:.0%} validation |")
    print("|---|" + "---|" * (len(ways) + 1))
    for arm in done:
        arm_rows = [r for r in rows if r["arm"] == arm]
        reached = [r["updates_to"] for r in arm_rows if r["updates_to"] != ""]
        print(f"| {arm} | " + " | ".join(interval([r[f"{n}_right_agent"] for r in arm_rows])
                                         for n in ways)
              + f" | {len(reached)}/{len(arm_rows)} seeds, median "
                f"{np.median(reached) if reached else '-'} |")
    if paired:
        shaped, against = PRIMARY
        primary = len(set(done.get(shaped, {})) & set(done.get(against, {})))
        print("\npaired over seeds, arm - none (95 % t interval, exact sign-flip p); "
              f"mixture.md reads it once {READ_AT} seeds of {shaped} and {against} are in "
              f"({primary} so far)\n")
        print("| arm | measure | seeds | difference | 95 % interval | p |")
        print("|---|---|---|---|---|---|")
        for p in paired:
            if p["measure"] in ("mean_success", "mean_steps"):
                print(f"| {p['arm']} | {p['measure']} | {p['seeds']} | {p['mean_diff']:+.3f} | "
                      f"[{p['ci_low']:+.3f}, {p['ci_high']:+.3f}] | {p['p']:.3f} |")
        print("\nper map, paired over seeds: arm - none, success in points, 95 % t interval "
              "(secondary, uncorrected)\n")
        print("| arm | seeds | " + " | ".join(names) + " |")
        print("|---|---|" + "---|" * len(names))
        by = {(p["arm"], p["measure"]): p for p in paired}
        for arm in dict.fromkeys(p["arm"] for p in paired):
            cells = [by[arm, f"{n}_success"] for n in names]
            print(f"| {arm} | {cells[0]['seeds']} | " + " | ".join(
                f"{100 * c['mean_diff']:+.1f} [{100 * c['ci_low']:+.1f}, {100 * c['ci_high']:+.1f}]"
                for c in cells) + " |")
    print("\n" + read_primary(numbers))
    print("\n" + provenance_line(done))
    fresh_rows = fresh_table(done)
    if fresh_rows:
        print("\nthe same policies on fresh instances of the seven maps (`fresh`), against the "
              "test split: the seven-map mean success\n")
        print("| arm | seed | test | fresh (instances seed) | difference ± 95 % (binomial, "
              "map by map) | agree | fresh instances also in train |")
        print("|---|---|---|---|---|---|---|")
        for f in fresh_rows:
            print(f"| {f['arm']} | {f['seed']} | {100 * f['test']:.1f} % | {100 * f['fresh']:.1f} % "
                  f"({f['instances_seed']}) | {100 * f['difference']:+.1f} ± {100 * f['half']:.1f} | "
                  f"{'yes' if f['agree'] else 'no'} | {f['in_train']} of {f['episodes']} |")
    print("\nper seed: the seven-map mean success on the test split (bay / pocket), %, and the "
          "runs' minutes\n")
    print("| seed | " + " | ".join(f"`{arm}`" for arm in MIXTURE_ARMS) + " | minutes a run |")
    print("|---|" + "---|" * (len(MIXTURE_ARMS) + 1))
    at = {(r["arm"], r["seed"]): r for r in rows}
    for seed in sorted({r["seed"] for r in rows}):
        runs = [at.get((arm, seed)) for arm in MIXTURE_ARMS]
        cells = [f"{100 * r['mean_success']:.1f} ({100 * r['bay_success']:.1f} / "
                 f"{100 * r['pocket_success']:.1f})" if r else "–" for r in runs]
        minutes = [r["minutes"] for r in runs if r]
        print(f"| {seed} | " + " | ".join(cells) + f" | {min(minutes):.1f}–{max(minutes):.1f} |")


def main(argv: list):
    studies = [f"{m}{part}" for m in STUDIES for part in ("", "-fresh", "-table")]
    if argv[:1] == ["bay-dose"]:
        no_arguments(argv[1:], "bay-dose")
        return bay_dose()
    if not argv or argv[0] not in ["references", "run", "fresh", "replay", "table", "pilot"] + studies:
        usage(__doc__, argv, "experiments.coop", None)
    study, _, part = argv[0].partition("-") if argv[0] in studies else (None, "", "")
    if argv[0] in ("references", "table") or part == "table":
        no_arguments(argv[1:], argv[0])
    if argv[0] == "references":
        refs = references()
        for name, r in refs.items():
            print(f"{name:7} greedy {r['greedy']['success']:.3f}  pibt {r['pibt']['success']:.3f}"
                  f"  optimum {r.get('optimal_makespan', float('nan')):.2f}"
                  f"  lower bound {r['lower_bound']:.2f}")
        return
    if argv[0] == "table":
        return table()
    if part == "table":
        return study_table(study)
    name, rest, extra = "pilot", argv[1:], []
    if "--" in rest:
        if argv[0] != "pilot":
            raise ValueError("train.py flags after -- are for `pilot` only: the comparison's "
                             "runs use coop.RECIPE as stated")
        at = rest.index("--")
        rest, extra = rest[:at], rest[at + 1:]
    rest, given = take_option(rest, "--name")
    if given is not None:
        if argv[0] != "pilot" or not given:
            raise ValueError("--name NAME is for `pilot` only, and needs a value")
        name = plain_name(given)
    names, seeds = split_seeds(rest)
    distinct(names)
    allowed = STUDIES[study] if study else ARMS if argv[0] == "pilot" else MIXTURE_ARMS
    unknown = [n for n in names if n not in allowed]
    if unknown or not names:
        raise ValueError(f"unknown or no arms {unknown}; choose from {list(allowed)}")
    for seed in seeds:                    # seed by seed: every arm of a seed before the next
        for arm in names:
            if argv[0] == "pilot":
                pilot(arm, seed, name, extra)
            elif study:
                (study_fresh if part == "fresh" else run_study)(study, arm, seed)
            else:
                {"run": run, "fresh": fresh, "replay": replay}[argv[0]](arm, seed)


if __name__ == "__main__":
    cli(main)
