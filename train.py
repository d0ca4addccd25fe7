"""Train CoRS-DHC in one process: IQL over a shared DHC network, CoRS rewards.

    python train.py                          # the CPU preset (about 45 min on 2 cores)
    python train.py --preset smoke           # seconds, to see it run
    python train.py --term none              # plain DHC rewards
    python train.py --resume runs/NAME       # continue a killed run

Reads top to bottom in the order of the algorithm (design.md §4):
config -> curriculum -> replay (episode chunks, prioritized) -> actors (lock-stepped
environments, per-actor epsilon, the expert's labels) -> learner (2-step DQN with a
target network, on sequences, plus the demonstration prior's margin loss) ->
checkpoints -> validation, logging -> the loop -> the command line.

Shape legend: S window steps, T trained steps, N agents (flat over the batch).
"""
from __future__ import annotations

import argparse
import collections
import contextlib
import copy
import csv
import dataclasses
import io
import json
import math
import operator
import os
import pickle
import re
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F
from tqdm import tqdm

import cors
import evaluate
from env import (CONFLICT_RULES, TESTSET_DENSITY, GridEnv, Rewards, _is_real, step_limit,
                 generate_instances, random_instance)
from model import ModelConfig, Network, comm_neighbours

CHECKPOINT_FORMAT = "cors-checkpoint-1"
POLICY_FORMAT = "cors-policy-1"


# ============================================================== config

@dataclasses.dataclass
class Config:
    """One training run. Every field is a command-line flag (--field-name)."""

    preset: str = "cpu"
    """the preset this config started from (informational)"""
    seed: int = 0
    """seeds numpy (instances, exploration, replay sampling) and torch (weights)"""
    init: str = ""
    """policy.pt or checkpoint.pt whose weights start the run (fine-tuning, as
    tune_alpha.py does); empty: fresh weights"""
    # -- reward (paper §IV)
    term: str = "max"
    """CoRS term: max (Eq. 5, the paper's), average (Eq. 2), none (plain DHC)"""
    alpha: float = cors.PAPER_ALPHA
    """cooperation coefficient of Eq. (1); the paper's final value is 0.1675"""
    conflict: str = "paper"
    """vertex-conflict rule: paper (all movers bounce) or dhc (lowest index wins)"""
    # -- network (design.md §3)
    channels: int = 32
    """encoder width C (paper: 128)"""
    hidden: int = 64
    """GRU hidden size H (paper: 256)"""
    bf16_encoder: bool = True
    """bfloat16 autocast in the conv encoder (CPU speed)"""
    # -- curriculum (paper §V; DHC)
    start_agents: int = 1
    start_size: int = 10
    max_agents: int = 10
    """the curriculum stops adding agents here (paper: 10)"""
    max_size: int = 40
    """... and growing the map here (paper: 40); start = max fixes one setting"""
    size_step: int = 5
    crowd_agents: tuple = ()
    """agent counts above max_agents added to the fixed mixture (no
    curriculum) on max_size maps only: the test sets' crowds, e.g. 32,64"""
    curriculum: bool = True
    """False: every setting from (start_agents, start_size) to (max_agents,
    max_size) is unlocked from the start, a fixed uniform mixture"""
    unlock_success: float = 0.9
    """unlock (n+1, L) and (n, L+5) once a setting reaches this success ..."""
    unlock_window: int = 200
    """... over its last this many episodes"""
    density: float = -1.0
    """obstacle density of training maps; < 0 draws DHC's triangular(0, .33, .5)"""
    episode_steps: int = 256
    # -- actors
    num_envs: int = 16
    """environments stepped in lock-step; env k explores with 0.4^(1 + 7k/(K-1))"""
    agent_steps_per_update: int = 400
    """agent-steps collected between two learner updates"""
    # -- replay
    buffer_agent_steps: int = 400_000
    learning_starts: int = 20_000
    """agent-steps in the buffer before the first update (DHC: 50k transitions)"""
    random_warm_up: bool = True
    """act uniformly at random until learning starts (DHC: epsilon-greedy from the start)"""
    seq_len: int = 20
    """T: steps per replay chunk that get a TD target (CoRS: 20)"""
    burn_in: int = 8
    """steps before a chunk, run without gradient to warm the stored hidden state"""
    n_step: int = 2
    gamma: float = 0.99
    prio_alpha: float = 0.6
    prio_beta: float = 0.4
    prio_eta: float = 0.9
    """chunk priority = eta * max |td| + (1 - eta) * mean |td| (R2D2)"""
    # -- learner
    batch_size: int = 128
    """agent-sequences per update (DHC: 192, CoRS: 192): chunks are drawn until
    their agents add up to this, so the cost is the same with 1 or 10 agents"""
    lr: float = 3e-4
    lr_milestones: tuple = (0.2, 0.6)
    """the learning rate halves at these fractions of `updates` (paper: 100k, 300k of 500k)"""
    grad_clip: float = 40.0
    target_every: int = 50
    """updates between target-network copies (DHC: 2000)"""
    updates: int = 8000
    """length of the run in learner updates (paper: 500k)"""
    # -- demonstration prior (DQfD's large-margin loss; not in the paper)
    prior: str = "none"
    """expert whose moves a margin loss asks Q to prefer: none, greedy (any
    shortening move), pibt (the centralised PIBT planner's move)"""
    prior_weight: float = 1.0
    """weight of the margin loss where the agent sees no other agent"""
    prior_crowded_weight: float = 1.0
    """... and where it sees another agent (there greedy is not optimal)"""
    prior_margin: float = 0.8
    demo_envs: int = 0
    """this many environments (the most exploring ones) follow the expert
    instead of the network: demonstrations in the replay (DQfD); not counted
    by the curriculum nor in the actors' success"""
    # -- validation: the greedy policy (epsilon = 0) on fixed fresh instances
    eval_every: int = 500
    """updates between two validations (and one at the end); 0: never"""
    val_agents: tuple = (1, 4, 8, 16)
    val_size: int = 40
    val_instances: int = 50
    val_seed: int = 777
    """never the test sets' seed: these instances choose recipes"""
    # -- run
    log_every: int = 50
    checkpoint_every: int = 500
    threads: int = 2
    device: str = "cpu"
    """cpu, cuda, or auto (cuda when present)"""

    def model_config(self) -> ModelConfig:
        return ModelConfig(channels=self.channels, hidden=self.hidden,
                           bf16_encoder=self.bf16_encoder)

    def check(self) -> "Config":
        """Every field against its type and its CONFIG_RULES entry, then the
        fields that bound each other."""
        for f in dataclasses.fields(self):
            value, flag = getattr(self, f.name), "--" + f.name.replace("_", "-")
            is_type, type_name = _FIELD_TYPES.get(str(f.type), (lambda v: True, ""))
            if not is_type(value):
                raise ValueError(f"{flag} must be {type_name}, got {value!r}")
            rule = CONFIG_RULES.get(f.name)
            ok, wanted = _allowed(rule, value) if rule is not None else (True, "")
            if not ok:
                raise ValueError(f"{flag} must be {wanted}, got {value!r}")
        if self.start_agents > self.max_agents or self.start_size > self.max_size:
            raise ValueError("need start_agents <= max_agents and start_size <= max_size")
        crowds = self.crowd_agents
        if crowds and self.curriculum:
            raise ValueError(f"--crowd-agents {crowds} adds to the fixed mixture: it needs "
                             "--no-curriculum")
        if crowds and (min(crowds) <= self.max_agents or len(set(crowds)) < len(crowds)):
            raise ValueError(f"--crowd-agents {crowds} must be distinct counts above "
                             f"--max-agents ({self.max_agents})")
        if crowds and 4 * max(crowds) > self.max_size ** 2:
            raise ValueError(f"--crowd-agents {crowds}: {max(crowds)} agents need "
                             f"{2 * max(crowds)} free cells for their starts and goals; a "
                             f"{self.max_size}x{self.max_size} map at the densest training "
                             f"density (0.5) has about {self.max_size ** 2 // 2}")
        if self.learning_starts > self.buffer_agent_steps:
            raise ValueError(f"--learning-starts {self.learning_starts} is more than the buffer "
                             f"holds (--buffer-agent-steps {self.buffer_agent_steps}): "
                             "training would never start")
        if self.demo_envs and (self.prior == "none" or self.demo_envs >= self.num_envs):
            raise ValueError(f"--demo-envs {self.demo_envs} needs a --prior to follow and "
                             f"fewer than --num-envs ({self.num_envs}) environments")
        if self.checkpoint_every % self.log_every:
            raise ValueError(f"--checkpoint-every ({self.checkpoint_every}) must be a multiple of "
                             f"--log-every ({self.log_every}), so a resumed run logs as the "
                             "uninterrupted one")
        if self.eval_every and self.eval_every % self.log_every:
            raise ValueError(f"--eval-every ({self.eval_every}) must be a multiple of "
                             f"--log-every ({self.log_every})")
        return self


