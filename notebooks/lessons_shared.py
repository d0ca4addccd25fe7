"""What the notebooks' lessons files (lessons_01.py ... lessons_04.py) share: the repository
on sys.path, pyplot, the action names, the colours, a small map's axes, markdown tables."""
from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:          # imported from notebooks/ (a notebook, lessons.py)
    sys.path.insert(0, str(ROOT))

import matplotlib.pyplot as plt        # noqa: E402 (a bad MPLBACKEND: lessons.py says so)

import env                             # noqa: E402

S, U, D, L, R = range(5)               # env.ACTIONS order
NAMES = list(env.ACTIONS)
RED, BLUE = "tab:red", "tab:blue"      # Eq. 2 (average) and Eq. 5 (max) in every figure of 02
LABEL_BOX = dict(boxstyle="round,pad=0.12", fc="white", ec="none", alpha=0.9)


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
