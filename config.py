"""One training run's settings, and the command line that sets them.

`Config` is one run: every field is a `train.py` flag (--field-name) with its default, its
rule and its help text; the defaults are the `cpu` preset, what `python train.py` runs, and
`PRESETS` says how the others differ from it. `parse_args` is train.py's command line:
`--help` shows the flags a newcomer uses (NEWCOMER), `--help-all` every flag in HELP_GROUPS.
"""
import argparse
import dataclasses
import math
import re
import sys

import numpy as np

import cors
import run_folder
from env import CONFLICT_RULES, _is_real
from model import PRECISIONS, ModelConfig

# ============================================================== config
# Each field: its default, its rule (a test and what it asks for), its --help.

def ge(low): return (lambda v: v >= low), f">= {low}"                    # noqa: E704
def gt(low): return (lambda v: v > low), f"> {low}"                      # noqa: E704
def one_of(choices): return (lambda v: v in choices), f"one of {choices}"  # noqa: E704
def counts(v) -> bool: return all(int(x) == x >= 1 for x in v)           # noqa: E704


def unit(open_low: bool = False):
    """[0, 1], or (0, 1] with `open_low`."""
    return (lambda v: (0 < v if open_low else 0 <= v) and v <= 1,
            f"in {'(' if open_low else '['}0, 1]")


COUNTS = (lambda v: len(v) > 0 and counts(v), "agent counts >= 1, comma-separated")
ANY = (lambda v: True, "")
TYPES = {int: (lambda v: isinstance(v, (int, np.integer)) and not isinstance(v, bool),
               "an integer"),
         float: (lambda v: _is_real(v) and math.isfinite(v), "a finite number"),
         bool: (lambda v: isinstance(v, bool), "true or false"),
         str: (lambda v: isinstance(v, str), "a string"),
         tuple: (lambda v: isinstance(v, tuple) and all(_is_real(x) and math.isfinite(x)
                                                        for x in v), "a tuple of finite numbers")}


LEGACY_FIELDS = ("bf16_encoder",)
"""fields of older config.json / policy files, read and ignored: the encoder's precision
is now chosen at run time (--precision), never by the file (docs/differences.md 30)"""


def setting(default, rule=ANY, doc: str = ""):
    return dataclasses.field(default=default, metadata=dict(rule=rule, doc=doc))


