"""Tune the cooperation coefficient alpha as the paper does (§IV-D): zero-order
finite differences on the greedy policy's return, fine-tuning as alpha moves.

    python -m experiments.tune_alpha --init checkpoints/dhc.pt            # from alpha = 0, 4 iterations
    python -m experiments.tune_alpha --init POLICY --alpha 0.1 --iterations 2 --updates 50

One iteration, from a parent policy P and the current alpha:
  1. fine-tune P with the shaped reward at alpha and at alpha + u, u drawn from
     [-eps, eps] (|u| >= eps / 4, reflected to stay in [0, 1]); both runs share
     the seed, the budget and lr 1e-5 (the paper's), so they differ only in alpha;
  2. J = the team's raw return (Table I rewards, summed over steps, averaged
     per agent and over instances) of each fine-tuned greedy policy on the
     validation instances (train.py's --val-seed set, never the test sets);
  3. dJ/dalpha ~ (J(alpha + u) - J(alpha)) / u; alpha += step * dJ/dalpha,
     capped at --max-move; the policy fine-tuned at the old alpha is the next
     parent (the paper fine-tunes the previous policy instead of training anew);
  4. stop after --iterations, or when the move is below --tol.
The two fine-tunes of an iteration run side by side (--workers 2, 1 thread each).
Writes results/alpha_tuning.csv (one row per iteration) unless --csv says otherwise.
"""
import argparse
import concurrent.futures
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

import evaluate
from experiments.runner import claim, cli
import model
import run_folder
import train

FIELDS = ["iteration", "alpha", "u", "J_alpha", "J_alpha_u", "dJ_dalpha", "next_alpha",
          "updates", "seconds"]


def finetune_config(parent_cfg: train.Config, alpha: float, updates: int, seed: int,
                    init: str, **overrides) -> train.Config:
    """The parent's recipe with the CoRS max term at `alpha`, lr 1e-5 held
    constant, acting with the loaded policy from the first step."""
    return dataclasses.replace(parent_cfg, term="max", alpha=alpha, lr=1e-5, lr_milestones=(1.0,),
                               updates=updates, seed=seed, init=init, random_warm_up=False,
                               eval_every=0, threads=1, **overrides).check()


def _finetune(cfg: train.Config, out: str) -> str:
    train.train(cfg, out, progress=False, echo=lambda line: None)
    return str(Path(out) / "policy.pt")


def team_return(policy_path: str, validation: evaluate.Validation) -> float:
    """J: the raw return per agent, mean over the validation settings."""
    net, _ = model.load_policy(policy_path)
    row = validation(net)
    return float(np.mean([v for k, v in row.items() if k.endswith("_return")]))


def tune(init: str, alpha: float = 0.0, iterations: int = 4, updates: int = 100,
         eps: float = 0.05, step: float = 0.01, max_move: float = 0.05, tol: float = 0.002,
         seed: int = 0, out="runs/tune_alpha", workers: int = 2, val_agents=(4, 8, 16),
         echo=print, **overrides) -> list:
    """Run the iterations; returns one dict per iteration (FIELDS)."""
    if not 0 <= alpha <= 1:
        raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    if not 0 < eps <= 0.5:
        raise ValueError(f"eps must be in (0, 0.5], got {eps}")
    parent_cfg = train.Config.from_dict(model.load_policy(init)[1])
    probe = finetune_config(parent_cfg, alpha, updates, seed, init, **overrides)
    validation = evaluate.Validation(dataclasses.replace(probe, val_agents=tuple(val_agents)))
    rng = np.random.default_rng(seed)
    out, parent, rows = Path(out), init, []
    for k in range(iterations):
        t0 = time.perf_counter()
        u = rng.uniform(eps / 4, eps) * rng.choice([-1, 1])
        if not 0 <= alpha + u <= 1:
            u = -u
        jobs = [(finetune_config(parent_cfg, a, updates, seed, parent, **overrides),
                 str(out / f"{k}_{tag}")) for a, tag in ((alpha, "alpha"), (alpha + u, "alpha_u"))]
        if workers > 1:
            with concurrent.futures.ProcessPoolExecutor(workers) as pool:
                at_alpha, at_alpha_u = pool.map(_finetune, *zip(*jobs))
        else:
            at_alpha, at_alpha_u = (_finetune(*job) for job in jobs)
        j0, j1 = team_return(at_alpha, validation), team_return(at_alpha_u, validation)
        grad = (j1 - j0) / u                                   # §IV-D's finite difference
        move = float(np.clip(step * grad, -max_move, max_move))
        new_alpha = float(np.clip(alpha + move, 0.0, 1.0))
        rows.append(dict(iteration=k, alpha=round(alpha, 5), u=round(u, 5),
                         J_alpha=round(j0, 4), J_alpha_u=round(j1, 4),
                         dJ_dalpha=round(grad, 4), next_alpha=round(new_alpha, 5),
                         updates=updates, seconds=round(time.perf_counter() - t0, 1)))
        echo(" ".join(f"{f}={rows[-1][f]}" for f in FIELDS))
        moved, parent, alpha = abs(new_alpha - alpha), at_alpha, new_alpha
        if moved < tol:
            echo(f"alpha moved less than {tol}: stop")
            break
    return rows


def build_parser() -> argparse.ArgumentParser:
    """tune_alpha.py's command line (the parser walk of tests/test_bad_inputs.py reads it)."""
    p = run_folder.OneLineParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--init", required=True, help="policy.pt to start from (e.g. a DHC policy)")
    p.add_argument("--alpha", type=evaluate.number(0, 1), default=0.0, help="starting alpha [0]")
    p.add_argument("--iterations", type=evaluate.at_least(1, "iterations"), default=4)
    p.add_argument("--updates", type=evaluate.at_least(1, "updates"), default=100,
                   help="learner updates per fine-tune [100]")
    p.add_argument("--eps", type=evaluate.number(0, 1), default=0.05, help="u is drawn from [-eps, eps] [0.05]")
    p.add_argument("--step", type=evaluate.number(0, 100), default=0.01, help="alpha += step * dJ/dalpha [0.01]")
    p.add_argument("--max-move", type=evaluate.number(0, 1), default=0.05, help="cap on one move of alpha")
    p.add_argument("--tol", type=evaluate.number(0, 1), default=0.002, help="stop when alpha moves less")
    p.add_argument("--seed", type=evaluate.at_least(0, "seed"), default=0)
    p.add_argument("--workers", type=evaluate.threads, default=2)
    p.add_argument("--out", default="runs/tune_alpha", help="folder of the fine-tuning runs")
    p.add_argument("--csv", default="results/alpha_tuning.csv")
    return p


def main(argv=None):
    p = build_parser()
    args = p.parse_args(argv)
    try:
        if not args.out.strip():
            raise ValueError("--out needs a folder name, got an empty one")
        if Path(args.out).exists():
            raise ValueError(f"--out {args.out} exists; choose a new folder")
        run_folder.check_output(args.csv, [args.init], "--csv")     # before an hour of fine-tuning
        claim(args.csv)                                             # a stored result: --overwrite
        rows = tune(args.init, args.alpha, args.iterations, args.updates, args.eps, args.step,
                    args.max_move, args.tol, args.seed, args.out, args.workers)
    except (ValueError, OSError) as err:
        sys.exit(f"error: {err}")
    run_folder.write_csv_atomic(args.csv, FIELDS, rows, [args.init], "--csv")
    print(f"{args.csv}: alpha {rows[0]['alpha']} -> {rows[-1]['next_alpha']} "
          f"in {len(rows)} iterations")


if __name__ == "__main__":
    cli(main)
