"""Notebook 01, worked examples: its tables and figures. notebooks/01_worked_examples.ipynb
calls these, one call a cell (`import lessons_01 as lessons`); the method lives in the
project's modules, this file only runs them on the notebook's examples, prints their
numbers and draws them. The drawing pieces the notebooks share are lessons_shared.py's;
the stored pictures' command is lessons.py."""
from __future__ import annotations

import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

# lessons_shared first: it puts the repository on sys.path
from lessons_shared import plt, S, U, D, L, R, NAMES, LABEL_BOX, grid_axes
import cors
import env


def arrow(ax, start, action, colour, **kw):
    """An arrow from cell `start` (row, col) one cell towards `action`."""
    (r, c), (dr, dc) = start, env.DELTAS[action]
    ax.annotate("", xy=(c + 0.8 * dc, r + 0.8 * dr), xytext=(c + 0.35 * dc, r + 0.35 * dr),
                arrowprops=dict(arrowstyle="-|>", color=colour, lw=2.5, **kw))


def contested(ax, cell):
    """The red hatched square of a cell two moves contest."""
    ax.add_patch(plt.Rectangle((cell[1] - 0.5, cell[0] - 0.5), 1, 1, fill=False, hatch="///",
                               ec="tab:red", lw=1.5))


def moves_legend(ax, entries):
    """A legend beside the map, not on it: one line per (colour, linestyle,
    text) entry, then the hatched contested cell."""
    handles = [Line2D([], [], color=colour, ls=ls, lw=2.5, marker=">", markevery=[1],
                      label=text) for colour, ls, text in entries]
    handles.append(Patch(fill=False, hatch="///", ec="tab:red", label="the contested cell"))
    ax.legend(handles=handles, loc="center left", bbox_to_anchor=(1.02, 0.5), fontsize=9,
              frameon=False, handlelength=2.5)


def print_table_two(table_env, paper: dict):
    """Table II computed (r^2 when only A1 and A2 act, max r^2, Eq. 4 at alpha
    1/2 and twice it) with the paper's row under each of A1's two moves."""
    r2 = cors.pair_rewards(table_env, 0, 1)                  # r2[a1, a2]
    term = cors.max_neighbour_table(table_env)[0]            # max over a2, per a1
    cols = [U, D, L, R, S]
    print(f"{'a1':>6} | {'a2: up':>7} {'down':>7} {'left':>7} {'right':>7} {'wait':>7} | "
          f"{'max r2':>7} | {'r~1 (a=1/2)':>11} | {'2 x r~1':>8}")
    for a1 in paper:
        own = cors.pair_rewards(table_env, 1, 0)[r2[a1].argmax(), a1]   # A1's reward, A2 answering best
        shaped = float(cors.shape(own, term[a1], 0.5))
        print(f"{NAMES[a1]:>6} | " + " ".join(f"{r2[a1, c]:>7.3f}" for c in cols)
              + f" | {term[a1]:>7.3f} | {shaped:>11.4f} | {2 * shaped:>8.3f}   <- computed")
        print(f"{'':>6} | " + " ".join(f"{v:>7.3f}" for v in paper[a1][:5])
              + f" | {paper[a1][5]:>7.3f} | {'':>11} | {paper[a1][6]:>8.3f}   <- paper")


def cumulative_rollout(text: str, moves) -> tuple:
    """Appendix B-C: A1 plays `moves` (then stays), A2 answers each step with
    its best reply. Returns (rows (a1, a2, r1, max r2, r~1 at alpha 1/2) per
    step, positions (T+1, 2, 2))."""
    grid_env = env.GridEnv.from_text(text)
    script, rows, paths = list(moves), [], [grid_env.positions.copy()]
    while not (grid_env.positions == grid_env.goals).all():
        a1 = script.pop(0) if script else S
        a2 = int(cors.pair_rewards(grid_env, 0, 1)[a1].argmax())          # A2's best reply
        r1 = cors.pair_rewards(grid_env, 1, 0)[a2, a1]                    # A1's own reward
        term = cors.max_neighbour_term(grid_env, [a1, a2])[0]             # max over a2 of r2
        rows.append((NAMES[a1], NAMES[a2], r1, term, float(cors.shape(r1, term, 0.5))))
        grid_env.step([a1, a2])
        paths.append(grid_env.positions.copy())
    return rows, np.array(paths)


def print_rollout(name: str, rows: list, paper_shaped: float) -> tuple:
    """One path's steps and its two returns; returns (own, shaped)."""
    print(name)
    print(f"  {'t':>2} {'a1':>6} {'a2':>6} {'r1':>7} {'max r2':>7} {'r~1':>8}")
    for t, row in enumerate(rows, 1):
        print(f"  {t:>2} {row[0]:>6} {row[1]:>6} {row[2]:>7.3f} {row[3]:>7.3f} {row[4]:>8.4f}")
    own, shaped = sum(r[2] for r in rows), sum(r[4] for r in rows)
    print(f"  own return {own:.4f}   shaped return {shaped:.4f}   (paper: own -0.21, shaped {paper_shaped})")
    return own, shaped


def stays(path) -> list:
    """[(cell, first t, last t)]: the cells one agent stands on, in order."""
    out = []
    for t, cell in enumerate(map(tuple, path)):
        if out and out[-1][0] == cell:
            out[-1] = (cell, out[-1][1], t)
        else:
            out.append((cell, t, t))
    return out