@dataclasses.dataclass
class Config:
    """One training run. Every field is a command-line flag (--field-name); the defaults
    are the `cpu` preset, what `python train.py` runs, and PRESETS says how the others
    differ from it."""

    preset: str = setting("cpu", (lambda v: v in PRESETS, "a preset name"), "the preset it began")
    seed: int = setting(0, ge(0), "seeds numpy (instances, exploration, replay) and torch")
    init: str = setting("", ANY, "policy.pt or checkpoint.pt to start from; empty: fresh weights")
    # -- reward (paper §IV)
    term: str = setting("max", one_of(cors.TERMS), "CoRS term: max (Eq. 5, the paper's), "
                        "average (Eq. 2), none (plain DHC), near (a control, not the paper: "
                        "cors.near_term)")
    alpha: float = setting(cors.PAPER_ALPHA, unit(), "cooperation coefficient of Eq. (1)")
    conflict: str = setting("paper", one_of(CONFLICT_RULES), "vertex-conflict rule: paper "
                            "(all movers bounce) or dhc (lowest index wins)")
    # -- network (docs/design.md §3)
    channels: int = setting(16, ge(1), "encoder width C (paper: 128)")
    hidden: int = setting(64, ge(1), "GRU hidden size H (paper: 256)")
    precision: str = setting("auto", one_of(PRECISIONS), "the conv encoder's precision: auto "
                             "(bf16 where the CPU or GPU runs it natively, else float32), float32 "
                             "or bf16 (emulated, ~10x slower, where not native)")
    # -- curriculum (paper §V; DHC)
    start_agents: int = setting(1, ge(1), "the fewest agents a training map has")
    start_size: int = setting(10, ge(2), "the smallest training map's side")
    max_agents: int = setting(16, ge(1), "the curriculum stops adding agents here (paper: 10); "
                            "without it, the mixture's most agents")
    max_size: int = setting(40, ge(2), "... and growing the map here (paper: 40)")
    size_step: int = setting(5, ge(1), "map sides go from start_size to max_size in these steps")
    crowd_agents: tuple = setting((), (counts, COUNTS[1]), "agent counts above max_agents "
                                  "added to the fixed mixture on max_size maps, e.g. 32,64")
    curriculum: bool = setting(False, ANY, "False: every setting up to (max_agents, max_size) "
                               "is unlocked from the start, a fixed uniform mixture")
    unlock_success: float = setting(0.9, unit(open_low=True), "unlock (n+1, L) and (n, L+5) "
                                    "at this success ...")
    unlock_window: int = setting(200, ge(1), "... over a setting's last this many episodes")
    density: float = setting(-1.0, (lambda v: v <= 0.5, "< 0 (DHC's density) or in [0, 0.5]"),
                             "obstacle density; < 0: DHC's triangular(0, .33, .5)")
    episode_steps: int = setting(256, ge(1), "a training episode's step limit (the test protocol's: 256)")
    train_files: str = setting("", ANY, "instead of random maps: a .npz instance file or a folder "
                               "of them; each episode draws a file, then one of its instances, "
                               "from its own stream (seed, 2): every arm of a seed gets the same "
                               "sequence of instances, in the order episodes start (needs "
                               "--no-curriculum; the files fix the maps and agent counts, so "
                               "no --max-agents, sizes or --density)")
    # -- actors
    num_envs: int = setting(16, ge(1), "environments in lock-step; env k explores with "
                            "epsilon_base^(1 + epsilon_alpha k/(K-1))")
    epsilon_base: float = setting(0.4, unit(open_low=True), "the most exploring env's epsilon "
                                  "(DHC/Ape-X: 0.4)")
    epsilon_alpha: float = setting(7.0, ge(0), "how fast epsilon falls across the envs "
                                   "(DHC/Ape-X: 7; 0: every env at epsilon_base)")
    agent_steps_per_update: int = setting(400, ge(1), "agent-steps collected (at least) "
                                          "between two learner updates")
    # -- replay
    buffer_agent_steps: int = setting(400_000, ge(1), "the replay's size, in agent-steps")
    learning_starts: int = setting(20_000, ge(1), "agent-steps in the buffer before the first "
                                   "update (DHC: 50k transitions)")
    random_warm_up: bool = setting(True, ANY, "act at random until learning starts (DHC: "
                                   "epsilon-greedy from the start)")
    seq_len: int = setting(20, ge(1), "T: steps per replay chunk that get a TD target (CoRS: 20)")
    burn_in: int = setting(8, ge(0), "steps before a chunk that warm its stored hidden state")
    n_step: int = setting(2, ge(1), "n of the n-step TD target (DHC: 2)")
    gamma: float = setting(0.99, unit(open_low=True), "the discount")
    prio_alpha: float = setting(0.6, unit(), "prioritized replay: sampling ~ priority^alpha")
    prio_beta: float = setting(0.4, unit(), "prioritized replay: importance weight exponent")
    prio_eta: float = setting(0.9, unit(), "priority = eta max|td| + (1 - eta) mean|td| (R2D2)")
    # -- learner
    batch_size: int = setting(128, ge(1), "agent-sequences per update (DHC, CoRS: 192)")
    lr: float = setting(1e-3, gt(0), "Adam's learning rate (paper: 1e-4)")
    lr_milestones: tuple = setting((0.5, 0.8), (lambda v: all(0 <= x <= 1 for x in v) and list(
        v) == sorted(v), "non-decreasing fractions in [0, 1]"), "lr halves at these fractions")
    grad_clip: float = setting(40.0, gt(0), "the gradient's norm is clipped to this")
    double_q: bool = setting(False, ANY, "double DQN (van Hasselt et al. 2016): the online "
                             "network picks the bootstrap action, the target network values it "
                             "(DHC and CoRS: plain max)")
    mc_bound: bool = setting(False, ANY, "TD targets raised to the discounted return the "
                             "episode went on to get, where it terminated: a lower bound of Q* "
                             "(He et al. 2017, optimality tightening; DHC and CoRS: none)")
    target_every: int = setting(50, ge(1), "updates between target-network copies (DHC: 2000)")
    ema: float = setting(0.0, (lambda v: 0 <= v < 1, "in [0, 1)"), "a Polyak average of the "
                         "online weights, w <- ema * w + (1 - ema) * online after every update, "
                         "is what validation plays and policy.pt holds (0: the online weights; "
                         "DHC and CoRS: none). Acting and the TD targets are unchanged")
    updates: int = setting(3600, ge(0), "length of the run in learner updates (paper: 500k)")
    # -- the demonstration prior (DQfD's large-margin loss; not in the paper)
    prior: str = setting("pibt", one_of(("none", "greedy", "pibt")), "expert whose moves a "
                         "margin loss asks Q to prefer: greedy (a shortening move) or pibt")
    prior_weight: float = setting(1.0, ge(0), "its weight where the agent sees no other agent")
    prior_crowded_weight: float = setting(1.0, ge(0), "... and where it sees another agent")
    prior_margin: float = setting(0.8, ge(0), "the margin loss's margin (DQfD: 0.8)")
    expert_ties: str = setting("order", one_of(("order", "random", "approve")), "PIBT's ties: "
                               "action order, random, or approve (order; label every tie)")
    demo_envs: int = setting(4, ge(0), "this many environments (the most exploring ones) "
                             "follow the expert: demonstrations in the replay (DQfD)")
    # -- validation: the greedy policy (epsilon = 0) on fixed fresh instances
    actor_escape: int = setting(0, ge(0), "acting agents stalled this many steps act at random")
    eval_every: int = setting(500, ge(0), "updates between validations (and one at the end)")
    val_agents: tuple = setting((1, 4, 8, 16), COUNTS, "validation's agent counts, one curve each")
    val_size: int = setting(40, ge(2), "validation maps' side")
    val_instances: int = setting(50, ge(1), "validation instances per agent count")
    val_seed: int = setting(777, ge(0), "never the test sets' seed")
    val_steps: int = setting(0, ge(0), "validation's episode limit; 0: the test protocol's "
                             "(256 up to 40x40, 386 on 80x80)")
    val_files: str = setting("", ANY, "instead of --val-size/--val-agents: validate on the "
                             "instances of this .npz file or folder of them, one curve per file")
    # -- run
    log_every: int = setting(50, ge(1), "updates between log lines (log.csv rows)")
    checkpoint_every: int = setting(500, ge(1), "updates between checkpoints (what --resume "
                                    "and Ctrl-C go back to)")
    threads: int = setting(1, ge(1), "torch threads in each of the two loops (acting, learning)")
    overlap: bool = setting(True, ANY, "act in a second thread while the learner updates, on "
                            "the second core; the results are the same without it")
    device: str = setting("cpu", (lambda v: re.fullmatch(r"cpu|auto|cuda(:\d+)?", v) is not None,
                                  "cpu, cuda, cuda:N or auto"), "auto: cuda when present")

    def model_config(self) -> ModelConfig:
        return ModelConfig(self.channels, self.hidden)

    @classmethod
    def from_dict(cls, saved) -> "Config":
        """A config as config.json or a policy file stores it (lists for tuples)."""
        if not isinstance(saved, dict):
            raise ValueError(f"a saved config must be a dict of fields, got {type(saved).__name__}")
        saved = {k: v for k, v in saved.items() if k not in LEGACY_FIELDS}
        unknown = set(saved) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"saved config has fields this code does not know: {sorted(unknown)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in saved.items()})

    def check(self) -> "Config":
        """Every field against its type and rule, then the fields that bound each other."""
        for f in dataclasses.fields(self):
            value, flag = getattr(self, f.name), "--" + f.name.replace("_", "-")
            for ok, wanted in (TYPES[f.type], f.metadata["rule"]):
                if not ok(value):
                    raise ValueError(f"{flag} must be {wanted}, got {value!r}")
        crowds = self.crowd_agents
        for wrong, message in [
            (self.start_agents > self.max_agents or self.start_size > self.max_size,
             "need start_agents <= max_agents and start_size <= max_size"),
            (crowds and self.curriculum,
             f"--crowd-agents {crowds} adds to the fixed mixture: it needs --no-curriculum"),
            (crowds and (min(crowds) <= self.max_agents or len(set(crowds)) < len(crowds)),
             f"--crowd-agents {crowds} must be distinct counts above --max-agents "
             f"({self.max_agents})"),
            (crowds and 4 * max(crowds) > self.max_size ** 2,
             f"--crowd-agents {crowds}: {max(crowds, default=0)} agents need "
             f"{2 * max(crowds, default=0)} free cells for their starts and goals; a "
             f"{self.max_size}x{self.max_size} map at the densest training density (0.5) has "
             f"about {self.max_size ** 2 // 2}"),
            (self.learning_starts > self.buffer_agent_steps,
             f"--learning-starts {self.learning_starts} is more than the buffer holds "
             f"(--buffer-agent-steps {self.buffer_agent_steps}): training would never start"),
            (self.train_files and self.curriculum,
             f"--train-files {self.train_files} is a fixed mixture: it needs --no-curriculum"),
            (self.train_files and self.crowd_agents,
             "--crowd-agents adds random maps: it does not go with --train-files"),
            (self.demo_envs and (self.prior == "none" or self.demo_envs >= self.num_envs),
             f"--demo-envs {self.demo_envs} needs a --prior to follow and fewer than "
             f"--num-envs ({self.num_envs}) environments"),
            (self.checkpoint_every % self.log_every,
             f"--checkpoint-every ({self.checkpoint_every}) must be a multiple of --log-every "
             f"({self.log_every}), so a resumed run logs as the uninterrupted one"),
            (self.eval_every and self.eval_every % self.log_every,
             f"--eval-every ({self.eval_every}) must be a multiple of --log-every "
             f"({self.log_every})")]:
            if wrong:
                raise ValueError(message)
        return self


