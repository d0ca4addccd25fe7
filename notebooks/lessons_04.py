"""Notebook 04, the cooperation benchmark: its tables and figures.
notebooks/04_cooperation.ipynb calls these, one call a cell (`import lessons_04 as
lessons`); the method lives in the project's modules, this file only runs them on the
notebook's examples, prints their numbers and draws them. The drawing pieces the notebooks
share are lessons_shared.py's."""
from __future__ import annotations

import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

# lessons_shared first: it puts the repository on sys.path
from lessons_shared import ROOT, markdown, plt  # noqa: F401 -- markdown: notebook 04's
import env
import run_folder


def coop_maps_figure(split: str = "test", index: int = 0):
    """Every benchmark map with instance `index` of its `split`: discs the starts, squares
    the goals, hatched the cells that tell who gave way (the side cell of bay and pocket,
    the doorway of door)."""
    import env
    from experiments import coop_maps
    fig, axes = plt.subplots(2, 4, figsize=(13, 7))
    axes = axes.ravel()
    axes[-1].axis("off")
    for ax, name in zip(axes, coop_maps.NAMES):
        maps, starts, goals = env.load_instances(coop_maps.split_path(split, name))
        episode = env.GridEnv(maps[index], starts[index], goals[index])
        env.render(episode, ax, title=name)
        if name in coop_maps.DRAWN:
            for r, c in coop_maps.drawn(name)[1]:
                ax.add_patch(plt.Rectangle((c - 0.5, r - 0.5), 1, 1, fill=False, hatch="///",
                                           ec="tab:red", lw=0))
    axes[-1].legend(handles=[Patch(fill=False, hatch="///", ec="tab:red", lw=0,
                                   label="bay, pocket: the side cell; door: the doorway"),
                             Line2D([], [], marker="o", ls="", color="tab:blue", ms=10,
                                    label="an agent at its start (its number)"),
                             Line2D([], [], marker="s", ls="", mfc="none", mec="tab:blue", ms=10,
                                    label="its goal (same colour)")],
                    loc="center", fontsize=10, frameon=False)
    fig.tight_layout()
    return fig