PRIORS = ("none", "greedy", "pibt")


def _counts(values) -> bool:
    return all(int(x) == x >= 1 for x in values)


# What each field may be: an interval ("[0, 1]", "(0, 1]", ">= 1", "> 0"), a
# tuple of choices, or (test, description). A new field adds its line here.
CONFIG_RULES = {
    "preset": (lambda v: v in PRESETS, "a preset name"),
    "seed": ">= 0", "init": (lambda v: True, "a path"), "term": cors.TERMS, "alpha": "[0, 1]",
    "conflict": CONFLICT_RULES,
    "channels": ">= 1", "hidden": ">= 1",
    "start_agents": ">= 1", "start_size": ">= 2", "max_agents": ">= 1", "max_size": ">= 2",
    "size_step": ">= 1",
    "crowd_agents": (_counts, "agent counts >= 1, comma-separated"),
    "unlock_success": "(0, 1]", "unlock_window": ">= 1",
    "density": (lambda v: v < 0 or v <= 0.5, "< 0 (DHC's random density) or in [0, 0.5]"),
    "episode_steps": ">= 1", "num_envs": ">= 1", "agent_steps_per_update": ">= 1",
    "buffer_agent_steps": ">= 1", "learning_starts": ">= 1", "seq_len": ">= 1",
    "burn_in": ">= 0", "n_step": ">= 1", "gamma": "(0, 1]",
    "prio_alpha": "[0, 1]", "prio_beta": "[0, 1]", "prio_eta": "[0, 1]",
    "batch_size": ">= 1", "lr": "> 0",
    "lr_milestones": (lambda v: all(0 <= x <= 1 for x in v) and list(v) == sorted(v),
                      "non-decreasing fractions in [0, 1]"),
    "grad_clip": "> 0", "target_every": ">= 1", "updates": ">= 0", "log_every": ">= 1",
    "checkpoint_every": ">= 1", "threads": ">= 1",
    "prior": PRIORS, "prior_weight": ">= 0", "prior_crowded_weight": ">= 0",
    "prior_margin": ">= 0", "demo_envs": ">= 0",
    "eval_every": ">= 0", "val_size": ">= 2", "val_instances": ">= 1", "val_seed": ">= 0",
    "val_agents": (lambda v: len(v) > 0 and _counts(v), "agent counts >= 1, comma-separated"),
    "device": (lambda v: re.fullmatch(r"cpu|auto|cuda(:\d+)?", v) is not None,
               "cpu, cuda, cuda:N or auto"),
}


_FIELD_TYPES = {
    "int": (lambda v: isinstance(v, (int, np.integer)) and not isinstance(v, bool), "an integer"),
    "float": (lambda v: _is_real(v) and math.isfinite(v), "a finite number"),
    "bool": (lambda v: isinstance(v, bool), "true or false"),
    "str": (lambda v: isinstance(v, str), "a string"),
    "tuple": (lambda v: isinstance(v, tuple) and all(_is_real(x) and math.isfinite(x)
                                                     for x in v), "a tuple of finite numbers"),
}
_COMPARE = {"[": operator.le, "(": operator.lt, "]": operator.le, ")": operator.lt,
            ">=": operator.ge, ">": operator.gt}


def _allowed(rule, value) -> tuple:
    """(whether `value` passes `rule`, what the rule asks for)."""
    if isinstance(rule, str) and rule[0] in "[(":
        lo, hi = (float(x) for x in rule[1:-1].split(","))
        return _COMPARE[rule[0]](lo, value) and _COMPARE[rule[-1]](value, hi), f"in {rule}"
    if isinstance(rule, str):
        op, bound = rule.split()
        return _COMPARE[op](value, float(bound)), rule
    if isinstance(rule[0], str):
        return value in rule, f"one of {rule}"
    test, wanted = rule
    return bool(test(value)), wanted


PRESETS = {
    # Proves every piece runs; tests use it. Seconds on 2 cores.
    "smoke": dict(channels=8, hidden=16, max_agents=3, max_size=15, num_envs=4,
                  agent_steps_per_update=64, buffer_agent_steps=20_000, learning_starts=300,
                  episode_steps=64, batch_size=8, seq_len=8, burn_in=2, updates=40,
                  target_every=10, log_every=10, checkpoint_every=20, lr=1e-3,
                  eval_every=20, val_agents=(1, 2), val_size=10, val_instances=5),
    # What `python train.py` runs: about 45 minutes on this 2-core CPU. The
    # recipe benchmarks/ablation.py chose (README: "How the `cpu` recipe was chosen").
    "cpu": dict(updates=6000, prior="pibt", demo_envs=4, curriculum=False, max_agents=16,
                lr=1e-3, lr_milestones=(0.5, 0.8)),
    # The paper's sizes and schedule (§V), for a GPU.
    "paper": dict(channels=128, hidden=256, bf16_encoder=False, batch_size=192,
                  lr=1e-4, target_every=2000, updates=500_000, learning_starts=50_000,
                  buffer_agent_steps=2_000_000, agent_steps_per_update=200,
                  checkpoint_every=5000, log_every=500, device="auto"),
}


def make_config(preset: str = "cpu", **overrides) -> Config:
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {sorted(PRESETS)}")
    return Config(preset=preset, **{**PRESETS[preset], **overrides}).check()


# ============================================================== curriculum

