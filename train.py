"""Train CoRS-DHC in one process: IQL over a shared DHC network, CoRS rewards.

    python train.py                          # the CPU preset (about 50 min on 2 cores)
    python train.py --preset smoke           # seconds, to see it run
    python train.py --term none              # plain DHC rewards
    python train.py --resume runs/NAME       # continue a killed run

Reads top to bottom in the order of the algorithm (design.md §4):
config -> curriculum -> replay (episode chunks, prioritized) -> actors (lock-stepped
environments, per-actor epsilon) -> learner (2-step DQN with a target network, on
sequences) -> checkpoints, logging -> the loop -> the command line.

Shape legend: S window steps, T trained steps, N agents (flat over the batch).
"""
from __future__ import annotations

import argparse
import collections
import contextlib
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
from env import CONFLICT_RULES, GridEnv, Rewards, _is_real, random_instance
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
        if self.learning_starts > self.buffer_agent_steps:
            raise ValueError(f"--learning-starts {self.learning_starts} is more than the buffer "
                             f"holds (--buffer-agent-steps {self.buffer_agent_steps}): "
                             "training would never start")
        return self


# What each field may be: an interval ("[0, 1]", "(0, 1]", ">= 1", "> 0"), a
# tuple of choices, or (test, description). A new field adds its line here.
CONFIG_RULES = {
    "preset": (lambda v: v in PRESETS, "a preset name"),
    "seed": ">= 0", "term": cors.TERMS, "alpha": "[0, 1]", "conflict": CONFLICT_RULES,
    "channels": ">= 1", "hidden": ">= 1",
    "start_agents": ">= 1", "start_size": ">= 2", "max_agents": ">= 1", "max_size": ">= 2",
    "size_step": ">= 1", "unlock_success": "(0, 1]", "unlock_window": ">= 1",
    "density": (lambda v: v < 0 or v <= 0.5, "< 0 (DHC's random density) or in [0, 0.5]"),
    "episode_steps": ">= 1", "num_envs": ">= 1", "agent_steps_per_update": ">= 1",
    "buffer_agent_steps": ">= 1", "learning_starts": ">= 1", "seq_len": ">= 1",
    "burn_in": ">= 0", "n_step": ">= 1", "gamma": "(0, 1]",
    "prio_alpha": "[0, 1]", "prio_beta": "[0, 1]", "prio_eta": "[0, 1]",
    "batch_size": ">= 1", "lr": "> 0",
    "lr_milestones": (lambda v: all(0 <= x <= 1 for x in v) and list(v) == sorted(set(v)),
                      "increasing fractions in [0, 1]"),
    "grad_clip": "> 0", "target_every": ">= 1", "updates": ">= 0", "log_every": ">= 1",
    "checkpoint_every": ">= 1", "threads": ">= 1",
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
                  target_every=10, log_every=10, checkpoint_every=20, lr=1e-3),
    # What `python train.py` runs: about 50 minutes on this 2-core CPU.
    "cpu": dict(updates=6000),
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
        self.history = {self.unlocked[0]: collections.deque(maxlen=cfg.unlock_window)}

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
        hidden = np.zeros((n_total, chunks[0][0].hidden.shape[2]), np.float32)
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
            bootstrap[kt, cols] = ep.bootstrap[t, None]
            boot_at[kt, cols] = (kt + ep.horizon[t])[:, None]
            col += n
        obs = np.unpackbits(obs, axis=-1, count=int(np.prod(view))).reshape(S, n_total, *view)
        return dict(obs=obs, comm=comm, valid=valid, trained=trained, actions=actions,
                    returns=returns, bootstrap=bootstrap, boot_at=boot_at, hidden=hidden,
                    agents=np.array([ep.actions.shape[1] for ep, _ in chunks]))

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
                 rng: np.random.Generator):
        self.cfg, self.net, self.curriculum, self.rng = cfg, net, curriculum, rng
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
        return dict(env=env, setting=setting, obs=obs, hidden=self.net.initial_hidden(n),
                    record=collections.defaultdict(list))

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
            explore = self.rng.random(n) < (1.0 if warm_up else self.eps[k])
            actions = np.where(explore, self.rng.integers(0, 5, n), greedy[col:col + n])
            rec = s["record"]
            rec["obs"].append(s["obs"])
            rec["hidden"].append(s["hidden"])
            rec["comm"].append(s["comm"])
            rec["actions"].append(actions)
            obs, shaped, terminated, truncated, info = env.step(actions)
            rec["rewards"].append(shaped)
            rec["raw"].append(info["raw_rewards"])
            s["obs"], s["hidden"] = obs, new_hidden[col:col + n]
            col += n
            if terminated or truncated:
                finished.append(self._finish(s, terminated, replay))
                self.slots[k] = self._new_episode()
        return len(greedy), finished

    def _finish(self, s: dict, terminated: bool, replay: Replay) -> dict:
        cfg, rec = self.cfg, s["record"]
        near = comm_neighbours(s["env"].positions, self.net.config.comm_agents,
                               self.net.config.obs_radius)
        obs = np.stack(rec["obs"] + [s["obs"]])                            # (L+1, n, 6, 9, 9)
        hidden = torch.stack(rec["hidden"] + [s["hidden"]]).cpu().numpy()
        rewards = np.stack(rec["rewards"]).astype(np.float32)
        returns, bootstrap, horizon = n_step_targets(rewards, terminated, cfg.n_step, cfg.gamma)
        replay.add(Episode(
            obs=np.packbits(obs.reshape(*obs.shape[:2], -1), axis=-1),
            hidden=hidden.astype(np.float16), comm=np.stack(rec["comm"] + [near]).astype(np.int8),
            actions=np.stack(rec["actions"]).astype(np.int8), returns=returns,
            bootstrap=bootstrap, horizon=horizon, view_shape=obs.shape[2:]))
        unlocked = self.curriculum.record(s["setting"], terminated)
        return dict(setting=s["setting"], success=terminated, steps=len(rewards),
                    raw_return=float(np.stack(rec["raw"]).sum(0).mean()),
                    shaped_return=float(rewards.sum(0).mean()), unlocked=unlocked)