def corridor_choice(name: str, positions, goals, pushes: int, alphas=(0.0, 0.1675, 0.5),
                    aside: int = 1) -> str:
    """Agent 0 blocking agent 1's way (under the corridor's bay or pocket, or in the door):
    agent 0's one-step shaped reward (Eq. 1) for staying or giving way (action `aside`, up
    by default), agent 1 waiting or pushing into it (action `pushes`), under each term and
    alpha. A markdown table."""
    import cors
    import env
    from experiments import coop_maps
    grid, _ = coop_maps.drawn(name)
    state = env.GridEnv(grid, positions, goals)
    eq5 = cors.max_neighbour_table(state)[0]                     # agent 0's Eq. 5 term per action
    lines = ["| agent 0 | agent 1 | own reward r⁰ | r¹ | Eq. 5 term | "
             + " | ".join(f"α = {a:g}: Eq. 2 / Eq. 5" for a in alphas) + " |",
             "|---|---|---|---|---|" + "---|" * len(alphas)]
    for a0 in (0, aside):
        for a1 in (0, pushes):
            nxt, hit = env.step_positions(grid, state.positions, [a0, a1])
            r = env.step_rewards(state.rewards, state.dist, state.positions, nxt,
                                 np.array([a0, a1]), hit, state.goals)
            cells = [f"{(1 - a) * r[0] + a * r[1]:+.4f} / {(1 - a) * r[0] + a * eq5[a0]:+.4f}"
                     for a in alphas]
            lines.append(f"| {env.ACTIONS[a0]} | {'wait' if a1 == 0 else 'push ' + env.ACTIONS[a1]} | "
                         f"{r[0]:+.3f} | {r[1]:+.3f} | {eq5[a0]:+.3f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def bay_choice(alphas=(0.0, 0.1675, 0.5)) -> str:
    """`bay`: agent 0 on its goal under the bay, agent 1 just left of it going right."""
    return corridor_choice("bay", [(1, 5), (1, 4)], [(1, 5), (1, 10)], 4, alphas)


def pocket_choice(alphas=(0.0, 0.1675, 0.5)) -> str:
    """`pocket`: agent 0 under the pocket going right, agent 1 just right of it going left;
    neither is on its goal (docs/experiments/pocket.md)."""
    return corridor_choice("pocket", [(1, 5), (1, 6)], [(1, 10), (1, 0)], 3, alphas)


def door_choice(alphas=(0.0, 0.1675, 0.5)) -> str:
    """`door`: agent 0 in the door going to the right room, agent 1 just right of it going
    to the left room; giving way is agent 0 stepping back left (docs/experiments/door.md)."""
    return corridor_choice("door", [(2, 4), (2, 5)], [(2, 8), (2, 0)], 3, alphas, aside=3)


BAY_EPISODE = dict(policies={"α = 0 (none)": "results/coop/pilots/bay6_none_s100.pt",
                             "α = 0.5 (Eq. 5)": "results/coop/pilots/bay6_max0.5_s100.pt"},
                   split="test", index=4, frames=(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 12))
"""notebook 04's bay episode: the sixth pilot's two arms after 1200 updates on bay (same
seed, start and instance stream; only the reward differs), on a test instance, PIBT beside"""


def recorded_episode(grid, starts, goals, player) -> tuple:
    """One instance played greedily by `player` (a network, or "pibt") for coop.STEPS: its
    positions step by step (T+1, n, 2), solved, steps."""
    import evaluate
    from experiments import coop
    r = evaluate.run_envs(evaluate.make_envs(grid[None], starts[None], goals[None], coop.STEPS),
                          player, record=True)
    return np.stack(r.positions)[:, 0], bool(r.solved[0]), int(r.steps[0])


def episode_column(column, grid, goals, trail, frames, fontsize: int):
    """One episode drawn down `column` (a column of axes), a frame per step of `frames`
    (past its end, its last state), each labelled t = step."""
    for ax, t in zip(column, frames):
        env.render(env.GridEnv(grid, trail[min(t, len(trail) - 1)], goals), ax, title="")
        ax.set_ylabel(f"t = {t}", rotation=0, ha="right", va="center", fontsize=fontsize)


def bay_episodes(policies=None, split=BAY_EPISODE["split"], index=BAY_EPISODE["index"],
                 frames=BAY_EPISODE["frames"]):
    """One `bay` instance played greedily by each policy ({label: policy file}) and by PIBT:
    one row of frames each, at the steps `frames`. Returns (figure, {label: (solved, steps,
    agent 0's cells)})."""
    from experiments import coop, coop_maps
    from experiments.runner import small_map_policy
    maps, starts, goals = env.load_instances(coop_maps.split_path(split, "bay"))
    players = {label: small_map_policy(ROOT / path)
               for label, path in (policies or BAY_EPISODE["policies"]).items()}
    players["PIBT (centralised)"] = "pibt"
    fig, axes = plt.subplots(len(frames), len(players), squeeze=False,
                             figsize=(4.6 * len(players), 0.95 * len(frames) + 0.6))
    out = {}
    for column, (label, player) in zip(axes.T, players.items()):
        trail, solved, steps = recorded_episode(maps[index], starts[index], goals[index], player)
        out[label] = (solved, steps, [tuple(map(int, p)) for p in trail[:, 0]])
        ending = f"solved in {steps} steps" if solved else f"not solved in {coop.STEPS}"
        episode_column(column, maps[index], goals[index], trail, frames, fontsize=9)
        column[0].set_title(f"{label}: {ending}", fontsize=10)
    fig.tight_layout()
    return fig, out


TRANSFER_EPISODE = dict(policy="results/coop/bay/policies/max0.5_s0.pt", index=0, steps=12)
"""notebook 04 part 8: a bay policy of Eq. 5 at alpha 0.5 on one transfer-split instance, as
drawn and mirrored"""


def transfer_episodes(policy=TRANSFER_EPISODE["policy"], index=TRANSFER_EPISODE["index"],
                      geometries=("trained", "mirror"), steps=TRANSFER_EPISODE["steps"]):
    """Transfer-split instance `index` of bay in each of `geometries` (the same draw, moved),
    played greedily by one stored policy: a column per geometry, a row per step from t = 0
    until both episodes end (at most `steps`), a legend. Returns (figure, {geometry: (solved,
    steps)})."""
    from experiments import coop, coop_transfer
    from experiments.runner import small_map_policy
    net, runs = small_map_policy(ROOT / policy), {}
    for geometry in geometries:
        grid, starts, goals = (x[index] for x in
                               env.load_instances(coop_transfer.path("bay", geometry)))
        runs[geometry] = (grid, goals, *recorded_episode(grid, starts, goals, net))
    rows = min(steps, max(len(trail) for _, _, trail, _, _ in runs.values()))
    fig, axes = plt.subplots(rows, len(runs), squeeze=False,
                             figsize=(4.2 * len(runs), 0.62 * rows + 1.2))
    for column, (geometry, (grid, goals, trail, solved, length)) in zip(axes.T, runs.items()):
        episode_column(column, grid, goals, trail, range(rows), fontsize=8)
        column[0].set_title(f"{geometry}: " + (f"solved in {length} steps" if solved else
                                               f"not solved in {coop.STEPS}"), fontsize=10)
    colours = env.agent_colours(2)
    handles = [Line2D([], [], marker="o", ls="", color=colours[i], ms=9, label=f"agent {i}")
               for i in range(2)] + [
               Line2D([], [], marker="s", ls="", mfc="none", mec=colours[i], ms=9,
                      label=f"agent {i}'s goal") for i in range(2)] + [
               Patch(color="0.3", label="wall")]
    fig.legend(handles=handles, loc="lower center", ncol=5, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return fig, {g: (run[3], run[4]) for g, run in runs.items()}


def coop_references_table(split: str = "test") -> str:
    """The reference rows (results/coop/references_SPLIT.json) as a markdown table."""
    import json
    refs = json.loads((ROOT / "results" / "coop" / f"references_{split}.json").read_text())
    lines = ["| map | agents | greedy follower | PIBT (centralised) | optimum / lower bound | "
             "who must give way (agent 0 / agent 1 / either) |", "|---|---|---|---|---|---|"]
    for name, r in refs.items():
        best = (f"{r['optimal_makespan']:.2f}" if "optimal_makespan" in r
                else f"≥ {r['lower_bound']:.2f}")
        who = r["should_give_way"]
        way = (f"{who.count(0)} / {who.count(1)} / {who.count(None)}"
               if any(w is not None for w in who) else "–")
        lines.append(f"| {name} | {r['agents']} | {100 * r['greedy']['success']:.1f} % | "
                     f"{100 * r['pibt']['success']:.1f} % ({r['pibt']['average_steps']:.1f} "
                     f"steps) | {best} | {way} |")
    return "\n".join(lines)


def ladder_figure(names=("base", "act64", "act16", "act16-lr-4000", "target10", "sink",
                         "act16-lr-gamma95-long", "wide-gamma95-long")):
    """Greedy validation success of the first rung's runs (results/small_iql/NAME_s0.csv),
    one agent on 10x10, against updates and against minutes."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.8))
    for name in names:
        path = ROOT / "results" / "small_iql" / f"{name}_s0.csv"
        if not path.is_file():
            continue
        log = run_folder.read_log(path)
        has = np.isfinite(log["val1_success"])
        a.plot(log["update"][has], 100 * log["val1_success"][has], "o-", ms=3, label=name)
        b.plot(log["wall_s"][has] / 60, 100 * log["val1_success"][has], "o-", ms=3, label=name)
    for ax, x in ((a, "update"), (b, "minutes (two or three jobs on 2 AVX2 cores)")):
        ax.axhline(95, color="grey", ls=":", lw=1)
        ax.set(xlabel=x, ylabel="greedy validation success (%)", ylim=(-2, 102))
    a.set_title("one agent, 10x10, pure IQL")
    b.set_title("the same against wall time")
    fig.legend(*a.get_legend_handles_labels(), loc="lower center", ncol=4, fontsize=8,
               frameon=False)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    return fig