PRESETS = {
    # Proves every piece runs; the tests use it. About 15 s on a 2-core AVX2 CPU.
    "smoke": dict(channels=8, hidden=16, max_agents=3, max_size=15, curriculum=True, num_envs=4,
                  agent_steps_per_update=64, buffer_agent_steps=20_000, learning_starts=300,
                  episode_steps=64, batch_size=8, seq_len=8, burn_in=2, updates=40,
                  target_every=10, log_every=10, checkpoint_every=20, lr_milestones=(0.2, 0.6),
                  prior="none", demo_envs=0, eval_every=20, val_agents=(1, 2), val_size=10,
                  val_instances=5),
    # What `python train.py` runs, Config's defaults: about an hour on a 2-core AVX2 CPU
    # (65 min measured beside another run). The recipe the ablation chose
    # (docs/experiments/ablation.md) with a 16-channel encoder and 3600 updates,
    # the cut that fits the hour (docs/experiments/speed.md).
    "cpu": dict(),
    # The recipe of the shipped checkpoints/cpu_max.pt and of the experiments (ablation,
    # crowds, CoRS-DHC against DHC, Fig. 4), which pin it: the 32/64 network, 6000
    # updates; 45 min on a CPU with native bf16, about 3 h on an AVX2 one
    # (docs/experiments/speed.md).
    "cpu-wide": dict(channels=32, updates=6000),
    # The paper's sizes and schedule (§V), for a GPU: DHC's curriculum to 10 agents, no prior.
    "paper": dict(channels=128, hidden=256, precision="float32", max_agents=10, curriculum=True,
                  batch_size=192, lr=1e-4, lr_milestones=(0.2, 0.6), target_every=2000,
                  updates=500_000, learning_starts=50_000, buffer_agent_steps=2_000_000,
                  agent_steps_per_update=200, prior="none", demo_envs=0, checkpoint_every=5000,
                  log_every=500, device="auto"),
}


