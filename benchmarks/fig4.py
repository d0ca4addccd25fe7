"""The paper's Fig. 4 (training loss, Eq. 2 against Eq. 5) rerun so it can show the effect.

    python benchmarks/fig4.py twins ALPHA SEED [SEED ...]        # twin learners, one data stream
    python benchmarks/fig4.py twins-fresh ALPHA SEED [SEED ...]  # ... the learners from fresh weights
    python benchmarks/fig4.py own ALPHA TERM SEED [SEED ...]     # the usual runs, each its own data

10x10 maps with 10 agents (the paper's setting), the `cpu` network, and a
common warm start (checkpoints/cpu_max.pt) so that episodes finish and the
'convergence' half of the claim can be tested. No demonstration prior: the
loss is the TD loss alone. Constant lr, target copies every 200 updates.
`twins`: train.train_twins, the average (Eq. 2) and max (Eq. 5) learners on
the same batches, both starting from the warm start's weights (which were
trained with Eq. 5 at alpha 0.1675: a head start for the max learner);
`twins-fresh`: the same with both learners from fresh weights of one seed (the
warm start still acts); `own`: train.train, each arm collecting its own data.
Results go to results/fig4/ (runs/ is git-ignored); notebook 02 draws them.
"""
from __future__ import annotations

import csv
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import train as T  # noqa: E402

RESULTS = ROOT / "results" / "fig4"
WARM_START = ROOT / "checkpoints" / "cpu_max.pt"
UPDATES = 300
SETTING = dict(start_agents=10, max_agents=10, start_size=10, max_size=10, curriculum=False,
               prior="none", demo_envs=0, lr=1e-4, lr_milestones=(1.0,), target_every=200,
               learning_starts=10_000, random_warm_up=False, eval_every=100, val_agents=(10,),
               val_size=10, val_instances=50, threads=1)


def config(alpha: float, seed: int, updates: int = UPDATES, **overrides) -> T.Config:
    return T.make_config("cpu", **{**SETTING, "alpha": alpha, "seed": seed, "updates": updates,
                                   "init": str(WARM_START), **overrides})


def twins(alpha: float, seed: int, updates: int = UPDATES, progress: bool = False,
          fresh: bool = False) -> dict:
    cfg = config(alpha, seed, updates, **({"init": ""} if fresh else {}))
    out = T.train_twins(cfg, WARM_START, terms=("average", "max"), progress=progress)
    RESULTS.mkdir(parents=True, exist_ok=True)
    log = out["log"]
    path = RESULTS / f"twins{'_fresh' if fresh else ''}_a{alpha:g}_s{seed}.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(list(log))
        w.writerows(zip(*(log[k].tolist() for k in log)))
    return out


def own(alpha: float, term: str, seed: int, updates: int = UPDATES):
    out = ROOT / "runs" / "fig4" / f"own_{term}_a{alpha:g}_s{seed}"
    if out.exists():
        shutil.rmtree(out)
    T.train(config(alpha, seed, updates, term=term), out, progress=False, echo=lambda s: None)
    RESULTS.mkdir(parents=True, exist_ok=True)
    shutil.copy(out / "log.csv", RESULTS / f"own_{term}_a{alpha:g}_s{seed}.csv")


def read(path) -> dict:
    """A results/fig4 CSV as {column: array}."""
    return T.read_log(path)


if __name__ == "__main__":
    args = sys.argv[1:]
    if len(args) >= 3 and args[0] in ("twins", "twins-fresh"):
        for s in args[2:]:
            twins(float(args[1]), int(s), fresh=args[0] == "twins-fresh")
    elif len(args) >= 4 and args[0] == "own" and args[2] in ("average", "max", "none"):
        for s in args[3:]:
            own(float(args[1]), args[2], int(s))
    else:
        sys.exit(__doc__)
