"""Notebook 03, the results: its tables and figures. notebooks/03_results.ipynb calls these,
one call a cell (`import lessons_03 as lessons`); the method lives in the project's
modules, this file only runs them on the notebook's examples, prints their numbers and
draws them. The drawing pieces the notebooks share are lessons_shared.py's; the stored
pictures' command is lessons.py."""
from __future__ import annotations

import numpy as np
from matplotlib.patches import FancyArrowPatch
from matplotlib.ticker import MaxNLocator, NullLocator

# lessons_shared first: it puts the repository on sys.path
from lessons_shared import ROOT, plt, markdown
import cors
import env
import run_folder


COLOURS = {"DHC": "tab:grey", "CoRS-DHC": "tab:blue", "CoRS-DHC, Eq. 2": "tab:red",
           "DCC": "tab:green", "PRIMAL": "tab:purple", "ODrM*": "black", "greedy": "tab:orange"}


def compare_text() -> str:
    """What `python -m experiments.cors_vs_dhc compare` prints, without writing its CSV."""
    import contextlib
    import io

    from experiments import cors_vs_dhc
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        cors_vs_dhc.compare(write=False)
    return printed.getvalue()


def our_results(size: int) -> list:
    """[(label, colour, [{agents: row} per seed])]: each arm's seeds on 40x40
    (their best seed on 80x80), then the greedy follower."""
    from experiments import cors_vs_dhc as cmp
    seeds = cmp.seeds_by_arm()
    if size == 40:
        ours = [(f"ours: {cmp.NAMES[a]} ({len(s)} seeds)", COLOURS[cmp.NAMES[a]],
                 [cmp.load(f"{a}_s{seed}") for seed in s]) for a, s in seeds.items()]
    else:
        ours = [(f"ours: {cmp.NAMES[a]} (best seed)", COLOURS[cmp.NAMES[a]], [cmp.load(f"{a}_best", size)])
                for a in seeds if (cmp.RESULTS / f"{a}_best_{size}x{size}.json").is_file()]
    return ours + [("greedy follower", COLOURS["greedy"], [cmp.load("greedy", size)])]


def by_agents(results: list, key: str) -> tuple:
    """results: one {agents: row} per seed -> (agents, values (agents, seeds))."""
    n = sorted(results[0])
    return np.array(n), np.array([[r[a][key] for r in results] for a in n])


def results_figure(size: int, ours: list, paper: dict):
    """Success and average steps against the number of agents: the paper's
    rows dashed, ours solid (the band spans the seeds), the lower bound
    dotted; the legend outside, clear of the curves."""
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.6))
    for ax, key, k in zip(axes, ("success", "average_steps"), (0, 1)):
        for name, table in paper[str(size)].items():
            ax.plot([int(a) for a in table], [v[k] for v in table.values()], "--", marker=".",
                    alpha=0.5, color=COLOURS[name], label=f"paper: {name}")
        for j, (label, colour, results) in enumerate(ours):
            n, v = by_agents(results, key)
            v = 100 * v if key == "success" else v
            wide = dict(lw=5, marker="s", ms=8) if j == 0 else dict(lw=2.5, marker="o")
            ax.plot(n, v.mean(1), "-", color=colour, label=label, **wide)   # the first, wide, shows under the next
            if v.shape[1] > 1:
                ax.fill_between(n, v.min(1), v.max(1), color=colour, alpha=0.2)
        if key == "average_steps":
            n, bound = by_agents(ours[-1][2], "lower_bound")
            ax.plot(n, bound[:, 0], ":", color="k", label="lower bound")
        ax.set_xscale("log", base=2)
        ax.set_xticks(n, [str(x) for x in n])
        ax.xaxis.set_minor_locator(NullLocator())
        ax.set(xlabel="agents", ylabel="success %" if key == "success" else "average steps",
               title=f"{size}x{size}")
    handles, labels = axes[1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=9)
    fig.tight_layout()
    return fig


