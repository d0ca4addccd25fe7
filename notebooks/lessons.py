"""The notebooks' tables and figures live in one file a notebook, lessons_01.py to
lessons_04.py (each notebook imports its own as `lessons`; what they share is
lessons_shared.py's). The method lives in the project's modules (env, cors, evaluate,
experiments); the lessons files only run them on the notebooks' examples, print their
numbers and draw them. Every drawing function returns its matplotlib Figure, made with
pyplot so that a notebook shows it inline. This file draws the stored pictures:

    python notebooks/lessons.py            # the stored pictures that docs/ shows:
        notebooks/figures/loss_comparison.png    (notebook 02, part 2)
        notebooks/figures/cors_vs_dhc_40x40.png  (notebook 03, part 2)
        docs/dhc_vs_cors.gif                     (notebook 03, part 5)
"""
from __future__ import annotations

import argparse
import sys

try:                                    # first: it puts the repository on sys.path
    from lessons_shared import ROOT, plt
except ValueError as err:               # MPLBACKEND names no backend: one line, not a trace
    sys.exit(f"error: matplotlib: {' '.join(str(err).split())[:240]} (unset MPLBACKEND?)")
import run_folder                       # noqa: E402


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
