"""The paper's Fig. 4 (training loss, Eq. 2 against Eq. 5) rerun so it can show the effect.

    python -m experiments.fig4 twins ALPHA SEED [SEED ...]        # twin learners, one data stream
    python -m experiments.fig4 twins-fresh ALPHA SEED [SEED ...]  # ... the learners from fresh weights
    python -m experiments.fig4 own ALPHA TERM SEED [SEED ...]     # the usual runs, each its own data

10x10 maps with 10 agents (the paper's setting), the `cpu` network, and a
common warm start (checkpoints/cpu_max.pt) so that episodes finish and the
'convergence' half of the claim can be tested. No demonstration prior: the
loss is the TD loss alone. Constant lr, target copies every 200 updates.
`twins`: `train_twins` below, the average (Eq. 2) and max (Eq. 5) learners on
the same batches, both starting from the warm start's weights (which were
trained with Eq. 5 at alpha 0.1675: a head start for the max learner);
`twins-fresh`: the same with both learners from fresh weights of one seed (the
warm start still acts); `own`: train.train, each arm collecting its own data.
Results go to results/fig4/ (runs/ is git-ignored); notebook 02 draws them.
"""
import collections
import copy
import dataclasses

import numpy as np
import torch
from tqdm import tqdm

import cors
import evaluate
import model
import run_folder
import train
from experiments.runner import ROOT, claim, cli, distinct, number_arg, seeds_arg, usage

RESULTS = ROOT / "results" / "fig4"
WARM_START = ROOT / "checkpoints" / "cpu_max.pt"
UPDATES = 300
SETTING = dict(channels=32, hidden=64,      # the warm start's network
               start_agents=10, max_agents=10, start_size=10, max_size=10, curriculum=False,
               prior="none", demo_envs=0, lr=1e-4, lr_milestones=(1.0,), target_every=200,
               learning_starts=10_000, random_warm_up=False, eval_every=100, val_agents=(10,),
               val_size=10, val_instances=50, threads=1)


# ============================================================== twin learners

class TermRecorder:
    """A ShapedEnv that also keeps, step by step, the CoRS terms named in
    `terms` (Eq. 5 from the state before the step, Eq. 2 from the others'
    actual rewards), so an episode can be scored under each of them."""

    def __init__(self, shaped: cors.ShapedEnv, terms: tuple):
        self.shaped, self.terms = shaped, terms
        self.log = {name: [] for name in terms if name != "none"}

    def __getattr__(self, name):
        return getattr(self.__dict__["shaped"], name)

    def reset(self):
        return self.shaped.reset()

    def step(self, actions):
        before = self.shaped.positions
        if "max" in self.log:                                      # Eq. (5)
            self.log["max"].append(cors.max_neighbour_term(self.shaped.env, actions))
        out = self.shaped.step(actions)
        if "average" in self.log:                                  # Eq. (2)
            self.log["average"].append(cors.average_term(out[4]["raw_rewards"], before))
        return out


@dataclasses.dataclass
class TwinEpisode(train.Episode):
    returns_by_term: dict = None    # {term: (L, n) float32}: the n-step return under that term


class TwinActors(train.Actors):
    """train.Actors whose episodes also carry their n-step returns under every term."""

    def __init__(self, cfg, net, curriculum, rng, terms: tuple):
        self.terms = terms
        super().__init__(cfg, net, curriculum, rng)

    def make_env(self, grid, starts, goals):
        return TermRecorder(super().make_env(grid, starts, goals), self.terms)

    def episode(self, s: dict, terminated: bool) -> TwinEpisode:
        ep, cfg = super().episode(s, terminated), self.cfg
        raw = np.stack(s["record"]["raw"])
        by_term = {}
        for name in self.terms:                                    # Eq. (1) per term
            shaped = raw if name == "none" else cors.shape(raw, np.stack(s["env"].log[name]),
                                                           cfg.alpha)
            by_term[name] = train.n_step_targets(shaped.astype(np.float32), terminated,
                                                 cfg.n_step, cfg.gamma)[0]
        fields = {f.name: getattr(ep, f.name) for f in dataclasses.fields(train.Episode)}
        return TwinEpisode(**fields, returns_by_term=by_term)


class TwinReplay(train.Replay):
    """A replay whose batches hold a `returns_<term>` column per term."""

    def _collate(self, chunks) -> dict:
        batch = super()._collate(chunks)
        for name in chunks[0][0].returns_by_term:
            column = np.zeros_like(batch["returns"])
            for ep, _, cols, (t, kt) in self.window(chunks):
                column[kt, cols] = ep.returns_by_term[name][t]
            batch[f"returns_{name}"] = column
        return batch


@torch.no_grad()
def held_out_mse(learner: train.Learner, batch: dict) -> float:
    """Unweighted mean squared TD error on a fixed batch never trained on."""
    _, q_taken, y, mask, _, _ = learner.td(batch)
    return float((((y - q_taken) ** 2) * mask).sum() / mask.sum())