class Curriculum:
    """DHC's curriculum (paper §V): settings (agents, size), each episode on a
    uniformly drawn unlocked one; a setting at >= unlock_success over its last
    unlock_window episodes unlocks (agents + 1, size) and (agents, size + 5)."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.unlocked = [(cfg.start_agents, cfg.start_size)]
        if not cfg.curriculum:
            self.unlocked = [(n, size) for n in range(cfg.start_agents, cfg.max_agents + 1)
                             for size in range(cfg.start_size, cfg.max_size + 1, cfg.size_step)]
            self.unlocked += [(int(n), cfg.max_size) for n in cfg.crowd_agents]
        self.history = {s: collections.deque(maxlen=cfg.unlock_window) for s in self.unlocked}

    def sample(self, rng: np.random.Generator) -> tuple:
        return self.unlocked[rng.integers(len(self.unlocked))]

    def record(self, setting: tuple, success: bool) -> list:
        """Returns the settings this episode unlocked."""
        past = self.history[setting]
        past.append(success)
        new = []
        if len(past) == past.maxlen and np.mean(past) >= self.cfg.unlock_success:
            n, size = setting
            for cand in ((n + 1, size), (n, size + self.cfg.size_step)):
                if (cand[0] <= self.cfg.max_agents and cand[1] <= self.cfg.max_size
                        and cand not in self.history):
                    self.unlocked.append(cand)
                    self.history[cand] = collections.deque(maxlen=self.cfg.unlock_window)
                    new.append(cand)
        return new

    def success(self) -> dict:
        return {s: float(np.mean(h)) if h else float("nan") for s, h in self.history.items()}

    def state_dict(self) -> dict:
        return {"unlocked": self.unlocked, "history": {s: list(h) for s, h in self.history.items()}}

    def load_state_dict(self, state: dict):
        self.unlocked = [tuple(s) for s in state["unlocked"]]
        self.history = {tuple(s): collections.deque(h, maxlen=self.cfg.unlock_window)
                        for s, h in state["history"].items()}


# ============================================================== replay

@dataclasses.dataclass
class Episode:
    """One finished episode of L steps, all its agents (n)."""

    obs: np.ndarray         # (L+1, n, 61) uint8: bit-packed 6x9x9 views, o_0 .. o_L
    hidden: np.ndarray      # (L+1, n, H) float16: GRU state fed into step t
    comm: np.ndarray        # (L+1, n, k) int8: comm_neighbours, -1 none
    actions: np.ndarray     # (L, n) int8
    returns: np.ndarray     # (L, n) float32: n-step shaped return from step t
    bootstrap: np.ndarray   # (L,) float32: gamma^m, 0 where the episode terminated within m
    horizon: np.ndarray     # (L,) int: m = min(n_step, L - t), where the bootstrap obs is
    view_shape: tuple
    expert: np.ndarray = None   # (L, n) uint8: bit a set where the prior's expert approves action a
    alt_returns: dict = None    # {term: (L, n) float32}: the n-step returns under other terms (twins)

    @property
    def steps(self):
        return len(self.actions)


def n_step_targets(rewards: np.ndarray, terminated: bool, n_step: int, gamma: float):
    """(returns (L, n), bootstrap (L,), horizon (L,)) of the n-step target
    y_t = sum_{l<m} gamma^l r_{t+l} + bootstrap_t * max_a Q'(o_{t+m}, a).
    Easy to overlook: a truncated episode still bootstraps from its last obs."""
    L = len(rewards)
    t = np.arange(L)
    horizon = np.minimum(n_step, L - t)
    returns = np.zeros_like(rewards, dtype=np.float32)
    for l in range(n_step):
        live = l < horizon
        returns[live] += gamma ** l * rewards[t[live] + l]
    bootstrap = gamma ** horizon
    if terminated:
        bootstrap = np.where(t + horizon == L, 0.0, bootstrap)
    return returns, bootstrap.astype(np.float32), horizon


class Replay:
    """Episodes cut into chunks of seq_len steps (R2D2); chunks are sampled in
    proportion to priority^alpha and weighted by importance (DHC's alpha, beta)."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.episodes: collections.deque = collections.deque()
        self.chunks: list = []                 # (episode, first step)
        self.priority = np.zeros(0)
        self.width = np.zeros(0, dtype=int)    # agents per chunk
        self.agent_steps = 0

    def __len__(self):
        return len(self.chunks)

    def add(self, episode: Episode):
        starts = range(0, episode.steps, self.cfg.seq_len)
        top = self.priority.max() if len(self.priority) else 1.0
        self.episodes.append(episode)
        self.chunks += [(episode, s) for s in starts]
        self.priority = np.append(self.priority, np.full(len(starts), top))
        self.width = np.append(self.width, np.full(len(starts), episode.actions.shape[1]))
        self.agent_steps += episode.steps * episode.actions.shape[1]
        while self.agent_steps > self.cfg.buffer_agent_steps and len(self.episodes) > 1:
            old = self.episodes.popleft()
            k = math.ceil(old.steps / self.cfg.seq_len)
            self.chunks, self.priority, self.width = (self.chunks[k:], self.priority[k:],
                                                      self.width[k:])
            self.agent_steps -= old.steps * old.actions.shape[1]

    def sample(self, rng: np.random.Generator, agents: int):
        """Chunks, drawn by priority, until their agents add up to `agents`."""
        p = self.priority ** self.cfg.prio_alpha
        p /= p.sum()
        idx = rng.choice(len(p), agents, p=p)      # enough draws: every chunk has >= 1 agent
        before = np.cumsum(self.width[idx]) - self.width[idx]
        idx = idx[before < agents]
        weight = (len(p) * p[idx]) ** -self.cfg.prio_beta
        weight /= (len(p) * p.min()) ** -self.cfg.prio_beta     # the largest possible weight
        return idx, weight, self._collate([self.chunks[i] for i in idx])

    def update(self, idx, td_max, td_mean):
        eta = self.cfg.prio_eta
        self.priority[idx] = eta * td_max + (1 - eta) * td_mean + 1e-6

    def _collate(self, chunks) -> dict:
        """Window of S = burn_in + T + n_step steps per chunk, agents side by
        side; index k = 0 is `burn_in` steps before the chunk's first step."""
        cfg = self.cfg
        B, T, S = cfg.burn_in, cfg.seq_len, cfg.burn_in + cfg.seq_len + cfg.n_step
        n_total = sum(ep.actions.shape[1] for ep, _ in chunks)
        view = chunks[0][0].view_shape
        k_comm = chunks[0][0].comm.shape[2]
        obs = np.zeros((S, n_total, chunks[0][0].obs.shape[2]), np.uint8)
        comm = np.full((S, n_total, k_comm), -1, np.int64)
        valid = np.zeros((S, n_total), bool)       # a real step (hidden state advances)
        trained = np.zeros((S, n_total), bool)     # ... that gets a TD target
        actions = np.zeros((S, n_total), np.int64)
        returns = np.zeros((S, n_total), np.float32)
        bootstrap = np.zeros((S, n_total), np.float32)
        boot_at = np.zeros((S, n_total), np.int64)
        expert = np.zeros((S, n_total), np.uint8)  # 0: no label
        hidden = np.zeros((n_total, chunks[0][0].hidden.shape[2]), np.float32)
        alt = {name: np.zeros((S, n_total), np.float32) for name in chunks[0][0].alt_returns or {}}
        col = 0
        for ep, start in chunks:
            n, L = ep.actions.shape[1], ep.steps
            a = start - B                           # episode step at window index 0
            lo, hi = max(a, 0), min(a + S, L + 1)   # obs indices that exist
            cols = slice(col, col + n)
            k = np.arange(lo, hi) - a
            obs[k, cols] = ep.obs[lo:hi]
            local = ep.comm[lo:hi].astype(np.int64)      # int8 on disk: widen before offsetting
            comm[k, cols] = np.where(local >= 0, local + col, -1)
            valid[k, cols] = True
            hidden[cols] = ep.hidden[lo]
            t = np.arange(start, min(start + T, L))  # steps with a TD target
            kt = t - a
            trained[kt, cols] = True
            actions[kt, cols] = ep.actions[t]
            returns[kt, cols] = ep.returns[t]
            for name, r in alt.items():
                r[kt, cols] = ep.alt_returns[name][t]
            bootstrap[kt, cols] = ep.bootstrap[t, None]
            boot_at[kt, cols] = (kt + ep.horizon[t])[:, None]
            if ep.expert is not None:
                expert[kt, cols] = ep.expert[t]
            col += n
        obs = np.unpackbits(obs, axis=-1, count=int(np.prod(view))).reshape(S, n_total, *view)
        return dict(obs=obs, comm=comm, valid=valid, trained=trained, actions=actions,
                    returns=returns, bootstrap=bootstrap, boot_at=boot_at, hidden=hidden,
                    expert=expert, agents=np.array([ep.actions.shape[1] for ep, _ in chunks]),
                    **{f"returns_{name}": r for name, r in alt.items()})

    def state_dict(self):
        return {"episodes": [dataclasses.asdict(e) for e in self.episodes],
                "priority": self.priority}

    def load_state_dict(self, state):
        self.episodes, self.chunks, self.agent_steps = collections.deque(), [], 0
        self.priority, self.width = np.zeros(0), np.zeros(0, dtype=int)
        for e in state["episodes"]:
            self.add(Episode(**e))
        self.priority = np.asarray(state["priority"], dtype=float)


# ============================================================== actors

def epsilons(num_envs: int) -> np.ndarray:
    """DHC/Ape-X per-actor exploration: eps_k = 0.4^(1 + 7k/(K-1))."""
    k = np.arange(num_envs)
    return 0.4 ** (1 + 7 * k / max(num_envs - 1, 1))


class Actors:
    """`num_envs` environments stepped together, one batched forward for all
    their agents; finished episodes go to the replay."""

    def __init__(self, cfg: Config, net: Network, curriculum: Curriculum,
                 rng: np.random.Generator, terms: tuple = ()):
        """`terms`: also store each episode's n-step returns under these CoRS
        terms (Episode.alt_returns), for learners that share this data."""
        self.cfg, self.net, self.curriculum, self.rng = cfg, net, curriculum, rng
        self.terms = tuple(terms)
        self.eps = epsilons(cfg.num_envs)
        self.rewards = Rewards()
        self.slots = [self._new_episode() for _ in range(cfg.num_envs)]

    def _new_episode(self) -> dict:
        setting = self.curriculum.sample(self.rng)
        n, size = setting
        density = None if self.cfg.density < 0 else self.cfg.density
        grid, starts, goals = random_instance(self.rng, size, n, density)
        env = cors.ShapedEnv(GridEnv(grid, starts, goals, rewards=self.rewards,
                                     max_steps=self.cfg.episode_steps,
                                     conflict=self.cfg.conflict),
                             term=self.cfg.term, alpha=self.cfg.alpha)
        obs, _ = env.reset()
        planner = evaluate.PIBT(env.env) if self.cfg.prior == "pibt" else None
        return dict(env=env, setting=setting, obs=obs, hidden=self.net.initial_hidden(n),
                    planner=planner, record=collections.defaultdict(list))

    @torch.no_grad()
    def step(self, replay: Replay, warm_up: bool = False) -> tuple:
        """One step of every environment; returns (agent-steps, finished
        episodes). `warm_up`: uniformly random actions (every env's eps = 1)."""
        device = self.net.advantage.weight.device
        comm, offset = [], 0
        for s in self.slots:
            near = comm_neighbours(s["env"].positions, self.net.config.comm_agents,
                                   self.net.config.obs_radius)
            s["comm"] = near
            comm.append(np.where(near >= 0, near + offset, -1))
            offset += len(near)
        obs = torch.from_numpy(np.concatenate([s["obs"] for s in self.slots])).to(device)
        hidden = torch.cat([s["hidden"] for s in self.slots])
        q, new_hidden = self.net.step(obs.float(), hidden,
                                      torch.from_numpy(np.concatenate(comm)).to(device))
        greedy = q.argmax(1).cpu().numpy()
        finished, col = [], 0
        for k, s in enumerate(self.slots):
            env, n = s["env"], len(s["obs"])
            rec = s["record"]
            if self.cfg.prior == "greedy":
                rec["expert"].append(evaluate.greedy_mask(s["obs"]))
            elif self.cfg.prior == "pibt":
                rec["expert"].append(np.left_shift(1, s["planner"]()).astype(np.uint8))
            explore = self.rng.random(n) < (1.0 if warm_up else self.eps[k])
            actions = np.where(explore, self.rng.integers(0, 5, n), greedy[col:col + n])
            if k < self.cfg.demo_envs:        # a demonstration: the expert's first approved move
                actions = evaluate.first_bit(rec["expert"][-1])
            rec["obs"].append(s["obs"])
            rec["hidden"].append(s["hidden"])
            rec["comm"].append(s["comm"])
            rec["actions"].append(actions)
            before = env.positions
            if "max" in self.terms:          # Eq. (5) from the state before the step
                rec["term_max"].append(cors.max_neighbour_term(env.env, actions))
            obs, shaped, terminated, truncated, info = env.step(actions)
            rec["rewards"].append(shaped)
            rec["raw"].append(info["raw_rewards"])
            if "average" in self.terms:      # Eq. (2) over the others' actual rewards
                rec["term_average"].append(cors.average_term(info["raw_rewards"], before))
            s["obs"], s["hidden"] = obs, new_hidden[col:col + n]
            col += n
            if terminated or truncated:
                finished.append(self._finish(s, terminated, replay, demo=k < self.cfg.demo_envs))
                self.slots[k] = self._new_episode()
        return len(greedy), finished

    def state_dict(self) -> dict:
        """The episodes in flight, as arrays: a resumed run goes on with them."""
        slots = []
        for s in self.slots:
            env, planner = s["env"].env, s["planner"]
            record = {k: torch.stack(v) if k == "hidden" else np.stack(v)
                      for k, v in s["record"].items() if v}
            slots.append(dict(setting=list(s["setting"]), obstacles=env.obstacles,
                              starts=env.starts, goals=env.goals, positions=env.positions,
                              t=env.t, obs=s["obs"], hidden=s["hidden"], record=record,
                              planner=None if planner is None else (planner.priority, planner.t)))
        return {"slots": slots}

    def load_state_dict(self, state: dict):
        self.slots = []
        for s in state["slots"]:
            grid = GridEnv(s["obstacles"], s["starts"], s["goals"], rewards=self.rewards,
                           max_steps=self.cfg.episode_steps, conflict=self.cfg.conflict)
            grid.positions, grid.t = np.array(s["positions"]), s["t"]
            planner = None
            if s["planner"] is not None:
                planner = evaluate.PIBT(grid)
                planner.priority, planner.t = s["planner"]
            record = collections.defaultdict(list, {k: list(v) for k, v in s["record"].items()})
            self.slots.append(dict(
                env=cors.ShapedEnv(grid, term=self.cfg.term, alpha=self.cfg.alpha),
                setting=tuple(s["setting"]), obs=s["obs"], hidden=s["hidden"],
                planner=planner, record=record))

    def _finish(self, s: dict, terminated: bool, replay: Replay, demo: bool) -> dict:
        cfg, rec = self.cfg, s["record"]
        near = comm_neighbours(s["env"].positions, self.net.config.comm_agents,
                               self.net.config.obs_radius)
        obs = np.stack(rec["obs"] + [s["obs"]])                            # (L+1, n, 6, 9, 9)
        hidden = torch.stack(rec["hidden"] + [s["hidden"]]).cpu().numpy()
        rewards = np.stack(rec["rewards"]).astype(np.float32)
        returns, bootstrap, horizon = n_step_targets(rewards, terminated, cfg.n_step, cfg.gamma)
        alt, raw = {}, np.stack(rec["raw"])
        for name in self.terms:
            shaped = raw if name == "none" else cors.shape(raw, np.stack(rec[f"term_{name}"]),
                                                           cfg.alpha)
            alt[name] = n_step_targets(shaped.astype(np.float32), terminated, cfg.n_step,
                                       cfg.gamma)[0]
        replay.add(Episode(
            obs=np.packbits(obs.reshape(*obs.shape[:2], -1), axis=-1),
            hidden=hidden.astype(np.float16), comm=np.stack(rec["comm"] + [near]).astype(np.int8),
            actions=np.stack(rec["actions"]).astype(np.int8), returns=returns,
            bootstrap=bootstrap, horizon=horizon, view_shape=obs.shape[2:],
            expert=np.stack(rec["expert"]) if rec["expert"] else None, alt_returns=alt or None))
        unlocked = [] if demo else self.curriculum.record(s["setting"], terminated)
        return dict(setting=s["setting"], success=terminated, demo=demo, steps=len(rewards),
                    raw_return=float(raw.sum(0).mean()),
                    shaped_return=float(rewards.sum(0).mean()), unlocked=unlocked)


# ============================================================== learner

class Learner:
    """DQN on sequences (DHC): Huber loss on 2-step targets from a target
    network, Adam with a step schedule, gradient-norm clip; with `--prior`,
    plus DQfD's margin loss toward the expert's moves (`margin_loss`). Unlike DHC (which
    trained on agent 0 and the last step of each sequence only), every agent
    and every step of a chunk gets a TD target: the same forward pass yields
    n x T targets instead of 1, the single cheapest speed-up on a CPU."""

    def __init__(self, cfg: Config, net: Network, device):
        self.cfg, self.net, self.device = cfg, net, device
        self.target = Network(net.config).to(device)
        self.target.load_state_dict(net.state_dict())
        self.target.requires_grad_(False)
        self.opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
        milestones = [int(f * cfg.updates) for f in cfg.lr_milestones]
        self.sched = torch.optim.lr_scheduler.MultiStepLR(self.opt, milestones, gamma=0.5)
        self.updates = 0

    def update(self, replay: Replay, rng: np.random.Generator, sample: tuple | None = None,
               returns: str = "returns") -> dict:
        """One step on a batch drawn from `replay`, or on `sample` (idx,
        weight, batch) as Replay.sample gives it (twin learners share one);
        `returns` names the batch's return column that the targets use."""
        cfg = self.cfg
        idx, weight, b = sample if sample is not None else replay.sample(rng, cfg.batch_size)
        agents = b["agents"]
        q, q_taken, y, mask, obs, expert = self.td(b, returns)
        w = torch.from_numpy(np.repeat(weight, agents)).float().to(self.device)    # (N,)
        loss = (F.huber_loss(q_taken, y, reduction="none") * mask * w).sum() / mask.sum()
        prior = torch.zeros(())
        if cfg.prior != "none":
            crowded = obs[:, :, 0].flatten(2).any(-1)                             # (T, N)
            prior = margin_loss(q, expert, cfg.prior_margin)
            prior_w = torch.where(crowded, cfg.prior_crowded_weight, cfg.prior_weight)
            prior = (prior * prior_w * mask).sum() / mask.sum()
            loss = loss + prior
        self.opt.zero_grad()
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.net.parameters(), cfg.grad_clip)
        self.opt.step()
        self.sched.step()
        self.updates += 1
        if self.updates % cfg.target_every == 0:
            self.target.load_state_dict(self.net.state_dict())
        # chunk priorities from |td| over each chunk's agents and steps
        err = ((y - q_taken).detach().abs() * mask).cpu().numpy()
        cols = np.cumsum(np.r_[0, agents])
        td_max = np.maximum.reduceat(err.max(0), cols[:-1])
        td_mean = np.add.reduceat(err.sum(0), cols[:-1]) / np.maximum(
            np.add.reduceat(mask.sum(0).cpu().numpy(), cols[:-1]), 1)
        replay.update(idx, td_max, td_mean)
        return dict(loss=loss.item(), prior=prior.item(), td_loss=loss.item() - prior.item(),
                    q=q_taken.detach().mean().item(),
                    grad_norm=float(grad_norm), targets=int(mask.sum().item()))

    def td(self, b: dict, returns: str = "returns") -> tuple:
        """Q (T, N, 5), Q of the taken actions (T, N), their targets y (T, N),
        the mask of steps with a target, the observations and expert labels
        of those T steps, for one collated batch `b`."""
        cfg = self.cfg
        t = {k: torch.from_numpy(v).to(self.device) for k, v in b.items() if k != "agents"}
        obs, comm, valid = t["obs"].float(), t["comm"], t["valid"]
        B, T = cfg.burn_in, cfg.seq_len
        with torch.no_grad():
            _, h = self.net.sequence(obs[:B], t["hidden"], comm[:B], valid[:B])   # burn-in
            q_next, _ = self.target.sequence(obs, t["hidden"], comm, valid)        # (S, N, 5)
            best_next = q_next.max(-1).values.gather(0, t["boot_at"])              # (S, N)
            y = (t[returns] + t["bootstrap"] * best_next)[B:B + T]                 # (T, N)
        q, _ = self.net.sequence(obs[B:B + T], h, comm[B:B + T], valid[B:B + T])  # (T, N, 5)
        q_taken = q.gather(-1, t["actions"][B:B + T, :, None])[..., 0]            # (T, N)
        return (q, q_taken, y, t["trained"][B:B + T].float(), obs[B:B + T],
                t["expert"][B:B + T])

    @torch.no_grad()
    def held_out_mse(self, b: dict, returns: str = "returns") -> float:
        """Unweighted mean squared TD error on a fixed batch never trained on."""
        _, q_taken, y, mask, _, _ = self.td(b, returns)
        return float((((y - q_taken) ** 2) * mask).sum() / mask.sum())

    def state_dict(self):
        return {"net": self.net.state_dict(), "target": self.target.state_dict(),
                "opt": self.opt.state_dict(), "sched": self.sched.state_dict(),
                "updates": self.updates}

    def load_state_dict(self, state):
        self.net.load_state_dict(state["net"])
        self.target.load_state_dict(state["target"])
        self.opt.load_state_dict(state["opt"])
        self.sched.load_state_dict(state["sched"])
        self.updates = state["updates"]


