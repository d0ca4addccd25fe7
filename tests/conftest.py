from pathlib import Path

import numpy as np

import env as E

ROOT = Path(__file__).resolve().parents[1]


parse = E.parse_map


def make_env(drawing: str, default_goal=None, **kwargs):
    """GridEnv from a drawing; agents without a goal letter get a far free
    cell that is no other agent's start or goal (or `default_goal[i]`)."""
    grid, starts, goals = parse(drawing)
    used = {tuple(s) for s in starts} | {g for g in goals if g is not None}
    free = [tuple(c) for c in np.argwhere(~grid)[::-1] if tuple(c) not in used]
    for i, g in enumerate(goals):
        if g is None:
            goals[i] = default_goal[i] if default_goal else free.pop(0)
    return E.GridEnv(grid, starts, np.array(goals), **kwargs)


def wait_for_state(ready, proc, what: str, limit: float = 600.0):
    """Poll until `ready()` holds: a state of the run (a file, a log row), never a duration.
    Fails, naming `what`, if `proc` ended first (it could not be interrupted mid-run) or
    `limit` seconds pass (a hang, not a slow machine: the runs these tests interrupt are
    given budgets that no machine finishes within it)."""
    import time
    deadline = time.monotonic() + limit
    while not ready():
        if proc.poll() is not None:
            raise AssertionError(f"the run ended (exit {proc.returncode}) before {what}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"no {what} within {limit:.0f} s")
        time.sleep(0.1)
    assert proc.poll() is None, f"the run ended (exit {proc.returncode}) at {what}"