# ============================================================== learner

class Learner:
    """DQN on sequences (DHC): Huber loss on 2-step targets from a target
    network, Adam with a step schedule, gradient-norm clip. Unlike DHC (which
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

    def update(self, replay: Replay, rng: np.random.Generator) -> dict:
        cfg = self.cfg
        idx, weight, b = replay.sample(rng, cfg.batch_size)
        agents = b.pop("agents")
        t = {k: torch.from_numpy(v).to(self.device) for k, v in b.items()}
        obs, comm, valid = t["obs"].float(), t["comm"], t["valid"]
        B, T = cfg.burn_in, cfg.seq_len
        with torch.no_grad():
            _, h = self.net.sequence(obs[:B], t["hidden"], comm[:B], valid[:B])   # burn-in
            q_next, _ = self.target.sequence(obs, t["hidden"], comm, valid)        # (S, N, 5)
            best_next = q_next.max(-1).values.gather(0, t["boot_at"])              # (S, N)
            y = (t["returns"] + t["bootstrap"] * best_next)[B:B + T]               # (T, N)
        q, _ = self.net.sequence(obs[B:B + T], h, comm[B:B + T], valid[B:B + T])  # (T, N, 5)
        q_taken = q.gather(-1, t["actions"][B:B + T, :, None])[..., 0]            # (T, N)
        mask = t["trained"][B:B + T].float()
        w = torch.from_numpy(np.repeat(weight, agents)).float().to(self.device)    # (N,)
        loss = (F.huber_loss(q_taken, y, reduction="none") * mask * w).sum() / mask.sum()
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
        return dict(loss=loss.item(), q=q_taken.detach().mean().item(),
                    grad_norm=float(grad_norm), targets=int(mask.sum().item()))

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


# ============================================================== logging

COLUMNS = ["update", "env_steps", "agent_steps", "episodes", "wall_s", "updates_per_s",
           "env_steps_per_s", "loss", "q", "lr", "success", "raw_return", "shaped_return",
           "episode_len", "settings", "largest", "setting_success"]


class Log:
    """One aligned line per interval on stdout, the same row in log.csv."""

    WIDTHS = dict(update=7, env_steps=9, agent_steps=10, episodes=8, wall_s=7, updates_per_s=6,
                  env_steps_per_s=7, loss=8, q=7, lr=7, success=7, raw_return=8,
                  shaped_return=8, episode_len=6, settings=4, largest=7)
    LABELS = dict(agent_steps="ag_steps", updates_per_s="upd/s", env_steps_per_s="steps/s",
                  raw_return="raw_ret", shaped_return="shp_ret", episode_len="ep_len",
                  settings="sets")

    def __init__(self, path: Path, write_header: bool):
        self.path = path
        if write_header:
            with open(path, "w", newline="") as f:
                csv.writer(f).writerow(COLUMNS)
        self.printed = False

    def line(self, row: dict) -> str:
        def fmt(k, v):
            if isinstance(v, float):
                v = f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
            return str(v).rjust(self.WIDTHS[k])
        return " ".join(fmt(k, row[k]) for k in self.WIDTHS)

    def write(self, row: dict, echo=print):
        with open(self.path, "a", newline="") as f:
            csv.writer(f).writerow([row[k] for k in COLUMNS])
        if not self.printed:
            echo(" ".join(self.LABELS.get(k, k).rjust(w) for k, w in self.WIDTHS.items())
                 + "  success per setting (agents x size: last 200 episodes)")
            self.printed = True
        echo(self.line(row) + "  " + row["setting_success"])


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
    """log.csv as {column: np.ndarray} (setting_success kept as strings)."""
    with open(path) as f:
        rows = list(csv.DictReader(f))
    out = {}
    for k in COLUMNS:
        vals = [r[k] for r in rows]
        try:
            out[k] = np.array(vals, dtype=float)
        except ValueError:
            out[k] = np.array(vals)
    return out


def plot_log(path, out_png) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = read_log(path)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.8))
    a.plot(log["update"], log["loss"], lw=1)
    a.set(xlabel="update", ylabel="TD loss (Huber)", yscale="log", title="loss")
    b.plot(log["update"], log["success"], lw=1, label="success (episodes in interval)")
    b.set(xlabel="update", ylabel="success", ylim=(0, 1.02), title="curriculum")
    b2 = b.twinx()
    b2.step(log["update"], log["settings"], color="tab:orange", lw=1, where="post")
    b2.set_ylabel("unlocked settings", color="tab:orange")
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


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
    net = Network(cfg.model_config()).to(device)
    learner, replay, curriculum = Learner(cfg, net, device), Replay(cfg), Curriculum(cfg)
    counters = dict(env_steps=0, agent_steps=0, episodes=0, wall_s=0.0)
    if state is not None:
        learner.load_state_dict(state["learner"])
        replay.load_state_dict(state["replay"])
        curriculum.load_state_dict(state["curriculum"])
        counters = state["counters"]
        rng.bit_generator.state = state["numpy_rng"]
        torch.set_rng_state(state["torch_rng"])
    actors = Actors(cfg, net, curriculum, rng)
    if state is not None:
        trim_log(out / "log.csv", learner.updates)
    log = Log(out / "log.csv", write_header=state is None)
    say = echo or (tqdm.write if progress else print)
    if state is not None:
        say(f"resumed {out} at update {learner.updates}")

    def checkpoint():
        save_atomic({"format": CHECKPOINT_FORMAT, "config": dataclasses.asdict(cfg),
                     "learner": learner.state_dict(), "replay": replay.state_dict(),
                     "curriculum": curriculum.state_dict(), "counters": counters,
                     "numpy_rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state()},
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
            log.write(row, echo=say)
            bar.set_postfix(success=f"{row['success']:.2f}", largest=row["largest"])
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
                loss=mean([x["loss"] for x in m]), q=mean([x["q"] for x in m]),
                lr=learner.opt.param_groups[0]["lr"],
                success=mean([e["success"] for e in eps]),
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


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", help="run folder (default: runs/<preset>_<term>_a<alpha>_s<seed>_<time>)")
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
            parser.add_argument(flag, default=None, help=help_ + " (comma-separated)",
                                type=lambda s: tuple(float(x) for x in s.split(",")))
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