def margin_loss(q: torch.Tensor, approved: torch.Tensor, margin: float) -> torch.Tensor:
    """DQfD's large-margin loss (Hester et al. 2018, Eq. 2), for a set of
    approved actions: max_a [Q(a) + margin * (a not approved)] - max over
    approved Q. q (..., 5); approved (...) uint8 bit sets; 0 where unlabelled."""
    bits = (approved[..., None].long() >> torch.arange(q.shape[-1], device=q.device)) & 1
    good = bits.bool()
    best_good = q.masked_fill(~good, float("-inf")).max(-1).values
    best_any = (q + margin * (~good).float()).max(-1).values
    return torch.where(good.any(-1), best_any - best_good, torch.zeros_like(best_good))


# ============================================================== checkpoints

def save_atomic(obj, path: Path):
    """torch.save through a .tmp file: a kill or a failed write leaves the
    previous file intact and no .tmp behind."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    except (OSError, RuntimeError) as err:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise OSError(f"cannot write {path} ({_one_line(err)}); "
                      "the previous file there, if any, is unchanged") from err


def _one_line(err: Exception, limit: int = 240) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _numpy_globals() -> list:
    """The numpy names a checkpoint's arrays and rng state unpickle through:
    ndarray and the numeric dtypes, none that can run code."""
    try:
        from numpy._core import multiarray
    except ImportError:  # numpy 1.x
        from numpy.core import multiarray
    numeric = np.typecodes["AllInteger"] + np.typecodes["AllFloat"] + "?"
    dtypes = {type(np.dtype(c)) for c in numeric}
    return [multiarray._reconstruct, multiarray.scalar, np.ndarray, np.dtype, *dtypes]


def load_checkpoint(path, expect_format: str = CHECKPOINT_FORMAT) -> dict:
    """A checkpoint or policy file, with a clear error for anything else.
    Loaded with weights_only=True: a file that would run code is refused."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        with torch.serialization.safe_globals(_numpy_globals()):
            state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        unsafe = isinstance(err, pickle.UnpicklingError) and re.search(
            r"GLOBAL (\S+) was not an allowed|but got <class '([^']+)'>", str(err))
        if unsafe:
            raise ValueError(f"{path} is refused: it asks to load {unsafe[1] or unsafe[2]}; only "
                             "tensors, numeric numpy arrays and plain values are allowed") from None
        raise ValueError(f"{path} is corrupted or not a torch checkpoint "
                         f"({_one_line(err)})") from err
    formats = {expect_format} if expect_format else {CHECKPOINT_FORMAT, POLICY_FORMAT}
    if not isinstance(state, dict) or state.get("format") not in formats:
        raise ValueError(f"{path} is not a {' or '.join(sorted(formats))} file of this project")
    return state