def make_config(preset: str = "cpu", **overrides) -> Config:
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {sorted(PRESETS)}")
    return Config(preset=preset, **{**PRESETS[preset], **overrides}).check()


# ============================================================== command line

def _comma_separated(item: type):
    """An argparse type: comma-separated numbers of type `item`, as a tuple."""
    def parse(text: str) -> tuple:
        try:
            return tuple(item(x) for x in text.split(","))
        except ValueError:
            kind = "integers" if item is int else "numbers"
            raise argparse.ArgumentTypeError(f"must be comma-separated {kind}, got {text!r}") \
                from None
    return parse


FIXED_BY_TRAIN_FILES = ("start_agents", "max_agents", "start_size", "max_size", "size_step",
                        "density")
"""the random-map settings a --train-files run ignores: given with it on the command line,
they are refused (a Config built in code is not checked for them)"""


NEWCOMER = ("preset", "term", "alpha", "updates", "seed", "init", "precision", "threads",
            "device")
"""the Config flags `--help` shows (with --out, --resume, --no-progress); --help-all shows all"""
HELP_GROUPS = {
    "the paper's recipe (§V, DHC)": (
        "conflict", "channels", "hidden", "start_agents", "start_size", "max_agents", "max_size",
        "size_step", "curriculum", "unlock_success", "unlock_window", "density", "episode_steps",
        "num_envs", "epsilon_base", "epsilon_alpha", "buffer_agent_steps", "learning_starts",
        "seq_len", "burn_in", "n_step", "gamma", "prio_alpha", "prio_beta", "prio_eta",
        "batch_size", "lr", "lr_milestones", "grad_clip", "target_every"),
    "the project's levers (not in the paper; docs/differences.md)": (
        "random_warm_up", "agent_steps_per_update", "prior", "prior_weight",
        "prior_crowded_weight", "prior_margin", "demo_envs", "eval_every", "val_agents",
        "val_size", "val_instances", "val_seed"),
    "experiment switches (each names the study that uses it)": (
        "double_q", "mc_bound", "ema", "actor_escape", "crowd_agents", "expert_ties",
        "train_files", "val_files", "val_steps"),
    "plumbing": ("log_every", "checkpoint_every", "overlap"),
}
SWITCH_USERS = {"double_q": "experiments/small_iql.py", "mc_bound": "experiments/small_iql.py",
                "ema": "experiments/small_iql.py", "actor_escape": "experiments/crowds.py",
                "crowd_agents": "experiments/crowds.py", "expert_ties": "experiments/crowds.py",
                "train_files": "experiments/coop.py", "val_files": "experiments/coop.py",
                "val_steps": "experiments/coop.py"}
