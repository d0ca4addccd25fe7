"""The notebooks' tables and figures: notebooks 01-03 call these, one call a cell.

The method lives in the project's modules (env, cors, evaluate, experiments);
this module only runs them on the notebooks' examples, prints their numbers
and draws them. Sections follow the notebooks: 01 the worked examples, 02 the
instability of the average term and the training loss, 03 the results. Every
drawing function returns its matplotlib Figure, made with pyplot so that a
notebook shows it inline.

    python notebooks/lessons.py            # the stored pictures that docs/ shows:
        notebooks/figures/loss_comparison.png    (notebook 02, part 2)
        notebooks/figures/cors_vs_dhc_40x40.png  (notebook 03, part 2)
        docs/dhc_vs_cors.gif                     (notebook 03, part 5)
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:          # run as `python notebooks/lessons.py`
    sys.path.insert(0, str(ROOT))

try:
    import matplotlib.pyplot as plt    # noqa: E402
except ValueError as err:              # MPLBACKEND names no backend: one line, not a trace
    if __name__ != "__main__":
        raise
    sys.exit(f"error: matplotlib: {' '.join(str(err).split())[:240]} (unset MPLBACKEND?)")
import numpy as np                     # noqa: E402
from matplotlib.lines import Line2D    # noqa: E402
from matplotlib.patches import FancyArrowPatch, Patch  # noqa: E402
from matplotlib.ticker import MaxNLocator, NullLocator  # noqa: E402

import cors                            # noqa: E402
import env                             # noqa: E402
import run_folder                      # noqa: E402

S, U, D, L, R = range(5)               # env.ACTIONS order
NAMES = list(env.ACTIONS)
RED, BLUE = "tab:red", "tab:blue"      # Eq. 2 (average) and Eq. 5 (max) in every figure of 02
LABEL_BOX = dict(boxstyle="round,pad=0.12", fc="white", ec="none", alpha=0.9)


# ============================================================== 01: the worked examples

def grid_axes(grid_env, cell: float = 0.85, title: str = "", ax=None):
    """env.render of a small map at `cell` inches a cell, so labels have room."""
    H, W = grid_env.obstacles.shape
    if ax is None:
        _, ax = plt.subplots(figsize=(cell * W + 0.4, cell * H + 0.6))
    env.render(grid_env, ax, title=title)
    ax.title.set_fontsize(10)
    return ax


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


# ============================================================== 02: instability and the loss

def spread_std(values) -> float:
    """std of one term's draws. Shifted by the first draw first: the same
    std, but exactly 0 when every draw is equal (np.std of 200 equal floats
    is ~1e-17, from the rounding of their mean)."""
    values = np.asarray(values, float)
    return float((values - values[0]).std())


def measure_spread(terms: dict, others: dict, states: int, samples: int, rng) -> dict:
    """cors.term_spread on `states` random states (10x10, 10 agents, density
    0.2, 1-5 random steps in, an agent with a neighbour and a random action):
    {(term, others): [std per state]}."""
    std = {(t, o): [] for t in terms for o in others}
    while len(std[next(iter(std))]) < states:
        state = env.GridEnv.random(10, 10, 0.2, seed=rng)
        for _ in range(int(rng.integers(1, 6))):
            state.step(rng.integers(0, 5, 10))
        crowded = np.flatnonzero(cors.neighbours(state.positions).any(1))
        if state.done or len(crowded) == 0:
            continue
        i, a = int(rng.choice(crowded)), int(rng.integers(0, 5))
        for t, kw in terms.items():
            for o, eps in others.items():
                std[t, o].append(spread_std(cors.term_spread(state, i, a, samples, rng=rng,
                                                             epsilon=eps, **kw)))
    return std


def rms(std: dict) -> dict:
    """The root mean square of each row's stds (what predicted_extra_loss takes)."""
    return {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in std.items()}


def number(value: float, spec: str) -> str:
    """`value` formatted by `spec`, an exact zero as 0."""
    return "0" if value == 0 else format(value, spec)


