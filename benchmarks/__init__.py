"""Speed tables for this machine: `python -m benchmarks.env_speed`,
`python -m benchmarks.train_speed`, `python -m benchmarks.eval_threads`.

Every table starts with `machine_line()`: the CPU capability torch uses and
whether it runs bfloat16 natively, the two facts a speed figure depends on
(docs/experiments/speed.md). Counts on the command line go through `count`, so
a zero or negative one is refused with one line, as in train.py.
"""
import os
import sys

import torch

from evaluate import at_least, threads  # noqa: F401 -- threads: the benchmarks' --threads
from model import cpu_description


def count(limit: str, low: int = 1):
    """An argparse type: an integer from `low` to model.LIMITS[limit] (evaluate.py's rule)."""
    return at_least(low, limit)


def machine_line() -> str:
    return (f"# CPU: {cpu_description()}; {os.cpu_count()} cores; torch {torch.__version__}; "
            f"python {sys.version.split()[0]}")