def load_policy(path, device="cpu") -> tuple:
    """(Network in eval mode, its training Config) from policy.pt or checkpoint.pt."""
    state = load_checkpoint(path, expect_format=None)
    policy = state["format"] == POLICY_FORMAT
    try:
        cfg = Config(**_config_fields(state["config"]))
        weights = state["model"] if policy else state["learner"]["net"]
        model_config = state["model_config"] if policy else dataclasses.asdict(cfg.model_config())
    except KeyError as err:
        raise ValueError(f"{path} lacks the entry {err}") from err
    except TypeError as err:
        raise ValueError(f"{path} has a malformed entry ({_one_line(err)})") from err
    try:
        net = Network(ModelConfig(**model_config))
        net.load_state_dict(weights)
    except (TypeError, RuntimeError, KeyError) as err:
        raise ValueError(f"{path}: its weights do not fit its own model config "
                         f"({_one_line(err)})") from err
    return net.to(device).eval(), cfg


def initial_network(cfg: Config, device, init: bool = True) -> Network:
    """The run's network: fresh weights (torch's seed), or with `init`, those
    of the policy in cfg.init when it names one (same architecture)."""
    net = Network(cfg.model_config()).to(device)
    if init and cfg.init:
        source, _ = load_policy(cfg.init)
        if source.config != net.config:
            raise ValueError(f"--init {cfg.init}: its network {source.config} differs from this "
                             f"run's {net.config}")
        net.load_state_dict(source.state_dict())
    return net