def train_twins(cfg: train.Config, behaviour, terms=("average", "max"),
                held_out_agents: int = 512, log_every: int = 25, progress: bool = True) -> dict:
    """Learners that differ only in their CoRS term, on one data stream (the
    paper's Fig. 4 without the confound of different data): a frozen
    `behaviour` policy (policy.pt) acts with the actors' epsilons and fills one
    replay whose episodes carry the n-step returns under every term; every
    update draws one batch, uniformly (prio_alpha = 0), and each learner takes
    a step on it toward its own targets. All learners start from the same
    weights (`cfg.init`, or fresh from `cfg.seed`). A held-out batch of
    `held_out_agents` agent-sequences, collected first and never trained on,
    gives each learner's unweighted mean squared TD error. Returns {"log":
    {column: array}, "learners": {term: Learner}}; columns: update, and per
    term <term>_loss (the TD loss of the interval, as trained), <term>_held_out,
    <term>_val_success / _val_return (its greedy policy on cfg's validation)."""
    cfg = dataclasses.replace(cfg, prio_alpha=0.0).check()
    torch.set_num_threads(cfg.threads)
    device = model.resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    actor_net, _ = model.load_policy(behaviour, device)
    if actor_net.config != cfg.model_config():
        raise ValueError(f"the behaviour policy's network {actor_net.config} differs from the "
                         f"learners' {cfg.model_config()}")
    start = train.initial_network(cfg, device)
    learners = {name: train.Learner(cfg, copy.deepcopy(start), device) for name in terms}
    actors = TwinActors(cfg, actor_net, train.Curriculum(cfg), rng, tuple(terms))
    held, replay = TwinReplay(cfg), TwinReplay(cfg)
    while held.agent_steps < 4 * held_out_agents * cfg.seq_len:
        actors.step(held)
    held_batch = held.sample(rng, held_out_agents)[2]
    validation = evaluate.Validation(cfg) if cfg.eval_every else None
    log, losses = collections.defaultdict(list), collections.defaultdict(list)
    bar = tqdm(total=cfg.updates, disable=not progress, desc="twins", unit="upd")
    for u in range(1, cfg.updates + 1):
        collected = 0
        while collected < cfg.agent_steps_per_update or replay.agent_steps < cfg.learning_starts:
            collected += actors.step(replay)[0]
        _, weight, batch = replay.sample(rng, cfg.batch_size)
        for name, learner in learners.items():
            own = dict(batch, returns=batch[f"returns_{name}"])
            losses[name].append(learner.learn(weight, own)[0]["td_loss"])
        bar.update(1)
        if u % log_every == 0 or u == cfg.updates:
            log["update"].append(u)
            for name, learner in learners.items():
                log[f"{name}_loss"].append(float(np.mean(losses[name])))
                log[f"{name}_held_out"].append(held_out_mse(
                    learner, dict(held_batch, returns=held_batch[f"returns_{name}"])))
                validated = validation and (u % cfg.eval_every == 0 or u == cfg.updates)
                row = validation(learner.net) if validated else {}
                n = cfg.val_agents[0]
                if validation:
                    log[f"{name}_val_success"].append(row.get(f"val{n}_success", float("nan")))
                    log[f"{name}_val_return"].append(row.get(f"val{n}_return", float("nan")))
            losses.clear()
    bar.close()
    return dict(log={k: np.array(v) for k, v in log.items()}, learners=learners)


# ============================================================== the runs

def config(alpha: float, seed: int, updates: int = UPDATES, **overrides) -> train.Config:
    return train.make_config("cpu-wide", **{**SETTING, "alpha": alpha, "seed": seed, "updates": updates,
                                   "init": str(WARM_START), **overrides})


def twins(alpha: float, seed: int, updates: int = UPDATES, progress: bool = False,
          fresh: bool = False) -> dict:
    cfg = config(alpha, seed, updates, **({"init": ""} if fresh else {}))
    path = RESULTS / f"twins{'_fresh' if fresh else ''}_a{alpha:g}_s{seed}.csv"
    claim(path)
    out = train_twins(cfg, WARM_START, terms=("average", "max"), progress=progress)
    RESULTS.mkdir(parents=True, exist_ok=True)
    log = out["log"]
    run_folder.write_csv_atomic(path, None, [list(log)] + list(zip(*(log[k].tolist() for k in log))))
    return out


def own(alpha: float, term: str, seed: int, updates: int = UPDATES):
    out = ROOT / "runs" / "fig4" / f"own_{term}_a{alpha:g}_s{seed}"
    claim(RESULTS / f"own_{term}_a{alpha:g}_s{seed}.csv")
    run_folder.clear_run_dir(out)               # under its lock: never a live run's folder
    train.train(config(alpha, seed, updates, term=term), out, progress=False, echo=lambda s: None)
    RESULTS.mkdir(parents=True, exist_ok=True)
    run_folder.copy_atomic(out / "log.csv", RESULTS / f"own_{term}_a{alpha:g}_s{seed}.csv")


def read(path) -> dict:
    """A results/fig4 CSV as {column: array}."""
    return run_folder.read_log(path)


def main(argv: list):
    args = argv
    distinct(args[2:] if args[:1] != ["own"] else args[3:], "seed")
    alpha = evaluate.number(0, 1)
    if len(args) >= 3 and args[0] in ("twins", "twins-fresh"):
        for s in seeds_arg(",".join(args[2:]), "SEED"):
            twins(number_arg("ALPHA", args[1], alpha), s, fresh=args[0] == "twins-fresh")
    elif len(args) >= 4 and args[0] == "own" and args[2] in ("average", "max", "none"):
        for s in seeds_arg(",".join(args[3:]), "SEED"):
            own(number_arg("ALPHA", args[1], alpha), args[2], s)
    else:
        usage(__doc__, argv, "experiments.fig4", ("twins ALPHA SEED ...",
                                                  "twins-fresh ALPHA SEED ...",
                                                  "own ALPHA TERM SEED ..."))


if __name__ == "__main__":
    cli(main)