DESCRIPTION = """Train CoRS-DHC in one process: IQL over a shared DHC network, CoRS rewards.

    python train.py                          # the CPU preset (about an hour on 2 cores)
    python train.py --preset smoke           # about 15 s, to see every piece run
    python train.py --term none              # plain DHC rewards
    python train.py --resume runs/NAME       # continue a killed run"""
USAGE = ("python train.py [--preset P] [--term T] [--alpha A] [--updates N] [--seed S] "
         "[--out DIR] [FLAG ...] | --resume DIR [--updates N]")


def build_parser(every_flag: bool = False) -> argparse.ArgumentParser:
    """The command line: every Config field a flag. `--help` lists the NEWCOMER flags;
    with `every_flag` (--help-all) every flag shows, in HELP_GROUPS."""
    parser = run_folder.OneLineParser(usage=USAGE, description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=None if every_flag else
                                     "python train.py --help-all lists every flag, in groups")
    parser.add_argument("--out", help="run folder [runs/<preset>_<term>_a<alpha>_s<seed>_<time>]")
    parser.add_argument("--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--help-all", action="store_true", help="every flag, in groups")
    groups = {name: parser.add_argument_group(name) for name in HELP_GROUPS}
    where = {field: groups[name] for name, fields in HELP_GROUPS.items() for field in fields}
    for f in dataclasses.fields(Config):
        flag = "--" + f.name.replace("_", "-")
        help_ = f.metadata["doc"] + (f" ({SWITCH_USERS[f.name]})" if f.name in SWITCH_USERS
                                     else "") + f" [{f.default}]"
        if f.name not in NEWCOMER and not every_flag:
            help_ = argparse.SUPPRESS
        into = where.get(f.name, parser) if every_flag else parser
        if f.name == "preset":
            into.add_argument(flag, choices=sorted(PRESETS), help=help_)
        elif f.type is bool:
            into.add_argument(flag, action=argparse.BooleanOptionalAction, help=help_)
        elif f.type is tuple:
            item = type(f.default[0]) if f.default else int
            into.add_argument(flag, type=_comma_separated(item),
                              help=help_ if help_ == argparse.SUPPRESS
                              else help_ + " (comma-separated)")
        else:
            into.add_argument(flag, type=f.type, help=help_)
    return parser


def parse_args(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--help-all" in argv:
        build_parser(every_flag=True).print_help()
        sys.exit(0)
    parser = build_parser()
    args = parser.parse_args(argv)
    overrides = {f.name: getattr(args, f.name) for f in dataclasses.fields(Config)
                 if f.name != "preset" and getattr(args, f.name) is not None}
    if args.resume is not None:
        given = [k for k, v in vars(args).items()
                 if k not in ("resume", "no_progress", "updates", "help_all")
                 and v is not None]
        if given:
            parser.error("--resume continues a run with its own config and folder; only --updates "
                         f"may change (got {', '.join('--' + k.replace('_', '-') for k in given)})")
    for name in ("train_files", "val_files", "init"):
        if overrides.get(name) == "":
            parser.error(f"--{name.replace('_', '-')} '' names no file (an unset shell "
                         "variable?); leave the flag out for its default")
    if overrides.get("val_files"):
        moot = [k for k in ("val_agents", "val_size", "val_instances", "val_seed")
                if k in overrides]
        if moot:
            parser.error(f"--val-files {overrides['val_files']} fixes the validation "
                         "instances; it does not go with "
                         f"{', '.join('--' + k.replace('_', '-') for k in moot)}")
    if overrides.get("train_files"):
        moot = [k for k in FIXED_BY_TRAIN_FILES if k in overrides]
        if moot:
            parser.error(f"--train-files {overrides['train_files']} fixes the maps and agent "
                         "counts; it does not go with "
                         f"{', '.join('--' + k.replace('_', '-') for k in moot)}")
    return args, overrides