def paths_figure(text: str, runs: dict):
    """Appendix B-C: each path ({title: positions (T+1, 2, 2)}) on the map,
    each cell an agent stands on labelled with its time steps ("1-2": it is
    there after steps 1 and 2), A1's in the cell's top-left corner, A2's in
    its bottom-right, so two agents' numbers never meet."""
    start = env.GridEnv.from_text(text)
    colours = env.agent_colours(2)
    H, W = start.obstacles.shape
    fig, axes = plt.subplots(1, len(runs), figsize=(5.0 * len(runs), 0.95 * H + 1.0))
    for ax, (title, paths) in zip(axes, runs.items()):
        grid_axes(start, title=title, ax=ax)
        for i, colour in enumerate(colours):
            corner = -0.32 if i == 0 else 0.32
            ax.plot(paths[:, i, 1] + corner / 4, paths[:, i, 0] + corner / 4, "-", color=colour,
                    lw=2.5, alpha=0.6)          # the two paths side by side where they share a cell
            for (r, c), first, last in stays(paths[:, i])[1:]:
                ax.text(c + corner, r + corner, f"{first}" if first == last else f"{first}-{last}",
                        color=colour, fontsize=10, weight="bold", ha="center", va="center",
                        bbox=LABEL_BOX)
    fig.tight_layout()
    return fig


def greedy_sets(corridor, alpha: float, state) -> tuple:
    """Theorem 1 on `corridor` at `alpha`: (each agent's greedy actions in
    `state`, the team's optimal joint actions there, cors.igm's verdicts for
    every state, whether every greedy pair is jointly optimal in `state`)."""
    t = cors.theorem1_tables(corridor, alpha)
    k = next(k for k, s in enumerate(t["states"]) if s.tolist() == state)
    sets = [np.flatnonzero(q >= q.max() - 1e-9) for q in t["q_ind"][:, k]]
    best = np.argwhere(t["q_tot"][k] >= t["q_tot"][k].max() - 1e-9)
    ok = cors.igm(t)
    return sets, best, ok, bool(ok["every"][k])


def greedy_figure(corridor, state, alphas=(0.0, 0.5)):
    """The corridor in `state` with each agent's greedy actions as arrows, one panel per alpha."""
    colours = env.agent_colours(2)
    fig, axes = plt.subplots(1, len(alphas), figsize=(4.8 * len(alphas), 2.9))
    for ax, alpha in zip(axes, alphas):
        sets, _, _, fine = greedy_sets(corridor, alpha, state)
        title = (f"alpha = {alpha:g}: greedy " + "; ".join(
            f"agent {i} {{{', '.join(NAMES[a] for a in s)}}}" for i, s in enumerate(sets))
            + ("\nevery greedy pair is optimal" if fine else "\na greedy pair clashes"))
        grid_axes(env.GridEnv(corridor.obstacles, state, corridor.goals), title=title, ax=ax)
        ax.title.set_fontsize(9)
        for i, s in enumerate(sets):
            for a in s:
                if a == S:
                    ax.text(state[i][1], state[i][0] + 0.42, "stay", color=colours[i], ha="center")
                else:
                    arrow(ax, state[i], a, colours[i])
    fig.tight_layout()
    return fig


def print_greedy_table(corridor, state, alphas):
    """Per alpha: each agent's greedy set in `state`, the team's optimum, and
    in how many states every greedy pair is jointly optimal."""
    print(f"{'alpha':>6}  {'agent 0 greedy':<16}{'agent 1 greedy':<16}{'team optimum':<16}"
          f"{'states where every greedy pair is optimal':>42}")
    for alpha in alphas:
        sets, best, ok, _ = greedy_sets(corridor, alpha, state)
        print(f"{alpha:>6g}  {', '.join(NAMES[a] for a in sets[0]):<16}"
              f"{', '.join(NAMES[a] for a in sets[1]):<16}"
              f"{'; '.join(NAMES[a] + '+' + NAMES[b] for a, b in best):<16}"
              f"{ok['every'].sum():>36} of {len(ok['every'])}")


def pairwise_gaps(count: int, rng) -> tuple:
    """Eq. 5 minus Eq. 3 for agents whose every other agent is a neighbour, on
    random 3x3 to 5x5 maps with 3-4 agents: (gaps, number of others), at least
    `count` of them."""
    gaps, others = [], []
    while len(gaps) < count:
        n = int(rng.integers(3, 5))
        random_env = env.GridEnv.random(int(rng.integers(3, 6)), n, rng.uniform(0, 0.3), seed=rng)
        actions = rng.integers(0, 5, n)
        everyone = cors.neighbours(random_env.positions).sum(1) == n - 1
        gap = cors.max_neighbour_term(random_env, actions) - cors.exact_term(random_env, actions)
        gaps += gap[everyone].tolist()
        others += [n - 1] * int(everyone.sum())
    return np.array(gaps), np.array(others)


def gaps_figure(gaps, others):
    """How many agent-states have each value of the gap, split by the number
    of other agents: a bar per (value, others), its count written on it."""
    values = np.unique(np.round(gaps, 9))
    fig, ax = plt.subplots(figsize=(7.5, 3.2))
    labels, x = [], 0
    for v in values:
        for k in np.unique(others):
            n = int(((np.round(gaps, 9) == v) & (others == k)).sum())
            if n == 0:
                continue
            ax.barh(x, n, color="tab:green" if v == 0 else "tab:orange")
            ax.text(n, x, f" {n}", va="center", fontsize=10)
            labels.append(f"{k} others, gap 0 (exact)" if v == 0 else
                          f"{k} others, gap {v:.4f} = {v * k:.3f} / {k}")
            x += 1
    ax.set_yticks(range(x), labels, fontsize=10)
    ax.invert_yaxis()
    ax.set_xlim(0, 1.15 * ax.get_xlim()[1])
    ax.set_xlabel("agent-states (all others are neighbours)")
    ax.set_title("Eq. (5) - Eq. (3) takes three values: 0, or 0.005 divided by the number of others",
                 fontsize=10)
    fig.tight_layout()
    return fig
