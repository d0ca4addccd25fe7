"""Notebook 02, the instability of the average term and the training loss: its tables and
figures. notebooks/02_instability_and_loss.ipynb calls these, one call a cell (`import
lessons_02 as lessons`); the method lives in the project's modules, this file only runs
them on the notebook's examples, prints their numbers and draws them. The drawing pieces
the notebooks share are lessons_shared.py's; the stored pictures' command is lessons.py."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.ticker import MaxNLocator, NullLocator

# lessons_shared first: it puts the repository on sys.path
from lessons_shared import plt, RED, BLUE, grid_axes
import cors
import env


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