def print_spread(std: dict, alphas):
    """Per term and behaviour of the others: median and rms std, and the
    one-step loss estimate at each alpha."""
    spread = rms(std)
    print(f"{'term':<30}{'others':<20}{'median std':>11}{'rms std':>9}" +
          "".join(f"{'estimate, a=' + format(a, 'g'):>20}" for a in alphas))
    for (t, o), v in std.items():
        print(f"{t:<30}{o:<20}{np.median(v):>11.4f}{spread[t, o]:>9.4f}" + "".join(
            f"{number(float(cors.predicted_extra_loss(spread[t, o], a)), '.2e'):>20}"
            for a in alphas))


def spread_figure(std: dict):
    """Box plots of the per-state std: Eq. 2 (all others) and Eq. 5, per behaviour of the others."""
    keys = [k for k in std if not k[0].startswith("average, neigh")]
    others = list(dict.fromkeys(o for _, o in keys))
    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.boxplot([std[k] for k in keys], orientation="horizontal")
    ax.set_yticks(range(1, len(keys) + 1),
                  [f"{'Eq. 2' if t.startswith('average') else 'Eq. 5'}, others {o}" for t, o in keys])
    ax.axhline(len(others) + 0.5, color="grey", lw=0.8)
    ax.set_xlabel("std of the term over the others' actions, same (state, a_i)")
    ax.set_title("Eq. 5's rows (top) sit at exactly 0: the others' actions cannot enter it")
    fig.tight_layout()
    return fig


def last_third_gap(logs: list, key: str) -> tuple:
    """The decision rule: per seed, the mean of Eq. 2 minus Eq. 5 over the last
    third of the updates; shown if positive in every seed and its mean exceeds
    the seeds' spread (max - min)."""
    gaps = []
    for log in logs:
        k = len(log["update"]) * 2 // 3
        gaps.append(np.nanmean(log[f"average_{key}"][k:] - log[f"max_{key}"][k:]))
    gaps = np.array(gaps)
    return gaps, bool((gaps > 0).all() and gaps.mean() > np.ptp(gaps))


def last_third_ratio(logs: list, key: str) -> np.ndarray:
    """Per seed, Eq. 2's mean over the last third divided by Eq. 5's."""
    k = len(logs[0]["update"]) * 2 // 3
    return np.array([np.nanmean(l[f"average_{key}"][k:]) / np.nanmean(l[f"max_{key}"][k:])
                     for l in logs])


def report(logs: list, alpha: float, rms_uniform: float):
    """The decision rule's verdict for the loss and the held-out error, and
    the loss gap against the one-step estimate (rms std of Eq. 2, uniform others)."""
    for key, what in (("loss", "TD loss as trained"), ("held_out", "held-out TD error")):
        gaps, shown = last_third_gap(logs, key)
        print(f"{what:<20} gap per seed {' '.join(f'{g:.4f}' for g in gaps)}  mean {gaps.mean():.4f}  "
              f"spread {np.ptp(gaps):.4f}  Eq.2 / Eq.5 "
              f"{' '.join(f'{r:.2f}' for r in last_third_ratio(logs, key))}"
              f"  -> {'higher (shown)' if shown else 'not shown'}")
    estimate = float(cors.predicted_extra_loss(rms_uniform, alpha))
    gaps = last_third_gap(logs, "loss")[0]
    print(f"one-step estimate (uniform others) {estimate:.2e}: the measured loss gap is "
          f"{' '.join(f'{g / estimate:.1f}x' for g in gaps)} of it")


def band(ax, x, ys, colour, label, **style):
    """The mean over seeds as a line, the band from the lowest to the highest seed."""
    ys = np.array(ys)
    ax.plot(x, ys.mean(0), color=colour, lw=style.pop("lw", 2.5),
            label=f"{label} ({len(ys)} seeds)", **style)
    if len(ys) > 1:
        ax.fill_between(x, ys.min(0), ys.max(0), color=colour, alpha=0.2)


def log_ticks(ax, bins: int = 6):
    """Plain-number ticks on a log y axis (matplotlib puts one or two powers of
    ten on a short range): about `bins` round values inside the limits."""
    lo, hi = ax.get_ylim()
    ticks = [t for t in MaxNLocator(bins).tick_values(lo, hi) if lo <= t <= hi and t > 0]
    ax.yaxis.set_minor_locator(NullLocator())
    ax.set_yticks(ticks, [f"{t:g}" for t in ticks])
    ax.set_ylim(lo, hi)