def paired_figure():
    """Per seed and 40x40 set: CoRS-DHC's mean steps minus DHC's on the same
    instances, with its 95 % interval."""
    from experiments import cors_vs_dhc as cmp
    from experiments.stats import paired
    seeds = cmp.seeds_by_arm()
    common = [s for s in seeds["max"] if s in seeds["none"]]
    agents = sorted(cmp.load(f"none_s{common[0]}"))
    fig, ax = plt.subplots(figsize=(8.5, 3.8))
    for j, s in enumerate(common):
        p = [paired(cmp.load(f"none_s{s}")[n], cmp.load(f"max_s{s}")[n]) for n in agents]
        x = np.arange(len(agents)) + (j - (len(common) - 1) / 2) * 0.12
        ax.errorbar(x, [q["steps_diff"] for q in p], yerr=[q["steps_diff_ci"] for q in p],
                    fmt="o", capsize=3, label=f"seed {s}")
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xticks(range(len(agents)), [f"{n} agents" for n in agents])
    ax.set_ylabel("steps, CoRS-DHC - DHC")
    ax.set_title("40x40, paired on the same instances")
    ax.legend(fontsize=9, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    return fig


def alpha_table(rows: list):
    """results/alpha_tuning.csv's rows as a markdown table."""
    head = list(rows[0])
    return markdown("\n".join(["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
                              + ["| " + " | ".join(r[h] for h in head) + " |" for r in rows]))


def alpha_figure(rows: list):
    """The alpha search: alpha per iteration (the last point is the next alpha)
    beside the paper's final value; J(alpha) and J(alpha + u) per iteration."""
    it = np.array([int(r["iteration"]) for r in rows])
    alpha = np.array([float(r["alpha"]) for r in rows] + [float(rows[-1]["next_alpha"])])
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12.5, 3.8))
    a1.plot(np.arange(len(alpha)), alpha, "-o", label="ours")
    a1.axhline(cors.PAPER_ALPHA, ls="--", color="tab:blue", label="paper's final alpha, 0.1675")
    a1.set(xlabel="iteration", ylabel="alpha")
    a1.legend(fontsize=9, loc="lower right")
    a2.plot(it, [float(r["J_alpha"]) for r in rows], "-o", label="J(alpha)")
    a2.plot(it, [float(r["J_alpha_u"]) for r in rows], "s", label="J(alpha + u)")
    a2.set(xlabel="iteration", ylabel="raw return per agent (validation)")
    a2.legend(fontsize=9, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    for ax in (a1, a2):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    fig.tight_layout()
    return fig


# The gridlock of notebook 03, part 5 (and of docs/dhc_vs_cors.gif)
GRIDLOCK = dict(instances="testsets/40x40_8agents.npz", index=5,
                policies={"DHC": "checkpoints/dhc.pt", "CoRS-DHC": "checkpoints/cors_dhc.pt"},
                window=((8, 20), (3, 17)))          # rows 8-19, columns 3-16 of the 40x40 map


KEY = ("disc: an agent at that step; square: its goal; line: its trail so far; "
       "dashed arrow: towards a goal outside the window")


def gridlock_runs(instances=GRIDLOCK["instances"], index=GRIDLOCK["index"],
                  policies=GRIDLOCK["policies"], precision: str = "auto") -> dict:
    """Each policy ({name: policy file}) on one instance with the test
    protocol (evaluate.run_envs, recorded): {name: (positions (T+1, n, 2), the env)}."""
    import evaluate
    import model
    maps, starts, goals = env.load_instances(ROOT / instances)
    runs = {}
    for name, path in policies.items():
        net, _ = model.load_policy(ROOT / path, precision=precision)
        episode = evaluate.make_envs([maps[index]], [starts[index]], [goals[index]],
                                     env.step_limit(maps.shape[1]))[0]
        rollout = evaluate.run_envs([episode], net, record=True)
        runs[name] = (np.array([p[0] for p in rollout.positions]), episode)
    return runs


def print_gridlock(runs: dict):
    """Each run's length and outcome; for the first (DHC), the agents that
    never reach their goals and the step at which each last moved."""
    for name, (trace, episode) in runs.items():
        arrived = (trace[-1] == episode.goals).all(1)
        print(f"{name:<9} steps {len(trace) - 1}, solved {bool(arrived.all())}, "
              f"agents on their goal at the end {100 * arrived.mean():.1f} %")
    trace, episode = next(iter(runs.values()))
    stuck = np.flatnonzero(~(trace[-1] == episode.goals).all(1))
    moved = np.abs(np.diff(trace, axis=0)).sum(-1) > 0                   # (T, n)
    last = {int(i): int(np.flatnonzero(moved[:, i])[-1]) + 1 if moved[:, i].any() else 0
            for i in stuck}
    print(f"{next(iter(runs))}: agents {stuck.tolist()} never reach their goals; "
          f"their last moves at steps {last}")


def draw_window(ax, episode, trace, t: int, window, title: str):
    """One state of a big map, cropped to `window` ((row0, row1), (col0, col1)):
    obstacles, each agent's trail up to step t, its disc at step t with its
    number, its goal square; an agent in the window whose goal lies outside
    gets a dashed arrow towards it. Colours as env.render's."""
    (r0, r1), (c0, c1) = window
    colours = env.agent_colours(episode.num_agents)
    ax.imshow(episode.obstacles[r0:r1, c0:c1], cmap="Greys", vmin=0, vmax=1.4,
              interpolation="nearest", extent=(c0 - 0.5, c1 - 0.5, r1 - 0.5, r0 - 0.5))
    inside = lambda r, c: r0 <= r < r1 and c0 <= c < c1           # noqa: E731
    t = min(t, len(trace) - 1)
    for i in range(episode.num_agents):
        ax.plot(trace[:t + 1, i, 1], trace[:t + 1, i, 0], "-", color=colours[i], lw=3, alpha=0.45)
        (r, c), (gr, gc) = trace[t, i], episode.goals[i]
        ax.add_patch(plt.Rectangle((gc - 0.4, gr - 0.4), 0.8, 0.8, fill=False, ec=colours[i], lw=2))
        if not inside(r, c):
            continue
        ax.add_patch(plt.Circle((c, r), 0.4, color=colours[i], zorder=3))
        ax.text(c, r, str(i), ha="center", va="center", color="white", fontsize=9, weight="bold",
                zorder=4)
        if not inside(gr, gc) and (r, c) != (gr, gc):
            d = np.array([gr - r, gc - c], float)
            d /= np.abs(d).max()
            ax.add_patch(FancyArrowPatch((c + 0.45 * d[1], r + 0.45 * d[0]),
                                         (c + 1.6 * d[1], r + 1.6 * d[0]), arrowstyle="-|>",
                                         mutation_scale=12, color=colours[i], lw=1.5, ls="--",
                                         zorder=3))
    ax.set_xlim(c0 - 0.5, c1 - 0.5)
    ax.set_ylim(r1 - 0.5, r0 - 0.5)
    ax.set_xticks(np.arange(c0 - 0.5, c1, 1), minor=True)
    ax.set_yticks(np.arange(r0 - 0.5, r1, 1), minor=True)
    ax.grid(which="minor", color="lightgrey", lw=0.8)
    ax.tick_params(which="both", length=0, labelbottom=False, labelleft=False)
    ax.set_title(title, fontsize=10)


def status(trace, episode, t: int) -> str:
    """"t = 14", and at the episode's last step whether it was solved."""
    last = len(trace) - 1
    if t < last:
        return f"t = {t}"
    return f"t = {last}, " + ("solved" if (trace[last] == episode.goals).all() else "unsolved")


def gridlock_figure(runs: dict, times, window=GRIDLOCK["window"]):
    """A row of snapshots per policy, one column per step in `times`."""
    fig, axes = plt.subplots(len(runs), len(times), figsize=(3.6 * len(times), 3.4 * len(runs)),
                             squeeze=False, layout="constrained")
    for row, (name, (trace, episode)) in zip(axes, runs.items()):
        for ax, t in zip(row, times):
            draw_window(ax, episode, trace, t, window, f"{name}, {status(trace, episode, t)}")
    (r0, r1), (c0, c1) = window
    fig.suptitle(f"rows {r0}-{r1 - 1}, columns {c0}-{c1 - 1} of the 40x40 map", fontsize=11)
    fig.supxlabel(KEY, fontsize=9)
    return fig


def gridlock_gif(out, runs: dict, window=GRIDLOCK["window"], until: int = 40, hold: int = 12,
                 fps: int = 4):
    """The window under each policy side by side, steps 0..`until`, then each
    episode's last step held for `hold` frames."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.2 * len(runs), 4.5), layout="constrained")
    axes = fig.subplots(1, len(runs))
    fig.supxlabel(KEY, fontsize=8)
    (r0, r1), (c0, c1) = window
    frames = list(range(until + 1)) + [10 ** 6] * hold          # 10**6: each run's last step

    def draw(t):
        for ax, (name, (trace, episode)) in zip(axes, runs.items()):
            ax.clear()
            draw_window(ax, episode, trace, t, window, f"{name}: {status(trace, episode, t)}")
        fig.suptitle(f"40x40 test instance 5 (8 agents): rows {r0}-{r1 - 1}, "
                     f"columns {c0}-{c1 - 1}", fontsize=10)
        return list(axes)

    run_folder.replace_atomic(out, lambda tmp: FuncAnimation(fig, draw, frames=frames).save(
        tmp, writer=PillowWriter(fps=fps), dpi=100), what="gif")