def _config_fields(saved: dict) -> dict:
    if not isinstance(saved, dict):
        raise ValueError(f"a saved config must be a dict of fields, got {type(saved).__name__}")
    names = {f.name for f in dataclasses.fields(Config)}
    unknown = set(saved) - names
    if unknown:
        raise ValueError(f"checkpoint config has fields this code does not know: {sorted(unknown)}")
    return {k: tuple(v) if isinstance(v, list) else v for k, v in saved.items()}


def policy_state(net: Network, cfg: Config, counters: dict) -> dict:
    return {"format": POLICY_FORMAT, "model_config": dataclasses.asdict(net.config),
            "model": net.state_dict(), "config": dataclasses.asdict(cfg), "counters": counters}


# ============================================================== validation

class Validation:
    """The greedy policy (epsilon = 0, the evaluation's protocol) on fixed
    instances made like the test sets but from their own seed: the learning
    curve that chooses recipes. Test sets are never used for that."""

    def __init__(self, cfg: Config):
        self.max_steps = step_limit(cfg.val_size)
        self.sets = {n: generate_instances(cfg.val_size, n, cfg.val_instances, TESTSET_DENSITY,
                                           cfg.val_seed) for n in cfg.val_agents}
        self.envs = {n: evaluate.make_envs(*instances, self.max_steps)   # BFS maps once
                     for n, instances in self.sets.items()}

    def columns(self) -> list:
        return [f"val{n}_{k}" for n in self.sets for k in ("success", "steps")]

    def __call__(self, net: Network, returns: bool = False) -> dict:
        """val<n>_success, val<n>_steps per agent count n; `returns`: also
        val<n>_return, the raw team return per agent (Table I rewards)."""
        row = {}
        for n, envs in self.envs.items():
            for e in envs:
                e.reset()
            steps, solved, team = evaluate.run_envs(envs, net, returns=True)
            row[f"val{n}_success"], row[f"val{n}_steps"] = solved.mean(), steps.mean()
            if returns:
                row[f"val{n}_return"] = team.mean() / n
        return row


def validation_agents(names) -> list:
    """The agent counts n of the val<n>_success columns among `names`."""
    return [int(k[3:-8]) for k in names if k.startswith("val") and k.endswith("_success")]


# ============================================================== logging

COLUMNS = ["update", "env_steps", "agent_steps", "episodes", "wall_s", "updates_per_s",
           "env_steps_per_s", "loss", "prior_loss", "q", "lr", "success", "raw_return",
           "shaped_return", "episode_len", "settings", "largest", "setting_success", "val_s"]
"""`success` and the returns are the exploring actors' episodes on curriculum
settings; the validation columns (val<n>_success, val<n>_steps) follow these."""


class Log:
    """One aligned line per interval on stdout, the same row in log.csv."""

    WIDTHS = dict(update=7, env_steps=9, agent_steps=10, episodes=8, wall_s=7, updates_per_s=6,
                  env_steps_per_s=7, loss=8, prior_loss=7, q=7, lr=7, success=7, raw_return=8,
                  shaped_return=8, episode_len=6, settings=4, largest=7)
    LABELS = dict(agent_steps="ag_steps", updates_per_s="upd/s", env_steps_per_s="steps/s",
                  success="act_suc", raw_return="raw_ret", shaped_return="shp_ret",
                  episode_len="ep_len", settings="sets", prior_loss="prior")

    def __init__(self, path: Path, columns: list, write_header: bool):
        self.path, self.columns = path, columns
        if write_header:
            with open(path, "w", newline="") as f:
                csv.writer(f).writerow(columns)
        self.printed = False

    def line(self, row: dict) -> str:
        def fmt(k, v):
            if isinstance(v, float):
                v = f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
            return str(v).rjust(self.WIDTHS[k])
        return " ".join(fmt(k, row[k]) for k in self.WIDTHS)

    def write(self, row: dict, echo=print):
        with open(self.path, "a", newline="") as f:
            csv.writer(f).writerow([row.get(k, "") for k in self.columns])
        if not self.printed:
            echo(" ".join(self.LABELS.get(k, k).rjust(w) for k, w in self.WIDTHS.items())
                 + "  actors' success per setting (agents x size: last episodes)")
            self.printed = True
        echo(self.line(row) + "  " + row["setting_success"])
        val = validation_agents(k for k in self.columns if k in row)
        if val:
            echo(" " * 8 + "validation, greedy policy: " + "  ".join(
                f"{n} agents {row[f'val{n}_success']:.2f} ({row[f'val{n}_steps']:.0f} steps)"
                for n in val) + f"  [{row['val_s']:.0f} s]")


def trim_log(path: Path, updates: int):
    """Keep the rows of log.csv up to `updates` (a resumed run logs the rest
    again), dropping a row torn by a kill mid-write."""
    text = path.read_text() if path.is_file() else ""
    rows = list(csv.reader(io.StringIO(text)))
    if rows and not text.endswith("\n"):
        rows.pop()
    header = rows[0] if rows else COLUMNS
    keep = [r for r in rows[1:] if len(r) == len(header) and r[0].isdigit()
            and int(r[0]) <= updates]
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows([header] + keep)


RUN_FILES = ("config.json", "log.csv", "checkpoint.pt")


def check_new_run_dir(out: Path):
    """Refuse a folder that already holds a run: training there would
    truncate its log and overwrite its checkpoint."""
    found = [name for name in RUN_FILES if (out / name).exists()]
    if found:
        raise ValueError(f"{out} already holds a run ({', '.join(found)}); continue it with "
                         f"--resume {out}, or choose another --out")