def target_copies(ax, x, every: int):
    """A dotted line at each target-network copy inside the run."""
    for u in range(every, int(x[-1]) + 1, every):
        ax.axvline(u, color="k", ls=":", lw=1.2)
    ax.text(every, 1.0, " target copied", transform=ax.get_xaxis_transform(), fontsize=9,
            va="bottom", ha="center")


def twin_figure(logs: list, title: str, target_every: int, success: bool = True,
                decision: bool = False):
    """Twin learners: TD loss as trained and held-out error per update (log
    axes), Eq. 2 red, Eq. 5 blue, the target copies dotted; with `success`
    each learner's greedy validation success (Eq. 5 dashed with open markers,
    so it shows where the two lines coincide); with `decision` the last third
    (the decision rule's window) shaded."""
    x = logs[0]["update"]
    panels = 3 if success else 2
    fig, axes = plt.subplots(1, panels, figsize=(5.2 * panels, 4.6 if success else 5.0),
                             layout="constrained")
    for ax, key, what in zip(axes, ("loss", "held_out"),
                             ("TD loss as trained (Huber)", "held-out mean squared TD error")):
        band(ax, x, [l[f"average_{key}"] for l in logs], RED, "average term, Eq. 2")
        band(ax, x, [l[f"max_{key}"] for l in logs], BLUE, "max-neighbour term, Eq. 5")
        if decision:
            ax.axvspan(x[len(x) * 2 // 3], x[-1], color="grey", alpha=0.1,
                       label="last third (the decision rule)")
        ax.set(xlabel="update", ylabel=what, yscale="log")
        log_ticks(ax)
        target_copies(ax, x, target_every)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncol=3, fontsize=10)
    if success:
        ax = axes[2]
        for term, colour, style in (("average", RED, dict(marker="o", lw=4)),
                                    ("max", BLUE, dict(marker="s", ls="--", lw=2, mfc="white"))):
            ok = np.isfinite(logs[0][f"{term}_val_success"])
            band(ax, x[ok], [100 * l[f"{term}_val_success"][ok] for l in logs], colour,
                 f"Eq. {2 if term == 'average' else 5}", **style)
        ax.set(xlabel="update", ylabel="greedy success % (validation, 10 agents)",
               title="each learner's policy", ylim=(-5, 105))
        ax.legend(fontsize=9)
    fig.suptitle(title, fontsize=12)
    return fig


def own_figure(own: dict):
    """The own-data runs ({term: logs}): loss, greedy validation success and the actors' raw return."""
    x = own["max"][0]["update"]
    fig, axes = plt.subplots(1, 3, figsize=(15.6, 4.6), layout="constrained")
    for term, colour in (("average", RED), ("max", BLUE)):
        label = "average term, Eq. 2" if term == "average" else "max-neighbour term, Eq. 5"
        band(axes[0], x, [l["loss"] for l in own[term]], colour, label)
        ok = np.isfinite(own[term][0]["val10_success"])
        band(axes[1], x[ok], [100 * l["val10_success"][ok] for l in own[term]], colour, label)
        band(axes[2], x, [l["raw_return"] for l in own[term]], colour, label)
    axes[0].set(xlabel="update", ylabel="TD loss as trained (Huber)", yscale="log")
    log_ticks(axes[0])
    axes[1].set(xlabel="update", ylabel="greedy success % (validation, 10 agents)", ylim=(-5, 105))
    axes[2].set(xlabel="update", ylabel="actors' raw return per agent")
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncol=2, fontsize=10)
    fig.suptitle("Own-data runs, alpha = 0.5", fontsize=12)
    return fig


