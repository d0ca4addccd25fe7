"""The notebooks' tables and figures: one file a notebook, lessons_01.py to lessons_04.py
(each notebook imports its own as `lessons`), and here what they share (the action names,
the colours, a small map's axes, markdown tables) and the stored pictures' command.

The method lives in the project's modules (env, cors, evaluate, experiments); the lessons
files only run them on the notebooks' examples, print their numbers and draw them. Every
drawing function returns its matplotlib Figure, made with pyplot so that a notebook shows
it inline.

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

import env                             # noqa: E402
import run_folder                      # noqa: E402

S, U, D, L, R = range(5)               # env.ACTIONS order
NAMES = list(env.ACTIONS)
RED, BLUE = "tab:red", "tab:blue"      # Eq. 2 (average) and Eq. 5 (max) in every figure of 02
LABEL_BOX = dict(boxstyle="round,pad=0.12", fc="white", ec="none", alpha=0.9)


# ============================================================== shared by the notebooks

def grid_axes(grid_env, cell: float = 0.85, title: str = "", ax=None):
    """env.render of a small map at `cell` inches a cell, so labels have room."""
    H, W = grid_env.obstacles.shape
    if ax is None:
        _, ax = plt.subplots(figsize=(cell * W + 0.4, cell * H + 0.6))
    env.render(grid_env, ax, title=title)
    ax.title.set_fontsize(10)
    return ax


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


# ============================================================== the stored pictures

def build_parser() -> argparse.ArgumentParser:
    """lessons.py's command line (the parser walk of tests/test_bad_inputs.py reads it)."""
    import model
    parser = run_folder.OneLineParser(description=__doc__,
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
    from lessons_02 import twin_figure
    from lessons_03 import gridlock_gif, gridlock_runs, our_results, results_figure
    parser = build_parser()
    args = parser.parse_args(argv)
    which = args.which or ["loss", "results", "gif"]
    if set(which) - {"loss", "results", "gif"}:
        parser.error(f"which: choose from loss, results, gif; got {' '.join(args.which)}")
    if len(set(which)) < len(which):
        parser.error(f"which: a picture named twice ({' '.join(args.which)})")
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