def read_log(path) -> dict:
    """log.csv as {column: np.ndarray}: numbers as floats (nan where a row
    has none, e.g. validation between two evaluations), text as strings."""
    with open(path) as f:
        reader = csv.DictReader(f)
        rows, names = list(reader), reader.fieldnames or []
    out = {}
    for k in names:
        vals = [r[k] for r in rows]
        try:
            out[k] = np.array([v if v != "" else "nan" for v in vals], dtype=float)
        except ValueError:
            out[k] = np.array(vals)
    return out


def plot_log(path, out_png=None):
    """The run's curves from its log.csv: losses; the validation success
    (greedy policy, fixed instances) against updates and against wall time,
    with the exploring actors' success on their curriculum settings dashed.
    Returns the matplotlib Figure (shown inline in a notebook); saved when
    `out_png` is given. No pyplot, so the caller's backend is left alone."""
    from matplotlib.figure import Figure

    log = read_log(path)
    fig = Figure(figsize=(14, 3.8), layout="tight")
    a, b, c = fig.subplots(1, 3)
    a.plot(log["update"], log["loss"], lw=1, label="total")
    if np.nansum(log.get("prior_loss", [0])) > 0:
        a.plot(log["update"], log["prior_loss"], lw=1, label="margin (prior)")
    a.set(xlabel="update", ylabel="loss", yscale="log", title="training loss")
    a.legend(fontsize=8)
    b.plot(log["update"], log["success"], "k--", lw=0.8, label="exploring actors, own settings")
    for n in validation_agents(log):
        success = log[f"val{n}_success"]
        has = np.isfinite(success)
        b.plot(log["update"][has], success[has], "o-", ms=3, label=f"{n} agents")
        c.plot(log["wall_s"][has] / 60, success[has], "o-", ms=3, label=f"{n} agents")
    b.set(xlabel="update", ylabel="success", ylim=(-0.02, 1.02),
          title="validation success (greedy policy)")
    c.set(xlabel="wall time (min)", ylabel="success", ylim=(-0.02, 1.02),
          title="validation success against time")
    b.legend(fontsize=8)
    if out_png is not None:
        fig.savefig(out_png, dpi=110)
    return fig


# ============================================================== the loop

def run_name(cfg: Config) -> str:
    return f"{cfg.preset}_{cfg.term}_a{cfg.alpha:g}_s{cfg.seed}_{time.strftime('%Y%m%d-%H%M%S')}"


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"--device {name} asked for, but torch sees no CUDA device")
    return torch.device(name)


def resume(run_dir, updates: int | None = None, progress: bool = True, echo=None) -> dict:
    """Continue the run in `run_dir` from its checkpoint, with its own config;
    `updates` may extend it."""
    out = Path(run_dir)
    if not (out / "config.json").is_file():
        raise FileNotFoundError(f"{out} is not a run folder (no config.json)")
    try:
        saved = json.loads((out / "config.json").read_text())
    except ValueError as err:
        raise ValueError(f"{out / 'config.json'} is not valid JSON ({err})") from err
    cfg = Config(**_config_fields(saved))
    state = load_checkpoint(out / "checkpoint.pt")
    saved = _config_fields(state["config"])
    diff = sorted(k for k, v in dataclasses.asdict(cfg).items()
                  if k != "updates" and saved.get(k) != v)
    if diff:
        raise ValueError(f"{out}/checkpoint.pt does not match the run's config.json in {diff}")
    if updates is not None:
        cfg = dataclasses.replace(cfg, updates=updates)
    return train(cfg, out, progress=progress, echo=echo, _state=state)


def train(cfg: Config | None = None, out=None, progress: bool = True, echo=None,
          _state=None) -> dict:
    """Run training; returns {"out": run folder, "counters": ..., "updates": ...,
    "curriculum": success per setting}. `echo` prints the log lines."""
    state = _state
    cfg = (cfg or make_config()).check()
    out = Path(out) if out is not None else Path("runs") / run_name(cfg)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=1))

    torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    net = initial_network(cfg, device, init=state is None)
    learner, replay, curriculum = Learner(cfg, net, device), Replay(cfg), Curriculum(cfg)
    counters = dict(env_steps=0, agent_steps=0, episodes=0, wall_s=0.0)
    if state is not None:
        learner.load_state_dict(state["learner"])
        replay.load_state_dict(state["replay"])
        curriculum.load_state_dict(state["curriculum"])
        counters = state["counters"]
    actors = Actors(cfg, net, curriculum, rng)
    if state is not None:
        actors.load_state_dict(state["actors"])
        rng.bit_generator.state = state["numpy_rng"]    # after the fresh slots drew from it
        torch.set_rng_state(state["torch_rng"])
        trim_log(out / "log.csv", learner.updates)
    validation = Validation(cfg) if cfg.eval_every else None
    log = Log(out / "log.csv", COLUMNS + (validation.columns() if validation else []),
              write_header=state is None)
    say = echo or (tqdm.write if progress else print)
    if state is not None:
        say(f"resumed {out} at update {learner.updates}")

    def checkpoint():
        save_atomic({"format": CHECKPOINT_FORMAT, "config": dataclasses.asdict(cfg),
                     "learner": learner.state_dict(), "replay": replay.state_dict(),
                     "curriculum": curriculum.state_dict(), "actors": actors.state_dict(),
                     "counters": counters, "numpy_rng": rng.bit_generator.state,
                     "torch_rng": torch.get_rng_state()},
                    out / "checkpoint.pt")
        save_atomic(policy_state(net, cfg, counters), out / "policy.pt")

    bar = tqdm(total=cfg.updates, initial=learner.updates, disable=not progress,
               desc=out.name, unit="upd", dynamic_ncols=True, file=sys.stdout)
    started = time.perf_counter()
    wall_at_start = counters["wall_s"]
    interval = dict(t=started, env_steps=counters["env_steps"], updates=learner.updates,
                    metrics=[], episodes=[])
    while learner.updates < cfg.updates:
        collected = 0
        while collected < cfg.agent_steps_per_update or replay.agent_steps < cfg.learning_starts:
            # Random warm-up: an untrained net mostly stays, and with DHC's small
            # epsilons its data would teach little else.
            warm_up = cfg.random_warm_up and replay.agent_steps < cfg.learning_starts
            n, finished = actors.step(replay, warm_up=warm_up)
            collected += n
            counters["agent_steps"] += n
            counters["env_steps"] += cfg.num_envs
            counters["episodes"] += len(finished)
            interval["episodes"] += finished
        interval["metrics"].append(learner.update(replay, rng))
        counters["wall_s"] = wall_at_start + time.perf_counter() - started
        bar.update(1)
        if learner.updates % cfg.log_every == 0 or learner.updates == cfg.updates:
            row = summarize(interval, learner, curriculum, counters)
            if validation and (learner.updates % cfg.eval_every == 0
                               or learner.updates == cfg.updates):
                t0 = time.perf_counter()
                row.update(validation(net))
                row["val_s"] = time.perf_counter() - t0
                counters["wall_s"] = wall_at_start + time.perf_counter() - started
                row["wall_s"] = round(counters["wall_s"], 1)
            log.write(row, echo=say)
            bar.set_postfix(success=f"{row['success']:.2f}", largest=row["largest"],
                            **{f"val{n}": f"{row[f'val{n}_success']:.2f}"
                               for n in validation_agents(row)})
            interval = dict(t=time.perf_counter(), env_steps=counters["env_steps"],
                            updates=learner.updates, metrics=[], episodes=[])
        if learner.updates % cfg.checkpoint_every == 0:
            checkpoint()
    bar.close()
    checkpoint()
    if len(read_log(out / "log.csv")["update"]):
        plot_log(out / "log.csv", out / "curves.png")
    return dict(out=out, counters=counters, curriculum=curriculum.success(),
                updates=learner.updates)