def live_twins(quick: bool, updates: int) -> dict:
    """Part 3: one twin pair trained here, in a scratch folder (nothing is
    written into the repo). `quick`: the smoke network on 6x6 maps with 3
    agents, behind a policy trained 2 updates first (seconds); else part 2's
    setting (fresh weights, alpha 0.5, seed 0) cut to `updates`, with a
    progress bar. Returns the run's log."""
    import tempfile

    import train
    from experiments import fig4
    if quick:
        scratch = Path(tempfile.mkdtemp(prefix="cors_nb02_"))
        train.train(train.make_config("smoke", updates=2), scratch, progress=False, echo=lambda s: None)
        behaviour = scratch / "policy.pt"
        cfg = train.make_config("smoke", start_agents=3, max_agents=3, start_size=6, max_size=6,
                                curriculum=False, updates=6, learning_starts=200, eval_every=6,
                                log_every=3, checkpoint_every=6, val_agents=(3,), val_instances=3,
                                alpha=0.5, init=str(behaviour))
        return fig4.train_twins(cfg, behaviour, log_every=3, progress=False)["log"]
    cfg = fig4.config(0.5, 0, updates=updates, init="", eval_every=0)
    return fig4.train_twins(cfg, fig4.WARM_START, log_every=max(1, updates // 6),
                            held_out_agents=128, progress=True)["log"]


def print_live(live: dict, seconds: float):
    """The live run's log, and at how many logged updates Eq. 2's held-out error is above Eq. 5's."""
    print(f"{'update':>7}{'loss Eq.2':>11}{'loss Eq.5':>11}{'held-out Eq.2':>15}{'held-out Eq.5':>15}")
    for row in zip(live["update"], live["average_loss"], live["max_loss"],
                   live["average_held_out"], live["max_held_out"]):
        print(f"{int(row[0]):>7}" + "".join(f"{v:>11.4f}" for v in row[1:3])
              + "".join(f"{v:>15.4f}" for v in row[3:]))
    above = np.mean(live["average_held_out"] > live["max_held_out"])
    print(f"Eq. 2 held-out error above Eq. 5's at {100 * above:.0f} % of the logged updates; "
          f"live run {seconds:.0f} s")


def igm_table(maps: dict, alphas) -> dict:
    """Theorem 1 on each two-agent map ({name: (text, starts, goals)}): per
    alpha the states where some / every greedy pair is jointly optimal.
    Returns {(name, alpha): the states where a greedy pair is not}."""
    print(f"{'map':<36}{'states':>7}" + "".join(f"{'alpha=' + format(a, 'g') + ' exists/every':>28}"
                                               for a in alphas))
    failing = {}
    for name, (text, starts, goals) in maps.items():
        corridor = env.GridEnv(env.parse_map(text)[0], starts, goals)
        cells = []
        for a in alphas:
            t = cors.theorem1_tables(corridor, a)
            ok = cors.igm(t)
            cells.append(f"{ok['exists'].sum():>2}/{len(ok['exists'])} "
                         f"{ok['every'].sum():>2}/{len(ok['every'])}")
            failing[name, a] = [t["states"][k] for k in np.flatnonzero(~ok["every"])]
        print(f"{name:<36}{len(t['states']):>7}" + "".join(f"{c:>28}" for c in cells))
    return failing


def failing_figure(maps: dict, failing: dict, keys):
    """The first failing state of each (map name, alpha) in `keys`."""
    fig, axes = plt.subplots(1, len(keys), figsize=(4.8 * len(keys), 2.9))
    for ax, (name, alpha) in zip(axes, keys):
        text, _, goals = maps[name]
        grid_axes(env.GridEnv(env.parse_map(text)[0], failing[name, alpha][0], goals), ax=ax,
                  title=f"{name}, alpha = {alpha:g}:\na greedy pair is not optimal")
        ax.title.set_fontsize(9)
    fig.tight_layout()
    return fig


# ============================================================== 03: the results

COLOURS = {"DHC": "tab:grey", "CoRS-DHC": "tab:blue", "CoRS-DHC, Eq. 2": "tab:red",
           "DCC": "tab:green", "PRIMAL": "tab:purple", "ODrM*": "black", "greedy": "tab:orange"}


def markdown(text: str):
    """Text with markdown tables (what `compare` prints) for display: each
    plain line its own paragraph, each table a block of its own."""
    from IPython.display import Markdown
    blocks = []
    for line in text.splitlines():
        if blocks and line.startswith("|") and blocks[-1].startswith("|"):
            blocks[-1] += "\n" + line
        elif line.strip():
            blocks.append(line)
    return Markdown("\n\n".join(blocks))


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


# ============================================================== 04: the cooperation benchmark

def coop_maps_figure(split: str = "test", index: int = 0):
    """Every benchmark map with instance `index` of its `split`: discs the starts, squares
    the goals, the give-way cells hatched."""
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
                                   label="give-way cell (bay, pocket, door)"),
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


