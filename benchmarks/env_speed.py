"""Environment and CoRS-term speed: prints a table (medians over seeded episodes).

    python -m benchmarks.env_speed [--episodes 5] [--steps 100]

reset = GridEnv construction on a given instance (validation, BFS distance
maps of all agents, heuristic channels) + reset(); step = env.step (joint
move, rewards) + observe(); term = cors.max_neighbour_term on the state
before the step. Random actions, 40x40 and 80x80 at density 0.3.
"""
import argparse
import statistics
import time

import numpy as np

import cors
import run_folder
from benchmarks import count, machine_line
from experiments.runner import cli
from env import GridEnv, random_instance

SETTINGS = [(40, 4), (40, 16), (40, 64), (80, 128)]


def measure(size, n, episodes, steps):
    resets, step_times, term_times = [], [], []
    for seed in range(episodes):
        rng = np.random.default_rng(seed)
        inst = random_instance(rng, size, n, 0.3)
        t0 = time.perf_counter()
        env = GridEnv(*inst, max_steps=10 ** 6)
        resets.append(time.perf_counter() - t0)
        per_step, per_term = [], []
        for _ in range(steps):
            actions = rng.integers(0, 5, n)
            t0 = time.perf_counter()
            cors.max_neighbour_term(env, actions)
            t1 = time.perf_counter()
            env.step(actions)                      # step() returns observe() as obs
            t2 = time.perf_counter()
            per_term.append(t1 - t0)
            per_step.append(t2 - t1)
        step_times.append(statistics.median(per_step))
        term_times.append(statistics.median(per_term))
    return statistics.median(resets), statistics.median(step_times), statistics.median(term_times)


def build_parser() -> argparse.ArgumentParser:
    """env_speed.py's command line (the parser walk of tests/test_bad_inputs.py reads it)."""
    p = run_folder.OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=count("instances"), default=5)
    p.add_argument("--steps", type=count("episode_steps"), default=100)
    return p


def main(argv=None):
    p = build_parser()
    args = p.parse_args(argv)
    print(machine_line() + " (no network here: numpy only)")
    print(f"{'map':>6} {'agents':>6} {'reset ms':>9} {'step ms':>8} {'steps/s':>8} "
          f"{'agent-steps/s':>14} {'term ms':>8} {'term/step':>9}")
    for size, n in SETTINGS:
        reset, step, term = measure(size, n, args.episodes, args.steps)
        print(f"{size}x{size:<3} {n:>6} {reset * 1e3:>9.2f} {step * 1e3:>8.3f} {1 / step:>8.0f} "
              f"{n / step:>14.0f} {term * 1e3:>8.3f} {term / step:>9.2f}")


if __name__ == "__main__":
    cli(main)