def train_twins(cfg: Config, behaviour, terms=("average", "max"), held_out_agents: int = 512,
                log_every: int = 25, progress: bool = True) -> dict:
    """Learners that differ only in their CoRS term, on one data stream
    (notebook 02, the paper's Fig. 4 without the confound of different data):
    a frozen `behaviour` policy (policy.pt) acts with the actors' epsilons and
    fills one replay whose episodes carry the n-step returns under every term;
    every update draws one batch, uniformly (prio_alpha = 0), and each learner
    takes a step on it toward its own targets. All learners start from the
    same weights (`cfg.init`, or fresh from `cfg.seed`). A held-out batch of
    `held_out_agents` agent-sequences, collected first and never trained on,
    gives each learner's unweighted mean squared TD error. Returns {"log":
    {column: array}, "learners": {term: Learner}}; columns: update, and per
    term <term>_loss (the TD loss of the interval, as trained), <term>_held_out,
    <term>_val_success / _val_return (its greedy policy on cfg's validation)."""
    cfg = dataclasses.replace(cfg, prio_alpha=0.0).check()
    torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    actor_net, _ = load_policy(behaviour, device)
    if actor_net.config != cfg.model_config():
        raise ValueError(f"the behaviour policy's network {actor_net.config} differs from the "
                         f"learners' {cfg.model_config()}")
    start = initial_network(cfg, device)
    learners = {name: Learner(cfg, copy.deepcopy(start), device) for name in terms}
    actors = Actors(cfg, actor_net, Curriculum(cfg), rng, terms=terms)
    held, replay = Replay(cfg), Replay(cfg)
    while held.agent_steps < 4 * held_out_agents * cfg.seq_len:
        actors.step(held)
    held_batch = held.sample(rng, held_out_agents)[2]
    validation = Validation(cfg) if cfg.eval_every else None
    log = collections.defaultdict(list)
    losses = collections.defaultdict(list)
    bar = tqdm(total=cfg.updates, disable=not progress, desc="twins", unit="upd")
    for u in range(1, cfg.updates + 1):
        collected = 0
        while collected < cfg.agent_steps_per_update or replay.agent_steps < cfg.learning_starts:
            collected += actors.step(replay)[0]
        sample = replay.sample(rng, cfg.batch_size)
        for name, learner in learners.items():
            losses[name].append(learner.update(replay, rng, sample, f"returns_{name}")["td_loss"])
        bar.update(1)
        if u % log_every == 0 or u == cfg.updates:
            log["update"].append(u)
            for name, learner in learners.items():
                log[f"{name}_loss"].append(float(np.mean(losses[name])))
                log[f"{name}_held_out"].append(learner.held_out_mse(held_batch,
                                                                    f"returns_{name}"))
                if validation and (u % cfg.eval_every == 0 or u == cfg.updates):
                    row = validation(learner.net, returns=True)
                    n = cfg.val_agents[0]
                    log[f"{name}_val_success"].append(row[f"val{n}_success"])
                    log[f"{name}_val_return"].append(row[f"val{n}_return"])
                elif validation:
                    log[f"{name}_val_success"].append(float("nan"))
                    log[f"{name}_val_return"].append(float("nan"))
            losses.clear()
    bar.close()
    return dict(log={k: np.array(v) for k, v in log.items()}, learners=learners)


def summarize(interval: dict, learner: Learner, curriculum: Curriculum, counters: dict) -> dict:
    dt = max(time.perf_counter() - interval["t"], 1e-9)
    m, eps = interval["metrics"], interval["episodes"]
    mean = lambda xs: float(np.mean(xs)) if len(xs) else float("nan")  # noqa: E731
    largest = max(curriculum.unlocked, key=lambda s: (s[1], s[0]))
    per_setting = " ".join(f"{n}x{L}:{v:.2f}" for (n, L), v in sorted(
        curriculum.success().items(), key=lambda kv: (kv[0][1], kv[0][0])) if not math.isnan(v))
    return dict(update=learner.updates, env_steps=counters["env_steps"],
                agent_steps=counters["agent_steps"], episodes=counters["episodes"],
                wall_s=round(counters["wall_s"], 1),
                updates_per_s=(learner.updates - interval["updates"]) / dt,
                env_steps_per_s=(counters["env_steps"] - interval["env_steps"]) / dt,
                loss=mean([x["loss"] for x in m]), prior_loss=mean([x["prior"] for x in m]),
                q=mean([x["q"] for x in m]),
                lr=learner.opt.param_groups[0]["lr"],
                success=mean([e["success"] for e in eps if not e["demo"]]),
                raw_return=mean([e["raw_return"] for e in eps]),
                shaped_return=mean([e["shaped_return"] for e in eps]),
                episode_len=mean([e["steps"] for e in eps]),
                settings=len(curriculum.unlocked), largest=f"{largest[0]}x{largest[1]}",
                setting_success=per_setting)


# ============================================================== command line

def _field_docs() -> dict:
    """Each Config field's docstring (the string under it), for --help."""
    import ast
    import inspect
    tree = ast.parse(inspect.getsource(Config))
    body, docs = tree.body[0].body, {}
    for node, nxt in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)):
            docs[node.target.id] = nxt.value.value
    return docs


def _comma_separated(item: type):
    """An argparse type: comma-separated numbers of type `item`, as a tuple."""
    def parse(text: str) -> tuple:
        try:
            return tuple(item(x) for x in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"must be comma-separated {'integers' if item is int else 'numbers'}, "
                f"got {text!r}") from None
    return parse


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", help="run folder "
                        "(default: runs/<preset>_<term>_a<alpha>_s<seed>_<time>)")
    parser.add_argument("--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    docs = _field_docs()
    for f in dataclasses.fields(Config):
        flag = "--" + f.name.replace("_", "-")
        default = PRESETS["cpu"].get(f.name, f.default)
        help_ = f"{docs.get(f.name, '')} [cpu preset: {default}]"
        if f.name == "preset":
            parser.add_argument(flag, choices=sorted(PRESETS), help=help_)
        elif f.type in ("bool", bool):
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=None,
                                help=help_)
        elif f.type in ("tuple", tuple):
            item = type(f.default[0]) if f.default else int
            parser.add_argument(flag, default=None, help=help_ + " (comma-separated)",
                                type=_comma_separated(item))
        else:
            kind = {"int": int, "float": float, "str": str}[str(f.type)]
            parser.add_argument(flag, type=kind, default=None, help=help_)
    args = parser.parse_args(argv)
    overrides = {f.name: getattr(args, f.name) for f in dataclasses.fields(Config)
                 if f.name != "preset" and getattr(args, f.name) is not None}
    if args.resume:
        given = [k for k, v in vars(args).items() if k not in ("resume", "no_progress", "updates")
                 and v is not None]
        if given:
            parser.error("--resume continues a run with its own config and folder; only --updates "
                         f"may change (got {', '.join('--' + k.replace('_', '-') for k in given)})")
    return args, overrides


def main(argv=None):
    args, overrides = parse_args(argv)
    try:
        if args.resume:
            result = resume(args.resume, overrides.get("updates"), progress=not args.no_progress)
        else:
            cfg = make_config(args.preset or "cpu", **overrides)
            if args.out:
                check_new_run_dir(Path(args.out))
            result = train(cfg, out=args.out, progress=not args.no_progress)
    except (ValueError, OSError) as err:
        sys.exit(f"error: {err}")
    c = result["counters"]
    print(f"done: {result['updates']} updates, {c['env_steps']} env steps, "
          f"{c['episodes']} episodes in {c['wall_s'] / 60:.1f} min -> {result['out']}")
    print(f"policy: {result['out'] / 'policy.pt'}   evaluate: python evaluate.py "
          f"--checkpoint {result['out'] / 'policy.pt'}")


if __name__ == "__main__":
    main()