def bay_episodes(policies=None, split=BAY_EPISODE["split"], index=BAY_EPISODE["index"],
                 frames=BAY_EPISODE["frames"]):
    """One `bay` instance played greedily by each policy ({label: policy file}) and by PIBT:
    one row of frames each, at the steps `frames`. Returns (figure, {label: (solved, steps,
    agent 0's cells)})."""
    import evaluate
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
        envs = evaluate.make_envs(maps[index:index + 1], starts[index:index + 1],
                                  goals[index:index + 1], coop.STEPS)
        r = evaluate.run_envs(envs, player, record=True)
        trail = np.stack(r.positions)[:, 0]                               # (T+1, n, 2)
        out[label] = (bool(r.solved[0]), int(r.steps[0]), [tuple(map(int, p)) for p in trail[:, 0]])
        ending = f"solved in {r.steps[0]} steps" if r.solved[0] else f"not solved in {coop.STEPS}"
        for ax, t in zip(column, frames):
            state = env.GridEnv(maps[index], trail[min(t, len(trail) - 1)], goals[index])
            env.render(state, ax, title="")
            ax.set_ylabel(f"t = {t}", rotation=0, ha="right", va="center", fontsize=9)
        column[0].set_title(f"{label}: {ending}", fontsize=10)
    fig.tight_layout()
    return fig, out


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


# ============================================================== the stored pictures

def build_parser() -> argparse.ArgumentParser:
    """lessons.py's command line (the parser walk of tests/test_bad_inputs.py reads it)."""
    import model
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("which", nargs="*", metavar="loss|results|gif",
                        help="the pictures to draw (default: all three)")
    parser.add_argument("--precision", default="float32", choices=model.PRECISIONS,
                        help="the encoder's precision for the GIF's policies: float32, the same "
                             "GIF on every CPU (model.resolve_precision)")
    return parser


def main(argv=None):
    import json

    from experiments import fig4
    import model
    parser = build_parser()
    args = parser.parse_args(argv)
    which = args.which or ["loss", "results", "gif"]
    if set(which) - {"loss", "results", "gif"}:
        parser.error(f"which: choose from loss, results, gif; got {' '.join(args.which)}")
    plt.switch_backend("Agg")
    figures = ROOT / "notebooks" / "figures"
    if "loss" in which:
        logs = [fig4.read(p) for p in sorted(fig4.RESULTS.glob("twins_fresh_a0.5_s*.csv"))]
        fig = twin_figure(logs, "Twin learners on one data stream, fresh weights, alpha = 0.5",
                          fig4.SETTING["target_every"], success=False, decision=True)
        run_folder.replace_atomic(figures / "loss_comparison.png",
                                  lambda tmp: fig.savefig(tmp, format="png", dpi=100,
                                                          bbox_inches="tight"))
        print(figures / "loss_comparison.png")
    if "results" in which:
        paper = json.loads((ROOT / "results" / "paper_tables.json").read_text())["sizes"]
        fig = results_figure(40, our_results(40), paper)
        run_folder.replace_atomic(figures / "cors_vs_dhc_40x40.png",
                                  lambda tmp: fig.savefig(tmp, format="png", dpi=100,
                                                          bbox_inches="tight"))
        print(figures / "cors_vs_dhc_40x40.png")
    if "gif" in which:
        out = ROOT / "docs" / "dhc_vs_cors.gif"
        gridlock_gif(out, gridlock_runs(precision=args.precision))
        print(out, f"(encoder {model.resolve_precision(args.precision)})")


if __name__ == "__main__":
    from experiments.runner import cli          # every failure one line, as every entry point
    cli(main)
