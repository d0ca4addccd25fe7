"""How many torch threads evaluate.py should use: `evaluate.py --limit N`
timed with 1 and 2 threads, on the machine as it is (its load average is
printed: about 0 when idle) and with every core kept busy by a plain Python
loop besides (the machine a learner has while something else runs).

    python -m benchmarks.eval_threads [--limit 20] [--reps 2]

Prints a table of wall seconds (minimum over reps) per setting.
"""
import argparse
import multiprocessing
import os
import subprocess
import sys
import time
from pathlib import Path

from benchmarks import count, machine_line
from experiments.runner import cli
import run_folder
from model import resolve_precision

ROOT = Path(__file__).resolve().parents[1]


def burn(stop_at: float):
    while time.time() < stop_at:
        pass


def timed(threads: int, limit: int) -> float:
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "evaluate.py", "--limit", str(limit), "--threads",
                           str(threads)], cwd=ROOT, stdout=subprocess.DEVNULL)
    if done.returncode:
        sys.exit(f"error: evaluate.py --limit {limit} --threads {threads} exited "
                 f"{done.returncode}")
    return time.perf_counter() - t0


def build_parser() -> argparse.ArgumentParser:
    """eval_threads.py's command line (the parser walk of tests/test_bad_inputs.py reads it)."""
    p = run_folder.OneLineParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--limit", type=count("instances"), default=20)
    p.add_argument("--reps", type=count("reps"), default=2)
    return p


def main(argv=None):
    p = build_parser()
    args = p.parse_args(argv)
    print(machine_line())
    print(f"evaluate.py --limit {args.limit} (shipped policy, 40x40 sets, encoder "
          f"{resolve_precision('auto')}), wall seconds, min of {args.reps}")
    print(f"{'machine':<10}{'load avg':>9}{'1 thread':>10}{'2 threads':>11}")
    for load in ("as is", "+ burners"):
        burners = []
        if load == "+ burners":
            stop = time.time() + 3600
            burners = [multiprocessing.Process(target=burn, args=(stop,))
                       for _ in range(os.cpu_count() or 1)]
            for b in burners:
                b.start()
        try:
            time.sleep(5 if burners else 0)
            load_avg = os.getloadavg()[0]
            row = [min(timed(t, args.limit) for _ in range(args.reps)) for t in (1, 2)]
        finally:
            for b in burners:
                b.terminate()
        print(f"{load:<10}{load_avg:>9.1f}{row[0]:>10.1f}{row[1]:>11.1f}", flush=True)


if __name__ == "__main__":
    cli(main)
